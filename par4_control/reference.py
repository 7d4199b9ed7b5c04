"""A joint reference sampled at a tick's own time (never "whatever came last")."""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from . import compiled

ON_GRID = 1e-6  # fraction of a sample: closer than this to a sample time uses the sample itself


@dataclass
class JointReference:
    """q_d, qd_d, qdd_d at absolute times t0 + t[k]; before the start it holds the first point at
    rest, after the end the last point at rest (the plan is complete, not stale). t0 is the path's
    start (the message's stamp); a lead-in's samples have t < 0."""

    t0: float
    t: np.ndarray  # (N,) s from t0, increasing
    q: np.ndarray  # (N, 4)
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self) -> None:
        self._times = np.asarray(self.t, dtype=float).tolist()  # the same doubles, searched without numpy's call cost
        self._arrays: tuple[np.ndarray, ...] | None = None
        self.use_compiled(True)

    def use_compiled(self, on: bool) -> None:
        """Sample through par4_control._control_core (the same bits as sample_python) where `on`
        and it is built; otherwise in Python."""
        self._arrays = None
        if on and compiled.available()[0]:
            arrays = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (self.t, self.q, self.qd, self.qdd))
            if arrays[0].shape == (len(self._times),) and all(a.shape == (len(self._times), 4) for a in arrays[1:]):
                self._arrays = arrays

    @property
    def compiled(self) -> bool:
        """Whether plan_at can be used (the compiled core samples this plan)."""
        return self._arrays is not None

    def plan_at(self, now: float) -> tuple:
        """What the compiled core samples at node time `now` (Core.tick's plan): sample's
        arguments. Only where `compiled`."""
        return (*self._arrays, now - self.t0, ON_GRID)

    @property
    def start(self) -> float:
        """Time of the plan's first sample (the lead-in's start, or the path's without one)."""
        return self.t0 + self._times[0]

    @property
    def end(self) -> float:
        return self.t0 + self._times[-1]

    def sample(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_d, qd_d, qdd_d) at node time `now`: fresh arrays."""
        if self._arrays is not None:
            out = np.empty((3, 4))
            compiled.core.sample(*self._arrays, now - self.t0, ON_GRID, out)
            return out[0], out[1], out[2]
        return self.sample_python(now)

    def sample_python(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reference of sample."""
        rel, t = now - self.t0, self._times
        if rel <= t[0]:
            return self.q[0].copy(), np.zeros(4), np.zeros(4)
        if rel >= t[-1]:
            return self.q[-1].copy(), np.zeros(4), np.zeros(4)
        k = bisect.bisect_right(t, rel) - 1
        span = t[k + 1] - t[k]
        w = (rel - t[k]) / span
        if w < ON_GRID:
            return self.q[k].copy(), self.qd[k].copy(), self.qdd[k].copy()
        if w > 1 - ON_GRID:
            return self.q[k + 1].copy(), self.qd[k + 1].copy(), self.qdd[k + 1].copy()
        mix = lambda a: (1 - w) * a[k] + w * a[k + 1]  # noqa: E731
        return mix(self.q), mix(self.qd), mix(self.qdd)


@dataclass
class Reentry:
    """After the drives were off (e-stop, watchdog, a limit) the platform is where the brakes held
    it, at rest, and the plan waits at `path_start` (the controller pauses its clock). Resuming at
    full path speed would be a velocity step; blending the position towards the moving plan would
    have to catch up with it. Instead the path's own time resumes at a rate r that ramps from 0 to 1
    over `duration` with a quintic r(x) = 10x³ - 15x⁴ + 6x⁵ (zero slope at both ends), so the
    platform accelerates along the path, never faster than the plan itself moves:
        p(t) = path_start + duration (5/2 x⁴ - 3 x⁵ + x⁶),   x = (t - start) / duration <= 1
        qd_d = r qd_plan(p),   qdd_d = r² qdd_plan(p) + r' qd_plan(p).
    The path ends up duration/2 later than it would have. The small gap between where the brakes
    held the platform and the plan's paused point is blended out with the weight 1 - r."""

    start: float  # s, node time of the re-enable
    path_start: float  # s, reference time at which the plan waits
    q_hold: np.ndarray
    duration: float

    def _x(self, now: float) -> float:
        return min(1.0, max(0.0, (now - self.start) / self.duration)) if self.duration > 0 else 1.0

    def done(self, now: float) -> bool:
        return self._x(now) >= 1.0

    def path_time(self, now: float) -> float:
        x = self._x(now)
        lag = max(0.0, now - self.start - self.duration)
        return self.path_start + self.duration * (2.5 * x**4 - 3 * x**5 + x**6) + lag

    def sample(self, now: float, ref: JointReference) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, qd, qdd = ref.sample(self.path_time(now))
        if self.done(now):
            return q, qd, qdd
        x, d = self._x(now), self.duration
        r = x**3 * (10 - 15 * x + 6 * x**2)
        dr = 30 * x**2 * (1 - x) ** 2 / d
        ddr = 60 * x * (1 - x) * (1 - 2 * x) / d**2
        gap = self.q_hold - ref.sample(self.path_start)[0]  # brakes vs the paused point: small
        w = 1.0 - r
        return (q + w * gap, r * qd - dr * gap, r * r * qdd + dr * qd - ddr * gap)
