"""The loop nodes' throttled warnings cost nothing when suppressed (par4_msgs_py.throttle)."""

from __future__ import annotations

import inspect

from par4_control.nodes import controller_node
from par4_msgs_py.throttle import LogThrottle
from par4_sim.nodes import plant_node


def test_one_message_per_key_and_period():
    now = [0.0]
    due = LogThrottle(1.0, clock=lambda: now[0]).due
    assert due("a") and not due("a") and due("b")
    now[0] = 0.99
    assert not due("a") and not due("b")
    now[0] = 1.0
    assert due("a") and not due("a")


def test_the_loop_nodes_never_hand_a_suppressed_warning_to_rclpy():
    """rclpy's own throttle_duration_sec runs an inspect-based caller lookup on every call, logged
    or not (0.35 ms warm, 20 ms and more the first time), and the message (some with a graph query)
    is built before it: a controller waiting for its plan paid that every tick."""
    for module in (controller_node, plant_node):
        assert "throttle_duration_sec" not in inspect.getsource(module), module.__name__

