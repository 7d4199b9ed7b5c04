"""`par4 report BAG... [--out DIR]`: the paper's tables and figures from recorded bags alone.

Per bag: tracking RMSE per joint and synchronous RMSE per adjacent pair (eq. 39, eq. 11-12) in
degrees, max errors, RMS torque and time in saturation, from /par4/controller_state (q_d, q, tau and
the tick time); /par4/platform_pose and /par4/task_reference give the XY path, /par4/fault_state
and /parameter_events the events marked on the time axis. Without controller_state (a bag of the
plant alone) q comes from /par4/joint_states and q_d from /par4/reference.

Bags group by what they say of themselves, never by their folder's name: custom_data "case" (else
the stem of its "scenario": config/scenarios/case2_payload.yaml -> case2_payload; a bag naming
neither is case "unknown", said so) and "controller" (else the law code in its controller_state).
The limits it measures against (torque limit: time in saturation; control period: the timing) are
the ones the bag recorded (graph.run_limits); a bag without them is reported as such, not filled
from today's config/. Outputs: DIR/report.md, DIR/metrics.csv (case,controller,metric,index,rmse_deg) and
DIR/figures/*.png. A bag killed before closing (it needs `par4 bag repair`) is read as repair would
make it, in memory (bag.recover: every complete chunk), and never modified; the report says so.

Real-time bags get a timing section (par4_tools.timing): control period, state -> command latency,
periods without a fresh command, watchdog trips, and a figure of the latency over time, all from
the send times the recorder keeps; for lockstep bags it says that it does not apply (sim time).

The package, by concern: decode (bags -> messages per topic), align (-> one run's time series and
events), compute (-> measures), tables (-> metrics.csv, report.md), plots (-> figures).
"""

from __future__ import annotations

import argparse
import sys

from .. import bag
from .compute import analyse_bag, analyse_bags, read_run
from .model import Event, RunData, RunMetrics
from .tables import write_csv, write_report

__all__ = ["Event", "RunData", "RunMetrics", "analyse_bag", "analyse_bags", "main", "read_run", "write_csv",
           "write_report"]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    p = argparse.ArgumentParser(prog="par4 report", description=__doc__.splitlines()[0])
    p.add_argument("bags", nargs="+", help="bag folders (or folders holding bags)")
    p.add_argument("--out", default="par4_report", help="output folder (default par4_report)")
    ns = p.parse_args(argv)
    try:
        runs = analyse_bags(ns.bags)
    except (bag.BagError, FileNotFoundError) as exc:
        print(f"[report] {exc}", file=sys.stderr)
        return 2
    if not runs:
        print("[report] no bags found", file=sys.stderr)
        return 2
    path = write_report(runs, ns.out)
    print(f"[report] {len(runs)} runs -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
