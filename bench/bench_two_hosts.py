"""The real-time loop across two hosts (issue 13): the controller side in one network namespace, the
plant and recorder in another, joined by a veth pair (tools/netns_hosts.py; root only), against
the same run on one host.

    sudo .venv/bin/python bench/bench_two_hosts.py [--duration 20] [--discovery SUBNET|static]

Prints, per run: the plant's own state -> command round trip (state sent -> the command answering
it received, one clock: the plant host's), the period and the command latency from the bag
(par4_tools.timing: state send time on the plant host -> command send time on the controller
host; the two namespaces share this machine's clock, two machines would need theirs synchronised
for this figure), periods without a fresh command, watchdog trips, and how long the plant waited
from its start to the controller's enable (discovery across the link included).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))

from par4_msgs_py import wiring  # noqa: E402
from par4_tools import bag, timing  # noqa: E402
from tools import netns_hosts  # noqa: E402

STAMP = re.compile(r"\[(\d+\.\d+)\] \[plant\]: (.*)")


def _plant_status(path: Path) -> dict[str, str]:
    last: dict[str, str] = {}
    for msg in bag.read_all(path).get(wiring.topic_name("diagnostics"), []):
        for st in msg.status:
            if st.name == wiring.diagnostic_name("plant"):
                last = {kv.key: kv.value for kv in st.values}
    return last


def _enable_wait(plant_log: Path) -> float:
    start = enabled = None
    for line in plant_log.read_text(errors="replace").splitlines():
        m = STAMP.search(line)
        if m and start is None:
            start = float(m.group(1))
        if m and enabled is None and m.group(2).startswith("enabled: brakes released"):
            enabled = float(m.group(1))
    return (enabled - start) if start is not None and enabled is not None else float("nan")


def _trips_before(plant_log: Path, end_s: float) -> int:
    return sum(1 for line in plant_log.read_text(errors="replace").splitlines()
               if (m := STAMP.search(line)) and float(m.group(1)) <= end_s and "brakes on: watchdog" in m.group(2))


def report(label: str, path: Path, plant_log: Path) -> None:
    """Figures up to the controller's last command: split across hosts, the controller host's
    share stops first and the plant's watchdog then trips, as it must (not counted here)."""
    st = _plant_status(path)
    info = bag.read_info(path)
    msgs = list(bag.iter_raw(path))
    end = max(m.log_time_ns for m in msgs if m.topic == wiring.topic_name("torque_command"))
    t = timing.analyse([m for m in msgs if m.log_time_ns <= end], info.custom_data)
    print(f"{label}:")
    print(f"  plant round trip state -> command (its clock): p50 {float(st['state_to_command_us_p50']) / 1e3:.3f} ms, "
          f"p99 {float(st['state_to_command_us_p99']) / 1e3:.3f} ms")
    print(f"  period p50/p99/max {t.period_ms[0]:.3f} / {t.period_ms[1]:.3f} / {t.period_ms[2]:.3f} ms over "
          f"{t.periods} periods; command latency from the bag p50 {t.latency_ms[0]:.3f} ms, "
          f"p99 {t.latency_ms[1]:.3f} ms ({t.paired} paired)")
    print(f"  no fresh command: {t.no_fresh} of {t.judged} periods ({t.no_fresh_per_10k:.1f} per 10k); "
          f"watchdog trips {_trips_before(plant_log, end / 1e9)}; start -> enabled {_enable_wait(plant_log):.2f} s")


def one_host(out: Path, duration: float) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = netns_hosts.launch_cmd("realtime", out / "bag", out / "logs", None, duration)
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    report("one host (LOCALHOST)", out / "bag", out / "logs" / "plant.log")


def two_hosts(out: Path, duration: float, discovery: str) -> None:
    base = dict(os.environ, PYTHONPATH=str(REPO))
    with netns_hosts.Hosts() as h:
        quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
        plant = h.popen(h.PLANT, netns_hosts.launch_cmd("realtime", out / "bag", out / "plant_logs", h.PLANT,
                                                        duration), h.env(base, h.PLANT, discovery), **quiet)
        ctrl = h.popen(h.CONTROLLER, netns_hosts.launch_cmd("realtime", out / "bag", out / "controller_logs",
                                                            h.CONTROLLER, duration),
                       h.env(base, h.CONTROLLER, discovery), **quiet)
        try:
            ctrl.wait(timeout=duration + 300)
        finally:
            plant.send_signal(signal.SIGINT)
            plant.wait(timeout=60)
    report(f"two hosts over a veth ({discovery})", out / "bag", out / "plant_logs" / "plant.log")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="circle duration in s (default 20)")
    p.add_argument("--discovery", choices=("SUBNET", "static"), default="SUBNET")
    p.add_argument("--keep", metavar="DIR", help="keep the bags and logs in DIR")
    p.add_argument("--two-only", action="store_true", help="skip the one-host run")
    args = p.parse_args()
    why = netns_hosts.unavailable()
    if why:
        print(f"bench_two_hosts: skipped: {why}")
        return 0
    load = os.getloadavg()
    print(f"bench_two_hosts: {args.duration:.0f} s real-time circle, ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, "
          f"load average {load[0]:.2f} (1 min) on {os.cpu_count()} CPUs at start")
    with tempfile.TemporaryDirectory(prefix="par4_two_hosts_") as tmp:
        out = Path(args.keep) if args.keep else Path(tmp)
        if not args.two_only:
            one_host(out / "one", args.duration)
        two_hosts(out / "two", args.duration, args.discovery)
    return 0


if __name__ == "__main__":
    sys.exit(main())
