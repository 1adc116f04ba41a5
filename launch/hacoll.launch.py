"""
ros2 launch file for full ROS installs: the same node suite that ``bringup`` starts.

The nodes are the pipeline of ``hacoll_ros/node_table.py`` (``PIPELINE``). The managed
(lifecycle) nodes among them (``MANAGED``: ``costmap_publisher`` and ``stomp_planner``) are
started with ``autostart: false`` as ``launch_ros`` LifecycleNode actions and driven as
``bringup`` does (the pattern of ros2/demos' lifecycle launch file): configure at start,
activate when a node reaches ``inactive``; a node whose configure fails (back to
``unconfigured``) is reported with an error log line and left down, the other nodes keep
running. With ``mock_controller:=true`` it also starts ``mock_ur_controller`` (the UR cell
without a robot: it executes the planner's trajectories and publishes ``joint_states``); keep it
false on a real cell, where ur_robot_driver owns those topics. (This file cannot be run in a
wheel-only install: there is no ``launch`` package; ``bringup`` is the tested path.)
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, RegisterEventHandler
from launch.conditions import IfCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from hacoll_ros.node_table import MANAGED, MOCK_CONTROLLER, node, PACKAGE, PIPELINE


def _managed(name, parameters):
    """Return a LifecycleNode with autostart false and the events that configure, activate it."""
    lifecycle_node = LifecycleNode(package=PACKAGE, executable=name, name=name, namespace='',
                                   output='screen',
                                   parameters=parameters + [{'autostart': False}])
    configure = EmitEvent(event=ChangeState(
        lifecycle_node_matcher=matches_action(lifecycle_node),
        transition_id=Transition.TRANSITION_CONFIGURE))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=lifecycle_node, start_state='configuring', goal_state='inactive',
        entities=[EmitEvent(event=ChangeState(
            lifecycle_node_matcher=matches_action(lifecycle_node),
            transition_id=Transition.TRANSITION_ACTIVATE))]))
    failed = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=lifecycle_node, start_state='configuring',
        goal_state='unconfigured',
        entities=[LogInfo(msg=f'ERROR: {name} failed to configure (the reason is in its '
                              'log); it is left down, the other nodes keep running')]))
    return [lifecycle_node, activate, failed, configure]


def generate_launch_description():
    """Start the pipeline nodes of hacoll_ros/node_table.py with their bundled parameters."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    scene = LaunchConfiguration('scene_file')
    entities = []
    for name in PIPELINE:
        parameters = [os.path.join(config, node(name).config), {'scene_file': scene}]
        if name in MANAGED:
            entities += _managed(name, parameters)
        else:
            entities.append(Node(package=PACKAGE, executable=name, name=name,
                                 output='screen', parameters=parameters))
    entities.append(Node(
        package=PACKAGE, executable=MOCK_CONTROLLER, name=MOCK_CONTROLLER, output='screen',
        parameters=[os.path.join(config, node(MOCK_CONTROLLER).config), {'scene_file': scene}],
        condition=IfCondition(LaunchConfiguration('mock_controller'))))
    return LaunchDescription(
        [DeclareLaunchArgument('scene_file', default_value='',
                               description="scene YAML ('' = the bundled one)"),
         DeclareLaunchArgument('mock_controller', default_value='false',
                               description='also start mock_ur_controller (no robot: it '
                               'executes the trajectories and publishes joint_states)')]
        + entities)
