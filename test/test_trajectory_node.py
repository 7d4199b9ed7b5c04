"""The trajectory generator's end: the path's last tick answered before the node is done."""

from __future__ import annotations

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
