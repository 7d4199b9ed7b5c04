"""Record -> play -> subscribe: `par4 play` republishes the recorded bytes, in order, with the recorded
QoS (the latched topic reaches a late subscriber). Deadlines only bound hangs; no timing asserted."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from par4_msgs_py import wiring  # noqa: E402
from par4_msgs_py.convert import joint_state, msg_class, pack, qos_profile  # noqa: E402
from par4_tools import bag  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
WAIT = 60.0
N = 100
KEYS = ("joint_states", "controller_state", "fault_state")
NAMES = [wiring.TOPICS[k].name for k in KEYS]


@pytest.fixture
def ros():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("play_test", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    yield node, ex
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def spin_until(ex, cond, proc=None) -> None:
    deadline = time.monotonic() + WAIT
    while not cond():
        assert proc is None or proc.poll() is None or cond(), "child exited early"
        assert time.monotonic() < deadline, "timed out"
        ex.spin_once(timeout_sec=0.05)


def recorded_counts(path: Path, keys) -> bool:
    """Whether the recorder's last flush counted a sample on each of `keys`."""
    try:
        counts = json.loads((path / bag.SIDECAR).read_text())["counts"]
    except (OSError, ValueError):
        return False
    return all(counts.get(wiring.TOPICS[k].name, 0) > 0 for k in keys)


def record(node, ex, path: Path, env) -> None:
    """The recorder child records N joint states + controller states and one latched fault state."""
    proc = subprocess.Popen([sys.executable, "-m", "par4_tools.recorder_node", "--ros-args",
                             "-p", f"bag_path:={path}", "-p", "flush_period:=0.1"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pubs = {k: node.create_publisher(msg_class(wiring.TOPICS[k]), wiring.TOPICS[k].name,
                                     qos_profile(wiring.TOPICS[k].qos)) for k in KEYS}
    try:
        spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), proc)
        fault = np.arange(len(wiring.FAULT_FIELDS), dtype=float)
        pubs["fault_state"].publish(pack(wiring.FAULT_LAYOUT, fault))
        # Handshake: once the recorder has taken a probe from a writer, its reader knows that writer
        # (discovery is not symmetric: a writer can count a reader that does not know it yet).
        pubs["joint_states"].publish(joint_state(Time(sec=0, nanosec=0), [-1.0] * 4, [0.0] * 4, [0.0] * 4))
        pubs["controller_state"].publish(pack(wiring.CONTROLLER_STATE_LAYOUT, np.full(40, -1.0)))
        spin_until(ex, lambda: recorded_counts(path, ("joint_states", "controller_state")), proc)
        for i in range(N):
            q = np.full(wiring.N_JOINTS, 0.01 * i)
            pubs["joint_states"].publish(joint_state(Time(sec=0, nanosec=5_000_000 * i), q, -q, 2 * q))
            pubs["controller_state"].publish(pack(wiring.CONTROLLER_STATE_LAYOUT, np.full(40, float(i))))
            time.sleep(0.002)  # a spread of log times for the player to reproduce
        for p in pubs.values():
            assert p.wait_for_all_acked(Duration(seconds=WAIT))
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=WAIT)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in pubs.values():
            node.destroy_publisher(p)


def test_play_republishes_recorded_bytes_in_order(ros, ros_env, tmp_path):
    node, ex = ros
    path = tmp_path / "run"
    record(node, ex, path, ros_env)
    recorded = {t: [m.data for m in bag.iter_raw(path, [t])] for t in NAMES}
    assert [len(recorded[t]) for t in NAMES] == [N + 1, N + 1, 1]  # with the probes

    got: dict[str, list[bytes]] = {t: [] for t in NAMES}
    clocks: list[int] = []
    for k in KEYS:
        t = wiring.TOPICS[k]
        qos = QoSProfile(depth=1000, reliability=qos_profile(t.qos).reliability,
                         durability=qos_profile(t.qos).durability)
        node.create_subscription(msg_class(t), t.name, got[t.name].append, qos, raw=True)
    node.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
                             QoSProfile(depth=1000))
    cmd = [sys.executable, "-m", "par4_tools.play", str(path), "--rate", "2", "--clock",
           "--topics", *NAMES, "--wait-for-subscribers", str(WAIT), "--delay", "1.0"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        spin_until(ex, lambda: proc.poll() is not None)
        out = proc.communicate(timeout=WAIT)[0]
        assert proc.returncode == 0, out
        spin_until(ex, lambda: all(len(got[t]) >= len(recorded[t]) for t in NAMES))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert got == recorded  # same bytes, same order, per topic
    assert clocks and clocks == sorted(clocks)  # a monotonic /clock from the bag's log times
    log_times = [m.log_time_ns for m in bag.iter_raw(path, NAMES)]
    assert min(log_times) <= clocks[0] and clocks[-1] == max(log_times)


def test_play_stops_on_sigint(ros, ros_env, tmp_path):
    node, ex = ros
    path = tmp_path / "long"
    with bag.BagWriter(path) as w:
        t = wiring.TOPICS["controller_state"]
        w.add_topic(t.name, t.type, t.qos)
        store = bag.typestore()
        msg = store.types["std_msgs/msg/Float64MultiArray"](
            layout=store.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.zeros(40))
        for i in range(100):
            w.write_message(t.name, i * 10**9, msg)  # 100 s of bag
    proc = subprocess.Popen([sys.executable, "-m", "par4_tools.play", str(path)], cwd=REPO, env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # Its publisher exists once its signal handlers do; then it is mid-way through 100 s of bag.
    spin_until(ex, lambda: node.count_publishers(t.name) > 0, proc)
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=WAIT)[0]
    assert proc.returncode == 0, out


# --- a replay cannot drive a live cell by accident (issue 8, item 4) -----------------------------

CMD, JS = wiring.TOPICS["torque_command"].name, wiring.TOPICS["joint_states"].name
M = 20  # messages per topic in the synthetic bag


def command_bag(path: Path) -> Path:
    """M joint states and M torque commands, 10 ms apart: what a recorded run replays."""
    store = bag.typestore()
    T = store.types
    with bag.BagWriter(path) as w:
        for key in ("joint_states", "torque_command"):
            w.add_topic(wiring.TOPICS[key].name, wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        for i in range(M):
            w.write_message(CMD, i * 10**7, T["std_msgs/msg/Float64MultiArray"](
                layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.full(4, 50.0 + i)))
            w.write_message(JS, i * 10**7, T["sensor_msgs/msg/JointState"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=i), frame_id=""),
                name=list(wiring.JOINT_NAMES), position=np.full(4, 0.05), velocity=np.zeros(4), effort=np.zeros(4)))
    return path


def play(path: Path, env, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "par4_tools.play", str(path), *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=3 * WAIT)


def listen(node, topic: str, key: str) -> list[bytes]:
    got: list[bytes] = []
    t = wiring.TOPICS[key]
    node.create_subscription(msg_class(t), topic, got.append, qos_profile(t.qos), raw=True)
    return got


@contextmanager
def spinning(ex):
    """Spin the test's executor in a thread (its subscriptions receive) while a child plays."""
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    worker = threading.Thread(target=spin, daemon=True)
    worker.start()
    try:
        yield
    finally:
        stop.set()
        worker.join(timeout=WAIT)


def wait_for(cond) -> None:
    deadline = time.monotonic() + WAIT
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.05)


def test_play_refuses_when_a_drive_bridge_listens_unless_allowed(ros, ros_env, tmp_path):
    node, ex = ros
    path = command_bag(tmp_path / "run")
    bridge = listen(node, CMD, "torque_command")  # a drive bridge: a plain subscriber on the command topic
    with spinning(ex):
        refused = play(path, ros_env, "--discovery-wait", str(WAIT))
        assert refused.returncode == 3, refused.stderr
        assert "refusing to play" in refused.stderr
        assert f"{CMD} is subscribed by /play_test" in refused.stderr and "--prefix" in refused.stderr
        assert bridge == []
        allowed = play(path, ros_env, "--allow-live", "--wait-for-subscribers", str(WAIT), "--delay", "1.0",
                       "--topics", CMD)
        assert allowed.returncode == 0, allowed.stderr
        wait_for(lambda: len(bridge) >= M)
    assert len(bridge) == M  # --allow-live: it does reach the live name


def test_play_refuses_when_another_node_publishes_a_topic_it_would_play(ros, ros_env, tmp_path):
    node, _ = ros
    path = command_bag(tmp_path / "run")
    t = wiring.TOPICS["joint_states"]
    node.create_publisher(msg_class(t), JS, qos_profile(t.qos))  # a live plant
    refused = play(path, ros_env, "--topics", JS, "--discovery-wait", str(WAIT))
    assert refused.returncode == 3, refused.stderr
    assert f"{JS} is published by /play_test" in refused.stderr


def test_play_under_a_prefix_never_reaches_the_live_names(ros, ros_env, tmp_path):
    node, ex = ros
    path = command_bag(tmp_path / "run")
    bridge = listen(node, CMD, "torque_command")
    t = wiring.TOPICS["joint_states"]
    node.create_publisher(msg_class(t), JS, qos_profile(t.qos))  # a live plant as well
    replayed = {CMD: listen(node, "/replay" + CMD, "torque_command"), JS: listen(node, "/replay" + JS, "joint_states")}
    with spinning(ex):
        done = play(path, ros_env, "--prefix", "/replay", "--wait-for-subscribers", str(WAIT), "--delay", "1.0")
        assert done.returncode == 0, done.stderr
        wait_for(lambda: all(len(v) >= M for v in replayed.values()))
    assert [len(v) for v in replayed.values()] == [M, M]
    assert bridge == []  # nothing on the live command topic
    assert replayed[CMD] == [m.data for m in bag.iter_raw(path, [CMD])]
