"""Closed-chain rigid-body model of par4 in Pinocchio (paper eq. 9): M(q), G(q), friction, end stops.

Shared by the simulator (par4_sim.model integrates it) and the controller's gain check (M(q) over the
workspace, workspace_mass_matrices), so the controller process needs Pinocchio but not the simulator.

Tree (19 velocities, joints inserted depth first so every subtree is contiguous in v):

    per arm i: shoulder RY at B_i (frame Rz(alpha_i): x = u_i, y = z x u_i, so
               A_i = B_i + L1 (cos q u_i - sin q z) as in kinematics.elbow_points)
               -> universal joint at A_i: RY (parallel to the shoulder) then RX, rod along its -z
    lower bar: PX, PY, PZ from the base (the point P)  -> parallelogram bar: RZ (theta) at P
    upper bar: PX, PY, PZ from the base (pure translation)

Constraints (pin.RigidConstraintModel CONTACT_3D, 15 rows): rod tip of arm i on D_i of its bar
(arms 1, 2 on the upper bar, 3, 4 on the lower bar), and the parallelogram bar's tip (h along its
local y) on the upper bar's origin, so upper bar = P + h (-sin theta, cos theta, 0). 19 - 15 = 4
free: the shoulders. Inertias: upper arm (mass, CoM, inertia) plus the reflected rotor inertia
rotor x gear² about the shoulder axis; lower arms uniform rods; lower bar and upper bar (+ half the payload each)
point masses; the parallelogram bars one rod of length h turning about P.

Coordinate partitioning: the state is (q_a, qd_a) of the shoulders only. Every evaluation rebuilds
the full configuration exactly - platform pose by kinematics.close_pose (the one solver of the
closure equations Phi_i = |A_i - D_i|² - L2², on plain floats; solve_fk runs the same solver, from
HOME_GUESS, for every cold start), warm-started by a second-order predictor, and the universal
angles in closed form from A_i, D_i - and the full velocity v = S qd_a from the same closure
Jacobians. pin.constraintDynamics gives the full acceleration; qdd_a is its actuated part. Closure
is exact to the Newton tolerance (~1e-12 m) at every step whatever the integrator does; the
Baumgarte gains only guard round-off. mass_matrix, gravity and energy use S = [I; -Jc_p^-1 Jc_a]
from Pinocchio's own constraint Jacobian instead (the tests check both agree).

End stops (model.end_stop_*, model.theta_stop_*): a unilateral spring-damper per shoulder beyond
[end_stop_min, end_stop_max], and one on the platform rotation theta (a torque between the lower bar
and the parallelogram bar), acting only while penetrating and never pulling. The theta stop is what
keeps the chain closable: the parallel singularity sits at |theta| -> pi/2 and is reachable inside
any joint box (even |q| <= pi/4); within the stops plus their penetration every closed pose is well
conditioned. The stops are far stiffer than h = 1 ms resolves (theta's effective inertia is ~1 g·m²),
so the integrator (par4_sim.model) runs a sub-step that is on a stop, or would end on one, as
end_stop_substeps shorter steps.
Away from the stops every operation is the one without stops: those runs are bit-identical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pinocchio as pin

from .config import ConfigError, subtree
from .kinematics import (
    ALPHA,
    FK_MAX_ITER,
    FK_TOL,
    ON_UPPER_BAR,
    ClosureConstants,
    Robot,
    _inv4,
    close_pose,
    solve_fk,
    solve_ik,
)

N_ACT = 4
NV = 19
_WARM_JUMP = 0.05  # rad: larger jumps in q_a restart the closure from scratch (see configure)


@dataclass(frozen=True)
class PhysicalParams:
    """The `model.*` parameters (SI), plus the run-time modelling errors of the fault state."""

    # No defaults: every value comes from config/par4.yaml (`model.*`) through from_params.
    rotor_inertia: float
    gear_ratio: float
    upper_arm_mass: float
    upper_arm_com: float
    upper_arm_inertia: float
    lower_arm_mass: float
    platform_base_mass: float
    platform_top_mass: float
    platform_bar_mass: float
    payload_mass: float
    gravity: float
    viscous_friction: tuple[float, ...]
    coulomb_friction: tuple[float, ...]
    coulomb_velocity: float
    end_stop_min: tuple[float, ...]  # rad per joint: mechanical stops (see ClosedChainModel.stop_torque)
    end_stop_max: tuple[float, ...]
    end_stop_stiffness: float  # N·m/rad
    end_stop_damping: float  # N·m·s/rad
    theta_stop_min: float  # rad: the parallelogram's stops on the platform rotation
    theta_stop_max: float
    theta_stop_stiffness: float  # N·m/rad
    theta_stop_damping: float  # N·m·s/rad
    end_stop_substeps: int  # Integrator sub-step split while a stop is engaged
    mass_scale: float = 1.0  # true link masses / nominal (not the rotor, not the payload)
    friction_scale: float = 1.0

    @property
    def reflected_inertia(self) -> float:
        """Rotor inertia seen at the joint, kg·m²."""
        return self.rotor_inertia * self.gear_ratio**2

    @staticmethod
    def from_params(params: dict[str, Any]) -> PhysicalParams:
        """From flat node parameters (`model.*`)."""
        m = subtree(params, "model")
        try:
            out = PhysicalParams(
                rotor_inertia=float(m["rotor_inertia"]), gear_ratio=float(m["gear_ratio"]),
                upper_arm_mass=float(m["upper_arm_mass"]), upper_arm_com=float(m["upper_arm_com"]),
                upper_arm_inertia=float(m["upper_arm_inertia"]), lower_arm_mass=float(m["lower_arm_mass"]),
                platform_base_mass=float(m["platform_base_mass"]),
                platform_top_mass=float(m["platform_top_mass"]),
                platform_bar_mass=float(m["platform_bar_mass"]),
                payload_mass=float(m.get("payload_mass", 0.0)), gravity=float(m["gravity"]),
                viscous_friction=_four(m["viscous_friction"], "model.viscous_friction"),
                coulomb_friction=_four(m["coulomb_friction"], "model.coulomb_friction"),
                coulomb_velocity=float(m["coulomb_velocity"]),
                end_stop_min=_four(m["end_stop_min"], "model.end_stop_min"),
                end_stop_max=_four(m["end_stop_max"], "model.end_stop_max"),
                end_stop_stiffness=float(m["end_stop_stiffness"]),
                end_stop_damping=float(m["end_stop_damping"]),
                theta_stop_min=float(m["theta_stop_min"]), theta_stop_max=float(m["theta_stop_max"]),
                theta_stop_stiffness=float(m["theta_stop_stiffness"]),
                theta_stop_damping=float(m["theta_stop_damping"]),
                end_stop_substeps=int(m["end_stop_substeps"]),
            )
        except KeyError as exc:
            raise ConfigError(f"missing parameter model.{exc.args[0]}") from exc
        out.validate()
        return out

    def validate(self) -> None:
        positions = ("theta_stop_min", "theta_stop_max")  # signed angles; every other scalar is >= 0
        values = [v for k, v in vars(self).items() if not isinstance(v, tuple) and k not in positions]
        values += list(self.viscous_friction) + list(self.coulomb_friction)
        if not all(math.isfinite(v) and v >= 0 for v in values):
            raise ConfigError("model parameters must be finite and >= 0")
        stops = [*zip(self.end_stop_min, self.end_stop_max, strict=True), (self.theta_stop_min, self.theta_stop_max)]
        if not all(math.isfinite(lo) and math.isfinite(hi) and lo < hi for lo, hi in stops):
            raise ConfigError("end stops must be finite, each minimum below its maximum")
        if not (isinstance(self.end_stop_substeps, int) and self.end_stop_substeps >= 1):
            raise ConfigError("model.end_stop_substeps must be an integer >= 1")
        # The prismatic chains carry these bodies alone: zero mass would make M singular.
        if min(self.platform_base_mass, self.platform_top_mass, self.mass_scale, self.coulomb_velocity) <= 0:
            raise ConfigError("platform masses, mass_scale and coulomb_velocity must be > 0")


def _four(value: Any, name: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (4,):
        raise ConfigError(f"{name} must have 4 entries, got {value!r}")
    return tuple(float(v) for v in arr)


def _rod(mass: float, length: float, axis: int, sign: float) -> pin.Inertia:
    """Uniform thin rod from the origin along +-axis."""
    com = np.zeros(3)
    com[axis] = sign * length / 2
    diag = np.full(3, mass * length**2 / 12)
    diag[axis] = 0.0
    return pin.Inertia(mass, com, np.diag(diag))


def _contact(x: float, v: float, lo: float, hi: float, k: float, c: float) -> float:
    """Generalized force of a unilateral spring-damper stop at x outside [lo, hi]: k x penetration
    + c x penetration rate, pushing back into the range and never pulling (clipped at zero while
    the joint leaves the stop faster than the spring relaxes)."""
    if x > hi:
        return -max(0.0, k * (x - hi) + c * v)
    if x < lo:
        return max(0.0, k * (lo - x) - c * v)
    return 0.0


class ClosedChainModel:
    """The Pinocchio model, its 5 point constraints, and eq. 9 in the shoulder coordinates.

    Every public method takes the actuated angles q_a (4,) and rebuilds the closed configuration
    itself; the last one is cached, so calls at the same q_a (mass_matrix, gravity, dynamics) share
    the closure work. The pose of the last configuration is `pose`.
    """

    def __init__(self, robot: Robot, params: PhysicalParams) -> None:
        self.robot = robot
        geo = robot.geometry
        self._l1, self._l2, self._h = geo.l1, geo.l2, geo.h
        self._b = geo.shoulders
        self._off = geo.platform_offsets
        self._closure = ClosureConstants.of(geo)  # for close_pose, kinematics' one closure solver
        self.model = pin.Model()
        self._build(geo)
        self.cmodels = pin.StdVec_RigidConstraintModel()
        self._constraints(geo)  # adds frames: create the Data objects after it
        self.data = self.model.createData()
        self._check = self.model.createData()  # for closure and energy, leaves `data` alone
        self.cdatas = pin.StdVec_RigidConstraintData()
        for cm in self.cmodels:
            self.cdatas.append(cm.createData())
        pin.initConstraintDynamics(self.model, self.data, self.cmodels, self.cdatas)
        # mu: proximal regularisation; the constraints are independent, so with a tiny mu one
        # iteration is the exact KKT solution (checked against S^T M S and G in the tests).
        self.prox = pin.ProximalSettings(1e-12, 1e-12, 1)
        self.params = params
        self.set_params(params)
        # Cache of the last closed configuration: key = q_a as floats; the Newton rows dPhi/dpose,
        # dPhi_i/dq_i and per-arm rod data are kept for the predictor and the velocity map.
        self._key: list[float] | None = None
        self._pose = [0.0, 0.0, -0.5, 0.0]
        self._inv: list[list[float]] = []
        self._bq: list[float] = []
        self._arms: list[tuple[float, ...]] = []
        self._q = np.zeros(NV)
        self._s = np.zeros((NV, N_ACT))
        self._s[self.act, np.arange(N_ACT)] = 1.0
        self._s_ok = False
        self._generation = 0  # counts changes of the cache (a compiled integrator's copy is current while equal)
        self.configure(np.zeros(N_ACT))

    # ---------------------------------------------------------------------------------- build

    def _build(self, geo: Any) -> None:
        m = self.model
        self.shoulder, self.lower_arm, act, ua, ub = [], [], [], [], []
        for i in range(N_ACT):
            place = pin.SE3(pin.utils.rotate("z", ALPHA[i]), self._b[i].copy())
            js = m.addJoint(0, pin.JointModelRY(), place, f"shoulder_{i + 1}")
            j1 = m.addJoint(js, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([geo.l1, 0, 0])),
                            f"elbow_{i + 1}_a")
            j2 = m.addJoint(j1, pin.JointModelRX(), pin.SE3.Identity(), f"elbow_{i + 1}_b")
            self.shoulder.append(js)
            self.lower_arm.append(j2)
            act.append(m.joints[js].idx_v)
            ua.append(m.joints[j1].idx_v)
            ub.append(m.joints[j2].idx_v)
        lower = self._prismatic_chain("lower_bar")
        self.bar = m.addJoint(lower[-1], pin.JointModelRZ(), pin.SE3.Identity(), "theta")
        self.upper = self._prismatic_chain("upper_bar")
        for j in [*self.shoulder, *self.lower_arm, *lower, self.bar, *self.upper]:
            m.appendBodyToJoint(j, pin.Inertia.Zero(), pin.SE3.Identity())
        self.lower_bar = lower[-1]
        self.upper_bar = self.upper[-1]
        self.act = np.array(act)
        self.passive = np.array([k for k in range(NV) if k not in act])
        self.pose_idx = np.array([m.joints[j].idx_v for j in lower] + [m.joints[self.bar].idx_v])
        self._upper_idx = np.array([m.joints[j].idx_v for j in self.upper])
        # _close writes q in this layout: (shoulder, elbow_a, elbow_b) x 4, P, theta, upper bar.
        assert m.nv == NV and m.nq == NV
        assert act == [0, 3, 6, 9] and ua == [1, 4, 7, 10] and ub == [2, 5, 8, 11]
        assert self.pose_idx.tolist() == [12, 13, 14, 15] and self._upper_idx.tolist() == [16, 17, 18]

    def _prismatic_chain(self, name: str) -> list[int]:
        parent, out = 0, []
        joints = (pin.JointModelPX(), pin.JointModelPY(), pin.JointModelPZ())
        for axis, joint in zip("xyz", joints, strict=True):
            parent = self.model.addJoint(parent, joint, pin.SE3.Identity(), f"{name}_{axis}")
            out.append(parent)
        return out

    def _constraints(self, geo: Any) -> None:
        m, local = self.model, pin.ReferenceFrame.LOCAL
        tip = pin.SE3(np.eye(3), np.array([0.0, 0.0, -geo.l2]))
        pairs = []
        for i in range(N_ACT):
            bar = self.upper_bar if ON_UPPER_BAR[i] else self.lower_bar
            pairs.append((self.lower_arm[i], tip, bar, pin.SE3(np.eye(3), self._off[i].copy()), f"D_{i + 1}"))
        pairs.append((self.bar, pin.SE3(np.eye(3), np.array([0.0, geo.h, 0.0])), self.upper_bar,
                      pin.SE3.Identity(), "parallelogram"))
        self._frames = []
        for j1, p1, j2, p2, name in pairs:
            cm = pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, m, j1, p1, j2, p2, local)
            cm.name = name
            # Baumgarte: the projection keeps the residual at round-off; these only damp that.
            cm.m_baumgarte_parameters.Kp = 100.0
            cm.m_baumgarte_parameters.Kd = 20.0
            self.cmodels.append(cm)
            f1 = m.addFrame(pin.Frame(f"{name}_arm", j1, p1, pin.FrameType.OP_FRAME))
            f2 = m.addFrame(pin.Frame(f"{name}_bar", j2, p2, pin.FrameType.OP_FRAME))
            self._frames.append((f1, f2))

    def set_params(self, params: PhysicalParams) -> None:
        """Masses, payload, friction and gravity; cheap, valid at run time (no new Data)."""
        params.validate()
        self.params = p = params
        s, inert = p.mass_scale, self.model.inertias
        for js, jl in zip(self.shoulder, self.lower_arm, strict=True):
            rot = np.diag([0.0, s * p.upper_arm_inertia + p.reflected_inertia, s * p.upper_arm_inertia])
            inert[js] = pin.Inertia(s * p.upper_arm_mass, np.array([p.upper_arm_com, 0, 0]), rot)
            inert[jl] = _rod(s * p.lower_arm_mass, self._l2, 2, -1.0)
        # The payload rides on the platform as a whole, half on each bar, so that (as the paper notes
        # for case 2) every kinematic chain carries an equal share of it.
        half = 0.5 * p.payload_mass
        inert[self.lower_bar] = pin.Inertia(s * p.platform_base_mass + half, np.zeros(3), np.zeros((3, 3)))
        inert[self.bar] = _rod(s * p.platform_bar_mass, self._h, 1, 1.0)
        inert[self.upper_bar] = pin.Inertia(s * p.platform_top_mass + half, np.zeros(3), np.zeros((3, 3)))
        self.model.gravity = pin.Motion(np.array([0, 0, -p.gravity, 0, 0, 0]))
        self._visc = [p.friction_scale * b for b in p.viscous_friction]
        self._coul = [p.friction_scale * c for c in p.coulomb_friction]
        self._vc = p.coulomb_velocity
        lim = self.robot.limits
        inside = all(lo < a and b < hi for lo, a, b, hi in
                     zip(p.end_stop_min, lim.q_min, lim.q_max, p.end_stop_max, strict=True))
        if not (inside and p.theta_stop_min < lim.theta_min and lim.theta_max < p.theta_stop_max):
            raise ConfigError("model end stops must lie beyond limits.q_min/q_max and theta_min/theta_max")
        def stop(lo: float, hi: float, k: float, c: float) -> tuple[float, float, float, float]:
            return (lo, hi, k, c) if k or c else (-math.inf, math.inf, 0.0, 0.0)  # k = c = 0: no stop

        self._stops = [stop(lo, hi, p.end_stop_stiffness, p.end_stop_damping)
                       for lo, hi in zip(p.end_stop_min, p.end_stop_max, strict=True)]
        self._theta_stop = stop(p.theta_stop_min, p.theta_stop_max, p.theta_stop_stiffness, p.theta_stop_damping)
        # Every joint is inside its stops when they all lie in [_free_lo, _free_hi]: one cheap test.
        self._free_lo = max(lo for lo, _, _, _ in self._stops)
        self._free_hi = min(hi for _, hi, _, _ in self._stops)

    def update(self, **changes: Any) -> None:
        """set_params with some fields replaced, e.g. update(payload_mass=2.0)."""
        self.set_params(replace(self.params, **changes))

    # ------------------------------------------------------------------- closed configuration

    def close_from(self, q_a: list[float], pose: list[float]) -> bool:
        """Close the chains at q_a starting Newton from `pose` (kinematics.close_pose), then the full
        coordinates. Fills the cache on success; False if Newton did not converge. Lists of floats
        in (the integrator's interface: no array overhead on every sub-step)."""
        sol = close_pose(self._closure, q_a, pose)
        if not sol.converged:
            return False
        rows, ws, elbows = sol.rows, sol.w, sol.arms
        x, y, z, th = sol.pose
        st, ct = sol.sc
        l1 = self._l1
        inv = _inv4(rows)  # (dPhi/dpose)^-1 at the solution, for the velocity map and the next predictor
        if inv is None:
            return False
        self._inv = inv
        full, arms, bq = [], [], []
        for qi, (wx, wy, wz), (_ax, _ay, _az, s, c, ux, uy, uh) in zip(q_a, ws, elbows, strict=True):
            # Universal angles: the rod direction r = (D - A)/|D - A| in the shoulder frame
            # (u_i, a_i, z) is Ry(q + ya) (0, sin xb, -cos xb).
            length = math.sqrt(wx * wx + wy * wy + wz * wz)
            vx, vy, vz = -(wx * ux + wy * uy) / length, -(wy * ux - wx * uy) / length, -wz / length
            ya = math.remainder(math.atan2(-vx, -vz) - qi, 2 * math.pi)
            full += [qi, ya, math.asin(max(-1.0, min(1.0, vy)))]
            bq.append(-2.0 * l1 * (s * (wx * ux + wy * uy) + c * wz))  # dPhi_i / dq_i
            arms.append((s, c, vx, vy, vz, length, ux, uy, uh))
        th = math.remainder(th, 2 * math.pi)  # Newton may land a turn away
        full += [x, y, z, th, x - self._h * st, y + self._h * ct, z]
        self._q[:] = full
        self._pose, self._bq, self._arms, self._sc = [x, y, z, th], bq, arms, (st, ct)
        self._key = list(q_a)
        self._s_ok = False
        self._generation += 1
        return True

    @property
    def configured_q(self) -> list[float] | None:
        """q_a of the cached configuration (None before the first)."""
        return self._key

    # The cache as plain data, for par4_sim's compiled integrator (par4_sim.model), which runs
    # close_at / accelerations on its own copy of it and hands the result back.

    @property
    def cache_generation(self) -> int:
        """Changes whenever the cached configuration does."""
        return self._generation

    def cache_state(self) -> tuple:
        """(key, pose, inv rows, bq, arm tuples, (sin, cos) theta, q_full as a list): the cache."""
        return self._key, self._pose, self._inv, self._bq, self._arms, self._sc, self._q.tolist()

    def adopt_cache(self, state: tuple) -> int:
        """Take a cache_state() computed elsewhere (the same closure, so the same floats); returns
        the new cache_generation."""
        key, pose, inv, bq, arms, sc, q_full = state
        self._q[:] = q_full
        self._key, self._pose, self._inv, self._bq, self._arms, self._sc = key, pose, inv, bq, arms, sc
        self._s_ok = False
        self._generation += 1
        return self._generation

    def core_spec(self) -> tuple:
        """What a compiled copy of this model needs, as plain data: (Model.saveToString(), the
        constraints as (joint1, placement1, joint2, placement2, Kp, Kd) with placements as the
        rotation's rows then the translation, (L1, L2², h, per-arm closure constants, Newton tol,
        max iterations), proximal (accuracy, mu, max_iter))."""
        def se3(m: pin.SE3) -> list[float]:
            return [*np.asarray(m.rotation, dtype=float).reshape(9).tolist(),
                    *np.asarray(m.translation, dtype=float).tolist()]

        cons = [(int(cm.joint1_id), se3(cm.joint1_placement), int(cm.joint2_id), se3(cm.joint2_placement),
                 float(cm.m_baumgarte_parameters.Kp), float(cm.m_baumgarte_parameters.Kd)) for cm in self.cmodels]
        k = self._closure
        consts = (k.l1, k.l2sq, float(self._h), [list(a) for a in k.arms], FK_TOL, FK_MAX_ITER)
        prox = (float(self.prox.absolute_accuracy), float(self.prox.mu), int(self.prox.max_iter))
        return self.model.saveToString(), cons, consts, prox

    def core_params(self) -> tuple:
        """set_params' derived values for a compiled copy: (viscous, Coulomb, v_c, joint stops
        (lo, hi, k, c) x 4, theta stop, free_lo, free_hi, end_stop_substeps)."""
        return (self._visc, self._coul, self._vc, [list(st) for st in self._stops], list(self._theta_stop),
                self._free_lo, self._free_hi, self.params.end_stop_substeps)

    def close_at(self, key: list[float]) -> None:
        """Close the chains at q_a (a list), warm-started by the last configuration (cached);
        ValueError where they cannot be closed."""
        if key == self._key:
            return
        pose = list(self._pose)
        if self._key is not None:
            # Second-order predictor: pose + J dq with J = -(dPhi/dpose)^-1 dPhi/dq.
            b0, b1, b2, b3 = [b * (qn - qo) for b, qn, qo in zip(self._bq, key, self._key, strict=True)]
            pose = [p - r[0] * b0 - r[1] * b1 - r[2] * b2 - r[3] * b3
                    for p, r in zip(pose, self._inv, strict=True)]
        if not self.close_from(key, pose):
            fk = solve_fk(self.robot.geometry, np.array(key), guess=np.array(self._pose))
            if not (fk.converged[0] and self.close_from(key, fk.pose[0].tolist())):
                raise ValueError(f"forward kinematics failed at q = {key}")

    def configure(self, q_a: np.ndarray, pose_hint: np.ndarray | None = None) -> np.ndarray:
        """Close the chains at q_a; returns the platform pose (4,).

        The mechanism has several assembly modes, so which one is found depends on the start:
        with pose_hint, that (nearby) pose; within _WARM_JUMP rad of the last configuration, the
        last pose (continuity); otherwise kinematics.solve_fk's own start (HOME_GUESS), so that the
        answer never depends on the call history.
        """
        q_a = np.asarray(q_a, dtype=float).reshape(N_ACT)
        if not np.all(np.isfinite(q_a)):
            raise ValueError(f"joint angles must be finite, got {q_a.tolist()}")
        key = q_a.tolist()
        if pose_hint is not None:
            hint = np.asarray(pose_hint, dtype=float).reshape(4)
            if not (np.all(np.isfinite(hint)) and self.close_from(key, hint.tolist())):
                self._cold(q_a, hint)
        elif self._key is None or np.abs(q_a - self._key).max() > _WARM_JUMP:
            self._cold(q_a, None)
        self.close_at(key)
        return np.array(self._pose)

    def _cold(self, q_a: np.ndarray, guess: np.ndarray | None) -> None:
        fk = solve_fk(self.robot.geometry, q_a, guess=guess)
        if not (fk.converged[0] and self.close_from(q_a.tolist(), fk.pose[0].tolist())):
            raise ValueError(f"no closed configuration for q = {q_a.tolist()}")

    @property
    def pose(self) -> np.ndarray:
        """Platform pose (x, y, z, theta) of the last configuration."""
        return np.array(self._pose)

    @property
    def q_full(self) -> np.ndarray:
        """Full configuration (19,) of the last configuration."""
        return self._q.copy()

    def _velocity(self, qd: list[float]) -> np.ndarray:
        """v_full = S qd_a at the cached configuration, from the closure's own Jacobians.

        Pose rate: dPhi/dpose Pdot = -dPhi/dq qd. Universal rates: differentiate the closed form
        of _close with rdot = (Ddot - Adot) / L2 (|D - A| is constant on the constraint manifold).
        """
        b0, b1, b2, b3 = [-b * w for b, w in zip(self._bq, qd, strict=True)]
        xd, yd, zd, thd = [r[0] * b0 + r[1] * b1 + r[2] * b2 + r[3] * b3 for r in self._inv]
        st, ct = self._sc
        l1 = self._l1
        v = []
        for w, (s, c, vx, _vy, vz, length, ux, uy, uh) in zip(qd, self._arms, strict=True):
            # rdot = (Ddot - Adot) / L, Ddot = Pdot + uh (-ct, -st, 0) thd, Adot = l1 w (-s u, -c)
            rx = (xd - uh * ct * thd + l1 * s * ux * w) / length
            ry = (yd - uh * st * thd + l1 * s * uy * w) / length
            rz = (zd + l1 * c * w) / length
            vxd, vyd = rx * ux + ry * uy, ry * ux - rx * uy
            hor = vx * vx + vz * vz
            v += [w, (vz * vxd - vx * rz) / hor - w, vyd / math.sqrt(hor)]
        v += [xd, yd, zd, thd, xd - self._h * ct * thd, yd - self._h * st * thd, zd]
        return np.array(v)

    def _full_s(self) -> np.ndarray:
        """S (19, 4) from Pinocchio's constraint Jacobian: S = [I; -Jc_p^-1 Jc_a] (cached)."""
        if not self._s_ok:
            model, data = self.model, self.data
            pin.computeJointJacobians(model, data, self._q)
            for cm, cd in zip(self.cmodels, self.cdatas, strict=True):
                cm.calc(model, data, cd)
            jc = pin.getConstraintsJacobian(model, data, self.cmodels, self.cdatas)
            self._s[self.passive] = -np.linalg.solve(jc[:, self.passive], jc[:, self.act])
            self._s_ok = True
        return self._s

    def velocity_map(self, q_a: np.ndarray) -> np.ndarray:
        """S (19, 4): v_full = S qd_a; its rows 12:16 are the kinematic Jacobian J of eq. 7."""
        self.configure(q_a)
        return self._full_s().copy()

    def full_velocity(self, q_a: np.ndarray, qd_a: np.ndarray) -> np.ndarray:
        """v_full (19,) for (q_a, qd_a), as the dynamics uses it."""
        self.configure(q_a)
        return self._velocity(np.asarray(qd_a, dtype=float).tolist())

    # --------------------------------------------------------------------------------- eq. 9

    def mass_matrix(self, q_a: np.ndarray, pose_hint: np.ndarray | None = None) -> np.ndarray:
        """M(q) of eq. 9 (4, 4) = S^T M_full S, reflected rotor inertia included.

        Cost: one closure, one CRBA, one constraint-Jacobian solve, ~0.1 ms with pose_hint (the
        pose the caller solved IK for) or within 0.05 rad of the previous call; a cold start
        (kinematics.solve_fk from HOME_GUESS) adds ~0.25 ms. For a workspace sweep pass the poses:
        10^4 poses then take ~1 s.
        """
        self.configure(q_a, pose_hint)
        s = self._full_s()
        m_full = pin.crba(self.model, self.data, self._q)
        m_full = np.triu(m_full) + np.triu(m_full, 1).T  # crba fills the upper triangle only
        return s.T @ m_full @ s

    def gravity(self, q_a: np.ndarray) -> np.ndarray:
        """G(q) of eq. 9 (4,), N·m: the joint torques that hold the robot still."""
        self.configure(q_a)
        return self._full_s().T @ pin.computeGeneralizedGravity(self.model, self.data, self._q)

    def friction(self, qd_a: np.ndarray) -> np.ndarray:
        """tau_f of eq. 9 (4,): viscous + tanh-smoothed Coulomb, scaled by friction_scale."""
        return np.array(self._friction(np.asarray(qd_a, dtype=float).tolist()))

    def _friction(self, qd: list[float]) -> list[float]:
        vc = self._vc
        return [b * w + c * math.tanh(w / vc) for b, c, w in zip(self._visc, self._coul, qd, strict=True)]

    def forward_dynamics(
        self, q_a: np.ndarray, qd_a: np.ndarray, tau_joint: np.ndarray, wrench: np.ndarray | None = None,
    ) -> np.ndarray:
        """qdd_a from M qdd + C qd + G + tau_f + J^T F_ext = tau_joint (eq. 9; alpha is in tau_joint).

        wrench = (fx, fy, fz, mz) applied to the platform at P by the environment (N, N·m), i.e.
        F_ext = -wrench in eq. 9's sign convention; +fz pushes the platform up.
        """
        self.configure(q_a)
        tau = np.asarray(tau_joint, dtype=float).reshape(N_ACT).tolist()
        w = None if wrench is None else np.asarray(wrench, dtype=float).reshape(4).tolist()
        return np.array(self.accelerations(np.asarray(qd_a, dtype=float).reshape(N_ACT).tolist(), tau, w))

    def accelerations(self, qd: list[float], tau_joint: list[float], wrench: list[float] | None) -> list[float]:
        """qdd_a at the cached configuration (lists in and out: this runs every sub-step)."""
        fr = self._friction(qd)
        tau = [0.0] * NV
        for i in range(N_ACT):
            tau[3 * i] = tau_joint[i] - fr[i]
        if wrench is not None:
            tau[12:16] = wrench
        v = self._velocity(qd)
        # Inside the stops nothing is added (not even 0.0), so those runs stay bit for bit as before.
        key = self._key
        if min(key) < self._free_lo or max(key) > self._free_hi:
            for i, (x, w, (lo, hi, k, c)) in enumerate(zip(key, qd, self._stops, strict=True)):
                if x > hi or x < lo:
                    tau[3 * i] += _contact(x, w, lo, hi, k, c)
        th = self._pose[3]
        lo, hi, k, c = self._theta_stop
        if th > hi or th < lo:  # a torque between the lower bar and the parallelogram bar
            tau[15] += _contact(th, float(v[15]), lo, hi, k, c)
        ddq = pin.constraintDynamics(self.model, self.data, self._q, v, np.array(tau),
                                     self.cmodels, self.cdatas, self.prox)
        return ddq[self.act].tolist()  # Python floats: numpy scalars would slow every later step

    def penetrating(self) -> bool:
        """Whether the cached configuration lies beyond any end stop (joints or theta)."""
        th, key = self._pose[3], self._key
        if th > self._theta_stop[1] or th < self._theta_stop[0]:
            return True
        if self._free_lo <= min(key) and max(key) <= self._free_hi:
            return False
        return any(x > hi or x < lo for x, (lo, hi, _, _) in zip(key, self._stops, strict=True))

    def stop_torque(self, q_a: np.ndarray, qd_a: np.ndarray) -> np.ndarray:
        """The end stops' torque at the joints (4,), N·m, as the dynamics applies it: each joint's
        own stop plus the theta stop's torque mapped through the theta row of J (S row 15).
        Exactly zero while every joint and theta lie inside their stops."""
        self.configure(q_a)
        qd = np.asarray(qd_a, dtype=float).reshape(N_ACT).tolist()
        out = np.zeros(N_ACT)
        for i, (x, w, (lo, hi, k, c)) in enumerate(zip(self._key, qd, self._stops, strict=True)):
            if x > hi or x < lo:
                out[i] = _contact(x, w, lo, hi, k, c)
        th = self._pose[3]
        lo, hi, k, c = self._theta_stop
        if th > hi or th < lo:
            out += self._full_s()[15] * _contact(th, float(self._velocity(qd)[15]), lo, hi, k, c)
        return out

    # --------------------------------------------------------------------- independent checks

    def closure_error(self) -> float:
        """Largest gap (m) between the paired constraint points, from Pinocchio's frames at the
        last configuration (not from the kinematics module)."""
        pin.framesForwardKinematics(self.model, self._check, self._q)
        om = self._check.oMf
        return max(float(np.linalg.norm(om[a].translation - om[b].translation)) for a, b in self._frames)

    def energy(self, q_a: np.ndarray, qd_a: np.ndarray) -> tuple[float, float]:
        """(kinetic, potential) in J from Pinocchio's bodies; potential is zero at z = 0."""
        self.configure(q_a)
        v = self._full_s() @ np.asarray(qd_a, dtype=float)
        kin = pin.computeKineticEnergy(self.model, self._check, self._q, v)
        pot = pin.computePotentialEnergy(self.model, self._check, self._q)
        return float(kin), float(pot)


def workspace_mass_matrices(params: dict[str, Any]) -> tuple[list[np.ndarray], np.ndarray]:
    """([M(q) at each reachable grid pose], viscous joint damping B) from flat node parameters: the
    plant model's M(q) over the workspace for the controller's gain check (eq. 25 and the discrete
    closed-loop margin). Computed once at start-up: M depends on the model, not on gains."""
    robot = Robot.from_params(params)
    phys = PhysicalParams.from_params(params)
    model = ClosedChainModel(robot, phys)
    grid = gain_check_grid(params)
    ik = solve_ik(robot, grid)
    masses = [model.mass_matrix(q, pose_hint=p) for q, p in zip(ik.q[ik.ok], grid[ik.ok], strict=True)]
    return masses, np.asarray(phys.viscous_friction, dtype=float)


def gain_check_grid(params: dict[str, Any]) -> np.ndarray:
    """The poses (N, 4), theta = 0, of the grid `gain_check.grid_x/y/z` (x outermost, z innermost)."""
    try:
        g = subtree(params, "gain_check")
        xs, ys, zs = ([float(v) for v in g[k]] for k in ("grid_x", "grid_y", "grid_z"))
    except KeyError as exc:
        raise ConfigError(f"missing parameter gain_check.{exc.args[0]}") from exc
    return np.array([(x, y, z, 0.0) for x in xs for y in ys for z in zs])
