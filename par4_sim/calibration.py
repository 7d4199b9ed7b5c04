"""Calibrate the plant on the paper's PD rows, then predict the rest (issue 10, item 1).

The paper leaves the testbench's physical parameters open: link masses (only the materials are
named: "aluminum", "carbon", "plastic"), joint friction (Assumption 1 calls it negligible; the
TDE section then blames Coulomb friction for its error pulses). This module fits a few of them to
the paper's PD tracking RMSE only (Tables 3 and 5, per joint, cases 1 and 2: 8 numbers); every
other entry of Tables 3-6 (SPD, SPD-TDE, all synchronous entries) is then a prediction.

Objective: per joint and case, log(simulated PD tracking RMSE / paper's), computed by the offline
loop (par4_sim.offline, the same code as a lockstep ROS run) on `duration` s of the circle (10 s =
one revolution gives the 40 s means to ~1e-3 deg: the PD error is quasi-static and periodic).
One more residual keeps the plant physical: the testbench ran the paper's SPD-TDE gains with the
2 kg payload, so the fitted plant must too (gain_check's discrete closed loop at case 2's payload on
the circle, spectral radius below STABLE_RADIUS, the hand-chosen plant's margin); zero inside.

Fit: bounded Levenberg-Marquardt on the parameters scaled to [0, 1] over their ranges, forward
differences. Runs are independent, so a pool evaluates them; `map` keeps their order, so the result
is identical to a serial fit.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from par4_control import metrics
from par4_control.config import CONFIG_DIR, DEFAULT_PARAMS_FILE, WILDCARD, load_node_params
from par4_control.controllers import Gains
from par4_control.dynamics import ClosedChainModel, PhysicalParams, workspace_mass_matrices
from par4_control.gain_check import validate
from par4_control.kinematics import Robot, solve_ik
from par4_msgs_py.wiring import CONTROLLER_TYPES as CONTROLLERS

from . import offline
from . import scenario as scen

CASES: dict[int, str] = {1: "case1_nominal", 2: "case2_payload"}  # the paper's cases with a usable table
# The gain check's spectral radius the paper's gains must stay below on the circle with the 2 kg
# payload: the hand-chosen plant's own margin there (0.9957 with 3.5 N·m·s/rad, today's links).
STABLE_RADIUS = 0.996
# What link_mass_factor scales (not the rotor, not the payload), and what it scales: the material
# estimates the plant had before the calibration (aluminium arm, carbon rod, plastic platform), fixed
# here so that a factor means the same whatever config/par4.yaml holds now.
MATERIAL_ESTIMATES: dict[str, float] = {
    "upper_arm_mass": 0.35, "upper_arm_inertia": 1.2e-3, "lower_arm_mass": 0.12,
    "platform_base_mass": 0.25, "platform_top_mass": 0.20, "platform_bar_mass": 0.04}
MASS_KEYS = tuple(MATERIAL_ESTIMATES)


@dataclass(frozen=True)
class Parameter:
    """One fitted physical parameter: its range and why, and how it sets `model.*` keys."""

    name: str
    unit: str
    lo: float
    hi: float
    why: str  # the physical argument for the range

    def apply(self, model: dict[str, Any], value: float) -> None:
        """Set `model` (the `/**` model mapping) for `value`."""
        if self.name == "link_mass_factor":
            for k, estimate in MATERIAL_ESTIMATES.items():
                model[k] = estimate * value
        elif self.name in ("viscous_friction", "coulomb_friction"):
            model[self.name] = [float(value)] * 4
        else:
            raise KeyError(self.name)


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("link_mass_factor", "-", 0.5, 4.0,
              "every link mass (and the upper arm's inertia) over config's estimates, which are material "
              "guesses without the hubs, clamps, bearings and eight ball joints; rotor and payload not scaled"),
    Parameter("viscous_friction", "N·m·s/rad", 2.0, 15.0,
              "per joint at the joint; 0.0032-0.024 N·m·s/rad at the motor (x 1/25²), gear and amplifier "
              "damping of a 400 W servo with a 1:25 reducer"),
    Parameter("coulomb_friction", "N·m", 0.0, 2.0,
              "per joint at the joint; up to 0.08 N·m at the motor, 6 % of the HG-KN43's rated 1.3 N·m "
              "(reducer no-load torque plus seals)"),
)


def paper_pd_targets(tables: dict[int, dict[str, dict[str, list[float]]]] | None = None) -> np.ndarray:
    """The fit's data, (cases, 4) in deg: the paper's PD tracking rows of cases 1 and 2, nothing else."""
    tables = metrics.PAPER_TABLES if tables is None else tables
    return np.array([tables[c]["tracking"]["pd"] for c in CASES], dtype=float)


# ------------------------------------------------------------------------------ parameter files


def calibrated_doc(values: dict[str, float], base_file: str | Path | None = None) -> dict[str, Any]:
    """The whole parameter document (base file, default config/par4.yaml) with `values` applied."""
    doc = yaml.safe_load(Path(base_file or DEFAULT_PARAMS_FILE).read_text())
    model = doc[WILDCARD]["ros__parameters"]["model"]
    for p in PARAMETERS:
        if p.name in values:
            p.apply(model, float(values[p.name]))
    return doc


def overlay_doc(values: dict[str, float], base_file: str | Path | None = None) -> dict[str, Any]:
    """Only the keys the fit sets, in config/ form (`/**: ros__parameters: model: ...`)."""
    model = calibrated_doc(values, base_file)[WILDCARD]["ros__parameters"]["model"]
    keys = [k for p in PARAMETERS if p.name in values
            for k in (MASS_KEYS if p.name == "link_mass_factor" else (p.name,))]
    return {WILDCARD: {"ros__parameters": {"model": {k: model[k] for k in keys}}}}


def merge_overlay(overlay: dict[str, Any], base_file: str | Path | None = None) -> dict[str, Any]:
    """base file with an overlay's sections merged in, key by key (as rcl merges parameter files)."""
    doc = yaml.safe_load(Path(base_file or DEFAULT_PARAMS_FILE).read_text())

    def merge(dst: dict[str, Any], src: dict[str, Any]) -> None:
        for k, v in src.items():
            if isinstance(v, dict) and isinstance(dst.get(k), dict):
                merge(dst[k], v)
            else:
                dst[k] = v

    merge(doc, overlay)
    return doc


def write_params(doc: dict[str, Any], directory: str | Path) -> Path:
    """A parameter document as a file the nodes and the offline loop read."""
    f = tempfile.NamedTemporaryFile("w", suffix=".yaml", dir=directory, delete=False)
    with f:
        yaml.safe_dump(doc, f, sort_keys=False)
    return Path(f.name)


def overlay_text(values: dict[str, float], provenance: dict[str, str], header: Sequence[str],
                 base_file: str | Path | None = None) -> str:
    """The overlay as YAML text with a comment per key saying where it came from."""
    doc = overlay_doc(values, base_file)
    model = doc[WILDCARD]["ros__parameters"]["model"]
    lines = [f"# {h}" for h in header] + [f"{WILDCARD}:", "  ros__parameters:", "    model:"]
    for p in PARAMETERS:
        if p.name not in values:
            continue
        keys = MASS_KEYS if p.name == "link_mass_factor" else (p.name,)
        lines.append(f"      # {p.name} = {values[p.name]:.4g} {p.unit} in [{p.lo:g}, {p.hi:g}]: "
                     f"{provenance.get(p.name, '')}")
        for k in keys:
            v = model[k]
            text = f"[{', '.join(f'{x:.6g}' for x in v)}]" if isinstance(v, list) else f"{v:.6g}"
            lines.append(f"      {k}: {text}")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class Job:
    """One offline run: the plant `values`, a controller, a case, a duration (picklable)."""

    values: tuple[tuple[str, float], ...]
    controller: str
    case: int
    duration: float
    base_file: str | None = None


def run_job(job: Job) -> tuple[np.ndarray, np.ndarray]:
    """(tracking RMSE (4,), sync RMSE (4,)) in deg of one offline run."""
    with tempfile.TemporaryDirectory(prefix="par4_calib_") as tmp:
        path = write_params(calibrated_doc(dict(job.values), job.base_file), tmp)
        r = offline.run(job.controller, CONFIG_DIR / "scenarios" / f"{CASES[job.case]}.yaml", job.duration,
                        path).on_path()
    return np.degrees(metrics.tracking_rmse(r.q_d, r.q)), np.degrees(metrics.sync_rmse(r.q_d, r.q))


Mapper = Callable[[Callable[[Job], Any], Iterable[Job]], list[Any]]


def serial_map(f: Callable[[Job], Any], jobs: Iterable[Job]) -> list[Any]:
    return [f(j) for j in jobs]


def circle_poses(params_file: str | Path, n: int = 16) -> np.ndarray:
    """n poses (theta = 0) on the configured circle (trajectory_generator circle.*): where the runs go."""
    g = load_node_params("trajectory_generator", params_file)
    c, r = np.asarray(g["circle.center"], dtype=float), float(g["circle.radius"])
    a = 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full(n, c[2]), np.zeros(n)])


def mass_matrices(values: dict[str, float], payload: float, base_file: str | Path | None = None,
                  on_circle: bool = True) -> tuple[list[np.ndarray], np.ndarray, dict[str, Any]]:
    """(M(q) at the poses, joint damping B, the controller's flat parameters) of the plant with
    `values` and `payload` kg on the platform: poses on the circle (on_circle) or on the controller
    node's own grid (gain_check.grid_*; with payload 0 that is the node's check)."""
    doc = calibrated_doc(values, base_file)
    doc[WILDCARD]["ros__parameters"]["model"]["payload_mass"] = float(payload)
    with tempfile.TemporaryDirectory(prefix="par4_calib_") as tmp:
        path = write_params(doc, tmp)
        params = load_node_params("controller", path)
        if on_circle:
            robot, phys = Robot.from_params(params), PhysicalParams.from_params(params)
            model, poses = ClosedChainModel(robot, phys), circle_poses(path)
            ik = solve_ik(robot, poses)
            masses = [model.mass_matrix(q, pose_hint=x) for q, x in zip(ik.q, poses, strict=True)]
            damping = np.asarray(phys.viscous_friction, dtype=float)
        else:
            masses, damping = workspace_mass_matrices(params)
    return masses, damping, params


def stability_radius(values: dict[str, float], payload: float, base_file: str | Path | None = None,
                     on_circle: bool = True) -> float:
    """The largest gain-check spectral radius of the configured gains (pd, spd, spd_tde) on the
    plant with `values` and `payload` kg on the platform (poses: mass_matrices)."""
    masses, damping, params = mass_matrices(values, payload, base_file, on_circle)
    worst = 0.0
    for ctrl in CONTROLLERS:
        verdict = validate(Gains.from_params({**params, "controller_type": ctrl}), masses, damping)
        worst = max(worst, verdict.spectral_radius if math.isfinite(verdict.spectral_radius) else math.inf)
    return worst


def scenario_payload(name: str) -> float:
    """The payload (kg) the scenario config/scenarios/<name>.yaml puts on the platform from the start."""
    return float(scen.load(CONFIG_DIR / "scenarios" / f"{name}.yaml").schedule(0.0)[0][1].payload_mass)


def case_payload(case: int) -> float:
    """The payload (kg) a case's scenario puts on the platform from the start."""
    return scenario_payload(CASES[case])


# ---------------------------------------------------------------------------------- objective


@dataclass
class Problem:
    """What is fitted to what: parameters, the paper's PD rows, how runs are made."""

    parameters: Sequence[Parameter] = PARAMETERS
    targets: np.ndarray = field(default_factory=paper_pd_targets)  # (len(cases), 4) deg
    cases: tuple[int, ...] = tuple(CASES)
    duration: float = 10.0
    base_file: str | None = None
    stability: bool = True  # the residual that keeps the paper's gains stable at case 2's payload
    runner: Callable[[Job], tuple[np.ndarray, np.ndarray]] = run_job

    def values(self, x: np.ndarray) -> dict[str, float]:
        """Scaled x in [0, 1] -> physical values."""
        return {p.name: p.lo + float(xi) * (p.hi - p.lo) for p, xi in zip(self.parameters, x, strict=True)}

    def scaled(self, values: dict[str, float]) -> np.ndarray:
        return np.array([(values[p.name] - p.lo) / (p.hi - p.lo) for p in self.parameters])

    def jobs(self, x: np.ndarray) -> list[Job]:
        v = tuple(self.values(x).items())
        return [Job(v, "pd", c, self.duration, self.base_file) for c in self.cases]

    def residuals(self, x: np.ndarray, results: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """log(simulated / paper) per case and joint (PD tracking only), then the stability residual."""
        sim = np.array([r[0] for r in results])
        res = np.log(sim / self.targets).reshape(-1)
        if self.stability:
            payload = max(case_payload(c) for c in self.cases)
            rho = stability_radius(self.values(x), payload, self.base_file)
            res = np.append(res, max(0.0, rho - STABLE_RADIUS) / 1e-3)  # 1e-3 past the margin = 1 unit
        return res


@dataclass
class FitResult:
    values: dict[str, float]
    residuals: np.ndarray
    cost: float  # sum of squared residuals
    evaluations: int
    history: list[tuple[dict[str, float], float]]


def fit(problem: Problem, x0: dict[str, float] | None = None, mapper: Mapper = serial_map,
        max_iterations: int = 12, step: float = 0.02, tolerance: float = 1e-4,
        progress: Callable[[str], None] = lambda s: None) -> FitResult:
    """Bounded Levenberg-Marquardt on the scaled parameters (forward differences of `step` of each
    range). Every batch of runs goes through `mapper` in a fixed order: serial_map and a pool's map
    give the same result."""
    n = len(problem.parameters)
    x = np.clip(problem.scaled(x0) if x0 else np.full(n, 0.5), 0.0, 1.0)
    count = 0
    history: list[tuple[dict[str, float], float]] = []

    def evaluate(points: list[np.ndarray]) -> list[np.ndarray]:
        nonlocal count
        jobs = [j for p in points for j in problem.jobs(p)]
        flat = mapper(problem.runner, jobs)
        k = len(problem.cases)
        out = [problem.residuals(p, flat[i * k:(i + 1) * k]) for i, p in enumerate(points)]
        count += len(points)
        for p, r in zip(points, out, strict=True):
            history.append((problem.values(p), float(r @ r)))
        return out

    r = evaluate([x])[0]
    progress(f"start {_fmt(problem.values(x))}: cost {r @ r:.5f}")
    lam = 1e-2
    for it in range(1, max_iterations + 1):
        # forward differences, stepping inwards at the upper bound
        hs = np.where(x + step <= 1.0, step, -step)
        points = [x + hs[k] * np.eye(n)[k] for k in range(n)]
        jac = np.column_stack([(rk - r) / hs[k] for k, rk in enumerate(evaluate(points))])
        jtj, g = jac.T @ jac, jac.T @ r
        improved = False
        for _ in range(6):
            xn = np.clip(x - np.linalg.solve(jtj + lam * (np.diag(np.diag(jtj)) + 1e-9 * np.eye(n)), g), 0.0, 1.0)
            if np.allclose(xn, x, atol=1e-6):
                break
            rn = evaluate([xn])[0]
            if rn @ rn < r @ r:
                gain = (r @ r - rn @ rn) / max(r @ r, 1e-300)
                x, r, lam, improved = xn, rn, max(lam / 3.0, 1e-6), True
                break
            lam *= 5.0
        progress(f"iteration {it}: {_fmt(problem.values(x))}: cost {r @ r:.5f} ({count} evaluations)")
        if not improved or gain < tolerance:
            break
    return FitResult(problem.values(x), r, float(r @ r), count, history)


def best_start(problem: Problem, starts: Sequence[dict[str, float]], mapper: Mapper = serial_map,
               progress: Callable[[str], None] = lambda s: None) -> dict[str, float]:
    """The start with the lowest objective: the PD rows alone have more than one basin (heavy links
    without Coulomb friction, lighter links with ~1.3 N·m of it), so the fit starts from the best of
    a coarse scan rather than from wherever config happens to be."""
    jobs = [j for v in starts for j in problem.jobs(problem.scaled(v))]
    flat = mapper(problem.runner, jobs)
    k = len(problem.cases)
    costs = []
    for i, v in enumerate(starts):
        r = problem.residuals(problem.scaled(v), flat[i * k:(i + 1) * k])
        costs.append(float(r @ r))
        progress(f"scan {_fmt(v)}: cost {costs[-1]:.5f}")
    return dict(starts[int(np.argmin(costs))])


def config_values(params_file: str | Path | None = None) -> dict[str, float]:
    """The fitted parameters as a parameter file (default config/par4.yaml) has them; ValueError
    where it does not fit the parameterisation (masses not one factor of the estimates, friction
    differing per joint)."""
    model = (yaml.safe_load(Path(params_file or DEFAULT_PARAMS_FILE).read_text()) or {})[WILDCARD][
        "ros__parameters"]["model"]
    out: dict[str, float] = {}
    if all(k in model for k in MASS_KEYS):
        factors = [float(model[k]) / v for k, v in MATERIAL_ESTIMATES.items()]
        if max(factors) - min(factors) > 1e-4 * max(factors):
            raise ValueError(f"{params_file}: the link masses are not one factor of the material estimates")
        out["link_mass_factor"] = factors[0]
    for name in ("viscous_friction", "coulomb_friction"):
        if name in model:
            v = np.asarray(model[name], dtype=float)
            if np.ptp(v) > 0:
                raise ValueError(f"{params_file}: {name} differs per joint; the fit sets one value for all")
            out[name] = float(v[0])
    return out


def _fmt(values: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in values.items())


# --------------------------------------------------------------------------------- prediction


def predict(values: dict[str, float], duration: float = 40.0, mapper: Mapper = serial_map,
            base_file: str | None = None) -> dict[tuple[int, str], tuple[np.ndarray, np.ndarray]]:
    """(case, controller) -> (tracking RMSE, sync RMSE) in deg, every entry of Tables 3-6."""
    keys = [(c, k) for c in CASES for k in CONTROLLERS]
    jobs = [Job(tuple(values.items()), k, c, duration, base_file) for c, k in keys]
    return dict(zip(keys, mapper(run_job, jobs), strict=True))


def comparison_rows(table: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]]) -> list[dict[str, Any]]:
    """Per case, kind, controller and joint: simulated, paper, ratio, role (fitted | predicted)."""
    rows = []
    for (case, ctrl), (tr, sy) in table.items():
        for kind, sim in (("tracking", tr), ("sync", sy)):
            paper = metrics.paper_reference(case, kind, ctrl)
            role = "fitted" if (kind == "tracking" and ctrl == "pd") else "predicted"
            for j, (s, p) in enumerate(zip(sim, paper, strict=True)):
                rows.append(dict(case=case, kind=kind, controller=ctrl, joint=j + 1, sim=float(s), paper=p,
                                 ratio=float(s) / p, role=role))
    return rows


def orderings(table: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]]) -> list[tuple[str, bool, bool]]:
    """(statement, holds in the paper, holds in the simulation) for the orderings the paper draws:
    per case and kind SPD-TDE < SPD < PD (mean over joints), and case 2 > case 1 per controller."""
    out = []
    mean = lambda c, k, kind: float(np.mean(table[(c, k)][0 if kind == "tracking" else 1]))  # noqa: E731
    pmean = lambda c, k, kind: float(np.mean(metrics.paper_reference(c, kind, k)))  # noqa: E731
    for kind in ("tracking", "sync"):
        for c in CASES:
            for lo, hi in (("spd_tde", "spd"), ("spd", "pd")):
                out.append((f"case {c} {kind}: {lo} < {hi}", pmean(c, lo, kind) < pmean(c, hi, kind),
                            mean(c, lo, kind) < mean(c, hi, kind)))
        for k in CONTROLLERS:
            out.append((f"{kind} {k}: case 1 < case 2", pmean(1, k, kind) < pmean(2, k, kind),
                        mean(1, k, kind) < mean(2, k, kind)))
    return out
