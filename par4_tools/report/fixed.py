"""The report's hot streams read in place: a controller state or a platform pose recorded in our
nodes' own layout is read at fixed offsets instead of through the typestore (5x cheaper over a
40 s bag's 17,000 of them); any other layout returns None and is deserialised as before."""

from __future__ import annotations

import struct

import numpy as np

from par4_msgs_py.cdr import RawPacker, RawPose
from par4_msgs_py.wiring import BASE_FRAME, CONTROLLER_STATE_LAYOUT, TOPICS

from .. import bag

TOPIC = {k: t.name for k, t in TOPICS.items()}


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
        return _XY.unpack_from(m.data, _POSE.at)
    return None


_XY = struct.Struct("<dd")
