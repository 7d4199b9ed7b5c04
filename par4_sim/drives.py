"""Drive bridge: controller torque command (N·m at the joint) in, joint readings out.

The plant node talks only to a DriveBackend; the simulator (SimBackend) is the default one.

SimBackend reproduces the testbench's signal chain, per control period T:
    command tau (N·m) -> volts = tau / torque_per_volt -> saturate at +-full scale -> DAC code
    (step 2 FS / 2^bits, bipolar: the top code is +FS - step; `saturated` flags a joint whose
    command lay outside the codes' range, DriveParams.torque_limit) -> back to N·m -> transport
    delay (drive.transport_delay_steps + fault command_delay_steps periods) = the drive's output
    torque, reported as effort (what an amplifier reports: its command / current x nominal Kt; it
    cannot see the motor's efficiency), or zero while torque is off, the command has timed out or
    the brakes are on -> x alpha_i (efficiency fault) = the joint torque held over the period,
    integrated by model.Integrator. So effort is exactly the tau(t - L) a TDE controller must
    subtract, and alpha stays an unknown of the plant.
    Command timeout: the latched command drives at most drive.command_timeout_periods periods (the
    one after apply() and the ones after it without a fresh apply()); then the output is zero until
    the next apply() and `timed_out` says so - as a board's own watchdog, so even a dead bridge leaves
    torque off. Brakes (set_brake): the joints are locked where they are (at rest, not integrated),
    the servo is off (effort zero, nothing in flight), time and the encoders run on as usual; on
    release the robot starts from rest at the held angles. reset() keeps the brake state (a software
    restart does not release a cell's brakes); a new SimBackend starts released.
    Encoder: joint angle (+ fault noise) quantised to 2 pi / (counts x gear); a dropout repeats
    a joint's last reading; velocity is the amplifier's speed estimate, the encoder counts
    differenced over the last internal step (T / internal_steps), so it lags by half a millisecond,
    not by half a control period. Randomness comes from one seeded numpy Generator that draws the same numbers
    every period whatever the faults, so runs are bit-for-bit repeatable.

A real drive bridge implements the same interface, so no other node changes. On the testbench
it is a CAN client of the STM32 boards that drive the MR-JE-40A amplifiers in torque mode
(par4_can.backend.CanBackend; where it differs from this sketch its docstring says so: a cell
not at `pose`, or not answering, is its `fault`, not a ValueError):
    reset(pose)   servo-on check, read the encoders once, refuse (ValueError) if the robot is not at
                  rest near `pose`; it cannot move the robot there by itself
    apply(tau)    validate_command, then condition_command's DAC code (the same arithmetic, so
                  `saturated` matches) goes out in the period's CAN frame; alpha and the delay
                  are physics there, not emulated
    torque_off()  send the servo-off / zero-command frame (the amplifier's own safe state)
    set_brake(b)  the boards' brake outputs (with servo-off while engaged); brake_engaged reads
                  them back
    timed_out     the boards' command watchdog (drive.command_timeout_periods) has cut the torque
    advance()     block until the board's next sample frame (the board clock paces the loop; the
                  plant node runs in clock_mode realtime) and decode encoder counts and velocity
    read()        the decoded counts in rad, the board's velocity, the amplifier's torque monitor
                  (effort) and the DAC clipping flags of the command behind it
    pose          kinematics.solve_fk of the measured angles (no ground truth on hardware)
    set_faults()  refuse anything but the nominal state: faults are injected only in simulation
    time, tick    from the board's sample counter
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from par4_control.config import ConfigError, subtree
from par4_control.dynamics import N_ACT, ClosedChainModel
from par4_control.kinematics import solve_ik

from . import model as _model
from .faults import MAX_DELAY_STEPS, FaultState
from .model import Integrator


@dataclass(frozen=True)
class DriveParams:
    """The `plant` section's drive.* keys (and model.gear_ratio); no defaults: config/par4.yaml."""

    torque_per_volt: float  # N·m at the joint per volt of analog command
    command_full_scale: float  # V
    command_bits: int  # DAC resolution over +-full scale
    encoder_counts: int  # per motor revolution
    gear_ratio: float
    transport_delay_steps: int  # periods
    command_timeout_periods: int  # periods a latched command may drive without a fresh one
    start_held: bool = False  # reset(): the servo holds the robot at rest (see SimBackend.reset)

    @staticmethod
    def from_params(params: dict[str, Any]) -> DriveParams:
        d = subtree(params, "drive")
        try:
            out = DriveParams(
                torque_per_volt=float(d["torque_per_volt"]),
                command_full_scale=float(d["command_full_scale"]),
                command_bits=int(d["command_bits"]), encoder_counts=int(d["encoder_counts"]),
                gear_ratio=float(params["model.gear_ratio"]),
                transport_delay_steps=int(d.get("transport_delay_steps", 0)),
                command_timeout_periods=int(d["command_timeout_periods"]),
                start_held=bool(d.get("start_held", False)),
            )
        except KeyError as exc:
            raise ConfigError(f"missing parameter {exc}") from exc
        positive = (out.torque_per_volt, out.command_full_scale, out.command_bits, out.encoder_counts,
                    out.gear_ratio)
        if not all(math.isfinite(v) and v > 0 for v in positive) or out.command_bits > 32:
            raise ConfigError("drive parameters must be positive (command_bits <= 32)")
        if not 0 <= out.transport_delay_steps <= MAX_DELAY_STEPS:
            raise ConfigError(f"drive.transport_delay_steps must lie in [0, {MAX_DELAY_STEPS}]")
        if out.command_timeout_periods < 1:
            raise ConfigError("drive.command_timeout_periods must be >= 1")
        return out

    @property
    def dac_step(self) -> float:
        """V per DAC code."""
        return 2.0 * self.command_full_scale / 2**self.command_bits

    @property
    def encoder_step(self) -> float:
        """rad at the joint per encoder count."""
        return 2.0 * math.pi / (self.encoder_counts * self.gear_ratio)

    @cached_property
    def _dac(self) -> tuple[int, float, float, float, float, float]:
        """dac_codes' constants, computed once: (half the codes, full scale V, step V, N·m per V,
        lowest and highest torque the codes reach)."""
        half, step, tpv = 2 ** (self.command_bits - 1), self.dac_step, self.torque_per_volt
        return half, self.command_full_scale, step, tpv, -half * step * tpv, (half - 1) * step * tpv

    @property
    def torque_limit(self) -> tuple[float, float]:
        """Lowest and highest joint torque the DAC can command, N·m."""
        half = 2 ** (self.command_bits - 1)
        return -half * self.dac_step * self.torque_per_volt, (half - 1) * self.dac_step * self.torque_per_volt


def validate_command(tau_cmd: Any) -> np.ndarray:
    """(4,) finite float array, or ValueError: nothing else may reach a drive."""
    try:
        tau = np.asarray(tau_cmd, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"torque command is not numeric: {tau_cmd!r}") from exc
    if tau.shape != (N_ACT,):
        raise ValueError(f"torque command must have {N_ACT} entries, got shape {tau.shape}")
    if not all(map(math.isfinite, tau.tolist())):  # four floats: cheaper than numpy's ufuncs
        raise ValueError(f"torque command is not finite: {tau.tolist()}")
    return tau


def condition_command(tau: np.ndarray, drive: DriveParams) -> np.ndarray:
    """N·m -> volts -> saturate -> DAC code -> N·m: the torque the amplifier is asked for."""
    return _condition(tau, drive)[0]


def _condition(tau: np.ndarray, drive: DriveParams) -> tuple[np.ndarray, np.ndarray]:
    """condition_command's torque and, per joint, whether it was clipped: the command lies outside
    DriveParams.torque_limit, the range of the DAC's codes (+FS itself is one step past the top).

    Plain floats for four values (numpy's per-call cost is larger than the work); round() is
    round-half-even like np.round.
    """
    codes, clipped = dac_codes(tau, drive)
    return code_torque(codes, drive), np.array(clipped)


def dac_codes(tau: np.ndarray, drive: DriveParams) -> tuple[list[int], list[bool]]:
    """The DAC code per joint of a torque command (N·m), and whether it was clipped: the integers
    a drive bridge puts on the bus (par4_can), computed exactly as the simulator conditions."""
    half, fs, step, tpv, lo, hi = drive._dac
    values = tau.tolist()
    codes = [min(max(round(min(max(t / tpv, -fs), fs) / step), -half), half - 1) for t in values]
    return codes, [t < lo or t > hi for t in values]


def code_torque(codes: list[int], drive: DriveParams) -> np.ndarray:
    """N·m of DAC codes (the drive's output torque for them): the one expression for it."""
    _, _, step, tpv, _, _ = drive._dac
    return np.array([c * step * tpv for c in codes])


_ZERO = np.zeros(N_ACT)  # shared, never written: SimBackend hands out copies
_NO_CLIP = np.zeros(N_ACT, dtype=bool)
_ZERO.flags.writeable = _NO_CLIP.flags.writeable = False


@dataclass(frozen=True)
class JointReading:
    """What the drives report for one period: rad, rad/s, and effort = the drive's output torque
    over the period, N·m (the conditioned, delayed command; zero while torque is off, timed out or
    braked), before the motor and its efficiency alpha. saturated: the command behind effort was
    clipped to the DAC's range."""

    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    saturated: np.ndarray = field(default_factory=lambda: np.zeros(N_ACT, dtype=bool))


def handing_over_after(engaged: bool, was_braked: bool, tick: int, start_held: bool, handing_over: bool) -> bool:
    """Whether drives are handing over after a brake command (set_brake): released after tick 0
    from the brakes, with servos that hold the load (drive.start_held), or released and already
    handing over. One rule for every backend (the simulator's servos, the cell's boards)."""
    return (not engaged and was_braked and tick > 0 and start_held) or (handing_over and not engaged)


class DriveBackend(ABC):
    """The operations the plant node needs; see the module docstring for a hardware version."""

    sample_time: float

    @abstractmethod
    def reset(self, pose: np.ndarray | None = None) -> None:
        """Start (again) at rest at pose (x, y, z, theta), torque off, t = 0; brakes as they were."""

    @abstractmethod
    def apply(self, tau_cmd: np.ndarray) -> None:
        """Latch a joint torque command (N·m, (4,)) for the next periods; ValueError if invalid."""

    @abstractmethod
    def torque_off(self) -> None:
        """Zero torque from the next period on, and drop commands still in flight."""

    @abstractmethod
    def advance(self) -> None:
        """Run one control period with the latched command."""

    @abstractmethod
    def set_brake(self, engaged: bool) -> None:
        """Engage (lock the joints, servo off) or release the brakes, from the next period on."""

    @property
    @abstractmethod
    def brake_engaged(self) -> bool:
        """Whether the brakes hold the joints."""

    @property
    @abstractmethod
    def timed_out(self) -> bool:
        """The latched command has expired (no apply() for too long): output zero until the next."""

    @abstractmethod
    def read(self) -> JointReading:
        """The readings at the end of the last period."""

    @property
    @abstractmethod
    def pose(self) -> np.ndarray:
        """Platform pose (x, y, z, theta), m and rad."""

    @abstractmethod
    def set_faults(self, faults: FaultState) -> None:
        """Apply a fault state from the next period on."""

    @property
    @abstractmethod
    def time(self) -> float:
        """s since reset."""

    @property
    @abstractmethod
    def tick(self) -> int:
        """Periods since reset."""

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        """True (q, qd); hardware only has its measurement."""
        r = self.read()
        return r.q, r.qd

    def snapshot(self) -> tuple[np.ndarray, ...]:
        """(q, qd, effort, saturated) of read(), truth()'s (q, qd) and pose, as new arrays: what a
        period hands out (Plant.state). A backend may give it more cheaply than the three calls."""
        r = self.read()
        q_true, qd_true = self.truth()
        return r.q, r.qd, r.effort, r.saturated, q_true, qd_true, self.pose

    @property
    def handing_over(self) -> bool:
        """After a release the servos hold the load until the next apply(); the plant node applies
        only a command that answered a state with `handover_reported` (none: no handover)."""
        return False

    @property
    def handover_reported(self) -> bool:
        """Handing over, and the state read now reports the servos holding the load."""
        return False

    @property
    def fault(self) -> str:
        """A problem of the drives' link that must turn the torque off ("" = none): the plant node
        disables (latched) while it is set and refuses to enable. The simulator has none."""
        return ""

    def status(self) -> dict[str, str]:
        """Backend-specific /diagnostics values (link counters and the like)."""
        return {}

    def close(self) -> None:  # noqa: B027 - optional: the simulator holds nothing
        """Release the link (after the node's safe stop has sent torque off)."""


class SimBackend(DriveBackend):
    """The simulated robot: drive signal chain + encoder model around model.Integrator."""

    def __init__(
        self, model: ClosedChainModel, drive: DriveParams, sample_time: float, internal_steps: int,
        seed: int = 0, initial_pose: np.ndarray | None = None, dynamics_backend: str = "auto",
    ) -> None:
        if not (sample_time > 0 and internal_steps >= 1):
            raise ConfigError("sample_time must be > 0 and internal_steps >= 1")
        self.model = model
        self.drive = drive
        self.sample_time = float(sample_time)
        self.internal_steps = int(internal_steps)
        self.seed = int(seed)
        self.initial_pose = np.array([0.1, 0.0, -0.5, 0.0]) if initial_pose is None else \
            np.asarray(initial_pose, dtype=float).reshape(4)
        self._nominal = model.params
        self._faults = FaultState()
        self._fault_terms()
        self._encoder_step, self._h = drive.encoder_step, self.sample_time / self.internal_steps  # for _sense
        # dynamics_backend: auto | python | compiled (par4_sim.model); integrator.backend is the one in force
        self.integrator = Integrator(model, self.sample_time / self.internal_steps, dynamics_backend)
        # With the compiled integrator the drive chain runs compiled too, its per-period state held
        # by the integrator's core (drive_*: the same bits, test_plant_core); the Python below
        # stays the reference.
        self._native = _model._plant_core if self.integrator.backend == "compiled" else None
        self._drive = self.integrator._core if self._native is not None else None
        if self._drive is not None:
            self._drive.drive_setup(drive.command_timeout_periods, self.internal_steps, self._h, drive.encoder_step,
                                    *drive._dac, MAX_DELAY_STEPS + drive.transport_delay_steps)
            self._fault_terms()
        self._brake = False
        self.reset()

    def reset(self, pose: np.ndarray | None = None) -> None:
        """At rest at `pose`, torque off. With drive.start_held (and the brakes released) the robot
        is held there as the testbench's servos hold it before a run: until the first advance()
        the effort read is the drives' holding torque, G(q) / alpha on the DAC's grid, so a TDE's
        first tau(t - L) is the load the drives carry, not zero (it used to let the platform sag
        0.2-0.4 deg before the estimator learnt the load)."""
        pose = self.initial_pose if pose is None else np.asarray(pose, dtype=float).reshape(4)
        ik = solve_ik(self.model.robot, pose)
        if not ik.ok[0]:
            raise ValueError(f"cannot start at pose {pose.tolist()}: {ik.reason[0]}")
        self.integrator.reset(ik.q[0], pose_hint=pose)
        self._rng = np.random.default_rng(self.seed)
        self._bitgen = self._rng.bit_generator.capsule  # the compiled path draws from the same stream
        self._t, self._tick = 0.0, 0
        q_read = self._quantise(ik.q[0])
        if self._drive is not None:  # the compiled path keeps the drive's state below in the core
            self._drive.drive_reset(q_read)
        else:
            self._cmd: np.ndarray | None = None  # conditioned command, None = torque off
            self._clipped = np.zeros(N_ACT, dtype=bool)  # of _cmd
            self._stale = 0  # advance() calls since the last apply()
            # (output torque, clipped) of the previous periods, newest last
            self._history: deque[tuple[np.ndarray, np.ndarray]] = deque(
                maxlen=MAX_DELAY_STEPS + self.drive.transport_delay_steps)
            self._effort = np.zeros(N_ACT)
            self._saturated = np.zeros(N_ACT, dtype=bool)
            self._q_read = q_read
            self._qd_read = np.zeros(N_ACT)
        self._pose = self.model.configure(ik.q[0])
        self._held = self.drive.start_held and not self._brake
        self._release_hold = False
        self._hold_cache: tuple[np.ndarray, np.ndarray] | None = None  # (effort, clipped) of the handover

    def _holding_effort(self) -> tuple[np.ndarray, np.ndarray]:
        """(effort, clipped) of drives holding the robot at rest where it is, with the faults in force."""
        q = self.integrator.q
        alpha = np.asarray(self._faults.alpha, dtype=float)
        tau = self.model.gravity(q) / np.where(alpha > 0, alpha, 1.0)
        self.model.configure(q, pose_hint=self._pose)  # back on the integrator's branch
        return _condition(tau, self.drive)

    def apply(self, tau_cmd: np.ndarray) -> None:
        tau = validate_command(tau_cmd)
        self._release_hold = False  # a command after the handover: from now on the commands drive
        if self._drive is not None:  # dac_codes and code_torque, latched, in one compiled call
            self._drive.drive_apply(tau)
            return
        self._cmd, self._clipped = _condition(tau, self.drive)
        self._stale = 0

    @property
    def handing_over(self) -> bool:
        """After a release (set_brake): the servo holds the load until the next apply(); the
        bridge applies only a command that answered a state of the handover (plant node)."""
        return self._release_hold

    @property
    def handover_reported(self) -> bool:
        """The state read now carries the handover's holding torque (here: from the release on)."""
        return self._release_hold

    def apply_codes(self, codes: list[int], clipped: list[bool]) -> None:
        """Latch DAC codes as they arrive from a bus (the emulated cell): apply() without the
        conditioning, which the bridge did (`clipped` is its report of it)."""
        self._release_hold = False
        if self._drive is not None:
            self._drive.drive_latch(code_torque(codes, self.drive), [bool(c) for c in clipped])
            return
        self._cmd, self._clipped = code_torque(codes, self.drive), np.array(clipped, dtype=bool)
        self._stale = 0

    @property
    def latched(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The latched conditioned command (N·m) and its clip flags; None while torque is off:
        what the boards' DACs hold (the emulated cell reads it back)."""
        if self._drive is not None:
            return self._drive.drive_latched()
        return None if self._cmd is None else (self._cmd.copy(), self._clipped.copy())

    def torque_off(self) -> None:
        self._release_hold = False
        if self._drive is not None:
            self._drive.drive_torque_off()
            return
        self._cmd = None
        self._history.clear()

    def set_brake(self, engaged: bool) -> None:
        # Brakes on: they carry the load now, not the servo. Released before anything ran (tick 0,
        # as a cell's boards are at its first enable): the servo holds it, as at a held start.
        self._held = (self._held or (self._tick == 0 and self.drive.start_held)) and not engaged
        # Released later (a real-time enable, a re-enable): the servo takes the load over from the
        # brakes and holds it at rest until the next apply() (the plant node applies only a command
        # that answered a handover state), as a servo-on-then-release sequence does, so the first
        # effort the controller reads is the load, not zero (a released platform fell 1.2-3 mrad
        # while a TDE starting from zero learnt it).
        self._release_hold = handing_over_after(engaged, self._brake, self._tick, self.drive.start_held,
                                                self._release_hold)
        self._hold_cache = None
        if engaged and not self._brake:  # locked where it is: at rest from now on
            self.integrator.reset(self.integrator.q, pose_hint=self._pose)
            if self._drive is not None:
                self._drive.drive_clear_history()
            else:
                self._history.clear()
        self._brake = bool(engaged)

    @property
    def brake_engaged(self) -> bool:
        return self._brake

    @property
    def timed_out(self) -> bool:
        if self._drive is not None:
            return self._drive.drive_timed_out()
        return self._cmd is not None and self._stale > self.drive.command_timeout_periods

    def advance(self) -> None:
        self._held = False  # from now on the commands drive
        if self._drive is not None:
            self._advance_compiled()
            return
        if self._release_hold:  # the handover (set_brake): at rest, the servo holding the load
            self._stale += 1
            self._history.clear()
            self._tick += 1
            self._t = self._tick * self.sample_time
            if self._hold_cache is None:  # at rest where the brakes left it: the same load every period
                self._hold_cache = self._holding_effort()
            self._effort, self._saturated = self._hold_cache
            self._sense()
            return
        zero, unclipped = _ZERO, _NO_CLIP
        stale = self._stale + 1
        # Servo off, timed out or braked: zero output at once, and nothing left in flight.
        live = self._cmd is not None and stale <= self.drive.command_timeout_periods and not self._brake
        cmd, clipped = (self._cmd, self._clipped) if live else (zero, unclipped)
        delay = self._delay
        if delay == 0 or not live:
            out, sat = cmd, clipped
        else:  # _history holds (output, clipped) of the previous periods, newest last
            out, sat = self._history[-delay] if len(self._history) >= delay else (zero, unclipped)
        if not self._brake:  # braked: the joints stay locked at rest, the integrator is not advanced
            # alpha = 1 is skipped: 1.0 * x is x, bit for bit
            applied = (out if self._alpha is None else self._alpha * out) if live else zero
            self.integrator.advance(applied, self.internal_steps, self._wrench)  # SimulationError: nothing changed
            self._pose = self.model.pose  # advance leaves the model closed at the new q
        self._stale = stale
        if not live:
            self._history.clear()
        self._history.append((cmd, clipped))
        self._tick += 1
        self._t = self._tick * self.sample_time  # no accumulated round-off
        self._effort, self._saturated = out, sat
        self._sense()

    def _advance_compiled(self) -> None:
        """advance() with the drive's state in the core (drive_period: the branches above, in the
        same order, the integrator's sub-steps and _sense included; drive_hold: the handover)."""
        it, d = self.integrator, self._drive
        if self._release_hold:
            self._tick += 1
            self._t = self._tick * self.sample_time
            if self._hold_cache is None:
                self._hold_cache = self._holding_effort()
            d.drive_hold(*self._hold_cache, self._bitgen, it.q_list, it.q_before_last)
            return
        if not self._brake:
            it.prepare_core()
        try:
            out = d.drive_period(it.q_list, it._qd, it.q_before_last, self._brake, self._bitgen)
        except (ValueError, ArithmeticError) as exc:  # nothing changed, as above
            raise it.core_failure(exc) from exc
        if out is not None:  # not braked: the integrator moved
            it.adopt_core(*out)
            self._pose = self.model.pose
        self._tick += 1
        self._t = self._tick * self.sample_time  # no accumulated round-off

    def _quantise(self, q: np.ndarray) -> np.ndarray:
        step = self.drive.encoder_step
        return np.round(q / step) * step

    def _fault_terms(self) -> None:
        """What advance and _sense read of the fault state every period, read out of it once."""
        f = self._faults
        self._delay = self.drive.transport_delay_steps + f.command_delay_steps
        alpha = f.alpha
        self._alpha = None if all(a == 1.0 for a in alpha) else np.asarray(alpha)
        self._wrench = None if not any(f.force) else np.asarray(f.force)
        self._noise_std, self._dropout = f.sensor_noise_std, f.encoder_dropout
        if getattr(self, "_drive", None) is not None:
            self._drive.drive_faults(self._delay, self._alpha, self._wrench, self._noise_std, self._dropout)

    def _sense(self) -> None:  # compiled: sense4 in drive_period / drive_hold
        noise = self._rng.standard_normal(N_ACT).tolist()  # drawn every period: same stream
        draw = self._rng.random(N_ACT).tolist()  # whatever the faults
        std, p, step = self._noise_std, self._dropout, self._encoder_step
        old = self._q_read.tolist()
        q_true = self.integrator.q_list
        q = [o if u < p else round((x + std * n) / step) * step
             for x, n, u, o in zip(q_true, noise, draw, old, strict=True)]
        # The amplifier's speed estimate: encoder counts differenced over the last internal step
        # (1 ms), not over the 5 ms period, whose half-period lag alone destabilises the TDE loop.
        h = self._h
        self._qd_read = np.array([
            0.0 if u < p else (round(x / step) - round(xp / step)) * step / h  # a frozen count reads still
            for x, xp, u in zip(q_true, self.integrator.q_before_last, draw, strict=True)])
        self._q_read = np.array(q)

    def read(self) -> JointReading:
        return JointReading(*self.snapshot()[:4])

    def snapshot(self) -> tuple[np.ndarray, ...]:
        """DriveBackend.snapshot without the JointReading in between (every period)."""
        if self._drive is not None:
            q, qd, effort, saturated = self._drive.drive_readings()  # new arrays
        else:
            q, qd, effort, saturated = self._q_read.copy(), self._qd_read.copy(), self._effort, self._saturated
        if self._held:  # computed when read: the faults in force at tick 0 (a payload) count
            effort, saturated = self._holding_effort()
        elif self._drive is None:
            effort, saturated = effort.copy(), saturated.copy()
        it = self.integrator
        return q, qd, effort, saturated, it.q, it.qd, self._pose.copy()

    @property
    def pose(self) -> np.ndarray:
        return self._pose.copy()

    def set_faults(self, faults: FaultState) -> None:
        self._faults = faults
        self._hold_cache = None  # a payload or efficiency change changes the holding torque
        self._fault_terms()
        n = self._nominal
        self.model.set_params(replace(
            n, payload_mass=n.payload_mass + faults.payload_mass, mass_scale=n.mass_scale * faults.mass_scale,
            friction_scale=n.friction_scale * faults.friction_scale,
        ))

    @property
    def faults(self) -> FaultState:
        return self._faults

    @property
    def time(self) -> float:
        return self._t

    @property
    def tick(self) -> int:
        return self._tick

    def truth(self) -> tuple[np.ndarray, np.ndarray]:
        return self.integrator.q, self.integrator.qd
