"""Fixed-layout CDR for the loop's hot topics: the bytes a node publishes, and arrays read
straight from the bytes it takes (issue 9). No ROS message objects and no rclpy: plain struct and
numpy, so the conversions are the same everywhere and cheap.

rclpy converts a message object to C and serialises it on every `publish`, and builds one from
the CDR on every take. The plant's /clock, joint state and pose and the controller's command and
state have fixed layouts, so each is a template built once with only the stamp and the doubles
written per period (RawJointState, RawPose, RawPacker, raw_clock), and `publish` takes the bytes
as they are. The readers (JointStateReader, ArrayReader) read a payload in the wiring's own layout
at fixed offsets after one comparison of its structure bytes, and parse any other by the same
rules as `convert.joint_arrays` / `convert.unpack`, which share `in_joint_order` / `check_dims`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from .wiring import JOINT_NAMES, Layout

_NAMES = list(JOINT_NAMES)


class LayoutError(ValueError):
    """A Float64MultiArray whose size or values do not fit the expected layout."""


class _CdrTemplate:
    """Builds a little-endian CDR payload once, noting where the values go (offsets into it).
    `phase` bytes of padding stand for what precedes a part laid out alone (its offset modulo 8,
    convert.trajectory_cdr's points), so it aligns as it will in place."""

    def __init__(self, phase: int = 0) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00") + bytes(phase)  # encapsulation: CDR_LE, no options

    def align(self, n: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % n)  # alignment counts from after the header

    def u32(self, v: int) -> int:
        self.align(4)
        self.buf += struct.pack("<I", v)
        return len(self.buf) - 4

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self.u32(len(data))
        self.buf += data

    def i32_u32(self, a: int, b: int) -> int:
        """A builtin_interfaces Time or Duration (sec, nanosec); its offset."""
        self.align(4)
        self.buf += TIME.pack(a, b)
        return len(self.buf) - 8

    def doubles(self, n: int) -> int:
        """A float64 sequence of n zeros; its first value's offset (an empty one is not aligned)."""
        self.u32(n)
        return self.float64s(n) if n else len(self.buf)

    def float64s(self, n: int) -> int:
        self.align(8)
        self.buf += bytes(8 * n)
        return len(self.buf) - 8 * n


class _Raw:
    """Fills a fixed-layout payload and returns its bytes, which rclpy's publish takes as they are
    (publish_raw): no message object is converted and serialised per publication. The bytes are
    rclpy's own for the same message, padding zeroed (test_raw_messages)."""

    __slots__ = ("buf", "stamp_at", "at", "fixed", "structs")

    def __init__(self, t: _CdrTemplate, stamp_at: int | None, at: Sequence[int], sizes: Sequence[int]) -> None:
        self.buf, self.stamp_at, self.at = t.buf, stamp_at, tuple(at)
        self.structs = tuple(struct.Struct(f"<{n}d") for n in sizes)  # a block given as a tuple
        # Every byte but the stamp and the doubles, as (start, end, bytes): what says "this layout".
        variable = sorted([(a, a + 8 * n) for a, n in zip(at, sizes, strict=True)]
                          + ([(stamp_at, stamp_at + 8)] if stamp_at is not None else []))
        fixed, pos = [], 0
        for a, b in [*variable, (len(t.buf), len(t.buf))]:
            if pos < a:
                fixed.append((pos, a, bytes(t.buf[pos:a])))
            pos = b
        self.fixed = tuple(fixed)

    def matches(self, data: bytes | memoryview) -> bool:
        """`data` is a payload of this layout: every byte but the stamp and the doubles is the
        template's (header, names, counts, zero padding), so it is canonical CDR as it is."""
        if len(data) != len(self.buf):
            return False
        if not isinstance(data, bytes):
            data = bytes(data)
        for a, _, seg in self.fixed:
            if not data.startswith(seg, a):  # compared in place, no slice made
                return False
        return True

    def _fill(self, stamp, blocks: Sequence[np.ndarray | Sequence[float]]) -> bytes:
        buf = self.buf
        if self.stamp_at is not None:
            TIME.pack_into(buf, self.stamp_at, stamp.sec, stamp.nanosec)
        for at, values, packer in zip(self.at, blocks, self.structs, strict=True):
            if type(values) is tuple:  # a few floats (a pose): packed without an array in between
                packer.pack_into(buf, at, *values)
                continue
            data = np.ascontiguousarray(values, dtype=np.float64).tobytes()
            buf[at:at + len(data)] = data
        return bytes(buf)


TIME = struct.Struct("<iI")  # builtin_interfaces Time and Duration: sec (int32), nanosec (uint32)


class Stamp(NamedTuple):
    """A builtin_interfaces/Time's two fields, for the raw messages' stamps: what a Time message
    gives them, without building one (its constructor costs several times this, every period)."""

    sec: int
    nanosec: int

    @classmethod
    def of_ns(cls, ns: int) -> Stamp:
        """As rclpy's Time(nanoseconds=ns).to_msg() splits it."""
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)


class RawJointState(_Raw):
    """`joint_state(stamp, q, qd, effort)` as CDR bytes (the names JOINT_NAMES, frame_id "")."""

    def __init__(self) -> None:
        t = _CdrTemplate()
        t.buf += bytes(8)  # header.stamp
        t.string("")
        t.u32(len(_NAMES))
        for name in _NAMES:
            t.string(name)
        at = [t.doubles(len(_NAMES)) for _ in range(3)]
        super().__init__(t, 4, at, [len(_NAMES)] * 3)

    def __call__(self, stamp, position, velocity, effort) -> bytes:
        if not len(position) == len(velocity) == len(effort) == len(_NAMES):
            raise LayoutError(f"a joint state has {len(_NAMES)} values per field")
        return self._fill(stamp, (position, velocity, effort))


class RawPose(_Raw):
    """A geometry_msgs/PoseStamped as CDR bytes: (x, y, z) and quaternion (x, y, z, w)."""

    def __init__(self, frame_id: str) -> None:
        t = _CdrTemplate()
        t.buf += bytes(8)
        t.string(frame_id)
        super().__init__(t, 4, [t.float64s(7)], [7])

    def __call__(self, stamp, position_and_orientation: Sequence[float]) -> bytes:
        if len(position_and_orientation) != 7:
            raise LayoutError("a pose has 3 position and 4 orientation values")
        return self._fill(stamp, (position_and_orientation,))


class RawPacker(_Raw):
    """`Packer(layout)(values)` as CDR bytes."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        t = _CdrTemplate()
        t.u32(len(layout.dims))
        for label, size, stride in layout.dimensions:
            t.string(label)
            t.u32(size)
            t.u32(stride)
        t.u32(0)  # data_offset
        super().__init__(t, None, [t.doubles(layout.size)], [layout.size])

    def values(self) -> np.ndarray:
        """The payload's values as a writable array of the layout's shape over this packer's own
        bytes: filled in place, `payload()` is then the message `packer(values)` would give,
        without the copies in between."""
        return np.frombuffer(self.buf, dtype=np.float64, count=self.layout.size,
                             offset=self.at[0]).reshape(self.layout.shape)

    def payload(self) -> bytes:
        return bytes(self.buf)

    def __call__(self, values: np.ndarray | Sequence[float]) -> bytes:
        arr = np.ascontiguousarray(values, dtype=np.float64)
        if arr.size != self.layout.size:
            raise LayoutError(f"expected {self.layout.size} values for layout {self.layout.dims}, got {arr.size}")
        return self._fill(None, (arr,))


def raw_clock(stamp) -> bytes:
    """A rosgraph_msgs/Clock as CDR bytes."""
    return b"\x00\x01\x00\x00" + TIME.pack(stamp.sec, stamp.nanosec)


class RawClock(_Raw):
    """A rosgraph_msgs/Clock's layout (raw_clock's bytes): the header, then the stamp."""

    def __init__(self) -> None:
        t = _CdrTemplate()
        t.buf += bytes(8)
        super().__init__(t, 4, [], [])


class _Cursor:
    """Reads little-endian CDR (offsets count from after the 4-byte header); struct.error or
    ValueError past the end."""

    __slots__ = ("buf", "pos")

    def __init__(self, raw: bytes) -> None:
        if len(raw) < 4 or raw[0] != 0 or raw[1] != 1:
            raise ValueError("not a little-endian CDR payload")
        self.buf, self.pos = raw, 4

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def u32(self) -> int:
        self.align(4)
        (v,) = _U32.unpack_from(self.buf, self.pos)
        self.pos += 4
        return v

    def string(self) -> str:
        n = self.u32()
        end = self.pos + n
        if n == 0 or end > len(self.buf) or self.buf[end - 1] != 0:
            raise ValueError("malformed string")
        text = self.buf[self.pos:end - 1].decode()
        self.pos = end
        return text

    def doubles(self) -> np.ndarray:
        n = self.u32()
        if n:
            self.align(8)
        if self.pos + 8 * n > len(self.buf):
            raise ValueError("sequence past the end")
        out = np.frombuffer(self.buf, dtype="<f8", count=n, offset=self.pos).astype(np.float64)
        self.pos += 8 * n
        return out


_U32 = struct.Struct("<I")


def cdr_stamp(raw: bytes) -> int:
    """A message's leading builtin_interfaces/Time (header.stamp, a Clock) as nanoseconds;
    LayoutError for a cut payload or a negative time (which rclpy's Time refuses)."""
    if len(raw) < 12 or raw[:2] != b"\x00\x01":
        raise LayoutError("not a little-endian CDR payload with a stamp")
    sec, nanosec = TIME.unpack_from(raw, 4)
    if sec < 0 or nanosec >= 1_000_000_000:
        raise LayoutError(f"stamp {sec} s {nanosec} ns is not a time")
    return sec * 1_000_000_000 + nanosec


def set_stamp(buf: bytearray, sec: int, nanosec: int) -> None:
    """Write a message's leading builtin_interfaces/Time (header.stamp, a Clock), as cdr_stamp
    reads it: right after the 4-byte CDR header."""
    TIME.pack_into(buf, 4, sec, nanosec)


class JointStateReader:
    """A serialised sensor_msgs/JointState (a raw subscription's bytes) -> (stamp ns, q, qd,
    effort), as `cdr_stamp` and `joint_arrays` read the deserialised message; LayoutError for a
    payload that is not a joint state. A state laid out as RawJointState's (the bridge's own:
    `_Raw.matches`) is read at fixed offsets; any other (names in another order, a frame_id) is
    parsed."""

    def __init__(self, gather: Callable[[bytes, tuple[int, ...], np.ndarray], bool] | None = None) -> None:
        t = RawJointState()
        self._at, self._matches = t.at, t.matches
        # gather(raw, offsets, out): the 4 doubles at each offset into out (3 x 4), and whether all
        # are finite (par4_control._control_core.gather); None: numpy does it.
        self._gather = gather

    def checked(self, raw: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, bool]:
        """As calling it, and whether all 12 values are finite (a missing field reads as NaN)."""
        if self._gather is not None and self._matches(raw):
            stamp, out = cdr_stamp(raw), np.empty((3, len(_NAMES)))
            finite = self._gather(raw, self._at, out)
            return stamp, out[0], out[1], out[2], finite
        stamp, q, qd, effort = self(raw)
        return stamp, q, qd, effort, bool(np.isfinite(q).all() and np.isfinite(qd).all() and np.isfinite(effort).all())

    def __call__(self, raw: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        stamp = cdr_stamp(raw)
        if self._matches(raw):
            q, qd, effort = (np.frombuffer(raw, dtype="<f8", count=len(_NAMES), offset=at).astype(np.float64)
                             for at in self._at)
            return stamp, q, qd, effort
        try:
            c = _Cursor(raw)
            c.pos = 12
            c.string()  # frame_id
            names = [c.string() for _ in range(c.u32())]
            fields = [c.doubles() for _ in range(3)]
        except (struct.error, ValueError) as exc:
            raise LayoutError(f"malformed joint state: {exc}") from exc
        return (stamp, *in_joint_order(names, fields))


def in_joint_order(names: list[str], fields: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not names or names == _NAMES:
        order = None  # already in JOINT_NAMES order
    else:
        try:
            order = [names.index(n) for n in _NAMES]
        except ValueError as exc:
            raise LayoutError(f"joint state lacks a joint: {exc}") from exc
    n = len(_NAMES)
    out = []
    for vals in fields:
        if vals.size < n or (order is not None and vals.size <= max(order)):
            out.append(np.full(n, np.nan))
        else:
            out.append(vals[:n] if order is None else vals[order])
    return out[0], out[1], out[2]


class ArrayReader:
    """A serialised Float64MultiArray -> `unpack(layout, msg)`'s array, with its checks (layout
    empty or the wiring's, data_offset 0, the size, finite values); LayoutError otherwise. The
    wiring's own layout is recognised by its template's structure bytes (`_Raw.matches`)."""

    def __init__(self, layout: Layout) -> None:
        t = RawPacker(layout)
        self.layout, (self._at,), self._matches = layout, t.at, t.matches
        self._doubles = struct.Struct(f"<{layout.size}d")

    def __call__(self, raw: bytes, require_finite: bool = True) -> np.ndarray:
        layout = self.layout
        if self._matches(raw):
            # A handful of floats: struct and math cost a fifth of numpy's frombuffer and isfinite
            # (the bridge reads one command a period); the same float64 bits either way.
            values = self._doubles.unpack_from(raw, self._at)
            if require_finite and not all(map(math.isfinite, values)):
                raise LayoutError("non-finite value in array")
            return np.array(values).reshape(layout.shape)
        else:
            try:
                c = _Cursor(raw)
                dims = []
                for _ in range(c.u32()):
                    label = c.string()
                    dims.append((label, c.u32(), c.u32()))
                offset = c.u32()
                data = c.doubles()
            except (struct.error, ValueError) as exc:
                raise LayoutError(f"malformed Float64MultiArray: {exc}") from exc
            check_dims(layout, dims, offset)
            if data.size != layout.size:
                raise LayoutError(f"expected {layout.size} values for layout {layout.dims}, got {data.size}")
        if require_finite and not np.isfinite(data).all():
            raise LayoutError("non-finite value in array")
        return data.reshape(layout.shape)


def check_dims(layout: Layout, got: list[tuple[str, int, int]], data_offset: int) -> None:
    if data_offset != 0:
        raise LayoutError(f"data_offset must be 0, got {data_offset}")
    if not got:
        return
    expected = list(layout.dimensions)
    if got != expected:
        raise LayoutError(f"layout {got} does not match {expected} (label, size, stride)")
