"""Fault scenarios: config/scenarios/*.yaml, in the standard `fault_injector: ros__parameters:` form.

    fault_injector:
      ros__parameters:
        scenario:
          name: case3_efficiency_loss
          description: "..."
          initial: {payload_mass: 0.0}      # fault fields at the start (others nominal)
          events:                            # parallel lists: at time[k] set field[k] = value[k]
            time: [10.0, 15.0]               # s after the reference trajectory's start
            field: [alpha_1, alpha_3]
            value: [0.85, 0.8]

Fields are par4_msgs_py.wiring.FAULT_FIELDS (without "stamp"). Times count from the start of the
reference trajectory (its header stamp), so a scenario means the same thing in lockstep and in real
time. A malformed file is refused with its path, line and reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from par4_control.config import ConfigError
from par4_msgs_py.wiring import FAULT_FIELDS

SETTABLE = FAULT_FIELDS[1:]
NOMINAL: dict[str, float] = {
    name: (1.0 if name.startswith("alpha_") or name.endswith("_scale") else 0.0) for name in SETTABLE
}
RANGES: dict[str, tuple[float, float]] = {
    **{f"alpha_{i}": (1e-3, 1.0) for i in range(1, 5)},
    "payload_mass": (0.0, 10.0),
    "force_x": (-500.0, 500.0), "force_y": (-500.0, 500.0), "force_z": (-500.0, 500.0),
    "torque_z": (-50.0, 50.0),
    "mass_scale": (0.1, 10.0), "friction_scale": (0.0, 10.0),
    "sensor_noise_std": (0.0, 0.1), "encoder_dropout": (0.0, 1.0),
    "command_delay_steps": (0.0, 20.0),
}


class ScenarioError(ConfigError):
    """`path:line: reason`."""


@dataclass(frozen=True)
class Event:
    time: float
    field: str
    value: float


@dataclass
class Scenario:
    name: str = "nominal"
    description: str = "no faults"
    initial: dict[str, float] = field(default_factory=lambda: dict(NOMINAL))
    events: list[Event] = field(default_factory=list)

    def state_at(self, t: float) -> dict[str, float]:
        """Fault fields in force `t` seconds after the trajectory start."""
        state = dict(self.initial)
        for ev in self.events:
            if ev.time <= t:
                state[ev.field] = ev.value
        return state

    def change_times(self) -> list[float]:
        return sorted({ev.time for ev in self.events})


def _line(node: yaml.Node | None) -> int:
    return node.start_mark.line + 1 if node is not None else 1


def _child(node: yaml.Node | None, key: str) -> yaml.Node | None:
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            if k.value == key:
                return v
    return None


def load(path: str | Path) -> Scenario:
    """Parse and validate a scenario file; ScenarioError names file, line and reason."""
    path = Path(path)
    where = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{where}:1: cannot read scenario: {exc.strerror}") from exc
    try:
        root = yaml.compose(text)
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else 1
        raise ScenarioError(f"{where}:{line}: not valid YAML: {getattr(exc, 'problem', exc)}") from exc

    def fail(node: yaml.Node | None, reason: str) -> ScenarioError:
        return ScenarioError(f"{where}:{_line(node)}: {reason}")

    body_node = _child(_child(_child(root, "fault_injector"), "ros__parameters"), "scenario")
    try:
        body = doc["fault_injector"]["ros__parameters"]["scenario"]
    except (KeyError, TypeError) as exc:
        raise fail(root, "expected fault_injector: ros__parameters: scenario: {...}") from exc
    if not isinstance(body, dict):
        raise fail(body_node, "scenario must be a mapping")
    unknown = set(body) - {"name", "description", "initial", "events"}
    if unknown:
        raise fail(_child(body_node, sorted(unknown)[0]), f"unknown key {sorted(unknown)[0]!r}")
    scen = Scenario(name=str(body.get("name", path.stem)), description=str(body.get("description", "")))
    init_node = _child(body_node, "initial")
    for key, value in (body.get("initial") or {}).items():
        scen.initial[key] = _check(key, value, lambda r, k=key: fail(_child(init_node, k) or init_node, r))
    ev = body.get("events") or {}
    ev_node = _child(body_node, "events")
    if ev:
        if not isinstance(ev, dict) or set(ev) != {"time", "field", "value"}:
            raise fail(ev_node, "events must have exactly the lists time, field and value")
        times, fields, values = ev["time"], ev["field"], ev["value"]
        if not all(isinstance(x, list) for x in (times, fields, values)):
            raise fail(ev_node, "events.time, events.field and events.value must be lists")
        if not len(times) == len(fields) == len(values):
            raise fail(ev_node, f"events lists differ in length ({len(times)}, {len(fields)}, {len(values)})")
        for k, (t, f, v) in enumerate(zip(times, fields, values, strict=True)):
            item = _child(ev_node, "time").value[k]
            if not isinstance(t, int | float) or not np.isfinite(t) or t < 0:
                raise fail(item, f"events.time[{k}] must be a finite time >= 0 s, got {t!r}")
            value = _check(str(f), v, lambda r, k=k: fail(_child(ev_node, "value").value[k], f"events[{k}]: {r}"))
            scen.events.append(Event(float(t), str(f), value))
        scen.events.sort(key=lambda e: e.time)
    return scen


def _check(key: str, value: Any, fail) -> float:
    if key not in RANGES:
        raise fail(f"unknown fault field {key!r} (one of {', '.join(SETTABLE)})")
    if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
        raise fail(f"{key} must be a finite number, got {value!r}")
    lo, hi = RANGES[key]
    if not lo <= value <= hi:
        raise fail(f"{key} = {value} outside [{lo}, {hi}]")
    if key == "command_delay_steps" and float(value) != int(value):
        raise fail("command_delay_steps must be a whole number of periods")
    return float(value)
