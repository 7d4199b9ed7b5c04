"""Control laws (eq. 11-17, 23), bumpless switching, and the gain check (eq. 25, discrete margin)."""

import numpy as np
import pytest

from par4_control.config import load_node_params
from par4_control.controllers import T_SYNC, Controller, Gains
from par4_control.gain_check import closed_loop, expm, validate

PAPER_TABLE2 = {  # paper Table 2, in the paper's units (V/rad, V s/rad, V s^2/rad)
    "kp": [55, 55, 53.5, 40], "kd": [0.5, 0.5, 0.45, 0.25], "beta": [0.15] * 4,
    "kp_star": [4200, 4200, 4150, 4100], "kd_star": [400, 400, 395, 390], "m_bar": [0.0006] * 4,
}
GAINS = Gains.configured()
VOLT = 11.875  # N·m at the joint per volt: 3.8 N·m peak at 8 V, x25 gear
M_TEST = [np.diag([0.05, 0.05, 0.06, 0.06]) + 0.004 * (np.ones((4, 4)) - np.eye(4))]
B_TEST = np.full(4, 0.9)


def test_yaml_gains_are_table2_through_the_documented_mapping():
    p = load_node_params("controller")
    for name in ("kp", "kd", "m_bar"):
        assert np.allclose(p[name], np.array(PAPER_TABLE2[name]) * VOLT)
    for name in ("beta", "kp_star", "kd_star"):
        assert np.allclose(p[name], PAPER_TABLE2[name])
    assert p["delay_steps"] == 1 and p["sample_time"] == 0.005


def test_sync_matrix_is_eq12():
    e = np.array([1.0, 2.0, 4.0, 8.0])
    assert np.allclose(T_SYNC @ e, [e[0] - e[1], e[1] - e[2], e[2] - e[3], e[3] - e[0]])


def test_pd_and_spd_laws():
    q_d, q = np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.09, 0.21, 0.27, 0.41])
    qd_d, qd = np.array([1.0, 0, 0, 0]), np.zeros(4)
    pd = Controller(GAINS.with_changes(controller_type="pd")).update(q_d, qd_d, np.zeros(4), q, qd)
    g = GAINS.with_changes(controller_type="pd")
    assert np.allclose(pd.tau, g.kp * (q_d - q) + g.kd * (qd_d - qd))
    spd = Controller(GAINS.with_changes(controller_type="spd")).update(q_d, qd_d, np.zeros(4), q, qd)
    c = np.eye(4) + np.diag(g.beta) @ T_SYNC
    assert np.allclose(spd.E, c @ (q_d - q)) and np.allclose(spd.E_dot, c @ (qd_d - qd))
    assert np.allclose(spd.tau, g.kp * spd.E + g.kd * spd.E_dot)
    assert np.allclose(spd.e_s, T_SYNC @ (q_d - q))


def test_spd_tde_is_eq23_with_one_sample_delay():
    g = GAINS.with_changes(controller_type="spd_tde")
    ctrl = Controller(g)
    rng = np.random.default_rng(1)
    qs = [rng.normal(size=4) * 1e-3 for _ in range(4)]
    taus = []
    for k, q in enumerate(qs):
        q_d, qd_d, qdd_d = np.full(4, 0.01 * k), np.full(4, 0.02), np.full(4, 0.3)
        qd = rng.normal(size=4) * 1e-2
        out = ctrl.update(q_d, qd_d, qdd_d, q, qd)
        taus.append(out.tau)
        if k >= 2:
            c = g.coupling()
            u = qdd_d + g.kd_star * (c @ (qd_d - qd)) + g.kp_star * (c @ (q_d - q))
            qdd_past = (qs[k] - 2 * qs[k - 1] + qs[k - 2]) / g.sample_time**2
            expected = g.m_bar * u + taus[k - 1] - g.m_bar * qdd_past
            assert np.allclose(out.tau, np.clip(expected, -g.torque_limit, g.torque_limit))
            assert np.allclose(out.N_hat, taus[k - 1] - g.m_bar * qdd_past)


@pytest.mark.filterwarnings("ignore:invalid value encountered")
def test_output_is_saturated_and_never_nan():
    ctrl = Controller(GAINS.with_changes(controller_type="pd"))
    out = ctrl.update(np.full(4, 10.0), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4))
    assert np.allclose(out.tau, 95.0)
    out = ctrl.update(np.full(4, np.inf), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4))
    assert np.all(np.isfinite(out.tau))


def _run_switch(blend_ticks: int) -> np.ndarray:
    """SPD-TDE for 30 ticks on a frozen plant (its torque winds up), then a switch to PD."""
    ctrl = Controller(GAINS.with_changes(controller_type="spd_tde"), blend_ticks=blend_ticks)
    taus = []
    for k in range(60):
        if k == 30:
            ctrl.set_gains(GAINS.with_changes(controller_type="pd"))
        q_d = np.full(4, 0.02 + 0.002 * np.sin(0.05 * k))
        taus.append(ctrl.update(q_d, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4)).tau)
    return np.abs(np.diff(np.array(taus), axis=0)).max(axis=1)


def test_switch_blends_without_a_bump():
    hard, blended = _run_switch(0), _run_switch(20)
    assert hard[29] > 3.0  # the two laws really disagree at the switch
    assert blended[29:50].max() < hard[29] / 5  # spread over 20 ticks instead of one step


def test_expm_matches_series_for_a_rotation():
    a = np.array([[0.0, -2.0], [2.0, 0.0]])
    r = expm(a)
    assert np.allclose(r, [[np.cos(2), -np.sin(2)], [np.sin(2), np.cos(2)]], atol=1e-12)


def test_paper_gains_pass_the_check_on_the_damped_model():
    for kind in ("pd", "spd", "spd_tde"):
        v = validate(GAINS.with_changes(controller_type=kind), M_TEST, B_TEST)
        assert v.ok, v.reasons
        assert v.spectral_radius < 1


@pytest.mark.parametrize(
    "change, words",
    [
        ({"kp": [1.0, 2.0, 3.0]}, "4 values"),
        ({"kd": [0.0, 1.0, 1.0, 1.0]}, "> 0"),
        ({"kp_star": [np.nan] * 4}, "finite"),
        ({"beta": [-1.0, 0.0, 0.0, 0.0]}, "beta"),
        ({"m_bar": [0.2] * 4}, "eq. 25"),
        ({"kd_star": [3000.0] * 4}, "spectral radius"),
        ({"controller_type": "lqr"}, "controller_type"),
    ],
)
def test_bad_gains_are_refused_with_a_reason(change, words):
    v = validate(GAINS.with_changes(**change), M_TEST, B_TEST)
    assert not v.ok
    assert words in str(v)


def test_closed_loop_pd_matches_simulation():
    """The margin's model is the loop it claims to be: iterate Phi against a direct simulation."""
    g = GAINS.with_changes(controller_type="pd")
    phi = closed_loop(g, M_TEST[0], B_TEST)
    from par4_control.gain_check import discretise

    ad, bd = discretise(M_TEST[0], B_TEST, g.sample_time)
    x = np.concatenate([np.full(4, 0.01), np.zeros(4)])
    z = np.zeros(phi.shape[0])
    z[:4], z[12:16] = x[:4], x[4:]  # q_k, and (with L = 1: q history of 3) qd
    for _ in range(50):
        tau = np.clip(-(g.kp * x[:4]) - g.kd * x[4:], -1e9, 1e9)
        x = ad @ x + bd @ tau
        z = phi @ z
    assert np.allclose(z[:4], x[:4], atol=1e-12)


def test_tde_uses_the_applied_torque_and_cannot_wind_up_while_the_drives_are_off():
    """Held at rest off the reference with the drives off (effort 0): an estimator fed its own
    commands accumulates them tick after tick; one fed what the drives applied stays put."""
    g = Gains.configured()
    q_d, z = np.full(4, 0.01), np.zeros(4)
    own, applied = Controller(g), Controller(g)
    for _ in range(50):
        t_own = own.update(q_d, z, z, z, z).tau
        t_applied = applied.update(q_d, z, z, z, z, applied=z).tau
    assert np.all(np.abs(t_own) > 40 * np.abs(t_applied))  # one M_bar u more every tick
    assert np.allclose(t_applied, g.m_bar * g.kp_star * (g.coupling() @ q_d))  # M_bar u, nothing remembered


def test_a_seeded_reentry_starts_from_the_holding_torque():
    """Back from torque off with the platform held by the brakes: seeded with the torque that held
    it, the first command carries that load (no sag while the estimator learns it again)."""
    g = Gains.configured()
    z = np.zeros(4)
    hold = np.array([1.2, -0.8, 0.5, 0.3])
    c = Controller(g)
    c.update(z, z, z, z, z, applied=hold)
    c.seed(hold)
    first = c.update(z, z, z, z, z, applied=z).tau  # the state's effort is still the off period's 0
    assert np.allclose(first, hold)
    cold = Controller(g)
    assert np.allclose(cold.update(z, z, z, z, z, applied=z).tau, 0.0)  # unseeded: nothing carried
