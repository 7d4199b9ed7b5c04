"""Validation of a gain set as a whole, before a controller may use it.

Checks, each with a reason an operator can act on:
- shapes (4 per vector), finite values, signs where the paper requires positive definiteness;
- I + beta T invertible (eq. 14, Remark 2);
- the TDE condition eq. 25, ||I - M(q)^-1 M_bar||_2 < 1, against the plant model's M(q) at
  sample poses over the workspace;
- the discrete closed loop (ZOH plant at T, the law with its backward differences and delay)
  linearised at those poses: its spectral radius must stay below 1 - min_margin.
The linear plant is M(q) qdd = tau - B qd with B the model's viscous friction; Coulomb friction,
gravity and Coriolis terms are disturbances to it and are left out of the margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from par4_msgs_py.wiring import CONTROLLER_TYPES as TYPES

from .controllers import Gains

N = 4
_GAIN = "(the paper's gain matrices are positive definite)"
# Why each vector must be positive: only the gains are gains.
SIGN_REASONS = {"kp": _GAIN, "kd": _GAIN, "kp_star": _GAIN, "kd_star": _GAIN,
                "m_bar": "kg·m² (M_bar, the constant inertia estimate of eq. 23, is positive definite)",
                "torque_limit": "N·m (the saturation of each joint command; 0 would command nothing)"}


@dataclass
class Verdict:
    ok: bool
    reasons: list[str]
    tde_norm: float = float("nan")  # worst ||I - M^-1 M_bar|| over the poses
    spectral_radius: float = float("nan")  # worst closed-loop spectral radius over the poses

    def __str__(self) -> str:
        return "accepted" if self.ok else "; ".join(self.reasons)


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (numpy only)."""
    norm = np.linalg.norm(a, 1)
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    a_scaled = a / 2**squarings
    term, out = np.eye(a.shape[0]), np.eye(a.shape[0])
    for k in range(1, 20):
        term = term @ a_scaled / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


def discretise(mass: np.ndarray, damping: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of x = [q, qd], xdot = [qd, M^-1 (tau - B qd)] -> (Ad, Bd)."""
    m_inv = np.linalg.inv(mass)
    a = np.zeros((2 * N, 2 * N))
    a[:N, N:] = np.eye(N)
    a[N:, N:] = -m_inv @ np.diag(damping)
    b = np.zeros((2 * N, N))
    b[N:, :] = m_inv
    big = np.zeros((3 * N, 3 * N))
    big[: 2 * N, : 2 * N] = a
    big[: 2 * N, 2 * N :] = b
    phi = expm(big * t)
    return phi[: 2 * N, : 2 * N], phi[: 2 * N, 2 * N :]


def closed_loop(g: Gains, mass: np.ndarray, damping: np.ndarray) -> np.ndarray:
    """Regulation (q_d = 0) closed loop as z_{k+1} = Phi z_k.

    z = [q_k, ..., q_{k-L-1}, qd_k, tau_{k-1}, ..., tau_{k-L}]. The measured velocity is taken as
    the velocity at the tick: the drives report their own speed estimate, differenced over the
    plant's 1 ms internal step, not over the 5 ms control period (whose half-period lag alone
    makes the paper's SPD-TDE gains unstable: a decision documented in the README).
    """
    t, lag = g.sample_time, max(g.delay_steps, 1)
    ad, bd = discretise(mass, damping, t)
    nq = lag + 2  # q_k ... q_{k-L-1}
    size = N * (1 + nq + lag)  # qd, q history, tau history
    iq = lambda j: slice(N * j, N * (j + 1))  # q_{k-j} for j = 0..nq-1  # noqa: E731
    iqd = slice(N * nq, N * (nq + 1))
    itau = lambda j: slice(N * (nq + 1 + j - 1), N * (nq + 1 + j))  # tau_{k-j}, j = 1..L  # noqa: E731
    c = g.coupling()
    # tau_k = K z_k
    k = np.zeros((N, size))
    vel = np.zeros((N, size))
    vel[:, iqd] = np.eye(N)
    if g.controller_type in ("pd", "spd"):
        k[:, iq(0)] -= np.diag(g.kp) @ c
        k -= np.diag(g.kd) @ c @ vel
    else:
        mb = np.diag(g.m_bar)
        k[:, iq(0)] -= mb @ np.diag(g.kp_star) @ c
        k -= mb @ np.diag(g.kd_star) @ c @ vel
        k[:, itau(lag)] += np.eye(N)
        acc = np.zeros((N, size))  # (q_{k-L+1} - 2 q_{k-L} + q_{k-L-1}) / T^2
        acc[:, iq(lag - 1)] += np.eye(N)
        acc[:, iq(lag)] -= 2 * np.eye(N)
        acc[:, iq(lag + 1)] += np.eye(N)
        k -= mb @ acc / t**2
    phi = np.zeros((size, size))
    # plant: [q_{k+1}, qd_{k+1}] = Ad [q_k, qd_k] + Bd tau_k
    x_sel = np.zeros((2 * N, size))
    x_sel[:N, iq(0)] = np.eye(N)
    x_sel[N:, iqd] = np.eye(N)
    nxt = ad @ x_sel + bd @ k
    phi[iq(0)] = nxt[:N]
    phi[iqd] = nxt[N:]
    for j in range(1, nq):  # shift the position history
        phi[iq(j), iq(j - 1)] = np.eye(N)
    if g.controller_type == "spd_tde":
        phi[itau(1)] = k
        for j in range(2, lag + 1):
            phi[itau(j), itau(j - 1)] = np.eye(N)
    return phi


def validate(g: Gains, masses: list[np.ndarray], damping: np.ndarray, min_margin: float = 0.0) -> Verdict:
    """All checks; `masses` are M(q) at sample poses of the workspace, `damping` the joint B."""
    reasons: list[str] = []
    if g.controller_type not in TYPES:
        return Verdict(False, [f"controller_type {g.controller_type!r} is not one of {', '.join(TYPES)}"])
    for name in ("kp", "kd", "beta", "kp_star", "kd_star", "m_bar", "torque_limit"):
        v = getattr(g, name)
        if v.shape != (N,):
            reasons.append(f"{name} must have 4 values, got {v.size}")
        elif not np.all(np.isfinite(v)):
            reasons.append(f"{name} must be finite")
        elif name == "beta" and np.any(v < 0):
            reasons.append("beta must be >= 0 (positive semi-definite coupling)")
        elif np.any(v <= 0) and name in SIGN_REASONS:
            reasons.append(f"{name} must be > 0 {SIGN_REASONS[name]}")
    if g.delay_steps < 1:
        reasons.append("delay_steps must be >= 1 period (L is at least one sample)")
    if not (g.sample_time > 0 and np.isfinite(g.sample_time)):
        reasons.append("sample_time must be > 0 s")
    if not (np.isfinite(g.accel_filter_hz) and g.accel_filter_hz >= 0):
        reasons.append("accel_filter_hz must be >= 0 Hz (0 = off)")
    if reasons:
        return Verdict(False, reasons)
    c = g.coupling()
    # With beta >= 0, I + beta T is strictly diagonally dominant and so always invertible; the
    # check stays for beta changes that bypass the sign test (it costs nothing).
    if abs(np.linalg.det(c)) < 1e-9 or np.linalg.cond(c) > 1e6:
        return Verdict(False, ["I + beta T is singular for this beta (eq. 14 needs it invertible)"])
    tde = max(float(np.linalg.norm(np.eye(N) - np.linalg.solve(m, np.diag(g.m_bar)), 2)) for m in masses)
    if g.controller_type == "spd_tde" and not tde < 1.0:
        reasons.append(f"TDE condition eq. 25 fails: max ||I - M^-1 M_bar|| = {tde:.3f} >= 1 "
                       f"(choose 0 < m_bar < 2 M over the workspace)")
    rho = max(float(np.max(np.abs(np.linalg.eigvals(closed_loop(g, m, damping))))) for m in masses)
    if not rho < 1.0 - min_margin:
        reasons.append(f"discrete closed loop unstable or too close: spectral radius {rho:.4f} "
                       f">= {1.0 - min_margin:.4f}")
    return Verdict(not reasons, reasons, tde, rho)
