#!/usr/bin/env python3
"""How long the controller takes to read a plan: a 40 s JointTrajectory (8001 points at 5 ms),
read the way it was (rclpy's deserialisation into Python objects, then arrays) against the way it
is (the raw CDR read straight into arrays: convert.trajectory_from_cdr), in one run, alternating;
then the longest stretch of that reading between two of its pauses; and the writing side, what
the trajectory generator publishes: message objects built and serialised by rclpy against
convert.trajectory_cdr; and the generator's ends of its IK round trip: the request built from
lists against array rows, an answer's field read as an array of the list against a buffer join.
Prints figures, asserts nothing.

    .venv/bin/python bench/bench_plan.py [--reps 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from par4_control.nodes.controller_node import reference_from_cdr  # noqa: E402
from par4_msgs_py.wiring import JOINT_NAMES  # noqa: E402


def by_objects(raw: bytes) -> tuple[np.ndarray, ...]:
    """The former path: deserialise, then one array per field from the point objects."""
    msg = deserialize_message(raw, JointTrajectory)
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    return t, *(np.array([getattr(p, f) for p in msg.points], dtype=float)
                for f in ("positions", "velocities", "accelerations"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    n = 8001
    q = 0.1 * np.sin(np.outer(np.arange(n) * 0.005, np.ones(4)))
    msg = JointTrajectory(joint_names=list(JOINT_NAMES))
    msg.points = [JointTrajectoryPoint(positions=q[k].tolist(), velocities=q[k].tolist(), accelerations=q[k].tolist(),
                                       time_from_start=Duration(sec=k // 200, nanosec=(k % 200) * 5_000_000))
                  for k in range(n)]
    raw = serialize_message(msg)
    old, new = [], []
    for _ in range(args.reps):
        t0 = time.perf_counter()
        by_objects(raw)
        t1 = time.perf_counter()
        reference_from_cdr(raw)
        new.append(time.perf_counter() - t1)
        old.append(t1 - t0)
    o, w = np.median(old) * 1e3, np.median(new) * 1e3
    print(f"plan of {n} points ({len(raw)} bytes), median of {args.reps}: deserialised into objects then arrays "
          f"{o:.1f} ms, raw CDR into arrays {w:.1f} ms ({o / w:.1f}x)")
    # What a real-time loop feels: the longest stretch of reading between two pauses (each pause is
    # where the controller lets a tick run), the tail after the last one included.
    stretches, marks = [], []
    pause = lambda: marks.append(time.perf_counter())  # noqa: E731
    for _ in range(args.reps):
        marks.clear()
        pause()
        reference_from_cdr(raw, pause)
        pause()
        stretches.append(float(np.max(np.diff(marks))) * 1e3)
    print(f"longest stretch between pauses (what a tick may wait): median {np.median(stretches):.2f} ms, "
          f"max {max(stretches):.2f} ms, {len(marks) - 2} pauses")
    from par4_control.nodes.trajectory_node import trajectory_msg
    from par4_msgs_py.convert import trajectory_cdr

    t = np.arange(n) * 0.005
    built, written = [], []
    for _ in range(args.reps):
        t0 = time.perf_counter()
        serialize_message(trajectory_msg(JOINT_NAMES, t, q, q, q))
        t1 = time.perf_counter()
        trajectory_cdr(0, 0, "", JOINT_NAMES, t, q, q, q)
        written.append(time.perf_counter() - t1)
        built.append(t1 - t0)
    b, w = np.median(built) * 1e3, np.median(written) * 1e3
    print(f"plan to publish, median of {args.reps}: message objects + rclpy serialisation {b:.1f} ms, "
          f"trajectory_cdr {w:.1f} ms ({b / w:.1f}x)")
    # The IK round trip's two ends in the generator: its request built, the answer's fields read.
    from par4_msgs_py.convert import point_field

    def request_by_lists() -> JointTrajectory:  # the former build: lists, checked value by value
        out = JointTrajectory(joint_names=list(JOINT_NAMES))
        out.points = [JointTrajectoryPoint(positions=p, velocities=p, accelerations=p,
                                           time_from_start=Duration(sec=int(tk // 1), nanosec=int(round(tk % 1 * 1e9))))
                      for tk, p in zip(t.tolist(), q.tolist(), strict=True)]
        return out

    answer = deserialize_message(raw, JointTrajectory).points
    lists, rows, arrays, joined = [], [], [], []
    for _ in range(args.reps):
        t0 = time.perf_counter()
        request_by_lists()
        t1 = time.perf_counter()
        trajectory_msg(JOINT_NAMES, t, q, q, q)
        t2 = time.perf_counter()
        np.array([p.positions for p in answer])
        t3 = time.perf_counter()
        point_field(answer, "positions", n)
        t4 = time.perf_counter()
        lists.append(t1 - t0), rows.append(t2 - t1), arrays.append(t3 - t2), joined.append(t4 - t3)
    a, b, c, d = (np.median(x) * 1e3 for x in (lists, rows, arrays, joined))
    print(f"IK request of {n} points built, median of {args.reps}: from lists {a:.1f} ms, from array rows "
          f"(trajectory_msg) {b:.1f} ms ({a / b:.1f}x); one answer field read: array of the list {c:.1f} ms, "
          f"buffer join (convert.point_field) {d:.1f} ms ({c / d:.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
