"""IK figures: in-library batch IK, FK by Newton, and the ik_service round trip across processes.

    .venv/bin/python bench/bench_ik.py [--reps 100] [--calls-one 1000] [--calls-batch 20] [--no-service]

The path is the paper's circle (eq. 38: radius 0.1 m at z = -0.5 m, theta = 0, 0.2 pi rad/s)
sampled every 5 ms for 40 s: 8000 poses with velocities and accelerations.

Prints, without assertions:
  * solve_ik for the 8000 poses (positions only, and with velocities + accelerations) and for one
    pose: min / median / p90 over --reps runs;
  * solve_fk on the circle's joint angles: Newton iterations and µs per single-pose solve from the
    home guess and warm-started from the previous sample's solution, and one batched solve;
  * the ik_service round trip from this process to a child `ik_service` (own private
    ROS_DOMAIN_ID, LOCALHOST discovery): p50 / p99 / max for 1 pose and for 8000 poses, plus where
    the server-side time of an 8000-pose request goes (in-process: deserialise, parse, IK, response
    building, serialise).
Figures depend on the machine's load; run on a quiet machine and compare medians.
"""

from __future__ import annotations

import argparse
import array
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
# A private domain (never the caller's), discovery on this host only.
os.environ["ROS_DOMAIN_ID"] = str(1 + (os.getpid() + 37) % 100)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import numpy as np  # noqa: E402

from par4_control.config import DEFAULT_PARAMS_FILE, load_node_params  # noqa: E402
from par4_control.kinematics import Robot, solve_fk, solve_ik  # noqa: E402

SAMPLE_TIME = 0.005
N_POSES = 8000


def circle(n: int = N_POSES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 38 sampled every 5 ms: poses, velocities, accelerations (n, 4)."""
    w, r, zc = 0.2 * np.pi, 0.1, -0.5
    t = np.arange(n) * SAMPLE_TIME
    c, s, zero = np.cos(w * t), np.sin(w * t), np.zeros(n)
    pose = np.stack([r * c, r * s, zc + zero, zero], axis=1)
    vel = np.stack([-r * w * s, r * w * c, zero, zero], axis=1)
    acc = np.stack([-r * w * w * c, -r * w * w * s, zero, zero], axis=1)
    return pose, vel, acc


def timed(fn, reps: int) -> np.ndarray:
    fn()  # warm-up
    out = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


def stats_ms(ts: np.ndarray) -> str:
    ms = ts * 1e3
    return f"min {ms.min():.3f}  median {np.median(ms):.3f}  p90 {np.percentile(ms, 90):.3f} ms"


def bench_library(robot: Robot, reps: int) -> None:
    pose, vel, acc = circle()
    print(f"== in-library IK (solve_ik), {len(pose)} poses of the eq. 38 circle, {reps} runs")
    res = solve_ik(robot, pose, vel, acc)
    print(f"   poses OK: {int(res.ok.sum())} of {len(pose)}")
    print(f"   positions only            {stats_ms(timed(lambda: solve_ik(robot, pose), reps))}")
    print(f"   + velocities, accels      {stats_ms(timed(lambda: solve_ik(robot, pose, vel, acc), reps))}")
    one = timed(lambda: solve_ik(robot, pose[:1], vel[:1], acc[:1]), 20 * reps) * 1e6
    print(f"   1 pose (+ vel, acc)       median {np.median(one):.1f} µs  p90 {np.percentile(one, 90):.1f} µs")


def bench_fk(robot: Robot, samples: int) -> None:
    pose, _, _ = circle()
    step = max(1, len(pose) // samples)
    pose = pose[::step]
    q = solve_ik(robot, pose).q
    geo = robot.geometry
    print(f"== FK (solve_fk, Newton), {len(q)} samples of the circle (every {step * SAMPLE_TIME * 1e3:g} ms)")
    for label, warm in (("from the home guess", False), ("warm (previous sample)", True)):
        its, us, err = [], [], 0.0
        prev = pose[0]
        for i in range(len(q)):
            guess = prev if warm else None
            t0 = time.perf_counter()
            fk = solve_fk(geo, q[i], guess=guess)
            us.append((time.perf_counter() - t0) * 1e6)
            its.append(fk.iterations)
            err = max(err, float(np.abs(fk.pose[0] - pose[i]).max()))
            prev = fk.pose[0]
        its_a, us_a = np.array(its), np.array(us)
        print(f"   {label:24s} iterations mean {its_a.mean():.2f} max {its_a.max()}  "
              f"µs/solve median {np.median(us_a):.1f} p99 {np.percentile(us_a, 99):.1f}  max |P - P_ref| {err:.1e} m")
    t0 = time.perf_counter()
    fk = solve_fk(geo, q)
    dt = time.perf_counter() - t0
    print(f"   batched, {len(q)} at once   {fk.iterations} iterations, {dt * 1e3:.2f} ms "
          f"({dt / len(q) * 1e6:.2f} µs/pose), converged {int(fk.converged.sum())}/{len(q)}")


def request_of(pose: np.ndarray, vel: np.ndarray, acc: np.ndarray):
    from par4_msgs.srv import SolveIK
    from trajectory_msgs.msg import JointTrajectoryPoint

    from par4_msgs_py.wiring import POSE_NAMES

    req = SolveIK.Request()
    req.poses.joint_names = list(POSE_NAMES)
    points = []
    for i in range(len(pose)):
        pt = JointTrajectoryPoint()
        pt.positions = array.array("d", pose[i].tobytes())
        pt.velocities = array.array("d", vel[i].tobytes())
        pt.accelerations = array.array("d", acc[i].tobytes())
        sec, ns = divmod(int(round(i * SAMPLE_TIME * 1e9)), 1_000_000_000)
        pt.time_from_start.sec, pt.time_from_start.nanosec = sec, ns
        points.append(pt)
    req.poses.points = points
    return req


def bench_server_side(req) -> None:
    """Where an 8000-pose request's time goes inside the server, measured in this process."""
    from par4_msgs.srv import SolveIK
    from rclpy.serialization import deserialize_message, serialize_message

    from par4_control.nodes import ik_node

    params = load_node_params("ik_service")
    robot = Robot.from_params(params)
    fake = SimpleNamespace(max_poses=int(params["max_poses"]))
    wire = serialize_message(req)
    reps = 5
    parts: dict[str, list[float]] = {k: [] for k in ("deserialise request", "parse", "solve_ik",
                                                     "build response", "serialise response")}
    for _ in range(reps):
        t0 = time.perf_counter()
        r = deserialize_message(wire, SolveIK.Request)
        t1 = time.perf_counter()
        pose, vel, acc = ik_node.IkService.parse(fake, r.poses)
        t2 = time.perf_counter()
        res = solve_ik(robot, pose, vel, acc)
        t3 = time.perf_counter()
        resp = SolveIK.Response(success=True)
        resp.joints = ik_node.to_trajectory(res, r.poses)
        resp.status = array.array("B", res.status.tobytes())
        resp.reason = res.reason
        t4 = time.perf_counter()
        out = serialize_message(resp)
        t5 = time.perf_counter()
        for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
            parts[key].append(dt)
    t0 = time.perf_counter()
    deserialize_message(out, SolveIK.Response)
    client = time.perf_counter() - t0
    print(f"   server side of one {len(req.poses.points)}-pose request (in-process, median of {reps}):")
    for key, ts in parts.items():
        print(f"      {key:22s} {np.median(ts) * 1e3:8.2f} ms")
    print(f"      (client: deserialise response {client * 1e3:.2f} ms; "
          f"request {len(wire) / 1e6:.2f} MB, response {len(out) / 1e6:.2f} MB on the wire)")


def bench_service(calls_one: int, calls_batch: int) -> None:
    import rclpy
    from par4_msgs.srv import SolveIK
    from rclpy.executors import SingleThreadedExecutor

    from par4_msgs_py.wiring import SERVICES

    name = SERVICES["solve_ik"].name
    print(f"== ik_service round trip across processes ({name}, ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']})")
    log = tempfile.NamedTemporaryFile("w+", prefix="bench_ik_node_", suffix=".log", delete=False)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    proc = subprocess.Popen(
        [sys.executable, "-m", "par4_control.nodes.ik_node", "--ros-args", "--params-file", str(DEFAULT_PARAMS_FILE)],
        cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
    )
    rclpy.init()
    node = rclpy.create_node("bench_ik_client")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        cli = node.create_client(SolveIK, name)
        deadline = time.monotonic() + 20.0
        while not cli.wait_for_service(timeout_sec=0.1):
            if proc.poll() is not None or time.monotonic() > deadline:
                print(f"   ik_service did not come up (see {log.name})")
                return
        servers = node.count_services(name)
        if servers != 1:
            print(f"   warning: {servers} servers of {name} in this domain; figures are not trustworthy")

        def call(req, timeout: float = 30.0):
            fut = cli.call_async(req)
            end = time.monotonic() + timeout
            while not fut.done():
                executor.spin_once(timeout_sec=0.1)
                if time.monotonic() > end:
                    cli.remove_pending_request(fut)
                    raise TimeoutError("no response from ik_service")
            return fut.result()

        pose, vel, acc = circle()
        # A request sent before the server has matched this client's response reader is lost:
        # retry the first one until it is answered.
        first = request_of(pose[:1], vel[:1], acc[:1])
        while True:
            try:
                call(first, timeout=1.0)
                break
            except TimeoutError:
                if time.monotonic() > deadline:
                    print("   ik_service never answered")
                    return
        for count, calls in ((1, calls_one), (len(pose), calls_batch)):
            req = request_of(pose[:count], vel[:count], acc[:count])
            for _ in range(3 if count > 1 else 20):  # warm-up: allocations, caches
                resp = call(req)
            ts = timed(lambda req=req: call(req), calls)
            ms = ts * 1e3
            print(f"   {count:5d} pose(s), {calls:4d} calls: p50 {np.percentile(ms, 50):.3f}  "
                  f"p99 {np.percentile(ms, 99):.3f}  max {ms.max():.3f} ms   [{resp.message}]")
        bench_server_side(request_of(pose, vel, acc))
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
        os.unlink(log.name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=100, help="runs of each in-library batch")
    ap.add_argument("--fk-samples", type=int, default=2000, help="circle samples for the FK figures")
    ap.add_argument("--calls-one", type=int, default=1000, help="service calls with 1 pose")
    ap.add_argument("--calls-batch", type=int, default=20, help="service calls with 8000 poses")
    ap.add_argument("--no-service", action="store_true", help="skip the cross-process figures")
    args = ap.parse_args()
    robot = Robot.from_params(load_node_params("ik_service"))
    bench_library(robot, args.reps)
    bench_fk(robot, args.fk_samples)
    if not args.no_service:
        bench_service(args.calls_one, args.calls_batch)


if __name__ == "__main__":
    main()
