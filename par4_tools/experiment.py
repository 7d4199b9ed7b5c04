"""`par4 experiment`: the paper's matrix (3 case studies x PD, SPD, SPD-TDE), each run through the
whole five-node graph in lockstep and recorded, then the report from the bags alone."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

from par4_control.config import CONFIG_DIR, load_node_params
from par4_msgs_py.wiring import CONTROLLER_TYPES, TOPICS

from .bag import git_revision
from .graph import GraphConfig, run_metadata
from .launch import run_graph

CASES = {
    "1": "case1_nominal",
    "2": "case2_payload",
    "3": "case3_efficiency_loss",
}
CONTROLLERS = CONTROLLER_TYPES


class ClockProgress:
    """Prints sim-time progress of the running graph from /clock (rclpy in this process)."""

    def __init__(self, label: str, end: float) -> None:
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.rclpy, self.label, self.end, self.t = rclpy, label, end, 0.0
        if not rclpy.ok():
            rclpy.init(args=None)
        self.node = rclpy.create_node("par4_experiment_progress")
        self.node.create_subscription(Clock, TOPICS["clock"].name, self.on_clock,
                                      QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.last_print = 0.0
        self.started = time.monotonic()

    def on_clock(self, msg) -> None:
        self.t = msg.clock.sec + msg.clock.nanosec * 1e-9

    def __call__(self) -> None:
        self.rclpy.spin_once(self.node, timeout_sec=0.0)
        now = time.monotonic()
        if now - self.last_print >= 2.0:
            self.last_print = now
            print(f"\r  {self.label}: t = {self.t:5.1f} / {self.end:.1f} s simulated, "
                  f"{now - self.started:5.1f} s wall", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        print(file=sys.stderr)
        self.node.destroy_node()


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 experiment", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/experiment")
    parser.add_argument("--cases", default="1,2,3", help="comma list of 1, 2, 3")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))
    parser.add_argument("--duration", type=float, help="circle duration in s (paper: 40)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="wall-clock limit per run, s")
    parser.add_argument("--drives", choices=("sim", "can"), default="sim",
                        help="can: every run over the CAN bridge and the emulated cell (par4 launch --drives can)")
    args = parser.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES] + [c for c in ctrls if c not in CONTROLLERS]
    if bad:
        parser.error(f"unknown case or controller: {', '.join(bad)}")
    out = Path(args.out)
    (out / "bags").mkdir(parents=True, exist_ok=True)
    duration = args.duration or float(load_node_params("trajectory_generator")["circle.duration"])
    revision = git_revision()
    bags = []
    runs = [(c, k) for c in cases for k in ctrls]
    t_all = time.monotonic()
    for i, (case, ctrl) in enumerate(runs, 1):
        name = f"{CASES[case]}_{ctrl}"
        bag = out / "bags" / name
        if bag.exists():
            shutil.rmtree(bag)
        shutil.rmtree(out / "bags" / f"{name}_logs", ignore_errors=True)
        cfg = GraphConfig(ctrl, str(CONFIG_DIR / "scenarios" / f"{CASES[case]}.yaml"), "lockstep", str(bag), None,
                          args.duration, drives=args.drives)
        cfg.metadata = run_metadata(cfg, case=CASES[case], git_revision=revision)
        print(f"[{i}/{len(runs)}] {name}", file=sys.stderr)
        progress = ClockProgress(name, duration)
        t0 = time.monotonic()
        try:
            code = run_graph(cfg, out / "bags" / f"{name}_logs", args.timeout, progress)
        finally:
            progress.close()
        print(f"  {name}: {'ok' if code == 0 else 'FAILED'} in {time.monotonic() - t0:.1f} s", file=sys.stderr)
        if code != 0:
            return code
        bags.append(bag)
    wall = time.monotonic() - t_all
    print(f"all {len(runs)} runs in {wall:.1f} s; writing the report", file=sys.stderr)
    (out / "RUN_INFO").write_text(
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, git {revision}, {len(runs)} runs of "
        f"{duration:g} s simulated in {wall:.0f} s wall on {os.cpu_count()} cores\n")
    from .report import analyse_bags, write_report

    write_report(analyse_bags(bags), out)
    print(f"report: {out / 'report.md'}")
    return 0
