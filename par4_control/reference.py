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


@dataclass
class Reentry:
    """After the drives were off (e-stop, watchdog, a limit), the platform is where the brakes held
    it while the plan went on. Re-entering the plan at once would ask for the whole gap as a step;
    instead the reference blends from the held position into the plan over `duration` s with a
    quintic weight s(t) (zero rate and acceleration at both ends):
        q_d = q_hold + s (q_plan - q_hold),  qd_d = s qd_plan + s' (q_plan - q_hold),
        qdd_d = s qdd_plan + 2 s' qd_plan + s'' (q_plan - q_hold)."""

    start: float  # s, node time of the re-enable
    q_hold: np.ndarray
    duration: float

    def done(self, now: float) -> bool:
        return now - self.start >= self.duration

    def blend(self, now: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.duration <= 0 or self.done(now):
            return q, qd, qdd
        x = max(0.0, now - self.start) / self.duration
        s = x**3 * (10 - 15 * x + 6 * x**2)
        ds = 30 * x**2 * (1 - x) ** 2 / self.duration
        dds = 60 * x * (1 - x) * (1 - 2 * x) / self.duration**2
        gap = q - self.q_hold
        return self.q_hold + s * gap, s * qd + ds * gap, s * qdd + 2 * ds * qd + dds * gap
