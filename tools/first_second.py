#!/usr/bin/env python3
"""Per-second tracking RMSE of each bag's path: does the first second cost more than the others?

    .venv/bin/python tools/first_second.py out/experiment/bags

For each bag (the report's reading of it, `read_run`: time from the path's start, the lead-in
below 0 left out), the RMSE of e = q_d - q over each whole second of the path, mean over the
joints, and the first second against the median and the largest of the others (issue 10, item 2).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from par4_tools.report.compute import read_run


def per_second(bag: Path) -> tuple[int, list[float]]:
    run = read_run(bag)
    on = run.t >= -1e-9
    t, e = run.t[on], np.degrees(run.q_d[on] - run.q[on])
    secs = [float(np.sqrt(np.mean(e[(t >= k) & (t < k + 1)] ** 2, axis=0)).mean()) for k in range(int(t[-1]))]
    return int((~on).sum()), secs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bags", type=Path, help="a folder of bags (make run: out/experiment/bags)")
    args = ap.parse_args()
    bags = sorted(p for p in args.bags.iterdir() if p.is_dir() and any(p.glob("*.mcap")))
    if not bags:
        ap.error(f"no bags in {args.bags}")
    for bag in bags:
        lead, secs = per_second(bag)
        if len(secs) < 2:
            print(f"{bag.name}: shorter than 2 s of path")
            continue
        first, rest = secs[0], secs[1:]
        print(f"{bag.name:30s} lead-in {lead:4d} ticks; first second {first:.4f} deg, other seconds median "
              f"{np.median(rest):.4f} max {max(rest):.4f}; first / median {first / np.median(rest):.2f}, "
              f"first / max {first / max(rest):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
