"""`recorder` node: every topic of wiring.RECORDED into one rosbag2 MCAP bag (see par4_tools.bag).

Usage: ``recorder --ros-args -p bag_path:=runs/x [-p metadata:='{"case": "1"}'] [-p use_sim_time:=true]``
or ``par4 record BAG [--metadata JSON]``.

Times, from the message info rmw hands back with every take (as rosbag2 records in Jazzy):

- real time: MCAP log time = the received timestamp (when the sample reached this reader, not when
  it was taken), publish time = the source timestamp (when the publisher sent it), both system
  time; sequence = the publisher's publication sequence number (mod 2**32), so a gap in it is a
  sample the recording lacks.
- lockstep (use_sim_time): log time = the sim time the message names itself where it does (wiring's
  Topic.sim_time: a header stamp, the controller state's tick time), else the sim time of the
  latest /clock *sent* before the sample was sent (source timestamps, one host clock), i.e. the
  tick during which it was published. A message's own stamp settles what send order cannot: the
  controller state goes out after the command the plant is waiting for, so it may be sent after the
  next /clock. By
  causality that is the same tick in every run: the controller's command for tick k is sent after
  the plant sent clock k and before the plant, having received it, sends clock k+1; stamping by
  receive or take order instead lets the recorder's delivery race decide between k and k+1.
  Samples are processed in order of reception, but one whose log time comes from /clock is held
  until a /clock sent after it is in hand (at most one more sweep): reception order is not send
  order across transports and hosts (a graph split over two machines: the command crosses the
  link, the /clock does not), while the one /clock writer's samples arrive in order, so every
  /clock sent before the sample is then known. Across hosts the send times come from two clocks,
  which must agree within a period for this. Samples sent before the first /clock get 0, the
  simulation's start (they are NOT dropped: every subscription exists from start-up, independent
  of the clock). Publish time = log time and no wall time is stored in a lockstep bag; the
  report's time axis comes from the stamps inside the messages.

Determinism: payloads are re-encoded through the typestore (`canonical`, default on), because Fast
DDS delivers stale bytes in CDR alignment padding; identical lockstep runs then give identical
payload bytes.

Nothing lost: subscriptions are reliable KEEP_ALL (a sample the middleware acknowledged is never
overwritten before it is taken; only a publisher's own history depth can drop samples, e.g. /clock
published with depth 10 under load) and are emptied every `poll_period` by direct takes (an
executor wake-up per sample costs ~300 us of CPU, a take ~20 us); each sweep's samples are written
in order of reception. SIGINT/SIGTERM end the loop; the recorder drains what the middleware holds,
then closes the bag (summary + metadata.yaml). Per topic counts go to the log, to
custom_data["par4.message_counts"] and to the sidecar par4_recorder.json (also rewritten at every
flush). Chunks close at `chunk_kib` KiB or every `flush_period` s, whichever comes first: after a
SIGKILL at most that much is lost, and `par4 bag repair` makes the rest readable (bag_tool).
"""

from __future__ import annotations

import argparse
import bisect
import json
import struct
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from functools import partial

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args
from rosbags.serde import SerdeError

from par4_msgs_py.convert import msg_class, qos_profile
from par4_msgs_py.runtime import clock_from_own_samples, end_process, run_node, set_sim_time
from par4_msgs_py.wiring import DIAGNOSTIC_NAMES, RECORDED, SHARED, TOPICS, diagnostic_name

from .bag import DEFAULT_CHUNK_BYTES, BagError, BagWriter, deserialize, git_revision, typestore
from .cdr_canon import first_of_float64_array

CLOCK_TOPIC = TOPICS["clock"].name  # the default cell's; a recorder uses the name it resolves

# Reader history: KEEP_ALL. With KEEP_LAST 1000 a burst of more than 1000 samples on one topic
# between two polls overwrote samples the reader had already acknowledged (measured: 300 of a
# 1300-sample burst lost); with KEEP_ALL nothing acknowledged is dropped. The depth is kept for
# QoS introspection only.
RECORDER_DEPTH = 1000
TAKE_BATCH = 200  # samples taken per subscription per pass (see Recorder.sweep)
CLOCK_HISTORY = 4096  # /clock samples kept to look up a sample's sim time (20 s of ticks)
# How long (wall time) a lockstep sample waits for a /clock sent after it. A reliable reader gets
# /clock in order, so a lost datagram holds every later one until its writer's next heartbeat
# (100 ms, par4_msgs_py's Fast DDS profiles) and the repair: one poll period (20 ms) was too
# short, and under load a command was logged a tick early (test_cells, once in a CI run).
HOLD_LIMIT = 1.0
# What the bag's log time, publish time and sequence mean: custom_data, read by `par4 report`.
TIME_SEMANTICS = {
    "realtime": {
        "par4.log_time": "received_timestamp",
        "par4.publish_time": "source_timestamp",
        "par4.sequence": "publication_sequence_number",
        "par4.clock": "system_time",
    },
    "sim": {
        "par4.log_time": "the sim time the message names (header stamp; the controller state's tick time), "
                         "else that of the latest /clock sent before it (0 before the first)",
        "par4.publish_time": "log_time",
        "par4.sequence": "publication_sequence_number",
        "par4.clock": "sim_time",
    },
}
Taken = tuple[str, bytes, dict]  # topic, CDR, rmw message info


def _received(info: dict) -> int:
    return int(info.get("received_timestamp") or 0)


class Recorder(Node):
    # Its raw (data, info) callbacks are not made for the EventsExecutor: it gets the classic one
    # (runtime.make_executor), which its poll loop (run) only asks for parameters.

    def __init__(self, **kwargs) -> None:
        super().__init__("recorder", **kwargs)
        bag_path = str(self.declare_parameter("bag_path", "").value)
        metadata = str(self.declare_parameter("metadata", "{}").value)
        self.flush_period = float(self.declare_parameter("flush_period", 1.0).value)
        chunk_kib = int(self.declare_parameter("chunk_kib", DEFAULT_CHUNK_BYTES // 1024).value)
        self.canonical = bool(self.declare_parameter("canonical", True).value)
        if not bag_path:
            raise BagError("parameter bag_path is required (-p bag_path:=DIR)")
        custom = parse_metadata(metadata)
        custom.setdefault("git_revision", git_revision())
        self.poll_period = float(self.declare_parameter("poll_period", 0.02).value)
        self.sim = bool(self.get_parameter("use_sim_time").value)
        # On sim time the node's clock follows the /clock samples it records, not a reader of its
        # own: with a second reader every tick was received, queued and taken twice here.
        self._clock_sources = clock_from_own_samples(self) if self.sim else []
        self._store = typestore()
        self._clock_sent: list[int] = []  # send times of recent /clock samples (sorted)
        self._clock_sim: list[int] = []  # their sim times
        self._clock_floor = 0  # sim time before the oldest remembered /clock
        # Lockstep samples awaiting a later /clock: (topic, data, info, send time, when held).
        self._held: list[tuple[str, bytes, dict, int, float]] = []
        self.oldest_taken_ns: int | None = None  # received time of the first sample of the last sweep (drain)
        # Topics go into the bag under the names this node resolves (its namespace and remaps: a
        # namespaced cell's /cell2/par4/joint_states, /cell2/clock); par4.namespace tells readers
        # which cell it was (par4_tools.bag.cell_topics maps the names back to the wiring's keys).
        self.names = {k: self.resolve_topic_name(TOPICS[k].relative) for k in RECORDED}
        self.clock_topic = self.names["clock"]
        self._sim_time_source = {self.names[k]: TOPICS[k].sim_time for k in RECORDED}
        self._msgtype = {self.names[k]: TOPICS[k].type for k in RECORDED}
        # Global topics every cell shares: only this cell's messages go into its bag.
        self._shared = {self.names[k]: k for k in SHARED}
        self._statuses = {diagnostic_name(n, self.get_namespace()) for n in DIAGNOSTIC_NAMES}
        custom["par4.namespace"] = self.get_namespace()
        custom.update(TIME_SEMANTICS["sim" if self.sim else "realtime"])
        self.bag = BagWriter(bag_path, custom, chunk_bytes=chunk_kib * 1024)
        self.total = 0
        self.errors: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self._subs: dict[str, Subscription] = {}
        for key in RECORDED:
            # Offered QoS recorded = the wiring's (every publisher uses it): deterministic connection
            # order and a connection even for a topic that never speaks.
            self.bag.add_topic(self.names[key], TOPICS[key].type, TOPICS[key].qos)
        # Created /clock first, as the wiring lists it: the lockstep plant starts once the state and
        # pose readers match, without waiting for the clock reader; created first, that one is
        # matched by then (measured: created last, tick 0's /clock was lost in 1 of 8 runs;
        # created first, in none of 8).
        for key in RECORDED:
            t = TOPICS[key]
            qos = qos_profile(replace(t.qos, depth=max(RECORDER_DEPTH, t.qos.depth)))
            qos.history = HistoryPolicy.KEEP_ALL  # see RECORDER_DEPTH
            name = self.names[key]
            self._subs[name] = self.create_subscription(
                msg_class(t), t.relative, partial(self._on_message, name), qos, raw=True)
        # Taken /clock last: see sweep.
        self._take_order = sorted(self._subs.items(), key=lambda item: item[0] == self.clock_topic)
        self.get_logger().info(f"recording {len(RECORDED)} topics to {bag_path}")

    def run(self, executor, stopped: Callable[[], bool]) -> None:
        """The node's loop under runtime.run_node. Poll: one wake-up per period takes every sample
        that arrived meanwhile (~20 us each), where an executor wake-up per sample costs ~300 us.
        spin_once(0) serves parameters."""
        while not stopped():
            time.sleep(self.poll_period)
            self.sweep()
            executor.spin_once(timeout_sec=0.0)
            self.maybe_flush()

    def destroy_node(self) -> None:
        """On every way out: take what the middleware still holds, then close the bag."""
        if rclpy.ok():
            drain(self)
        self.close()
        super().destroy_node()

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        """Executor callback (rare: the poll loop usually takes first); then take everything else."""
        self.sweep(pending=[(topic, data, info)])

    def sweep(self, max_passes: int = 50, pending: Iterable[Taken] = ()) -> int:
        """Take what every subscription holds, directly (no executor round per sample), and write it
        in order of reception; -> count.

        /clock is taken last in each pass: every /clock received before a sample taken earlier in
        the pass is then in hand when that sample's sim time is looked up (lockstep).
        """
        batch: list[Taken] = list(pending)
        for _ in range(max_passes):
            taken_this_pass = 0
            for name, sub in self._take_order:
                for _ in range(TAKE_BATCH):
                    try:
                        with sub.handle:
                            taken = sub.handle.take_message(sub.msg_type, True)
                    except InvalidHandle:
                        break
                    if taken is None:
                        break
                    batch.append((name, taken[0], taken[1]))
                    taken_this_pass += 1
            if not taken_this_pass:
                break
        batch.sort(key=lambda t: _received(t[2]))  # stable: take order among equal timestamps
        self.oldest_taken_ns = _received(batch[0][2]) if batch else None
        newest_clock = None
        for name, data, info in batch:
            self._record(name, data, info)
            if name == self.clock_topic:
                newest_clock = data
        if newest_clock is not None and self._clock_sources:
            set_sim_time(self._clock_sources, newest_clock)
        # What no later /clock released within HOLD_LIMIT goes out with the /clock in hand: a
        # /clock on its way, repaired included, arrives within that; with none coming (a stalled
        # plant) nothing waits longer, and the bag's close writes the run's last tick.
        self._release(held_before=time.monotonic() - HOLD_LIMIT)
        return len(batch)

    def _of_this_cell(self, topic: str, data: bytes) -> bool:
        """Whether a sample of a shared global topic comes from this cell: a diagnostic array
        with one of its status names, a parameter event of a node in its namespace."""
        key = self._shared.get(topic)
        if key is None:
            return True
        try:
            msg = deserialize(data, self._msgtype[topic])
        except Exception:
            return True  # malformed: recorded (and counted) as before
        if key == "diagnostics":
            return any(st.name in self._statuses for st in msg.status)
        return (msg.node.rsplit("/", 1)[0] or "/") == self.get_namespace()

    def _record(self, topic: str, data: bytes, info: dict) -> None:
        if not self._of_this_cell(topic, data):
            return
        received = _received(info)
        if self.sim:
            sent = int(info.get("source_timestamp") or 0) or received  # 0: this rmw gives none
            log = self._own_sim_time(topic, data)
            if topic == self.clock_topic:
                self._clock_at(sent, clock_ns(data))
            elif log is None and (not self._clock_sent or sent >= self._clock_sent[-1]):
                # No /clock sent after this sample is in hand yet, so the one sent just before it
                # may still be on its way (reception order is not send order across transports
                # and hosts): hold the sample until a later /clock arrives (or the bag closes).
                self._held.append((topic, data, info, sent, time.monotonic()))
                self.total += 1  # taken: counted now, written with the /clock that releases it
                return
            if log is None:
                log = self._sim_at(sent)
            self._write(topic, data, info, log, log)
            if topic == self.clock_topic:
                self._release(before=sent)
            return
        log = received or self.get_clock().now().nanoseconds  # 0: this rmw gives no receive time
        self._write(topic, data, info, log, int(info.get("source_timestamp") or 0) or log)

    def _release(self, before: int | None = None, held_before: float | None = None) -> None:
        """Write the held samples sent before `before` (or held since before `held_before`, a
        time.monotonic(); all when neither is given), at the sim time of the latest /clock sent
        before each: with one /clock writer, delivered in order, every such /clock is in hand once
        a later one is."""
        keep = []
        for topic, data, info, sent, held_at in self._held:
            if (before is None or sent < before) and (held_before is None or held_at < held_before):
                log = self._sim_at(sent)
                self._write(topic, data, info, log, log, counted=True)
            else:
                keep.append((topic, data, info, sent, held_at))
        self._held = keep

    def _write(self, topic: str, data: bytes, info: dict, log: int, publish: int, counted: bool = False) -> None:
        try:
            self.bag.write(topic, log, data, canon=self.canonical, publish_time_ns=publish,
                           sequence=int(info.get("publication_sequence_number") or 0))
        except Exception as exc:  # a malformed sample must not stop the recording
            self.errors[topic] = self.errors.get(topic, 0) + 1
            if self.errors[topic] == 1:
                self.get_logger().error(f"{topic}: sample not recorded: {exc}")
            return
        if not counted:
            self.total += 1

    # ---- sim time by send time --------------------------------------------------------------
    def _own_sim_time(self, topic: str, data: bytes) -> int | None:
        """The sim time a message names itself (wiring's Topic.sim_time), or None: the order in
        which two processes send is not determined, what a message says about itself is."""
        source = self._sim_time_source.get(topic, "clock")
        try:
            if source == "header":
                return clock_ns(data)  # a leading builtin_interfaces/Time, the same CDR as a Clock
            if source == "row0":
                return int(round(first_of_float64_array(data, self._store) * 1e9))
        except (struct.error, IndexError, ValueError, TypeError, OverflowError, SerdeError):
            return None  # malformed: fall back on the clock (the sample is recorded all the same)
        return None

    def _clock_at(self, sent: int, sim_ns: int) -> None:
        """Remember that sim time reached `sim_ns` (never backwards) at send time `sent`."""
        sim_ns = max(sim_ns, self._clock_sim[-1] if self._clock_sim else self._clock_floor)
        if self._clock_sent and sent < self._clock_sent[-1]:
            sent = self._clock_sent[-1]  # keep the history sorted (one /clock writer: never happens)
        self._clock_sent.append(sent)
        self._clock_sim.append(sim_ns)
        if len(self._clock_sent) > 2 * CLOCK_HISTORY:  # a sweep never spans this many ticks
            self._clock_floor = self._clock_sim[-CLOCK_HISTORY - 1]
            del self._clock_sent[:-CLOCK_HISTORY], self._clock_sim[:-CLOCK_HISTORY]

    def _sim_at(self, sent: int) -> int:
        """Sim time of the latest /clock sent at or before `sent` (0 before the first)."""
        i = bisect.bisect_right(self._clock_sent, sent)
        return self._clock_sim[i - 1] if i else self._clock_floor

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period:
            self.bag.flush()
            self._last_flush = now

    def close(self) -> dict[str, int]:
        self._release()
        if self.errors:
            self.bag.set_custom_data("par4.rejected_counts", json.dumps(self.errors, sort_keys=True))
        self.bag.close()
        counts = dict(self.bag.counts)
        summary = ", ".join(f"{k}={v}" for k, v in counts.items())
        self.get_logger().info(f"bag closed, {sum(counts.values())} messages: {summary}")
        return counts


def parse_metadata(text: str) -> dict[str, str]:
    try:
        doc = json.loads(text or "{}")
    except json.JSONDecodeError as exc:
        raise BagError(f"parameter metadata is not JSON: {exc}") from exc
    if not isinstance(doc, dict):
        raise BagError("parameter metadata must be a JSON object")
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in doc.items()}


def drain(rec: Recorder, settle_s: float = 0.05, limit_s: float = 10.0) -> None:
    """Take what the middleware already holds, until a short settle brings nothing new. In a graph
    that still runs (a recorder stopped mid-run) new samples never stop coming: once a sweep holds
    only samples received after the stop, what was there at the stop is in, and the recorder goes
    (before, it followed a fast lockstep run for up to `limit_s` instead of ending)."""
    stop_ns = time.time_ns()  # rmw's received timestamps are system time
    deadline = time.monotonic() + limit_s
    while rec.sweep() and time.monotonic() < deadline:
        if rec.oldest_taken_ns is not None and rec.oldest_taken_ns > stop_ns:
            break
        time.sleep(settle_s)


def clock_ns(data: bytes) -> int:
    """rosgraph_msgs/Clock CDR -> ns (4-byte encapsulation header, int32 sec, uint32 nanosec)."""
    little = data[1] == 1  # CDR_LE
    sec, nsec = struct.unpack("<iI" if little else ">iI", data[4:12])
    return sec * 1_000_000_000 + nsec


def _overrides(user_args: list[str]) -> list[Parameter]:
    """`par4 record BAG [--metadata JSON]` -> parameter overrides (same names as -p)."""
    parser = argparse.ArgumentParser(prog="par4 record", description=__doc__.splitlines()[0])
    parser.add_argument("bag_path", nargs="?", help="bag directory to create")
    parser.add_argument("--metadata", help="JSON object stored in the bag's custom_data")
    ns = parser.parse_args(user_args)
    out = []
    for name in ("bag_path", "metadata"):
        value = getattr(ns, name)
        if value is not None:
            out.append(Parameter(name, value=value))
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "recorder":  # `par4 record` / `par4 node recorder` pass the program name
        argv = argv[1:]
    args = ["recorder", *argv]
    overrides = _overrides(remove_ros_args(args)[1:])
    # run_node's signal handling, not rclpy's: rclpy shuts the context down on SIGINT/SIGTERM, after
    # which the samples already received by DDS can no longer be taken. Here a signal only ends the
    # poll loop (Recorder.run); destroy_node drains, then closes the bag.
    return run_node(partial(Recorder, parameter_overrides=overrides), args, refused={BagError: 2})


if __name__ == "__main__":
    end_process(main())
