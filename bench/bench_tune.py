"""How much `par4 tune` gains from its pool: screened candidates per second (margin check plus the
three cases' offline runs) with jobs=1 and with jobs=N, and their ratio.

    .venv/bin/python bench/bench_tune.py [--candidates 6] [--duration 4] [--jobs N]

The candidates are accepted ones around the README's search result (so every one is simulated);
the runs are independent, so the ratio is bounded by the cores that are free, not by the code.
"""

from __future__ import annotations

import argparse
import os
import time

from par4_sim import tuning as tu
from par4_tools.calibrate import pool_mapper


def screen(cands: list[tu.Candidate], duration: float, imap) -> float:
    """Candidates per second for the margin check plus the three cases."""
    t0 = time.perf_counter()
    margins = list(imap(tu.check, cands))
    results = [tu.Result(c, m) for c, m in zip(cands, margins, strict=True)]
    tu.simulate(results, duration, imap)
    assert all(r.margins.accepted and r.simulated for r in results)
    return len(cands) / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidates", type=int, default=6)
    ap.add_argument("--duration", type=float, default=4.0, help="s of circle per run")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    centre = tu.grid("spd_tde", {"m_bar": [10.0], "kd_star": [0.4], "kp_star": [0.4]})[0]
    cands = [c for c in tu.neighbours(centre, 1.02) if tu.check(c).accepted][: args.candidates]
    serial = screen(cands, args.duration, map)
    _, pool = pool_mapper(args.jobs)
    try:
        imap = (lambda f, items: pool.imap(f, list(items), chunksize=1)) if pool else map
        # Not counted, as the serial pass has them already: each worker's imports, the plant core's
        # first load and its cached workspace masses (margin_masses, ~1 s per payload).
        list(imap(tu.check, cands[:1] * 4 * args.jobs))
        list(imap(tu.run, [tu.Run(cands[0], "case1_nominal", 0.2)] * 2 * args.jobs))
        parallel = screen(cands, args.duration, imap)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    print(f"tune: {len(cands)} candidates x 3 cases x {args.duration:g} s; jobs=1 {serial:.3f} candidates/s, "
          f"jobs={args.jobs} {parallel:.3f} candidates/s, ratio {parallel / serial:.2f}x "
          f"(load average {os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
