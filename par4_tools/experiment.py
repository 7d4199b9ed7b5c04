"""`par4 experiment`: the paper's matrix (3 case studies x PD, SPD, SPD-TDE), each run through the
whole five-node graph in lockstep and recorded, then the report from the bags alone."""

from __future__ import annotations

import argparse
import os
import queue
import shutil
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from par4_control.config import CONFIG_DIR, load_node_params
from par4_msgs_py.wiring import CONTROLLER_TYPES, TOPICS

from .bag import git_revision
from .compose import parse as parse_compose
from .graph import GraphConfig, run_metadata
from .launch import run_graph

CASES = {
    "1": "case1_nominal",
    "2": "case2_payload",
    "3": "case3_efficiency_loss",
}
CONTROLLERS = CONTROLLER_TYPES
# Domains 1..101 keep Fast DDS's ports (7400 + 250 x domain + ...) below Linux's ephemeral range.
MAX_DOMAIN_ID = 101
# One run per core side by side: on the 2-core machine --jobs 2 took 90 s where one at a time took
# 113 s (1.26x, bench/bench_experiment.py --duration 10 --jobs 1,2, README benchmarks).
DEFAULT_JOBS = max(1, os.cpu_count() or 1)
# The lockstep runs' layout: the whole control graph in one process (the recorder runs alone). The
# same bags (test_compose). Composing the fault injector and the IK service with the plant and the
# controller took one 40 s run from 13.8 to 12.1 CPU s and 9.5 to 9.0 s wall (bench/bench_run_cpu.py,
# README benchmarks): two fewer interpreters to start, and their /clock delivered in-process. The
# trajectory generator's process then cost one more interpreter and a /clock sent to it every tick;
# composed, its end ends the run (README benchmarks, "The whole control graph in one process"). Only for
# simulation: in real time the bridge keeps a process of its own, so a stalled controller never
# stalls the watchdog that guards against it.
LOCKSTEP_COMPOSE = ("plant", "controller", "fault_injector", "ik_service", "trajectory_generator")
_SAY = threading.Lock()


def say(text: str) -> None:
    """One whole line on stderr in one write: runs side by side report from their own threads, and
    print's separate write of the newline let two of them run into one line."""
    with _SAY:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()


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


class JobsProgress:
    """Progress of runs going on side by side (each in its own ROS domain, so one /clock cannot
    tell them apart): which are running and for how long, every few seconds; raises
    KeyboardInterrupt in a run's launcher once `stop` is set (Ctrl-C reaches the main thread only)."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop, self.lock = stop, threading.Lock()
        self.running: dict[str, float] = {}
        self.last_print = 0.0

    def for_run(self, name: str):
        with self.lock:
            self.running[name] = time.monotonic()

        def tick() -> None:
            if self.stop.is_set():
                raise KeyboardInterrupt
            now = time.monotonic()
            with self.lock:
                if now - self.last_print < 5.0:
                    return
                self.last_print = now
                text = ", ".join(f"{n} {now - t0:.0f} s" for n, t0 in self.running.items())
            say(f"  running: {text}")
        return tick

    def done(self, name: str) -> None:
        with self.lock:
            self.running.pop(name, None)


def job_domain(slot: int) -> int:
    """The ROS domain of the slot-th side-by-side run: the ones after this process's own
    (ROS_DOMAIN_ID, default 0), wrapping within 1..MAX_DOMAIN_ID, so the runs never hear each
    other or the caller's graph."""
    if not 0 <= slot < MAX_DOMAIN_ID - 1:
        raise ValueError(f"--jobs: at most {MAX_DOMAIN_ID - 1} side by side")
    base = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    return (base + slot) % MAX_DOMAIN_ID + 1


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 experiment", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/experiment")
    parser.add_argument("--cases", default="1,2,3", help="comma list of 1, 2, 3")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))
    parser.add_argument("--duration", type=float, help="circle duration in s (paper: 40)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="wall-clock limit per run, s")
    parser.add_argument("--drives", choices=("sim", "can"), default="sim",
                        help="can: every run over the CAN bridge and the emulated cell (par4 launch --drives can)")
    parser.add_argument("--jobs", type=int, default=DEFAULT_JOBS,
                        help=f"runs side by side, each in its own ROS domain (ROS_DOMAIN_ID + 1 ...); "
                             f"the bags are the same as one at a time (default {DEFAULT_JOBS})")
    parser.add_argument("--params-overlay", action="append", default=[], metavar="FILE",
                        help="a params file loaded over config/par4.yaml in every run (repeatable), "
                             "e.g. config/tuned/spd_tde.yaml from par4 tune; recorded in each bag's metadata")
    parser.add_argument("--compose", default=None, metavar="NODES",
                        help="nodes that share one process in every run (par4 compose); '' = one process "
                             f"each; default {','.join(LOCKSTEP_COMPOSE)} with the simulated drives (README, "
                             "Benchmarks: the lockstep graph's fastest layout, the same bags)")
    args = parser.parse_args(argv)
    compose: tuple[str, ...] = LOCKSTEP_COMPOSE if args.drives == "sim" else ()
    if args.compose is not None:
        try:
            compose = tuple(parse_compose(args.compose)) if args.compose else ()
        except ValueError as exc:
            parser.error(str(exc))
    missing = [f for f in args.params_overlay if not Path(f).is_file()]
    if missing:
        parser.error(f"--params-overlay: no such file: {', '.join(missing)}")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES] + [c for c in ctrls if c not in CONTROLLERS]
    if bad:
        parser.error(f"unknown case or controller: {', '.join(bad)}")
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    out = Path(args.out)
    (out / "bags").mkdir(parents=True, exist_ok=True)
    duration = args.duration or float(load_node_params("trajectory_generator")["circle.duration"])
    revision = git_revision()
    runs = [(c, k) for c in cases for k in ctrls]
    jobs = min(args.jobs, len(runs))
    try:
        domains = [job_domain(k) for k in range(jobs)] if jobs > 1 else []
    except ValueError as exc:
        parser.error(str(exc))

    def prepare(case: str, ctrl: str) -> tuple[str, Path, GraphConfig]:
        name = f"{CASES[case]}_{ctrl}"
        bag = out / "bags" / name
        if bag.exists():
            shutil.rmtree(bag)
        shutil.rmtree(out / "bags" / f"{name}_logs", ignore_errors=True)
        cfg = GraphConfig(ctrl, str(CONFIG_DIR / "scenarios" / f"{CASES[case]}.yaml"), "lockstep", str(bag), None,
                          args.duration, drives=args.drives, compose=compose, overlays=tuple(args.params_overlay))
        cfg.metadata = run_metadata(cfg, case=CASES[case], git_revision=revision)
        return name, bag, cfg

    t_all = time.monotonic()
    bags = [out / "bags" / f"{CASES[c]}_{k}" for c, k in runs]
    from .report.pipeline import ReportPipeline

    # The report's work starts once a core has no run left to take, at idle priority (report.pipeline).
    report = ReportPipeline(out, {CASES[c]: [b for (c2, _), b in zip(runs, bags, strict=True) if c2 == c]
                                  for c in dict.fromkeys(c for c, _ in runs)})
    try:
        code = _run_all(runs, jobs, prepare, domains, out, args, duration, report.bag_done, report.release)
        if code != 0:
            return code
        wall = time.monotonic() - t_all
        print(f"all {len(runs)} runs in {wall:.1f} s ({jobs} at a time); writing the report", file=sys.stderr)
        (out / "RUN_INFO").write_text(
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, git {revision}, {len(runs)} runs of "
            f"{duration:g} s simulated in {wall:.0f} s wall on {os.cpu_count()} cores, {jobs} at a time\n")
        path = report.finish()
    finally:
        report.close()
    print(f"report: {path}")
    return 0


def _run_all(runs: list[tuple[str, str]], jobs: int, prepare: Callable[[str, str], tuple[str, Path, GraphConfig]],
             domains: list[int], out: Path, args: argparse.Namespace, duration: float,
             done: Callable[[Path], None], core_free: Callable[[], None]) -> int:
    """Every run, one at a time or side by side; each bag goes to `done` as its run ends well, and
    `core_free` is called once a core has no run left to take (one at a time: from the start, a
    lockstep graph keeps 1.3 of 2 cores busy)."""
    if jobs == 1:
        core_free()
        for i, (case, ctrl) in enumerate(runs, 1):
            name, bag, cfg = prepare(case, ctrl)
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
            done(bag)
        return 0
    return _run_side_by_side([prepare(c, k) for c, k in runs], domains, out, args.timeout, done, core_free)


def _run_side_by_side(prepared: list[tuple[str, Path, GraphConfig]], domains: list[int], out: Path,
                      timeout: float, done: Callable[[Path], None], core_free: Callable[[], None]) -> int:
    """The runs, len(domains) at a time, each slot on its own ROS domain; the first failure stops
    the rest (their graphs torn down as by Ctrl-C). Lockstep runs are deterministic, so each bag is
    the one a run alone gives (test_experiment_jobs)."""
    stop = threading.Event()
    progress = JobsProgress(stop)
    free: queue.Queue[int] = queue.Queue()
    for d in domains:
        free.put(d)
    total = len(prepared)
    started, started_lock = [0], threading.Lock()

    def one(i: int, name: str, bag: Path, cfg: GraphConfig) -> int:
        domain = free.get()
        with started_lock:
            started[0] += 1
        try:
            if stop.is_set():
                return 130
            say(f"[{i}/{total}] {name} (ROS_DOMAIN_ID {domain})")
            t0 = time.monotonic()
            code = run_graph(cfg, out / "bags" / f"{name}_logs", timeout, progress.for_run(name),
                             env={"ROS_DOMAIN_ID": str(domain)})
            progress.done(name)
            say(f"  {name}: {'ok' if code == 0 else 'FAILED'} in {time.monotonic() - t0:.1f} s")
            if code != 0:
                stop.set()
            else:
                done(bag)
            with started_lock:
                if started[0] == total:  # no run waits for this slot: a core is free
                    core_free()
            return code
        finally:
            free.put(domain)

    with ThreadPoolExecutor(max_workers=len(domains)) as pool:
        futures = [pool.submit(one, i, name, bag, cfg) for i, (name, bag, cfg) in enumerate(prepared, 1)]
        try:
            codes = [f.result() for f in futures]
        except KeyboardInterrupt:
            stop.set()
            for f in futures:
                f.cancel()
            codes = [130]
    return next((c for c in codes if c != 0), 0)
