"""The drive bridge's safety as an operator at a terminal meets it: through the real `ros2` CLI
(ros2cli, installed from its sources by `make setup`; skipped where it is not), with its daemon
running as it does by default. `ros2 param set` gets an out-of-range watchdog refused with the
range and a good one honoured (not only echoed), `ros2 service call` on /par4/enable turns torque
on and off, and `ros2 topic pub` as a second commander is refused with torque off."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from nodeproc import stop_node
from test_plant_node import Probe, holding

from par4_msgs_py.wiring import SERVICES, TOPICS

ROS2 = Path(sys.executable).parent / "ros2"


@pytest.fixture
def ros2(ros_env):
    """`ros2 ...` in the test's domain, the daemon started first and stopped after (a call that
    asks the graph then answers from the daemon's view, as at an operator's terminal)."""
    if not ROS2.exists():
        pytest.skip(f"{ROS2} missing (ros2cli not installed)")

    def run(*args: str, spin=None) -> str:
        """`spin(cond)` (a probe's spin_until) keeps a test's commander answering meanwhile. The
        CLI runs at nice 10: its start-up (a second of imports) once starved this test's
        plain-Python commander past the bridge's most lenient watchdog (20 periods) in a full
        suite. The bridge under test keeps its own scheduling; only the test's two clients share."""
        proc = subprocess.Popen([str(ROS2), *args], env=ros_env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, preexec_fn=lambda: os.nice(10))
        if spin is not None:
            spin(lambda: proc.poll() is not None)
        try:
            return proc.communicate(timeout=60)[0]
        finally:
            proc.kill()

    run("daemon", "start")
    try:
        yield run
    finally:
        run("daemon", "stop")


def _until_found(ros2, *args: str, tries: int = 5) -> str:
    """The daemon may not list a node it has just discovered yet: ask again, as a user would."""
    for _ in range(tries):
        text = ros2(*args)
        if "Node not found" not in text:
            return text
    return text


def enable(ros2, probe: Probe, on: bool, tries: int = 5) -> str:
    """`ros2 service call /par4/enable`, the commander answering meanwhile; asked again, as an
    operator would, when the bridge refused for want of a command in the last period."""
    for _ in range(tries):
        text = ros2("service", "call", SERVICES["enable"].name, "std_srvs/srv/SetBool",
                    f"{{data: {str(on).lower()}}}", spin=probe.spin_until)
        if "last period" not in text:
            break
    return text


def enable_and_hold(ros2, probe: Probe, hold: np.ndarray, tries: int = 3) -> None:
    """Enable from the terminal and see the drives apply the commander's torque. This test's
    commander answers from plain Python beside the `ros2` CLI's start-up on two cores; where it fell
    silent for the bridge's 20 periods even so (once in a full suite), the watchdog's trip is
    reported, and the operator enables again. Anything else fails at once."""
    for _ in range(tries):
        text = enable(ros2, probe, True)
        assert "success=True" in text, text
        if probe.spin_until(lambda: np.allclose(probe.states[-1].effort, hold, atol=0.05)):
            return
        reason = probe.plant_diag().get("disable_reason", "")
        assert reason.startswith("watchdog:"), (list(probe.states[-1].effort), probe.plant_diag())
    raise AssertionError(f"no torque after {tries} enables: {probe.plant_diag()}")


def test_the_ros2_cli_meets_the_bridges_limits_enable_and_single_source(ros2, ros_env, tmp_path):
    probe = Probe()
    log = (tmp_path / "plant.log").open("w")  # a file: a pipe nobody reads would block its logging
    plant = subprocess.Popen([sys.executable, "-m", "par4_sim.nodes.plant_node", "--ros-args",
                              "-p", "clock_mode:=realtime"], env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    intruder = None
    try:
        assert probe.spin_until(lambda: len(probe.states) >= 20 and probe.plant_diag()), "no plant"

        # A watchdog outside its range is refused with the range; one inside is honoured at once.
        text = _until_found(ros2, "param", "set", "/plant", "watchdog_periods", "0")
        assert "Setting parameter failed" in text and "Min: 1, Max: 20" in text, text
        # (The most lenient one: this test's commander answers from plain Python on a loaded machine.)
        text = _until_found(ros2, "param", "set", "/plant", "watchdog_periods", "20")
        assert "Set parameter successful" in text, text
        assert probe.spin_until(lambda: probe.plant_diag().get("watchdog_periods") == "20"), probe.plant_diag()

        # Enable from the terminal while a commander holds the platform: the drives apply its torque.
        hold = holding()
        probe.answer = hold
        assert probe.spin_until(lambda: probe.answered >= 20)
        enable_and_hold(ros2, probe, hold)

        # E-stop from the terminal: torque off at once, latched while the commander sends on.
        text = enable(ros2, probe, False)
        assert "success=True" in text and "torque off" in text, text
        assert probe.spin_until(lambda: probe.plant_diag().get("enabled") == "false")
        seen = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= seen + 40)
        assert all(np.allclose(s.effort, 0.0) for s in probe.states[seen:]), "torque after the e-stop"

        # Enabled again, then `ros2 topic pub` commands too: two sources, torque off, and the
        # bridge names both publishers.
        enable_and_hold(ros2, probe, hold)
        intruder = subprocess.Popen(
            [str(ROS2), "topic", "pub", "-r", "100", TOPICS["torque_command"].name, "std_msgs/msg/Float64MultiArray",
             "{data: [1.5, 1.5, 1.5, 1.5]}"], env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        assert probe.spin_until(lambda: int(probe.plant_diag().get("source_conflicts", 0)) >= 1), probe.plant_diag()
        seen = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= seen + 40)
        efforts = np.array([s.effort for s in probe.states[seen:]])
        assert np.allclose(efforts, 0.0), f"applied while two commanded: max {np.abs(efforts).max():.3f} N·m"
        assert probe.plant_diag()["command_publishers"].count("/") >= 2, probe.plant_diag()
        assert plant.poll() is None
    finally:
        if intruder is not None:
            stop_node(intruder)
        probe.answer = None
        probe.close()
        stop_node(plant)
        log.close()
