"""runtime.run_node: an actuator node (one with safe_stop) commands torque off on every way out."""

from __future__ import annotations

import pytest
from rclpy.node import Node

from par4_msgs_py import runtime


class Failing(Node):
    stops: list[str] = []

    def __init__(self) -> None:
        super().__init__("failing_bridge")
        self.create_timer(0.01, self.boom)

    def boom(self) -> None:
        raise RuntimeError("a bug in a callback")

    def safe_stop(self, why: str) -> None:
        Failing.stops.append(why)


def test_an_exception_in_a_callback_stops_the_actuator_first():
    Failing.stops.clear()
    with pytest.raises(RuntimeError, match="a bug in a callback"):
        runtime.run_node(Failing, ["failing_bridge"])
    assert len(Failing.stops) == 1 and "exception" in Failing.stops[0] and "a bug" in Failing.stops[0]
