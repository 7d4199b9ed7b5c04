#!/usr/bin/env python3
"""The controller's tick work (the node's steady tick: bench/tick_work.py) after different waits
between ticks, in one run: what a core that idled costs it.
Prints figures, asserts nothing.

    .venv/bin/python bench/bench_paced_tick.py [--ticks 600]

- sleep 5 ms: as the real-time loop waits for its next state;
- spin 5 ms: the same wait with the vCPU kept busy (nothing halts it);
- sleep 4.8 ms, then spin 0.2 ms: halted, but awake just before the tick;
- sleep 1 ms and sleep 0.2 ms: shorter idle times;
- sleep 5 ms, then one tick as a warm-up before the timed one.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.tick_work import node_tick  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=600)
    args = ap.parse_args()
    ctrl, work = node_tick()

    def spin(seconds: float) -> None:
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            pass

    waits: dict[str, Callable[[], object]] = {
        "sleep 5 ms": lambda: time.sleep(0.005),
        "spin 5 ms": lambda: spin(0.005),
        "sleep 4.8 ms + spin 0.2 ms": lambda: (time.sleep(0.0048), spin(0.0002)),
        "sleep 1 ms": lambda: time.sleep(0.001),
        "sleep 0.2 ms": lambda: time.sleep(0.0002),
        "sleep 5 ms + a warm-up tick": lambda: (time.sleep(0.005), work(0)),
    }
    print(f"controller tick ({ctrl.backend}), {args.ticks} ticks per wait, the first 50 dropped:", flush=True)
    for name, wait in waits.items():
        times = []
        for k in range(args.ticks):
            wait()
            t0 = time.perf_counter()
            work(k)
            times.append(time.perf_counter() - t0)
        x = np.array(times[50:]) * 1e6
        print(f"  {name:28s} p50 {np.percentile(x, 50):7.1f} us, p99 {np.percentile(x, 99):7.1f} us", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
