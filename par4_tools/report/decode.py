"""Bags -> the messages the report needs, decoded per topic (no alignment, no measures)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from par4_msgs_py.wiring import CONTROLLER_STATE_LAYOUT, FAULT_FIELDS

from .. import bag, timing
from .fixed import TOPIC, Plan, read_fixed, read_plan

PLANS = {TOPIC["reference"], TOPIC["task_reference"]}
READ_TOPICS = [TOPIC[k] for k in ("controller_state", "joint_states", "platform_pose", "task_reference",
                                  "reference", "fault_state", "parameter_events")]
TIMING_ONLY = [t for t in timing.TOPICS_NEEDED if t not in READ_TOPICS]  # read, not decoded here


def is_bag(path: Path) -> bool:
    return path.is_dir() and ((path / "metadata.yaml").exists() or any(path.glob("*.mcap")))


def expand_bags(paths: Iterable[str | Path]) -> list[Path]:
    """Bag folders as given, or the bag folders found below a folder that is not one itself."""
    out: list[Path] = []
    for p in map(Path, paths):
        if is_bag(p) or p.suffix == ".mcap":
            out.append(p)
        elif p.is_dir():
            out.extend(sorted(d for d in p.rglob("*") if is_bag(d)))
        else:
            raise bag.BagError(f"{p}: not a bag")
    return out


def read_messages(path: Path) -> tuple[dict[str, str], list[bag.RawMessage], list[str]]:
    """custom_data and the messages the report needs; a killed bag through recover()."""
    warnings: list[str] = []
    wanted = READ_TOPICS + TIMING_ONLY
    damage = bag.needs_repair(path)
    if damage is None:
        custom = bag.read_info(path).custom_data
        msgs = bag.read_raw(path, _in_cell(wanted, custom))
    else:
        custom = {str(k): str(v) for k, v in bag.sidecar(path).get("custom_data", {}).items()}
        real = set(_in_cell(wanted, custom))
        msgs = sorted((m for m in bag.recover(path) if m.topic in real), key=lambda m: m.log_time_ns)
        warnings.append(f"bag was not closed ({damage}): read its complete chunks only, as "
                        f"`par4 bag repair {path}` would keep them")
    # A namespaced cell's bag holds its real names (/cell2/par4/...): read under the default's.
    return custom, list(bag.as_default_cell(msgs, custom)), warnings


def _in_cell(topics: list[str], custom: dict[str, str]) -> list[str]:
    """The names the bag's cell used for these default-cell topic names."""
    real = {default: name for name, default in bag.cell_topics(custom).items()}
    return [real.get(t, t) for t in topics]


def header_seconds(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def plan_of(msg) -> Plan:
    """fixed.read_plan's Plan from a deserialised trajectory_msgs/JointTrajectory (any point width)."""
    return Plan(header_seconds(msg.header), list(msg.joint_names),
                np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points]),
                np.array([list(p.positions) for p in msg.points]))


def _param_value(v) -> str:
    """rcl_interfaces/ParameterValue -> text, by its type code (1 bool ... 9 string[])."""
    fields = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value",
              5: "byte_array_value", 6: "bool_array_value", 7: "integer_array_value",
              8: "double_array_value", 9: "string_array_value"}
    name = fields.get(int(v.type))
    if name is None:
        return "unset"
    value = getattr(v, name)
    if isinstance(value, np.ndarray) or isinstance(value, list):
        return "[" + ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in list(value)) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


@dataclass
class Decoded:
    """What a bag says, per topic, in bag order (log times in ns where the alignment needs them)."""

    cs_rows: list[np.ndarray] = field(default_factory=list)  # controller states (signal x joint)
    cs_log: list[int] = field(default_factory=list)
    js_raw: list[bag.RawMessage] = field(default_factory=list)  # decoded only without controller_state
    pose: list[tuple[float, float, float]] = field(default_factory=list)  # (stamp s, x, y)
    task: Plan | None = None  # the latest task reference
    refs: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)  # (start, times, positions)
    plans: list[tuple[float, float]] = field(default_factory=list)  # task references' [start, end]
    faults: list[tuple[int, np.ndarray]] = field(default_factory=list)
    params: list[tuple[int, float, list[tuple[str, str]]]] = field(default_factory=list)


def _controller_state(d: Decoded, m: bag.RawMessage, msg) -> None:
    data = msg if isinstance(msg, np.ndarray) else np.asarray(msg.data, float)
    if data.size == CONTROLLER_STATE_LAYOUT.size:
        d.cs_rows.append(data.reshape(CONTROLLER_STATE_LAYOUT.shape))
        d.cs_log.append(m.log_time_ns)


def _platform_pose(d: Decoded, m: bag.RawMessage, msg) -> None:
    d.pose.append(msg if isinstance(msg, tuple)
                  else (header_seconds(msg.header), msg.pose.position.x, msg.pose.position.y))


def _task_reference(d: Decoded, m: bag.RawMessage, msg) -> None:
    plan = msg if isinstance(msg, Plan) else plan_of(msg)
    d.task = plan
    if plan.t.size:
        # The path's window: from the stamp (the path's start; a lead-in's points lie before it, at
        # negative time_from_start, and are not measured) to the last point.
        first, last = float(plan.t[0]), float(plan.t[-1])
        d.plans.append((plan.stamp + max(first, 0.0), plan.stamp + last))


def _reference(d: Decoded, m: bag.RawMessage, msg) -> None:
    plan = msg if isinstance(msg, Plan) else plan_of(msg)
    if plan.t.size:
        d.refs.append((plan.stamp, plan.t, plan.positions))


def _fault_state(d: Decoded, m: bag.RawMessage, msg) -> None:
    if msg.data.size == len(FAULT_FIELDS):
        d.faults.append((m.log_time_ns, np.asarray(msg.data, float)))


def _parameter_events(d: Decoded, m: bag.RawMessage, msg) -> None:
    if len(msg.changed_parameters):
        changes = [(p.name, _param_value(p.value)) for p in msg.changed_parameters]
        d.params.append((m.log_time_ns, msg.stamp.sec + msg.stamp.nanosec * 1e-9, changes))


DECODERS: dict[str, Callable[[Decoded, bag.RawMessage, Any], None]] = {
    TOPIC["controller_state"]: _controller_state,
    TOPIC["platform_pose"]: _platform_pose,
    TOPIC["task_reference"]: _task_reference,
    TOPIC["reference"]: _reference,
    TOPIC["fault_state"]: _fault_state,
    TOPIC["parameter_events"]: _parameter_events,
}


def decode(msgs: Iterable[bag.RawMessage], warnings: list[str]) -> Decoded:
    """Every message through its topic's decoder; an undecodable one is skipped with a warning."""
    d = Decoded()
    for m in msgs:
        if m.topic == TOPIC["joint_states"]:
            d.js_raw.append(m)  # decoded only when there is no controller_state (it is slow to decode)
            continue
        decoder = DECODERS.get(m.topic)
        if decoder is None:  # read for the timing analysis only
            continue
        # The hot streams' own layout and plans: no message objects (5x cheaper).
        msg = read_plan(m) if m.topic in PLANS else read_fixed(m)
        try:
            if msg is None:
                msg = bag.deserialize(m.data, m.msgtype)
        except Exception as exc:  # one bad sample must not hide the run
            warnings.append(f"{m.topic}: undecodable sample skipped ({exc})")
            continue
        decoder(d, m, msg)
    return d
