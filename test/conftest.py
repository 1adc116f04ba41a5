"""Test-wide setup: a private ROS_DOMAIN_ID per test run, localhost-only discovery."""

import fcntl
import os
import random
import tempfile


def _claim_domain_id() -> str:
    """
    Return a ROS_DOMAIN_ID in 1..100 that no other test run on this machine holds.

    Each run holds an exclusive ``flock`` on ``<tmp>/hacoll-ros-domain-<id>.lock`` for its
    lifetime (the descriptor stays open until the process exits; the kernel drops the lock
    even when the run is killed). A random pick alone let two concurrent runs share a domain
    once in a while, and one run's node then answered another run's test.
    """
    ids = list(range(1, 101))
    random.SystemRandom().shuffle(ids)
    for domain in ids:
        path = os.path.join(tempfile.gettempdir(), f'hacoll-ros-domain-{domain}.lock')
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _HELD_LOCKS.append(fd)
        return str(domain)
    raise RuntimeError('every ROS_DOMAIN_ID 1..100 is held by another test run on this machine')


_HELD_LOCKS: list[int] = []
# Chosen once per pytest process, before any rclpy import, so that concurrent runs on one
# machine (two developers, CI) never see each other's topics. HACOLL_TEST_DOMAIN_ID (set by
# the caller) overrides the choice.
if 'HACOLL_TEST_DOMAIN_ID' not in os.environ:
    os.environ['HACOLL_TEST_DOMAIN_ID'] = _claim_domain_id()
os.environ['ROS_DOMAIN_ID'] = os.environ['HACOLL_TEST_DOMAIN_ID']
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
