"""ament_pep257 over the package, as the ament_python template runs it."""

from pathlib import Path

from ament_pep257.main import main
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=[str(REPO / 'hacoll_ros'), str(REPO / 'launch')])
    assert rc == 0, 'Found code style errors / warnings'
