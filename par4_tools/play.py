"""`par4 play BAG [--rate R] [--loop] [--clock] [--topics T ...] [--prefix /NS | --allow-live]`: replay.

Each topic is published as the raw CDR stored in the bag (rclpy 7.1's Publisher.publish takes
`bytes` and hands them to the middleware unchanged), with the QoS recorded as offered for that topic
(latched topics stay latched). Timing: the gaps between log times, divided by `rate`. With `--clock`,
/clock is published from the bag's log times (at `--clock-hz`) and the bag's own /clock messages
are not replayed, so there is a single clock source. Ctrl-C or SIGTERM stops between messages.

Safety: a bag holds /par4/torque_command and /par4/joint_states; replayed on a live cell they would
be obeyed. So by default the player first listens for `--discovery-wait` s and refuses (exit 3) if
a live graph is there: any subscriber on the command topic (a drive bridge) or any other publisher
on a topic it would publish (but /parameter_events, which every ROS node publishes); it keeps
checking once a second while it plays and stops (exit 3) if one appears. `--prefix /ns` publishes
every topic (and --clock's /clock) under /ns instead, which no live node listens to, and skips the
check; `--allow-live` plays on the live names anyway.
A bag that needs repair (a killed recording) is refused with the `par4 bag repair` command to run.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from par4_msgs_py.convert import qos_profile
from par4_msgs_py.runtime import run_node
from par4_msgs_py.wiring import TOPICS, topic_name

from .bag import BagError, cell_of, connection_qos, iter_raw, needs_repair, read_info

CLOCK_TOPIC = TOPICS["clock"].name  # the default cell's (a bag names its own cell: cell_names)
COMMAND_TOPIC = TOPICS["torque_command"].name  # what a drive bridge obeys
PARAMETER_EVENTS = TOPICS["parameter_events"].name
RECHECK_PERIOD = 1.0  # s between live-graph checks while playing
NAME_GRACE = 2.0  # s to wait for a discovered endpoint's node name before refusing without it
UNKNOWN = "_UNKNOWN_"  # in rmw's placeholder node name / namespace, before the name is discovered
REFUSED = 3  # exit status when a live graph is present


class LiveGraph(BagError):
    """A live graph would hear the replay; the message says who and how to play safely."""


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
    p.add_argument("--prefix", default="", metavar="/NS",
                   help="publish every topic under this namespace (e.g. /replay): never reaches a live cell")
    p.add_argument("--allow-live", action="store_true",
                   help="play on the live topic names even if a live graph (drive bridge, publishers) is there")
    p.add_argument("--discovery-wait", type=float, default=2.0, metavar="S",
                   help="listen this long for a live graph before the first message (default 2)")
    p.add_argument(
        "--delay", type=float, default=0.0, metavar="S",
        help="wait S s before the first message (after --wait-for-subscribers): a writer can see a "
             "subscriber before that subscriber knows the writer, and volatile samples sent in that "
             "gap are not delivered",
    )
    ns = p.parse_args(argv)
    if ns.rate <= 0:
        p.error("--rate must be > 0")
    if ns.prefix and (not ns.prefix.startswith("/") or ns.prefix.rstrip("/") == ""):
        p.error("--prefix must be an absolute namespace such as /replay")
    if ns.prefix and ns.allow_live:
        p.error("--prefix never reaches the live graph; --allow-live has nothing to allow")
    ns.prefix = ns.prefix.rstrip("/")
    return ns


def live_graph(node: Node, topics: list[str], command: str = COMMAND_TOPIC) -> list[str]:
    """Who would hear a replay on `topics` (live names): subscribers of the command topic, other
    nodes' publishers on the topics; one line each, [] when the graph is quiet."""
    me = (node.get_name(), node.get_namespace())
    found = []

    def others(infos) -> list[str]:
        names = {f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos
                 if (i.node_name, i.node_namespace) != me}
        return sorted(names)

    drives = others(node.get_subscriptions_info_by_topic(command))
    if drives:
        found.append(f"{command} is subscribed by {', '.join(drives)} (a drive bridge obeys it)")
    for t in topics:
        if t == PARAMETER_EVENTS:
            continue  # every ROS node publishes it: its publishers say nothing about a cell
        pubs = others(node.get_publishers_info_by_topic(t))
        if pubs:
            found.append(f"{t} is published by {', '.join(pubs)}")
    return found


def refuse_if_live(node: Node, topics: list[str], wait: float, stopped: Callable[[], bool],
                   command: str = COMMAND_TOPIC) -> None:
    """Listen up to `wait` s; LiveGraph as soon as a live graph shows up."""
    deadline = time.monotonic() + wait
    while True:
        found = live_graph(node, topics, command)
        if found:
            # An endpoint is known before its node's name (that comes in a separate discovery
            # message): give the names a moment, to say who is there.
            named_by = time.monotonic() + NAME_GRACE
            while any(UNKNOWN in line for line in found) and time.monotonic() < named_by:
                time.sleep(0.05)
                found = live_graph(node, topics, command) or found
            raise LiveGraph(
                "refusing to play: a live graph would hear it:\n  " + "\n  ".join(found)
                + "\nUse --prefix /replay to publish under a namespace no live node listens to, or "
                "--allow-live if you mean to drive it.")
        if stopped() or time.monotonic() >= deadline:
            return
        time.sleep(0.1)


def cell_names(path: Path) -> tuple[str, str]:
    """The clock and command topics of the cell the bag was recorded in (a namespaced cell's
    /cell2/clock and /cell2/par4/torque_command: the bag holds its topics under their real names)."""
    cell = cell_of(read_info(path).custom_data)
    return topic_name("clock", cell), topic_name("torque_command", cell)


def bag_topics(ns: argparse.Namespace) -> tuple[list[str], dict]:
    """The bag's topics to replay (live names) and its recorded types and QoS; BagError if unusable."""
    reason = needs_repair(ns.bag)
    if reason:
        raise BagError(f"{ns.bag}: {reason}; run `par4 bag repair {ns.bag}` first")
    qos = connection_qos(ns.bag)
    wanted = set(ns.topics) if ns.topics else set(qos)
    if ns.clock:
        wanted.discard(cell_names(ns.bag)[0])
    missing = wanted - set(qos)
    if missing:
        raise BagError(f"{ns.bag} has no topic {sorted(missing)}")
    return sorted(wanted), qos


class Player:
    def __init__(self, node: Node, ns: argparse.Namespace, stopped: Callable[[], bool]) -> None:
        self.node, self.ns, self.stopped = node, ns, stopped
        self.topics, qos = bag_topics(ns)
        self.guarded = not ns.prefix and not ns.allow_live
        self.clock_topic, self.command_topic = cell_names(ns.bag)
        try:
            self.pubs: dict[str, Publisher] = {
                t: node.create_publisher(ros_class(qos[t][0]), self.out(t), qos_profile(qos[t][1]))
                for t in self.topics
            }
            self.clock_pub = (node.create_publisher(Clock, self.out(self.clock_topic), qos_profile(TOPICS["clock"].qos))
                              if ns.clock else None)
        except (ValueError, TypeError) as exc:  # rclpy refuses an invalid (prefixed) topic name
            raise BagError(f"cannot publish under --prefix {ns.prefix!r}: {exc}") from exc
        self.published = 0
        self.last_clock = 0
        self.next_check = time.monotonic() + RECHECK_PERIOD

    def out(self, topic: str) -> str:
        """The name a bag topic is published on: under --prefix, else its own."""
        return self.ns.prefix + topic

    @property
    def live_topics(self) -> list[str]:
        return self.topics + ([self.clock_topic] if self.clock_pub is not None else [])

    def check_live(self) -> None:
        """While playing on live names: stop (LiveGraph) if a live graph has appeared."""
        now = time.monotonic()
        if self.guarded and now >= self.next_check:
            self.next_check = now + RECHECK_PERIOD
            refuse_if_live(self.node, self.live_topics, 0.0, self.stopped, self.command_topic)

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
                self.check_live()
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


class PlayNode(Node):
    """The player as a node under runtime.run_node: refuse a live graph, then play (run)."""

    def __init__(self, ns: argparse.Namespace) -> None:
        super().__init__(f"par4_play_{os.getpid()}")  # unique: a second player is another node to refuse for
        self.ns = ns

    def run(self, executor, stopped: Callable[[], bool]) -> None:
        ns = self.ns
        topics, _ = bag_topics(ns)
        if not ns.prefix and not ns.allow_live:
            clock, command = cell_names(ns.bag)
            refuse_if_live(self, topics + ([clock] if ns.clock else []), ns.discovery_wait, stopped, command)
        player = Player(self, ns, stopped)
        if ns.wait_for_subscribers > 0 and not player.wait_for_subscribers(ns.wait_for_subscribers):
            self.get_logger().warning("not every topic has a subscriber; playing anyway")
        deadline = time.monotonic() + ns.delay
        while not stopped() and time.monotonic() < deadline:
            time.sleep(0.05)
        while not stopped():
            player.play_once()
            if not ns.loop or player.published == 0:
                break
        if not stopped():
            player.finish()
        self.get_logger().info(f"published {player.published} messages")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ["play", *argv]
    ns = parse_args(remove_ros_args(args)[1:])
    return run_node(partial(PlayNode, ns), args, refused={LiveGraph: REFUSED, BagError: 2})


if __name__ == "__main__":
    sys.exit(main())
