"""One run's measures (eq. 39, eq. 11-12, max errors, torque) from its aligned series."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from par4_control import metrics as M
from par4_msgs_py.wiring import CONTROLLER_TYPES, N_JOINTS

from .. import timing
from ..parallel import imap
from .align import align
from .decode import decode, expand_bags, read_messages
from .model import RunData, RunMetrics


def read_run(path: Path) -> RunData:
    return _read(path)[0]


def _read(path: Path) -> tuple[RunData, dict[str, str], list[str], timing.Timing]:
    custom, msgs, warnings = read_messages(path)
    data = align(decode(msgs, warnings), warnings)
    return data, custom, warnings, timing.analyse(msgs, custom)


def _case(custom: dict[str, str], warnings: list[str]) -> str:
    """The run's case from the bag's metadata: its `case`, else its scenario's file stem; never the
    bag's folder name (a renamed or moved bag keeps its case)."""
    if custom.get("case"):
        return custom["case"]
    if custom.get("scenario"):
        return Path(custom["scenario"]).stem
    warnings.append("the bag names no scenario (custom_data `scenario`): its case is unknown")
    return "unknown"


def _torque_limit(custom: dict[str, str], warnings: list[str]) -> np.ndarray:
    """The controller's torque limit as recorded with the run; without it, saturation is not
    reported (NaN), rather than judged against whatever config/ says today."""
    if "torque_limit" in custom:
        try:
            return np.broadcast_to(np.asarray(json.loads(custom["torque_limit"]), float), (N_JOINTS,)).copy()
        except (ValueError, TypeError) as exc:
            warnings.append(f"the bag's torque_limit {custom['torque_limit']!r} is unreadable ({exc})")
    else:
        warnings.append("the bag records no torque_limit (custom_data): saturation not reported")
    return np.full(N_JOINTS, np.nan)


def recorded_limits(custom: dict[str, str]) -> str | None:
    """The limits the bag says it ran under (graph.run_limits), in the paper's units for reading."""
    parts = []
    try:
        if "torque_limit" in custom:
            limit = np.atleast_1d(json.loads(custom["torque_limit"]))
            parts.append("torque limit " + " ".join(f"{v:g}" for v in limit) + " N·m")
        if "drive_peak_torque" in custom:
            parts.append(f"drive peak {float(json.loads(custom['drive_peak_torque'])):g} N·m")
        if "joint_limits" in custom:
            lim = json.loads(custom["joint_limits"])
            lo, hi = np.degrees(lim["q_min"]), np.degrees(lim["q_max"])
            parts.append("joints " + " ".join(f"[{a:.1f}, {b:.1f}]" for a, b in zip(lo, hi, strict=True)) + " deg")
        if "sample_time" in custom:
            parts.append(f"T = {1e3 * float(json.loads(custom['sample_time'])):g} ms")
    except (ValueError, TypeError, KeyError) as exc:
        parts.append(f"(unreadable limits in the bag's metadata: {exc})")
    return ", ".join(parts) or None


def analyse_bag(path: str | Path) -> RunMetrics:
    path = Path(path)
    data, custom, warnings, loop_timing = _read(path)
    case = _case(custom, warnings)
    controller = custom.get("controller")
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
    limit = _torque_limit(custom, warnings)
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


def analyse_bags(paths: Sequence[str | Path], progress: bool = True, jobs: int | None = None) -> list[RunMetrics]:
    """Every bag's measures, in the bags' order, on up to `jobs` processes (default: every CPU)."""
    bags = expand_bags(paths)
    runs = []
    for i, run in enumerate(imap(analyse_bag, bags, jobs), 1):
        if progress and len(bags) > 1:
            print(f"[report] {i}/{len(bags)} {bags[i - 1]}", file=sys.stderr, flush=True)
        runs.append(run)
    return runs
