"""plant: the simulated robot and its drives (or, through the backend interface, real drives).

`backend` (read-only): sim = par4_sim.drives.SimBackend; can = par4_can.backend.CanBackend, the
cell's boards on a CAN bus (named in wiring.DRIVE_BACKENDS, so this layer does not import that
one). Every rule below is this node's and reaches the drives only through the DriveBackend calls,
so both backends get all of them; a backend's link fault (a silent board, bus-off) is one more
reason to disable (check_link).

Publishes /par4/joint_states and /par4/platform_pose every control period and applies
/par4/torque_command through the drive model. Two clock modes (read-only `clock_mode`):

- lockstep: the plant owns /clock. Tick k (clock, state) goes out, then the plant waits until the
  command for period k arrives and only then advances. Tick 0 waits for `wait_for_subscribers`
  (joint_states, platform_pose) and for the fault state, so the run never depends on start-up order.
- realtime: a wall-clock 200 Hz timer; the latest valid command is held. Tick 0 waits for
  `wait_for_subscribers` too (the brakes hold meanwhile), so a bag asked for at start holds it.

Safety lives here, whatever the rest of the graph does:
- enable / e-stop: `/par4/enable` (std_srvs/SetBool). Disabled = torque off and servo brakes on
  (the joints are held). Real time starts disabled: the controller asks for enable once it is active
  with a plan (its auto_enable), and enable is granted only while a fresh command stream from one
  source exists. A lockstep simulation starts enabled (its tick 0 waits for the first command
  anyway). Every disable latches until the next enable: e-stop (enable false), watchdog, soft limit,
  simulation fault.
- watchdog: `watchdog_periods` (live) whole periods in a row without a valid command -> disabled,
  so a dead commander's last command drives at most that many periods, its own included. Commands the
  middleware holds are taken before each tick judges; one period per silence that the bridge
  itself cut short after a host stall is not held against the commander (par4_sim.watchdog).
- one source: commands from more than one publisher, judged by who actually sends (publication
  sequence numbers, par4_msgs_py.sources), are refused (torque off) until one remains; a publisher
  that never sends is reported, never obeyed or refused.
- commands are checked fully: layout empty or exactly the wiring's, 4 finite values; saturation at
  the drive's range is counted per joint (s) on /diagnostics.
- soft limits (`/** limits.q_min/q_max`): crossing one disables (brakes hold the arm before the
  mechanical end stops); while beyond one after a re-enable, torque that would push further out is
  cut. No input ends the process: a simulation fault disables and the node keeps running.
- every way the node ends (SIGINT, SIGTERM, launcher teardown, an exception) commands torque off
  and brakes first (safe_stop); the drives' own command timeout covers a SIGKILL.
"""

from __future__ import annotations

import importlib
import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from par4_control.config import ConfigError
from par4_control.nodes.parameters import declare_from_config
from par4_msgs_py import runtime, wiring
from par4_msgs_py.cdr import ArrayReader, LayoutError, RawJointState, RawPose, Stamp, raw_clock
from par4_msgs_py.convert import unpack
from par4_msgs_py.runtime import end_process, flush_publishers, publisher, realtime_scheduling, run_node, subscription
from par4_msgs_py.sources import SourceGuard
from par4_msgs_py.throttle import LogThrottle
from par4_msgs_py.trace import CMD_IN, DISABLE, STATE_OUT, TICK, Trace
from par4_msgs_py.wiring import (
    COMMAND_LAYOUT,
    FAULT_LAYOUT,
    JOINT_NAMES,
    SERVICES,
    START_LATCHED,
    TOPICS,
    diagnostic_name,
)
from par4_sim.faults import FaultState
from par4_sim.model import SimulationError
from par4_sim.plant import Plant, PlantState
from par4_sim.watchdog import Watchdog

STATS_WINDOW = 2000
NOT_ENABLED = "not enabled yet (call /par4/enable)"
# rad: beyond a soft limit after a re-enable, moving this much further out disables again (gravity
# can pull an arm outward even when its outward torque is cut).
SOFT_LIMIT_TOLERANCE = 0.01


class PlantNode(Node):
    def __init__(self) -> None:
        super().__init__("plant")
        self.node_time = runtime.NodeTime(self.get_clock())  # real time: the clock each period, no Time object
        self.trace = Trace("plant")
        self.declare_parameter("seed", 0)
        params = declare_from_config(self, "plant")
        self.mode = str(params["clock_mode"])
        if self.mode not in ("lockstep", "realtime"):
            raise ConfigError(f"clock_mode must be lockstep or realtime, got {self.mode!r}")
        if params["backend"] != "sim" and params["backend"] not in wiring.DRIVE_BACKENDS:
            raise ConfigError(f"backend must be sim or one of {sorted(wiring.DRIVE_BACKENDS)}, "
                              f"got {params['backend']!r}")
        self.period = float(params["sample_time"])
        self.wait_for = [int(v) for v in params["wait_for_subscribers"]]
        self.wait_for_faults = bool(params["wait_for_faults"])
        self.q_min = np.asarray(params["limits.q_min"], dtype=float)
        self.q_max = np.asarray(params["limits.q_max"], dtype=float)
        self._q_min_l, self._q_max_l = self.q_min.tolist(), self.q_max.tolist()  # check_soft_limits' floats
        backend = None
        if params["backend"] != "sim":  # e.g. can: the cell's boards on a CAN bus; every rule below stays here
            module, _, cls = wiring.DRIVE_BACKENDS[params["backend"]].partition(":")
            backend = getattr(importlib.import_module(module), cls)(params, lockstep=self.mode == "lockstep")
        self.plant = Plant(params, seed=int(self.get_parameter("seed").value), backend=backend)
        self.plant.reset()

        # Only lockstep owns /clock; in real time the wall clock is the clock, and an advertised
        # /clock that never ticks would stall any node started with use_sim_time.
        self.clock_pub = publisher(self, "clock") if self.mode == "lockstep" else None
        # The clocks of nodes composed with the plant follow its /clock as it is published
        # (runtime.share_sim_clock adds their feed here), not through a reader of their own.
        self.clock_topic = self.clock_pub.topic_name if self.clock_pub is not None else None
        self.clock_listeners: list[Callable[[bytes], None]] | None = [] if self.clock_pub is not None else None
        self.js_pub = publisher(self, "joint_states")
        self.pose_pub = publisher(self, "platform_pose")
        self.raw_js, self.raw_pose = RawJointState(), RawPose(wiring.BASE_FRAME)
        self.log_due = LogThrottle(1.0).due  # the loop's warnings, at most one a second each (throttle.py)
        self.diag_pub = publisher(self, "diagnostics")
        self.enabled_pub = publisher(self, "drive_enabled")
        # Taken raw and read straight into an array (cdr.ArrayReader): no message object.
        self.cmd_sub = subscription(self, "torque_command", self.on_command, raw=True)
        self.read_cmd = ArrayReader(COMMAND_LAYOUT)
        subscription(self, "fault_state", self.on_fault)
        self.create_service(SetBool, SERVICES["enable"].relative, self.on_enable)
        self.create_service(Trigger, SERVICES["start"].relative, self.on_start)
        self.add_on_set_parameters_callback(self.on_set_parameters)

        self.schedule: dict[float, FaultState] = {}
        self.faults_seen = False
        self.applied_fault_stamp: float | None = None
        # The state advance() ended its period with, for publish_tick (one snapshot a period);
        # dropped by whatever changes the drives in between (a disable, new faults).
        self.period_state: PlantState | None = None
        self.last_cmd: np.ndarray | None = None
        self.cmd_at = 0.0  # perf_counter s of the last valid command
        self.handover_at: float | None = None  # when the first state of a release's handover went out
        self.fresh = False  # a valid command arrived since the last period began
        self.wd = Watchdog(int(params["watchdog_periods"]), self.period)
        self.guard = SourceGuard(grace=20 * self.period, hold=1.0)
        self.counts = {"ticks": 0, "rejected": 0, "watchdog_off": 0, "watchdog_trips": 0, "refused_source": 0,
                       "source_conflicts": 0, "late_commands": 0, "saturated_ticks": 0, "soft_limit_trips": 0,
                       "soft_limit_cuts": 0, "simulation_faults": 0, "estops": 0, "link_faults": 0}
        self.saturated_s = np.zeros(len(JOINT_NAMES))
        # Real time starts disabled (servo brakes hold the platform) until /par4/enable.
        self.enabled = self.mode == "lockstep"
        self.ever_enabled = self.enabled  # lockstep starts enabled: no first enable to give
        self.disable_reason = "" if self.enabled else NOT_ENABLED
        self.plant.set_brake(not self.enabled)
        self.enabled_pub.publish(Bool(data=self.enabled))
        self.outside = self._outside(self.plant.state().q)
        self._outside_l: list[bool] = self.outside.tolist()  # the same, as check_soft_limits keeps it
        self.set_extreme(self.plant.state().q)
        self.last_qd: list[float] = [0.0] * len(JOINT_NAMES)
        # Rolling windows for /diagnostics (2000 ticks = 10 s): short enough that computing their
        # percentiles once a second does not itself delay a tick.
        self.step_us: deque[float] = deque(maxlen=STATS_WINDOW)
        self.wait_us: deque[float] = deque(maxlen=STATS_WINDOW)  # state out -> first command in
        self.period_ms: deque[float] = deque(maxlen=STATS_WINDOW)  # realtime: timer period
        self.sent_at: float | None = None  # state out, until the first command in
        self.state_out_at: float | None = None  # realtime: when the current period's state went out
        self.last_tick_wall: float | None = None
        link = getattr(backend, "link", params["backend"])
        self.hardware_id = "par4_sim" if backend is None else f"par4_cell ({link})"
        self.started = False
        self.awaiting = False
        self.stopped = False
        self.scheduling = "default (lockstep)"

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.start_timer = self.create_timer(0.01, self.try_start, clock=steady)
        self.create_timer(1.0, self.on_diagnostics_timer, clock=steady)
        self.diag_due = 0.0  # perf_counter s: real time publishes /diagnostics after the first tick past it
        self.get_logger().info(f"plant ({self.mode}) at {1 / self.period:.0f} Hz, "
                               f"{params['internal_steps']} internal steps per period; "
                               f"{'enabled' if self.enabled else NOT_ENABLED}")
        if self.plant.dynamics_backend:
            self.get_logger().info(self.plant.dynamics_backend_info)

    # ---- time -----------------------------------------------------------------------------------
    def now(self) -> float:
        """Time on the graph's clock: sim time in lockstep, the node clock in real time."""
        if self.mode == "lockstep":
            return self.plant.t
        return self.node_time.seconds()

    def stamp(self) -> Stamp:
        return Stamp.of_ns(int(round(self.now() * 1e9)))  # as rclpy's Time(nanoseconds=ns).to_msg()

    # ---- safety state ---------------------------------------------------------------------------
    def disable(self, reason: str) -> None:
        """Torque off and brakes on from now, latched until /par4/enable true."""
        was = self.enabled
        self.enabled = False
        self.disable_reason = reason
        self.period_state = None  # braked from now: the next state is read again
        self.plant.backend.torque_off()
        self.plant.set_brake(True)
        if was:
            self.trace.event(DISABLE)
            self.enabled_pub.publish(Bool(data=False))
            self.get_logger().error(f"torque off, brakes on: {reason}")
            self.publish_diagnostics()

    def on_enable(self, request, response):
        if not request.data:
            self.counts["estops"] += 1
            self.disable("e-stop (/par4/enable false); latched until enable true")
            response.success, response.message = True, "torque off, brakes on"
            return response
        return self._grant(response)

    def on_start(self, request, response):
        """The controller's first enable (SERVICES["start"]): never past a latch (an operator's
        e-stop before the first enable, a trip), which only the operator's enable true releases."""
        if not self.enabled and (self.ever_enabled or self.disable_reason != NOT_ENABLED):
            response.success = False
            response.message = (f"{START_LATCHED}: {self.disable_reason or 'enabled before'}; "
                                "only the operator's /par4/enable true re-enables")
            return response
        return self._grant(response)

    def _grant(self, response):
        if self.enabled:
            response.success, response.message = True, "already enabled"
            return response
        why = self.command_stream_problem()
        if why:
            response.success, response.message = False, f"not enabled: {why}"
            return response
        self.enabled, self.disable_reason, self.ever_enabled = True, "", True
        self.set_extreme(self.plant.state().q)  # beyond a soft limit, how far out it was re-enabled
        self.plant.set_brake(False)
        self.handover_at = None
        self.enabled_pub.publish(Bool(data=True))
        self.get_logger().info("enabled: brakes released, commands applied")
        self.publish_diagnostics()
        response.success, response.message = True, "enabled"
        return response

    def command_stream_problem(self) -> str:
        if self.plant.backend.fault:
            return f"drive link: {self.plant.backend.fault}"
        if self.guard.in_conflict(time.monotonic()):
            return "commands come from more than one publisher"
        # A live stream by the watchdog's own standard, with a period to spare.
        if self.last_cmd is None or self.wd.missed > max(0, self.wd.limit - 2):
            return "no valid command in the last period (start the controller first)"
        return ""

    def _outside(self, q: np.ndarray) -> np.ndarray:
        return (q < self.q_min) | (q > self.q_max)

    def on_set_parameters(self, changes) -> SetParametersResult:
        """The one live parameter, honoured from the next period (its range is the schema's, checked
        before this runs: parameters.add_schema_check)."""
        for prm in changes:
            if prm.name == "watchdog_periods":
                self.wd.limit = int(prm.value)  # honoured from the next period
                self.get_logger().info(f"watchdog: {self.wd.limit} periods")
        return SetParametersResult(successful=True)

    # ---- inputs -----------------------------------------------------------------------------------
    def on_fault(self, msg) -> None:
        try:
            vec = unpack(FAULT_LAYOUT, msg)
            state = FaultState.from_array(vec)
        except (LayoutError, ValueError) as exc:
            if self.log_due("fault"):
                self.get_logger().error(f"fault state rejected: {exc}")
            return
        self.schedule[float(vec[0])] = state
        self.faults_seen = True

    def valid_command(self, raw: bytes, info) -> np.ndarray | None:
        # Every command reaches this callback (a stream reader 1000 deep), so the guard sees every
        # sender's numbers: no graph count is asked. A commander that takes over after the old one
        # fell silent is a restart by the numbers, and the watchdog has latched torque off by then.
        if not self.guard.admit(info.get("publication_sequence_number"), time.monotonic()):
            self.counts["refused_source"] += 1
            if self.counts["source_conflicts"] != self.guard.conflicts:
                self.counts["source_conflicts"] = self.guard.conflicts
                self.publish_diagnostics()
            if self.log_due("source"):
                self.get_logger().error(
                    f"commands from more than one publisher ({self.command_publishers()}): refusing all "
                    "(torque off) until one remains")
            return None
        try:
            return self.read_cmd(raw)
        except LayoutError as exc:
            self.counts["rejected"] += 1
            if self.log_due("rejected"):
                self.get_logger().warning(f"command rejected: {exc}")
            return None

    def command_publishers(self) -> str:
        infos = self.get_publishers_info_by_topic(TOPICS["torque_command"].relative)
        return ", ".join(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos) or "none"

    def on_command(self, raw: bytes, info) -> None:
        self.trace.event(CMD_IN, info)
        tau = self.valid_command(raw, info)
        if tau is not None:
            self.last_cmd, self.fresh = tau, True
            self.cmd_at = time.perf_counter()
            self.wd.command()
        if self.sent_at is not None:
            self.wait_us.append((time.perf_counter() - self.sent_at) * 1e6)
            self.sent_at = None
        if self.mode == "lockstep" and self.awaiting:
            if tau is None:
                self.wd.invalid()
            self.awaiting = False
            self.advance()
            self.publish_tick()

    # ---- stepping ---------------------------------------------------------------------------------
    def apply_faults(self) -> None:
        now = self.now() + 1e-9  # read once a period, not once per schedule entry
        due = [s for s in self.schedule if s <= now]
        if due:
            stamp = max(due)
            if stamp != self.applied_fault_stamp:
                self.plant.set_faults(self.schedule[stamp])
                self.period_state = None  # a payload changes a held drive's effort
                self.applied_fault_stamp = stamp
                self.get_logger().info(f"faults in force from t = {stamp:.3f} s: {self.schedule[stamp]}")

    def command_for_period(self) -> np.ndarray | None:
        if self.guard.in_conflict(time.monotonic()):
            return None  # several commanding sources: torque off until one remains
        if self.last_cmd is None or self.wd.expired:
            if self.last_cmd is not None and self.started and self.enabled:
                self.counts["watchdog_trips"] += 1
                self.disable(f"watchdog: no valid command for {self.wd.missed} periods (limit {self.wd.limit})")
            if self.started:
                self.counts["watchdog_off"] += 1
            return None
        return self.last_cmd

    def advance(self) -> None:
        tau = self.command_for_period()
        fresh, self.fresh = self.fresh, False
        if tau is not None:
            if True in self._outside_l:  # beyond a soft limit: nothing may push further out
                out = (self.outside & (self.last_q > self.q_max) & (tau > 0)) | \
                      (self.outside & (self.last_q < self.q_min) & (tau < 0))
                if out.any():
                    self.counts["soft_limit_cuts"] += 1
                    tau = np.where(out, 0.0, tau)
                    fresh = True
        if not self.enabled:
            tau = None
        if tau is not None and self.plant.backend.handing_over:
            # After a release the servo holds the load until a command answers a state that
            # reported it (a command computed from the braked, zero-effort states would drop it).
            if self.handover_at is None or self.cmd_at < self.handover_at:
                fresh = False
        t0 = time.perf_counter()
        try:
            s = self.plant.step(tau, fresh=fresh or tau is None)
        except (SimulationError, ValueError) as exc:  # nothing moved: disable and keep serving
            self.counts["simulation_faults"] += 1
            self.disable(f"simulation fault: {exc}")
            s = self.plant.step(None)
        self.step_us.append((time.perf_counter() - t0) * 1e6)
        self.period_state = s  # for publish_tick, unless a check below disables the drives
        self.check_link()
        self.counts["ticks"] += 1
        if True in s.saturated.tolist():  # the drive clipped the command at its range over this period
            self.counts["saturated_ticks"] += 1
            self.saturated_s += s.saturated * self.period
        self.check_soft_limits(s.q, s.qd)

    def check_link(self) -> None:
        """The backend's link fault (a silent board, bus-off, a failed send): torque off, latched."""
        problem = self.plant.backend.fault
        if problem and self.enabled:
            self.counts["link_faults"] += 1
            self.disable(f"drive link: {problem}")

    @property
    def last_q(self) -> np.ndarray:
        return self.plant.state().q

    def set_extreme(self, q: np.ndarray) -> None:
        """Where the joints are as the drives are enabled: a joint enabled beyond a soft limit may
        move back in, or out by SOFT_LIMIT_TOLERANCE more, before check_soft_limits stops it."""
        self.extreme = q
        self._further = [(min(e, lo) - SOFT_LIMIT_TOLERANCE, max(e, hi) + SOFT_LIMIT_TOLERANCE)
                         for e, lo, hi in zip(q.tolist(), self.q_min.tolist(), self.q_max.tolist(), strict=True)]

    def check_soft_limits(self, q: np.ndarray, qd: np.ndarray) -> None:
        """A limit crossed, or about to be: where the speed, extrapolated one period on, carries a
        joint across within the next period, stop now (the brakes act at once; the next look would
        be a period late). Four joints in floats, the same comparisons and arithmetic as on arrays
        (a dozen small array operations cost 25 us of the bridge's period)."""
        h, outside, crossed = self.period, [], []
        for x, v, last, lo, hi, (far_lo, far_hi), was in zip(
                q.tolist(), qd.tolist(), self.last_qd, self._q_min_l, self._q_max_l, self._further,
                self._outside_l, strict=True):
            out = x < lo or x > hi
            ahead = x + (2.0 * v - last) * h
            outside.append(out)
            crossed.append(((out or ahead < lo or ahead > hi) and not was) or (out and (x > far_hi or x < far_lo)))
        self.last_qd = qd.tolist()
        if outside != self._outside_l:
            self._outside_l, self.outside = outside, np.array(outside)
        if any(crossed) and self.enabled:
            self.counts["soft_limit_trips"] += 1
            names = [n for n, c in zip(JOINT_NAMES, crossed, strict=True) if c]
            self.disable(f"soft limit crossed by {', '.join(names)} at q = {np.round(q, 3).tolist()} rad")

    def publish_tick(self) -> None:
        """State for the current tick; in lockstep, the clock first, and then wait for its command."""
        self.apply_faults()
        stamp = self.stamp()
        # CDR bytes filled in place (cdr.RawJointState ...): rclpy converts no message.
        if self.mode == "lockstep":
            clock = raw_clock(stamp)
            self.clock_pub.publish(clock)
            for listener in self.clock_listeners:
                listener(clock)
        s, self.period_state = self.period_state or self.plant.state(), None
        self.js_pub.publish(self.raw_js(stamp, s.q, s.qd, s.effort))
        if self.handover_at is None and self.plant.backend.handover_reported:
            self.handover_at = time.perf_counter()  # the first state that carries the holding torque
        self.trace.event(STATE_OUT)
        x, y, z, yaw = s.pose.tolist()
        self.pose_pub.publish(self.raw_pose(stamp, (x, y, z, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))))
        self.awaiting = self.mode == "lockstep"
        self.sent_at = self.state_out_at = time.perf_counter()

    def try_start(self) -> None:
        if self.started:
            return
        ready = (self.js_pub.get_subscription_count() >= self.wait_for[0]
                 and self.pose_pub.get_subscription_count() >= self.wait_for[1]
                 and (self.mode == "realtime" or self.faults_seen or not self.wait_for_faults))
        if not ready:
            return
        self.started = True
        self.start_timer.cancel()
        self.get_logger().info("subscribers and fault state present: tick 0")
        self.check_link()
        if self.mode == "realtime":
            self.scheduling = realtime_scheduling(int(self.get_parameter("realtime_priority").value),
                                                  int(self.get_parameter("realtime_cpu").value))
            self.get_logger().info(f"scheduling: {self.scheduling}")
            self.create_timer(self.period, self.on_realtime_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.publish_tick()

    def on_realtime_tick(self) -> None:
        self.trace.event(TICK)
        self.take_pending_commands()
        wall = time.perf_counter()
        if not self.fresh:  # no valid command for the period just ended
            if self.last_cmd is not None:
                self.counts["late_commands"] += 1
            self.wd.silent_period(wall, self.last_tick_wall, self.state_out_at)  # counted, or excused after a stall
        if self.last_tick_wall is not None:
            self.period_ms.append((wall - self.last_tick_wall) * 1e3)
        self.last_tick_wall = wall
        self.advance()
        self.publish_tick()
        if wall >= self.diag_due:
            # Right after a state went out, when the commander has the rest of the period to answer;
            # from its own timer the report (milliseconds of Python) could run just before a tick,
            # and the late tick's successor then came too soon after its state for any answer (one
            # period without a fresh command every few seconds, phase-locked to the timer).
            self.diag_due = wall + 1.0
            self.publish_diagnostics()

    def on_diagnostics_timer(self) -> None:
        """Every second, unless a real-time loop is ticking: then the tick publishes them."""
        if not (self.mode == "realtime" and self.started and time.perf_counter() < self.diag_due + 1.0):
            self.publish_diagnostics()

    def take_pending_commands(self) -> None:
        """Commands the middleware delivered before this tick count for the period that ended,
        whichever order the executor would have run the tick and their callbacks in."""
        sub = self.cmd_sub
        while True:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return
            self.on_command(*taken)

    # ---- ending -------------------------------------------------------------------------------------
    def safe_stop(self, why: str) -> None:
        """Called by runtime.run_node on every way out, before the node is destroyed."""
        if self.stopped:
            return
        self.stopped = True
        was = self.enabled
        self.disable(f"node stopping ({why})")  # logs it when torque was on
        if not was:
            self.get_logger().info(f"torque off, brakes on: node stopping ({why})")

    def destroy_node(self) -> None:
        self.safe_stop("destroyed")
        self.trace.save()
        self.get_logger().info(
            f"stopping at t = {self.now():.3f} s after {self.counts['ticks']} ticks; step cost p50 "
            f"{np.percentile(self.step_us or [0.0], 50):.0f} us, command wait p50 "
            f"{np.percentile(self.wait_us or [0.0], 50):.0f} us")
        self.plant.backend.close()  # after the safe stop's torque off went out
        # A recorder's last state and the torque off, before the writers go with them.
        flush_publishers(self, (self.clock_pub, self.js_pub, self.pose_pub, self.enabled_pub, self.diag_pub))
        super().destroy_node()

    # ---- diagnostics ------------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        st = DiagnosticStatus(name=diagnostic_name("plant", self.get_namespace()), hardware_id=self.hardware_id)
        now = time.monotonic()
        conflict = self.guard.in_conflict(now)
        stale = self.last_cmd is None or self.wd.expired
        torque_off = conflict or stale or not self.enabled
        st.level = (DiagnosticStatus.ERROR if conflict or (self.disable_reason and self.disable_reason != NOT_ENABLED)
                    else DiagnosticStatus.WARN if torque_off else DiagnosticStatus.OK)
        st.message = ("refusing commands: several publishers" if conflict
                      else f"disabled: {self.disable_reason}" if not self.enabled
                      else "watchdog: torque off" if stale else "commanded")
        cost = np.array(self.step_us) if self.step_us else np.zeros(1)
        values = {
            "mode": self.mode,
            "scheduling": runtime.scheduling_in_force(self.scheduling),
            "t": f"{self.now():.3f}",
            "enabled": str(self.enabled).lower(),
            "disable_reason": self.disable_reason,
            "brakes": "engaged" if self.plant.brake_engaged else "released",
            "watchdog": "torque off" if stale else "ok",
            "watchdog_periods": str(self.wd.limit),
            "missed_periods": str(self.wd.missed),
            "excused_periods": str(self.wd.excused_total),
            "faults_applied": str(self.plant.faults),
            "step_cost_us_p50": f"{np.percentile(cost, 50):.1f}",
            "step_cost_us_p99": f"{np.percentile(cost, 99):.1f}",
            "state_to_command_us_p50": f"{np.percentile(self.wait_us or [0.0], 50):.1f}",
            "state_to_command_us_p99": f"{np.percentile(self.wait_us or [0.0], 99):.1f}",
            "period_ms_p50": f"{np.percentile(self.period_ms or [0.0], 50):.3f}",
            "period_ms_p99": f"{np.percentile(self.period_ms or [0.0], 99):.3f}",
            "command_publishers": self.command_publishers(),
            "command_senders": str(self.guard.active_senders(now)),
            "saturation_s": ", ".join(f"{n}={v:.3f}" for n, v in zip(JOINT_NAMES, self.saturated_s, strict=True)),
            "outside_soft_limits": ", ".join(n for n, o in zip(JOINT_NAMES, self.outside, strict=True) if o),
            **{k: str(v) for k, v in self.counts.items()},
            **self.plant.backend.status(),
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[st])
        stamp = self.stamp()
        msg.header.stamp = TimeMsg(sec=stamp.sec, nanosec=stamp.nanosec)
        self.diag_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    end_process(main())
