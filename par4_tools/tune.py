"""`par4 tune`: search the SPD-TDE (and SPD) gains offline over the paper's three cases on the
calibrated twin, accepting only gains with proven margins, and write the trade-off and the chosen
gains (a params overlay).

    par4 tune [--out out/tune] [--controllers spd_tde,spd] [--jobs N] [--screen-duration 12]
              [--duration 40] [--finalists 3] [--refine 1] [--grid-spd_tde 'm_bar=8,10;kd_star=0.4']

Stages: every grid point through the margin filter (par4_sim.tuning.check); the accepted ones run
the three cases at --screen-duration; --refine rounds around the best --refine-top of them (factor
steps of --refine-step); the best --finalists and the paper's gains run at --duration; the best
finalist is chosen and checked on scenarios the search never saw (sensor noise, case 3 with other
fault times). Out: <controller>.yaml (overlay: `par4 launch --params-overlay F`), table.md,
tradeoff.png, candidates.csv.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from par4_sim import tuning as tu
from par4_tools.calibrate import pool_mapper

# Modest defaults (a few minutes on 2 cores); the README's search passes a larger grid.
DEFAULT_GRIDS: dict[str, str] = {
    "spd_tde": "m_bar=8,10,12;kd_star=0.3,0.4,0.5;kp_star=0.4,0.6;beta=1",
    "spd": "kp=2,4,6;kd=2,4;beta=1",
}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 tune", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/tune", help="directory for the overlay(s), table, plot and CSV")
    parser.add_argument("--controllers", default=",".join(tu.TUNABLE), help="comma list of spd_tde, spd")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel runs (default: every core)")
    parser.add_argument("--params", default=None, help="the twin's parameter file (default config/par4.yaml)")
    parser.add_argument("--screen-duration", type=float, default=12.0,
                        help="s of circle per screening run (12: case 3's first fault is at 10 s)")
    parser.add_argument("--duration", type=float, default=40.0, help="s per finalist run (paper: 40)")
    parser.add_argument("--finalists", type=int, default=3, help="best screened candidates run at --duration")
    parser.add_argument("--refine", type=int, default=1, help="refinement rounds around the best")
    parser.add_argument("--refine-top", type=int, default=2, help="candidates refined around per round")
    parser.add_argument("--refine-step", type=float, default=1.15, help="factor step of a refinement (> 1)")
    for law in tu.TUNABLE:
        parser.add_argument(f"--grid-{law}", default=DEFAULT_GRIDS[law],
                            help=f"{law}: factors on config's gains, 'name=f1,f2;...' of {', '.join(tu.SPACES[law])}")
    parser.add_argument("--no-unseen", action="store_true", help="skip the unseen-scenario check")
    args = parser.parse_args(argv)
    laws = [s.strip() for s in args.controllers.split(",") if s.strip()]
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if not laws or any(law not in tu.TUNABLE for law in laws):
        parser.error(f"--controllers: {args.controllers!r}; tunable: {', '.join(tu.TUNABLE)}")
    for name in ("screen_duration", "duration", "refine_step"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > (1.0 if name == "refine_step" else 0.0)):
            parser.error(f"--{name.replace('_', '-')} out of range: {v}")
    if args.finalists < 1 or args.refine < 0 or args.refine_top < 1:
        parser.error("--finalists and --refine-top must be >= 1, --refine >= 0")
    try:
        grids = {law: tu.grid(law, tu.parse_axes(getattr(args, f"grid_{law}"))) for law in laws}
    except tu.TuneError as exc:
        parser.error(str(exc))
    base = str(Path(args.params).resolve()) if args.params else None
    if base and not Path(base).is_file():
        parser.error(f"--params: no such file {args.params}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    log = lambda s: print(f"[{time.monotonic() - t0:6.0f} s] {s}", file=sys.stderr, flush=True)  # noqa: E731
    _, pool = pool_mapper(args.jobs)
    imap = (lambda f, items: pool.imap(f, list(items), chunksize=1)) if pool is not None else map
    try:
        return _search(args, laws, grids, base, out, imap, log, t0)
    finally:
        if pool is not None:
            pool.close()
            pool.join()


def _checked(cands: list[tu.Candidate], stage: str, imap, log, base: str | None, seen: set) -> list[tu.Result]:
    """The margin filter over the candidates not seen before (in the pool: each check is ~50 ms)."""
    new = [c for c in dict.fromkeys(cands) if c not in seen]
    seen.update(new)
    progress = tu.Progress(f"{stage}: margin check", log)
    results = []
    for k, m in enumerate(imap(_check, [(c, base) for c in new]), start=1):
        results.append(tu.Result(new[k - 1], m, stage))
        progress(k, len(new))
    log(f"{stage}: {sum(r.margins.accepted for r in results)} of {len(results)} candidates pass the margins")
    return results


def _check(item: tuple[tu.Candidate, str | None]) -> tu.Margins:
    return tu.check(*item)


def _search(args, laws, grids, base, out: Path, imap, log, t0: float) -> int:
    everything: list[tu.Result] = []
    papers, chosen_all, lines = [], [], []
    for law in laws:
        seen: set[tu.Candidate] = set()
        log(f"{law}: grid of {len(grids[law])} candidates, {args.jobs} jobs; margins: spectral radius <= "
            f"{tu.RHO_MAX}{f', eq. 25 <= {tu.TDE_MAX}' if law == 'spd_tde' else ''} at "
            f"{', '.join(f'{p:g}' for p in tu.tuned_payloads())} kg")
        pool_results = _checked(grids[law], "grid", imap, log, base, seen)
        screened = [r for r in pool_results if r.margins.accepted]
        _simulate(screened, args.screen_duration, "grid", imap, log, base)
        everything += pool_results
        for rnd in range(1, args.refine + 1):
            top = sorted((r for r in screened if r.simulated), key=lambda r: r.score)[:args.refine_top]
            step = args.refine_step ** (1.0 / rnd)
            cands = [n for r in top for n in tu.neighbours(r.candidate, step)]
            refined = _checked(cands, f"refine {rnd}", imap, log, base, seen)
            for r in refined:
                r.stage = "refine"
            acc = [r for r in refined if r.margins.accepted]
            _simulate(acc, args.screen_duration, f"refine {rnd}", imap, log, base)
            everything += refined
            screened += acc
        ranked = sorted((r for r in screened if r.simulated), key=lambda r: r.score)[:args.finalists]
        finals = [tu.Result(r.candidate, r.margins, "final") for r in ranked]
        paper = tu.Result(tu.paper(law), tu.check(tu.paper(law), base), "paper")
        _simulate(finals + [paper], args.duration, "final", imap, log, base)
        everything += finals + [paper]
        papers.append(paper)
        chosen = tu.best(finals)
        unseen = {}
        if chosen is not None and not args.no_unseen:
            unseen = _unseen(chosen, paper, args.duration, imap, log, base)
        text = _report(law, finals, paper, chosen, unseen, base, out, args)
        lines.append(text)
        if chosen is not None:
            chosen_all.append(chosen)
    tu.write_csv(everything, out / "candidates.csv", base)
    tu.plot(everything, out / "tradeoff.png", chosen_all, papers)
    (out / "table.md").write_text("\n".join(lines))
    print("\n".join(lines))
    log(f"wrote {out / 'table.md'}, {out / 'tradeoff.png'}, {out / 'candidates.csv'}; "
        f"{sum(r.simulated for r in everything)} candidates simulated in {time.monotonic() - t0:.0f} s")
    return 0


def _simulate(results: list[tu.Result], duration: float, stage: str, imap, log, base) -> None:
    if results:
        tu.simulate(results, duration, imap, tu.Progress(f"{stage}: {duration:g} s runs", log), base_file=base)
        top = tu.best(results)
        if top is not None:
            log(f"{stage}: best {top.candidate.controller} {top.candidate.label}: worst RMSE / paper {top.score:.3f}, "
                f"margin {top.margins.margin(top.candidate.controller):.4f}")


def _unseen(chosen: tu.Result, paper: tu.Result, duration: float, imap, log,
            base) -> dict[str, tuple[tu.Result, tu.Result]]:
    """The chosen and the paper's gains on scenarios the search never saw (key 0 holds the run)."""
    pairs = [(name, r) for name in tu.UNSEEN for r in (paper, chosen)]
    runs = [tu.Run(r.candidate, name, duration, base) for name, r in pairs]
    progress = tu.Progress(f"unseen: {duration:g} s runs", log)
    out: dict[str, list[tu.Result]] = {}
    for k, (tr, sy) in enumerate(imap(tu.run, runs), start=1):
        name, r = pairs[k - 1]
        out.setdefault(name, []).append(tu.Result(r.candidate, r.margins, "unseen", duration, {0: tr}, {0: sy}))
        progress(k, len(runs))
    return {name: (a, b) for name, (a, b) in out.items()}


def _report(law, finals, paper, chosen, unseen, base, out: Path, args) -> str:
    text = [f"## {law}", "",
            f"Margins: spectral radius <= {tu.RHO_MAX}" + (f", eq. 25 <= {tu.TDE_MAX}" if law == "spd_tde" else "")
            + f" at {', '.join(f'{p:g}' for p in tu.tuned_payloads())} kg (workspace grid + circle). "
            f"Finalists and the paper's gains: {args.duration:g} s runs; RMSE of the worst joint.", "",
            tu.markdown(finals, paper, chosen, unseen)]
    if chosen is None:
        text.append(f"No candidate passed the margins: nothing written for {law}.\n")
        return "\n".join(text)
    if law == "spd_tde":
        met = chosen.score <= tu.GOAL
        text.append(f"Goal (every case and joint <= {tu.GOAL:g} x the paper's SPD-TDE RMSE, with the margins): "
                    f"{'met' if met else 'NOT met'}, worst {chosen.score:.3f} x the paper.\n")
    stamp = time.strftime("%Y-%m-%d", time.gmtime())
    path = out / f"{law}.yaml"
    path.write_text(tu.overlay_text(chosen, [
        f"par4 tune, {stamp}: {law} gains searched offline on the calibrated twin (cases 1-3 and noise);",
        "an overlay on config/par4.yaml: `par4 launch --params-overlay THIS`."], base))
    text.append(f"Overlay: {path}\n")
    return "\n".join(text)
