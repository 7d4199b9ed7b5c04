"""The cell's CAN frames, as the DBC (config/par4_cell.dbc) lays them out: encode and decode raw integers.

Pure (no rclpy, no bus): both the drive bridge (par4_can.backend) and the emulated cell
(par4_can.emulator) speak through one CellCodec, so they cannot disagree on a bit. The DBC is the
contract by message and signal *names* (SYNC, CELL_CTRL, CMD_B<b>, STATE_B<b>, MOTION_B<b>,
EMU_FAULT_<nn>); IDs, DLCs, bit positions, widths and byte order are data, so a cell whose
firmware differs is adapted by editing the DBC. Values travel as integers (DAC codes, encoder
counts, count differences) decoded with `scaling=False`; the SI values are computed from them with
the plant section's drive parameters, the same arithmetic as par4_sim.drives.SimBackend, so a value
that crossed the bus is bit-identical to the simulator's. The DBC's factors document the same scale
and are checked against the parameters at load (check_against), so the two cannot drift apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools

from par4_control.config import CONFIG_DIR, ConfigError
from par4_msgs_py.wiring import FAULT_FIELDS

DEFAULT_DBC = CONFIG_DIR / "par4_cell.dbc"
BOARDS = (1, 2)  # board b drives joints 2b-1 (A) and 2b (B): 1 = master (joints 1, 2), 2 = slave (3, 4)
POSE_NAMES = ("X", "Y", "Z", "THETA")  # EMU_POSE_<name>: the emulated cell's true platform pose
FAULT_NAMES = FAULT_FIELDS[1:]  # EMU_FAULT_01 .. _14 in this order (the stamp stays with the bridge)
COUNTER_MOD = 256
STATE_FLAGS = ("SAT_A", "SAT_B", "ENABLED", "TIMED_OUT", "RECOVERED", "RX_ERROR")  # every counter in the DBC is 8 bits


class FrameError(ValueError):
    """A received frame that is not one of ours as the DBC says: `kind` names the counter it bumps."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind  # "unknown_id" | "bad_dlc" | "bad_frame"


@dataclass(frozen=True)
class Frame:
    """A decoded frame: kind (SYNC, CELL_CTRL, CMD, STATE, MOTION, EMU_FAULT, EMU_POSE), board
    (0 = none; for EMU_* the field's 1-based index) and the raw signal values by name."""

    kind: str
    board: int
    values: dict[str, Any]
    timestamp: float = 0.0


def resolve_dbc(path: str | Path | None) -> Path:
    """The configured DBC ("" = config/par4_cell.dbc; relative paths from config/)."""
    if not path:
        return DEFAULT_DBC
    p = Path(path)
    return p if p.is_absolute() or p.exists() else CONFIG_DIR / p


class CellCodec:
    def __init__(self, dbc: str | Path | None = None) -> None:
        path = resolve_dbc(dbc)
        try:
            self.db = cantools.database.load_file(str(path))
        except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise ConfigError(f"cannot read the cell DBC {path}: {exc}") from exc
        self.path = path
        names = {m.name: m for m in self.db.messages}
        need = ["SYNC", "CELL_CTRL", *(f"{k}_B{b}" for k in ("CMD", "STATE", "MOTION") for b in BOARDS)]
        missing = [n for n in need if n not in names]
        if missing:
            raise ConfigError(f"{path}: the DBC lacks the message(s) {', '.join(missing)}")
        self.sync = names["SYNC"]
        self.ctrl = names["CELL_CTRL"]
        self.cmd = {b: names[f"CMD_B{b}"] for b in BOARDS}
        self.state = {b: names[f"STATE_B{b}"] for b in BOARDS}
        self.motion = {b: names[f"MOTION_B{b}"] for b in BOARDS}
        self.fault = {i: names[f"EMU_FAULT_{i:02d}"] for i in range(1, len(FAULT_NAMES) + 1)
                      if f"EMU_FAULT_{i:02d}" in names}
        self.pose = {i: names[f"EMU_POSE_{n}"] for i, n in enumerate(POSE_NAMES, 1) if f"EMU_POSE_{n}" in names}
        self._by_id: dict[int, tuple[str, int, Any]] = {}
        for kind, table in (("CMD", self.cmd), ("STATE", self.state), ("MOTION", self.motion),
                            ("EMU_FAULT", self.fault), ("EMU_POSE", self.pose)):
            for b, m in table.items():
                self._by_id[m.frame_id] = (kind, b, m)
        self._by_id[self.sync.frame_id] = ("SYNC", 0, self.sync)
        self._by_id[self.ctrl.frame_id] = ("CELL_CTRL", 0, self.ctrl)
        if len(self._by_id) != len(need) + len(self.fault) + len(self.pose):
            raise ConfigError(f"{path}: two of the cell's messages share a frame ID")
        # Which IDs each side sends: a side ignores its own IDs (a loopback echo, not an error).
        self.bridge_ids = frozenset([self.sync.frame_id, self.ctrl.frame_id, *(m.frame_id for m in self.cmd.values()),
                                     *(m.frame_id for m in self.fault.values())])
        self.board_ids = frozenset(m.frame_id for t in (self.state, self.motion, self.pose) for m in t.values())

    # ---- consistency with the plant's drive parameters --------------------------------------------
    def check_against(self, dac_step: float, encoder_step: float, velocity_step: float, command_bits: int) -> None:
        """ConfigError unless the DBC's scales are the drive's (V per DAC code, rad per count, rad/s
        per count difference) and its DAC fields hold every code of `command_bits`."""
        def sig(msg, name):
            try:
                return msg.get_signal_by_name(name)
            except KeyError as exc:
                raise ConfigError(f"{self.path}: {msg.name} has no signal {name}") from exc

        for b in BOARDS:
            for msg, names, scale, what in (
                (self.cmd[b], ("DAC_A", "DAC_B"), dac_step, "drive DAC step (V)"),
                (self.motion[b], ("EFF_A", "EFF_B"), dac_step, "drive DAC step (V)"),
                (self.state[b], ("POS_A", "POS_B"), encoder_step, "encoder step (rad)"),
                (self.motion[b], ("VEL_A", "VEL_B"), velocity_step, "speed step (rad/s)"),
            ):
                for n in names:
                    s = sig(msg, n)
                    if not math.isclose(float(s.scale), scale, rel_tol=1e-9):
                        raise ConfigError(f"{self.path}: {msg.name}.{n} factor {s.scale} is not the plant's {what} "
                                          f"{scale!r} (config/par4.yaml plant.drive.*)")
                    if (n.startswith(("DAC", "EFF"))) and (not s.is_signed or s.length < command_bits):
                        raise ConfigError(f"{self.path}: {msg.name}.{n} must be signed and >= drive.command_bits "
                                          f"({command_bits}) wide, is {s.length}")

    def signal_range(self, msg, name: str) -> tuple[int, int]:
        s = msg.get_signal_by_name(name)
        return (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed else (0, (1 << s.length) - 1)

    # ---- encoding ---------------------------------------------------------------------------------
    @staticmethod
    def _frame(msg, values: dict[str, Any]) -> can.Message:
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame,
                           data=msg.encode(values, scaling=False, padding=True, strict=False))

    def encode_sync(self, counter: int) -> can.Message:
        return self._frame(self.sync, {"COUNTER": counter % COUNTER_MOD})

    def encode_ctrl(self, brake: bool, report: bool, counter: int) -> can.Message:
        return self._frame(self.ctrl, {"BRAKE": int(brake), "REPORT": int(report), "COUNTER": counter % COUNTER_MOD})

    def encode_cmd(self, board: int, codes: tuple[int, int], clipped: tuple[bool, bool], torque_off: bool,
                   period: int, counter: int) -> can.Message:
        return self._frame(self.cmd[board], {
            "DAC_A": int(codes[0]), "DAC_B": int(codes[1]), "CLIP_A": int(clipped[0]), "CLIP_B": int(clipped[1]),
            "TORQUE_OFF": int(torque_off), "PERIOD": period % COUNTER_MOD, "COUNTER": counter % COUNTER_MOD})

    def encode_state(self, board: int, counts: tuple[int, int], flags: dict[str, bool], period: int) -> can.Message:
        lo, hi = self.signal_range(self.state[board], "POS_A")
        if not all(lo <= c <= hi for c in counts):
            raise ValueError(f"encoder count {counts} outside the STATE frame's range [{lo}, {hi}]")
        return self._frame(self.state[board], {
            "POS_A": int(counts[0]), "POS_B": int(counts[1]),
            **{k: int(flags.get(k, False)) for k in STATE_FLAGS},
            "PERIOD": period % COUNTER_MOD})

    def encode_motion(self, board: int, vel: tuple[int, int], eff: tuple[int, int], period: int) -> can.Message:
        lo, hi = self.signal_range(self.motion[board], "VEL_A")
        if not all(lo <= v <= hi for v in vel):
            raise ValueError(f"speed count {vel} outside the MOTION frame's range [{lo}, {hi}]")
        return self._frame(self.motion[board], {"VEL_A": int(vel[0]), "VEL_B": int(vel[1]), "EFF_A": int(eff[0]),
                                                "EFF_B": int(eff[1]), "PERIOD": period % COUNTER_MOD})

    def encode_fault(self, index: int, value: float) -> can.Message:
        msg = self.fault[index]
        return self._frame(msg, {msg.signals[0].name: float(value)})

    def encode_pose(self, index: int, value: float) -> can.Message:
        msg = self.pose[index]
        return self._frame(msg, {msg.signals[0].name: float(value)})

    # ---- decoding ---------------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> Frame:
        """The frame as a Frame, or FrameError: an ID the DBC does not know, a DLC other than its
        length, an extended / remote / error frame."""
        if msg.is_error_frame or msg.is_remote_frame:
            what = "error" if msg.is_error_frame else "remote"
            raise FrameError("bad_frame", f"{what} frame 0x{msg.arbitration_id:x}")
        entry = self._by_id.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id != entry[2].is_extended_frame:
            raise FrameError("unknown_id", f"unknown frame ID 0x{msg.arbitration_id:x}")
        kind, board, m = entry
        if len(msg.data) != m.length:
            raise FrameError("bad_dlc", f"{m.name}: DLC {len(msg.data)}, the DBC says {m.length}")
        values = m.decode(bytes(msg.data), scaling=kind.startswith("EMU"), decode_choices=False)
        return Frame(kind, board, values, float(msg.timestamp or 0.0))

    def decode_counted(self, msg: can.Message, counts: dict[str, int]) -> Frame | None:
        """decode, or None having counted the FrameError's kind in `counts` (both sides drop such
        frames and say how many in their counters)."""
        try:
            return self.decode(msg)
        except FrameError as exc:
            counts[exc.kind] += 1
            return None

    # ---- bus load -----------------------------------------------------------------------------------
    @staticmethod
    def frame_bits(length: int, extended: bool = False) -> int:
        """Worst-case bits on the wire of a classic CAN data frame with `length` data bytes, bit
        stuffing included (Davis et al. 2007: 8n + g + 13 + floor((g + 8n - 1) / 4), g = 34 or 54)."""
        g = 54 if extended else 34
        return 8 * length + g + 13 + (g + 8 * length - 1) // 4

    def period_frames(self, lockstep: bool, emulated: bool = False) -> list[Any]:
        """The frames of one control period: both boards' CMD, STATE, MOTION, SYNC in lockstep,
        and the emulated cell's EMU_POSE."""
        out = [*self.cmd.values(), *self.state.values(), *self.motion.values()]
        return ([self.sync] if lockstep else []) + out + (list(self.pose.values()) if emulated else [])


def open_bus(interface: str, channel: str, bitrate: int, **kwargs: Any) -> can.BusABC:
    """A python-can bus from configuration: SocketCAN `can0` on a cell (its bitrate is the link's,
    `ip link set can0 type can bitrate ...`); `udp_multicast` with channel "GROUP[:PORT]" for an
    emulated cell, sent with TTL 0 so that no frame leaves this host (IPv4 multicast with TTL 0 is
    delivered on the host only); `virtual` for in-process tests. Other interfaces get the bitrate."""
    args: dict[str, Any] = dict(interface=interface, channel=channel, **kwargs)
    if interface == "udp_multicast":
        group, _, port = channel.partition(":")
        args.update(channel=group, hop_limit=0, **({"port": int(port)} if port else {}))
    elif interface not in ("socketcan", "virtual"):
        args["bitrate"] = int(bitrate)
    try:
        return can.Bus(**args)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise ConfigError(f"cannot open CAN bus {interface}:{channel}: {exc}") from exc
