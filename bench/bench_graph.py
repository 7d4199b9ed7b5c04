#!/usr/bin/env python3
"""Controller compute per tick; lockstep real-time factor of the whole five-process graph; real-time
mode period jitter, state -> command latency and deadline misses. Prints figures, asserts nothing.

    .venv/bin/python bench/bench_graph.py [--lockstep-seconds 10] [--realtime-seconds 50]
        [--layouts "-;plant,controller,fault_injector,ik_service;
                    plant,controller,fault_injector,ik_service,trajectory_generator"]
        [--cpus="-1,-1;0,1;1,1"] [--backends "python;compiled"] [--no-lockstep] [--no-bag]
        (--realtime-seconds 0: lockstep only)

A lockstep run records a bag (issue 9's figure: "five nodes, bag recorded", as every experiment
run is); `--no-bag` leaves the recorder out. The real-time runs record none.

Each layout ("-" = one process per node; else the nodes `par4 launch --compose` puts in one
process) runs the lockstep graph, then the real-time one, one after the other in this run; the
lockstep real-time factors are printed as ratios to the first layout's. `--cpus` repeats the
real-time run per pair "plant CPU, controller CPU" (their `realtime_cpu`; -1 = any; default: the
config's, plant on CPU 0 and controller on CPU 1), in this run.
`--backends` repeats every run per controller `compute_backend` (default: the configured one).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from bench.cpu_layout import configured_cpus, cpu_overlay  # noqa: E402
from bench.tick_work import node_tick  # noqa: E402
from par4_msgs_py.wiring import TOPICS  # noqa: E402


def controller_compute(backend: str, n: int = 20000, paced: int = 2000) -> float:
    """The tick's work back to back, then paced as the loop paces it (a 5 ms sleep before each):
    the same code on a core that idled a period in between (caches, the hypervisor's halted vCPU)
    is what the graph's /diagnostics figure measures, so the ratio of the two is printed too.
    Returns the paced p99 (us)."""
    ctrl, work = node_tick(backend)

    def ticks(count: int, sleep: float) -> np.ndarray:
        times = []
        for k in range(count):
            if sleep:
                time.sleep(sleep)
            t0 = time.perf_counter()
            work(k)
            times.append(time.perf_counter() - t0)
        return np.array(times[100:]) * 1e6

    warm, cold = ticks(n, 0.0), ticks(paced, 0.005)
    w50, w99, c50, c99 = (np.percentile(x, p) for x in (warm, cold) for p in (50, 99))
    print(f"controller compute per tick ({ctrl.backend}; SPD-TDE, the node's steady tick: reference lookup, "
          f"limits, law, 2 messages packed): p50 {w50:.1f} us, p99 {w99:.1f} us back to back (target p99 < 100 us); "
          f"paced at 200 Hz p50 {c50:.1f} us, p99 {c99:.1f} us = {c50 / w50:.1f}x / {c99 / w99:.1f}x (same run)",
          flush=True)
    return c99


class Probe:
    """Watches /diagnostics from this process while the graph runs."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray

        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node("bench_graph_probe")
        self.diag: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, TOPICS["diagnostics"].name, self.on_diag, 10)
        self.stop = False
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()

    def spin(self) -> None:
        while not self.stop:
            self.rclpy.spin_once(self.node, timeout_sec=0.05)

    def on_diag(self, msg) -> None:
        for st in msg.status:
            self.diag[st.name] = {kv.key: kv.value for kv in st.values}

    def close(self) -> None:
        self.stop = True
        self.thread.join()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def run(mode: str, seconds: float, probe: Probe, log: Path, compose: tuple[str, ...] = (),
        cpus: tuple[int, int] | None = None, backend: str = "", bag: bool = False) -> None:
    from par4_tools.graph import GraphConfig
    from par4_tools.launch import run_graph

    overlays: tuple[str, ...] = ()
    lines = []  # pinned loop nodes, a compute backend: a parameter overlay, as an operator would
    if cpus is not None and (pinning := cpu_overlay(cpus)):
        lines.append(pinning)
    if backend:
        lines.append(f"controller:\n  ros__parameters:\n    compute_backend: {backend}\n")
    for k, text in enumerate(lines):
        log.mkdir(parents=True, exist_ok=True)
        overlay = log / f"overlay{k}.yaml"
        overlay.write_text(text)
        overlays += (str(overlay),)
    bag_dir = None
    if bag:  # as every run of the experiment is: the recorder is part of the graph measured
        bag_dir = log / "bag"
        if bag_dir.exists():
            shutil.rmtree(bag_dir)
    cfg = GraphConfig(controller="spd_tde", mode=mode, duration=seconds, compose=compose, overlays=overlays,
                      bag=None if bag_dir is None else str(bag_dir))
    code = run_graph(cfg, log, timeout=20 * seconds + 120)
    if code != 0:
        print(f"  {mode} run failed ({code}); logs in {log}")


def plant_log(log: Path) -> str:
    """The plant's log: its own process's, or that of the process it was composed into."""
    files = sorted(log.glob("*plant*.log"))
    return files[0].read_text() if files else ""


def realtime_figures(probe: Probe, cpus: tuple[int, int]) -> None:
    plant, ctrl = probe.diag.get("par4/plant", {}), probe.diag.get("par4/controller", {})
    ticks = max(int(plant.get("ticks", "0")), 1)
    late = int(plant.get("late_commands", "0"))
    print(f"realtime, plant CPU {cpus[0]}, controller CPU {cpus[1]} (-1 = any): scheduling plant "
          f"{plant.get('scheduling')}, controller {ctrl.get('scheduling')}")
    print(f"realtime: plant period p50 {plant.get('period_ms_p50')} ms, p99 {plant.get('period_ms_p99')} ms; "
          f"state -> command p50 {plant.get('state_to_command_us_p50')} us, p99 "
          f"{plant.get('state_to_command_us_p99')} us (target < 1 ms)")
    print(f"realtime: {late} periods without a fresh command in {ticks} ticks = "
          f"{late * 10000 / ticks:.1f} per 10,000 (target <= 10); controller compute p99 "
          f"{ctrl.get('compute_us_p99')} us wall, {ctrl.get('compute_cpu_us_p99')} us on its CPU (p50 "
          f"{ctrl.get('compute_us_p50')} / {ctrl.get('compute_cpu_us_p50')}); deadline misses "
          f"{ctrl.get('deadline_miss')}, watchdog trips {plant.get('watchdog_trips')}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lockstep-seconds", type=float, default=10.0)
    ap.add_argument("--realtime-seconds", type=float, default=50.0, help="0: no real-time runs")
    ap.add_argument("--layouts", default="-;plant,controller,fault_injector,ik_service;"
                                         "plant,controller,fault_injector,ik_service,trajectory_generator")
    ap.add_argument("--cpus", default="", help='real time: "plant,controller" CPU pairs, ";"-separated '
                    "(-1 = any; default: the config's)")
    ap.add_argument("--no-lockstep", action="store_true", help="the real-time runs only")
    ap.add_argument("--no-bag", action="store_true", help="lockstep without the recorder (the issue's "
                    "figure records a bag, as every experiment run does)")
    ap.add_argument("--backends", default="", help='controller compute_backend per run, ";"-separated '
                    '(e.g. "python;compiled"); default: the configured one')
    args = ap.parse_args()
    backends = [b.strip() for b in args.backends.split(";")] if args.backends else [""]
    pairs = ([tuple(int(c) for c in part.split(",")) for part in args.cpus.split(";")] if args.cpus
             else [configured_cpus()])
    layouts = [() if part.strip() == "-" else tuple(n.strip() for n in part.split(","))
               for part in args.layouts.split(";")]
    mode = os.environ.get("RMW_FASTRTPS_PUBLICATION_MODE", "unset: SYNCHRONOUS, rmw_fastrtps's default")
    print(f"publication mode: RMW_FASTRTPS_PUBLICATION_MODE={mode}", flush=True)
    paced = {b or "auto": controller_compute(b or "auto") for b in backends}
    if len(paced) > 1:
        first = next(iter(paced.values()))
        print("controller compute paced p99 vs " + next(iter(paced)) + " (same run): "
              + ", ".join(f"{b}: {v / first:.2f}x" for b, v in list(paced.items())[1:]), flush=True)
    bag_note = ", no bag" if args.no_bag else ", bag recorded"
    probe = Probe()
    factors: dict[str, float] = {}
    try:
        for compose, backend in ((c, b) for c in layouts for b in backends):
            name = ("+".join(compose) if compose else "one process per node") + (f", {backend}" if backend else "")
            tag = ("_".join(compose) or "per_process") + (f"_{backend}" if backend else "")
            print(f"== layout: {name}", flush=True)
            log = REPO / "out" / "bench_graph" / f"lockstep_{tag}"
            if not args.no_lockstep:
                run("lockstep", args.lockstep_seconds, probe, log, compose, backend=backend, bag=not args.no_bag)
            # From the plant's own log: wall stamps of tick 0 and of its stop, and the sim time reached.
            text = plant_log(log) if not args.no_lockstep else ""
            start = re.search(r"\[INFO\] \[([\d.]+)\] \[plant\]: subscribers and fault state present", text)
            end = re.search(r"\[INFO\] \[([\d.]+)\] \[plant\]: stopping at t = ([\d.]+) s", text)
            if start and end:
                wall, sim = float(end.group(1)) - float(start.group(1)), float(end.group(2))
                factors[name] = sim / wall
                print(f"lockstep real-time factor of the whole graph{bag_note}: {sim / wall:.2f}x ({sim:.1f} s "
                      f"simulated in {wall:.1f} s wall, plant tick 0 to stop; target >= 10x)", flush=True)
            for cpus in pairs if args.realtime_seconds > 0 else ():
                probe.diag.clear()
                pin = "" if cpus == configured_cpus() else f"_cpus_{cpus[0]}_{cpus[1]}"
                run("realtime", args.realtime_seconds, probe, REPO / "out" / "bench_graph" / f"realtime_{tag}{pin}",
                    compose, cpus, backend)
                realtime_figures(probe, cpus)
        if len(factors) > 1:
            first = next(iter(factors.values()))
            print(f"lockstep real-time factor vs {next(iter(factors))} (same run): "
                  + ", ".join(f"{n}: {f / first:.2f}x" for n, f in list(factors.items())[1:]))
    finally:
        probe.close()
    return 0

if __name__ == "__main__":
    raise SystemExit(main())
