"""launch/par4.launch.py under the real ROS 2 launch system (launch, launch_ros, ros2launch, installed
from their sources by `make setup`; these tests skip where they are not installed).

- Every argument combination: the parameters each node really receives, read back by rcl itself
  (an rclpy node created with the launch's own --params-file arguments), not by re-reading our code.
- End to end with `ros2 launch`: a realtime run is controlled (non-zero torque applied by the plant)
  and ends by itself; a lockstep bag holds tick 0 and every later tick, and the launch ends by
  itself when the path is done; a terminal's Ctrl-C (SIGINT to the whole process group, and
  launch's own SIGINT on top) stops every node cleanly.
"""

from __future__ import annotations

import contextlib
import importlib.util
import itertools
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

launch_ros = pytest.importorskip("launch_ros", reason="launch_ros not installed (make setup installs it from "
                                 "/work/shared/ros2-sources where those archives are present)")

from launch.actions import DeclareLaunchArgument, OpaqueFunction  # noqa: E402

from launch import LaunchContext  # noqa: E402
from par4_control.config import CONFIG_DIR, load_node_params  # noqa: E402
from par4_msgs_py.wiring import EXECUTABLES, RECORDED, TOPICS  # noqa: E402

REPO = CONFIG_DIR.parent
LAUNCH_FILE = REPO / "launch" / "par4.launch.py"
CONTROL_NODES = {"plant", "fault_injector", "ik_service", "controller", "trajectory_generator"}
SCENARIO = REPO / "config" / "scenarios" / "case2_delay.yaml"


def _launch_module():
    spec = importlib.util.spec_from_file_location("par4_launch_file", LAUNCH_FILE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def evaluate(args: dict[str, str]) -> dict[str, list[str]]:
    """node name -> its --ros-args parameter arguments, as launch_ros builds them for these args."""
    context = LaunchContext()
    context.launch_configurations.update(args)
    nodes = []
    for entity in _launch_module().generate_launch_description().entities:
        if isinstance(entity, DeclareLaunchArgument):
            entity.visit(context)  # the default where not given; refuses a value outside its choices
        elif isinstance(entity, OpaqueFunction):
            nodes += [a for a in entity.visit(context) if isinstance(a, launch_ros.actions.Node)]
    out = {}
    for node in nodes:
        node._perform_substitutions(context)
        argv = []
        for value, is_file in node._Node__expanded_parameter_arguments:
            argv += ["--params-file" if is_file else "-p", value]
        out[node.node_name.rsplit("/", 1)[-1]] = argv
    return out


@pytest.fixture(scope="module")
def rcl_context():
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    yield ctx
    rclpy.shutdown(context=ctx)


def received(ctx, name: str, argv: list[str], namespace: str = "") -> dict[str, object]:
    """The parameters rcl hands node `name` for these arguments (node sections win over `/**`)."""
    from rclpy.node import Node

    node = Node(name, namespace=namespace, context=ctx, cli_args=["--ros-args", *argv], use_global_arguments=False,
                automatically_declare_parameters_from_overrides=True, start_parameter_services=False,
                enable_rosout=False)
    try:
        return {k: (list(p.value) if isinstance(p.value, list | tuple) or hasattr(p.value, "tolist") else p.value)
                for k, p in node._parameters.items()}
    finally:
        node.destroy_node()


COMBINATIONS = list(itertools.product(("lockstep", "realtime"), ("", "pd", "spd", "spd_tde"), ("", "scenario"),
                                      ("", "bag"), ("", "2.5")))


@pytest.mark.parametrize("mode,controller,scenario,bag,duration", COMBINATIONS)
def test_each_node_receives_what_the_launch_arguments_ask(rcl_context, tmp_path, mode, controller, scenario, bag,
                                                          duration):
    args = {"mode": mode, "controller": controller, "scenario": str(SCENARIO) if scenario else "",
            "bag": str(tmp_path / "bag") if bag else "", "duration": duration}
    graph = evaluate(args)
    assert set(graph) == CONTROL_NODES | ({"recorder"} if bag else set())
    got = {name: received(rcl_context, name, argv) for name, argv in graph.items()}
    lockstep = mode == "lockstep"
    listeners = 2 if bag else 1  # tick 0 waits for the recorder too
    assert got["plant"]["clock_mode"] == mode
    assert got["plant"]["wait_for_subscribers"] == [listeners, listeners]
    assert got["controller"]["wait_for_subscribers"] == listeners
    assert got["trajectory_generator"]["wait_for_subscribers"] == listeners + 1  # and the fault injector
    assert got["controller"]["controller_type"] == (controller or load_node_params("controller")["controller_type"])
    assert got["fault_injector"]["scenario"] == (str(SCENARIO) if scenario else "")
    gen_defaults = load_node_params("trajectory_generator")
    assert got["trajectory_generator"]["start_delay"] == (gen_defaults["start_delay"] if lockstep else 1.0)
    assert got["trajectory_generator"]["circle.duration"] == (
        float(duration) if duration else gen_defaults["circle.duration"])
    for name in graph:
        if name not in ("plant", "ik_service"):
            assert got[name]["use_sim_time"] is lockstep, name
    if bag:
        assert got["recorder"]["bag_path"] == str(tmp_path / "bag")
        meta = json.loads(got["recorder"]["metadata"])
        assert meta["mode"] == mode and meta["controller"] == got["controller"]["controller_type"]


def test_namespace_argument_moves_every_node_with_its_parameters_and_clock(rcl_context, tmp_path):
    """namespace:=cell2: every node in /cell2 with the cell's own clock (/clock -> clock), and rcl
    hands each the same parameters as in the default cell (its sections keyed by full name)."""
    args = {"mode": "lockstep", "controller": "pd", "bag": str(tmp_path / "bag"), "namespace": "cell2"}
    context = LaunchContext()
    context.launch_configurations.update(args)
    nodes = []
    for entity in _launch_module().generate_launch_description().entities:
        if isinstance(entity, DeclareLaunchArgument):
            entity.visit(context)
        elif isinstance(entity, OpaqueFunction):
            nodes += [a for a in entity.visit(context) if isinstance(a, launch_ros.actions.Node)]
    for node in nodes:
        node._perform_substitutions(context)
    assert {n.node_name.rsplit("/", 1)[-1] for n in nodes} == CONTROL_NODES | {"recorder"}
    for node in nodes:
        assert node.expanded_node_namespace == "/cell2", node.node_name
        assert ("/clock", "clock") in node._Node__expanded_remappings, node.node_name
    moved = evaluate(args)
    plain = evaluate({k: v for k, v in args.items() if k != "namespace"})
    for name in moved:
        got = received(rcl_context, name, moved[name], namespace="/cell2")
        assert got == received(rcl_context, name, plain[name]), name
    assert received(rcl_context, "controller", moved["controller"], "/cell2")["controller_type"] == "pd"


def test_a_launch_argument_outside_its_choices_is_refused():
    for bad in ({"mode": "fast"}, {"controller": "spd_tdee"}):
        with pytest.raises(Exception, match="is not valid"):
            evaluate(bad)


# --- end to end with `ros2 launch` ------------------------------------------------------------


@pytest.fixture(scope="module")
def par4_prefix(tmp_path_factory) -> Path:
    """An install prefix for package `par4` the way colcon lays it out (ament index entry,
    lib/par4/<executable>, share/par4/launch), pointing at this checkout's venv entry points."""
    prefix = tmp_path_factory.mktemp("prefix")
    index = prefix / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True)
    (index / "par4").write_text("")
    (prefix / "share" / "par4" / "launch").mkdir(parents=True)
    (prefix / "share" / "par4" / "launch" / LAUNCH_FILE.name).symlink_to(LAUNCH_FILE)
    (prefix / "share" / "par4" / "package.xml").symlink_to(REPO / "package.xml")
    lib = prefix / "lib" / "par4"
    lib.mkdir(parents=True)
    bindir = Path(sys.executable).parent
    for exe in EXECUTABLES:
        if not (bindir / exe).exists():
            pytest.skip(f"{bindir / exe} missing: par4 is not installed in this venv")
        (lib / exe).symlink_to(bindir / exe)
    return prefix


def _launch_env(ros_env, prefix: Path) -> dict[str, str]:
    env = dict(ros_env)
    bindir = Path(sys.executable).parent
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix), str(bindir.parent)])
    env["PATH"] = os.pathsep.join([str(bindir), env.get("PATH", "")])
    return env


def ros2_launch(env, *args: str, **popen) -> subprocess.Popen:
    ros2 = Path(sys.executable).parent / "ros2"
    if not ros2.exists():
        pytest.skip(f"{ros2} missing (ros2cli not installed)")
    return subprocess.Popen([str(ros2), "launch", "par4", "par4.launch.py", *args], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True, **popen)


def _finish(proc: subprocess.Popen, timeout: float) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"ros2 launch did not end by itself within {timeout:.0f} s:\n{out[-4000:]}")
    return out


def _assert_all_clean(out: str, expected: set[str]) -> None:
    clean = set(re.findall(r"\[INFO\] \[(\w+?)-\d+\]: process has finished cleanly", out))
    died = re.findall(r"process has died.*", out)
    assert not died, "\n".join(died) + "\n" + out[-4000:]
    assert "SIGTERM" not in out and "SIGKILL" not in out, out[-4000:]
    assert clean == expected, out[-4000:]


def _bag_messages(bag: Path, topic: str) -> list:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [reader.deserialize(raw, conn.msgtype) for conn, _, raw in reader.messages(connections=conns)]


def test_realtime_launch_is_controlled_and_ends_by_itself(ros_env, par4_prefix, tmp_path):
    bag = tmp_path / "bag"
    proc = ros2_launch(_launch_env(ros_env, par4_prefix), "mode:=realtime", f"bag:={bag}", "duration:=2.0")
    out = _finish(proc, timeout=240)
    assert proc.returncode == 0, out[-4000:]
    _assert_all_clean(out, CONTROL_NODES | {"recorder"})
    states = _bag_messages(bag, TOPICS["joint_states"].name)
    effort = np.array([m.effort for m in states])
    why = "\n".join(ln for ln in out.splitlines() if re.search(r"enabl|start|latch|watchdog|disabl|refus", ln))
    assert len(states) > 200 and np.count_nonzero(np.abs(effort).max(axis=1) > 1e-6) > 100, \
        f"torque never applied ({len(states)} states); the enable's story:\n{why[-3000:]}"
    assert "no joint state: zero torque" not in out


@pytest.mark.parametrize("namespace", ["", "cell2"])
def test_lockstep_bag_launch_holds_tick_0_and_ends_when_the_path_is_done(ros_env, par4_prefix, tmp_path, namespace):
    """Also as a named cell: its bag holds the cell's own names and its own clock."""
    from par4_msgs_py.wiring import topic_name
    from par4_tools.bag import read_info

    bag = tmp_path / "bag"
    args = [f"bag:={bag}", "duration:=1.0", "controller:=spd"] + ([f"namespace:={namespace}"] if namespace else [])
    proc = ros2_launch(_launch_env(ros_env, par4_prefix), *args)
    out = _finish(proc, timeout=240)
    assert proc.returncode == 0, out[-4000:]
    _assert_all_clean(out, CONTROL_NODES | {"recorder"})
    ticks = int(re.search(r"after (\d+) ticks", out).group(1))
    assert ticks > 0
    cell = namespace or "/"
    assert len(_bag_messages(bag, topic_name("joint_states", cell))) == ticks + 1  # tick 0 and one per step
    assert len(_bag_messages(bag, topic_name("clock", cell))) == ticks + 1  # a named cell's own: /cell2/clock
    assert set(read_info(bag).topics) == {topic_name(k, cell) for k in RECORDED}


def test_ctrl_c_stops_every_node_cleanly(ros_env, par4_prefix):
    """A terminal's Ctrl-C reaches the whole process group; launch then forwards its own SIGINT,
    so every node gets two (before, a node often died with -2 on the second)."""
    proc = ros2_launch(_launch_env(ros_env, par4_prefix), "duration:=60")
    lines: list[str] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if "reference published" in line:
            break
    assert any("reference published" in ln for ln in lines), "".join(lines)[-4000:]
    time.sleep(1.0)  # the graph is running
    os.killpg(proc.pid, signal.SIGINT)
    # An operator presses Ctrl-C again while the nodes stop: launch ignores a repeat; nodes must too.
    for _ in range(20):
        time.sleep(0.1)
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            break
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        # Launch itself has been seen, under such a storm of SIGINTs, to miss a node's exit (the
        # node a zombie it never reaps, which it then "escalates" to SIGTERM and SIGKILL) and to
        # stay in its event loop after every node had ended: 2 in 10 tries on this code and on the
        # one before it (cf. ros2/launch#207, "Launch hangs with multiple ctrl-c"). That is
        # launch's; the nodes are judged by what they did. A node still running fails the test,
        # and so does one that ended with a status other than 0.
        members = _group_members(proc.pid)
        alive = sorted(p for p, (state, _) in members.items() if state != "Z" and p != proc.pid)
        unreaped = {p: status for p, (state, status) in members.items() if state == "Z"}
        for pid in alive:  # a par4 node writes every thread's stack on a SIGTERM after a stop request
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGKILL)
        out = "".join(lines) + proc.communicate()[0]
        assert not alive, f"nodes still running 60 s after Ctrl-C: {alive}\n{out[-6000:]}"
        assert all(status == 0 for status in unreaped.values()), f"exit statuses {unreaped}\n{out[-6000:]}"
        clean = set(re.findall(r"\[INFO\] \[(\w+?)-\d+\]: process has finished cleanly", out))
        assert not re.findall(r"process has died.*", out) and len(clean) + len(unreaped) == len(CONTROL_NODES), \
            out[-6000:]
        pytest.xfail(f"every node ended with status 0 ({len(unreaped)} of them not reaped by launch), but ros2 "
                     "launch stayed in its event loop (ros2/launch#207)")
    _assert_all_clean("".join(lines) + out, CONTROL_NODES)


def _group_members(pgid: int) -> dict[int, tuple[str, int]]:
    """A process group's members (from /proc): pid -> (state, the wait status's exit code; for a
    zombie, how it ended)."""
    members = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
                if int(stat[2]) == pgid:  # fields 3 on: state, ppid, pgrp, ..., 52 exit_code
                    members[int(entry)] = (stat[0], int(stat[49]) >> 8 if stat[0] == "Z" else 0)
    return members


def test_a_node_refusing_its_configuration_ends_the_launch(ros_env, par4_prefix, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("fault_injector:\n  ros__parameters:\n    scenario:\n      initial: {alpha_9: 0.5}\n")
    proc = ros2_launch(_launch_env(ros_env, par4_prefix), f"scenario:={bad}")
    out = _finish(proc, timeout=120)  # before: the plant waited for a fault state forever
    assert "unknown fault field 'alpha_9'" in out
    assert re.search(r"fault_injector-\d+\]: process has died \[pid \d+, exit code 2", out), out[-4000:]
    # The plant never ticked (it may be stopped before it even logs its start: either way no tick 0).
    assert "tick 0" not in out or "after 0 ticks" in out
