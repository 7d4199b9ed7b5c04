"""controller: PD, SPD or SPD-TDE at 200 Hz on the node clock.

A tick is the arrival of the plant's state for that tick (200 Hz), so the command answers the
newest measurement at once. Lockstep (use_sim_time): the first command waits until the reference
exists and `wait_for_subscribers` listen on the command topic, so start-up never depends on process
timing. Real time: a 200 Hz timer on the node clock watches for a state that stops coming and then
commands zero torque. Gains and controller_type change live through the standard parameter services; each
change is validated as a whole (gain_check) and taken at the next tick, blended over blend_time.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.time import Time

from par4_control.config import ConfigError
from par4_control.controllers import GAIN_NAMES, Controller, Gains
from par4_control.gain_check import validate
from par4_control.reference import JointReference
from par4_msgs_py.convert import LayoutError, joint_arrays, pack
from par4_msgs_py.runtime import declare_from_config, publisher, run_node, subscription
from par4_msgs_py.wiring import COMMAND_LAYOUT, CONTROLLER_CODES, CONTROLLER_STATE_LAYOUT, JOINT_NAMES

LIVE = set(GAIN_NAMES) | {"controller_type", "delay_steps", "accel_filter_hz"}
TIMEOUTS = {"state_timeout", "reference_timeout", "blend_time"}


def stamp_seconds(stamp) -> float:
    return Time.from_msg(stamp).nanoseconds * 1e-9


class ControllerNode(Node):
    def __init__(self) -> None:
        super().__init__("controller")
        params = declare_from_config(self, "controller")
        self.params = params
        self.gains = Gains.from_params(params)
        self.masses, self.damping = workspace_model(params)
        verdict = validate(self.gains, self.masses, self.damping)
        if not verdict.ok:
            raise ConfigError(f"configured gains refused: {verdict}")
        self.ctrl = Controller(self.gains, blend_ticks=self._blend_ticks(params))
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        self.sample_time = float(params["sample_time"])
        self.wait_for = int(params["wait_for_subscribers"])

        self.cmd_pub = publisher(self, "torque_command")
        self.state_pub = publisher(self, "controller_state")
        self.diag_pub = publisher(self, "diagnostics")
        subscription(self, "joint_states", self.on_state)
        subscription(self, "reference", self.on_reference)
        self.add_on_set_parameters_callback(self.on_set_parameters)

        self.reference: JointReference | None = None
        self.state: tuple[float, np.ndarray, np.ndarray] | None = None
        self.last_tick = -np.inf
        self.pending: float | None = None
        self.tick_index = 0
        self.counts = {"ticks": 0, "stale_state": 0, "stale_reference": 0, "bad_state": 0, "deadline_miss": 0}
        self.compute_us: deque[float] = deque(maxlen=2000)
        self.periods: deque[float] = deque(maxlen=2000)
        self.last_wall: float | None = None
        self.last_verdict = str(verdict)

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self.create_timer(0.02, self.retry_pending, clock=steady)
        else:
            self.create_timer(self.sample_time, self.on_timer)
        self.create_timer(1.0, self.publish_diagnostics, clock=steady)
        self.get_logger().info(
            f"{self.gains.controller_type} at {1 / self.sample_time:.0f} Hz "
            f"({'lockstep on sim time' if self.lockstep else 'real time'}); gain check: {verdict.tde_norm:.3f} "
            f"(eq. 25), spectral radius {verdict.spectral_radius:.4f}"
        )

    @staticmethod
    def _blend_ticks(params) -> int:
        return max(0, int(round(float(params["blend_time"]) / float(params["sample_time"]))))

    # ---- inputs -------------------------------------------------------------------------------
    def on_reference(self, msg) -> None:
        try:
            self.reference = reference_from_msg(msg)
        except ValueError as exc:
            self.get_logger().error(f"reference refused: {exc}")
            return
        self.get_logger().info(
            f"reference: {len(msg.points)} samples from t = {self.reference.t0:.3f} s to {self.reference.end:.3f} s"
        )
        self.retry_pending()

    def on_state(self, msg) -> None:
        try:
            q, qd, _ = joint_arrays(msg)
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
                raise LayoutError("non-finite position or velocity")
        except LayoutError as exc:
            self.counts["bad_state"] += 1
            self.get_logger().warning(f"joint state rejected: {exc}", throttle_duration_sec=1.0)
            return
        stamp = stamp_seconds(msg.header.stamp)
        self.state = (stamp, q, qd)
        if self.lockstep:
            self.try_tick(stamp)
        elif stamp > self.last_tick:
            self.tick(stamp)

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
        super().destroy_node()

    def on_timer(self) -> None:
        """Real time: ticks come with the states; if they stop, command zero torque each period."""
        now = self.get_clock().now().nanoseconds * 1e-9
        if self.state is None or now - self.state[0] > float(self.params["state_timeout"]):
            self.tick(now)

    def tick(self, now: float) -> None:
        wall = time.perf_counter()
        if self.last_wall is not None:
            self.periods.append(wall - self.last_wall)
        self.last_wall = wall
        self.last_tick = now
        p = self.params
        stale = None
        if self.state is None or now - self.state[0] > float(p["state_timeout"]):
            stale, key = "no joint state for this tick", "stale_state"
        elif self.reference is None or (
            float(p["reference_timeout"]) > 0 and now > self.reference.end + float(p["reference_timeout"])
        ):
            stale, key = "no reference for this tick", "stale_reference"
        if stale is not None:
            self.counts[key] += 1
            self.ctrl.hold()
            self.get_logger().warning(f"{stale}: commanding zero torque", throttle_duration_sec=1.0)
            self.publish(now, np.zeros(4), None)
            return
        q_d, qd_d, qdd_d = self.reference.sample(now)
        _, q, qd = self.state
        out = self.ctrl.update(q_d, qd_d, qdd_d, q, qd)
        self.publish(now, out.tau, (q_d, q, out))
        spent = time.perf_counter() - wall
        self.compute_us.append(spent * 1e6)
        if spent > self.sample_time:
            self.counts["deadline_miss"] += 1

    def publish(self, now: float, tau: np.ndarray, detail) -> None:
        tau = np.where(np.isfinite(tau), tau, 0.0)  # never a NaN to an actuator
        self.cmd_pub.publish(pack(COMMAND_LAYOUT, tau))
        rows = np.zeros(CONTROLLER_STATE_LAYOUT.shape)
        rows[0] = [now, self.tick_index, CONTROLLER_CODES[self.ctrl.gains.controller_type], 0.0]
        if detail is not None:
            q_d, q, out = detail
            rows[1:] = [q_d, q, out.e, out.e_s, out.E, out.E_dot, out.N_hat, out.u, tau]
        else:
            rows[-1] = tau
        self.state_pub.publish(pack(CONTROLLER_STATE_LAYOUT, rows))
        self.tick_index += 1
        self.counts["ticks"] += 1

    # ---- live parameters ----------------------------------------------------------------------
    def on_set_parameters(self, changes) -> SetParametersResult:
        updated = dict(self.params)
        for prm in changes:
            value = prm.value
            updated[prm.name] = list(value) if hasattr(value, "__len__") and not isinstance(value, str) else value
        names = {prm.name for prm in changes}
        for name in names & TIMEOUTS:
            value = updated[name]
            if not isinstance(value, float | int) or not np.isfinite(value) or value < 0:
                return self._refuse(f"{name} must be a finite number >= 0 s")
        if names & LIVE:
            try:
                candidate = Gains.from_params(updated)
            except ConfigError as exc:
                return self._refuse(str(exc))
            verdict = validate(candidate, self.masses, self.damping)
            if not verdict.ok:
                return self._refuse(str(verdict))
            self.ctrl.blend_ticks = self._blend_ticks(updated)
            self.ctrl.set_gains(candidate)  # taken at the next tick: callbacks never interleave a tick
            self.gains = candidate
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
    def publish_diagnostics(self) -> None:
        st = DiagnosticStatus(name="par4/controller", hardware_id="par4")
        stale = self.counts["stale_state"] + self.counts["stale_reference"]
        st.level = DiagnosticStatus.WARN if stale or self.counts["deadline_miss"] else DiagnosticStatus.OK
        st.message = f"{self.ctrl.gains.controller_type}, {self.counts['ticks']} ticks"
        comp = np.array(self.compute_us) if self.compute_us else np.zeros(1)
        per = np.array(self.periods) * 1e3 if self.periods else np.zeros(1)
        values = {
            "controller_type": self.ctrl.gains.controller_type,
            "mode": "lockstep" if self.lockstep else "realtime",
            "compute_us_p50": f"{np.percentile(comp, 50):.1f}",
            "compute_us_p99": f"{np.percentile(comp, 99):.1f}",
            "period_ms_p50": f"{np.percentile(per, 50):.3f}",
            "period_ms_p99": f"{np.percentile(per, 99):.3f}",
            "last_parameter_change": self.last_verdict,
            **{k: str(v) for k, v in self.counts.items()},
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)


def reference_from_msg(msg) -> JointReference:
    """JointTrajectory -> JointReference; ValueError for anything unusable."""
    names = list(msg.joint_names)
    if names != list(JOINT_NAMES):
        raise ValueError(f"joint_names must be {list(JOINT_NAMES)}, got {names}")
    if not msg.points:
        raise ValueError("no points")
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    q = np.array([p.positions for p in msg.points], dtype=float)
    qd = np.array([p.velocities for p in msg.points], dtype=float)
    qdd = np.array([p.accelerations for p in msg.points], dtype=float)
    for name, arr in (("positions", q), ("velocities", qd), ("accelerations", qdd)):
        if arr.shape != (len(t), 4) or not np.all(np.isfinite(arr)):
            raise ValueError(f"every point needs 4 finite {name}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("time_from_start must increase")
    return JointReference(stamp_seconds(msg.header.stamp), t, q, qd, qdd)


def workspace_model(params) -> tuple[list[np.ndarray], np.ndarray]:
    """M(q) of the plant model at sample poses over the workspace, and the joint damping."""
    from par4_sim.workspace import workspace_mass_matrices

    return workspace_mass_matrices(params)


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
