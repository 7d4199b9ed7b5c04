"""The loop nodes publish CDR bytes filled in place (convert.RawJointState, RawPose, RawPacker,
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

from par4_msgs_py import convert
from par4_msgs_py.wiring import COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT, FAULT_LAYOUT, JOINT_NAMES
from par4_tools.bag import canonical

RNG = np.random.default_rng(7)


def _stamp() -> Time:
    return Time(sec=int(RNG.integers(0, 2**31)), nanosec=int(RNG.integers(0, 10**9)))


def _values(n: int) -> np.ndarray:
    v = RNG.normal(size=n) * 10.0 ** RNG.integers(-12, 12, size=n)
    v[RNG.integers(n)] = -0.0
    return v


def test_a_joint_state_is_rclpys_bytes_and_reads_back_bit_for_bit():
    raw_js = convert.RawJointState()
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
    raw, packer = convert.RawPacker(layout), convert.Packer(layout)
    for _ in range(20):
        v = _values(layout.size).reshape(layout.shape)
        data = raw(v)
        assert data == canonical(serialize_message(packer(v)), "std_msgs/msg/Float64MultiArray")
        assert convert.unpack(layout, deserialize_message(data, Float64MultiArray)).tobytes() == v.tobytes()
    with pytest.raises(convert.LayoutError):
        raw(np.zeros(layout.size + 1))


def test_a_pose_and_a_clock_are_rclpys_bytes():
    raw_pose = convert.RawPose("par4_base")
    for _ in range(20):
        stamp, v = _stamp(), _values(7)
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, "par4_base"
        p, o = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z, o.x, o.y, o.z, o.w = (float(x) for x in v)
        assert raw_pose(stamp, v) == canonical(serialize_message(msg), "geometry_msgs/msg/PoseStamped")
        assert convert.raw_clock(stamp) == canonical(serialize_message(Clock(clock=stamp)), "rosgraph_msgs/msg/Clock")
        assert deserialize_message(convert.raw_clock(stamp), Clock).clock == stamp
