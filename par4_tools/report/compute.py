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
from .align import align
from .decode import decode, expand_bags, read_messages
from .model import RunData, RunMetrics


def read_run(path: Path) -> RunData:
    return _read(path)[0]


def _read(path: Path) -> tuple[RunData, dict[str, str], list[str], timing.Timing]:
    custom, msgs, warnings = read_messages(path)
    data = align(decode(msgs, warnings), warnings)
    return data, custom, warnings, timing.analyse(msgs, custom)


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
