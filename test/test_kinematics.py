"""Kinematics of par4 (paper section 2.1 and Appendix A): IK, FK, Jacobian, joint rates, checks.

The geometry is pinned to the paper by re-deriving q from Appendix A's E_i, F_i as printed (with
the two typos corrected) rather than from the library's own points; everything else checks the
library against itself through independent routes (FK by Newton, finite differences).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from par4_control.config import ConfigError, load_node_params
from par4_control.kinematics import (
    HOME_GUESS,
    Geometry,
    Limits,
    PoseStatus,
    Robot,
    closure,
    ik_raw,
    jacobian,
    joint_rates,
    solve_fk,
    solve_ik,
)

PARAMS = load_node_params("ik_service")
ROBOT = Robot.from_params(PARAMS)
GEO = ROBOT.geometry
# Joint limits opened up so that the workspace boundary (not the joint limits) decides.
WIDE = Robot(GEO, Limits(q_min=(-3.0,) * 4, q_max=(3.0,) * 4, theta_min=-3.0, theta_max=3.0, cond_max=200.0))


def grid() -> np.ndarray:
    x = np.linspace(-0.2, 0.2, 9)
    z = np.linspace(-0.62, -0.36, 8)
    th = np.linspace(-0.7, 0.7, 7)
    return np.stack(np.meshgrid(x, x, z, th, indexing="ij"), axis=-1).reshape(-1, 4)


def circle(n: int = 8000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 38: P = (0.1 cos wt, 0.1 sin wt, -0.5), theta = 0, w = 0.2 pi, sampled every 5 ms."""
    w = 0.2 * np.pi
    t = np.arange(n) * 0.005
    c, s, zero = np.cos(w * t), np.sin(w * t), np.zeros(n)
    pose = np.stack([0.1 * c, 0.1 * s, zero - 0.5, zero], axis=1)
    vel = np.stack([-0.1 * w * s, 0.1 * w * c, zero, zero], axis=1)
    acc = np.stack([-0.1 * w * w * c, -0.1 * w * w * s, zero, zero], axis=1)
    return pose, vel, acc


def ok_grid_poses() -> tuple[np.ndarray, np.ndarray]:
    poses = grid()
    res = solve_ik(ROBOT, poses)
    return poses[res.ok], res.q[res.ok]


# --------------------------------------------------------------------------------------------
# IK <-> FK


def test_grid_has_plenty_of_ok_poses_with_rotation():
    poses, _ = ok_grid_poses()
    assert len(poses) >= 1000
    assert np.count_nonzero(np.abs(poses[:, 3]) > 0.1) >= 500
    assert np.count_nonzero(poses[:, 3] < -0.1) >= 200 and np.count_nonzero(poses[:, 3] > 0.1) >= 200


def test_fk_of_ik_is_identity_over_the_workspace_grid():
    poses, q = ok_grid_poses()
    assert np.abs(closure(GEO, poses, q)).max() < 1e-12  # IK closes every loop
    fk = solve_fk(GEO, q)  # batched, from the home guess
    assert fk.converged.all()
    np.testing.assert_allclose(fk.pose, poses, rtol=0, atol=1e-9)
    assert fk.residual.max() < 1e-12


def test_fk_single_pose_from_home_and_warm_agree_with_batch():
    poses, q = ok_grid_poses()
    rng = np.random.default_rng(7)
    for i in rng.choice(len(q), 40, replace=False):
        cold = solve_fk(GEO, q[i])
        warm = solve_fk(GEO, q[i], guess=poses[i] + 1e-3)
        assert cold.converged.all() and warm.converged.all()
        assert warm.iterations <= cold.iterations
        np.testing.assert_allclose(cold.pose[0], poses[i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(warm.pose[0], poses[i], rtol=0, atol=1e-9)


def test_fk_of_nonsense_joints_does_not_converge_and_does_not_raise():
    for q in ([np.nan] * 4, [np.inf, 0, 0, 0]):
        fk = solve_fk(GEO, q)
        assert not fk.converged.any()


def test_ik_raw_is_in_range_and_matches_solve_ik():
    poses, q = ok_grid_poses()
    q_raw, disc = ik_raw(GEO, poses)
    assert q_raw.shape == disc.shape == (len(poses), 4)
    assert (disc >= 0).all()
    assert np.all((q_raw > -np.pi) & (q_raw <= np.pi))
    np.testing.assert_array_equal(q_raw, q)


# --------------------------------------------------------------------------------------------
# Jacobian (eq. 7) and joint rates


def test_jacobian_matches_finite_differences_of_fk_and_ik():
    poses, q = ok_grid_poses()
    rng = np.random.default_rng(1)
    idx = rng.choice(len(q), 25, replace=False)
    h = 1e-6
    jac = jacobian(GEO, poses[idx], q[idx])
    for k, i in enumerate(idx):
        fd_fk = np.empty((4, 4))  # dP/dq by FK
        fd_ik = np.empty((4, 4))  # dq/dP by IK
        for j in range(4):
            e = np.eye(4)[j] * h
            plus = solve_fk(GEO, q[i] + e, guess=poses[i])
            minus = solve_fk(GEO, q[i] - e, guess=poses[i])
            assert plus.converged.all() and minus.converged.all()
            fd_fk[:, j] = (plus.pose[0] - minus.pose[0]) / (2 * h)
            q_plus, _ = ik_raw(GEO, poses[i] + e)
            q_minus, _ = ik_raw(GEO, poses[i] - e)
            fd_ik[:, j] = (q_plus[0] - q_minus[0]) / (2 * h)
        scale = np.abs(jac[k]).max()
        np.testing.assert_allclose(jac[k], fd_fk, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(jac[k] @ fd_ik, np.eye(4), rtol=0, atol=1e-6)


def trajectory(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth path through the workspace that also turns the platform; pose, rate, acceleration."""
    w = 1.3
    s1, c1, s2, c2 = np.sin(w * t), np.cos(w * t), np.sin(2 * w * t), np.cos(2 * w * t)
    pose = np.stack([0.08 * c1, 0.06 * s2, -0.5 + 0.04 * s1, 0.4 * s1], axis=1)
    vel = np.stack([-0.08 * w * s1, 0.12 * w * c2, 0.04 * w * c1, 0.4 * w * c1], axis=1)
    acc = np.stack([-0.08 * w * w * c1, -0.24 * w * w * s2, -0.04 * w * w * s1, -0.4 * w * w * s1], axis=1)
    return pose, vel, acc


def test_trajectory_derivatives_are_consistent():
    t = np.linspace(0.0, 5.0, 51)
    h = 1e-6
    p0, v0, a0 = trajectory(t)
    np.testing.assert_allclose((trajectory(t + h)[0] - trajectory(t - h)[0]) / (2 * h), v0, atol=1e-8)
    np.testing.assert_allclose((trajectory(t + h)[1] - trajectory(t - h)[1]) / (2 * h), a0, atol=1e-8)


def test_joint_rates_match_finite_differences_along_a_trajectory():
    t = np.linspace(0.0, 5.0, 201)
    h = 1e-6
    pose, vel, acc = trajectory(t)
    res = solve_ik(ROBOT, pose, vel, acc)
    assert res.ok.all(), set(res.reason)
    assert np.count_nonzero(np.abs(pose[:, 3]) > 0.1) > 100
    plus = solve_ik(ROBOT, *trajectory(t + h))
    minus = solve_ik(ROBOT, *trajectory(t - h))
    assert plus.ok.all() and minus.ok.all()
    qd_fd = (plus.q - minus.q) / (2 * h)
    qdd_fd = (plus.qd - minus.qd) / (2 * h)
    np.testing.assert_allclose(res.qd, qd_fd, rtol=0, atol=1e-7 * max(1.0, np.abs(res.qd).max()))
    np.testing.assert_allclose(res.qdd, qdd_fd, rtol=0, atol=1e-6 * max(1.0, np.abs(res.qdd).max()))
    # the public joint_rates gives the same, and qd = J^-1 Pdot (eq. 4)
    qd, qdd = joint_rates(GEO, pose, res.q, vel, acc)
    np.testing.assert_allclose(qd, res.qd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qdd, res.qdd, rtol=1e-12, atol=1e-12)
    jac = jacobian(GEO, pose, res.q)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", jac, res.qd), vel, atol=1e-10)
    qd_only, none = joint_rates(GEO, pose, res.q, vel)
    assert none is None
    np.testing.assert_allclose(qd_only, res.qd, rtol=1e-12, atol=1e-12)


def test_velocities_without_accelerations_give_qd_only():
    pose, vel, _ = circle(50)
    res = solve_ik(ROBOT, pose, vel)
    assert res.qd is not None and res.qdd is None
    assert solve_ik(ROBOT, pose).qd is None


# --------------------------------------------------------------------------------------------
# The paper's circle (eq. 38)


def test_circle_of_eq_38_is_entirely_reachable():
    pose, vel, acc = circle()
    res = solve_ik(ROBOT, pose, vel, acc)
    assert res.ok.all()
    assert res.reason == [""] * len(pose)
    assert np.all(res.q > np.array(ROBOT.limits.q_min)) and np.all(res.q < np.array(ROBOT.limits.q_max))
    assert np.abs(closure(GEO, pose, res.q)).max() < 1e-12
    for arr in (res.q, res.qd, res.qdd):
        assert np.isfinite(arr).all()
    # a circle at constant speed: the joints move, none stalls or jumps between samples
    assert np.abs(np.diff(res.q, axis=0)).max() < 0.01
    assert np.abs(res.qd).max() > 0.01


# --------------------------------------------------------------------------------------------
# Refusals: every failed pose says why and yields zeros, never NaN


def assert_refused(res, i: int, code: PoseStatus, word: str) -> None:
    assert res.status[i] == code, (res.status[i], res.reason[i])
    assert word in res.reason[i] and len(res.reason[i]) > len(word)
    assert np.all(res.q[i] == 0.0)
    for arr in (res.qd, res.qdd):
        if arr is not None:
            assert np.all(arr[i] == 0.0)


def assert_nan_free(res) -> None:
    for arr in (res.q, res.qd, res.qdd):
        if arr is not None:
            assert np.isfinite(arr).all()


@pytest.mark.parametrize("pose", [[1.0, 0.0, -0.5, 0.0], [0.0, 0.0, -1.5, 0.0], [0.5, 0.5, -0.3, 0.2],
                                  [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, -0.25, 0.0], [1e6, -1e6, 1e6, 0.0]])
def test_unreachable_poses_are_refused(pose):
    res = solve_ik(ROBOT, [pose], [[0.1, 0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0, 0.0]])
    assert_refused(res, 0, PoseStatus.UNREACHABLE, "unreachable")
    assert_nan_free(res)


def boundary_z() -> float:
    """z of the workspace boundary below the centre (disc -> 0 for arms 3, 4), by bisection."""
    lo, hi = -0.6, -0.8
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ik_raw(GEO, [[0.0, 0.0, mid, 0.0]])[1].min() >= 0 else (lo, mid)
    return lo


def test_cond_explodes_at_the_stretched_boundary_and_is_refused():
    zb = boundary_z()
    conds = []
    for dz in (1e-3, 1e-5, 1e-7):
        pose = np.array([[0.0, 0.0, zb + dz, 0.0]])
        q, disc = ik_raw(GEO, pose)
        assert disc.min() >= 0
        conds.append(np.linalg.cond(jacobian(GEO, pose, q)[0]))
        # with the joint limits out of the way the pose is refused as near-singular ...
        res = solve_ik(WIDE, pose, [[0.01, 0, 0, 0]], [[0, 0, 0, 0]])
        assert_refused(res, 0, PoseStatus.NEAR_SINGULAR, "near-singular")
        assert f"cond(J) = {conds[-1]:.3g}" in res.reason[0]
        assert_nan_free(res)
        # ... and with the configured limits the stretched arms are past q_max first
        res = solve_ik(ROBOT, pose)
        assert_refused(res, 0, PoseStatus.JOINT_LIMIT, "joint limit")
    # a serial singularity: cond(J) grows like 1 / sqrt(distance to the boundary)
    assert conds[0] > 200 and conds[1] > 5 * conds[0] and conds[2] > 5 * conds[1]
    # just beyond the boundary there is no root at all
    res = solve_ik(WIDE, [[0.0, 0.0, zb - 1e-6, 0.0]])
    assert_refused(res, 0, PoseStatus.UNREACHABLE, "unreachable")
    # and well inside, the same robot accepts the pose
    assert solve_ik(WIDE, [[0.0, 0.0, zb + 0.05, 0.0]]).ok.all()


def test_near_singular_decision_is_exact_cond_of_j():
    """The cheap screen on cond(J) must decide exactly as cond(J) itself, on both sides of cond_max."""
    poses, q = ok_grid_poses()
    cond = np.linalg.cond(jacobian(GEO, poses, q))
    # The cut halfway into a real gap near the median: the grid is symmetric, so equal values pair
    # up, and a cut on one of them would be decided by rounding (which differs between machines).
    c = np.sort(cond)
    gaps = np.flatnonzero(np.diff(c) > 1e-6 * c[1:])
    i = gaps[np.argmin(np.abs(gaps - len(c) // 2))]
    cut = float((c[i] + c[i + 1]) / 2)
    robot = Robot(GEO, replace(ROBOT.limits, cond_max=cut))
    res = solve_ik(robot, poses)
    np.testing.assert_array_equal(res.status == PoseStatus.NEAR_SINGULAR, cond > cut)
    assert 0 < np.count_nonzero(res.ok) < len(poses)
    for i in np.flatnonzero(~res.ok)[:20]:
        assert res.reason[i] == f"near-singular: cond(J) = {cond[i]:.3g} > {cut:g}"
    # a hair either side of one pose's own cond(J)
    i = int(np.argmax(cond))
    for factor, expect in ((1 - 1e-9, PoseStatus.NEAR_SINGULAR), (1 + 1e-9, PoseStatus.OK)):
        r = solve_ik(Robot(GEO, replace(ROBOT.limits, cond_max=cond[i] * factor)), poses[i : i + 1])
        assert r.status[0] == expect


def test_theta_and_joint_limits_are_refused():
    lim = ROBOT.limits
    poses = [
        [0.0, 0.0, -0.5, lim.theta_max + 0.01],  # platform turned too far
        [0.0, 0.0, -0.5, lim.theta_min - 0.01],
        [0.0, 0.0, -0.62, 0.0],  # arms down past q_max
        [0.0, 0.0, -0.34, 0.0],  # arms up past q_min
    ]
    res = solve_ik(ROBOT, poses, np.ones((4, 4)), np.ones((4, 4)))
    assert_refused(res, 0, PoseStatus.JOINT_LIMIT, "theta")
    assert_refused(res, 1, PoseStatus.JOINT_LIMIT, "theta")
    assert_refused(res, 2, PoseStatus.JOINT_LIMIT, "joint limit")
    assert_refused(res, 3, PoseStatus.JOINT_LIMIT, "joint limit")
    q_wide = solve_ik(WIDE, poses[2:]).q
    assert (q_wide[0] > lim.q_max[0]).any() and (q_wide[1] < lim.q_min[0]).any()
    assert_nan_free(res)


def test_non_finite_inputs_are_refused_and_the_rest_is_solved():
    pose, vel, acc = circle(8)
    pose[1, 0] = np.nan
    pose[2, 2] = np.inf
    pose[3, 3] = -np.inf
    vel[4, 1] = np.nan
    acc[5, 3] = np.inf
    res = solve_ik(ROBOT, pose, vel, acc)
    for i in (1, 2, 3, 4, 5):
        assert_refused(res, i, PoseStatus.NON_FINITE, "not finite")
    assert res.ok[[0, 6, 7]].all()
    assert_nan_free(res)
    alone = solve_ik(ROBOT, pose[[0, 6, 7]], vel[[0, 6, 7]], acc[[0, 6, 7]])
    np.testing.assert_array_equal(res.q[[0, 6, 7]], alone.q)
    np.testing.assert_array_equal(res.qdd[[0, 6, 7]], alone.qdd)
    # a non-finite acceleration refuses the pose even when only positions are asked for
    res = solve_ik(ROBOT, pose[:1], None, np.full((1, 4), np.nan))
    assert_refused(res, 0, PoseStatus.NON_FINITE, "not finite")


def test_overflowing_rates_are_refused_not_returned_as_inf():
    pose, vel, acc = circle(3)
    vel[1] = [1e300, 0.0, 0.0, 0.0]
    res = solve_ik(ROBOT, pose, vel, acc)
    assert_refused(res, 1, PoseStatus.NON_FINITE, "not finite")
    assert res.ok[[0, 2]].all()
    assert_nan_free(res)


def test_mixed_batch_large_and_chunked_keeps_order():
    """Batches longer than the internal chunk keep every pose's own verdict and values."""
    poses = grid()
    poses[::97] = np.nan
    poses[5::101, 0] = 2.0
    res = solve_ik(ROBOT, poses)
    assert_nan_free(res)
    for i in np.random.default_rng(3).choice(len(poses), 60, replace=False):
        one = solve_ik(ROBOT, poses[i : i + 1])
        assert one.status[0] == res.status[i] and one.reason[0] == res.reason[i]
        np.testing.assert_array_equal(one.q[0], res.q[i])
    assert all(bool(r) == (s != PoseStatus.OK) for r, s in zip(res.reason, res.status, strict=True))


def test_bad_shapes_raise_value_error():
    with pytest.raises(ValueError):
        solve_ik(ROBOT, np.zeros((3, 3)))
    with pytest.raises(ValueError):
        solve_ik(ROBOT, np.zeros((3, 4)), np.zeros((2, 4)))
    with pytest.raises(ValueError):
        solve_ik(ROBOT, np.zeros((3, 4)), np.zeros((3, 4)), np.zeros((3, 5)))


def test_single_pose_accepts_a_flat_vector():
    res = solve_ik(ROBOT, [0.1, 0.0, -0.5, 0.0])
    assert res.q.shape == (1, 4) and res.ok.all()
    np.testing.assert_array_equal(res.q, solve_ik(ROBOT, [[0.1, 0.0, -0.5, 0.0]]).q)


# --------------------------------------------------------------------------------------------
# Appendix A, as printed, pins the geometry


def appendix_a_ef(geo: Geometry, pose) -> tuple[list[float], list[float]]:
    """E_i, F_i of the paper's Appendix A, typed from the text; corrected: E3 = E4 = 2 L1 Z (printed
    2 L3 Z, 2 L4 Z) and F4's d4 term with cos alpha4 (printed cos alpha3)."""
    X, Y, Z, th = pose
    L1, r, d, h = geo.l1, geo.r, geo.d, geo.h
    d1, d2, d3, d4 = geo.d_i
    h1, h2, h3, h4 = geo.h_i
    a1, a2, a3, a4 = [(2 * i - 1) * math.pi / 4 for i in range(1, 5)]
    cos, sin = math.cos, math.sin
    E = [2 * L1 * Z] * 4
    F1 = (2 * L1 * r - 2 * L1 * X * cos(a1) - L1 * d * cos(a1) - 2 * L1 * d1 * cos(a1) - 2 * L1 * Y * sin(a1)
          - 2 * L1 * h1 * sin(a1) + 2 * L1 * h * cos(a1) * sin(th) - 2 * L1 * h * sin(a1) * cos(th))
    F2 = (2 * L1 * r - 2 * L1 * X * cos(a2) + L1 * d * cos(a2) + 2 * L1 * d2 * cos(a2) - 2 * L1 * Y * sin(a2)
          - 2 * L1 * h2 * sin(a2) + 2 * L1 * h * cos(a2) * sin(th) - 2 * L1 * h * sin(a2) * cos(th))
    F3 = (2 * L1 * r - 2 * L1 * X * cos(a3) + L1 * d * cos(a3) + 2 * L1 * d3 * cos(a3) - 2 * L1 * Y * sin(a3)
          + 2 * L1 * h3 * sin(a3))
    F4 = (2 * L1 * r - 2 * L1 * X * cos(a4) - L1 * d * cos(a4) - 2 * L1 * d4 * cos(a4) - 2 * L1 * Y * sin(a4)
          + 2 * L1 * h4 * sin(a4))
    return E, [F1, F2, F3, F4]


def ball_joints(geo: Geometry, pose) -> list[tuple[float, float]]:
    """D_i in the base frame from Figure 2c: arms 1, 2 on the bar the parallelogram (length h)
    carries; d_i along x, h_i along y from the platform's corners at +-d/2."""
    X, Y, _, th = pose
    hx, hy = -geo.h * math.sin(th), geo.h * math.cos(th)
    (d1, d2, d3, d4), (h1, h2, h3, h4) = geo.d_i, geo.h_i
    return [
        (X + geo.d / 2 + d1 + hx, Y + h1 + hy),
        (X - geo.d / 2 - d2 + hx, Y + h2 + hy),
        (X - geo.d / 2 - d3, Y - h3),
        (X + geo.d / 2 + d4, Y - h4),
    ]


def paper_q(geo: Geometry, pose) -> tuple[list[float], list[float], list[float]]:
    """q_i by eq. 3 (the minus root) from Appendix A's E_i, F_i and G_i = |B_i D_i|^2 + L1^2 - L2^2,
    which is what eq. 2 becomes when |A_i D_i| = L2 is expanded (the appendix's G_i is circular)."""
    E, F = appendix_a_ef(geo, pose)
    Z = pose[2]
    q, G = [], []
    for i, (dx, dy) in enumerate(ball_joints(geo, pose)):
        a = (2 * (i + 1) - 1) * math.pi / 4
        bx, by = geo.r * math.cos(a), geo.r * math.sin(a)
        g = (bx - dx) ** 2 + (by - dy) ** 2 + Z**2 + geo.l1**2 - geo.l2**2
        G.append(g)
        disc = E[i] ** 2 + F[i] ** 2 - g**2
        qi = 2 * math.atan2(-E[i] - math.sqrt(max(disc, 0.0)), g - F[i])
        q.append(math.remainder(qi, 2 * math.pi))  # 2 atan lands in (-2 pi, 2 pi]
    return q, E, F


def test_appendix_a_reproduces_ik_raw():
    poses, q_lib = ok_grid_poses()
    rng = np.random.default_rng(11)
    for i in rng.choice(len(poses), 200, replace=False):
        q, E, F = paper_q(GEO, poses[i].tolist())
        np.testing.assert_allclose(q, q_lib[i], rtol=0, atol=1e-12)
        # eq. 2 holds with the appendix's E, F and the library's q: the appendix's
        # "G_i = -E_i sin q_i - F_i cos q_i" is then the explicit G_i
        G_paper = [-E[k] * math.sin(q_lib[i][k]) - F[k] * math.cos(q_lib[i][k]) for k in range(4)]
        x, y, z, th = poses[i]
        g_explicit = [
            (GEO.r * math.cos(a) - dx) ** 2 + (GEO.r * math.sin(a) - dy) ** 2 + z**2 + GEO.l1**2 - GEO.l2**2
            for a, (dx, dy) in zip([(2 * k - 1) * math.pi / 4 for k in range(1, 5)],
                                   ball_joints(GEO, poses[i].tolist()), strict=True)
        ]
        np.testing.assert_allclose(G_paper, g_explicit, rtol=0, atol=1e-12)


def test_appendix_a_typos_would_change_the_answer():
    """The printed F4 (cos alpha3 on d4) differs from the corrected one by 4 L1 d4 cos(pi/4):
    the corrected form is what agrees with the mechanism (and the library)."""
    pose = [0.05, -0.03, -0.5, 0.2]
    _, F = appendix_a_ef(GEO, pose)
    a3, a4 = 5 * math.pi / 4, 7 * math.pi / 4
    printed_f4 = F[3] + 2 * GEO.l1 * GEO.d_i[3] * math.cos(a4) - 2 * GEO.l1 * GEO.d_i[3] * math.cos(a3)
    assert abs(printed_f4 - F[3]) == pytest.approx(4 * GEO.l1 * GEO.d_i[3] * math.cos(math.pi / 4))
    q_lib = ik_raw(GEO, [pose])[0][0]
    E = 2 * GEO.l1 * pose[2]
    dx, dy = ball_joints(GEO, pose)[3]
    g = (GEO.r * math.cos(a4) - dx) ** 2 + (GEO.r * math.sin(a4) - dy) ** 2 + pose[2] ** 2 + GEO.l1**2 - GEO.l2**2
    q_printed = 2 * math.atan2(-E - math.sqrt(E * E + printed_f4**2 - g * g), g - printed_f4)
    assert abs(q_printed - q_lib[3]) > 1e-3


def test_circle_start_matches_appendix_a():
    """The plant's initial pose (0.1, 0, -0.5, 0), the circle's start: q by the paper's formulas."""
    q, _, _ = paper_q(GEO, [0.1, 0.0, -0.5, 0.0])
    res = solve_ik(ROBOT, [0.1, 0.0, -0.5, 0.0])
    np.testing.assert_allclose(res.q[0], q, rtol=0, atol=1e-12)
    # symmetric mechanism: on the x axis arms 1 and 4, 2 and 3 mirror only without the parallelogram
    # offset; the offset (h on arms 1, 2) breaks it, which the numbers must show
    assert abs(q[0] - q[3]) > 1e-3


# --------------------------------------------------------------------------------------------
# Configuration


def test_from_params_reads_the_yaml():
    table_1 = Geometry(l1=0.181, l2=0.498, r=0.1365, d=0.080, h=0.080, d_i=(0.0207,) * 4, h_i=(0.0207,) * 4)
    assert ROBOT.geometry == table_1  # the paper's Table 1, in metres
    assert ROBOT.limits.cond_max == PARAMS["limits.cond_max"]
    assert ROBOT.limits.q_max == tuple(PARAMS["limits.q_max"])


@pytest.mark.parametrize(
    "change",
    [
        {"geometry.l1": None},  # missing
        {"limits.cond_max": None},
        {"geometry.d_i": [0.02, 0.02, 0.02]},  # 3 values
        {"geometry.h_i": [0.02, 0.02, float("nan"), 0.02]},
        {"limits.q_min": [-0.7, -0.7, -0.7, "x"]},
        {"geometry.l2": 0.0},
        {"geometry.r": -0.1},
        {"geometry.l1": "long"},
        {"geometry.h": float("nan")},
        {"limits.q_min": [0.8] * 4},  # above q_max
        {"limits.theta_max": -1.0},
        {"limits.cond_max": 0.5},
        {"limits.q_max": 0.78},  # a scalar, not 4 values
    ],
)
def test_from_params_refuses_bad_config(change):
    params = dict(PARAMS)
    for key, value in change.items():
        if value is None:
            del params[key]
        else:
            params[key] = value
    with pytest.raises(ConfigError):
        Robot.from_params(params)


def test_home_guess_is_inside_the_workspace():
    res = solve_ik(ROBOT, HOME_GUESS)
    assert res.ok.all()
    fk = solve_fk(GEO, res.q[0])
    np.testing.assert_allclose(fk.pose[0], HOME_GUESS, atol=1e-12)
