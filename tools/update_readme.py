#!/usr/bin/env python3
"""Regenerate the README's generated sections, so no number or table in it is typed by hand.

    tools/update_readme.py                         the interface table (from par4_msgs_py.wiring) and
                                                   the parameter tables (par4_control.param_schema)
    tools/update_readme.py --results out/experiment  also the results table and figures of a
                                                   `make run`, copied to docs/results/
    tools/update_readme.py --bench bench.txt       also the benchmark figures: `make bench > bench.txt`
Sections sit between `<!-- BEGIN name -->` and `<!-- END name -->` markers.
"""

from __future__ import annotations

import argparse
import csv
import re
import shutil
import sys
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from par4_control.metrics import comparable, paper_case, paper_reference  # noqa: E402
from par4_control.param_schema import markdown_table  # noqa: E402
from par4_msgs_py.wiring import interface_table  # noqa: E402

README = REPO / "README.md"
RESULTS = REPO / "docs" / "results"


def replace(text: str, name: str, body: str) -> str:
    pattern = re.compile(rf"(<!-- BEGIN {name} -->\n).*?(<!-- END {name} -->)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"README has no {name} markers")
    return pattern.sub(lambda m: m.group(1) + body.rstrip() + "\n" + m.group(2), text)


def parameters_section() -> str:
    """The schema's tables with par4.yaml's defaults (test/test_param_schema.py holds the copy fresh)."""
    return ("Generated from `config/parameter_schema.yaml` with the defaults of `config/par4.yaml` "
            "(`tools/update_readme.py`; a test fails when this copy is stale). **live**: a change is honoured "
            "at once; read-only: taken at start, a change is refused. Every value is checked against its row "
            "(type, length, finite, range, choice) before a node sees it; the controller then checks its gains "
            "as a set. `ros2 param describe` shows the same.\n\n" + markdown_table())


def results_section(out: Path) -> str:
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    table: dict[tuple[str, str], dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        table[(r["case"], r["controller"])][r["metric"]].append(float(r["rmse_deg"]))
    stamp = (out / "RUN_INFO").read_text().strip() if (out / "RUN_INFO").exists() else ""
    lines = [f"Measured by `make run` ({stamp}). RMSE in degrees (eq. 39), mean over the four joints / pairs;",
             "per-joint values and the paper's numbers side by side are in the run's `report.md`.", "",
             "| case | controller | tracking RMSE (deg) | paper | synchronous RMSE (deg) | paper |",
             "| --- | --- | --- | --- | --- | --- |"]

    def paper(case: str, kind: str, ctrl: str) -> str:
        n = paper_case(case)
        ref = paper_reference(n, kind, ctrl)
        if ref is None:
            return "-"
        return f"{sum(ref) / 4:.4f}" if comparable(n) else "(= case 2, copy)"

    for (case, ctrl), m in sorted(table.items()):
        lines.append(f"| {case} | {ctrl} | {sum(m['tracking']) / 4:.4f} | {paper(case, 'tracking', ctrl)} | "
                     f"{sum(m['sync']) / 4:.4f} | {paper(case, 'sync', ctrl)} |")
    lines += ["", "The paper's Tables 7-8 (case 3) repeat Tables 5-6 digit for digit, so case 3 has no reference."]
    (RESULTS / "figures").mkdir(parents=True, exist_ok=True)
    figs = sorted((out / "figures").glob("*.png"))
    for f in figs:  # same layout as the run's folder, so report.md's links work here too
        shutil.copy(f, RESULTS / "figures" / f.name)
    shutil.copy(out / "RUN_INFO", RESULTS / "RUN_INFO")
    shutil.copy(out / "metrics.csv", RESULTS / "metrics.csv")
    shutil.copy(out / "report.md", RESULTS / "report.md")
    lines.append("")
    shown = ("case1_nominal_tracking_error", "case1_nominal_sync_error", "case3_efficiency_loss_tracking_error",
             "case1_nominal_control", "case1_nominal_xy")
    lines += [f"![{f.stem}](docs/results/figures/{f.name})" for f in figs if f.stem in shown]
    lines.append("")
    lines.append("All figures: [docs/results/](docs/results/); "
                 "full report: [docs/results/report.md](docs/results/report.md).")
    return "\n".join(lines)


def _date(path: Path) -> str:
    import time

    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(path.stat().st_mtime))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path)
    ap.add_argument("--bench", type=Path, help="output of `make bench`, pasted verbatim")
    args = ap.parse_args()
    text = README.read_text()
    text = replace(text, "interfaces", interface_table())
    text = replace(text, "parameters", parameters_section())
    if args.results:
        text = replace(text, "results", results_section(args.results))
    if args.bench:
        out = args.bench.read_text().strip()
        text = replace(text, "bench", f"`make bench`, {_date(args.bench)}:\n\n"
                       f"```\n{out}\n```")
    README.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
