"""`par4 experiment --jobs N` runs the matrix side by side, each run in its own ROS domain, and
gives the runs of one at a time."""

from __future__ import annotations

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
