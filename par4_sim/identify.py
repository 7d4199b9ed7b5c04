"""Identify the plant's dynamic parameters from recorded joint states (no ROS).

What is estimated (theta, 10 values), from eq. 9 with the model's own M(q), C(q, qd), G(q):

    alpha tau = J_r qdd + s (M_L qdd + n_L)  +  m_p (M_U qdd + n_U)  +  b_j qd_j + c_j tanh(qd_j / v_c)

- s, the **inertia scale**: every link's mass and inertia (upper and lower arms, both platform bars,
  the parallelogram bars) over the params file's, PhysicalParams.mass_scale's meaning. The rotor's
  reflected inertia J_r = rotor_inertia x gear² is not scaled (it is the motor's datasheet value)
  and the payload has its own term. M_L, n_L: the links' part of the model at s = 1.
- m_p, the **payload mass** (model.payload_mass, kg, half on each bar as the plant puts it); M_U, n_U:
  the model with a 1 kg payload minus the one without.
- b_j, c_j: **viscous and Coulomb friction** per joint, with the plant's tanh smoothing (model.
  coulomb_velocity v_c, fixed).

The model is linear in theta, so the fit is weighted least squares on a regressor built from the
model (ClosedChainModel) along the recorded motion; gravity, Coriolis and the rotor come from it.

Signals (a bag's /par4/joint_states, 200 Hz): q_k at tick k; effort_k, the drive's output over the
period (t_{k-1}, t_k] (before the motor's efficiency alpha). The central second difference
(q_{k+1} - 2 q_k + q_{k-1}) / T² is exactly the average of qdd over [t_{k-1}, t_{k+1}] with triangle
weights, under which the torque held over the two periods averages to (effort_k + effort_{k+1}) / 2:
that pair is the sample, not effort_k against a differentiated q. q is low-passed first by a
zero-phase FIR (windowed sinc) and the torque by the same filter, so both sides keep their phase
(the filter commutes with the differences). The velocity is the central first difference.

Known run conditions come from the recorded fault state and are not estimated: the payload it adds,
its mass_scale and friction_scale (multiplying s and the friction), the efficiency alpha (the
applied torque is alpha x effort); samples under an external wrench, with the torque off (all four
efforts exactly zero: the brakes may hold the joints), beyond an end stop, or whose window spans a
fault change or a gap in the stream are left out, as are a joint's rows within `reversal_band` x v_c
of zero velocity (the Coulomb term's steep part, where a velocity error becomes a large torque
error). What is written back (to_model_params) is the params file's own model.* keys, so the plant
and the offline simulator load it as any parameter file.

Confidence intervals: 95 %, from a Newey-West (Bartlett) covariance of the weighted fit, because the
residuals of a closed-loop run are correlated over many samples (the filter alone correlates
neighbours): treating them as independent would make the intervals several times too narrow.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from par4_control.config import ConfigError
from par4_control.dynamics import N_ACT, ClosedChainModel, PhysicalParams
from par4_control.kinematics import Robot

from .faults import NOMINAL, FaultState

NAMES: tuple[str, ...] = ("mass_scale", "payload_mass",
                          *(f"viscous_friction_{j + 1}" for j in range(N_ACT)),
                          *(f"coulomb_friction_{j + 1}" for j in range(N_ACT)))
UNITS: dict[str, str] = {"mass_scale": "-", "payload_mass": "kg",
                         **{f"viscous_friction_{j + 1}": "N·m·s/rad" for j in range(N_ACT)},
                         **{f"coulomb_friction_{j + 1}": "N·m" for j in range(N_ACT)}}
# The link masses and inertias that the inertia scale multiplies (PhysicalParams.mass_scale's set).
SCALED_KEYS = ("upper_arm_mass", "upper_arm_inertia", "lower_arm_mass", "platform_base_mass",
               "platform_top_mass", "platform_bar_mass")
Z95 = 1.959963984540054


@dataclass
class Recording:
    """One run's joint-state stream, in JOINT_NAMES order, and the fault schedule it ran under."""

    name: str
    t: np.ndarray  # (K,) s, header stamps
    q: np.ndarray  # (K, 4) rad, measured
    effort: np.ndarray  # (K, 4) N·m, the drive's output over the period ending at t[k]
    faults: list[tuple[float, FaultState]] = field(default_factory=lambda: [(0.0, NOMINAL)])


@dataclass(frozen=True)
class Options:
    # Low-pass of q and of the torque (the same filter on both). Sensor noise biases the inertia
    # scale and the payload through the closed loop (the torque reacts to the noise the regressor
    # sees): 10 s of SPD-TDE with 1e-4 rad noise gave +2 % at 20 Hz, +0.1 % at 10 Hz, +0.01 % at 5 Hz.
    cutoff_hz: float = 5.0
    taps: int = 81  # FIR length (odd): 81 taps = 0.4 s at 200 Hz
    decimate: int = 4  # every n-th sample of the filtered signals enters the fit (50 Hz > 2 x 5 Hz)
    reversal_band: float = 3.0  # x coulomb_velocity: a joint's rows below this |qd| are left out
    hac_lag_s: float = 1.0  # s, Newey-West bandwidth for the confidence intervals


@dataclass
class Identification:
    """theta (NAMES order) with its standard errors, 95 % CI, and what the fit says about itself."""

    values: np.ndarray
    stderr: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    correlation: np.ndarray  # of the estimates
    rows: int  # equations used (joint x sample)
    samples: int  # time samples used (all recordings)
    residual_rms: np.ndarray  # (4,) N·m per joint
    torque_rms: np.ndarray  # (4,) N·m, of the torque explained (for scale)
    r2: np.ndarray  # (4,) per joint
    condition: float  # of the column-normalised weighted regressor
    recordings: list[str]
    options: Options

    def value(self, name: str) -> float:
        return float(self.values[NAMES.index(name)])

    def ci(self, name: str) -> tuple[float, float]:
        i = NAMES.index(name)
        return float(self.ci_low[i]), float(self.ci_high[i])

    def relative_halfwidth(self) -> np.ndarray:
        """CI half-width over |value|: how well the runs pin each parameter down."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return (self.ci_high - self.ci_low) / 2 / np.abs(self.values)

    def strongest_correlations(self, n: int = 3) -> list[tuple[str, str, float]]:
        iu = np.triu_indices(len(NAMES), 1)
        order = np.argsort(-np.abs(self.correlation[iu]))[:n]
        return [(NAMES[iu[0][k]], NAMES[iu[1][k]], float(self.correlation[iu][k])) for k in order]


def lowpass_kernel(cutoff_hz: float, sample_time: float, taps: int) -> np.ndarray:
    """Symmetric (zero-phase) windowed-sinc FIR with unit DC gain."""
    if taps < 1 or taps % 2 == 0:
        raise ValueError("taps must be odd and positive")
    fc = cutoff_hz * sample_time  # cycles per sample
    if not 0 < fc < 0.5:
        raise ValueError(f"cutoff {cutoff_hz} Hz must lie below Nyquist ({0.5 / sample_time:g} Hz)")
    n = np.arange(taps) - taps // 2
    h = np.sinc(2 * fc * n) * np.blackman(taps) if taps > 1 else np.ones(1)
    return h / h.sum()


def _filter(x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Columns of x through h, 'same' length (the ends are invalid and masked by the caller)."""
    return np.stack([np.convolve(x[:, j], h, mode="same") for j in range(x.shape[1])], axis=1)


@dataclass
class _Prepared:
    """One recording's fit samples: filtered q, qd, qdd, torque and the known conditions."""

    name: str
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray  # alpha-applied, filtered
    payload_add: np.ndarray
    mass_scale: np.ndarray
    friction_scale: np.ndarray


def _fault_per_period(rec: Recording, sample_time: float) -> list[FaultState]:
    """The fault state in force over the period ending at each tick (stamped at its start, as the
    plant applies a state from the first period starting at or after its stamp)."""
    sched = sorted(rec.faults, key=lambda s: s[0])
    stamps = np.array([s for s, _ in sched]) if sched else np.zeros(0)
    start = rec.t - sample_time + 1e-9
    idx = np.searchsorted(stamps, start, side="right") - 1
    return [sched[i][1] if i >= 0 else NOMINAL for i in idx]


def prepare(rec: Recording, phys: PhysicalParams, sample_time: float, opts: Options) -> _Prepared:
    t = np.asarray(rec.t, float)
    q = np.asarray(rec.q, float)
    eff = np.asarray(rec.effort, float)
    k_all = t.size
    if q.shape != (k_all, N_ACT) or eff.shape != (k_all, N_ACT):
        raise ValueError(f"{rec.name}: q and effort must be ({k_all}, {N_ACT})")
    T = sample_time
    faults = _fault_per_period(rec, T)
    alpha = np.array([f.alpha for f in faults])
    applied = alpha * eff
    # sample k: torque over [t_{k-1}, t_{k+1}] under the second difference's triangle weights
    tau = np.full_like(applied, np.nan)
    tau[:-1] = 0.5 * (applied[:-1] + applied[1:])
    ok = np.isfinite(q).all(1) & np.isfinite(eff).all(1)
    ok &= np.any(eff != 0.0, axis=1)  # torque off: the brakes may hold the joints
    key = [(f.payload_mass, f.mass_scale, f.friction_scale, f.alpha) for f in faults]
    steady = np.array([True] + [a == b for a, b in zip(key[:-1], key[1:], strict=True)])
    ok &= steady  # the period ending at k runs under the same state as the one before
    ok &= np.array([not any(f.force) for f in faults])
    gap = np.abs(np.diff(t) - T) > 1e-6 * T + 1e-9
    ok[1:] &= ~gap
    ok[:-1] &= ~gap
    lo, hi = np.array(phys.end_stop_min), np.array(phys.end_stop_max)
    ok &= np.all((q > lo) & (q < hi), axis=1)
    # a sample needs its whole window (filter and differences) clean: erode the mask
    h = lowpass_kernel(opts.cutoff_hz, T, opts.taps)
    half = len(h) // 2 + 1
    bad = (~ok).astype(float)
    good = np.convolve(bad, np.ones(2 * half + 1), mode="same") == 0
    good[:half] = good[k_all - half:] = False
    q_f = _filter(np.where(ok[:, None], q, 0.0), h)
    tau_f = _filter(np.where(ok[:, None] & np.isfinite(tau), tau, 0.0), h)
    qd = np.zeros_like(q_f)
    qdd = np.zeros_like(q_f)
    qd[1:-1] = (q_f[2:] - q_f[:-2]) / (2 * T)
    qdd[1:-1] = (q_f[2:] - 2 * q_f[1:-1] + q_f[:-2]) / (T * T)
    sel = np.flatnonzero(good)[:: max(1, int(opts.decimate))]
    fs = np.array([f.friction_scale for f in faults])
    return _Prepared(rec.name, t[sel], q_f[sel], qd[sel], qdd[sel], tau_f[sel],
                     np.array([f.payload_mass for f in faults])[sel],
                     np.array([f.mass_scale for f in faults])[sel], fs[sel])


class Regressor:
    """The model's inverse dynamics split into the parts theta multiplies (see the module doc)."""

    def __init__(self, params: dict[str, Any]) -> None:
        robot = Robot.from_params(params)
        self.phys = PhysicalParams.from_params(params)
        bare = replace(self.phys, viscous_friction=(0.0,) * N_ACT, coulomb_friction=(0.0,) * N_ACT,
                       mass_scale=1.0, friction_scale=1.0)
        self.links = ClosedChainModel(robot, replace(bare, payload_mass=0.0))
        self.loaded = ClosedChainModel(robot, replace(bare, payload_mass=1.0))
        self.rotor = self.phys.reflected_inertia
        self.vc = self.phys.coulomb_velocity

    @staticmethod
    def _inverse(model: ClosedChainModel, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                 pose: np.ndarray | None) -> np.ndarray:
        """M (qdd - qdd_0): qdd_0 is the free motion (no torque, no friction), so -M qdd_0 = C qd + G."""
        m = model.mass_matrix(q, pose_hint=pose)
        free = np.array(model.accelerations(qd.tolist(), [0.0] * N_ACT, None))
        return m @ (qdd - free)

    def terms(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(links at s = 1, unit payload) torques (4,) at one sample, rotor excluded."""
        a = self._inverse(self.links, q, qd, qdd, None)  # warm-started along the run
        b = self._inverse(self.loaded, q, qd, qdd, self.links.pose)  # the same assembly mode
        return a - self.rotor * qdd, b - a


def build_rows(prep: _Prepared, reg: Regressor, opts: Options,
               progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A (rows, 10), y (rows,), [sample index, joint] per row) for one prepared recording."""
    n = prep.t.size
    a_rows, y_rows, where = [], [], []
    band = opts.reversal_band * reg.vc
    for k in range(n):
        if progress is not None and k % 200 == 0:
            progress(k, n)
        q, qd, qdd = prep.q[k], prep.qd[k], prep.qdd[k]
        links, unit = reg.terms(q, qd, qdd)
        fs = prep.friction_scale[k]
        for j in range(N_ACT):
            if abs(qd[j]) < band:
                continue
            row = np.zeros(len(NAMES))
            row[0] = prep.mass_scale[k] * links[j]
            row[1] = unit[j]
            row[2 + j] = fs * qd[j]
            row[2 + N_ACT + j] = fs * math.tanh(qd[j] / reg.vc)
            a_rows.append(row)
            y_rows.append(prep.tau[k, j] - reg.rotor * qdd[j] - prep.payload_add[k] * unit[j])
            where.append((k, j))
    if progress is not None:
        progress(n, n)
    if not a_rows:
        return np.zeros((0, len(NAMES))), np.zeros(0), np.zeros((0, 2), int)
    return np.array(a_rows), np.array(y_rows), np.array(where, int)


def _hac(scores: np.ndarray, lag: int) -> np.ndarray:
    """Newey-West long-run covariance of per-sample score vectors (samples x p)."""
    s = scores.T @ scores
    for ell in range(1, min(lag, len(scores) - 1) + 1):
        g = scores[ell:].T @ scores[:-ell]
        s += (1.0 - ell / (lag + 1)) * (g + g.T)
    return s


def fit(blocks: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]], lag: int, opts: Options) -> Identification:
    """Weighted least squares over every recording's rows; weights 1 / sigma per (recording,
    joint) from a first unweighted fit; Newey-West covariance within each recording."""
    a = np.concatenate([b[1] for b in blocks])
    y = np.concatenate([b[2] for b in blocks])
    joint = np.concatenate([b[3][:, 1] for b in blocks])
    rec = np.concatenate([np.full(len(b[2]), i) for i, b in enumerate(blocks)])
    if len(y) < 4 * len(NAMES):
        raise ConfigError(f"only {len(y)} usable equations: the recordings are too short or too still")
    missing = [NAMES[i] for i in range(len(NAMES)) if not np.any(a[:, i])]
    if missing:
        raise ConfigError(f"the recordings do not excite {', '.join(missing)} (no moving samples)")
    scale = np.sqrt((a * a).mean(axis=0))
    theta0 = np.linalg.lstsq(a / scale, y, rcond=None)[0] / scale
    r0 = y - a @ theta0
    w = np.ones_like(y)
    for i in range(len(blocks)):
        for j in range(N_ACT):
            m = (rec == i) & (joint == j)
            if m.any():
                w[m] = 1.0 / max(float(np.sqrt(np.mean(r0[m] ** 2))), 1e-9)
    aw, yw = a * w[:, None], y * w
    scale = np.sqrt((aw * aw).mean(axis=0))
    an = aw / scale
    bread = an.T @ an
    theta_n = np.linalg.solve(bread, an.T @ yw)
    theta = theta_n / scale
    r = yw - an @ theta_n
    meat = np.zeros_like(bread)
    for i, (_, _, _, where) in enumerate(blocks):
        m = rec == i
        # per-sample scores: the rows of one time sample (up to four joints) add up
        contrib = an[m] * r[m][:, None]
        n_samples = int(where[:, 0].max()) + 1 if len(where) else 0
        scores = np.zeros((n_samples, len(NAMES)))
        np.add.at(scores, where[:, 0], contrib)
        meat += _hac(scores, lag)
    inv = np.linalg.inv(bread)
    cov_n = inv @ meat @ inv
    cov = cov_n / np.outer(scale, scale)
    se = np.sqrt(np.diag(cov))
    corr = cov / np.outer(se, se)
    res = y - a @ theta
    rms = np.array([np.sqrt(np.mean(res[joint == j] ** 2)) if np.any(joint == j) else np.nan for j in range(N_ACT)])
    y_rms = np.array([np.sqrt(np.mean(y[joint == j] ** 2)) if np.any(joint == j) else np.nan for j in range(N_ACT)])
    r2 = np.array([1 - np.sum(res[joint == j] ** 2) / np.sum((y[joint == j] - y[joint == j].mean()) ** 2)
                   if np.any(joint == j) else np.nan for j in range(N_ACT)])
    return Identification(theta, se, theta - Z95 * se, theta + Z95 * se, corr, len(y),
                          sum(len(np.unique(b[3][:, 0])) for b in blocks), rms, y_rms, r2,
                          float(np.linalg.cond(an)), [b[0] for b in blocks], opts)


def identify(recordings: Sequence[Recording], params: dict[str, Any], opts: Options | None = None,
             progress: Callable[[str, int, int], None] | None = None) -> Identification:
    """theta from the recordings; `params` are the flat plant parameters of the model the
    recordings are compared with (geometry, nominal masses, rotor, v_c: par4.yaml's)."""
    opts = opts or Options()
    reg = Regressor(params)
    T = float(params["sample_time"])
    blocks = []
    for rec in recordings:
        prep = prepare(rec, reg.phys, T, opts)
        cb = None if progress is None else (lambda k, n, name=rec.name: progress(name, k, n))
        a, y, where = build_rows(prep, reg, opts, cb)
        blocks.append((rec.name, a, y, where))
    lag = max(1, int(round(opts.hac_lag_s / (T * max(1, opts.decimate)))))
    return fit(blocks, lag, opts)


def to_model_params(result: Identification, params: dict[str, Any]) -> dict[str, Any]:
    """The identified plant as model.* keys of the params file (flat, dotted): friction as it
    is, the payload as model.payload_mass, the inertia scale applied to the link masses and
    inertias it multiplies (the plant reads no mass_scale key: that is a fault field)."""
    s = result.value("mass_scale")
    out: dict[str, Any] = {f"model.{k}": float(params[f"model.{k}"]) * s for k in SCALED_KEYS}
    out["model.payload_mass"] = max(0.0, result.value("payload_mass"))
    out["model.viscous_friction"] = [max(0.0, result.value(f"viscous_friction_{j + 1}")) for j in range(N_ACT)]
    out["model.coulomb_friction"] = [max(0.0, result.value(f"coulomb_friction_{j + 1}")) for j in range(N_ACT)]
    return out
