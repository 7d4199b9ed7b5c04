#!/usr/bin/env python3
"""Safety of the real-time loop (issue 8): watchdog hold over repeated kills of a commander, the
largest applied |tau| after a 0.5 s controller stall and at a real-time start (as ratios to the
steady-state peak), false watchdog trips in a nominal run and while an operator's `ros2` CLI calls
come in. Prints figures, asserts nothing.

    .venv/bin/python bench/bench_safety.py [--kills 20] [--stall-runs 3] [--nominal-seconds 50]
        [--nominal-runs 1] [--nominal-cpus="-1,-1;0,1"] [--nominal-load 0] [--cli-calls 20] [--trace]

1. Watchdog hold: one real-time plant; a small commander process (`--commander`, below) answers
   every joint state with the gravity-holding torque of the start pose (so twenty-odd releases do
   not walk the platform into a soft limit), cycling through 4 values 2 DAC codes apart so that
   the applied effort shows which command is in force. It is enabled over /par4/enable, runs
   ~0.5 s and is SIGKILLed. A probe in this process sees joint states and commands. The last
   command's own period is the first state of the final run of equal non-zero effort (which must
   equal the probe's last command after the drive's DAC); the hold is the number of states after
   it with that effort, i.e. the periods for which the drives still applied a dead commander's
   last command beyond its own.
2. Stall and start: the whole graph in real time recorded to a bag (as test/test_safety_graph.py):
   2 s into the path the controller is SIGSTOPped for 0.5 s, SIGCONTed, re-enabled by an operator
   0.3 s later; judged from the bag against par4_sim.offline.run of the same path and law.
3. Nominal: real-time graph runs (no bag), counted from the plant's /diagnostics and its log, each
   beside idle SCHED_FIFO 80 probes, one pinned to each CPU, that log the machine's own stalls
   (each sleeps 1 ms at a time; a wake-up 10 ms late is that CPU not running anything of ours).
   A trip inside such a stall of at least watchdog_periods - 1 periods is counted apart from the
   false ones: the controller on that CPU could not run, and no bridge can tell that from a crash.
   --nominal-cpus gives "plant CPU, controller CPU" layouts (their `realtime_cpu`; -1 = any;
   default: the config's), ";"-separated: the runs take them in turn, and each layout's totals
   are printed apart.
   --nominal-load K runs K ordinary (SCHED_OTHER) processes beside each run that copy 32 MB
   arrays and multiply matrices: other work on the machine, which the FIFO loop preempts but whose
   caches, memory traffic and host-side throttling it shares.
   With --trace the loop nodes of parts 2 and 3 write event traces into each run's folder
   (par4_msgs_py.trace; a callback over 50 ms leaves every thread's stack in <node>.stalls.txt);
   tools/trace_around.py prints the events around each trip, tools/trace_late.py where each late
   period's round trip went.
4. CLI: a real-time graph run while the real `ros2` CLI asks the controller for a parameter, call
   after call (a new DDS participant each): watchdog trips and controller ticks over one period.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import itertools
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 50))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from bench.cpu_layout import configured_cpus, cpu_overlay  # noqa: E402
from par4_msgs_py.wiring import COMMAND_LAYOUT, DIAGNOSTIC_NAMES, SERVICES, TOPICS  # noqa: E402
from par4_tools.bag import read_all  # noqa: E402

WAIT = 30.0  # s, bound on every wait for a process or a message
CYCLE = 4  # commands in the commander's cycle of values, two DAC codes apart (see commander())
COMMANDER_PRIORITY = 50  # SCHED_FIFO, the controller's (config: controller realtime_priority)
STALL_PATH = 6.0  # s of circle in each stall run (the test's)


def stamp(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def env() -> dict[str, str]:
    return dict(os.environ, PYTHONUNBUFFERED="1")


# ---- the commander: a separate process, `bench_safety.py --commander TAU1 TAU2 TAU3 TAU4` --------
def commander(hold: list[float], code: float) -> int:
    """Publishes on the command topic from the start (so discovery is done) but answers joint
    states only after SIGUSR1; then the n-th answer is hold + (n mod CYCLE - 1.5) x 2 DAC codes
    (`code`: N·m per code). Two applied commands in a row are then equal only if the plant held
    one: to skip CYCLE - 1 answers between two ticks the commander would have to be 15 ms late, and
    the watchdog trips first. On SCHED_FIFO like the controller (same priority), so that it is
    seldom late itself."""
    import rclpy

    from par4_msgs_py.convert import pack
    from par4_msgs_py.runtime import publisher, realtime_scheduling, subscription

    go = threading.Event()
    signal.signal(signal.SIGUSR1, lambda *_: go.set())
    rclpy.init()
    node = rclpy.create_node("bench_commander")
    pub = publisher(node, "torque_command")
    values = [pack(COMMAND_LAYOUT, np.asarray(hold) + (c - (CYCLE - 1) / 2) * 2 * code) for c in range(CYCLE)]
    n = [0]

    def answer(_msg) -> None:
        n[0] += 1
        pub.publish(values[n[0] % CYCLE])

    print("ready", flush=True)
    while not go.is_set():
        rclpy.spin_once(node, timeout_sec=0.05)
    realtime_scheduling(COMMANDER_PRIORITY)
    subscription(node, "joint_states", answer)
    rclpy.spin(node)
    return 0


# ---- the probe: joint states, commands, enable state and diagnostics, seen from this process ------
class Probe:
    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import SetBool

        from par4_msgs_py.runtime import subscription

        rclpy.init()
        self.rclpy, self.SetBool = rclpy, SetBool
        self.node = rclpy.create_node("bench_safety_probe")
        self.lock = threading.Lock()
        self.states: list[tuple[float, np.ndarray]] = []  # (stamp, effort)
        self.commands: list[np.ndarray] = []
        self.enabled: list[tuple[float, bool]] = []  # (wall time received, enabled)
        self.diag: dict[str, dict[str, str]] = {}
        self.record_streams = False
        # The streams only for part 1: a joint-state subscriber here would count towards a graph's
        # wait_for_subscribers and let tick 0 go before the recorder is there.
        self.streams = [subscription(self.node, "joint_states", self.on_state),
                        subscription(self.node, "torque_command", self.on_command)]
        subscription(self.node, "drive_enabled", self.on_enabled)
        self.node.create_subscription(DiagnosticArray, TOPICS["diagnostics"].name, self.on_diag, 100)
        self.client = self.node.create_client(SetBool, SERVICES["enable"].name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.stop = False
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()

    def spin(self) -> None:
        while not self.stop:
            self.executor.spin_once(timeout_sec=0.05)

    def on_state(self, msg) -> None:
        if self.record_streams:
            with self.lock:
                self.states.append((stamp(msg), np.array(msg.effort)))

    def on_command(self, msg) -> None:
        if self.record_streams:
            with self.lock:
                self.commands.append(np.array(msg.data))

    def on_enabled(self, msg) -> None:
        with self.lock:
            self.enabled.append((time.time(), bool(msg.data)))

    def on_diag(self, msg) -> None:
        for st in msg.status:
            self.diag[st.name] = {kv.key: kv.value for kv in st.values}

    def enable(self) -> tuple[bool, str]:
        """The operator's /par4/enable true; the answer is awaited here while the probe spins."""
        if not self.client.wait_for_service(timeout_sec=WAIT):
            return False, "no enable service"
        future = self.client.call_async(self.SetBool.Request(data=True))
        deadline = time.monotonic() + WAIT
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.005)
        res = future.result() if future.done() else None
        return (bool(res.success), res.message) if res else (False, "no answer")

    def wait_for(self, cond, timeout: float = WAIT) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if cond():
                    return True
            time.sleep(0.005)
        return False

    def drop_streams(self) -> None:
        # Not while the spin thread waits on them (rclpy: "destruction was requested").
        self.stop = True
        self.thread.join()
        for sub in self.streams:
            self.node.destroy_subscription(sub)
        self.streams = []
        self.stop = False
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.stop = True
        self.thread.join()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


# ---- 1. watchdog hold over repeated kills -------------------------------------------------------------
def holding_torque() -> np.ndarray:
    """Gravity at the plant's start pose, N·m: a constant command that keeps the platform still."""
    from par4_sim.plant import Plant

    plant = Plant.from_config()
    plant.reset()
    return plant.holding_torque()


def spawn_commander(hold: np.ndarray, code: float, log: Path) -> subprocess.Popen:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--commander", repr(code), *(repr(v) for v in hold.tolist())]
    with log.open("w") as err:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env(), start_new_session=True)


def last_line(path: Path) -> str:
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    return lines[-1][:160] if lines else "no output"


def wait_ready(proc: subprocess.Popen) -> bool:
    line = [""]
    reader = threading.Thread(target=lambda: line.__setitem__(0, proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(WAIT)
    return line[0].strip() == "ready"


def one_hold(states: list[tuple[float, np.ndarray]], last_cmd: np.ndarray, drive) -> tuple[int | None, str]:
    """Periods the last command stayed applied beyond its own period (see the module docstring)."""
    from par4_sim.drives import condition_command

    on = np.array([np.abs(e).max() > 0 for _, e in states])
    if not on.any():
        return None, "no torque seen"
    end = int(np.flatnonzero(on)[-1])  # last state with torque
    start = end
    while start > 0 and on[start - 1] and np.array_equal(states[start - 1][1], states[end][1]):
        start -= 1
    if not np.allclose(states[end][1], condition_command(last_cmd, drive), atol=1e-9):
        return None, ("the final torque is not the probe's last command: the watchdog tripped while the "
                      "commander lived (3 periods late), or its last command reached the probe only")
    if end == len(states) - 1:
        # Either the drives kept it (a watchdog failure) or the probe stopped hearing the plant:
        # how long the states it did get still showed the dead commander's torque tells them apart.
        span_ms = 1e3 * (states[end][0] - states[start][0])
        return None, (f"torque still on at the end of the wait: the last {end - start + 1} states the probe "
                      f"heard, over {span_ms:.0f} ms, carried the dead commander's last command")
    return end - start, ""


def watchdog_hold(kills: int, probe: Probe, log_dir: Path, watchdog_periods: int | None) -> None:
    from par4_control.config import find_params_file, load_node_params
    from par4_sim.drives import DriveParams
    from par4_tools.graph import NodeSpec
    from par4_tools.launch import start, stop

    if kills <= 0:
        return
    drive = DriveParams.from_params(load_node_params("plant"))
    hold = holding_torque()
    code = drive.dac_step * drive.torque_per_volt  # N·m per DAC code
    serial = itertools.count()
    logs: dict[int, Path] = {}

    def spawn() -> subprocess.Popen:
        log = log_dir / f"commander_{next(serial)}.log"
        proc = spawn_commander(hold, code, log)
        logs[proc.pid] = log
        return proc

    overrides: dict[str, object] = {"clock_mode": "realtime", "wait_for_subscribers": [1, 0]}
    if watchdog_periods is not None:
        overrides["watchdog_periods"] = watchdog_periods
    spec = NodeSpec("plant", overrides, [str(Path(find_params_file()).resolve())])
    plant = start(spec, log_dir, env())
    holds: list[int] = []
    notes: Counter[str] = Counter()
    cycle_s: list[float] = []
    cmd: subprocess.Popen | None = None
    nxt: subprocess.Popen | None = spawn()
    attempts = 0
    try:
        while len(cycle_s) < kills and attempts < 2 * kills:  # a commander that fails to start is retried
            attempts += 1
            t_cycle = time.monotonic()
            cmd, nxt = nxt, None
            if not wait_ready(cmd):
                notes[f"commander did not start ({last_line(logs[cmd.pid])})"] += 1
                cmd.kill()
                cmd.wait()
                nxt = spawn()
                continue
            with probe.lock:
                probe.states.clear()
                probe.commands.clear()
                probe.record_streams = True
            cmd.send_signal(signal.SIGUSR1)
            nxt = spawn()  # the next one starts up while this one runs
            answering = probe.wait_for(lambda: len(probe.commands) >= 5)
            ok, why = probe.enable() if answering else (False, "commander never answered")
            for _retry in range(5):
                if ok:
                    break
                time.sleep(0.05)
                ok, why = probe.enable()
            if not ok:
                notes[f"enable refused: {why}"] += 1
            elif not probe.wait_for(lambda: any(np.abs(e).max() > 0 for _, e in probe.states[-20:])):
                notes["enabled but no torque seen"] += 1
            time.sleep(0.5)
            cmd.kill()  # SIGKILL: no goodbye
            cmd.wait()
            until = time.time() + 0.25
            probe.wait_for(lambda: probe.states and probe.states[-1][0] > until)  # noqa: B023 - used at once
            with probe.lock:
                probe.record_streams = False
                states, last = list(probe.states), probe.commands[-1] if probe.commands else None
            if ok and last is not None:
                held, why = one_hold(states, last, drive)
                if held is None:
                    notes[why] += 1
                else:
                    holds.append(held)
            cycle_s.append(time.monotonic() - t_cycle)
        probe.wait_for(lambda: probe.diag.get(DIAGNOSTIC_NAMES["plant"], {}).get("enabled") == "false", 3.0)
    finally:
        for p in (cmd, nxt):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        diag = dict(probe.diag.get(DIAGNOSTIC_NAMES["plant"], {}))
        stop(plant)
    text = (log_dir / "plant.log").read_text(errors="replace")
    trips = text.count("torque off, brakes on: watchdog")
    print(f"watchdog hold: {len(holds)} of {len(cycle_s)} SIGKILLed commanders measured (watchdog_periods "
          f"{diag.get('watchdog_periods', '?')}; plant scheduling: {diag.get('scheduling', '?')}):")
    if holds:
        arr = np.array(holds)
        print(f"  periods the drives still applied the dead commander's last command beyond its own period: "
              f"p50 {np.percentile(arr, 50):.0f}, max {arr.max()} (each: {dict(sorted(Counter(holds).items()))})")
        print(f"  = torque on for {arr.max() + 1} periods at most counting the command's own; watchdog trips "
              f"logged {trips}, plant's watchdog_trips {diag.get('watchdog_trips', '?')}, soft_limit_trips "
              f"{diag.get('soft_limit_trips', '?')}; {np.mean(cycle_s):.2f} s per kill cycle")
    for why, n in notes.items():
        print(f"  not counted: {n} x {why}")


# ---- 2. stall and real-time start, judged from the bag --------------------------------------------------
def stall_run(base: Path, probe: Probe, trace: bool) -> tuple[dict[str, list], dict[str, float], str]:
    """One attacked run; returns the bag, the wall times (s) of path start, first enable, SIGSTOP
    and SIGCONT, and a note. The stall comes 2 s into the path as in the test, but never earlier
    than 1.5 s after the drives were first enabled (on a loaded machine the enable can come late)."""
    from par4_tools.graph import GraphConfig, build
    from par4_tools.launch import start, stop

    cfg = GraphConfig(controller="spd_tde", mode="realtime", bag=str(base / "bag"), duration=STALL_PATH)
    with probe.lock:
        probe.enabled.clear()
    environ = dict(env(), PAR4_TRACE_DIR=str(base / "trace")) if trace else env()
    procs = [start(spec, base, environ) for spec in build(cfg)]
    by_name = {p.spec.executable: p for p in procs}
    times: dict[str, float] = {}
    note = ""
    try:
        ctrl = by_name["controller"].popen
        log = base / "trajectory_generator.log"
        deadline = time.monotonic() + 2 * WAIT
        found = None
        while found is None and time.monotonic() < deadline:
            found = re.search(r"reference published: start ([\d.]+) s", log.read_text())
            time.sleep(0.05)
        if found is None:
            return read_all(base / "bag"), times, "no plan"
        times["path"] = float(found.group(1))
        if not probe.wait_for(lambda: any(on for _, on in probe.enabled), 2 * WAIT):
            note = "never enabled"
        else:
            times["enable"] = next(t for t, on in probe.enabled if on)
        at = max(times["path"] + 2.0, times.get("enable", 0.0) + 1.5)
        time.sleep(max(0.0, at - time.time()))
        times["stop"] = time.time()
        ctrl.send_signal(signal.SIGSTOP)
        time.sleep(0.5)
        ctrl.send_signal(signal.SIGCONT)
        times["cont"] = time.time()
        time.sleep(0.3)
        ok, why = probe.enable()
        for _retry in range(20):
            if ok:
                break
            time.sleep(0.1)
            ok, why = probe.enable()
        if not ok:
            note = f"operator's re-enable refused: {why}"
        time.sleep(1.5)
    finally:
        for p in sorted(procs, key=lambda p: p.spec.executable == "recorder"):
            stop(p)
    return read_all(base / "bag"), times, note


def stall_and_start(runs: int, probe: Probe, out: Path, trace: bool = False) -> None:
    from par4_sim import offline

    if runs <= 0:
        return
    sim = offline.run("spd_tde", None, duration=STALL_PATH)
    steady = np.abs(sim.tau[sim.t > 1.0]).max()
    lockstep_start = np.abs(sim.tau[sim.t <= 0.5]).max()
    print(f"stall and start ({runs} real-time graph runs, {STALL_PATH:.0f} s circle, SPD-TDE): lockstep "
          f"steady-state peak (t > 1 s) {steady:.3f} N·m, lockstep start peak (t <= 0.5 s) {lockstep_start:.3f} N·m")
    stall_r, start_r, start_l = [], [], []
    tripped_early = 0  # runs whose drives tripped before the stall: a false trip at the start
    for i in range(runs):
        base = out / f"run{i + 1}"
        base.mkdir(parents=True, exist_ok=True)
        try:
            bag, times, note = stall_run(base, probe, trace)
            js = bag[TOPICS["joint_states"].name]
            t = np.array([stamp(m) for m in js])
            effort = np.array([m.effort for m in js])
            on = np.abs(effort).max(axis=1) > 0
            first = int(np.flatnonzero(on)[0])  # the release: the first period with torque
            path_start = stamp(bag[TOPICS["reference"].name][0])
            # Enable to half a second into the path; when the enable came later than that, its own
            # first half second (then a re-entry into a moving plan, said in the line).
            window = (t >= t[first]) & (t <= max(path_start, t[first]) + 0.5)
            start_peak = np.abs(effort[window]).max()
            ticks = np.array([m.data[0] for m in bag[TOPICS["controller_state"].name]])
            # The controller's silence around the SIGSTOP: the largest gap between its ticks there.
            near = np.flatnonzero((ticks[:-1] >= times["stop"] - 0.1) & (ticks[:-1] <= times["cont"]))
            gap = int(near[np.argmax(np.diff(ticks)[near])])
            stalled = ticks[gap + 1] - ticks[gap]
            after = t > ticks[gap + 1]  # from its first tick after SIGCONT on
            stall_peak = np.abs(effort[after]).max()
            release = int(np.flatnonzero(after & on)[0])  # torque again after the operator's enable
            peak_at = t[int(np.flatnonzero(after)[0]) + int(np.argmax(np.abs(effort[after]).max(axis=1)))] - t[release]
            before = (t > path_start + 1.0) & (t < times["stop"])  # the undisturbed stretch before the stall
            before_peak = np.abs(effort[before]).max() if before.any() else float("nan")
            enabled = [m.data for m in bag[TOPICS["drive_enabled"].name]]
            late_start = t[first] - path_start
            # A trip before the SIGSTOP is a false one (the drives were off before the stall came).
            early = [float(m.group(1)) - times["stop"] for m in re.finditer(
                r"\[ERROR\] \[([\d.]+)\] \[plant\]: torque off, brakes on: watchdog",
                (base / "plant.log").read_text(errors="replace")) if float(m.group(1)) < times["stop"]]
            slow = re.findall(r"tick took ([\d.]+) ms", (base / "controller.log").read_text(errors="replace"))
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the bench goes on
            print(f"  run {i + 1}: failed ({exc!r}); logs in {base}")
            continue
        stall_r.append(stall_peak / steady)
        start_r.append(start_peak / steady)
        start_l.append(start_peak / lockstep_start)
        print(f"  run {i + 1}: stall (controller silent {stalled * 1e3:.0f} ms) -> largest |tau| after it "
              f"{stall_peak:.3f} N·m = {stall_r[-1]:.2f}x steady, {peak_at:+.2f} s from the release (path +1 s to "
              f"the stall: {before_peak / steady:.2f}x); start (enable to path +0.5 s) {start_peak:.3f} "
              f"N·m = {start_r[-1]:.2f}x steady, {start_l[-1]:.2f}x lockstep start (released {late_start:+.2f} s from "
              f"the path start); drive_enabled in the bag "
              f"{''.join('1' if e else '0' for e in enabled)}{'; ' + note if note else ''}")
        tripped_early += bool(early)
        slow = [ms for ms in slow if float(ms) < 0.9 * stalled * 1e3]  # not the tick the SIGSTOP fell in
        if early or slow:
            trips = ", ".join(f"{e:+.2f}" for e in early) or "-"
            print(f"  run {i + 1}: watchdog trips before the SIGSTOP at {trips} s from it; controller ticks "
                  f"over a period: {', '.join(slow) or '-'} ms (logs in {base})")
        if late_start > 0.5:
            print(f"  run {i + 1}: released after path start + 0.5 s: its start window is the release's first 0.5 s")
    if stall_r:
        print(f"  max over {len(stall_r)} runs: after the stall {max(stall_r):.2f}x steady; at the start "
              f"{max(start_r):.2f}x steady, {max(start_l):.2f}x the lockstep start (target <= 1.2x); "
              f"a watchdog trip before the stall in {tripped_early} of {len(stall_r)}")


# ---- 3. nominal real-time run -------------------------------------------------------------------------------
def host_stalls(seconds: float, cpu: int) -> int:
    """`bench_safety.py --host-stalls S --cpu N`: an idle process pinned to CPU N on SCHED_FIFO 80
    (above every node) sleeps 1 ms at a time for S seconds and prints each wake-up more than 5 ms
    late, as `start end` in system-clock seconds (the nodes' log stamps). Such a gap is that CPU not
    running at all (on this VM: the hypervisor holding the virtual CPU, or throttling the VM), and
    whatever else was on it stopped with it. One such process per CPU."""
    with contextlib.suppress(OSError):
        os.sched_setaffinity(0, {cpu})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    end = time.monotonic() + seconds
    prev, prev_wall = time.monotonic(), time.time()
    while prev < end:
        time.sleep(0.001)
        now, wall = time.monotonic(), time.time()
        if now - prev - 0.001 > 0.005:
            print(f"{prev_wall + 0.001:.6f} {wall:.6f}", flush=True)
        prev, prev_wall = now, wall
    return 0


def load_worker(seconds: float) -> int:
    """`bench_safety.py --load-worker S`: other work for S seconds (memory copies and matrix products)."""
    a, b = np.ones(4 << 20), np.empty(4 << 20)
    m = np.random.default_rng(0).random((300, 300))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        np.copyto(b, a)
        m = m @ m
        m /= np.abs(m).max()
    return 0


def explained(trip: float, stalls: list[tuple[float, float]], watchdog: int, period: float) -> bool:
    """A trip is the host's doing when a stall that alone outlasts the watchdog's tolerance minus
    one period (the commander's CPU not running for that long) overlaps the silence before it."""
    return any(e - s >= (watchdog - 1) * period and s <= trip and e >= trip - (watchdog + 1) * period
               for s, e in stalls)


def cpu_overlays(cpus: tuple[int, int], log_dir: Path) -> tuple[str, ...]:
    """The loop nodes on `cpus` as an operator would put them there: an overlay file (() = the config's)."""
    text = cpu_overlay(cpus)
    if not text:
        return ()
    (log_dir / "cpus.yaml").write_text(text)
    return (str(log_dir / "cpus.yaml"),)


def nominal(seconds: float, runs: int, probe: Probe, out: Path, trace: bool = False,
            layouts: tuple[tuple[int, int], ...] = (), load: int = 0) -> None:
    from par4_control.config import sample_time
    from par4_tools.graph import GraphConfig
    from par4_tools.launch import run_graph

    layouts = layouts or (configured_cpus(),)
    every = {cpus: Counter() for cpus in layouts}
    for run in range(1, runs + 1):
        cpus = layouts[(run - 1) % len(layouts)]
        totals = every[cpus]
        log_dir = out / f"run{run}"
        log_dir.mkdir()
        probe.diag.clear()
        stalls = [subprocess.Popen([sys.executable, __file__, "--host-stalls", str(seconds + 10), "--cpu", str(cpu)],
                                   stdout=subprocess.PIPE, text=True, env=env())
                  for cpu in sorted(os.sched_getaffinity(0))]
        others = [subprocess.Popen([sys.executable, __file__, "--load-worker", str(seconds + 60)],
                                   stdout=subprocess.DEVNULL, env=env()) for _ in range(load)]
        traces = {"PAR4_TRACE_DIR": str(log_dir / "trace")} if trace else None  # par4_msgs_py.trace
        cfg = GraphConfig(controller="spd_tde", mode="realtime", duration=seconds,
                          overlays=cpu_overlays(cpus, log_dir))
        try:
            code = run_graph(cfg, log_dir, timeout=5 * seconds + 120, env=traces)
        finally:
            for p in others:
                p.kill()
                p.wait()
        gaps = [tuple(map(float, line.split())) for p in stalls
                for line in p.communicate(timeout=WAIT + seconds)[0].split("\n") if line.strip()]
        (log_dir / "host_stalls.txt").write_text("".join(f"{s:.6f} {e:.6f}\n" for s, e in sorted(gaps)))
        lengths = [(e - s) * 1e3 for s, e in gaps]
        over5, over10, worst = len(lengths), sum(g > 10 for g in lengths), max(lengths, default=0.0)
        plant = dict(probe.diag.get(DIAGNOSTIC_NAMES["plant"], {}))
        ctrl = dict(probe.diag.get(DIAGNOSTIC_NAMES["controller"], {}))
        text = (log_dir / "plant.log").read_text(errors="replace")
        trips_log = text.count("torque off, brakes on: watchdog")
        end = re.search(r"stopping at t = [\d.]+ s after (\d+) ticks", text)
        path = re.search(r"reference published: start ([\d.]+) s",
                         (log_dir / "trajectory_generator.log").read_text(errors="replace"))
        trip_at = [float(m.group(1)) for m in re.finditer(
            r"\[ERROR\] \[([\d.]+)\] \[plant\]: torque off, brakes on: watchdog", text)]
        ticks = int(end.group(1)) if end else int(plant.get("ticks", "0"))
        late = int(plant.get("late_commands", "0"))
        trips = max(int(plant.get("watchdog_trips", "0")), trips_log)
        excused = int(plant.get("excused_periods", "0"))
        wd, period = int(plant.get("watchdog_periods", "3")), sample_time()
        by_host = sum(explained(t, gaps, wd, period) for t in trip_at)
        totals.update(ticks=ticks, late=late, trips=trips, by_host=by_host, excused=excused, over5=over5,
                      over10=over10, runs=1)
        per = 10000 / max(ticks, 1)
        print(f"nominal real time, run {run} of {runs} ({seconds:.0f} s of circle, SPD-TDE, plant CPU {cpus[0]}, "
              f"controller CPU {cpus[1]} (-1 = any), {load} other processes"
              f"{'' if code == 0 else f'; run FAILED ({code})'}): {ticks} ticks")
        print(f"  watchdog trips: {trips} = {trips * per:.1f} per 10,000 periods, {by_host} of them inside a host "
              f"stall of >= {wd - 1} periods; periods without a fresh command: {late} = {late * per:.1f} per 10,000 "
              f"(at the last /diagnostics); excused (the bridge itself late): {excused}")
        print(f"  host stalls seen by idle SCHED_FIFO 80 probes (one per CPU) meanwhile: {over5} > 5 ms, "
              f"{over10} > 10 ms, longest {worst:.1f} ms")
        if trip_at and trace:
            print(f"  loop events around each: .venv/bin/python tools/trace_around.py {log_dir / 'trace'}")
        if trip_at and path:
            print(f"  trips at {', '.join(f'{t - float(path.group(1)):+.2f}' for t in trip_at)} s from the path "
                  "start; the drives stay off after one (latched until enable), so the periods after it were not "
                  "exposed")
        print(f"  scheduling: plant {plant.get('scheduling', '?')}; controller {ctrl.get('scheduling', '?')}; "
              f"plant period p99 {plant.get('period_ms_p99', '?')} ms, state -> command p99 "
              f"{plant.get('state_to_command_us_p99', '?')} us, controller tick p99 "
              f"{ctrl.get('compute_us_p99', '?')} us (last 10 s)")
    for cpus, totals in every.items():
        if totals["runs"] < 2:
            continue
        per = 10000 / max(totals["ticks"], 1)
        false = totals["trips"] - totals["by_host"]
        where = "" if len(every) == 1 else f" with plant CPU {cpus[0]}, controller CPU {cpus[1]}"
        print(f"nominal, all {totals['runs']} runs{where}: {totals['ticks']} periods; watchdog trips "
              f"{totals['trips']}, inside host stalls {totals['by_host']}, others (false trips) {false} = "
              f"{false * per:.2f} per 10,000; without a fresh command {totals['late'] * per:.1f} per 10,000; "
              f"excused {totals['excused']}; host stalls > 10 ms {totals['over10']}")


# ---- 4. an operator's CLI during a real-time run --------------------------------------------------------
def cli_calls(calls: int, probe: Probe, out: Path, trace: bool = False) -> None:
    """A real-time graph run (no bag) while the real `ros2` CLI asks the controller for a parameter
    `calls` times, one call after the other and at most every 0.5 s, from the drives' enable on
    (`ros2 param get --no-daemon`: a new DDS participant each, as an operator's shell makes).
    Counts the plant's watchdog trips and the controller's ticks over one period: new participants
    must not stall the loop."""
    from par4_tools.graph import GraphConfig
    from par4_tools.launch import run_graph

    if calls <= 0:
        return
    ros2 = shutil.which("ros2") or str(Path(sys.executable).with_name("ros2"))
    if not Path(ros2).exists():
        print("cli: no ros2 CLI on this machine (make ros2-tools installs it from source archives)")
        return
    log_dir = out / "run"
    log_dir.mkdir()
    seconds = 2.0 * calls + 8.0  # a call takes about a second (a Python process, discovery)
    with probe.lock:
        probe.enabled.clear()
    answers: list[tuple[int, float]] = []  # (exit status, s for the call)
    refusals: Counter[str] = Counter()

    def operator() -> None:
        if not probe.wait_for(lambda: any(on for _, on in probe.enabled), 2 * WAIT):
            return
        for _ in range(calls):
            t0 = time.monotonic()
            done = subprocess.run([ros2, "param", "get", "--no-daemon", "/controller", "controller_type"],
                                  env=env(), capture_output=True, text=True, timeout=WAIT)
            answers.append((done.returncode, time.monotonic() - t0))
            if done.returncode:
                refusals[(done.stderr.strip() or done.stdout.strip() or "no output").splitlines()[-1][:120]] += 1
            time.sleep(max(0.0, 0.5 - (time.monotonic() - t0)))

    asking = threading.Thread(target=operator, daemon=True)
    asking.start()
    traces = {"PAR4_TRACE_DIR": str(log_dir / "trace")} if trace else None
    code = run_graph(GraphConfig(controller="spd_tde", mode="realtime", duration=seconds), log_dir,
                     timeout=5 * seconds + 120, env=traces)
    asking.join(WAIT)
    plant = (log_dir / "plant.log").read_text(errors="replace")
    trips = plant.count("torque off, brakes on: watchdog")
    slow = re.findall(r"tick took ([\d.]+) ms", (log_dir / "controller.log").read_text(errors="replace"))
    ok = sum(rc == 0 for rc, _ in answers)
    took = sorted(t for _, t in answers)
    print(f"cli: {len(answers)} `ros2 param get` calls during {seconds:.0f} s of real time "
          f"({ok} answered, p50 {1e3 * took[len(took) // 2] if took else float('nan'):.0f} ms each"
          f"{'' if code == 0 else f'; run FAILED ({code})'}): watchdog trips {trips}; controller ticks over a "
          f"period: {len(slow)}{' (' + ', '.join(slow) + ' ms)' if slow else ''}")
    for why, n in refusals.items():
        print(f"  not answered: {n} x {why}")


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--stall-runs", type=int, default=3)
    ap.add_argument("--nominal-seconds", type=float, default=50.0)
    ap.add_argument("--nominal-runs", type=int, default=1)
    ap.add_argument("--nominal-cpus", default="", help='nominal runs: "plant,controller" CPU layouts taken in '
                    "turn, \";\"-separated (-1 = any; default: the config's)")
    ap.add_argument("--nominal-load", type=int, default=0, help="nominal runs: this many other busy processes")
    ap.add_argument("--load-worker", type=float, help=argparse.SUPPRESS)  # one of them, for S seconds
    ap.add_argument("--cli-calls", type=int, default=20, help="part 4: `ros2 param get` calls during a run")
    ap.add_argument("--host-stalls", type=float, help=argparse.SUPPRESS)  # the stall probe's seconds
    ap.add_argument("--cpu", type=int, default=0, help=argparse.SUPPRESS)  # and its CPU
    ap.add_argument("--trace", action="store_true", help="stall and nominal runs: the loop nodes write event traces")
    ap.add_argument("--watchdog-periods", type=int, help="part 1 only: override the plant's (default: config)")
    ap.add_argument("--commander", type=float, nargs=5, help=argparse.SUPPRESS)  # code, tau x 4
    args = ap.parse_args()
    if args.commander:
        return commander(args.commander[1:], args.commander[0])
    if args.host_stalls:
        return host_stalls(args.host_stalls, args.cpu)
    if args.load_worker:
        return load_worker(args.load_worker)
    out = REPO / "out" / "bench_safety"
    out.mkdir(parents=True, exist_ok=True)
    # One invocation at a time: a second one would empty the folders the first one's graphs write.
    lock = (out / ".lock").open("w")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        print(f"bench_safety: another invocation is running (it holds {out / '.lock'})", file=sys.stderr)
        return 1
    t0 = time.monotonic()

    def fresh(name: str) -> Path:
        shutil.rmtree(out / name, ignore_errors=True)
        (out / name).mkdir()
        return out / name

    print(f"bench_safety: ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, {load()} at start")
    probe = Probe()
    try:
        watchdog_hold(args.kills, probe, fresh("hold"), args.watchdog_periods)
        probe.drop_streams()
        stall_and_start(args.stall_runs, probe, fresh("stall"), args.trace)
        layouts = tuple(tuple(int(c) for c in part.split(",")) for part in args.nominal_cpus.split(";") if part)
        nominal(args.nominal_seconds, args.nominal_runs, probe, fresh("nominal"), args.trace, layouts,
                args.nominal_load)
        cli_calls(args.cli_calls, probe, fresh("cli"), args.trace)
    finally:
        probe.close()
    print(f"bench_safety: {time.monotonic() - t0:.0f} s wall, {load()} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
