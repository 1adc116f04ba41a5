"""
The node executables of hacoll_ros, listed once.

Everything that names the nodes derives from :data:`NODES` or is checked against it by
``test/packaging/test_node_table.py``:

- ``setup.py``: the console-script entry points (:func:`console_scripts`; setup.py loads this
  file by path, so it imports nothing but the standard library);
- ``hacoll_ros/nodes/bringup.py``: the nodes it may start (``KNOWN_NODES``) and their
  parameter files, the lifecycle nodes it drives (``MANAGED_NODES`` = :data:`MANAGED`);
  ``config/bringup.yaml``: the default ``nodes`` (= :data:`PIPELINE`, checked);
- ``launch/hacoll.launch.py``: the nodes it starts (:data:`PIPELINE`), their parameter files,
  and which are lifecycle nodes (:data:`MANAGED`);
- ``hacoll demo``: the pipeline plus the recorder, and :data:`MOCK_CONTROLLER` (the UR cell
  without a robot), which bringup (``mock_controller: true``) and the launch file
  (``mock_controller:=true``) start only when asked.

A node's executable, its module (``hacoll_ros.nodes.<name>``, which has ``main()``) and its
default node name are the same string; its default parameters are ``config/<name>.yaml``.
"""

from __future__ import annotations

from typing import NamedTuple

PACKAGE = 'hacoll_ros'


class NodeEntry(NamedTuple):
    """One node executable."""

    name: str           # executable = module hacoll_ros.nodes.<name> = default node name
    pipeline: bool      # started by default by bringup and the launch file
    what: str           # one line: what it does
    managed: bool = False   # an rclpy lifecycle node (ros/lifecycle.ManagedNode)

    @property
    def module(self) -> str:
        """Return the Python module of the node (``python -m`` target)."""
        return f'{PACKAGE}.nodes.{self.name}'

    @property
    def config(self) -> str:
        """Return the default parameter file, relative to the package's config directory."""
        return f'{self.name}.yaml'

    @property
    def entry_point(self) -> str:
        """Return the ``console_scripts`` entry of the node."""
        return f'{self.name} = {self.module}:main'


#: Every node executable of the package, pipeline order first.
NODES = (
    NodeEntry('skeleton_ingest', True, 'tracker skeletons -> canonical skeletons'),
    NodeEntry('occupancy_mapper', True, 'skeletons -> occupancy map H (eq. 1)'),
    NodeEntry('costmap_publisher', True, 'H + obstacles -> cost map (eqs. 2-7)', managed=True),
    NodeEntry('stomp_planner', True, 'cost map + goals -> JointTrajectory', managed=True),
    NodeEntry('session_recorder', False, 'topics -> rosbag2 MCAP session', managed=True),
    NodeEntry('bag_player', False, 'rosbag2 bag -> topics, with the recorded timing'),
    NodeEntry('mock_ur_controller', False, 'JointTrajectory -> executed joint_states (UR mock '
              'hardware + scaled JTC)'),
)

#: Node names (= executables = modules under hacoll_ros/nodes).
NODE_NAMES = tuple(n.name for n in NODES)
#: The nodes bringup and the launch file start by default.
PIPELINE = tuple(n.name for n in NODES if n.pipeline)
#: The lifecycle nodes: bringup and the launch file start them with ``autostart`` false and
#: drive them through configure and activate.
MANAGED = tuple(n.name for n in NODES if n.managed)
#: The UR cell without a robot: started with ``mock_controller`` (bringup, the launch file's
#: argument) and by ``hacoll demo``; never by default (a real cell runs ur_robot_driver).
MOCK_CONTROLLER = 'mock_ur_controller'
#: Console scripts that are not nodes: the process supervisor and the offline CLI.
OTHER_SCRIPTS = (
    f'bringup = {PACKAGE}.nodes.bringup:main',
    f'hacoll = {PACKAGE}.cli:main',
)


def node(name: str) -> NodeEntry:
    """Return the entry of node ``name`` (KeyError naming the known nodes)."""
    for entry in NODES:
        if entry.name == name:
            return entry
    raise KeyError(f'unknown node {name!r}; known: {list(NODE_NAMES)}')


def console_scripts() -> list[str]:
    """Return the ``console_scripts`` entry points of setup.py: every node, bringup, hacoll."""
    return [n.entry_point for n in NODES] + list(OTHER_SCRIPTS)
