"""The plant node: watchdog, command validation, single commanding source, lockstep stepping."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from par4_msgs_py.convert import msg_class, pack, qos_profile
from par4_msgs_py.wiring import COMMAND_LAYOUT, FAULT_LAYOUT, TOPICS

REPO = Path(__file__).resolve().parent.parent
WAIT = 30.0  # s: generous bound for discovery and start-up, never a timing assertion


def start_plant(env, *params: str) -> subprocess.Popen:
    # No --params-file: the node's defaults are config/par4.yaml already, and rcl would let the file's
    # node section win over -p.
    cmd = [sys.executable, "-m", "par4_sim.nodes.plant_node", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen) -> str:
    proc.send_signal(2)
    try:
        out, _ = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


class Probe:
    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("plant_probe")
        self.states: list[JointState] = []
        self.diags: list[DiagnosticArray] = []
        self.clocks: list[float] = []
        t = TOPICS
        self.node.create_subscription(JointState, t["joint_states"].name, self.states.append,
                                      qos_profile(t["joint_states"].qos))
        self.node.create_subscription(DiagnosticArray, t["diagnostics"].name, self.diags.append, 10)
        self.node.create_subscription(
            Clock, t["clock"].name, lambda m: self.clocks.append(m.clock.sec + m.clock.nanosec * 1e-9),
            qos_profile(t["clock"].qos))
        self.cmd = self.node.create_publisher(msg_class(t["torque_command"]), t["torque_command"].name,
                                              qos_profile(t["torque_command"].qos))
        self.fault = self.node.create_publisher(msg_class(t["fault_state"]), t["fault_state"].name,
                                                qos_profile(t["fault_state"].qos))

    def spin_until(self, cond, limit: float = WAIT) -> bool:
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.02)
            if cond():
                return True
        return False

    def plant_diag(self) -> dict[str, str]:
        for arr in reversed(self.diags):
            for st in arr.status:
                if st.name == "par4/plant":
                    return {kv.key: kv.value for kv in st.values} | {"message": st.message}
        return {}

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture
def probe():
    p = Probe()
    yield p
    p.close()


def test_realtime_plant_without_controller_keeps_torque_off_and_streams(probe, ros_env):
    proc = start_plant(ros_env, "clock_mode:=realtime")
    try:
        assert probe.spin_until(lambda: len(probe.states) >= 200), "no joint state stream"
        assert probe.spin_until(lambda: probe.plant_diag().get("watchdog") == "torque off")
        assert all(np.allclose(m.effort, 0.0) for m in probe.states)
        assert list(probe.states[-1].name) == ["joint_1", "joint_2", "joint_3", "joint_4"]
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in probe.states[-100:]]
        assert np.all(np.diff(stamps) > 0)
        # Bad commands: wrong length and NaN are rejected and counted; torque stays off.
        bad = pack(COMMAND_LAYOUT, [1.0, 2.0, 3.0, 4.0])
        bad.data = [1.0, 2.0]
        probe.cmd.publish(bad)
        nan = pack(COMMAND_LAYOUT, [float("nan"), 0.0, 0.0, 0.0])
        probe.cmd.publish(nan)
        assert probe.spin_until(lambda: int(probe.plant_diag().get("rejected", 0)) >= 2)
        assert all(np.all(np.isfinite(m.position)) for m in probe.states)
    finally:
        stop(proc)


def test_lockstep_advances_only_on_commands_and_refuses_a_second_publisher(probe, ros_env):
    proc = start_plant(ros_env, "wait_for_subscribers:=[1, 0]")
    try:
        probe.fault.publish(pack(FAULT_LAYOUT, [0.0, 1, 1, 1, 1] + [0.0] * 5 + [1.0, 1.0, 0.0, 0.0, 0.0]))
        assert probe.spin_until(lambda: len(probe.states) == 1)
        assert not probe.spin_until(lambda: len(probe.states) > 1, limit=1.0)  # waits for the command
        for k in range(5):
            probe.cmd.publish(pack(COMMAND_LAYOUT, [0.5, 0.5, 0.5, 0.5]))
            assert probe.spin_until(lambda k=k: len(probe.states) == k + 2)
        assert probe.clocks[-5:] == pytest.approx([0.005, 0.010, 0.015, 0.020, 0.025])  # one period a command
        assert np.allclose(probe.states[-1].effort, 0.5, atol=0.05)  # applied, to the DAC step (0.046 N·m)
        second = probe.node.create_publisher(msg_class(TOPICS["torque_command"]), TOPICS["torque_command"].name,
                                             qos_profile(TOPICS["torque_command"].qos))
        assert probe.spin_until(lambda: int(probe.plant_diag().get("command_publishers", 0)) == 2)
        n = len(probe.states)
        probe.cmd.publish(pack(COMMAND_LAYOUT, [0.5, 0.5, 0.5, 0.5]))
        assert probe.spin_until(lambda: len(probe.states) == n + 1)
        assert np.allclose(probe.states[-1].effort, 0.0)  # refused: torque off, but time still advances
        assert int(probe.plant_diag().get("refused_publishers", 0)) >= 1 or probe.spin_until(
            lambda: int(probe.plant_diag().get("refused_publishers", 0)) >= 1)
        probe.node.destroy_publisher(second)
    finally:
        stop(proc)
