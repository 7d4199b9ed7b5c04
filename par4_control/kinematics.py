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

from dataclasses import dataclass, field
from enum import IntEnum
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
    """Table 1 in metres."""

    l1: float = 0.181
    l2: float = 0.498
    r: float = 0.1365
    d: float = 0.080
    h: float = 0.080
    d_i: tuple[float, ...] = (0.0207,) * 4
    h_i: tuple[float, ...] = (0.0207,) * 4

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
    """Joint and workspace limits (rad) and the largest accepted cond(J)."""

    q_min: tuple[float, ...] = (-np.pi / 4,) * 4
    q_max: tuple[float, ...] = (np.pi / 4,) * 4
    theta_min: float = -np.pi / 4
    theta_max: float = np.pi / 4
    cond_max: float = 200.0


@dataclass(frozen=True)
class Robot:
    """Geometry plus limits: what every kinematic call needs."""

    geometry: Geometry = field(default_factory=Geometry)
    limits: Limits = field(default_factory=Limits)

    @staticmethod
    def from_params(params: dict[str, Any]) -> Robot:
        """Build from flat node parameters (`geometry.*`, `limits.*`)."""
        try:
            g = subtree(params, "geometry")
            lim = subtree(params, "limits")
            geometry = Geometry(
                l1=float(g["l1"]), l2=float(g["l2"]), r=float(g["r"]), d=float(g["d"]),
                h=float(g["h"]), d_i=_four(g["d_i"], "geometry.d_i"),
                h_i=_four(g["h_i"], "geometry.h_i"),
            )
            limits = Limits(
                q_min=_four(lim["q_min"], "limits.q_min"), q_max=_four(lim["q_max"], "limits.q_max"),
                theta_min=float(lim["theta_min"]), theta_max=float(lim["theta_max"]),
                cond_max=float(lim["cond_max"]),
            )
        except KeyError as exc:
            raise ConfigError(f"missing parameter {exc}") from exc
        if min(geometry.l1, geometry.l2, geometry.r) <= 0:
            raise ConfigError("geometry lengths must be positive")
        return Robot(geometry, limits)


def _four(value: Any, name: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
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


def ik_raw(geo: Geometry, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow-out q of eq. 3 for poses (N, 4) and the discriminant E^2 + F^2 - G^2 (< 0: no root)."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    dpts = platform_points(geo, pose)
    bd = geo.shoulders[None, :, :2] - dpts[..., :2]
    z = pose[:, 2:3]
    u = np.stack([np.cos(ALPHA), np.sin(ALPHA)], axis=1)
    e = 2.0 * geo.l1 * np.broadcast_to(z, (pose.shape[0], 4))
    f = 2.0 * geo.l1 * np.einsum("nij,ij->ni", bd, u)
    g = np.einsum("nij,nij->ni", bd, bd) + z**2 + geo.l1**2 - geo.l2**2
    disc = e * e + f * f - g * g
    root = np.sqrt(np.maximum(disc, 0.0))
    # tan(q/2) = (-E - sqrt(disc)) / (G - F); atan2 keeps G = F finite, then wrap to (-pi, pi].
    q = 2.0 * np.arctan2(-e - root, g - f)
    q = np.mod(q + np.pi, 2 * np.pi) - np.pi
    return q, disc


def constraint_jacobians(geo: Geometry, pose: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = dPhi/dP (N, 4, 4) and the diagonal of B = dPhi/dq (N, 4), Phi_i = |A_i - D_i|^2 - L2^2."""
    pose, q = np.atleast_2d(pose), np.atleast_2d(q)
    w = elbow_points(geo, q) - platform_points(geo, pose)  # (N, 4, 3)
    th = pose[:, 3]
    a_mat = np.empty((pose.shape[0], 4, 4))
    a_mat[..., :3] = -2.0 * w
    dd_dth = np.stack(
        [-geo.h * np.cos(th), -geo.h * np.sin(th), np.zeros_like(th)], axis=1
    )  # d s(theta) h / d theta, (N, 3)
    a_mat[..., 3] = -2.0 * np.einsum("nij,nj->ni", w, dd_dth) * ON_UPPER_BAR
    da_dq = _elbow_derivative(geo, q)
    b_diag = 2.0 * np.einsum("nij,nij->ni", w, da_dq)
    return a_mat, b_diag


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


def joint_rates(
    geo: Geometry, pose: np.ndarray, q: np.ndarray, pose_vel: np.ndarray,
    pose_acc: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """qdot = -B^-1 A Pdot and, with Pddot, qddot from the second derivative of Phi = 0.

    d²Phi_i/dt² = 2 w.(a' qdd - D_P Pdd) + 2|wdot|² + 2 w.(a'' qd² - D_thth thd²) = 0,
    w = A_i - D_i, a' and a'' the derivatives of A_i in q_i, D_thth that of D_i in theta.
    """
    pose, q = np.atleast_2d(pose), np.atleast_2d(q)
    pose_vel = np.atleast_2d(pose_vel)
    a_mat, b_diag = constraint_jacobians(geo, pose, q)
    qd = -np.einsum("nij,nj->ni", a_mat, pose_vel) / b_diag
    if pose_acc is None:
        return qd, None
    pose_acc = np.atleast_2d(pose_acc)
    w = elbow_points(geo, q) - platform_points(geo, pose)
    th, thd = pose[:, 3], pose_vel[:, 3]
    d_dot = np.repeat(pose_vel[:, None, :3], 4, axis=1).copy()
    d_dot[..., 0] += -geo.h * np.cos(th)[:, None] * thd[:, None] * ON_UPPER_BAR
    d_dot[..., 1] += -geo.h * np.sin(th)[:, None] * thd[:, None] * ON_UPPER_BAR
    w_dot = _elbow_derivative(geo, q) * qd[..., None] - d_dot
    d_thth = np.stack([geo.h * np.sin(th), -geo.h * np.cos(th), np.zeros_like(th)], axis=1)
    curv = _elbow_derivative(geo, q, 2) * (qd**2)[..., None] - (
        d_thth[:, None, :] * (thd**2)[:, None, None] * ON_UPPER_BAR[None, :, None]
    )
    rest = 2.0 * np.einsum("nij,nij->ni", w_dot, w_dot) + 2.0 * np.einsum("nij,nij->ni", w, curv)
    qdd = -(np.einsum("nij,nj->ni", a_mat, pose_acc) + rest) / b_diag
    return qd, qdd


def solve_ik(
    robot: Robot, pose: np.ndarray, pose_vel: np.ndarray | None = None,
    pose_acc: np.ndarray | None = None,
) -> IKResult:
    """IK of N poses with the workspace checks; every failed pose says why, none yields NaN."""
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    n = pose.shape[0]
    if pose.shape[1] != 4:
        raise ValueError(f"poses must be (N, 4) [x, y, z, theta], got shape {pose.shape}")
    status = np.full(n, PoseStatus.OK, dtype=np.uint8)
    reason = [""] * n
    finite = np.all(np.isfinite(pose), axis=1)
    for arr in (pose_vel, pose_acc):
        if arr is not None:
            arr = np.atleast_2d(np.asarray(arr, dtype=float))
            if arr.shape != pose.shape:
                raise ValueError(f"velocities/accelerations must match poses {pose.shape}, got {arr.shape}")
            finite &= np.all(np.isfinite(arr), axis=1)
    safe = np.where(finite[:, None], pose, 0.0)
    q, disc = ik_raw(robot.geometry, safe)
    lim = robot.limits
    a_mat, b_diag = constraint_jacobians(robot.geometry, safe, q)
    cond = _jacobian_cond(a_mat, b_diag)
    checks = [
        (~finite, PoseStatus.NON_FINITE, lambda i: "pose, velocity or acceleration is not finite"),
        (np.any(disc < 0, axis=1), PoseStatus.UNREACHABLE,
         lambda i: f"unreachable: no real root for arm(s) {_arms(disc[i] < 0)}"),
        ((safe[:, 3] < lim.theta_min) | (safe[:, 3] > lim.theta_max), PoseStatus.JOINT_LIMIT,
         lambda i: f"theta {safe[i, 3]:.4f} rad outside [{lim.theta_min}, {lim.theta_max}]"),
        (np.any((q < np.asarray(lim.q_min)) | (q > np.asarray(lim.q_max)), axis=1),
         PoseStatus.JOINT_LIMIT,
         lambda i: f"joint limit: q = {np.round(q[i], 4).tolist()} rad outside the configured range"),
        (~(cond <= lim.cond_max), PoseStatus.NEAR_SINGULAR,
         lambda i: f"near-singular: cond(J) = {cond[i]:.3g} > {lim.cond_max:g}"),
    ]
    for mask, code, why in checks:
        for i in np.flatnonzero(mask & (status == PoseStatus.OK)):
            status[i] = code
            reason[i] = why(i)
    good = status == PoseStatus.OK
    q = np.where(good[:, None], q, 0.0)
    result = IKResult(q=q, status=status, reason=reason)
    if pose_vel is not None:
        vel = np.where(good[:, None], np.atleast_2d(pose_vel), 0.0)
        acc = None if pose_acc is None else np.where(good[:, None], np.atleast_2d(pose_acc), 0.0)
        qd, qdd = joint_rates(robot.geometry, np.where(good[:, None], safe, HOME_GUESS), q, vel, acc)
        result.qd = np.where(good[:, None], qd, 0.0)
        result.qdd = None if qdd is None else np.where(good[:, None], qdd, 0.0)
    return result


def _arms(mask: np.ndarray) -> str:
    return ", ".join(str(i + 1) for i in np.flatnonzero(mask))


def _jacobian_cond(a_mat: np.ndarray, b_diag: np.ndarray) -> np.ndarray:
    """cond(J) per pose; inf at a parallel (A) or serial (B) singularity.

    cond(J) = cond(J^-1) and J^-1 = -B^-1 A is A with its rows scaled by 1/B_ii, so no inverse
    is needed: the eigenvalues of (B^-1 A)^T (B^-1 A) give the singular values squared.
    """
    with np.errstate(all="ignore"):
        inv_j = a_mat / b_diag[:, :, None]
        lam = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", inv_j, inv_j))
        cond = np.sqrt(lam[:, -1] / lam[:, 0])
    return np.where(np.isfinite(cond) & (lam[:, 0] > 0), cond, np.inf)


# --------------------------------------------------------------------------------------------
# Forward kinematics (eq. 8 with rho = 1 is Newton's method on the closure equations)


@dataclass
class FKResult:
    pose: np.ndarray  # (N, 4)
    converged: np.ndarray  # (N,) bool
    iterations: int
    residual: np.ndarray  # (N,) max |closure| in m


def solve_fk(
    geo: Geometry, q: np.ndarray, guess: np.ndarray | None = None, tol: float = 1e-12,
    max_iter: int = 30,
) -> FKResult:
    """Platform pose from joint angles by Newton on Phi(P, q) = 0, warm-started from `guess`."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n = q.shape[0]
    pose = np.tile(HOME_GUESS, (n, 1)) if guess is None else np.atleast_2d(guess).astype(float).copy()
    if pose.shape[0] != n:
        pose = np.broadcast_to(pose, (n, 4)).copy()
    a_pts = elbow_points(geo, q)
    it = 0
    for it in range(1, max_iter + 1):
        w = a_pts - platform_points(geo, pose)
        phi = np.einsum("nij,nij->ni", w, w) - geo.l2**2
        a_mat, _ = constraint_jacobians(geo, pose, q)
        step = np.linalg.solve(a_mat, phi[..., None])[..., 0]
        pose -= step
        if np.max(np.abs(step)) < tol:
            break
    residual = np.abs(closure(geo, pose, q)).max(axis=1)
    converged = np.isfinite(residual) & (residual < 1e-9)
    return FKResult(pose=pose, converged=converged, iterations=it, residual=residual)
