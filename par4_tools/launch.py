"""`par4 launch`: the graph as separate processes, supervised until the trajectory ends.

ros2 launch has no wheels, so this is the venv's launcher; launch/par4.launch.py starts the same
graph (par4_tools.graph) on a ROS install. Exit status: 0 when the trajectory generator finished
and every node stopped cleanly, 1 when a node failed or the run timed out, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .graph import MODES, GraphConfig, NodeSpec, build, run_metadata

STOP_GRACE = 10.0  # s a node gets to exit after SIGINT before SIGTERM, then SIGKILL


@dataclass
class Proc:
    spec: NodeSpec
    popen: subprocess.Popen
    log: Path


def _die_with_parent() -> None:
    """Child side: get SIGTERM if the launcher dies, so no node outlives a killed launch."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def start(spec: NodeSpec, log_dir: Path, env: dict[str, str]) -> Proc:
    log = log_dir / f"{spec.executable}.log"
    cmd = [sys.executable, "-m", spec.module, *spec.ros_args(log_dir)]
    fh = log.open("w")
    popen = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                             preexec_fn=_die_with_parent)
    fh.close()
    return Proc(spec, popen, log)


def stop(proc: Proc) -> int:
    if proc.popen.poll() is None:
        proc.popen.send_signal(signal.SIGINT)
        try:
            proc.popen.wait(STOP_GRACE)
        except subprocess.TimeoutExpired:
            proc.popen.terminate()
            try:
                proc.popen.wait(STOP_GRACE)
            except subprocess.TimeoutExpired:
                proc.popen.kill()
                proc.popen.wait()
    return proc.popen.returncode


def tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _sigint_ok(code: int) -> bool:
    # A node stopped by our SIGINT exits 0; Python's default handler may also leave -2 / 130.
    return code in (0, -signal.SIGINT, 128 + signal.SIGINT)


def run_graph(cfg: GraphConfig, log_dir: Path, timeout: float, progress=None) -> int:
    """Start, supervise and stop the graph; returns the exit status."""
    log_dir.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    procs: list[Proc] = []
    code = 0
    try:
        for spec in build(cfg):
            procs.append(start(spec, log_dir, env))
        generator = next(p for p in procs if p.spec.executable == "trajectory_generator")
        deadline = time.monotonic() + timeout
        while True:
            for p in procs:
                rc = p.popen.poll()
                if rc is not None and p is not generator:
                    print(f"[par4 launch] {p.spec.executable} exited early with {rc}; last lines:\n{tail(p.log)}",
                          file=sys.stderr)
                    return 1
            rc = generator.popen.poll()
            if rc is not None:
                if rc != 0:
                    print(f"[par4 launch] trajectory_generator failed ({rc}):\n{tail(generator.log)}", file=sys.stderr)
                    code = 1
                break
            if time.monotonic() > deadline:
                print(f"[par4 launch] timed out after {timeout:.0f} s", file=sys.stderr)
                return 1
            if progress is not None:
                progress()
            time.sleep(0.1)
    except KeyboardInterrupt:
        code = 130
    finally:
        # Stop the controller-side nodes first, the recorder last, so it sees everything.
        for p in sorted(procs, key=lambda p: p.spec.executable == "recorder"):
            rc = stop(p)
            if code == 0 and not _sigint_ok(rc) and p.spec.executable != "trajectory_generator":
                print(f"[par4 launch] {p.spec.executable} stopped with {rc}:\n{tail(p.log)}", file=sys.stderr)
                code = 1
        signal.signal(signal.SIGTERM, previous)
    return code


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def add_graph_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", help="scenario YAML (config/scenarios/*.yaml); default nominal")
    parser.add_argument("--controller", choices=("pd", "spd", "spd_tde"), help="override controller_type")
    parser.add_argument("--mode", choices=MODES, default="lockstep")
    parser.add_argument("--params", help="parameter file (default config/par4.yaml)")
    parser.add_argument("--duration", type=float, help="circle duration in s (default: the params file's)")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 launch", description=__doc__.splitlines()[0])
    add_graph_arguments(parser)
    parser.add_argument("--bag", help="record the run to this folder (rosbag2, MCAP)")
    parser.add_argument("--log-dir", default=None, help="node logs (default: <bag>/logs or out/logs)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="wall-clock limit in s")
    args = parser.parse_args(argv)
    cfg = GraphConfig(args.controller, args.scenario, args.mode, args.bag, args.params, args.duration)
    cfg.metadata = run_metadata(cfg)
    default_logs = Path(args.bag).parent / (Path(args.bag).name + "_logs") if args.bag else Path("out/logs")
    log_dir = Path(args.log_dir) if args.log_dir else default_logs
    code = run_graph(cfg, log_dir, args.timeout)
    print(f"[par4 launch] {'done' if code == 0 else 'FAILED'} (logs in {log_dir})")
    return code
