#!/usr/bin/env python3
"""The per-message costs behind issue 9's byte paths, warm and in one process, side by side.
Prints figures, asserts nothing.

    .venv/bin/python bench/bench_cdr.py [--n 5000]

- the recorder's canonical CDR: walking the bytes (par4_tools.cdr_canon) against the typestore
  round trip it replaces, for a joint state and a controller state; and a joint state in the
  plant's own template layout, kept as it is, against walked;
- a joint state and a command as the loop nodes publish them: filled from a template
  (par4_msgs_py.cdr) against built as a message object and serialised by rclpy; the command as
  the bridge reads it (cdr.ArrayReader: struct) against numpy's frombuffer and isfinite;
- a suppressed throttled warning: rclpy's throttle_duration_sec against LogThrottle;
- the node clock read: rclpy's clock.now() against runtime.NodeTime; inspect.signature of a
  timer callback, which rclpy's executors ask at every call: a bound method against a function
  with __signature__ set;
- /clock for N nodes on sim time in one process (composition): rclpy's TimeSource per node
  against par4's one shared raw reader (runtime.share_sim_clock), per tick published and taken
  by the EventsExecutor, the publish included, in fresh contexts one after the other.
"""

from __future__ import annotations

import argparse
import inspect
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from par4_msgs_py import cdr, convert, runtime  # noqa: E402
from par4_msgs_py.throttle import LogThrottle  # noqa: E402
from par4_msgs_py.wiring import COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT  # noqa: E402
from par4_tools import bag, cdr_canon  # noqa: E402


def us(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    n = ap.parse_args().n
    stamp, q = Time(sec=12, nanosec=345), np.linspace(0.1, 0.4, 4)
    js = bytes(serialize_message(convert.joint_state(stamp, q, q, q)))
    cs = bytes(serialize_message(convert.pack(CONTROLLER_STATE_LAYOUT, np.zeros(CONTROLLER_STATE_LAYOUT.shape))))
    for name, raw, t in (("joint state", js, "sensor_msgs/msg/JointState"),
                         ("controller state", cs, "std_msgs/msg/Float64MultiArray")):
        walk, trip = us(lambda: bag.canonical(raw, t), n), us(lambda: bag.round_trip(raw, t), n)  # noqa: B023
        print(f"canonical CDR, {name}: walk {walk:.1f} us, round trip {trip:.1f} us ({trip / walk:.1f}x)")
    raw_js, raw_cmd = cdr.RawJointState(), cdr.RawPacker(COMMAND_LAYOUT)
    own = raw_js(stamp, q, q, q)  # the plant's own bytes: canonical as they come (bag._own_layouts)
    kept, walked = us(lambda: bag.canonical(own, "sensor_msgs/msg/JointState"), n), \
        us(lambda: cdr_canon.canonical(own, "sensor_msgs/msg/JointState", bag.typestore()), n)
    print(f"canonical CDR, joint state in the plant's own layout: kept as it is {kept:.1f} us, walked {walked:.1f} us "
          f"({walked / kept:.1f}x)")
    a = us(lambda: raw_js(stamp, q, q, q), n)
    b = us(lambda: serialize_message(convert.joint_state(stamp, q, q, q)), n)
    print(f"joint state to publish: template {a:.1f} us, message object + rclpy serialisation {b:.1f} us "
          f"({b / a:.1f}x)")
    a = us(lambda: raw_cmd(q), n)
    b = us(lambda: serialize_message(convert.pack(COMMAND_LAYOUT, q)), n)
    print(f"command to publish: template {a:.1f} us, message object + rclpy serialisation {b:.1f} us ({b / a:.1f}x)")
    cmd, read_cmd = raw_cmd(q), cdr.ArrayReader(COMMAND_LAYOUT)
    at = raw_cmd.at[0]

    def by_numpy() -> np.ndarray:  # the bridge's former read: frombuffer, then numpy's isfinite
        data = np.frombuffer(cmd, dtype="<f8", count=COMMAND_LAYOUT.size, offset=at).astype(np.float64)
        if not np.isfinite(data).all():
            raise cdr.LayoutError("non-finite value in array")
        return data.reshape(COMMAND_LAYOUT.shape)

    a, b = us(lambda: read_cmd(cmd), n), us(by_numpy, n)
    print(f"command read by the bridge: struct + math.isfinite {a:.1f} us, numpy frombuffer + isfinite {b:.1f} us "
          f"({b / a:.1f}x)")
    import rclpy

    rclpy.init()
    node = rclpy.create_node("bench_cdr")
    log, due = node.get_logger(), LogThrottle(3600.0).due
    log.warning("bench_cdr: one warning (the rest are suppressed)", throttle_duration_sec=3600.0)
    due("x")
    a = us(lambda: log.warning("suppressed", throttle_duration_sec=3600.0), max(1, n // 10))
    b = us(lambda: due("x") and log.warning("suppressed"), n)
    print(f"suppressed throttled warning: rclpy {a:.1f} us, LogThrottle {b:.2f} us")
    clock, node_time = node.get_clock(), runtime.NodeTime(node.get_clock())
    a, b = us(lambda: clock.now().nanoseconds, n), us(node_time.ns, n)
    print(f"node clock read (ROS time, no override): clock.now().nanoseconds {a:.1f} us, runtime.NodeTime {b:.2f} us "
          f"({a / b:.0f}x)")
    sig = inspect.Signature()

    def given() -> None:
        pass

    given.__signature__ = sig
    a, b = us(lambda: inspect.signature(node.destroy_node).parameters, n), us(lambda: inspect.signature(given), n)
    print(f"inspect.signature of a timer callback (rclpy asks it at every call): bound method {a:.1f} us, "
          f"function with __signature__ {b:.1f} us")
    node.destroy_node()
    rclpy.try_shutdown()
    for nodes in (1, 2, 3):
        own, shared = clock_cost(nodes, False, n // 2), clock_cost(nodes, True, n // 2)
        print(f"/clock for {nodes} node(s) on sim time: a TimeSource each {own:.1f} us, one shared raw reader "
              f"{shared:.1f} us a tick ({own / shared:.1f}x; CPU time, the publish included)")
    return 0


def clock_cost(count: int, share: bool, ticks: int) -> float:
    """CPU us per /clock tick: published raw, then every node's clock set through the executor."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from par4_msgs_py import runtime

    rclpy.init()
    try:
        nodes = [Node(f"bench_clock{i}", parameter_overrides=[Parameter("use_sim_time", value=True)])
                 for i in range(count)]
        source = Node("bench_clock_source")
        if share:
            runtime.share_sim_clock(nodes)
        readers = sum(sub.topic_name == "/clock" for node in nodes for sub in node.subscriptions)
        executor = EventsExecutor()
        for node in (*nodes, source):
            executor.add_node(node)
        pub = source.create_publisher(Clock, "/clock", 10)
        for _ in range(40):  # discovery between the process's own endpoints
            executor.spin_once(timeout_sec=0.02)
        t0 = time.thread_time()
        for k in range(1, ticks + 1):
            pub.publish(cdr.raw_clock(Time(sec=k, nanosec=0)))
            for _ in range(readers):
                executor.spin_once(timeout_sec=0.01)
        spent = (time.thread_time() - t0) / ticks * 1e6
        if any(node.get_clock().now().nanoseconds != ticks * 1_000_000_000 for node in nodes):
            raise SystemExit("bench_cdr: a clock did not follow /clock")
        executor.shutdown()
        for node in (*nodes, source):
            node.destroy_node()
        return spent
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
