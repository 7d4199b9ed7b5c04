"""The controller node's steady tick without ROS, for the benches that time it (bench_graph,
bench_paced_tick): the plan sampled, the law, both messages' bytes, as ControllerNode.tick does it.
Compiled: its one Core.tick call (fused_tick); Python: python_tick's steps."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from par4_control.controllers import Controller, Gains
from par4_control.reference import JointReference
from par4_msgs_py.cdr import RawPacker
from par4_msgs_py.wiring import COMMAND_LAYOUT, CONTROLLER_STATE_LAYOUT


def node_tick(backend: str = "auto") -> tuple[Controller, Callable[[int], None]]:
    """(the controller, work(k): tick k of a 40 s plan with a random measured state)."""
    ctrl = Controller(Gains.configured(), backend=backend)
    t = np.arange(8001) * 0.005
    q = 0.1 * np.sin(np.outer(t, np.ones(4)))
    ref = JointReference(0.0, t, q, q, q)
    ref.use_compiled(ctrl.backend == "compiled")
    rng = np.random.default_rng(0)
    pack_cmd, pack_state = RawPacker(COMMAND_LAYOUT), RawPacker(CONTROLLER_STATE_LAYOUT)  # as the node packs
    rows, cmd = pack_state.values(), pack_cmd.values()  # the messages' own bytes, written in place
    out, desired, holding = rows[3:], np.zeros((3, 4)), np.zeros(4)
    q_min, q_max = np.full(4, -1.0), np.full(4, 1.0)

    def fused(k: int) -> None:
        q_m, qd_m, effort = rng.normal(size=4) * 1e-3, rng.normal(size=4) * 1e-3, rng.normal(size=4)
        ctrl.tick(ref.plan_at((k % 8000) * 0.005), desired, q_min, q_max, q_m, qd_m, effort, holding, 2,
                  (k * 0.005, k, 2), rows, cmd)
        pack_cmd.payload()
        pack_state.payload()

    def python(k: int) -> None:
        q_m, qd_m, effort = rng.normal(size=4) * 1e-3, rng.normal(size=4) * 1e-3, rng.normal(size=4)
        a, b, c = ref.sample((k % 8000) * 0.005)
        if any(v < -1.0 or v > 1.0 for v in a.tolist()):  # the node's limit check
            a = np.clip(a, q_min, q_max)
        holding[:] = effort
        res = ctrl.update(a, b, c, q_m, qd_m, effort, out)
        pack_cmd(res.tau)
        rows[0] = (k * 0.005, k, 2, 0.0)
        rows[1], rows[2] = a, q_m
        rows[3:] = (res.e, res.e_s, res.E, res.E_dot, res.N_hat, res.u, res.tau)  # its own arrays, copied
        pack_state.payload()

    return ctrl, fused if ctrl.backend == "compiled" else python
