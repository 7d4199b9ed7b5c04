"""`par4 identify`: the plant's friction, inertia scale and payload from the simulator's own bags.

A "true" plant unlike config/par4.yaml (damping x1.1-1.4 per joint, Coulomb friction 0.33-0.42
N·m, link masses x1.1, a 1.5 kg payload) runs 2 s of the circle offline (par4_sim.offline equals a
lockstep ROS run to 1e-9), once nominal and once under config/scenarios/sensor_noise.yaml; each
run goes into a bag as the recorder writes it. Identifying from the bag must recover the truth
within 5 % (10 % with the noise), and a run on the identified overlay must reproduce the original
tracking RMSE within 5 %.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from par4_control import param_schema
from par4_control.config import CONFIG_DIR, DEFAULT_PARAMS_FILE, load_node_params
from par4_control.dynamics import ClosedChainModel, PhysicalParams
from par4_control.kinematics import Robot, solve_ik
from par4_control.metrics import tracking_rmse
from par4_sim import offline
from par4_sim.identify import NAMES, SCALED_KEYS, Recording, Regressor, identify, to_model_params
from par4_sim.plant import Plant
from par4_tools import cli
from par4_tools.graph import GraphConfig, build
from par4_tools.identify import read_recording, render_yaml, run_identify, write_offline_bag

DURATION = 2.0  # s of circle: ~1 s offline each
BASE = str(DEFAULT_PARAMS_FILE)
NOMINAL = load_node_params("plant")
SCALE = 1.1
TRUTH = {
    # x 1.3, 1.2, 1.1, 1.4 of the (calibrated) nominal damping
    "viscous_friction": [f * float(v) for f, v in zip((1.3, 1.2, 1.1, 1.4), NOMINAL["model.viscous_friction"],
                                                      strict=True)],
    "coulomb_friction": [0.39, 0.36, 0.42, 0.33],  # N·m (the calibrated nominal has none)
    "payload_mass": 1.5,
    **{k: SCALE * float(NOMINAL[f"model.{k}"]) for k in SCALED_KEYS},
}
THETA = np.array([SCALE, 1.5, *TRUTH["viscous_friction"], *TRUTH["coulomb_friction"]])
NOISE = CONFIG_DIR / "scenarios" / "sensor_noise.yaml"


def _defaults() -> np.ndarray:
    return np.array([1.0, NOMINAL["model.payload_mass"], *NOMINAL["model.viscous_friction"],
                     *NOMINAL["model.coulomb_friction"]], float)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("identify")
    truth = base / "truth.yaml"
    truth.write_text(yaml.safe_dump({"plant": {"ros__parameters": {"model": TRUTH}}}))
    out = {"truth": [BASE, str(truth)], "dir": base}
    for name, scen in (("nominal", None), ("noise", NOISE)):
        run = offline.run("spd_tde", scen, duration=DURATION, params_file=out["truth"])
        out[name] = (run, write_offline_bag(run, base / name, {"controller": "spd_tde"}))
    return out


def test_the_truth_is_not_the_default():
    """Returning par4.yaml's values would fail every recovery test below by more than 5 %."""
    assert np.all(np.abs(_defaults() - THETA) > 0.05 * THETA)


def test_recovers_perturbed_parameters_within_5_percent(runs):
    res, _, _ = run_identify([runs["nominal"][1]], BASE, verbose=False)
    err = np.abs(res.values - THETA) / THETA
    assert np.all(err < 0.05), dict(zip(NAMES, np.round(100 * err, 2), strict=True))
    assert np.all(np.isfinite(res.stderr)) and np.all(res.ci_low < res.values) and np.all(res.values < res.ci_high)
    assert np.all(res.r2 > 0.99)


def test_recovers_within_10_percent_with_sensor_noise(runs):
    run, path = runs["noise"]
    rec = read_recording(path)
    assert any(state.sensor_noise_std > 0 for _, state in rec.faults)  # the bag says it is noisy
    clean = runs["nominal"][0]
    assert np.abs(rec.q - clean.q).max() > 1e-4  # and it is
    res = identify([rec], NOMINAL)
    err = np.abs(res.values - THETA) / THETA
    assert np.all(err < 0.10), dict(zip(NAMES, np.round(100 * err, 2), strict=True))


def test_known_run_conditions_come_from_the_fault_state(runs):
    """A bag under +2 kg (case 2) identifies the same fixed payload: the fault's part is known.
    PD: SPD-TDE with 3.5 kg on the platform is a marginal loop (bench/bench_identify.py)."""
    run = offline.run("pd", CONFIG_DIR / "scenarios" / "case2_payload.yaml", duration=DURATION,
                      params_file=runs["truth"])
    rec = Recording("case2", run.clock, run.q, run.effort, run.faults)
    assert any(state.payload_mass == 2.0 for _, state in rec.faults)
    res = identify([rec], NOMINAL)
    err = np.abs(res.values - THETA) / THETA
    assert np.all(err < 0.05), dict(zip(NAMES, np.round(100 * err, 2), strict=True))


def test_regressor_is_the_model_split_linearly():
    """J_r qdd + s (links) + m_p (unit payload) is the model's own inverse dynamics at (s, m_p)."""
    reg = Regressor(NOMINAL)
    robot = Robot.from_params(NOMINAL)
    pose = np.array([0.05, -0.03, -0.48, 0.1])
    q = solve_ik(robot, pose).q[0]
    qd, qdd = np.array([0.3, -0.2, 0.1, 0.25]), np.array([1.5, -2.0, 0.7, 3.0])
    links, unit = reg.terms(q, qd, qdd)
    s, mp = 1.3, 0.7
    phys = PhysicalParams.from_params(NOMINAL)
    from dataclasses import replace
    true = ClosedChainModel(robot, replace(phys, mass_scale=s, payload_mass=mp,
                                           viscous_friction=(0.0,) * 4, coulomb_friction=(0.0,) * 4))
    tau = true.mass_matrix(q, pose_hint=pose) @ qdd
    tau += true.mass_matrix(q) @ -np.asarray(true.forward_dynamics(q, qd, np.zeros(4)))
    np.testing.assert_allclose(reg.rotor * qdd + s * links + mp * unit, tau, rtol=1e-7, atol=1e-9)


def test_overlay_loads_into_the_plant_and_reproduces_the_rmse(runs, tmp_path):
    run, path = runs["nominal"]
    res, model, paths = run_identify([path], BASE, verbose=False)
    overlay = tmp_path / "identified.yaml"
    overlay.write_text(render_yaml(res, model, paths, [Path(BASE)]))
    doc = yaml.safe_load(overlay.read_text())
    assert list(doc) == ["plant"]  # only the plant's model changes
    keys = {f"model.{k}" for k in doc["plant"]["ros__parameters"]["model"]}
    assert keys == set(model) == {f"model.{k}" for k in (*SCALED_KEYS, "payload_mass", "viscous_friction",
                                                          "coulomb_friction")}
    assert str(path) in overlay.read_text()  # the comments name the bags
    merged = load_node_params("plant", [BASE, str(overlay)])
    specs = param_schema.load().for_node("plant")
    for key in keys:  # what the plant node's declare_from_config would accept (type, range)
        assert specs[key].check(merged[key]) is None, key
        assert isinstance(merged[key], float | list)
    phys = PhysicalParams.from_params(merged)
    assert phys.payload_mass == pytest.approx(res.value("payload_mass"), rel=1e-5)
    assert phys.viscous_friction == pytest.approx(model["model.viscous_friction"], rel=1e-5)
    assert phys.upper_arm_mass == pytest.approx(NOMINAL["model.upper_arm_mass"] * res.value("mass_scale"), rel=1e-5)
    Plant(merged)  # builds
    assert load_node_params("controller", [BASE, str(overlay)]) == load_node_params("controller", BASE)
    # The bag's own run (SPD-TDE): its RMSE, mean over the joints as the Results table gives it.
    # Per joint SPD-TDE's small tracking error moves by ~1 % already for a 0.01 % payload change
    # (bench_identify.py's floor), so per joint the plant is judged under PD, whose RMSE it sets.
    again = offline.run("spd_tde", None, duration=DURATION, params_file=[BASE, str(overlay)])
    r_true, r_id = (tracking_rmse(x.q_d, x.q).mean() for x in (run, again))
    assert abs(r_id - r_true) < 0.05 * r_true, (r_true, r_id)
    pd = {name: tracking_rmse(*(lambda x: (x.q_d, x.q))(offline.run("pd", None, duration=DURATION, params_file=f)))
          for name, f in (("true", runs["truth"]), ("identified", [BASE, str(overlay)]), ("nominal", BASE))}
    assert np.all(np.abs(pd["identified"] - pd["true"]) < 0.05 * pd["true"]), pd
    # par4.yaml's plant would fail it: the RMSE does depend on these parameters (27 % on the mean;
    # joint 4 of the calibrated plant moves least, 4 %)
    assert abs(pd["nominal"].mean() - pd["true"].mean()) > 0.1 * pd["true"].mean(), pd
    assert np.sum(np.abs(pd["nominal"] - pd["true"]) > 0.05 * pd["true"]) >= 2, pd


def test_later_params_files_win_and_a_node_section_beats_the_shared_one(tmp_path):
    over = tmp_path / "over.yaml"
    over.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"model": {"gravity": 9.0}}},
                                    "plant": {"ros__parameters": {"model": {"payload_mass": 0.5},
                                                                  "internal_steps": 7}}}))
    plant = load_node_params("plant", [BASE, str(over)])
    assert (plant["model.payload_mass"], plant["internal_steps"], plant["model.gravity"]) == (0.5, 7, 9.0)
    ctrl = load_node_params("controller", [BASE, str(over)])
    assert ctrl["model.payload_mass"] == NOMINAL["model.payload_mass"] and ctrl["model.gravity"] == 9.0
    assert load_node_params("plant", BASE) == NOMINAL


def test_launch_hands_the_overlay_to_every_node_after_the_params_file(tmp_path):
    over = tmp_path / "identified.yaml"
    over.write_text("plant:\n  ros__parameters:\n    model:\n      payload_mass: 1.0\n")
    for spec in build(GraphConfig(mode="lockstep", overlays=(str(over),))):
        if spec.executable == "recorder":
            continue
        files = spec.params_file_list(tmp_path)
        assert files[:2] == [str(DEFAULT_PARAMS_FILE.resolve()), str(over.resolve())], spec.executable


def test_cli_writes_a_loadable_overlay(runs, tmp_path, capsys):
    out = tmp_path / "cell.yaml"
    assert cli.main(["identify", str(runs["nominal"][1]), "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["names"] == list(NAMES) and len(printed["values"]) == len(NAMES)
    merged = load_node_params("plant", [BASE, str(out)])
    assert merged["model.payload_mass"] == pytest.approx(printed["model"]["model.payload_mass"], rel=1e-5)
    assert cli.main(["identify", str(tmp_path / "missing")]) == 1


def test_to_model_params_scales_only_the_links():
    res_values = THETA.copy()

    class R:  # the part of Identification that to_model_params reads
        def value(self, name: str) -> float:
            return float(res_values[NAMES.index(name)])

    out = to_model_params(R(), NOMINAL)  # type: ignore[arg-type]
    assert "model.rotor_inertia" not in out
    for k in SCALED_KEYS:
        assert out[f"model.{k}"] == pytest.approx(SCALE * NOMINAL[f"model.{k}"])
