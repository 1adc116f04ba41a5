"""
Fast DDS shared-memory files that no live process uses any more, found and removed.

Fast DDS (rmw_fastrtps, with the localhost-only discovery every hacoll test and demo uses) keeps
its transport in ``/dev/shm``: per participant a segment ``fastrtps_<id>``, per port
``fastrtps_port<n>`` with the semaphore ``sem.fastrtps_port<n>_mutex``, and beside each an
``<name>_el`` file that its owner holds an exclusive ``flock`` on while it lives. A process
that is killed leaves them behind. Fast DDS takes over most of them itself (a free ``_el``
lock marks its owner dead), but not all: killed nodes leave port files without their ``_el``
file here, and with 579 such leftovers from a day of suite runs a new participant spun forever
in ``SharedMemGlobal::open_port_internal`` (measured here: a red CI, nodes that never came up,
empty node logs); the segments of killed processes stay in memory until the machine restarts.

A group of files (a name with its ``_el`` file and, for a port, its semaphore) is a leftover
when no process maps any of them (``/proc/<pid>/maps`` of every process this user may read)
and nobody holds its ``_el`` lock (Fast DDS holds it for every segment and port in use, so a
process whose mappings cannot be read still keeps its files); only files this user owns are
considered. Used by the test suite at the start of a run (``test/conftest.py``), by
``hacoll demo`` before it starts its nodes and by ``bringup`` when a node was killed. Standard
library only (it runs before rclpy is imported).
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
from pathlib import Path

__all__ = ['SHM_DIR', 'leftover_groups', 'remove_leftovers']

#: Where Fast DDS keeps its shared memory on Linux.
SHM_DIR = '/dev/shm'

#: File names of Fast DDS 2 (``fastrtps_``) and 3 (``fastdds_``): the group key and its kind.
_NAME = re.compile(r'^(?:sem\.)?(?P<key>(?:fastrtps|fastdds)_[A-Za-z0-9]+)'
                   r'(?P<suffix>_el|_mutex)?$')


def _groups(shm_dir: str) -> dict[str, list[Path]]:
    """Return this user's Fast DDS files in ``shm_dir`` grouped by their base name."""
    groups: dict[str, list[Path]] = {}
    uid = os.getuid()
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return groups
    for name in names:
        m = _NAME.match(name)
        if m is None or (name.startswith('sem.') and m.group('suffix') != '_mutex'):
            continue
        path = Path(shm_dir, name)
        try:
            if path.lstat().st_uid != uid:
                continue
        except OSError:
            continue
        groups.setdefault(m.group('key'), []).append(path)
    return groups


def _mapped(shm_dir: str) -> set[str] | None:
    """Return the real paths under ``shm_dir`` some process maps, or None if unknown."""
    root = os.path.realpath(shm_dir)
    found: set[str] = set()
    try:
        pids = [p for p in os.listdir('/proc') if p.isdigit()]
    except OSError:
        return None
    for pid in pids:
        try:
            with open(f'/proc/{pid}/maps', encoding='utf-8', errors='replace') as f:
                for line in f:
                    cut = line.find(root)
                    if cut >= 0:
                        found.add(line[cut:].rstrip('\n').removesuffix(' (deleted)'))
        except OSError:
            # exited meanwhile, or not ours to read (a sandbox's init): such a process is
            # judged by the ``_el`` locks alone
            continue
    return found


def _lock_held(path: Path) -> bool:
    """Return True when another open file holds ``path``'s ``flock`` (its owner is alive)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def leftover_groups(shm_dir: str = SHM_DIR) -> dict[str, list[Path]]:
    """
    Return the Fast DDS file groups in ``shm_dir`` that no live process uses.

    Parameters
    ----------
    shm_dir
        The shared-memory directory (default :data:`SHM_DIR`).

    Returns
    -------
    dict
        Base name (``fastrtps_port7400``, ``fastrtps_<id>``) -> its files. Empty when
        ``/proc`` cannot be read (nothing is then judged a leftover).

    """
    groups = _groups(shm_dir)
    if not groups:
        return {}
    mapped = _mapped(shm_dir)
    if mapped is None:
        return {}
    stale = {}
    for key, paths in groups.items():
        if any(os.path.realpath(p) in mapped for p in paths):
            continue
        if any(p.name.endswith('_el') and _lock_held(p) for p in paths):
            continue
        stale[key] = sorted(paths)
    return stale


def remove_leftovers(shm_dir: str = SHM_DIR) -> list[str]:
    """
    Remove the Fast DDS files no live process uses (:func:`leftover_groups`).

    Call it while none of this run's own ROS processes is starting (a participant being
    created has its files for a moment before it maps them). Files that vanish meanwhile or
    cannot be removed are skipped.

    Returns
    -------
    list of str
        The names removed, sorted.

    """
    removed = []
    for paths in leftover_groups(shm_dir).values():
        for path in paths:
            try:
                path.unlink()
            except OSError:
                continue
            removed.append(path.name)
    return sorted(removed)
