"""cell_emulator: both STM32 boards of the cell, their four drives and the robot, on a CAN bus.

It speaks exactly the frames of config/par4_cell.dbc (par4_can.codec) and runs the project's plant
(par4_sim.plant.Plant: Pinocchio model, drive chain, encoders) behind them, so a bridge on the bus
cannot tell it from the cell except by the physics. Board behaviour:
- CMD_B<b> latches board b's two DAC codes at once (TORQUE_OFF drops the command: 0 V, nothing in
  flight). A command for another sample than the current one (PERIOD; lockstep: exactly the
  current, real time: at most MAX_COMMAND_AGE samples old) is late and refused, a repeated COUNTER
  is refused, either raises RX_ERROR in the next STATE frame.
- board watchdog: the drives' own command timeout (drive.command_timeout_periods) cuts the torque
  when no command comes (SimBackend's, the same code as the simulated backend).
- CELL_CTRL: BRAKE 1 = servo off and brakes, 0 = servo on (the enable sequence); REPORT = send the
  current STATE / MOTION at once. In real time the boards start braked, as at power-up (their
  clock runs from the start); in lockstep nothing moves before the first SYNC and they start as
  the simulator does (released), so the two backends start from the same bits.
- DAC and encoder resolution are the plant's drive parameters; the frames carry the integers.
- lockstep (`--clock-mode lockstep`): SYNC k runs sample period k (a missed SYNC is caught up:
  the board runs the periods it missed on its latched command, as its own clock would); the
  answer is STATE / MOTION for sample k + 1. realtime: the boards run on their own 200 Hz clock.
- bus-off (injected): the boards neither send nor receive (the emulated cell's two boards share
  one bus-off: one transceiver, one brake line); the cell goes to its safe state at once (torque
  off, brakes), recovers after the given periods with RECOVERED set and the servo off until the
  next enable (CELL_CTRL BRAKE 0). In lockstep the SYNCs still pace the cell's time meanwhile (the
  robot's time runs on; only the boards are deaf and mute).
- EMU_FAULT_<nn> (emulated cell only): the fault state's fields, applied when the last arrives;
  EMU_POSE_<x|y|z|theta>: the simulated platform pose, sent after STATE_B1.

Faults for tests are injected with `--inject KIND:BOARD:TICK[:N]` (repeatable; or the parameter
`inject`, a list of the same strings, as `par4 launch` passes GraphConfig.can_inject): drop (board's
frames of N samples from TICK are not sent), repeat (sent twice), late (sent one sample late), dlc
(STATE with a wrong DLC), unknown (an extra frame with an ID the DBC lacks), silent (board stops
sending from TICK), busoff (N periods).
Parameters: the `plant` section of every --params-file given (later files win), as the bridge
reads it, then the `cell_emulator` section.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from par4_control.config import ConfigError, load_node_params
from par4_sim.faults import FaultState
from par4_sim.model import SimulationError
from par4_sim.plant import Plant

from .codec import BOARDS, COUNTER_MOD, FAULT_NAMES, CellCodec, open_bus

MAX_COMMAND_AGE = 2  # real time: samples a command may answer behind the board's current one
MAX_CATCH_UP = 8  # lockstep: periods a SYNC may be ahead of the board before it is refused


@dataclass(frozen=True)
class Injection:
    kind: str  # drop | repeat | late | dlc | unknown | silent | busoff
    board: int
    tick: int
    n: int = 1

    @staticmethod
    def parse(text: str) -> Injection:
        parts = text.split(":")
        if len(parts) not in (3, 4) or parts[0] not in ("drop", "repeat", "late", "dlc", "unknown", "silent",
                                                        "busoff"):
            raise ValueError(f"--inject KIND:BOARD:TICK[:N], got {text!r}")
        inj = Injection(parts[0], int(parts[1]), int(parts[2]), int(parts[3]) if len(parts) == 4 else 1)
        if inj.board not in BOARDS:
            raise ValueError(f"--inject: board must be one of {BOARDS}")
        return inj

    def covers(self, tick: int) -> bool:
        return self.tick <= tick < self.tick + self.n


class CellEmulator:
    def __init__(self, params: dict[str, Any], bus: can.BusABC, codec: CellCodec, lockstep: bool,
                 seed: int = 0, injections: list[Injection] | None = None) -> None:
        self.plant = Plant(params, seed=seed)
        self.plant.reset()
        self.sim = self.plant.backend
        if not lockstep:  # a board powers up with servo off and brakes on: its clock runs from now
            self.sim.set_brake(True)
        self.drive = self.sim.drive
        self.h = self.plant.sample_time / self.plant.internal_steps
        codec.check_against(self.drive.dac_step, self.drive.encoder_step, self.drive.encoder_step / self.h,
                            self.drive.command_bits)
        self.bus, self.codec, self.lockstep = bus, codec, lockstep
        self.injections = list(injections or [])
        self.last_cmd_counter: dict[int, int | None] = {b: None for b in BOARDS}
        self.last_ctrl_counter: int | None = None
        self.rx_error = {b: False for b in BOARDS}
        self.recovered = False
        self.bus_off_until: int | None = None
        self.fault_values = FaultState().to_array(0.0).tolist()
        self.counts: dict[str, int] = defaultdict(int)
        self.held: list[can.Message] = []  # "late" frames, sent after the next sample's
        # state -> command latency at the board: sample frames sent -> first command for that sample
        self.sent_at: dict[int, float] = {}
        self.latency_us: list[float] = []
        self.silent_since: float | None = None  # a board's first sample not sent (injected silence)
        self.torque_off_at: float | None = None  # first TORQUE_OFF received after that, wall time
        self.running = True

    @property
    def tick(self) -> int:
        return self.plant.tick

    # ---- receiving --------------------------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        if msg.arbitration_id in self.codec.board_ids:
            return  # our own frames, echoed by the bus
        f = self.codec.decode_counted(msg, self.counts)
        if f is None:
            for b in BOARDS:
                self.rx_error[b] = True
            return
        if self.bus_off_until is not None and f.kind != "SYNC":  # lockstep: SYNC stays the cell's clock
            self.counts["rx_while_bus_off"] += 1
            return
        if f.kind == "CMD":
            self.on_cmd(f.board, f.values)
        elif f.kind == "CELL_CTRL":
            self.on_ctrl(f.values)
        elif f.kind == "SYNC":
            self.on_sync(int(f.values["COUNTER"]))
        elif f.kind == "EMU_FAULT":
            self.on_fault(f.board, float(next(iter(f.values.values()))))

    def on_cmd(self, b: int, v: dict[str, Any]) -> None:
        counter, period = int(v["COUNTER"]), int(v["PERIOD"])
        if counter == self.last_cmd_counter[b]:
            self.counts["repeated_cmd"] += 1
            self.rx_error[b] = True
            return
        self.last_cmd_counter[b] = counter
        age = (self.tick - period) % COUNTER_MOD
        if age > (0 if self.lockstep else MAX_COMMAND_AGE):
            self.counts["late_cmd"] += 1
            self.rx_error[b] = True
            return
        sent = self.sent_at.pop(period, None)
        if sent is not None:
            self.latency_us.append((time.perf_counter() - sent) * 1e6)
        j = 2 * (b - 1)
        if v["TORQUE_OFF"]:
            if self.torque_off_at is None and self.silent_since is not None:
                self.torque_off_at = time.perf_counter()  # the bridge's answer to a silent board
            self.counts["torque_off"] += 1
            self.sim.torque_off()
            return
        # One SimBackend for the four drives: board b's codes replace its two joints' of the latch.
        codes = self.codes()
        latched = self.sim.latched
        clipped = latched[1].tolist() if latched is not None else [False] * 4
        codes[j], codes[j + 1] = int(v["DAC_A"]), int(v["DAC_B"])
        clipped[j], clipped[j + 1] = bool(v["CLIP_A"]), bool(v["CLIP_B"])
        self.sim.apply_codes(codes, clipped)
        self.counts["cmd"] += 1

    def codes(self) -> list[int]:
        """The latched DAC codes (0 where torque is off)."""
        latched = self.sim.latched
        if latched is None:
            return [0, 0, 0, 0]
        k = self.drive.dac_step * self.drive.torque_per_volt
        return [round(t / k) for t in latched[0].tolist()]

    def on_ctrl(self, v: dict[str, Any]) -> None:
        counter = int(v["COUNTER"])
        if counter == self.last_ctrl_counter:
            self.counts["repeated_ctrl"] += 1
            return
        self.last_ctrl_counter = counter
        self.sim.set_brake(bool(v["BRAKE"]))
        if not v["BRAKE"]:
            self.recovered = False  # enabled again after a bus-off
        if v["REPORT"]:
            self.send_sample()

    def on_sync(self, counter: int) -> None:
        ahead = (counter - self.tick) % COUNTER_MOD
        if ahead >= MAX_CATCH_UP:
            self.counts["stale_sync"] += 1
            for b in BOARDS:
                self.rx_error[b] = True
            return
        self.counts["missed_sync"] += ahead
        for _ in range(ahead + 1):
            self.period()

    def on_fault(self, index: int, value: float) -> None:
        self.fault_values[index] = value  # index 1.. : FAULT_FIELDS[index]
        if index == len(FAULT_NAMES):
            try:
                self.plant.set_faults(FaultState.from_array(self.fault_values))
                self.counts["fault_states"] += 1
            except ValueError:
                self.counts["bad_fault_state"] += 1

    # ---- one sample period --------------------------------------------------------------------------
    def period(self) -> None:
        nxt = self.tick + 1
        for inj in self.injections:
            if inj.kind == "busoff" and inj.tick == nxt and self.bus_off_until is None:
                self.bus_off_until = nxt + inj.n
                self.sim.torque_off()
                self.sim.set_brake(True)  # the board's safe state; the bridge hears nothing meanwhile
                self.counts["bus_off"] += 1
        try:
            self.sim.advance()
        except SimulationError:  # as the plant node does: torque off, brakes, and the period runs
            self.counts["simulation_faults"] += 1
            self.sim.torque_off()
            self.sim.set_brake(True)
            self.sim.advance()
        if self.bus_off_until is not None and self.tick >= self.bus_off_until:
            self.bus_off_until, self.recovered = None, True
            self.last_cmd_counter = {b: None for b in BOARDS}
        if self.bus_off_until is None:
            self.send_sample()

    def send_sample(self) -> None:
        r = self.sim.read()
        k = self.drive.dac_step * self.drive.torque_per_volt
        step = self.drive.encoder_step
        # The integers behind the simulator's readings (each is n x step exactly: round gets n back).
        pos = [round(q / step) for q in r.q.tolist()]
        vel = [round(qd * self.h / step) for qd in r.qd.tolist()]
        eff = [round(e / k) for e in r.effort.tolist()]
        sat = r.saturated.tolist()
        enabled = not self.sim.brake_engaged
        out: list[can.Message] = list(self.held)
        self.held = []
        for b in BOARDS:
            j = 2 * (b - 1)
            inj = {i.kind for i in self.injections if i.board == b and i.covers(self.tick)}
            if any(i.kind == "silent" and i.board == b and self.tick >= i.tick for i in self.injections):
                if self.silent_since is None:
                    self.silent_since = time.perf_counter()
                continue
            flags = {"SAT_A": sat[j], "SAT_B": sat[j + 1], "ENABLED": enabled, "TIMED_OUT": self.sim.timed_out,
                     "RECOVERED": self.recovered, "RX_ERROR": self.rx_error[b]}
            self.rx_error[b] = False
            frames = [self.codec.encode_state(b, (pos[j], pos[j + 1]), flags, self.tick),
                      self.codec.encode_motion(b, (vel[j], vel[j + 1]), (eff[j], eff[j + 1]), self.tick)]
            if "drop" in inj:
                continue
            if "late" in inj:
                self.held += frames
                continue
            if "dlc" in inj:
                frames[0] = can.Message(arbitration_id=frames[0].arbitration_id, is_extended_id=False,
                                        data=bytes(frames[0].data)[:-1])
            if "unknown" in inj:
                out.append(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x00" * 8))
            if b == 1:  # the emulated cell's ground truth, right after STATE_B1 (codec.POSE_NAMES)
                frames[1:1] = [self.codec.encode_pose(i, v) for i, v in enumerate(self.sim.pose.tolist(), 1)
                               if i in self.codec.pose]
            out += frames
            if "repeat" in inj:
                out += frames
        self.sent_at[self.tick % COUNTER_MOD] = time.perf_counter()
        for m in out:
            self.bus.send(m)

    # ---- loops ----------------------------------------------------------------------------------------
    def run(self) -> None:
        if self.lockstep:
            while self.running:
                msg = self.bus.recv(0.1)
                if msg is not None:
                    self.handle(msg)
            return
        period = self.plant.sample_time
        start = time.monotonic() - self.tick * period
        while self.running:
            deadline = start + (self.tick + 1) * period
            while True:  # every frame that is there, even when late: a board never stops listening
                msg = self.bus.recv(max(deadline - time.monotonic(), 0.0))
                if msg is None:
                    break
                self.handle(msg)
            late = time.monotonic() - deadline
            if late > MAX_CATCH_UP * period:  # starved: slip the clock rather than burst through samples
                start += late
                self.counts["clock_slips"] += 1
            self.period()

    def stats(self) -> dict[str, Any]:
        lat = np.array(self.latency_us) if self.latency_us else np.zeros(1)
        silent = (self.torque_off_at - self.silent_since) * 1e3 if self.torque_off_at is not None else None
        return {"ticks": self.tick, "counts": dict(self.counts),
                "state_to_command_us_p50": float(np.percentile(lat, 50)),
                "state_to_command_us_p99": float(np.percentile(lat, 99)), "latency_samples": len(self.latency_us),
                "silent_to_torque_off_ms": silent}


def load_params(files: list[str | None], overrides: dict[str, Any]) -> dict[str, Any]:
    """The plant section as the bridge reads it from the same files, then the files' own
    `cell_emulator` sections (launchers put the emulator's overrides there), then -p overrides."""
    import yaml

    params: dict[str, Any] = {}
    for f in files:
        params.update(load_node_params("plant", f))
    for f in files:
        if f:
            own = (yaml.safe_load(Path(f).read_text()) or {}).get("cell_emulator", {}).get("ros__parameters", {})
            params.update(_flat(own))
    params.update(overrides)
    return params


def _flat(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def parse_ros_args(argv: list[str]) -> tuple[list[str], dict[str, Any], list[str]]:
    """--ros-args --params-file F [-p k:=v] as `par4 launch` and ros2 run pass them; the rest."""
    files, overrides, rest = [], {}, []
    it = iter(argv)
    inside = False
    for a in it:
        if a == "--ros-args":
            inside = True
        elif a == "--":
            inside = False
        elif inside and a == "--params-file":
            files.append(next(it))
        elif inside and a in ("-p", "--param"):
            import yaml

            k, _, v = next(it).partition(":=")
            overrides[k] = yaml.safe_load(v)
        elif inside and a.startswith("-"):
            continue
        else:
            rest.append(a)
    return files, overrides, rest


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and not argv[0].startswith("-") and "emulator" in argv[0]:
        argv = argv[1:]  # `par4 node cell_emulator ...` passes its name first
    files, overrides, rest = parse_ros_args(argv)
    ap = argparse.ArgumentParser(prog="cell_emulator", description=__doc__.splitlines()[0])
    ap.add_argument("--inject", action="append", default=[], help="KIND:BOARD:TICK[:N] (see the module doc)")
    ap.add_argument("--stats", help="write the emulator's counters and timings here (JSON) at exit")
    args = ap.parse_args(rest)
    try:
        params = load_params(list(files) or [None], overrides)
        injections = [Injection.parse(t) for t in [*params.pop("inject", []), *args.inject]]
        codec = CellCodec(str(params.get("can.dbc", "")))
        bus = open_bus(str(params["can.interface"]), str(params["can.channel"]), int(params["can.bitrate"]))
    except (ConfigError, ValueError, KeyError) as exc:
        print(f"cell_emulator: {exc}", file=sys.stderr)
        return 2
    lockstep = str(params.get("clock_mode", "lockstep")) == "lockstep"
    emu = CellEmulator(params, bus, codec, lockstep, seed=int(params.get("seed", 0)), injections=injections)

    def stop(signum, frame) -> None:
        emu.running = False

    if not lockstep:  # the boards are hardware with their own CPU: do not let the graph starve them
        try:
            prio = min(max(int(params.get("realtime_priority", 0)), 0), 99)
            if prio:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except (OSError, AttributeError) as exc:
            print(f"cell_emulator: SCHED_FIFO refused ({exc}); running at default priority", flush=True)
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    print(f"cell_emulator: {'lockstep' if lockstep else 'realtime'} on {params['can.interface']}:"
          f"{params['can.channel']} ({codec.path.name})", flush=True)
    try:
        emu.run()
    finally:
        stats = emu.stats()
        print(f"cell_emulator: stopping after {emu.tick} periods: {json.dumps(stats)}", flush=True)
        if args.stats:
            Path(args.stats).write_text(json.dumps(stats, indent=1))
        bus.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
