"""The report's real-time timing from a synthetic bag whose send times are known exactly: the
figures equal the ones computed here by hand; lockstep and older bags say why they have none."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from par4_msgs_py import wiring
from par4_tools import bag, report, timing
from par4_tools.recorder_node import TIME_SEMANTICS

T0 = 1_800_000_000 * 10**9  # ns, an epoch-like start
P = 5_000_000  # ns, the period
N = 400  # plant states
DROPPED_STATE = 150  # a state the bag lacks (sequence gap): its two periods are not measured
NO_COMMAND = {40, 41, 300}  # states the controller never answered: no command in their period
LATE = 200  # answered 7 ms late: its own period has no command, the next one has two
TIMER_TICKS = 3  # commands of the controller's own timer (no state): paired with nothing


def types():
    return bag.typestore().types


def joint_state(stamp_ns: int):
    T = types()
    return T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=""),
        name=list(wiring.JOINT_NAMES), position=np.zeros(4), velocity=np.zeros(4), effort=np.zeros(4))


def f64(values: np.ndarray):
    T = types()
    return T["std_msgs/msg/Float64MultiArray"](
        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.asarray(values, float).ravel())


def diagnostics(trips: int, late: int):
    T = types()
    st = T["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0, name="par4/plant", message="", hardware_id="par4_sim",
        values=[T["diagnostic_msgs/msg/KeyValue"](key="watchdog_trips", value=str(trips)),
                T["diagnostic_msgs/msg/KeyValue"](key="late_commands", value=str(late))])
    return T["diagnostic_msgs/msg/DiagnosticArray"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
        status=[st])


def expected_figures():
    """The known timeline: state k sent at T0 + k P + jitter_k, answered after latency_k."""
    rng = np.random.default_rng(3)
    jitter = rng.integers(-300_000, 300_000, N)
    sent = T0 + np.arange(N) * P + jitter
    latency = rng.integers(200_000, 2_000_000, N)
    latency[LATE] = 7_000_000
    answered = [k for k in range(N) if k not in NO_COMMAND and k != DROPPED_STATE]
    return sent, latency, answered


def write_realtime_bag(path: Path, custom: dict[str, str]) -> Path:
    """States, commands and controller states with the known send times (publish times) and
    sequence numbers; log times 150 us after sending (the recorder's receive)."""
    sent, latency, answered = expected_figures()
    js, cmd, cs, diag = (wiring.TOPICS[k].name for k in ("joint_states", "torque_command", "controller_state",
                                                          "diagnostics"))
    events = []  # (send time, topic, CDR, sequence)
    for k in range(N):
        if k != DROPPED_STATE:
            state = joint_state(int(sent[k]) - 40_000)  # header stamped just before the send
            events.append((int(sent[k]), js, bag.serialize(state, wiring.TOPICS["joint_states"].type), k + 1))
    ticks = sorted([(int(sent[k] + latency[k]), k) for k in answered]
                   + [(int(T0 + (N + 5 + i) * P), -1) for i in range(TIMER_TICKS)])
    for seq, (when, k) in enumerate(ticks, 1):
        rows = np.zeros(wiring.CONTROLLER_STATE_LAYOUT.shape)
        # Row "stamp": the answered state's header stamp, or the timer's own time.
        rows[0] = [(int(sent[k]) - 40_000) * 1e-9 if k >= 0 else when * 1e-9, seq - 1, 2.0, 0.0]
        events.append((when, cmd, bag.serialize(f64(np.zeros(4)), wiring.TOPICS["torque_command"].type), seq))
        events.append((when + 20_000, cs, bag.serialize(f64(rows), wiring.TOPICS["controller_state"].type), seq))
    events.append((int(sent[-1]), diag, bag.serialize(diagnostics(2, 17), wiring.TOPICS["diagnostics"].type), 1))
    with bag.BagWriter(path, {"mode": "realtime", **custom}, chunk_bytes=16 * 1024) as w:
        for key in ("joint_states", "torque_command", "controller_state", "diagnostics"):
            w.add_topic(wiring.TOPICS[key].name, wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        for when, topic, data, sequence in sorted(events, key=lambda e: e[0]):
            w.write(topic, when + 150_000, data, publish_time_ns=when, sequence=sequence)
    return path


@pytest.fixture
def rt_bag(tmp_path) -> Path:
    return write_realtime_bag(tmp_path / "rt", TIME_SEMANTICS["realtime"])


def test_timing_from_send_times_equals_the_known_timeline(rt_bag, tmp_path):
    sent, latency, answered = expected_figures()
    t = timing.analyse(bag.iter_raw(rt_bag), bag.read_info(rt_bag).custom_data)
    assert t.applies
    # Periods between consecutive states, not across the dropped one.
    ok = [k for k in range(N - 1) if DROPPED_STATE not in (k, k + 1)]
    periods = (sent[1:] - sent[:-1])[ok] * 1e-6
    assert t.periods == len(ok)
    np.testing.assert_allclose(t.period_ms, [np.percentile(periods, 50), np.percentile(periods, 99),
                                             periods.max()], rtol=1e-12)
    lat = latency[answered] * 1e-6
    assert t.paired == len(answered) and t.unanswered == TIMER_TICKS
    np.testing.assert_allclose(t.latency_ms, [np.percentile(lat, 50), np.percentile(lat, 99)], rtol=1e-12)
    # No fresh command: the unanswered periods (40, 41, 300) and LATE's own; judged from the first
    # command on, over measured periods.
    cmd_sent = np.sort(sent[answered] + latency[answered])
    judged = [k for k in ok if sent[k] >= cmd_sent[0]]
    no_fresh = [k for k in judged if not np.any((cmd_sent >= sent[k]) & (cmd_sent < sent[k + 1]))]
    assert sorted(no_fresh) == sorted({40, 41, 300, LATE})
    assert (t.judged, t.no_fresh) == (len(judged), 4)
    assert t.no_fresh_per_10k == pytest.approx(4e4 / len(judged))
    assert (t.watchdog_trips, t.plant_late_commands) == (2, 17)
    assert t.missing[timing.JS] == 1 and t.missing[timing.CMD] == 0
    np.testing.assert_allclose(t.receive_delay_ms, [0.15, 0.15])

    out = tmp_path / "report"
    assert report.main([str(rt_bag), "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "## Real-time loop timing" in text
    row = next(line for line in text.splitlines() if line.startswith(f"| `{rt_bag.name}` |"))
    assert f"| {len(ok)} |" in row and f"({t.no_fresh} of {t.judged})" in row and "| 2 |" in row
    figure = out / "figures" / f"{rt_bag.name}_timing.png"
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{figure.name}" in text


def test_lockstep_and_older_bags_say_why_there_is_no_timing(tmp_path):
    sim = write_realtime_bag(tmp_path / "sim", TIME_SEMANTICS["sim"])
    lock = timing.analyse(bag.iter_raw(sim), bag.read_info(sim).custom_data)
    assert not lock.applies and "sim time" in lock.reason
    old = write_realtime_bag(tmp_path / "old", {"par4.log_time": "system_time"})
    lacking = timing.analyse(bag.iter_raw(old), bag.read_info(old).custom_data)
    assert not lacking.applies and "no send times" in lacking.reason
    out = tmp_path / "report"
    assert report.main([str(sim), "--out", str(out)]) == 0
    assert "does not apply: lockstep run" in (out / "report.md").read_text()
