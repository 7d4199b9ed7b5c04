"""CanBackend: the drive bridge's `can` backend, a par4_sim.drives.DriveBackend on a python-can bus.

The plant node keeps every safety rule (single source, watchdog, soft limits, enable / e-stop,
torque off on every exit) and reaches the drives only through the DriveBackend calls, so this
backend cannot skip one; what it adds is the link's own checks, reported through `fault` (the
node disables, latched, while it is set, and refuses to enable) and `status()` (/diagnostics).

Per control period (frames: config/par4_cell.dbc, par4_can.codec):
- apply(tau): the DAC codes of par4_sim.drives.dac_codes (the simulator's arithmetic, so the
  integer on the bus is the one the simulated DAC takes) go out at once in CMD_B1 / CMD_B2, tagged
  with the sample they answer (PERIOD) and a rolling COUNTER; torque_off() sends TORQUE_OFF.
- set_brake(b): CELL_CTRL (BRAKE 1 = servo off + brakes; 0 = servo on = the enable sequence).
  A release after the start (a real-time enable, a re-enable; drive.start_held) is the handover
  the simulator models: the boards' servos take the load from the brakes and hold it until the
  next command, so until the plant node has a command that answered a sample reporting the servos
  on, it sends none (`handing_over`, `handover_reported`): a command computed from a braked,
  zero-effort sample would let the platform fall (12 mrad measured at the real-time start before).
- advance(): lockstep: SYNC k, then wait (can.response_timeout, wall clock) for both boards'
  STATE and MOTION of sample k + 1. Real time: the boards run on their own clock; take the newest
  complete sample each board sent since the last period, without waiting.
- A board's sample that does not arrive in its period is lost: its joints hold their last reading
  (as an encoder dropout) and, after can.max_lost_periods consecutive lost periods, `fault` says
  the board is silent. Late (older PERIOD), repeated (same PERIOD) frames, wrong DLCs and unknown
  IDs are dropped and counted; a send that fails (bus-off, no buffer) is a fault at once (then
  the boards' own watchdog, drive.command_timeout_periods, cuts the torque). A board that reports
  its servo off while enabled (bus-off recovery, its own fault) is a fault too.
- pose: kinematics.solve_fk of the measured angles (a cell has no pose sensor), or
- pose with can.emulated: the emulator's true platform pose (EMU_POSE frames after STATE_B1), as
  the simulated backend publishes it (FK of the quantised angles differs by up to ~3e-6 rad in
  theta, enough to change a plan's approach); a sample is complete only with them.
- set_faults(): sent to an emulated cell as EMU_FAULT frames (can.emulated); a real cell takes
  none (non-nominal states are counted as refused in /diagnostics).
"""

from __future__ import annotations

import queue
import time
from collections import defaultdict
from typing import Any

import can
import numpy as np

from par4_control.config import ConfigError
from par4_control.kinematics import Robot, solve_fk, solve_ik
from par4_sim.drives import (
    DriveBackend,
    DriveParams,
    JointReading,
    code_torque,
    dac_codes,
    handing_over_after,
    validate_command,
)
from par4_sim.faults import FaultState

from .codec import BOARDS, COUNTER_MOD, FAULT_NAMES, CellCodec, open_bus

START_TIMEOUT = 10.0  # s reset() waits for the boards' first answer (the emulator loads Pinocchio)
SILENT_WAIT = 0.05  # s lockstep waits per period for a board already found silent
AT_REST_TOLERANCE = 0.05  # rad: the boards' angles at start against the configured initial pose


class _Receiver(can.Listener):
    """python-can Notifier thread -> queue: frames are read as they arrive, never lost to a full
    socket buffer while the node does something else."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue[can.Message] = queue.SimpleQueue()

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put(msg)


class CanBackend(DriveBackend):
    def __init__(self, params: dict[str, Any], bus: can.BusABC | None = None, lockstep: bool = True) -> None:
        self.drive = DriveParams.from_params(params)
        self.sample_time = float(params["sample_time"])
        self.internal_steps = int(params["internal_steps"])
        self.h = self.sample_time / self.internal_steps
        self.robot = Robot.from_params(params)
        self.lockstep = lockstep
        try:
            self.response_timeout = float(params["can.response_timeout"])
            self.max_lost = int(params["can.max_lost_periods"])
            self.emulated = bool(params["can.emulated"])
            self.codec = CellCodec(str(params["can.dbc"]))
            iface, channel = str(params["can.interface"]), str(params["can.channel"])
            bitrate = int(params["can.bitrate"])
        except KeyError as exc:
            raise ConfigError(f"missing parameter {exc}") from exc
        self.codec.check_against(self.drive.dac_step, self.drive.encoder_step, self.drive.encoder_step / self.h,
                                 self.drive.command_bits)
        self.link = f"{iface}:{channel}"
        self.bus = bus if bus is not None else open_bus(iface, channel, bitrate)
        self.rx = _Receiver()
        self.notifier = can.Notifier(self.bus, [self.rx], timeout=0.05)
        self.counts: dict[str, int] = defaultdict(int)
        self.cmd_counter = 0
        self.ctrl_counter = 0
        self._brake = False
        self._release_hold = False  # released after the start: no command yet (see set_brake)
        self._faults = FaultState()
        self._send_error = ""  # kept until a period whose sends all succeeded
        self._send_failed = False
        self._lost = {b: 0 for b in BOARDS}  # consecutive periods without the board's sample
        self._sample: dict[int, int | None] = {b: None for b in BOARDS}  # board's sample counter (PERIOD)
        self._flags: dict[int, dict[str, Any]] = {b: {} for b in BOARDS}
        self._servo_off_periods = {b: 0 for b in BOARDS}
        self._tick = 0
        self._q = np.zeros(4)
        self._qd = np.zeros(4)
        self._effort = np.zeros(4)
        self._sat = np.zeros(4, dtype=bool)
        self._pose = np.zeros(4)
        self._pose_q: np.ndarray | None = None
        self._pending: dict[int, dict[int, dict[str, Any]]] = {b: {} for b in BOARDS}
        self._pose_period: int | None = None  # of the last STATE_B1: the EMU_POSE frames after it are its
        self._start_problem = ""
        self._fault_reported = ""

    # ---- frames -----------------------------------------------------------------------------------
    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.01)
            self.counts["tx"] += 1
        except (can.CanError, OSError) as exc:
            self.counts["tx_errors"] += 1
            self._send_error, self._send_failed = f"CAN send failed (bus-off?): {exc}", True

    def _ctrl(self, report: bool = False) -> None:
        self.ctrl_counter = (self.ctrl_counter + 1) % COUNTER_MOD
        self._send(self.codec.encode_ctrl(self._brake, report, self.ctrl_counter))

    def _cmd(self, codes: list[int], clipped: list[bool], torque_off: bool) -> None:
        for b in BOARDS:
            j = 2 * (b - 1)
            self.cmd_counter = (self.cmd_counter + 1) % COUNTER_MOD
            self._send(self.codec.encode_cmd(b, (codes[j], codes[j + 1]), (clipped[j], clipped[j + 1]),
                                             torque_off, self._answering(b), self.cmd_counter))

    def _answering(self, board: int) -> int:
        """PERIOD of a command: lockstep, the period it is for (the board's too, by the SYNC);
        real time, the board's sample it answers (the board refuses one too old: MAX_COMMAND_AGE)."""
        sample = self._sample[board]
        return self._tick % COUNTER_MOD if self.lockstep or sample is None else sample

    def _drain(self, until: float | None, want: int | None) -> None:
        """Sort the frames received so far (until the deadline; in lockstep until every board's
        sample `want` is complete) into self._pending: per board, per sample, the STATE / MOTION
        (/ EMU_POSE) values. A sample may straddle two drains in real time: it stays pending."""
        got = self._pending

        def complete() -> bool:
            return want is not None and all(self._complete(got[b].get(want, {}), b) for b in BOARDS)

        while not complete():
            try:
                if until is None:
                    msg = self.rx.q.get_nowait()
                else:
                    left = until - time.monotonic()
                    if left <= 0:
                        break
                    msg = self.rx.q.get(timeout=left)
            except queue.Empty:
                break
            if msg.arbitration_id in self.codec.bridge_ids:
                continue  # our own frames, echoed by the bus
            f = self.codec.decode_counted(msg, self.counts)
            if f is None:
                continue
            if f.kind == "EMU_POSE":  # belongs to the STATE_B1 just before it
                if self._pose_period is None:
                    self.counts["orphan_pose"] += 1
                    continue
                kind, board, period = f"POSE{f.board}", 1, self._pose_period
            elif f.kind in ("STATE", "MOTION"):
                kind, board, period = f.kind, f.board, int(f.values["PERIOD"])
                if f.kind == "STATE" and f.board == 1:
                    self._pose_period = period
            else:
                self.counts["unexpected"] += 1
                continue
            slot = got[board].setdefault(period, {})
            if kind in slot:
                self.counts["repeated"] += 1
                continue
            slot[kind] = f.values

    def _complete(self, slot: dict[str, Any], board: int) -> bool:
        need = ("STATE", "MOTION", *((f"POSE{i}" for i in range(1, 5)) if self.emulated and board == 1 else ()))
        return all(k in slot for k in need)

    def _accept(self, want: int | None) -> None:
        """Take each board's sample for this period (lockstep: `want`; real time: the newest
        complete one newer than the last); a board without one has lost the period."""
        step = self.drive.encoder_step
        for b in BOARDS:
            last, pending, best = self._sample[b], self._pending[b], None
            for period, slot in list(pending.items()):
                ahead = (period - last) % COUNTER_MOD if last is not None else 1
                if ahead == 0:
                    self.counts["repeated"] += 1  # the sample already taken, again
                elif (want is not None and period != want) or ahead >= COUNTER_MOD // 2:
                    self.counts["late" if self._complete(slot, b) else "incomplete"] += 1  # older than due
                elif self._complete(slot, b):
                    if best is None or ahead > best[0]:
                        best = (ahead, period, slot)
                    continue
                else:
                    continue  # may complete in a later drain
                del pending[period]
            if best is None:
                self._lost[b] += 1
                self.counts["lost_periods"] += 1
                continue
            ahead, period, slot = best
            for p in [p for p in pending if (p - period) % COUNTER_MOD == 0 or (p - period) % COUNTER_MOD >= 128]:
                if p != period and not self._complete(pending[p], b):
                    self.counts["incomplete"] += 1
                del pending[p]  # the taken sample and every older one
            if want is None and last is not None and ahead > 1:
                self.counts["lost_frames"] += ahead - 1  # the board's samples we never saw
            self._lost[b] = 0
            self._sample[b] = period
            st, mo = slot["STATE"], slot["MOTION"]
            j = 2 * (b - 1)
            # The simulator's arithmetic on the same integers (SimBackend._sense, code_torque).
            self._q[j:j + 2] = [int(st["POS_A"]) * step, int(st["POS_B"]) * step]
            self._qd[j:j + 2] = [int(mo["VEL_A"]) * step / self.h, int(mo["VEL_B"]) * step / self.h]
            self._effort[j:j + 2] = code_torque([int(mo["EFF_A"]), int(mo["EFF_B"])], self.drive)
            self._sat[j:j + 2] = [bool(st["SAT_A"]), bool(st["SAT_B"])]
            self._flags[b] = st
            if self.emulated and b == 1:
                self._pose = np.array([float(next(iter(slot[f"POSE{i}"].values()))) for i in range(1, 5)])
            if st["RX_ERROR"]:
                self.counts[f"board_{b}_rx_errors"] += 1
            off = not st["ENABLED"] and not self._brake
            self._servo_off_periods[b] = self._servo_off_periods[b] + 1 if off else 0

    # ---- DriveBackend -------------------------------------------------------------------------------
    def reset(self, pose: np.ndarray | None = None) -> None:
        """Ask the boards for their sample (CELL_CTRL REPORT) and take it as t = 0. The robot
        cannot be moved from here: a cell far from `pose`, or one that does not answer, leaves
        `fault` set (the node starts disabled, says why, and refuses to enable)."""
        self._tick = 0
        self._sample = {b: None for b in BOARDS}
        self._pending = {b: {} for b in BOARDS}
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            self._ctrl(report=True)
            self._drain(time.monotonic() + 0.2, None)
            if all(any(self._complete(s, b) for s in self._pending[b].values()) for b in BOARDS):
                break
        self._accept(None)
        self._lost = {b: 0 for b in BOARDS}
        self.counts["lost_periods"] = 0
        missing = [b for b in BOARDS if self._sample[b] is None]
        if missing:
            self._start_problem = f"no answer from board(s) {missing} within {START_TIMEOUT:.0f} s"
            return
        self._start_problem = ""
        if pose is not None:
            ik = solve_ik(self.robot, np.asarray(pose, dtype=float))
            if ik.ok[0] and np.max(np.abs(self._q - ik.q[0])) > AT_REST_TOLERANCE:
                self._start_problem = (f"the cell is at q = {np.round(self._q, 3).tolist()} rad, not at the "
                                       f"configured initial pose {np.round(pose, 4).tolist()}: move it there first")
        self._pose_q = None

    def apply(self, tau_cmd: np.ndarray) -> None:
        codes, clipped = dac_codes(validate_command(tau_cmd), self.drive)
        self._cmd(codes, clipped, False)
        self._release_hold = False  # the commands drive from now on

    def torque_off(self) -> None:
        self._cmd([0, 0, 0, 0], [False] * 4, True)
        self._release_hold = False

    def set_brake(self, engaged: bool) -> None:
        self._release_hold = handing_over_after(engaged, self._brake, self._tick, self.drive.start_held,
                                                self._release_hold)
        self._brake = bool(engaged)
        self._ctrl()

    @property
    def handing_over(self) -> bool:
        """Released, and no command sent since: the boards' servos hold the load."""
        return self._release_hold

    @property
    def handover_reported(self) -> bool:
        """Handing over, and the current sample says every board's servo is on: the first state
        the controller can answer with the load in it (samples sent before the boards took the
        release in report brakes and zero effort)."""
        return self._release_hold and all(bool(self._flags[b].get("ENABLED")) for b in BOARDS)

    @property
    def brake_engaged(self) -> bool:
        return self._brake

    @property
    def timed_out(self) -> bool:
        return any(bool(self._flags[b].get("TIMED_OUT")) for b in BOARDS)

    def advance(self) -> None:
        if self.lockstep:
            self._send(self.codec.encode_sync(self._tick))
            self._tick += 1
            want = self._tick % COUNTER_MOD
            # A board already found silent gets SILENT_WAIT, not the full timeout: the node must go on
            # serving (torque off is sent, /diagnostics says why) rather than stall on it.
            silent = any(n > self.max_lost for n in self._lost.values())
            wait = min(SILENT_WAIT, self.response_timeout) if silent else self.response_timeout
            self._drain(time.monotonic() + wait, want)
            self._accept(want)
        else:
            self._tick += 1
            self._drain(None, None)
            self._accept(None)
        if not self._send_failed:
            self._send_error = ""
        self._send_failed = False

    def read(self) -> JointReading:
        return JointReading(self._q.copy(), self._qd.copy(), self._effort.copy(), self._sat.copy())

    @property
    def pose(self) -> np.ndarray:
        if self.emulated:
            return self._pose.copy()
        if self._pose_q is None or not np.array_equal(self._pose_q, self._q):
            guess = self._pose if self._pose_q is not None else None
            fk = solve_fk(self.robot.geometry, self._q, guess=guess)
            self._pose = np.asarray(fk.pose[0], dtype=float)
            self._pose_q = self._q.copy()
        return self._pose.copy()

    def set_faults(self, faults: FaultState) -> None:
        self._faults = faults
        if not self.emulated:
            if not faults.is_nominal:
                self.counts["faults_refused"] += 1
            return
        values = faults.to_array(0.0).tolist()
        for i in range(1, len(FAULT_NAMES) + 1):
            self._send(self.codec.encode_fault(i, values[i]))
        if self.lockstep and self._tick == 0 and not self._start_problem:
            # Tick 0's sample again, with the faults in force: a held start reports the drives'
            # holding torque, which a payload changes (the simulated backend computes it as read).
            self._report_again()

    def _report_again(self) -> None:
        """CELL_CTRL REPORT and take the boards' answer as the current sample (as reset does: the
        same period again, so not a repeat to drop); without a full answer the old one stays."""
        before = (dict(self._sample), dict(self._lost), self.counts["lost_periods"])
        self._pending = {b: {} for b in BOARDS}
        deadline = time.monotonic() + self.response_timeout
        while time.monotonic() < deadline:
            self._ctrl(report=True)
            self._drain(min(deadline, time.monotonic() + 0.2), None)
            if all(any(self._complete(s, b) for s in self._pending[b].values()) for b in BOARDS):
                break
        self._sample = {b: None for b in BOARDS}
        self._accept(None)
        if any(self._sample[b] is None for b in BOARDS):
            self._sample, self._lost, self.counts["lost_periods"] = before
        else:
            self._lost, self.counts["lost_periods"] = before[1], before[2]

    @property
    def time(self) -> float:
        return self._tick * self.sample_time

    @property
    def tick(self) -> int:
        return self._tick

    @property
    def fault(self) -> str:
        problems = []
        if self._start_problem:
            problems.append(self._start_problem)
        if self._send_error:
            problems.append(self._send_error)
        silent = [b for b in BOARDS if self._lost[b] > self.max_lost]
        if silent:
            problems.append(f"board(s) {silent} silent for {max(self._lost[b] for b in silent)} periods "
                            f"(limit {self.max_lost})")
        off = [b for b in BOARDS if self._servo_off_periods[b] > 1]
        if off:
            why = " after bus-off" if any(self._flags[b].get("RECOVERED") for b in off) else ""
            problems.append(f"board(s) {off} report servo off{why} while enabled")
        return "; ".join(problems)

    def status(self) -> dict[str, str]:
        out = {"can_link": self.link, "can_dbc": self.codec.path.name, "can_fault": self.fault or "none"}
        out.update({f"can_{k}": str(v) for k, v in sorted(self.counts.items())})
        out.update({f"can_board_{b}_lost": str(self._lost[b]) for b in BOARDS})
        return out

    def close(self) -> None:
        self.notifier.stop(timeout=1.0)
        self.bus.shutdown()
