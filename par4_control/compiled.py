"""par4_control._control_core (native/control_core, built by make setup): the controller's tick in
C. Optional: the Python in controllers.py and reference.py is the reference, and the compiled path
gives the same bytes (test/test_control_core.py). Not built by colcon, so `ros2 run` on a colcon
install runs the Python, saying so.

BACKENDS is what the controller's `compute_backend` parameter takes: "auto" (compiled when it is
there), "python", "compiled" (an error when it is not there)."""

from __future__ import annotations

from .config import ConfigError

try:  # optional: built by make setup (tools/build_native.sh)
    from . import _control_core as core
    _ERROR = ""
except ImportError as _exc:  # not built (a colcon build), or built for another Python
    core = None
    _ERROR = str(_exc)

BACKENDS = ("auto", "python", "compiled")
# What the Python calls in the module: a build older than its sources is not used. OUTPUT_ORDER:
# the rows Core.update writes, controllers.Output's fields (the controller state's rows 3-9).
_API = ("Core", "Core.tick", "sample", "gather", "OUTPUT_ORDER")


def available() -> tuple[bool, str]:
    """(whether the compiled tick can be used, what it is or why not)."""
    why = why_unusable(core, "par4_control._control_core", _API, _ERROR)
    return (False, why) if why else (True, "par4_control._control_core (C)")


def why_unusable(module, name: str, api: tuple[str, ...], import_error: str) -> str:
    """Why a compiled module cannot be used ("" if it can): not imported, or built before a
    function of `api` that the Python calls was added (a stale build beside newer sources, e.g.
    copied, or after a colcon build that does not rebuild it). Shared with par4_sim.model."""
    if module is None:
        return f"{name} not importable ({import_error}); run `make setup`"
    missing = [f for f in api if not _has(module, f)]
    if missing:
        return f"{name} is older than its sources (no {', '.join(missing)}); run `make setup`"
    return ""


def _has(obj, dotted: str) -> bool:
    for name in dotted.split("."):
        if not hasattr(obj, name):
            return False
        obj = getattr(obj, name)
    return True


def resolve(requested: str) -> tuple[str, str]:
    """("python" | "compiled", a line saying which and why) for a compute_backend value."""
    return choose("compute_backend", requested, *available())


def choose(parameter: str, requested: str, ok: bool, what: str) -> tuple[str, str]:
    """("python" | "compiled", a line saying which and why) for a backend parameter's value, given
    whether the compiled module can be used (`what` it is, or why not); ConfigError for an unknown
    value or for "compiled" when it is not there. Shared with the plant's dynamics_backend."""
    if requested not in BACKENDS:
        raise ConfigError(f"{parameter} must be one of {', '.join(BACKENDS)}, got {requested!r}")
    if requested == "compiled" and not ok:
        raise ConfigError(f"{parameter} compiled: {what}")
    name = parameter.replace("_", " ")
    if requested == "python":
        return "python", f"{name}: python (the reference, as configured)"
    if ok:
        return "compiled", f"{name}: compiled, {what}"
    return "python", f"{name}: python, since {what}"
