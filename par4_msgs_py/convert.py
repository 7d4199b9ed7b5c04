"""Messages <-> numpy for the layouts in `wiring`; QoS data -> rclpy profiles.

Imports ROS message packages (not rclpy's node API); the pure core never imports this module.
"""

from __future__ import annotations

import array
import struct
from collections.abc import Callable, Sequence
from operator import attrgetter

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from .cdr import _U32, TIME, LayoutError, _CdrTemplate, _Cursor, check_dims, in_joint_order
from .wiring import JOINT_NAMES, Layout, QoS, Topic


def qos_profile(qos: QoS) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=qos.depth,
        reliability=ReliabilityPolicy.RELIABLE if qos.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if qos.transient_local else DurabilityPolicy.VOLATILE,
    )


def msg_class(topic: Topic) -> type:
    module, cls = topic.module_class
    return getattr(__import__(module, fromlist=[cls]), cls)


def pack(layout: Layout, values: np.ndarray | Sequence[float]) -> Float64MultiArray:
    """Array of `layout.shape` -> Float64MultiArray with labelled dims (row-major strides)."""
    arr = np.asarray(values, dtype=float)
    if arr.size != layout.size:
        raise LayoutError(f"expected {layout.size} values for layout {layout.dims}, got {arr.size}")
    msg = Float64MultiArray()
    for label, size, stride in layout.dimensions:
        msg.layout.dim.append(MultiArrayDimension(label=label, size=size, stride=stride))
    msg.data = arr.reshape(-1).tolist()
    return msg


class Packer:
    """`pack` for one publisher of one layout, at a tick's rate: the message and its layout are
    built once and the message is refilled for each publication (rclpy serialises it inside
    publish, so nothing keeps it), its data as a float64 array.array, which the message takes
    without checking each value. 2-3x cheaper than `pack` (warm); the same bytes."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.msg = pack(layout, np.zeros(layout.size))

    def __call__(self, values: np.ndarray | Sequence[float]) -> Float64MultiArray:
        arr = np.ascontiguousarray(values, dtype=float)
        if arr.size != self.layout.size:
            raise LayoutError(f"expected {self.layout.size} values for layout {self.layout.dims}, got {arr.size}")
        self.msg.data = doubles(arr)
        return self.msg


def check_layout(layout: Layout, msg: Float64MultiArray) -> None:
    """A message's layout must be empty (plain data, row-major) or exactly the wiring's: the same
    labels, sizes and strides, no data_offset. Anything else says the data means something else."""
    check_dims(layout, [(d.label, d.size, d.stride) for d in msg.layout.dim], msg.layout.data_offset)


def unpack(layout: Layout, msg: Float64MultiArray, require_finite: bool = True) -> np.ndarray:
    """Float64MultiArray -> array of `layout.shape`; refuses a layout that is not the wiring's (or
    empty), wrong sizes and (by default) NaN/inf."""
    check_layout(layout, msg)
    data = np.asarray(msg.data, dtype=float)
    if data.size != layout.size:
        raise LayoutError(f"expected {layout.size} values for layout {layout.dims}, got {data.size}")
    if require_finite and not np.all(np.isfinite(data)):
        raise LayoutError("non-finite value in array")
    return data.reshape(layout.shape)


def rows(layout: Layout, arr: np.ndarray) -> dict[str, np.ndarray]:
    """Named rows of an unpacked array whose outer dimension is a list of signals."""
    return {name: arr[i] for i, name in enumerate(layout.rows)}


def doubles(values: np.ndarray | Sequence[float]) -> array.array:
    """A float64 array.array of `values`: what a message's float64 sequence field takes as it is
    (a list is checked value by value, which costs more than the rest of a 200 Hz tick's packing)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
    return out


def point_field(points: Sequence, field: str, n: int, width: int = 4) -> np.ndarray | None:
    """(n, width) array of a trajectory point field (positions, velocities, accelerations) over
    `points`; None if no point has it; ValueError if only some do. The fields of a received
    message are array.array('d'): their buffers are joined once, where an array of the list
    converts value by value (5x the time for a plan's 8,000 points)."""
    values = list(map(attrgetter(field), points))
    lengths = set(map(len, values))
    if lengths == {0}:
        return None
    if lengths != {width}:
        raise ValueError(f"mismatched lengths: every point's {field} must have {width} values (or all none)")
    try:
        flat = np.frombuffer(b"".join(values), dtype=np.float64)
    except TypeError:  # plain sequences (a message built in-process without field checks)
        flat = np.array(values, dtype=float)
    return flat.reshape(n, width)


_NAMES = list(JOINT_NAMES)


def joint_state(stamp, position, velocity, effort) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(_NAMES)
    msg.position = doubles(position)
    msg.velocity = doubles(velocity)
    msg.effort = doubles(effort)
    return msg


def joint_arrays(msg: JointState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, qd, effort) in JOINT_NAMES order, whatever order the message lists them in."""
    return in_joint_order(list(msg.name), [np.array(f, dtype=float) for f in (msg.position, msg.velocity, msg.effort)])


def trajectory_from_cdr(raw: bytes, pause: Callable[[], None] | None = None, chunk: int = 200):
    """A serialised trajectory_msgs/JointTrajectory (little-endian CDR, as rmw hands a raw
    subscription) -> (stamp sec, stamp nanosec, joint names, t (N,), q, qd, qdd (N, 4)), read
    straight into arrays. Deserialising builds a Python object per point and per field: 0.3 s of
    interpreter for a 40 s plan, which starves a control loop sharing the interpreter. This reads
    the same numbers in a seventh of that (bench/bench_plan.py) and calls `pause` (if given) after
    every `chunk` points and before each field's gather, so the work can be spread between the
    loop's ticks. ValueError for anything that is not a
    trajectory of 4-joint points (the controller's reference_from_cdr checks the rest)."""
    try:
        return _trajectory_from_cdr(bytes(raw), pause, max(1, chunk))
    except struct.error as exc:
        raise ValueError(f"malformed JointTrajectory: {exc}") from exc


def _trajectory_from_cdr(raw: bytes, pause, chunk: int):
    head = _Cursor(raw)  # the header and the names, as the joint-state reader reads them
    sec, nanosec = TIME.unpack_from(raw, head.pos)
    head.pos += TIME.size
    head.string()  # header.frame_id
    count = head.u32()
    if count > (len(raw) - head.pos) // 5:
        raise ValueError(f"{count} joint names cannot fit in {len(raw)} bytes")
    names = [head.string() for _ in range(count)]
    # The points (the hot part): one loop over plain offsets; their doubles are gathered after it.
    buf, pos, end = raw, head.pos, len(raw)
    u32 = _U32.unpack_from
    i32_u32 = TIME.unpack_from
    pos += -(pos - 4) % 4
    (n_points,) = u32(buf, pos)
    pos += 4
    if n_points > (end - pos) // 24:  # a point is at least 4 empty arrays and a Duration
        raise ValueError(f"{n_points} points cannot fit in {end} bytes")
    t = np.empty(n_points)
    starts = np.empty((3, n_points), dtype=np.int64)  # where each point's 4 doubles begin (bytes)
    for k in range(n_points):
        for field in range(4):  # positions, velocities, accelerations, effort
            pos += -(pos - 4) % 4
            (n,) = u32(buf, pos)
            pos += 4
            if field < 3 and n != 4:
                raise ValueError(f"every point needs 4 finite {FIELDS[field]}")
            if n:
                pos += -(pos - 4) % 8
                if field < 3:
                    starts[field, k] = pos
                pos += 8 * n
        if pos > end:
            raise ValueError("malformed JointTrajectory: a point runs past the end")
        pos += -(pos - 4) % 4
        s, ns = i32_u32(buf, pos)
        pos += 8
        t[k] = s + ns * 1e-9
        if pause is not None and (k + 1) % chunk == 0:
            pause()
    # Every double sits 8-aligned after the 4-byte header: one view of them all, gathered a field at
    # a time, each after a pause (the three at once held a 40 s plan's reader for 2 ms past a tick).
    values = np.frombuffer(buf, "<f8", (end - 4) // 8, 4)
    cols = np.arange(4)
    fields = []
    for f in range(3):
        if pause is not None:
            pause()
        fields.append(values[((starts[f] - 4) // 8)[:, None] + cols])
    q, qd, qdd = fields
    return sec, nanosec, names, t, q, qd, qdd


FIELDS = ("positions", "velocities", "accelerations")


def trajectory_cdr(sec: int, nanosec: int, frame_id: str, names: Sequence[str], t: np.ndarray,
                   pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> bytes:
    """A trajectory_msgs/JointTrajectory (no efforts) as the CDR bytes rclpy serialises it to,
    written straight from the arrays, several times cheaper than message objects built and
    serialised (bench/bench_plan.py prints both ways for 8,001 points). time_from_start of
    point k is round(t[k] * 1e9) ns, as trajectory_node.duration makes it (negative before the
    stamp). rclpy's publish takes the bytes as they are; trajectory_from_cdr reads them back."""
    t = np.asarray(t, dtype=np.float64)
    blocks = [np.ascontiguousarray(a, dtype="<f8") for a in (pos, vel, acc)]
    n, width = t.size, (blocks[0].shape[1] if blocks[0].ndim == 2 else 0)
    if any(b.shape != (n, width) for b in blocks):
        raise ValueError(f"positions, velocities and accelerations must all be ({n}, k) arrays")
    head = _CdrTemplate()
    head.i32_u32(sec, nanosec)
    head.string(frame_id)
    head.u32(len(names))
    for name in names:
        head.string(name)
    head.u32(n)
    out = bytearray(head.buf)
    ns = np.rint(t * 1e9).astype(np.int64)
    secs, nsecs = (ns // 1_000_000_000).tolist(), (ns % 1_000_000_000).tolist()
    # A point's bytes depend only on where it starts modulo 8 (CDR aligns doubles to 8 from the
    # end of the 4-byte header): lay each phase out once, then copy the values in.
    layouts: dict[int, tuple[bytearray, list[int], int]] = {}
    rows = [b.tobytes() for b in blocks]
    step = 8 * width
    for k in range(n):
        phase = (len(out) - 4) % 8
        if phase not in layouts:
            p = _CdrTemplate(phase)
            at = [p.doubles(width) for _ in range(3)]
            p.u32(0)  # effort
            dur = p.i32_u32(0, 0)
            layouts[phase] = (p.buf[4 + phase:], [a - 4 - phase for a in at], dur - 4 - phase)
        tpl, at, dur = layouts[phase]
        base = len(out)
        out += tpl
        for field in range(3):
            out[base + at[field]:base + at[field] + step] = rows[field][k * step:(k + 1) * step]
        TIME.pack_into(out, base + dur, secs[k], nsecs[k])  # time_from_start
    return bytes(out)

