"""The whole control loop in one process, no ROS: plan -> IK -> reference -> controller -> plant.

It runs the same core code as the nodes and converts values exactly as the messages do (times
through nanosecond stamps, theta through the pose quaternion), so its results equal a lockstep
ROS run's to rounding; a test holds it to 1e-9. Use it for fast runs and sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from par4_control.config import ConfigError, ParamsFiles, drive_resolution, load_node_params
from par4_control.controllers import Controller, Gains
from par4_control.kinematics import Robot, solve_ik
from par4_control.reference import JointReference
from par4_control.trajectory import check_rates, path_from_params, plan

from . import scenario as scen
from .faults import FaultState
from .plant import Plant


def stamp_seconds(t: float) -> float:
    """A time as the nodes read it back from a header stamp (rclpy Time: nanoseconds * 1e-9)."""
    return int(round(t * 1e9)) * 1e-9


def duration_seconds(t: float) -> float:
    """A time_from_start as the controller reads it back (sec + nanosec * 1e-9)."""
    ns = int(round(t * 1e9))
    return (ns // 1_000_000_000) + (ns % 1_000_000_000) * 1e-9


@dataclass
class OfflineRun:
    t: np.ndarray  # (K,) tick times from the path's start, as the report reads a bag (the lead-in's < 0)
    q_d: np.ndarray  # (K, 4)
    q: np.ndarray  # measured
    e: np.ndarray
    e_s: np.ndarray
    tau: np.ndarray  # commanded (after the controller's saturation)
    pose: np.ndarray  # true platform pose (K, 4)
    reference_end: float
    # What the plant reported at each tick (its joint state, as the bag's /par4/joint_states holds it):
    qd: np.ndarray | None = None  # measured velocity (K, 4)
    effort: np.ndarray | None = None  # the drive's output over the period ending at the tick (K, 4)
    faults: list[tuple[float, FaultState]] | None = None  # the schedule applied: (stamp, state)
    path_start: float = 0.0  # the path's start on the plant's clock (the fault schedule's stamps count on it)
    clock: np.ndarray | None = None  # (K,) tick times on the plant's clock (as the joint states' stamps)

    def on_path(self) -> OfflineRun:
        """The ticks from the path's start on: what a bag's report measures (eq. 39's window)."""
        k = int(np.searchsorted(self.t, -1e-9))
        cut = {name: (None if getattr(self, name) is None else getattr(self, name)[k:])
               for name in ("t", "clock", "q_d", "q", "e", "e_s", "tau", "pose", "qd", "effort")}
        return replace(self, **cut)


def run(controller_type: str | None = None, scenario_path: str | Path | None = None,
        duration: float | None = None, params_file: ParamsFiles = None, seed: int = 0,
        dynamics_backend: str | None = None) -> OfflineRun:
    """One run; dynamics_backend overrides the plant's parameter (auto | python | compiled)."""
    gen_p = load_node_params("trajectory_generator", params_file)
    ctrl_p = load_node_params("controller", params_file)
    plant_p = load_node_params("plant", params_file)
    if controller_type:
        ctrl_p["controller_type"] = controller_type
    if duration is not None:
        gen_p["circle.duration"] = float(duration)
    if dynamics_backend is not None:
        plant_p["dynamics_backend"] = dynamics_backend
    plant = Plant(plant_p, seed=seed)
    s = plant.reset()
    th = s.pose[3]
    pose0 = np.array([*s.pose[:3], 2.0 * np.arctan2(np.sin(th / 2), np.cos(th / 2))])  # via the quaternion
    T = float(gen_p["sample_time"])
    tp = plan(path_from_params(gen_p, pose0), pose0, T, float(gen_p["approach_speed"]), float(gen_p["spin_up"]))
    ik = solve_ik(Robot.from_params(load_node_params("ik_service", params_file)), tp.pose, tp.vel, tp.acc)
    if not np.all(ik.ok):
        k = int(np.flatnonzero(~ik.ok)[0])
        raise ConfigError(f"path unreachable at t = {tp.t[k]:.3f} s: {ik.reason[k]}")
    why = check_rates(ik.qd, ik.qdd, float(gen_p["max_joint_velocity"]), float(gen_p["max_joint_acceleration"]))
    if why:
        raise ConfigError(why)
    t_rel = np.array([duration_seconds(t) for t in tp.t])
    t0 = stamp_seconds(float(gen_p["start_delay"]) + tp.lead_in)  # the path's start, as the header stamp says
    ref = JointReference(t0, t_rel, ik.q, ik.qd, ik.qdd)
    schedule = dict((scen.load(scenario_path) if scenario_path else scen.Scenario()).schedule(t0))  # the injector's
    gains = Gains.from_params(ctrl_p)
    ctrl = Controller(gains, blend_ticks=max(0, int(round(float(ctrl_p["blend_time"]) / gains.sample_time))),
                      applied_tolerance=drive_resolution(params_file))
    n_ticks = int(np.floor((ref.end + 1e-9) / T)) + 1
    rec = {k: np.zeros((n_ticks, 4)) for k in ("q_d", "q", "e", "e_s", "tau", "pose", "qd", "effort")}
    times, clock = np.zeros(n_ticks), np.zeros(n_ticks)
    applied = None
    for k in range(n_ticks):
        now_plant = plant.t
        due = [st for st in schedule if st <= now_plant + 1e-9]
        if due and max(due) != applied:
            applied = max(due)
            plant.set_faults(schedule[applied])
        s = plant.state()
        now = stamp_seconds(now_plant)
        q_d, qd_d, qdd_d = ref.sample(now)
        out = ctrl.update(q_d, qd_d, qdd_d, s.q, s.qd, s.effort)
        times[k], clock[k] = now - t0, now
        for name, val in (("q_d", q_d), ("q", s.q), ("e", out.e), ("e_s", out.e_s), ("tau", out.tau),
                          ("pose", s.pose), ("qd", s.qd), ("effort", s.effort)):
            rec[name][k] = val
        plant.step(out.tau)
    return OfflineRun(times, rec["q_d"], rec["q"], rec["e"], rec["e_s"], rec["tau"], rec["pose"], ref.end,
                      rec["qd"], rec["effort"], sorted(schedule.items(), key=lambda kv: kv[0]), t0, clock)
