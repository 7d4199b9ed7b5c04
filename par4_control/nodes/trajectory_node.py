"""trajectory_generator: plans the configured task-space path, asks the IK service for q_d, qd_d,
qdd_d at planning time, checks it against the drives and publishes the whole reference (latched).

An unreachable or too fast path is refused before anything moves: nothing is published and the
node exits with status 2. With `exit_when_done` the node exits 0 once its clock is two periods past
the end of the plan, which is how `par4 launch` knows a run is over. Composed with other nodes
(`par4 compose`), its end stops them too, torque off first (runtime.end_spin).
"""

from __future__ import annotations

import array
import time

import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.time import Time
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from par4_control.config import ConfigError
from par4_control.nodes.parameters import declare_from_config
from par4_control.trajectory import check_rates, path_from_params, plan
from par4_msgs_py.cdr import set_stamp
from par4_msgs_py.convert import point_field, trajectory_cdr
from par4_msgs_py.runtime import PolledSimClock, end_process, end_spin, publisher, run_node, subscription
from par4_msgs_py.wiring import BASE_FRAME, JOINT_NAMES, POSE_NAMES, SERVICES

IK_RETRY = 10.0  # s of wall time without an IK answer before the request is sent again
READERS_WAIT = 10.0  # s at most, at the end, for the plan's readers to have it
READERS_LOG = 5.0  # s between the log lines of a plan waiting for its readers
END_PERIODS = 2  # periods of the clock past the path's end before this node is done (path_done)


def trajectory_msg(names, t: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> JointTrajectory:
    """The points' fields as array.array('d') rows of the arrays' bytes, which the message takes
    as they are (a list is checked value by value: a third more time for a plan's 8,000 points)."""
    msg = JointTrajectory(joint_names=list(names))
    width = 8 * len(names)
    fields = [np.ascontiguousarray(a, dtype=np.float64).tobytes() for a in (pos, vel, acc)]
    points = []
    for k, ns in enumerate(np.round(np.asarray(t) * 1e9).astype(np.int64).tolist()):
        at = slice(k * width, (k + 1) * width)
        pt = JointTrajectoryPoint()
        pt.positions, pt.velocities, pt.accelerations = (array.array("d", f[at]) for f in fields)
        pt.time_from_start.sec, pt.time_from_start.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        points.append(pt)
    msg.points = points
    return msg


class TrajectoryGenerator(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("trajectory_generator", **kwargs)
        from par4_msgs.srv import SolveIK

        self.declare_parameter("exit_when_done", True)
        self.params = declare_from_config(self, "trajectory_generator")
        path_from_params(self.params)  # refuses a malformed path at start (planned again with the pose)
        self.client = self.create_client(SolveIK, SERVICES["solve_ik"].relative)
        self.SolveIK = SolveIK
        self.ref_pub = publisher(self, "reference")
        self.task_pub = publisher(self, "task_reference")
        self.pose_sub = subscription(self, "platform_pose", self.on_pose)
        self.pose: np.ndarray | None = None
        self.future = None
        self.asked = 0.0
        self.end_time: float | None = None
        self.ready: list[bytearray] | None = None  # the plan's two messages, built and not yet published
        self.ready_at, self.waiting_logged = 0.0, -READERS_LOG
        self.exit_code = 0
        # 100 Hz of wall time: the end of the plan is seen within 10 ms (a lockstep graph runs on at
        # 6-7x real time until the launcher has stopped it, recorded and paid for; at 20 Hz the
        # mean wait was 25 ms, 0.17 s simulated).
        self.timer = self.create_timer(0.01, self.step, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # On sim time the clock is read when this node looks (each step, and the plan's stamp), not
        # once per period: runtime.PolledSimClock.
        self.sim_clock = PolledSimClock.attach(self)
        self.get_logger().info(f"path {self.params['path']}: waiting for the platform pose and the IK service")

    def on_pose(self, msg) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        theta = 2.0 * np.arctan2(o.z, o.w)  # pure yaw quaternion
        self.pose = np.array([p.x, p.y, p.z, theta])

    def poll_clock(self) -> None:
        if self.sim_clock is not None:
            self.sim_clock.poll()

    def step(self) -> None:
        self.poll_clock()
        if self.end_time is not None:
            now = self.get_clock().now().nanoseconds * 1e-9
            if self.path_done(now) and self.get_parameter("exit_when_done").value:
                self.get_logger().info(f"trajectory complete at t = {now:.3f} s")
                self.finish(0)
            return
        if self.ready is not None:  # planned, waiting for the plan's readers
            self.publish_plan()
            return
        if self.future is not None and not self.future.done() and time.monotonic() - self.asked > IK_RETRY:
            # A request sent right after discovery can go unanswered (the server had not yet matched
            # our reply reader): ask again rather than wait forever.
            self.get_logger().warning(f"no IK answer after {IK_RETRY:.0f} s; asking again")
            self.future.cancel()
            self.future = None
            self.pose_sub = self.pose_sub or subscription(self, "platform_pose", self.on_pose)
        if self.future is not None or self.pose is None or not self.client.service_is_ready():
            return
        p = self.params
        try:
            path = path_from_params(p, self.pose)
            self.plan = plan(path, self.pose, float(p["sample_time"]), float(p["approach_speed"]),
                             float(p["spin_up"]))
        except ConfigError as exc:
            self.refuse(str(exc))
            return
        req = self.SolveIK.Request()
        req.poses = trajectory_msg(POSE_NAMES, self.plan.t, self.plan.pose, self.plan.vel, self.plan.acc)
        req.poses.header.stamp, req.poses.header.frame_id = self.get_clock().now().to_msg(), BASE_FRAME
        self.get_logger().info(
            f"planned {len(self.plan.t)} samples ({self.plan.t[-1]:.2f} s, approach "
            f"{self.plan.approach_duration:.2f} s, spin-up {self.plan.spin_up_duration:.2f} s); asking IK"
        )
        self.future = self.client.call_async(req)
        self.future.add_done_callback(self.on_ik)
        self.asked = time.monotonic()
        if self.pose_sub is not None:
            self.destroy_subscription(self.pose_sub)  # planned: 200 Hz of poses would only cost CPU
            self.pose_sub = None

    def path_done(self, now: float) -> bool:
        """Once the clock is END_PERIODS past the path's end: the plant has then had the path's
        last command, and the controller has published its last state. Composed with the loop,
        this node's end stops it at once (no launcher's SIGINT a process later), and at the end
        itself a bag could lack the path's last row, and the report's figures with it."""
        return self.end_time is not None and now >= self.end_time + END_PERIODS * float(self.params["sample_time"])

    def joint_plan(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The IK answer's q, qd, qdd, one (n, 4) row per planned sample; ValueError says what an
        answer lacks (a point per pose, and every field on every point)."""
        if len(points) != len(self.plan.t):
            raise ValueError(f"{len(points)} points for {len(self.plan.t)} poses")
        q, qd, qdd = (point_field(points, f, len(points), len(JOINT_NAMES))
                      for f in ("positions", "velocities", "accelerations"))
        if q is None or qd is None or qdd is None:
            raise ValueError("every point needs positions, velocities and accelerations")
        return q, qd, qdd

    def on_ik(self, future) -> None:
        if future.cancelled() or future is not self.future:
            return
        res = future.result()
        if res is None or not res.success:
            self.refuse(f"IK service refused the plan: {getattr(res, 'message', 'no response')}")
            return
        status = np.asarray(res.status)
        bad = np.flatnonzero(status != 0)
        if bad.size:
            k = int(bad[0])
            self.refuse(
                f"path unreachable: {bad.size} of {status.size} samples fail, first at t = {self.plan.t[k]:.3f} s "
                f"pose {np.round(self.plan.pose[k], 4).tolist()}: {res.reason[k]}"
            )
            return
        try:
            q, qd, qdd = self.joint_plan(res.joints.points)
        except ValueError as exc:
            self.refuse(f"IK service answered a malformed plan: {exc}")
            return
        why = check_rates(qd, qdd, float(self.params["max_joint_velocity"]),
                          float(self.params["max_joint_acceleration"]))
        if why:
            self.refuse(why)
            return
        # Published as the CDR bytes the message objects would serialise to (convert.trajectory_cdr,
        # test_reference_cdr): 2 x 8,001 point objects cost 0.3 s of CPU to build and serialise.
        self.ready = [bytearray(trajectory_cdr(0, 0, "", names, self.plan.t, pos, vel, acc))
                      for names, pos, vel, acc in ((JOINT_NAMES, q, qd, qdd),
                                                   (POSE_NAMES, self.plan.pose, self.plan.vel, self.plan.acc))]
        self.ready_at = time.monotonic()
        self.publish_plan()

    def readers_missing(self) -> str:
        """Who of the plan's expected readers is not matched yet ("" = all are): the reference's
        `wait_for_subscribers`, and the task reference's `wait_for_subscribers` - 2 (the recorder;
        the controller and the fault injector read only the joint plan)."""
        want = int(self.params["wait_for_subscribers"])
        have = self.ref_pub.get_subscription_count(), self.task_pub.get_subscription_count()
        if have[0] >= want and have[1] >= want - 2:
            return ""
        return f"{have[0]} of {want} readers of the reference, {have[1]} of {max(0, want - 2)} of the task reference"

    def publish_plan(self) -> None:
        """Publish the built plan once its readers are matched (retried each step). In real time
        its start is a wall-clock time: a controller that discovered the plan after it had started
        (2.8 s late once, on a loaded machine) came in with the path over, and the run had moved
        nothing. So the start is fixed only now."""
        missing = self.readers_missing()
        if missing:
            waited = time.monotonic() - self.ready_at
            if waited >= self.waiting_logged + READERS_LOG:
                self.waiting_logged = waited
                self.get_logger().info(f"plan ready; waiting for its readers: {missing}")
            return
        plans, self.ready = self.ready, None
        # The start is taken once the plans are built and their readers are there, so start_delay
        # is the time the readers really have before the plan begins. The stamp is the path's
        # start: the lead-in's points lie before it (negative time_from_start).
        lead = float(self.params["start_delay"]) + self.plan.lead_in
        self.poll_clock()
        start = Time(nanoseconds=self.get_clock().now().nanoseconds + int(round(lead * 1e9)),
                     clock_type=self.get_clock().clock_type)
        stamp = start.to_msg()
        for pub, raw in zip((self.ref_pub, self.task_pub), plans, strict=True):
            set_stamp(raw, stamp.sec, stamp.nanosec)
            pub.publish(bytes(raw))
        self.end_time = start.nanoseconds * 1e-9 + float(self.plan.t[-1])
        self.get_logger().info(
            f"reference published: start {start.nanoseconds * 1e-9:.3f} s, end {self.end_time:.3f} s")

    def refuse(self, reason: str) -> None:
        self.get_logger().error(f"plan refused, nothing will move: {reason}")
        self.finish(2)

    def finish(self, code: int) -> None:
        """End this node's process with `code`: composed (par4 compose), the other nodes of the
        process stop with it, torque off first (runtime.end_spin)."""
        self.exit_code = code
        self.timer.cancel()
        if code == 0:
            self.hand_over()
        if not end_spin("trajectory complete" if code == 0 else "plan refused"):
            rclpy.try_shutdown()

    def destroy_node(self) -> None:
        if self.sim_clock is not None:  # its helper node holds the context (and the participant) too
            self.sim_clock.destroy()
            self.sim_clock = None
        super().destroy_node()

    def hand_over(self, limit: float = READERS_WAIT) -> None:
        """Before leaving, let every reader the graph expects (the controller, a recorder) have the
        latched plan: once this node is gone, so is its transient-local copy, and a reader that
        discovered it late (a loaded machine: seconds) would never get it. Bounded: never hangs."""
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and self.readers_missing():
            time.sleep(0.05)
        for pub in (self.ref_pub, self.task_pub):
            if not pub.wait_for_all_acked(rclpy.duration.Duration(seconds=max(0.1, deadline - time.monotonic()))):
                self.get_logger().warning(f"{pub.topic_name}: not every reader acknowledged the plan")


def main(args: list[str] | None = None) -> int:
    return run_node(TrajectoryGenerator, args)


if __name__ == "__main__":
    end_process(main())
