"""A joint reference sampled at a tick's own time (never "whatever came last")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ON_GRID = 1e-6  # fraction of a sample: closer than this to a sample time uses the sample itself


@dataclass
class JointReference:
    """q_d, qd_d, qdd_d at absolute times t0 + t[k]; before the start it holds the first point at
    rest, after the end the last point at rest (the plan is complete, not stale)."""

    t0: float
    t: np.ndarray  # (N,) s from t0, increasing
    q: np.ndarray  # (N, 4)
    qd: np.ndarray
    qdd: np.ndarray

    @property
    def end(self) -> float:
        return self.t0 + float(self.t[-1])

    def sample(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rel = now - self.t0
        if rel <= self.t[0]:
            return self.q[0].copy(), np.zeros(4), np.zeros(4)
        if rel >= self.t[-1]:
            return self.q[-1].copy(), np.zeros(4), np.zeros(4)
        k = int(np.searchsorted(self.t, rel, side="right")) - 1
        span = self.t[k + 1] - self.t[k]
        w = (rel - self.t[k]) / span
        if w < ON_GRID:
            return self.q[k].copy(), self.qd[k].copy(), self.qdd[k].copy()
        if w > 1 - ON_GRID:
            return self.q[k + 1].copy(), self.qd[k + 1].copy(), self.qdd[k + 1].copy()
        mix = lambda a: (1 - w) * a[k] + w * a[k + 1]  # noqa: E731
        return mix(self.q), mix(self.qd), mix(self.qdd)
