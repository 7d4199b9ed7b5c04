"""The trajectory generator's end: the path's last tick answered before the node is done."""

from __future__ import annotations

import time

import rclpy

from par4_control.config import sample_time
from par4_control.nodes.trajectory_node import END_PERIODS, TrajectoryGenerator


def test_the_generator_is_done_only_periods_after_its_paths_end():
    """Composed with the loop, the generator's end stops the loop at once: at the path's end itself
    the last command and controller state could still be missing from the bag (a composed
    experiment's metrics changed in the 7th digit that way, once in two runs)."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["trajectory_generator", "--ros-args", "-p", "use_sim_time:=true"])
    try:
        node = TrajectoryGenerator(context=ctx)
        try:
            assert not node.path_done(1e9)  # no path yet
            node.end_time = 10.0
            period = sample_time()
            assert END_PERIODS >= 1
            assert not node.path_done(10.0) and not node.path_done(10.0 + (END_PERIODS - 0.5) * period)
            assert node.path_done(10.0 + END_PERIODS * period)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_malformed_ik_answer_is_named_not_raised():
    """The generator reads the IK answer's fields by one buffer join (convert.point_field); an
    answer short of points or fields is a ValueError it refuses the plan with."""
    import array
    from types import SimpleNamespace

    import numpy as np
    import pytest
    from trajectory_msgs.msg import JointTrajectoryPoint

    def point(k: float, fields=("positions", "velocities", "accelerations")) -> JointTrajectoryPoint:
        pt = JointTrajectoryPoint()
        for f in fields:
            setattr(pt, f, array.array("d", [k, k + 1, k + 2, k + 3]))
        return pt

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["trajectory_generator"])
    try:
        node = TrajectoryGenerator(context=ctx)
        try:
            node.plan = SimpleNamespace(t=np.zeros(2))
            q, qd, qdd = node.joint_plan([point(0.0), point(4.0)])
            assert q.tolist() == qd.tolist() == qdd.tolist() == [[0, 1, 2, 3], [4, 5, 6, 7]]
            with pytest.raises(ValueError, match="1 points for 2 poses"):
                node.joint_plan([point(0.0)])
            with pytest.raises(ValueError, match="every point needs"):
                node.joint_plan([point(0.0, ("positions",)), point(4.0, ("positions",))])
            with pytest.raises(ValueError, match="mismatched lengths"):
                node.joint_plan([point(0.0), point(4.0, ("positions", "velocities"))])
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_the_plan_waits_for_its_readers_and_starts_after_them():
    """A real-time plan's start is a wall-clock time. Published as soon as the IK answered, a
    controller that discovered it seconds later (a loaded machine, once) got it with the path
    over. The plan goes out, and its start is fixed, only once `wait_for_subscribers` readers of
    the reference are matched: here two are wanted, one reads from the start, the second comes
    once the plan is built."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from par4_control.config import load_node_params
    from par4_control.nodes.ik_node import IkService
    from par4_msgs_py.runtime import publisher, subscription

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "-p", "wait_for_subscribers:=2", "-p", "circle.duration:=1.0"])
    nodes = []
    try:
        ik = IkService(context=ctx)
        gen = TrajectoryGenerator(context=ctx)
        probe = Node("probe", context=ctx)
        nodes += [ik, gen, probe]
        got: list[list] = [[], []]
        subscription(probe, "reference", got[0].append)
        pose_pub = publisher(probe, "platform_pose")
        executor = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            executor.add_node(n)

        z = float(load_node_params("trajectory_generator")["circle.center"][2])
        pose = PoseStamped()
        pose.pose.position.z, pose.pose.orientation.w = z, 1.0

        def spin_until(cond, seconds: float) -> bool:
            deadline = time.monotonic() + seconds
            while not cond() and time.monotonic() < deadline:
                if gen.pose is None:
                    pose_pub.publish(pose)
                executor.spin_once(timeout_sec=0.02)
            return cond()

        assert spin_until(lambda: gen.ready is not None, 60), "no plan built"
        spin_until(lambda: False, 1.0)  # a second more: the plan stays in
        assert got[0] == [] and gen.end_time is None  # one reader of two: nothing out yet
        second = Node("second", context=ctx)
        nodes.append(second)
        subscription(second, "reference", got[1].append)
        executor.add_node(second)
        joined = gen.get_clock().now().nanoseconds * 1e-9
        assert spin_until(lambda: got[0] and got[1], 30), "the plan never reached its readers"
        start = got[1][0].header.stamp.sec + got[1][0].header.stamp.nanosec * 1e-9
        assert start > joined  # the path starts after its last reader came
        assert gen.end_time is not None and gen.end_time > start
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
