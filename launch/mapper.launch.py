"""Launch the mapper node with its parameter file (ROS 2 installs with launch_ros)."""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """The mapper with config/mapper.yaml; `params_file:=...` points at another file."""
    default_params = Path(get_package_share_directory("maptr_ros")) / "config" / "mapper.yaml"
    params_file = LaunchConfiguration("params_file")
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "params_file",
                default_value=str(default_params),
                description="parameter file of the mapper node",
            ),
            Node(
                package="maptr_ros",
                executable="mapper",
                name="mapper",
                output="screen",
                parameters=[params_file],
            ),
        ]
    )
