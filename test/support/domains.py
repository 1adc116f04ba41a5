"""The ``ROS_DOMAIN_ID`` of one pytest process: a run alone or one pytest-xdist worker.

Standard library (and ``hacoll_ros.ros.domain``, standard library too) only: ``test/conftest.py``
calls it before anything imports rclpy.
"""

from __future__ import annotations

import re
from typing import Callable, MutableMapping

from hacoll_ros.ros.domain import MAX_DOMAIN_ID

#: The variable a caller sets to choose the suite's domain (the base id under xdist).
OVERRIDE = 'HACOLL_TEST_DOMAIN_ID'
#: Set beside ``OVERRIDE`` when the id in it was claimed by a pytest process (not chosen by the
#: caller): the pid of the process that holds its lock.
CLAIMED_BY = 'HACOLL_TEST_DOMAIN_CLAIMED_BY'


def worker_index(worker: str) -> int:
    """Return the index of a pytest-xdist worker id (``'gw3'`` -> 3)."""
    match = re.fullmatch(r'gw(\d+)', worker)
    if match is None:
        raise ValueError(f'PYTEST_XDIST_WORKER {worker!r} is not of the form gw<N>')
    return int(match.group(1))


def choose_domain_id(environ: MutableMapping[str, str], claim: Callable[[], int],
                     pid: int) -> int:
    """
    Choose this pytest process's ``ROS_DOMAIN_ID`` and record it in ``environ``.

    Parameters
    ----------
    environ
        The process environment (``os.environ``); ``OVERRIDE`` and ``CLAIMED_BY`` are set in it
        and inherited by the node processes the tests start.
    claim
        Claims an id no other process on the machine holds, locked for this process's lifetime
        (``hacoll_ros.ros.domain.claim_domain_id``).
    pid
        This process's id.

    Returns
    -------
    int
        The id: the caller's ``OVERRIDE`` when it set one (plus the worker's index under
        pytest-xdist, so that workers never share a domain); otherwise a claimed one. An xdist
        worker inherits the controller's environment, so an id the controller claimed
        (``CLAIMED_BY`` set) is not the caller's choice: the worker claims its own.

    Raises
    ------
    ValueError
        ``OVERRIDE`` is not an integer, or the derived id is outside 0..``MAX_DOMAIN_ID``.

    """
    worker = environ.get('PYTEST_XDIST_WORKER')
    explicit = environ.get(OVERRIDE) if CLAIMED_BY not in environ else None
    if explicit is None:
        domain = claim()
        environ[CLAIMED_BY] = str(pid)
    else:
        try:
            base = int(explicit)
        except ValueError:
            raise ValueError(f'{OVERRIDE}={explicit!r} is not an integer') from None
        domain = base + (worker_index(worker) if worker else 0)
        if not 0 <= domain <= MAX_DOMAIN_ID:
            raise ValueError(f'{OVERRIDE}={base} gives worker {worker} the ROS_DOMAIN_ID '
                             f'{domain}, outside 0..{MAX_DOMAIN_ID}: choose a lower base')
    environ[OVERRIDE] = str(domain)
    return domain
