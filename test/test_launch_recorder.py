"""Recording does not steer the robot, and real-time bags tell the loop's timing.

- real time: the recorder SIGKILLed mid-run is reported, the control graph runs on to the end of
  the trajectory (the plant keeps ticking, the trajectory generator completes), status 3, and the
  bag it left repairs;
- lockstep: a recorder ended mid-run stops the run cleanly (never hangs), status 3;
- real time: the bag's timing figures equal a live probe's of the same run (issue 14).

Each run gets a private DDS domain: a SIGKILLed participant lingers in discovery for its lease.
Deadlines only bound hangs; nothing asserts on durations. The circles are longer than the loop
needs because Fast DDS discovery between two of the graph's six freshly started participants
occasionally takes ~3 s (measured on this machine), during which the recorder hears nothing of
the other one.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from par4_msgs_py import wiring  # noqa: E402
from par4_msgs_py.convert import msg_class, qos_profile  # noqa: E402
from par4_tools import bag, bag_tool, timing  # noqa: E402
from par4_tools.graph import GraphConfig  # noqa: E402
from par4_tools.launch import RECORDING_INCOMPLETE, run_graph, status_line  # noqa: E402

JS, CMD, CS = (wiring.TOPICS[k].name for k in ("joint_states", "torque_command", "controller_state"))
TIMEOUT = 300.0  # s, bounds a run that hangs


def domain(k: int) -> str:
    """Private domains, apart from test_recorder's kill domains (k = 0, 1)."""
    return str(1 + (int(os.environ["ROS_DOMAIN_ID"]) + 49 + 17 * k) % 100)


def recorder_pid() -> int | None:
    """The pid of this test's recorder child: run_graph starts one, as a child of this process."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmd = (stat.parent / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == os.getpid() and b"par4_tools.recorder_node" in cmd:
            return int(stat.parent.name)
    return None


class KillWhenRecording:
    """run_graph's progress hook: once the bag has `after` states flushed, signal the recorder."""

    def __init__(self, bag_path: Path, sig: int, after: int = 100) -> None:
        self.bag_path, self.sig, self.after = bag_path, sig, after
        self.killed_at: float | None = None
        self.flushed = 0

    def __call__(self) -> None:
        if self.killed_at is not None:
            return
        counts = bag.sidecar(self.bag_path).get("counts", {})
        if counts.get(JS, 0) < self.after:
            return
        pid = recorder_pid()
        assert pid is not None, "recorder child not found"
        self.flushed = int(counts[JS])
        os.kill(pid, self.sig)
        self.killed_at = time.time()


def plant_stop(logs: Path) -> tuple[float, int]:
    m = re.search(r"stopping at t = ([0-9.]+) s after (\d+) ticks", (logs / "plant.log").read_text())
    assert m, (logs / "plant.log").read_text()
    return float(m.group(1)), int(m.group(2))


def test_realtime_recorder_killed_mid_run_the_graph_runs_on(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ROS_DOMAIN_ID", domain(2))
    path, logs = tmp_path / "rt", tmp_path / "rt_logs"
    kill = KillWhenRecording(path, signal.SIGKILL, after=50)
    cfg = GraphConfig(mode="realtime", bag=str(path), duration=5.0, metadata={"case": "case1_nominal"})
    code = run_graph(cfg, logs, TIMEOUT, kill)
    err = capsys.readouterr().err
    assert kill.killed_at is not None, "the run ended before the recorder had recorded"
    # Only the recording failed: the trajectory generator exited 0 and every other node cleanly.
    assert code == RECORDING_INCOMPLETE, err
    assert "RECORDER ENDED EARLY" in err and "SIGKILL" in err and "keeps running" in err
    assert f"par4 bag repair {path}" in err
    assert "RECORDING IS INCOMPLETE" in status_line(code, "realtime")
    assert "trajectory complete" in (logs / "trajectory_generator.log").read_text()
    # The plant kept ticking after the kill: its last tick is well past the last state recorded.
    stop_t, ticks = plant_stop(logs)
    recovered = [m for m in bag.recover(path) if m.topic == JS]
    assert len(recovered) >= kill.flushed > 0
    last_recorded_tick = max(m.sequence for m in recovered) - 1  # sequence 1 is tick 0
    assert ticks - last_recorded_tick > 100  # > 0.5 s of control after the recorder died
    assert stop_t > kill.killed_at
    # And what it left repairs into a bag both readers open.
    result = bag_tool.repair(path)
    assert result.repaired and bag.read_info(path).topics[JS].count == len(recovered)


def test_lockstep_recorder_ended_mid_run_stops_the_run_cleanly(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ROS_DOMAIN_ID", domain(3))
    path, logs = tmp_path / "ls", tmp_path / "ls_logs"
    kill = KillWhenRecording(path, signal.SIGTERM)
    duration = 30.0
    cfg = GraphConfig(mode="lockstep", bag=str(path), duration=duration, metadata={"case": "case1_nominal"})
    code = run_graph(cfg, logs, TIMEOUT, kill)
    err = capsys.readouterr().err
    assert kill.killed_at is not None
    assert code == RECORDING_INCOMPLETE, err
    assert "stopping the lockstep run" in err and "FAILED" in status_line(code, "lockstep")
    stop_t, _ = plant_stop(logs)
    assert stop_t < duration  # stopped, not run to the end of the 30 s circle
    assert bag.needs_repair(path) is None  # SIGTERM: the recorder closed its bag
    assert "closed by the recorder" in err


class Probe:
    """A live subscriber in the same run: states, commands and controller states with the
    message info rmw gives it (its own receive times, the writers' source times)."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("timing_probe", context=self.ctx)
        self.subs = {}
        for key in ("joint_states", "torque_command", "controller_state"):
            t = wiring.TOPICS[key]
            self.subs[t.name] = self.node.create_subscription(msg_class(t), t.name, lambda m: None,
                                                              qos_profile(t.qos), raw=True)
        self.got: dict[str, list[tuple[bytes, dict]]] = {t: [] for t in self.subs}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._take, daemon=True)
        self.thread.start()

    def _take(self) -> None:
        while not self.stop.is_set():
            for name, sub in self.subs.items():
                while True:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    self.got[name].append(taken)
            time.sleep(0.01)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=30)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def probe_figures(got, keep: dict[str, set[int]]) -> dict[str, object]:
    """The probe's own measurement (independent of par4_tools.timing), on the samples in `keep`."""
    states = sorted((i["publication_sequence_number"], i["source_timestamp"], timing.header_stamp_ns(d))
                    for d, i in got[JS] if i["publication_sequence_number"] in keep[JS])
    seq = np.array([s for s, _, _ in states])
    src = np.array([t for _, t, _ in states], np.int64)
    consecutive = np.diff(seq) == 1
    periods = np.diff(src)[consecutive] * 1e-6
    cmd = {i["publication_sequence_number"]: i["source_timestamp"] for _, i in got[CMD]
           if i["publication_sequence_number"] in keep[CMD]}
    state_src = {stamp: t for _, t, stamp in states}
    stamps = np.array(sorted(state_src))
    latency = []
    for d, i in got[CS]:
        n = i["publication_sequence_number"]
        if n not in keep[CS] or n not in cmd:
            continue
        tick_ns = int(round(float(np.asarray(bag.deserialize(d, "std_msgs/msg/Float64MultiArray").data)[0]) * 1e9))
        j = np.abs(stamps - tick_ns).argmin()
        if abs(int(stamps[j]) - tick_ns) <= 1000:
            latency.append((cmd[n] - state_src[int(stamps[j])]) * 1e-6)
    latency = np.array(latency)
    sends = np.sort(np.array(list(cmd.values()), np.int64))
    judged = no_fresh = 0
    for k in np.flatnonzero(consecutive):
        if src[k] < sends[0]:
            continue
        judged += 1
        no_fresh += not np.any((sends >= src[k]) & (sends < src[k + 1]))
    return {"periods": periods.size,
            "period_ms": (np.percentile(periods, 50), np.percentile(periods, 99), periods.max()),
            "paired": latency.size, "latency_ms": (np.percentile(latency, 50), np.percentile(latency, 99)),
            "judged": judged, "no_fresh": no_fresh}


def test_realtime_bag_timing_equals_a_live_probe(tmp_path, monkeypatch):
    """The bag's figures against a probe subscribed in the same run, over the samples both have
    (each misses some at start-up, while discovery completes).

    Tolerance: none beyond float rounding (rtol 1e-9). Both sides measure from the same source
    timestamps, which the writer stamps once per sample and rmw hands identically to every reader;
    so any difference is an error of the recorder (a time not kept, a sample misattributed) or of
    the report (pairing, definitions), not measurement noise. Receive times, which do differ
    between two readers, enter neither side's figures."""
    monkeypatch.setenv("ROS_DOMAIN_ID", domain(4))
    probe = Probe()
    try:
        path = tmp_path / "rt"
        code = run_graph(GraphConfig(mode="realtime", bag=str(path), duration=4.0), tmp_path / "logs", TIMEOUT)
    finally:
        probe.close()
    assert code == 0
    msgs = list(bag.iter_raw(path, [JS, CMD, CS]))
    custom = bag.read_info(path).custom_data
    seen = {t: {i["publication_sequence_number"] for _, i in probe.got[t]} for t in (JS, CMD, CS)}
    keep = {t: {m.sequence for m in msgs if m.topic == t} & seen[t] for t in (JS, CMD, CS)}
    assert min(len(keep[t]) for t in keep) > 100  # over half a second of the loop in common
    common = [m for m in msgs if m.sequence in keep[m.topic]]
    from_bag = timing.analyse(common, custom)
    live = probe_figures(probe.got, keep)
    assert from_bag.applies
    assert (from_bag.periods, from_bag.paired, from_bag.judged, from_bag.no_fresh) == (
        live["periods"], live["paired"], live["judged"], live["no_fresh"])
    np.testing.assert_allclose(from_bag.period_ms, live["period_ms"], rtol=1e-9)
    np.testing.assert_allclose(from_bag.latency_ms, live["latency_ms"], rtol=1e-9)
    # Every recorded message was received after it was sent (log = receive, publish = send).
    assert all(m.log_time_ns >= m.publish_time_ns > 0 for m in msgs)
