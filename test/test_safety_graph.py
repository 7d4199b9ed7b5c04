"""The whole graph in real time, attacked: a real-time start, a 0.5 s controller stall (SIGSTOP),
an operator's re-enable, and a killed controller. Judged from the run's own bag.

What must hold (issue 8): the start has no kick and no fall (the brakes hold until the controller
is active with a plan, then it ramps into the path); a stall turns torque off within 3 periods
(watchdog) and, once re-enabled, the controller answers the present without a burst (largest
applied |tau| within 1.2x the steady-state peak); a killed controller leaves torque off within 3
periods, and the plant lives.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
import rclpy

from par4_msgs_py.wiring import TOPICS
from par4_sim import offline
from par4_tools.bag import read_all
from par4_tools.enable import request
from par4_tools.graph import REALTIME_START_DELAY, GraphConfig, build
from par4_tools.launch import start, stop

DURATION = 6.0  # s of the circle
WAIT = 60.0


def stamp(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


@pytest.fixture(scope="module")
def attacked_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("safety")
    cfg = GraphConfig(controller="spd_tde", mode="realtime", bag=str(base / "bag"), duration=DURATION)
    procs = [start(spec, base, dict(os.environ, PYTHONUNBUFFERED="1")) for spec in build(cfg)]
    by_name = {p.spec.executable: p for p in procs}
    rclpy.init()
    try:
        ctrl = by_name["controller"].popen
        log = base / "trajectory_generator.log"
        deadline = time.monotonic() + WAIT
        while "reference published" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(REALTIME_START_DELAY + 2.0)  # 2 s into the path
        ctrl.send_signal(signal.SIGSTOP)
        time.sleep(0.5)
        ctrl.send_signal(signal.SIGCONT)
        time.sleep(0.3)
        operator = rclpy.create_node("safety_operator")
        ok, why = request(operator, True)  # what `par4 enable on` does
        operator.destroy_node()
        assert ok, f"the operator's re-enable was refused: {why}"
        time.sleep(1.5)
        ctrl.kill()  # SIGKILL: no goodbye from the controller
        time.sleep(0.5)
        plant_alive = by_name["plant"].popen.poll() is None
    finally:
        rclpy.try_shutdown()
        for p in sorted(procs, key=lambda p: p.spec.executable == "recorder"):
            stop(p)
    return read_all(base / "bag"), plant_alive, (base / "plant.log").read_text()


def effort_trace(bag) -> tuple[np.ndarray, np.ndarray]:
    js = bag[TOPICS["joint_states"].name]
    return np.array([stamp(m) for m in js]), np.array([m.effort for m in js])


def test_realtime_start_holds_then_ramps_in_without_a_kick(attacked_run):
    bag, _, _ = attacked_run
    t, effort = effort_trace(bag)
    q = np.array([m.position for m in bag[TOPICS["joint_states"].name]])
    first_torque = int(np.flatnonzero(np.abs(effort).max(axis=1) > 0)[0])
    # Held by the brakes until enabled: not a count of motion before the release (the last few
    # periods before the first torque may be the release itself, with the estimator's first zero).
    assert first_torque > 50
    assert np.ptp(q[:first_torque - 3], axis=0).max() < 1e-9
    assert np.ptp(q[:first_torque + 1], axis=0).max() < 1e-3  # no fall at the release: < 0.06 deg
    # The start, enable to half a second into the path, within 1.2x the steady-state peak of the same
    # path and law (lockstep, from a second in): the path is ramped into, where lockstep starts with the
    # velocity step of eq. 38 (1.35x); before, a wound-up TDE gave 66-95 N·m here. On a loaded machine
    # the enable may come after the planned start: the plan waits for the drives, so the path starts
    # at the enable.
    path_start = max(stamp(bag[TOPICS["reference"].name][0]), t[first_torque])
    window = (t >= t[first_torque]) & (t <= path_start + 0.5)
    sim = offline.run("spd_tde", None, duration=DURATION)
    steady = np.abs(sim.tau[sim.t > 1.0]).max()
    assert np.abs(effort[window]).max() <= 1.2 * steady


def test_stall_trips_the_watchdog_and_reenable_answers_the_present_without_a_burst(attacked_run):
    bag, _, log = attacked_run
    t, effort = effort_trace(bag)
    enabled = [m.data for m in bag[TOPICS["drive_enabled"].name]]
    # start, auto_enable, watchdog in the stall, the operator's re-enable, watchdog after the kill
    assert enabled[:5] == [False, True, False, True, False], enabled
    assert "watchdog" in log
    on = np.abs(effort).max(axis=1) > 0
    # The stall: the last command before the gap is applied for at most 3 periods after it.
    states = bag[TOPICS["controller_state"].name]
    ticks = np.array([m.data[0] for m in states])
    gap = int(np.argmax(np.diff(ticks) > 0.1))  # the controller's last tick before the stall
    last_answered = ticks[gap]
    after = on[t > last_answered + 1e-6]
    held = int(np.argmin(after))
    assert held <= 3 and not after[held:held + 50].any()
    # The steady-state peak of this path and law: the same run in lockstep, from a second into the
    # path on (this run's own undisturbed stretch is too short to be a fair sample of it).
    sim = offline.run("spd_tde", None, duration=DURATION)
    steady = np.abs(sim.tau[sim.t > 1.0]).max()
    # After the operator's re-enable: no burst through a backlog, no wound-up estimator.
    resumed = ticks[gap + 1]
    assert np.abs(effort[t > resumed]).max() <= 1.2 * steady


def test_a_killed_controller_leaves_torque_off_and_the_plant_alive(attacked_run):
    bag, plant_alive, log = attacked_run
    assert plant_alive
    t, effort = effort_trace(bag)
    states, commands = bag[TOPICS["controller_state"].name], bag[TOPICS["torque_command"].name]
    last_tick = states[-1].data[0]
    # Each tick publishes its command, then its state: a SIGKILL between the two leaves a last
    # command without its state in the bag, and that command answered the state after last_tick.
    unstated = len(commands) - len(states)
    assert unstated in (0, 1), (len(commands), len(states))
    after = (np.abs(effort[t > last_tick + 1e-6]).max(axis=1) > 0)[unstated:]
    assert after.size > 20 and int(np.argmin(after)) <= 3 and not after[3:].any(), (
        f"torque on for {int(np.argmin(after))} states after the last command's own ({unstated} command(s) "
        f"without a state); {after[:8].tolist()}")
    assert log.count("watchdog") >= 2


def test_a_real_time_bag_holds_tick_0_and_every_state(attacked_run):
    """The plant's tick 0 waits for its subscribers (the recorder among them) in real time too, and
    the recorder ends last: the bag has one state per plant tick, from the first."""
    import re

    bag, _, log = attacked_run
    ticks = int(re.search(r"after (\d+) ticks", log).group(1))
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in bag[TOPICS["joint_states"].name]]
    gaps = [(round(a, 3), round(b, 3)) for a, b in zip(stamps, stamps[1:], strict=False) if b - a > 0.0075]
    assert len(stamps) == ticks + 1, f"{len(stamps)} states, first {stamps[:1]}, last {stamps[-1:]}, gaps {gaps[:5]}"
    assert len(bag[TOPICS["platform_pose"].name]) == ticks + 1


def test_real_time_pins_the_bridge_and_the_controller_to_cpus_of_their_own(attacked_run):
    """The default real-time layout (config/par4.yaml): the bridge's threads on CPU 0 and the
    controller's on CPU 1, as each node's /diagnostics in the bag says."""
    from par4_msgs_py.wiring import DIAGNOSTIC_NAMES

    if not {0, 1} <= os.sched_getaffinity(0):
        pytest.skip("CPUs 0 and 1 are not both this machine's to use: the nodes fall back to any CPU")
    bag, _, _ = attacked_run
    last: dict[str, str] = {}
    for array in bag[TOPICS["diagnostics"].name]:
        for status in array.status:
            for kv in status.values:
                if kv.key == "scheduling":
                    last[status.name] = kv.value
    assert last[DIAGNOSTIC_NAMES["plant"]].endswith(", CPU 0"), last
    assert last[DIAGNOSTIC_NAMES["controller"]].endswith(", CPU 1"), last
