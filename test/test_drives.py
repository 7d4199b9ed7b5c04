"""par4_sim.drives and par4_sim.faults: the signal chain between command and joint, and the fault
state's wire format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from par4_control.config import load_node_params
from par4_control.dynamics import ClosedChainModel, PhysicalParams
from par4_control.kinematics import Robot
from par4_msgs_py.wiring import FAULT_FIELDS
from par4_sim.drives import DriveBackend, DriveParams, SimBackend, condition_command
from par4_sim.faults import MAX_DELAY_STEPS, FaultState
from par4_sim.model import Integrator, SimulationError
from par4_sim.plant import Plant

PARAMS = load_node_params("plant")
DRIVE = DriveParams.from_params(PARAMS)
TAU_STEP = DRIVE.dac_step * DRIVE.torque_per_volt  # N·m per DAC code


@pytest.fixture
def plant() -> Plant:
    p = Plant(PARAMS, seed=0)
    p.reset()
    return p


def test_params_from_config() -> None:
    assert DRIVE.gear_ratio == PARAMS["model.gear_ratio"]
    assert DRIVE.dac_step == pytest.approx(16.0 / 4096)
    assert DRIVE.encoder_step == pytest.approx(2 * np.pi / (131072 * 25))
    lo, hi = DRIVE.torque_limit
    assert lo == pytest.approx(-95.0) and hi == pytest.approx(95.0 - TAU_STEP)
    assert isinstance(Plant(PARAMS).backend, DriveBackend)


def test_saturation_and_quantisation(plant: Plant) -> None:
    lo, hi = DRIVE.torque_limit
    s = plant.step(np.array([1e4, -1e4, 200.0, -96.0]))
    assert np.array_equal(s.effort, [hi, lo, hi, lo])
    rng = np.random.default_rng(0)
    for _ in range(20):
        cmd = rng.uniform(-90, 90, 4)
        plant.reset()  # one period of such torques is fine; twenty in a row would wreck the robot
        eff = plant.step(cmd).effort
        codes = eff / TAU_STEP
        assert np.allclose(codes, np.round(codes), atol=1e-9)  # on the DAC grid
        assert np.all(np.abs(eff - cmd) <= TAU_STEP / 2 + 1e-12)  # nearest code
    assert np.array_equal(condition_command(np.zeros(4), DRIVE), np.zeros(4))


def test_a_wrecked_robot_stops_cleanly() -> None:
    """Without end stops (k = c = 0), full torque for long enough reaches a singularity:
    SimulationError, state unchanged. (With them it never does: test_end_stops.)"""
    params = dict(PARAMS, **{f"model.{k}": 0.0 for k in (
        "end_stop_stiffness", "end_stop_damping", "theta_stop_stiffness", "theta_stop_damping")})
    plant = Plant(params, seed=0)
    plant.reset()
    cmd = np.array([95.0, -95.0, 95.0, -95.0])
    last = plant.state()
    with pytest.raises(SimulationError):
        for _ in range(200):
            last = plant.step(cmd)
    s = plant.state()
    assert s.tick == last.tick and np.array_equal(s.q_true, last.q_true) and plant.closure_error() < 1e-9
    assert plant.reset().tick == 0


def test_effort_is_the_drive_output_and_alpha_scales_the_joint_torque(plant: Plant) -> None:
    """effort = the conditioned command the drive put out, not alpha x it (the amplifier cannot see
    the motor's efficiency); the mechanism moves under alpha x effort."""
    alpha = np.array([0.85, 0.75, 0.8, 0.7])
    cmd = np.array([1.0, -2.0, 3.0, 0.5])
    plant.set_faults(FaultState(alpha=alpha))
    q0 = plant.state().q_true
    s = plant.step(cmd)
    assert np.array_equal(s.effort, condition_command(cmd, DRIVE))
    it = Integrator(ClosedChainModel(Robot.from_params(PARAMS), PhysicalParams.from_params(PARAMS)),
                    plant.sample_time / plant.internal_steps)
    it.reset(q0, pose_hint=plant.initial_pose)
    it.advance(alpha * condition_command(cmd, DRIVE), plant.internal_steps)
    assert np.array_equal(s.q_true, it.q) and np.array_equal(s.qd_true, it.qd)


def test_saturation_flags_follow_the_effort() -> None:
    lo, hi = DRIVE.torque_limit
    params = dict(PARAMS, **{"drive.transport_delay_steps": 1})
    plant = Plant(params, seed=0)
    plant.reset()
    cmds = [np.array([1e4, -1e4, 95.0, -95.0]), np.array([hi, lo, hi + 1e-9, 0.0]), np.zeros(4)]
    flags = [plant.step(c).saturated for c in cmds]
    # One period late, like the effort they describe; -95 N·m is the bottom code, +95 one past the top.
    assert np.array_equal(flags[0], np.zeros(4, bool))
    assert np.array_equal(flags[1], [True, True, True, False])
    assert np.array_equal(flags[2], [False, False, True, False])
    assert plant.state().saturated.dtype == bool
    assert not plant.step(None).saturated.any()  # torque off: nothing clipped


def test_command_timeout_cuts_torque_until_a_fresh_command(plant: Plant) -> None:
    n = DRIVE.command_timeout_periods
    assert n == PARAMS["drive.command_timeout_periods"] >= 1
    cmd, other = np.full(4, 2.0), np.full(4, -3.0)
    want = condition_command(cmd, DRIVE)
    s = plant.step(cmd)
    assert np.array_equal(s.effort, want) and not plant.timed_out
    for _ in range(n - 1):  # n periods in all on one command: the latched command still drives
        s = plant.step(other, fresh=False)  # not fresh: `other` never reaches the drive
        assert np.array_equal(s.effort, want) and not plant.timed_out
    for _ in range(3):
        s = plant.step(other, fresh=False)
        assert np.array_equal(s.effort, np.zeros(4)) and plant.timed_out
    s = plant.step(other)  # a fresh command: torque again at once
    assert np.array_equal(s.effort, condition_command(other, DRIVE)) and not plant.timed_out
    for _ in range(3 * n):  # a command every period never times out
        assert not plant.step(cmd).effort.tolist() == [0.0] * 4 and not plant.timed_out
    plant.step(None, fresh=False)  # None is torque off, fresh or not
    assert np.array_equal(plant.step(cmd, fresh=False).effort, np.zeros(4)) and not plant.timed_out


def test_timeout_drops_commands_in_flight() -> None:
    """Timed out, the drive forgets what was in flight: a fresh command after it waits the delay
    out behind zeros, never behind the expired command."""
    params = dict(PARAMS, **{"drive.transport_delay_steps": 2})
    plant = Plant(params, seed=0)
    plant.reset()
    n = DRIVE.command_timeout_periods
    old = condition_command(np.full(4, 1.0), DRIVE)
    efforts = [plant.step(np.full(4, 1.0)).effort]
    efforts += [plant.step(np.zeros(4), fresh=False).effort for _ in range(n)]
    assert [e[0] for e in efforts] == [0.0, 0.0] + [old[0]] * (n - 2) + [0.0]  # 2 late; timed out at n + 1
    assert plant.timed_out
    later = [plant.step(np.full(4, 2.0)).effort for _ in range(3)]
    assert [e[0] for e in later] == [0.0, 0.0, condition_command(np.full(4, 2.0), DRIVE)[0]]


def test_transport_and_fault_delay() -> None:
    params = dict(PARAMS, **{"drive.transport_delay_steps": 1})
    plant = Plant(params, seed=0)
    plant.reset()
    plant.set_faults(FaultState(command_delay_steps=2))
    cmds = [np.full(4, float(k + 1)) for k in range(8)]
    efforts = [plant.step(c).effort for c in cmds]
    # 3 periods late in total: zeros first, then the commands in order.
    for k, eff in enumerate(efforts):
        want = np.zeros(4) if k < 3 else condition_command(cmds[k - 3], DRIVE)
        assert np.array_equal(eff, want), k
    # Torque off acts at once and drops what was in flight.
    assert np.array_equal(plant.step(None).effort, np.zeros(4))
    assert np.array_equal(plant.step(cmds[0]).effort, np.zeros(4))


@pytest.mark.parametrize("bad", [
    [np.nan, 0.0, 0.0, 0.0], [0.0, np.inf, 0.0, 0.0], [1.0, 2.0, 3.0], [[1.0, 2.0, 3.0, 4.0]], "abcd", None,
])
def test_bad_commands_are_refused_and_never_integrated(plant: Plant, bad: object) -> None:
    s0 = plant.step(np.full(4, 0.5))
    if bad is None:  # None is torque off at the Plant level: check the backend refuses it
        with pytest.raises(ValueError):
            plant.backend.apply(bad)  # type: ignore[arg-type]
        return
    with pytest.raises(ValueError):
        plant.step(bad)  # type: ignore[arg-type]
    s1 = plant.state()
    assert s1.tick == s0.tick and np.array_equal(s1.q_true, s0.q_true)
    assert np.all(np.isfinite(plant.step(np.full(4, 0.5)).q_true))  # still alive, last valid command


def test_encoder_quantisation_and_speed_estimate(plant: Plant) -> None:
    """Positions to the encoder step; velocity = counts differenced over the last internal step."""
    step = DRIVE.encoder_step
    h = plant.sample_time / plant.internal_steps
    for _ in range(5):
        s = plant.step(np.full(4, 2.0))
        assert np.allclose(s.q / step, np.round(s.q / step), atol=1e-6)
        assert np.all(np.abs(s.q - s.q_true) <= step / 2 + 1e-12)
        before = np.array(plant.backend.integrator.q_before_last)
        assert np.allclose(s.qd, (np.round(s.q_true / step) - np.round(before / step)) * step / h)
        assert np.allclose(s.qd, s.qd_true, rtol=0.1, atol=2 * step / h)  # lags half a sub-step only


def test_dropout_repeats_the_last_reading(plant: Plant) -> None:
    plant.step(np.full(4, 3.0))
    plant.set_faults(FaultState(encoder_dropout=1.0))
    frozen = plant.state().q
    for _ in range(3):
        s = plant.step(np.full(4, 3.0))
        assert np.array_equal(s.q, frozen) and np.array_equal(s.qd, np.zeros(4))
    assert not np.array_equal(s.q_true, frozen)


def _noisy_run(seed: int) -> np.ndarray:
    plant = Plant(PARAMS, seed=seed)
    plant.set_faults(FaultState(sensor_noise_std=1e-4, encoder_dropout=0.2))
    s = plant.reset()
    out = []
    for _ in range(40):
        s = plant.step(600.0 * (np.full(4, 0.3) - s.q) - 6.0 * s.qd)
        out.append(np.concatenate([s.q, s.qd, s.effort, s.q_true, s.pose]))
    return np.array(out)


def test_noise_is_repeatable_with_the_seed() -> None:
    a, b, c = _noisy_run(5), _noisy_run(5), _noisy_run(6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    plant = Plant(PARAMS, seed=5)  # reset re-seeds: a second run on one plant repeats the first
    plant.set_faults(FaultState(sensor_noise_std=1e-4, encoder_dropout=0.2))
    first = [plant.step(np.zeros(4)).q for _ in range(3)]
    plant.reset()
    assert all(np.array_equal(x, plant.step(np.zeros(4)).q) for x in first)


def test_reset_starts_at_rest_at_the_pose(plant: Plant) -> None:
    pose = np.array([0.02, -0.03, -0.48, 0.1])
    s = plant.reset(pose)
    assert s.t == 0.0 and s.tick == 0
    assert np.allclose(s.pose, pose, atol=1e-12) and np.array_equal(s.qd_true, np.zeros(4))
    # Held by the servos (drive.start_held, config/par4.yaml): the effort is their holding torque.
    assert DRIVE.start_held
    assert np.allclose(s.effort, plant.holding_torque(), atol=TAU_STEP) and np.all(s.effort != 0.0)
    with pytest.raises(ValueError):
        plant.reset(np.array([0.0, 0.0, -2.0, 0.0]))  # unreachable
    plant.reset()
    for k in range(1, 4):
        assert plant.step(None).t == pytest.approx(k * plant.sample_time)


def test_fault_state_wire_format() -> None:
    f = FaultState(alpha=(0.85, 0.75, 0.8, 0.7), payload_mass=2.0, force=(1.0, -2.0, 3.0, 0.5),
                   mass_scale=1.1, friction_scale=0.9, sensor_noise_std=1e-4, encoder_dropout=0.05,
                   command_delay_steps=2)
    arr = f.to_array(12.5)
    assert arr.shape == (len(FAULT_FIELDS),) and FAULT_FIELDS[0] == "stamp" and arr[0] == 12.5
    named = dict(zip(FAULT_FIELDS, arr, strict=True))
    assert named["alpha_2"] == 0.75 and named["force_z"] == 3.0 and named["torque_z"] == 0.5
    assert named["payload_mass"] == 2.0 and named["command_delay_steps"] == 2.0
    assert FaultState.from_array(arr) == f
    assert FaultState.from_array(FaultState().to_array(0.0)).is_nominal


@pytest.mark.parametrize("bad", [
    {"alpha": (0.0, 1, 1, 1)}, {"alpha": (1.2, 1, 1, 1)}, {"alpha": (1, 1, 1)}, {"payload_mass": -1.0},
    {"mass_scale": 0.0}, {"friction_scale": -0.1}, {"sensor_noise_std": np.nan}, {"encoder_dropout": 1.5},
    {"command_delay_steps": 1.5}, {"command_delay_steps": MAX_DELAY_STEPS + 1}, {"force": (0, 0, np.inf, 0)},
])
def test_fault_state_validation(bad: dict) -> None:
    with pytest.raises(ValueError):
        FaultState(**bad)


def test_sim_backend_is_the_default() -> None:
    plant = Plant(PARAMS)
    assert isinstance(plant.backend, SimBackend)
    with pytest.raises(ValueError):
        Plant(dict(PARAMS, backend="can"))


def test_brakes_lock_the_joints_cut_the_torque_and_keep_the_clock(plant: Plant) -> None:
    plant.set_faults(FaultState(sensor_noise_std=1e-4))
    for _ in range(5):
        s = plant.step(np.full(4, 3.0))
    assert np.abs(s.qd_true).max() > 0.1  # moving when the brakes catch it
    plant.set_brake(True)
    assert plant.brake_engaged and plant.backend.brake_engaged
    readings = []
    for k in range(1, 7):
        b = plant.step(np.full(4, 200.0))  # latched, but the servo is off
        assert np.array_equal(b.q_true, s.q_true) and np.array_equal(b.qd_true, np.zeros(4))
        assert np.array_equal(b.pose, s.pose)
        assert np.array_equal(b.effort, np.zeros(4)) and not b.saturated.any()
        assert b.tick == s.tick + k and b.t == pytest.approx(b.tick * plant.sample_time)
        assert np.array_equal(b.qd, np.zeros(4))  # the encoders still count, and see no motion
        readings.append(b.q)
    assert not all(np.array_equal(r, readings[0]) for r in readings)  # noise as usual
    assert all(np.abs(r - s.q_true).max() < 1e-3 for r in readings)
    # Released: the servo holds the load at rest (its effort the holding torque) until a fresh
    # command, then the integrator starts from rest at the held angles.
    plant.set_brake(False)
    assert not plant.brake_engaged
    held, pose = plant.state().q_true, plant.state().pose
    for _ in range(2):
        h = plant.step(np.full(4, 3.0), fresh=False)
        assert np.array_equal(h.q_true, held) and np.array_equal(h.qd_true, np.zeros(4))
    np.testing.assert_allclose(h.effort, condition_command(plant.holding_torque(), DRIVE), atol=1e-12)
    r = plant.step(np.full(4, 3.0))
    it = Integrator(ClosedChainModel(Robot.from_params(PARAMS), PhysicalParams.from_params(PARAMS)),
                    plant.sample_time / plant.internal_steps)
    it.reset(held, pose_hint=pose)
    it.advance(condition_command(np.full(4, 3.0), DRIVE), plant.internal_steps)
    assert np.array_equal(r.q_true, it.q) and np.array_equal(r.qd_true, it.qd)


def test_a_release_holds_until_a_fresh_command(plant: Plant) -> None:
    cmd = np.full(4, 1.5)
    plant.step(cmd)
    plant.set_brake(True)
    assert np.array_equal(plant.step(cmd, fresh=False).effort, np.zeros(4))
    plant.set_brake(False)  # the servo holds until a fresh command (test_brakes_lock_the_joints...)
    np.testing.assert_allclose(plant.step(cmd, fresh=False).effort, condition_command(plant.holding_torque(), DRIVE),
                               atol=1e-12)
    assert np.array_equal(plant.step(cmd).effort, condition_command(cmd, DRIVE))
    plant.set_brake(True)
    plant.set_brake(True)  # idempotent
    assert plant.brake_engaged


def _braked_run(brake: bool) -> tuple[list[np.ndarray], dict]:
    plant = Plant(PARAMS, seed=4)
    plant.set_faults(FaultState(sensor_noise_std=1e-4, encoder_dropout=0.3))
    plant.reset()
    out = []
    for k in range(12):
        plant.set_brake(brake and 3 <= k < 8)
        s = plant.step(np.full(4, 1.0))
        out.append(np.concatenate([s.q, s.qd, s.q_true]))
    return out, plant.backend._rng.bit_generator.state  # test only: where the noise stream stands


def test_braked_periods_draw_the_same_noise() -> None:
    a, rng_a = _braked_run(True)
    b, rng_b = _braked_run(True)
    _, rng_free = _braked_run(False)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))  # deterministic
    assert rng_a == rng_free  # a braked period consumes the same draws as a free one


def test_reset_keeps_the_brakes(plant: Plant) -> None:
    plant.set_brake(True)
    pose = np.array([0.02, -0.03, -0.48, 0.1])
    s = plant.reset(pose)
    assert plant.brake_engaged and np.allclose(s.pose, pose, atol=1e-12)
    for _ in range(3):
        b = plant.step(np.full(4, 5.0))
        assert np.array_equal(b.q_true, s.q_true) and np.array_equal(b.effort, np.zeros(4))
    plant.set_brake(False)
    assert not np.array_equal(plant.step(np.full(4, 5.0)).q_true, s.q_true)  # a fresh command drives at once


def _plant(held: bool) -> Plant:
    return Plant({**PARAMS, "drive.start_held": held}, seed=0)


def test_a_held_start_reports_the_holding_torque_until_the_commands_drive() -> None:
    """Issue 10, item 2: the run starts at rest with the servos holding the platform, so the first
    state's effort (a TDE's first tau(t - L)) is the load they carry: G(q) on the DAC grid, with the
    faults in force at tick 0 (a payload set after reset counts); it is the commands' from the first
    period on. Without start_held the first effort is zero, as before."""
    held, free = _plant(True), _plant(False)
    s0 = held.reset()
    g = held.holding_torque()
    np.testing.assert_allclose(s0.effort, condition_command(g, DRIVE), atol=1e-12)
    assert np.array_equal(free.reset().effort, np.zeros(4))
    held.set_faults(FaultState(payload_mass=2.0))
    loaded = held.state().effort
    assert np.abs(loaded - s0.effort).max() > 0.5  # 2 kg more on the platform
    np.testing.assert_allclose(loaded, held.holding_torque(), atol=TAU_STEP)
    cmd = np.array([0.3, -0.2, 0.1, 0.0])
    assert np.allclose(held.step(cmd).effort, cmd, atol=TAU_STEP)
    assert np.array_equal(held.step(None).effort, np.zeros(4))
    braked = _plant(True)
    braked.set_brake(True)
    assert np.array_equal(braked.reset().effort, np.zeros(4))  # the brakes hold it: the servo is off


def test_a_held_start_keeps_the_platform_where_it_is(tmp_path) -> None:
    """SPD-TDE asked to stay where the platform starts: from a held start it does not sag (its
    estimator starts from the drives' holding torque); from a start without it the platform falls
    under gravity before the estimator has learnt the load (issue 10: 0.2 deg in case 1)."""
    import yaml

    from par4_sim import offline

    doc = yaml.safe_load((Path(__file__).resolve().parent.parent / "config" / "par4.yaml").read_text())
    gen = doc["trajectory_generator"]["ros__parameters"]
    gen["path"] = "point_to_point"
    gen["point_to_point"] = {"goal": list(doc["plant"]["ros__parameters"]["initial_pose"]), "duration": 0.5}
    sags = {}
    for held in (True, False):
        doc["plant"]["ros__parameters"]["drive"]["start_held"] = held
        f = tmp_path / f"held_{held}.yaml"
        f.write_text(yaml.safe_dump(doc))
        run = offline.run("spd_tde", None, params_file=f)
        sags[held] = float(np.degrees(np.abs(run.e)).max())
    assert sags[True] < 0.01 < 0.05 < sags[False], sags  # measured: 0.002 and 0.093 deg


@pytest.mark.parametrize("scenario", [None, "case2_payload"])
def test_the_first_second_of_the_path_costs_no_more_than_any_other(tmp_path, scenario) -> None:
    """Issue 10, item 2: eq. 38 moves at 63 mm/s at t = 0; entered from rest it was a velocity step,
    and SPD-TDE's RMSE over the path's first second was 2.6-5.5x the largest of the seconds after
    it (6-8x their median). With the spin-up (config: 0.5 s along the circle before t = 0, not
    measured) the first second is like the rest: at most the largest of the others (mean over the
    joints). Without it (spin_up 0, the plant on the circle's start) it is not."""
    import yaml

    from par4_sim import offline

    root = Path(__file__).resolve().parent.parent / "config"
    scen = root / "scenarios" / f"{scenario}.yaml" if scenario else None
    ratios = {}
    for spin in (True, False):
        files = [str(root / "par4.yaml")]
        if not spin:
            f = tmp_path / "no_spin_up.yaml"
            f.write_text(yaml.safe_dump({"trajectory_generator": {"ros__parameters": {"spin_up": 0.0}},
                                         "plant": {"ros__parameters": {"initial_pose": [0.1, 0.0, -0.5, 0.0]}}}))
            files.append(str(f))
        run = offline.run("spd_tde", scen, duration=5.0, params_file=files)
        assert (run.t[0] < 0) == spin and run.on_path().t[0] == 0.0
        path = run.on_path()
        e = np.degrees(path.q_d - path.q)
        per_second = [float(np.sqrt(np.mean(e[(path.t >= k) & (path.t < k + 1)] ** 2, axis=0)).mean())
                      for k in range(5)]
        ratios[spin] = per_second[0] / max(per_second[1:])
    assert ratios[True] <= 1.0 < 2.0 < ratios[False], ratios  # measured: 0.86, 0.89 against 5.5, 2.6
