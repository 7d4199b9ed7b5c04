"""Plant speed: the simulator core free-running against an in-process PD loop (no ROS), with the
integrator's two implementations (par4_sim.model: python, the reference, and compiled,
par4_sim._plant_core) and the cost floor, in one run.

    .venv/bin/python bench/bench_plant.py [--seconds 10] [--repeat 3] [--hold | --circle | --stops]

--hold: PD holding the initial pose (the default); --circle: PD tracking the paper's circle (IK
reference precomputed); --stops: all four drives at full torque, so the arms rest on their end
stops (every sub-step then runs as model.end_stop_substeps shorter ones).

The cost floor is Pinocchio's own dynamics alone: after each period of the compiled run, as many
pin::constraintDynamics calls as the integrator made in it (counted by the compiled core), at
that period's last configuration, back to back in C++ with nothing else (timed apart from the
period itself). Each period is timed alone, by one pair of clock reads around Plant.step; a
time.process_time() read is a system call on some VMs (1.1-1.7 us on this one), so one read's cost,
measured at the start, is taken off each period's CPU time. Prints, best of --repeat runs, per
backend: us per internal step and per control period, the real-time factor (wall clock / CPU time:
other load on the machine slows the former), the share of the period spent in Integrator.advance
(compiled: in the drive chain's compiled period, integrator included; from a shorter run of its own
that also times it inside each period), and the
closure error at the end; then the floor and the ratios (plant / floor, python / compiled), and whether the two
backends gave the same states bit for bit. Plain figures, no assertions.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from par4_control.config import load_node_params  # noqa: E402
from par4_control.kinematics import Robot, solve_ik  # noqa: E402
from par4_sim.model import compiled_backend  # noqa: E402
from par4_sim.plant import Plant  # noqa: E402

KP, KD = 650.0, 6.0  # N·m/rad, N·m·s/rad: the PD of config controller.kp / kd, rounded


INNER = {"python": "Integrator.advance", "compiled": "drive chain + integrator, compiled,"}


def reference(params: dict, n: int, circle: bool) -> np.ndarray:
    pose0 = np.asarray(params["initial_pose"], dtype=float)
    if not circle:
        return np.tile(solve_ik(Robot.from_params(params), pose0).q[0], (n, 1))
    t = np.arange(1, n + 1) * float(params["sample_time"])
    w, r = 0.2 * np.pi, 0.1
    poses = np.stack([r * np.cos(w * t), r * np.sin(w * t), np.full(n, -0.5), np.zeros(n)], axis=1)
    return solve_ik(Robot.from_params(params), poses).q


def clock_cost() -> float:
    """s per time.process_time() call (a system call on some VMs: 1.7 us on this one), the median
    of 21 blocks of 2000: one such call's cost falls inside each timed period and is taken off."""
    f, blocks = time.process_time, []
    for _ in range(21):
        t = time.perf_counter()
        for _ in range(2000):
            f()
        blocks.append((time.perf_counter() - t) / 2000)
    return float(np.median(blocks))


class Run:
    """One free run of the plant with one backend: times, and for the compiled one the floor,
    measured period by period right after each period (so that a burst of other load on the
    machine hits both alike). share=True also times Integrator.advance inside each period (its
    own clock reads then add to the period, so such a run gives only the share)."""

    def __init__(self, backend: str, seconds: float, circle: bool, stops: bool, share: bool = False,
                 clock: float = 0.0) -> None:
        params = dict(load_node_params("plant"), dynamics_backend=backend)
        plant = Plant(params, seed=0)
        n = int(round(seconds / plant.sample_time))
        q_ref = reference(params, n, circle)
        s = plant.reset()
        if stops:  # onto the stops first (100 periods, 0.5 s), then time resting on them
            for _ in range(100):
                s = plant.step(np.full(4, 95.0))
        it, drives = plant.backend.integrator, plant.backend
        # The integrator's share of the period; on the compiled path the drive chain's period with
        # it (SimBackend._advance_compiled: one call into the core).
        owner, name = (drives, "_advance_compiled") if drives._drive is not None else (it, "advance")
        inner, advance = [0.0], getattr(owner, name)

        def timed(*args: object) -> None:
            t = time.perf_counter()
            advance(*args)
            inner[0] += time.perf_counter() - t

        if share:
            setattr(owner, name, timed)
        core = it._core
        calls = core.dynamics_calls if core is not None else 0
        self.calls = 0
        states, cpu, wall, floor = [], 0.0, 0.0, 0.0
        cpu_clock, wall_clock = time.process_time, time.perf_counter
        for k in range(n):
            tau = np.full(4, 95.0) if stops else KP * (q_ref[k] - s.q) - KD * s.qd
            c0 = cpu_clock()
            w0 = wall_clock()
            s = plant.step(tau)
            w1 = wall_clock()
            c1 = cpu_clock()
            cpu += c1 - c0 - clock  # about one process_time call lies inside [c0, c1]
            wall += w1 - w0
            if core is not None:  # the same number of bare constraintDynamics calls, now
                made = core.dynamics_calls - calls
                calls += made
                self.calls += made
                c2 = cpu_clock()
                core.dynamics_only(made)
                floor += cpu_clock() - c2 - clock
            states.append(s.q_true)
        self.wall, self.cpu, self.floor = wall, cpu, floor
        self.inner, self.n, self.closure = inner[0], n, plant.closure_error()
        self.states = np.array(states)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--hold", action="store_true", help="hold the initial pose (the default)")
    mode.add_argument("--circle", action="store_true", help="track the circle instead of holding a pose")
    mode.add_argument("--stops", action="store_true", help="full torque: rest on the end stops")
    args = ap.parse_args()
    params = load_node_params("plant")
    period, steps = float(params["sample_time"]), int(params["internal_steps"])
    name = "circle" if args.circle else "on the end stops" if args.stops else "hold"
    ok, what = compiled_backend()
    print(f"plant bench: {name}, {args.seconds:g} s simulated, T = {period * 1e3:g} ms, {steps} internal "
          f"steps, best of {args.repeat} (wall / CPU time)")
    backends = ["python", "compiled"] if ok else ["python"]
    if not ok:
        print(f"  (compiled backend unavailable: {what})")
    clock = clock_cost()
    print(f"  (a process_time() call costs {clock * 1e6:.2f} us here: one per period is taken off the CPU "
          "figures; the integrator's share comes from a run of its own, timed inside)")
    best: dict[str, Run] = {}
    shares: dict[str, Run] = {}
    for _ in range(args.repeat):  # interleaved, so that a burst of other load hits both alike
        for b in backends:
            r = Run(b, args.seconds, args.circle, args.stops, clock=clock)
            if b not in best or r.cpu < best[b].cpu:
                best[b] = r
    for b in backends:
        r = best[b]
        n = r.n
        shared = shares[b] = Run(b, min(args.seconds, 5.0), args.circle, args.stops, share=True, clock=clock)
        print(f"  {b:8s} us per internal step : {r.wall / n / steps * 1e6:8.1f} / {r.cpu / n / steps * 1e6:8.1f}")
        print(f"  {b:8s} us per control period: {r.wall / n * 1e6:8.1f} / {r.cpu / n * 1e6:8.1f}"
              f"   ({INNER[b]} {100 * shared.inner / shared.wall:.0f} % of the wall time)")
        print(f"  {b:8s} real-time factor     : {period * n / r.wall:8.1f} / {period * n / r.cpu:8.1f}")
        print(f"  {b:8s} closure error at end : {r.closure:.2e} m")
    if not ok:
        return
    py, cc = best["python"], best["compiled"]
    fl, n = cc.floor, cc.n
    print(f"  floor    us per control period: {'':8s}   {fl / n * 1e6:8.1f}   "
          f"({cc.calls / n:.2f} constraintDynamics calls per period, {fl / cc.calls * 1e6:.1f} us each)")
    print(f"  ratios (CPU time): compiled plant / floor {cc.cpu / fl:.2f}, compiled drive period / "
          f"floor {shares['compiled'].inner / shares['compiled'].floor:.2f} (its own run, wall / CPU), "
          f"python / compiled {py.cpu / cc.cpu:.1f}")
    same = np.array_equal(py.states, cc.states)
    print(f"  python and compiled states bit-identical: {'yes' if same else 'NO'}"
          + ("" if same else f" (max |dq| {np.abs(py.states - cc.states).max():.1e} rad)"))


if __name__ == "__main__":
    main()
