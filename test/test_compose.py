"""Composition (issue 9): several of the graph's nodes in one process (`par4 compose`, `par4 launch
--compose`) run the same graph: a lockstep run gives the in-process simulator's results (as the
one-process-per-node graph does, test_cells), and stopping the process commands torque off first."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from par4_control.config import sample_time
from par4_msgs_py.wiring import NODE_CLASSES
from par4_sim import offline
from par4_tools.compose import parse
from par4_tools.report import read_run

REPO = Path(__file__).resolve().parent.parent
COMPOSED = ("plant", "fault_injector", "ik_service", "controller")
WHOLE = (*COMPOSED, "trajectory_generator")  # every node of the control graph


@pytest.mark.parametrize("bad", ["recorder", "recorder,plant", "plant,plant", "", "plant,nope"])
def test_only_nodes_that_can_share_a_process_are_composed(bad):
    with pytest.raises(ValueError):
        parse(bad)
    assert parse("controller, plant") == ["controller", "plant"]
    assert parse("trajectory_generator,plant") == ["trajectory_generator", "plant"]
    assert set(NODE_CLASSES) == set(WHOLE)


def _composed_run(tmp_path, ros_env, nodes: tuple[str, ...], duration: float = 1.0):
    """One lockstep `par4 launch --compose NODES --bag`, checked against the in-process simulator;
    -> (the run read from its bag, the composed process's log, the log files' names)."""
    bag_dir, logs = tmp_path / "bag", tmp_path / "logs"
    cmd = [sys.executable, "-m", "par4_tools.cli", "launch", "--mode", "lockstep", "--duration", str(duration),
           "--compose", ",".join(nodes), "--bag", str(bag_dir), "--log-dir", str(logs), "--timeout", "300"]
    done = subprocess.run(cmd, env=ros_env, cwd=REPO, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    ros = read_run(bag_dir)
    sim = offline.run("spd_tde", None, duration=duration)
    n = min(len(sim.t), len(ros.t))
    assert n >= int(duration / sample_time())
    for field in ("t", "q", "q_d", "tau"):
        assert np.allclose(getattr(ros, field)[:n], getattr(sim, field)[:n], atol=1e-9, rtol=0), field
    text = (logs / ("+".join(nodes) + ".log")).read_text()
    return ros, text, sorted(p.name for p in logs.glob("*.log"))


def test_a_composed_lockstep_graph_gives_the_simulators_run_and_stops_with_torque_off(tmp_path, ros_env):
    _, text, log_files = _composed_run(tmp_path, ros_env, COMPOSED)
    assert log_files == sorted(["+".join(COMPOSED) + ".log", "recorder.log", "trajectory_generator.log"])  # 3, not 6
    assert "[plant]: torque off, brakes on: node stopping (signal SIGINT)" in text


def test_the_whole_graph_composed_ends_with_its_path_and_stops_with_torque_off(tmp_path, ros_env):
    """With the trajectory generator composed, its path done ends the process: the bridge beside
    it commands torque off first (on a live context), the launcher takes that end for the run's
    and stops the recorder, and the bag is the simulator's run, as with the generator alone."""
    ros, text, log_files = _composed_run(tmp_path, ros_env, WHOLE)
    assert log_files == sorted(["+".join(WHOLE) + ".log", "recorder.log"])
    assert ros.window is not None and ros.t[-1] >= ros.window[1] - 1e-9  # the path's last row is in
    assert "[trajectory_generator]: trajectory complete" in text
    assert "[plant]: torque off, brakes on: node stopping (trajectory complete)" in text
    assert "Traceback" not in text and "context is invalid" not in text
