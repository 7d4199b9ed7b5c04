#!/usr/bin/env python3
"""Wall time of the whole `make run` experiment (3 cases x 3 controllers, 40 s simulated each,
five processes in lockstep, recorded, then the report). Prints figures, asserts nothing.

    .venv/bin/python bench/bench_experiment.py [--duration 40] [--jobs 1,2] [--out out/bench_experiment]

With several --jobs values the experiment runs once per value (`par4 experiment --jobs N`: N runs
side by side, each in its own ROS domain) and the ratio of wall times is printed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--out", default=str(REPO / "out" / "bench_experiment"))
    ap.add_argument("--jobs", default="1,2", help="comma list of --jobs values to time")
    args = ap.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(200 + os.getpid() % 30)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    walls: dict[int, float] = {}
    code = 0
    for jobs in [int(j) for j in args.jobs.split(",")]:
        out = f"{args.out}_j{jobs}"
        t0 = time.perf_counter()
        cmd = [sys.executable, "-m", "par4_tools.cli", "experiment", "--out", out, "--duration", str(args.duration),
               "--jobs", str(jobs)]
        log = Path(out + ".log")
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("w") as fh:  # the experiment's own progress goes to the log, figures to stdout
            code = subprocess.call(cmd, env=env, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT) or code
        walls[jobs] = wall = time.perf_counter() - t0
        simulated = 9 * args.duration
        print(f"experiment, --jobs {jobs}: 9 runs x {args.duration:g} s simulated in {wall:.1f} s wall "
              f"({simulated / wall:.2f}x real time overall, report included); exit {code}, log {log}", flush=True)
    if len(walls) > 1:
        one = walls[min(walls)]
        print("  side by side vs one at a time (wall ratio, same machine, one after the other): "
              + ", ".join(f"--jobs {j}: {one / w:.2f}x" for j, w in walls.items() if j != min(walls)))
    return code

if __name__ == "__main__":
    raise SystemExit(main())
