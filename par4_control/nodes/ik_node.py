"""ik_service: batch inverse kinematics of the platform (par4_msgs/srv/SolveIK)."""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from par4_control.kinematics import Robot, solve_ik
from par4_msgs_py.runtime import declare_from_config, run_node
from par4_msgs_py.wiring import JOINT_NAMES, POSE_NAMES, SERVICES


class IkService(Node):
    def __init__(self) -> None:
        super().__init__("ik_service")
        from par4_msgs.srv import SolveIK  # built by tools/build_interfaces.sh

        params = declare_from_config(self, "ik_service")
        self.robot = Robot.from_params(params)
        self.max_poses = int(params["max_poses"])
        self.create_service(SolveIK, SERVICES["solve_ik"].name, self.on_request)
        self.get_logger().info(f"serving {SERVICES['solve_ik'].name} (up to {self.max_poses} poses)")

    def on_request(self, request, response):
        try:
            pose, vel, acc = self.parse(request.poses)
            result = solve_ik(self.robot, pose, vel, acc)
        except ValueError as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().warning(f"refused IK request: {exc}")
            return response
        response.success = True
        ok = int(result.ok.sum())
        response.message = f"{ok} of {len(pose)} poses solved"
        response.joints = to_trajectory(result, request.poses)
        response.status = result.status.tolist()
        response.reason = result.reason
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
        pose = _stack(traj.points, "positions", n)
        if pose is None:
            raise ValueError("every point needs 4 positions (x, y, z, theta)")
        vel = _stack(traj.points, "velocities", n)
        acc = _stack(traj.points, "accelerations", n) if vel is not None else None
        return pose, vel, acc


def _stack(points, field: str, n: int) -> np.ndarray | None:
    """(n, 4) array of a point field; None if no point has it; ValueError if only some do."""
    lengths = {len(getattr(p, field)) for p in points}
    if lengths == {0}:
        return None
    if lengths != {4}:
        raise ValueError(f"mismatched lengths: every point's {field} must have 4 values (or all none)")
    return np.array([getattr(p, field) for p in points], dtype=float).reshape(n, 4)


def to_trajectory(result, request: JointTrajectory) -> JointTrajectory:
    out = JointTrajectory()
    out.header = request.header
    out.joint_names = list(JOINT_NAMES)
    for i, src in enumerate(request.points):
        pt = JointTrajectoryPoint(time_from_start=src.time_from_start)
        if result.ok[i]:
            pt.positions = result.q[i].tolist()
            if result.qd is not None:
                pt.velocities = result.qd[i].tolist()
            if result.qdd is not None:
                pt.accelerations = result.qdd[i].tolist()
        out.points.append(pt)
    return out


def main(args: list[str] | None = None) -> int:
    return run_node(IkService, args)


if __name__ == "__main__":
    raise SystemExit(main())
