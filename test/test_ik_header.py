"""The IK answer says when and where: its joints' header carries the request's stamp and frame, or
the service's time and the base frame for a request that names neither."""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")
SolveIK = pytest.importorskip("par4_msgs.srv").SolveIK

from builtin_interfaces.msg import Time  # noqa: E402

from par4_control.nodes.ik_node import IkService  # noqa: E402
from par4_control.nodes.trajectory_node import trajectory_msg  # noqa: E402
from par4_msgs_py.wiring import BASE_FRAME, POSE_NAMES  # noqa: E402


@pytest.fixture(scope="module")
def service():
    rclpy.init(args=[])
    node = IkService()
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def _request(frame: str = "", stamp: Time | None = None):
    import numpy as np

    from par4_control.config import load_node_params

    z = float(load_node_params("trajectory_generator")["circle.center"][2])
    pose = np.array([[0.0, 0.0, z, 0.0], [0.01, 0.0, z, 0.0]])
    req = SolveIK.Request()
    req.poses = trajectory_msg(POSE_NAMES, np.array([0.0, 0.005]), pose, np.zeros_like(pose), np.zeros_like(pose))
    req.poses.header.frame_id = frame
    if stamp is not None:
        req.poses.header.stamp = stamp
    return req


def test_the_answer_carries_the_request_stamp_and_the_base_frame(service):
    res = service.on_request(_request(BASE_FRAME, Time(sec=12, nanosec=345)), SolveIK.Response())
    assert res.success, res.message
    assert res.joints.header.frame_id == BASE_FRAME
    assert (res.joints.header.stamp.sec, res.joints.header.stamp.nanosec) == (12, 345)


def test_an_unstamped_request_is_answered_with_the_service_time(service):
    res = service.on_request(_request(), SolveIK.Response())
    assert res.success, res.message
    assert res.joints.header.frame_id == BASE_FRAME
    assert res.joints.header.stamp.sec > 0
