"""PD, synchronous PD (eq. 17) and SPD with a time-delay estimator (eq. 23), one tick at a time.

Errors follow the paper: e = q_d - q, e_s = T e (eq. 11-12), E = (I + beta T) e (eq. 14),
E_dot = (I + beta T) e_dot (eq. 15). Laws:

    PD       tau = Kp e + Kd e_dot
    SPD      tau = Kp E + Kd E_dot                                         (eq. 17)
    SPD-TDE  tau = M_bar (qdd_d + Kd* E_dot + Kp* E) + tau_{t-L} - M_bar qdd_{t-L}   (eq. 23)

TDE details the paper leaves open, decided here: L is `delay_steps` control periods; tau_{t-L} is
what the drives actually applied L periods ago. The drives report it (the joint state's effort: at
tick k, the drive output over period k-1), but only to their command resolution (a DAC step), and
that quantisation fed back through the estimator doubles the nominal tracking error. So per joint:
where the reported effort agrees with this controller's own previous command to within
`applied_tolerance` (the drive's resolution), the command itself is taken (as in the paper);
where it does not (torque off, e-stop, brakes, watchdog, a stalled controller, a delayed drive),
the reported effort is. The controller's own past alone would let the estimate wind up whenever
the drives did not apply it, remembering torque that never acted. Without a reported effort
(offline unit use) the own commands stand in. qdd_{t-L} is the second backward
difference of the measured positions centred on t-L, (q_{k-L+1} - 2 q_{k-L} + q_{k-L-1}) / T^2,
optionally low-passed (off by default, as in the paper).
The histories are kept whatever law runs, so a switch to SPD-TDE finds valid past data; every
switch of law or gains is blended over `blend_ticks` ticks from the old output to the new one.

Two implementations of `update`, chosen by `backend`: "python", the reference below, and
"compiled", par4_control._control_core (native/control_core): the same operations in the same
order, so the same bytes (test/test_control_core.py). "auto" takes the compiled one when it is
built and the law fits it (par4_control.compiled).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from . import compiled
from .config import ConfigError
from .metrics import SYNC_T as T_SYNC  # eq. 12, built from wiring.SYNC_PAIRS

N = 4
LAW_CODES = {"pd": 0, "spd": 1, "spd_tde": 2}  # the compiled core's law types
MAX_COMPILED_DELAY = 62  # the compiled core keeps delay_steps + 2 <= 64 past samples


@dataclass(frozen=True)
class Gains:
    """Everything a law needs; vectors are the diagonals of the paper's diagonal matrices (SI)."""

    # No defaults: the numbers live in config/par4.yaml (`controller:`), see from_params/configured.
    controller_type: str
    kp: np.ndarray
    kd: np.ndarray
    beta: np.ndarray
    kp_star: np.ndarray
    kd_star: np.ndarray
    m_bar: np.ndarray
    torque_limit: np.ndarray
    delay_steps: int
    accel_filter_hz: float
    sample_time: float

    @staticmethod
    def configured(params_file=None) -> Gains:
        """The gains of config/par4.yaml (or another parameter file)."""
        from .config import load_node_params

        return Gains.from_params(load_node_params("controller", params_file))

    @staticmethod
    def from_params(params: dict[str, Any]) -> Gains:
        """From flat controller parameters; shapes and types are checked, not the physics."""
        try:
            vec = {name: np.asarray(params[name], dtype=float).reshape(-1) for name in GAIN_NAMES}
            gains = Gains(
                controller_type=str(params["controller_type"]),
                delay_steps=int(params["delay_steps"]),
                accel_filter_hz=float(params["accel_filter_hz"]),
                sample_time=float(params["sample_time"]),
                **vec,
            )
        except KeyError as exc:
            raise ConfigError(f"missing controller parameter {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bad controller parameter: {exc}") from exc
        return gains

    def with_changes(self, **changes: Any) -> Gains:
        vec = {k: np.asarray(v, dtype=float).reshape(-1) for k, v in changes.items() if k in GAIN_NAMES}
        rest = {k: v for k, v in changes.items() if k not in GAIN_NAMES}
        return replace(self, **vec, **rest)

    def coupling(self) -> np.ndarray:
        """I + beta T (eq. 14); identity for plain PD."""
        if self.controller_type == "pd":
            return np.eye(N)
        return np.eye(N) + np.diag(self.beta) @ T_SYNC

    def compiled_law(self) -> tuple | None:
        """The law as the compiled core takes it; None where the core does not hold it
        (why_not_compiled). What the reference derives from the gains (I + beta T, the filter's
        coefficient, T^2) is computed here, in Python, as the reference computes it."""
        if self.why_not_compiled():
            return None
        vec = lambda v: np.ascontiguousarray(v, dtype=np.float64)  # noqa: E731
        a = 1.0 - np.exp(-2.0 * np.pi * self.accel_filter_hz * self.sample_time)
        return (LAW_CODES[self.controller_type], vec(self.kp), vec(self.kd), vec(self.kp_star),
                vec(self.kd_star), vec(self.m_bar), vec(self.torque_limit), vec(self.coupling()),
                self.delay_steps, int(self.accel_filter_hz > 0), float(a), self.sample_time**2)

    def why_not_compiled(self) -> str:
        if self.controller_type not in LAW_CODES:
            return f"controller_type {self.controller_type!r} is not one of {', '.join(LAW_CODES)}"
        if not 1 <= self.delay_steps <= MAX_COMPILED_DELAY:  # 0 has no past to estimate from
            return f"delay_steps {self.delay_steps} is outside [1, {MAX_COMPILED_DELAY}]"
        if any(np.asarray(x).shape != (N,) for x in (self.kp, self.kd, self.kp_star, self.kd_star,
                                                      self.m_bar, self.torque_limit, self.beta)):
            return "a gain vector is not 4 long"
        if (np.count_nonzero(self.coupling(), axis=1) > 2).any():  # not with T's two per row (eq. 12)
            return "a row of I + beta T has more than two nonzero entries"
        return ""


# Derived from Gains, so a gain is declared once (its field; its value and spec live in config/):
# the vector gains (diagonals of the paper's matrices), and every parameter of a gain set, which the
# controller validates as a whole and takes live (sample_time is the shared, read-only period).
GAIN_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Gains) if f.type == "np.ndarray")
GAIN_SET: tuple[str, ...] = tuple(f.name for f in fields(Gains) if f.name != "sample_time")


@dataclass
class Output:
    """One tick's result; every field is (4,) and finite (the controller guarantees it). In the
    order of the controller state's rows after q_d and q (wiring.CONTROLLER_STATE_ROWS), so a
    compiled tick writes them straight into the message's bytes (ControllerNode.publish)."""

    e: np.ndarray
    e_s: np.ndarray
    E: np.ndarray
    E_dot: np.ndarray
    N_hat: np.ndarray
    u: np.ndarray
    tau: np.ndarray


class Controller:
    """Stateful controller; `update` is called once per control period with measured q, qd."""

    def __init__(self, gains: Gains, blend_ticks: int = 20, applied_tolerance: float = 0.0,
                 backend: str = "auto") -> None:
        self._core = None
        self.gains = gains
        self.blend_ticks = blend_ticks
        self.applied_tolerance = applied_tolerance  # N·m: the drive's command resolution
        self._previous: Gains | None = None
        self._blend_left = 0
        # Per gain set, what the law derives from it (coupling, -limit): built once, not per tick.
        self._derived_of: dict[int, tuple[Gains, np.ndarray, np.ndarray]] = {}
        self.backend, self.backend_info = compiled.resolve(backend)  # "python" | "compiled", and why
        if self.backend == "compiled":
            why = gains.why_not_compiled()
            if why and backend == "compiled":
                raise ConfigError(f"compute_backend compiled: {why}")
            if why:
                self.backend, self.backend_info = "python", f"compute backend: python, since {why}"
            else:
                self._core = compiled.core.Core(gains.compiled_law(), self._blend_ticks, self._applied_tolerance)
        self.reset()

    @property
    def blend_ticks(self) -> int:
        """Ticks a gain change blends over (read at every tick of a blend)."""
        return self._blend_ticks

    @blend_ticks.setter
    def blend_ticks(self, ticks: int) -> None:
        self._blend_ticks = int(ticks)
        if self._core is not None:
            self._core.set_blend_ticks(self._blend_ticks)

    @property
    def applied_tolerance(self) -> float:
        """N·m: the drive's command resolution (see the module docstring)."""
        return self._applied_tolerance

    @applied_tolerance.setter
    def applied_tolerance(self, tolerance: float) -> None:
        self._applied_tolerance = float(tolerance)
        if self._core is not None:
            self._core.set_tolerance(self._applied_tolerance)

    def _derived(self, g: Gains) -> tuple[np.ndarray, np.ndarray]:
        entry = self._derived_of.get(id(g))
        if entry is None or entry[0] is not g:
            entry = (g, g.coupling(), -g.torque_limit)
            live = {id(x) for x in (self.gains, self._previous) if x is not None}
            self._derived_of = {k: v for k, v in self._derived_of.items() if k in live}
            self._derived_of[id(g)] = entry
        return entry[1], entry[2]

    def reset(self) -> None:
        if self._core is not None:
            self._core.reset()
            return
        depth = max(self.gains.delay_steps, 1) + 2
        self._q_hist: deque[np.ndarray] = deque(maxlen=depth)
        self._tau_hist: deque[np.ndarray] = deque(maxlen=depth)  # tau_{k-1}, tau_{k-2}, ... newest last
        self._qdd_filtered = np.zeros(N)
        self._pending_tau: np.ndarray | None = None  # last command, tau_{k-1} when no effort is given
        self._seeded = False  # tau_{k-1} was seeded (see seed): the next reported effort is not it
        self._previous, self._blend_left = None, 0

    def set_gains(self, gains: Gains) -> None:
        """Take new (validated) gains at the next tick, blending from the old law's output.
        ConfigError (nothing changed) for a law the compiled core does not hold, when it runs."""
        if self._core is not None:
            law = gains.compiled_law()
            if law is None:
                raise ConfigError(f"the compiled controller cannot take these gains: {gains.why_not_compiled()}")
            self._core.set_gains(law)
            self.gains = gains
            return
        if gains.delay_steps + 2 > (self._q_hist.maxlen or 0):
            self._q_hist = deque(self._q_hist, maxlen=gains.delay_steps + 2)
            self._tau_hist = deque(self._tau_hist, maxlen=gains.delay_steps + 2)
        self._previous, self._blend_left = self.gains, self.blend_ticks
        self.gains = gains

    def _measured_accel(self, g: Gains) -> np.ndarray:
        """qdd at t-L from positions (q_{k-L+1}, q_{k-L}, q_{k-L-1}); zero until history exists."""
        lag = g.delay_steps
        if len(self._q_hist) < lag + 2:
            return np.zeros(N)
        newest = len(self._q_hist) - 1  # index of q_k
        q_a, q_b, q_c = (self._q_hist[newest - lag + 1], self._q_hist[newest - lag],
                         self._q_hist[newest - lag - 1])
        raw = (q_a - 2.0 * q_b + q_c) / g.sample_time**2
        if g.accel_filter_hz <= 0:
            return raw
        a = 1.0 - np.exp(-2.0 * np.pi * g.accel_filter_hz * g.sample_time)
        self._qdd_filtered = self._qdd_filtered + a * (raw - self._qdd_filtered)
        return self._qdd_filtered

    def _law(self, g: Gains, q_d, qd_d, qdd_d, q, qd) -> Output:
        e = q_d - q
        e_dot = qd_d - qd
        e_s = T_SYNC @ e
        c = self._derived(g)[0]
        big_e, big_e_dot = c @ e, c @ e_dot
        zero = np.zeros(N)
        if g.controller_type in ("pd", "spd"):
            tau = g.kp * big_e + g.kd * big_e_dot
            return Output(e, e_s, big_e, big_e_dot, zero, zero, tau)
        u = qdd_d + g.kd_star * big_e_dot + g.kp_star * big_e
        lag = g.delay_steps
        tau_past = self._tau_hist[-lag] if len(self._tau_hist) >= lag else zero
        n_hat = tau_past - g.m_bar * self._measured_accel(g)
        return Output(e, e_s, big_e, big_e_dot, n_hat, u, g.m_bar * u + n_hat)

    def update(self, q_d: np.ndarray, qd_d: np.ndarray, qdd_d: np.ndarray, q: np.ndarray,
               qd: np.ndarray, applied: np.ndarray | None = None, out: np.ndarray | None = None) -> Output:
        """One tick. `applied`: the drive output over the last period (the state's effort), which
        becomes tau_{k-1} of the TDE; None = this controller's previous command stands in.
        Inputs must be finite (the node checks); the output torque is saturated and a non-finite
        result (which finite inputs cannot produce) is replaced by zero, never sent.
        `out`: a C-ordered (7, 4) float64 array the compiled path fills and the Output's fields
        view (Output's, in its order), so a caller that keeps one saves the allocation;
        its rows are overwritten by the next tick."""
        if self._core is not None:
            rows = np.empty((7, N)) if out is None else out
            self._core.update(_f64(q_d), _f64(qd_d), _f64(qdd_d), _f64(q), _f64(qd),
                              None if applied is None else _f64(applied), rows)
            return Output(*rows)
        self._q_hist.append(np.array(q, dtype=float))
        if self._seeded:
            self._seeded = False
        elif applied is not None:
            applied = np.array(applied, dtype=float)
            own = self._pending_tau
            if own is not None:  # the drive applied our command, to its resolution: take the command
                applied = np.where(np.abs(applied - own) <= self.applied_tolerance, own, applied)
            self._tau_hist.append(applied)
        elif self._pending_tau is not None:
            self._tau_hist.append(self._pending_tau)
        out = self._law(self.gains, q_d, qd_d, qdd_d, q, qd)
        if self._blend_left > 0 and self._previous is not None:
            old = self._law(self._previous, q_d, qd_d, qdd_d, q, qd)
            w = 1.0 - self._blend_left / (self.blend_ticks + 1)
            out.tau = (1.0 - w) * old.tau + w * out.tau
            self._blend_left -= 1
        # Saturated, and a non-finite value zeroed (np.clip and np.nan_to_num give the same bits
        # at 4x the cost on a 4-vector).
        finite = np.where(np.isfinite(out.tau), out.tau, 0.0)
        out.tau = np.minimum(np.maximum(finite, self._derived(self.gains)[1]), self.gains.torque_limit)
        self._pending_tau = out.tau.copy()
        return out

    def seed(self, tau: np.ndarray) -> None:
        """Re-enter with tau_{k-1} = `tau`: the torque that last held the platform, where the brakes
        have kept it since. The estimate then starts from the load it carried, not from zero (which
        lets the platform sag until the estimator has learnt the load again)."""
        if self._core is not None:
            self._core.seed(_f64(tau))
            return
        self.hold()
        self._tau_hist.append(np.array(tau, dtype=float))
        self._seeded = True

    def tick(self, plan, desired, q_min, q_max, q, qd, effort, holding, hold: int, head: tuple, rows, cmd) -> bool:
        """The compiled backend's whole steady tick of the controller node in one call
        (_control_core's Core.tick: the plan sampled or given in `desired`, held at the joint
        limits, the holding torque recorded, `update` with applied = effort, both messages' values
        written). Returns whether the sample was held at a limit. ControllerNode.python_tick is its
        reference."""
        if self._core is None:
            raise RuntimeError("Controller.tick needs the compiled backend")
        return self._core.tick(plan, desired, q_min, q_max, q, qd, effort, holding, hold, head, rows, cmd)

    def hold(self) -> None:
        """A tick with zero torque (stale input): the TDE's past is no longer contiguous, drop it.
        It re-enters from what the drives report, never from torque it remembers commanding."""
        if self._core is not None:
            self._core.hold()
            return
        self._q_hist.clear()
        self._tau_hist.clear()
        self._pending_tau = None
        self._seeded = False
        self._qdd_filtered = np.zeros(N)


def _f64(x) -> np.ndarray:
    """x as the compiled core reads it: 4 float64, C order (a copy only where x is not already)."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(x, dtype=np.float64)
