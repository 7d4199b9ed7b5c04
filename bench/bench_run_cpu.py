#!/usr/bin/env python3
"""Where one lockstep run's CPU goes: each process's CPU time, the wall time, and the path's
real-time factor, per layout, side by side in one run. Prints figures, asserts nothing.

    .venv/bin/python bench/bench_run_cpu.py [--duration 40]
        [--layouts "plant,controller,fault_injector,ik_service;
                    plant,controller,fault_injector,ik_service,trajectory_generator"]

Each layout ("-" = one process per node) is one `par4 launch --mode lockstep --compose LAYOUT
--bag DIR` (case 1, SPD-TDE). Every child process's utime + stime is read from /proc every
50 ms (the last reading before it ends counts). The path's factor is the simulated path (the
generator's "trajectory complete at t") over the wall time from the plant's tick 0 to that
line; "past the path" is the simulated time the loop ran on until the launcher stopped it.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
HZ = os.sysconf("SC_CLK_TCK")


def _children(root: int) -> set[int]:
    """root and every process below it."""
    parents: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            parents.setdefault(ppid, []).append(int(entry))
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        out.add(pid)
        todo.extend(parents.get(pid, []))
    return out


def _cpu(pid: int) -> tuple[str, float] | None:
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        cmd = open(f"/proc/{pid}/cmdline").read().split("\0")
    except OSError:
        return None
    name = next((a for a in cmd if a.startswith("par4_") or a == "launch"), cmd[0])
    if "-m" in cmd:  # a node: its module (and a composed process's nodes)
        module = cmd[cmd.index("-m") + 1]
        name = module + (" " + cmd[cmd.index("-m") + 2] if "compose" in module else "")
    return name, (int(fields[11]) + int(fields[12])) / HZ


def run(layout: str, duration: float, out: Path) -> dict[str, float]:
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", str(60 + os.getpid() % 30)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    shutil.rmtree(out, ignore_errors=True)  # the recorder refuses a bag folder that exists
    logs = out / "logs"
    cmd = [str(REPO / ".venv/bin/par4"), "launch", "--mode", "lockstep", "--duration", str(duration),
           *(["--compose", layout] if layout not in ("", "-") else []), "--bag", str(out / "bag"),
           "--log-dir", str(logs)]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=REPO)
    last: dict[int, tuple[str, float]] = {}
    while proc.poll() is None:
        for pid in _children(proc.pid):
            got = _cpu(pid)
            if got is not None:  # the latest name: a child seen between fork and exec still has its
                # parent's command line, and an exiting one has none left (then keep the last)
                last[pid] = (got[0] or (last[pid][0] if pid in last else ""), got[1])
        time.sleep(0.05)
    wall = time.monotonic() - t0
    per: dict[str, float] = {}
    for name, cpu in last.values():
        per[name] = per.get(name, 0.0) + cpu
    text = "\n".join(p.read_text() for p in logs.glob("*.log"))
    tick0 = re.search(r"\[INFO\] \[([\d.]+)\] \[plant\]: subscribers and fault state present", text)
    done = re.search(r"\[INFO\] \[([\d.]+)\] \[trajectory_generator\]: trajectory complete at t = ([\d.]+) s", text)
    stop = re.search(r"\[plant\]: stopping at t = ([\d.]+) s", text)
    print(f"== layout {layout or 'one process per node'}: exit {proc.returncode}, {wall:.2f} s wall", flush=True)
    for name, cpu in sorted(per.items(), key=lambda kv: -kv[1]):
        print(f"  {cpu:6.2f} CPU s  {name}")
    total = sum(per.values())
    print(f"  {total:6.2f} CPU s  in all")
    figures = {"wall": wall, "cpu": total}
    if tick0 and done and stop:
        path_s = float(done.group(2))
        loop_wall = float(done.group(1)) - float(tick0.group(1))
        figures["factor"] = path_s / loop_wall
        print(f"  path {path_s:.2f} s simulated in {loop_wall:.2f} s wall from tick 0: {path_s / loop_wall:.2f}x real "
              f"time; {float(stop.group(1)) - path_s:.2f} s simulated past the path before the stop", flush=True)
    return figures


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--layouts", default="plant,controller,fault_injector,ik_service;"
                                         "plant,controller,fault_injector,ik_service,trajectory_generator")
    args = ap.parse_args()
    layouts = [part.strip() for part in args.layouts.split(";")]
    results = []
    for i, layout in enumerate(layouts):
        results.append(run(layout, args.duration, REPO / "out" / "bench_run_cpu" / f"layout{i}"))
    if len(results) > 1:
        first = results[0]
        print("vs the first layout (same run): " + ", ".join(
            f"{layouts[i] or '-'}: CPU {r['cpu'] / first['cpu']:.2f}x, wall {r['wall'] / first['wall']:.2f}x"
            for i, r in enumerate(results[1:], 1)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
