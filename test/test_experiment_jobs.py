"""`par4 experiment --jobs N` runs the matrix side by side, each run in its own ROS domain, and
gives the bags (every deterministic topic, message for message) and the metrics of one at a time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from par4_msgs_py import wiring
from par4_tools import bag
from par4_tools.experiment import MAX_DOMAIN_ID, job_domain

REPO = Path(__file__).resolve().parent.parent
DETERMINISTIC = tuple(wiring.TOPICS[k].name for k in wiring.RECORDED if k not in ("diagnostics", "parameter_events"))
RUNS = ("case1_nominal_pd", "case1_nominal_spd_tde")


def _experiment(out: Path, jobs: int, controllers: str, env: dict[str, str]) -> str:
    cmd = [sys.executable, "-m", "par4_tools.cli", "experiment", "--out", str(out), "--cases", "1",
           "--controllers", controllers, "--duration", "0.3", "--jobs", str(jobs), "--timeout", "300"]
    done = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-3000:]
    return done.stderr


def _topics(path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for m in bag.iter_raw(path):
        out.setdefault(m.topic, []).append(m.data)
    return out


def test_side_by_side_runs_give_the_bags_of_one_at_a_time(tmp_path, ros_env):
    serial_log = _experiment(tmp_path / "serial", 1, "spd_tde", ros_env)  # the one run to compare, alone
    jobs_log = _experiment(tmp_path / "jobs", 2, "pd,spd_tde", ros_env)
    assert "2 at a time" in jobs_log and "1 at a time" in serial_log
    for name in RUNS[1:]:
        a, b = _topics(tmp_path / "serial" / "bags" / name), _topics(tmp_path / "jobs" / "bags" / name)
        for topic in DETERMINISTIC:
            n = min(len(a.get(topic, [])), len(b.get(topic, [])))  # the last ticks: when the launcher stops
            assert n > 0 and a[topic][:n] == b[topic][:n], (name, topic)
    rows = lambda out: [r for r in (out / "metrics.csv").read_text().splitlines() if ",spd_tde," in r]  # noqa: E731
    assert rows(tmp_path / "serial") == rows(tmp_path / "jobs") and len(rows(tmp_path / "jobs")) == 8
    # Each run went on its own domain, none on the caller's.
    base = int(ros_env["ROS_DOMAIN_ID"])
    used = {int(line.split("ROS_DOMAIN_ID ")[1].rstrip(")"))
            for line in jobs_log.splitlines() if "ROS_DOMAIN_ID" in line}
    assert used == {job_domain(0), job_domain(1)} and base not in used, (used, base)


def test_job_domains_stay_in_the_safe_range(monkeypatch):
    for base in ("0", "57", "100", "101"):
        monkeypatch.setenv("ROS_DOMAIN_ID", base)
        domains = [job_domain(k) for k in range(8)]
        assert len(set(domains)) == 8 and int(base) not in domains
        assert all(1 <= d <= MAX_DOMAIN_ID for d in domains)
