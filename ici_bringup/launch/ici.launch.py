"""ros2 launch ici_bringup ici.launch.py [params_file:=...] (needs a full ROS 2 install)."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory('ici_bringup'), 'config', 'ici.yaml')
    params = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params),
        Node(package='ici_localizer', executable='ici_localizer', name='ici_localizer', parameters=[params], output='screen'),
        Node(package='ici_selfcalib', executable='ici_selfcalib', name='ici_selfcalib', parameters=[params], output='screen'),
    ])
