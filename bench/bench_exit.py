#!/usr/bin/env python3
"""How long a node's process takes to end once asked: SIGINT to the process gone, for the IK
service (a node with nothing to flush) ended through runtime.end_process (its `__main__`, as `par4
launch` starts it) against the ordinary interpreter exit (the same main() under `raise
SystemExit`), alternating, in one run. Prints figures, asserts nothing.

    .venv/bin/python bench/bench_exit.py [--reps 10]

A lockstep run stops its processes one after the other (the trajectory generator, then the loop,
then the recorder) and its loop runs on until the first has ended: bench/bench_run_cpu.py prints
the simulated time past the path.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
WAYS = {
    "end_process": [sys.executable, "-m", "par4_control.nodes.ik_node"],
    "ordinary exit": [sys.executable, "-c", "from par4_control.nodes.ik_node import main; raise SystemExit(main())"],
}


def one(cmd: list[str], env: dict[str, str]) -> float:
    """Seconds from SIGINT to the end of a node that has said it is serving."""
    proc = subprocess.Popen([*cmd, "--ros-args", "-r", "__node:=bench_exit"], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:
            if "serving" in line:
                break
        else:
            raise RuntimeError(f"the node ended before serving (exit {proc.wait()})")
        t0 = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        return time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=10)
    args = ap.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", "97"),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    times: dict[str, list[float]] = {way: [] for way in WAYS}
    for _ in range(args.reps):
        for way, cmd in WAYS.items():
            times[way].append(one(cmd, env))
    print(f"SIGINT to the process gone, IK service node, {args.reps} each, alternating:")
    for way, ts in times.items():
        print(f"  {way:14s} median {statistics.median(ts) * 1e3:6.1f} ms  (min {min(ts) * 1e3:.1f}, "
              f"max {max(ts) * 1e3:.1f})")
    fast, slow = (statistics.median(times[w]) for w in WAYS)
    print(f"  ordinary exit / end_process: {slow / fast:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
