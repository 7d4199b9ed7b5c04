#!/usr/bin/env python3
"""Wall time of the whole `make run` experiment (3 cases x 3 controllers, 40 s simulated each,
five processes in lockstep, recorded, then the report). Prints figures, asserts nothing.

    .venv/bin/python bench/bench_experiment.py [--duration 40] [--out out/bench_experiment]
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
    args = ap.parse_args()
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(200 + os.getpid() % 30)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "par4_tools.cli", "experiment", "--out", args.out, "--duration", str(args.duration)]
    log = Path(args.out + ".log")
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as fh:  # the experiment's own progress goes to the log, figures to stdout
        code = subprocess.call(cmd, env=env, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    simulated = 9 * args.duration
    print(f"experiment: 9 runs x {args.duration:g} s simulated in {wall:.1f} s wall "
          f"({simulated / wall:.2f}x real time overall, report included); exit {code}, log {log}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
