"""plant: the simulated robot and its drives (or, through the backend interface, real drives).

Publishes /par4/joint_states and /par4/platform_pose every control period and applies
/par4/torque_command through the drive model. Two clock modes (read-only `clock_mode`):

- lockstep: the plant owns /clock. Tick k (clock, state) goes out, then the plant waits until the
  command for period k arrives and only then advances. Tick 0 waits for `wait_for_subscribers`
  (joint_states, platform_pose) and for the fault state, so the run never depends on start-up order.
- realtime: a wall-clock 200 Hz timer; the latest valid command is held.

A non-finite or wrong-length command is rejected, counted and logged (throttled); after
`watchdog_periods` periods without a valid command the drives turn torque off and say so. A second
publisher on the command topic makes the plant refuse every command (torque off) until it is gone.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg

from par4_control.config import ConfigError
from par4_msgs_py.convert import LayoutError, joint_state, unpack
from par4_msgs_py.runtime import declare_from_config, publisher, run_node, subscription
from par4_msgs_py.wiring import COMMAND_LAYOUT, FAULT_LAYOUT
from par4_sim.faults import FaultState
from par4_sim.plant import Plant

STATS_WINDOW = 2000


class PlantNode(Node):
    def __init__(self) -> None:
        super().__init__("plant")
        self.declare_parameter("seed", 0)
        params = declare_from_config(self, "plant")
        self.mode = str(params["clock_mode"])
        if self.mode not in ("lockstep", "realtime"):
            raise ConfigError(f"clock_mode must be lockstep or realtime, got {self.mode!r}")
        if params["backend"] != "sim":
            raise ConfigError(f"backend {params['backend']!r} is not available here (only 'sim')")
        self.period = float(params["sample_time"])
        self.watchdog = int(params["watchdog_periods"])
        self.wait_for = [int(v) for v in params["wait_for_subscribers"]]
        self.wait_for_faults = bool(params["wait_for_faults"])
        self.plant = Plant(params, seed=int(self.get_parameter("seed").value))
        self.plant.reset()

        self.clock_pub = publisher(self, "clock")
        self.js_pub = publisher(self, "joint_states")
        self.pose_pub = publisher(self, "platform_pose")
        self.diag_pub = publisher(self, "diagnostics")
        self.cmd_sub = subscription(self, "torque_command", self.on_command)
        subscription(self, "fault_state", self.on_fault)

        self.schedule: dict[float, FaultState] = {}
        self.faults_seen = False
        self.applied_fault_stamp: float | None = None
        self.last_cmd: np.ndarray | None = None
        self.missed = 0  # consecutive periods without a valid command
        self.counts = {"ticks": 0, "rejected": 0, "watchdog_off": 0, "refused_publishers": 0, "late_commands": 0}
        # Rolling windows for /diagnostics (2000 ticks = 10 s): short enough that computing their
        # percentiles once a second does not itself delay a tick.
        self.step_us: deque[float] = deque(maxlen=STATS_WINDOW)
        self.wait_us: deque[float] = deque(maxlen=STATS_WINDOW)  # state out -> first command in
        self.period_ms: deque[float] = deque(maxlen=STATS_WINDOW)  # realtime: timer period
        self.sent_at: float | None = None
        self.last_tick_wall: float | None = None
        self.started = False
        self.awaiting = False
        self.refusing = False

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.mode == "lockstep":
            self.create_timer(0.01, self.try_start, clock=steady)
        else:
            self.create_timer(self.period, self.on_realtime_tick, clock=steady)
        self.create_timer(1.0, self.publish_diagnostics, clock=steady)
        self.get_logger().info(f"plant ({self.mode}) at {1 / self.period:.0f} Hz, "
                               f"{params['internal_steps']} internal steps per period")

    # ---- time -----------------------------------------------------------------------------------
    def now(self) -> float:
        """Time on the graph's clock: sim time in lockstep, the node clock in real time."""
        if self.mode == "lockstep":
            return self.plant.t
        return self.get_clock().now().nanoseconds * 1e-9

    def stamp(self):
        return Time(nanoseconds=int(round(self.now() * 1e9))).to_msg()

    # ---- inputs -----------------------------------------------------------------------------------
    def on_fault(self, msg) -> None:
        try:
            vec = unpack(FAULT_LAYOUT, msg)
            state = FaultState.from_array(vec)
        except (LayoutError, ValueError) as exc:
            self.get_logger().error(f"fault state rejected: {exc}", throttle_duration_sec=1.0)
            return
        self.schedule[float(vec[0])] = state
        self.faults_seen = True

    def valid_command(self, msg) -> np.ndarray | None:
        self.refusing = self.cmd_sub.get_publisher_count() > 1
        if self.refusing:
            self.counts["refused_publishers"] += 1
            self.get_logger().error(
                f"{self.cmd_sub.get_publisher_count()} publishers on the command topic: refusing all commands "
                "(torque off) until one remains", throttle_duration_sec=1.0)
            return None
        try:
            return unpack(COMMAND_LAYOUT, msg)
        except LayoutError as exc:
            self.counts["rejected"] += 1
            self.get_logger().warning(f"command rejected: {exc}", throttle_duration_sec=1.0)
            return None

    def on_command(self, msg) -> None:
        tau = self.valid_command(msg)
        if tau is not None:
            self.last_cmd, self.missed = tau, 0
        if self.sent_at is not None:
            self.wait_us.append((time.perf_counter() - self.sent_at) * 1e6)
            self.sent_at = None
        if self.mode == "lockstep" and self.awaiting:
            if tau is None:
                self.missed += 1
            self.awaiting = False
            self.advance()
            self.publish_tick()

    # ---- stepping ---------------------------------------------------------------------------------
    def apply_faults(self) -> None:
        due = [s for s in self.schedule if s <= self.now() + 1e-9]
        if due:
            stamp = max(due)
            if stamp != self.applied_fault_stamp:
                self.plant.set_faults(self.schedule[stamp])
                self.applied_fault_stamp = stamp
                self.get_logger().info(f"faults in force from t = {stamp:.3f} s: {self.schedule[stamp]}")

    def command_for_period(self) -> np.ndarray | None:
        if self.refusing:
            return None  # several commanding sources: torque off until one remains
        if self.last_cmd is None or self.missed >= self.watchdog:
            if self.last_cmd is not None and self.missed == self.watchdog:
                self.get_logger().error(f"watchdog: no valid command for {self.watchdog} periods, torque off")
            if self.started:
                self.counts["watchdog_off"] += 1
            return None
        return self.last_cmd

    def advance(self) -> None:
        tau = self.command_for_period()
        t0 = time.perf_counter()
        self.plant.step(tau)
        self.step_us.append((time.perf_counter() - t0) * 1e6)
        self.counts["ticks"] += 1

    def publish_tick(self) -> None:
        """State for the current tick; in lockstep, the clock first, and then wait for its command."""
        self.apply_faults()
        stamp = self.stamp()
        if self.mode == "lockstep":
            self.clock_pub.publish(ClockMsg(clock=stamp))
        s = self.plant.state()
        self.js_pub.publish(joint_state(stamp, s.q, s.qd, s.effort))
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = stamp, "par4_base"
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in s.pose[:3])
        pose.pose.orientation.z, pose.pose.orientation.w = float(np.sin(s.pose[3] / 2)), float(np.cos(s.pose[3] / 2))
        self.pose_pub.publish(pose)
        self.awaiting = self.mode == "lockstep"
        self.sent_at = time.perf_counter()

    def try_start(self) -> None:
        if self.started:
            return
        ready = (self.js_pub.get_subscription_count() >= self.wait_for[0]
                 and self.pose_pub.get_subscription_count() >= self.wait_for[1]
                 and (self.faults_seen or not self.wait_for_faults))
        if ready:
            self.started = True
            self.get_logger().info("subscribers and fault state present: tick 0")
            self.publish_tick()

    def on_realtime_tick(self) -> None:
        if not self.started:
            self.started = True
            self.publish_tick()
            return
        self.missed += 1  # reset by every valid command that arrives before the next tick
        if self.missed > 1 and self.last_cmd is not None:
            self.counts["late_commands"] += 1  # no fresh command for the period just ended
        self.refusing = self.cmd_sub.get_publisher_count() > 1
        wall = time.perf_counter()
        if self.last_tick_wall is not None:
            self.period_ms.append((wall - self.last_tick_wall) * 1e3)
        self.last_tick_wall = wall
        self.advance()
        self.publish_tick()

    # ---- diagnostics ------------------------------------------------------------------------------
    def destroy_node(self) -> None:
        self.get_logger().info(
            f"stopping at t = {self.now():.3f} s after {self.counts['ticks']} ticks; step cost p50 "
            f"{np.percentile(self.step_us or [0.0], 50):.0f} us, command wait p50 "
            f"{np.percentile(self.wait_us or [0.0], 50):.0f} us")
        super().destroy_node()

    def publish_diagnostics(self) -> None:
        st = DiagnosticStatus(name="par4/plant", hardware_id="par4_sim")
        torque_off = self.last_cmd is None or self.missed >= self.watchdog
        refused = self.cmd_sub.get_publisher_count() > 1
        st.level = DiagnosticStatus.ERROR if refused else (DiagnosticStatus.WARN if torque_off else DiagnosticStatus.OK)
        st.message = ("refusing commands: several publishers" if refused
                      else "watchdog: torque off" if torque_off else "commanded")
        cost = np.array(self.step_us) if self.step_us else np.zeros(1)
        values = {
            "mode": self.mode,
            "t": f"{self.now():.3f}",
            "watchdog": "torque off" if torque_off else "ok",
            "missed_periods": str(self.missed),
            "faults_applied": str(self.plant.faults),
            "step_cost_us_p50": f"{np.percentile(cost, 50):.1f}",
            "step_cost_us_p99": f"{np.percentile(cost, 99):.1f}",
            "state_to_command_us_p50": f"{np.percentile(self.wait_us or [0.0], 50):.1f}",
            "state_to_command_us_p99": f"{np.percentile(self.wait_us or [0.0], 99):.1f}",
            "period_ms_p50": f"{np.percentile(self.period_ms or [0.0], 50):.3f}",
            "period_ms_p99": f"{np.percentile(self.period_ms or [0.0], 99):.3f}",
            "command_publishers": str(self.cmd_sub.get_publisher_count()),
            **{k: str(v) for k, v in self.counts.items()},
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.stamp()
        self.diag_pub.publish(msg)


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
