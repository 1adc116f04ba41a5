"""ros2 launch file for full ROS installs: the same node suite that ``bringup`` starts."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = ('skeleton_ingest', 'occupancy_mapper', 'costmap_publisher', 'stomp_planner')


def generate_launch_description():
    """Start the four pipeline nodes with their bundled parameter files."""
    config = os.path.join(get_package_share_directory('hacoll_ros'), 'config')
    scene = LaunchConfiguration('scene_file')
    nodes = [
        Node(package='hacoll_ros', executable=name, name=name, output='screen',
             parameters=[os.path.join(config, f'{name}.yaml'), {'scene_file': scene}])
        for name in NODES
    ]
    return LaunchDescription(
        [DeclareLaunchArgument('scene_file', default_value='',
                               description="scene YAML ('' = the bundled one)")] + nodes)
