"""Offline gain search with proven margins (issue 10, item 4): the core of `par4 tune`.

A candidate is the configured (paper's) gains of one law, each searched vector scaled by one factor
(all four joints alike: the paper's own per-joint profile is kept, and a 4-vector per gain would
make the grid 4x4-dimensional for no evidence of per-joint differences). It is accepted only if it
passes the controller's own gain check (par4_control.gain_check) with a margin on the calibrated
twin: discrete closed-loop spectral radius <= RHO_MAX and, for SPD-TDE, eq. 25 <= TDE_MAX, at every
pose of the controller's workspace grid and of the circle, without and with the largest payload of
the tuned cases. Only accepted candidates are simulated (par4_sim.offline, one process per run);
the score is the worst over cases and joints of the tracking RMSE over the paper's SPD-TDE entry
(case 3's Tables 7-8 are printed as a copy of case 2's, so case 3 is held to case 2's numbers).
Besides the paper's three cases the search runs a fourth, nominal with sensor noise at half the level
of the unseen sensor_noise scenario, held to case 1's numbers: without it the score would reward loop
gain that passes measurement noise on (the gains it chose so were worse than the paper's under
noise). Goal: score <= 0.5, half the paper's error everywhere.

Pure: no rclpy, no pool; the caller passes a `map`-like function (builtin map, Pool.imap).
"""

from __future__ import annotations

import csv
import itertools
import math
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from par4_control import metrics, param_schema
from par4_control.config import CONFIG_DIR, DEFAULT_PARAMS_FILE, load_node_params
from par4_control.controllers import GAIN_NAMES, Gains
from par4_control.gain_check import validate

from . import calibration as cal
from . import offline

RHO_MAX = 0.95  # largest accepted spectral radius of the discrete loop (margin 0.05 to instability)
TDE_MAX = 0.95  # largest accepted ||I - M^-1 M_bar|| (eq. 25 needs < 1)
GOAL = 0.5  # the goal: tracking RMSE <= half the paper's SPD-TDE entry, every case and joint
SCENARIOS = CONFIG_DIR / "scenarios"
TUNED: dict[int, str] = {1: "case1_nominal", 2: "case2_payload", 3: "case3_efficiency_loss",
                         4: "sensor_noise_tuning"}
REFERENCE_CASE: dict[int, int] = {1: 1, 2: 2, 3: metrics.PAPER_DUPLICATES.get(3, 3), 4: 1}
# Scenarios the search never sees, each held to the paper table of the case it resembles.
UNSEEN: dict[str, int] = {"sensor_noise": 1, "case3_other_times": 2}
# What is searched per law (the other gains of the file stay as they are; delay_steps stays 1: the
# paper's L = T, and a longer delay only adds lag to the estimate).
SPACES: dict[str, tuple[str, ...]] = {"spd_tde": ("m_bar", "kd_star", "kp_star", "beta"),
                                      "spd": ("kp", "kd", "beta")}
TUNABLE = tuple(SPACES)


class TuneError(ValueError):
    """A search that cannot be set up as asked (bad grid, unknown law)."""


@dataclass(frozen=True)
class Candidate:
    """One law's gains as factors on the base file's vectors (picklable, hashable)."""

    controller: str
    factors: tuple[tuple[str, float], ...]  # (gain name, factor), in SPACES order

    @property
    def label(self) -> str:
        return " ".join(f"{k}x{f:.3g}" for k, f in self.factors)

    def gains(self, base_file: str | Path | None = None) -> dict[str, list[float]]:
        """The searched vectors, scaled (what the overlay holds)."""
        params = _controller_params(str(base_file or DEFAULT_PARAMS_FILE))
        return {k: [float(f"{float(v) * f:.6g}") for v in params[k]] for k, f in self.factors}  # clean YAML

    def overlay(self, base_file: str | Path | None = None) -> dict[str, Any]:
        """A params overlay in config/ form: `controller: ros__parameters:` with the searched gains."""
        return {"controller": {"ros__parameters": self.gains(base_file)}}


def paper(controller: str) -> Candidate:
    """The base file's own gains (config/par4.yaml: the paper's Table 2) as a candidate."""
    return Candidate(controller, tuple((k, 1.0) for k in _space(controller)))


def grid(controller: str, axes: dict[str, Sequence[float]]) -> list[Candidate]:
    """Every combination of the factors in `axes` (a missing gain stays at factor 1)."""
    names = _space(controller)
    unknown = set(axes) - set(names)
    if unknown:
        raise TuneError(f"{controller}: cannot search {', '.join(sorted(unknown))} (searched: {', '.join(names)})")
    values = [tuple(axes.get(k, (1.0,))) for k in names]
    for k, vs in zip(names, values, strict=True):
        if not vs or any(not (math.isfinite(v) and v > 0) for v in vs):
            raise TuneError(f"{controller}: the factors of {k} must be finite and > 0, got {list(vs)}")
    return [Candidate(controller, tuple(zip(names, combo, strict=True))) for combo in itertools.product(*values)]


def neighbours(c: Candidate, step: float) -> list[Candidate]:
    """c and the candidates one factor `step` (> 1) up or down in every direction (3^n - 1 of them):
    the refinement around a good point."""
    names = [k for k, _ in c.factors]
    base = [f for _, f in c.factors]
    out = []
    for moves in itertools.product((-1, 0, 1), repeat=len(names)):
        out.append(Candidate(c.controller, tuple((k, round(f * step**m, 6))
                                                 for k, f, m in zip(names, base, moves, strict=True))))
    return out


def parse_axes(text: str) -> dict[str, list[float]]:
    """'m_bar=1,2,3;kd_star=0.5,1' -> {'m_bar': [1, 2, 3], 'kd_star': [0.5, 1]}."""
    out: dict[str, list[float]] = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        name, sep, values = part.partition("=")
        if not sep:
            raise TuneError(f"grid entry {part!r}: expected name=f1,f2,...")
        try:
            out[name.strip()] = [float(v) for v in values.split(",") if v.strip()]
        except ValueError as exc:
            raise TuneError(f"grid entry {part!r}: {exc}") from exc
    return out


def _space(controller: str) -> tuple[str, ...]:
    if controller not in SPACES:
        raise TuneError(f"controller {controller!r} cannot be tuned here (one of {', '.join(TUNABLE)})")
    return SPACES[controller]


@lru_cache(maxsize=4)
def _controller_params(base_file: str) -> dict[str, Any]:
    return load_node_params("controller", base_file)


# --------------------------------------------------------------------------------- margins


@dataclass(frozen=True)
class Margins:
    """The gain check of one candidate at each payload: worst spectral radius and eq. 25."""

    rho: dict[float, float]  # payload (kg) -> worst spectral radius over the poses
    tde: dict[float, float]  # payload (kg) -> worst ||I - M^-1 M_bar|| over the poses
    reasons: tuple[str, ...]  # empty = accepted

    @property
    def accepted(self) -> bool:
        return not self.reasons

    @property
    def worst_rho(self) -> float:
        return max(self.rho.values(), default=math.nan)

    @property
    def worst_tde(self) -> float:
        return max(self.tde.values(), default=math.nan)

    def margin(self, controller: str) -> float:
        """Distance of the worst bound from 1 (the larger the safer): 1 - max(rho, eq. 25 for SPD-TDE)."""
        worst = max(self.worst_rho, self.worst_tde) if controller == "spd_tde" else self.worst_rho
        return 1.0 - worst


def tuned_payloads() -> tuple[float, ...]:
    """0 and the largest payload (kg) a tuned case carries: the masses the margins hold for."""
    return tuple(sorted({0.0, *(cal.scenario_payload(name) for name in TUNED.values())}))


@lru_cache(maxsize=4)
def margin_masses(base_file: str, payload: float) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """M(q) on the controller's workspace grid and on the circle, and B, with `payload` kg."""
    grid_m, damping, _ = cal.mass_matrices({}, payload, base_file, on_circle=False)
    circle_m, _, _ = cal.mass_matrices({}, payload, base_file, on_circle=True)
    return tuple(grid_m) + tuple(circle_m), damping


def check(c: Candidate, base_file: str | Path | None = None,
          payloads: Sequence[float] | None = None) -> Margins:
    """The margin filter: schema ranges, then the gain check at every payload against RHO_MAX and
    (SPD-TDE) TDE_MAX."""
    base = str(base_file or DEFAULT_PARAMS_FILE)
    params = dict(_controller_params(base))
    params.update(c.gains(base), controller_type=c.controller)
    specs = param_schema.load(params_file=base).for_node("controller")
    reasons = [why for k in GAIN_NAMES if k in specs and (why := specs[k].check(params[k])) is not None]
    if reasons:
        return Margins({}, {}, tuple(reasons))
    g = Gains.from_params(params)
    rho: dict[float, float] = {}
    tde: dict[float, float] = {}
    for p in payloads if payloads is not None else tuned_payloads():
        masses, damping = margin_masses(base, float(p))
        v = validate(g, list(masses), damping)
        if not math.isfinite(v.spectral_radius):  # failed before the margins (shape, sign, I + beta T)
            return Margins(rho, tde, tuple(v.reasons))
        rho[p], tde[p] = v.spectral_radius, v.tde_norm
        if not v.spectral_radius <= RHO_MAX:
            reasons.append(f"spectral radius {v.spectral_radius:.4f} > {RHO_MAX} with {p:g} kg")
        if c.controller == "spd_tde" and not v.tde_norm <= TDE_MAX:
            reasons.append(f"eq. 25 {v.tde_norm:.4f} > {TDE_MAX} with {p:g} kg")
    return Margins(rho, tde, tuple(reasons))


# ------------------------------------------------------------------------------------ runs


@dataclass(frozen=True)
class Run:
    """One offline run of a candidate on a scenario (picklable)."""

    candidate: Candidate
    scenario: str  # a file stem under config/scenarios, or a path
    duration: float
    base_file: str | None = None


def scenario_path(name: str) -> Path:
    p = Path(name)
    return p if p.suffix == ".yaml" else SCENARIOS / f"{name}.yaml"


def run(r: Run) -> tuple[np.ndarray, np.ndarray]:
    """(tracking RMSE (4,), sync RMSE (4,)) in deg; the gains enter as an overlay on the base file,
    exactly as the written overlay is later loaded."""
    base = r.base_file or str(DEFAULT_PARAMS_FILE)
    with tempfile.TemporaryDirectory(prefix="par4_tune_") as tmp:
        overlay = cal.write_params(r.candidate.overlay(base), tmp)
        out = offline.run(r.candidate.controller, scenario_path(r.scenario), r.duration, [base, overlay]).on_path()
    return np.degrees(metrics.tracking_rmse(out.q_d, out.q)), np.degrees(metrics.sync_rmse(out.q_d, out.q))


def reference(case: int, controller: str) -> np.ndarray:
    """The paper's tracking RMSE (deg, per joint) a tuned case is scored against."""
    return np.asarray(metrics.paper_reference(REFERENCE_CASE.get(case, case), "tracking", controller), dtype=float)


@dataclass
class Result:
    """A candidate with its margins and (once simulated) its runs at one duration."""

    candidate: Candidate
    margins: Margins
    stage: str = "grid"  # grid | refine | final | paper
    duration: float = math.nan
    tracking: dict[int, np.ndarray] = field(default_factory=dict)  # case -> (4,) deg
    sync: dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def simulated(self) -> bool:
        return bool(self.tracking)

    def ratios(self) -> dict[int, np.ndarray]:
        """case -> tracking RMSE / the paper's entry of the same law, per joint."""
        return {c: tr / reference(c, self.candidate.controller) for c, tr in self.tracking.items()}

    @property
    def score(self) -> float:
        """Worst ratio over cases and joints (math.inf until simulated): <= GOAL is the goal (SPD-TDE)."""
        r = self.ratios()
        return max((float(np.max(v)) for v in r.values()), default=math.inf)

    @property
    def worst_rmse(self) -> float:
        return max((float(np.max(v)) for v in self.tracking.values()), default=math.inf)


def simulate(results: Sequence[Result], duration: float, imap: Callable[..., Iterator[Any]],
             progress: Callable[[int, int], None] = lambda k, n: None, cases: Iterable[int] = TUNED,
             base_file: str | None = None) -> None:
    """Run every result's candidate on the tuned cases at `duration` (in place)."""
    cases = tuple(cases)
    jobs = [Run(r.candidate, TUNED[c], duration, base_file) for r in results for c in cases]
    for r in results:
        r.duration, r.tracking, r.sync = duration, {}, {}
    for k, out in enumerate(imap(run, jobs), start=1):
        res, case = results[(k - 1) // len(cases)], cases[(k - 1) % len(cases)]
        res.tracking[case], res.sync[case] = out
        progress(k, len(jobs))


def pareto(results: Sequence[Result]) -> list[Result]:
    """The simulated accepted results no other beats on both score and margin."""
    pts = [r for r in results if r.simulated and r.margins.accepted]
    front = [r for r in pts if not any(
        o.score <= r.score and o.margins.margin(o.candidate.controller) >= r.margins.margin(r.candidate.controller)
        and (o.score < r.score or o.margins.margin(o.candidate.controller) > r.margins.margin(r.candidate.controller))
        for o in pts)]
    return sorted(front, key=lambda r: r.score)


def best(results: Sequence[Result]) -> Result | None:
    """The accepted simulated result with the lowest score (ties: the larger margin)."""
    pts = [r for r in results if r.simulated and r.margins.accepted]
    return min(pts, key=lambda r: (r.score, -r.margins.margin(r.candidate.controller)), default=None)


class Progress:
    """'label k/N, elapsed, ETA' lines (at most one per `every` s, and the last), to `write`."""

    def __init__(self, label: str, write: Callable[[str], None], every: float = 2.0) -> None:
        self.label, self.write, self.every = label, write, every
        self.t0 = time.monotonic()
        self._last = -math.inf

    def __call__(self, k: int, n: int) -> None:
        now = time.monotonic()
        if k < n and now - self._last < self.every:
            return
        self._last = now
        el = now - self.t0
        eta = el / k * (n - k) if k else math.nan
        self.write(f"{self.label}: {k}/{n}, elapsed {el:.0f} s, ETA {eta:.0f} s")


# --------------------------------------------------------------------------------- outputs

CSV_FIELDS = ("controller", "stage", "label", "accepted", "reasons", "duration", "score", "worst_rmse_deg",
              "margin", "rho_0kg", "rho_payload", "tde_0kg", "tde_payload")


def csv_rows(results: Sequence[Result], base_file: str | None = None) -> list[dict[str, Any]]:
    """One row per candidate and stage: factors, gains, margins, per-case tracking RMSE."""
    rows = []
    for r in results:
        m = r.margins
        p = sorted(m.rho)
        row: dict[str, Any] = dict(
            controller=r.candidate.controller, stage=r.stage, label=r.candidate.label, accepted=m.accepted,
            reasons="; ".join(m.reasons), duration=r.duration if r.simulated else "",
            score=f"{r.score:.5f}" if r.simulated else "", worst_rmse_deg=f"{r.worst_rmse:.6f}" if r.simulated else "",
            margin=f"{m.margin(r.candidate.controller):.5f}" if m.rho else "",
            rho_0kg=f"{m.rho[p[0]]:.5f}" if p else "", rho_payload=f"{m.rho[p[-1]]:.5f}" if p else "",
            tde_0kg=f"{m.tde[p[0]]:.5f}" if p else "", tde_payload=f"{m.tde[p[-1]]:.5f}" if p else "")
        for k, v in r.candidate.gains(base_file).items():
            row[k] = " ".join(f"{x:.6g}" for x in v)
        for c in TUNED:
            row[f"case{c}_tracking_deg"] = " ".join(f"{x:.5f}" for x in r.tracking[c]) if c in r.tracking else ""
        rows.append(row)
    return rows


def write_csv(results: Sequence[Result], path: Path, base_file: str | None = None) -> None:
    rows = csv_rows(results, base_file)
    names = list(CSV_FIELDS) + sorted({k for row in rows for k in row} - set(CSV_FIELDS))
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=names)
        w.writeheader()
        w.writerows(rows)


def overlay_text(r: Result, header: Sequence[str], base_file: str | None = None) -> str:
    """The chosen gains as a config/-style overlay, with where they came from in its comments."""
    m = r.margins
    lines = [f"# {h}" for h in header]
    lines.append(f"# {r.candidate.controller} {r.candidate.label} (factors on config/par4.yaml's gains): "
                 f"worst spectral radius {m.worst_rho:.4f} (<= {RHO_MAX}), eq. 25 {m.worst_tde:.4f}"
                 f"{f' (<= {TDE_MAX})' if r.candidate.controller == 'spd_tde' else ''}, payloads "
                 f"{', '.join(f'{p:g}' for p in sorted(m.rho))} kg")
    if r.simulated:
        lines.append(f"# {r.duration:g} s runs, worst tracking RMSE / paper {r.score:.3f}; per case (deg): "
                     + "; ".join(f"case {c} {' '.join(f'{x:.4f}' for x in v)}" for c, v in r.tracking.items()))
    body = yaml.safe_dump(r.candidate.overlay(base_file), sort_keys=False, default_flow_style=None)
    return "\n".join(lines) + "\n" + body


def markdown(final: Sequence[Result], paper_result: Result | None, chosen: Result | None,
             unseen: dict[str, tuple[Result, Result]] | None = None) -> str:
    """The trade-off: the finalists (and the paper's gains), per case the worst joint's RMSE."""
    head = ["| gains | margin | rho (0 kg / payload) | eq. 25 (0 kg / payload) | "
            + " | ".join(f"case {c} track (deg) | / paper" for c in TUNED) + " | worst / paper |",
            "| --- | --- | --- | --- | " + " | ".join("--- | ---" for _ in TUNED) + " | --- |"]
    rows = []
    for r in ([paper_result] if paper_result else []) + list(final):
        m, p = r.margins, sorted(r.margins.rho)
        name = ("paper (config)" if r is paper_result else r.candidate.label) + (" **chosen**" if r is chosen else "")
        cells = [f"{float(np.max(r.tracking[c])):.4f} | {float(np.max(r.ratios()[c])):.2f}" for c in TUNED]
        rows.append(f"| {r.candidate.controller} {name} | {m.margin(r.candidate.controller):.3f}"
                    f"{'' if m.accepted else ' (rejected)'} | {m.rho[p[0]]:.4f} / {m.rho[p[-1]]:.4f} | "
                    f"{m.tde[p[0]]:.4f} / {m.tde[p[-1]]:.4f} | {' | '.join(cells)} | {r.score:.3f} |")
    out = head + rows
    if chosen is not None and paper_result is not None:
        law = chosen.candidate.controller
        out += ["", f"Per joint (deg, {chosen.duration:g} s): the paper's {law} entry, the paper's gains on the twin, "
                "the chosen gains.", "",
                "| case | paper J1..J4 | paper's gains J1..J4 | chosen J1..J4 | chosen / paper |",
                "| --- | --- | --- | --- | --- |"]
        fmt = lambda v: " ".join(f"{x:.4f}" for x in v)  # noqa: E731
        for c in TUNED:
            ref = reference(c, law)
            note = "" if REFERENCE_CASE[c] == c else f" (case {REFERENCE_CASE[c]}'s, held for {TUNED[c]})"
            out.append(f"| {c} | {fmt(ref)}{note} | {fmt(paper_result.tracking[c])} | {fmt(chosen.tracking[c])} | "
                       f"{' '.join(f'{x:.2f}' for x in chosen.tracking[c] / ref)} |")
    if unseen:
        out += ["", "| unseen scenario | paper gains track (deg, worst joint) | tuned | tuned / paper gains | "
                "tuned / paper table |", "| --- | --- | --- | --- | --- |"]
        no_worse = True
        for name, (ref, tuned) in unseen.items():
            a, b = float(np.max(ref.tracking[0])), float(np.max(tuned.tracking[0]))
            table = reference(UNSEEN[name], tuned.candidate.controller)
            ratio = float(np.max(tuned.tracking[0] / table))
            no_worse &= b <= a and (tuned.candidate.controller != "spd_tde" or ratio <= GOAL)
            out.append(f"| {name} | {a:.4f} | {b:.4f} | {b / a:.2f} | {ratio:.2f} |")
        law_goal = chosen is not None and chosen.candidate.controller == "spd_tde"
        goal = f" and within {GOAL:g} x the paper's table" if law_goal else ""
        out += ["", f"Unseen scenarios: the tuned gains are {'no worse' if no_worse else 'WORSE'} "
                f"(worst joint not above the paper's gains{goal})."]
    return "\n".join(out) + "\n"


def plot(results: Sequence[Result], path: Path, chosen: Sequence[Result], paper_results: Sequence[Result]) -> Path:
    """Worst tracking RMSE / paper against the margin, one panel per law: every simulated candidate,
    the Pareto front, the paper's gains (even if rejected) and the chosen ones marked."""
    from matplotlib.figure import Figure  # Agg through the object API, as par4_tools.report

    laws = sorted({r.candidate.controller for r in results if r.simulated}, key=TUNABLE.index)
    fig = Figure(figsize=(6 * max(1, len(laws)), 5), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(1, len(laws))))
    for ax, law in zip(axes, laws, strict=False):
        pts = [r for r in results if r.simulated and r.candidate.controller == law and r.stage != "paper"]
        for stage, colour in (("grid", "grey"), ("refine", "tab:blue"), ("final", "tab:green")):
            sel = [r for r in pts if r.stage == stage]
            if sel:
                ax.plot([r.margins.margin(law) for r in sel], [r.score for r in sel], "o", ms=4, color=colour,
                        alpha=0.7, label=f"{stage} ({sel[0].duration:g} s runs)")
        front = pareto([r for r in pts if r.stage == "final"]) or pareto(pts)
        if front:
            ax.plot([r.margins.margin(law) for r in front], [r.score for r in front], "-", color="tab:green", lw=1)
        for r in paper_results:
            if r.candidate.controller == law and r.simulated:
                ax.plot([r.margins.margin(law)], [r.score], "*", ms=14, color="red",
                        label=f"paper's gains ({r.duration:g} s)")
        for c in chosen:
            if c.candidate.controller == law:
                ax.plot([c.margins.margin(law)], [c.score], "s", ms=10, mfc="none", mec="black", mew=2,
                        label=f"chosen: {c.candidate.label}")
        ax.axvline(1.0 - RHO_MAX, color="black", ls="--", lw=0.8, label=f"margin {1 - RHO_MAX:.2f}")
        if law == "spd_tde":
            ax.axhline(GOAL, color="red", ls=":", lw=0.8, label="goal: half the paper")
        ax.set_xlabel("margin: 1 - max(spectral radius" + (", eq. 25)" if law == "spd_tde" else ")"))
        ax.set_ylabel("worst tracking RMSE / paper's (cases 1-4, joints)")
        ax.set_yscale("log")
        ax.set_title(law)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
