"""Fixtures shared by the evaluation tests."""

import pytest

from hacoll_ros.sim.human_demos import trial_bags


@pytest.fixture(scope='module')
def bags_root(request, tmp_path_factory):
    """A bags directory holding the first ``TRIALS`` (the test module's) bundled short trials."""
    root = tmp_path_factory.mktemp('bags')
    (root / 'short').mkdir()
    for src in trial_bags('short', trials=range(request.module.TRIALS)):
        (root / 'short' / src.name).symlink_to(src, target_is_directory=True)
    return root
