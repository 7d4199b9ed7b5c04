"""The loop nodes' CPUs as the real-time benches set them (bench_graph --cpus, bench_safety
--nominal-cpus): the config's "plant CPU, controller CPU", and the overlay an operator would give
for any other pair (`realtime_cpu`; -1 = any)."""

from __future__ import annotations

from par4_control.config import load_node_params


def configured_cpus() -> tuple[int, int]:
    return int(load_node_params("plant")["realtime_cpu"]), int(load_node_params("controller")["realtime_cpu"])


def cpu_overlay(cpus: tuple[int, int]) -> str:
    """A parameter overlay that puts the loop nodes on `cpus` ("" = the config's already)."""
    if cpus == configured_cpus():
        return ""
    return (f"plant:\n  ros__parameters:\n    realtime_cpu: {cpus[0]}\n"
            f"controller:\n  ros__parameters:\n    realtime_cpu: {cpus[1]}\n")
