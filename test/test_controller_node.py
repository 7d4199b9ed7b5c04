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
    log = (tmp_path_factory.mktemp("controller") / "controller.log").open("w")
    # A file, not a pipe nobody reads: a full pipe would block the node's logging, and with it the loop.
    proc = subprocess.Popen([sys.executable, "-m", "par4_control.nodes.controller_node"], env=env,
                            stdout=log, stderr=subprocess.STDOUT, text=True)
    yield proc
    proc.send_signal(2)
    try:
        proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()


def param_cli(*args: str) -> subprocess.CompletedProcess:
    """`par4 param ...` as a user runs it, in its own process."""
    return subprocess.run([sys.executable, "-m", "par4_tools.cli", "param", *args], capture_output=True, text=True,
                          timeout=60)


class Params:
    """`par4 param get/set` on one client node for a whole test (each new node waits ~2 s for
    discovery here): the same service calls as the CLI (par4_tools.param), its answers as text."""

    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("param_probe")

    def __call__(self, verb: str, target: str, name: str, value: str | None = None) -> subprocess.CompletedProcess:
        from rcl_interfaces.srv import GetParameters, SetParameters
        from rclpy.parameter import Parameter, parameter_value_to_python

        from par4_tools.param import _call, parse_value

        t = "/" + target
        if verb == "get":
            res = _call(self.node, GetParameters, f"{t}/get_parameters", GetParameters.Request(names=[name]))
            return subprocess.CompletedProcess([], 0, f"{parameter_value_to_python(res.values[0])}\n", "")
        msg = Parameter(name, value=parse_value(value)).to_parameter_msg()
        res = _call(self.node, SetParameters, f"{t}/set_parameters", SetParameters.Request(parameters=[msg]))
        r = res.results[0]
        return subprocess.CompletedProcess([], 0 if r.successful else 1, "", "" if r.successful else r.reason)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown()


def wait_for_node() -> None:
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        if param_cli("get", "controller", "controller_type").returncode == 0:
            return
        time.sleep(0.5)
    raise AssertionError("controller did not come up")


def test_gains_change_live_and_bad_ones_are_refused_with_the_reason(controller):
    wait_for_node()
    assert param_cli("get", "controller", "controller_type").stdout.strip() == "spd_tde"  # the CLI itself
    param = Params()
    try:
        _gains_change_live(param)
    finally:
        param.close()
    ro = param_cli("set", "controller", "sample_time", "0.001")  # and its refusal text
    assert ro.returncode == 1 and "read-only" in ro.stderr.lower()
    assert "geometry.l1" in param_cli("list", "controller").stdout


def _gains_change_live(param: Params) -> None:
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


def test_a_second_joint_state_source_is_refused_with_zero_torque(controller):
    """Two publishers of joint states (the genuine one and a spoofer 0.05 rad off): the controller
    cannot know which is true, so it commands zero and says so; one source again: it controls."""
    from builtin_interfaces.msg import Duration
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from par4_msgs_py.convert import msg_class
    from par4_msgs_py.wiring import JOINT_NAMES

    wait_for_node()
    rclpy.init()
    node = rclpy.create_node("spoof_probe")
    got: list[Float64MultiArray] = []
    diags: list = []
    t = TOPICS
    node.create_subscription(Float64MultiArray, t["torque_command"].name, got.append,
                             qos_profile(t["torque_command"].qos))
    node.create_subscription(msg_class(t["diagnostics"]), t["diagnostics"].name, diags.append, 10)
    # Each tick's time and torque (the controller's state: row 0 starts with the tick's time, the
    # last row is the torque): answers are judged by the tick they answer, not by when a loaded
    # probe gets round to reading them.
    ticks: list[tuple[float, np.ndarray]] = []
    node.create_subscription(Float64MultiArray, t["controller_state"].name,
                             lambda m: ticks.append((m.data[0], np.asarray(m.data[-4:]))),
                             qos_profile(t["controller_state"].qos))
    ref_pub = node.create_publisher(JointTrajectory, t["reference"].name, qos_profile(t["reference"].qos))
    genuine = node.create_publisher(JointState, t["joint_states"].name, qos_profile(t["joint_states"].qos))
    spoofer = node.create_publisher(JointState, t["joint_states"].name, qos_profile(t["joint_states"].qos))
    ref = JointTrajectory(joint_names=list(JOINT_NAMES))
    ref.header.stamp = node.get_clock().now().to_msg()
    ref.points = [JointTrajectoryPoint(positions=[0.45] * 4, velocities=[0.0] * 4, accelerations=[0.0] * 4,
                                       time_from_start=Duration(sec=s)) for s in (0, 600)]
    ref_pub.publish(ref)

    def state(q: float) -> JointState:
        msg = JointState(name=list(JOINT_NAMES), position=[q] * 4, velocity=[0.0] * 4, effort=[0.0] * 4)
        msg.header.stamp = node.get_clock().now().to_msg()
        return msg

    def run(seconds: float, spoof: bool) -> list[Float64MultiArray]:
        got.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            genuine.publish(state(0.44))
            if spoof:
                spoofer.publish(state(0.49))
            rclpy.spin_once(node, timeout_sec=0.005)
        return list(got)

    def controller_diag() -> dict[str, str]:
        for arr in reversed(diags):
            for st in arr.status:
                if st.name == "par4/controller":
                    return {kv.key: kv.value for kv in st.values} | {"message": st.message}
        return {}

    try:
        deadline = time.monotonic() + WAIT  # discovery first: the controller must hear both publishers
        while (genuine.get_subscription_count() < 1 or spoofer.get_subscription_count() < 1
               or ref_pub.get_subscription_count() < 1) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.5)  # a writer can see a reader before the reader knows the writer
        alone = run(2.0, spoof=False)
        assert sum(not np.allclose(m.data, 0.0) for m in alone) > 20  # controlling the one source
        # The genuine source sends on as the spoofer starts (a source silent for longer than the
        # guard's grace followed by another is a restarted publisher, not a second one).
        began = node.get_clock().now().nanoseconds * 1e-9
        run(2.0, spoof=True)
        ended = node.get_clock().now().nanoseconds * 1e-9
        settle = time.monotonic() + 0.5  # the last answers of the phase reach the probe
        while time.monotonic() < settle:
            rclpy.spin_once(node, timeout_sec=0.005)
        both = [tau for stamp, tau in ticks if began <= stamp <= ended]
        # The controller cannot refuse before the spoofer's first sample reaches it (a new writer's
        # first samples can take tens of ms): the commands obeyed lie in a short prefix (a loaded
        # controller may also answer a stale tick with zero there), and after it every command is
        # zero for as long as both send.
        obeyed = [i for i, tau in enumerate(both) if not np.allclose(tau, 0.0)]
        assert len(both) > 20 and (not obeyed or obeyed[-1] < len(both) // 4), \
            f"{len(both)} ticks, non-zero at {obeyed[:40]}"
        deadline = time.monotonic() + WAIT
        while int(controller_diag().get("refused_source", 0)) == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert int(controller_diag()["source_conflicts"]) >= 1

        # A takeover: the genuine source falls silent and another one starts sending. By the numbers
        # alone that is a restarted publisher; while the graph lists both the controller cannot tell
        # which it is, and refuses. First the spoofer goes and the genuine source is obeyed again.
        node.destroy_publisher(spoofer)
        deadline = time.monotonic() + WAIT
        while not any(not np.allclose(m.data, 0.0) for m in run(0.5, spoof=False)):
            assert time.monotonic() < deadline, "never obeyed again after the spoofer left"
        intruder = node.create_publisher(JointState, t["joint_states"].name, qos_profile(t["joint_states"].qos))
        deadline = time.monotonic() + WAIT
        while intruder.get_subscription_count() < 1 and time.monotonic() < deadline:
            run(0.05, spoof=False)
        run(0.5, spoof=False)  # the controller learns of the intruder, the genuine source sending on
        end = time.monotonic() + 0.3  # the genuine source is silent for longer than the guard's grace
        while time.monotonic() < end:  # (0.1 s), and the answers to its last states are taken
            rclpy.spin_once(node, timeout_sec=0.005)
        began = node.get_clock().now().nanoseconds * 1e-9
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            intruder.publish(state(0.49))
            rclpy.spin_once(node, timeout_sec=0.005)
        settle = time.monotonic() + 0.5
        while time.monotonic() < settle:
            rclpy.spin_once(node, timeout_sec=0.005)
        # Judged by the ticks they answer, as above: a loaded probe still holds answers to the
        # genuine source's last states in its queue (one callback per spin) when the intruder starts.
        took = [tau for stamp, tau in ticks if stamp >= began]
        assert len(took) > 20 and all(np.allclose(tau, 0.0) for tau in took), \
            f"{len(took)} ticks, non-zero at {[i for i, tau in enumerate(took) if not np.allclose(tau, 0.0)][:40]}"
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_parameter_checks_run_off_the_control_loop(controller):
    """The parameter services (and so every gain check) are served by the hidden auxiliary node on
    its own thread; the node that ticks hosts none of them, so no check can delay a tick."""
    wait_for_node()
    rclpy.init()
    node = rclpy.create_node("graph_probe")
    try:
        deadline = time.monotonic() + WAIT
        aux: list[str] = []
        while time.monotonic() < deadline and "/controller/set_parameters" not in aux:
            rclpy.spin_once(node, timeout_sec=0.1)
            try:
                aux = [n for n, _ in node.get_service_names_and_types_by_node("_controller_aux", "/")]
            except Exception:  # not discovered yet
                aux = []
        assert "/controller/set_parameters" in aux and "/controller/describe_parameters" in aux
        own = [n for n, _ in node.get_service_names_and_types_by_node("controller", "/")]
        assert not any(n.endswith("parameters") or n.endswith("parameter_types") for n in own), own
        assert all(n.startswith("_") for n in node.get_node_names() if n.endswith("_aux"))  # hidden: ros2 node list
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_hostile_joint_states_are_refused_and_the_node_keeps_running(controller):
    """A negative stamp (rclpy's Time refuses it: it used to raise in the callback and end the
    node) and payloads that are not joint states at all (a raw subscription sees them)."""
    from sensor_msgs.msg import JointState

    from par4_msgs_py.wiring import JOINT_NAMES

    wait_for_node()
    rclpy.init()
    node = rclpy.create_node("hostile_states")
    js, cmd = TOPICS["joint_states"], TOPICS["torque_command"]
    pub = node.create_publisher(JointState, js.name, qos_profile(js.qos))
    got: list[Float64MultiArray] = []
    node.create_subscription(Float64MultiArray, cmd.name, got.append, qos_profile(cmd.qos))
    bad = JointState(name=list(JOINT_NAMES), position=[0.0] * 4, velocity=[0.0] * 4, effort=[0.0] * 4)
    bad.header.stamp.sec = -5
    try:
        deadline = time.monotonic() + WAIT
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        for _ in range(10):
            pub.publish(bad)
            pub.publish(b"\x00\x01\x00\x00\x07")  # cut
            pub.publish(b"\x00\x01\x00\x00" + bytes(40))  # zeros: stamp 0, then an empty frame id
            rclpy.spin_once(node, timeout_sec=0.02)
        got.clear()
        deadline = time.monotonic() + WAIT
        while len(got) < 20 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert controller.poll() is None, "the controller ended on a hostile joint state"
        assert len(got) >= 20 and all(np.allclose(m.data, 0.0) for m in got)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_the_control_loop_never_calls_a_service_itself():
    """The enable request asks the ROS graph and takes locks the auxiliary thread holds: the
    loop's tick only triggers the auxiliary thread (ask_enable), which calls the service."""
    import inspect

    from par4_control.nodes import controller_node

    tick = inspect.getsource(controller_node.ControllerNode.tick)
    assert "ask_enable(" in tick and "request_enable(" not in tick and "call_async" not in tick


def test_a_zero_torque_tick_that_overruns_its_period_is_a_deadline_miss():
    """A tick without a fresh state commands zero torque; when that command goes out late (a
    middleware write held it 290-330 ms at three real-time starts), the tick is counted and
    logged as late like any other (it used to return before the check)."""
    import threading
    import types

    from par4_control.nodes.controller_node import ControllerNode

    node = ControllerNode.__new__(ControllerNode)  # the tick's own state, no ROS node behind it
    warnings: list[str] = []
    node.__dict__.update(
        last_wall=None, periods=[], last_tick=-np.inf, _staged=None, _staged_lock=threading.Lock(),
        params={"state_timeout": 0.01, "reference_timeout": 0.0}, reference=None, state=None, active_ticks=0,
        counts={"stale_state": 0, "deadline_miss": 0}, ctrl=types.SimpleNamespace(hold=lambda: None),
        log_due=lambda key: True, sample_time=0.005, lockstep=False)
    node.get_logger = lambda: types.SimpleNamespace(warning=warnings.append)
    node.publish = lambda now, tau, detail: time.sleep(0.02)  # the zero command's write, held 20 ms
    node.tick(1.0)
    assert node.counts == {"stale_state": 1, "deadline_miss": 1}
    assert any(w.startswith("tick took") for w in warnings)


def test_a_reference_beyond_the_joint_limits_is_held_at_them_and_the_holding_torque_kept():
    """The tick's limit check and its record of what held each joint, on four floats: a q_d
    beyond a limit reaches the law at the limit with zero rate and acceleration (counted), one
    inside reaches it as it is; a joint whose effort reads 0 keeps the torque last known. (The
    Python tick; the compiled one gives its bytes: test_control_core.)"""
    import threading
    import types
    from collections import deque

    from par4_control.nodes.controller_node import ControllerNode

    seen = []
    q_min, q_max = np.array([-1.0, -1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0, 1.0])
    node = ControllerNode.__new__(ControllerNode)
    node.__dict__.update(
        last_wall=None, periods=deque(), last_tick=-np.inf, _staged=None, _staged_lock=threading.Lock(),
        params={"state_timeout": 1.0, "reference_timeout": 0.0, "auto_enable": False, "reentry_time": 0.5},
        ref_offset=0.0, active_ticks=0, _enable_future=None, _retry_enable=False, drive_enabled=True,
        _reenter=False, _ramp_at_start=False, reentry=None, q_min=q_min, q_max=q_max,
        _limits=list(zip(q_min.tolist(), q_max.tolist(), strict=True)), holding_tau=None, out=None, compiled=False,
        counts={"reference_clamped": 0, "deadline_miss": 0}, compute_us=deque(), compute_cpu_us=deque(),
        lockstep=True, sample_time=0.005, log_due=lambda key: False,
        ctrl=types.SimpleNamespace(update=lambda *a: seen.append(a) or types.SimpleNamespace(tau=np.zeros(4)),
                                   hold=lambda: None))
    node.publish = lambda now, tau, detail: None
    ones = np.ones(4)
    for t, q_d, effort in ((1.0, np.array([0.5, 0.2, -0.2, -2.0]), np.array([1.0, 2.0, 3.0, 4.0])),
                           (2.0, np.array([0.5, 1.5, -0.2, 0.3]), np.array([1.0, 2.0, 3.0, 4.0])),
                           (3.0, np.array([0.5, 0.9, -0.2, -0.9]), np.array([5.0, 0.0, 7.0, 0.0]))):
        node.reference = types.SimpleNamespace(start=0.0, end=10.0, sample=lambda _t, q_d=q_d: (q_d, ones, ones))
        node.state = (t, np.zeros(4), np.zeros(4), effort)
        node.tick(t)
    (q1, qd1, qdd1, *_), (q2, qd2, qdd2, *_), (q3, qd3, qdd3, *_) = seen
    assert q1.tolist() == [0.5, 0.2, -0.2, -1.0] and qd1.tolist() == qdd1.tolist() == [1.0, 1.0, 1.0, 0.0]
    assert q2.tolist() == [0.5, 1.0, -0.2, 0.3] and qd2.tolist() == qdd2.tolist() == [1.0, 0.0, 1.0, 1.0]
    assert q3.tolist() == [0.5, 0.9, -0.2, -0.9] and qd3.tolist() == qdd3.tolist() == [1.0] * 4
    assert node.counts["reference_clamped"] == 2
    assert node.holding_tau.tolist() == [5.0, 2.0, 7.0, 4.0]
