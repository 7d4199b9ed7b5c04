"""The controller reads its plan from the serialised JointTrajectory straight into arrays
(convert.trajectory_from_cdr): the same numbers as rclpy's deserialisation, the same refusals,
and no input that makes it fail otherwise than with ValueError."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from par4_control.nodes.controller_node import reference_from_cdr
from par4_msgs_py import convert
from par4_msgs_py.convert import trajectory_from_cdr
from par4_msgs_py.wiring import JOINT_NAMES


def plan(n: int, rng: np.random.Generator, frame: str = "", effort: int = 0) -> JointTrajectory:
    msg = JointTrajectory(joint_names=list(JOINT_NAMES))
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1797915786, int(rng.integers(0, 10**9))
    msg.header.frame_id = frame
    steps = np.cumsum(rng.integers(1, 3, size=n)) * 5_000_000

    def vec(k: int) -> list[float]:
        return rng.normal(size=k).tolist()

    msg.points = [JointTrajectoryPoint(positions=vec(4), velocities=vec(4), accelerations=vec(4), effort=vec(effort),
                                       time_from_start=Duration(sec=int(s // 10**9), nanosec=int(s % 10**9)))
                  for s in steps]
    return msg


@pytest.mark.parametrize("frame,effort", [("", 0), ("a", 0), ("par4_base", 3), ("xy", 4), ("abcdefg", 1)])
def test_the_arrays_are_the_deserialised_message_s_to_the_bit(frame, effort):
    rng = np.random.default_rng(len(frame) + effort)
    msg = plan(57, rng, frame, effort)
    sec, nanosec, names, t, q, qd, qdd = trajectory_from_cdr(serialize_message(msg))
    assert (sec, nanosec, names) == (msg.header.stamp.sec, msg.header.stamp.nanosec, list(JOINT_NAMES))
    want_t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    assert np.array_equal(t, want_t)
    for got, field in ((q, "positions"), (qd, "velocities"), (qdd, "accelerations")):
        assert np.array_equal(got, np.array([getattr(p, field) for p in msg.points]))


def test_the_reading_pauses_between_chunks():
    """A pause after every `chunk` points and before each field's gather (issue 8: the three gathers
    at once held the loop's interpreter 4 ms past a tick, a late period at every plan's arrival)."""
    calls = []
    trajectory_from_cdr(serialize_message(plan(450, np.random.default_rng(1))), lambda: calls.append(1), chunk=100)
    assert len(calls) == 4 + 3


@pytest.mark.parametrize("change,why", [
    (lambda m: setattr(m, "joint_names", ["j1", "j2", "j3", "j4"]), "joint_names must be"),
    (lambda m: setattr(m, "points", []), "no points"),
    (lambda m: setattr(m.points[3], "positions", [0.0] * 3), "4 finite positions"),
    (lambda m: setattr(m.points[2], "accelerations", []), "4 finite accelerations"),
    (lambda m: setattr(m.points[5], "velocities", [0.0, float("nan"), 0.0, 0.0]), "4 finite velocities"),
    (lambda m: setattr(m.points[4], "time_from_start", m.points[3].time_from_start), "must increase"),
])
def test_an_unusable_plan_is_refused_with_its_reason(change, why):
    msg = plan(8, np.random.default_rng(2))
    change(msg)
    with pytest.raises(ValueError, match=why):
        reference_from_cdr(serialize_message(msg))


def test_a_cut_or_garbled_payload_is_a_value_error_at_every_length():
    raw = serialize_message(plan(6, np.random.default_rng(3), "par4_base", 2))
    for n in range(len(raw)):
        with pytest.raises(ValueError):
            reference_from_cdr(raw[:n])
    empty = plan(1, np.random.default_rng(4))
    empty.points = []
    head = serialize_message(empty)
    assert head[-4:] == b"\x00\x00\x00\x00"  # the point count ends the payload
    with pytest.raises(ValueError, match="cannot fit"):
        trajectory_from_cdr(head[:-4] + b"\xff\xff\xff\xff")  # 4 billion points in a few bytes
    with pytest.raises(ValueError, match="little-endian"):
        trajectory_from_cdr(bytes([0, 0, 0, 0]) + raw[4:])  # big-endian encapsulation


@pytest.mark.parametrize("n, width, frame", [(0, 4, ""), (1, 4, "base_link"), (3, 4, "b"), (801, 4, ""),
                                             (5, 3, "xy"), (4, 1, "abc"), (2, 0, "e")])
def test_a_plan_written_as_bytes_is_the_message_rclpy_would_send(n, width, frame):
    """convert.trajectory_cdr, which the trajectory generator publishes: rclpy deserialises it to the
    message objects it replaces (negative times of the lead-in included), it is canonical CDR (what
    the recorder keeps of the objects' own bytes on the wire), and the controller reads it back."""
    from rclpy.serialization import deserialize_message

    from par4_control.nodes.trajectory_node import trajectory_msg
    from par4_msgs_py.cdr import set_stamp
    from par4_tools import bag

    rng = np.random.default_rng(n + width)
    t = np.round(rng.uniform(-2.0, 40.0, n), 3)
    names = [f"j{k}" for k in range(width)]
    pos, vel, acc = (rng.normal(size=(n, width)) for _ in range(3))
    msg = trajectory_msg(names, t, pos, vel, acc)
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 1797915786, 123456789, frame
    raw = convert.trajectory_cdr(1797915786, 123456789, frame, names, t, pos, vel, acc)
    assert deserialize_message(raw, JointTrajectory) == msg
    assert bag.canonical(raw, "trajectory_msgs/msg/JointTrajectory") == raw
    later = bytearray(convert.trajectory_cdr(0, 0, frame, names, t, pos, vel, acc))  # stamped once built
    set_stamp(later, 1797915786, 123456789)
    assert bytes(later) == raw
    if width == 4:
        sec, nanosec, got_names, got_t, q, qd, qdd = trajectory_from_cdr(raw)
        assert (sec, nanosec, got_names) == (1797915786, 123456789, names)
        for got, want in ((q, pos), (qd, vel), (qdd, acc)):
            assert got.tobytes() == np.ascontiguousarray(want).tobytes()
    with pytest.raises(ValueError):
        convert.trajectory_cdr(0, 0, "", names, t, pos, vel[:-1] if n else np.zeros((1, width)), acc)
