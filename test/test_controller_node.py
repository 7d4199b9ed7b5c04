"""The controller node on its own: live gain changes through the standard parameter services (with
`par4 param`, what `ros2 param` does), refusals with the node's reason, and zero torque when the
state is stale."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from std_msgs.msg import Float64MultiArray

from par4_msgs_py.convert import qos_profile
from par4_msgs_py.wiring import TOPICS

WAIT = 30.0


@pytest.fixture(scope="module")
def controller(tmp_path_factory):
    import os

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "par4_control.nodes.controller_node"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc
    proc.send_signal(2)
    try:
        proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()


def param(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "par4_tools.cli", "param", *args], capture_output=True, text=True,
                          timeout=60)


def wait_for_node() -> None:
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        if param("get", "controller", "controller_type").returncode == 0:
            return
        time.sleep(0.5)
    raise AssertionError("controller did not come up")


def test_gains_change_live_and_bad_ones_are_refused_with_the_reason(controller):
    wait_for_node()
    assert param("get", "controller", "controller_type").stdout.strip() == "spd_tde"
    ok = param("set", "controller", "kd_star", "[380.0, 380.0, 380.0, 380.0]")
    assert ok.returncode == 0, ok.stderr
    assert param("get", "controller", "kd_star").stdout.strip().startswith("[380.0, 380.0")
    bad = param("set", "controller", "kd_star", "[6000.0, 6000.0, 6000.0, 6000.0]")
    assert bad.returncode == 1 and "spectral radius" in bad.stderr
    assert param("get", "controller", "kd_star").stdout.strip().startswith("[380.0")  # old gains kept
    bad = param("set", "controller", "m_bar", "[0.5, 0.5, 0.5, 0.5]")
    assert bad.returncode == 1 and "eq. 25" in bad.stderr
    bad = param("set", "controller", "kp", "[1.0, 2.0]")
    assert bad.returncode == 1 and "4 values" in bad.stderr
    bad = param("set", "controller", "controller_type", "lqr")
    assert bad.returncode == 1 and "controller_type" in bad.stderr
    assert param("set", "controller", "controller_type", "pd").returncode == 0
    assert param("get", "controller", "controller_type").stdout.strip() == "pd"
    ro = param("set", "controller", "sample_time", "0.001")
    assert ro.returncode == 1 and "read-only" in ro.stderr.lower()
    assert "geometry.l1" in param("list", "controller").stdout


def test_stale_state_gives_zero_torque(controller):
    wait_for_node()
    rclpy.init()
    node = rclpy.create_node("torque_probe")
    got: list[Float64MultiArray] = []
    t = TOPICS["torque_command"]
    node.create_subscription(Float64MultiArray, t.name, got.append, qos_profile(t.qos))
    try:
        deadline = time.monotonic() + WAIT
        while len(got) < 20 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert len(got) >= 20  # no plant: the controller still answers every period...
        assert all(np.allclose(m.data, 0.0) for m in got)  # ...with zero torque
        assert [d.label for d in got[0].layout.dim] == ["joint"]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
