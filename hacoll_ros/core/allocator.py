"""
The C heap of a hacoll process: numpy's temporaries reuse freed memory (glibc only).

numpy allocates every array through ``malloc``. With glibc's defaults an array over 128 KiB
is its own ``mmap`` (until the dynamic threshold rises) and the heap's free top is given back
to the system past 2x that threshold, so the next temporary of that size faults its pages in
again: measured here, writing a fresh (1394, 24) float array took 0.11 ms against 0.01 ms in
place, and the speed caps per skeleton frame spend most of their time in such temporaries.
:func:`keep_freed_memory` raises both thresholds, as ``MALLOC_MMAP_THRESHOLD_`` and
``MALLOC_TRIM_THRESHOLD_`` would at start-up: a process then keeps up to ``trim`` bytes of freed
heap for reuse. The node executables, ``hacoll`` and the test suite call it; a library user
decides for their own process. Standard library only.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

LOG = logging.getLogger(__name__)

#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: bytes: allocations below this come from the heap (glibc's dynamic threshold stops at 32 MiB).
MMAP_THRESHOLD = 32 * 1024 * 1024
#: bytes of free heap top a process keeps before it gives memory back to the system.
TRIM_THRESHOLD = 64 * 1024 * 1024

_done = False


def keep_freed_memory(mmap: int = MMAP_THRESHOLD, trim: int = TRIM_THRESHOLD) -> bool:
    """
    Set glibc's mmap and trim thresholds (bytes) of this process; True when set.

    Once per process (later calls return True without changing them). False, with a debug
    log, where the C library is not glibc (no ``mallopt``) or refuses a value.
    """
    global _done
    if _done:
        return True
    name = ctypes.util.find_library('c')
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError) as exc:
        LOG.debug('no mallopt (%s): the C heap keeps its defaults', exc)
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    if not (mallopt(_M_MMAP_THRESHOLD, int(mmap)) and mallopt(_M_TRIM_THRESHOLD, int(trim))):
        LOG.debug('mallopt refused the thresholds %d / %d', mmap, trim)
        return False
    _done = True
    return True
