"""The recorder as a child process: every published sample is in the bag, readable by rosbags and by
mcap + mcap_ros2; SIGINT and SIGTERM close cleanly; after SIGKILL the flushed chunks are recoverable.

Waits have generous deadlines (they only bound a hang); nothing asserts on durations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from par4_msgs_py import wiring  # noqa: E402
from par4_msgs_py.convert import joint_state, pack, qos_profile  # noqa: E402
from par4_tools import bag  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
WAIT = 60.0  # s, upper bound on any wait (a hang fails instead of blocking CI)
N = 300  # samples per stream topic
METADATA = {"case": "1", "controller": "spd_tde", "scenario": "nominal", "gains": "kp=[1,2,3,4]"}
JS, CS, TC, FS = (wiring.TOPICS[k].name for k in ("joint_states", "controller_state", "torque_command",
                                                  "fault_state"))


def _node(domain_id: int | None = None):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    n = rclpy.create_node("recorder_test_pub", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(n)
    yield n
    ex.shutdown()
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def node():
    yield from _node()


def kill_domain(k: int = 0) -> int:
    """A private domain per SIGKILL test: a killed participant stays in discovery until its lease
    expires (~20 s with Fast DDS), and meanwhile reliable writers of the same topics keep waiting
    for its acknowledgements (and count it as a match); other tests must not meet it."""
    return 1 + (int(os.environ["ROS_DOMAIN_ID"]) + 49 + 17 * k) % 100


@pytest.fixture
def kill_node():
    yield from _node(kill_domain())


@pytest.fixture
def stream_kill_node():
    yield from _node(kill_domain(1))


def start_recorder(bag_path: Path, env: dict[str, str], *params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "par4_tools.recorder_node", "--ros-args", "-p", f"bag_path:={bag_path}",
           "-p", f"metadata:='{json.dumps(METADATA)}'", "-p", "flush_period:=0.1"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def stop(proc: subprocess.Popen, sig: int) -> tuple[int, str]:
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=WAIT)
    return proc.returncode, out


def publishers(node):
    return {key: node.create_publisher(
        type(msg_for(key, 0)), wiring.TOPICS[key].name, qos_profile(wiring.TOPICS[key].qos))
        for key in ("joint_states", "controller_state", "torque_command", "fault_state")}


def values(key: str, i: int) -> np.ndarray:
    layout = wiring.TOPICS[key].layout
    size = layout.size if layout else wiring.N_JOINTS
    return np.arange(size, dtype=float) * 0.001 + i


def msg_for(key: str, i: int):
    if key == "joint_states":
        sec, nanosec = divmod(i * 5_000_000, 1_000_000_000)  # tick i at 200 Hz
        v = values(key, i)
        return joint_state(Time(sec=sec, nanosec=nanosec), v, -v, 2 * v)
    return pack(wiring.TOPICS[key].layout, values(key, i))


def wait_matched(pubs, proc) -> None:
    deadline = time.monotonic() + WAIT
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "recorder never matched the publishers"
        time.sleep(0.05)


def wait_sidecar(path: Path, topic: str, n: int, proc) -> None:
    """Until the recorder's last flush counted n samples of `topic` (it has taken them)."""
    deadline = time.monotonic() + WAIT
    while True:
        assert proc.poll() is None and time.monotonic() < deadline
        try:
            if json.loads((path / bag.SIDECAR).read_text())["counts"].get(topic, 0) >= n:
                return
        except (OSError, ValueError):
            pass
        time.sleep(0.05)


def handshake(path: Path, proc, probes: dict[str, tuple]) -> None:
    """Publish one probe per writer and wait until the recorder has taken it.

    A writer that counts the recorder's subscription may still be unknown to the recorder's reader
    (discovery is not symmetric), and a volatile reader skips what it missed; after its probe is
    recorded, nothing that writer publishes can fall in that gap.
    """
    wait_matched({t: p for t, (p, _) in probes.items()}, proc)
    for pub, msg in probes.values():
        pub.publish(msg)
    for topic in probes:
        wait_sidecar(path, topic, 1, proc)


def publish_all(node, proc, path: Path, n: int = N) -> dict[str, int]:
    """A latched fault_state before matching (it must still arrive), a probe (index -1) per stream,
    then n samples per stream."""
    pubs = publishers(node)
    pubs["fault_state"].publish(msg_for("fault_state", 7))
    streams = ("joint_states", "controller_state", "torque_command")
    handshake(path, proc, {wiring.TOPICS[k].name: (pubs[k], msg_for(k, -1)) for k in streams})
    wait_matched(pubs, proc)
    for i in range(n):
        for key in ("joint_states", "controller_state", "torque_command"):
            pubs[key].publish(msg_for(key, i))
    for p in pubs.values():
        assert p.wait_for_all_acked(Duration(seconds=WAIT))
    return {JS: n + 1, CS: n + 1, TC: n + 1, FS: 1}


def check_decoded(topic: str, i: int, msg) -> None:
    """A decoded message (rosbags or mcap_ros2 object) equals what was published as sample i."""
    key = {t.name: k for k, t in wiring.TOPICS.items()}[topic]
    if topic == JS:
        assert list(msg.name) == list(wiring.JOINT_NAMES)
        np.testing.assert_array_equal(np.asarray(msg.position), values(key, i))
        np.testing.assert_array_equal(np.asarray(msg.velocity), -values(key, i))
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == i * 5_000_000
    else:
        np.testing.assert_array_equal(np.asarray(msg.data), values(key, i))
        layout = wiring.TOPICS[key].layout
        assert [(d.label, d.size) for d in msg.layout.dim] == list(layout.dims)


def index_of(topic: str, msg) -> int:
    data = msg.position if topic == JS else msg.data
    return int(round(float(data[0])))


def test_sigint_records_everything_readable_by_rosbags_and_mcap(node, ros_env, tmp_path):
    path = tmp_path / "run"
    proc = start_recorder(path, ros_env)
    sent = publish_all(node, proc, path)
    rc, out = stop(proc, signal.SIGINT)
    assert rc == 0, out
    assert "bag closed" in out

    info = bag.read_info(path)
    assert info.storage == "mcap" and info.version == 9
    for key, value in METADATA.items():
        assert info.custom_data[key] == value
    assert info.custom_data["git_revision"]
    counts = json.loads(info.custom_data["par4.message_counts"])
    sidecar = json.loads((path / bag.SIDECAR).read_text())
    assert sidecar["closed"] is True
    for topic, n in sent.items():
        assert counts[topic] == n and sidecar["counts"][topic] == n and info.topics[topic].count == n
    assert set(info.topics) == {wiring.TOPICS[k].name for k in wiring.RECORDED}
    assert info.topics[FS].qos.transient_local and not info.topics[JS].qos.transient_local

    # rosbags: every sample, in order per topic, decodes to what was sent; payloads are canonical.
    seen: dict[str, list[int]] = {t: [] for t in sent}
    for m in bag.iter_raw(path, list(sent)):
        assert bag.canonical(m.data, m.msgtype) == m.data
        decoded = bag.deserialize(m.data, m.msgtype)
        i = index_of(m.topic, decoded)
        check_decoded(m.topic, i, decoded)
        seen[m.topic].append(i)
    every = [-1, *range(N)]  # the probe, then the samples
    assert seen == {JS: every, CS: every, TC: every, FS: [7]}

    # mcap + mcap_ros2: the schemas are in the file, the same samples decode.
    mcap_counts: Counter[str] = Counter()
    with bag.mcap_file(path).open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages(topics=list(sent)):
            assert schema is not None and schema.encoding == "ros2msg" and schema.data
            check_decoded(channel.topic, index_of(channel.topic, decoded), decoded)
            mcap_counts[channel.topic] += 1
            if channel.topic == FS:
                assert "transient_local" in channel.metadata["offered_qos_profiles"]
        assert reader.get_summary().statistics.message_count == sum(c.count for c in info.topics.values())
    assert dict(mcap_counts) == sent


def test_sigterm_closes_cleanly(node, ros_env, tmp_path):
    path = tmp_path / "run"
    proc = start_recorder(path, ros_env)
    sent = publish_all(node, proc, path, n=50)
    rc, out = stop(proc, signal.SIGTERM)
    assert rc == 0, out
    info = bag.read_info(path)
    assert {t: info.topics[t].count for t in sent} == sent
    assert sum(1 for _ in bag.iter_raw(path, list(sent))) == sum(sent.values())


def test_sigkill_leaves_flushed_chunks_recoverable(kill_node, ros_env, tmp_path):
    path = tmp_path / "run"
    env = dict(ros_env, ROS_DOMAIN_ID=str(kill_domain()))
    proc = start_recorder(path, env, "flush_period:=0.2", "chunk_kib:=8")
    sent = publish_all(kill_node, proc, path, n=400)
    # The sidecar is rewritten after each flush: once it counts everything, it is all on disk.
    deadline = time.monotonic() + WAIT
    flushed: dict[str, int] = {}
    while sum(flushed.values()) < sum(sent.values()):
        assert time.monotonic() < deadline, "recorder never flushed"
        time.sleep(0.1)
        try:
            flushed = json.loads((path / bag.SIDECAR).read_text())["counts"]
        except (OSError, ValueError):
            pass
    proc.kill()
    proc.communicate(timeout=WAIT)
    assert not (path / "metadata.yaml").exists()  # a killed rosbag2 recording has no metadata

    recovered: Counter[str] = Counter()
    for m in bag.recover(path):
        decoded = bag.deserialize(m.data, m.msgtype)
        if m.topic in sent:
            check_decoded(m.topic, index_of(m.topic, decoded), decoded)
        recovered[m.topic] += 1
    assert sum(recovered.values()) > 0
    for topic, n in flushed.items():
        assert recovered[topic] >= n  # everything counted at the last flush is on disk

    fixed = tmp_path / "fixed"
    assert bag.reindex(path, fixed) == sum(recovered.values())
    info = bag.read_info(fixed)
    assert info.custom_data["case"] == METADATA["case"]
    assert sum(1 for _ in bag.iter_raw(fixed)) == sum(recovered.values())


def test_unknown_message_type_fails_clearly(tmp_path):
    w = bag.BagWriter(tmp_path / "b")
    with pytest.raises(bag.BagError, match="par4_msgs/msg/Nope.*not in the rosbags ROS2_JAZZY typestore"):
        w.add_topic("/x", "par4_msgs/msg/Nope", wiring.STREAM)
    w.close()


def test_serialize_message_output_is_not_what_rosbags_reads():
    """The fact bag.py documents: rclpy's serialize_message can end in padding rosbags refuses."""
    from rclpy.serialization import serialize_message

    msg = JointState(name=list(wiring.JOINT_NAMES), position=[0.1, 0.2, 0.3, 0.4])  # no velocity/effort
    with pytest.raises(Exception, match="size mismatch"):
        bag.deserialize(serialize_message(msg), "sensor_msgs/msg/JointState")
    store = bag.typestore()
    ok = store.types["sensor_msgs/msg/JointState"](
        header=store.types["std_msgs/msg/Header"](
            stamp=store.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
        name=list(wiring.JOINT_NAMES), position=np.array([0.1, 0.2, 0.3, 0.4]),
        velocity=np.zeros(0), effort=np.zeros(0))
    assert list(bag.deserialize(bag.serialize(ok, "sensor_msgs/msg/JointState"),
                                "sensor_msgs/msg/JointState").name) == list(wiring.JOINT_NAMES)


def test_sim_time_keeps_samples_from_before_clock_starts(node, ros_env, tmp_path):
    from rosgraph_msgs.msg import Clock

    path = tmp_path / "sim"
    proc = start_recorder(path, ros_env, "use_sim_time:=true")
    # Commands name no sim time of their own (wiring Topic.sim_time "clock"): the clock's rule applies.
    js = node.create_publisher(Float64MultiArray, TC, qos_profile(wiring.STREAM))
    clock = node.create_publisher(Clock, wiring.TOPICS["clock"].name, qos_profile(wiring.CLOCK))
    handshake(path, proc, {TC: (js, msg_for("torque_command", -1))})
    for i in range(3):  # no /clock yet
        js.publish(msg_for("torque_command", i))
    wait_sidecar(path, TC, 4, proc)
    # The first /clock, 5 s; recorded (taken) before the next samples are published.
    handshake(path, proc, {wiring.TOPICS["clock"].name: (clock, Clock(clock=Time(sec=5, nanosec=0)))})
    for i in range(3, 6):
        js.publish(msg_for("torque_command", i))
    assert js.wait_for_all_acked(Duration(seconds=WAIT))
    rc, out = stop(proc, signal.SIGINT)
    assert rc == 0, out
    logged = [(index_of(m.topic, bag.deserialize(m.data, m.msgtype)), m.log_time_ns)
              for m in bag.iter_raw(path, [TC])]
    assert sorted(logged) == [(-1, 0), (0, 0), (1, 0), (2, 0), (3, 5 * 10**9), (4, 5 * 10**9), (5, 5 * 10**9)]
    assert "/clock" in bag.read_info(path).custom_data["par4.log_time"]


def test_identical_runs_give_identical_payloads(node, ros_env, tmp_path):
    """Fast DDS hands over stale bytes in CDR padding once its payload pool recycles (more samples
    than the writer's depth, strings of varying length); the recorder re-encodes, so two identical
    runs store identical payload bytes (without re-encoding these runs differ)."""
    def one_run(path: Path) -> list[bytes]:
        proc = start_recorder(path, ros_env)
        pub = node.create_publisher(JointState, JS, qos_profile(wiring.STREAM))
        handshake(path, proc, {JS: (pub, msg_for("joint_states", -1))})
        for i in range(n):
            msg = msg_for("joint_states", i)
            msg.header.frame_id = "f" * (i % 7)
            msg.name = [n + "x" * ((i + k) % 5) for k, n in enumerate(wiring.JOINT_NAMES)]
            pub.publish(msg)
        assert pub.wait_for_all_acked(Duration(seconds=WAIT))
        rc, out = stop(proc, signal.SIGINT)
        assert rc == 0, out
        node.destroy_publisher(pub)
        return [m.data for m in bag.iter_raw(path, [JS])]

    n = wiring.STREAM.depth + 300
    first, second = one_run(tmp_path / "a"), one_run(tmp_path / "b")
    assert len(first) == n + 1 and first == second


# --- times kept per message (issue 14): the recorder in this process, sweeps under the test's control


@pytest.fixture
def ctx_recorder(tmp_path):
    """(publishing node, make_recorder) in one private context; the recorder sweeps only when told."""
    from rclpy.parameter import Parameter

    from par4_tools.recorder_node import Recorder

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    pub_node = rclpy.create_node("times_test_pub", context=ctx)
    made = []

    def make(path: Path, sim: bool):
        rec = Recorder(context=ctx, parameter_overrides=[
            Parameter("bag_path", value=str(path)), Parameter("use_sim_time", value=sim)])
        made.append(rec)
        return rec

    yield pub_node, make
    for rec in made:
        rec.destroy_node()
    pub_node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def sweep_until(rec, n: int) -> None:
    deadline = time.monotonic() + WAIT
    while rec.total < n:
        assert time.monotonic() < deadline, f"recorder took {rec.total} of {n}"
        rec.sweep()
        time.sleep(0.01)


def wait_known(rec, topic: str) -> None:
    """Until the recorder's reader knows the writer (then nothing published afterwards is missed)."""
    deadline = time.monotonic() + WAIT
    while rec._subs[topic].get_publisher_count() == 0:
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_real_time_log_time_is_reception_and_publish_time_is_sending(ctx_recorder, tmp_path):
    """Two samples a second apart, taken in one sweep after both were sent: each keeps its own send
    time (bracketed by the publish call) and a log time from before the second was even sent (the
    take-time stamping this replaced gave both the same log time, after both)."""
    pub_node, make = ctx_recorder
    path = tmp_path / "rt"
    rec = make(path, sim=False)
    pub = pub_node.create_publisher(JointState, JS, qos_profile(wiring.STREAM))
    wait_known(rec, JS)
    brackets = []
    for i in range(2):
        before = time.time_ns()
        pub.publish(msg_for("joint_states", i))
        brackets.append((before, time.time_ns()))
        if i == 0:
            time.sleep(1.0)
    sweep_until(rec, 2)
    rec.close()
    a, b = bag.iter_raw(path, [JS])
    for m, (before, after) in zip((a, b), brackets, strict=True):
        assert before <= m.publish_time_ns <= after  # the source timestamp: set inside publish()
        assert m.log_time_ns >= m.publish_time_ns  # received after it was sent (one host clock)
    assert a.log_time_ns < brackets[1][0]  # received before the second sample was sent
    assert a.sequence >= 1 and b.sequence == a.sequence + 1  # the publisher's sequence numbers
    custom = bag.read_info(path).custom_data
    assert custom["par4.log_time"] == "received_timestamp" and custom["par4.publish_time"] == "source_timestamp"
    # Both readers see it: mcap's reader returns the publish time; rosbags' opens the bag (it returns
    # only log times: its API has no publish time).
    with bag.mcap_file(path).open("rb") as f:
        pubs = [m.publish_time for _, _, m in make_reader(f).iter_messages(topics=[JS])]
    assert pubs == [a.publish_time_ns, b.publish_time_ns]
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        assert [t for _, t, _ in reader.messages(connections=[
            c for c in reader.connections if c.topic == JS])] == [a.log_time_ns, b.log_time_ns]


def test_sim_time_log_time_is_the_clock_received_before_each_sample(ctx_recorder, tmp_path):
    """clock 5 s, command a, clock 6 s, command b, all taken in one sweep: a is logged at 5 s and b
    at 6 s (take order would stamp both with the clock taken last); publish time = log time, so no
    wall time enters a lockstep bag. (Commands carry no stamp: the clock's rule applies to them.)"""
    from rosgraph_msgs.msg import Clock

    pub_node, make = ctx_recorder
    path = tmp_path / "sim"
    rec = make(path, sim=True)
    js = pub_node.create_publisher(Float64MultiArray, TC, qos_profile(wiring.STREAM))
    clock = pub_node.create_publisher(Clock, wiring.TOPICS["clock"].name, qos_profile(wiring.CLOCK))
    wait_known(rec, TC)
    wait_known(rec, wiring.TOPICS["clock"].name)
    for sec, i in ((5, 0), (6, 1)):
        clock.publish(Clock(clock=Time(sec=sec, nanosec=0)))
        time.sleep(0.01)  # distinct receive timestamps
        js.publish(msg_for("torque_command", i))
        time.sleep(0.01)
    sweep_until(rec, 4)
    rec.close()
    got = {(m.topic, m.log_time_ns, m.publish_time_ns) for m in bag.iter_raw(path)}
    assert got == {(wiring.TOPICS["clock"].name, 5 * 10**9, 5 * 10**9), (TC, 5 * 10**9, 5 * 10**9),
                   (wiring.TOPICS["clock"].name, 6 * 10**9, 6 * 10**9), (TC, 6 * 10**9, 6 * 10**9)}
    assert bag.read_info(path).custom_data["par4.publish_time"] == "log_time"


def test_on_sim_time_the_recorder_reads_clock_once_and_its_clock_follows_what_it_records(ctx_recorder, tmp_path):
    """Its TimeSource's own /clock reader made every tick received, queued and taken twice in
    the recorder's process: the recorder has one /clock subscription, the recording one, and its
    node clock is set from the samples it takes."""
    from rosgraph_msgs.msg import Clock

    pub_node, make = ctx_recorder
    rec = make(tmp_path / "sim", sim=True)
    name = wiring.TOPICS["clock"].name
    assert [s.topic_name for s in rec.subscriptions].count(name) == 1
    clock = pub_node.create_publisher(Clock, name, qos_profile(wiring.CLOCK))
    wait_known(rec, name)
    clock.publish(Clock(clock=Time(sec=7, nanosec=250)))
    sweep_until(rec, 1)
    assert rec.get_clock().now().nanoseconds == 7 * 10**9 + 250
    rec.close()


def test_sim_time_of_a_stamped_message_is_its_own_stamp(ctx_recorder, tmp_path):
    """A joint state names its tick (header.stamp): logged there whatever /clock was sent around it."""
    from rosgraph_msgs.msg import Clock

    pub_node, make = ctx_recorder
    path = tmp_path / "stamped"
    rec = make(path, sim=True)
    js = pub_node.create_publisher(JointState, JS, qos_profile(wiring.STREAM))
    clock = pub_node.create_publisher(Clock, wiring.TOPICS["clock"].name, qos_profile(wiring.CLOCK))
    wait_known(rec, JS)
    wait_known(rec, wiring.TOPICS["clock"].name)
    clock.publish(Clock(clock=Time(sec=9, nanosec=0)))
    time.sleep(0.01)
    js.publish(msg_for("joint_states", 3))  # stamped tick 3 = 15 ms
    sweep_until(rec, 2)
    rec.close()
    got = {(m.topic, m.log_time_ns) for m in bag.iter_raw(path)}
    assert (JS, 15_000_000) in got and (wiring.TOPICS["clock"].name, 9 * 10**9) in got


def test_sigkill_while_streaming_then_repair(stream_kill_node, ros_env, tmp_path):
    """SIGKILL in the middle of a stream (a chunk is being filled, maybe being written): after
    `repair` both readers open the bag, its counts are what was recovered, every flushed sample is
    there, and what is there is exactly a prefix of what was sent: nothing invented or reordered."""
    import threading

    from par4_tools import bag_tool

    path = tmp_path / "run"
    env = dict(ros_env, ROS_DOMAIN_ID=str(kill_domain(1)))
    proc = start_recorder(path, env, "flush_period:=0.05", "chunk_kib:=4")
    pub = publishers(stream_kill_node)["joint_states"]
    handshake(path, proc, {JS: (pub, msg_for("joint_states", -1))})
    sent = [0]
    streaming = threading.Event()
    streaming.set()

    def stream() -> None:
        while streaming.is_set():
            pub.publish(msg_for("joint_states", sent[0]))
            sent[0] += 1
            time.sleep(0.001)

    worker = threading.Thread(target=stream, daemon=True)
    worker.start()
    try:
        wait_sidecar(path, JS, 500, proc)  # well into the stream, several chunks flushed
        flushed = json.loads((path / bag.SIDECAR).read_text())["counts"][JS]
        proc.kill()  # while the stream goes on
        proc.communicate(timeout=WAIT)
    finally:
        streaming.clear()
        worker.join(timeout=WAIT)
    assert bag.needs_repair(path)
    recovered = [index_of(JS, bag.deserialize(m.data, m.msgtype)) for m in bag.recover(path) if m.topic == JS]

    result = bag_tool.repair(path)
    assert result.repaired and bag.needs_repair(path) is None
    info = bag.read_info(path)
    assert info.topics[JS].count == len(recovered) == result.messages - sum(
        1 for m in bag.iter_raw(path) if m.topic != JS)
    assert json.loads(info.custom_data["par4.message_counts"])[JS] == len(recovered)
    assert info.custom_data["case"] == METADATA["case"]  # from the sidecar
    # mcap's seeking reader: summary and every message, with send times and sequences.
    with bag.mcap_file(path).open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().statistics.message_count == result.messages
        seen = []
        for _, _channel, message, decoded in reader.iter_decoded_messages(topics=[JS]):
            check_decoded(JS, index_of(JS, decoded), decoded)
            assert message.publish_time <= message.log_time and message.sequence > 0
            seen.append(index_of(JS, decoded))
    # rosbags: the same messages.
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        ros = [index_of(JS, reader.deserialize(d, c.msgtype)) for c, _, d in reader.messages(
            connections=[c for c in reader.connections if c.topic == JS])]
    assert seen == ros == recovered
    assert recovered == list(range(-1, len(recovered) - 1))  # the probe, then 0, 1, ... : a prefix
    assert flushed <= len(recovered) < sent[0] + 1  # all that was flushed; not all that was sent


def clock_cdr(sec: int) -> bytes:
    T = bag.typestore().types
    return bag.serialize(T["rosgraph_msgs/msg/Clock"](clock=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0)),
                         "rosgraph_msgs/msg/Clock")


def command_cdr() -> bytes:
    T = bag.typestore().types
    return bag.serialize(T["std_msgs/msg/Float64MultiArray"](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.zeros(4)),
        "std_msgs/msg/Float64MultiArray")


def message_info(sent: int, received: int, seq: int) -> dict:
    return {"source_timestamp": sent, "received_timestamp": received, "publication_sequence_number": seq}


def test_sim_time_is_looked_up_by_send_time_not_by_arrival(ctx_recorder, tmp_path):
    """The lockstep race, replayed with the message info it comes with: the command for tick 5 s
    is sent before the plant sends clock 6 s (the plant waits for it), but reaches the recorder
    after that clock. It belongs to tick 5 s in every run, whatever the delivery order."""
    from par4_tools.recorder_node import CLOCK_TOPIC

    _, make = ctx_recorder
    path = tmp_path / "race"
    rec = make(path, sim=True)
    clock, command, info = clock_cdr, command_cdr(), message_info
    rec.sweep(pending=[
        (TC, command, info(sent=150, received=300, seq=1)),  # sent in tick 5 s, arrives after clock 6 s
        (CLOCK_TOPIC, clock(5), info(sent=100, received=101, seq=1)),
        (CLOCK_TOPIC, clock(6), info(sent=200, received=201, seq=2)),
    ])
    rec.close()
    logged = {(m.topic, m.sequence): m.log_time_ns for m in bag.iter_raw(path)}
    assert logged == {(CLOCK_TOPIC, 1): 5 * 10**9, (CLOCK_TOPIC, 2): 6 * 10**9, (TC, 1): 5 * 10**9}


def test_a_command_received_before_the_clock_it_follows_gets_that_clocks_tick(ctx_recorder, tmp_path):
    """Split across hosts the command crosses the link and the /clock does not, so a recorder can
    receive the command for tick 6 s before clock 6 s; it is held until a later /clock arrives and
    logged at 6 s, as on one host (issue 13)."""
    from par4_tools.recorder_node import CLOCK_TOPIC

    _, make = ctx_recorder
    path = tmp_path / "early"
    rec = make(path, sim=True)
    command = command_cdr()
    rec.sweep(pending=[(CLOCK_TOPIC, clock_cdr(5), message_info(100, 101, 1)),
                       (TC, command, message_info(250, 260, 1)),  # answers tick 6 s: sent after clock 6 s
                       (CLOCK_TOPIC, clock_cdr(6), message_info(200, 270, 2))])  # ... which arrives after it
    rec.sweep(pending=[(CLOCK_TOPIC, clock_cdr(7), message_info(300, 301, 3))])
    rec.sweep(pending=[(TC, command, message_info(350, 360, 2))])  # no later clock: out at the close
    rec.close()
    logged = {(m.topic, m.sequence): m.log_time_ns for m in bag.iter_raw(path)}
    assert logged[(TC, 1)] == 6 * 10**9 and logged[(TC, 2)] == 7 * 10**9
    assert [logged[(CLOCK_TOPIC, i)] for i in (1, 2, 3)] == [5 * 10**9, 6 * 10**9, 7 * 10**9]


def test_a_command_waits_for_a_clock_repaired_late(ctx_recorder, tmp_path):
    """A lost /clock datagram is repaired after its writer's next heartbeat (100 ms), and the
    reliable reader delivers no later /clock before it: the command for tick 6 s, sent after clock
    6 s, waits through sweeps (poll periods) for clock 6 s and the one after, and is logged at 6 s,
    not at the 5 s in hand when it came (test_cells once logged one a tick early so)."""
    from par4_tools.recorder_node import CLOCK_TOPIC

    _, make = ctx_recorder
    path = tmp_path / "repaired"
    rec = make(path, sim=True)
    rec.sweep(pending=[(CLOCK_TOPIC, clock_cdr(5), message_info(100, 101, 1))])
    rec.sweep(pending=[(TC, command_cdr(), message_info(250, 260, 1))])  # clock 6 s (sent at 200) was lost
    rec.sweep()  # poll periods go by: the repair is on its way
    rec.sweep()
    rec.sweep(pending=[(CLOCK_TOPIC, clock_cdr(6), message_info(200, 400, 2)),  # repaired
                       (CLOCK_TOPIC, clock_cdr(7), message_info(300, 401, 3))])
    rec.close()
    logged = {(m.topic, m.sequence): m.log_time_ns for m in bag.iter_raw(path)}
    assert logged[(TC, 1)] == 6 * 10**9


def test_a_sample_no_clock_releases_waits_the_hold_limit_at_most(ctx_recorder, tmp_path, monkeypatch):
    """With no /clock coming (a stalled plant), a held sample is written with the clock in hand
    once it has waited HOLD_LIMIT, not kept to the bag's close."""
    from par4_tools import recorder_node
    from par4_tools.recorder_node import CLOCK_TOPIC

    monkeypatch.setattr(recorder_node, "HOLD_LIMIT", 3600.0)
    _, make = ctx_recorder
    path = tmp_path / "stalled"
    rec = make(path, sim=True)
    rec.sweep(pending=[(CLOCK_TOPIC, clock_cdr(5), message_info(100, 101, 1)),
                       (TC, command_cdr(), message_info(150, 160, 1))])
    rec.sweep()
    assert rec._held  # sent after the last clock in hand: waits for a later one, within the limit
    monkeypatch.setattr(recorder_node, "HOLD_LIMIT", 0.0)  # ... which has now passed
    rec.sweep()
    assert not rec._held
    rec.close()
    logged = {(m.topic, m.sequence): m.log_time_ns for m in bag.iter_raw(path)}
    assert logged[(TC, 1)] == 5 * 10**9
