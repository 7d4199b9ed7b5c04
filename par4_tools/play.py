"""`par4 play BAG [--rate R] [--loop] [--clock] [--topics T ...] [--delay S]`: republish a bag.

Each topic is published as the raw CDR stored in the bag (rclpy 7.1's Publisher.publish takes
`bytes` and hands them to the middleware unchanged), with the QoS recorded as offered for that topic
(latched topics stay latched). Timing: the gaps between log times, divided by `rate`. With `--clock`,
/clock is published from the bag's log times (at `--clock-hz`) and the bag's own /clock messages
are not replayed, so there is a single clock source. Ctrl-C or SIGTERM stops between messages.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from par4_msgs_py.convert import qos_profile
from par4_msgs_py.runtime import stop_on_signals
from par4_msgs_py.wiring import TOPICS

from .bag import BagError, connection_qos, iter_raw

CLOCK_TOPIC = TOPICS["clock"].name


def ros_class(msgtype: str) -> type:
    """'pkg/msg/Type' -> the rclpy message class (which must be importable)."""
    pkg, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise BagError(f"cannot publish {msgtype}: its Python message package is not installed") from exc


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="par4 play", description=__doc__.splitlines()[0])
    p.add_argument("bag", type=Path)
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--clock", action="store_true", help="publish /clock from the bag's log times")
    p.add_argument("--clock-hz", type=float, default=100.0, help="/clock rate with --clock (default 100)")
    p.add_argument("--topics", nargs="+", help="replay only these topics")
    p.add_argument(
        "--wait-for-subscribers", type=float, default=0.0, metavar="TIMEOUT",
        help="wait up to TIMEOUT s until every topic has a subscriber before starting",
    )
    p.add_argument(
        "--delay", type=float, default=0.0, metavar="S",
        help="wait S s before the first message (after --wait-for-subscribers): a writer can see a "
             "subscriber before that subscriber knows the writer, and volatile samples sent in that "
             "gap are not delivered",
    )
    ns = p.parse_args(argv)
    if ns.rate <= 0:
        p.error("--rate must be > 0")
    return ns


class Player:
    def __init__(self, node: Node, ns: argparse.Namespace, stopped: Callable[[], bool]) -> None:
        self.node, self.ns, self.stopped = node, ns, stopped
        qos = connection_qos(ns.bag)
        wanted = set(ns.topics) if ns.topics else set(qos)
        if ns.clock:
            wanted.discard(CLOCK_TOPIC)
        missing = wanted - set(qos)
        if missing:
            raise BagError(f"{ns.bag} has no topic {sorted(missing)}")
        self.topics = sorted(wanted)
        self.pubs: dict[str, Publisher] = {
            t: node.create_publisher(ros_class(qos[t][0]), t, qos_profile(qos[t][1])) for t in self.topics
        }
        self.clock_pub = (
            node.create_publisher(Clock, CLOCK_TOPIC, qos_profile(TOPICS["clock"].qos)) if ns.clock else None
        )
        self.published = 0
        self.last_clock = 0

    def wait_for_subscribers(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not self.stopped() and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                return True
            time.sleep(0.05)
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        assert self.clock_pub is not None
        bag_ns = max(bag_ns, self.last_clock)
        self.last_clock = bag_ns
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
        self.clock_pub.publish(msg)

    def play_once(self) -> None:
        """One pass through the bag, paced on a monotonic clock from the first message."""
        start_wall: float | None = None
        t0 = 0
        clock_period = 1.0 / self.ns.clock_hz
        next_clock = 0.0
        for m in iter_raw(self.ns.bag, self.topics):
            if start_wall is None:
                start_wall, t0 = time.monotonic(), m.log_time_ns
            due = start_wall + (m.log_time_ns - t0) / 1e9 / self.ns.rate
            while True:
                if self.stopped():
                    return
                now = time.monotonic()
                if self.clock_pub is not None and now >= next_clock:
                    # Never past the next message's log time: /clock stays monotonic.
                    bag_now = t0 + int(max(0.0, now - start_wall) * self.ns.rate * 1e9)
                    self._publish_clock(min(bag_now, m.log_time_ns))
                    next_clock = now + clock_period
                if now >= due:
                    break
                wake = min(due, next_clock) if self.clock_pub is not None else due
                time.sleep(min(0.1, max(0.0, wake - now)))
            if self.clock_pub is not None:
                self._publish_clock(m.log_time_ns)  # the clock is never behind a message it carries
            self.pubs[m.topic].publish(m.data)
            self.published += 1

    def finish(self, timeout: float = 5.0) -> None:
        """Let reliable subscribers acknowledge the tail before the publishers disappear."""
        for p in self.pubs.values():
            p.wait_for_all_acked(Duration(seconds=timeout))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ["play", *argv]
    ns = parse_args(remove_ros_args(args)[1:])
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = ExitStack()
    stop = signals.enter_context(stop_on_signals())
    node = Node("player")
    code = 0
    try:
        player = Player(node, ns, lambda: bool(stop))
        if ns.wait_for_subscribers > 0 and not player.wait_for_subscribers(ns.wait_for_subscribers):
            node.get_logger().warning("not every topic has a subscriber; playing anyway")
        deadline = time.monotonic() + ns.delay
        while not stop and time.monotonic() < deadline:
            time.sleep(0.05)
        while not stop:
            player.play_once()
            if not ns.loop or player.published == 0:
                break
        if not stop:
            player.finish()
        node.get_logger().info(f"published {player.published} messages")
    except BagError as exc:
        print(f"[play] {exc}", file=sys.stderr)
        code = 2
    finally:
        node.destroy_node()
        signals.close()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
