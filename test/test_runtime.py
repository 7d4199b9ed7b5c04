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


class Refusing(Exception):
    pass


class OwnLoop(Node):
    """A node with its own loop (as the recorder and the player have) under run_node."""

    events: list[str] = []

    def __init__(self, fail: bool) -> None:
        super().__init__("own_loop")
        self.fail = fail

    def run(self, executor, stopped) -> None:
        OwnLoop.events.append(f"run stopped={stopped()}")
        executor.spin_once(timeout_sec=0.0)
        if self.fail:
            raise Refusing("no bag there")

    def destroy_node(self) -> None:
        OwnLoop.events.append("destroyed")
        super().destroy_node()


def test_a_node_with_its_own_loop_runs_it_and_maps_refusals_to_exit_codes(capfd):
    OwnLoop.events.clear()
    assert runtime.run_node(lambda: OwnLoop(fail=False), ["own_loop"]) == 0
    assert OwnLoop.events == ["run stopped=False", "destroyed"]
    OwnLoop.events.clear()
    assert runtime.run_node(lambda: OwnLoop(fail=True), ["own_loop"], refused={Refusing: 3}) == 3
    assert OwnLoop.events == ["run stopped=False", "destroyed"]
    assert "[own_loop] no bag there" in capfd.readouterr().err


def test_the_recorder_and_the_player_use_the_shared_node_main():
    """No second copy of init / signals / spin / shutdown: both mains are runtime.run_node."""
    import ast
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    for name in ("recorder_node.py", "play.py"):
        tree = ast.parse((repo / "par4_tools" / name).read_text())
        calls = {ast.unparse(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
        assert "run_node" in calls, name
        assert not calls & {"rclpy.init", "rclpy.try_shutdown", "stop_on_signals", "signals.enter_context"}, name
