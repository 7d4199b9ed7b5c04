"""The whole graph over CAN: `par4 launch --drives can` (the plant's can backend and the emulated
cell on python-can's udp_multicast bus) inside a network namespace that has only loopback, so no
frame can leave it, against the simulated backend.

- lockstep: the bags equal the sim backend's byte for byte on every deterministic topic (so the
  RMSE is the same, checked to 1e-9 as well); the sim backend's bags repeat bit for bit
  (test_graph), so equal bytes make the CAN path's repeat too;
- a board that goes silent mid-run ends in the documented safe state: torque off and brakes
  (/par4/drive_enabled false), the reason on /diagnostics and in the bag, the node serving on;
- real time: the cell runs on its own clock, the release at the start is a handover without a
  fall, and the run tracks the circle.
Skipped, saying why, where a namespace cannot be made (not root, no `ip`)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from par4_control.config import CONFIG_DIR, DEFAULT_PARAMS_FILE
from par4_msgs_py.wiring import RECORDED, TOPICS
from par4_tools.report import analyse_bag

pytest.importorskip("cantools")

DURATION = 2.0  # s of the circle (case 2: the 2 kg payload acts from t = 0)
SCENARIO = str(CONFIG_DIR / "scenarios" / "case2_payload.yaml")
DETERMINISTIC = tuple(TOPICS[k].name for k in RECORDED if k not in ("diagnostics", "parameter_events"))
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def netns():
    """A network namespace with only loopback up and a multicast route on it; its `ip netns exec`."""
    if os.geteuid() != 0:
        pytest.skip("a network namespace needs root (ip netns add)")
    if shutil.which("ip") is None:
        pytest.skip("no `ip` (iproute2) to make a network namespace")
    name = f"par4can{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot make a network namespace: {made.stderr.strip()}")
    try:
        for cmd in (["ip", "-n", name, "link", "set", "lo", "up"],
                    ["ip", "-n", name, "route", "add", "224.0.0.0/4", "dev", "lo"]):
            subprocess.run(cmd, check=True, capture_output=True)
        yield ["ip", "netns", "exec", name]
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)


def launch(prefix: list[str], logs: Path, **cfg) -> int:
    """run_graph(GraphConfig(**cfg)) in a child process (inside the namespace when prefix says so)."""
    code = ("import json, sys; from pathlib import Path; from par4_tools.graph import GraphConfig; "
            "from par4_tools.launch import run_graph; kw = json.loads(sys.argv[1]); "
            "kw['can_inject'] = tuple(kw.get('can_inject', ())); "
            "sys.exit(run_graph(GraphConfig(**kw), Path(sys.argv[2]), 300))")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([*prefix, sys.executable, "-c", code, json.dumps(cfg), str(logs)], env=env,
                          capture_output=True, text=True, timeout=400)
    if proc.returncode != 0:
        print(proc.stdout, proc.stderr)
    return proc.returncode


def payloads(bag: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(bytes(raw))
    return out


@pytest.fixture(scope="module")
def lockstep_runs(netns, tmp_path_factory):
    base = tmp_path_factory.mktemp("can_graph")
    out = {}
    for name, drives in (("sim", "sim"), ("can", "can")):
        bag = base / name
        common = dict(controller="spd_tde", scenario=SCENARIO, mode="lockstep", bag=str(bag), duration=DURATION,
                      metadata={"case": "case2_payload", "controller": "spd_tde"}, drives=drives)
        assert launch(netns if drives == "can" else [], base / f"{name}_logs", **common) == 0, name
        out[name] = (bag, base / f"{name}_logs")
    return out


def test_lockstep_over_can_gives_the_sim_backend_bag_and_rmse(lockstep_runs):
    sim, can = payloads(lockstep_runs["sim"][0]), payloads(lockstep_runs["can"][0])
    for topic in DETERMINISTIC:
        n = min(len(sim[topic]), len(can[topic]))  # the last ticks depend on when the launcher stops
        assert n > 0 and sim[topic][:n] == can[topic][:n], topic
    a, b = analyse_bag(lockstep_runs["sim"][0]), analyse_bag(lockstep_runs["can"][0])
    assert a.metrics is not None and b.metrics is not None
    assert np.allclose(a.tracking_rmse_deg, b.tracking_rmse_deg, atol=1e-9, rtol=0)
    assert np.allclose(a.sync_rmse_deg, b.sync_rmse_deg, atol=1e-9, rtol=0)
    emulator = (lockstep_runs["can"][1] / "cell_emulator.log").read_text()
    assert '"fault_states": 1' in emulator  # the payload reached the cell over the bus


def bag_messages(bag: Path, topic: str) -> list:
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]


def test_a_silent_board_ends_in_torque_off_reported_and_recorded_and_the_node_serves_on(netns, tmp_path):
    doc = yaml.safe_load(DEFAULT_PARAMS_FILE.read_text())
    doc["plant"]["ros__parameters"]["can"]["response_timeout"] = 0.2  # lockstep: a lost sample costs this
    params = tmp_path / "par4.yaml"
    params.write_text(yaml.safe_dump(doc))
    bag, logs = tmp_path / "bag", tmp_path / "logs"
    assert launch(netns, logs, controller="spd_tde", mode="lockstep", bag=str(bag), duration=DURATION,
                  params_file=str(params), drives="can", can_inject=["silent:2:200"]) == 0
    enabled = [m.data for m in bag_messages(bag, TOPICS["drive_enabled"].name)]
    assert enabled[-1] is False
    reasons = [kv.value for m in bag_messages(bag, TOPICS["diagnostics"].name) for st in m.status
               if st.name == "par4/plant" for kv in st.values if kv.key == "disable_reason"]
    assert any("drive link: board(s) [2] silent for 4 periods (limit 3)" in r for r in reasons)
    plant = (logs / "plant.log").read_text()
    assert "torque off, brakes on: drive link: board(s) [2] silent" in plant
    ticks = int(re.search(r"after (\d+) ticks", plant).group(1))
    assert ticks >= int(DURATION / 0.005)  # it kept serving to the end of the run
    stats = json.loads(re.search(r"stopping after \d+ periods: (\{.*\})", (logs / "cell_emulator.log").read_text())
                       .group(1))
    assert stats["counts"]["torque_off"] >= 1 and stats["silent_to_torque_off_ms"] is not None


def test_realtime_over_can_runs_on_the_cell_clock_and_tracks(netns, tmp_path):
    bag, logs = tmp_path / "bag", tmp_path / "logs"
    assert launch(netns, logs, controller="spd_tde", mode="realtime", bag=str(bag), duration=3.0, drives="can") == 0
    run = analyse_bag(bag)
    assert run.metrics is not None and np.all(np.isfinite(run.tracking_rmse_deg))
    assert run.tracking_rmse_deg.max() < 1.0  # deg; the sim backend's is ~0.03 here
    assert True in [m.data for m in bag_messages(bag, TOPICS["drive_enabled"].name)]
    # The release at the real-time start is the servos' handover, as with the simulated drives: no
    # command goes to the boards until one answers a sample that reports them holding the load, so
    # the platform does not fall at the release (12 mrad within 0.1 s before; 0.1-0.2 mrad now).
    rows = np.array([np.asarray(m.data).reshape(-1, 4) for m in bag_messages(bag, TOPICS["controller_state"].name)])
    t, error, tau = rows[:, 0, 0], rows[:, 3], rows[:, -1]
    first = int(np.flatnonzero(np.abs(tau).max(axis=1) > 0)[0])
    window = (t >= t[first]) & (t <= t[first] + 0.5)
    assert np.abs(error[window]).max() < 2e-3, np.abs(error[window]).max(axis=0)
    stats = json.loads(re.search(r"stopping after \d+ periods: (\{.*\})", (logs / "cell_emulator.log").read_text())
                       .group(1))
    assert stats["counts"]["cmd"] > 0 and stats["latency_samples"] > 0
