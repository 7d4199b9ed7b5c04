"""par4_sim.model's end stops: where they sit, what they push, and that no drive input ends the
simulation any more (before them, +-95 N·m for ~1 s drove the arms to q ~ 2 rad and raised
SimulationError)."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from par4_control import kinematics as K
from par4_control.config import ConfigError, load_node_params
from par4_control.dynamics import ClosedChainModel, PhysicalParams
from par4_sim.drives import DriveParams
from par4_sim.faults import FaultState
from par4_sim.plant import Plant

PARAMS = load_node_params("plant")
ROBOT = K.Robot.from_params(PARAMS)
GEO = ROBOT.geometry
PHYS = PhysicalParams.from_params(PARAMS)
Q_STOP = np.array(PHYS.end_stop_max)
TH_STOP = PHYS.theta_stop_max
HI = DriveParams.from_params(PARAMS).torque_limit[1]  # +95 N·m after the DAC (one code below)
# Penetration allowed past the stops in the adversarial runs below, at every sub-step (joints, theta):
# measured at most 0.033 and 0.053 rad with the nominal friction, 0.073 and 0.123 without any;
# test_the_stops_enclose_a_well_conditioned_region covers 0.15 rad.
PEN = (0.05, 0.08)
PEN_FRICTIONLESS = (0.1, 0.15)
MARGIN = 0.15


@pytest.fixture(scope="module")
def model() -> ClosedChainModel:
    return ClosedChainModel(ROBOT, PHYS)


def test_stops_lie_beyond_the_soft_limits_and_bad_ones_are_refused() -> None:
    lim = ROBOT.limits
    assert np.all(np.array(PHYS.end_stop_min) < lim.q_min) and np.all(Q_STOP > lim.q_max)
    assert PHYS.theta_stop_min < lim.theta_min and TH_STOP > lim.theta_max
    for bad in ({"end_stop_max": (0.7,) * 4}, {"theta_stop_min": -0.5}, {"end_stop_min": (1.0,) * 4},
                {"end_stop_stiffness": -1.0}, {"end_stop_substeps": 0}):
        with pytest.raises(ConfigError):
            ClosedChainModel(ROBOT, replace(PHYS, **bad))


def test_the_stops_enclose_a_well_conditioned_region() -> None:
    """Every closed pose (elbow out) with its joints and theta within the stops plus MARGIN is far
    from a singularity (one sign of det A, cond(J) ~ the soft limits' cond_max), while the same
    joint box without the theta stop reaches the parallel singularity near |theta| = pi/2."""
    rng = np.random.default_rng(0)
    n = 200_000
    poses = np.column_stack([rng.uniform(-0.45, 0.45, n), rng.uniform(-0.45, 0.45, n),
                             rng.uniform(-0.78, -0.05, n), rng.uniform(-np.pi, np.pi, n)])
    q, disc = K.ik_raw(GEO, poses)
    box = (disc >= 0).all(axis=1) & (np.abs(q) <= Q_STOP + MARGIN).all(axis=1)
    inside = box & (np.abs(poses[:, 3]) <= TH_STOP + MARGIN)
    assert inside.sum() > 3000
    a_mat, _ = K.constraint_jacobians(GEO, poses[inside], q[inside])
    assert np.linalg.det(a_mat).min() > 0.0  # home's sign: no parallel singularity in between
    assert np.linalg.cond(K.jacobian(GEO, poses[inside], q[inside])).max() < 500.0  # 250-360 measured
    beyond = box & ~inside
    assert np.linalg.cond(K.jacobian(GEO, poses[beyond], q[beyond])).max() > 1e5


def test_stiff_stops_are_integrated_with_margin() -> None:
    """omega h of the stiffest stop mode (joints and theta on their stops at once): over 2 at the
    plain 1 ms sub-step (unstable, hence end_stop_substeps), under 1 at the split one (limit 2)."""
    m = ClosedChainModel(ROBOT, PHYS)
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-0.3, 0.3, 4000), rng.uniform(-0.3, 0.3, 4000),
                             rng.uniform(-0.65, -0.25, 4000), rng.uniform(-1.0, 1.0, 4000)])
    ik = K.solve_ik(replace(ROBOT, limits=replace(ROBOT.limits, q_min=(-1.0,) * 4, q_max=(1.0,) * 4,
                                                    theta_min=-1.0, theta_max=1.0, cond_max=1e9)), poses)
    omega = 0.0
    for q, pose in list(zip(ik.q[ik.ok], poses[ik.ok], strict=True))[:150]:
        jt = K.jacobian(GEO, pose, q)[0][3]
        stiff = PHYS.end_stop_stiffness * np.eye(4) + PHYS.theta_stop_stiffness * np.outer(jt, jt)
        omega = max(omega, float(np.sqrt(np.linalg.eigvals(np.linalg.solve(m.mass_matrix(q, pose), stiff)).real.max())))
    h = float(PARAMS["sample_time"]) / int(PARAMS["internal_steps"])
    assert omega * h > 2.0
    assert omega * h / PHYS.end_stop_substeps < 1.0  # 0.89 measured


def test_contact_torque_is_exactly_zero_inside_the_stops(model: ClosedChainModel) -> None:
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.uniform(-0.25, 0.25, 400), rng.uniform(-0.25, 0.25, 400),
                             rng.uniform(-0.6, -0.3, 400), rng.uniform(-0.94, 0.94, 400)])
    ik = K.solve_ik(replace(ROBOT, limits=replace(ROBOT.limits, q_min=(-0.94,) * 4, q_max=(0.94,) * 4,
                                                    theta_min=-0.94, theta_max=0.94, cond_max=1e9)), poses)
    assert ik.ok.sum() > 100
    for q, pose in zip(ik.q[ik.ok], poses[ik.ok], strict=True):
        model.configure(q, pose_hint=pose)
        assert np.array_equal(model.stop_torque(q, rng.normal(scale=20.0, size=4)), np.zeros(4))


def test_contact_pushes_out_and_never_pulls(model: ClosedChainModel) -> None:
    k, c = PHYS.end_stop_stiffness, PHYS.end_stop_damping
    down, up = Q_STOP + 0.01, np.array(PHYS.end_stop_min) - 0.02  # all arms on their lower / upper stops
    model.configure(down)
    assert abs(model.pose[3]) < TH_STOP
    assert np.allclose(model.stop_torque(down, np.zeros(4)), -k * 0.01, rtol=1e-9, atol=0)
    assert np.allclose(model.stop_torque(up, np.zeros(4)), k * 0.02, rtol=1e-9, atol=0)
    t = model.stop_torque(down, np.array([2.0, -1.0, -200.0, 0.0]))
    assert t[0] == pytest.approx(-k * 0.01 - 2 * c)  # pressing on: spring + damper
    assert t[1] == pytest.approx(-k * 0.01 + c)  # easing off: less
    assert t[2] == 0.0  # leaving faster than the spring relaxes: no pull
    t = model.stop_torque(up, np.array([-1.0, 200.0, 0.0, 0.0]))
    assert t[0] == pytest.approx(k * 0.02 + c) and t[1] == 0.0
    # theta: its torque reaches the joints through the theta row of J (S row 15).
    pose = np.array([0.0, 0.0, -0.5, TH_STOP + 0.01])
    qt = K.solve_ik(replace(ROBOT, limits=replace(ROBOT.limits, theta_max=1.2)), pose).q[0]
    s15 = model.velocity_map(qt)[15]
    want = -PHYS.theta_stop_stiffness * (model.pose[3] - TH_STOP) * s15
    assert np.allclose(model.stop_torque(qt, np.zeros(4)), want, rtol=1e-12, atol=0)


def _digest(faults: FaultState, params: dict = PARAMS) -> str:
    """Every measured and true state of a 1.5 s PD run over the working circle, hashed."""
    plant = Plant(params, seed=3)
    plant.set_faults(faults)
    s = plant.reset()
    t = np.arange(1, 301) * plant.sample_time
    poses = np.stack([0.1 * np.cos(2 * t), 0.1 * np.sin(2 * t), np.full_like(t, -0.5), 0.2 * np.sin(3 * t)], 1)
    q_ref = K.solve_ik(ROBOT, poses).q
    h = hashlib.sha256()
    for k in range(t.size):
        s = plant.step(650.0 * (q_ref[k] - s.q) - 6.0 * s.qd)
        for a in (s.q, s.qd, s.effort, s.q_true, s.qd_true, s.pose):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def test_runs_inside_the_stops_are_bit_identical_to_runs_without_them() -> None:
    """A plant without stops (stiffness and damping 0: the model then has none) stands for the plant
    before them: a run that never touches them must not differ in one bit. (Compared in the same
    process: digests stored on another machine differ with its BLAS kernels.)"""
    none = dict(PARAMS) | {"model.end_stop_stiffness": 0.0, "model.end_stop_damping": 0.0,
                           "model.theta_stop_stiffness": 0.0, "model.theta_stop_damping": 0.0}
    faulted = FaultState(sensor_noise_std=1e-4, encoder_dropout=0.1, payload_mass=2.0, force=(1.0, -2.0, 3.0, 0.1))
    for faults in (FaultState(), faulted):
        assert _digest(faults) == _digest(faults, none)


Command = Callable[[int], np.ndarray | None]


def _bang(signs: list[float], hz: float) -> Command:
    s = 95.0 * np.array(signs)
    return lambda k: s if np.sin(2 * np.pi * hz * k * 0.005) >= 0 else -s


def _random(seed: int, hold_max: int) -> Command:
    rng = np.random.default_rng(seed)
    seq: list[np.ndarray] = []
    while len(seq) < 2000:
        seq += [95.0 * rng.choice([-1.0, 1.0], 4)] * int(rng.integers(1, hold_max + 1))
    return lambda k: seq[k]


def _single(joint: int, sign: float) -> Command:
    tau = np.zeros(4)
    tau[joint] = 95.0 * sign
    return lambda k: tau


ADVERSARIAL = {
    "alternate 0.5 Hz": (3.0, FaultState(), _bang([1, -1, 1, -1], 0.5)),
    "alternate 20 Hz": (3.0, FaultState(), _bang([1, -1, 1, -1], 20.0)),
    "cross 5 Hz": (3.0, FaultState(), _bang([1, -1, -1, 1], 5.0)),
    "pairs 20 Hz": (3.0, FaultState(), _bang([1, 1, -1, -1], 20.0)),
    "all up 2 Hz": (3.0, FaultState(), _bang([-1, -1, -1, -1], 2.0)),
    "joint 1 down": (2.0, FaultState(), _single(0, 1.0)),
    "joint 2 up": (2.0, FaultState(), _single(1, -1.0)),
    "joint 3 up": (2.0, FaultState(), _single(2, -1.0)),
    "joint 4 down": (2.0, FaultState(), _single(3, 1.0)),
    "random holds": (5.0, FaultState(), _random(0, 60)),
    "random every period": (4.0, FaultState(), _random(1, 1)),
    "random, 2 kg payload": (4.0, FaultState(payload_mass=2.0), _random(2, 40)),
    "alternate 2 Hz, 2 kg payload": (3.0, FaultState(payload_mass=2.0), _bang([1, -1, 1, -1], 2.0)),
    "no friction": (3.0, FaultState(friction_scale=0.0), _random(3, 20)),
    "force fault, torque off": (2.0, FaultState(force=(80.0, -80.0, -150.0, 8.0), payload_mass=2.0), lambda k: None),
    "lateral 1 kN, random": (2.0, FaultState(force=(1000.0, 0.0, 0.0, 0.0)), _random(4, 10)),
    "twist 100 N·m, random": (2.0, FaultState(force=(0.0, 0.0, 0.0, 100.0)), _random(5, 10)),
}


@pytest.mark.parametrize("name", list(ADVERSARIAL))
def test_no_drive_input_ends_the_simulation(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    seconds, faults, command = ADVERSARIAL[name]
    peak = [0.0, 0.0]  # deepest joint and theta penetration over every evaluated sub-step
    dynamics = ClosedChainModel.accelerations

    def watched(self: ClosedChainModel, *args: object) -> list[float]:
        peak[0] = max(peak[0], max(abs(x) - s for x, s in zip(self._key, Q_STOP, strict=True)))
        peak[1] = max(peak[1], abs(self._pose[3]) - TH_STOP)
        return dynamics(self, *args)

    monkeypatch.setattr(ClosedChainModel, "accelerations", watched)
    plant = Plant(PARAMS, seed=0)
    plant.set_faults(faults)
    plant.reset()
    closure = 0.0
    for k in range(int(round(seconds / plant.sample_time))):
        s = plant.step(command(k))  # SimulationError would fail the test
        closure = max(closure, plant.closure_error())
    assert np.all(np.isfinite(s.q_true)) and np.all(np.isfinite(s.qd_true))
    joint_pen, theta_pen = PEN_FRICTIONLESS if faults.friction_scale == 0.0 else PEN
    assert peak[0] < joint_pen and peak[1] < theta_pen
    assert closure < 1e-11


def test_a_violent_twist_is_re_closed_on_its_own_branch() -> None:
    """300 N·m about z on the light platform: theta swings to its stop within ~4 ms. The 1 ms step
    that overshoots closes on another assembly mode (theta ~ -2.2); it is rejected and re-run from
    its start in short steps instead of dying."""
    plant = Plant(PARAMS, seed=0)
    plant.set_faults(FaultState(force=(0.0, 0.0, 0.0, -300.0)))
    plant.reset()
    for _ in range(200):
        s = plant.step(None)
        assert s.pose[3] > -TH_STOP - 0.15
    assert s.pose[3] < -TH_STOP and np.abs(s.qd_true).max() < 1.0  # held on the stop
    assert plant.closure_error() < 1e-11


def test_full_torque_bounces_off_the_stops_and_rests_on_them() -> None:
    """All four drives at +95 N·m: the arms hit the lower stops, bounce back, settle, and rest where
    the spring holds drive torque minus gravity: k (q - q_stop) = tau - G(q)."""
    plant = Plant(PARAMS, seed=0)
    plant.reset()
    qd = []
    for _ in range(600):
        s = plant.step(np.full(4, 95.0))
        qd.append(s.qd_true)
    qd = np.array(qd)
    first = int(np.argmax(np.any(qd < -0.5, axis=1)))
    assert first > 0 and np.all(qd[:first].max(axis=0) > 5.0)  # fast in, then back out: a bounce
    assert np.abs(s.qd_true).max() < 1e-6  # at rest
    assert plant.model is not None
    g = plant.model.gravity(s.q_true)
    assert np.allclose(s.q_true - Q_STOP, (HI - g) / PHYS.end_stop_stiffness, rtol=0, atol=1e-9)
    assert np.all(s.q_true - Q_STOP < 0.0011)  # 95 N·m at 1e5 N·m/rad: 1 mrad
