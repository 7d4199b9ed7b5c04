"""The graph's wiring, in one place: names, types, QoS, rates, units and array layouts.

Every node, the recorder, the report and the README's interface table read these facts from here
and nowhere else. This module is plain data (no rclpy import) so that the pure core and the tests can
use it; `par4_msgs_py.qos` and `par4_msgs_py.convert` turn it into rclpy objects and messages.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

PACKAGE = "par4"
# Names: `name` below is the default cell's absolute name (/par4/joint_states: what tools, bags and
# the README show); nodes use `relative` (par4/joint_states, ROS conventions), resolved in their
# namespace. The default cell's nodes live in CELL_NAMESPACE (the root, as ever: /plant,
# /controller, so params sections and `ros2 param` are unchanged); `-r __ns:=/cell2` moves the whole
# cell to /cell2/plant, /cell2/par4/joint_states. /clock, /diagnostics and /parameter_events are
# global; a namespaced cell reads and publishes its own clock through CELL_REMAPS.
CELL_NAMESPACE = "/"
INTERFACE = "par4"
NAMESPACE = "/" + INTERFACE  # where the default cell's interface resolves

# Actuated joints, in the paper's order (arm i at alpha_i = (2i - 1) pi / 4).
JOINT_NAMES: tuple[str, ...] = ("joint_1", "joint_2", "joint_3", "joint_4")
N_JOINTS = len(JOINT_NAMES)
# Platform coordinates of the control point P, and the adjacent joint pairs of eq. 11.
POSE_NAMES: tuple[str, ...] = ("x", "y", "z", "theta")
BASE_FRAME = "par4_base"  # frame_id of the platform poses (REP 103: x forward, z up)
SYNC_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (2, 3), (3, 0))

# Executables (console scripts); the same names serve `ros2 run par4 <exe>` and `par4 node <exe>`.
EXECUTABLES: dict[str, str] = {
    "trajectory_generator": "par4_control.nodes.trajectory_node:main",
    "ik_service": "par4_control.nodes.ik_node:main",
    "controller": "par4_control.nodes.controller_node:main",
    "fault_injector": "par4_sim.nodes.fault_node:main",
    "plant": "par4_sim.nodes.plant_node:main",
    "recorder": "par4_tools.recorder_node:main",
    # The emulated cell (two boards, four drives, the robot) on a CAN bus; no ROS node: `par4
    # launch --drives can` starts it beside the plant's can backend.
    "cell_emulator": "par4_can.emulator:main",
}
# The node classes that may share a process (`par4 compose`, `par4 launch --compose`): all but the
# recorder, which runs its own loop. The trajectory generator ends its process when its path is
# done, and the nodes composed with it stop with it, torque off first (runtime.end_spin).
NODE_CLASSES: dict[str, str] = {
    "plant": "par4_sim.nodes.plant_node:PlantNode",
    "fault_injector": "par4_sim.nodes.fault_node:FaultInjector",
    "ik_service": "par4_control.nodes.ik_node:IkService",
    "controller": "par4_control.nodes.controller_node:ControllerNode",
    "trajectory_generator": "par4_control.nodes.trajectory_node:TrajectoryGenerator",
}
# Drive backends of the plant node beyond the built-in simulator, as "module:class" (resolved at
# start, like EXECUTABLES): the node, in par4_sim, must not import the layer above it (par4_can).
DRIVE_BACKENDS: dict[str, str] = {"can": "par4_can.backend:CanBackend"}
# The five nodes of the control graph, in start order (the recorder joins when a bag is asked for).
GRAPH_NODES: tuple[str, ...] = ("plant", "fault_injector", "ik_service", "controller", "trajectory_generator")


@dataclass(frozen=True)
class QoS:
    """A QoS profile as data: reliability, durability, history depth."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def describe(self) -> str:
        return (
            f"{'reliable' if self.reliable else 'best effort'}, "
            f"{'transient local' if self.transient_local else 'volatile'}, depth {self.depth}"
        )


# Streams keep 1000 samples (5 s at 200 Hz) at writer and reader so that a recorder that falls
# briefly behind loses nothing; lockstep start-up waits for subscribers instead of relying on history.
STREAM = QoS(reliable=True, transient_local=False, depth=1000)
LATCHED = QoS(reliable=True, transient_local=True, depth=1)
# Fault states are published ahead of their effective time (field "stamp"), so a late joiner must
# get every pending one: keep the scenario's whole schedule.
SCHEDULE = QoS(reliable=True, transient_local=True, depth=100)
CLOCK = QoS(reliable=True, transient_local=False, depth=1000)  # as deep as a stream: the bag holds every tick
# A node's own clock reader (rclpy's TimeSource, and par4's shared one, runtime.share_sim_clock):
# only the newest time matters.
CLOCK_READER = QoS(reliable=False, transient_local=False, depth=1)
# The controller's reader of joint states: the newest sample only, so a stall is followed by one
# answer to the present, never by a burst through a backlog (reliable: lockstep answers every state).
LATEST = QoS(reliable=True, transient_local=False, depth=1)


@dataclass(frozen=True)
class Layout:
    """Layout of a Float64MultiArray: labelled dimensions, outermost first."""

    dims: tuple[tuple[str, int], ...]
    # Names of the rows of the outermost dimension, when they are signals rather than an index.
    rows: tuple[str, ...] = ()

    @cached_property  # asked on every message of the 200 Hz loop
    def shape(self) -> tuple[int, ...]:
        return tuple(size for _, size in self.dims)

    @cached_property
    def size(self) -> int:
        n = 1
        for s in self.shape:
            n *= s
        return n

    @cached_property
    def dimensions(self) -> tuple[tuple[str, int, int], ...]:
        """(label, size, stride) per dimension, outermost first, row-major: what a
        std_msgs/MultiArrayDimension of this layout carries."""
        out, stride = [], self.size
        for label, size in self.dims:
            out.append((label, size, stride))
            stride //= size
        return tuple(out)


@dataclass(frozen=True)
class Topic:
    name: str
    type: str  # ROS interface name, e.g. sensor_msgs/msg/JointState
    qos: QoS
    rate: str  # human-readable: "200 Hz", "on change + 2 Hz"
    units: str
    publisher: str
    subscribers: tuple[str, ...]
    layout: Layout | None = None
    # Where a message says which sim time it belongs to, for a lockstep bag's log time: "header"
    # (a leading builtin_interfaces/Time, header.stamp, on the sim clock), "row0" (the first
    # value of the data: the controller state's tick time), or "clock" (none: the latest /clock
    # sent before it).
    sim_time: str = "clock"

    @property
    def relative(self) -> str:
        return relative_name(self.name)

    @property
    def module_class(self) -> tuple[str, str]:
        pkg, _, cls = self.type.split("/")
        return f"{pkg}.msg", cls


@dataclass(frozen=True)
class Service:
    name: str
    type: str
    server: str
    clients: tuple[str, ...]
    units: str

    @property
    def relative(self) -> str:
        return relative_name(self.name)


def relative_name(name: str) -> str:
    """What a node asks for: the cell's own names relative to its namespace (par4/joint_states),
    the global ones (/clock, /diagnostics, /parameter_events) as they are."""
    return name[1:] if name.startswith(NAMESPACE + "/") else name


COMMAND_LAYOUT = Layout(dims=(("joint", N_JOINTS),))

# Controller state: one row per signal, one column per joint. Row "stamp" holds
# [tick time (s), tick index, controller code (CONTROLLER_CODES), 0].
CONTROLLER_STATE_ROWS: tuple[str, ...] = (
    "stamp", "q_d", "q", "e", "e_s", "E", "E_dot", "N_hat", "u", "tau",
)
CONTROLLER_STATE_LAYOUT = Layout(
    dims=(("signal", len(CONTROLLER_STATE_ROWS)), ("joint", N_JOINTS)), rows=CONTROLLER_STATE_ROWS
)
CONTROLLER_TYPES: tuple[str, ...] = ("pd", "spd", "spd_tde")
CONTROLLER_CODES = {name: float(i) for i, name in enumerate(CONTROLLER_TYPES)}

# Fault state: the disturbances the plant must apply, as one vector of named fields. Each field is
# stated here once (name, unit, nominal value, valid range); par4_sim.faults.FaultState is built
# from this table and holds the one validation every source of a fault state goes through (a
# scenario file, a fault_state message, the offline simulator). Adding a field: a row here, its
# effect in the plant (par4_sim.drives), its tests.
MAX_FAULT_DELAY_STEPS = 100  # periods: the simulated drive keeps this much command history


@dataclass(frozen=True)
class FaultField:
    """One field of the fault state: the range is what the plant can apply (see par4_sim.faults)."""

    name: str
    unit: str
    nominal: float
    lo: float  # lower end, included unless lo_open
    hi: float  # upper end, included; inf = any finite value
    doc: str
    lo_open: bool = False
    whole: bool = False  # a whole number
    group: str = ""  # the vector (4 entries) it belongs to in FaultState: alpha, force

    def describe_range(self) -> str:
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi == float('inf') else ']'}"


INF = float("inf")
FAULT_SPEC: tuple[FaultField, ...] = (
    *(FaultField(f"alpha_{i}", "-", 1.0, 0.0, 1.0, "motor efficiency (eq. 9), 1 = healthy; 0 would be no "
                 "motor at all, a drive failure rather than a loss of efficiency", lo_open=True, group="alpha")
      for i in range(1, N_JOINTS + 1)),
    FaultField("payload_mass", "kg", 0.0, 0.0, INF, "on the platform, shared by its two bars"),
    *(FaultField(name, unit, 0.0, -INF, INF, "external wrench on the platform at P (+fz pushes up); any "
                 "finite value: the end stops keep the chain closable, beyond them the plant stops", group="force")
      for name, unit in (("force_x", "N"), ("force_y", "N"), ("force_z", "N"), ("torque_z", "N·m"))),
    FaultField("mass_scale", "-", 1.0, 0.0, INF, "modelling error: true link masses / nominal (0 would make M "
               "singular)", lo_open=True),
    FaultField("friction_scale", "-", 1.0, 0.0, INF, "modelling error: true friction / nominal"),
    FaultField("sensor_noise_std", "rad", 0.0, 0.0, INF, "white noise on the reported joint positions"),
    FaultField("encoder_dropout", "-", 0.0, 0.0, 1.0, "probability per sample that a joint repeats its last "
               "reading"),
    FaultField("command_delay_steps", "periods", 0.0, 0.0, float(MAX_FAULT_DELAY_STEPS),
               "extra periods between command and torque (the drive's command history bounds it)", whole=True),
)
# "stamp" first: s, node-clock time from which this state is in force.
FAULT_FIELDS: tuple[str, ...] = ("stamp", *(f.name for f in FAULT_SPEC))
FAULT_LAYOUT = Layout(dims=(("field", len(FAULT_FIELDS)),), rows=FAULT_FIELDS)

TOPICS: dict[str, Topic] = {
    "clock": Topic(
        "/clock", "rosgraph_msgs/msg/Clock", CLOCK, "200 Hz (lockstep)", "s",
        "plant", ("all nodes (use_sim_time)",),
    ),
    "joint_states": Topic(
        f"{NAMESPACE}/joint_states", "sensor_msgs/msg/JointState", STREAM, "200 Hz",
        "position rad, velocity rad/s, effort N·m (drive output: the command after saturation, DAC, "
        "delay and torque-off; before efficiency loss)",
        "plant", ("controller", "recorder"), sim_time="header",
    ),
    "platform_pose": Topic(
        f"{NAMESPACE}/platform_pose", "geometry_msgs/msg/PoseStamped", STREAM, "200 Hz",
        "m; orientation = yaw theta about z", "plant", ("trajectory_generator", "recorder"), sim_time="header",
    ),
    "reference": Topic(
        f"{NAMESPACE}/reference", "trajectory_msgs/msg/JointTrajectory", LATCHED,
        "once per plan (5 ms samples)",
        "rad, rad/s, rad/s²; header.stamp = the path's start time (lead-in points: negative time_from_start)",
        "trajectory_generator", ("controller", "recorder"), sim_time="header",
    ),
    "task_reference": Topic(
        f"{NAMESPACE}/task_reference", "trajectory_msgs/msg/JointTrajectory", LATCHED,
        "once per plan (5 ms samples)", "x, y, z in m, theta in rad (and rates)",
        "trajectory_generator", ("recorder",), sim_time="header",
    ),
    "torque_command": Topic(
        f"{NAMESPACE}/torque_command", "std_msgs/msg/Float64MultiArray", STREAM, "200 Hz",
        "N·m at the joint", "controller", ("plant", "recorder"), COMMAND_LAYOUT,
    ),
    "controller_state": Topic(
        f"{NAMESPACE}/controller_state", "std_msgs/msg/Float64MultiArray", STREAM, "200 Hz",
        "rad, rad/s; N_hat, tau in N·m; u in rad/s²", "controller", ("recorder",),
        CONTROLLER_STATE_LAYOUT, sim_time="row0",
    ),
    "fault_state": Topic(
        f"{NAMESPACE}/fault_state", "std_msgs/msg/Float64MultiArray", SCHEDULE,
        "each change ahead of time + periodic",
        "stamp = effective sim time (s); see FAULT_FIELDS", "fault_injector", ("plant", "recorder"),
        FAULT_LAYOUT,
    ),
    "drive_enabled": Topic(
        f"{NAMESPACE}/drive_enabled", "std_msgs/msg/Bool", LATCHED, "on change",
        "true = enabled (brakes released, commands applied); false = torque off, brakes on",
        "plant", ("controller", "recorder"),
    ),
    "diagnostics": Topic(
        "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", STREAM, "1 Hz + on every safety change", "-",
        "plant, controller", ("recorder",), sim_time="header",
    ),
    "parameter_events": Topic(
        "/parameter_events", "rcl_interfaces/msg/ParameterEvent", STREAM, "on change", "-",
        "every node", ("recorder",),  # stamped by each node's clock: wall time in some (ik_service)
    ),
}

SERVICES: dict[str, Service] = {
    "solve_ik": Service(
        f"{NAMESPACE}/solve_ik", "par4_msgs/srv/SolveIK", "ik_service", ("trajectory_generator",),
        "poses m / rad in, joints rad, rad/s, rad/s² out",
    ),
    # Servo enable / emergency stop at the drive bridge: false = torque off and brakes at once,
    # latched until true; true = release into control if a single fresh command stream exists.
    "enable": Service(
        f"{NAMESPACE}/enable", "std_srvs/srv/SetBool", "plant", ("operator",),
        "data: true = enable, false = e-stop (latched)",
    ),
    # The controller's automatic first enable (auto_enable): granted only while the drives have
    # never been enabled since the bridge started, so it can never undo an e-stop or a trip; only
    # the operator's `enable` true releases a latch.
    "start": Service(
        f"{NAMESPACE}/start", "std_srvs/srv/Trigger", "plant", ("controller (auto_enable)",),
        "first enable only; refused (message starts 'latched') once enabled or e-stopped before",
    ),
}
START_LATCHED = "latched"  # the start service's refusal that no retry can change (the operator's turn)

# Diagnostic status names (the `name` of a DiagnosticStatus on /diagnostics), per node.
DIAGNOSTIC_NAMES = {"plant": "par4/plant", "controller": "par4/controller"}

# Topics every run records (rosbag2), by wiring key.
RECORDED: tuple[str, ...] = tuple(TOPICS)

# What every node of a namespaced cell is started with (the recorder too): its sim time on its own
# <ns>/clock, so two lockstep cells on one domain never read each other's clock. The default cell
# keeps the global /clock.
CELL_REMAPS: tuple[tuple[str, str], ...] = (("/clock", "clock"),)
# Global topics every cell publishes on: a cell's recorder keeps only its own cell's messages of them
# (the diagnostic status names, the parameter events' node names), so its bag is that cell's alone.
SHARED: tuple[str, ...] = ("diagnostics", "parameter_events")
_NS_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def cell_namespace(name: str | None = None) -> str:
    """A cell's node namespace: 'cell2', '/cell2/' -> '/cell2'; None or '' -> the default ('/').
    ValueError for a name ROS would refuse."""
    tokens = [t for t in (name or "").strip().split("/") if t]
    bad = [t for t in tokens if not _NS_TOKEN.fullmatch(t)]
    if bad:
        raise ValueError(f"invalid namespace {name!r}: {bad[0]!r} is not a ROS name token")
    return "/" + "/".join(tokens)


def cell_remaps(namespace: str = CELL_NAMESPACE) -> tuple[tuple[str, str], ...]:
    """The remaps (from, to) every node of the cell in `namespace` needs (see CELL_REMAPS)."""
    return () if cell_namespace(namespace) == CELL_NAMESPACE else CELL_REMAPS


def resolve(name: str, namespace: str = CELL_NAMESPACE) -> str:
    """The absolute name a node of the cell in `namespace` uses for wiring name `name` (its remaps
    applied, as rcl applies them)."""
    ns = cell_namespace(namespace)
    name = dict(cell_remaps(ns)).get(name, name)
    return name if name.startswith("/") else ns.rstrip("/") + "/" + name


def topic_name(key: str, namespace: str = CELL_NAMESPACE) -> str:
    return resolve(TOPICS[key].relative, namespace)


def service_name(key: str, namespace: str = CELL_NAMESPACE) -> str:
    return resolve(SERVICES[key].relative, namespace)


def diagnostic_name(node: str, namespace: str = CELL_NAMESPACE) -> str:
    """The status name of `node` (plant, controller) of the cell in `namespace`: par4/plant in the
    default cell, cell2/par4/plant in /cell2."""
    return (cell_namespace(namespace).strip("/") + "/" + DIAGNOSTIC_NAMES[node]).lstrip("/")


def interface_table() -> str:
    """Markdown table of every topic and service; the README's copy is checked against it."""
    lines = [
        "| name | type | QoS | rate | units | from | to |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for t in TOPICS.values():
        layout = ""
        if t.layout is not None:
            layout = " [" + " × ".join(f"{label} {size}" for label, size in t.layout.dims) + "]"
        lines.append(
            f"| `{t.name}` | `{t.type}`{layout} | {t.qos.describe()} | {t.rate} | {t.units} | "
            f"{t.publisher} | {', '.join(t.subscribers)} |"
        )
    for s in SERVICES.values():
        lines.append(
            f"| `{s.name}` | `{s.type}` | service | on request | {s.units} | {', '.join(s.clients)} "
            f"| {s.server} |"
        )
    return "\n".join(lines)
