"""The parameter schema (config/parameter_schema.yaml) against config/par4.yaml, the code and the README:
every parameter has exactly one entry, every default meets its own spec, the spec refuses what it
should with a reason an operator can act on, and the README's table is the generated one."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from par4_control import param_schema as ps
from par4_control.config import DEFAULT_PARAMS_FILE, ConfigError, load_node_params
from par4_control.controllers import Gains
from par4_control.gain_check import validate
from par4_msgs_py.wiring import CONTROLLER_TYPES as TYPES

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"
SCHEMA = ps.load()
NODES = ("ik_service", "trajectory_generator", "controller", "fault_injector", "plant")


def test_par4_yaml_and_the_schema_agree():
    assert ps.config_problems(SCHEMA) == []
    assert set(SCHEMA.sections) == {"/**", *NODES}


@pytest.mark.parametrize("node", NODES)
def test_every_default_a_node_sees_meets_its_spec(node):
    specs = SCHEMA.for_node(node)
    params = load_node_params(node)
    assert set(params) == set(specs)
    for name, value in params.items():
        assert specs[name].check(value) is None


def _doctored(tmp_path: Path, edit) -> Path:
    doc = yaml.safe_load(DEFAULT_PARAMS_FILE.read_text())
    edit(doc)
    path = tmp_path / "par4.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_disagreements_are_found_and_named(tmp_path):
    def edit(doc):
        plant = doc["plant"]["ros__parameters"]
        plant["drive"]["brake_release_delay"] = 3  # a new key without an entry
        plant["watchdog_periods"] = 50  # outside [1, 20]
        del doc["controller"]["ros__parameters"]["blend_time"]  # an entry without a key
        doc["trajectory_generator"]["ros__parameters"]["circle"]["duration"] = 40  # int: rcl declares an integer
        doc["/**"]["ros__parameters"]["model"]["viscous_friction"] = [3.5, 3.5, 3.5]

    path = _doctored(tmp_path, edit)
    problems = "\n".join(ps.config_problems(ps.load(params_file=path), params_file=path))
    assert "plant: drive.brake_release_delay is in par4.yaml but has no schema entry" in problems
    assert "plant: default watchdog_periods = 50 refused" in problems and "[1, 20] periods" in problems
    assert "controller: blend_time has a schema entry but is not in par4.yaml" in problems
    assert "circle.duration = 40 refused: is of the wrong type (int, expected double)" in problems
    assert "model.viscous_friction = [3.5, 3.5, 3.5] refused: has 3 values" in problems
    assert len(problems.splitlines()) == 5


def test_live_and_read_only_are_as_the_nodes_honour_them():
    live = {sec: {n for n, s in specs.items() if not s.read_only} for sec, specs in SCHEMA.sections.items()}
    assert live == {
        "/**": set(),
        "ik_service": {"max_poses"},  # ik_node reads it on every request
        "trajectory_generator": set(),  # the plan is made once
        "fault_injector": set(),  # the scenario is loaded once
        "plant": {"watchdog_periods"},
        "controller": {"controller_type", "kp", "kd", "beta", "kp_star", "kd_star", "m_bar", "torque_limit",
                       "delay_steps", "accel_filter_hz", "state_timeout", "reference_timeout", "blend_time",
                       "auto_enable", "reentry_time"},  # read from the parameters at every tick
    }


def test_every_live_number_has_a_range():
    for section, specs in SCHEMA.sections.items():
        for name, s in specs.items():
            if not s.read_only and s.type not in ("string", "bool"):
                assert s.range is not None, f"{section}: {name} is live without a range"


def test_bounds_agree_with_the_code_that_uses_them():
    from par4_control.trajectory import path_from_params
    from par4_sim.drives import DriveParams
    from par4_sim.faults import MAX_DELAY_STEPS
    from par4_tools.graph import MODES

    ctrl, plant, traj = (SCHEMA.for_node(n) for n in ("controller", "plant", "trajectory_generator"))
    assert ctrl["controller_type"].choices == TYPES
    assert plant["clock_mode"].choices == MODES
    drive = DriveParams.from_params(load_node_params("plant"))
    peak = ctrl["torque_limit"].range
    assert peak.hi == drive.command_full_scale * drive.torque_per_volt == 95.0 and peak.hi_closed
    assert not peak.lo_closed and peak.lo == 0
    assert plant["drive.transport_delay_steps"].range.hi == MAX_DELAY_STEPS
    params = load_node_params("trajectory_generator")
    for choice in traj["path"].choices:  # every choice is a path the planner knows
        path_from_params(params | {"path": choice})


def test_derived_bound_follows_the_drive_parameters(tmp_path):
    def edit(doc):
        doc["plant"]["ros__parameters"]["drive"]["command_full_scale"] = 10.0

    path = _doctored(tmp_path, edit)
    spec = ps.load(params_file=path).for_node("controller")["torque_limit"]
    assert spec.range.hi == 118.75 and "118.75 N·m" in spec.description
    assert spec.check([100.0] * 4) is None


CTRL = SCHEMA.for_node("controller")
PLANT = SCHEMA.for_node("plant")


@pytest.mark.parametrize(
    "spec, value, words",
    [
        (PLANT["watchdog_periods"], 0, ["watchdog_periods = 0", "out of range", "[1, 20] periods"]),
        (PLANT["watchdog_periods"], 21, ["out of range"]),
        (PLANT["watchdog_periods"], 3.0, ["wrong type (float, expected integer)"]),
        (PLANT["watchdog_periods"], True, ["wrong type (bool"]),
        (PLANT["wait_for_faults"], 1, ["wrong type (int, expected bool)"]),
        (CTRL["state_timeout"], math.nan, ["not finite", "[0, inf) s"]),
        (CTRL["state_timeout"], -0.1, ["out of range"]),
        (CTRL["sample_time"], 0.0, ["out of range", "(0, inf) s"]),  # open end: rclpy's range would take 0
        (CTRL["blend_time"], math.inf, ["not finite"]),
        (CTRL["kp"], [1.0, 2.0], ["has 2 values", "4 values, each a finite double in (0, inf) N·m/rad"]),
        (CTRL["kp"], "[1.0, 2.0]", ["not an array"]),
        (CTRL["kd"], [1, 1, 1, 1], ["element 0 (1) is of the wrong type"]),
        (CTRL["m_bar"], [0.007, math.inf, 0.007, 0.007], ["element 1 (inf) is not finite"]),
        (CTRL["torque_limit"], [95.0, 95.0, 95.0, 95.01], ["element 3 (95.01) is out of range", "(0, 95] N·m"]),
        (CTRL["torque_limit"], [0.0] * 4, ["element 0 (0.0) is out of range"]),
        (CTRL["controller_type"], "lqr", ["'lqr'", "not a choice", "one of pd, spd, spd_tde"]),
        (CTRL["controller_type"], 1, ["wrong type"]),
        (PLANT["wait_for_subscribers"], [1, 17], ["element 1 (17) is out of range", "[0, 16] subscribers"]),
        (SCHEMA.for_node("trajectory_generator")["waypoints.poses"], [0.0] * 10, ["not a multiple of 4"]),
        (SCHEMA.for_node("trajectory_generator")["waypoints.poses"], [0.0] * 4, ["has 4 values", "8 or more"]),
    ],
)
def test_a_value_outside_its_spec_is_refused_with_name_value_range_and_unit(spec, value, words):
    reason = spec.check(value)
    assert reason is not None and reason.startswith(f"{spec.name} = ")
    for w in words:
        assert w in reason, reason


@pytest.mark.parametrize(
    "spec, value",
    [(PLANT["watchdog_periods"], 1), (PLANT["watchdog_periods"], 20), (CTRL["torque_limit"], [95.0] * 4),
     (CTRL["state_timeout"], 0.0), (CTRL["kd"], np.array([1.0, 2.0, 3.0, 4.0])), (CTRL["controller_type"], "pd")],
)
def test_values_at_inclusive_ends_and_array_types_rclpy_hands_over_are_accepted(spec, value):
    assert spec.check(value) is None


def test_intervals():
    i = ps.Interval.parse("(0, drive_peak)", {"drive_peak": 95.0})
    assert 0 not in i and 1e-9 in i and 94.99 in i and 95.0 not in i and str(i) == "(0, 95)"
    assert ps.Interval.parse("[-pi, pi]").hi == math.pi and str(ps.Interval.parse("[-pi, pi]")) == "[-pi, pi]"
    assert ps.Interval.parse("(0, 10)").integer_ends() == (1, 9)
    assert ps.Interval.parse("[1, inf)").integer_ends() == (1, math.inf)
    for bad in ("1, 20", "[20, 1]", "[0, lots]", "[0 20]"):
        with pytest.raises(ps.SchemaError):
            ps.Interval.parse(bad)


@pytest.mark.parametrize(
    "entry, words",
    [
        ({"type": "double", "description": "x", "read_only": True}, "missing ['unit']"),
        ({"type": "double", "unit": "s", "description": "x", "read_only": True, "rnage": "[0, 1]"}, "unknown"),
        ({"type": "float", "unit": "s", "description": "x", "read_only": True}, "type 'float'"),
        ({"type": "string", "unit": "-", "description": "x", "read_only": True, "range": "[0, 1]"}, "numeric"),
        ({"type": "double", "unit": "s", "description": "x", "read_only": "yes"}, "read_only"),
        ({"type": "double", "unit": "s", "description": "x", "read_only": True, "range": "[0, 1"}, "interval"),
    ],
)
def test_a_malformed_schema_entry_is_refused_with_its_name(tmp_path, entry, words):
    path = tmp_path / "schema.yaml"
    path.write_text(yaml.safe_dump({"plant": {"sample_time": entry}}))
    with pytest.raises(ps.SchemaError, match="plant: sample_time") as exc:
        ps.load(path)
    assert words in str(exc.value)


def test_gain_check_refusals_say_what_the_parameter_is():
    g = Gains.configured()
    reason = str(validate(g.with_changes(torque_limit=[0.0, 95.0, 95.0, 95.0]), [], np.zeros(4)))
    assert "torque_limit must be > 0 N·m" in reason and "gain matrices" not in reason
    reason = str(validate(g.with_changes(m_bar=[0.0] * 4), [], np.zeros(4)))
    assert "m_bar must be > 0 kg·m²" in reason and "gain matrices" not in reason
    assert "gain matrices are positive definite" in str(validate(g.with_changes(kd=[0.0] * 4), [], np.zeros(4)))


def test_readme_parameter_table_is_the_generated_one():
    assert ps.markdown_table(SCHEMA) in README.read_text(), \
        "README parameter table is stale: run tools/update_readme.py"


def test_a_parameter_file_is_read_again_when_its_text_changes_and_each_reader_gets_its_own_copy(tmp_path):
    """read_yaml parses a file once per process; a rewrite of the same size within the same mtime
    tick (a test, an operator's overlay) is still seen, and one reader's change never reaches the next."""
    from par4_control.config import read_yaml

    f = tmp_path / "p.yaml"
    f.write_text("plant:\n  ros__parameters:\n    a: 1\n")
    first = read_yaml(f)
    assert first == {"plant": {"ros__parameters": {"a": 1}}}
    first["plant"]["ros__parameters"]["a"] = 99
    assert read_yaml(f)["plant"]["ros__parameters"]["a"] == 1
    f.write_text("plant:\n  ros__parameters:\n    a: 2\n")  # same size, likely the same mtime
    assert load_node_params("plant", f) == {"a": 2}
    f.write_text("plant: [\n")
    with pytest.raises(ConfigError):
        load_node_params("plant", f)
