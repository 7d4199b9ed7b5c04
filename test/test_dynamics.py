"""par4_sim.model: closure, energy, the joint-space inertia of eq. 9 and the sign of every term."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from par4_control import kinematics as K
from par4_control.config import load_node_params
from par4_control.dynamics import ClosedChainModel, PhysicalParams
from par4_sim.faults import FaultState
from par4_sim.model import Integrator
from par4_sim.plant import Plant

PARAMS = load_node_params("plant")
ROBOT = K.Robot.from_params(PARAMS)
GEO = ROBOT.geometry
PHYS = PhysicalParams.from_params(PARAMS)
HOME = np.array([0.0, 0.0, -0.5, 0.0])


def _model(**changes: float) -> ClosedChainModel:
    return ClosedChainModel(ROBOT, replace(PHYS, **changes))


def _workspace(n: int = 5) -> np.ndarray:
    """A grid of reachable poses, (N, 4), ordered so that neighbours are close (warm starts)."""
    g = np.meshgrid(np.linspace(-0.1, 0.1, n), np.linspace(-0.1, 0.1, n), np.linspace(-0.56, -0.44, 3),
                    np.linspace(-0.4, 0.4, 3), indexing="ij")
    poses = np.stack([a.ravel() for a in g], axis=1)
    return poses[K.solve_ik(ROBOT, poses).ok]


def _ik(pose: np.ndarray) -> np.ndarray:
    res = K.solve_ik(ROBOT, pose)
    assert res.ok[0], res.reason[0]
    return res.q[0]


@pytest.fixture(scope="module")
def model() -> ClosedChainModel:
    return ClosedChainModel(ROBOT, PHYS)


def test_closure_matches_kinematics_and_velocity_map(model: ClosedChainModel) -> None:
    """The fast closure and velocity paths agree with kinematics.solve_fk/jacobian and with the null
    space of Pinocchio's own constraint Jacobian."""
    assert model.model.nv == 19 and sum(cm.residualSize() for cm in model.cmodels) == 15
    rng = np.random.default_rng(3)
    for pose in _workspace(3)[::7]:
        q = _ik(pose)
        assert np.allclose(model.configure(q), K.solve_fk(GEO, q).pose[0], atol=1e-11)
        assert model.closure_error() < 1e-11
        s = model.velocity_map(q)
        assert np.allclose(s[model.pose_idx], K.jacobian(GEO, pose, q)[0], atol=1e-9)
        qd = rng.normal(size=4)
        assert np.allclose(model.full_velocity(q, qd), s @ qd, atol=1e-12)


def test_closure_over_a_40_s_circle() -> None:
    """PD tracking the paper's circle for 40 s: the mechanism never opens by more than 1e-9 m."""
    plant = Plant(PARAMS, seed=0)
    t = np.arange(1, 8001) * plant.sample_time
    w = 0.2 * np.pi
    circle = [0.1 * np.cos(w * t), 0.1 * np.sin(w * t), np.full_like(t, -0.5), 0.05 * np.sin(w * t)]
    poses = np.stack(circle, axis=1)
    q_ref = K.solve_ik(ROBOT, poses).q
    s = plant.reset(poses[-1])
    worst, xy = 0.0, []
    for k in range(t.size):
        s = plant.step(650.0 * (q_ref[k] - s.q) - 6.0 * s.qd)
        worst = max(worst, plant.closure_error())
        xy.append(s.pose[:2])
    assert worst < 1e-9
    xy = np.array(xy)
    assert np.ptp(xy[:, 0]) > 0.19 and np.ptp(xy[:, 1]) > 0.19  # it really went round
    assert np.abs(s.pose - poses[-1]).max() < 5e-3


def _energy_error(step: float) -> tuple[float, float]:
    """Free motion, no friction, no torque, gravity on, 10 s: max |E - E0| and max kinetic energy."""
    # No stops (k = c = 0): they would hold the arms at 0.95 rad, far above the hanging equilibrium.
    m = _model(friction_scale=0.0, end_stop_stiffness=0.0, end_stop_damping=0.0, theta_stop_stiffness=0.0,
               theta_stop_damping=0.0)
    it = Integrator(m, step)
    # Near the stable equilibrium (arms hanging, q ~ 1.61 rad): from the working poses the unpowered
    # robot without stops falls through the workspace into a parallel singularity within a second.
    it.reset(np.array([1.76, 1.51, 1.66, 1.49]))
    e0 = sum(m.energy(it.q, it.qd))
    err = kmax = 0.0
    n = int(round(0.005 / step))
    for _ in range(2000):
        it.advance(np.zeros(4), n)
        kin, pot = m.energy(it.q, it.qd)
        err, kmax = max(err, abs(kin + pot - e0)), max(kmax, kin)
    return err, kmax


def test_energy_conserved_to_second_order() -> None:
    """Energy from Pinocchio's bodies (not from the integrator): the drift shrinks as h^2."""
    err1, kmax = _energy_error(1e-3)
    err2, _ = _energy_error(5e-4)
    assert kmax > 0.01  # it moved: ~0.02 J exchanged between potential and kinetic
    assert err1 / kmax < 2e-4  # 1.0e-4 measured at 1 kHz (calibrated masses; 2e-5 with the material estimates)
    assert 3.0 < err1 / err2 < 5.0  # order 2: halving h divides the error by 4


def test_mass_matrix_lumped_with_massless_lower_arms() -> None:
    """S^T M S equals I_arm + J^T M_platform J built by hand (also with payload and mass_scale)."""
    for scale, payload in ((1.0, 0.0), (1.3, 2.0)):
        m = _model(lower_arm_mass=0.0, mass_scale=scale, payload_mass=payload)
        p = m.params
        i_arm = p.reflected_inertia + scale * (p.upper_arm_inertia + p.upper_arm_mass * p.upper_arm_com**2)
        m_b, m_t, m_p = (scale * p.platform_base_mass + payload / 2, scale * p.platform_top_mass + payload / 2,
                         scale * p.platform_bar_mass)  # the payload is shared by both bars
        h = GEO.h
        for pose in _workspace(3)[::5]:
            q = _ik(pose)
            ds = np.array([-np.cos(pose[3]), -np.sin(pose[3]), 0.0])  # d s(theta) / d theta
            m_pl = np.zeros((4, 4))
            m_pl[:3, :3] = (m_b + m_t + m_p) * np.eye(3)  # all three translate with P...
            m_pl[:3, 3] = m_pl[3, :3] = (m_t * h + m_p * h / 2) * ds  # ...upper bar and rod also turn
            m_pl[3, 3] = m_t * h**2 + m_p * h**2 / 3
            j = K.jacobian(GEO, pose, q)[0]
            expected = i_arm * np.eye(4) + j.T @ m_pl @ j
            assert np.allclose(m.mass_matrix(q), expected, rtol=0, atol=1e-9)


def test_mass_matrix_spd_over_the_workspace(model: ClosedChainModel) -> None:
    p = model.params
    i_arm = p.reflected_inertia + p.upper_arm_inertia + p.upper_arm_mass * p.upper_arm_com**2
    for pose in _workspace(5):
        mm = model.mass_matrix(_ik(pose))
        assert np.array_equal(mm, mm.T) or np.allclose(mm, mm.T, rtol=0, atol=1e-15)
        # M - I_arm I is the (PSD) inertia of the lower arms and platform seen at the joints.
        assert np.linalg.eigvalsh(mm).min() >= i_arm - 1e-12


def test_dynamics_consistent_with_mass_matrix_and_gravity(model: ClosedChainModel) -> None:
    """At rest, eq. 9 reads M qdd = tau - G + J^T wrench (F_ext = -wrench: the wrench pushes)."""
    rng = np.random.default_rng(7)
    q = _ik(np.array([0.05, -0.03, -0.52, 0.2]))
    mm, g = model.mass_matrix(q), model.gravity(q)
    j = K.jacobian(GEO, model.pose, q)[0]
    tau, wrench = rng.normal(size=4), np.array([3.0, -2.0, 5.0, 0.4])
    assert np.allclose(model.forward_dynamics(q, np.zeros(4), g), 0.0, atol=1e-9)  # G holds it
    for w in (None, wrench):
        qdd = model.forward_dynamics(q, np.zeros(4), tau, w)
        rhs = tau - g + (0.0 if w is None else j.T @ w)
        assert np.allclose(mm @ qdd, rhs, rtol=1e-9, atol=1e-10)


def test_power_balance_with_friction_torque_and_wrench() -> None:
    """E(t) - E(0) = integral of qd.(tau - tau_f) + Pdot.wrench: every generalized force has its
    sign and its place."""
    m = ClosedChainModel(ROBOT, PHYS)
    it = Integrator(m, 2.5e-4)
    it.reset(_ik(HOME), np.array([0.5, -0.3, 0.2, 0.4]))
    tau, wrench = np.array([0.8, -1.2, 0.5, 0.9]), np.array([2.0, -1.0, 4.0, 0.3])
    e0, work = sum(m.energy(it.q, it.qd)), 0.0

    def power() -> float:
        pdot = m.full_velocity(it.q, it.qd)[m.pose_idx]
        return float(it.qd @ (tau - m.friction(it.qd)) + pdot @ wrench)

    p_old = power()
    for _ in range(400):  # 0.1 s, trapezoid rule on the power
        it.advance(tau, 1, wrench)
        p_new = power()
        work += 0.5 * it.h * (p_old + p_new)
        p_old = p_new
    delta = sum(m.energy(it.q, it.qd)) - e0
    assert abs(work) > 0.01
    assert abs(delta - work) < 2e-4 * abs(work)  # 6e-5 measured: O(h^2) quadrature and integration


def test_unpowered_platform_falls(model: ClosedChainModel) -> None:
    """alpha = 1, no friction, zero command at rest: gravity accelerates the platform down."""
    q = _ik(HOME)
    qdd = _model(friction_scale=0.0).forward_dynamics(q, np.zeros(4), np.zeros(4))
    pdd = K.jacobian(GEO, HOME, q)[0] @ qdd  # Jdot qd = 0 at rest
    assert pdd[2] < -1.0  # m/s², a good fraction of g (the rotors slow it)
    plant = Plant(PARAMS, seed=0)
    plant.set_faults(FaultState(friction_scale=0.0))
    s0 = plant.reset(HOME)
    s = plant.step(np.zeros(4))
    assert s.pose[2] < s0.pose[2] and np.all(s.qd_true > 0)  # q > 0 is down for every arm


def test_payload_and_mass_scale_at_run_time(model: ClosedChainModel) -> None:
    """A 2 kg payload (on both bars) adds J_z^T m g to G; mass_scale scales the link weights."""
    q = _ik(np.array([0.03, 0.02, -0.5, 0.1]))
    g0 = model.gravity(q)
    j = K.jacobian(GEO, model.pose, q)[0]
    model.update(payload_mass=2.0)
    try:
        assert np.allclose(model.gravity(q) - g0, 2.0 * PHYS.gravity * j[2], atol=1e-10)
        model.update(payload_mass=0.0, mass_scale=1.5)
        assert np.allclose(model.gravity(q), 1.5 * g0, atol=1e-10)
    finally:
        model.set_params(PHYS)
    assert np.allclose(model.gravity(q), g0, atol=1e-12)


def test_integrator_is_deterministic() -> None:
    """Same commands, same result bit for bit - even if the model is queried elsewhere meanwhile."""
    runs = []
    for meddle in (False, False, True):
        plant = Plant(PARAMS, seed=0)
        s = plant.reset()
        for k in range(50):
            s = plant.step(np.array([1.0, -0.5, 0.3, 0.2]) * np.sin(0.1 * k) - 1.0)
            if meddle and plant.model is not None:
                plant.model.mass_matrix(_ik(np.array([0.05, 0.05, -0.45, 0.3])))
        runs.append(np.concatenate([s.q_true, s.qd_true, s.pose]))
    assert np.array_equal(runs[0], runs[1])
    assert np.allclose(runs[0], runs[2], rtol=0, atol=1e-12)  # re-closed from its own pose: round-off


def test_the_simulator_and_solve_fk_solve_the_closure_with_one_solver(model: ClosedChainModel) -> None:
    """The model's configuration and kinematics.solve_fk are the same Newton (kinematics.close_pose):
    from the same start they land on the same pose to the bit, wherever the start is."""
    rng = np.random.default_rng(11)
    for pose in _workspace(3)[::5]:
        q = _ik(pose)
        start = pose + rng.normal(scale=2e-3, size=4)
        assert model.close_from(q.tolist(), start.tolist())
        fk = K.solve_fk(GEO, q, guess=start)
        assert fk.converged[0]
        assert model.pose.tolist() == fk.pose[0].tolist()
