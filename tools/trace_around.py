#!/usr/bin/env python3
"""Print the plant's and the controller's loop events around each disable (or a given time).

    PAR4_TRACE_DIR=/tmp/tr .venv/bin/par4 launch --mode realtime --duration 50
    .venv/bin/python tools/trace_around.py /tmp/tr [--at MS] [--before 60] [--after 10]

Times are ms from the plant's first event (CLOCK_MONOTONIC); for a message, `src` is when its
publisher wrote it and `rcv` when the middleware of the reading process received it (both mapped
from the system clock), so a gap shows whether the sender, the delivery or the reader's executor
was late. See par4_msgs_py/trace.py.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from par4_msgs_py.trace import DISABLE, GC_START, GC_STOP, NAMES


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path)
    ap.add_argument("--at", type=float, action="append", help="ms from the start (default: every disable)")
    ap.add_argument("--before", type=float, default=60.0)
    ap.add_argument("--after", type=float, default=10.0)
    args = ap.parse_args()
    traces = {who: np.load(args.dir / f"{name}.trace.npz")
              for who, name in (("P", "plant"), ("C", "controller")) if (args.dir / f"{name}.trace.npz").exists()}
    if "P" not in traces:
        raise SystemExit(f"no plant.trace.npz in {args.dir}")
    t0 = traces["P"]["rows"][0, 1]
    offset = int(traces["P"]["clock_offset_ns"])
    rows = traces["P"]["rows"]
    centres = args.at or [(t - t0) / 1e6 for t in rows[rows[:, 0] == DISABLE, 1]]
    for centre in centres:
        lo, hi = centre - args.before, centre + args.after
        events = sorted((r[1], who, r) for who, tr in traces.items() for r in tr["rows"]
                        if lo <= (r[1] - t0) / 1e6 <= hi)
        print(f"--- around {centre:.3f} ms")
        for mono, who, r in events:
            info = (f"  src {(r[2] - offset - t0) / 1e6:10.3f} rcv {(r[3] - offset - t0) / 1e6:10.3f} seq {r[4]}"
                    if r[2] else f"  generation {r[4]}" if r[0] in (GC_START, GC_STOP) else "")
            print(f"{who} {(mono - t0) / 1e6:10.3f} {NAMES.get(int(r[0]), r[0]):9s}{info}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
