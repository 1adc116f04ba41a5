"""Test-wide setup: a private ROS_DOMAIN_ID per pytest process, localhost-only discovery."""

import os

from hacoll_ros.core.allocator import keep_freed_memory
from hacoll_ros.core.blas import single_threaded_blas
from hacoll_ros.ros.domain import claim_domain_id
from hacoll_ros.ros.shm_leftovers import remove_leftovers
from support.domains import choose_domain_id

# as every node executable and `hacoll` do (hacoll_ros/core/allocator.py)
keep_freed_memory()
single_threaded_blas()      # one BLAS thread per process (hacoll_ros/core/blas.py)

# Chosen once per pytest process (a run alone, or each pytest-xdist worker), before any rclpy
# import, so that concurrent runs on one machine (two developers, CI, a demo) and the workers of
# one run never see each other's topics: the id is locked for the process's lifetime
# (hacoll_ros/ros/domain.py, shared with `hacoll demo`). HACOLL_TEST_DOMAIN_ID set by the caller
# overrides the choice; under xdist worker gw<N> then takes that id + N (test/support/domains.py).
os.environ['ROS_DOMAIN_ID'] = str(choose_domain_id(os.environ, claim_domain_id, os.getpid()))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')

# Under pytest-xdist (`make test`: --dist loadfile --no-loadscope-reorder) the files are handed
# to the workers in collection order; the ones that start node processes and run the pipeline
# take longest, so they go first and the quick pure tests fill the gaps at the end.
_FIRST = ('integration', 'nodes', 'commands', 'evaluation')


def pytest_sessionstart(session):
    """
    Remove the Fast DDS shared-memory files killed processes left (once per run, not per worker).

    A port file left without its lock file makes every new participant spin forever (measured:
    a red CI, nodes that never came up); hacoll_ros/ros/shm_leftovers.py judges by the
    processes' mappings and the files' locks, so another run's live nodes keep theirs.
    """
    if 'PYTEST_XDIST_WORKER' in os.environ:
        return
    removed = remove_leftovers()
    if removed:
        reporter = session.config.pluginmanager.get_plugin('terminalreporter')
        if reporter is not None:
            reporter.write_line(f'removed {len(removed)} Fast DDS shared-memory files that no '
                                'live process uses (hacoll_ros/ros/shm_leftovers.py)')


def pytest_collection_modifyitems(config, items):
    """
    Order the tests: under xdist the long node and pipeline files start first.

    ``HACOLL_TEST_ORDER=reverse`` runs every file's tests in reverse order (the files stay
    whole): a test that passes only after the ones before it in its file fails then.
    """
    if os.environ.get('HACOLL_TEST_ORDER', '') == 'reverse':
        files: dict[str, list] = {}
        for item in items:
            files.setdefault(item.nodeid.split('::')[0], []).append(item)
        items[:] = [item for group in files.values() for item in reversed(group)]
    if 'PYTEST_XDIST_WORKER' not in os.environ:
        return

    def rank(item):
        parts = item.nodeid.split('/')
        return _FIRST.index(parts[1]) if len(parts) > 2 and parts[1] in _FIRST else len(_FIRST)
    items.sort(key=rank)        # stable: the order within a file and a rank is kept
