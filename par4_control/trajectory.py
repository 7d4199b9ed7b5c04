"""Task-space paths and their sampling on the control grid.

A plan is a lead-in followed by the path itself, sampled every control period. The lead-in is an
approach (quintic, rest to rest, from the robot's current pose, skipped when already there) and a
spin-up (the path's own start from rest: see SpinUp). Plan times count from the path's start, so the
lead-in's are negative and the path's are what its definition says (eq. 38 at t = 0 is eq. 38's).
Paths are (x, y, z, theta) in m and rad with first and second time derivatives, so IK can return
q, qd, qdd.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .config import ConfigError, subtree

APPROACH_TOLERANCE = 1e-6  # m / rad: closer than this to the path start means no approach


class Path(Protocol):
    duration: float

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pose, velocity, acceleration at times t (s from the path start), each (N, 4)."""
        ...


@dataclass(frozen=True)
class Circle:
    """Paper eq. 38: P = c + R (cos wt, sin wt, 0), theta constant."""

    # No defaults: the paper's circle is config/par4.yaml's `circle.*` (path_from_params).
    center: tuple[float, float, float]
    radius: float
    omega: float
    theta: float
    duration: float

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        wt = self.omega * t
        c, s = np.cos(wt), np.sin(wt)
        zero = np.zeros_like(t)
        cx, cy, cz = self.center
        r, w = self.radius, self.omega
        pos = np.stack([cx + r * c, cy + r * s, cz + zero, self.theta + zero], axis=1)
        vel = np.stack([-r * w * s, r * w * c, zero, zero], axis=1)
        acc = np.stack([-r * w * w * c, -r * w * w * s, zero, zero], axis=1)
        return pos, vel, acc


@dataclass(frozen=True)
class Quintic:
    """Rest-to-rest straight segment with quintic timing (zero velocity and acceleration at ends)."""

    start: tuple[float, ...]
    goal: tuple[float, ...]
    duration: float

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        s = np.clip(t / self.duration, 0.0, 1.0)
        inside = (t >= 0) & (t <= self.duration)
        blend = 10 * s**3 - 15 * s**4 + 6 * s**5
        dblend = np.where(inside, (30 * s**2 - 60 * s**3 + 30 * s**4) / self.duration, 0.0)
        ddblend = np.where(inside, (60 * s - 180 * s**2 + 120 * s**3) / self.duration**2, 0.0)
        delta = np.asarray(self.goal) - np.asarray(self.start)
        pos = np.asarray(self.start) + blend[:, None] * delta
        return pos, dblend[:, None] * delta, ddblend[:, None] * delta


@dataclass(frozen=True)
class Sequence:
    """Paths one after another (each must start where the previous one ends)."""

    parts: tuple[Any, ...]

    @property
    def duration(self) -> float:
        return float(sum(p.duration for p in self.parts))

    @property
    def boundaries(self) -> list[float]:
        return list(np.cumsum([0.0] + [p.duration for p in self.parts]))

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        out = [np.zeros((t.size, 4)) for _ in range(3)]
        edges = self.boundaries
        for k, part in enumerate(self.parts):
            last = k == len(self.parts) - 1
            mask = (t >= edges[k]) & ((t <= edges[k + 1]) if last else (t < edges[k + 1]))
            if np.any(mask):
                for dst, src in zip(out, part.sample(t[mask] - edges[k]), strict=True):
                    dst[mask] = src
        return out[0], out[1], out[2]


@dataclass(frozen=True)
class SpinUp:
    """The path's own start, reached from rest: over `duration` the path is run at a rate r that
    ramps from 0 to 1 with r(x) = 10x³ - 15x⁴ + 6x⁵ (zero slope at both ends), x = t / duration, so
        s(t) = duration (5/2 x⁴ - 3 x⁵ + x⁶ - 1/2)   (path time, from -duration/2 to 0),
        p = path(s),  v = r path'(s),  a = r² path''(s) + r' path'(s).
    It starts at rest at path(-duration/2) and ends on path(0) with the path's own velocity and
    acceleration (r = 1, r' = r'' = 0): a path that starts moving (eq. 38: 63 mm/s at t = 0) is
    entered without a velocity step. The path must be defined before its start (a circle is)."""

    path: Any
    duration: float

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = self.duration
        x = np.clip(np.asarray(t, dtype=float) / d, 0.0, 1.0)
        r = x**3 * (10 - 15 * x + 6 * x**2)
        dr = 30 * x**2 * (1 - x) ** 2 / d
        pos, vel, acc = self.path.sample(d * (2.5 * x**4 - 3 * x**5 + x**6 - 0.5))
        return pos, r[:, None] * vel, (r * r)[:, None] * acc + dr[:, None] * vel


def approach(current: np.ndarray, target: np.ndarray, speed: float, angular_speed: float = 0.5) -> Quintic | None:
    """Quintic from `current` to `target` at about `speed` m/s peak-average; None if already there."""
    current, target = np.asarray(current, float), np.asarray(target, float)
    dist = float(np.linalg.norm(target[:3] - current[:3]))
    turn = abs(float(target[3] - current[3]))
    if max(dist, turn) < APPROACH_TOLERANCE:
        return None
    if speed <= 0:
        raise ConfigError("approach_speed must be positive")
    # Quintic peak speed is 1.875x the mean: size the duration on the mean, at least 0.5 s.
    duration = max(0.5, 1.875 * dist / speed, 1.875 * turn / angular_speed)
    return Quintic(tuple(current), tuple(target), duration)


def path_from_params(params: dict[str, Any], current: np.ndarray | None = None) -> Any:
    """The configured path (`path` and its section) as a Path object."""
    try:
        return _path(params, current)
    except KeyError as exc:  # every number comes from the parameter file: none is made up here
        raise ConfigError(f"missing trajectory parameter {exc.args[0]}") from exc


def _path(params: dict[str, Any], current: np.ndarray | None) -> Any:
    kind = params["path"]
    if kind == "circle":
        c = subtree(params, "circle")
        center = tuple(float(v) for v in c["center"])
        if len(center) != 3:
            raise ConfigError("circle.center must be [x, y, z]")
        return Circle(center, float(c["radius"]), float(c["omega"]), float(c["theta"]), float(c["duration"]))
    if kind == "point_to_point":
        c = subtree(params, "point_to_point")
        goal = tuple(float(v) for v in c["goal"])
        start = tuple(np.asarray(current if current is not None else goal, float))
        return Quintic(start, goal, float(c["duration"]))
    if kind == "waypoints":
        c = subtree(params, "waypoints")
        flat = np.asarray(c["poses"], dtype=float)
        if flat.size < 8 or flat.size % 4:
            raise ConfigError("waypoints.poses must hold two or more [x, y, z, theta] rows")
        rows = flat.reshape(-1, 4)
        seg = float(c["segment_duration"])
        return Sequence(tuple(Quintic(tuple(a), tuple(b), seg) for a, b in zip(rows[:-1], rows[1:], strict=True)))
    raise ConfigError(f"unknown path {kind!r} (circle | point_to_point | waypoints)")


@dataclass
class TaskPlan:
    """A plan sampled on the control grid: t (N,) from the path's start (the lead-in's negative),
    pose/vel/acc (N, 4)."""

    t: np.ndarray
    pose: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    approach_duration: float
    spin_up_duration: float = 0.0

    @property
    def lead_in(self) -> float:
        """s from the plan's first sample to the path's start."""
        return self.approach_duration + self.spin_up_duration


def _on_grid(duration: float, sample_time: float) -> float:
    return float(np.ceil(duration / sample_time - 1e-9)) * sample_time


def plan(path: Any, current: np.ndarray | None, sample_time: float, approach_speed: float,
         spin_up: float = 0.0) -> TaskPlan:
    """Lead-in (approach, spin-up of `spin_up` s; 0 = none) + path, sampled every `sample_time`
    including both ends; each part ends on a sample, so the path starts on the control grid. Only a
    path that moves at its start is spun up (a quintic starts at rest already)."""
    if sample_time <= 0 or path.duration <= 0:
        raise ConfigError("sample_time and path duration must be positive")
    if spin_up < 0:
        raise ConfigError("spin_up must be >= 0")
    moving = bool(np.any(path.sample(np.zeros(1))[1][0] != 0.0))  # a path from rest needs no spin-up
    spin = SpinUp(path, _on_grid(spin_up, sample_time)) if spin_up > 0 and moving else None
    start = (spin or path).sample(np.zeros(1))[0][0]
    lead = approach(current, start, approach_speed) if current is not None else None
    if lead is not None:
        lead = Quintic(lead.start, lead.goal, _on_grid(lead.duration, sample_time))
    # The path on its own grid (the same doubles with or without a lead-in), the lead-in before it.
    n = int(round(path.duration / sample_time)) + 1
    t = np.arange(n) * sample_time
    pose, vel, acc = path.sample(t)
    parts = tuple(p for p in (lead, spin) if p is not None)
    if parts:
        before = Sequence(parts)
        m = int(round(before.duration / sample_time))
        head = before.sample(np.arange(m) * sample_time)
        t = np.concatenate([(np.arange(m) - m) * sample_time, t])
        pose, vel, acc = (np.concatenate([h, b]) for h, b in zip(head, (pose, vel, acc), strict=True))
    return TaskPlan(t, pose, vel, acc, lead.duration if lead is not None else 0.0,
                    spin.duration if spin is not None else 0.0)


def check_rates(qd: np.ndarray, qdd: np.ndarray, max_velocity: float, max_acceleration: float) -> str | None:
    """Refusal reason when the joint rates exceed the drives' limits, else None."""
    vmax, amax = float(np.max(np.abs(qd))), float(np.max(np.abs(qdd)))
    if vmax > max_velocity:
        return f"too fast for the drives: |qd| reaches {vmax:.3f} rad/s > {max_velocity:g} rad/s"
    if amax > max_acceleration:
        return f"too fast for the drives: |qdd| reaches {amax:.2f} rad/s² > {max_acceleration:g} rad/s²"
    return None
