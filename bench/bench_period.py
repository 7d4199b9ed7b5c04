#!/usr/bin/env python3
"""Where a period's CPU time goes, timed inside the node processes: the loop's functions and every
rclpy publication wrapped with thread CPU time (a sitecustomize written for the run, on the nodes'
PYTHONPATH; each wrapper adds 1-2 us). Prints figures, asserts nothing.

    .venv/bin/python bench/bench_period.py [--duration 40] [--realtime-duration 15] [--sends 600]

1. Lockstep, composed as `par4 experiment` runs it (the five control nodes in one process), with a
   bag: CPU us per tick of each wrapped function.
2. Real time, one process per node, no bag: each publication's CPU time, p50 / p99, per process
   and topic.
3. The floor under a publication to another process: a bare loopback UDP `sendto` of 200 bytes to
   a reader blocked in another process, paced at 5 ms, then back to back.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from par4_tools.experiment import LOCKSTEP_COMPOSE  # noqa: E402

COMPOSE = ",".join(LOCKSTEP_COMPOSE)  # as par4 experiment composes a lockstep run

# (module, class, attribute, label): what the lockstep table lists, outermost first.
WRAPPED = [
    ("par4_sim.nodes.plant_node", "PlantNode", "on_command", "plant on_command (the bridge's period)"),
    ("par4_sim.nodes.plant_node", "PlantNode", "advance", "  advance"),
    ("par4_sim.plant", "Plant", "step", "    Plant.step"),
    ("par4_sim.model", "Integrator", "advance", "      Integrator.advance (compiled)"),
    ("par4_sim.nodes.plant_node", "PlantNode", "check_soft_limits", "    check_soft_limits"),
    ("par4_sim.nodes.plant_node", "PlantNode", "publish_tick", "  publish_tick"),
    ("par4_sim.nodes.plant_node", "PlantNode", "valid_command", "  valid_command"),
    ("par4_control.nodes.controller_node", "ControllerNode", "on_state", "controller on_state"),
    ("par4_control.nodes.controller_node", "ControllerNode", "tick", "  tick"),
    ("par4_control.nodes.controller_node", "ControllerNode", "publish", "    publish (both messages)"),
]

SITECUSTOMIZE = """
import atexit, json, os, sys, time, functools, importlib
_OUT = os.environ.get("PAR4_BENCH_PERIOD_OUT")
if _OUT:
    _calls, _pubs = {}, {}
    def _wrap(module, cls, attr, label):
        try:
            klass = getattr(importlib.import_module(module), cls)
        except Exception:
            return
        f = getattr(klass, attr)
        @functools.wraps(f)
        def g(*a, **k):
            c = time.thread_time_ns()
            try:
                return f(*a, **k)
            finally:
                d = _calls.setdefault(label, [0, 0]); d[0] += time.thread_time_ns() - c; d[1] += 1
        setattr(klass, attr, g)
    import rclpy.publisher as _P
    _publish = _P.Publisher.publish
    def _timed_publish(self, msg):
        c = time.thread_time_ns()
        try:
            return _publish(self, msg)
        finally:
            _pubs.setdefault(self.topic_name, []).append(time.thread_time_ns() - c)
    _P.Publisher.publish = _timed_publish
    for _w in json.loads(os.environ["PAR4_BENCH_PERIOD_WRAP"]):
        _wrap(*_w)
    def _dump():
        with open(os.path.join(_OUT, f"{os.getpid()}.json"), "w") as fh:
            json.dump({"argv": sys.argv, "calls": _calls, "pubs": _pubs, "cpu": time.process_time()}, fh)
    atexit.register(_dump)
"""


def run_graph(mode: str, duration: float, work: Path, bag: bool) -> list[dict]:
    """One `par4 launch` with the timing wrappers; every node process's dump."""
    out, site = work / f"{mode}_out", work / "site"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    env = dict(os.environ, PAR4_BENCH_PERIOD_OUT=str(out), PAR4_BENCH_PERIOD_WRAP=json.dumps(WRAPPED),
               PYTHONPATH=os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH", "")) if p),
               ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(60 + os.getpid() % 30)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [str(REPO / ".venv/bin/par4"), "launch", "--mode", mode, "--duration", str(duration),
           "--log-dir", str(work / f"{mode}_logs")]
    if mode == "lockstep":
        cmd += ["--compose", COMPOSE]
    if bag:
        shutil.rmtree(work / f"{mode}_bag", ignore_errors=True)
        cmd += ["--bag", str(work / f"{mode}_bag")]
    subprocess.run(cmd, env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    dumps = [json.loads(p.read_text()) for p in out.glob("*.json")]
    return [d for d in dumps if any("par4" in a for a in d["argv"])]


def lockstep_table(dumps: list[dict]) -> None:
    loop = next((d for d in dumps if "plant on_command (the bridge's period)" in d["calls"]), None)
    if loop is None:
        print("  no loop process found")
        return
    ticks = loop["calls"]["plant on_command (the bridge's period)"][1]
    print(f"== lockstep, {COMPOSE} composed, bag recorded: CPU us per tick over {ticks} ticks")
    for _, _, _, label in WRAPPED:
        if label in loop["calls"]:
            ns, n = loop["calls"][label]
            print(f"  {label:42s} {ns / ticks / 1e3:7.1f}   ({n / ticks:.2f} calls)")
    pubs = loop["pubs"]
    total = sum(sum(v) for v in pubs.values())
    print(f"  {'rclpy publish, every topic':42s} {total / ticks / 1e3:7.1f}   "
          f"({sum(len(v) for v in pubs.values()) / ticks:.2f} calls)")
    print(f"  {'the process (start-up included)':42s} {loop['cpu'] / ticks * 1e6:7.1f}")


def publish_table(dumps: list[dict]) -> None:
    print("== real time, one process per node: CPU us per publication, p50 / p99")
    for d in dumps:
        name = next((a for a in d["argv"] if "par4" in a), "?").rsplit("/", 1)[-1]
        for topic, ns in sorted(d["pubs"].items()):
            if len(ns) >= 100:
                a = np.asarray(ns) / 1e3
                print(f"  {name:38s} {topic:28s} n={len(a):6d}  {np.percentile(a, 50):6.1f} / "
                      f"{np.percentile(a, 99):6.1f}")


def bare_sendto(sends: int) -> None:
    reader = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    reader.bind(("127.0.0.1", 0))
    port = reader.getsockname()[1]
    pid = os.fork()
    if pid == 0:  # the reader: blocked in recv between datagrams
        while reader.recv(65535) != b"end":
            pass
        os._exit(0)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    payload = b"x" * 200
    print("== a bare loopback sendto of 200 bytes, reader blocked in another process: CPU us, p50 / p99")
    for paced in (True, False):
        cpu = []
        for _ in range(sends):
            if paced:
                time.sleep(0.005)
            c = time.thread_time_ns()
            sender.sendto(payload, ("127.0.0.1", port))
            cpu.append((time.thread_time_ns() - c) / 1e3)
        print(f"  {'paced at 5 ms' if paced else 'back to back':14s} {np.percentile(cpu, 50):6.1f} / "
              f"{np.percentile(cpu, 99):6.1f}")
    sender.sendto(b"end", ("127.0.0.1", port))
    os.waitpid(pid, 0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0, help="lockstep circle, s")
    ap.add_argument("--realtime-duration", type=float, default=15.0, help="real-time circle, s (0: skip)")
    ap.add_argument("--sends", type=int, default=600)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_period_"))
    try:
        lockstep_table(run_graph("lockstep", args.duration, work, bag=True))
        if args.realtime_duration > 0:
            publish_table(run_graph("realtime", args.realtime_duration, work, bag=False))
        bare_sendto(args.sends)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
