"""The fault state the plant applies: actuator faults, load, disturbance, modelling and sensor errors.

One immutable value, validated on construction, that travels as a Float64MultiArray laid out by
par4_msgs_py.wiring.FAULT_FIELDS (the wiring module is the only place that layout is written down;
to_array/from_array map fields by name, so they follow it). FaultState() is the nominal robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from par4_msgs_py.wiring import FAULT_FIELDS

MAX_DELAY_STEPS = 100  # periods; the drive keeps this much command history

_VECTORS = {"alpha": ("alpha_1", "alpha_2", "alpha_3", "alpha_4"),
            "force": ("force_x", "force_y", "force_z", "torque_z")}


@dataclass(frozen=True)
class FaultState:
    """What the plant must apply on top of the nominal model (SI units).

    alpha: motor efficiency per joint, (0, 1] (eq. 9; 1 = healthy)
    payload_mass: kg on the upper bar
    force: (fx, fy, fz, mz) N, N·m applied to the platform at P by the environment (+fz pushes up)
    mass_scale: true link masses / nominal (> 0); friction_scale: true friction / nominal (>= 0)
    sensor_noise_std: rad, white noise on the reported joint positions
    encoder_dropout: probability per sample and joint of repeating the last reading
    command_delay_steps: extra periods between command and torque, 0..MAX_DELAY_STEPS
    """

    alpha: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    payload_mass: float = 0.0
    force: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    sensor_noise_std: float = 0.0
    encoder_dropout: float = 0.0
    command_delay_steps: int = 0

    def __post_init__(self) -> None:
        for name in ("alpha", "force"):
            value = tuple(float(v) for v in np.asarray(getattr(self, name), dtype=float).reshape(-1))
            if len(value) != 4:
                raise ValueError(f"{name} must have 4 entries, got {len(value)}")
            object.__setattr__(self, name, value)
        for name in ("payload_mass", "mass_scale", "friction_scale", "sensor_noise_std", "encoder_dropout"):
            object.__setattr__(self, name, float(getattr(self, name)))
        delay = float(self.command_delay_steps)
        if not (math.isfinite(delay) and delay == round(delay)):
            raise ValueError(f"command_delay_steps must be a whole number, got {self.command_delay_steps!r}")
        object.__setattr__(self, "command_delay_steps", int(delay))
        checks = [
            (all(0.0 < a <= 1.0 for a in self.alpha), "alpha must lie in (0, 1]"),
            (all(math.isfinite(f) for f in self.force), "force must be finite"),
            (0.0 <= self.payload_mass < math.inf, "payload_mass must be finite and >= 0"),
            (0.0 < self.mass_scale < math.inf, "mass_scale must be finite and > 0"),
            (0.0 <= self.friction_scale < math.inf, "friction_scale must be finite and >= 0"),
            (0.0 <= self.sensor_noise_std < math.inf, "sensor_noise_std must be finite and >= 0"),
            (0.0 <= self.encoder_dropout <= 1.0, "encoder_dropout must lie in [0, 1]"),
            (0 <= self.command_delay_steps <= MAX_DELAY_STEPS,
             f"command_delay_steps must lie in [0, {MAX_DELAY_STEPS}]"),
        ]
        for ok, why in checks:
            if not ok:  # NaN fails every comparison, so it lands here too
                raise ValueError(f"{why}: {self}")

    @property
    def is_nominal(self) -> bool:
        return self == FaultState()

    def to_array(self, stamp: float) -> np.ndarray:
        """The FAULT_FIELDS vector, stamp (s, sim time) first."""
        values: dict[str, Any] = {"stamp": float(stamp)}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _VECTORS:
                values.update(zip(_VECTORS[f.name], value, strict=True))
            else:
                values[f.name] = float(value)
        return np.array([values[name] for name in FAULT_FIELDS], dtype=float)

    @staticmethod
    def from_array(values: Any) -> FaultState:
        """Inverse of to_array (the stamp, values[0], is not part of the state). Validates."""
        arr = np.asarray(values, dtype=float).reshape(-1)
        if arr.shape != (len(FAULT_FIELDS),):
            raise ValueError(f"fault state needs {len(FAULT_FIELDS)} values, got {arr.size}")
        named = dict(zip(FAULT_FIELDS, arr.tolist(), strict=True))
        kwargs: dict[str, Any] = {}
        for f in fields(FaultState):
            if f.name in _VECTORS:
                kwargs[f.name] = tuple(named[n] for n in _VECTORS[f.name])
            else:
                kwargs[f.name] = named[f.name]
        return FaultState(**kwargs)
