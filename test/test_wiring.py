"""The wiring is the single source of truth: layouts round-trip, the README's table matches it."""

from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from par4_msgs_py import wiring
from par4_msgs_py.convert import LayoutError, joint_arrays, joint_state, pack, rows, unpack

README = Path(__file__).resolve().parent.parent / "README.md"


def test_layouts_round_trip_with_labels():
    arr = np.arange(wiring.CONTROLLER_STATE_LAYOUT.size, dtype=float).reshape(wiring.CONTROLLER_STATE_LAYOUT.shape)
    msg = pack(wiring.CONTROLLER_STATE_LAYOUT, arr)
    assert [d.label for d in msg.layout.dim] == ["signal", "joint"]
    assert [d.stride for d in msg.layout.dim] == [40, 4]
    back = rows(wiring.CONTROLLER_STATE_LAYOUT, unpack(wiring.CONTROLLER_STATE_LAYOUT, msg))
    assert np.allclose(back["e"], arr[3]) and list(back) == list(wiring.CONTROLLER_STATE_ROWS)


def test_unpack_refuses_wrong_size_and_nan():
    msg = pack(wiring.COMMAND_LAYOUT, [1.0, 2.0, 3.0, 4.0])
    msg.data = [1.0, 2.0, 3.0]
    with pytest.raises(LayoutError, match="expected 4"):
        unpack(wiring.COMMAND_LAYOUT, msg)
    msg.data = [1.0, float("nan"), 3.0, 4.0]
    with pytest.raises(LayoutError, match="non-finite"):
        unpack(wiring.COMMAND_LAYOUT, msg)


def test_joint_state_names_and_reordering():
    msg = joint_state(Time(sec=1), [1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12])
    assert list(msg.name) == list(wiring.JOINT_NAMES)
    msg.name = list(reversed(msg.name))
    q, qd, eff = joint_arrays(msg)
    assert np.allclose(q, [4, 3, 2, 1]) and np.allclose(eff, [12, 11, 10, 9])


def test_every_executable_resolves():
    import importlib

    for exe, target in wiring.EXECUTABLES.items():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), exe


def test_readme_interface_table_is_the_generated_one():
    text = README.read_text()
    assert wiring.interface_table() in text, "README interface table is stale: run `par4 interfaces`"
