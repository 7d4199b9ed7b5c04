"""cdr_canon gives the typestore round trip's bytes, and refuses what it refuses, for every type
the recorder records: real samples from rclpy's serialiser, with garbage in their padding, cut at
every length and with bytes garbled."""

from __future__ import annotations

import random

import numpy as np
import pytest
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.serde import SerdeError
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from par4_msgs_py.wiring import RECORDED, TOPICS
from par4_tools import bag, cdr_canon

RNG = random.Random(20261222)


def _name(rng: random.Random) -> str:
    return "".join(rng.choice("abcdéj_1") for _ in range(rng.randrange(0, 9)))


def _floats(rng: random.Random, n: int | None = None) -> list[float]:
    values = [rng.uniform(-1e3, 1e3) for _ in range(rng.randrange(0, 6) if n is None else n)]
    if values and rng.random() < 0.3:
        values[0] = float("nan")
    return values


def _stamp(rng: random.Random) -> Time:
    return Time(sec=rng.randrange(0, 2**31), nanosec=rng.randrange(0, 10**9))


def samples(msgtype: str, rng: random.Random, n: int = 25) -> list[bytes]:
    out = []
    for _ in range(n):
        if msgtype == "rosgraph_msgs/msg/Clock":
            m = Clock(clock=_stamp(rng))
        elif msgtype == "sensor_msgs/msg/JointState":
            k = rng.randrange(0, 5)
            m = JointState(name=[_name(rng) for _ in range(k)], position=_floats(rng, k), velocity=_floats(rng),
                           effort=_floats(rng))
            m.header.stamp, m.header.frame_id = _stamp(rng), _name(rng)
        elif msgtype == "geometry_msgs/msg/PoseStamped":
            m = PoseStamped()
            m.header.stamp, m.header.frame_id = _stamp(rng), _name(rng)
            m.pose.position.x, m.pose.orientation.w = rng.uniform(-1, 1), rng.uniform(-1, 1)
        elif msgtype == "std_msgs/msg/Float64MultiArray":
            m = Float64MultiArray(data=_floats(rng))
            m.layout.dim = [MultiArrayDimension(label=_name(rng), size=rng.randrange(9), stride=rng.randrange(99))
                            for _ in range(rng.randrange(0, 3))]
            m.layout.data_offset = rng.randrange(0, 5)
        elif msgtype == "trajectory_msgs/msg/JointTrajectory":
            m = JointTrajectory(joint_names=[_name(rng) for _ in range(rng.randrange(0, 5))])
            m.header.stamp, m.header.frame_id = _stamp(rng), _name(rng)
            m.points = [JointTrajectoryPoint(positions=_floats(rng), velocities=_floats(rng),
                                             accelerations=_floats(rng), effort=_floats(rng),
                                             time_from_start=Duration(sec=rng.randrange(-9, 9), nanosec=5))
                        for _ in range(rng.randrange(0, 4))]
        elif msgtype == "diagnostic_msgs/msg/DiagnosticArray":
            m = DiagnosticArray(status=[DiagnosticStatus(
                level=bytes([rng.randrange(4)]), name=_name(rng), message=_name(rng), hardware_id=_name(rng),
                values=[KeyValue(key=_name(rng), value=_name(rng)) for _ in range(rng.randrange(3))])
                for _ in range(rng.randrange(0, 3))])
            m.header.stamp = _stamp(rng)
        else:
            raise AssertionError(f"no sample maker for {msgtype}")
        out.append(bytes(serialize_message(m)))
    return out


def _outcome(fn, data: bytes, msgtype: str):
    try:
        return fn(data, msgtype)
    except SerdeError:
        return SerdeError


def _dirty(raw: bytes, msgtype: str, rng: random.Random) -> bytes:
    """The sample with random bytes in every padding byte (what Fast DDS's payload pool leaves)."""
    walk = cdr_canon.walker(msgtype, bag.typestore())
    pads: list[tuple[int, int]] = []
    body = memoryview(raw)[4:]
    walk(body, 0, pads, len(body))
    out = bytearray(raw)
    for a, b in pads:
        out[4 + a:4 + b] = bytes(rng.randrange(256) for _ in range(b - a))
    return bytes(out)


FAST = sorted({TOPICS[k].type for k in RECORDED if cdr_canon.walker(TOPICS[k].type, bag.typestore())})


def test_only_types_whose_round_trip_is_the_identity_take_the_walk():
    store = bag.typestore()
    # Every recorded hot stream is walked; a bool (rosbags writes any non-zero byte as 1) is not.
    assert {TOPICS[k].type for k in ("clock", "joint_states", "platform_pose", "torque_command")} <= set(FAST)
    assert cdr_canon.walker("std_msgs/msg/Bool", store) is None
    assert cdr_canon.walker("rcl_interfaces/msg/ParameterEvent", store) is None
    assert cdr_canon.canonical(b"\x00\x01\x00\x00\x02", "std_msgs/msg/Bool", store) is None


@pytest.mark.parametrize("msgtype", FAST)
def test_the_walk_gives_the_round_trips_bytes(msgtype):
    # rclpy pads a message ending in an empty float64 sequence past the round trip's 3 trailing
    # bytes, which it refuses (see bag.py); the walk must refuse those too.
    taken = 0
    for raw in samples(msgtype, RNG):
        dirty = _dirty(raw, msgtype, RNG)
        want = _outcome(bag.round_trip, dirty, msgtype)
        assert _outcome(bag.canonical, dirty, msgtype) == want == _outcome(bag.round_trip, raw, msgtype)
        assert _outcome(bag.canonical, raw, msgtype) == want
        taken += want is not SerdeError
        # options bytes set and 0-3 trailing bytes: the header rewritten, the tail cut
        odd = dirty[:2] + b"\x01\x02" + dirty[4:] + bytes(RNG.randrange(4))
        assert _outcome(bag.canonical, odd, msgtype) == _outcome(bag.round_trip, odd, msgtype)
    assert taken >= 10


@pytest.mark.parametrize("msgtype", FAST)
def test_cut_or_garbled_samples_are_refused_exactly_where_the_round_trip_refuses_them(msgtype):
    refused = 0
    for raw in samples(msgtype, RNG, n=6):
        for cut in range(len(raw) + 6):
            data = raw[:cut] if cut <= len(raw) else raw + bytes(cut - len(raw))
            got, want = _outcome(bag.canonical, data, msgtype), _outcome(bag.round_trip, data, msgtype)
            assert got == want, (cut, len(raw))
            refused += want is SerdeError
        for _ in range(60):
            data = bytearray(raw)
            for _ in range(RNG.randrange(1, 4)):
                data[RNG.randrange(len(data))] = RNG.choice((0, 1, 0x80, 0xFF, RNG.randrange(256)))
            got, want = _outcome(bag.canonical, bytes(data), msgtype), _outcome(bag.round_trip, bytes(data), msgtype)
            assert got == want
            refused += want is SerdeError
    assert refused > 0


def test_a_controller_states_first_value_is_read_in_place():
    store = bag.typestore()
    for raw in samples("std_msgs/msg/Float64MultiArray", RNG):
        values = deserialize_message(raw, Float64MultiArray).data
        if len(values):
            got = cdr_canon.first_of_float64_array(raw, store)
            assert got == values[0] or (np.isnan(got) and np.isnan(values[0]))
        else:
            with pytest.raises(IndexError):
                cdr_canon.first_of_float64_array(raw, store)


def test_the_loop_nodes_own_payloads_are_kept_as_they_are_only_when_canonical_already():
    """bag.canonical keeps a payload laid out as the loop nodes' own templates unwalked: that is
    the walk's and the round trip's result, odd doubles (NaN payloads, -0, inf) and any stamp
    included; dirty padding or header options miss the template and are walked as before."""
    import struct

    from par4_msgs_py import cdr
    from par4_msgs_py.wiring import BASE_FRAME, COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT

    odd = [struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_DEAD_BEEF))[0], -0.0, float("inf"), -1e-310]
    rng = np.random.default_rng(7)
    js, pose, clock = cdr.RawJointState(), cdr.RawPose(BASE_FRAME), cdr.RawClock()
    cmd, state = cdr.RawPacker(COMMAND_LAYOUT), cdr.RawPacker(CONTROLLER_STATE_LAYOUT)
    for k in range(20):
        stamp = Time(sec=int(rng.integers(-2**31, 2**31)), nanosec=int(rng.integers(0, 2**32)))
        v = rng.normal(size=CONTROLLER_STATE_LAYOUT.size)
        v[:4] = odd if k % 2 else v[:4]
        made = [("sensor_msgs/msg/JointState", js, js(stamp, v[:4], v[4:8], v[8:12])),
                ("geometry_msgs/msg/PoseStamped", pose, pose(stamp, v[:7])),
                ("rosgraph_msgs/msg/Clock", clock, cdr.raw_clock(stamp)),
                ("std_msgs/msg/Float64MultiArray", cmd, cmd(v[:COMMAND_LAYOUT.size])),
                ("std_msgs/msg/Float64MultiArray", state, state(v))]
        for msgtype, layout, raw in made:
            assert layout.matches(raw), msgtype
            assert bag.canonical(raw, msgtype) == raw == bag.round_trip(raw, msgtype), msgtype
            assert cdr_canon.canonical(raw, msgtype, bag.typestore()) == raw, msgtype
            dirty = _dirty(raw, msgtype, RNG)
            if dirty != raw:
                assert not layout.matches(dirty) and bag.canonical(dirty, msgtype) == raw, msgtype
            options = raw[:2] + b"\x01\x02" + raw[4:]
            assert not layout.matches(options)
            assert bag.canonical(options, msgtype) == bag.round_trip(options, msgtype), msgtype
