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
