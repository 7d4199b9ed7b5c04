"""The control graph as data: which node runs with which parameters, for `par4 launch` and for the
ROS launch file (launch/par4.launch.py), so the two cannot drift apart."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from par4_control.config import ParamsFiles, find_params_file, load_node_params, sample_time
from par4_control.controllers import GAIN_SET
from par4_msgs_py.wiring import CELL_NAMESPACE, EXECUTABLES, GRAPH_NODES, cell_namespace, cell_remaps

MODES = ("lockstep", "realtime")
REALTIME_START_DELAY = 1.0  # s between the plan and the path start in real time


@dataclass
class NodeSpec:
    executable: str
    params: dict[str, object] = field(default_factory=dict)  # -p overrides on top of the params file
    params_files: list[str] = field(default_factory=list)
    namespace: str = CELL_NAMESPACE  # the cell's node namespace

    @property
    def module(self) -> str:
        return EXECUTABLES[self.executable].split(":")[0]

    @property
    def section(self) -> str:
        """The key of this node's own section: its name in the default cell (as in
        config/par4.yaml), its fully qualified name in a namespaced one, where rcl would not match
        a bare `plant:` to /cell2/plant."""
        ns = cell_namespace(self.namespace)
        return self.executable if ns == CELL_NAMESPACE else f"{ns}/{self.executable}"

    @property
    def remaps(self) -> tuple[tuple[str, str], ...]:
        return cell_remaps(self.namespace)

    def params_file_list(self, override_dir: Path) -> list[str]:
        """The params files this node gets, in order: the shared ones, then its overrides written
        under its own name. rcl lets a node's own section of a params file win over `-p` and over
        `/**` sections (where launch_ros puts dict parameters), so overrides given any other way
        would lose to config/par4.yaml's section for the node. In a namespaced cell each shared
        file is handed over as a copy with the node's section keyed by its full name."""
        files = [self._for_cell(Path(f), override_dir, i) for i, f in enumerate(self.params_files)]
        if self.params:
            path = override_dir / f"{self.executable}.params.yaml"
            path.write_text(yaml.safe_dump({self.section: {"ros__parameters": nest(self.params)}}))
            files.append(str(path))
        return files

    def _for_cell(self, path: Path, override_dir: Path, index: int) -> str:
        if self.section == self.executable:
            return str(path)
        doc = yaml.safe_load(path.read_text()) or {}
        keyed = {key: doc[key] for key in ("/**",) if key in doc}
        for key in (self.executable, "/" + self.executable, self.section):
            if key in doc:
                keyed[self.section] = doc[key]
        out = override_dir / f"{self.executable}.shared{index}.yaml"
        out.write_text(yaml.safe_dump(keyed))
        return str(out)

    def ros_args(self, override_dir: Path) -> list[str]:
        """--ros-args for this node (see params_file_list): namespace, the cell's remaps, params."""
        args = ["--ros-args"]
        if cell_namespace(self.namespace) != CELL_NAMESPACE:
            args += ["-r", f"__ns:={cell_namespace(self.namespace)}"]
        for src, dst in self.remaps:
            args += ["-r", f"{src}:={dst}"]
        for f in self.params_file_list(override_dir):
            args += ["--params-file", f]
        return args


def nest(flat: dict[str, object]) -> dict[str, object]:
    """{"a.b": 1} -> {"a": {"b": 1}}, the form rcl's YAML parser reads."""
    out: dict[str, object] = {}
    for name, value in flat.items():
        node = out
        *parents, leaf = name.split(".")
        for part in parents:
            node = node.setdefault(part, {})  # type: ignore[assignment]
        node[leaf] = value
    return out


@dataclass
class GraphConfig:
    controller: str | None = None  # None: the params file's controller_type
    scenario: str | None = None  # path to a scenario YAML
    mode: str = "lockstep"
    bag: str | None = None  # record to this folder
    params_file: str | None = None
    duration: float | None = None  # override the circle's duration (s)
    metadata: dict[str, str] = field(default_factory=dict)
    # sim: the simulated drives; can: the plant's can backend and the emulated cell on a host-only
    # bus (udp_multicast, TTL 0); cell: the can backend on the params file's can.* link, no emulator.
    drives: str = "sim"
    can_channel: str = ""  # drives=can: "GROUP:PORT" ("" = one derived from this process's id)
    can_inject: tuple[str, ...] = ()  # drives=can: bus faults the emulator injects (par4_can.emulator)
    namespace: str = CELL_NAMESPACE  # the cell's node namespace (`-r __ns:=`); see wiring.CELL_REMAPS
    compose: tuple[str, ...] = ()  # these nodes share one process (par4 compose); () = one process each
    # Parameter files loaded after params_file (e.g. a `par4 identify` result): rcl merges them per
    # section, later files winning, and a node's own section over `/**` (par4_control.config).
    overlays: tuple[str, ...] = ()

    @property
    def params_files(self) -> list[str]:
        """The params file (None: config/par4.yaml) and the overlays, in load order."""
        return [str(self.params_file or find_params_file()), *self.overlays]


def composed_args(specs: list[NodeSpec], override_dir: Path) -> list[str]:
    """`par4 compose` arguments for these nodes in one process: the names, then one --ros-args
    with the cell's namespace and remaps (the same for all) and every node's params files (the
    shared ones once; each node's overrides are keyed by its own name, so none leaks to another)."""
    args = [",".join(s.executable for s in specs), "--ros-args"]
    first = specs[0]
    if cell_namespace(first.namespace) != CELL_NAMESPACE:
        args += ["-r", f"__ns:={cell_namespace(first.namespace)}"]
    for src, dst in first.remaps:
        args += ["-r", f"{src}:={dst}"]
    seen: list[str] = []
    for spec in specs:
        seen += [f for f in spec.params_file_list(override_dir) if f not in seen]
    for f in seen:
        args += ["--params-file", f]
    return args


def run_metadata(cfg: GraphConfig, **extra: str) -> dict[str, str]:
    """What a bag's custom_data says about its run: scenario, controller, gains (the recorder adds
    the git revision)."""
    params = load_node_params("controller", cfg.params_files)
    if cfg.controller:
        params["controller_type"] = cfg.controller
    return {"scenario": cfg.scenario or "nominal", "case": scenario_case(cfg.scenario),
            "controller": str(params["controller_type"]),
            "gains": json.dumps({k: params[k] for k in GAIN_SET}), "mode": cfg.mode,
            **({"params_overlays": json.dumps([str(Path(f).resolve()) for f in cfg.overlays])} if cfg.overlays else {}),
            **run_limits(cfg.params_files), **extra}


def scenario_case(scenario: str | None) -> str:
    """The case a run belongs to, from its scenario: the file's stem (config/scenarios/case2_payload.yaml
    -> case2_payload), "nominal" without one. The report names a bag's case from this, not its folder."""
    return Path(scenario).stem if scenario else "nominal"


def run_limits(params_file: ParamsFiles = None) -> dict[str, str]:
    """The limits the report measures and plots against, as they were at record time (a later edit
    of config/ must not change what an old bag's report says): the controller's torque limit, the
    drives' peak torque, the joint limits and the control period. JSON values, SI units."""
    ctrl, plant = load_node_params("controller", params_file), load_node_params("plant", params_file)
    peak = float(plant["drive.torque_per_volt"]) * float(plant["drive.command_full_scale"])
    return {"torque_limit": json.dumps([float(v) for v in ctrl["torque_limit"]]),
            "drive_peak_torque": json.dumps(peak),
            "joint_limits": json.dumps({"q_min": [float(v) for v in plant["limits.q_min"]],
                                        "q_max": [float(v) for v in plant["limits.q_max"]]}),
            "sample_time": json.dumps(sample_time(params_file))}


def build(cfg: GraphConfig) -> list[NodeSpec]:
    """The recorder (when a bag is asked for) first, then the five nodes in start order."""
    if cfg.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {cfg.mode!r}")
    ns = cell_namespace(cfg.namespace)
    params_file = str(Path(cfg.params_file or find_params_file()).resolve())
    files = [params_file, *(str(Path(f).resolve()) for f in cfg.overlays)]
    lockstep = cfg.mode == "lockstep"
    recording = cfg.bag is not None
    extra = 1 if recording else 0
    per_node: dict[str, dict[str, object]] = {
        "plant": {
            "clock_mode": cfg.mode,
            # tick 0 waits for: joint_states (controller [+ recorder]), platform_pose (generator [+ recorder])
            "wait_for_subscribers": [1 + extra, 1 + extra],
        },
        "fault_injector": {
            "use_sim_time": lockstep, "scenario": str(Path(cfg.scenario).resolve()) if cfg.scenario else "",
            "wait_for_subscribers": 1 + extra,
        },
        "ik_service": {},
        "controller": {"use_sim_time": lockstep, "wait_for_subscribers": 1 + extra},
        # Real time: the path starts a second after the plan, once the controller has asked the
        # drive bridge to enable and the brakes are released (lockstep starts enabled at tick 0).
        # The plan's readers: the controller and the fault injector [+ recorder] (the plan is
        # published, and a real-time start fixed, only once they are matched).
        "trajectory_generator": {"use_sim_time": lockstep, "wait_for_subscribers": 2 + extra,
                                 **({} if lockstep else {"start_delay": REALTIME_START_DELAY})},
    }
    if cfg.controller:
        per_node["controller"]["controller_type"] = cfg.controller
    emulator = None
    if cfg.drives in ("can", "cell"):
        per_node["plant"]["backend"] = "can"
    if cfg.drives == "can":
        link = {"can.interface": "udp_multicast", "can.emulated": True,
                "can.channel": cfg.can_channel or f"239.74.163.2:{43200 + os.getpid() % 2000}"}
        per_node["plant"].update(link)
        emulator = NodeSpec("cell_emulator", {"clock_mode": cfg.mode, "inject": list(cfg.can_inject), **link},
                            files, ns)
    elif cfg.drives != "sim":
        raise ValueError(f"drives must be sim, can or cell, got {cfg.drives!r}")
    if cfg.duration is not None:
        per_node["trajectory_generator"]["circle.duration"] = float(cfg.duration)
    specs = []
    if recording:
        specs.append(NodeSpec("recorder", {
            "use_sim_time": lockstep, "bag_path": str(Path(cfg.bag).resolve()),
            "metadata": json.dumps(cfg.metadata, sort_keys=True),
        }, namespace=ns))
    for name in GRAPH_NODES:
        specs.append(NodeSpec(name, per_node[name], list(files), ns))
    if emulator is not None:  # after the graph: it stops after the plant (the bridge waits for it at start)
        specs.append(emulator)
    return specs
