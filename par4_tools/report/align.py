"""Decoded messages -> one run's time series on the controller's tick axis, events placed on it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from par4_msgs_py.convert import joint_arrays
from par4_msgs_py.wiring import CONTROLLER_STATE_ROWS, FAULT_FIELDS, N_JOINTS

from .. import bag
from .decode import Decoded, header_seconds
from .model import Event, RunData

ROW = {name: i for i, name in enumerate(CONTROLLER_STATE_ROWS)}


def _reference_q_d(refs: list[tuple[float, np.ndarray, np.ndarray]], t: np.ndarray) -> np.ndarray:
    """q_d at times t from the joint reference plans (start, times, positions), latest plan wins."""
    out = np.full((t.size, N_JOINTS), np.nan)
    for start, times, pos in sorted(refs, key=lambda r: r[0]):
        inside = (t >= start + times[0]) & (t <= start + times[-1])
        for j in range(min(N_JOINTS, pos.shape[1])):
            out[inside, j] = np.interp(t[inside] - start, times, pos[:, j])
    return out


def _joint_states(raw: list[bag.RawMessage]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, q, effort) from joint states, in JOINT_NAMES order (convert.joint_arrays)."""
    t, q, tau = [], [], []
    for m in raw:
        msg = bag.deserialize(m.data, m.msgtype)
        pos, _, eff = joint_arrays(msg)
        t.append(header_seconds(msg.header))
        q.append(pos)
        tau.append(eff)
    return np.asarray(t), np.stack(q), np.stack(tau)


def align(dec: Decoded, warnings: list[str]) -> RunData:
    """The run's series: q_d, q, tau from the controller state (else joint states and the joint
    reference), the XY paths, events, the plan's window; time from the trajectory's start."""
    d = RunData()
    if dec.cs_rows:
        arr = np.stack(dec.cs_rows)
        d.t, d.codes = arr[:, ROW["stamp"], 0], arr[:, ROW["stamp"], 2]
        d.q_d, d.q, d.tau = arr[:, ROW["q_d"]], arr[:, ROW["q"]], arr[:, ROW["tau"]]
        log = np.asarray(dec.cs_log, float)
    elif dec.js_raw:
        warnings.append("no controller_state: q from joint_states, q_d from /par4/reference")
        d.t, d.q, d.tau = _joint_states(dec.js_raw)
        d.q_d = _reference_q_d(dec.refs, d.t)
        d.codes = np.full(d.t.size, np.nan)
        log = np.full(d.t.size, np.nan)
    else:
        log = np.zeros(0)
    if dec.pose:
        pose = np.asarray(dec.pose, float)
        d.path_t, d.path_xy = pose[:, 0], pose[:, 1:]
    task = dec.task
    if task is not None and task.t.size:
        names = list(task.names)
        ix = [names.index(c) if c in names else k for k, c in enumerate(("x", "y"))]
        d.ref_xy = task.positions[:, ix]
    d.events = _events(dec.faults, dec.params, log, d.t)
    if dec.plans:
        d.window = (min(p[0] for p in dec.plans), max(p[1] for p in dec.plans))
    # Time axis from the trajectory's start (0 in lockstep already), not the epoch of a real-time run.
    origin = d.window[0] if d.window is not None else (float(d.t[0]) if d.t.size else 0.0)
    if origin:
        d.t, d.path_t = d.t - origin, d.path_t - origin
        d.events = [replace(e, t=e.t - origin) for e in d.events]
        d.window = (d.window[0] - origin, d.window[1] - origin) if d.window is not None else None
    return d


def _events(faults, params, log: np.ndarray, t: np.ndarray) -> list[Event]:
    """Fault and parameter changes on the tick time axis: by their own stamp (same clock as the
    ticks: sim time in lockstep, system time in real time); a parameter event whose stamp is off
    that axis (a node on another clock) through its log time."""
    ok = np.isfinite(log)
    order = np.argsort(log[ok], kind="stable")
    lo, hi = (float(t.min()) - 1.0, float(t.max()) + 1.0) if t.size else (np.inf, -np.inf)

    def when(log_ns: int, stamp: float) -> float:
        if lo <= stamp <= hi:
            return stamp
        if ok.sum() >= 2:
            return float(np.interp(log_ns, log[ok][order], t[ok][order]))
        return log_ns * 1e-9

    out: list[Event] = []
    # A fault state's stamp is the time from which it is in force: the injector announces its whole
    # schedule up front and re-publishes the state in force. One state per stamp, in stamp order;
    # an event where the values change, if it falls within the run.
    by_stamp: dict[float, tuple[int, np.ndarray]] = {}
    for log_ns, vals in faults:
        by_stamp.setdefault(float(vals[0]), (log_ns, vals))
    prev: np.ndarray | None = None
    for stamp in sorted(by_stamp):
        _, vals = by_stamp[stamp]
        changed = [k for k in range(1, len(FAULT_FIELDS)) if prev is not None and vals[k] != prev[k]]
        prev = vals
        # The stamp is on the injector's (= the controller's) clock; a change scheduled past the
        # end of the run is not an event of it.
        if changed and (not t.size or float(t.min()) - 1.0 <= stamp <= float(t.max())):
            label = ", ".join(f"{FAULT_FIELDS[k]}={vals[k]:g}" for k in changed)
            out.append(Event(stamp, label, "fault"))
    for log_ns, stamp, changes in params:
        out.append(Event(when(log_ns, stamp), ", ".join(f"{n}: {v}" for n, v in changes), "parameter"))
    return sorted(out, key=lambda e: e.t)
