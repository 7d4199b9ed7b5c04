#!/usr/bin/env python3
"""The per-message costs behind issue 9's byte paths, warm and in one process, side by side.
Prints figures, asserts nothing.

    .venv/bin/python bench/bench_cdr.py [--n 5000]

- the recorder's canonical CDR: walking the bytes (par4_tools.cdr_canon) against the typestore
  round trip it replaces, for a joint state and a controller state;
- a joint state and a command as the loop nodes publish them: filled from a template
  (par4_msgs_py.cdr) against built as a message object and serialised by rclpy;
- a suppressed throttled warning: rclpy's throttle_duration_sec against LogThrottle.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from par4_msgs_py import cdr, convert  # noqa: E402
from par4_msgs_py.throttle import LogThrottle  # noqa: E402
from par4_msgs_py.wiring import COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT  # noqa: E402
from par4_tools import bag  # noqa: E402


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
    a = us(lambda: raw_js(stamp, q, q, q), n)
    b = us(lambda: serialize_message(convert.joint_state(stamp, q, q, q)), n)
    print(f"joint state to publish: template {a:.1f} us, message object + rclpy serialisation {b:.1f} us "
          f"({b / a:.1f}x)")
    a = us(lambda: raw_cmd(q), n)
    b = us(lambda: serialize_message(convert.pack(COMMAND_LAYOUT, q)), n)
    print(f"command to publish: template {a:.1f} us, message object + rclpy serialisation {b:.1f} us ({b / a:.1f}x)")
    import rclpy

    rclpy.init()
    node = rclpy.create_node("bench_cdr")
    log, due = node.get_logger(), LogThrottle(3600.0).due
    log.warning("bench_cdr: one warning (the rest are suppressed)", throttle_duration_sec=3600.0)
    due("x")
    a = us(lambda: log.warning("suppressed", throttle_duration_sec=3600.0), max(1, n // 10))
    b = us(lambda: due("x") and log.warning("suppressed"), n)
    print(f"suppressed throttled warning: rclpy {a:.1f} us, LogThrottle {b:.2f} us")
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
