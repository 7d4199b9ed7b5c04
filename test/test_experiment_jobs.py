"""`par4 experiment --jobs N` runs the matrix side by side, each run in its own ROS domain, and
gives the runs of one at a time."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from par4_control.config import sample_time
from par4_sim import offline
from par4_tools.experiment import MAX_DOMAIN_ID, job_domain
from par4_tools.report import read_run

REPO = Path(__file__).resolve().parent.parent
RUNS = ("case1_nominal_pd", "case1_nominal_spd_tde")
DURATION = 0.3  # s of circle


def _experiment(out: Path, jobs: int, controllers: str, env: dict[str, str]) -> str:
    cmd = [sys.executable, "-m", "par4_tools.cli", "experiment", "--out", str(out), "--cases", "1",
           "--controllers", controllers, "--duration", str(DURATION), "--jobs", str(jobs), "--timeout", "300"]
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return done.stderr


def test_side_by_side_runs_give_the_runs_of_one_at_a_time(tmp_path, ros_env):
    """Each side-by-side run gives the in-process simulator's run (which equals a lockstep ROS run
    to 1e-9, test_cells; lockstep runs repeat bit for bit, test_graph): the neighbour on the other
    domain changed nothing."""
    log = _experiment(tmp_path / "jobs", 2, "pd,spd_tde", ros_env)
    assert "2 at a time" in log
    for name, law in zip(RUNS, ("pd", "spd_tde"), strict=True):
        ros = read_run(tmp_path / "jobs" / "bags" / name)
        sim = offline.run(law, None, duration=DURATION)
        n = min(len(sim.t), len(ros.t))
        assert n >= int(DURATION / sample_time())
        for field in ("t", "q", "q_d", "tau"):
            assert np.allclose(getattr(ros, field)[:n], getattr(sim, field)[:n], atol=1e-9, rtol=0), (name, field)
    assert len((tmp_path / "jobs" / "metrics.csv").read_text().splitlines()) == 1 + 2 * 8
    # The report written while the runs went (report.pipeline) is `par4 report`'s of the same bags.
    from par4_tools.report import analyse_bags, write_report

    alone = write_report(analyse_bags([tmp_path / "jobs" / "bags"], progress=False), tmp_path / "alone").parent
    for name in ("report.md", "metrics.csv", *(f"figures/{p.name}" for p in (alone / "figures").glob("*.png"))):
        assert (alone / name).read_bytes() == (tmp_path / "jobs" / name).read_bytes(), name
    assert len(list((alone / "figures").glob("*.png"))) == 5
    # Each run went on its own domain, none on the caller's.
    base = int(ros_env["ROS_DOMAIN_ID"])
    used = {int(line.split("ROS_DOMAIN_ID ")[1].rstrip(")"))
            for line in log.splitlines() if "ROS_DOMAIN_ID" in line}
    assert used == {job_domain(0), job_domain(1)} and base not in used, (used, base)


def test_job_domains_stay_in_the_safe_range(monkeypatch):
    for base in ("0", "57", "100", "101"):
        monkeypatch.setenv("ROS_DOMAIN_ID", base)
        domains = [job_domain(k) for k in range(8)]
        assert len(set(domains)) == 8 and int(base) not in domains
        assert all(1 <= d <= MAX_DOMAIN_ID for d in domains)


def _descendants(pid: int) -> dict[int, str]:
    """Every live process below `pid` (by parent links in /proc), with its command line."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parents[int(entry.name)] = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    found, frontier = {}, {pid}
    while frontier:
        frontier = {p for p, pp in parents.items() if pp in frontier and p not in found}
        for p in frontier:
            try:
                found[p] = (Path("/proc") / str(p) / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                pass
    return found


def test_ctrl_c_stops_every_run_side_by_side_with_torque_off_and_leaves_no_process(tmp_path, ros_env):
    """A terminal's Ctrl-C while two runs go side by side: both graphs are torn down (each bridge
    commands torque off first), the command says it was interrupted, and no node is left behind."""
    import signal
    import time

    out = tmp_path / "jobs"
    cmd = [sys.executable, "-m", "par4_tools.cli", "experiment", "--out", str(out), "--cases", "1",
           "--controllers", "pd,spd_tde", "--duration", "30", "--jobs", "2", "--timeout", "300"]
    proc = subprocess.Popen(cmd, env=ros_env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # its own process group, as a terminal's foreground job
    nodes: dict[int, str] = {}
    try:
        def plant_log(name: str) -> str:  # the plant's own process, or the one it is composed into
            logs = sorted((out / "bags" / f"{name}_logs").glob("plant*.log"))
            return logs[0].read_text() if logs else ""

        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:  # both graphs are stepping
            if all("tick 0" in plant_log(name) for name in RUNS):
                break
            time.sleep(0.2)
        assert proc.poll() is None and all("tick 0" in plant_log(name) for name in RUNS), proc.stderr.read()[-3000:]
        nodes = {p: c for p, c in _descendants(proc.pid).items() if "par4_" in c and ("nodes" in c or "compose" in c)}
        assert sum("plant_node" in c or "par4_tools.compose" in c for c in nodes.values()) == 2, nodes
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err[-3000:]
    left = {p: c for p, c in nodes.items() if Path(f"/proc/{p}/cmdline").exists()
            and Path(f"/proc/{p}/cmdline").read_bytes().decode(errors="replace") == c}
    assert not left, left
    for name in RUNS:
        assert "torque off, brakes on: node stopping" in plant_log(name), (name, plant_log(name)[-2000:])


def test_the_matrix_runs_with_a_gain_overlay_from_par4_tune(tmp_path, ros_env):
    """`--params-overlay` (what `par4 tune` writes) reaches every run: the bag is the in-process
    simulator's run on the same two files, and its metadata names the overlay."""
    import json

    from par4_control.config import CONFIG_DIR
    from par4_tools.bag import read_info

    overlay = CONFIG_DIR / "tuned" / "spd_tde.yaml"
    out = tmp_path / "tuned"
    cmd = [sys.executable, "-m", "par4_tools.cli", "experiment", "--out", str(out), "--cases", "1",
           "--controllers", "spd_tde", "--duration", str(DURATION), "--jobs", "1", "--timeout", "300",
           "--params-overlay", str(overlay)]
    done = subprocess.run(cmd, env=ros_env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    bag = out / "bags" / "case1_nominal_spd_tde"
    assert json.loads(read_info(bag).custom_data["params_overlays"]) == [str(overlay.resolve())]
    ros = read_run(bag)
    sim = offline.run("spd_tde", None, duration=DURATION, params_file=[str(CONFIG_DIR / "par4.yaml"), str(overlay)])
    paper = offline.run("spd_tde", None, duration=DURATION)
    n = min(len(sim.t), len(ros.t))
    assert np.allclose(ros.tau[:n], sim.tau[:n], atol=1e-9, rtol=0)
    assert not np.allclose(ros.tau[:n], paper.tau[:n], atol=1e-6)  # the overlay's gains, not the config's
    bad = subprocess.run(cmd[:-1] + [str(tmp_path / "none.yaml")], env=ros_env, cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "no such file" in bad.stderr
