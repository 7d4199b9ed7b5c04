"""The control graph as data: which node runs with which parameters, for `par4 launch` and for the
ROS launch file (launch/par4.launch.py), so the two cannot drift apart."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from par4_control.config import find_params_file
from par4_msgs_py.wiring import EXECUTABLES, GRAPH_NODES

MODES = ("lockstep", "realtime")


@dataclass
class NodeSpec:
    executable: str
    params: dict[str, object] = field(default_factory=dict)  # -p overrides on top of the params file
    params_files: list[str] = field(default_factory=list)

    @property
    def module(self) -> str:
        return EXECUTABLES[self.executable].split(":")[0]

    def ros_args(self) -> list[str]:
        args = ["--ros-args"]
        for f in self.params_files:
            args += ["--params-file", f]
        for name, value in self.params.items():
            args += ["-p", f"{name}:={_yaml_value(value)}"]
        return args


def _yaml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    return json.dumps(value)


@dataclass
class GraphConfig:
    controller: str | None = None  # None: the params file's controller_type
    scenario: str | None = None  # path to a scenario YAML
    mode: str = "lockstep"
    bag: str | None = None  # record to this folder
    params_file: str | None = None
    duration: float | None = None  # override the circle's duration (s)
    metadata: dict[str, str] = field(default_factory=dict)


def build(cfg: GraphConfig) -> list[NodeSpec]:
    """The recorder (when a bag is asked for) first, then the five nodes in start order."""
    if cfg.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {cfg.mode!r}")
    params_file = str(Path(cfg.params_file or find_params_file()).resolve())
    lockstep = cfg.mode == "lockstep"
    recording = cfg.bag is not None
    extra = 1 if recording else 0
    per_node: dict[str, dict[str, object]] = {
        "plant": {
            "clock_mode": cfg.mode,
            # tick 0 waits for: joint_states (controller [+ recorder]), platform_pose (generator [+ recorder])
            "wait_for_subscribers": [1 + extra, 1 + extra],
        },
        "fault_injector": {"use_sim_time": lockstep, "scenario": str(Path(cfg.scenario).resolve()) if cfg.scenario else ""},
        "ik_service": {},
        "controller": {"use_sim_time": lockstep, "wait_for_subscribers": 1 + extra},
        "trajectory_generator": {"use_sim_time": lockstep},
    }
    if cfg.controller:
        per_node["controller"]["controller_type"] = cfg.controller
    if cfg.duration is not None:
        per_node["trajectory_generator"]["circle.duration"] = float(cfg.duration)
    specs = []
    if recording:
        specs.append(NodeSpec("recorder", {
            "use_sim_time": lockstep, "bag_path": str(Path(cfg.bag).resolve()),
            "metadata": json.dumps(cfg.metadata, sort_keys=True),
        }))
    for name in GRAPH_NODES:
        specs.append(NodeSpec(name, per_node[name], [params_file]))
    return specs
