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
# What the Python calls in the module: a build older than its sources is not used.
_API = ("Core", "sample", "gather")


def available() -> tuple[bool, str]:
    """(whether the compiled tick can be used, what it is or why not)."""
    if core is None:
        return False, f"par4_control._control_core not importable ({_ERROR}); run `make setup`"
    missing = [name for name in _API if not hasattr(core, name)]
    if missing:
        return False, (f"par4_control._control_core is older than its sources (no {', '.join(missing)}); "
                       "run `make setup`")
    return True, "par4_control._control_core (C)"


def resolve(requested: str) -> tuple[str, str]:
    """("python" | "compiled", a line saying which and why); ConfigError for an unknown value or
    for "compiled" when it is not there."""
    if requested not in BACKENDS:
        raise ConfigError(f"compute_backend must be one of {', '.join(BACKENDS)}, got {requested!r}")
    ok, what = available()
    if requested == "compiled" and not ok:
        raise ConfigError(f"compute_backend compiled: {what}")
    if requested == "python":
        return "python", "compute backend: python (the reference, as configured)"
    if ok:
        return "compiled", f"compute backend: compiled, {what}"
    return "python", f"compute backend: python, since {what}"
