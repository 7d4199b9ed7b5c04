"""ros2 launch par4 par4.launch.py [controller:=spd_tde] [scenario:=FILE] [mode:=lockstep] [bag:=DIR]

The same graph as `par4 launch`: both read par4_tools.graph, so nodes and parameters cannot drift.
"""

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from par4_tools.graph import GraphConfig, build


def _nodes(context):
    arg = lambda name: LaunchConfiguration(name).perform(context) or None  # noqa: E731
    cfg = GraphConfig(controller=arg("controller"), scenario=arg("scenario"), mode=arg("mode") or "lockstep",
                      bag=arg("bag"))
    return [
        Node(package="par4", executable=spec.executable, name=spec.executable, output="screen",
             parameters=[*spec.params_files, spec.params])
        for spec in build(cfg)
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("controller", default_value="", description="pd | spd | spd_tde"),
        DeclareLaunchArgument("scenario", default_value="", description="scenario YAML"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep | realtime"),
        DeclareLaunchArgument("bag", default_value="", description="record to this folder"),
        OpaqueFunction(function=_nodes),
    ])
