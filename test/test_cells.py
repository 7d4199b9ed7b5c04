"""Namespaced cells (issue 13): the wiring's names move with the node namespace, and two cells run
side by side on one ROS domain, in lockstep and in real time, each with its own clock, bag,
controller and scenario, and each gives what it gives alone.

The lockstep runs are made both at once (two `par4 launch --namespace` processes) and one of them
alone: every deterministic topic of its bag is identical, message for message and in order, to the
same run made alone; the other's is the in-process simulator's run to 1e-9. The real-time pair
must each be in control: no source conflict at either
plant (the single-source guard would turn torque off on cross-talk), one command publisher each.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time

from par4_control.config import sample_time
from par4_msgs_py import wiring
from par4_sim import offline
from par4_tools import bag
from par4_tools.graph import GraphConfig, build
from par4_tools.report import analyse_bag, read_run

REPO = Path(__file__).resolve().parent.parent
DURATION = 2.0  # s of circle
TIMEOUT = 300.0
# Every recorded topic but the two that carry wall-clock timing or start-up order (as test_graph).
DETERMINISTIC = tuple(k for k in wiring.RECORDED if k not in ("diagnostics", "parameter_events"))
# Two different cells: controller and scenario differ.
CELLS = {
    "cell_a": ("spd_tde", None),
    "cell_b": ("pd", str(REPO / "config" / "scenarios" / "case2_payload.yaml")),
}


# ---- names ---------------------------------------------------------------------------------------
def test_default_cell_names_are_those_of_before():
    for key, t in wiring.TOPICS.items():
        assert wiring.topic_name(key) == t.name
    for key, s in wiring.SERVICES.items():
        assert wiring.service_name(key) == s.name
    assert wiring.topic_name("joint_states") == "/par4/joint_states"
    assert wiring.topic_name("clock") == "/clock" and wiring.cell_remaps("/") == ()
    assert wiring.diagnostic_name("plant") == "par4/plant"


def test_namespaced_cell_names():
    assert wiring.cell_namespace("cell2") == wiring.cell_namespace("/cell2/") == "/cell2"
    assert wiring.topic_name("joint_states", "cell2") == "/cell2/par4/joint_states"
    assert wiring.service_name("enable", "/cell2") == "/cell2/par4/enable"
    assert wiring.topic_name("clock", "cell2") == "/cell2/clock"  # its own sim time
    assert wiring.topic_name("diagnostics", "cell2") == "/diagnostics"  # global, as by convention
    assert wiring.topic_name("parameter_events", "cell2") == "/parameter_events"
    assert wiring.diagnostic_name("plant", "lab/cell2") == "lab/cell2/par4/plant"
    for bad in ("cell-2", "2cell", "a//b c"):
        with pytest.raises(ValueError):
            wiring.cell_namespace(bad)


def test_graph_moves_every_node_and_keys_its_params_by_full_name(tmp_path):
    params = yaml.safe_load((REPO / "config" / "par4.yaml").read_text())
    params["controller"]["ros__parameters"]["kp"] = [600.0, 600.0, 600.0, 400.0]
    custom = tmp_path / "gains.yaml"
    custom.write_text(yaml.safe_dump(params))
    specs = build(GraphConfig(mode="lockstep", bag=str(tmp_path / "b"), params_file=str(custom), namespace="/cell2"))
    assert [s.executable for s in specs] == ["recorder", *wiring.GRAPH_NODES]
    for spec in specs:
        args = spec.ros_args(tmp_path)
        assert args[:5] == ["--ros-args", "-r", "__ns:=/cell2", "-r", "/clock:=clock"], spec.executable
        files = [yaml.safe_load(Path(f).read_text()) for f in spec.params_file_list(tmp_path)]
        # rcl matches a bare `controller:` only to /controller: every section the node needs is
        # handed over under its full name.
        assert all(set(doc) <= {"/**", f"/cell2/{spec.executable}"} for doc in files), spec.executable
        if spec.executable == "controller":
            assert files[0]["/cell2/controller"]["ros__parameters"]["kp"] == [600.0, 600.0, 600.0, 400.0]
            assert files[-1]["/cell2/controller"]["ros__parameters"]["use_sim_time"] is True
    default = build(GraphConfig(mode="lockstep", params_file=str(custom)))
    assert all("-r" not in s.ros_args(tmp_path) for s in default)
    assert default[-1].params_file_list(tmp_path)[0] == str(custom.resolve())


# ---- two cells on one domain -------------------------------------------------------------------
def _launch(name: str, mode: str, out: Path, env: dict[str, str], params: Path | None = None) -> subprocess.Popen:
    controller, scenario = CELLS[name]
    cmd = [sys.executable, "-m", "par4_tools.cli", "launch", "--namespace", name, "--mode", mode,
           "--controller", controller, "--duration", str(DURATION), "--bag", str(out / name),
           "--log-dir", str(out / f"{name}_logs"), "--timeout", str(TIMEOUT)]
    if scenario:
        cmd += ["--scenario", scenario]
    if params is not None:
        cmd += ["--params", str(params)]
    return subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _run(names: tuple[str, ...], mode: str, out: Path, env: dict[str, str], params: Path | None = None) -> None:
    procs = {n: _launch(n, mode, out, env, params) for n in names}  # at once: side by side
    for n, p in procs.items():
        text, _ = p.communicate(timeout=TIMEOUT + 60)
        assert p.returncode == 0, f"{n}: {text[-3000:]}"


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")  # conftest's domain and range
    base = tmp_path_factory.mktemp("cells")
    # cell_b alone (cell_a's together-run is held to the in-process simulator instead, below: the
    # suite's time), then both at once.
    _run(("cell_b",), "lockstep", base / "alone", env)
    _run(tuple(CELLS), "lockstep", base / "together", env)
    return base


def _per_topic(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    for m in bag.iter_raw(path):
        out.setdefault(m.topic, []).append((m.log_time_ns, m.data))
    return out


def test_two_lockstep_cells_side_by_side_give_the_bags_they_give_alone(lockstep_runs):
    for name in ("cell_b",):
        alone, together = _per_topic(lockstep_runs / "alone" / name), _per_topic(lockstep_runs / "together" / name)
        for key in DETERMINISTIC:
            topic = wiring.topic_name(key, name)
            a, b = alone.get(topic, []), together.get(topic, [])
            n = min(len(a), len(b))  # the last ticks depend on when the launcher stops the run
            assert n > 0 and [d for _, d in a[:n]] == [d for _, d in b[:n]], (name, topic)
            if key not in ("fault_state", "drive_enabled"):
                # Log times too, but for the injector's periodic repeat of the state in force (a
                # sim-time timer fires at some /clock after its due time; its stamp says the truth)
                # and the torque off at the end (when the launcher stops the plant).
                assert [t for t, _ in a[:n]] == [t for t, _ in b[:n]], (name, topic)
            if key in ("clock", "joint_states", "torque_command", "controller_state"):
                assert n >= DURATION / sample_time(), (name, topic, n)


def test_each_bag_holds_its_own_cell_only(lockstep_runs):
    for name in CELLS:
        path = lockstep_runs / "together" / name
        info = bag.read_info(path)
        assert info.custom_data["par4.namespace"] == f"/{name}"
        assert set(info.topics) == {wiring.topic_name(k, name) for k in wiring.RECORDED}
        statuses = {st.name for msg in bag.read_all(path).get("/diagnostics", []) for st in msg.status}
        assert statuses and statuses <= {wiring.diagnostic_name(n, name) for n in wiring.DIAGNOSTIC_NAMES}
        events = bag.read_all(path).get("/parameter_events", [])
        assert all(e.node.startswith(f"/{name}/") for e in events)


def test_report_reads_a_namespaced_bag_and_the_results_are_the_simulators(lockstep_runs):
    """The report finds a namespaced cell's topics (par4.namespace) and its figures are those of
    the in-process simulator, to 1e-9 (the paper's results do not move with the namespace)."""
    ros = read_run(lockstep_runs / "together" / "cell_a")
    sim = offline.run("spd_tde", None, duration=DURATION)
    n = min(len(sim.t), len(ros.t))
    assert n >= int(DURATION / sample_time())
    for field in ("t", "q", "q_d", "tau"):
        assert np.allclose(getattr(ros, field)[:n], getattr(sim, field)[:n], atol=1e-9, rtol=0), field
    a, b = analyse_bag(lockstep_runs / "alone" / "cell_b"), analyse_bag(lockstep_runs / "together" / "cell_b")
    assert np.all(np.isfinite(b.tracking_rmse_deg)) and np.array_equal(a.tracking_rmse_deg, b.tracking_rmse_deg)
    assert b.controller == "pd"


def _plant_status(path: Path, name: str) -> dict[str, str]:
    last: dict[str, str] = {}
    for msg in bag.read_all(path).get("/diagnostics", []):
        for st in msg.status:
            if st.name == wiring.diagnostic_name("plant", name):
                last = {kv.key: kv.value for kv in st.values}
    return last


def _disturbed(path: Path, name: str, status: dict[str, str]) -> str:
    """Why a real-time cell could not show that it was in control through no fault of the other
    cell's (the machine's, on 2 cores running both graphs): a watchdog trip, or a plan that reached
    the controller after its path had begun. "" when undisturbed."""
    if status.get("watchdog_trips", "0") != "0":
        return f"{name}: watchdog tripped ({status.get('disable_reason', '')})"
    run = analyse_bag(path)
    late = any(w.startswith("no tick within the planned trajectory") for w in run.warnings)
    if late or run.metrics is None or not np.all(np.isfinite(run.tracking_rmse_deg)):
        return f"{name}: no control output inside the path ({run.idle_ticks} idle ticks; {run.warnings})"
    return ""


def test_two_realtime_cells_side_by_side_are_each_in_control(tmp_path, ros_env):
    """Each real-time cell is driven by its own controller only, and tracks its path.

    The machine runs both graphs (ten nodes, two recorders) on its 2 cores; a host stall there
    trips a watchdog (correctly: the watchdog has its own tests). So this test runs the cells with
    the watchdog at its longest (20 periods) and, when a cell was still disturbed by the machine
    (a trip, a plan late for its path), runs the pair once more; cross-talk is judged every time."""
    doc = yaml.safe_load((REPO / "config" / "par4.yaml").read_text())
    doc["plant"]["ros__parameters"]["watchdog_periods"] = 20
    params = tmp_path / "par4_long_watchdog.yaml"
    params.write_text(yaml.safe_dump(doc))
    disturbed: list[str] = []
    for attempt in range(2):
        out = tmp_path / f"attempt{attempt}"
        _run(tuple(CELLS), "realtime", out, ros_env, params)
        disturbed = []
        for name in CELLS:
            path = out / name
            status = _plant_status(path, name)
            # Cross-talk would be a second command stream at a plant: its guard would refuse (torque off).
            assert status["source_conflicts"] == "0" and status["refused_source"] == "0", (name, status)
            assert status["command_publishers"] == f"/{name}/controller", (name, status)
            assert status["watchdog_periods"] == "20", status  # the test's setting reached each plant
            enabled = [m.data for m in bag.read_all(path)[wiring.topic_name("drive_enabled", name)]]
            assert True in enabled, name
            if why := _disturbed(path, name, status):
                disturbed.append(why)
                continue
            metrics = analyse_bag(path)
            assert metrics.case == (Path(CELLS[name][1]).stem if CELLS[name][1] else "nominal"), metrics.case
            assert metrics.tracking_rmse_deg.max() < 5.0, (name, metrics.tracking_rmse_deg)
        if not disturbed:
            return
    pytest.fail(f"the machine disturbed the real-time pair twice: {disturbed}")


# ---- bags of a namespaced cell, offline ------------------------------------------------------------
def _cell_bag(path: Path, custom: dict[str, str], namespace: str) -> Path:
    T = bag.typestore().types
    with bag.BagWriter(path, custom) as w:
        for key in ("clock", "torque_command"):
            w.add_topic(wiring.topic_name(key, namespace), wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        w.write_message(wiring.topic_name("clock", namespace), 0, T["rosgraph_msgs/msg/Clock"](
            clock=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0)))
        w.write_message(wiring.topic_name("torque_command", namespace), 0, T["std_msgs/msg/Float64MultiArray"](
            layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.zeros(4)))
    return path


def test_play_and_readers_take_a_bags_cell_from_its_custom_data(tmp_path):
    from par4_tools import play

    cell = _cell_bag(tmp_path / "cell", {"par4.namespace": "/cell2"}, "/cell2")
    assert play.cell_names(cell) == ("/cell2/clock", "/cell2/par4/torque_command")
    topics, _ = play.bag_topics(play.parse_args([str(cell), "--clock"]))  # --clock replaces the cell's own
    assert topics == ["/cell2/par4/torque_command"]
    custom = bag.read_info(cell).custom_data
    assert [m.topic for m in bag.as_default_cell(bag.iter_raw(cell), custom)] == ["/clock", "/par4/torque_command"]
    old = _cell_bag(tmp_path / "old", {}, "/")  # a bag from before namespaces: the default cell
    assert play.cell_names(old) == ("/clock", "/par4/torque_command")
    assert bag.cell_of(bag.read_info(old).custom_data) == "/"


def test_a_namespaced_nodes_sim_time_follows_its_cells_clock_only():
    """rclpy's TimeSource subscribes to /clock through the node's remaps: with -r /clock:=clock a
    node of /cell2 runs on /cell2/clock and never on the global /clock (or another cell's)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    try:
        node = rclpy.create_node("probe", namespace="/cell2", context=ctx,
                                 cli_args=["--ros-args", "-r", "/clock:=clock"], use_global_arguments=False,
                                 parameter_overrides=[Parameter("use_sim_time", value=True)])
        src = rclpy.create_node("clocks", context=ctx)
        own = src.create_publisher(Clock, "/cell2/clock", 10)
        other = src.create_publisher(Clock, "/clock", 10)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and node.get_clock().now().nanoseconds != 42 * 10**9:
            other.publish(Clock(clock=Time(sec=7, nanosec=0)))
            own.publish(Clock(clock=Time(sec=42, nanosec=0)))
            executor.spin_once(timeout_sec=0.05)
        assert node.get_clock().now().nanoseconds == 42 * 10**9
        for _ in range(20):  # the global /clock keeps coming: it never moves this node's time
            other.publish(Clock(clock=Time(sec=7, nanosec=0)))
            executor.spin_once(timeout_sec=0.02)
        assert node.get_clock().now().nanoseconds == 42 * 10**9
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_namespaced_recorder_keeps_its_own_cell_of_the_shared_topics(tmp_path):
    """Names resolved through the cell's namespace and remaps; of /diagnostics and
    /parameter_events only this cell's messages (by status name, by the event's node)."""
    import rclpy
    from rclpy.parameter import Parameter

    from par4_tools.recorder_node import Recorder

    T = bag.typestore().types
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    path = tmp_path / "rec"
    try:
        rec = Recorder(context=ctx, namespace="/cell2", cli_args=["--ros-args", "-r", "/clock:=clock"],
                       use_global_arguments=False, parameter_overrides=[Parameter("bag_path", value=str(path))])
        assert rec.names["clock"] == "/cell2/clock" and rec.names["joint_states"] == "/cell2/par4/joint_states"
        assert rec.names["diagnostics"] == "/diagnostics"

        def diag(name: str) -> bytes:
            return bag.serialize(T["diagnostic_msgs/msg/DiagnosticArray"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=""),
                status=[T["diagnostic_msgs/msg/DiagnosticStatus"](level=0, name=name, message="", hardware_id="",
                                                                  values=[])]), "diagnostic_msgs/msg/DiagnosticArray")

        def event(node: str) -> bytes:
            return bag.serialize(T["rcl_interfaces/msg/ParameterEvent"](
                stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), node=node, new_parameters=[],
                changed_parameters=[], deleted_parameters=[]), "rcl_interfaces/msg/ParameterEvent")

        info = {"source_timestamp": 1, "received_timestamp": 1, "publication_sequence_number": 1}
        rec.sweep(pending=[("/diagnostics", diag("cell2/par4/plant"), info),
                           ("/diagnostics", diag("cell3/par4/plant"), info),
                           ("/diagnostics", diag("par4/controller"), info),
                           ("/parameter_events", event("/cell2/controller"), info),
                           ("/parameter_events", event("/cell3/controller"), info),
                           ("/parameter_events", event("/controller"), info)])
        rec.close()
        rec.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    got = bag.read_all(path)
    assert [m.status[0].name for m in got["/diagnostics"]] == ["cell2/par4/plant"]
    assert [m.node for m in got["/parameter_events"]] == ["/cell2/controller"]
    assert bag.read_info(path).custom_data["par4.namespace"] == "/cell2"

