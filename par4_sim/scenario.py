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

Fields are par4_msgs_py.wiring.FAULT_SPEC's, each value checked by par4_sim.faults.field_error (the
one validation of the fault state, the plant's). Times count from the start of the reference
trajectory (its header stamp), so a scenario means the same thing in lockstep and in real time. A
malformed file is refused with its path, line and reason. Scenario.schedule is the one schedule
builder: what the fault injector publishes and what the offline simulator applies.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from par4_control.config import ConfigError

from .faults import NOMINAL, FaultState, field_error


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
    initial: FaultState = NOMINAL
    events: list[Event] = field(default_factory=list)

    def state_at(self, t: float) -> FaultState:
        """Fault state in force `t` seconds after the trajectory start."""
        changes = {ev.field: ev.value for ev in self.events if ev.time <= t}  # events are sorted by time
        return self.initial.replace(**changes) if changes else self.initial

    def change_times(self) -> list[float]:
        return sorted({ev.time for ev in self.events})

    def in_force(self, t: float) -> tuple[float | None, FaultState]:
        """(the change time `t` falls after, None before the first; the state in force), t from the start."""
        due = [c for c in self.change_times() if c <= t]
        return (due[-1] if due else None), self.state_at(t)

    def schedule(self, t0: float) -> list[tuple[float, FaultState]]:
        """(stamp, state) pairs: the initial state from 0, then each change from t0 + its time
        (t0: the trajectory start on the clock the stamps count). The fault injector publishes
        exactly these; the offline simulator applies them."""
        return [(0.0, self.initial)] + [(t0 + t, self.state_at(t)) for t in self.change_times()]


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
    initial = body.get("initial") or {}
    if not isinstance(initial, dict):
        raise fail(init_node, "initial must be a mapping of fault fields to values")
    for key, value in initial.items():
        _check(key, value, lambda r, k=key: fail(_child(init_node, k) or init_node, r))
    scen.initial = FaultState(**{str(k): v for k, v in initial.items()})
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
    why = field_error(key, value)
    if why:
        raise fail(why)
    return float(value)
