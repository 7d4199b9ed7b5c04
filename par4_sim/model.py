"""The integrator of the closed-chain model (par4_control.dynamics) used by the simulated drives.

Integrator (Integrator.advance): one dynamics evaluation per sub-step, second order. It is velocity
Verlet with a predicted velocity for the velocity-dependent terms (Coriolis, friction):
    q+ = q + h qd + h^2/2 a,  a+ = f(q+, qd + h a),  qd+ = qd + h/2 (a + a+),
plus one cheaper evaluation (same configuration, no closure work) at the start of each control
period because the torque changes there. Global error O(h^2) (energy drift shrinks 4x when h
halves, see the tests); explicit, so stable while h x (friction slope / M) < 2 - the tanh Coulomb
slope c / v_c is the stiffest term (~800 s^-1 nominal, so h = 1 ms is fine up to friction_scale ~2).

End stops: a sub-step that is on a stop, or that would end on one, is integrated again as
end_stop_substeps shorter steps (the rejected step is re-closed from its start, so it cannot switch
assembly mode). Away from the stops every operation is the one without stops: those runs are
bit-identical.

Two implementations of advance, chosen by `backend` (the plant's dynamics_backend parameter):
"python", the reference below, and "compiled", par4_sim._plant_core (native/plant_core, built by
make setup against the pin wheel's Pinocchio): the same operations in the same order, so the same
bits (test/test_plant_core.py), several times faster. "auto" takes the compiled one when it is built
and importable (not after a colcon build, which does not compile it) and says which is in force
(Integrator.backend, a log line). With "compiled", SimBackend (par4_sim.drives) also runs its drive
chain's per-period arithmetic through the same module (the DAC conditioning, the encoder model
drawing from the same numpy Generator through numpy's own libnpyrandom), held equal to its Python
reference by the same tests.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from par4_control.compiled import choose, why_unusable
from par4_control.dynamics import N_ACT, ClosedChainModel

try:  # optional: built by make setup (tools/build_native.sh)
    from . import _plant_core
    _CORE_ERROR = ""
except ImportError as _exc:  # not built (a colcon build), or built for another Python / pin
    _plant_core = None
    _CORE_ERROR = str(_exc)

# What this code calls in the module: one built before a function was added (a stale build next to
# newer sources, e.g. copied, or after a colcon build that does not rebuild it) is not used.
_CORE_API = ("Core", "sense", "condition", "DRIVE_STATE")
_log = logging.getLogger("par4_sim.model")


def compiled_backend() -> tuple[bool, str]:
    """(whether par4_sim._plant_core can be used, what it is or why not)."""
    why = why_unusable(_plant_core, "par4_sim._plant_core", _CORE_API, _CORE_ERROR)
    return (False, why) if why else (True, f"par4_sim._plant_core (C++, Pinocchio {_plant_core.PINOCCHIO_VERSION})")


def resolve_backend(requested: str) -> tuple[str, str]:
    """("python" | "compiled", a line saying which and why) for a dynamics_backend value;
    ConfigError for an unknown value or for "compiled" when it is not there."""
    return choose("dynamics_backend", requested, *compiled_backend())


class SimulationError(RuntimeError):
    """The simulated mechanism left the region where it can be closed (see Integrator.advance)."""


class Integrator:
    """(q_a, qd_a) of the shoulders advanced by the scheme in the module docstring."""

    def __init__(self, model: ClosedChainModel, step: float, backend: str = "auto") -> None:
        self.model = model
        self.h = float(step)
        self.backend, self.backend_info = resolve_backend(backend)  # "python" | "compiled", and why
        _log.info(self.backend_info)
        self._core = None
        if self.backend == "compiled":
            text, cons, consts, prox = model.core_spec()
            self._core = _plant_core.Core(text, cons, consts, prox)
            self._core_params = None  # the PhysicalParams the core was given (set_params makes new ones)
            self._core_generation = -1  # the model's cache_generation the core holds
        self._q = list(model.configured_q) if model.configured_q is not None else [0.0] * N_ACT
        self._qd = [0.0] * N_ACT
        self._pose = model.pose
        self.q_before_last: list[float] = list(self._q)  # q one sub-step ago: the drives' speed estimate

    @property
    def q(self) -> np.ndarray:
        return np.array(self._q)

    @property
    def qd(self) -> np.ndarray:
        return np.array(self._qd)

    @property
    def q_list(self) -> list[float]:
        """q as the integrator keeps it (a list; read it, do not change it): no array per read."""
        return self._q

    def reset(
        self, q_a: np.ndarray, qd_a: np.ndarray | None = None, pose_hint: np.ndarray | None = None,
    ) -> None:
        """Start at (q_a, qd_a); pose_hint picks the assembly mode (see ClosedChainModel.configure)."""
        q = np.asarray(q_a, dtype=float).reshape(N_ACT)
        qd = np.zeros(N_ACT) if qd_a is None else np.asarray(qd_a, dtype=float).reshape(N_ACT)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            raise ValueError("initial state must be finite")
        self._pose = self.model.configure(q, pose_hint)
        self._q, self._qd = q.tolist(), qd.tolist()
        self.q_before_last = list(self._q)

    def advance(self, tau_joint: np.ndarray, n_steps: int, wrench: np.ndarray | None = None) -> None:
        """n_steps sub-steps with tau_joint (joint torque, N·m) and wrench held.

        All or nothing: if the mechanism reaches a configuration that cannot be closed (a parallel
        singularity, which the end stops keep it away from for any drive torque; a platform torque
        fault of ~1000 N·m can still get there), SimulationError is raised and the state is the one
        before the call.
        """
        m, h = self.model, self.h
        tau = np.asarray(tau_joint, dtype=float).reshape(N_ACT)
        w = None if wrench is None else np.asarray(wrench, dtype=float).reshape(4)
        if self._core is not None:  # the core reads the arrays' four doubles itself
            self._advance_compiled(tau, n_steps, w)
            return
        q, qd = self._q, self._qd
        if m.configured_q != q:  # someone used the model elsewhere (mass_matrix...): back on our branch
            m.configure(np.array(q), pose_hint=self._pose)
        tau = tau.tolist()
        w = None if w is None else w.tolist()
        pose0 = m.pose
        try:
            m.close_at(q)
            acc = m.accelerations(qd, tau, w)
            hh = 0.5 * h * h
            q_prev = q
            contact = m.penetrating()
            fine = m.params.end_stop_substeps
            hf = h / fine
            hhf = 0.5 * hf * hf
            for _ in range(n_steps):
                q_prev = q
                if not contact:
                    start = m.pose.tolist()
                    q_new = [x + h * v + hh * a for x, v, a in zip(q, qd, acc, strict=True)]
                    try:
                        m.close_at(q_new)
                        free = not m.penetrating()
                    except ValueError:  # too violent a step to close: try it again in shorter ones
                        free = False
                    if free:  # the ordinary step, the same arithmetic as without stops
                        acc_new = m.accelerations([v + h * a for v, a in zip(qd, acc, strict=True)], tau, w)
                        qd = [v + 0.5 * h * (a + b) for v, a, b in zip(qd, acc, acc_new, strict=True)]
                        q, acc = q_new, acc_new
                        continue
                    # Back to the step's start on its own assembly branch (the rejected q_new may
                    # have closed on another), then the step again below.
                    if not m.close_from(q, start):
                        raise ValueError(f"cannot re-close at q = {q}")
                # On a stop, or reaching one during this step: the step again as `fine` shorter ones,
                # so that the stiff contact stays resolved (see the module docstring).
                for _ in range(fine):
                    q = [x + hf * v + hhf * a for x, v, a in zip(q, qd, acc, strict=True)]
                    m.close_at(q)
                    acc_new = m.accelerations([v + hf * a for v, a in zip(qd, acc, strict=True)], tau, w)
                    qd = [v + 0.5 * hf * (a + b) for v, a, b in zip(qd, acc, acc_new, strict=True)]
                    acc = acc_new
                contact = m.penetrating()
            if not all(math.isfinite(x) for x in qd):
                raise ValueError("non-finite velocity")
        except (ValueError, ArithmeticError) as exc:  # no closure, or a universal joint locked up
            m.configure(np.array(self._q), pose_hint=pose0)
            raise SimulationError(f"simulation stopped near q = {np.round(q, 4).tolist()}: {exc}") from exc
        self._q, self._qd, self._pose = q, qd, m.pose
        self.q_before_last = q_prev

    def _advance_compiled(self, tau: np.ndarray, n_steps: int, w: np.ndarray | None) -> None:
        """advance() by par4_sim._plant_core: the loop above, in C++, on a copy of the model's cache
        (sent when the model's changed, taken back after)."""
        self.prepare_core()
        try:
            q, qd, q_prev, cache = self._core.advance(self._q, self._qd, tau, w, n_steps, self.h)
        except (ValueError, ArithmeticError) as exc:  # (message, q it stopped near), as above
            raise self.core_failure(exc) from exc
        self.adopt_core(q, qd, q_prev, cache)

    def prepare_core(self) -> None:
        """Before the core advances: it holds the model's parameters and closed configuration (sent
        when the model's changed), and the model is closed at the integrator's q."""
        m, core = self.model, self._core
        if m.configured_q != self._q:  # someone used the model elsewhere (mass_matrix...): back on our branch
            m.configure(np.array(self._q), pose_hint=self._pose)
        if m.params is not self._core_params:  # set_params (faults): new inertias, friction, stops
            core.set_model(m.model.saveToString())
            core.set_params(*m.core_params())
            self._core_params = m.params
        if m.cache_generation != self._core_generation:
            core.load(*m.cache_state())

    def core_failure(self, exc: Exception) -> SimulationError:
        """The core's ValueError / ArithmeticError ((message, q it stopped near)) as advance()'s
        SimulationError; the model is put back where it was (the core did not touch it)."""
        msg, q_at = exc.args if len(exc.args) == 2 else (str(exc), self._q)
        self.model.configure(np.array(self._q), pose_hint=self.model.pose)
        return SimulationError(f"simulation stopped near q = {np.round(q_at, 4).tolist()}: {msg}")

    def adopt_core(self, q: list[float], qd: list[float], q_prev: list[float], cache: tuple) -> None:
        """The core's advance taken back: the new state, and its cache into the model."""
        self._core_generation = self.model.adopt_cache(cache)
        self._q, self._qd, self._pose = q, qd, cache[1]  # the pose as a list: only ever a pose_hint
        self.q_before_last = q_prev
