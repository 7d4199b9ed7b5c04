"""Paths, plans on the control grid, approaches, the reference lookup, and rate limits."""

import numpy as np
import pytest

from par4_control.config import ConfigError, load_node_params
from par4_control.reference import JointReference
from par4_control.trajectory import Circle, Quintic, SpinUp, check_rates, path_from_params, plan


def test_circle_is_eq38_and_derivatives_agree():
    c = path_from_params(load_node_params("trajectory_generator"))
    assert isinstance(c, Circle) and c.radius == 0.1 and c.duration == 40.0
    assert np.isclose(c.omega, 0.2 * np.pi) and c.center == (0.0, 0.0, -0.5)
    t = np.arange(0, 10, 1e-3)
    pos, vel, acc = c.sample(t)
    assert np.allclose(np.hypot(pos[:, 0], pos[:, 1]), 0.1) and np.allclose(pos[:, 2], -0.5)
    assert np.allclose(np.gradient(pos, t, axis=0)[2:-2], vel[2:-2], atol=1e-6)
    assert np.allclose(np.gradient(vel, t, axis=0)[2:-2], acc[2:-2], atol=1e-6)


def test_quintic_is_rest_to_rest():
    q = Quintic((0, 0, -0.5, 0), (0.05, 0.02, -0.45, 0.1), 2.0)
    pos, vel, acc = q.sample(np.array([0.0, 1.0, 2.0]))
    assert np.allclose(pos[0], q.start) and np.allclose(pos[2], q.goal)
    assert np.allclose(vel[[0, 2]], 0) and np.allclose(acc[[0, 2]], 0)
    assert np.allclose(pos[1], (np.array(q.start) + q.goal) / 2)


def test_plan_without_and_with_approach():
    c = Circle((0.0, 0.0, -0.5), 0.1, 0.2 * np.pi, 0.0, 2.0)  # the paper's circle, 2 s
    p = plan(c, np.array([0.1, 0.0, -0.5, 0.0]), 0.005, 0.05)
    assert p.approach_duration == 0 and len(p.t) == 401 and np.allclose(np.diff(p.t), 0.005)
    p = plan(c, np.array([0.0, 0.0, -0.45, 0.0]), 0.005, 0.05)
    assert p.approach_duration > 0 and p.lead_in == p.approach_duration
    k = int(round(p.approach_duration / 0.005))
    assert p.t[k] == 0.0 and np.isclose(p.t[0], -p.approach_duration)  # the path starts on a sample, at 0
    assert np.allclose(p.pose[0], [0.0, 0.0, -0.45, 0.0])  # from where the robot is: no jump
    assert np.allclose(p.pose[k], [0.1, 0.0, -0.5, 0.0])
    assert np.max(np.abs(np.diff(p.pose, axis=0))) < 0.005 * 0.2  # continuous


def test_spin_up_leaves_rest_and_enters_eq38_at_its_own_start():
    """Issue 10: the circle moves at t = 0; the spin-up reaches it from rest along the circle, with
    position, velocity and acceleration continuous at the join, and the path's samples unchanged."""
    c = Circle((0.0, 0.0, -0.5), 0.1, 0.2 * np.pi, 0.0, 2.0)
    spin = SpinUp(c, 0.5)
    pos, vel, acc = spin.sample(np.array([0.0, 0.5]))
    assert np.allclose(vel[0], 0) and np.allclose(acc[0], 0)  # at rest, not accelerating
    assert np.allclose(np.hypot(pos[0, 0], pos[0, 1]), 0.1)  # on the circle, a quarter second of it back
    cp, cv, ca = c.sample(np.zeros(1))
    assert np.allclose(pos[1], cp[0]) and np.allclose(vel[1], cv[0]) and np.allclose(acc[1], ca[0])
    t = np.linspace(0.0, 0.5, 10001)
    sp, sv, sa = spin.sample(t)
    assert np.allclose(np.gradient(sp, t, axis=0)[2:-2], sv[2:-2], atol=1e-6)
    assert np.allclose(np.gradient(sv, t, axis=0)[2:-2], sa[2:-2], atol=1e-5)

    start = SpinUp(c, 1.0).sample(np.zeros(1))[0][0]
    p, bare = plan(c, start, 0.005, 0.05, spin_up=1.0), plan(c, None, 0.005, 0.05)
    assert p.approach_duration == 0 and p.spin_up_duration == 1.0 and p.lead_in == 1.0
    k = int(np.flatnonzero(p.t == 0.0)[0])
    assert k == 200 and len(p.t) == len(bare.t) + 200 and np.allclose(np.diff(p.t), 0.005)
    assert np.array_equal(p.pose[k:], bare.pose) and np.array_equal(p.vel[k:], bare.vel)  # eq. 38, to the bit
    assert np.allclose(p.vel[0], 0) and np.max(np.abs(np.diff(p.vel, axis=0))) < 1e-3  # no velocity step
    assert np.max(np.abs(np.diff(bare.vel[:2], axis=0))) < 1e-3 < np.abs(bare.vel[0]).max()  # eq. 38 itself moves
    with pytest.raises(ConfigError, match="spin_up"):
        plan(c, None, 0.005, 0.05, spin_up=-1.0)
    rest = Quintic((0.1, 0.0, -0.5, 0.0), (0.05, 0.0, -0.5, 0.0), 1.0)
    assert plan(rest, None, 0.005, 0.05, spin_up=1.0).lead_in == 0  # starts at rest: nothing to spin up


def test_the_plant_starts_where_the_configured_plan_starts():
    """config/par4.yaml's initial_pose is the spin-up's start (a derived fact written down twice):
    without this the run would begin with an approach."""
    gen = load_node_params("trajectory_generator")
    pose0 = np.asarray(load_node_params("plant")["initial_pose"], float)
    p = plan(path_from_params(gen, pose0), pose0, float(gen["sample_time"]), float(gen["approach_speed"]),
             float(gen["spin_up"]))
    assert p.approach_duration == 0 and p.spin_up_duration == float(gen["spin_up"]) > 0
    assert np.allclose(p.pose[0], pose0, atol=1e-12)


def test_waypoints_and_bad_paths():
    params = load_node_params("trajectory_generator")
    params["path"] = "waypoints"
    wp = path_from_params(params)
    pos, _, _ = wp.sample(np.array([0.0, wp.duration]))
    assert np.allclose(pos[0], params["waypoints.poses"][:4]) and np.allclose(pos[1], params["waypoints.poses"][-4:])
    params["path"] = "spiral"
    with pytest.raises(ConfigError, match="unknown path"):
        path_from_params(params)
    params["path"], params["waypoints.poses"] = "waypoints", [0.0, 1.0, 2.0]
    with pytest.raises(ConfigError, match="two or more"):
        path_from_params(params)


def test_reference_uses_the_sample_of_its_own_tick():
    t = np.arange(5) * 0.005
    q = np.arange(20, dtype=float).reshape(5, 4)
    ref = JointReference(10.0, t, q, q + 100, q + 200)
    assert np.allclose(ref.sample(10.010)[0], q[2])  # exactly sample 2, not the last one received
    assert np.allclose(ref.sample(10.0100000001)[1], q[2] + 100)
    assert np.allclose(ref.sample(10.0075)[0], (q[1] + q[2]) / 2)
    before, after = ref.sample(9.0), ref.sample(11.0)
    assert np.allclose(before[0], q[0]) and np.allclose(before[1], 0)
    assert np.allclose(after[0], q[-1]) and np.allclose(after[2], 0)


def test_rate_limits():
    assert check_rates(np.ones((3, 4)), np.ones((3, 4)), 2.0, 10.0) is None
    assert "too fast" in check_rates(np.full((3, 4), 3.0), np.ones((3, 4)), 2.0, 10.0)
    assert "qdd" in check_rates(np.ones((3, 4)), np.full((3, 4), 30.0), 2.0, 10.0)


def test_reentry_resumes_the_path_from_rest_and_never_faster_than_the_plan():
    from par4_control.reference import Reentry

    t = np.linspace(0.0, 10.0, 2001)
    q = np.outer(0.1 * np.sin(t), np.ones(4))
    qd = np.outer(0.1 * np.cos(t), np.ones(4))
    qdd = np.outer(-0.1 * np.sin(t), np.ones(4))
    ref = JointReference(0.0, t, q, qd, qdd)
    hold = ref.sample(3.0)[0] + 0.002  # where the brakes held it: near the paused point
    r = Reentry(start=20.0, path_start=3.0, q_hold=hold, duration=2.0)
    a, va, _ = r.sample(20.0, ref)
    assert np.allclose(a, hold) and np.allclose(va, 0.0)  # at rest where the brakes held it
    times = np.arange(20.0, 23.0, 0.005)
    samples = [r.sample(tt, ref) for tt in times]
    pos = np.array([s_[0] for s_ in samples])
    vel = np.array([s_[1] for s_ in samples])
    assert np.all(np.abs(vel) <= 0.1 * 1.0 + 0.002 * 2)  # the plan's own speed bound (+ the small gap)
    assert np.allclose(np.gradient(pos[:, 0], times), vel[:, 0], atol=2e-3)  # velocity is the rate of q
    # After the ramp: on the plan, duration / 2 later than without the pause.
    assert r.done(22.0) and r.path_time(23.0) == pytest.approx(3.0 + 1.0 + 1.0)
    end = r.sample(23.0, ref)
    assert np.allclose(end[0], ref.sample(5.0)[0]) and np.allclose(end[1], ref.sample(5.0)[1])
