"""Recorder throughput at the experiment's streams: per 5 ms tick /clock, joint_states,
platform_pose, torque_command and controller_state (5 messages), published back to back as fast as
this process can (a lockstep graph is slower: it computes between ticks), or paced at `--rtf X`
times real time.

    .venv/bin/python bench/bench_recorder.py [--seconds 20] [--rtf 0] [--no-canonical]

Prints the publishing rate, the recorder's CPU seconds (user + sys, start-up subtracted via an
empty run), CPU per message (its capacity when CPU-bound) and any loss (bag count vs published).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from par4_control.config import sample_time  # noqa: E402
from par4_msgs_py import wiring  # noqa: E402
from par4_msgs_py.convert import joint_state, msg_class, pack, qos_profile  # noqa: E402
from par4_tools import bag  # noqa: E402

KEYS = ("clock", "joint_states", "platform_pose", "torque_command", "controller_state")


def run(node, ticks: int, rtf: float, canonical: bool, workdir: Path) -> dict[str, float]:
    path = workdir / f"bag_{ticks}_{time.monotonic_ns()}"
    log = (workdir / "recorder.log").open("w")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "par4_tools.recorder_node", "--ros-args",
                             "-p", f"bag_path:={path}", "-p", f"canonical:={str(canonical).lower()}"],
                            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    pubs = {k: node.create_publisher(msg_class(wiring.TOPICS[k]), wiring.TOPICS[k].name,
                                     qos_profile(wiring.TOPICS[k].qos)) for k in KEYS}
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        if proc.poll() is not None:
            raise SystemExit(f"recorder exited: see {workdir / 'recorder.log'}")
        time.sleep(0.02)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for k in range(ticks):
        sec, ns = divmod(k * 5_000_000, 1_000_000_000)
        stamp = Time(sec=sec, nanosec=ns)
        q = rng.normal(size=wiring.N_JOINTS)
        pubs["clock"].publish(Clock(clock=stamp))
        pubs["joint_states"].publish(joint_state(stamp, q, q, q))
        pose = PoseStamped()
        pose.header.stamp = stamp
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = 0.1, 0.0, -0.5
        pubs["platform_pose"].publish(pose)
        pubs["torque_command"].publish(pack(wiring.COMMAND_LAYOUT, q))
        pubs["controller_state"].publish(pack(wiring.CONTROLLER_STATE_LAYOUT, rng.normal(size=40)))
        if rtf > 0:
            lag = t0 + (k + 1) * sample_time() / rtf - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
    wall = time.perf_counter() - t0
    # Fast DDS acknowledges on its heartbeat (up to ~3 s here), so this wait is not part of `wall`.
    for p in pubs.values():
        p.wait_for_all_acked(Duration(seconds=60))
    proc.send_signal(signal.SIGINT)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    log.close()
    for p in pubs.values():
        node.destroy_publisher(p)
    counts = json.loads(bag.read_info(path).custom_data["par4.message_counts"])
    got = sum(counts.get(wiring.TOPICS[k].name, 0) for k in KEYS)
    print("  per topic:", {k: counts.get(wiring.TOPICS[k].name, 0) for k in KEYS}, file=sys.stderr)
    size = sum(f.stat().st_size for f in path.iterdir())
    return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime, "got": got, "sent": ticks * len(KEYS),
            "bytes": size, "rc": proc.returncode}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds (200 ticks each)")
    ap.add_argument("--rtf", type=float, default=0.0, help="pace at X times real time (0: flood)")
    ap.add_argument("--no-canonical", action="store_true", help="store raw CDR without re-encoding")
    ns = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node("bench_recorder_pub")
    with tempfile.TemporaryDirectory() as tmp:
        base = run(node, 0, 0, not ns.no_canonical, Path(tmp))
        ticks = int(round(ns.seconds / sample_time()))
        r = run(node, ticks, ns.rtf, not ns.no_canonical, Path(tmp))
    node.destroy_node()
    rclpy.shutdown()
    cpu = r["cpu"] - base["cpu"]
    print(f"ticks {ticks} ({ns.seconds:g} sim s), {r['sent']} messages, canonical={not ns.no_canonical}, "
          f"rtf={ns.rtf:g} (0 = flood)")
    print(f"  published in {r['wall']:.2f} s wall: {r['sent'] / r['wall']:.0f} msgs/s, "
          f"real-time factor {ns.seconds / r['wall']:.1f}x")
    print(f"  recorder CPU {cpu:.2f} s beyond start-up ({base['cpu']:.2f} s), "
          f"{1e6 * cpu / max(1, r['got']):.0f} us/message "
          f"(capacity ~{r['got'] / max(cpu, 1e-9):.0f} msgs/s), "
          f"{cpu / ns.seconds:.3f} CPU s per sim s")
    print(f"  recorded {r['got']} / {r['sent']} (lost {r['sent'] - r['got']}), "
          f"bag {r['bytes'] / 1e6:.2f} MB, recorder exit {r['rc']}")
    return 0 if r["got"] == r["sent"] and r["rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
