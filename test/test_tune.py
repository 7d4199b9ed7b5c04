"""par4 tune (issue 10, item 4): the margin filter refuses each violated margin and agrees with the
controller's own gain check, a tiny search writes its table, CSV, plot and a loadable overlay with
progress on stderr, the pool gives the serial runs, and bad input exits 2."""

import csv
import math

import numpy as np
import pytest

from par4_control import metrics
from par4_control.config import CONFIG_DIR, DEFAULT_PARAMS_FILE, load_node_params
from par4_control.controllers import Gains
from par4_control.gain_check import validate
from par4_sim import tuning as tu
from par4_tools import cli, tune
from par4_tools.calibrate import pool_mapper

BASE = str(DEFAULT_PARAMS_FILE)
# Measured on the calibrated twin: worst spectral radius 0.948 (0 / 2 kg: 0.945 / 0.948), eq. 25 0.894.
GOOD = {"m_bar": [10.0], "kd_star": [0.4], "kp_star": [0.4]}
# The same with kp_star x 0.6: 0.917 without the payload, 0.962 with it (eq. 25 unchanged).
PAYLOAD_ONLY = {"m_bar": [10.0], "kd_star": [0.4], "kp_star": [0.6]}
TUNED_OVERLAY = CONFIG_DIR / "tuned" / "spd_tde.yaml"


def one(axes):
    (c,) = tu.grid("spd_tde", axes)
    return c


def test_a_candidate_within_both_margins_is_accepted():
    m = tu.check(one(GOOD))
    assert m.accepted, m.reasons
    assert set(m.rho) == {0.0, 2.0} == set(tu.tuned_payloads())
    assert max(m.rho.values()) <= tu.RHO_MAX and max(m.tde.values()) <= tu.TDE_MAX
    assert m.margin("spd_tde") == pytest.approx(1.0 - max(m.worst_rho, m.worst_tde))


def test_the_spectral_radius_with_the_payload_alone_rejects():
    c = one(PAYLOAD_ONLY)
    m = tu.check(c)
    assert not m.accepted
    assert m.rho[0.0] <= tu.RHO_MAX < m.rho[2.0]
    assert m.reasons == (f"spectral radius {m.rho[2.0]:.4f} > {tu.RHO_MAX} with 2 kg",)
    assert tu.check(c, payloads=(0.0,)).accepted  # without the payload it would have passed


def test_eq25_alone_rejects(monkeypatch):
    monkeypatch.setattr(tu, "RHO_MAX", 10.0)  # isolate eq. 25: the radius may be anything here
    m = tu.check(one({"m_bar": [4.0]}))  # M_bar too small for 2 kg: ||I - M^-1 M_bar|| 0.958
    assert not m.accepted
    assert tu.TDE_MAX < m.tde[2.0] < 1.0
    assert all(r.startswith("eq. 25") for r in m.reasons) and any("2 kg" in r for r in m.reasons)


def test_the_paper_gains_pass_only_if_the_gain_check_says_so():
    for law in tu.TUNABLE:
        m = tu.check(tu.paper(law))
        g = Gains.configured()
        g = g.with_changes(controller_type=law)
        ok = True
        for p in tu.tuned_payloads():
            masses, damping = tu.margin_masses(BASE, p)
            v = validate(g, list(masses), damping, min_margin=1.0 - tu.RHO_MAX)
            ok &= v.ok and (law != "spd_tde" or v.tde_norm <= tu.TDE_MAX)
            assert m.rho[p] == pytest.approx(v.spectral_radius) and m.tde[p] == pytest.approx(v.tde_norm)
        assert m.accepted == ok
    # the calibrated twin leaves the paper's SPD-TDE gains at 0.9985 with 2 kg: no margin
    assert not tu.check(tu.paper("spd_tde")).accepted


def test_grids_refuse_what_cannot_be_searched():
    with pytest.raises(tu.TuneError, match="cannot search kp"):
        tu.grid("spd_tde", {"kp": [1.0]})
    with pytest.raises(tu.TuneError, match="> 0"):
        tu.grid("spd_tde", {"m_bar": [0.0]})
    with pytest.raises(tu.TuneError, match="cannot be tuned"):
        tu.grid("pd", {})
    assert len(tu.grid("spd", {"kp": [1, 2], "kd": [1, 2, 3]})) == 6
    assert len(tu.neighbours(one(GOOD), 1.1)) == 3 ** 4


def test_the_score_holds_case_3_to_the_table_it_copies():
    paper = {c: np.asarray(metrics.paper_reference(tu.REFERENCE_CASE[c], "tracking", "spd_tde")) for c in tu.TUNED}
    r = tu.Result(one(GOOD), tu.Margins({0.0: 0.9}, {0.0: 0.9}, ()), tracking={c: 0.4 * v for c, v in paper.items()})
    assert r.score == pytest.approx(0.4)
    r.tracking[3] = 0.6 * np.asarray(metrics.paper_reference(2, "tracking", "spd_tde"))
    assert r.score == pytest.approx(0.6)
    safer = tu.Result(one(PAYLOAD_ONLY), tu.Margins({0.0: 0.8}, {0.0: 0.8}, ()), tracking=dict(r.tracking))
    worse = tu.Result(one({"m_bar": [9.0]}), tu.Margins({0.0: 0.85}, {0.0: 0.85}, ()),
                      tracking={c: 0.7 * v for c, v in paper.items()})
    assert tu.pareto([r, safer, worse]) == [safer]  # same score, larger margin; `worse` loses on both
    assert tu.best([r, safer, worse]) is safer


def test_a_tiny_search_writes_its_outputs_and_a_loadable_overlay(tmp_path, capsys):
    out = tmp_path / "tune"
    rc = tune.main(["--out", str(out), "--controllers", "spd_tde", "--jobs", "1", "--refine", "0",
                    "--grid-spd_tde", "m_bar=10;kd_star=0.4;kp_star=0.4,0.6", "--screen-duration", "1",
                    "--duration", "1.5", "--finalists", "2"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "grid: margin check: 2/2, elapsed" in err and "ETA" in err
    assert "1 of 2 candidates pass the margins" in err
    assert "final: 1.5 s runs: 8/8" in err  # the accepted finalist and the paper's gains, 4 cases each
    table = (out / "table.md").read_text()
    assert "m_barx10 kd_starx0.4 kp_starx0.4 betax1 **chosen**" in table and "paper (config)" in table
    assert "sensor_noise" in table and "case3_other_times" in table
    rows = list(csv.DictReader((out / "candidates.csv").open()))
    by = {(r["stage"], r["label"]): r for r in rows}
    assert by[("grid", "m_barx10 kd_starx0.4 kp_starx0.6 betax1")]["accepted"] == "False"
    assert "spectral radius" in by[("grid", "m_barx10 kd_starx0.4 kp_starx0.6 betax1")]["reasons"]
    assert by[("grid", "m_barx10 kd_starx0.4 kp_starx0.6 betax1")]["score"] == ""  # never simulated
    final = by[("final", "m_barx10 kd_starx0.4 kp_starx0.4 betax1")]
    assert final["accepted"] == "True" and math.isfinite(float(final["score"]))
    assert len(final["case3_tracking_deg"].split()) == 4
    assert (out / "tradeoff.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    params = load_node_params("controller", [DEFAULT_PARAMS_FILE, out / "spd_tde.yaml"])
    want = one(GOOD).gains()
    for k, v in want.items():
        np.testing.assert_allclose(params[k], v, rtol=1e-6)
    assert params["kp_star"] != load_node_params("controller")["kp_star"]


def test_a_pool_gives_the_serial_runs():
    runs = [tu.Run(one(GOOD), "case2_payload", 0.3), tu.Run(tu.paper("spd"), "case1_nominal", 0.3)]
    _, pool = pool_mapper(2)
    try:
        parallel = list(pool.imap(tu.run, runs))
    finally:
        pool.close()
        pool.join()
    for (a, b), (c, d) in zip(parallel, map(tu.run, runs), strict=True):
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, d)


@pytest.mark.parametrize("args, words", [
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--controllers", "pd"], "tunable: spd_tde, spd"),
    (["--controllers", "spd_tde,nonsense"], "tunable"),
    (["--grid-spd_tde", "m_bar=0.5,-1"], "must be finite and > 0"),
    (["--grid-spd", "kp_star=2"], "cannot search kp_star"),
    (["--duration", "0"], "--duration out of range"),
])
def test_bad_input_exits_2_with_the_reason(args, words, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["tune", "--out", str(tmp_path), *args])
    assert exc.value.code == 2
    assert words in capsys.readouterr().err


@pytest.mark.skipif(not TUNED_OVERLAY.exists(), reason="no tuned overlay shipped")
def test_the_shipped_tuned_overlay_keeps_its_margins():
    params = load_node_params("controller", [DEFAULT_PARAMS_FILE, TUNED_OVERLAY])
    g = Gains.from_params({**params, "controller_type": "spd_tde"})
    for p in tu.tuned_payloads():
        masses, damping = tu.margin_masses(BASE, p)
        v = validate(g, list(masses), damping)
        assert v.spectral_radius <= tu.RHO_MAX and v.tde_norm <= tu.TDE_MAX, (p, v)
