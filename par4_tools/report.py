"""`par4 report BAG... [--out DIR]`: the paper's tables and figures from recorded bags alone.

Per bag: tracking RMSE per joint and synchronous RMSE per adjacent pair (eq. 39, eq. 11-12) in
degrees, max errors, RMS torque and time in saturation, from /par4/controller_state (q_d, q, tau and
the tick time); /par4/platform_pose and /par4/task_reference give the XY path, /par4/fault_state
and /parameter_events the events marked on the time axis. Without controller_state (a bag of the
plant alone) q comes from /par4/joint_states and q_d from /par4/reference.

Bags group by custom_data "case" and "controller", else the folder name `<case>_<controller>`,
else "run". Outputs: DIR/report.md, DIR/metrics.csv (case,controller,metric,index,rmse_deg) and
DIR/figures/*.png. A bag killed before closing (it needs `par4 bag repair`) is read as repair would
make it, in memory (bag.recover: every complete chunk), and never modified; the report says so.

Real-time bags get a timing section (par4_tools.timing): control period, state -> command latency,
periods without a fresh command, watchdog trips, and a figure of the latency over time, all from
the send times the recorder keeps; for lockstep bags it says that it does not apply (sim time).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from par4_control import metrics as M
from par4_msgs_py.wiring import (
    CONTROLLER_STATE_LAYOUT,
    CONTROLLER_STATE_ROWS,
    CONTROLLER_TYPES,
    FAULT_FIELDS,
    JOINT_NAMES,
    N_JOINTS,
    SAMPLE_TIME,
    SYNC_PAIRS,
    TOPICS,
)

from . import bag, timing

TOPIC = {k: t.name for k, t in TOPICS.items()}
READ_TOPICS = [TOPIC[k] for k in ("controller_state", "joint_states", "platform_pose", "task_reference",
                                  "reference", "fault_state", "parameter_events")]
TIMING_ONLY = [t for t in timing.TOPICS_NEEDED if t not in READ_TOPICS]  # read, not decoded here
ROW = {name: i for i, name in enumerate(CONTROLLER_STATE_ROWS)}
STYLE = {"pd": ("black", "--"), "spd": ("blue", "--"), "spd_tde": ("red", "--")}
OTHER_COLOURS = ("green", "purple", "orange", "brown", "teal", "magenta")
NAMES = {"pd": "PD", "spd": "SPD", "spd_tde": "SPD-TDE"}


@dataclass(frozen=True)
class Event:
    t: float  # s on the run's time axis
    label: str  # "kp: [..]" or "alpha_1=0.85"
    kind: str  # "parameter" | "fault"


@dataclass
class RunData:
    """Time series of one run, on the controller's tick time axis (s)."""

    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_d: np.ndarray = field(default_factory=lambda: np.zeros((0, N_JOINTS)))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, N_JOINTS)))
    tau: np.ndarray = field(default_factory=lambda: np.zeros((0, N_JOINTS)))
    codes: np.ndarray = field(default_factory=lambda: np.zeros(0))
    path_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    ref_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    events: list[Event] = field(default_factory=list)
    # The planned trajectory's [start, end] (s): the metrics cover it, as the paper's 40 s circle.
    window: tuple[float, float] | None = None

    @property
    def e(self) -> np.ndarray:
        return M.tracking_errors(self.q_d, self.q)

    @property
    def e_s(self) -> np.ndarray:
        return M.sync_errors(self.e)


@dataclass
class RunMetrics:
    path: Path
    case: str
    controller: str
    custom_data: dict[str, str]
    data: RunData
    metrics: M.Metrics | None
    torque_limit: np.ndarray
    idle_ticks: int = 0  # ticks without a control law output (no state / reference yet)
    warnings: list[str] = field(default_factory=list)
    timing: timing.Timing | None = None

    @property
    def paper_case(self) -> int | None:
        return M.paper_case(self.case)

    @property
    def tracking_rmse_deg(self) -> np.ndarray:
        return np.degrees(self.metrics.tracking_rmse) if self.metrics else np.full(N_JOINTS, np.nan)

    @property
    def sync_rmse_deg(self) -> np.ndarray:
        return np.degrees(self.metrics.sync_rmse) if self.metrics else np.full(len(SYNC_PAIRS), np.nan)


# --- reading ---------------------------------------------------------------------------------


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


def _messages(path: Path) -> tuple[dict[str, str], list[bag.RawMessage], list[str]]:
    """custom_data and the messages the report needs; a killed bag through recover()."""
    warnings: list[str] = []
    wanted = READ_TOPICS + TIMING_ONLY
    damage = bag.needs_repair(path)
    if damage is None:
        custom = bag.read_info(path).custom_data
        msgs = list(bag.iter_raw(path, _in_cell(wanted, custom)))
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


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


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


def _reference_q_d(refs: list[tuple[float, np.ndarray, np.ndarray]], t: np.ndarray) -> np.ndarray:
    """q_d at times t from the joint reference plans (start, times, positions), latest plan wins."""
    out = np.full((t.size, N_JOINTS), np.nan)
    for start, times, pos in sorted(refs, key=lambda r: r[0]):
        inside = (t >= start + times[0]) & (t <= start + times[-1])
        for j in range(min(N_JOINTS, pos.shape[1])):
            out[inside, j] = np.interp(t[inside] - start, times, pos[:, j])
    return out


def _joint_states(raw: list[bag.RawMessage]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, q, effort) from joint states, in JOINT_NAMES order whatever order they list."""
    t, q, tau = [], [], []
    for m in raw:
        msg = bag.deserialize(m.data, m.msgtype)
        names = list(msg.name)
        order = [names.index(n) for n in JOINT_NAMES] if names else list(range(N_JOINTS))
        pos, eff = np.asarray(msg.position, float), np.asarray(msg.effort, float)
        t.append(_stamp(msg.header))
        q.append(pos[order] if pos.size >= N_JOINTS else np.full(N_JOINTS, np.nan))
        tau.append(eff[order] if eff.size >= N_JOINTS else np.full(N_JOINTS, np.nan))
    return np.asarray(t), np.stack(q), np.stack(tau)


def read_run(path: Path) -> RunData:
    return _read(path)[0]


def _read(path: Path) -> tuple[RunData, dict[str, str], list[str], timing.Timing]:
    custom, msgs, warnings = _messages(path)
    cs_rows, cs_log, js_raw, pose, task, refs = [], [], [], [], None, []
    plans: list[tuple[float, float]] = []
    faults: list[tuple[int, np.ndarray]] = []
    params: list[tuple[int, float, list[tuple[str, str]]]] = []
    for m in msgs:
        if m.topic in TIMING_ONLY:
            continue
        if m.topic == TOPIC["joint_states"]:
            js_raw.append(m)  # decoded only when there is no controller_state (it is slow to decode)
            continue
        try:
            msg = bag.deserialize(m.data, m.msgtype)
        except Exception as exc:  # one bad sample must not hide the run
            warnings.append(f"{m.topic}: undecodable sample skipped ({exc})")
            continue
        if m.topic == TOPIC["controller_state"]:
            if msg.data.size == CONTROLLER_STATE_LAYOUT.size:
                cs_rows.append(np.asarray(msg.data, float).reshape(CONTROLLER_STATE_LAYOUT.shape))
                cs_log.append(m.log_time_ns)
        elif m.topic == TOPIC["platform_pose"]:
            pose.append((msg.pose.position.x, msg.pose.position.y))
        elif m.topic == TOPIC["task_reference"]:
            task = msg
            if msg.points:
                ends = [msg.points[i].time_from_start for i in (0, -1)]
                plans.append(tuple(_stamp(msg.header) + d.sec + d.nanosec * 1e-9 for d in ends))
        elif m.topic == TOPIC["reference"] and msg.points:
            times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
            refs.append((_stamp(msg.header), times, np.array([list(p.positions) for p in msg.points])))
        elif m.topic == TOPIC["fault_state"] and msg.data.size == len(FAULT_FIELDS):
            faults.append((m.log_time_ns, np.asarray(msg.data, float)))
        elif m.topic == TOPIC["parameter_events"] and len(msg.changed_parameters):
            changes = [(p.name, _param_value(p.value)) for p in msg.changed_parameters]
            params.append((m.log_time_ns, msg.stamp.sec + msg.stamp.nanosec * 1e-9, changes))

    d = RunData()
    if cs_rows:
        arr = np.stack(cs_rows)
        d.t, d.codes = arr[:, ROW["stamp"], 0], arr[:, ROW["stamp"], 2]
        d.q_d, d.q, d.tau = arr[:, ROW["q_d"]], arr[:, ROW["q"]], arr[:, ROW["tau"]]
        log = np.asarray(cs_log, float)
    elif js_raw:
        warnings.append("no controller_state: q from joint_states, q_d from /par4/reference")
        d.t, d.q, d.tau = _joint_states(js_raw)
        d.q_d = _reference_q_d(refs, d.t)
        d.codes = np.full(d.t.size, np.nan)
        log = np.full(d.t.size, np.nan)
    else:
        log = np.zeros(0)
    if pose:
        d.path_xy = np.asarray(pose, float)
    if task is not None and task.points:
        names = list(task.joint_names)
        ix = [names.index(c) if c in names else k for k, c in enumerate(("x", "y"))]
        d.ref_xy = np.array([[p.positions[ix[0]], p.positions[ix[1]]] for p in task.points])
    d.events = _events(faults, params, log, d.t)
    if plans:
        d.window = (min(p[0] for p in plans), max(p[1] for p in plans))
    # Time axis from the trajectory's start (0 in lockstep already), not the epoch of a real-time run.
    origin = d.window[0] if d.window is not None else (float(d.t[0]) if d.t.size else 0.0)
    if origin:
        d.t = d.t - origin
        d.events = [replace(e, t=e.t - origin) for e in d.events]
        d.window = (d.window[0] - origin, d.window[1] - origin) if d.window is not None else None
    return d, custom, warnings, timing.analyse(msgs, custom)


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


def _split_name(name: str) -> tuple[str | None, str | None]:
    """'<case>_<controller>' -> (case, controller); the longest controller suffix wins."""
    for ctrl in sorted(CONTROLLER_TYPES, key=len, reverse=True):
        if name.endswith("_" + ctrl) and len(name) > len(ctrl) + 1:
            return name[: -len(ctrl) - 1], ctrl
    return None, None


def _torque_limit(custom: dict[str, str]) -> np.ndarray:
    if "torque_limit" in custom:
        return np.broadcast_to(np.asarray(json.loads(custom["torque_limit"]), float), (N_JOINTS,)).copy()
    try:
        from par4_control.config import load_node_params

        return np.asarray(load_node_params("controller")["torque_limit"], float)
    except Exception:
        return np.full(N_JOINTS, np.inf)


def analyse_bag(path: str | Path) -> RunMetrics:
    path = Path(path)
    data, custom, warnings, loop_timing = _read(path)
    folder_case, folder_ctrl = _split_name(path.name)
    case = custom.get("case") or folder_case or "run"
    controller = custom.get("controller") or folder_ctrl
    codes = np.unique(data.codes[np.isfinite(data.codes)]).astype(int)
    if not controller and codes.size == 1 and 0 <= codes[0] < len(CONTROLLER_TYPES):
        controller = CONTROLLER_TYPES[codes[0]]
    if codes.size > 1:
        warnings.append("controller changed during the run: " + ", ".join(
            CONTROLLER_TYPES[c] if 0 <= c < len(CONTROLLER_TYPES) else str(c) for c in codes))
    # Ticks without a control-law output carry all-zero q_d and q (see the controller): not samples.
    active = ~(np.all(data.q_d == 0.0, axis=1) & np.all(data.q == 0.0, axis=1))
    idle = int((~active).sum())
    for name in ("t", "q_d", "q", "tau", "codes"):
        setattr(data, name, getattr(data, name)[active])
    limit = _torque_limit(custom)
    inside = np.ones(data.t.size, bool)
    if data.window is not None:
        inside = (data.t >= data.window[0] - 1e-9) & (data.t <= data.window[1] + 1e-9)
        if not inside.any():
            warnings.append("no tick within the planned trajectory: metrics over every tick")
            inside[:] = True
    run_metrics = (M.summarize(data.q_d[inside], data.q[inside], data.tau[inside], limit)
                   if data.t.size else None)
    if run_metrics is None:
        warnings.append("no joint samples in the bag")
    return RunMetrics(path, case, controller or "run", custom, data, run_metrics, limit, idle, warnings,
                      loop_timing)


def analyse_bags(paths: Sequence[str | Path], progress: bool = True) -> list[RunMetrics]:
    bags = expand_bags(paths)
    runs = []
    for i, p in enumerate(bags, 1):
        if progress and len(bags) > 1:
            print(f"[report] {i}/{len(bags)} {p}", file=sys.stderr, flush=True)
        runs.append(analyse_bag(p))
    return runs


# --- writing ---------------------------------------------------------------------------------


def _by_case(runs: Sequence[RunMetrics]) -> dict[str, list[RunMetrics]]:
    rank = {c: i for i, c in enumerate(CONTROLLER_TYPES)}
    groups: dict[str, list[RunMetrics]] = {}
    for r in runs:
        groups.setdefault(r.case, []).append(r)
    return {c: sorted(g, key=lambda r: (rank.get(r.controller, 99), r.controller, str(r.path)))
            for c, g in sorted(groups.items())}


def write_csv(runs: Sequence[RunMetrics], path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["case", "controller", "metric", "index", "rmse_deg"])
        for case, group in _by_case(runs).items():
            for r in group:
                for metric, vals in (("tracking", r.tracking_rmse_deg), ("sync", r.sync_rmse_deg)):
                    for k, v in enumerate(vals, 1):
                        w.writerow([case, r.controller, metric, k, f"{v:.9g}"])


def _fmt(vals: Iterable[float], spec: str = ".4f") -> list[str]:
    return [format(v, spec) if np.isfinite(v) else "-" for v in vals]


def _mean(vals: np.ndarray | list[float]) -> float:
    a = np.asarray(vals, float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def _row(cells: Iterable[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _rmse_table(kind: str, group: list[RunMetrics], pcase: int | None) -> list[str]:
    cols = [f"joint {j + 1}" for j in range(N_JOINTS)] if kind == "tracking" else [
        f"joints {i + 1}-{j + 1}" for i, j in SYNC_PAIRS]
    lines = [_row(["controller", "source", *cols, "mean"]), _row(["---"] * (len(cols) + 3))]
    table = M.PAPER_TABLE_NUMBERS.get(pcase or 0, (0, 0))[0 if kind == "tracking" else 1]
    shown: set[str] = set()
    for r in group:
        vals = r.tracking_rmse_deg if kind == "tracking" else r.sync_rmse_deg
        lines.append(_row([NAMES.get(r.controller, r.controller), f"this run ({r.path.name})",
                           *_fmt(vals), *_fmt([_mean(vals)])]))
        ref = M.paper_reference(pcase, kind, r.controller)
        if ref is not None and r.controller not in shown:
            shown.add(r.controller)
            src = f"paper, Table {table}"
            if not M.comparable(pcase):
                dup = M.PAPER_TABLE_NUMBERS[M.PAPER_DUPLICATES[pcase]][0 if kind == "tracking" else 1]
                src += f" (= Table {dup}; not compared)"
            lines.append(_row(["", src, *_fmt(ref), *_fmt([float(np.mean(ref))])]))
    return lines


def _ordering(group: list[RunMetrics], pcase: int | None) -> list[str]:
    """Whether the controllers rank as in the paper by mean tracking / sync RMSE."""
    out = []
    ctrls = [r for r in group if r.controller in CONTROLLER_TYPES and r.metrics is not None]
    if len({r.controller for r in ctrls}) < 2:
        return out
    for kind in ("tracking", "sync"):
        def mean_rmse(r: RunMetrics, kind: str = kind) -> float:
            return _mean(r.tracking_rmse_deg if kind == "tracking" else r.sync_rmse_deg)

        ours = sorted(ctrls, key=mean_rmse)
        text = " < ".join(NAMES[r.controller] for r in ours)
        line = f"- {kind} RMSE, mean over joints: {text}"
        if M.comparable(pcase):
            paper = sorted({r.controller for r in ctrls},
                           key=lambda c: float(np.mean(M.paper_reference(pcase, kind, c))))
            line += f" (paper: {' < '.join(NAMES[c] for c in paper)})"
        out.append(line)
    return out


def write_report(runs: Sequence[RunMetrics], out_dir: str | Path) -> Path:
    """report.md, metrics.csv and figures/*.png in `out_dir`; returns the report's path."""
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    write_csv(runs, out / "metrics.csv")

    lines = ["# par4 report", "",
             "RMSE per eq. 39 in degrees, e = q_d - q per joint and e_s = T e per adjacent pair (eq. 11-12),",
             "from the recorded /par4/controller_state of each bag (no re-simulation), over the planned",
             "trajectory's time window (from /par4/task_reference) when the bag has one.", "",
             f"> Note: {M.PAPER_NOTE}", ""]
    for case, group in _by_case(runs).items():
        pcase = M.paper_case(case)
        tables = M.PAPER_TABLE_NUMBERS.get(pcase or 0)
        title = f"## Case `{case}`" + (f" (paper case study {pcase}, Tables {tables[0]}-{tables[1]})"
                                       if tables else " (no paper counterpart)")
        lines += [title, ""]
        if pcase in M.PAPER_DUPLICATES:
            lines += [f"> The paper's Tables {tables[0]}-{tables[1]} repeat Tables "
                      f"{'-'.join(map(str, M.PAPER_TABLE_NUMBERS[M.PAPER_DUPLICATES[pcase]]))} digit for "
                      "digit: they are listed, not used as a reference.", ""]
        lines += ["Tracking RMSE (deg):", "", *_rmse_table("tracking", group, pcase), "",
                  "Synchronous RMSE (deg):", "", *_rmse_table("sync", group, pcase), ""]
        lines += _ordering(group, pcase) + [""]
        lines += [_row(["controller", "bag", "window (s)", "samples", "max abs e (deg)",
                        "max abs e_s (deg)", "RMS tau (N·m)", "saturated (%)"]), _row(["---"] * 8)]
        for r in group:
            m = r.metrics
            win = r.data.window
            span = f"{win[0]:.2f}-{win[1]:.2f}" if win else "all"
            if m is None:
                lines.append(_row([r.controller, r.path.name, span, "0", "-", "-", "-", "-"]))
                continue
            lines.append(_row([NAMES.get(r.controller, r.controller), r.path.name, span, str(m.samples),
                               " ".join(_fmt(np.degrees(m.max_tracking_error), ".3f")),
                               " ".join(_fmt(np.degrees(m.max_sync_error), ".3f")),
                               " ".join(_fmt(m.rms_torque, ".2f")),
                               " ".join(_fmt(100 * m.saturation, ".1f"))]))
        lines.append("")
        for r in group:
            notes = [f"  - {w}" for w in r.warnings]
            if r.idle_ticks:
                notes.append(f"  - {r.idle_ticks} ticks without control output left out")
            notes += [f"  - t = {e.t:.3f} s {e.kind}: {e.label}" for e in r.data.events]
            if notes:
                lines += [f"- `{r.path.name}` ({r.controller}):", *notes]
        figs = draw_case(case, group, out / "figures")
        lines += [""] + [f"![{f.stem}](figures/{f.name})" for f in figs] + [""]
    lines += timing_section(runs, out / "figures")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


# --- real-time loop timing (par4_tools.timing) -------------------------------------------------


def _ms(v: float, spec: str = ".3f") -> str:
    return format(v, spec) if np.isfinite(v) else "-"


def timing_section(runs: Sequence[RunMetrics], fig_dir: Path) -> list[str]:
    """The report's timing section: one row per bag, a latency figure per real-time bag."""
    lines = ["## Real-time loop timing", "",
             "From the bag alone: the publishers' send times (MCAP publish time = rmw source timestamp)",
             "that the recorder keeps with every message; see par4_tools/timing.py for each definition.",
             "Lockstep bags carry sim time, in which the loop has no timing.", "",
             _row(["bag", "periods", "period p50 / p99 / max (ms)", "latency p50 / p99 (ms)",
                   "no fresh command (per 10,000)", "watchdog trips", "states received late by (ms, p50 / p99)",
                   "missing from the bag (states, commands)"]), _row(["---"] * 8)]
    figures, notes = [], []
    for r in runs:
        t = r.timing
        if t is None or not t.applies:
            reason = t.reason if t is not None else "not analysed"
            lines.append(_row([f"`{r.path.name}`", f"does not apply: {reason}", *["-"] * 6]))
            continue
        trips = "not reported" if t.watchdog_trips is None else str(t.watchdog_trips)
        lines.append(_row([
            f"`{r.path.name}`", str(t.periods),
            " / ".join(_ms(v) for v in t.period_ms), " / ".join(_ms(v) for v in t.latency_ms),
            f"{_ms(t.no_fresh_per_10k, '.1f')} ({t.no_fresh} of {t.judged})", trips,
            " / ".join(_ms(v) for v in t.receive_delay_ms),
            f"{t.missing.get(timing.JS, 0)}, {t.missing.get(timing.CMD, 0)}"]))
        if t.unanswered:
            notes.append(f"- `{r.path.name}`: {t.unanswered} commands answer no state in the bag "
                         "(the controller's own timer: no fresh state)")
        if t.plant_late_commands is not None:
            notes.append(f"- `{r.path.name}`: the plant itself counted {t.plant_late_commands} periods "
                         "without a fresh command")
        figures.append(draw_timing(r, fig_dir))
    lines += ["", *notes, ""] if notes else [""]
    lines += [f"![{f.stem}](figures/{f.name})" for f in figures]
    return lines + [""]


def draw_timing(r: RunMetrics, fig_dir: Path) -> Path:
    """State -> command latency and control period over the run."""
    from matplotlib.figure import Figure

    t = r.timing
    assert t is not None and t.applies
    fig = Figure(figsize=(11, 6), layout="constrained")
    ax_lat, ax_per = fig.subplots(2, 1, sharex=True)
    ax_lat.plot(t.latency_t, t.latency, ".", ms=2, color="red", label="latency")
    if t.latency.size:
        ax_lat.axhline(t.latency_ms[1], color="grey", ls="--", lw=0.8, label=f"p99 {t.latency_ms[1]:.3f} ms")
    ax_lat.set_ylabel("state -> command (ms)")
    ax_lat.legend(fontsize=7, loc="upper right")
    ax_per.plot(t.period_t, t.period, ".", ms=2, color="black")
    ax_per.axhline(1e3 * SAMPLE_TIME, color="grey", ls="--", lw=0.8)
    ax_per.set_ylabel("control period (ms)")
    ax_per.set_xlabel("time since the first state in the bag (s)")
    for ax in (ax_lat, ax_per):
        ax.grid(alpha=0.3)
    fig.suptitle(f"{r.path.name}: real-time loop timing (send times)")
    fig_dir.mkdir(parents=True, exist_ok=True)
    path = fig_dir / f"{safe_name(r.path.name)}_timing.png"
    fig.savefig(path, dpi=110)
    return path


# --- figures (matplotlib's object API on Agg: no pyplot state, no display needed) ----------------


def _style(r: RunMetrics, k: int) -> tuple[str, str]:
    return STYLE.get(r.controller, (OTHER_COLOURS[k % len(OTHER_COLOURS)], ":"))


def _mark_events(ax, r: RunMetrics, colour: str, drawn: set[tuple[float, str]]) -> None:
    """Vertical lines with labels; an event every run shares (a scenario's fault) is drawn once."""
    from matplotlib.transforms import blended_transform_factory

    trans = blended_transform_factory(ax.transData, ax.transAxes)
    for e in r.data.events:
        key = (round(e.t, 3), e.label)
        if key in drawn:
            continue
        drawn.add(key)
        grey = e.kind == "fault"
        ax.axvline(e.t, color="grey" if grey else colour, ls=":", lw=0.8, alpha=0.8)
        label = e.label if len(e.label) <= 40 else e.label[:37] + "..."
        ax.text(e.t, 0.98, label, transform=trans, rotation=90, fontsize=5, va="top", ha="right",
                color="grey" if grey else colour)


def _grid(group: list[RunMetrics], title: str, panels: Sequence[str], series, ylabel: str,
          path: Path, reference=None) -> Path:
    """2 x 2 time plots, one panel per joint (or pair), every run overlaid in its paper style."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True).ravel()
    ref_run = next((r for r in group if r.data.t.size), None)
    for j, ax in enumerate(axes):
        drawn: set[tuple[float, str]] = set()
        if reference is not None and ref_run is not None:
            ax.plot(ref_run.data.t, reference(ref_run)[:, j], color="black", ls="-", lw=1.2, label="desired")
        for k, r in enumerate(group):
            if not r.data.t.size:
                continue
            colour, ls = _style(r, k)
            ax.plot(r.data.t, series(r)[:, j], color=colour, ls=ls, lw=1.0, label=NAMES.get(r.controller,
                                                                                        r.controller))
            _mark_events(ax, r, colour, drawn)
        ax.set_title(f"({'abcd'[j]}) {panels[j]}", fontsize=9)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for ax in axes[2:]:
        ax.set_xlabel("time (s)")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    return path


def draw_case(case: str, group: list[RunMetrics], fig_dir: Path) -> list[Path]:
    """Figs. 7-14 of the paper for one case, plus the platform's XY path; returns the files."""
    from matplotlib.figure import Figure

    fig_dir.mkdir(parents=True, exist_ok=True)
    name = safe_name(case)
    joints = [f"joint {j + 1}" for j in range(N_JOINTS)]
    pairs = [f"joints {i + 1} and {j + 1}" for i, j in SYNC_PAIRS]
    files = [
        _grid(group, f"{case}: desired and response signals (Fig. 7)", joints,
              lambda r: np.degrees(r.data.q), "q (deg)", fig_dir / f"{name}_joints.png",
              reference=lambda r: np.degrees(r.data.q_d)),
        _grid(group, f"{case}: tracking error (Figs. 8, 11, 13)", joints,
              lambda r: np.degrees(r.data.e), "e (deg)", fig_dir / f"{name}_tracking_error.png"),
        _grid(group, f"{case}: synchronous error (Figs. 9, 12, 14)", pairs,
              lambda r: np.degrees(r.data.e_s), "e_s (deg)", fig_dir / f"{name}_sync_error.png"),
        _grid(group, f"{case}: control signal (Fig. 10)", joints,
              lambda r: r.data.tau, "tau (N·m)", fig_dir / f"{name}_control.png"),
    ]
    fig = Figure(figsize=(6, 6), layout="constrained")
    ax = fig.subplots()
    ref = next((r.data.ref_xy for r in group if r.data.ref_xy.size), None)
    if ref is not None:
        ax.plot(1000 * ref[:, 0], 1000 * ref[:, 1], color="black", ls="-", lw=1.2, label="reference")
    for k, r in enumerate(group):
        if r.data.path_xy.size:
            colour, ls = _style(r, k)
            ax.plot(1000 * r.data.path_xy[:, 0], 1000 * r.data.path_xy[:, 1], color=colour, ls=ls, lw=1.0,
                    label=NAMES.get(r.controller, r.controller))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    ax.set_title(f"{case}: platform path in XY")
    files.append(fig_dir / f"{name}_xy.png")
    fig.savefig(files[-1], dpi=110)
    return files


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(prog="par4 report", description=__doc__.splitlines()[0])
    p.add_argument("bags", nargs="+", help="bag folders (or folders holding bags)")
    p.add_argument("--out", default="par4_report", help="output folder (default par4_report)")
    ns = p.parse_args(argv)
    try:
        runs = analyse_bags(ns.bags)
    except (bag.BagError, FileNotFoundError) as exc:
        print(f"[report] {exc}", file=sys.stderr)
        return 2
    if not runs:
        print("[report] no bags found", file=sys.stderr)
        return 2
    path = write_report(runs, ns.out)
    print(f"[report] {len(runs)} runs -> {path}")
    return 0


def safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"


if __name__ == "__main__":
    sys.exit(main())
