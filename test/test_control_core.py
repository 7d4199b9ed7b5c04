"""The compiled tick (par4_control._control_core) against the pure-Python reference: the law
(Controller.update through every law, gain change, blend, hold, seed and the TDE's substitutions),
the reference's sampling and the joint state's reading give the same bytes; and the
compute_backend choice that picks it, with its fallbacks. The whole graph with each backend gives
the same bag (test_graph)."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from par4_control import compiled
from par4_control.config import ConfigError
from par4_control.controllers import Controller, Gains, Output
from par4_control.reference import JointReference
from par4_msgs_py.cdr import JointStateReader, LayoutError, RawJointState, RawPacker
from par4_msgs_py.wiring import CONTROLLER_STATE_LAYOUT, CONTROLLER_STATE_ROWS

GAINS = Gains.configured()
COMPILED, WHY = compiled.available()
needs_core = pytest.mark.skipif(not COMPILED, reason=WHY)


class _Stamp:
    sec, nanosec = 3, 250_000_000


def test_backend_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    assert compiled.resolve("python")[0] == "python"
    assert Controller(GAINS, backend="python").backend == "python"
    with pytest.raises(ConfigError, match="compute_backend must be one of"):
        Controller(GAINS, backend="fast")
    assert compiled.resolve("auto")[0] == ("compiled" if COMPILED else "python")
    # A law the core does not hold: auto runs it in Python and says why; compiled refuses it.
    deep = GAINS.with_changes(delay_steps=70)
    ctrl = Controller(deep)
    assert ctrl.backend == "python" and "delay_steps 70" in ctrl.backend_info
    if COMPILED:
        with pytest.raises(ConfigError, match="delay_steps 70"):
            Controller(deep, backend="compiled")
    # Not built (a colcon build): auto falls back and says why; compiled is refused.
    monkeypatch.setattr(compiled, "core", None)
    backend, info = compiled.resolve("auto")
    assert backend == "python" and "not importable" in info
    with pytest.raises(ConfigError, match="not importable"):
        Controller(GAINS, backend="compiled")
    ctrl = Controller(GAINS)
    assert ctrl.backend == "python"
    assert np.isfinite(ctrl.update(np.ones(4), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4)).tau).all()
    ref = JointReference(0.0, np.array([0.0, 1.0]), np.zeros((2, 4)), np.zeros((2, 4)), np.zeros((2, 4)))
    assert ref._arrays is None and ref.sample(0.5)[0].shape == (4,)
    # A stale build (without a function this code calls) is not used either.
    monkeypatch.setattr(compiled, "core", type("Stale", (), {"Core": object}))
    backend, info = compiled.resolve("auto")
    assert backend == "python" and "older than its sources (no Core.tick, sample, gather, OUTPUT_ORDER)" in info
    # One from before Output took the controller state's row order: it would swap the fields.
    monkeypatch.setattr(compiled, "core", type("Stale", (), {"Core": object, "sample": None, "gather": None}))
    assert "older than its sources (no Core.tick, OUTPUT_ORDER)" in compiled.resolve("auto")[1]
    # One from before the node's tick was one call (Core.tick).
    monkeypatch.setattr(compiled, "core", type("Stale", (), {"Core": object, "sample": None, "gather": None,
                                                             "OUTPUT_ORDER": ""}))
    assert "older than its sources (no Core.tick)" in compiled.resolve("auto")[1]


def _ticks(backend: str, seed: int, steps: int = 4000) -> bytes:
    """A hostile tick sequence: every law, live gain changes mid-blend (delay, filter, coupling),
    holds, seeds, no reported effort, an effort that is (to the tolerance) the last command, zero
    and signed-zero errors, saturation. Every output, as bytes."""
    rng = np.random.default_rng(seed)
    ctrl = Controller(GAINS, blend_ticks=7, applied_tolerance=0.01, backend=backend)
    assert ctrl.backend == backend
    out, last = [], np.zeros(4)
    for _ in range(steps):
        r = rng.random()
        if r < 0.01:
            ctrl.hold()
        elif r < 0.015:
            ctrl.seed(rng.normal(size=4))
        elif r < 0.025:
            ctrl.set_gains(GAINS.with_changes(
                controller_type=str(rng.choice(["pd", "spd", "spd_tde"])), delay_steps=int(rng.integers(1, 11)),
                accel_filter_hz=float(rng.choice([0.0, 30.0])), beta=rng.random(4) * 0.3))
            ctrl.blend_ticks = int(rng.integers(0, 9))
        q_d, qd_d, qdd_d, q, qd = (rng.normal(size=4) * s for s in (0.1, 0.5, 3.0, 0.1, 0.5))
        r = rng.random()
        if r < 0.05:
            q_d = q.copy()  # zero error
        elif r < 0.07:
            q_d, q, qd_d, qd = np.full(4, -0.0), np.zeros(4), np.full(4, -0.0), np.zeros(4)  # e = -0.0
        elif r < 0.1:
            q_d = q + rng.normal(size=4) * 50  # far off: saturates
        r = rng.random()
        applied = None if r < 0.2 else last + rng.normal(size=4) * 0.005 if r < 0.6 else rng.normal(size=4) * 20
        res = ctrl.update(q_d, qd_d, qdd_d, q, qd, applied)
        last = res.tau.copy()
        out.append(np.concatenate([res.tau, res.e, res.e_s, res.E, res.E_dot, res.N_hat, res.u]))
    return np.array(out).tobytes()


@needs_core
@pytest.mark.parametrize("seed", range(4))
def test_law_is_bit_identical(seed: int) -> None:
    assert _ticks("compiled", seed) == _ticks("python", seed)


@needs_core
def test_out_buffer_is_the_outputs_and_a_bad_one_is_refused() -> None:
    ctrl, ref = Controller(GAINS, backend="compiled"), Controller(GAINS, backend="python")
    buf = np.empty((7, 4))
    args = (np.full(4, 0.1), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4))
    res, want = ctrl.update(*args, buf), ref.update(*args)
    assert np.shares_memory(res.tau, buf) and res.tau.tobytes() == want.tau.tobytes()
    assert res.u.tobytes() == want.u.tobytes()
    with pytest.raises(ValueError, match="out"):
        ctrl.update(*args, np.empty((6, 4)))
    with pytest.raises(ValueError, match="q_d"):
        ctrl.update(np.zeros(3), *args[1:])
    # A law the core cannot hold is refused whole, the running one kept.
    with pytest.raises(ConfigError, match="delay_steps 70"):
        ctrl.set_gains(GAINS.with_changes(delay_steps=70))
    assert ctrl.gains is GAINS


@needs_core
def test_the_law_writes_the_controller_states_rows_into_its_messages_bytes() -> None:
    """Output's fields are the controller state's rows 3-9, in order, as the module says
    (OUTPUT_ORDER): the node hands the compiled law those rows of its message's own bytes
    (RawPacker.values, an unaligned view) and publishes them as they are."""
    names = [f.name for f in fields(Output)]
    assert compiled.core.OUTPUT_ORDER.split() == names == list(CONTROLLER_STATE_ROWS[3:])
    packer = RawPacker(CONTROLLER_STATE_LAYOUT)
    rows = packer.values()
    ctrl, ref = Controller(GAINS, backend="compiled"), Controller(GAINS, backend="python")
    rng = np.random.default_rng(7)
    for _ in range(30):
        args = tuple(rng.normal(size=4) * 0.1 for _ in range(6))
        res, want = ctrl.update(*args, rows[3:]), ref.update(*args)
        for name in names:
            assert np.shares_memory(getattr(res, name), rows), name
            assert getattr(res, name).tobytes() == getattr(want, name).tobytes(), name
    expected = np.vstack([np.zeros((3, 4)), *(getattr(want, n) for n in names)])
    assert packer.payload() == RawPacker(CONTROLLER_STATE_LAYOUT)(expected)


@needs_core
def test_reference_sample_is_bit_identical() -> None:
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.random(500) * 0.01 + 1e-4) - 0.5  # uneven, with a lead-in
    ref = JointReference(2.25, t, *(rng.normal(size=(500, 4)) for _ in range(3)))
    assert ref._arrays is not None
    times = np.concatenate([rng.uniform(ref.start - 1, ref.end + 1, 5000), 2.25 + t, 2.25 + t + 1e-9,
                            2.25 + t - 1e-9, [ref.start, ref.end, -np.inf, np.inf]])
    for now in times:
        assert np.array(ref.sample(now)).tobytes() == np.array(ref.sample_python(now)).tobytes(), now
    with pytest.raises(ValueError, match="NaN"):
        ref.sample(np.nan)
    ref.use_compiled(False)
    assert ref._arrays is None and np.array(ref.sample(3.0)).tobytes() == np.array(ref.sample_python(3.0)).tobytes()


@needs_core
def test_joint_state_reading_is_the_same_and_says_what_is_not_finite() -> None:
    fast, slow = JointStateReader(compiled.core.gather), JointStateReader()
    pack = RawJointState()
    q, qd, eff = np.array([0.1, -0.0, 2.5, 1e-300]), np.array([1.0, 2.0, -3.0, 4.0]), np.array([0.0, -1.5, 9.0, 7.0])
    raw = pack(_Stamp, q, qd, eff)
    a, b = fast.checked(raw), slow.checked(raw)
    assert a[0] == b[0] == 3_250_000_000 and a[4] is True and b[4] is True
    assert np.array(a[1:4]).tobytes() == np.array(b[1:4]).tobytes() == np.array([q, qd, eff]).tobytes()
    for field in range(3):
        for bad in (np.nan, np.inf):
            vals = [q.copy(), qd.copy(), eff.copy()]
            vals[field][2] = bad
            assert fast.checked(pack(_Stamp, *vals))[4] is False and slow.checked(pack(_Stamp, *vals))[4] is False
    # Any other layout is parsed, as before; a cut payload is refused.
    with pytest.raises(LayoutError):
        fast.checked(raw[:40])
    with pytest.raises(ValueError, match="past the end"):
        compiled.core.gather(raw, (len(raw) - 8,), np.empty((1, 4)))


def _node_ticks(backend: str, seed: int, steps: int = 1500) -> tuple[list[bytes], dict, list[float] | None]:
    """ControllerNode.tick through a hostile run, on the node's real packers, law and plan: a plan
    partly beyond the joint limits (and at a signed zero on one), ticks on and off its grid, before
    its start and after its end, efforts with zeros and signed zeros, live gain changes mid-blend,
    drives turned off and on again (the re-entry's blend and seed), states gone stale. Every
    message published, in order, as bytes; the counts; the last holding torque."""
    import threading
    import types
    from collections import deque

    from par4_control.nodes.controller_node import ControllerNode
    from par4_msgs_py.wiring import COMMAND_LAYOUT

    rng = np.random.default_rng(seed)
    sent: list[bytes] = []
    pub = types.SimpleNamespace(publish=sent.append)
    q_min, q_max = np.array([-0.5, -0.5, -0.5, 0.0]), np.array([0.5, 0.5, 0.5, 0.6])
    n = 400
    t = np.arange(n) * 0.005 - 0.2
    q = np.cumsum(rng.normal(size=(n, 4)) * 0.03, axis=0)
    q[::37, 3] = -0.0
    plan = JointReference(1.0, t, q, rng.normal(size=(n, 4)), rng.normal(size=(n, 4)))
    node = ControllerNode.__new__(ControllerNode)
    pack_cmd, pack_state = RawPacker(COMMAND_LAYOUT), RawPacker(CONTROLLER_STATE_LAYOUT)
    rows = pack_state.values()
    node.__dict__.update(
        last_wall=None, periods=deque(), last_tick=-np.inf, _staged=None, _staged_lock=threading.Lock(),
        params={"state_timeout": 0.02, "reference_timeout": 0.5, "auto_enable": False, "reentry_time": 0.1},
        ref_offset=0.0, active_ticks=0, _enable_future=None, _retry_enable=False, drive_enabled=None,
        disabled_at=None, _reenter=False, _ramp_at_start=False, reentry=None, q_min=q_min, q_max=q_max,
        _limits=list(zip(q_min.tolist(), q_max.tolist(), strict=True)), holding_tau=None,
        counts={k: 0 for k in ("ticks", "stale_state", "stale_reference", "drive_disabled", "reference_clamped",
                               "reentries", "deadline_miss")},
        compute_us=deque(), compute_cpu_us=deque(), lockstep=True, sample_time=0.005, log_due=lambda key: False,
        ctrl=Controller(GAINS, blend_ticks=5, applied_tolerance=0.01, backend=backend), compiled=backend == "compiled",
        pack_cmd=pack_cmd, pack_state=pack_state, rows=rows, out=rows[3:], cmd_values=pack_cmd.values(),
        desired=np.zeros((3, 4)), _holding=np.zeros(4), tick_index=0, cmd_pub=pub, state_pub=pub,
        trace=types.SimpleNamespace(event=lambda *a: None), _tick_done=threading.Event(), reference=plan)
    now = 0.7
    for _ in range(steps):
        r = rng.random()
        now += 0.005 if r < 0.8 else rng.uniform(0.0001, 0.03)  # off the grid; a gap makes the state stale
        node.now = lambda now=now: now
        if r > 0.995:
            node.on_drive_enabled(types.SimpleNamespace(data=node.drive_enabled is False))
        if rng.random() < 0.01:
            node._staged = (GAINS.with_changes(controller_type=str(rng.choice(["pd", "spd", "spd_tde"])),
                                               delay_steps=int(rng.integers(1, 8))), int(rng.integers(0, 6)))
        effort = rng.normal(size=4) * 5
        effort[rng.random(4) < 0.2] = 0.0
        effort[rng.random(4) < 0.05] = -0.0
        node.state = (now - (0.03 if rng.random() < 0.02 else 0.0), rng.normal(size=4) * 0.3,
                      rng.normal(size=4), effort)
        node.tick(now)
    return sent, node.counts, None if node.holding_tau is None else node.holding_tau.tolist()


@needs_core
@pytest.mark.parametrize("seed", range(3))
def test_the_nodes_compiled_tick_publishes_the_python_ticks_bytes(seed: int) -> None:
    """ControllerNode.fused_tick (one Core.tick call) against python_tick, its reference: the
    same commands and controller states to the byte, the same counts and holding torque."""
    fused, python = _node_ticks("compiled", seed), _node_ticks("python", seed)
    assert len(fused[0]) == len(python[0]) and fused[0] == python[0]
    assert fused[1:] == python[1:]
    counts = python[1]
    assert min(counts[k] for k in ("stale_state", "drive_disabled", "reference_clamped", "reentries")) > 0, counts


@needs_core
def test_the_compiled_tick_refuses_bad_buffers() -> None:
    ctrl = Controller(GAINS, backend="compiled")
    z = np.zeros(4)
    args = [None, np.zeros((3, 4)), z - 1, z + 1, z, z, z, np.zeros(4), 1, (0.0, 0, 2), np.zeros((10, 4)), np.zeros(4)]
    assert ctrl.tick(*args) is False
    for at, bad, match in ((1, np.zeros((2, 4)), "desired"), (10, np.zeros((9, 4)), "rows"), (11, np.zeros(3), "cmd"),
                           (7, np.zeros(4).astype(np.float32), "holding"), (2, np.zeros(5), "q_min")):
        with pytest.raises(ValueError, match=match):
            ctrl.tick(*args[:at], bad, *args[at + 1:])
    with pytest.raises(ValueError, match="NaN"):
        ctrl.tick((np.zeros(2), np.zeros((2, 4)), np.zeros((2, 4)), np.zeros((2, 4)), np.nan, 1e-6), *args[1:])
    with pytest.raises(TypeError, match="head"):
        ctrl.tick(*args[:9], (0.0, 1), *args[10:])
    with pytest.raises(RuntimeError, match="compiled"):
        Controller(GAINS, backend="python").tick(*args)


@needs_core
def test_the_compiled_tick_never_commands_a_non_finite_torque() -> None:
    """Finite states the node's finiteness check lets through, far enough off that the law
    saturates, or overflows: Core.tick commands what Controller.update's own rule gives (a
    non-finite torque zeroed, then saturated), never inf or NaN, in the command's values and in the
    state's tau."""
    z = np.zeros(4)
    for q, desired, saturated in (
            (np.array([0.0, -1e3, 1e3, 0.0]), np.array([[1e3, 1e3, -1e3, -1e3], z, z]), True),
            (np.array([0.0, -1e308, 1e308, 0.0]), np.array([[1.0, 1e308, -1e308, 2.0], z, z]), False)):
        ctrl, ref = Controller(GAINS, backend="compiled"), Controller(GAINS, backend="python")
        rows, cmd = np.zeros((10, 4)), np.zeros(4)
        for _ in range(5):
            with np.errstate(all="ignore"):
                want = ref.update(*desired.copy(), q, -q, z).tau
            assert ctrl.tick(None, desired.copy(), z - np.inf, z + np.inf, q, -q, z, np.zeros(4), 1, (0.0, 0, 2),
                             rows, cmd) is False
            assert np.isfinite(cmd).all() and cmd.tobytes() == want.tobytes() == rows[9].tobytes()
        if saturated:  # the law is seen: every joint at its limit
            assert np.abs(cmd).tolist() == GAINS.torque_limit.tolist()
        else:  # an overflow anywhere poisons the coupled errors: torque off, not NaN
            assert cmd.tolist() == [0.0] * 4
