#!/usr/bin/env python3
"""Cost of the controller's whole-set gain check (par4_control.gain_check.validate) against the TDE
delay L, at the workspace poses the controller checks: why `delay_steps` is bounded to [1, 10].
Prints figures, asserts nothing.

    .venv/bin/python bench/bench_gain_check.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from par4_control.config import load_node_params  # noqa: E402
from par4_control.controllers import Gains  # noqa: E402
from par4_control.dynamics import workspace_mass_matrices  # noqa: E402
from par4_control.gain_check import validate  # noqa: E402


def main() -> int:
    params = load_node_params("controller")
    masses, damping = workspace_mass_matrices(params)
    gains = Gains.from_params(params)
    print(f"gain check (eq. 25 + discrete spectral radius) at {len(masses)} workspace poses, median of 5:")
    for lag in (1, 2, 5, 10, 15):
        g = gains.with_changes(delay_steps=lag)
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            validate(g, masses, damping)
            times.append(time.perf_counter() - t0)
        print(f"  delay_steps L = {lag:2d}: {np.median(times) * 1e3:8.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
