"""The fault state the plant applies: actuator faults, load, disturbance, modelling and sensor errors.

One immutable value with one validation, built from the table par4_msgs_py.wiring.FAULT_SPEC
(each field's name, unit, nominal value and range, stated there once): the scenario loader, the
plant node (every fault_state message) and the offline simulator all go through FaultState, so a
value one of them accepts none of the others refuses. It travels as a Float64MultiArray laid out by
wiring.FAULT_FIELDS (stamp first). FaultState() is the nominal robot.

The ranges are the plant's: what the simulator can apply correctly (efficiency in (0, 1], masses
and scales that keep M(q) regular, probabilities in [0, 1], a delay within the drive's command
history), not plausibility bounds; a wrench is any finite value because the end stops keep the
chain closable and the plant stops (SimulationError) where it cannot be.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from par4_msgs_py.wiring import FAULT_FIELDS, FAULT_SPEC, MAX_FAULT_DELAY_STEPS, FaultField

MAX_DELAY_STEPS = MAX_FAULT_DELAY_STEPS  # periods; the drive keeps this much command history
SPEC: dict[str, FaultField] = {f.name: f for f in FAULT_SPEC}
NAMES: tuple[str, ...] = tuple(SPEC)
# The vectors (alpha, force): group name -> its fields, in order.
GROUPS: dict[str, tuple[str, ...]] = {}
for _f in FAULT_SPEC:
    if _f.group:
        GROUPS.setdefault(_f.group, ())
        GROUPS[_f.group] += (_f.name,)
_INDEX = {name: i for i, name in enumerate(NAMES)}


def field_error(name: str, value: Any) -> str | None:
    """Why `value` is not a valid `name` (None if it is): the one check of a fault field."""
    spec = SPEC.get(name)
    if spec is None:
        return f"unknown fault field {name!r} (one of {', '.join(NAMES)})"
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return f"{name} must be a finite number, got {value!r}"
    v = float(value)
    if not math.isfinite(v):
        return f"{name} must be a finite number, got {value!r}"
    if not ((spec.lo < v if spec.lo_open else spec.lo <= v) and v <= spec.hi):
        return f"{name} = {v:g} outside {spec.describe_range()} {spec.unit}"
    if spec.whole and v != round(v):
        return f"{name} must be a whole number, got {v:g}"
    return None


class FaultState:
    """What the plant must apply on top of the nominal model (SI units), see wiring.FAULT_SPEC.

    Fields read as attributes (`payload_mass`, `command_delay_steps` as an int) and the vectors as
    tuples: `alpha` (alpha_1..4, motor efficiency) and `force` (force_x, force_y, force_z,
    torque_z: the wrench at P). Built from field or vector keywords, e.g.
    FaultState(alpha=(0.85, 1, 1, 1), payload_mass=2.0); ValueError names any invalid value.
    """

    __slots__ = ("_values",)

    def __init__(self, **values: Any) -> None:
        merged: dict[str, Any] = {f.name: f.nominal for f in FAULT_SPEC}
        for key, value in values.items():
            if key in GROUPS:
                members = GROUPS[key]
                arr = np.asarray(value, dtype=float).reshape(-1)
                if arr.shape != (len(members),):
                    raise ValueError(f"{key} must have {len(members)} entries, got {arr.size}")
                merged.update(zip(members, arr.tolist(), strict=True))
            elif key in SPEC:
                merged[key] = value
            else:
                raise TypeError(f"unknown fault field {key!r} (one of {', '.join((*NAMES, *GROUPS))})")
        for name, value in merged.items():
            why = field_error(name, value)
            if why:
                raise ValueError(why)
        object.__setattr__(self, "_values", tuple(float(merged[n]) for n in NAMES))

    def __getattr__(self, name: str) -> Any:
        if name in _INDEX:
            value = self._values[_INDEX[name]]
            return int(value) if SPEC[name].whole else value
        if name in GROUPS:
            return tuple(self._values[_INDEX[n]] for n in GROUPS[name])
        raise AttributeError(name)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FaultState is immutable: use replace()")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FaultState) and other._values == self._values

    def __hash__(self) -> int:
        return hash(self._values)

    def __repr__(self) -> str:
        changed = [f"{f.name}={v:g}" for f, v in zip(FAULT_SPEC, self._values, strict=True) if v != f.nominal]
        return f"FaultState({', '.join(changed) or 'nominal'})"

    def __reduce__(self) -> tuple:  # copy / pickle: rebuilt (and validated) from its values
        return FaultState.from_array, (self.to_array(0.0),)

    def as_dict(self) -> dict[str, float]:
        """Every field by name (no stamp)."""
        return dict(zip(NAMES, self._values, strict=True))

    def replace(self, **changes: Any) -> FaultState:
        return FaultState(**{**self.as_dict(), **changes})

    @property
    def is_nominal(self) -> bool:
        return self == NOMINAL

    def to_array(self, stamp: float) -> np.ndarray:
        """The FAULT_FIELDS vector, stamp (s, sim time) first."""
        return np.array([float(stamp), *self._values], dtype=float)

    @staticmethod
    def from_array(values: Any) -> FaultState:
        """Inverse of to_array (the stamp, values[0], is not part of the state). Validates."""
        arr = np.asarray(values, dtype=float).reshape(-1)
        if arr.shape != (len(FAULT_FIELDS),):
            raise ValueError(f"fault state needs {len(FAULT_FIELDS)} values, got {arr.size}")
        return FaultState(**dict(zip(NAMES, arr[1:].tolist(), strict=True)))


NOMINAL = FaultState()
