"""ik_service across processes: the node started as the launch files do, called over DDS.

One `ik_service` child process (config/par4.yaml, max_poses lowered to 1000 by -p) serves the
whole module; two short-lived ones check name remapping. The client spins its own executor with
spin_once (spin_until_future_complete costs ~10 ms a call).
"""

from __future__ import annotations

import array
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
SolveIK = pytest.importorskip("par4_msgs.srv").SolveIK

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from trajectory_msgs.msg import JointTrajectoryPoint  # noqa: E402

from par4_control.config import load_node_params  # noqa: E402
from par4_control.kinematics import PoseStatus, Robot, solve_ik  # noqa: E402
from par4_msgs_py.wiring import JOINT_NAMES, POSE_NAMES, SERVICES  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
NAME = SERVICES["solve_ik"].name  # /par4/solve_ik
MAX_POSES = 1000
ROBOT = Robot.from_params(load_node_params("ik_service"))


def child_env() -> dict[str, str]:
    """As conftest's ros_env (which is function-scoped): the private domain, the repo on the path."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def start_node(log: Path, *ros_args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "par4_control.nodes.ik_node", "--ros-args",
           "--params-file", str(REPO / "config" / "par4.yaml"), *ros_args]
    return subprocess.Popen(cmd, cwd=REPO, env=child_env(), stdout=log.open("w"), stderr=subprocess.STDOUT)


def stop_node(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


class Client:
    """An rclpy node with its own executor; call() spins it with spin_once until the answer."""

    def __init__(self, name: str = "ik_service_test_client") -> None:
        self.node = rclpy.create_node(name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.clients = {}

    def client(self, service: str):
        if service not in self.clients:
            self.clients[service] = self.node.create_client(SolveIK, service)
        return self.clients[service]

    def call(self, request, service: str = NAME, timeout: float = 10.0):
        cli = self.client(service)
        fut = cli.call_async(request)
        end = time.monotonic() + timeout
        while not fut.done():
            self.executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > end:
                cli.remove_pending_request(fut)
                raise TimeoutError(f"no answer from {service} in {timeout} s")
        return fut.result()

    def wait_ready(self, service: str, proc: subprocess.Popen, log: Path, timeout: float = 20.0):
        """Wait for the server, then for a first answer (a request sent before the server has
        matched our response reader can be lost: retry it)."""
        cli = self.client(service)
        end = time.monotonic() + timeout
        while not cli.wait_for_service(timeout_sec=0.1):
            assert proc.poll() is None, f"ik_service exited:\n{log.read_text()}"
            assert time.monotonic() < end, f"{service} never appeared:\n{log.read_text()}"
        probe = request([[0.1, 0.0, -0.5, 0.0]])
        while True:
            try:
                return self.call(probe, service, timeout=1.0)
            except TimeoutError:
                assert time.monotonic() < end, f"{service} never answered:\n{log.read_text()}"

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture(scope="module")
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture(scope="module")
def client(ros):
    c = Client()
    yield c
    c.close()


@pytest.fixture(scope="module")
def server(client, tmp_path_factory):
    log = tmp_path_factory.mktemp("ik_service") / "ik_service.log"
    # Node-specific: a bare `-p max_poses:=...` is a wildcard assignment and loses to the
    # `ik_service:` section of par4.yaml (ROS 2 gives node-specific assignments precedence).
    proc = start_node(log, "-p", f"ik_service:max_poses:={MAX_POSES}")
    try:
        client.wait_ready(NAME, proc, log)
        assert client.node.count_services(NAME) == 1, "another ik_service shares this test domain"
        yield proc
    finally:
        code = stop_node(proc)
    assert code in (0, -signal.SIGINT), log.read_text()


# --------------------------------------------------------------------------------------------
# Requests and checks


def point(pos, vel=None, acc=None, t: float = 0.0) -> JointTrajectoryPoint:
    pt = JointTrajectoryPoint()
    pt.positions = array.array("d", [float(v) for v in pos])
    if vel is not None:
        pt.velocities = array.array("d", [float(v) for v in vel])
    if acc is not None:
        pt.accelerations = array.array("d", [float(v) for v in acc])
    sec = math.floor(t)
    pt.time_from_start = Duration(sec=int(sec), nanosec=int(round((t - sec) * 1e9)))
    return pt


def request(poses, vels=None, accs=None, names=POSE_NAMES, dt: float = 0.005):
    req = SolveIK.Request()
    req.poses.joint_names = list(names)
    req.poses.header.frame_id = "base"
    req.poses.header.stamp.sec = 42
    req.poses.points = [
        point(p, None if vels is None else vels[i], None if accs is None else accs[i], t=i * dt)
        for i, p in enumerate(poses)
    ]
    return req


def circle(n: int):
    """Eq. 38 sampled n times over one full turn (10 s)."""
    w = 0.2 * np.pi
    t = np.linspace(0.0, 10.0, n, endpoint=False)
    c, s, zero = np.cos(w * t), np.sin(w * t), np.zeros(n)
    pose = np.stack([0.1 * c, 0.1 * s, zero - 0.5, zero], axis=1)
    vel = np.stack([-0.1 * w * s, 0.1 * w * c, zero, zero], axis=1)
    acc = np.stack([-0.1 * w * w * c, -0.1 * w * w * s, zero, zero], axis=1)
    return pose, vel, acc


def field(resp, name: str) -> list[list[float]]:
    return [list(getattr(p, name)) for p in resp.joints.points]


def assert_no_nan(resp) -> None:
    for p in resp.joints.points:
        for name in ("positions", "velocities", "accelerations", "effort"):
            assert all(math.isfinite(v) for v in getattr(p, name)), (name, list(getattr(p, name)))


def assert_refused(resp, *words: str) -> None:
    assert resp.success is False
    assert resp.message and all(w in resp.message for w in words), resp.message
    assert len(resp.joints.points) == 0 and len(resp.status) == 0 and len(resp.reason) == 0


def assert_serving(client) -> None:
    resp = client.call(request([[0.05, -0.02, -0.48, 0.1]]))
    assert resp.success and list(resp.status) == [PoseStatus.OK]


# --------------------------------------------------------------------------------------------
# Tests


def test_circle_batch_with_rates_equals_the_library(client, server):
    pose, vel, acc = circle(600)
    resp = client.call(request(pose, vel, acc))
    assert resp.success, resp.message
    assert resp.message == "600 of 600 poses solved"
    assert list(resp.joints.joint_names) == list(JOINT_NAMES)
    assert list(resp.status) == [PoseStatus.OK] * 600 and list(resp.reason) == [""] * 600
    lib = solve_ik(ROBOT, pose, vel, acc)
    np.testing.assert_array_equal(np.array(field(resp, "positions")), lib.q)
    np.testing.assert_array_equal(np.array(field(resp, "velocities")), lib.qd)
    np.testing.assert_array_equal(np.array(field(resp, "accelerations")), lib.qdd)
    assert all(len(p.effort) == 0 for p in resp.joints.points)
    # header and time_from_start come back unchanged
    assert resp.joints.header.frame_id == "base" and resp.joints.header.stamp.sec == 42
    stamps = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in resp.joints.points]
    np.testing.assert_allclose(stamps, np.arange(600) * 0.005, atol=1e-9)


def test_positions_only_and_unnamed_columns(client, server):
    pose, _, _ = circle(10)
    resp = client.call(request(pose, names=()))  # joint_names may be left empty
    assert resp.success and list(resp.status) == [PoseStatus.OK] * 10
    np.testing.assert_array_equal(np.array(field(resp, "positions")), solve_ik(ROBOT, pose).q)
    assert field(resp, "velocities") == [[]] * 10 and field(resp, "accelerations") == [[]] * 10


def test_mixed_batch_reports_each_pose_and_no_nan(client, server):
    nan, inf = float("nan"), float("inf")
    poses = [
        [0.1, 0.0, -0.5, 0.0],  # OK
        [1.0, 0.0, -0.5, 0.0],  # unreachable
        [nan, 0.0, -0.5, 0.0],  # non-finite pose
        [0.0, 0.0, -0.5, 0.0],  # non-finite velocity below
        [0.0, 0.0, -0.5, 1.2],  # theta past its limit
        [0.0, 0.0, -0.62, 0.0],  # arms past q_max
        [0.0, inf, -0.5, 0.0],
        [0.0, 0.05, -0.45, -0.3],  # OK, turned
    ]
    vels = [[0.01, 0.0, 0.0, 0.0]] * len(poses)
    vels[3] = [0.0, nan, 0.0, 0.0]
    accs = [[0.0, 0.0, 0.1, 0.0]] * len(poses)
    resp = client.call(request(poses, vels, accs))
    assert resp.success, resp.message
    expect = [PoseStatus.OK, PoseStatus.UNREACHABLE, PoseStatus.NON_FINITE, PoseStatus.NON_FINITE,
              PoseStatus.JOINT_LIMIT, PoseStatus.JOINT_LIMIT, PoseStatus.NON_FINITE, PoseStatus.OK]
    assert list(resp.status) == expect
    assert resp.message == "2 of 8 poses solved"
    assert len(resp.reason) == len(poses) == len(resp.joints.points)
    for i, code in enumerate(expect):
        pt = resp.joints.points[i]
        if code == PoseStatus.OK:
            assert resp.reason[i] == "" and len(pt.positions) == len(pt.velocities) == len(pt.accelerations) == 4
        else:
            assert resp.reason[i], i
            assert len(pt.positions) == len(pt.velocities) == len(pt.accelerations) == 0
    assert "unreachable" in resp.reason[1] and "theta" in resp.reason[4] and "joint limit" in resp.reason[5]
    assert_no_nan(resp)
    lib = solve_ik(ROBOT, np.array(poses)[[0, 7]], np.array(vels)[[0, 7]], np.array(accs)[[0, 7]])
    for name, want in (("positions", lib.q), ("velocities", lib.qd), ("accelerations", lib.qdd)):
        got = np.array([list(getattr(resp.joints.points[i], name)) for i in (0, 7)])
        np.testing.assert_array_equal(got, want)


def test_an_all_nan_batch_is_answered_per_pose(client, server):
    resp = client.call(request([[float("nan")] * 4] * 5))
    assert resp.success and list(resp.status) == [PoseStatus.NON_FINITE] * 5
    assert all(resp.reason) and field(resp, "positions") == [[]] * 5


def bad_requests():
    good = [0.1, 0.0, -0.5, 0.0]
    short = request([good, good])
    short.poses.points[1].positions = array.array("d", [0.1, 0.0, -0.5])
    partial_vel = request([good, good], vels=[[0.0] * 4, [0.0] * 4])
    partial_vel.poses.points[0].velocities = array.array("d")
    bad_acc = request([good], vels=[[0.0] * 4], accs=[[0.0] * 5])
    no_pos = request([good])
    no_pos.poses.points[0].positions = array.array("d")
    return {
        "empty": (request([]), ("empty",)),
        "mismatched positions": (short, ("mismatched", "positions")),
        "velocities on some points": (partial_vel, ("mismatched", "velocities")),
        "5 accelerations": (bad_acc, ("mismatched", "accelerations")),
        "no positions": (no_pos, ("positions",)),
        "wrong joint_names": (request([good], names=("x", "y", "z", "yaw")), ("joint_names", "theta")),
        "joint names of the robot": (request([good], names=JOINT_NAMES), ("joint_names",)),
        "too many poses": (request([good] * (MAX_POSES + 1)), ("too many", str(MAX_POSES))),
    }


@pytest.mark.parametrize("case", list(bad_requests()))
def test_bad_requests_are_refused_and_the_node_keeps_serving(client, server, case):
    req, words = bad_requests()[case]
    assert_refused(client.call(req), *words)
    assert_serving(client)
    assert server.poll() is None


def test_max_poses_itself_is_accepted(client, server):
    pose, vel, acc = circle(MAX_POSES)
    resp = client.call(request(pose, vel, acc))
    assert resp.success and resp.message == f"{MAX_POSES} of {MAX_POSES} poses solved"


def wait_for(predicate, what: str, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_remapping(client, server, tmp_path):
    """__ns moves the node and its service (/test_ns/par4/solve_ik: the wiring's names are relative);
    a name remap moves the service."""
    ns_log, rm_log = tmp_path / "ns.log", tmp_path / "remap.log"
    in_ns = start_node(ns_log, "-r", "__ns:=/test_ns")
    moved = start_node(rm_log, "-r", f"{NAME}:=/other/solve_ik", "-r", "__node:=ik_moved")
    node = client.node
    try:
        def services_of(name: str, ns: str) -> set[str]:
            try:
                return {s for s, _ in node.get_service_names_and_types_by_node(name, ns)}
            except Exception:  # the node is not discovered yet
                return set()

        wait_for(lambda: "/test_ns/par4/solve_ik" in services_of("ik_service", "/test_ns"), "ik_service in /test_ns")
        assert NAME not in services_of("ik_service", "/test_ns")
        assert node.count_services("/test_ns/par4/solve_ik") == 1
        # the remapped one answers under its new name only
        resp = client.wait_ready("/other/solve_ik", moved, rm_log)
        assert resp.success and list(resp.status) == [PoseStatus.OK]
        wait_for(lambda: "/other/solve_ik" in services_of("ik_moved", "/"), "ik_moved's services")
        assert NAME not in services_of("ik_moved", "/")
        assert node.count_services("/other/solve_ik") == 1
    finally:
        stop_node(in_ns)
        stop_node(moved)
    wait_for(lambda: node.count_services(NAME) == 1, "the remapping nodes to leave")
    assert_serving(client)
