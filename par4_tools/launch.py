"""`par4 launch`: the graph as separate processes, supervised until the trajectory ends.

The venv's own launcher (ros2 launch has no wheels; `make setup` installs it from source where the
archives are present); launch/par4.launch.py starts the same graph (par4_tools.graph) with the
same params files under `ros2 launch`, and ends it the same way.

Recording never steers the robot: a recorder that ends early (SIGINT, SIGTERM, SIGKILL, an
exception) is reported at once on stderr and in the final status line, and
- in real time the control graph keeps running to the end of the trajectory (a real cell must not
  stop, or drop its torque, because a logger died);
- in lockstep the graph is stopped cleanly at once: there nothing moves, and the bag is the run's
  product (the run is deterministic: run it again).

`--namespace cell2` runs the whole cell under /cell2 (its own /cell2/clock); two cells on one
domain then never hear each other. `--nodes a,b` starts only those nodes of the graph: one host's
share of a graph split across machines, each host given the same other arguments (the graph, and
so every node's parameters, are the whole graph's); a share without the trajectory generator runs
until stopped (SIGINT/SIGTERM, exit 0) or a node fails.

Exit status: 0 when the trajectory generator finished and every node stopped cleanly; 1 when a
control node failed or the run timed out; 2 for bad arguments; 3 when only the recording failed
(the recorder ended early; in real time the control run itself completed), so that a script
chaining `par4 launch --bag B && par4 report B` does not take a truncated bag for a whole one.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

from par4_msgs_py.runtime import SHARED_MEMORY
from par4_msgs_py.wiring import CONTROLLER_TYPES, GRAPH_NODES, NODE_CLASSES, cell_namespace

from .compose import parse as parse_compose
from .graph import MODES, GraphConfig, NodeSpec, build, composed_args, run_metadata

STOP_GRACE = 10.0  # s a node gets to exit after SIGINT before SIGTERM, then SIGKILL
RECORDING_INCOMPLETE = 3  # exit status: the recorder ended early, nothing else failed


@dataclass
class Proc:
    spec: NodeSpec
    popen: subprocess.Popen
    log: Path
    members: tuple[str, ...] = ()  # the nodes of a composed process (par4 compose); () = spec's alone

    def holds(self, executable: str) -> bool:
        return executable in (self.members or (self.spec.executable,))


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


def start_composed(specs: list[NodeSpec], log_dir: Path, env: dict[str, str]) -> Proc:
    """The specs' nodes in one `par4 compose` process; its Proc stands for all of them."""
    label = "+".join(s.executable for s in specs)
    log = log_dir / f"{label}.log"
    cmd = [sys.executable, "-m", "par4_tools.compose", *composed_args(specs, log_dir)]
    fh = log.open("w")
    popen = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                             preexec_fn=_die_with_parent)
    fh.close()
    return Proc(NodeSpec(label, namespace=specs[0].namespace), popen, log, tuple(s.executable for s in specs))


def stop(proc: Proc) -> int:
    return stop_together([proc])[0]


def stop_together(procs: Sequence[Proc]) -> list[int]:
    """SIGINT to all of them at once, then wait: a group's stop takes its slowest member's time,
    not the sum. Each gets STOP_GRACE after the SIGINT, then SIGTERM and STOP_GRACE again, then
    SIGKILL."""
    alive = [p for p in procs if p.popen.poll() is None]
    for p in alive:
        p.popen.send_signal(signal.SIGINT)
    for escalate in (lambda p: p.popen.terminate(), lambda p: p.popen.kill()):
        deadline = time.monotonic() + STOP_GRACE
        late = []
        for p in alive:
            try:
                p.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                late.append(p)
        for p in late:
            escalate(p)
        alive = late
    for p in alive:
        p.popen.wait()
    return [p.popen.returncode for p in procs]


def tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _sigint_ok(code: int) -> bool:
    # A node stopped by our SIGINT exits 0; Python's default handler may also leave -2 / 130.
    return code in (0, -signal.SIGINT, 128 + signal.SIGINT)


def middleware_env(cfg: GraphConfig) -> dict[str, str]:
    """What a graph's nodes get on top of the caller's environment (here and in the ROS launch
    file): a lockstep run's nodes keep Fast DDS's shared memory, since that run has no deadline for
    the transport's 333 ms port checks to miss (runtime.middleware_defaults); a PAR4_SHARED_MEMORY
    of the caller's own wins."""
    return {SHARED_MEMORY: "1"} if cfg.mode == "lockstep" and SHARED_MEMORY not in os.environ else {}


def graph_env(cfg: GraphConfig, env: dict[str, str] | None = None) -> dict[str, str]:
    """The nodes' environment: this process's, then `env`, then middleware_env where neither says."""
    out = dict(os.environ, **(env or {}), PYTHONUNBUFFERED="1")
    for key, value in middleware_env(cfg).items():
        out.setdefault(key, value)
    return out


def run_graph(cfg: GraphConfig, log_dir: Path, timeout: float, progress=None,
              only: Collection[str] | None = None, env: dict[str, str] | None = None) -> int:
    """Start, supervise and stop the graph; returns the exit status (see the module doc).

    `only`: start just these of the graph's nodes (one host's share of a graph split across
    machines; the graph, and so every node's parameters, is still built from the whole `cfg`).
    Without the trajectory generator this launcher runs until stopped (SIGINT/SIGTERM, then 0) or
    a node fails."""
    log_dir.mkdir(parents=True, exist_ok=True)
    env = graph_env(cfg, env)
    # Only the main thread may take signals (par4 experiment --jobs runs graphs from worker
    # threads; its main thread stops them through `progress`, which raises KeyboardInterrupt).
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt) if main_thread else None
    # SIGINT too, explicitly: a launcher started as a script's background job (or under nohup)
    # inherits SIGINT ignored, and Python then raises no KeyboardInterrupt; `kill -INT` (or a
    # test's stop) would leave the run going. ros2 launch also takes SIGINT whatever it inherited.
    previous_int = signal.signal(signal.SIGINT, _raise_interrupt) if main_thread else None
    procs: list[Proc] = []
    code = 0
    lost: Proc | None = None  # the recorder, once it has ended early
    generator: Proc | None = None
    try:
        specs = [spec for spec in build(cfg) if only is None or spec.executable in only]
        together = [spec for spec in specs if spec.executable in cfg.compose]
        for spec in specs:
            if spec.executable not in cfg.compose:
                procs.append(start(spec, log_dir, env))
            elif spec is together[0]:  # the composed process starts where its first node would
                procs.append(start_composed(together, log_dir, env) if len(together) > 1
                             else start(spec, log_dir, env))
        # The process whose end is the run's: the trajectory generator's, alone or composed (its
        # path done, it stops the nodes it shares a process with: runtime.end_spin).
        generator = next((p for p in procs if p.holds("trajectory_generator")), None)
        deadline = time.monotonic() + timeout
        while True:
            failed = False
            for p in procs:
                rc = p.popen.poll()
                if rc is None or p is generator or p is lost:
                    continue
                if p.spec.executable == "recorder":
                    lost = p
                    _report_recorder_exit(p, rc, cfg)
                    code = RECORDING_INCOMPLETE
                    continue
                print(f"[par4 launch] {p.spec.executable} exited early with {rc}; last lines:\n{tail(p.log)}",
                      file=sys.stderr)
                failed = True
            if failed:
                return 1
            if lost is not None and cfg.mode == "lockstep":
                break  # the bag is the product of a lockstep run: stop cleanly, now
            rc = generator.popen.poll() if generator is not None else None
            if rc is not None:
                if rc != 0:
                    print(f"[par4 launch] {generator.spec.executable} failed ({rc}):\n{tail(generator.log)}",
                          file=sys.stderr)
                    code = 1
                break
            if time.monotonic() > deadline:
                print(f"[par4 launch] timed out after {timeout:.0f} s", file=sys.stderr)
                return 1
            if progress is not None:
                progress()
            if generator is not None:  # its end ends the run: seen at once, not at the next look
                try:
                    generator.popen.wait(0.1)
                except subprocess.TimeoutExpired:
                    pass
            else:
                time.sleep(0.1)
    except KeyboardInterrupt:
        code = 130 if generator is not None or not procs else code
    finally:
        # The recorder last, so it sees everything. In real time the loop first: torque off at once.
        # In lockstep the auxiliary nodes first: the fault injector's hand-over waits for its
        # readers' acknowledgements, at once with the plant still there, about 2 s (until DDS has
        # noticed) with it gone - 2 s of every experiment run.
        # Each rank's nodes are stopped together.
        ranks = sorted({_stop_rank(p, cfg.mode == "realtime") for p in procs})
        for rank in ranks:
            group = [p for p in procs if _stop_rank(p, cfg.mode == "realtime") == rank]
            for p, rc in zip(group, stop_together(group), strict=True):
                if (code in (0, RECORDING_INCOMPLETE) and not _sigint_ok(rc) and p is not lost
                        and p is not generator):
                    print(f"[par4 launch] {p.spec.executable} stopped with {rc}:\n{tail(p.log)}", file=sys.stderr)
                    code = 1
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
            signal.signal(signal.SIGINT, previous_int)
        if lost is not None and cfg.bag:
            _report_bag_state(Path(cfg.bag))
    return code


def _stop_rank(p: Proc, loop_first: bool) -> int:
    """Stop order, lowest first; equal ranks are stopped together. The recorder is always last,
    and the emulated cell (the hardware a bridge drives) always outlives the loop: stopped with
    it, the loop's last period would have no sample from the cell."""
    exe = p.spec.executable
    if exe == "recorder":
        return 3
    if exe == "cell_emulator":
        return 1 if loop_first else 2
    auxiliary = exe in ("fault_injector", "ik_service", "trajectory_generator")
    if loop_first:
        return 2 if auxiliary else 0
    return 0 if auxiliary else 1


def _report_recorder_exit(p: Proc, rc: int, cfg: GraphConfig) -> None:
    how = f"was killed by {signal.Signals(-rc).name}" if rc < 0 and -rc in signal.valid_signals() else (
        f"exited with {rc}")
    then = ("the control graph keeps running to the end of the trajectory; the bag ends here"
            if cfg.mode == "realtime" else "stopping the lockstep run (its bag is its product)")
    print(f"[par4 launch] RECORDER ENDED EARLY: it {how} at t = {time.time():.3f} s (system time); {then}. "
          f"Last lines of its log:\n{tail(p.log)}", file=sys.stderr)


def _report_bag_state(path: Path) -> None:
    from .bag import needs_repair

    reason = needs_repair(path) if path.exists() else "no bag folder"
    if reason:
        print(f"[par4 launch] the bag {path} is incomplete and needs repair ({reason}): "
              f"run `par4 bag repair {path}`", file=sys.stderr)
    else:
        print(f"[par4 launch] the bag {path} was closed by the recorder but ends where it stopped", file=sys.stderr)


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def add_graph_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", help="scenario YAML (config/scenarios/*.yaml); default nominal")
    parser.add_argument("--controller", choices=CONTROLLER_TYPES, help="override controller_type")
    parser.add_argument("--mode", choices=MODES, default="lockstep")
    parser.add_argument("--params", help="parameter file (default config/par4.yaml)")
    parser.add_argument("--params-overlay", action="append", default=[], metavar="FILE",
                        help="a parameter file loaded after --params, e.g. `par4 identify --out FILE` "
                             "(its node sections win; repeatable)")
    parser.add_argument("--duration", type=float, help="circle duration in s (default: the params file's)")
    parser.add_argument("--drives", choices=("sim", "can", "cell"), default="sim",
                        help="sim: simulated drives; can: CAN bridge + emulated cell (host-only bus); "
                             "cell: CAN bridge on the params file's can.* link (a real cell)")
    parser.add_argument("--compose", default="", metavar="NODES",
                        help="put these nodes in one process (par4 compose), e.g. plant,controller; "
                             f"composable: {', '.join(NODE_CLASSES)}")
    parser.add_argument("--namespace", default="", metavar="NS",
                        help="run the cell under this namespace (e.g. cell2: /cell2/plant, /cell2/par4/..., "
                             "its own /cell2/clock); default: the root, /par4/...")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 launch", description=__doc__.splitlines()[0])
    add_graph_arguments(parser)
    parser.add_argument("--bag", help="record the run to this folder (rosbag2, MCAP)")
    parser.add_argument("--log-dir", default=None, help="node logs (default: <bag>/logs or out/logs)")
    parser.add_argument("--timeout", type=float, default=1800.0, help="wall-clock limit in s")
    parser.add_argument("--nodes", help="start only these nodes of the graph (comma list): one host's share of "
                                        "a graph split across machines; give both hosts the same other arguments")
    args = parser.parse_args(argv)
    only = None
    if args.nodes:
        only = {n.strip() for n in args.nodes.split(",") if n.strip()}
        known = {"recorder", "cell_emulator", *GRAPH_NODES}
        if not only or only - known:
            parser.error(f"--nodes: unknown {sorted(only - known)}; choose from {sorted(known)}")
    try:
        namespace = cell_namespace(args.namespace)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        compose = tuple(parse_compose(args.compose)) if args.compose else ()
    except ValueError as exc:
        parser.error(str(exc))
    cfg = GraphConfig(args.controller, args.scenario, args.mode, args.bag, args.params, args.duration,
                      drives=args.drives, namespace=namespace, compose=compose,
                      overlays=tuple(args.params_overlay))
    cfg.metadata = run_metadata(cfg)
    default_logs = Path(args.bag).parent / (Path(args.bag).name + "_logs") if args.bag else Path("out/logs")
    log_dir = Path(args.log_dir) if args.log_dir else default_logs
    code = run_graph(cfg, log_dir, args.timeout, only=only)
    print(f"[par4 launch] {status_line(code, cfg.mode)} (logs in {log_dir})")
    return code


def status_line(code: int, mode: str) -> str:
    if code == 0:
        return "done"
    if code == RECORDING_INCOMPLETE:
        if mode == "realtime":
            return "done: the control run completed, but the RECORDING IS INCOMPLETE (the recorder ended early)"
        return "FAILED: the recorder ended early, the lockstep run was stopped"
    return "FAILED"
