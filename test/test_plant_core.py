"""The compiled integrator (par4_sim._plant_core) against the pure-Python reference (par4_sim.model):
the same states bit for bit, through the whole loop, on the end stops, under faults and when the
mechanism cannot be closed; and the dynamics_backend parameter that picks one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import par4_sim.model as sim_model
from par4_control.config import ConfigError, load_node_params
from par4_sim import offline
from par4_sim.faults import FaultState
from par4_sim.model import SimulationError, compiled_backend, resolve_backend
from par4_sim.plant import Plant

PARAMS = load_node_params("plant")
COMPILED, WHY = compiled_backend()
needs_core = pytest.mark.skipif(not COMPILED, reason=WHY)


def _plant(backend: str, **overrides: object) -> Plant:
    p = Plant(dict(PARAMS, dynamics_backend=backend, **overrides), seed=3)
    assert p.dynamics_backend == backend
    p.reset()
    return p


def _rows(s) -> np.ndarray:  # everything a period puts out
    return np.concatenate([s.q, s.qd, s.effort, s.q_true, s.qd_true, s.pose, s.saturated, [s.t]])


def test_backend_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_backend("python")[0] == "python"
    with pytest.raises(ConfigError):
        resolve_backend("fast")
    with pytest.raises(ConfigError):
        Plant(dict(PARAMS, dynamics_backend="fortran"))
    assert resolve_backend("auto")[0] == ("compiled" if COMPILED else "python")
    # Not built (e.g. a colcon build): auto falls back and says why; compiled is refused.
    monkeypatch.setattr(sim_model, "_plant_core", None)
    backend, info = resolve_backend("auto")
    assert backend == "python" and "not importable" in info
    with pytest.raises(ConfigError, match="not importable"):
        resolve_backend("compiled")
    p = Plant(dict(PARAMS, dynamics_backend="auto"))
    assert p.dynamics_backend == "python" and "python" in p.dynamics_backend_info
    p.reset()
    p.step(np.zeros(4))  # and it runs
    # A stale build (without the drive chain's functions) is not used either: auto falls back.
    monkeypatch.setattr(sim_model, "_plant_core", type("Stale", (), {"Core": object, "PINOCCHIO_VERSION": "x"}))
    backend, info = resolve_backend("auto")
    assert backend == "python" and "older than its sources (no sense, condition, DRIVE_STATE)" in info
    p = Plant(dict(PARAMS, dynamics_backend="auto"))
    assert p.backend._native is None
    p.reset()
    p.step(np.zeros(4))


@needs_core
def test_whole_loop_is_bit_identical(tmp_path: Path) -> None:
    """offline.run (plan, IK, SPD-TDE, plant) with each backend, a short circle under a schedule of
    faults (payload, efficiency, friction, noise, dropout, a push, a delay): equal arrays."""
    scenario = tmp_path / "faults.yaml"
    scenario.write_text("""fault_injector:
  ros__parameters:
    scenario:
      name: test_faults
      description: every kind of fault within a few seconds
      initial: {mass_scale: 1.1, sensor_noise_std: 1.0e-5}
      events:
        time: [0.5, 1.0, 1.5, 2.0, 2.2, 2.5, 3.0]
        field: [payload_mass, alpha_1, friction_scale, encoder_dropout, force_z, force_z, command_delay_steps]
        value: [1.5, 0.8, 1.4, 0.02, -30.0, 0.0, 1]
""")
    runs = [offline.run("spd_tde", scenario, duration=3.0, dynamics_backend=b) for b in ("python", "compiled")]
    a, b = runs
    assert len(a.t) > 600
    for name in ("q", "tau", "pose", "e", "e_s"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


@needs_core
def test_end_stops_brakes_and_timeout_are_bit_identical() -> None:
    """Full torque onto the stops (contact sub-steps, the theta stop), brakes on and off, a command
    timeout, the model used in between (holding_torque): the same periods, and closed to 1e-12."""
    plants = [_plant(b) for b in ("python", "compiled")]
    rows: list[list[np.ndarray]] = [[], []]
    for k in range(260):
        for p, out in zip(plants, rows, strict=True):
            if k == 150:
                p.set_brake(True)
            if k == 170:
                p.set_brake(False)
            if k == 40:
                p.set_faults(FaultState(alpha=[0.9, 0.8, 1.0, 0.7], friction_scale=2.0, force_x=15.0))
            if k % 50 == 7:
                p.holding_torque()  # moves the model's cache off the integrator's configuration
            cmd = np.array([95.0, 95.0, -95.0, 60.0]) if k < 120 else np.array([-95.0, 30.0, 95.0, -95.0])
            out.append(_rows(p.step(cmd, fresh=not 200 <= k < 230)))
    a, b = (np.array(r) for r in rows)
    assert a.tobytes() == b.tobytes()  # bytes, as the bags compare: a -0.0 for a 0.0 counts
    assert plants[0].backend.timed_out == plants[1].backend.timed_out
    q = a[:, 12:16]
    hi, lo = np.array(PARAMS["model.end_stop_max"]), np.array(PARAMS["model.end_stop_min"])
    assert np.any(q > hi) and np.any(q < lo), "never pressed on the end stops: the test lost its point"
    assert max(p.closure_error() for p in plants) < 1e-12


@needs_core
def test_unclosable_configuration_fails_alike() -> None:
    """No end stops and full torque reach a singularity: SimulationError at the same period on
    both backends, the state left as before the call, and a reset works."""
    off = {f"model.{k}": 0.0 for k in ("end_stop_stiffness", "end_stop_damping", "theta_stop_stiffness",
                                        "theta_stop_damping")}
    plants = [_plant(b, **off) for b in ("python", "compiled")]
    cmd = np.array([95.0, -95.0, 95.0, -95.0])
    ticks, errors = [], []
    for p in plants:
        with pytest.raises(SimulationError) as err:
            for _ in range(300):
                last = p.step(cmd)
        s = p.state()
        assert s.tick == last.tick and np.array_equal(s.q_true, last.q_true) and p.closure_error() < 1e-9
        ticks.append(s.tick)
        errors.append(str(err.value).split(":")[0])  # "simulation stopped near q = [...]"
    assert ticks[0] == ticks[1] and errors[0] == errors[1]
    assert all(p.reset().tick == 0 for p in plants)


@needs_core
def test_core_components_match_the_model() -> None:
    """close_at and accelerations of the core alone against ClosedChainModel's, at scattered joint
    angles (warm-started from one another, as the integrator does): the same floats."""
    from par4_control.dynamics import ClosedChainModel, PhysicalParams
    from par4_control.kinematics import Robot

    m = ClosedChainModel(Robot.from_params(PARAMS), PhysicalParams.from_params(PARAMS))
    core = sim_model._plant_core.Core(*m.core_spec())
    core.set_params(*m.core_params())
    core.load(*m.cache_state())
    rng = np.random.default_rng(1)
    q = np.array(m.configured_q)
    for _ in range(40):
        q = q + rng.uniform(-0.02, 0.02, 4)
        m.close_at(q.tolist())
        core.close_at(q.tolist())
        assert core.state() == m.cache_state()
        qd, tau = rng.uniform(-2, 2, 4).tolist(), rng.uniform(-50, 50, 4).tolist()
        wrench = rng.uniform(-10, 10, 4).tolist()
        assert core.accelerations(qd, tau, wrench) == m.accelerations(qd, tau, wrench)
        assert core.penetrating() == m.penetrating()
    assert m.closure_error() < 1e-12


@needs_core
def test_drive_chain_is_bit_identical_under_noise_dropout_and_saturation() -> None:
    """The drive chain's compiled arithmetic (DAC conditioning, encoder noise and dropout drawn from
    the same numpy Generator, the speed estimate): every reading of every period equal, with
    commands on the DAC's half steps (round half to even), beyond its range and non-finite ones
    refused alike; and the readings really are noisy and dropped (the test keeps its point)."""
    plants = [_plant(b) for b in ("python", "compiled")]
    assert plants[0].backend._native is None and plants[1].backend._native is not None
    drive = plants[0].backend.drive
    half, _, step, tpv, _, hi = drive._dac
    rng = np.random.default_rng(7)
    hold = plants[0].holding_torque()
    rows: list[list[np.ndarray]] = [[], []]
    for p in plants:
        p.set_faults(FaultState(sensor_noise_std=2e-4, encoder_dropout=0.25, command_delay_steps=1))
    for k in range(120):
        if k % 3 == 0:  # exactly between two codes: Python's round() goes to the even one
            cmd = hold + (rng.integers(-20, 20, 4) + 0.5) * step * tpv
        elif k % 3 == 1:
            cmd = hold + rng.uniform(-3.0, 3.0, 4)
        else:
            cmd = np.array([hi + 1.0, -hi - 5.0, hi, 0.0])  # clipped both ways, the top code itself
        for p, out in zip(plants, rows, strict=True):
            out.append(_rows(p.step(cmd)))
    for p in plants:
        with pytest.raises(ValueError, match="not finite"):
            p.step(np.array([0.0, np.nan, 0.0, 0.0]))
    a, b = (np.array(r) for r in rows)
    assert a.tobytes() == b.tobytes()  # bytes: a -0.0 for a 0.0 is a different bag
    q, q_true, qd = a[:, 0:4], a[:, 12:16], a[:, 4:8]
    assert np.any(np.abs(q - q_true) > 2 * drive.encoder_step), "no noise reached the readings"
    assert np.any(qd == 0.0) and np.any(qd != 0.0), "no dropout (or nothing but dropout)"
    assert a[:, 24:28].any(), "no command was clipped"
    # The two conditioning paths agree on a sweep too, half codes and the range's ends included.
    from par4_sim.drives import _condition

    native = plants[1].backend._native
    taus = np.concatenate([(np.arange(-half - 3, half + 3, 97)[:, None] + np.array([0.0, 0.5, -0.5, -0.3]))
                           * step * tpv, rng.uniform(-2 * hi, 2 * hi, (200, 4)), [[-0.0, -1e-9, 1e-9, 0.0]]])
    for tau in taus:
        cmd, clipped = native.condition(tau, *drive._dac)
        ref_cmd, ref_clipped = _condition(tau, drive)
        assert np.array(cmd).tobytes() == ref_cmd.tobytes() and clipped == ref_clipped.tolist()
    # And the encoder model on angles a fraction of a count either side of zero (Python's round()
    # gives an int, so 0.0 where C's nearbyint gives -0.0), with and without dropout.
    from types import SimpleNamespace

    from par4_sim.drives import SimBackend

    e = drive.encoder_step
    for k in range(200):
        qt, qp, qo = (rng.uniform(-3, 3, 4) * e).tolist(), (rng.uniform(-3, 3, 4) * e).tolist(), rng.normal(size=4)
        std, p = (0.0, 0.0) if k % 2 else (0.7 * e, 0.3)
        ref = SimpleNamespace(_native=None, _rng=np.random.default_rng(k), _noise_std=std, _dropout=p,
                              _encoder_step=e, _h=0.001, _q_read=qo,
                              integrator=SimpleNamespace(q_list=qt, q_before_last=qp))
        SimBackend._sense(ref)
        q, qd = native.sense(np.random.default_rng(k).bit_generator.capsule, qt, qp, qo, std, p, e, 0.001)
        assert np.array(q).tobytes() == ref._q_read.tobytes() and np.array(qd).tobytes() == ref._qd_read.tobytes()


@needs_core
def test_latched_codes_and_their_read_back_are_the_same_on_both_drive_chains() -> None:
    """The compiled drive chain keeps its state in the core (drive_*): codes latched from a bus
    (apply_codes, the emulated cell), what the DACs hold read back (latched), the command timeout
    and torque off give the same values and periods as the Python reference."""
    plants = [_plant(b) for b in ("python", "compiled")]
    assert plants[1].backend._drive is not None
    rows: list[list[np.ndarray]] = [[], []]
    for p, out in zip(plants, rows, strict=True):
        b = p.backend
        assert b.latched is None
        b.apply_codes([1200, -800, 30000, -32768], [False, False, False, True])
        cmd, clipped = b.latched
        out.append(np.concatenate([cmd, clipped]))
        for _ in range(b.drive.command_timeout_periods + 3):  # the latched codes drive, then time out
            out.append(_rows(p.step(cmd, fresh=False)))
            out.append(np.array([b.timed_out], dtype=float))
        b.torque_off()
        assert b.latched is None
        out.append(_rows(p.step(np.zeros(4), fresh=False)))
    a, b = (np.concatenate(r) for r in rows)
    assert a.tobytes() == b.tobytes()
    assert rows[0][-2][0] == 1.0, "the command never timed out: the test lost its point"
