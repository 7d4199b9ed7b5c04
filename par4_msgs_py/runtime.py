"""What every par4 node shares: its main() shape, executors, signals, topic endpoints.

Parameters are declared from config/ by par4_control.nodes.parameters (the layer that owns the
parameter files and their schema); this module imports nothing of par4's above par4_msgs_py.
"""

from __future__ import annotations

import atexit
import faulthandler
import gc
import os
import re
import signal
import sys
import threading
import time
import weakref
from collections.abc import Callable, Iterator, Mapping, MutableMapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn

import rclpy
from rclpy.clock_type import ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.time import Time
from rclpy.utilities import get_default_context

from .cdr import LayoutError, cdr_stamp
from .convert import msg_class, qos_profile
from .errors import ConfigError
from .wiring import CLOCK_READER, TOPICS, QoS


def publisher(node: Node, key: str):
    t = TOPICS[key]
    return node.create_publisher(msg_class(t), t.relative, qos_profile(t.qos))


def subscription(node: Node, key: str, callback: Callable, raw: bool = False, qos: QoS | None = None):
    """A reader of wiring topic `key`, with the topic's QoS or another of the wiring's (qos). A
    callback that takes (msg, info) works under either executor (with_message_info)."""
    t = TOPICS[key]
    return with_message_info(
        node.create_subscription(msg_class(t), t.relative, callback, qos_profile(qos or t.qos), raw=raw))


class _InfoCallback:
    """A (msg, info) callback as both executors call it: the classic one as callback(msg, info),
    rclpy 7.1's EventsExecutor with the (msg, info) tuple as its one argument (a two-parameter
    callback there fails with "SystemError: null argument to internal routine")."""

    __slots__ = ("fn",)

    def __init__(self, fn: Callable) -> None:
        self.fn = fn

    def __call__(self, *args):
        return self.fn(*(args[0] if len(args) == 1 else args))


def flush_publishers(node: Node, pubs: Sequence, limit: float = 0.5) -> bool:
    """Let every reliable reader (a recorder) have the last samples of `pubs` (None entries are
    skipped) before `node` goes: a destroyed writer takes its unacknowledged samples with it, so a
    lost datagram is never repaired. Bounded: a dead or paused reader costs `limit` at most, and the
    first writer not acknowledged is logged. Returns whether all were."""
    deadline = time.monotonic() + limit
    for pub in pubs:
        if pub is not None and not pub.wait_for_all_acked(Duration(seconds=max(0.01, deadline - time.monotonic()))):
            node.get_logger().warning(f"{pub.topic_name}: not every reader acknowledged the last samples")
            return False
    return True


def with_message_info(sub):
    """Make a subscription whose callback takes the message info callable by either executor
    (make_executor then may pick the EventsExecutor); others are returned as they are."""
    info_type = Subscription.CallbackType.WithMessageInfo
    if sub._callback_type is info_type and not isinstance(sub.callback, _InfoCallback):
        sub.callback = _InfoCallback(sub.callback)  # the setter reads *args as message-only...
        sub._callback_type = info_type  # ...which it is not: both executors pass the info
    return sub


def _events_ready(nodes: Sequence[Node]) -> bool:
    """Every message-info callback of these nodes adapted for the EventsExecutor."""
    return all(sub._callback_type is not Subscription.CallbackType.WithMessageInfo
               or isinstance(sub.callback, _InfoCallback) for n in nodes for sub in n.subscriptions)


def _sim_time_sources(nodes: Sequence[Node]) -> list:
    """(node, its TimeSource) for each node on sim time whose TimeSource looks as
    share_sim_clock and PolledSimClock expect (its own /clock reader still there)."""
    sources = [(n, getattr(n, "_time_source", None)) for n in nodes]
    return [(n, ts) for n, ts in sources
            if ts is not None and ts.ros_time_is_active and getattr(ts, "_clock_sub", None) is not None
            and isinstance(getattr(ts, "_associated_clocks", None), set)]


def set_sim_time(sources: list, raw: bytes) -> None:
    """Every source's clock to the stamp in a /clock message's bytes, as TimeSource.clock_callback
    sets it; a stamp that is not a time is ignored."""
    try:
        t = Time(nanoseconds=cdr_stamp(raw), clock_type=ClockType.ROS_TIME)
    except LayoutError:
        return
    for _, ts in sources:
        ts._last_time_set = t  # what TimeSource.attach_clock gives a clock attached later
        for clock in ts._associated_clocks:
            clock.set_ros_time_override(t)


class NodeTime:
    """`clock.now().nanoseconds` (a node's clock: `NodeTime(node.get_clock())`) without rclpy's
    `Time` per call (3.4-7.8 µs warm on this VM, against 0.12 µs: bench/bench_cdr.py; a real-time
    loop reads its clock at every state).
    A system clock, and a ROS clock whose time override (sim time) is off, read the system time:
    rcl reads CLOCK_REALTIME for both, as `time.time_ns` does. The override is followed through
    rclpy's own clock-change jump callback, so `use_sim_time` switched while the node runs takes
    effect at once; a steady clock, or a ROS clock on sim time, is read through rclpy."""

    def __init__(self, clock) -> None:
        from rclpy.clock import JumpThreshold

        self.clock = clock
        self.system = False
        self._jump = None
        if self.clock.clock_type == ClockType.ROS_TIME:
            self._jump = self.clock.create_jump_callback(
                JumpThreshold(min_forward=None, min_backward=None, on_clock_change=True),
                post_callback=self._changed)
        self._changed()

    def _changed(self, _jump=None) -> None:
        kind = self.clock.clock_type
        self.system = kind == ClockType.SYSTEM_TIME or (kind == ClockType.ROS_TIME
                                                       and not self.clock.ros_time_is_active)

    def ns(self) -> int:
        return time.time_ns() if self.system else self.clock.now().nanoseconds

    def seconds(self) -> float:
        """As `now().nanoseconds * 1e-9`, the nodes' float time."""
        return self.ns() * 1e-9


class PolledSimClock:
    """The clock of a node on sim time that needs the time only when it looks (a timer at its own
    wall rate): `poll()` takes the newest /clock sample and sets the node's clock from it.

    The trajectory generator watched a lockstep run's /clock only to see the end of its plan, but
    its reader ran one executor event per period, 1,400 a second at 7x real time: 0.68 CPU s from
    the plan to the end of a 40 s run (its /proc CPU time, sampled; README, Benchmarks). Here the
    reader (best effort, depth 1, remapped as any node's /clock is) lives on a helper node no
    executor spins, so a sample costs no Python and no wake-up, and the node's own TimeSource
    reader is removed. Returns None from `attach` where
    the node is not on sim time (its clock is the system's)."""

    def __init__(self, node: Node, sources: list) -> None:
        self.node = node
        self._sources = sources
        self._helper: Node | None = Node(f"_{node.get_name()}_clock", namespace=node.get_namespace(),
                                         context=node.context, start_parameter_services=False,
                                         parameter_overrides=[])
        t = TOPICS["clock"]
        self._sub = self._helper.create_subscription(msg_class(t), t.relative, lambda _raw: None,
                                                     qos_profile(CLOCK_READER), raw=True)
        self._feed: ClockFeed | None = None
        self._seen: bytes | None = None  # the feed's newest sample at the last poll
        _drop_clock_readers(sources)
        _POLLED.add(self)

    @classmethod
    def attach(cls, node: Node) -> PolledSimClock | None:
        sources = _sim_time_sources([node])
        return cls(node, sources) if sources else None

    def follow(self, feed: ClockFeed) -> None:
        """Read the process's feed (share_sim_clock) instead of a reader of its own: Fast DDS put
        every /clock sample into the helper's reader too, within the publishing call."""
        self._feed = feed
        self._sub = None  # destroyed with its helper
        if self._helper is not None:
            self._helper.destroy_node()
            self._helper = None

    def poll(self) -> None:
        if self._feed is not None:
            newest = self._feed.newest
            if newest is not None and newest is not self._seen:
                self._seen = newest
                set_sim_time(self._sources, newest)
            return
        newest = None
        with self._sub.handle:
            while (taken := self._sub.handle.take_message(self._sub.msg_type, True)) is not None:
                newest = taken[0]
        if newest is not None:
            set_sim_time(self._sources, newest)

    def destroy(self) -> None:
        _POLLED.discard(self)
        if self._helper is not None:
            self._helper.destroy_node()
            self._helper = None


_POLLED: weakref.WeakSet[PolledSimClock] = weakref.WeakSet()


class ClockFeed:
    """What sets the clocks of a process's nodes on sim time (share_sim_clock): called with each
    /clock sample's bytes, it sets the nodes' clocks and keeps the sample for the polled ones."""

    __slots__ = ("sources", "newest")

    def __init__(self, sources: list) -> None:
        self.sources = sources
        self.newest: bytes | None = None

    def __call__(self, raw: bytes) -> None:
        self.newest = raw
        set_sim_time(self.sources, raw)


def _drop_clock_readers(sources: list) -> None:
    """Remove these TimeSources' own /clock subscriptions (their clocks are set otherwise)."""
    for node, ts in sources:
        node.destroy_subscription(ts._clock_sub)
        ts._clock_sub = None


def clock_from_own_samples(node: Node) -> list:
    """For a node on sim time that reads /clock anyway (the recorder records every sample): its
    TimeSource's reader, a second one in the process, is removed, and the node sets its clock from
    the samples it takes (set_sim_time with the returned sources). The recorder's CPU time per
    lockstep tick fell 15 % without it (README, Benchmarks). [] where the node is not on sim time."""
    sources = _sim_time_sources([node])
    _drop_clock_readers(sources)
    return sources


def share_sim_clock(nodes: Sequence[Node]) -> Subscription | Node | None:
    """One reader of /clock for every node of this process on sim time, taken raw.

    rclpy gives each node on sim time a TimeSource with a /clock subscription of its own, which
    turns every tick into a Clock message object, a Time and an override per node: in a lockstep
    graph composed into one process, one Python callback per node per period (bench/bench_cdr.py
    prints what one costs either way). Here one raw subscription (the TimeSource's QoS: best
    effort, depth 1; remapped as any node's /clock is) reads the stamp from the bytes and sets
    every such node's clock, as TimeSource.clock_callback does, and the nodes' own /clock
    subscriptions are removed. The TimeSources stay: `use_sim_time` still switches each node's
    clock, and a TimeSource turned on later subscribes again by itself. A stamp that is not a
    time (cut bytes, a negative time) is ignored; from a negative one rclpy's own callback raises
    ValueError out of the executor, which ends the process. A node of the process that publishes
    that /clock itself (`clock_topic`, `clock_listeners`: the plant in lockstep) hands each sample
    to the clocks as it publishes it, and no reader is made; a PolledSimClock of these nodes reads
    the same samples. Returns the subscription or that node (None: no node on sim time, or an
    rclpy whose TimeSource does not look as this expects, which then keeps its own readers)."""
    sources = _sim_time_sources(nodes)  # a node with a PolledSimClock has no reader left: not here
    if not sources:
        return None
    feed = ClockFeed(sources)
    t = TOPICS["clock"]
    topic = sources[0][0].resolve_topic_name(t.relative)
    # The process's own clock source (the plant in lockstep, composed with the loop): its samples
    # go to the feed as it publishes them, and no reader takes them back through Fast DDS and the
    # executor (two deliveries and a callback, about 40 us a period: README, Benchmarks). A /clock
    # from anywhere else is then not followed: in lockstep the plant is the graph's one clock.
    local = next((n for n in nodes if getattr(n, "clock_listeners", None) is not None
                  and getattr(n, "clock_topic", None) == topic), None)
    if local is not None:
        local.clock_listeners.append(feed)
        found: Subscription | Node = local
    else:
        found = sources[0][0].create_subscription(msg_class(t), t.relative, feed, qos_profile(CLOCK_READER),
                                                  raw=True)
    _drop_clock_readers(sources)
    for polled in list(_POLLED):  # a polled clock of these nodes reads the feed too
        if polled.node in nodes and polled.node.resolve_topic_name(t.relative) == topic:
            polled.follow(feed)
    return found


FASTDDS_PROFILE = Path(__file__).with_name("fastdds_profile.xml")
FASTDDS_LOCALHOST_PROFILE = Path(__file__).with_name("fastdds_localhost.xml")
FASTDDS_SHM_PROFILE = Path(__file__).with_name("fastdds_shm.xml")
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
RANGE = "ROS_AUTOMATIC_DISCOVERY_RANGE"
SHARED_MEMORY = "PAR4_SHARED_MEMORY"  # "1": Fast DDS's transports (a lockstep run's nodes, par4 launch)


def middleware_defaults(environ: MutableMapping[str, str] = os.environ) -> str:
    """Point Fast DDS at par4's profile unless the user has a profile of their own, which then wins
    whole. Must run before the process's first participant (rclpy.init's first node). Returns
    which profile is in force.

    The profile (fastdds_profile.xml says why) gives a writer's heartbeat every 100 ms and keeps
    the node off Fast DDS's shared-memory transport, whose port checks held a node's writes for
    333 ms at a time. For ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps sets the transports
    itself (shared memory included) and ignores a profile's, so that range is given to rmw as
    SYSTEM_DEFAULT with fastdds_localhost.xml, which discovers as rmw's LOCALHOST does. With
    ROS_STATIC_PEERS as well, LOCALHOST is left to rmw (it adds the peers itself), and the node has
    shared memory as before. PAR4_SHARED_MEMORY=1 keeps Fast DDS's transports (fastdds_shm.xml: the
    heartbeat only): `par4 launch` sets it for a lockstep run, which has no deadline to miss."""
    own = next((environ[v] for v in PROFILE_VARIABLES if environ.get(v)), None)
    if own is not None:
        return own
    profile = FASTDDS_PROFILE
    if environ.get(SHARED_MEMORY, "").strip() == "1":
        profile = FASTDDS_SHM_PROFILE
    elif environ.get(RANGE, "").strip().upper() == "LOCALHOST" and not environ.get("ROS_STATIC_PEERS", "").strip():
        environ[RANGE] = "SYSTEM_DEFAULT"
        profile = FASTDDS_LOCALHOST_PROFILE
    environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    return str(profile)


_PINNED: set[int] = set()  # the CPUs this process's nodes pinned its threads to (realtime_scheduling)
_ALLOWED: set[int] = set()  # the CPUs it was allowed before the first pinning
_SHARED = " (this process's nodes asked for each)"
_PIN_TEXT = re.compile(r", CPUs? \d+(?:, \d+)*(?:" + re.escape(_SHARED) + ")?")


def cpu_text(cpus: set[int]) -> str:
    return ("CPU " if len(cpus) == 1 else "CPUs ") + ", ".join(map(str, sorted(cpus)))


def scheduling_in_force(scheduling: str) -> str:
    """A node's `realtime_scheduling` report as it stands now: a node composed with others whose
    CPUs were added later runs on all of them, and says so."""
    if len(_PINNED) > 1:
        return _PIN_TEXT.sub(lambda _m: f", {cpu_text(_PINNED)}{_SHARED}", scheduling, count=1)
    return scheduling


def realtime_scheduling(priority: int, cpu: int = -1) -> str:
    """Put every thread of this process (the executor's and the middleware's) on SCHED_FIFO at
    `priority`, so a 200 Hz loop is not starved by ordinary work on a small machine; fall back to
    a raised nice value, then to nothing. With `cpu` >= 0, also pin those threads to that CPU
    (refused where the CPU is not this process's to use: the threads stay where they were; nodes
    composed in one process put its threads on all the CPUs they ask for).
    Returns what is in force, for /diagnostics and the log. The kernel's RT throttling
    (sched_rt_runtime_us) keeps a runaway from locking the machine."""
    tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
    pinned = ""
    if cpu >= 0:
        # Nodes composed into one process share its threads: they run on every CPU its nodes asked
        # for (pinning the bridge's and the controller's threads to one CPU was the worst layout).
        want = _PINNED | {cpu}
        try:
            if not _PINNED:  # before the first pinning: the CPUs this process may use
                _ALLOWED.update(os.sched_getaffinity(0))
            elif cpu not in _ALLOWED:  # a set with another CPU in it would not be refused
                raise OSError(f"not among this process's CPUs {sorted(_ALLOWED)}")
            for tid in tids:
                os.sched_setaffinity(tid, want)
            _PINNED.update(want)
            pinned = f", {cpu_text(want)}" + ("" if len(want) == 1 else _SHARED)
        except (OSError, AttributeError) as exc:
            pinned = f", {cpu_text(_PINNED) if _PINNED else 'any CPU'} (CPU {cpu} refused: {exc})"
    if priority <= 0:
        return f"default (realtime_priority 0){pinned}"
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(min(priority, 99)))
        return f"SCHED_FIFO {min(priority, 99)}{pinned}"
    except (OSError, AttributeError) as exc:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, -10)
            return f"nice -10 (SCHED_FIFO refused: {exc}){pinned}"
        except OSError as exc2:
            return f"default (SCHED_FIFO refused: {exc}; nice refused: {exc2}){pinned}"


def make_executor(nodes: Sequence[Node] = ()):
    """rclpy's EventsExecutor (rclpy.experimental in Jazzy's 7.1): it reacts to a message without
    rebuilding a wait set per callback, which halves the lockstep round trip here (1.07 -> 0.45 ms
    p50 state -> command). PAR4_EXECUTOR=single selects the classic SingleThreadedExecutor.

    Nodes that judge their inputs by their message info (publication sequence numbers: see
    par4_msgs_py.sources) need their info callbacks made for it (with_message_info, which
    `subscription` does); a node with one that is not gets the classic executor, as a guard that
    ran beside the loop instead of on the sample itself would let the first message of a second
    source through."""
    if os.environ.get("PAR4_EXECUTOR", "events") == "single" or not _events_ready(nodes):
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


@contextmanager
def stop_on_signals() -> Iterator[list[int]]:
    """SIGINT/SIGTERM append to the yielded list instead of interrupting: loops check it between
    callbacks (rclpy's own handlers would shut the context down mid-callback). Restored on exit.
    Use with rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO).

    Once a stop is asked for, a further SIGINT is ignored to the end of the process: a terminal's
    Ctrl-C reaches every node and `ros2 launch` forwards its own SIGINT on top, which must not kill
    a node on its way out (exit -2). SIGTERM then ends the process at once, even inside native
    code: that is launch's escalation for a node that did not stop in time. On its way it writes
    every thread's Python stack to stderr (the node's log), which says where the stop hung."""
    stop: list[int] = []

    def on_signal(signum, frame) -> None:
        stop.append(signum)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        try:  # C-level: the stacks, then the default action (the process ends with -15)
            faulthandler.register(signal.SIGTERM, all_threads=True, chain=True)
        except (AttributeError, ValueError, OSError, RuntimeError):
            pass  # no usable stderr (closed, no descriptor): the plain default action stays

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        if not stop:  # stopping on a signal: leave the late-SIGINT guard in force
            for sig, handler in previous.items():
                signal.signal(sig, handler)


# The contexts run_node / run_nodes initialised in this process, for end_process (weakly: one a
# test let go of is finalised as before).
_INITIALISED: list[weakref.ref] = []


def _init(args: list[str] | None) -> None:
    middleware_defaults()
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    _INITIALISED[:] = [ref for ref in _INITIALISED if ref() is not None]  # a test process inits many
    _INITIALISED.append(weakref.ref(get_default_context()))


def _native_threads() -> list[str] | None:
    """The names of this process's threads (None without /proc)."""
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return None
    names = []
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/comm") as fh:
                names.append(fh.read().strip())
        except OSError:
            pass  # a thread that has just ended
    return names


FAST_DDS = "rmw_fastrtps_cpp"  # whose thread names _participant_threads knows (Fast DDS 2.14, Jazzy)


def _participant_threads(names: Sequence[str]) -> list[str]:
    """Fast DDS's threads of a participant (events, receivers, flow controllers: "dds.ev.0",
    "dds.udp.7412", ...), which end as it is deleted; the shared-memory watchdog ("dds.shm.wdog")
    is the factory's own."""
    return [n for n in names if n.startswith("dds.") and n != "dds.shm.wdog"]


def end_process(code: int) -> NoReturn:
    """End a node's process with `code` once its main() has returned (its `__main__`: the nodes
    destroyed, the context shut down), without the interpreter's teardown, in which Fast DDS's
    participant factory sleeps 100 ms: a node's process went 164 ms after its SIGINT, and now 15
    (bench/bench_exit.py). A lockstep run stops its processes one after the other, and its loop
    runs on until the trajectory generator's process has ended: it paid that three times.

    The participant is deleted first, as the teardown would: the rcl context run_node made is
    finalised once its last holder is gone (the destroyed nodes are collected, then the context
    destroyed), so the other nodes see this one leave at once and its shared-memory files go.
    Only once no participant thread is left does the process end here, after Python's exit
    handlers (logging, coverage) and with its streams flushed. Otherwise (a node left
    undestroyed, a non-daemon thread still running, no /proc, another middleware than Fast DDS)
    it takes the ordinary exit."""
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        raise SystemExit(code)
    gc.collect()  # the destroyed nodes, in reference cycles, may still be what holds the context
    contexts = [c for c in (ref() for ref in _INITIALISED) if c is not None]
    _INITIALISED.clear()
    for context in contexts:  # try_shutdown dropped it as rclpy's default: its last holder is here
        try:
            context.destroy()
        except Exception:  # noqa: BLE001 - left to the ordinary exit's teardown below
            pass
    after = _native_threads()
    if after is None or _participant_threads(after) or rclpy.get_rmw_implementation_identifier() != FAST_DDS:
        raise SystemExit(code)  # a participant may still be there: the teardown deletes it
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    os._exit(code if isinstance(code, int) else 0 if code is None else 1)  # as SystemExit(code) would


# The end requests of the run_node / run_nodes spins running in this process, innermost last.
_ENDING: list[list[str]] = []


def end_spin(reason: str) -> bool:
    """Have the running run_node / run_nodes spin end after the current callback, as a SIGINT
    would: every actuator node commands torque off (safe_stop), every node is destroyed, then the
    context is shut down. A node that ends its process (the trajectory generator, its path done)
    calls this rather than rclpy.try_shutdown, which would take the context from the nodes it
    shares a process with (par4 compose) before their torque off could go out. False outside such
    a spin: the caller then shuts the context down itself."""
    if not _ENDING:
        return False
    _ENDING[-1].append(reason)
    return True


def run_node(factory: Callable[[], Node], args: list[str] | None = None,
             refused: Mapping[type[Exception], int] | None = None) -> int:
    """Jazzy demo shape: init, spin, Ctrl-C / external shutdown, destroy, try_shutdown.

    SIGINT and SIGTERM end the spin between callbacks, never inside one, so a node's last tick
    is published whole (rclpy's own handler would shut the context down mid-callback). The node
    may set `exit_code` (int) and call `end_spin` (or `rclpy.try_shutdown()`) to stop with that
    status.

    A node with its own loop (a recorder polling its readers, a player pacing a bag) defines
    `run(executor, stopped)`, which replaces the spin and must return once `stopped()` is true.
    An exception of a type in `refused` (or a ConfigError, status 2) is printed, not raised, and
    ends the process with its status; the node is still destroyed first (a recorder closes its
    bag in destroy_node).
    """
    _init(args)
    name = os.path.basename((args or sys.argv or ["par4"])[0]) or "par4"
    with stop_on_signals() as stop:
        return _spin(factory, stop, {ConfigError: 2, **(refused or {})}, name)


def run_nodes(factories: Sequence[Callable[[], Node]], args: list[str] | None = None,
              refused: Mapping[type[Exception], int] | None = None) -> int:
    """Several nodes in one process (ROS 2 composition, `par4 compose`): one context, one
    participant (so Fast DDS delivers between them in-process), one executor spinning them all, as
    run_node does for one. On the way out every actuator node commands torque off (safe_stop)
    before any node is destroyed. A node with its own loop (`run`) cannot be composed."""
    _init(args)
    name = os.path.basename((args or sys.argv or ["par4"])[0]) or "par4"
    with stop_on_signals() as stop:
        return _spin(factories, stop, {ConfigError: 2, **(refused or {})}, name)


def _spin(factories: Sequence[Callable[[], Node]] | Callable[[], Node], stop: list[int],
          refused: Mapping[type[Exception], int], name: str) -> int:
    if callable(factories):
        factories = [factories]
    nodes: list[Node] = []
    code = 0
    why = "shutdown"
    ending: list[str] = []  # end_spin's requests
    _ENDING.append(ending)
    try:
        for factory in factories:
            nodes.append(factory())
        share_sim_clock(nodes)
        # Start-up objects never die: move them out of the collector's view, and collect young
        # objects less often, so a 200 Hz loop is not paused by full collections of them.
        gc.freeze()
        gc.set_threshold(50_000, 20, 100)
        executor = make_executor(nodes)
        for node in nodes:
            executor.add_node(node)
        own_loop = getattr(nodes[0], "run", None) if len(nodes) == 1 else None
        if len(nodes) > 1 and any(getattr(n, "run", None) is not None for n in nodes):
            raise ConfigError("a node with its own loop (recorder, player) cannot share a process")
        if own_loop is not None:
            own_loop(executor, lambda: bool(stop or ending) or not rclpy.ok())
        else:
            # The context is asked at most every 10 ms, not after every callback: rclpy.ok() takes a
            # lock and two calls into rcl, 3 % of a composed lockstep loop's CPU.
            ok, asked = nodes[0].context.ok, -1.0
            while not (stop or ending):
                now = time.monotonic()
                if now - asked >= 0.01:
                    if not ok():
                        break
                    asked = now
                executor.spin_once(timeout_sec=0.1)
        if stop:
            why = f"signal {signal.Signals(stop[0]).name}"
        elif ending:
            why = ending[0]
    except (KeyboardInterrupt, ExternalShutdownException):
        why = "interrupted"
    except Exception as exc:
        status = next((refused[t] for t in type(exc).__mro__ if t in refused), None)
        if status is None:
            why = f"exception {exc!r}"
            raise
        text = f"configuration refused: {exc}" if isinstance(exc, ConfigError) else str(exc)
        print(f"[{'par4' if isinstance(exc, ConfigError) else name}] {text}", file=sys.stderr)
        code = status
    except BaseException as exc:
        why = f"exception {exc!r}"
        raise
    finally:
        _ENDING.remove(ending)
        for node in nodes:  # actuator nodes first: torque off before anything else goes
            if hasattr(node, "safe_stop"):
                node.safe_stop(why)
        for node in nodes:
            code = code or int(getattr(node, "exit_code", 0) or 0)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
