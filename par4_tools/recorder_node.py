"""`recorder` node: every topic of wiring.RECORDED into one rosbag2 MCAP bag (see par4_tools.bag).

Usage: ``recorder --ros-args -p bag_path:=runs/x [-p metadata:='{"case": "1"}'] [-p use_sim_time:=true]``
or ``par4 record BAG [--metadata JSON]``.

Log time: the reception time. Without use_sim_time, the node clock (system time). With it, the
latest /clock sample the recorder has taken (it takes /clock first in every sweep), so the bag's
time axis is the simulation's and `par4 play --clock` reproduces it; samples that arrive before the
first /clock are NOT dropped: they get log time 0, the simulation's start (every subscription exists
from start-up, independent of the clock). Samples are taken every `poll_period` (20 ms wall), so a
log time can be late by the sim time of one poll period; the report's time axis comes from the
stamps inside the messages, not from log times.

Determinism: payloads are re-encoded through the typestore (`canonical`, default on), because Fast
DDS delivers stale bytes in CDR alignment padding; identical lockstep runs then give identical
payload bytes. Log times are reception times and may differ between runs.

Nothing lost: subscriptions are reliable KEEP_ALL (a sample the middleware acknowledged is never
overwritten before it is taken; only a publisher's own history depth can drop samples, e.g. /clock
published with depth 10 under load) and are emptied every
`poll_period` by direct takes (an executor wake-up per sample costs ~300 us of CPU, a take ~20 us).
SIGINT/SIGTERM end the loop; the recorder drains what the middleware holds, then closes the bag
(summary + metadata.yaml). Per topic counts go to the log, to custom_data["par4.message_counts"] and
to the sidecar par4_recorder.json (also rewritten at every flush). Chunks close at `chunk_kib` KiB
or every `flush_period` s, whichever comes first: after a SIGKILL at most that much is lost (see
bag.recover / bag.reindex).
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time
from contextlib import ExitStack
from dataclasses import replace
from functools import partial

import rclpy
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args

from par4_msgs_py.convert import msg_class, qos_profile
from par4_msgs_py.runtime import stop_on_signals
from par4_msgs_py.wiring import RECORDED, TOPICS

from .bag import DEFAULT_CHUNK_BYTES, BagError, BagWriter, git_revision

CLOCK_TOPIC = TOPICS["clock"].name
# Reader history: KEEP_ALL. With KEEP_LAST 1000 a burst of more than 1000 samples on one topic
# between two polls overwrote samples the reader had already acknowledged (measured: 300 of a
# 1300-sample burst lost); with KEEP_ALL nothing acknowledged is dropped. The depth is kept for
# QoS introspection only.
RECORDER_DEPTH = 1000
TAKE_BATCH = 200  # extra samples taken per callback (see Recorder._on_message)


class Recorder(Node):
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
        self._sim_now = 0
        custom["par4.log_time"] = "latest /clock taken (0 before the first)" if self.sim else "system_time"
        self.bag = BagWriter(bag_path, custom, chunk_bytes=chunk_kib * 1024)
        self.total = 0
        self.errors: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self._subs: dict[str, Subscription] = {}
        for key in sorted(RECORDED, key=lambda k: TOPICS[k].name != CLOCK_TOPIC):
            t = TOPICS[key]
            # Offered QoS recorded = the wiring's (every publisher uses it): deterministic connection
            # order and a connection even for a topic that never speaks.
            self.bag.add_topic(t.name, t.type, t.qos)
            qos = qos_profile(replace(t.qos, depth=max(RECORDER_DEPTH, t.qos.depth)))
            qos.history = HistoryPolicy.KEEP_ALL  # see RECORDER_DEPTH
            self._subs[t.name] = self.create_subscription(
                msg_class(t), t.name, partial(self._on_message, t.name), qos, raw=True)
        self.get_logger().info(f"recording {len(RECORDED)} topics to {bag_path}")

    def _on_message(self, topic: str, data: bytes) -> None:
        """Executor callback (rare: the poll loop usually takes first); then take everything else."""
        self._record(topic, data)
        self.sweep()

    def sweep(self, max_passes: int = 50) -> int:
        """Take what every subscription holds, directly (no executor round per sample); -> count.

        /clock goes first, so that a sample logged in sim time carries the latest clock.
        """
        n = 0
        for _ in range(max_passes):
            taken_this_pass = 0
            for name, sub in self._subs.items():
                for _ in range(TAKE_BATCH):
                    try:
                        with sub.handle:
                            taken = sub.handle.take_message(sub.msg_type, True)
                    except InvalidHandle:
                        break
                    if taken is None:
                        break
                    self._record(name, taken[0])
                    taken_this_pass += 1
            n += taken_this_pass
            if not taken_this_pass:
                break
        return n

    def _record(self, topic: str, data: bytes) -> None:
        if topic == CLOCK_TOPIC and self.sim:
            self._sim_now = max(self._sim_now, clock_ns(data))
        stamp = self._sim_now if self.sim else self.get_clock().now().nanoseconds
        try:
            self.bag.write(topic, stamp, data, canon=self.canonical)
        except Exception as exc:  # a malformed sample must not stop the recording
            self.errors[topic] = self.errors.get(topic, 0) + 1
            if self.errors[topic] == 1:
                self.get_logger().error(f"{topic}: sample not recorded: {exc}")
            return
        self.total += 1

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period:
            self.bag.flush()
            self._last_flush = now

    def close(self) -> dict[str, int]:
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
    """Take what the middleware already holds, until a short settle brings nothing new."""
    deadline = time.monotonic() + limit_s
    while rec.sweep() and time.monotonic() < deadline:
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
    # Our own handlers instead of rclpy's: rclpy shuts the context down on SIGINT/SIGTERM, after
    # which the samples already received by DDS can no longer be taken. Here a signal only ends the
    # spin loop; we drain, then close the bag.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = ExitStack()
    stop = signals.enter_context(stop_on_signals())
    rec: Recorder | None = None
    executor = SingleThreadedExecutor()
    code = 0
    try:
        rec = Recorder(parameter_overrides=overrides)
        executor.add_node(rec)
        while not stop and rclpy.ok():
            # Poll: one wake-up per period takes every sample that arrived meanwhile (~20 us each),
            # where an executor wake-up per sample costs ~300 us. spin_once(0) serves parameters.
            time.sleep(rec.poll_period)
            rec.sweep()
            executor.spin_once(timeout_sec=0.0)
            rec.maybe_flush()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BagError as exc:
        print(f"[recorder] {exc}", file=sys.stderr)
        code = 2
    finally:
        if rec is not None:
            if rclpy.ok():
                drain(rec)
            rec.close()
            executor.remove_node(rec)
            rec.destroy_node()
        executor.shutdown()
        signals.close()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
