"""`par4 launch` failure paths: an unreachable path is refused before anything moves, a malformed
scenario is refused at start with file, line and reason, and the launcher exits non-zero."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import yaml

from par4_control.config import DEFAULT_PARAMS_FILE
from par4_tools.experiment import LOCKSTEP_COMPOSE
from par4_tools.graph import GraphConfig
from par4_tools.launch import run_graph


@pytest.mark.parametrize("compose", [(), LOCKSTEP_COMPOSE], ids=["one process per node", "all composed"])
def test_unreachable_path_is_refused_before_anything_moves(tmp_path, compose):
    """Composed, the refusal ends the process the generator shares with the loop (runtime.end_spin),
    and the bridge beside it stops with the reason."""
    doc = yaml.safe_load(DEFAULT_PARAMS_FILE.read_text())
    doc["trajectory_generator"]["ros__parameters"]["circle"]["radius"] = 0.6  # far outside the workspace
    params = tmp_path / "par4.yaml"
    params.write_text(yaml.safe_dump(doc))
    logs = tmp_path / "logs"
    code = run_graph(GraphConfig(params_file=str(params), duration=2.0, compose=compose), logs, timeout=120)
    assert code == 1
    gen = next(logs.glob("*trajectory_generator*.log")).read_text()
    assert "plan refused, nothing will move" in gen and "unreachable" in gen
    plant = next(logs.glob("plant*.log")).read_text()
    assert int(re.search(r"after (\d+) ticks", plant).group(1)) == 0
    if compose:
        assert "node stopping (plan refused)" in plant


def test_malformed_scenario_is_refused_at_start(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("fault_injector:\n  ros__parameters:\n    scenario:\n      initial: {alpha_9: 0.5}\n")
    proc = subprocess.run([sys.executable, "-m", "par4_sim.nodes.fault_node", "--ros-args", "-p",
                           f"scenario:={bad}"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert f"{bad}:4: unknown fault field 'alpha_9'" in proc.stderr
    logs = tmp_path / "logs"
    assert run_graph(GraphConfig(scenario=str(bad), duration=1.0), logs, timeout=120) == 1


def test_ros_launch_file_builds_the_same_graph():
    """launch/par4.launch.py takes its nodes from par4_tools.graph.build, so it cannot drift from
    `par4 launch` (test_ros_launch.py runs it under the real launch system where installed)."""
    import ast

    from par4_control.config import CONFIG_DIR

    tree = ast.parse((CONFIG_DIR.parent / "launch" / "par4.launch.py").read_text())
    imports = {(n.module, a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert ("par4_tools.graph", "build") in imports and ("par4_tools.graph", "GraphConfig") in imports
    calls = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    assert "build" in calls
    arguments = next(n.value for n in ast.walk(tree) if isinstance(n, ast.Assign)
                     and getattr(n.targets[0], "id", "") == "ARGUMENTS")
    assert {k.value for k in arguments.keys} == {"controller", "scenario", "mode", "bag", "duration", "params_file",
                                                "params_overlay", "namespace"}


def test_the_stop_order_puts_torque_off_first_in_real_time_and_the_hand_over_first_in_lockstep():
    """The recorder always last. Real time: the loop (the drive bridge) first, torque off at once.
    Lockstep: the auxiliary nodes first, while the plant still acknowledges the fault injector's
    hand-over (stopped after it, the injector waited about 2 s for a reader that had gone)."""
    from types import SimpleNamespace

    from par4_tools.launch import _stop_rank

    procs = [SimpleNamespace(spec=SimpleNamespace(executable=e))
             for e in ("recorder", "fault_injector", "plant", "ik_service", "plant+controller", "controller",
                       "trajectory_generator", "cell_emulator")]

    def order(realtime: bool) -> list[str]:
        return [p.spec.executable for p in sorted(procs, key=lambda p: _stop_rank(p, realtime))]

    def rank(realtime: bool, exe: str) -> int:
        return _stop_rank(SimpleNamespace(spec=SimpleNamespace(executable=exe)), realtime)

    loop = {"plant", "controller", "plant+controller"}
    rt, ls = order(True), order(False)
    assert rt[-1] == ls[-1] == "recorder"
    assert set(rt[:3]) == loop and set(ls[3:6]) == loop
    # The emulated cell outlives the bridge that drives it (over CAN the loop's last period needs
    # its sample): stopped after the loop, never together with it.
    for realtime in (True, False):
        assert rank(realtime, "cell_emulator") > max(rank(realtime, e) for e in loop)


def test_a_launcher_started_with_sigint_ignored_still_stops_on_sigint(tmp_path, ros_env):
    """A script's background job (or nohup) starts with SIGINT ignored, and Python then raises no
    KeyboardInterrupt: `par4 launch` takes SIGINT itself, so `kill -INT` stops the run cleanly
    (the plant host of a split run is stopped so). It failed so in a `make test` run in the
    background: the plant host of test_two_hosts ran on until it was killed."""
    import signal
    import time

    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "par4_tools.cli", "launch", "--mode", "realtime", "--duration", "30",
           "--nodes", "plant", "--log-dir", str(logs), "--timeout", "300"]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        log = logs / "plant.log"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (log.exists() and "[plant]: plant (realtime)" in log.read_text()):
            time.sleep(0.1)
        assert log.exists() and "[plant]: plant (realtime)" in log.read_text(), "the plant never started"
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, out[-3000:]
    assert "node stopping (signal SIGINT)" in log.read_text()
