"""The report's text: metrics.csv and report.md (RMSE tables beside the paper's, rankings, notes,
the real-time timing section), with the figures it links (plots)."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from par4_control import metrics as M
from par4_msgs_py.wiring import CONTROLLER_TYPES, N_JOINTS, SYNC_PAIRS

from .. import timing
from ..parallel import imap
from .compute import recorded_limits
from .model import NAMES, Drawn, RunMetrics, by_case
from .plots import FIGURES, draw_figure, draw_timing


def write_csv(runs: Sequence[RunMetrics], path: Path) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["case", "controller", "metric", "index", "rmse_deg"])
        for case, group in by_case(runs).items():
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


def write_report(runs: Sequence[RunMetrics], out_dir: str | Path, jobs: int | None = None,
                 drawn: Drawn | None = None) -> Path:
    """report.md, metrics.csv and figures/*.png in `out_dir`; returns the report's path. The
    figures are drawn on up to `jobs` processes (default: every CPU), except those in `drawn`
    that were drawn from exactly the group of runs (by bag path) this report has for them."""
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    write_csv(runs, out / "metrics.csv")
    tasks = [(case, group, out / "figures", kind) for case, group in by_case(runs).items() for kind in FIGURES]
    ahead = {i: drawn[(t[0], t[3])][1] for i, t in enumerate(tasks)
             if drawn and (t[0], t[3]) in drawn and drawn[(t[0], t[3])][0] == tuple(r.path for r in t[1])}
    todo = [t for i, t in enumerate(tasks) if i not in ahead]
    fresh = iter(list(imap(draw_figure, todo, jobs)))
    files = [ahead[i] if i in ahead else next(fresh) for i in range(len(tasks))]
    figures = {case: [f for (c, *_), f in zip(tasks, files, strict=True) if c == case] for case, *_ in tasks}

    lines = ["# par4 report", "",
             "RMSE per eq. 39 in degrees, e = q_d - q per joint and e_s = T e per adjacent pair (eq. 11-12),",
             "from the recorded /par4/controller_state of each bag (no re-simulation), over the planned",
             "path's time window (from /par4/task_reference: its stamp to its last point, the lead-in",
             "before the stamp not counted) when the bag has one.", "",
             f"> Note: {M.PAPER_NOTE}", ""]
    for case, group in by_case(runs).items():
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
            if (limits := recorded_limits(r.custom_data)) is not None:
                notes.append(f"  - recorded with the run: {limits}")
            if r.idle_ticks:
                notes.append(f"  - {r.idle_ticks} ticks without control output left out")
            notes += [f"  - t = {e.t:.3f} s {e.kind}: {e.label}" for e in r.data.events]
            if notes:
                lines += [f"- `{r.path.name}` ({r.controller}):", *notes]
        figs = figures[case]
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
        if t.sample_time_source != "the bag's metadata":
            notes.append(f"- `{r.path.name}`: control period {_ms(1e3 * t.sample_time)} ms from {t.sample_time_source}")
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
