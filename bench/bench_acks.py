#!/usr/bin/env python3
"""How long a reliable writer waits for its readers' acknowledgements after a burst, with Fast DDS's
default heartbeat and with par4's profile (par4_msgs_py/fastdds_profile.xml), side by side.
Prints figures, asserts nothing.

    .venv/bin/python bench/bench_acks.py [--bursts 5]

Each case: a reader process and a writer process on a private domain; the writer publishes 200
samples at 1 kHz, then times wait_for_all_acked, five times. "default" hands Fast DDS an empty
profile of the user's (one unused participant profile, which wins whole: par4's is not applied).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

ROLE = """
import sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from par4_msgs_py.runtime import middleware_defaults
middleware_defaults()
rclpy.init()
node = rclpy.create_node("bench_acks_" + sys.argv[1])
if sys.argv[1] == "reader":
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL)
    node.create_subscription(Float64MultiArray, "/bench_acks", lambda m: None, qos)
    rclpy.spin(node)
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(Float64MultiArray, "/bench_acks", qos)
while pub.get_subscription_count() < 1:
    time.sleep(0.05)
time.sleep(1.0)
msg = Float64MultiArray(data=[1.0] * 10)
for _ in range(int(sys.argv[2])):
    for _ in range(200):
        pub.publish(msg)
        time.sleep(0.001)
    t0 = time.monotonic()
    ok = pub.wait_for_all_acked(Duration(seconds=5))
    print(f"{time.monotonic() - t0:.3f}" if ok else "timeout", flush=True)
"""


def case(profile: str | None, bursts: int, domain: int) -> list[str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=str(REPO))
    env.pop("FASTDDS_DEFAULT_PROFILES_FILE", None)
    if profile is None:
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)  # par4's own (middleware_defaults)
    else:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = profile
    reader = subprocess.Popen([sys.executable, "-c", ROLE, "reader"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = subprocess.run([sys.executable, "-c", ROLE, "writer", str(bursts)], env=env, capture_output=True,
                             text=True, timeout=120)
        return out.stdout.split()
    finally:
        reader.terminate()
        reader.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bursts", type=int, default=5)
    args = ap.parse_args()
    domain = 140 + os.getpid() % 40
    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as empty:
        empty.write('<?xml version="1.0"?>\n<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">'
                    '<participant profile_name="unused"><rtps/></participant></profiles>\n')
    try:
        t0 = time.monotonic()
        for name, profile in (("Fast DDS default heartbeat", empty.name), ("par4's profile", None)):
            print(f"{name}: wait_for_all_acked after each burst (s): {' '.join(case(profile, args.bursts, domain))}",
                  flush=True)
        print(f"({time.monotonic() - t0:.0f} s)")
    finally:
        os.unlink(empty.name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
