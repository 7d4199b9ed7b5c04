"""`par4 identify BAG... [--out FILE]`: the plant's friction, inertia scale and payload from bags.

Reads /par4/joint_states (position, effort) and /par4/fault_state of each bag (a folder of bags:
every bag below it), fits par4_sim.identify's model jointly over all of them, prints the estimates
with 95 % confidence intervals and writes them as a parameter file with only the identified keys,
in the `plant: ros__parameters:` form, the bags, the fit quality and the intervals in its comments:

    par4 identify out/experiment/bags/case1_nominal_spd_tde --out out/identified.yaml
    par4 launch --params-overlay out/identified.yaml ...      # the plant runs on it
    python -c "from par4_sim import offline; offline.run(params_file=['config/par4.yaml', 'out/identified.yaml'])"

It is an overlay: loaded after config/par4.yaml (a second --params-file), its `plant:` section
wins over the shared `/**` model for the plant alone; the controller's model is left as it was.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from par4_control.config import ParamsFiles, load_node_params, params_paths
from par4_msgs_py import wiring
from par4_msgs_py.convert import joint_arrays
from par4_sim.faults import FaultState
from par4_sim.identify import NAMES, UNITS, Identification, Options, Recording, identify, to_model_params
from par4_sim.offline import OfflineRun

from . import bag
from .report.decode import expand_bags, header_seconds, read_messages

JS = wiring.TOPICS["joint_states"].name
FAULTS = wiring.TOPICS["fault_state"].name


def read_recording(path: str | Path) -> Recording:
    """A bag's joint states (JOINT_NAMES order) and fault schedule (every distinct stamp's state)."""
    path = Path(path)
    _, msgs, warnings = read_messages(path)
    for w in warnings:
        print(f"{path}: {w}", file=sys.stderr)
    t, q, eff = [], [], []
    sched: dict[float, FaultState] = {}
    for m in msgs:
        if m.topic == JS:
            msg = bag.deserialize(m.data, m.msgtype)
            pos, _, effort = joint_arrays(msg)
            t.append(header_seconds(msg.header))
            q.append(pos)
            eff.append(effort)
        elif m.topic == FAULTS:
            msg = bag.deserialize(m.data, m.msgtype)
            data = np.asarray(msg.data, float)
            if data.size == len(wiring.FAULT_FIELDS):
                try:
                    sched[float(data[0])] = FaultState.from_array(data)
                except ValueError as exc:
                    print(f"{path}: fault state skipped ({exc})", file=sys.stderr)
    if not t:
        raise bag.BagError(f"{path}: no {JS} messages")
    order = np.argsort(t, kind="stable")
    return Recording(path.name, np.asarray(t)[order], np.stack(q)[order], np.stack(eff)[order],
                     sorted(sched.items()) or [(0.0, FaultState())])


def write_offline_bag(run: OfflineRun, path: str | Path, metadata: dict[str, str] | None = None) -> Path:
    """An offline run (par4_sim.offline) as a bag with the plant's joint states and the fault
    schedule, laid out as the recorder writes them (log time = the tick's sim time): for tests and
    for identifying the simulator without the ROS graph."""
    if run.qd is None or run.effort is None:
        raise ValueError("the offline run has no joint-state record (qd, effort)")
    store = bag.typestore()
    T = store.types

    def stamp(sec: float) -> Any:
        ns = int(round(sec * 1e9))
        return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    path = Path(path)
    with bag.BagWriter(path, {"mode": "offline", **(metadata or {})}) as w:
        for key in ("joint_states", "fault_state"):
            w.add_topic(wiring.TOPICS[key].name, wiring.TOPICS[key].type, wiring.TOPICS[key].qos)
        dims = [T["std_msgs/msg/MultiArrayDimension"](label="field", size=len(wiring.FAULT_FIELDS),
                                                         stride=len(wiring.FAULT_FIELDS))]
        for st, state in run.faults or []:
            w.write_message(FAULTS, 0, T["std_msgs/msg/Float64MultiArray"](
                layout=T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0), data=state.to_array(st)))
        for k, t in enumerate(run.clock):  # the plant's clock, on which the fault stamps count
            w.write_message(JS, int(round(t * 1e9)), T["sensor_msgs/msg/JointState"](
                header=T["std_msgs/msg/Header"](stamp=stamp(t), frame_id=""), name=list(wiring.JOINT_NAMES),
                position=run.q[k].astype(float), velocity=run.qd[k].astype(float),
                effort=run.effort[k].astype(float)))
    return path


def _f(x: float) -> str:
    """A float YAML (PyYAML and rcl) reads back as a double: always a '.' before any exponent."""
    text = repr(float(x))
    if "e" in text and "." not in text.split("e")[0]:
        mant, exp = text.split("e")
        text = f"{mant}.0e{exp}"
    elif "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
        text += ".0"
    return text


def render_yaml(result: Identification, model: dict[str, Any], bags: Sequence[Path],
                params_files: Sequence[Path], rounding: int = 6) -> str:
    """The overlay file: model.* under `plant: ros__parameters:`, everything else in comments."""
    def val(x: float) -> str:
        return _f(float(f"{x:.{rounding}g}"))

    rel = result.relative_halfwidth()
    lines = [
        "# Plant parameters identified by `par4 identify` (par4_sim.identify) - an overlay: load it after",
        "# config/par4.yaml (par4 launch --params-overlay FILE; offline.run(params_file=[par4.yaml, FILE])).",
        f"# Made {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from {len(bags)} bag(s):",
        *[f"#   {b}" for b in bags],
        f"# Model the fit is relative to: {', '.join(str(p) for p in params_files)}",
        f"# Fit: {result.rows} equations from {result.samples} samples (filter {result.options.cutoff_hz:g} Hz, "
        f"every {result.options.decimate}. sample, |qd| > {result.options.reversal_band:g} v_c), "
        f"condition {result.condition:.3g}",
        "#   per joint: residual RMS / torque RMS (N·m), R²: " + "; ".join(
            f"{j + 1}: {r:.3g}/{y:.3g}, {q:.4f}" for j, (r, y, q) in
            enumerate(zip(result.residual_rms, result.torque_rms, result.r2, strict=True))),
        "# Estimates, 95 % confidence intervals (Newey-West, "
        f"{result.options.hac_lag_s:g} s bandwidth) and half-width / value:",
    ]
    for i, name in enumerate(NAMES):
        lines.append(f"#   {name:20s} {result.values[i]:11.5g} [{result.ci_low[i]:.5g}, {result.ci_high[i]:.5g}] "
                     f"{UNITS[name]}  ({100 * rel[i]:.2g} %)")
    corr = ", ".join(f"{a}~{b} {c:+.2f}" for a, b, c in result.strongest_correlations())
    lines += [f"# Strongest correlations of the estimates: {corr}",
              f"# mass_scale {result.value('mass_scale'):.5g} is applied to the link masses and inertias below "
              "(the rotor's inertia and the payload are not scaled).",
              "plant:", "  ros__parameters:", "    model:"]
    for key, value in model.items():
        name = key.split(".", 1)[1]
        text = "[" + ", ".join(val(v) for v in value) + "]" if isinstance(value, list) else val(value)
        lines.append(f"      {name}: {text}")
    return "\n".join(lines) + "\n"


def summary(result: Identification) -> str:
    rel = result.relative_halfwidth()
    out = [f"{'parameter':20s} {'estimate':>11s} {'95 % CI':>25s}  half-width"]
    for i, name in enumerate(NAMES):
        ci = f"[{result.ci_low[i]:.4g}, {result.ci_high[i]:.4g}]"
        out.append(f"{name:20s} {result.values[i]:11.5g} {ci:>25s}  {100 * rel[i]:6.2f} %  {UNITS[name]}")
    out.append("residual RMS per joint (N·m): " + ", ".join(f"{r:.3g}" for r in result.residual_rms)
               + "; R²: " + ", ".join(f"{r:.4f}" for r in result.r2))
    return "\n".join(out)


def run_identify(bags: Sequence[str | Path], params_file: ParamsFiles = None, opts: Options | None = None,
                 verbose: bool = True) -> tuple[Identification, dict[str, Any], list[Path]]:
    paths = expand_bags(bags)
    if not paths:
        raise bag.BagError("no bags given")
    params = load_node_params("plant", params_file)
    recs = []
    for p in paths:
        recs.append(read_recording(p))
        if verbose:
            print(f"read {p}: {recs[-1].t.size} joint states", file=sys.stderr)
    last = [0.0]

    def progress(name: str, k: int, n: int) -> None:
        now = time.monotonic()
        if verbose and (now - last[0] > 2.0 or k == n):
            last[0] = now
            print(f"\r  regressor {name}: {k}/{n} samples", end="\n" if k == n else "", file=sys.stderr, flush=True)

    result = identify(recs, params, opts, progress)
    return result, to_model_params(result, params), paths


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 identify", description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+", help="bag folders (or a folder of bags), fitted jointly")
    parser.add_argument("--out", help="write the identified parameters here (YAML overlay)")
    parser.add_argument("--params", action="append",
                        help="the model the bags are compared with (default config/par4.yaml; repeat to overlay)")
    parser.add_argument("--cutoff", type=float, default=Options.cutoff_hz, help="low-pass, Hz")
    parser.add_argument("--json", action="store_true", help="print the estimates as JSON on stdout")
    args = parser.parse_args(argv)
    try:
        result, model, paths = run_identify(args.bags, args.params, Options(cutoff_hz=args.cutoff))
    except (bag.BagError, ValueError) as exc:
        print(f"par4 identify: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"bags": [str(p) for p in paths], "names": list(NAMES),
                          "values": result.values.tolist(), "ci_low": result.ci_low.tolist(),
                          "ci_high": result.ci_high.tolist(), "residual_rms": result.residual_rms.tolist(),
                          "r2": result.r2.tolist(), "model": model}, indent=1))
    else:
        print(summary(result))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(render_yaml(result, model, paths, params_paths(args.params)))
        print(f"wrote {out}", file=sys.stderr)
    return 0
