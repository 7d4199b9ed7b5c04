"""The report's data: one run's time series (RunData), its measures (RunMetrics), marked events."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from par4_control import metrics as M
from par4_msgs_py.wiring import CONTROLLER_TYPES, N_JOINTS, SYNC_PAIRS

from .. import timing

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
    path_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the poses' stamps, on t's axis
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


# Figures drawn ahead (report.pipeline): (case, kind) -> (the group's bag paths, the file).
Drawn = Mapping[tuple[str, str], tuple[tuple[Path, ...], Path]]


def by_case(runs: Sequence[RunMetrics]) -> dict[str, list[RunMetrics]]:
    """The runs per case, the cases sorted, each case's runs in the controllers' order."""
    rank = {c: i for i, c in enumerate(CONTROLLER_TYPES)}
    groups: dict[str, list[RunMetrics]] = {}
    for r in runs:
        groups.setdefault(r.case, []).append(r)
    return {c: sorted(g, key=lambda r: (rank.get(r.controller, 99), r.controller, str(r.path)))
            for c, g in sorted(groups.items())}
