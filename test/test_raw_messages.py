"""The loop nodes publish CDR bytes filled in place (cdr.RawJointState, RawPose, RawPacker,
raw_clock): they must be rclpy's own bytes for the same message, padding zeroed, and read back
as the same numbers bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from par4_msgs_py import cdr, convert
from par4_msgs_py.wiring import BASE_FRAME, COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT, FAULT_LAYOUT, JOINT_NAMES
from par4_tools.bag import canonical

RNG = np.random.default_rng(7)


def _stamp() -> Time:
    return Time(sec=int(RNG.integers(0, 2**31)), nanosec=int(RNG.integers(0, 10**9)))


def _values(n: int) -> np.ndarray:
    v = RNG.normal(size=n) * 10.0 ** RNG.integers(-12, 12, size=n)
    v[RNG.integers(n)] = -0.0
    return v


def test_a_joint_state_is_rclpys_bytes_and_reads_back_bit_for_bit():
    raw_js = cdr.RawJointState()
    for _ in range(50):
        stamp, q, qd, effort = _stamp(), _values(4), _values(4), _values(4)
        data = raw_js(stamp, q, qd, effort)
        assert data == canonical(serialize_message(convert.joint_state(stamp, q, qd, effort)),
                                 "sensor_msgs/msg/JointState")
        back = deserialize_message(data, JointState)
        assert back.header.stamp == stamp and list(back.name) == list(JOINT_NAMES) and back.header.frame_id == ""
        for field, want in ((back.position, q), (back.velocity, qd), (back.effort, effort)):
            assert np.asarray(field).tobytes() == want.tobytes()
    with pytest.raises(convert.LayoutError):
        raw_js(_stamp(), _values(3), _values(4), _values(4))


@pytest.mark.parametrize("layout", [COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT, FAULT_LAYOUT])
def test_a_float64_array_is_the_packers_bytes(layout):
    raw, packer = cdr.RawPacker(layout), convert.Packer(layout)
    for _ in range(20):
        v = _values(layout.size).reshape(layout.shape)
        data = raw(v)
        assert data == canonical(serialize_message(packer(v)), "std_msgs/msg/Float64MultiArray")
        assert convert.unpack(layout, deserialize_message(data, Float64MultiArray)).tobytes() == v.tobytes()
    with pytest.raises(convert.LayoutError):
        raw(np.zeros(layout.size + 1))


@pytest.mark.parametrize("layout", [COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT, FAULT_LAYOUT])
def test_values_filled_in_place_give_the_packers_bytes(layout):
    """RawPacker.values(): the controller fills its state's rows (the compiled law rows 3-9) in
    the message's own bytes; payload() is then what packing those values gives."""
    raw, reference = cdr.RawPacker(layout), cdr.RawPacker(layout)
    rows = raw.values()
    assert rows.shape == layout.shape and rows.flags.writeable and rows.flags.c_contiguous
    for _ in range(20):
        v = _values(layout.size).reshape(layout.shape)
        rows[...] = v
        assert raw.payload() == reference(v)
    rows[0] = 0.0  # a view: one row written is one row of the payload changed, nothing else
    assert raw.payload() == reference(np.concatenate([np.zeros((1, *layout.shape[1:])), v[1:]]).reshape(layout.shape))


def test_a_pose_and_a_clock_are_rclpys_bytes():
    raw_pose = cdr.RawPose(BASE_FRAME)
    for _ in range(20):
        stamp, v = _stamp(), _values(7)
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, BASE_FRAME
        p, o = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(x) for x in v)
        assert raw_pose(stamp, v) == canonical(serialize_message(msg), "geometry_msgs/msg/PoseStamped")
        # As the bridge packs it: a tuple of floats (struct), stamped with a plain Stamp.
        plain = cdr.Stamp(stamp.sec, stamp.nanosec)
        assert raw_pose(plain, tuple(v.tolist())) == raw_pose(stamp, v)
        assert cdr.raw_clock(stamp) == canonical(serialize_message(Clock(clock=stamp)), "rosgraph_msgs/msg/Clock")
        assert deserialize_message(cdr.raw_clock(stamp), Clock).clock == stamp


def _outcome(fn, *args):
    try:
        out = fn(*args)
    except cdr.LayoutError:
        return "refused"
    return tuple(np.asarray(v).tobytes() if not isinstance(v, int) else v for v in
                 (out if isinstance(out, tuple) else (out,)))


def _joint_states() -> list[JointState]:
    names = list(JOINT_NAMES)
    out = []
    for k in range(40):
        m = convert.joint_state(_stamp(), _values(4), _values(4), _values(4))
        if k % 4 == 1:  # another order, a frame id, extra joints
            perm = RNG.permutation(6)
            m.name = [(names + ["x", "y"])[i] for i in perm]
            m.position, m.velocity, m.effort = (list(_values(6)) for _ in range(3))
            m.header.frame_id = "base"
        elif k % 4 == 2:  # short or missing fields, no names
            m.name, m.velocity, m.effort = [], list(_values(2)), []
        elif k % 4 == 3:  # a joint missing, or fewer values than names
            m.name = names[:3] + ["other"] if k % 8 == 3 else names + ["extra", "more"]
        out.append(m)
    return out


def test_a_joint_state_is_read_from_its_bytes_as_from_the_message():
    read = cdr.JointStateReader()

    def from_message(raw):
        m = deserialize_message(raw, JointState)
        return (cdr.cdr_stamp(raw), *convert.joint_arrays(m))

    refused = 0
    for m in _joint_states():
        raw = bytes(serialize_message(m))
        want = _outcome(from_message, raw)
        assert _outcome(read, raw) == want
        refused += want == "refused"
    assert 0 < refused < 40
    raw = cdr.RawJointState()(_stamp(), _values(4), _values(4), _values(4))
    for cut in (0, 3, 11, 20, len(raw) - 1):  # cut payloads are refused, never raised past the reader
        assert _outcome(read, raw[:cut]) == "refused"
    negative = raw[:4] + (-5).to_bytes(4, "little", signed=True) + raw[8:]
    assert _outcome(read, negative) == "refused"  # rclpy's Time would raise ValueError in the callback


@pytest.mark.parametrize("layout", [COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT])
def test_a_float64_array_is_read_from_its_bytes_as_unpack_reads_the_message(layout):
    from std_msgs.msg import MultiArrayDimension

    read = cdr.ArrayReader(layout)
    packer = convert.Packer(layout)
    cases = []
    for k in range(30):
        m = packer(_values(layout.size))
        m = deserialize_message(serialize_message(m), Float64MultiArray)
        if k % 5 == 1:
            m.layout.dim = []  # plain data: taken
        elif k % 5 == 2:
            m.layout.dim = [MultiArrayDimension(label="signal", size=2, stride=layout.size),
                            MultiArrayDimension(label="joint", size=layout.size // 2, stride=layout.size // 2)]
        elif k % 5 == 3:
            m.layout.data_offset = 2
        elif k % 5 == 4:
            m.data = list(_values(layout.size + 1)) if k % 2 else [float("nan")] * layout.size
        cases.append(bytes(serialize_message(m)))
    for raw in cases:
        want = _outcome(lambda r: convert.unpack(layout, deserialize_message(r, Float64MultiArray)), raw)
        assert _outcome(read, raw) == want
    good = cdr.RawPacker(layout)(np.zeros(layout.size))
    for cut in (0, 3, 10, len(good) - 1):
        assert _outcome(read, good[:cut]) == "refused"


def test_the_readers_own_rules_by_example():
    """What both paths share (joint order by name, the layout rules), held to fixed answers."""
    read = cdr.JointStateReader()
    m = convert.joint_state(Time(sec=3, nanosec=5), np.zeros(4), np.zeros(4), np.zeros(4))
    m.name = ["x", *reversed(JOINT_NAMES)]
    m.position, m.velocity, m.effort = [9.0, 4.0, 3.0, 2.0, 1.0], [0.0] * 5, [7.0] * 3
    stamp, q, qd, effort = read(bytes(serialize_message(m)))
    assert stamp == 3_000_000_005 and q.tolist() == [1.0, 2.0, 3.0, 4.0] and qd.tolist() == [0.0] * 4
    assert np.isnan(effort).all()  # fewer efforts than names: not known
    cmd = cdr.ArrayReader(COMMAND_LAYOUT)
    msg = convert.pack(COMMAND_LAYOUT, [1.0, 2.0, 3.0, 4.0])
    assert cmd(bytes(serialize_message(msg))).tolist() == [1.0, 2.0, 3.0, 4.0]
    msg.layout.data_offset = 1
    with pytest.raises(convert.LayoutError, match="data_offset"):
        cmd(bytes(serialize_message(msg)))
    msg.layout.data_offset, msg.layout.dim[0].label = 0, "signal"
    with pytest.raises(convert.LayoutError, match="does not match"):
        cmd(bytes(serialize_message(msg)))
