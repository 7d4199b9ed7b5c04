#!/usr/bin/env python3
"""The controller's tick work (reference sample, compiled law, both messages packed, as the node
does it) after different waits between ticks, in one run: what a core that idled costs it.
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

from par4_control.controllers import Controller, Gains  # noqa: E402
from par4_control.reference import JointReference  # noqa: E402
from par4_msgs_py.cdr import RawPacker  # noqa: E402
from par4_msgs_py.wiring import COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=600)
    args = ap.parse_args()
    ctrl = Controller(Gains.configured())
    t = np.arange(8001) * 0.005
    q = 0.1 * np.sin(np.outer(t, np.ones(4)))
    ref = JointReference(0.0, t, q, q, q)
    ref.use_compiled(ctrl.backend == "compiled")
    pack_cmd, pack_state = RawPacker(COMMAND_LAYOUT), RawPacker(CONTROLLER_STATE_LAYOUT)
    rows = pack_state.values()
    out, in_place = rows[3:], ctrl.backend == "compiled"
    rng = np.random.default_rng(0)

    def work(k: int) -> None:
        q_m, qd_m = rng.normal(size=4) * 1e-3, rng.normal(size=4) * 1e-3
        a, b, c = ref.sample((k % 8000) * 0.005)
        res = ctrl.update(a, b, c, q_m, qd_m, None, out)
        pack_cmd(res.tau)
        rows[1], rows[2] = a, q_m
        if not in_place:  # the Python law's own arrays, copied as the node copies them
            rows[3:] = (res.e, res.e_s, res.E, res.E_dot, res.N_hat, res.u, res.tau)
        pack_state.payload()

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
