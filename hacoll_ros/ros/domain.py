"""
A private ``ROS_DOMAIN_ID`` for one process on this machine, held by a file lock.

Used by the test suite (``test/conftest.py``) and ``hacoll demo`` so that concurrent runs on
one machine (two developers, CI, a demo beside a test run) never share a domain: each claims
an id in 1..100 by an exclusive ``flock`` on ``<tmp>/hacoll-ros-domain-<id>.lock`` and holds it
for its lifetime (the descriptor stays open until the process exits; the kernel drops the lock
even when the process is killed). A random pick alone let two concurrent runs share a domain
once in a while, and one run's node then answered the other's. Standard library only, so that
it can run before rclpy is imported.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile

__all__ = ['claim_domain_id', 'DOMAIN_IDS', 'MAX_DOMAIN_ID']

#: The highest ROS_DOMAIN_ID ROS 2 allows on Linux with the default port mapping.
MAX_DOMAIN_ID = 101
#: The ids handed out (0 is the default everyone shares, so it is never claimed).
DOMAIN_IDS = range(1, MAX_DOMAIN_ID)

_HELD: list[int] = []       # the open, locked descriptors (kept for the process's lifetime)


def claim_domain_id(lock_dir: str | None = None) -> int:
    """
    Claim a ``ROS_DOMAIN_ID`` in 1..100 that no other process on this machine holds.

    Parameters
    ----------
    lock_dir
        Directory of the lock files (default the system temporary directory).

    Returns
    -------
    int
        The id, locked until this process exits.

    Raises
    ------
    RuntimeError
        Every id is held by another process.

    """
    directory = lock_dir or tempfile.gettempdir()
    ids = list(DOMAIN_IDS)
    random.SystemRandom().shuffle(ids)
    for domain in ids:
        path = os.path.join(directory, f'hacoll-ros-domain-{domain}.lock')
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _HELD.append(fd)        # a second flock of the file, even in this process, fails
        return domain
    raise RuntimeError(f'every ROS_DOMAIN_ID {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1} is held '
                       'by another process on this machine')
