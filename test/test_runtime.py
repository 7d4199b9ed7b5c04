"""runtime.run_node: an actuator node (one with safe_stop) commands torque off on every way out."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from nodeproc import stop_node
from rclpy.node import Node

from par4_msgs_py import runtime


@pytest.fixture(autouse=True)
def _environ_kept():
    """run_node (called here in-process) sets this process's middleware environment: restored."""
    import os

    saved = dict(os.environ)
    yield
    os.environ.clear()
    os.environ.update(saved)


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


class Bridge(Node):
    """An actuator node whose torque off is a publication: it needs the context alive."""

    stops: list[str] = []

    def __init__(self) -> None:
        super().__init__("bridge")
        from std_msgs.msg import Bool

        self.Bool, self.pub = Bool, self.create_publisher(Bool, "drive_enabled", 1)

    def safe_stop(self, why: str) -> None:
        self.pub.publish(self.Bool(data=False))  # RCLError once the context is shut down
        Bridge.stops.append(why)


class Finishing(Node):
    """A node that ends its process from a callback, as the trajectory generator does."""

    def __init__(self) -> None:
        super().__init__("finishing")
        self.exit_code = 0
        self.create_timer(0.01, self.finish)

    def finish(self) -> None:
        self.exit_code = 4
        assert runtime.end_spin("path done")


def test_a_node_that_ends_a_composed_process_lets_the_others_stop_torque_off_first():
    """end_spin ends run_nodes as a SIGINT would: the bridge composed with the node publishes its
    torque off on a live context (rclpy.try_shutdown from the callback took it away first), and
    the process exits with the ending node's status. Outside a spin end_spin says so."""
    Bridge.stops.clear()
    assert runtime.run_nodes([Bridge, Finishing], ["composed"]) == 4
    assert Bridge.stops == ["path done"]
    assert runtime.end_spin("nobody spins") is False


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


def test_message_info_callbacks_run_under_the_events_executor():
    """The source guards read each sample's message info; made for it (runtime.subscription), their
    callbacks get (msg, info) under rclpy's EventsExecutor too, so the loop nodes run on it. An info
    callback that is not made for it keeps the classic executor."""
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from par4_msgs_py.wiring import TOPICS

    rclpy.init()
    try:
        node = rclpy.create_node("info_probe")
        got: list[tuple[object, dict]] = []
        runtime.subscription(node, "joint_states", lambda msg, info: got.append((msg, info)))
        executor = runtime.make_executor([node])
        assert type(executor) is not SingleThreadedExecutor
        executor.add_node(node)
        pub = runtime.publisher(node, "joint_states")
        deadline = time.monotonic() + 10
        while len(got) < 3 and time.monotonic() < deadline:
            pub.publish(JointState(name=["a"]))
            executor.spin_once(timeout_sec=0.05)
        assert len(got) >= 3 and all(isinstance(m, JointState) for m, _ in got)
        seqs = [info["publication_sequence_number"] for _, info in got]
        assert seqs == sorted(seqs) and seqs[0] >= 1
        executor.shutdown()
        t = TOPICS["joint_states"]
        node.create_subscription(JointState, t.relative, lambda msg, info: None, 1)  # not made for it
        assert type(runtime.make_executor([node])) is SingleThreadedExecutor
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


def child_lines(script: str) -> list[str]:
    """What a fresh interpreter prints running `script` from the repository (pinning is for good)."""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parent.parent)
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


def test_the_loop_threads_are_pinned_to_the_asked_cpu_or_left_where_they_were():
    """realtime_cpu: every thread of the process on that CPU; a CPU the process may not use is
    refused, reported, and changes nothing. (In a child process: pinning is per thread, for good.)"""
    script = (
        "import os, threading, time\n"
        "from par4_msgs_py.runtime import realtime_scheduling\n"
        "ev = threading.Event(); t = threading.Thread(target=ev.wait); t.start()\n"  # a middleware thread
        "before = os.sched_getaffinity(0)\n"
        "bad = realtime_scheduling(0, 1023)\n"
        "print(bad); print(os.sched_getaffinity(0) == before)\n"
        "good = realtime_scheduling(0, 0)\n"
        "print(good); print(os.sched_getaffinity(0), os.sched_getaffinity(t.native_id))\n"
        "ev.set()\n"
    )
    lines = child_lines(script)
    assert lines[0].startswith("default (realtime_priority 0), any CPU (CPU 1023 refused:"), lines
    assert lines[1] == "True"
    assert lines[2] == "default (realtime_priority 0), CPU 0"
    assert lines[3] == "{0} {0}"


def test_composed_nodes_share_the_cpus_they_ask_for_and_both_report_it():
    """Composed nodes share the process's threads: a second node asking for another CPU must not
    move the first node's threads off the CPU it reports, nor put both loops on one CPU (the
    defaults pin the bridge to CPU 0 and the controller to CPU 1). The process runs on both, and
    each node's report says so. In a child process: pinning is for good."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU: no second CPU to ask for")
    first, second = sorted(os.sched_getaffinity(0))[:2]
    script = (
        "import os\n"
        "from par4_msgs_py.runtime import realtime_scheduling, scheduling_in_force\n"
        f"a = realtime_scheduling(0, {first}); print(a); print(scheduling_in_force(a))\n"
        f"b = realtime_scheduling(0, {second}); print(b)\n"
        "print(sorted(os.sched_getaffinity(0))); print(scheduling_in_force(a)); print(scheduling_in_force(b))\n"
        "print(realtime_scheduling(0, 1023).split(' (CPU 1023 refused')[0]); print(sorted(os.sched_getaffinity(0)))\n"
        "print(scheduling_in_force('default (lockstep)'))\n"
        "print(scheduling_in_force('SCHED_FIFO 50, CPU 7 (CPU 9 refused: x)'))\n"
    )
    both = f"CPUs {first}, {second} (this process's nodes asked for each)"
    assert child_lines(script) == [
        f"default (realtime_priority 0), CPU {first}",
        f"default (realtime_priority 0), CPU {first}",
        f"default (realtime_priority 0), {both}",
        f"[{first}, {second}]",
        f"default (realtime_priority 0), {both}",
        f"default (realtime_priority 0), {both}",
        f"default (realtime_priority 0), CPUs {first}, {second}",  # a refused CPU changes nothing
        f"[{first}, {second}]",
        "default (lockstep)",
        f"SCHED_FIFO 50, {both} (CPU 9 refused: x)",
    ]


def test_nodes_get_par4s_fast_dds_profile_unless_the_user_has_one():
    env: dict[str, str] = {}
    assert runtime.middleware_defaults(env) == env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(runtime.FASTDDS_PROFILE)
    for profile in (runtime.FASTDDS_PROFILE, runtime.FASTDDS_LOCALHOST_PROFILE):
        text = profile.read_text()
        assert "<heartbeatPeriod>" in text and 'is_default_profile="true"' in text
        assert "<useBuiltinTransports>false</useBuiltinTransports>" in text and "<type>UDPv4</type>" in text
        assert "SHM" not in text.split("-->")[-1]  # no shared memory outside the comments
    for var in runtime.PROFILE_VARIABLES:  # a profile of the user's own wins whole
        own = {var: "/etc/my_profile.xml", runtime.RANGE: "LOCALHOST"}
        assert runtime.middleware_defaults(own) == "/etc/my_profile.xml"
        assert own == {var: "/etc/my_profile.xml", runtime.RANGE: "LOCALHOST"}


def test_a_localhost_range_is_given_to_rmw_as_the_profiles_own():
    """rmw_fastrtps ignores a profile's transports for LOCALHOST (it adds shared memory): the range
    becomes SYSTEM_DEFAULT with the localhost profile; any other range keeps its value; with
    static peers LOCALHOST stays rmw's (it adds the peers)."""
    env = {runtime.RANGE: "LOCALHOST"}
    assert runtime.middleware_defaults(env) == str(runtime.FASTDDS_LOCALHOST_PROFILE)
    assert env == {runtime.RANGE: "SYSTEM_DEFAULT",
                   "FASTRTPS_DEFAULT_PROFILES_FILE": str(runtime.FASTDDS_LOCALHOST_PROFILE)}
    text = runtime.FASTDDS_LOCALHOST_PROFILE.read_text()
    assert "<address>127.0.0.1</address>" in text and "<metatrafficUnicastLocatorList>" in text
    assert "Multicast" not in text.split("-->", 1)[1]
    for other in ("SUBNET", "OFF", "SYSTEM_DEFAULT"):
        env = {runtime.RANGE: other}
        assert runtime.middleware_defaults(env) == str(runtime.FASTDDS_PROFILE) and env[runtime.RANGE] == other
    env = {runtime.RANGE: "LOCALHOST", "ROS_STATIC_PEERS": "10.213.0.2"}
    assert runtime.middleware_defaults(env) == str(runtime.FASTDDS_PROFILE) and env[runtime.RANGE] == "LOCALHOST"


def test_a_lockstep_graphs_nodes_keep_shared_memory_and_a_real_time_ones_do_not(monkeypatch):
    """`par4 launch` gives a lockstep run's nodes PAR4_SHARED_MEMORY=1 (no deadline to miss: Fast
    DDS's own transports, 4 % faster), a real-time run's nothing; the user's value wins."""
    from par4_tools.graph import GraphConfig
    from par4_tools.launch import graph_env, middleware_env

    monkeypatch.delenv(runtime.SHARED_MEMORY, raising=False)
    lockstep, realtime = graph_env(GraphConfig(mode="lockstep")), graph_env(GraphConfig(mode="realtime"))
    assert lockstep[runtime.SHARED_MEMORY] == "1" and runtime.SHARED_MEMORY not in realtime
    assert graph_env(GraphConfig(mode="lockstep"), {runtime.SHARED_MEMORY: "0"})[runtime.SHARED_MEMORY] == "0"
    assert middleware_env(GraphConfig(mode="lockstep")) == {runtime.SHARED_MEMORY: "1"}  # the ROS launch file's
    monkeypatch.setenv(runtime.SHARED_MEMORY, "0")
    assert middleware_env(GraphConfig(mode="lockstep")) == {} and graph_env(GraphConfig())[runtime.SHARED_MEMORY] == "0"
    env = {runtime.SHARED_MEMORY: "1", runtime.RANGE: "LOCALHOST"}
    assert runtime.middleware_defaults(env) == str(runtime.FASTDDS_SHM_PROFILE)
    assert env[runtime.RANGE] == "LOCALHOST"  # rmw's LOCALHOST, shared memory and all
    text = runtime.FASTDDS_SHM_PROFILE.read_text()
    assert "<heartbeatPeriod>" in text and "<userTransports>" not in text
    env = {runtime.SHARED_MEMORY: "0", runtime.RANGE: "LOCALHOST"}
    assert runtime.middleware_defaults(env) == str(runtime.FASTDDS_LOCALHOST_PROFILE)


def test_a_nodes_process_maps_no_shared_memory_port_and_talks_to_one_that_does(ros_env, monkeypatch):
    """A par4 node under the tests' LOCALHOST range (conftest) opens no Fast DDS shared-memory port
    (whose checks held the node's writes for 333 ms at a time), and a plain rclpy process, which
    has rmw's shared memory and UDP, still hears it and is heard by it."""
    import time

    node = (
        "import sys\n"
        "from rclpy.node import Node\n"
        "from std_msgs.msg import String\n"
        "from par4_msgs_py.runtime import run_node\n"
        "class Echo(Node):\n"
        "    def __init__(self):\n"
        "        super().__init__('echo')\n"
        "        self.pub = self.create_publisher(String, 'back', 10)\n"
        "        self.create_subscription(String, 'there', lambda m: self.pub.publish(m), 10)\n"
        "sys.exit(run_node(Echo, ['echo']))\n"
    )
    for var in (*runtime.PROFILE_VARIABLES, runtime.SHARED_MEMORY):  # both sides as a user's shell has them
        monkeypatch.delenv(var, raising=False)
        ros_env.pop(var, None)
    monkeypatch.setenv(runtime.RANGE, "LOCALHOST")
    echo = subprocess.Popen([sys.executable, "-c", node], env=dict(ros_env, **{runtime.RANGE: "LOCALHOST"}),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        import rclpy
        from std_msgs.msg import String

        ctx = rclpy.Context()
        rclpy.init(context=ctx, args=[])
        try:
            probe = rclpy.create_node("probe", context=ctx)
            back: list[str] = []
            probe.create_subscription(String, "back", lambda m: back.append(m.data), 10)
            pub = probe.create_publisher(String, "there", 10)
            executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
            executor.add_node(probe)
            deadline = time.monotonic() + 30
            while not back and time.monotonic() < deadline and echo.poll() is None:
                pub.publish(String(data="ping"))
                executor.spin_once(timeout_sec=0.1)
            maps = Path(f"/proc/{echo.pid}/maps").read_text() if echo.poll() is None else ""
            ours = Path("/proc/self/maps").read_text()
        finally:
            rclpy.shutdown(context=ctx)
        assert back and back[0] == "ping", echo.stdout.read() if echo.poll() is not None else "no echo"
        assert "fastrtps_port" in ours  # the probe is rmw's LOCALHOST: shared memory, as before
        assert "/dev/shm/fastrtps_port" not in maps and "/dev/shm/fastrtps_" not in maps, maps[-2000:]
    finally:
        stop_node(echo)


_NACK_WRITER = """
import glob, sys, time
from par4_msgs_py import runtime
runtime.middleware_defaults()  # as every par4 node: before the first participant
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

def event_thread_wakes():
    for task in glob.glob("/proc/self/task/*"):
        if open(task + "/comm").read().startswith("dds.ev."):
            status = open(task + "/status").read().split("voluntary_ctxt_switches:")[1]
            return int(status.split()[0])
    sys.exit("no Fast DDS event thread (dds.ev.*) in this process")

rclpy.init()
node = rclpy.create_node("nack_writer")
pub = node.create_publisher(Float64MultiArray, "nack_probe",
                            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
deadline = time.monotonic() + 30
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.05)
time.sleep(0.5)
msg = Float64MultiArray(data=[0.0] * 4)
before, start = event_thread_wakes(), time.monotonic()
for _ in range(int(sys.argv[1])):
    pub.publish(msg)
    time.sleep(0.0002)  # apart, so that with no suppression each sample finds the timer idle
print(pub.get_subscription_count(), event_thread_wakes() - before, f"{time.monotonic() - start:.2f}", flush=True)
rclpy.shutdown()
"""

_NACK_READER = """
from par4_msgs_py import runtime
runtime.middleware_defaults()
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node("nack_reader")
node.create_subscription(Float64MultiArray, "nack_probe", lambda m: None,
                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


@pytest.mark.parametrize("shared_memory", ["1", ""], ids=["lockstep_shm", "realtime_udp"])
def test_samples_to_a_reliable_reader_elsewhere_do_not_each_wake_the_event_thread(ros_env, shared_memory):
    """The profiles' NACK suppression (fastdds_*.xml): with Fast DDS's default of 0 every sample to a
    reliable reader in another process restarted the writer's timer and woke its event thread
    (about one wake-up per sample: 16,000 a second in a lockstep run with a recorder). With 10 ms,
    1,000 samples 0.2 ms apart wake it a few hundred times at most."""
    env = {k: v for k, v in ros_env.items() if k not in (*runtime.PROFILE_VARIABLES, runtime.SHARED_MEMORY)}
    env[runtime.RANGE] = "LOCALHOST"
    if shared_memory:
        env[runtime.SHARED_MEMORY] = shared_memory
    reader = subprocess.Popen([sys.executable, "-c", _NACK_READER], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.STDOUT)
    try:
        samples = 1000
        out = subprocess.run([sys.executable, "-c", _NACK_WRITER, str(samples)], env=env, capture_output=True,
                             text=True, timeout=90)
        assert out.returncode == 0, out.stderr[-2000:]
        readers, wakes, seconds = out.stdout.split()[-3:]
        assert int(readers) == 1
        # Measured beside a clean-clone CI run: 165 (shared memory) and 177 (UDP) in 0.45 s; the
        # old profiles 3,529 and 3,770 in 0.55 s. The suppression promises at most a wake-up per
        # 10 ms of sending, so a machine slow enough to stretch the samples gets that much more.
        bound = samples / 2 + float(seconds) / 0.010
        assert int(wakes) < bound, f"{wakes} event-thread wake-ups for {samples} samples in {seconds} s"
    finally:
        stop_node(reader, 15)  # SIGTERM: a plain rclpy reader, which a run with SIGINT ignored would not stop


def test_every_profile_suppresses_nacks_as_the_one_measured():
    """The three profiles' writer settings are one: the default profile's (other discovery ranges)
    cannot be exercised here without traffic beyond this host, so it is held to the localhost one."""
    def writer(path: Path) -> str:
        text = path.read_text()
        return text[text.index('<publisher profile_name="par4_writer"'):text.index("</publisher>")]

    blocks = {writer(p) for p in (runtime.FASTDDS_PROFILE, runtime.FASTDDS_LOCALHOST_PROFILE,
                                  runtime.FASTDDS_SHM_PROFILE)}
    assert len(blocks) == 1 and "<nackSupressionDuration>" in blocks.pop()


def test_a_stop_group_is_signalled_together_before_any_is_waited_for():
    from types import SimpleNamespace

    from par4_tools.launch import stop_together

    calls: list[str] = []

    class Popen:
        def __init__(self, name: str) -> None:
            self.name, self.returncode = name, None

        def poll(self):
            return self.returncode

        def send_signal(self, sig) -> None:
            calls.append(f"signal {self.name}")

        def wait(self, timeout=None) -> int:
            calls.append(f"wait {self.name}")
            self.returncode = 0
            return 0

    procs = [SimpleNamespace(popen=Popen(n)) for n in ("a", "b", "c")]
    assert stop_together(procs) == [0, 0, 0]
    assert calls == ["signal a", "signal b", "signal c", "wait a", "wait b", "wait c"]


def test_nodes_on_sim_time_share_one_raw_clock_reader_that_survives_garbage():
    """share_sim_clock: a process's nodes on sim time read /clock through one raw subscription
    (rclpy gives each its own and turns every tick into objects); every node's clock follows it,
    a node on wall time is left alone, and bytes that are no time are ignored, not raised."""
    import time

    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from par4_msgs_py.cdr import raw_clock
    from par4_msgs_py.wiring import TOPICS

    rclpy.init()
    try:
        sim = [Node(f"sim_probe{i}", parameter_overrides=[Parameter("use_sim_time", value=True)]) for i in range(3)]
        wall = Node("wall_probe")
        probe = Node("clock_publisher")
        nodes = [*sim, wall]

        def clock_subs() -> int:
            return sum(s.topic_name == "/clock" for n in nodes for s in n.subscriptions)

        assert clock_subs() == 3  # rclpy's own: one per node on sim time
        assert runtime.share_sim_clock(nodes) is not None
        assert clock_subs() == 1
        assert runtime.share_sim_clock([wall]) is None  # nothing on sim time: nothing to share
        executor = runtime.make_executor(nodes)
        for n in (*nodes, probe):
            executor.add_node(n)
        pub = probe.create_publisher(Clock, TOPICS["clock"].relative, 10)
        # cut bytes, and a negative time (rclpy's own reader raises ValueError out of the spin)
        negative = b"\x00\x01\x00\x00" + (-5).to_bytes(4, "little", signed=True) + bytes(4)
        garbage = [b"", b"\x00\x01\x00\x00\x01", bytes(raw_clock(Time(sec=0, nanosec=5)))[:8], negative]
        deadline = time.monotonic() + 10
        k = 0
        while time.monotonic() < deadline:
            k += 1
            for g in garbage:
                pub.publish(g)
            pub.publish(raw_clock(Time(sec=100 + k, nanosec=250_000_000)))
            executor.spin_once(timeout_sec=0.05)
            if all(n.get_clock().now().nanoseconds >= 101_250_000_000 for n in sim):
                break
        assert all(n.get_clock().now().nanoseconds >= 101_250_000_000 for n in sim)
        assert all(n.get_clock().now().nanoseconds % 1_000_000_000 == 250_000_000 for n in sim)
        assert wall.get_clock().now().nanoseconds > 1_000_000_000 * 1_000_000_000  # still wall time
        executor.shutdown()
        for n in (*nodes, probe):
            n.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_nodes_composed_with_their_clock_source_follow_it_without_a_reader():
    """Composed with the plant in lockstep, the nodes on sim time (polled or not) follow its /clock
    as it is published: no /clock reader is left in the process (Fast DDS put every sample into
    two of them, and the executor ran one callback a period), and a /clock from another publisher
    is not followed (in lockstep the plant is the one clock)."""
    import time

    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from par4_msgs_py.cdr import raw_clock
    from par4_msgs_py.wiring import TOPICS

    rclpy.init()
    try:
        sim = [Node(f"fed_probe{i}", parameter_overrides=[Parameter("use_sim_time", value=True)]) for i in range(2)]
        polled_node = Node("fed_polled", parameter_overrides=[Parameter("use_sim_time", value=True)])
        polled = runtime.PolledSimClock.attach(polled_node)
        source = Node("fed_source")
        pub = source.create_publisher(Clock, TOPICS["clock"].relative, 10)
        source.clock_topic, source.clock_listeners = pub.topic_name, []
        nodes = [source, *sim, polled_node]
        assert runtime.share_sim_clock(nodes) is source
        assert not any(s.topic_name == "/clock" for n in nodes for s in n.subscriptions)
        assert polled._helper is None  # its own reader is gone too
        assert len(source.clock_listeners) == 1

        def publish(sec: int) -> None:  # as the plant's publish_tick does
            raw = raw_clock(Time(sec=sec, nanosec=0))
            pub.publish(raw)
            for listener in source.clock_listeners:
                listener(raw)

        publish(7)
        assert all(n.get_clock().now().nanoseconds == 7_000_000_000 for n in sim)
        assert polled_node.get_clock().now().nanoseconds == 0  # polled: only when it looks
        polled.poll()
        assert polled_node.get_clock().now().nanoseconds == 7_000_000_000
        # Another /clock publisher: nothing in the process reads it.
        other = Node("fed_other_clock")
        foreign = other.create_publisher(Clock, TOPICS["clock"].relative, 10)
        executor = runtime.make_executor(nodes)
        for n in (*nodes, other):
            executor.add_node(n)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            foreign.publish(raw_clock(Time(sec=99, nanosec=0)))
            executor.spin_once(timeout_sec=0.02)
        polled.poll()
        assert all(n.get_clock().now().nanoseconds == 7_000_000_000 for n in (*sim, polled_node))
        publish(8)
        polled.poll()
        assert all(n.get_clock().now().nanoseconds == 8_000_000_000 for n in (*sim, polled_node))
        executor.shutdown()
        polled.destroy()
        for n in (*nodes, other):
            n.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_a_polled_sim_clock_reads_the_newest_clock_only_when_asked():
    """PolledSimClock: a node on sim time reads /clock on demand from a reader no executor spins
    (the trajectory generator's, which only looks at 100 Hz of wall time): its own per-period reader
    is gone, a poll sets its clock to the newest stamp, garbage between is ignored, and without a
    poll its clock stays where it was however many clocks arrive."""
    import time

    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from par4_msgs_py.cdr import raw_clock
    from par4_msgs_py.wiring import TOPICS

    rclpy.init()
    try:
        node = Node("polled_probe", parameter_overrides=[Parameter("use_sim_time", value=True)])
        wall = Node("polled_wall_probe")
        probe = Node("polled_clock_publisher")
        assert runtime.PolledSimClock.attach(wall) is None  # on wall time: nothing to poll
        clock = runtime.PolledSimClock.attach(node)
        assert clock is not None
        assert not any(s.topic_name == "/clock" for s in node.subscriptions)
        assert runtime.share_sim_clock([node]) is None  # its reader is the polled one now
        pub = probe.create_publisher(Clock, TOPICS["clock"].relative, 10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and pub.get_subscription_count() < 1:
            time.sleep(0.05)
        for k in range(1, 6):
            pub.publish(raw_clock(Time(sec=k, nanosec=0)))
        pub.publish(b"\x00\x01\x00\x00\x01")  # cut bytes after the newest time: ignored
        time.sleep(0.2)
        assert node.get_clock().now().nanoseconds == 0  # nothing read without a poll
        seen = 0
        while time.monotonic() < deadline and seen < 5_000_000_000:
            clock.poll()
            seen = node.get_clock().now().nanoseconds
            pub.publish(raw_clock(Time(sec=5, nanosec=0)))
            time.sleep(0.02)
        assert seen == 5_000_000_000
        for k in range(6, 9):
            pub.publish(raw_clock(Time(sec=k, nanosec=0)))
        time.sleep(0.2)
        assert node.get_clock().now().nanoseconds == 5_000_000_000
        clock.poll()
        assert node.get_clock().now().nanoseconds == 8_000_000_000  # the newest, in one poll
        clock.destroy()
        for n in (node, wall, probe):
            n.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_node_time_is_the_node_clock_and_follows_sim_time_switched_while_running():
    """NodeTime: the system time where the node clock is (a ROS clock without its override), the
    node clock itself once `use_sim_time` is switched on while the node runs, the system time
    again once it is off; a steady clock is read through rclpy."""
    import time

    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.parameter import Parameter
    from rclpy.time import Time

    rclpy.init()
    try:
        node = Node("node_time_probe")
        now = runtime.NodeTime(node.get_clock())
        assert now.system
        before = node.get_clock().now().nanoseconds
        mine = now.ns()
        after = node.get_clock().now().nanoseconds
        assert before <= mine <= after and abs(now.seconds() - mine * 1e-9) < 1.0
        node.set_parameters([Parameter("use_sim_time", value=True)])
        assert not now.system
        node.get_clock().set_ros_time_override(Time(seconds=42, clock_type=ClockType.ROS_TIME))
        assert now.ns() == 42_000_000_000 and now.seconds() == 42.0
        node.set_parameters([Parameter("use_sim_time", value=False)])
        assert now.system and abs(now.ns() - time.time_ns()) < 5_000_000_000
        steady = runtime.NodeTime(Clock(clock_type=ClockType.STEADY_TIME))
        assert not steady.system and abs(steady.ns() - time.monotonic_ns()) < 1_000_000_000
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
