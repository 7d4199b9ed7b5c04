"""controller: PD, SPD or SPD-TDE at 200 Hz on the node clock.

A tick is the arrival of the plant's state for that tick (200 Hz), so the command answers the
newest measurement at once. Lockstep (use_sim_time): the first command waits until the reference
exists and `wait_for_subscribers` listen on the command topic, so start-up never depends on process
timing. Real time: a 200 Hz timer on the node clock watches for a state that stops coming and then
commands zero torque.

Safety of the loop:
- only the newest state is ever answered: the state subscription keeps one sample (depth 1), and in
  real time a state older than `state_timeout` is dropped, so a stall (SIGSTOP, CPU starvation, a
  slow callback) is followed by one answer to the present, never by a burst through a backlog;
- the TDE's tau(t-L) is what the drives report they applied (the state's effort), so nothing the
  drives did not apply (watchdog, e-stop, brakes) can wind the estimator up;
- joint states from more than one publisher are refused (SourceGuard: who actually sends) and the
  controller commands zero torque until one source remains;
- parameter services and the (large) reference run on an auxiliary thread (AuxThread), so a gain
  check or a plan arrival never delays a tick; an accepted change is handed over whole and taken at
  the next tick, blended over blend_time;
- the sampled reference is clamped to the joint limits (counted on /diagnostics);
- when the drives were off (/par4/drive_enabled false: e-stop, watchdog, a limit) the plan waits:
  it resumes where the brakes stopped the platform, from rest, its own time ramping up to full
  speed over reentry_time (Reentry), the estimator seeded with the torque that last held the
  platform; a real-time start (enabled before the path begins) ramps into the path the same way.
  A lockstep run never has its drives off, so its reference is the plan's to the bit;
- with `auto_enable`, once it first has a plan and a fresh state it asks the drive bridge to
  enable (/par4/enable); after an e-stop only an explicit enable re-enables.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.time import Time
from std_srvs.srv import Trigger

from par4_control import compiled
from par4_control.config import ConfigError, drive_resolution
from par4_control.controllers import GAIN_SET, Controller, Gains
from par4_control.dynamics import workspace_mass_matrices
from par4_control.gain_check import validate
from par4_control.nodes.parameters import declare_from_config
from par4_control.reference import JointReference, Reentry
from par4_msgs_py import runtime
from par4_msgs_py.aux_thread import AuxThread
from par4_msgs_py.cdr import JointStateReader, LayoutError, RawPacker, cdr_stamp
from par4_msgs_py.convert import trajectory_from_cdr
from par4_msgs_py.runtime import end_process, flush_publishers, publisher, realtime_scheduling, run_node, subscription
from par4_msgs_py.sources import SourceGuard
from par4_msgs_py.throttle import LogThrottle
from par4_msgs_py.trace import CMD_OUT, STATE_IN, TICK, Trace
from par4_msgs_py.wiring import (
    COMMAND_LAYOUT,
    CONTROLLER_CODES,
    CONTROLLER_STATE_LAYOUT,
    JOINT_NAMES,
    LATEST,
    SERVICES,
    START_LATCHED,
    TOPICS,
    diagnostic_name,
)

LIVE = set(GAIN_SET)  # validated as one set (gain_check) and handed over whole
# auto_enable asks only once the loop has run this many ticks in a row with a plan and a fresh state,
# so the bridge is not enabled in the middle of the plan's arrival (a burst of CPU on every node).
ENABLE_AFTER_TICKS = 40
ENABLE_RETRY = 0.1  # s after a refusal before asking the bridge again (while still steadily active)
# A parameter check or a plan hands the GIL back to the loop within this (s; Python's default 5 ms).
SWITCH_INTERVAL = 0.0005


def stamp_seconds(stamp) -> float:
    return Time.from_msg(stamp).nanoseconds * 1e-9


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller", start_parameter_services=False)
        self.trace = Trace("controller")
        sys.setswitchinterval(SWITCH_INTERVAL)
        params = declare_from_config(self, "controller")
        self.params = params
        self.gains = Gains.from_params(params)
        self.masses, self.damping = workspace_mass_matrices(params)
        verdict = validate(self.gains, self.masses, self.damping)
        if not verdict.ok:
            raise ConfigError(f"configured gains refused: {verdict}")
        self.ctrl = Controller(self.gains, blend_ticks=self._blend_ticks(params),
                               applied_tolerance=drive_resolution(), backend=str(params["compute_backend"]))
        self.compiled = self.ctrl.backend == "compiled"  # the law, the reference and the state reading
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        self.node_time = runtime.NodeTime(self.get_clock())  # the node clock, read at every state without a Time object
        self.sample_time = float(params["sample_time"])
        self.wait_for = int(params["wait_for_subscribers"])
        self.q_min = np.asarray(params["limits.q_min"], dtype=float)
        self.q_max = np.asarray(params["limits.q_max"], dtype=float)
        self._limits = list(zip(self.q_min.tolist(), self.q_max.tolist(), strict=True))  # per tick, in floats

        self.cmd_pub = publisher(self, "torque_command")
        self.state_pub = publisher(self, "controller_state")
        # Published as CDR bytes filled in place (cdr.RawPacker): rclpy converts no message.
        self.pack_cmd, self.pack_state = RawPacker(COMMAND_LAYOUT), RawPacker(CONTROLLER_STATE_LAYOUT)
        # The controller state's rows over its message's own bytes, refilled each tick; the
        # compiled law writes rows 3-9 (Output's fields, in their order) there itself.
        self.rows = self.pack_state.values()
        self.out = self.rows[3:]
        # The compiled tick (Core.tick) writes the command's values, its sample of the plan and
        # the holding torque in place too: one call from the state to both messages.
        self.cmd_values = self.pack_cmd.values()
        self.desired = np.zeros((3, 4))
        self._holding = np.zeros(4)
        self.diag_pub = publisher(self, "diagnostics")
        # Taken raw and read straight into arrays (cdr.JointStateReader): no message object.
        self.state_sub = subscription(self, "joint_states", self.trace.watch(self.on_state), raw=True, qos=LATEST)
        self.read_state = JointStateReader(compiled.core.gather if self.compiled else None)
        subscription(self, "drive_enabled", self.on_drive_enabled)
        self.add_on_set_parameters_callback(self.on_set_parameters)

        self.reference: JointReference | None = None
        self.state: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.last_tick = -np.inf
        self.pending: float | None = None
        self.tick_index = 0
        self.guard = SourceGuard(grace=20 * self.sample_time, hold=1.0)
        self.log_due = LogThrottle(1.0).due  # the loop's warnings, at most one a second each (throttle.py)
        self.counts = {"ticks": 0, "stale_state": 0, "stale_reference": 0, "bad_state": 0, "deadline_miss": 0,
                       "dropped_old_states": 0, "refused_source": 0, "reference_clamped": 0,
                       "source_conflicts": 0, "drive_disabled": 0, "reentries": 0}
        self.compute_us: deque[float] = deque(maxlen=2000)  # wall time per tick
        # The tick thread's own CPU time per tick: the wall time less what preemption (the bridge's
        # higher priority, the host) and blocking took from it.
        self.compute_cpu_us: deque[float] = deque(maxlen=2000)
        self.periods: deque[float] = deque(maxlen=2000)
        self.last_wall: float | None = None
        self.last_verdict = str(verdict)
        self._staged: tuple[Gains, int] | None = None  # accepted on the aux thread, taken by the next tick
        self._staged_lock = threading.Lock()
        self.enable_state = "not requested"
        self._enable_future = None
        self._enable_lock = threading.Lock()
        self._retry_enable = False
        self._refused_at = 0.0  # monotonic s of the bridge's last refusal
        self.active_ticks = 0  # consecutive ticks with a plan and a fresh state
        self.drive_enabled: bool | None = None  # None: no bridge has said (taken as enabled)
        self.reentry: Reentry | None = None
        self._reenter = False
        self._ramp_at_start = False
        self.disabled_at: float | None = None
        self.holding_tau: np.ndarray | None = None  # the drives' last non-zero output, per joint
        self.ref_offset = 0.0  # s the plan was paused by disabled drives (0 in a run that never stops)

        # Parameter services, the reference and the enable client live on the auxiliary thread.
        self.aux = AuxThread(self)
        # Taken raw and read straight into arrays, paced between ticks (see on_reference).
        subscription(self.aux.node, "reference", self.on_reference, raw=True)
        self._tick_done = threading.Event()  # set at the end of every tick
        # The first enable goes through the bridge's `start` service, which never releases a latch
        # (an operator's e-stop before it, a trip): that is the operator's `enable` alone.
        self.enable_client = self.aux.node.create_client(Trigger, SERVICES["start"].relative)
        self._enable_wanted: bool | None = None  # the loop's ask (True: the first), taken on the aux thread
        self._enable_asked_at = -np.inf
        self._enable_trigger = self.aux.node.create_guard_condition(self._on_enable_wanted)

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self.create_timer(0.02, self.retry_pending, clock=steady)
        else:
            self.create_timer(self.sample_time, self.trace.watch(self.on_timer))
        # On the auxiliary thread, right after a tick (between_ticks): building the report takes
        # milliseconds of Python, which on the loop's thread could delay a tick.
        self.aux.node.create_timer(1.0, self.on_diagnostics_timer, clock=steady)
        self.scheduling = ("default (lockstep)" if self.lockstep
                           else realtime_scheduling(int(params["realtime_priority"]), int(params["realtime_cpu"])))
        self.aux.start()  # after: its thread leaves real-time scheduling to the loop (AuxThread._spin)
        self.get_logger().info(
            f"{self.gains.controller_type} at {1 / self.sample_time:.0f} Hz "
            f"({'lockstep on sim time' if self.lockstep else 'real time, ' + self.scheduling}); "
            f"gain check: {verdict.tde_norm:.3f} "
            f"(eq. 25), spectral radius {verdict.spectral_radius:.4f}; {self.ctrl.backend_info}"
        )

    @staticmethod
    def _blend_ticks(params) -> int:
        return max(0, int(round(float(params["blend_time"]) / float(params["sample_time"]))))

    # ---- inputs -------------------------------------------------------------------------------
    def on_reference(self, raw: bytes) -> None:
        """Aux thread: read the whole plan there, hand it over as one value. It shares the
        interpreter with the loop, so while the loop ticks in real time the reading goes on in
        chunks right after a tick (between_ticks): as one piece, deserialised into Python objects,
        a 40 s plan held the interpreter for 0.4 s and stretched 50-140 ticks to 4-20 ms each."""
        try:
            ref = reference_from_cdr(raw, self.between_ticks)
        except ValueError as exc:
            self.get_logger().error(f"reference refused: {exc}")
            return
        ref.use_compiled(self.compiled)
        self.reference = ref
        self.get_logger().info(
            f"reference: {len(ref.t)} samples from t = {ref.start:.3f} s (path from {ref.t0:.3f} s) to {ref.end:.3f} s")
        # A tick waiting for it (lockstep) is retried by the loop's own 20 ms timer: ticks never
        # run on this thread.

    def between_ticks(self) -> None:
        """Aux thread, between two chunks of slow work: in a real-time loop that is ticking, wait
        for the end of the next tick (at most two periods), so the chunk runs while the loop has
        nothing to do. Lockstep waits for the plan before its first tick: nothing to wait for."""
        if self.lockstep or self.counts["ticks"] == 0:
            return
        self._tick_done.clear()
        self._tick_done.wait(2 * self.sample_time)

    def now(self) -> float:
        return self.node_time.seconds()

    def on_state(self, raw: bytes, info) -> None:
        self.trace.event(STATE_IN, info)
        mono = time.monotonic()
        if not self.guard.admit(info.get("publication_sequence_number"), mono, self.count_state_publishers):
            self.counts["refused_source"] += 1
            self.counts["source_conflicts"] = self.guard.conflicts
            self.state = None  # whichever source is genuine, none can be trusted now
            if self.log_due("source"):
                self.get_logger().error(
                    "joint states from more than one publisher: refusing them (zero torque) until one source "
                    f"remains; publishers: {self.state_publishers()}")
            if self.lockstep:  # the plant waits for an answer: zero torque keeps time going
                try:
                    stamp = cdr_stamp(raw) * 1e-9
                except LayoutError:
                    return
                if stamp > self.last_tick:
                    self.tick(stamp)
            return
        try:
            stamp_ns, q, qd, effort, finite = self.read_state.checked(raw)
            if not finite:
                if not (np.isfinite(q).all() and np.isfinite(qd).all()):  # methods: np.all's wrapper costs 3x
                    raise LayoutError("non-finite position or velocity")
                raise LayoutError("non-finite or missing effort (the drives' applied torque)")
        except LayoutError as exc:
            self.counts["bad_state"] += 1
            if self.log_due("bad_state"):
                self.get_logger().warning(f"joint state rejected: {exc}")
            return
        stamp = stamp_ns * 1e-9  # as rclpy's Time(...).nanoseconds * 1e-9
        if not self.lockstep:
            age, limit = self.now() - stamp, float(self.params["state_timeout"])
            if age > limit:
                self.counts["dropped_old_states"] += 1  # after a stall: answer the present, not the past
                return
            if age < -limit:  # a stamp from the future would make every genuine state look answered
                self.counts["bad_state"] += 1
                if self.log_due("future"):
                    self.get_logger().warning(f"joint state stamped {-age:.3f} s in the future: rejected")
                return
        self.state = (stamp, q, qd, effort)
        if self.lockstep:
            self.try_tick(stamp)
        elif stamp > self.last_tick:
            self.tick(stamp)

    def on_drive_enabled(self, msg) -> None:
        """The bridge's enable state. Off: command zero and forget the estimator's past (the drives
        apply nothing). Back on: re-enter the plan from where the brakes held the platform."""
        now = self.now()
        if msg.data and self.drive_enabled is False:
            self._reenter = True  # the next tick starts the blend from its measured position
            ref = self.reference
            if ref is not None and self.disabled_at is not None:
                # The plan waits for the robot: the time the drives were off after the path had
                # started is not skipped, the path resumes where the brakes stopped it.
                self.ref_offset += max(0.0, now - max(self.disabled_at, ref.start + self.ref_offset))
        elif not msg.data and self.drive_enabled is not False:
            self.disabled_at = now
        self.drive_enabled = bool(msg.data)

    def count_state_publishers(self) -> int:
        """Asked by the guard only at an ambiguous moment or as a hold ends (par4_msgs_py.sources)."""
        return len(self.get_publishers_info_by_topic(TOPICS["joint_states"].relative))

    def state_publishers(self) -> str:
        infos = self.get_publishers_info_by_topic(TOPICS["joint_states"].relative)
        return ", ".join(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos) or "none"

    # ---- ticks --------------------------------------------------------------------------------
    def retry_pending(self) -> None:
        if self.pending is not None:
            self.try_tick(self.pending)

    def try_tick(self, stamp: float) -> None:
        if stamp <= self.last_tick:
            return  # this tick is answered already
        if self.reference is None or not self.listeners_ready():
            self.pending = stamp  # lockstep: the plant waits for us, so wait for what we need
            return
        self.pending = None
        self.tick(stamp)

    def listeners_ready(self) -> bool:
        """Lockstep: the plant (and, when recording, the recorder) listen to what we publish."""
        recorder = self.wait_for > 1
        return (self.cmd_pub.get_subscription_count() >= self.wait_for
                and (not recorder or self.state_pub.get_subscription_count() >= 1))

    def destroy_node(self) -> None:
        self.get_logger().info(f"stopping after {self.counts['ticks']} commands: {self.counts}")
        self.aux.stop()
        self.trace.save()
        flush_publishers(self, (self.cmd_pub, self.state_pub))  # a recorder's last command and state
        super().destroy_node()

    def on_timer(self) -> None:
        """Real time: ticks come with the states; if they stop, command zero torque each period."""
        self.trace.event(TICK)
        now = self.now()
        if self.state is None or now - self.state[0] > float(self.params["state_timeout"]):
            self.tick(now)

    def take_staged(self) -> None:
        with self._staged_lock:
            staged, self._staged = self._staged, None
        if staged is not None:
            gains, blend = staged
            self.ctrl.blend_ticks = blend
            self.ctrl.set_gains(gains)
            self.gains = gains

    def tick(self, now: float) -> None:
        wall, cpu = time.perf_counter(), time.thread_time()
        if self.last_wall is not None:
            self.periods.append(wall - self.last_wall)
        self.last_wall = wall
        self.last_tick = now
        self.take_staged()
        p = self.params
        stale = None
        reference = self.reference
        if self.state is None or now - self.state[0] > float(p["state_timeout"]):
            stale, key = "no joint state for this tick", "stale_state"
        elif reference is None or (
            float(p["reference_timeout"]) > 0
            and now > reference.end + self.ref_offset + float(p["reference_timeout"])
        ):
            stale, key = "no reference for this tick", "stale_reference"
        if stale is None:  # ready: a plan and a fresh state; ask for enable once it is steady
            self.active_ticks += 1
            if self._enable_future is None and bool(p["auto_enable"]) and self.active_ticks >= ENABLE_AFTER_TICKS:
                self.ask_enable(first=True)
            elif self._retry_enable and bool(p["auto_enable"]) and time.monotonic() - self._refused_at >= ENABLE_RETRY:
                self._retry_enable = False  # asked again while still steadily active
                self.ask_enable(first=False)
            if self.drive_enabled is False:
                stale, key = "drives disabled (torque off, brakes on)", "drive_disabled"
        else:
            self.active_ticks = 0
        if stale is not None:
            self.counts[key] += 1
            self.ctrl.hold()
            if key != "drive_disabled" and self.log_due(key):
                self.get_logger().warning(f"{stale}: commanding zero torque")
            self.publish(now, np.zeros(4), None)
            self.check_deadline(time.perf_counter() - wall)  # a zero command can be late too
            return
        if self._reenter:
            self._reenter = False
            self.counts["reentries"] += 1
            if self.holding_tau is not None:
                self.ctrl.seed(self.holding_tau)
            if now - self.ref_offset > reference.start:  # the plan had started: resume it from rest
                self.reentry = Reentry(now, now - self.ref_offset, self.state[1].copy(), float(p["reentry_time"]))
            else:  # enabled before the path starts (a real-time start): ramp into it at its start
                self._ramp_at_start = True
        if self._ramp_at_start and now - self.ref_offset >= reference.start:
            self._ramp_at_start = False
            self.reentry = Reentry(now, reference.start, self.state[1].copy(), float(p["reentry_time"]))
        fused = self.compiled and reference.compiled
        plan = None
        if self.reentry is not None:
            q_d, qd_d, qdd_d = self.reentry.sample(now, reference)
            if self.reentry.done(now):
                self.ref_offset = now - self.reentry.path_time(now)
                self.reentry = None
            if fused:
                self.desired[0], self.desired[1], self.desired[2] = q_d, qd_d, qdd_d
        elif fused:
            plan = reference.plan_at(now - self.ref_offset)
        else:
            q_d, qd_d, qdd_d = reference.sample(now - self.ref_offset)
        if fused:
            self.fused_tick(now, plan)
        else:
            self.python_tick(now, q_d, qd_d, qdd_d)
        spent = time.perf_counter() - wall
        self.compute_us.append(spent * 1e6)
        self.compute_cpu_us.append((time.thread_time() - cpu) * 1e6)
        self.check_deadline(spent)

    def fused_tick(self, now: float, plan: tuple | None) -> None:
        """The compiled backend's steady tick: from the state to both messages in one call into
        the core (Core.tick: python_tick's steps, its bytes; test_control_core). Cold, as a 200 Hz
        loop on an idling core runs, each Python step and numpy call of python_tick cost 10-20 µs."""
        _, q, qd, effort = self.state
        hold = 0 if self.drive_enabled is False else (1 if self.holding_tau is None else 2)
        head = (now, self.tick_index, CONTROLLER_CODES[self.ctrl.gains.controller_type])
        if self.ctrl.tick(plan, self.desired, self.q_min, self.q_max, q, qd, effort, self._holding, hold, head,
                          self.rows, self.cmd_values):
            self.counts["reference_clamped"] += 1
        if hold:
            self.holding_tau = self._holding
        # Core.tick's torque is finite by construction (a non-finite one is zeroed, then saturated).
        self.cmd_pub.publish(self.pack_cmd.payload())
        self.trace.event(CMD_OUT)
        self.state_pub.publish(self.pack_state.payload())
        self.published()

    def python_tick(self, now: float, q_d: np.ndarray, qd_d: np.ndarray, qdd_d: np.ndarray) -> None:
        """The steady tick, step by step: the reference of fused_tick."""
        if any(v < lo or v > hi for v, (lo, hi) in zip(q_d.tolist(), self._limits, strict=True)):
            # A reference beyond the joint limits is held at them (four floats were compared
            # above: numpy's comparisons and any() cost several times that, every tick).
            outside = (q_d < self.q_min) | (q_d > self.q_max)
            self.counts["reference_clamped"] += 1
            q_d = np.clip(q_d, self.q_min, self.q_max)
            qd_d, qdd_d = np.where(outside, 0.0, qd_d), np.where(outside, 0.0, qdd_d)
        _, q, qd, effort = self.state
        if self.drive_enabled is not False:  # what last held the platform, per joint (0 = not known)
            if 0.0 not in effort.tolist():
                self.holding_tau = effort.copy()  # every joint's: what the where() below gives
            else:
                known = self.holding_tau if self.holding_tau is not None else np.zeros(4)
                self.holding_tau = np.where(effort != 0.0, effort, known)
        out = self.ctrl.update(q_d, qd_d, qdd_d, q, qd, effort, self.out)
        self.publish(now, out.tau, (q_d, q, out))

    def check_deadline(self, spent: float) -> None:
        """Count and log a tick (s of wall time) longer than one period; lockstep has no deadline:
        the plant waits."""
        if spent > self.sample_time and not self.lockstep:
            self.counts["deadline_miss"] += 1
            if self.log_due("deadline"):
                self.get_logger().warning(f"tick took {spent * 1e3:.1f} ms (> one period)")

    def ask_enable(self, first: bool) -> None:
        """Loop thread: have the auxiliary thread ask the bridge (request_enable). A service call
        asks the ROS graph (is the server there?) under the enable lock the auxiliary thread's
        diagnostics also take: not work for a real-time tick. Here the loop only triggers a guard
        condition, at most every 50 ms while nothing was sent."""
        now = time.monotonic()
        if self._enable_wanted is None and now - self._enable_asked_at >= 0.05:
            self._enable_wanted, self._enable_asked_at = first, now
            self._enable_trigger.trigger()

    def _on_enable_wanted(self) -> None:
        """Aux thread: the loop asked for an enable (ask_enable)."""
        first, self._enable_wanted = self._enable_wanted, None
        if first is not None:
            self.request_enable(first=first)

    def request_enable(self, first: bool = False) -> None:
        """Aux thread. Once, when first steadily active: ask the bridge to enable (asked again
        ENABLE_RETRY after each refusal, while still steadily active). `first`: only if nothing was
        asked yet; the loop (through ask_enable) and the diagnostics both ask so, and only one
        request goes out."""
        with self._enable_lock:
            if first and self._enable_future is not None:
                return
            if not self.enable_client.service_is_ready():
                self.enable_state = "waiting for the enable service"
                return
            self._enable_future = self.enable_client.call_async(Trigger.Request())
            self._enable_future.add_done_callback(self.on_enable_answer)
            self.enable_state = "requested"

    def on_enable_answer(self, future) -> None:
        res = future.result()
        if res is not None and res.success:
            self.enable_state = f"granted: {res.message}"
            self.get_logger().info(f"drive bridge enabled: {res.message}")
        elif res is not None and res.message.startswith(START_LATCHED):
            # Latched at the bridge: asking again cannot change it, the operator must re-enable.
            self.enable_state = f"refused: {res.message}"
            self.get_logger().warning(f"enable {self.enable_state}; not asking again")
        else:
            self.enable_state = f"refused: {getattr(res, 'message', 'no answer')}"
            self.get_logger().warning(f"enable {self.enable_state}; asking again in {ENABLE_RETRY:g} s")
            self._retry_enable = True
            self._refused_at = time.monotonic()

    def publish(self, now: float, tau: np.ndarray, detail) -> None:
        if not all(map(math.isfinite, tau.tolist())):  # four floats: cheaper than numpy's ufuncs
            tau = np.where(np.isfinite(tau), tau, 0.0)  # never a NaN to an actuator
        self.cmd_pub.publish(self.pack_cmd(tau))
        self.trace.event(CMD_OUT)
        rows = self.rows
        rows[0] = (now, self.tick_index, CONTROLLER_CODES[self.ctrl.gains.controller_type], 0.0)
        if detail is not None:
            q_d, q, out = detail
            rows[1], rows[2] = q_d, q
            if not self.compiled:  # the Python law's own arrays (the compiled law wrote rows 3-9 itself)
                rows[3:9] = (out.e, out.e_s, out.E, out.E_dot, out.N_hat, out.u)
                rows[9] = tau
            elif tau is not out.tau:  # a non-finite torque was zeroed above
                rows[9] = tau
        else:
            rows[1:-1] = 0.0
            rows[-1] = tau
        self.state_pub.publish(self.pack_state.payload())
        self.published()

    def published(self) -> None:
        self.tick_index += 1
        self.counts["ticks"] += 1
        self._tick_done.set()

    # ---- live parameters (aux thread) ---------------------------------------------------------
    def on_set_parameters(self, changes) -> SetParametersResult:
        updated = dict(self.params)
        for prm in changes:
            value = prm.value
            updated[prm.name] = list(value) if hasattr(value, "__len__") and not isinstance(value, str) else value
        names = {prm.name for prm in changes}  # each value passed its schema range already
        if names & (LIVE | {"blend_time"}):
            try:
                candidate = Gains.from_params(updated)
            except ConfigError as exc:
                return self._refuse(str(exc))
            verdict = validate(candidate, self.masses, self.damping)
            if not verdict.ok:
                return self._refuse(str(verdict))
            if self.compiled and candidate.why_not_compiled():  # the schema's ranges keep this from happening
                return self._refuse(f"the compiled tick cannot take it: {candidate.why_not_compiled()}")
            with self._staged_lock:  # taken whole at the next tick
                self._staged = (candidate, self._blend_ticks(updated))
            self.last_verdict = (f"accepted {sorted(names & LIVE)}: eq. 25 {verdict.tde_norm:.3f}, "
                                 f"spectral radius {verdict.spectral_radius:.4f}")
            self.get_logger().info(self.last_verdict)
        self.params = updated
        return SetParametersResult(successful=True)

    def _refuse(self, reason: str) -> SetParametersResult:
        self.last_verdict = f"refused: {reason}"
        self.get_logger().warning(f"parameter change refused: {reason}")
        return SetParametersResult(successful=False, reason=reason)

    # ---- diagnostics --------------------------------------------------------------------------
    def on_diagnostics_timer(self) -> None:
        self.between_ticks()
        self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        if self._enable_future is None and self.enable_state.startswith("waiting"):
            self.request_enable(first=True)
        st = DiagnosticStatus(name=diagnostic_name("controller", self.get_namespace()), hardware_id="par4")
        stale = self.counts["stale_state"] + self.counts["stale_reference"]
        conflict = self.guard.in_conflict(time.monotonic())
        st.level = (DiagnosticStatus.ERROR if conflict else
                    DiagnosticStatus.WARN if stale or self.counts["deadline_miss"] else DiagnosticStatus.OK)
        st.message = ("refusing joint states: several publishers" if conflict
                      else f"{self.ctrl.gains.controller_type}, {self.counts['ticks']} ticks")
        comp = np.array(self.compute_us) if self.compute_us else np.zeros(1)
        comp_cpu = np.array(self.compute_cpu_us) if self.compute_cpu_us else np.zeros(1)
        per = np.array(self.periods) * 1e3 if self.periods else np.zeros(1)
        values = {
            "controller_type": self.ctrl.gains.controller_type,
            "mode": "lockstep" if self.lockstep else "realtime",
            "scheduling": runtime.scheduling_in_force(self.scheduling),
            "compute_us_p50": f"{np.percentile(comp, 50):.1f}",
            "compute_us_p99": f"{np.percentile(comp, 99):.1f}",
            "compute_cpu_us_p50": f"{np.percentile(comp_cpu, 50):.1f}",
            "compute_cpu_us_p99": f"{np.percentile(comp_cpu, 99):.1f}",
            "period_ms_p50": f"{np.percentile(per, 50):.3f}",
            "period_ms_p99": f"{np.percentile(per, 99):.3f}",
            "last_parameter_change": self.last_verdict,
            "joint_state_publishers": self.state_publishers(),
            "joint_state_senders": str(self.guard.active_senders(time.monotonic())),
            "enable": self.enable_state,
            "drive_enabled": str(self.drive_enabled).lower(),
            "plan_paused_s": f"{self.ref_offset:.3f}",
            **{k: str(v) for k, v in self.counts.items()},
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)


def reference_from_cdr(raw: bytes, pause=None) -> JointReference:
    """A serialised JointTrajectory -> JointReference (convert.trajectory_from_cdr reads it; `pause`
    is called between chunks of points); ValueError for anything unusable."""
    sec, nanosec, names, t, q, qd, qdd = trajectory_from_cdr(raw, pause)
    if names != list(JOINT_NAMES):
        raise ValueError(f"joint_names must be {list(JOINT_NAMES)}, got {names}")
    if not len(t):
        raise ValueError("no points")
    for name, arr in (("positions", q), ("velocities", qd), ("accelerations", qdd)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"every point needs 4 finite {name}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("time_from_start must increase")
    return JointReference(stamp_seconds(TimeMsg(sec=sec, nanosec=nanosec)), t, q, qd, qdd)


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    end_process(main())
