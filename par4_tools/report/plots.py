"""The report's figures (matplotlib's object API on Agg: no pyplot state, no display needed)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from par4_msgs_py.wiring import N_JOINTS, SYNC_PAIRS

from .model import NAMES, RunMetrics

STYLE = {"pd": ("black", "--"), "spd": ("blue", "--"), "spd_tde": ("red", "--")}
OTHER_COLOURS = ("green", "purple", "orange", "brown", "teal", "magenta")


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
    if np.isfinite(t.sample_time):  # the run's own period (the bag's metadata), not today's config
        ax_per.axhline(1e3 * t.sample_time, color="grey", ls="--", lw=0.8, label=f"T = {1e3 * t.sample_time:g} ms")
        ax_per.legend(fontsize=7, loc="upper right")
    ax_per.set_ylabel("control period (ms)")
    ax_per.set_xlabel("time since the first state in the bag (s)")
    for ax in (ax_lat, ax_per):
        ax.grid(alpha=0.3)
    fig.suptitle(f"{r.path.name}: real-time loop timing (send times)")
    fig_dir.mkdir(parents=True, exist_ok=True)
    path = fig_dir / f"{safe_name(r.path.name)}_timing.png"
    fig.savefig(path, dpi=110)
    return path


def _style(r: RunMetrics, k: int) -> tuple[str, str]:
    return STYLE.get(r.controller, (OTHER_COLOURS[k % len(OTHER_COLOURS)], ":"))


def _end(r: RunMetrics) -> float:
    """Where a run's plots end: its planned path's end. The ticks a run goes on for until the
    launcher has stopped it vary from run to run (the path and the metrics do not), so a figure
    that showed them would differ between two identical lockstep runs."""
    return r.data.window[1] + 1e-9 if r.data.window is not None else np.inf


def _shown(r: RunMetrics) -> int:
    """How many of the run's ticks its time plots show (see _end)."""
    return int(np.searchsorted(r.data.t, _end(r), side="right"))


def _mark_events(ax, r: RunMetrics, colour: str, drawn: set[tuple[float, str]]) -> None:
    """Vertical lines with labels; an event every run shares (a scenario's fault) is drawn once."""
    from matplotlib.transforms import blended_transform_factory

    trans = blended_transform_factory(ax.transData, ax.transAxes)
    for e in r.data.events:
        if e.t > _end(r):
            continue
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

    # Fixed margins, not layout="constrained": that solver redraws the figure to place it, 40 % of
    # the report's figure time (2.44 against 1.47 s for a case's five).
    fig = Figure(figsize=(11, 7))
    fig.subplots_adjust(left=0.07, right=0.985, bottom=0.075, top=0.9, wspace=0.2, hspace=0.22)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    ref_run = next((r for r in group if r.data.t.size), None)
    for j, ax in enumerate(axes):
        drawn: set[tuple[float, str]] = set()
        if reference is not None and ref_run is not None:
            n = _shown(ref_run)
            ax.plot(ref_run.data.t[:n], reference(ref_run)[:n, j], color="black", ls="-", lw=1.2, label="desired")
        for k, r in enumerate(group):
            if not r.data.t.size:
                continue
            colour, ls = _style(r, k)
            n = _shown(r)
            ax.plot(r.data.t[:n], series(r)[:n, j], color=colour, ls=ls, lw=1.0,
                    label=NAMES.get(r.controller, r.controller))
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


FIGURES = ("joints", "tracking_error", "sync_error", "control", "xy")


def draw_figure(job: tuple[str, list[RunMetrics], Path, str]) -> Path:
    """One of a case's FIGURES (one argument: a worker's task, see parallel.imap)."""
    from matplotlib.figure import Figure

    case, group, fig_dir, kind = job
    fig_dir.mkdir(parents=True, exist_ok=True)
    name = safe_name(case)
    joints = [f"joint {j + 1}" for j in range(N_JOINTS)]
    pairs = [f"joints {i + 1} and {j + 1}" for i, j in SYNC_PAIRS]
    if kind == "joints":
        return _grid(group, f"{case}: desired and response signals (Fig. 7)", joints,
                     lambda r: np.degrees(r.data.q), "q (deg)", fig_dir / f"{name}_joints.png",
                     reference=lambda r: np.degrees(r.data.q_d))
    if kind == "tracking_error":
        return _grid(group, f"{case}: tracking error (Figs. 8, 11, 13)", joints,
                     lambda r: np.degrees(r.data.e), "e (deg)", fig_dir / f"{name}_tracking_error.png")
    if kind == "sync_error":
        return _grid(group, f"{case}: synchronous error (Figs. 9, 12, 14)", pairs,
                     lambda r: np.degrees(r.data.e_s), "e_s (deg)", fig_dir / f"{name}_sync_error.png")
    if kind == "control":
        return _grid(group, f"{case}: control signal (Fig. 10)", joints,
                     lambda r: r.data.tau, "tau (N·m)", fig_dir / f"{name}_control.png")
    assert kind == "xy", kind
    fig = Figure(figsize=(6, 6))
    fig.subplots_adjust(left=0.14, right=0.97, bottom=0.09, top=0.94)
    ax = fig.subplots()
    ref = next((r.data.ref_xy for r in group if r.data.ref_xy.size), None)
    if ref is not None:
        ax.plot(1000 * ref[:, 0], 1000 * ref[:, 1], color="black", ls="-", lw=1.2, label="reference")
    for k, r in enumerate(group):
        if r.data.path_xy.size:
            colour, ls = _style(r, k)
            xy = r.data.path_xy[r.data.path_t <= _end(r)] if r.data.path_t.size else r.data.path_xy
            ax.plot(1000 * xy[:, 0], 1000 * xy[:, 1], color=colour, ls=ls, lw=1.0,
                    label=NAMES.get(r.controller, r.controller))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    ax.set_title(f"{case}: platform path in XY")
    path = fig_dir / f"{name}_xy.png"
    fig.savefig(path, dpi=110)
    return path


def safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "run"
