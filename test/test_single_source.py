"""Facts stated once: parameters in config/par4.yaml, wiring facts in par4_msgs_py.wiring, each read
from there by everything that needs it (issue 11: sample_time, controller types, gain names, sync
pairs, numeric defaults, git revision)."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from par4_control import controllers, metrics, param_schema
from par4_control.config import DEFAULT_PARAMS_FILE, WILDCARD, ConfigError, load_node_params
from par4_control.dynamics import gain_check_grid, workspace_mass_matrices
from par4_control.kinematics import Geometry, Limits, Robot
from par4_control.trajectory import Circle, path_from_params
from par4_msgs_py import wiring

REPO = Path(__file__).resolve().parent.parent
SOURCES = [p for pkg in ("par4_msgs_py", "par4_control", "par4_sim", "par4_tools", "launch")
           for p in (REPO / pkg).rglob("*.py")]


def _literals(path: Path) -> list[tuple]:
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Tuple | ast.List) and node.elts and all(
                isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
            out.append(tuple(e.value for e in node.elts))
    return out


def test_sample_time_is_one_shared_parameter():
    doc = yaml.safe_load(DEFAULT_PARAMS_FILE.read_text())
    holders = [section for section, body in doc.items() if "sample_time" in body["ros__parameters"]]
    assert holders == [WILDCARD]
    assert not hasattr(wiring, "SAMPLE_TIME") and not hasattr(wiring, "CONTROL_RATE_HZ")
    for node in ("plant", "controller", "trajectory_generator"):
        assert load_node_params(node)["sample_time"] == doc[WILDCARD]["ros__parameters"]["sample_time"]


def test_controller_types_are_the_wirings():
    """The laws are listed once (wiring.CONTROLLER_TYPES, which the controller state encodes); the
    schema's choices, the gain check, the launcher and the experiment take them from there."""
    assert param_schema.load().for_node("controller")["controller_type"].choices == wiring.CONTROLLER_TYPES
    types = set(wiring.CONTROLLER_TYPES)
    restated = [(p.relative_to(REPO), t) for p in SOURCES if p.name != "wiring.py"
                for t in _literals(p) if set(t) == types]
    assert not restated, restated
    schema = yaml.safe_load((REPO / "config" / "parameter_schema.yaml").read_text())
    assert "choices" not in schema["controller"]["controller_type"]


def test_gain_names_come_from_the_gains_type():
    from par4_tools.graph import GraphConfig, run_metadata

    vector = [f for f, v in vars(controllers.Gains.configured()).items() if isinstance(v, np.ndarray)]
    assert list(controllers.GAIN_NAMES) == vector
    assert set(controllers.GAIN_SET) == set(vars(controllers.Gains.configured())) - {"sample_time"}
    assert set(json.loads(run_metadata(GraphConfig())["gains"])) == set(controllers.GAIN_SET)
    live = {n for n, s in param_schema.load().for_node("controller").items() if not s.read_only}
    assert set(controllers.GAIN_SET) <= live  # the schema says each gain is live


def test_sync_pairs_have_one_matrix():
    assert controllers.T_SYNC is metrics.SYNC_T
    for k, (i, j) in enumerate(wiring.SYNC_PAIRS):
        assert metrics.SYNC_T[k, i] == 1.0 and metrics.SYNC_T[k, j] == -1.0


def test_no_numeric_defaults_outside_the_yaml():
    for cls in (Geometry, Limits, Robot, Circle):
        with pytest.raises(TypeError):
            cls()
    params = load_node_params("trajectory_generator")
    del params["circle.radius"]
    with pytest.raises(ConfigError, match="radius"):
        path_from_params(params)


def test_the_gain_check_grid_is_configured(tmp_path):
    params = load_node_params("controller")
    grid = gain_check_grid(params)
    assert grid.shape == (27, 4) and np.all(grid[:, 3] == 0.0)
    assert sorted(set(grid[:, 2].tolist())) == sorted(params["gain_check.grid_z"])
    params["gain_check.grid_x"] = [0.0]
    masses, _ = workspace_mass_matrices(params)
    assert len(masses) <= 9  # one x column left: the check runs on the configured poses


def test_one_git_revision():
    defs = [p.relative_to(REPO) for p in SOURCES
            for n in ast.walk(ast.parse(p.read_text())) if isinstance(n, ast.FunctionDef) and n.name == "git_revision"]
    assert len(defs) == 1, defs
