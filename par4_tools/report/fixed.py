"""The report's hot streams read in place: a controller state or a platform pose recorded in our
nodes' own layout is read at fixed offsets instead of through the typestore (5x cheaper over a
40 s bag's 17,000 of them); any other layout returns None and is deserialised as before."""

from __future__ import annotations

import struct

import numpy as np

from par4_msgs_py.wiring import BASE_FRAME, CONTROLLER_STATE_LAYOUT, TOPICS

from .. import bag

TOPIC = {k: t.name for k, t in TOPICS.items()}


class _Fixed:
    """A recorded payload laid out exactly as the one our nodes send (the bag holds it canonical:
    padding zeroed), read at fixed offsets; anything else goes through the typestore. The
    structure bytes (everything but the stamp and the doubles) are compared whole."""

    def __init__(self, msgtype: str, msg: object, doubles: int, skip_stamp: bool) -> None:
        self.template = bag.serialize(msg, msgtype)
        self.at = len(self.template) - 8 * doubles  # the trailing run of doubles
        self.start = 12 if skip_stamp else 4

    def matches(self, data: bytes) -> bool:
        tpl = self.template
        return len(data) == len(tpl) and data[:2] == tpl[:2] and data[self.start:self.at] == tpl[self.start:self.at]


def _templates() -> tuple[_Fixed, _Fixed]:
    store = bag.typestore()
    ns = "std_msgs/msg/"
    size, stride, dims = CONTROLLER_STATE_LAYOUT.size, CONTROLLER_STATE_LAYOUT.size, []
    for label, n in CONTROLLER_STATE_LAYOUT.dims:
        dims.append(store.types[ns + "MultiArrayDimension"](label=label, size=n, stride=stride))
        stride //= n
    layout = store.types[ns + "MultiArrayLayout"](dim=dims, data_offset=0)
    cs = store.types[ns + "Float64MultiArray"](layout=layout, data=np.zeros(size))
    g = "geometry_msgs/msg/"
    header = store.types[ns + "Header"](stamp=store.types["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                        frame_id=BASE_FRAME)
    pose = store.types[g + "PoseStamped"](header=header, pose=store.types[g + "Pose"](
        position=store.types[g + "Point"](x=0.0, y=0.0, z=0.0),
        orientation=store.types[g + "Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)))
    return (_Fixed("std_msgs/msg/Float64MultiArray", cs, size, skip_stamp=False),
            _Fixed("geometry_msgs/msg/PoseStamped", pose, 7, skip_stamp=True))


_CS, _POSE = _templates()


def read_fixed(m: bag.RawMessage):
    """What the decoders take, read in place from a payload of our nodes' own layout, else None."""
    if m.topic == TOPIC["controller_state"] and _CS.matches(m.data):
        return np.frombuffer(m.data, dtype="<f8", count=CONTROLLER_STATE_LAYOUT.size, offset=_CS.at).astype(float)
    if m.topic == TOPIC["platform_pose"] and _POSE.matches(m.data):
        return _XY.unpack_from(m.data, _POSE.at)
    return None


_XY = struct.Struct("<dd")
