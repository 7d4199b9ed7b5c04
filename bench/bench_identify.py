"""How well `par4 identify` recovers the simulator's own parameters, and whether a run on them
reproduces the original tracking.

    .venv/bin/python bench/bench_identify.py [--duration 40] [--controllers pd,spd_tde] [--noise]
    .venv/bin/python bench/bench_identify.py --write-truth out/truth.yaml   # the same plant for par4 launch

A "true" plant that differs from config/par4.yaml (friction x1.2-1.4 per joint, link masses x1.1,
a 1.5 kg fixed payload; TRUTH below) runs the circle offline (par4_sim.offline, equal to a lockstep
ROS run to 1e-9) for each controller, under case 1 (nominal) and case 2 (+2 kg from the fault
state), or with --noise under config/scenarios/sensor_noise.yaml; each run goes into a bag as the
recorder writes it (par4_tools.identify.write_offline_bag). Then, per controller, the bags are
identified jointly against config/par4.yaml and the figures printed: each estimate's error against
the truth and its CI half-width; the tracking RMSE (deg, per joint) of the true plant, of the
identified one (par4.yaml + the identify overlay, same scenario and controller) and of the nominal
par4.yaml plant, so the last shows how much the RMSE depends on the parameters at all; and the
reproducibility floor: how far the true plant's own RMSE moves when its payload changes by +-0.01 %
(far below any estimate's error). Where the loop is marginal (SPD-TDE with case 2's 2 kg on top of
the 1.5 kg: 3.5 kg, beyond the 2 kg the damping was chosen for) that floor is already several per
cent, and no estimate can reproduce the RMSE more closely than it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from par4_control.config import CONFIG_DIR, DEFAULT_PARAMS_FILE
from par4_control.metrics import tracking_rmse
from par4_sim import offline
from par4_sim.identify import NAMES
from par4_tools.identify import render_yaml, run_identify, write_offline_bag

TRUTH = {  # the "real" plant: what identify must find (mass_scale 1.1 applied to the link keys)
    "viscous_friction": [4.55, 4.2, 3.85, 4.9],  # x 1.3, 1.2, 1.1, 1.4 of 3.5
    "coulomb_friction": [0.39, 0.36, 0.42, 0.33],  # x 1.3, 1.2, 1.4, 1.1 of 0.30
    "payload_mass": 1.5,
    "upper_arm_mass": 0.385, "upper_arm_inertia": 1.32e-3, "lower_arm_mass": 0.132,
    "platform_base_mass": 0.275, "platform_top_mass": 0.22, "platform_bar_mass": 0.044,
}
TRUE_THETA = np.array([1.1, 1.5, *TRUTH["viscous_friction"], *TRUTH["coulomb_friction"]])


def truth_yaml(path: Path, payload_factor: float = 1.0) -> Path:
    lines = ["plant:", "  ros__parameters:", "    model:"]
    lines += [f"      {k}: {v * payload_factor if k == 'payload_mass' else v!r}" for k, v in TRUTH.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def rmse_deg(run: offline.OfflineRun) -> np.ndarray:
    return np.degrees(tracking_rmse(run.q_d, run.q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0, help="circle duration, s (paper: 40)")
    ap.add_argument("--controllers", default="pd,spd_tde")
    ap.add_argument("--noise", action="store_true", help="the sensor-noise scenario instead of cases 1 and 2")
    ap.add_argument("--write-truth", metavar="FILE", help="only write the true plant's overlay (for par4 launch)")
    args = ap.parse_args()
    if args.write_truth:
        truth_yaml(Path(args.write_truth))
        return 0
    scen = CONFIG_DIR / "scenarios"
    cases = {"sensor_noise": scen / "sensor_noise.yaml"} if args.noise else \
        {"case1": scen / "case1_nominal.yaml", "case2": scen / "case2_payload.yaml"}
    base = str(DEFAULT_PARAMS_FILE)
    worst_err, worst_rmse = 0.0, 0.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        true_files = [base, str(truth_yaml(tmp / "truth.yaml"))]
        for ctrl in [c for c in args.controllers.split(",") if c]:
            bags, rmse_true = [], {}
            for case, path in cases.items():
                t0 = time.monotonic()
                run = offline.run(ctrl, path, duration=args.duration, params_file=true_files)
                rmse_true[case] = rmse_deg(run)
                bags.append(write_offline_bag(run, tmp / f"{case}_{ctrl}", {"case": case, "controller": ctrl}))
                print(f"{ctrl} {case}: {len(run.t)} ticks offline in {time.monotonic() - t0:.1f} s", file=sys.stderr)
            t0 = time.monotonic()
            res, model, paths = run_identify(bags, base, verbose=False)
            wall = time.monotonic() - t0
            overlay = tmp / f"identified_{ctrl}.yaml"
            overlay.write_text(render_yaml(res, model, paths, [Path(base)]))
            err = (res.values - TRUE_THETA) / TRUE_THETA
            half = res.relative_halfwidth()
            print(f"\n{ctrl}: {' + '.join(cases)} ({args.duration:g} s each), identified in {wall:.1f} s, "
                  f"{res.rows} equations; residual RMS {', '.join(f'{r:.2g}' for r in res.residual_rms)} N·m")
            print(f"  {'parameter':20s} {'true':>8s} {'estimate':>9s} {'error':>8s} {'CI half-width':>14s} "
                  f"{'truth in CI':>11s}")
            for i, name in enumerate(NAMES):
                inside = res.ci_low[i] <= TRUE_THETA[i] <= res.ci_high[i]
                print(f"  {name:20s} {TRUE_THETA[i]:8.4g} {res.values[i]:9.5g} {100 * err[i]:+7.2f}% "
                      f"{100 * half[i]:13.2f}% {'yes' if inside else 'no':>11s}")
            worst_err = max(worst_err, float(np.abs(err).max()))
            for case, path in cases.items():
                ident = offline.run(ctrl, path, duration=args.duration, params_file=[base, str(overlay)])
                nominal = offline.run(ctrl, path, duration=args.duration, params_file=[base])
                r_id, r_nom = rmse_deg(ident), rmse_deg(nominal)
                rel = (r_id - rmse_true[case]) / rmse_true[case]
                worst_rmse = max(worst_rmse, float(np.abs(rel).max()))
                fmt = lambda a: ", ".join(f"{x:.4g}" for x in a)  # noqa: E731
                floor = 0.0
                for f in (1 + 1e-4, 1 - 1e-4):
                    near = [base, str(truth_yaml(tmp / "near.yaml", f))]
                    r = rmse_deg(offline.run(ctrl, path, duration=args.duration, params_file=near))
                    floor = max(floor, float(np.abs((r - rmse_true[case]) / rmse_true[case]).max()))
                print(f"  RMSE {case} (deg): true plant [{fmt(rmse_true[case])}], identified [{fmt(r_id)}] "
                      f"({fmt(100 * rel)} %), nominal par4.yaml [{fmt(r_nom)}]; floor (payload +-0.01 %) "
                      f"{100 * floor:.2g} %")
    print(f"\nworst parameter error {100 * worst_err:.2f} %, worst RMSE difference identified vs true "
          f"{100 * worst_rmse:.2f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
