"""The simulator core behind the plant node and the offline in-process simulator (no rclpy).

    plant = Plant.from_config(seed=1)          # or Plant(load_node_params("plant"), seed=1)
    s = plant.reset()                          # at rest at plant.initial_pose, torque off
    s = plant.step(tau)                        # one control period T = sample_time; None = torque off
    s = plant.step(tau, fresh=False)           # no new command this period: the drive runs on its own
    plant.set_brake(True)                      # joints locked, servo off; time and encoders run on

step() holds the command over the period and integrates `internal_steps` sub-steps; everything is
deterministic, so the same seed and commands give bit-identical states.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from par4_control.config import ConfigError, load_node_params
from par4_control.dynamics import ClosedChainModel, PhysicalParams
from par4_control.kinematics import Robot

from .drives import DriveBackend, DriveParams, SimBackend
from .faults import FaultState


@dataclass(frozen=True)
class PlantState:
    """One period's outputs: the measurement the controller sees and the simulator's truth."""

    t: float  # s
    tick: int
    q: np.ndarray  # measured, rad
    qd: np.ndarray  # measured (backward difference), rad/s
    effort: np.ndarray  # the drive's output torque over the last period, N·m (before alpha; JointReading)
    q_true: np.ndarray
    qd_true: np.ndarray
    pose: np.ndarray  # platform (x, y, z, theta), m and rad
    saturated: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))  # DAC clipped effort

    @classmethod
    def of(cls, *values: Any) -> PlantState:
        """PlantState(*values) with every field given, without the frozen __init__'s nine
        object.__setattr__ calls (a third of Plant.state's cost, every period)."""
        self = object.__new__(cls)
        self.__dict__.update(zip(_STATE_FIELDS, values, strict=True))
        return self


_STATE_FIELDS = tuple(f.name for f in fields(PlantState))


class Plant:
    """Simulated (or real, through `backend`) robot advanced one control period at a time."""

    def __init__(self, params: dict[str, Any], seed: int = 0, backend: DriveBackend | None = None) -> None:
        try:
            self.sample_time = float(params["sample_time"])
            self.internal_steps = int(params["internal_steps"])
            self.initial_pose = np.asarray(params["initial_pose"], dtype=float).reshape(4)
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"plant parameters: {exc}") from exc
        self.model: ClosedChainModel | None = None
        if backend is None:
            kind = params.get("backend", "sim")
            if kind != "sim":
                raise ConfigError(f"backend {kind!r} needs a DriveBackend instance; only 'sim' is built in")
            self.model = ClosedChainModel(Robot.from_params(params), PhysicalParams.from_params(params))
            backend = SimBackend(self.model, DriveParams.from_params(params), self.sample_time,
                                 self.internal_steps, seed=seed, initial_pose=self.initial_pose,
                                 dynamics_backend=str(params.get("dynamics_backend", "auto")))
        self.backend = backend
        self._faults = FaultState()

    @staticmethod
    def from_config(path: str | Path | None = None, seed: int = 0) -> Plant:
        """From the `plant` section of config/par4.yaml (or another parameter file)."""
        return Plant(load_node_params("plant", path), seed=seed)

    def reset(self, pose: np.ndarray | None = None) -> PlantState:
        """At rest at pose (default initial_pose), torque off, t = 0; faults are kept."""
        self.backend.reset(self.initial_pose if pose is None else pose)
        return self.state()

    def step(self, tau_cmd: np.ndarray | None, fresh: bool = True) -> PlantState:
        """One period with tau_cmd (N·m at the joints, (4,)) held, or torque off for None.

        fresh=False: no new command reaches the drive this period (tau_cmd is not applied); it runs
        on the command it latched, subject to its own timeout (drive.command_timeout_periods). None
        turns torque off either way. A non-finite or wrong-length command raises ValueError before
        anything moves.
        """
        if tau_cmd is None:
            self.backend.torque_off()
        elif fresh:
            self.backend.apply(tau_cmd)
        self.backend.advance()
        return self.state()

    @property
    def dynamics_backend(self) -> str:
        """The simulator's integrator in force: "python" or "compiled" (par4_sim.model); "" for a
        hardware backend."""
        return self.backend.integrator.backend if isinstance(self.backend, SimBackend) else ""

    @property
    def dynamics_backend_info(self) -> str:
        """A line saying which integrator is in force and why (for the node's log)."""
        return self.backend.integrator.backend_info if isinstance(self.backend, SimBackend) else ""

    def holding_torque(self) -> np.ndarray:
        """Gravity at the current configuration, N·m at the joints: the constant command that
        keeps the platform where it is (a test's or a bench's commander that must not drift)."""
        if self.model is None:
            raise RuntimeError("holding_torque needs the simulated backend")
        return self.model.gravity(self.state().q_true)

    def set_brake(self, engaged: bool) -> None:
        """Brakes on (joints locked at rest, servo off) or off (from rest at the held angles)."""
        self.backend.set_brake(engaged)

    @property
    def brake_engaged(self) -> bool:
        return self.backend.brake_engaged

    @property
    def timed_out(self) -> bool:
        """The drive's command timeout has cut the torque (see SimBackend)."""
        return self.backend.timed_out

    def set_faults(self, faults: FaultState) -> None:
        self.backend.set_faults(faults)
        self._faults = faults

    @property
    def faults(self) -> FaultState:
        return self._faults

    @property
    def t(self) -> float:
        return self.backend.time

    @property
    def tick(self) -> int:
        return self.backend.tick

    def state(self) -> PlantState:
        b = self.backend
        q, qd, effort, saturated, q_true, qd_true, pose = b.snapshot()
        return PlantState.of(b.time, b.tick, q, qd, effort, q_true, qd_true, pose, saturated)

    def closure_error(self) -> float:
        """Loop-closure gap of the simulated mechanism (m), from Pinocchio's frames."""
        if self.model is None:
            raise RuntimeError("closure_error needs the simulated backend")
        return self.model.closure_error()
