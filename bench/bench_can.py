#!/usr/bin/env python3
"""The CAN path's figures: frames per period and bus load (from the DBC), the added state -> command
latency of the CAN backend against the simulated one in one run each way, and the time from a
silent board to torque off. Prints figures, asserts nothing.

    .venv/bin/python bench/bench_can.py [--seconds 3] [--nine [--duration 40]]

--nine also runs the paper's nine runs (`par4 experiment`) with both backends and prints the
largest RMSE difference (the suite checks a 2 s run; this is the whole matrix, ~2 x 5 min at 40 s).
The bus is python-can's udp_multicast with TTL 0 (host only; par4_can.codec.open_bus).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("ROS_DOMAIN_ID", str(200 + os.getpid() % 30))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from rosbags.highlevel import AnyReader  # noqa: E402

from par4_can.codec import CellCodec  # noqa: E402
from par4_control.config import CONFIG_DIR, load_node_params  # noqa: E402
from par4_msgs_py.wiring import TOPICS  # noqa: E402
from par4_tools.graph import GraphConfig  # noqa: E402
from par4_tools.launch import run_graph  # noqa: E402

SCENARIO = str(CONFIG_DIR / "scenarios" / "case2_payload.yaml")


def bus_load() -> None:
    codec = CellCodec("")
    rate = 1.0 / float(load_node_params("plant")["sample_time"])
    print(f"== frames per period and bus load ({codec.path.name}, {rate:.0f} Hz; worst-case bit stuffing)")
    for label, lockstep, emulated in (("lockstep", True, False), ("real time", False, False),
                                      ("lockstep, emulated cell (+EMU_POSE)", True, True)):
        frames = codec.period_frames(lockstep, emulated)
        bits = sum(CellCodec.frame_bits(m.length, m.is_extended_frame) for m in frames)
        loads = ", ".join(f"{bits * rate / br * 100:.1f} % at {br // 1000} kbit/s" for br in (500_000, 1_000_000))
        print(f"  {label:38s} {len(frames):2d} frames, {bits} bits per period: {loads}")
    print("  (a fault-state change adds 14 EMU_FAULT frames once; CELL_CTRL only on enable / disable)")


def last_plant_diagnostics(bag: Path) -> dict[str, str]:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == TOPICS["diagnostics"].name]
        last: dict[str, str] = {}
        for c, _, raw in reader.messages(connections=conns):
            for st in reader.deserialize(raw, c.msgtype).status:
                if st.name == "par4/plant":
                    last = {kv.key: kv.value for kv in st.values}
    return last


def emulator_stats(logs: Path) -> dict:
    m = re.search(r"stopping after \d+ periods: (\{.*\})", (logs / "cell_emulator.log").read_text())
    return json.loads(m.group(1)) if m else {}


def one_run(base: Path, name: str, **cfg) -> tuple[dict[str, str], dict]:
    bag, logs = base / name, base / f"{name}_logs"
    code = run_graph(GraphConfig(controller="spd_tde", scenario=SCENARIO, bag=str(bag), **cfg), logs, 600)
    if code != 0:
        print(f"  {name}: run failed ({code}), logs in {logs}")
        return {}, {}
    return last_plant_diagnostics(bag), (emulator_stats(logs) if cfg.get("drives") == "can" else {})


def latency(base: Path, seconds: float) -> None:
    print(f"== state -> command, {seconds:g} s of case 2 with SPD-TDE, each backend in one run")
    for mode in ("lockstep", "realtime"):
        sim, _ = one_run(base, f"{mode}_sim", mode=mode, duration=seconds, drives="sim")
        can, emu = one_run(base, f"{mode}_can", mode=mode, duration=seconds, drives="can")
        if not sim or not can:
            continue
        s50, s99 = float(sim["state_to_command_us_p50"]), float(sim["state_to_command_us_p99"])
        b50, b99 = emu.get("state_to_command_us_p50", float("nan")), emu.get("state_to_command_us_p99", float("nan"))
        print(f"  {mode}: sim backend, node (state published -> command in): p50 {s50:.0f} us, p99 {s99:.0f} us; "
              f"step {float(sim['step_cost_us_p50']):.0f} us")
        step = ("step (SYNC -> both samples in, the cell's physics included)" if mode == "lockstep"
                else "step (take the newest samples, send the command)")
        print(f"  {mode}: can backend, node (state published -> command in): p50 "
              f"{float(can['state_to_command_us_p50']):.0f} us; {step} p50 {float(can['step_cost_us_p50']):.0f} us")
        print(f"  {mode}: can backend, board (STATE sent -> CMD for it in): p50 {b50:.0f} us, p99 {b99:.0f} us "
              f"-> added by the CAN path: p50 {b50 - s50:+.0f} us, p99 {b99 - s99:+.0f} us")
        if mode == "realtime":
            print("  realtime: (the board's figure includes the wait for the bridge's next tick plus the phase of the "
                  "two clocks; the sim backend waits for its next tick too, which its node-side figure does not count)")
        lost = {k: v for k, v in can.items() if k.startswith("can_") and k not in ("can_link", "can_dbc")}
        print(f"  {mode}: can link counters {lost}")


def silent_board(base: Path) -> None:
    print("== a board falls silent (real time, board 2 at 2 s): time to torque off")
    limit = int(load_node_params("plant")["can.max_lost_periods"])
    diag, emu = one_run(base, "silent", mode="realtime", duration=3.0, drives="can", can_inject=("silent:2:400",))
    ms = emu.get("silent_to_torque_off_ms")
    print(f"  can.max_lost_periods {limit}: last sample of board 2 -> first TORQUE_OFF at the cell: "
          f"{ms if ms is None else f'{ms:.1f} ms'} ({limit + 1} periods = {(limit + 1) * 5} ms + the phase "
          f"between the two clocks); plant: {diag.get('disable_reason', '?')}")


def nine(base: Path, duration: float | None) -> None:
    print("== the nine runs, sim and can backends")
    out = {}
    for drives in ("sim", "can"):
        d = base / f"nine_{drives}"
        cmd = [sys.executable, "-m", "par4_tools.cli", "experiment", "--out", str(d), "--drives", drives]
        if duration:
            cmd += ["--duration", str(duration)]
        subprocess.run(cmd, check=True, cwd=REPO)
        with (d / "metrics.csv").open() as fh:
            out[drives] = {(r["case"], r["controller"], r["metric"], r["index"]): float(r["rmse_deg"])
                           for r in csv.DictReader(fh)}
    worst = max(abs(out["sim"][k] - out["can"][k]) for k in out["sim"])
    print(f"  {len(out['sim'])} RMSE values; largest |sim - can| = {worst:.3g} deg")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--nine", action="store_true")
    ap.add_argument("--duration", type=float, help="--nine: circle duration (default the paper's 40 s)")
    args = ap.parse_args()
    bus_load()
    with tempfile.TemporaryDirectory(prefix="bench_can_") as tmp:
        base = Path(tmp)
        latency(base, args.seconds)
        silent_board(base)
        if args.nine:
            nine(base, args.duration)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
