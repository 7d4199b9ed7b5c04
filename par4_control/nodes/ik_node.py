"""ik_service: batch inverse kinematics of the platform (par4_msgs/srv/SolveIK).

Large batches are dominated by Python message objects, not by the IK (8000 poses: ~2-4 ms of IK,
~50-100 ms for rclpy to deserialise the request). Requests are read with one buffer join per field,
and the response reuses the request's point objects (the request is this call's own deserialised
copy): constructing a JointTrajectoryPoint per pose costs ~4x as much as refilling one.
Exceptions other than the ValueError of a bad request are caught too: a bug costs one request
(success = false, "internal error: ..."), not the service.
"""

from __future__ import annotations

import array

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory

from par4_control.kinematics import Robot, solve_ik
from par4_control.nodes.parameters import declare_from_config
from par4_msgs_py.convert import point_field
from par4_msgs_py.runtime import end_process, run_node
from par4_msgs_py.wiring import BASE_FRAME, JOINT_NAMES, POSE_NAMES, SERVICES


class IkService(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("ik_service", **kwargs)
        from par4_msgs.srv import SolveIK  # built by tools/build_interfaces.sh

        params = declare_from_config(self, "ik_service")
        self.robot = Robot.from_params(params)
        self.max_poses = int(params["max_poses"])
        self.create_service(SolveIK, SERVICES["solve_ik"].relative, self.on_request)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.get_logger().info(f"serving {SERVICES['solve_ik'].name} (up to {self.max_poses} poses)")

    def on_set_parameters(self, changes) -> SetParametersResult:
        for prm in changes:
            if prm.name == "max_poses":
                if not isinstance(prm.value, int) or prm.value < 1:
                    return SetParametersResult(successful=False, reason="max_poses must be an integer >= 1")
                self.max_poses = prm.value
        return SetParametersResult(successful=True)

    def on_request(self, request, response):
        """Solve the request; its points are reused for the response (see to_trajectory)."""
        try:
            pose, vel, acc = self.parse(request.poses)
            result = solve_ik(self.robot, pose, vel, acc)
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().warning(f"refused IK request: {exc}")
            return response
        try:
            response.joints = to_trajectory(result, request.poses)
            response.status = array.array("B", np.asarray(result.status, dtype=np.uint8).tobytes())
            response.reason = result.reason
        except Exception as exc:  # a bug must cost one request, not the service
            self.get_logger().error(f"IK response failed: {type(exc).__name__}: {exc}")
            return type(response)(success=False, message=f"internal error: {type(exc).__name__}: {exc}")
        # The answer is stamped like the request it answers (or now, for an unstamped request), in
        # the frame the poses were given in (the base frame when the request names none).
        header = response.joints.header
        header.frame_id = header.frame_id or BASE_FRAME
        if header.stamp.sec == 0 and header.stamp.nanosec == 0:
            header.stamp = self.get_clock().now().to_msg()
        response.success = True
        response.message = f"{int(result.ok.sum())} of {len(pose)} poses solved"
        return response

    def parse(self, traj: JointTrajectory) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Request -> arrays; ValueError with a reason a client can act on."""
        n = len(traj.points)
        if n == 0:
            raise ValueError("empty request: no poses")
        if n > self.max_poses:
            raise ValueError(f"too many poses: {n} > max_poses {self.max_poses}; split the request")
        if list(traj.joint_names) and list(traj.joint_names) != list(POSE_NAMES):
            raise ValueError(f"poses.joint_names must be {list(POSE_NAMES)}, got {list(traj.joint_names)}")
        pose = point_field(traj.points, "positions", n)
        if pose is None:
            raise ValueError("every point needs 4 positions (x, y, z, theta)")
        vel = point_field(traj.points, "velocities", n)
        acc = point_field(traj.points, "accelerations", n) if vel is not None else None
        return pose, vel, acc


def to_trajectory(result, request: JointTrajectory) -> JointTrajectory:
    """Joint points for `result`, one per request point, time_from_start copied through.

    The request's own point objects are refilled (positions, velocities, accelerations; effort
    emptied) and moved into the response: a solved pose gets its q (and qd, qdd when computed),
    a failed one empty arrays. The request's points no longer hold the poses afterwards.
    """
    out = JointTrajectory()
    out.header = request.header
    out.joint_names = list(JOINT_NAMES)
    points = list(request.points)
    rows = [_row_bytes(a) for a in (result.q, result.qd, result.qdd)]
    qb, qdb, qddb = rows
    ok = np.asarray(result.ok).tolist()
    arr, empty = array.array, b""
    for i, (pt, good) in enumerate(zip(points, ok, strict=True)):
        if good:
            lo, hi = 32 * i, 32 * i + 32
            pt.positions = arr("d", qb[lo:hi])
            pt.velocities = arr("d", qdb[lo:hi] if qdb is not None else empty)
            pt.accelerations = arr("d", qddb[lo:hi] if qddb is not None else empty)
        else:
            pt.positions = arr("d")
            pt.velocities = arr("d")
            pt.accelerations = arr("d")
        pt.effort = arr("d")
    out.points = points
    return out


def _row_bytes(values: np.ndarray | None) -> bytes | None:
    """(N, 4) float64 rows as one bytes object (32 bytes a row), or None."""
    if values is None:
        return None
    return np.ascontiguousarray(values, dtype=np.float64).reshape(-1, 4).tobytes()


def main(args: list[str] | None = None) -> int:
    return run_node(IkService, args)


if __name__ == "__main__":
    end_process(main())
