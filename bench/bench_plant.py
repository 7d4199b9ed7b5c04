"""Plant speed: the simulator core free-running against an in-process PD loop (no ROS).

    .venv/bin/python bench/bench_plant.py [--seconds 10] [--repeat 3] [--hold | --circle | --stops]

--hold: PD holding the initial pose (the default); --circle: PD tracking the paper's circle (IK
reference precomputed); --stops: all four drives at full torque, so the arms rest on their end
stops (every sub-step then runs as model.end_stop_substeps shorter ones). Prints the best of
--repeat runs: us per internal step, us per control period and the real-time factor (by wall clock
and by CPU time: other load on the machine slows the former), plus the closure error at the end.
Plain figures, no assertions.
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
from par4_sim.plant import Plant  # noqa: E402

KP, KD = 650.0, 6.0  # N·m/rad, N·m·s/rad: the PD of config controller.kp / kd, rounded


def reference(params: dict, n: int, circle: bool) -> np.ndarray:
    pose0 = np.asarray(params["initial_pose"], dtype=float)
    if not circle:
        return np.tile(solve_ik(Robot.from_params(params), pose0).q[0], (n, 1))
    t = np.arange(1, n + 1) * float(params["sample_time"])
    w, r = 0.2 * np.pi, 0.1
    poses = np.stack([r * np.cos(w * t), r * np.sin(w * t), np.full(n, -0.5), np.zeros(n)], axis=1)
    return solve_ik(Robot.from_params(params), poses).q


def run(seconds: float, circle: bool, stops: bool = False) -> tuple[float, float, int, float]:
    params = load_node_params("plant")
    plant = Plant(params, seed=0)
    n = int(round(seconds / plant.sample_time))
    q_ref = reference(params, n, circle)
    s = plant.reset()
    if stops:  # onto the stops first (100 periods, 0.5 s), then time resting on them
        for _ in range(100):
            s = plant.step(np.full(4, 95.0))
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n):
        s = plant.step(np.full(4, 95.0) if stops else KP * (q_ref[k] - s.q) - KD * s.qd)
    return time.perf_counter() - t0, time.process_time() - c0, n, plant.closure_error()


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
    wall, cpu, n, closure = min(run(args.seconds, args.circle, args.stops) for _ in range(args.repeat))
    name = "circle" if args.circle else "on the end stops" if args.stops else "hold"
    print(f"plant bench: {name}, {args.seconds:g} s simulated, "
          f"T = {period * 1e3:g} ms, {steps} internal steps, best of {args.repeat} (wall / CPU time)")
    print(f"  us per internal step : {wall / n / steps * 1e6:8.1f} / {cpu / n / steps * 1e6:8.1f}")
    print(f"  us per control period: {wall / n * 1e6:8.1f} / {cpu / n * 1e6:8.1f}")
    print(f"  real-time factor     : {period * n / wall:8.1f} / {period * n / cpu:8.1f}")
    print(f"  closure error at end : {closure:.2e} m")


if __name__ == "__main__":
    main()
