"""A graph split across two hosts over DDS (issue 13), the hosts being two network namespaces joined
by a veth pair (tools/netns_hosts.py; root only, skipped where `ip netns` is not permitted).

The controller host runs the controller, trajectory generator, IK service and fault injector; the
plant host the drive bridge and the recorder; each is `par4 launch` with the same arguments but
`--nodes`, and they find each other by DDS discovery alone (multicast on the subnet, or static
peers). Shown: a lockstep run gives the bag it gives on one host; a real-time run is controlled
across the link; a cut link turns the torque off within the watchdog, reported on /diagnostics and
in the bag, and when the link returns the bridge stays off (latched) until `par4 enable`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from par4_control.config import sample_time
from par4_msgs_py import trace, wiring
from par4_tools import bag
from tools import netns_hosts
from tools.netns_hosts import launch_cmd

REPO = Path(__file__).resolve().parent.parent
DURATION = 1.5
TIMEOUT = 300.0
DETERMINISTIC = tuple(k for k in wiring.RECORDED if k not in ("diagnostics", "parameter_events"))

pytestmark = pytest.mark.skipif(bool(netns_hosts.unavailable()), reason=f"two hosts: {netns_hosts.unavailable()}")


@pytest.fixture
def hosts():
    with netns_hosts.Hosts() as h:
        yield h


def _base_env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")  # conftest's ROS_DOMAIN_ID


def _finish(proc: subprocess.Popen, what: str, timeout: float = TIMEOUT + 60) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"{what} did not end:\n{out[-3000:]}")
    assert proc.returncode == 0, f"{what} exited {proc.returncode}:\n{out[-3000:]}"
    return out


def split_run(h: netns_hosts.Hosts, mode: str, out: Path, discovery: str, duration: float = DURATION,
              during=None, trace_dir: Path | None = None) -> Path:
    """The graph split across the two hosts; `during(h, out)` runs while it does; with `trace_dir`, the
    loop nodes write their event traces there (par4_msgs_py.trace). -> the bag."""
    base = dict(_base_env(), **({"PAR4_TRACE_DIR": str(trace_dir)} if trace_dir else {}))
    plant = h.popen(h.PLANT, launch_cmd(mode, out / "bag", out / "plant_logs", h.PLANT, duration),
                    h.env(base, h.PLANT, discovery), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctrl = h.popen(h.CONTROLLER, launch_cmd(mode, out / "bag", out / "controller_logs", h.CONTROLLER,
                                          duration),
                   h.env(base, h.CONTROLLER, discovery), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                   text=True)
    try:
        if during is not None:
            during(h, out)
        _finish(ctrl, "controller host")
    finally:
        if plant.poll() is None:
            plant.send_signal(signal.SIGINT)  # the plant host's share runs until stopped
    _finish(plant, "plant host", timeout=60)
    return out / "bag"


def _per_topic(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    for m in bag.iter_raw(path):
        out.setdefault(m.topic, []).append((m.log_time_ns, m.data))
    return out


def _cut_for_a_second(h: netns_hosts.Hosts, out: Path) -> None:
    assert _wait_for_line(out / "plant_logs" / "plant.log", "tick 0", 120), "the lockstep plant never started"
    time.sleep(1.0)
    h.link(False)
    time.sleep(1.0)
    h.link(True)


# SUBNET without a cut is the cut run's first half (the suite's time: 10 minutes for all of it).
@pytest.mark.parametrize("discovery,cut", [("static", False), ("SUBNET", True)])
def test_lockstep_across_two_hosts_gives_the_one_host_bag(hosts, tmp_path, discovery, cut):
    """Also with the link cut for a second mid-run: the lockstep plant waits for the period's
    command and carries on when the link returns, to the same bag."""
    one = tmp_path / "one_host"
    proc = subprocess.Popen(launch_cmd("lockstep", one / "bag", one / "logs", None, DURATION), env=_base_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _finish(proc, "one-host run")
    two = split_run(hosts, "lockstep", tmp_path / "two_hosts", discovery,
                    during=_cut_for_a_second if cut else None)
    a, b = _per_topic(one / "bag"), _per_topic(two)
    for key in DETERMINISTIC:
        topic = wiring.topic_name(key)
        n = min(len(a.get(topic, [])), len(b.get(topic, [])))
        assert n > 0, (f"{topic}: {len(a.get(topic, []))} messages in the one-host bag, "
                       f"{len(b.get(topic, []))} in the two hosts' ({two})")
        assert [d for _, d in a[topic][:n]] == [d for _, d in b[topic][:n]], topic
        # Log times too (but see test_cells), with multicast discovery. With static peers the
        # recorder's /clock reader may be matched after tick 0 (the plant waits for the state and pose
        # readers only): the first commands then miss the /clock they follow and are logged at 0.
        if discovery == "SUBNET" and key not in ("fault_state", "drive_enabled"):
            assert [t for t, _ in a[topic][:n]] == [t for t, _ in b[topic][:n]], topic
        if key in ("clock", "joint_states", "torque_command", "controller_state"):
            assert n >= DURATION / sample_time(), (topic, n)


def _wait_for_line(path: Path, text: str, limit: float) -> bool:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return True
        time.sleep(0.1)
    return False


def _recorded(bag_dir: Path, topic: str, count: int, limit: float) -> bool:
    """Whether the recorder's sidecar (rewritten at every flush) counts `count` messages of `topic`."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        try:
            if json.loads((bag_dir / bag.SIDECAR).read_text())["counts"].get(topic, 0) >= count:
                return True
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.2)
    return False


def _enable(h: netns_hosts.Hosts, host: str, discovery: str) -> subprocess.CompletedProcess:
    cmd = ["ip", "netns", "exec", h.ns[host], sys.executable, "-m", "par4_tools.cli", "enable", "on"]
    return subprocess.run(cmd, env=h.env(_base_env(), host, discovery), capture_output=True, text=True, timeout=60)


def test_realtime_across_two_hosts_cut_link_turns_torque_off_and_stays_off_until_enabled(hosts, tmp_path):
    """Real time, SUBNET discovery: the loop runs across the link; the link is cut at the
    controller host for 1 s; the plant's watchdog (3 periods) turns torque off and latches it; the
    link returns and the drives stay off until the operator enables them again (`par4 enable` on
    the plant host), after which the cell is controlled again to the end of the path."""
    seen: dict[str, object] = {}

    def cut_and_restore(h: netns_hosts.Hosts, out: Path) -> None:
        plant_log = out / "plant_logs" / "plant.log"
        assert _wait_for_line(plant_log, "enabled: brakes released", 120), "never enabled across the link"
        # Controlled across the link, and the recorder hears the controller host: its reader may
        # be matched seconds after the plant's (discovery of each pair of participants is its own;
        # in real time nothing waits for the recorder).
        assert _recorded(out / "bag", wiring.topic_name("torque_command"), 200, 60), "recorder never heard commands"
        h.link(False)
        assert _wait_for_line(plant_log, "torque off, brakes on: watchdog", 10), "no watchdog trip"
        time.sleep(1.0)
        h.link(True)
        time.sleep(2.0)  # the link is back: commands flow again, the drives stay off (latched)
        seen["still_off"] = plant_log.read_text().count("enabled: brakes released") == 1
        seen["enable"] = _enable(h, h.PLANT, "SUBNET")

    path = split_run(hosts, "realtime", tmp_path, "SUBNET", duration=12.0, during=cut_and_restore,
                     trace_dir=tmp_path / "trace")
    assert seen["still_off"], "the bridge re-enabled by itself after the link returned"
    enable = seen["enable"]
    assert enable.returncode == 0 and "enabled" in enable.stdout, enable.stdout + enable.stderr
    msgs = bag.read_all(path)
    # Torque off within the watchdog, counted in periods (one state per period) on the plant
    # host's one clock (log time = receive time at the plant host's recorder).
    raw = list(bag.iter_raw(path, [wiring.topic_name(k) for k in ("torque_command", "joint_states", "drive_enabled")]))
    enabled = [(m.log_time_ns, bag.deserialize(m.data, m.msgtype).data) for m in raw if m.topic.endswith("enabled")]
    changes = [e for i, e in enumerate(enabled) if i == 0 or e[1] != enabled[i - 1][1]]
    first_on = [v for _, v in changes].index(True)
    assert [v for _, v in changes[first_on:first_on + 3]] == [True, False, True], enabled  # on, the cut, re-enabled
    t_off, t_on = changes[first_on + 1][0], changes[first_on + 2][0]
    efforts = [(m.log_time_ns, tuple(bag.deserialize(m.data, m.msgtype).effort))
               for m in raw if m.topic.endswith("joint_states")]
    states = [(t, float(np.abs(e).max())) for t, e in efforts]
    watchdog = 3
    # The hold, from the plant's own trace: the periods that began after the last command reached it,
    # up to the one that turned torque off. (Not from the bag: the drives' DAC steps are 0.046 N·m,
    # so consecutive commands often give the same applied effort on all four joints; and the
    # recorder's copy of the commands cannot say when the last one reached the plant, the samples in
    # flight when the link went down being lost to both, but not at the same one.)
    rows = np.load(tmp_path / "trace" / "plant.trace.npz")["rows"]
    off = rows[rows[:, 0] == trace.DISABLE, 1]
    cut = int(off[0])  # the first time torque went off after the enable: the trip
    last_cmd = int(rows[(rows[:, 0] == trace.CMD_IN) & (rows[:, 1] < cut), 1].max())
    ticks = int(np.count_nonzero((rows[:, 0] == trace.TICK) & (rows[:, 1] > last_cmd) & (rows[:, 1] <= cut)))
    # The command taken at the start of a tick serves it, one that came between ticks the next; then
    # `watchdog` silent periods; one period more where the bridge itself was frozen (par4_sim.watchdog).
    assert ticks <= watchdog + 2, ticks
    assert all(e < 1e-9 for t, e in states if t_off < t < t_on)  # nothing applied after the trip
    held_off = [e for t, e in states if t_off < t < t_on]
    assert len(held_off) > 100 and max(held_off) < 1e-9  # latched off through the cut and after it
    # Reported on /diagnostics, in the bag.
    reasons = [kv.value for m in msgs["/diagnostics"] for st in m.status if st.name == wiring.diagnostic_name("plant")
               for kv in st.values if kv.key == "disable_reason"]
    assert f"watchdog: no valid command for {watchdog} periods (limit {watchdog})" in reasons, set(reasons)
    trips = [kv.value for m in msgs["/diagnostics"] for st in m.status if st.name == wiring.diagnostic_name("plant")
             for kv in st.values if kv.key == "watchdog_trips"]
    assert int(trips[-1]) >= 1
    # Silence is not a second source: the single-source guard never tripped.
    conflicts = [kv.value for m in msgs["/diagnostics"] for st in m.status if st.name == wiring.diagnostic_name("plant")
                 for kv in st.values if kv.key == "source_conflicts"]
    assert set(conflicts) == {"0"}, set(conflicts)
    # Controlled again after the re-enable.
    assert sum(1 for t, e in states if t > t_on and e > 1e-6) > 100
