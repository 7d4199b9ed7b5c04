"""ros2 launch par4 par4.launch.py [controller:=spd_tde] [scenario:=FILE] [mode:=lockstep] [bag:=DIR]
                                  [duration:=S] [params_file:=FILE] [params_overlay:=F1,F2]
                                  [namespace:=cell2]

The same graph as `par4 launch`: both read par4_tools.graph, so nodes and parameters cannot drift.
Each node's overrides reach it in a params file under its own name (NodeSpec.params_file_list):
launch_ros writes dict parameters under `/**`, where config/par4.yaml's section for the node
would win over them.

The run ends as `par4 launch` ends it: when the trajectory generator exits (the path is done, or
the plan was refused) the control nodes are stopped, and once the plant has stopped the launch
shuts down (the recorder, stopped last, has then seen every tick). A control node that fails ends
the run too.
"""

import shutil
import tempfile
from pathlib import Path

from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnShutdown
from launch.events import Shutdown
from launch.events.matchers import matches_action
from launch.events.process import ShutdownProcess
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription
from par4_msgs_py.wiring import CONTROLLER_TYPES, cell_namespace
from par4_tools.graph import MODES, GraphConfig, build, run_metadata
from par4_tools.launch import middleware_env

ARGUMENTS = {  # name: (default, description, choices or None)
    "controller": ("", "controller_type override (default: the params file's)", ["", *CONTROLLER_TYPES]),
    "scenario": ("", "scenario YAML (config/scenarios/*.yaml); default nominal", None),
    "mode": ("lockstep", "clock mode of the whole graph", list(MODES)),
    "bag": ("", "record the run to this folder (rosbag2, MCAP)", None),
    "duration": ("", "circle duration in s (default: the params file's)", None),
    "params_file": ("", "parameter file (default config/par4.yaml)", None),
    "params_overlay": ("", "comma list of parameter files loaded after params_file (e.g. `par4 identify --out`)",
                       None),
    "namespace": ("", "the cell's node namespace (cell2: /cell2/plant, /cell2/par4/..., /cell2/clock)", None),
}
RECORDER = "recorder"
GENERATOR = "trajectory_generator"


def graph_config(context) -> GraphConfig:
    arg = {name: LaunchConfiguration(name).perform(context) or None for name in ARGUMENTS}
    cfg = GraphConfig(controller=arg["controller"], scenario=arg["scenario"], mode=arg["mode"] or "lockstep",
                      bag=arg["bag"], params_file=arg["params_file"],
                      duration=float(arg["duration"]) if arg["duration"] else None,
                      namespace=cell_namespace(arg["namespace"]),
                      overlays=tuple(f for f in (arg["params_overlay"] or "").split(",") if f))
    cfg.metadata = run_metadata(cfg)
    return cfg


def _nodes(context):
    override_dir = Path(tempfile.mkdtemp(prefix="par4_launch_"))
    cfg = graph_config(context)
    nodes = {
        spec.executable: Node(package="par4", executable=spec.executable, name=spec.executable, output="screen",
                              namespace=spec.namespace, remappings=list(spec.remaps),
                              parameters=spec.params_file_list(override_dir), additional_env=middleware_env(cfg))
        for spec in build(cfg)
    }
    control = [n for name, n in nodes.items() if name not in (RECORDER, GENERATOR)]
    stop_control = [EmitEvent(event=ShutdownProcess(process_matcher=matches_action(n))) for n in control]
    return [
        RegisterEventHandler(OnProcessExit(target_action=nodes[GENERATOR], on_exit=stop_control)),
        RegisterEventHandler(OnProcessExit(target_action=nodes["plant"],
                                           on_exit=[EmitEvent(event=Shutdown(reason="the run is over"))])),
        # A control node that fails (a refused configuration, a crash) ends the run, as in `par4
        # launch`: the rest of the graph would wait on it forever.
        *(RegisterEventHandler(OnProcessExit(target_action=n, on_exit=_shutdown_on_failure)) for n in control),
        RegisterEventHandler(OnShutdown(on_shutdown=[OpaqueFunction(
            function=lambda _: shutil.rmtree(override_dir, ignore_errors=True))])),
        *nodes.values(),
    ]


def _shutdown_on_failure(event, context):
    if event.returncode != 0:
        return [EmitEvent(event=Shutdown(reason=f"{event.action.name} failed with exit code {event.returncode}"))]
    return None


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text, **({"choices": c} if c else {}))
          for name, (default, text, c) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
