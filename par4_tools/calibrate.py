"""`par4 calibrate`: fit the plant's free physical parameters to the paper's PD rows (Tables 3 and
5), write them as a config/-style overlay, and print fitted vs predicted vs paper for Tables 3-6.

    par4 calibrate [--out out/calibration] [--duration 10] [--check-duration 40] [--jobs 2] [--no-scan]
    par4 calibrate --predict-only FILE     the table for an overlay (or a full parameter file)
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

from par4_sim import calibration as cal


def pool_mapper(jobs: int):
    """(map, pool) for `jobs` worker processes, shared by `par4 calibrate` and `par4 tune`; one
    job maps in this process (pool None). The caller closes the pool."""
    if jobs <= 1:
        return cal.serial_map, None
    pool = multiprocessing.get_context("spawn").Pool(jobs)  # spawn: no forked Pinocchio state
    return (lambda f, items: pool.map(f, list(items), chunksize=1)), pool


def table_text(table: dict, values: dict[str, float]) -> str:
    rows = cal.comparison_rows(table)
    out = ["| case | kind | controller | role | sim J1..J4 (deg) | paper J1..J4 | sim / paper | within |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for case in cal.CASES:
        for kind in ("tracking", "sync"):
            for ctrl in cal.CONTROLLERS:
                sel = [r for r in rows if (r["case"], r["kind"], r["controller"]) == (case, kind, ctrl)]
                band = 0.25 if kind == "tracking" else 0.40
                ok = all(abs(r["ratio"] - 1.0) <= band for r in sel)
                cols = [" ".join(f"{r[k]:{fmt}}" for r in sel) for k, fmt in
                        (("sim", ".4f"), ("paper", ".4f"), ("ratio", ".2f"))]
                out.append(f"| {case} | {kind} | {ctrl} | {sel[0]['role']} | {' | '.join(cols)} | "
                           f"{'yes' if ok else 'no'} (±{band:.0%}) |")
    out.append("")
    out.append("| ordering (means over joints) | paper | sim |")
    out.append("| --- | --- | --- |")
    for text, paper, sim in cal.orderings(table):
        out.append(f"| {text} | {'yes' if paper else 'no'} | {'yes' if sim else 'no'} |")
    return "\n".join(out)


def values_from_file(path: Path) -> dict[str, float]:
    """The fitted values back from an overlay (or full file) written by this command."""
    try:
        return cal.config_values(path)
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 calibrate", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/calibration", help="directory for calibrated.yaml and table.md")
    parser.add_argument("--duration", type=float, default=10.0, help="s of circle per fit run (10 = one turn)")
    parser.add_argument("--check-duration", type=float, default=40.0, help="s per prediction run (paper: 40)")
    parser.add_argument("--jobs", type=int, default=2, help="parallel runs (the result is the same)")
    parser.add_argument("--iterations", type=int, default=12)
    parser.add_argument("--start", default="", help="start values, e.g. link_mass_factor=3,coulomb_friction=0.1 "
                        "(default: today's config)")
    parser.add_argument("--no-scan", action="store_true", help="start from --start / config, not the best of a "
                        "coarse scan (link_mass_factor 1-4 x coulomb_friction 0, 1)")
    parser.add_argument("--predict-only", type=Path, help="skip the fit: the table for this overlay")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mapper, pool = pool_mapper(args.jobs)
    t0 = time.monotonic()
    log = lambda s: print(f"[{time.monotonic() - t0:6.0f} s] {s}", file=sys.stderr, flush=True)  # noqa: E731
    try:
        if args.predict_only:
            values = values_from_file(args.predict_only)
            log(f"predicting for {args.predict_only}: {values}")
        else:
            problem = cal.Problem(duration=args.duration)
            log(f"fitting {', '.join(p.name for p in problem.parameters)} to the paper's PD tracking rows "
                f"(cases {', '.join(map(str, problem.cases))}), {args.duration:g} s runs, {args.jobs} jobs")
            x0 = cal.config_values()  # today's config
            for item in filter(None, args.start.split(",")):
                name, _, value = item.partition("=")
                if name not in x0:
                    parser.error(f"--start: unknown parameter {name!r}")
                x0[name] = float(value)
            starts = [x0] + [{"link_mass_factor": m, "viscous_friction": 6.0, "coulomb_friction": c}
                             for m in (1.0, 2.0, 3.0, 4.0) for c in (0.0, 1.0)]
            if not args.no_scan:
                x0 = cal.best_start(problem, starts, mapper, progress=log)
            res = cal.fit(problem, x0, mapper, max_iterations=args.iterations, progress=log)
            values = res.values
            dev = np.exp(res.residuals[:8]) - 1.0
            log(f"fitted: {cal._fmt(values)}; cost {res.cost:.5f}, PD deviations "
                f"{' '.join(f'{d:+.0%}' for d in dev)}, {res.evaluations} evaluations")
            stamp = time.strftime("%Y-%m-%d", time.gmtime())
            prov = {p.name: f"fitted by `par4 calibrate` ({stamp}) to the paper's PD tracking RMSE, Tables 3 "
                            f"and 5 per joint, {args.duration:g} s offline runs; range: {p.why}"
                    for p in problem.parameters}
            header = [f"par4 calibrate, {stamp}: plant parameters fitted to the paper's PD rows only",
                      f"(Tables 3 and 5, cases 1 and 2, per joint; cost {res.cost:.5f}, "
                      f"{res.evaluations} evaluations).",
                      "An overlay on config/par4.yaml: these keys replace the file's."]
            path = out / "calibrated.yaml"
            path.write_text(cal.overlay_text(values, prov, header))
            log(f"wrote {path}")
        rho = cal.stability_radius(values, 0.0, on_circle=False)
        log(f"the controller node's gain check (its grid, no payload): worst spectral radius {rho:.4f} "
            f"({'accepted' if rho < 1.0 else 'REFUSED'})")
        payload = max(cal.case_payload(c) for c in cal.CASES)
        rho = cal.stability_radius(values, payload)
        log(f"on the circle with {payload:g} kg: worst spectral radius {rho:.4f} (fit's bound {cal.STABLE_RADIUS})")
        log(f"predicting Tables 3-6: 6 runs of {args.check_duration:g} s")
        table = cal.predict(values, args.check_duration, mapper)
        text = table_text(table, values)
        (out / "table.md").write_text(f"Plant: {cal._fmt(values)}\n\n{text}\n")
        print(text)
        log(f"wrote {out / 'table.md'}")
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return 0
