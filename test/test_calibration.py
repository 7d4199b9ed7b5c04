"""par4_sim.calibration: fitted on the paper's PD rows only, its overlay loads into the plant, and a
tiny fit on a synthetic target finds the parameter that made it (short offline runs)."""

import copy

import numpy as np
import pytest
import yaml

from par4_control import metrics
from par4_control.config import load_node_params
from par4_sim import calibration as cal
from par4_sim.plant import Plant
from par4_tools.calibrate import pool_mapper, values_from_file


def fixed_runner(job: cal.Job) -> tuple[np.ndarray, np.ndarray]:
    """A stand-in for the simulator: RMSE that depend on the job, not on any table."""
    v = dict(job.values)
    base = 0.1 * v["link_mass_factor"] + 0.01 * v["coulomb_friction"] + 0.001 * v["viscous_friction"]
    tr = base * np.array([1.0, 1.1, 0.9, 1.2]) * job.case
    return tr, 0.5 * tr


VALUES = {"link_mass_factor": 2.0, "viscous_friction": 6.0, "coulomb_friction": 0.8}


def objective(monkeypatch, tables) -> np.ndarray:
    monkeypatch.setattr(metrics, "PAPER_TABLES", tables)
    problem = cal.Problem(runner=fixed_runner)
    x = problem.scaled(VALUES)
    return problem.residuals(x, [problem.runner(j) for j in problem.jobs(x)])


def test_the_objective_reads_only_the_paper_pd_tracking_rows(monkeypatch):
    base = objective(monkeypatch, copy.deepcopy(metrics.PAPER_TABLES))
    assert base.shape == (9,)  # 2 cases x 4 joints + the stability residual
    others = copy.deepcopy(metrics.PAPER_TABLES)
    for case in others.values():
        for ctrl in ("spd", "spd_tde"):
            case["tracking"][ctrl] = [3.0 * v for v in case["tracking"][ctrl]]
        for ctrl in ("pd", "spd", "spd_tde"):
            case["sync"][ctrl] = [0.1 * v for v in case["sync"][ctrl]]
    np.testing.assert_array_equal(objective(monkeypatch, others), base)
    pd = copy.deepcopy(metrics.PAPER_TABLES)
    pd[2]["tracking"]["pd"][3] *= 1.5
    changed = objective(monkeypatch, pd)
    assert changed[7] == pytest.approx(base[7] - np.log(1.5))  # case 2, joint 4
    np.testing.assert_array_equal(np.delete(changed, 7), np.delete(base, 7))


def test_the_stability_residual_grows_when_the_paper_gains_lose_their_margin():
    problem = cal.Problem(runner=fixed_runner, cases=(2,), targets=np.ones((1, 4)))
    res = lambda v: problem.residuals(problem.scaled(v), [fixed_runner(j) for j in problem.jobs(problem.scaled(v))])  # noqa: E731
    assert res({**VALUES, "link_mass_factor": 1.0, "viscous_friction": 10.0})[-1] == 0.0
    # heavy links and little damping: the 2 kg SPD-TDE loop is past its margin
    assert res({**VALUES, "link_mass_factor": 3.5, "viscous_friction": 2.0})[-1] > 1.0


def test_the_overlay_loads_into_the_plant(tmp_path):
    text = cal.overlay_text(VALUES, {p.name: "test" for p in cal.PARAMETERS}, ["test overlay"])
    overlay = tmp_path / "calibrated.yaml"
    overlay.write_text(text)
    assert values_from_file(overlay) == pytest.approx(VALUES)
    full = cal.write_params(cal.merge_overlay(yaml.safe_load(text)), tmp_path)
    base = load_node_params("plant")
    plant = Plant(load_node_params("plant", full))
    p = plant.model.params
    assert p.upper_arm_mass == pytest.approx(2.0 * cal.MATERIAL_ESTIMATES["upper_arm_mass"])
    assert p.platform_top_mass == pytest.approx(2.0 * cal.MATERIAL_ESTIMATES["platform_top_mass"])
    assert p.rotor_inertia == base["model.rotor_inertia"]  # not a link
    assert p.viscous_friction == (6.0,) * 4 and p.coulomb_friction == (0.8,) * 4
    # and the same plant as the fit's own runs use
    assert cal.calibrated_doc(VALUES) == cal.merge_overlay(yaml.safe_load(text))


def test_config_holds_values_the_fit_can_state():
    """config/par4.yaml's masses are one factor of the material estimates, inside its range, and its
    friction inside theirs: the calibration can read back (and reproduce) what config holds."""
    values = cal.config_values()
    for p in cal.PARAMETERS:
        assert p.lo <= values[p.name] <= p.hi, p.name


def test_a_tiny_fit_recovers_the_link_mass_that_made_its_target():
    mass = cal.PARAMETERS[0]
    truth = {"link_mass_factor": 2.2}
    target = cal.run_job(cal.Job(tuple(truth.items()), "pd", 1, 0.2))[0]
    problem = cal.Problem(parameters=(mass,), targets=target[None, :], cases=(1,), duration=0.2, stability=False)
    res = cal.fit(problem, {"link_mass_factor": 1.9}, max_iterations=8)  # in its basin (joint 3: not below 1.8)
    assert res.values["link_mass_factor"] == pytest.approx(2.2, rel=0.02)
    assert res.cost < 1e-4


def test_a_pool_gives_the_serial_results():
    jobs = [cal.Job((("coulomb_friction", c),), "pd", 1, 0.1) for c in (0.2, 1.5)]
    mapper, pool = pool_mapper(2)
    try:
        parallel = mapper(cal.run_job, jobs)
    finally:
        pool.close()
        pool.join()
    for (a, b), (c, d) in zip(parallel, cal.serial_map(cal.run_job, jobs), strict=True):
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, d)
    assert not np.array_equal(parallel[0][0], parallel[1][0])  # the jobs differ
