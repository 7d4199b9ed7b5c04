"""The plant model's M(q) over the workspace, for the controller's gain check (eq. 25 and the
discrete closed-loop margin). Computed once at start-up: M depends on the model, not on gains."""

from __future__ import annotations

from typing import Any

import numpy as np

from par4_control.kinematics import Robot, solve_ik

from .model import ClosedChainModel, PhysicalParams

# A 3 x 3 x 3 grid around the paper's working circle (z = -0.5 m, radius 0.1 m), theta = 0.
GRID = np.array([(x, y, z, 0.0) for x in (-0.12, 0.0, 0.12) for y in (-0.12, 0.0, 0.12)
                 for z in (-0.55, -0.5, -0.45)])


def workspace_mass_matrices(params: dict[str, Any]) -> tuple[list[np.ndarray], np.ndarray]:
    """([M(q) at each reachable grid pose], viscous joint damping B) from flat node parameters."""
    robot = Robot.from_params(params)
    phys = PhysicalParams.from_params(params)
    model = ClosedChainModel(robot, phys)
    ik = solve_ik(robot, GRID)
    masses = [model.mass_matrix(q, pose_hint=p) for q, p in zip(ik.q[ik.ok], GRID[ik.ok], strict=True)]
    return masses, np.asarray(phys.viscous_friction, dtype=float)
