"""The report's hot streams read in place: a controller state or a platform pose recorded in our
nodes' own layout is read at fixed offsets instead of through the typestore (5x cheaper over a
40 s bag's 17,000 of them); any other layout returns None and is deserialised as before. A plan
(reference, task reference) of 4-value points is read straight into arrays as the controller
reads it (convert.trajectory_from_cdr: 0.33 s of typestore a 40 s bag otherwise)."""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from par4_msgs_py.cdr import TIME, RawPacker, RawPose
from par4_msgs_py.convert import trajectory_from_cdr
from par4_msgs_py.wiring import BASE_FRAME, CONTROLLER_STATE_LAYOUT, TOPICS

from .. import bag

TOPIC = {k: t.name for k, t in TOPICS.items()}  # key -> topic name; decode's too


class _Fixed:
    """A recorded payload laid out exactly as the one our nodes send (their own template,
    par4_msgs_py.cdr; the bag holds it canonical: padding zeroed), read at fixed offsets; anything
    else goes through the typestore. The structure bytes (everything but the stamp and the
    doubles) are compared whole (the template's own `matches`)."""

    def __init__(self, raw: RawPacker | RawPose) -> None:
        self.template, (self.at,), self.matches = bytes(raw.buf), raw.at, raw.matches  # doubles at the end


_CS, _POSE = _Fixed(RawPacker(CONTROLLER_STATE_LAYOUT)), _Fixed(RawPose(BASE_FRAME))


def read_fixed(m: bag.RawMessage):
    """What the decoders take, read in place from a payload of our nodes' own layout, else None."""
    if m.topic == TOPIC["controller_state"] and _CS.matches(m.data):
        return np.frombuffer(m.data, dtype="<f8", count=CONTROLLER_STATE_LAYOUT.size, offset=_CS.at).astype(float)
    if m.topic == TOPIC["platform_pose"] and _POSE.matches(m.data):
        sec, nanosec = TIME.unpack_from(m.data, 4)  # header.stamp, right after the CDR header
        return (sec + nanosec * 1e-9, *_XY.unpack_from(m.data, _POSE.at))
    return None


_XY = struct.Struct("<dd")


@dataclass(frozen=True)
class Plan:
    """A JointTrajectory as the report uses it: the stamp (s), names, time_from_start (s) and
    positions (one row a point)."""

    stamp: float
    names: list[str]
    t: np.ndarray
    positions: np.ndarray


def read_plan(m: bag.RawMessage) -> Plan | None:
    """A recorded plan of 4-value points read in place (the same doubles as the typestore's
    sec + nanosec * 1e-9 and positions), else None."""
    try:
        sec, nanosec, names, t, q, _, _ = trajectory_from_cdr(m.data)
    except ValueError:
        return None
    return Plan(sec + nanosec * 1e-9, names, t, q)
