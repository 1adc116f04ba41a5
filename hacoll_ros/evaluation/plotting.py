"""matplotlib for the evaluation's figures: the non-interactive Agg backend, imported on use."""

from __future__ import annotations

from typing import Any


def pyplot() -> Any:
    """Return ``matplotlib.pyplot`` with the Agg backend (PNG files, no display needed)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt
