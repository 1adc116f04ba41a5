"""ros2 launch file for full ROS installs: the same node suite that ``bringup`` starts."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from hacoll_ros.node_table import node, PACKAGE, PIPELINE


def generate_launch_description():
    """Start the pipeline nodes of hacoll_ros/node_table.py with their bundled parameters."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    scene = LaunchConfiguration('scene_file')
    nodes = [
        Node(package=PACKAGE, executable=name, name=name, output='screen',
             parameters=[os.path.join(config, node(name).config), {'scene_file': scene}])
        for name in PIPELINE
    ]
    return LaunchDescription(
        [DeclareLaunchArgument('scene_file', default_value='',
                               description="scene YAML ('' = the bundled one)")] + nodes)
