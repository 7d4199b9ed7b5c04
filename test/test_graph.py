"""The whole graph: five processes in lockstep on the paper's circle, recorded.

One module-scoped set of runs (a shortened circle) serves every assertion: SPD-TDE tracks far better
than PD; the ROS run equals the in-process simulator to 1e-9; a second identical run gives the same
bag contents, and so does one whose controller ticks in Python (compute_backend: python, the
reference of the compiled tick); nothing published is missing from the bag.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from par4_msgs_py.wiring import RECORDED, TOPICS
from par4_sim import offline
from par4_tools import bag
from par4_tools.graph import GraphConfig
from par4_tools.launch import run_graph
from par4_tools.report import analyse_bag, read_run

DURATION = 3.0  # s of the circle: long enough to separate the laws, short enough for the suite
# Every recorded topic but the two that carry wall-clock timing or start-up order.
DETERMINISTIC = tuple(TOPICS[k].name for k in RECORDED if k not in ("diagnostics", "parameter_events"))
N = {k: t.name for k, t in TOPICS.items()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("graph")
    out = {}
    python_tick = base / "python_tick.yaml"
    python_tick.write_text("controller:\n  ros__parameters:\n    compute_backend: python\n")
    for name, ctrl in (("pd", "pd"), ("spd_tde", "spd_tde"), ("spd_tde_again", "spd_tde"),
                       ("spd_tde_python", "spd_tde")):
        bag = base / name
        cfg = GraphConfig(controller=ctrl, mode="lockstep", bag=str(bag), duration=DURATION,
                          metadata={"case": "case1_nominal", "controller": ctrl},
                          overlays=(str(python_tick),) if name.endswith("python") else ())
        code = run_graph(cfg, base / f"{name}_logs", timeout=300)
        assert code == 0, (base / f"{name}_logs").as_posix()
        out[name] = (bag, base / f"{name}_logs")
    return out


def test_spd_tde_tracks_far_better_than_pd(runs):
    pd, tde = analyse_bag(runs["pd"][0]), analyse_bag(runs["spd_tde"][0])
    assert np.all(np.isfinite(pd.tracking_rmse_deg)) and np.all(np.isfinite(tde.tracking_rmse_deg))
    assert tde.tracking_rmse_deg.mean() < 0.3 * pd.tracking_rmse_deg.mean()
    assert tde.sync_rmse_deg.mean() < 0.3 * pd.sync_rmse_deg.mean()


def test_lockstep_run_equals_the_in_process_simulator(runs):
    ros = read_run(runs["spd_tde"][0])
    sim = offline.run("spd_tde", None, duration=DURATION)
    n = min(len(sim.t), len(ros.t))
    assert n >= int(DURATION / 0.005)
    assert np.allclose(ros.t[:n], sim.t[:n], atol=1e-9, rtol=0)
    assert np.allclose(ros.q[:n], sim.q[:n], atol=1e-9, rtol=0)
    assert np.allclose(ros.q_d[:n], sim.q_d[:n], atol=1e-9, rtol=0)
    assert np.allclose(ros.tau[:n], sim.tau[:n], atol=1e-9, rtol=0)


def _payloads(bag: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(bytes(raw))
    return out


# Lockstep topics whose every record (log time, publish time, sequence, payload) is the same in two
# identical runs: each names its own sim time (a header stamp, the controller state's tick time) or
# is sent causally between clock k and clock k+1 (the command the plant waits for); /diagnostics,
# /parameter_events and the fault injector's periodic re-publication run on wall-clock timers.
CAUSAL = tuple(TOPICS[k].name for k in ("clock", "joint_states", "platform_pose", "torque_command",
                                        "controller_state", "reference", "task_reference"))


def test_identical_lockstep_runs_give_identical_bag_contents(runs):
    a, b = _payloads(runs["spd_tde"][0]), _payloads(runs["spd_tde_again"][0])
    for topic in DETERMINISTIC:
        n = min(len(a[topic]), len(b[topic]))  # the run's last ticks depend on when the launcher stops it
        assert n > 0 and a[topic][:n] == b[topic][:n], topic
    # ... and the same records: sim time only, and the causal topics' log and publish times too.
    records = []
    for key in ("spd_tde", "spd_tde_again"):
        msgs = list(bag.iter_raw(runs[key][0]))
        assert all(m.publish_time_ns == m.log_time_ns < 10**12 for m in msgs)  # no wall time
        records.append({(m.topic, m.sequence): (m.log_time_ns, m.data) for m in msgs})
    ra, rb = records
    for topic in CAUSAL:
        # Keyed by sequence number: a sample one run missed at start-up shifts nothing.
        common = {k for k in ra if k[0] == topic} & {k for k in rb if k[0] == topic}
        assert len(common) > (0 if "reference" in topic else 100), topic
        differ = [(k, ra[k][0], rb[k][0]) for k in sorted(common) if ra[k] != rb[k]]
        assert not differ, (topic, differ[:5])


def test_the_python_tick_gives_the_compiled_ticks_bag(runs):
    """compute_backend python (the reference) and the configured one (auto: compiled where built):
    the same bytes on every deterministic topic."""
    logs = {k: (runs[k][1] / "controller.log").read_text() for k in ("spd_tde", "spd_tde_python")}
    assert "compute backend: python (the reference, as configured)" in logs["spd_tde_python"]
    assert "compute backend: compiled" in logs["spd_tde"] or "compute backend: python, since" in logs["spd_tde"]
    a, b = _payloads(runs["spd_tde"][0]), _payloads(runs["spd_tde_python"][0])
    for topic in DETERMINISTIC:
        n = min(len(a[topic]), len(b[topic]))
        assert n > 0 and a[topic][:n] == b[topic][:n], topic


def test_nothing_published_is_missing_from_the_bag(runs):
    bag, logs = runs["spd_tde"]
    counts = {t: len(v) for t, v in _payloads(bag).items()}
    plant_ticks = int(re.search(r"after (\d+) ticks", (logs / "plant.log").read_text()).group(1))
    commands = int(re.search(r"stopping after (\d+) commands", (logs / "controller.log").read_text()).group(1))
    assert counts[N["joint_states"]] == plant_ticks + 1  # tick 0 and one per step
    assert counts[N["platform_pose"]] == plant_ticks + 1
    assert counts[N["clock"]] == plant_ticks + 1
    assert counts[N["torque_command"]] == commands
    assert counts[N["controller_state"]] == commands
    assert counts[N["reference"]] == 1 and counts[N["task_reference"]] == 1


def test_every_writer_hands_its_last_samples_over_at_the_stop(runs):
    """The plant's last state and torque off, and the fault schedule, are acknowledged by their
    readers before the writers go (par4_msgs_py/fastdds_profile.xml: with Fast DDS's 3 s default
    heartbeat the plant's bounded flush timed out at every stop)."""
    for name in ("pd", "spd_tde", "spd_tde_again"):
        logs = runs[name][1]
        for log in logs.glob("*.log"):
            assert "acknowledged" not in log.read_text(), (name, log.name)
