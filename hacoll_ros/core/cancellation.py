"""Cancellation of long computations: a ``threading.Event`` or a callable returning True."""

from __future__ import annotations

import threading
from typing import Callable, Union

#: What the planners accept as ``cancel``: an Event (set = cancel) or a callable.
Cancel = Union[threading.Event, Callable[[], bool], None]


def is_cancelled(cancel: Cancel) -> bool:
    """Return True when ``cancel`` asks to stop (``None`` never does)."""
    if cancel is None:
        return False
    if isinstance(cancel, threading.Event):
        return cancel.is_set()
    return bool(cancel())
