"""The plant node: watchdog, command validation, single commanding source, lockstep stepping."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nodeproc import start_node, stop_node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from par4_control.config import drive_resolution
from par4_msgs_py.convert import msg_class, pack, qos_profile
from par4_msgs_py.wiring import COMMAND_LAYOUT, FAULT_LAYOUT, SERVICES, TOPICS

REPO = Path(__file__).resolve().parent.parent
WAIT = 30.0  # s: generous bound for discovery and start-up, never a timing assertion
CODE = drive_resolution()  # N·m per DAC code


def start_plant(env, *params: str) -> subprocess.Popen:
    return start_node("par4_sim.nodes.plant_node", env, *params)


class Probe:
    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("plant_probe")
        self.states: list[JointState] = []
        self.diags: list[DiagnosticArray] = []
        self.clocks: list[float] = []
        t = TOPICS
        self.node.create_subscription(JointState, t["joint_states"].name, self.on_state,
                                      qos_profile(t["joint_states"].qos))
        self.node.create_subscription(DiagnosticArray, t["diagnostics"].name, self.diags.append, 10)
        self.node.create_subscription(
            Clock, t["clock"].name, lambda m: self.clocks.append(m.clock.sec + m.clock.nanosec * 1e-9),
            qos_profile(t["clock"].qos))
        self.cmd = self.node.create_publisher(msg_class(t["torque_command"]), t["torque_command"].name,
                                              qos_profile(t["torque_command"].qos))
        self.fault = self.node.create_publisher(msg_class(t["fault_state"]), t["fault_state"].name,
                                                qos_profile(t["fault_state"].qos))
        self.enable_client = self.node.create_client(SetBool, SERVICES["enable"].name)
        self.answer: list[float] | None = None  # when set, every state is answered with this command
        self.answered = 0
        self.skip = 0  # states left to leave unanswered (a commander silent for that many periods)
        self.cycle = 0.0  # N·m: when set, the n-th answer is answer + (n mod 4 - 1.5) x cycle
        self.die_on_effort = False  # when set, the commander dies at the first state with effort

    def on_state(self, msg: JointState) -> None:
        self.states.append(msg)
        if self.die_on_effort and np.any(np.abs(msg.effort) > 0):
            self.answer, self.die_on_effort = None, False
        if self.skip > 0:
            self.skip -= 1
            return
        if self.answer is not None:
            offset = (self.answered % 4 - 1.5) * self.cycle
            self.cmd.publish(pack(COMMAND_LAYOUT, np.asarray(self.answer) + offset))
            self.answered += 1

    def enable(self, on: bool = True, tries: int = 10) -> SetBool.Response:
        """Like an operator: ask again when the bridge refused for want of a fresh command (this
        probe answers from plain Python on a shared machine and may miss a period)."""
        return self.ask(self.enable_client, lambda: SetBool.Request(data=on), tries)

    def ask(self, client, request, tries: int = 10):
        """Call until answered other than 'no valid command in the last period' (at most `tries`)."""
        assert client.wait_for_service(timeout_sec=WAIT)
        for _ in range(tries):
            future = client.call_async(request())
            assert self.spin_until(future.done)
            res = future.result()
            if res.success or "last period" not in res.message:
                return res
            self.spin_until(lambda: False, limit=0.1)
        return res

    def spin_until(self, cond, limit: float = WAIT) -> bool:
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.02)
            if cond():
                return True
        return False

    def plant_diag(self) -> dict[str, str]:
        for arr in reversed(self.diags):
            for st in arr.status:
                if st.name == "par4/plant":
                    return {kv.key: kv.value for kv in st.values} | {"message": st.message}
        return {}

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture
def probe():
    p = Probe()
    yield p
    p.close()


def test_realtime_plant_without_controller_keeps_torque_off_and_streams(probe, ros_env):
    proc = start_plant(ros_env, "clock_mode:=realtime")
    try:
        assert probe.spin_until(lambda: len(probe.states) >= 200), "no joint state stream"
        assert probe.spin_until(lambda: probe.plant_diag().get("watchdog") == "torque off")
        assert all(np.allclose(m.effort, 0.0) for m in probe.states)
        assert list(probe.states[-1].name) == ["joint_1", "joint_2", "joint_3", "joint_4"]
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in probe.states[-100:]]
        assert np.all(np.diff(stamps) > 0)
        # Bad commands: wrong length and NaN are rejected and counted; torque stays off.
        bad = pack(COMMAND_LAYOUT, [1.0, 2.0, 3.0, 4.0])
        bad.data = [1.0, 2.0]
        probe.cmd.publish(bad)
        nan = pack(COMMAND_LAYOUT, [float("nan"), 0.0, 0.0, 0.0])
        probe.cmd.publish(nan)
        assert probe.spin_until(lambda: int(probe.plant_diag().get("rejected", 0)) >= 2)
        assert all(np.all(np.isfinite(m.position)) for m in probe.states)
    finally:
        stop_node(proc)


def test_lockstep_advances_only_on_commands_and_refuses_a_second_publisher(probe, ros_env):
    proc = start_plant(ros_env, "wait_for_subscribers:=[1, 0]")
    try:
        probe.fault.publish(pack(FAULT_LAYOUT, [0.0, 1, 1, 1, 1] + [0.0] * 5 + [1.0, 1.0, 0.0, 0.0, 0.0]))
        assert probe.spin_until(lambda: len(probe.states) == 1)
        assert not probe.spin_until(lambda: len(probe.states) > 1, limit=1.0)  # waits for the command
        for k in range(5):
            probe.cmd.publish(pack(COMMAND_LAYOUT, [0.5, 0.5, 0.5, 0.5]))
            assert probe.spin_until(lambda k=k: len(probe.states) == k + 2 and len(probe.clocks) == k + 2)
        assert probe.clocks[-5:] == pytest.approx([0.005, 0.010, 0.015, 0.020, 0.025])  # one period a command
        assert np.allclose(probe.states[-1].effort, 0.5, atol=0.05)  # applied, to the DAC step (0.046 N·m)
        # A second publisher that never sends takes nothing away from the one that does.
        silent = probe.node.create_publisher(msg_class(TOPICS["torque_command"]), TOPICS["torque_command"].name,
                                             qos_profile(TOPICS["torque_command"].qos))
        assert probe.spin_until(lambda: probe.plant_diag().get("command_publishers", "").count("plant_probe") == 2)
        n = len(probe.states)
        probe.cmd.publish(pack(COMMAND_LAYOUT, [0.5, 0.5, 0.5, 0.5]))
        assert probe.spin_until(lambda: len(probe.states) == n + 1)
        assert np.allclose(probe.states[-1].effort, 0.5, atol=0.05)
        # The second one sends: refused from its first message on (torque off, time still advances).
        n = len(probe.states)
        silent.publish(pack(COMMAND_LAYOUT, [5.0, 5.0, 5.0, 5.0]))
        assert probe.spin_until(lambda: len(probe.states) == n + 1)
        assert np.allclose(probe.states[-1].effort, 0.0)
        probe.cmd.publish(pack(COMMAND_LAYOUT, [0.5, 0.5, 0.5, 0.5]))
        assert probe.spin_until(lambda: len(probe.states) == n + 2)
        assert np.allclose(probe.states[-1].effort, 0.0)
        assert probe.spin_until(lambda: int(probe.plant_diag().get("refused_source", 0)) >= 1)
        assert int(probe.plant_diag()["source_conflicts"]) >= 1
        probe.node.destroy_publisher(silent)
    finally:
        stop_node(proc)


def set_watchdog(probe: Probe, periods: int) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    client = probe.node.create_client(SetParameters, "/plant/set_parameters")
    assert client.wait_for_service(timeout_sec=WAIT)
    value = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=periods)
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name="watchdog_periods", value=value)]))
    assert probe.spin_until(future.done) and future.result().results[0].successful
    probe.node.destroy_client(client)


def holding() -> list[float]:
    """A command that keeps the platform at the plant's start pose (gravity there): a responder
    that answers with it lets the platform stay put, whatever the order and pace of the tests."""
    from par4_sim.plant import Plant

    plant = Plant.from_config()
    plant.reset()
    return plant.holding_torque().tolist()


def last_command_periods(states: list[JointState]) -> int:
    """Periods in which the commander's last command drove the joints: the final run of equal
    non-zero efforts before torque off. The probe answers with values CYCLE apart (see Probe.cycle)
    so two commands in a row never look alike, however late the probe itself was."""
    eff = [np.asarray(m.effort) for m in states]
    end = max(i for i, e in enumerate(eff) if np.any(e != 0.0))
    assert all(np.all(e == 0.0) for e in eff[end + 1:]), "torque came back"
    start = end
    while start > 0 and np.array_equal(eff[start - 1], eff[end]):
        start -= 1
    return end - start + 1


def diag_int(probe: Probe, key: str) -> int:
    return int(probe.plant_diag().get(key, 0))


def test_realtime_bridge_holds_until_enabled_then_watchdog_trips_within_three_periods(probe, ros_env):
    # This probe answers states from plain Python on a shared machine: a patient watchdog while it
    # works, the default 3 periods for the moment it dies.
    proc = start_plant(ros_env, "clock_mode:=realtime", "watchdog_periods:=20")
    try:
        assert probe.spin_until(lambda: len(probe.states) >= 100)
        # Not enabled: the brakes hold the platform where it started (no fall), torque off.
        first = np.array(probe.states[0].position)
        assert all(np.allclose(m.position, first, atol=1e-4) for m in probe.states)
        assert all(np.allclose(m.effort, 0.0) for m in probe.states)
        refused = probe.enable(tries=1)
        assert not refused.success and "no valid command" in refused.message  # no command stream yet
        probe.answer = [0.3, 0.3, 0.3, 0.3]
        assert probe.spin_until(lambda: probe.answered >= 20)
        assert probe.enable().success
        assert probe.spin_until(lambda: np.allclose(probe.states[-1].effort, 0.3, atol=0.05))
        assert probe.spin_until(lambda: probe.plant_diag().get("brakes") == "released")
        set_watchdog(probe, 3)
        # The commanding side dies: torque off within 3 periods of the last command's period.
        probe.cycle = 2 * CODE  # from here two answers in a row differ by 2 DAC codes
        k = probe.answered
        assert probe.spin_until(lambda: probe.answered >= k + 8)
        probe.answer = None
        n = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= n + 20)
        held = last_command_periods(probe.states)
        assert 3 <= held <= 4, held  # its own period and 2 more; 1 more only after the bridge froze
        assert probe.spin_until(lambda: probe.plant_diag().get("enabled") == "false")
        assert "watchdog" in probe.plant_diag()["disable_reason"] and diag_int(probe, "watchdog_trips") == 1
        # Latched: commands again do not re-enable by themselves.
        probe.answer = [0.3, 0.3, 0.3, 0.3]
        n = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= n + 20)
        assert all(np.allclose(m.effort, 0.0) for m in probe.states[n:])
        assert probe.enable().success
        assert probe.spin_until(lambda: np.allclose(probe.states[-1].effort, 0.3, atol=0.05))
    finally:
        out = stop_node(proc)
    assert "torque off, brakes on: node stopping (signal SIGINT)" in out
    assert proc.returncode == 0


def test_estop_bad_layouts_saturation_and_soft_limits(probe, ros_env):
    proc = start_plant(ros_env, "clock_mode:=realtime", "watchdog_periods:=20")  # see above
    try:
        hold = holding()
        probe.answer = hold
        assert probe.spin_until(lambda: probe.answered >= 20)
        assert probe.enable().success
        assert probe.spin_until(lambda: np.allclose(probe.states[-1].effort, hold, atol=0.05))
        # E-stop, the way an operator gives it (`par4 enable off`): torque off at once and latched
        # while commands keep coming.
        estop = subprocess.Popen([sys.executable, "-m", "par4_tools.cli", "enable", "off"], env=ros_env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert probe.spin_until(lambda: estop.poll() is not None, limit=60)  # keep answering meanwhile
        assert estop.returncode == 0, estop.stdout.read()
        n = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= n + 20)
        assert all(np.allclose(m.effort, 0.0) for m in probe.states[n + 2:])
        assert probe.spin_until(lambda: "e-stop" in probe.plant_diag().get("disable_reason", ""))
        assert probe.enable().success
        # A layout that contradicts [joint 4] is refused, however long its data.
        bad = pack(COMMAND_LAYOUT, [0.1, 0.1, 0.1, 0.1])
        bad.layout.dim[0].label = "signal"
        probe.cmd.publish(bad)
        offset = pack(COMMAND_LAYOUT, [0.1, 0.1, 0.1, 0.1])
        offset.layout.data_offset = 2
        probe.cmd.publish(offset)
        # Bytes that are no Float64MultiArray at all (the bridge takes its commands raw): refused
        # and counted as well, and the node lives.
        probe.cmd.publish(b"\x00\x01\x00\x00\x07")
        probe.cmd.publish(b"\x00\x01\x00\x00" + b"\xff" * 40)
        assert probe.spin_until(lambda: diag_int(probe, "rejected") >= 4)
        # A huge command is clipped at the drive's range, and counted.
        probe.answer = [1e6, 0.0, 0.0, 0.0]
        assert probe.spin_until(lambda: diag_int(probe, "saturated_ticks") >= 1), probe.plant_diag()  # until the limit
        assert float(probe.plant_diag()["saturation_s"].split(",")[0].split("=")[1]) > 0
        # ... and drives joint 1 towards its soft limit: disabled before it crosses (the brakes hold
        # it short of the limit, well short of the end stop), and the node lives.
        assert probe.spin_until(lambda: "soft limit" in probe.plant_diag().get("disable_reason", "")), \
            probe.plant_diag()
        n = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= n + 40)
        q1 = [m.position[0] for m in probe.states[n:]]
        assert max(q1) <= 0.7854 and np.ptp(q1) < 1e-4  # held inside the soft limit
        assert proc.poll() is None
        # Re-enabled with the same command: stopped again before the limit, every time.
        trips = diag_int(probe, "soft_limit_trips")
        assert probe.enable().success
        assert probe.spin_until(lambda: diag_int(probe, "soft_limit_trips") > trips)
        assert max(m.position[0] for m in probe.states[n:]) <= 0.7854 + 0.011
    finally:
        out = stop_node(proc, 15)
    assert "torque off, brakes on: node stopping (signal SIGTERM)" in out


def _start(probe: Probe, tries: int = 10):
    """The controller's first enable (/par4/start, std_srvs/Trigger), asked again like it does when
    the stream was not live yet."""
    return probe.ask(probe.node.create_client(Trigger, SERVICES["start"].name), Trigger.Request, tries)


def test_the_controllers_start_never_undoes_an_estop_or_a_trip(probe, ros_env):
    """An operator's e-stop given before the first enable stays latched against the controller's
    automatic start (/par4/start), however often it asks; only the operator's enable releases it.
    The start grants the first enable of a fresh bridge, and never one after a trip."""
    proc = start_plant(ros_env, "clock_mode:=realtime", "watchdog_periods:=20")  # see above
    try:
        probe.answer = holding()
        assert probe.spin_until(lambda: probe.answered >= 20)
        assert probe.enable(False).success  # the operator's e-stop, before anything was enabled
        for _ in range(3):
            res = _start(probe)
            assert not res.success and res.message.startswith("latched") and "e-stop" in res.message, res.message
        n = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= n + 20)
        assert all(np.allclose(m.effort, 0.0) for m in probe.states[n:])  # still torque off
        assert probe.spin_until(lambda: probe.plant_diag().get("enabled") == "false")
        assert probe.enable().success  # the operator's release
        assert probe.spin_until(lambda: np.allclose(probe.states[-1].effort, probe.answer, atol=0.05))
        assert _start(probe).message == "already enabled"
        # A trip after the first enable: latched against the start too.
        probe.answer = None
        assert probe.spin_until(lambda: "watchdog" in probe.plant_diag().get("disable_reason", ""))
        probe.answer = holding()
        assert probe.spin_until(lambda: probe.answered >= 20)
        res = _start(probe)
        assert not res.success and res.message.startswith("latched") and "watchdog" in res.message, res.message
    finally:
        stop_node(proc)


def test_the_controllers_start_grants_a_fresh_bridges_first_enable(probe, ros_env):
    proc = start_plant(ros_env, "clock_mode:=realtime", "watchdog_periods:=20")
    try:
        probe.answer = holding()
        assert probe.spin_until(lambda: probe.answered >= 20)
        res = _start(probe)
        assert res.success, res.message
        assert probe.spin_until(lambda: probe.plant_diag().get("enabled") == "true")
    finally:
        stop_node(proc)


def test_a_changed_watchdog_is_honoured(probe, ros_env):
    proc = start_plant(ros_env, "clock_mode:=realtime")
    try:
        set_watchdog(probe, 8)
        probe.answer = [0.3, 0.3, 0.3, 0.3]
        assert probe.spin_until(lambda: probe.answered >= 20)
        assert probe.enable().success
        assert probe.spin_until(lambda: np.allclose(probe.states[-1].effort, 0.3, atol=0.05))
        probe.cycle = 2 * CODE  # from here two answers in a row differ by 2 DAC codes
        k = probe.answered
        assert probe.spin_until(lambda: probe.answered >= k + 8)
        probe.answer = None
        n = len(probe.states)
        assert probe.spin_until(lambda: len(probe.states) >= n + 30)
        held = last_command_periods(probe.states)
        assert 8 <= held <= 9, held  # 8 periods now, not the default 3
        assert probe.plant_diag().get("watchdog_periods") == "8" or probe.spin_until(
            lambda: probe.plant_diag().get("watchdog_periods") == "8")
    finally:
        stop_node(proc)


@contextmanager
def fifo_scheduling(priority: int = 50) -> Iterator[None]:
    """This process's threads on SCHED_FIFO for a while (root here; skipped where refused), and no
    garbage collection meanwhile: this test process is the commander, and late in the suite a full
    collection of its heap takes longer than a period (29 ms with the suite's imports alone): one at
    the wrong moment makes it miss the one answer the watchdog test allows it (the likeliest cause
    of that test's one trip in five full suites on 2026-12-22; alone it passed 5 of 5)."""
    tids = [int(t) for t in os.listdir("/proc/self/task")]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        pytest.skip(f"SCHED_FIFO refused ({exc}): a plain-Python commander is too often late")
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        for tid in tids:
            with suppress(OSError):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))


def test_the_watchdog_counts_whole_periods_without_a_command(probe, ros_env):
    """watchdog_periods = N: a commander silent for N - 1 periods in a row keeps the drives on (the
    bridge once tripped there, one period early: the period still waiting for its answer counted);
    silent for N, torque goes off."""
    n_wd = 6
    proc = start_plant(ros_env, "clock_mode:=realtime", f"watchdog_periods:={n_wd}")
    try:
        with fifo_scheduling():  # this probe is the commander: keep it from being late itself
            probe.answer = holding()  # holds the platform still (no soft limit in reach)
            assert probe.spin_until(lambda: probe.answered >= 20)
            assert probe.enable().success
            assert probe.spin_until(lambda: np.allclose(probe.states[-1].effort, probe.answer, atol=0.05))
            n = len(probe.states)  # past the release's handover (its effort is the holding torque too)
            assert probe.spin_until(lambda n=n: len(probe.states) >= n + 20)
            for _ in range(3):
                probe.skip = n_wd - 1
                n = len(probe.states)
                assert probe.spin_until(lambda n=n: len(probe.states) >= n + n_wd + 10)
                d = len(probe.diags)
                assert probe.spin_until(lambda d=d: len(probe.diags) > d)  # a report from after the gap
                assert probe.plant_diag()["enabled"] == "true", probe.plant_diag()
                assert diag_int(probe, "watchdog_trips") == 0
            probe.skip = n_wd
            assert probe.spin_until(lambda: probe.plant_diag().get("enabled") == "false")
            assert "watchdog" in probe.plant_diag()["disable_reason"] and diag_int(probe, "watchdog_trips") == 1
    finally:
        stop_node(proc)


def test_a_commander_that_dies_in_the_release_handover_leaves_torque_off(probe, ros_env):
    """At a release the servos hold the platform (effort = holding torque) until a command answers
    such a state. A commander that dies right there (SIGSTOP, a crash) is a dead commander like any
    other: the watchdog ends the hold within its periods, brakes on, and the platform never moved."""
    n_wd = 6
    proc = start_plant(ros_env, "clock_mode:=realtime", f"watchdog_periods:={n_wd}")
    try:
        with fifo_scheduling():
            probe.answer = holding()
            assert probe.spin_until(lambda: probe.answered >= 20)
            n = len(probe.states)
            probe.die_on_effort = True  # no answer to the first held state, nor to any after it
            assert probe.enable().success
            assert probe.spin_until(lambda: probe.plant_diag().get("enabled") == "false")
            assert "watchdog" in probe.plant_diag()["disable_reason"] and diag_int(probe, "watchdog_trips") == 1
            k = len(probe.states)
            assert probe.spin_until(lambda: len(probe.states) >= k + 20)
    finally:
        stop_node(proc)
    after = probe.states[n:]
    held = [m for m in after if np.any(np.abs(m.effort) > 0)]
    assert 1 <= len(held) <= n_wd + 1, len(held)  # the hold, ended by the watchdog
    assert all(np.allclose(m.effort, 0.0) for m in after[-20:])  # torque off, latched
    start = np.array(probe.states[0].position)
    assert all(np.allclose(m.position, start, atol=1e-4) for m in after)  # held, then braked: no fall


COMMANDER = """
import sys, time, rclpy
from par4_msgs_py.convert import msg_class, pack, qos_profile
from par4_msgs_py.wiring import COMMAND_LAYOUT, TOPICS
rclpy.init()
node = rclpy.create_node("doomed_commander")
t = TOPICS["torque_command"]
pub = node.create_publisher(msg_class(t), t.name, qos_profile(t.qos))
value = [float(v) for v in sys.argv[1:5]]
print("sending", flush=True)
while True:
    pub.publish(pack(COMMAND_LAYOUT, value))
    time.sleep(0.005)
"""


def test_a_commander_restarted_after_a_sigkill_is_obeyed_while_the_dead_one_is_still_listed(probe, ros_env):
    """A SIGKILLed process stays in the graph until its DDS lease ends (seconds). The bridge sees
    every command's number, so a new commander after the dead one is a restart, not a second
    source: once the operator enables again, it drives the cell."""
    proc = start_plant(ros_env, "clock_mode:=realtime", "watchdog_periods:=20")
    doomed = subprocess.Popen([sys.executable, "-c", COMMANDER, *map(str, holding())], env=ros_env,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert doomed.stdout.readline().strip() == "sending"
        assert probe.spin_until(lambda: probe.plant_diag().get("command_publishers", "").count("doomed") == 1)
        assert probe.enable().success
        doomed.kill()
        doomed.wait(timeout=10)
        assert probe.spin_until(lambda: probe.plant_diag().get("enabled") == "false")  # the watchdog
        assert "doomed_commander" in probe.plant_diag()["command_publishers"]  # still listed
        probe.answer = holding()
        assert probe.spin_until(lambda: probe.answered >= 20)
        res = probe.enable()
        assert res.success, res.message
        assert probe.spin_until(lambda: np.allclose(probe.states[-1].effort, probe.answer, atol=0.05))
        assert diag_int(probe, "source_conflicts") == 0
    finally:
        if doomed.poll() is None:
            doomed.kill()
        stop_node(proc)
