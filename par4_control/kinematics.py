"""Kinematics of the par4 4-DOF parallel robot (paper eq. 1-8 and Appendix A, corrected).

Frames (REP 103): base frame O at the centre of the fixed base, z up; the arms hang below it, so
the platform works at z < 0. Arm i's shoulder B_i sits at radius r, angle alpha_i = (2i-1) pi/4;
the arm turns in the vertical plane through B_i and O, and q_i > 0 points it below the base:

    A_i = B_i + L1 (cos q_i u_i - sin q_i z),   u_i = (cos alpha_i, sin alpha_i, 0).

The platform is articulated: a lower bar carrying the ball joints of arms 3 and 4 translates with
the control point P = (x, y, z); an upper bar carrying arms 1 and 2 is held by parallelogram bars of
length h that turn by theta, so it sits at P + h (-sin theta, cos theta, 0). Read off Appendix A:

    D_1 = P + ( d/2 + d_1,  h_1) + h s(theta)      D_2 = P + (-d/2 - d_2,  h_2) + h s(theta)
    D_3 = P + (-d/2 - d_3, -h_3)                   D_4 = P + ( d/2 + d_4, -h_4)

with s(theta) = (-sin theta, cos theta, 0). Squaring |A_i D_i| = L2 (eq. 1) gives eq. 2 with

    E_i = 2 L1 z,   F_i = 2 L1 (B_i - D_i) . u_i,   G_i = |B_i - D_i|^2_xy + z^2 + L1^2 - L2^2.

Corrections to the paper, kept here because they decide the numbers: Appendix A prints E_3 = 2 L3 Z
and E_4 = 2 L4 Z (both are 2 L1 Z); F_4 has cos alpha_3 on its d_4 term (cos alpha_4); G_4 uses F_3
(F_4); and G_i is written as -E_i sin q_i - F_i cos q_i, circular for IK - the explicit G_i above is
what eq. 2 needs. The elbow-out root of eq. 3 is the paper's minus sign.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from typing import Any

import numpy as np

from .config import ConfigError, subtree

ALPHA = np.array([(2 * i - 1) * np.pi / 4 for i in range(1, 5)])
# Which arms ride on the upper bar that the parallelogram moves by h s(theta).
ON_UPPER_BAR = np.array([1.0, 1.0, 0.0, 0.0])
# Newton's start for FK without a warm start, and the stand-in pose for rows that failed IK.
HOME_GUESS = np.array([0.0, 0.0, -0.5, 0.0])


class PoseStatus(IntEnum):
    """Per-pose IK verdict; the numbers are par4_msgs/srv/SolveIK's constants."""

    OK = 0
    UNREACHABLE = 1
    NEAR_SINGULAR = 2
    JOINT_LIMIT = 3
    NON_FINITE = 4


@dataclass(frozen=True)
class Geometry:
    """Table 1 in metres; the numbers are config/par4.yaml's `geometry.*` (Robot.from_params)."""

    l1: float
    l2: float
    r: float
    d: float
    h: float
    d_i: tuple[float, ...]
    h_i: tuple[float, ...]

    @property
    def shoulders(self) -> np.ndarray:
        """B_i, shape (4, 3)."""
        return np.stack([self.r * np.cos(ALPHA), self.r * np.sin(ALPHA), np.zeros(4)], axis=1)

    @property
    def platform_offsets(self) -> np.ndarray:
        """D_i - P at theta = 0 without the parallelogram term, shape (4, 3)."""
        d2, di, hi = self.d / 2, np.asarray(self.d_i), np.asarray(self.h_i)
        return np.stack(
            [
                np.array([d2 + di[0], -d2 - di[1], -d2 - di[2], d2 + di[3]]),
                np.array([hi[0], hi[1], -hi[2], -hi[3]]),
                np.zeros(4),
            ],
            axis=1,
        )


@dataclass(frozen=True)
class Limits:
    """Joint and workspace limits (rad) and the largest accepted cond(J), from config/par4.yaml's
    `limits.*` (Robot.from_params)."""

    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    theta_min: float
    theta_max: float
    cond_max: float


@dataclass(frozen=True)
class Robot:
    """Geometry plus limits: what every kinematic call needs."""

    geometry: Geometry
    limits: Limits

    @staticmethod
    def from_params(params: dict[str, Any]) -> Robot:
        """Build from flat node parameters (`geometry.*`, `limits.*`); ConfigError names the bad key."""
        try:
            g = subtree(params, "geometry")
            lim = subtree(params, "limits")
            geometry = Geometry(
                l1=_one(g["l1"], "geometry.l1"), l2=_one(g["l2"], "geometry.l2"), r=_one(g["r"], "geometry.r"),
                d=_one(g["d"], "geometry.d"), h=_one(g["h"], "geometry.h"),
                d_i=_four(g["d_i"], "geometry.d_i"), h_i=_four(g["h_i"], "geometry.h_i"),
            )
            limits = Limits(
                q_min=_four(lim["q_min"], "limits.q_min"), q_max=_four(lim["q_max"], "limits.q_max"),
                theta_min=_one(lim["theta_min"], "limits.theta_min"),
                theta_max=_one(lim["theta_max"], "limits.theta_max"),
                cond_max=_one(lim["cond_max"], "limits.cond_max"),
            )
        except KeyError as exc:
            raise ConfigError(f"missing parameter {exc}") from exc
        if min(geometry.l1, geometry.l2, geometry.r) <= 0:
            raise ConfigError("geometry lengths must be positive")
        if any(a >= b for a, b in zip(limits.q_min, limits.q_max, strict=True)) or limits.theta_min >= limits.theta_max:
            raise ConfigError("limits: every minimum must be below its maximum")
        if limits.cond_max < 1.0:
            raise ConfigError(f"limits.cond_max must be >= 1 (cond(J) >= 1), got {limits.cond_max}")
        return Robot(geometry, limits)


def _one(value: Any, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a finite number, got {value!r}") from exc
    if not math.isfinite(out):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    return out


def _four(value: Any, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be 4 finite numbers, got {value!r}") from exc
    if arr.shape != (4,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be 4 finite numbers, got {value!r}")
    return tuple(float(v) for v in arr)


# --------------------------------------------------------------------------------------------
# Points of the mechanism


def platform_points(geo: Geometry, pose: np.ndarray) -> np.ndarray:
    """D_i for poses (N, 4) -> (N, 4 arms, 3)."""
    pose = np.atleast_2d(pose)
    x, y, z, th = pose.T
    pts = np.empty((pose.shape[0], 4, 3))
    off = geo.platform_offsets
    pts[..., 0] = x[:, None] + off[:, 0] - ON_UPPER_BAR * geo.h * np.sin(th)[:, None]
    pts[..., 1] = y[:, None] + off[:, 1] + ON_UPPER_BAR * geo.h * np.cos(th)[:, None]
    pts[..., 2] = z[:, None]
    return pts


def elbow_points(geo: Geometry, q: np.ndarray) -> np.ndarray:
    """A_i for joint angles (N, 4) -> (N, 4, 3)."""
    q = np.atleast_2d(q)
    b = geo.shoulders
    c, s = np.cos(q), np.sin(q)
    pts = np.empty((q.shape[0], 4, 3))
    pts[..., 0] = b[:, 0] + geo.l1 * c * np.cos(ALPHA)
    pts[..., 1] = b[:, 1] + geo.l1 * c * np.sin(ALPHA)
    pts[..., 2] = -geo.l1 * s
    return pts


def closure(geo: Geometry, pose: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Loop-closure residual |A_i D_i| - L2 in metres, (N, 4)."""
    return np.linalg.norm(elbow_points(geo, q) - platform_points(geo, pose), axis=-1) - geo.l2


# --------------------------------------------------------------------------------------------
# Inverse kinematics (eq. 2-3)
#
# The batch paths below work arm-major: every per-arm quantity is a contiguous (4, N) array and
# every per-pose one an (N,) array, so each line is one vectorised pass without (N, 4, 3)
# temporaries, einsum or batched LAPACK. The (N, 4, 3) helpers above stay for callers and tests.


@dataclass
class IKResult:
    """Joint solutions for N poses; q is NaN-free: failed rows hold zeros and a status != OK."""

    q: np.ndarray  # (N, 4) rad
    status: np.ndarray  # (N,) PoseStatus values
    reason: list[str]
    qd: np.ndarray | None = None  # (N, 4) rad/s
    qdd: np.ndarray | None = None  # (N, 4) rad/s²

    @property
    def ok(self) -> np.ndarray:
        return self.status == PoseStatus.OK


class _Consts:
    """Per-arm constants of a Geometry as (4, 1) columns (broadcast against (4, N))."""

    def __init__(self, geo: Geometry) -> None:
        b, off = geo.shoulders, geo.platform_offsets
        col = lambda v: np.ascontiguousarray(np.asarray(v, dtype=float).reshape(4, 1))  # noqa: E731
        self.ca, self.sa = col(np.cos(ALPHA)), col(np.sin(ALPHA))
        # B_i - D_i = k - P (+ the parallelogram term on arms 1, 2)
        self.kx, self.ky = col(b[:, 0] - off[:, 0]), col(b[:, 1] - off[:, 1])
        self.l1, self.l2, self.h = float(geo.l1), float(geo.l2), float(geo.h)
        self.l1ca, self.l1sa = self.l1 * self.ca, self.l1 * self.sa
        self.upper = np.flatnonzero(ON_UPPER_BAR)  # arms on the upper bar, here [0, 1]
        if not np.array_equal(self.upper, [0, 1]):  # pragma: no cover - fixed by the mechanism
            raise AssertionError("the closed forms below assume arms 1 and 2 ride on the upper bar")


@lru_cache(maxsize=16)
def _consts_cached(geo: Geometry) -> _Consts:
    return _Consts(geo)


def _consts(geo: Geometry) -> _Consts:
    try:
        return _consts_cached(geo)
    except TypeError:  # a Geometry built with lists is not hashable
        return _Consts(geo)


def _columns(pose: np.ndarray) -> tuple[np.ndarray, ...]:
    """(N, 4) -> contiguous x, y, z, theta, sin theta, cos theta, each (N,)."""
    cols = np.array(pose, dtype=float, order="C", ndmin=2).T.copy()
    x, y, z, th = cols
    return x, y, z, th, np.sin(th), np.cos(th)


def _bd(k: _Consts, x, y, sth, cth) -> tuple[np.ndarray, np.ndarray]:
    """(B_i - D_i)_x, _y, (4, N)."""
    bdx = k.kx - x
    bdy = k.ky - y
    bdx[:2] += k.h * sth
    bdy[:2] -= k.h * cth
    return bdx, bdy


class _Arms:
    """w = A_i - D_i and the scalars of the constraint Jacobians for a batch, all (4, N).

    Phi_i = |w_i|² - L2²: A = dPhi/dP has rows -2 [w_x, w_y, w_z, kappa_i] and B = dPhi/dq is
    diag(-2 beta), with beta_i = L1 (s_i w.u_i + c_i w_z) and kappa_i = w . dD_i/dtheta =
    -h (w_x cos theta + w_y sin theta) on arms 1, 2 (0 on arms 3, 4).
    """

    __slots__ = ("c", "s", "wx", "wy", "wz", "beta", "kappa")

    def __init__(self, k: _Consts, bdx, bdy, z, sth, cth, c, s) -> None:
        self.c, self.s = c, s
        lc = k.l1 * c
        self.wx = bdx + k.ca * lc
        self.wy = bdy + k.sa * lc
        self.wz = -k.l1 * s - z
        wu = self.wx * k.ca + self.wy * k.sa
        self.beta = k.l1 * (s * wu + c * self.wz)
        self.kappa = -k.h * (self.wx[:2] * cth + self.wy[:2] * sth)  # (2, N): arms 1, 2

    def matrices(self, idx: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """constraint_jacobians' (A (N, 4, 4), diag B (N, 4)), or those of the poses `idx`."""
        pick = (lambda a: a) if idx is None else (lambda a: a[:, idx])
        wx = pick(self.wx)
        a_mat = np.empty((wx.shape[1], 4, 4))
        a_mat[..., 0] = -2.0 * wx.T
        a_mat[..., 1] = -2.0 * pick(self.wy).T
        a_mat[..., 2] = -2.0 * pick(self.wz).T
        a_mat[..., 3] = 0.0
        a_mat[:, :2, 3] = -2.0 * pick(self.kappa).T
        return a_mat, -2.0 * pick(self.beta).T

    def cond_upper_bound(self) -> np.ndarray:
        """||M||_F ||M^-1||_F >= cond(J) with M = J^-1 = -B^-1 A (rows [w_i, kappa_i] / beta_i).

        Closed form from the adjugate of the 4x4 [w_i, kappa_i] (kappa_3 = kappa_4 = 0): with
        n = w_3 x w_4, m = w_1 x w_2, v = kappa_2 w_1 - kappa_1 w_2, det = v . n, the columns of
        adj have squared norms kappa_2² |n|² + (w_2.n)², kappa_1² |n|² + (w_1.n)²,
        |w_4 x v|² + (w_4.m)², |w_3 x v|² + (w_3.m)². It exceeds cond(J) by at least 2 / cond, so
        `bound <= cond_max` decides `cond <= cond_max` exactly; NaN/inf at singular poses.
        """
        wx, wy, wz, beta, kap = self.wx, self.wy, self.wz, self.beta, self.kappa
        k1, k2 = kap[0], kap[1]
        b2 = beta * beta
        wsq = wx * wx + wy * wy + wz * wz
        fro_m = (wsq[0] + k1 * k1) / b2[0] + (wsq[1] + k2 * k2) / b2[1] + wsq[2] / b2[2] + wsq[3] / b2[3]
        x1, x2, x3, x4 = wx
        y1, y2, y3, y4 = wy
        z1, z2, z3, z4 = wz
        nx, ny, nz = y3 * z4 - z3 * y4, z3 * x4 - x3 * z4, x3 * y4 - y3 * x4
        mx, my, mz = y1 * z2 - z1 * y2, z1 * x2 - x1 * z2, x1 * y2 - y1 * x2
        vx, vy, vz = k2 * x1 - k1 * x2, k2 * y1 - k1 * y2, k2 * z1 - k1 * z2
        det = vx * nx + vy * ny + vz * nz
        nn = nx * nx + ny * ny + nz * nz
        p1n, p2n = x1 * nx + y1 * ny + z1 * nz, x2 * nx + y2 * ny + z2 * nz
        p3m, p4m = x3 * mx + y3 * my + z3 * mz, x4 * mx + y4 * my + z4 * mz

        def cross_sq(ax, ay, az):
            cx, cy, cz = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
            return cx * cx + cy * cy + cz * cz

        adj = (
            b2[0] * (k2 * k2 * nn + p2n * p2n) + b2[1] * (k1 * k1 * nn + p1n * p1n)
            + b2[2] * (cross_sq(x4, y4, z4) + p4m * p4m) + b2[3] * (cross_sq(x3, y3, z3) + p3m * p3m)
        )
        return np.sqrt(fro_m * adj) / np.abs(det)


def _ik_arrays(k: _Consts, x, y, z, sth, cth):
    """Eq. 2-3 arm-major: q, discriminant, B - D and cos q, sin q, all (4, N)."""
    bdx, bdy = _bd(k, x, y, sth, cth)
    e = (2.0 * k.l1) * z
    f = (2.0 * k.l1) * (bdx * k.ca + bdy * k.sa)
    g = bdx * bdx
    g += bdy * bdy
    g += z * z + (k.l1 * k.l1 - k.l2 * k.l2)
    disc = e * e + f * f - g * g
    root = np.sqrt(np.maximum(disc, 0.0))
    # tan(q/2) = (-E - root) / (G - F) = (G + F) / (root - E) (product of the two roots of
    # (G - F) t^2 + 2 E t + (G + F) = 0). Below the base E < 0 and the second form has no
    # cancellation, while the first loses up to ~1e-12 relative when G ~ F and root ~ -E.
    if (e <= 0.0).all():
        num = g + f
        den = root - e
    else:
        below = e <= 0.0
        num = np.where(below, g + f, -e - root)
        den = np.where(below, root - e, g - f)
    # q = 2 atan2(num, den) wrapped to (-pi, pi] is atan2 of the double angle (the sign of the
    # (num, den) pair drops out); the same half-angle gives cos q and sin q without trigonometry.
    n2, d2 = num * num, den * den
    r2 = n2 + d2
    cn = d2 - n2
    sn = 2.0 * num * den
    if not r2.all():  # 0/0: atan2(0, +0) = 0 as in the half-angle form
        zero = r2 == 0.0
        cn[zero], sn[zero], r2[zero] = 1.0, 0.0, 1.0
    q = np.arctan2(sn, cn)
    inv = 1.0 / r2
    return q, disc, bdx, bdy, cn * inv, sn * inv


def ik_raw(geo: Geometry, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow-out q of eq. 3 for poses (N, 4) and the discriminant E^2 + F^2 - G^2 (< 0: no root).

    E_i = 2 L1 z, F_i = 2 L1 (B_i - D_i) . u_i, G_i = |B_i - D_i|^2_xy + z^2 + L1^2 - L2^2, and
    q_i = 2 atan((-E_i - sqrt(E_i^2 + F_i^2 - G_i^2)) / (G_i - F_i)) in (-pi, pi].
    """
    x, y, z, _, sth, cth = _columns(pose)
    q, disc, *_ = _ik_arrays(_consts(geo), x, y, z, sth, cth)
    return np.ascontiguousarray(q.T), np.ascontiguousarray(disc.T)


def _arms_at(geo: Geometry, pose: np.ndarray, q: np.ndarray) -> tuple[_Consts, _Arms, tuple]:
    k = _consts(geo)
    x, y, z, th, sth, cth = _columns(pose)
    qa = np.array(q, dtype=float, ndmin=2).T.copy()
    bdx, bdy = _bd(k, x, y, sth, cth)
    return k, _Arms(k, bdx, bdy, z, sth, cth, np.cos(qa), np.sin(qa)), (sth, cth)


def constraint_jacobians(geo: Geometry, pose: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = dPhi/dP (N, 4, 4) and the diagonal of B = dPhi/dq (N, 4), Phi_i = |A_i - D_i|^2 - L2^2."""
    _, arms, _ = _arms_at(geo, pose, q)
    return arms.matrices()


def _elbow_derivative(geo: Geometry, q: np.ndarray, order: int = 1) -> np.ndarray:
    """d^order A_i / d q_i^order, (N, 4, 3)."""
    c, s = np.cos(q), np.sin(q)
    if order == 1:
        radial, vertical = -s, -c
    else:
        radial, vertical = -c, s
    out = np.empty((q.shape[0], 4, 3))
    out[..., 0] = geo.l1 * radial * np.cos(ALPHA)
    out[..., 1] = geo.l1 * radial * np.sin(ALPHA)
    out[..., 2] = geo.l1 * vertical
    return out


def jacobian(geo: Geometry, pose: np.ndarray, q: np.ndarray) -> np.ndarray:
    """J = -A^-1 B (eq. 7): Pdot = J qdot, (N, 4, 4)."""
    a_mat, b_diag = constraint_jacobians(geo, pose, q)
    return -np.linalg.solve(a_mat, b_diag[:, :, None] * np.eye(4)[None])


def _rates(k: _Consts, arms: _Arms, sth, cth, vel, acc) -> tuple[np.ndarray, np.ndarray | None]:
    """Arm-major qdot and qddot (4, N) from pose rates vel, acc given as contiguous (4, N) rows.

    Phi_i = 0 differentiated once:  -beta qd = w.v + kappa thd, and twice:
    -beta qdd + |wdot|² + w.a'' qd² - w.D_thth thd² - w.Pdd - kappa thdd = 0, with
    wdot = a' qd - Ddot, a' = L1 (-s u, -c), a'' = L1 (-c u, s), D_thth = h (sin th, -cos th, 0).
    """
    vx, vy, vz, thd = vel
    wx, wy, wz, beta, kap, c, s = arms.wx, arms.wy, arms.wz, arms.beta, arms.kappa, arms.c, arms.s
    with np.errstate(all="ignore"):
        num = wx * vx + wy * vy + wz * vz
        num[:2] += kap * thd
        qd = num / beta
        np.negative(qd, out=qd)
        if acc is None:
            return qd, None
        ax, ay, az, thdd = acc
        lsq = (k.l1 * s) * qd
        wdx = -k.ca * lsq - vx
        wdy = -k.sa * lsq - vy
        wdz = (-k.l1 * c) * qd - vz
        hthd = k.h * thd
        wdx[:2] += hthd * cth
        wdy[:2] += hthd * sth
        wu = wx * k.ca + wy * k.sa
        rest = wdx * wdx + wdy * wdy + wdz * wdz
        rest += (k.l1 * (s * wz - c * wu)) * (qd * qd)
        rest -= wx * ax + wy * ay + wz * az
        rest[:2] -= (k.h * (wx[:2] * sth - wy[:2] * cth)) * (thd * thd) + kap * thdd
        qdd = rest / beta
    return qd, qdd


def joint_rates(
    geo: Geometry, pose: np.ndarray, q: np.ndarray, pose_vel: np.ndarray,
    pose_acc: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """qdot = -B^-1 A Pdot and, with Pddot, qddot from the second derivative of Phi = 0.

    d²Phi_i/dt² = 2 w.(a' qdd - D_P Pdd) + 2|wdot|² + 2 w.(a'' qd² - D_thth thd²) = 0,
    w = A_i - D_i, a' and a'' the derivatives of A_i in q_i, D_thth that of D_i in theta.
    """
    k, arms, (sth, cth) = _arms_at(geo, pose, q)
    vel = np.array(pose_vel, dtype=float, ndmin=2).T.copy()
    acc = None if pose_acc is None else np.array(pose_acc, dtype=float, ndmin=2).T.copy()
    qd, qdd = _rates(k, arms, sth, cth, vel, acc)
    return np.ascontiguousarray(qd.T), None if qdd is None else np.ascontiguousarray(qdd.T)


# Poses per vectorised pass. (4, CHUNK) float64 temporaries of 32 KB stay in cache and under
# glibc's mmap threshold, so they are recycled by malloc instead of being mapped and page-faulted
# afresh for every operation: one pass over 8000 poses took ~1.5x as long (and ~10x the page
# faults) as 8 passes of 1024. It also bounds the memory of a 200000-pose request.
CHUNK = 1024


def solve_ik(
    robot: Robot, pose: np.ndarray, pose_vel: np.ndarray | None = None,
    pose_acc: np.ndarray | None = None,
) -> IKResult:
    """IK of N poses with the workspace checks; every failed pose says why, none yields NaN."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    n = pose.shape[0]
    if pose.ndim != 2 or pose.shape[1] != 4:
        raise ValueError(f"poses must be (N, 4) [x, y, z, theta], got shape {pose.shape}")
    rates: list[np.ndarray | None] = []
    for arr in (pose_vel, pose_acc):
        if arr is not None:
            arr = np.atleast_2d(np.asarray(arr, dtype=float))
            if arr.shape != pose.shape:
                raise ValueError(f"velocities/accelerations must match poses {pose.shape}, got {arr.shape}")
        rates.append(arr)
    vel = rates[0]
    acc = rates[1] if vel is not None else None
    result = IKResult(q=np.empty((n, 4)), status=np.zeros(n, dtype=np.uint8), reason=[""] * n)
    if vel is not None:
        result.qd = np.empty((n, 4))
        result.qdd = None if acc is None else np.empty((n, 4))
    k = _consts(robot.geometry)
    with np.errstate(all="ignore"):
        for lo in range(0, n, CHUNK):
            hi = min(n, lo + CHUNK)
            _solve_chunk(k, robot.limits, pose[lo:hi], rates[0], rates[1], vel is not None, acc is not None,
                         result, lo, hi)
    return result


def _solve_chunk(k: _Consts, lim: Limits, pose, vel_all, acc_all, want_vel, want_acc, result, lo, hi) -> None:
    """solve_ik on poses lo:hi, written into `result` (q, status, reason and rates)."""
    # Arm-major copies: (4, m) rows x, y, z, theta (and their rates), non-finite rows zeroed.
    cols = pose.T.copy()
    finite = np.isfinite(cols).all(axis=0)
    for arr in (vel_all, acc_all):  # a non-finite acceleration refuses the pose even without velocities
        if arr is not None:
            finite &= np.isfinite(arr[lo:hi]).all(axis=1)
    all_finite = bool(finite.all())
    if not all_finite:
        cols[:, ~finite] = 0.0
    x, y, z, th = cols
    sth, cth = np.sin(th), np.cos(th)
    q, disc, bdx, bdy, c, s = _ik_arrays(k, x, y, z, sth, cth)
    arms = _Arms(k, bdx, bdy, z, sth, cth, c, s)
    bound = arms.cond_upper_bound()

    status, reason = result.status[lo:hi], result.reason
    checks = [
        (None if all_finite else ~finite, PoseStatus.NON_FINITE,
         lambda i: "pose, velocity or acceleration is not finite"),
        ((disc < 0).any(axis=0), PoseStatus.UNREACHABLE,
         lambda i: f"unreachable: no real root for arm(s) {_arms(disc[:, i] < 0)}"),
        ((th < lim.theta_min) | (th > lim.theta_max), PoseStatus.JOINT_LIMIT,
         lambda i: f"theta {th[i]:.4f} rad outside [{lim.theta_min}, {lim.theta_max}]"),
        (((q < np.reshape(lim.q_min, (4, 1))) | (q > np.reshape(lim.q_max, (4, 1)))).any(axis=0),
         PoseStatus.JOINT_LIMIT,
         lambda i: f"joint limit: q = {np.round(q[:, i], 4).tolist()} rad outside the configured range"),
    ]
    bad = np.zeros(hi - lo, dtype=bool)
    for mask, code, why in checks:
        if mask is None or not mask.any():
            continue
        for i in np.flatnonzero(mask & ~bad):
            status[i] = code
            reason[lo + i] = why(i)
        bad |= mask
    # cond(J) <= bound, so only poses whose bound exceeds cond_max need the exact value.
    doubtful = ~(bound <= lim.cond_max) & ~bad
    if doubtful.any():
        for i, cond in _exact_cond(arms, np.flatnonzero(doubtful)):
            if not cond <= lim.cond_max:
                status[i] = PoseStatus.NEAR_SINGULAR
                reason[lo + i] = f"near-singular: cond(J) = {cond:.3g} > {lim.cond_max:g}"
                bad[i] = True
    qd = qdd = None
    if want_vel:
        vel = vel_all[lo:hi].T.copy()
        acc = acc_all[lo:hi].T.copy() if want_acc else None
        if not all_finite:
            vel[:, ~finite] = 0.0
            if acc is not None:
                acc[:, ~finite] = 0.0
        qd, qdd = _rates(k, arms, sth, cth, vel, acc)
        # Finite but absurd pose rates can overflow qd or qd² in qdd: refuse rather than return inf/NaN.
        blown = ~np.isfinite(qd).all(axis=0)
        if qdd is not None:
            blown |= ~np.isfinite(qdd).all(axis=0)
        if blown.any():
            for i in np.flatnonzero(blown & ~bad):
                status[i] = PoseStatus.NON_FINITE
                reason[lo + i] = "joint velocity or acceleration is not finite: pose rates too large"
                bad[i] = True
    any_bad = bool(bad.any())

    def put(out: np.ndarray, arr: np.ndarray) -> None:  # (4, m) -> rows lo:hi, zeros where failed
        out[lo:hi] = arr.T
        if any_bad:
            out[lo:hi][bad] = 0.0

    put(result.q, q)
    if qd is not None:
        put(result.qd, qd)
    if qdd is not None:
        put(result.qdd, qdd)


def _arms(mask: np.ndarray) -> str:
    return ", ".join(str(i + 1) for i in np.flatnonzero(mask))


def _exact_cond(arms: _Arms, idx: np.ndarray) -> list[tuple[int, float]]:
    """(pose index, cond(J)) for the poses `idx` of a batch, by _jacobian_cond."""
    if idx.size == 0:
        return []
    cond = _jacobian_cond(*arms.matrices(idx))
    return list(zip(idx.tolist(), cond.tolist(), strict=True))


def _jacobian_cond(a_mat: np.ndarray, b_diag: np.ndarray) -> np.ndarray:
    """cond(J) per pose; inf at a parallel (A) or serial (B) singularity.

    cond(J) = cond(J^-1) and J^-1 = -B^-1 A is A with its rows scaled by 1/B_ii, so no inverse
    is needed: the eigenvalues of (B^-1 A)^T (B^-1 A) give the singular values squared. Rows
    with a zero B_ii (or any non-finite entry) are inf without reaching LAPACK, which raises
    LinAlgError on NaN input.
    """
    cond = np.full(a_mat.shape[0], np.inf)
    with np.errstate(all="ignore"):
        inv_j = a_mat / b_diag[:, :, None]
        gram = np.einsum("nki,nkj->nij", inv_j, inv_j)
        fin = np.isfinite(gram).all(axis=(1, 2))
        if fin.any():
            lam = np.linalg.eigvalsh(gram[fin])
            c = np.sqrt(lam[:, -1] / lam[:, 0])
            cond[fin] = np.where(np.isfinite(c) & (lam[:, 0] > 0), c, np.inf)
    return cond


# --------------------------------------------------------------------------------------------
# Forward kinematics (eq. 8 with rho = 1 is Newton's method on the closure equations)


@dataclass
class FKResult:
    pose: np.ndarray  # (N, 4)
    converged: np.ndarray  # (N,) bool
    iterations: int
    residual: np.ndarray  # (N,) max |closure| in m


FK_TOL = 1e-12  # m² on sum |Phi_i| (Phi = |A - D|² - L2²), i.e. ~1e-12 m on the rod lengths
FK_MAX_ITER = 30


@dataclass(frozen=True)
class ClosureConstants:
    """A Geometry as plain floats for close_pose: L1, L2² and per arm (B_i x, y; u_i x, y; D_i - P
    at theta = 0, x, y; the upper-bar lever h, 0 on the lower bar)."""

    l1: float
    l2sq: float
    arms: tuple[tuple[float, float, float, float, float, float, float], ...]

    @staticmethod
    def of(geo: Geometry) -> ClosureConstants:
        arms = tuple(
            (float(b[0]), float(b[1]), math.cos(a), math.sin(a), float(o[0]), float(o[1]), float(u * geo.h))
            for b, a, o, u in zip(geo.shoulders, ALPHA, geo.platform_offsets, ON_UPPER_BAR, strict=True)
        )
        return ClosureConstants(float(geo.l1), float(geo.l2) ** 2, arms)


class Closure:
    """close_pose's answer: the pose and, at it, what the simulator's model reuses (w_i = A_i - D_i,
    dPhi/dpose rows, per-arm sin q, cos q, u_i, lever, and sin/cos theta)."""

    __slots__ = ("converged", "pose", "sc", "w", "rows", "arms", "iterations")

    def __init__(self, converged: bool, pose: list[float], sc: tuple[float, float], w: list, rows: list,
                 arms: list, iterations: int) -> None:
        self.converged, self.pose, self.sc, self.w, self.rows, self.arms = converged, pose, sc, w, rows, arms
        self.iterations = iterations


def close_pose(k: ClosureConstants, q: list[float], pose: list[float], tol: float = FK_TOL,
               max_iter: int = FK_MAX_ITER) -> Closure:
    """The closure equations solved for one pose: Newton on Phi_i = |A_i - D_i|² - L2² = 0 from
    `pose` at joint angles q, on Python floats (no per-operation array overhead: ~10 us, which the
    simulator's every sub-step can afford). Converged when sum |Phi_i| < tol (m²). This is the one
    solver of the closure: solve_fk runs it per pose, the simulator's model (par4_control.dynamics)
    on every configuration. ValueError for an infinite joint angle."""
    l1, l2sq = k.l1, k.l2sq
    elbows = []  # (A_i - offset_i of D_i, sin q_i, cos q_i, u_i, upper-bar lever)
    for qi, (bx, by, ux, uy, ox, oy, uh) in zip(q, k.arms, strict=True):
        c, s = math.cos(qi), math.sin(qi)
        elbows.append((bx + l1 * c * ux - ox, by + l1 * c * uy - oy, -l1 * s, s, c, ux, uy, uh))
    x, y, z, th = pose
    st = ct = math.nan
    rows: list[list[float]] = []
    ws: list[tuple[float, float, float]] = []
    for it in range(1, max_iter + 1):
        st, ct = math.sin(th), math.cos(th)
        rows, phi, ws, worst = [], [], [], 0.0
        for ax, ay, az, _s, _c, _ux, _uy, uh in elbows:
            wx, wy, wz = ax - x + uh * st, ay - y - uh * ct, az - z  # w = A_i - D_i
            f = wx * wx + wy * wy + wz * wz - l2sq
            worst += abs(f)  # a sum, so that NaN never passes the test below
            ws.append((wx, wy, wz))
            phi.append(f)
            rows.append([-2.0 * wx, -2.0 * wy, -2.0 * wz, 2.0 * uh * (wx * ct + wy * st)])
        if worst < tol:
            return Closure(True, [x, y, z, th], (st, ct), ws, rows, elbows, it)
        step = _solve4(rows, phi)
        if step is None:
            return Closure(False, [x, y, z, th], (st, ct), ws, rows, elbows, it)
        x, y, z, th = x - step[0], y - step[1], z - step[2], th - step[3]
    return Closure(False, [x, y, z, th], (st, ct), ws, rows, elbows, max_iter)


def _eliminate(m: list[list[float]]) -> bool:
    """Gaussian elimination with partial pivoting of the 4 rows of `m` (4 x (4 + k), in place) to
    upper triangular form; False where a pivot vanishes (or is NaN). One order of operations for
    _solve4 and _inv4, which the compiled core repeats."""
    width = len(m[0])
    for col in range(4):
        piv = col
        for r in range(col + 1, 4):
            if abs(m[r][col]) > abs(m[piv][col]):
                piv = r
        if not abs(m[piv][col]) > 1e-300:  # also refuses NaN
            return False
        m[col], m[piv] = m[piv], m[col]
        pr = m[col]
        for r in range(col + 1, 4):
            row = m[r]
            f = row[col] / pr[col]
            for k in range(col + 1, width):
                row[k] -= f * pr[k]
    return True


def _solve4(a: list[list[float]], b: list[float]) -> list[float] | None:
    """x with a x = b for a 4x4 `a` (rows), by Gauss elimination with partial pivoting.

    Plain floats: for one 4x4 system numpy's call overhead is several times the arithmetic.
    """
    m = [a[0] + [b[0]], a[1] + [b[1]], a[2] + [b[2]], a[3] + [b[3]]]
    if not _eliminate(m):
        return None
    x = [0.0, 0.0, 0.0, 0.0]
    for r in range(3, -1, -1):
        row = m[r]
        acc = row[4]
        for k in range(r + 1, 4):
            acc -= row[k] * x[k]
        x[r] = acc / row[r]
    return x


def _inv4(a: list[list[float]]) -> list[list[float]] | None:
    """a^-1 (rows) for a 4x4 `a` (rows): _solve4's elimination on [a | I], then one back
    substitution per column; None where a pivot vanishes.

    Plain floats, an explicit order of operations: the simulator's compiled core
    (native/plant_core) repeats it operation for operation, so both give the same bits (LAPACK's
    result would depend on the BLAS kernel the machine picks).
    """
    m = [a[0] + [1.0, 0.0, 0.0, 0.0], a[1] + [0.0, 1.0, 0.0, 0.0],
         a[2] + [0.0, 0.0, 1.0, 0.0], a[3] + [0.0, 0.0, 0.0, 1.0]]
    if not _eliminate(m):
        return None
    out = [[0.0] * 4 for _ in range(4)]
    for j in range(4):
        for r in range(3, -1, -1):
            row = m[r]
            acc = row[4 + j]
            for k in range(r + 1, 4):
                acc -= row[k] * out[k][j]
            out[r][j] = acc / row[r]
    return out


def solve_fk(
    geo: Geometry, q: np.ndarray, guess: np.ndarray | None = None, tol: float = FK_TOL,
    max_iter: int = FK_MAX_ITER,
) -> FKResult:
    """Platform pose from joint angles by Newton on Phi(P, q) = 0 (close_pose, pose by pose),
    warm-started from `guess` (default HOME_GUESS); tol is close_pose's, on sum |Phi_i| (m²)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n = q.shape[0]
    pose = np.tile(HOME_GUESS, (n, 1)) if guess is None else np.atleast_2d(guess).astype(float).copy()
    if pose.shape[0] != n:
        pose = np.broadcast_to(pose, (n, 4)).copy()
    k = _closure_constants(geo)
    l2 = math.sqrt(k.l2sq)
    out = np.empty((n, 4))
    residual = np.full(n, np.inf)
    iterations = 0
    for i in range(n):
        qi = q[i].tolist()
        if not all(math.isfinite(v) for v in qi):  # nonsense joints: not converged, quietly
            out[i] = np.nan
            continue
        c = close_pose(k, qi, pose[i].tolist(), tol, max_iter)
        out[i] = c.pose  # where Newton stopped, when it did not converge
        iterations = max(iterations, c.iterations)
        if c.converged:  # w_i at the returned pose: |w_i| - L2 is the closure residual
            residual[i] = max(abs(math.sqrt(wx * wx + wy * wy + wz * wz) - l2) for wx, wy, wz in c.w)
    converged = residual < 1e-9
    if not converged.all():  # how far from closed the others stopped (NaN for nonsense joints)
        with np.errstate(all="ignore"):
            residual[~converged] = np.abs(closure(geo, out[~converged], q[~converged])).max(axis=1)
    return FKResult(pose=out, converged=converged, iterations=iterations, residual=residual)


@lru_cache(maxsize=16)
def _closure_constants_cached(geo: Geometry) -> ClosureConstants:
    return ClosureConstants.of(geo)


def _closure_constants(geo: Geometry) -> ClosureConstants:
    try:
        return _closure_constants_cached(geo)
    except TypeError:  # a Geometry built with lists is not hashable
        return ClosureConstants.of(geo)
