"""The whole repo builds in a standard colcon workspace: the root ament_python package `par4`
and the interface package `par4_msgs` (interfaces/par4_msgs).

The repo is symlinked into a temporary workspace as src/par4 and built with the venv's colcon.
colcon does not look inside a folder that is itself a package, so both package paths are named
(--base-paths src/par4 src/par4/interfaces). Takes about 10-15 s on 2 cores.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_EXECUTABLES = ["trajectory_generator", "ik_service", "controller", "fault_injector", "plant"]


def _venv() -> Path:
    env_venv = os.environ.get("PAR4_VENV")
    if env_venv:
        return Path(env_venv).resolve()
    repo_venv = REPO / ".venv"
    if (repo_venv / "bin" / "colcon").exists():
        return repo_venv
    return Path(sys.prefix)


def _executables() -> list[str]:
    """par4_msgs_py.wiring.EXECUTABLES when that module has it, else the literal list."""
    if not (REPO / "par4_msgs_py" / "wiring.py").exists():
        return list(DEFAULT_EXECUTABLES)
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    wiring = importlib.import_module("par4_msgs_py.wiring")
    exes = getattr(wiring, "EXECUTABLES", None)
    return list(exes) if exes else list(DEFAULT_EXECUTABLES)


def _build_env(venv: Path, tmp_path: Path) -> dict[str, str]:
    env = dict(os.environ)
    for var in ("COLCON_PREFIX_PATH", "PYTHONPATH", "PYTHONHOME"):
        env.pop(var, None)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '/usr/bin:/bin')}"
    env["VIRTUAL_ENV"] = str(venv)
    env["AMENT_PREFIX_PATH"] = str(venv)
    env["CMAKE_PREFIX_PATH"] = str(venv)
    env["COLCON_HOME"] = str(tmp_path / "colcon_home")  # no user defaults.yaml
    return env


def _log_tail(log_base: Path, lines: int = 60) -> str:
    # Per-package logs exist only with colcon-output installed; logger_all.log always does.
    parts = []
    latest = log_base / "latest_build"
    for log in sorted(latest.glob("*/stdout_stderr.log")) + [latest / "logger_all.log"]:
        if log.is_file():
            text = log.read_text(errors="replace").splitlines()[-lines:]
            parts.append(f"--- {log} (last {lines} lines) ---\n" + "\n".join(text))
    return "\n".join(parts) or f"(no colcon logs under {log_base})"


def test_colcon_builds_both_packages(tmp_path: Path) -> None:
    venv = _venv()
    colcon = venv / "bin" / "colcon"
    assert colcon.exists(), f"colcon not found in the venv: {colcon}"
    assert (REPO / "package.xml").exists(), "the root package par4 has no package.xml"
    env = _build_env(venv, tmp_path)

    # The wheels' exported CMake configs must point at this venv's Python/NumPy headers before
    # any CMake build against them can succeed; the script does that (and returns at once when
    # par4_msgs is already up to date in the venv).
    prep = subprocess.run(
        ["bash", str(REPO / "tools" / "build_interfaces.sh"), str(venv)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert prep.returncode == 0, f"tools/build_interfaces.sh failed:\n{prep.stdout}\n{prep.stderr}"

    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    (ws / "src" / "par4").symlink_to(REPO, target_is_directory=True)
    log_base, build_base, install = tmp_path / "log", tmp_path / "build", tmp_path / "install"

    cmd = [
        str(colcon),
        "--log-base",
        str(log_base),
        "build",
        "--base-paths",
        "src/par4",
        "src/par4/interfaces",
        "--build-base",
        str(build_base),
        "--install-base",
        str(install),
    ]
    # console_direct stays on: its output (CMake's and setup.py's) is captured here, so the test
    # is quiet, and it is the only copy of a failing package's error, since without colcon-output
    # colcon writes no per-package log files.
    proc = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, (
        f"colcon build failed ({proc.returncode}):\n{proc.stdout[-6000:]}\n{proc.stderr[-3000:]}\n"
        + _log_tail(log_base, lines=20)
    )
    for pkg in ("par4_msgs", "par4"):
        assert f"Finished <<< {pkg}" in proc.stdout, f"colcon did not build {pkg}:\n{proc.stdout}"

    # Default (isolated) layout: one prefix per package.
    par4_prefix, msgs_prefix = install / "par4", install / "par4_msgs"
    missing = [e for e in _executables() if not (par4_prefix / "lib" / "par4" / e).is_file()]
    assert not missing, f"executables missing from {par4_prefix / 'lib/par4'}: {missing}"
    # Package data the nodes read by path (the Fast DDS profile) is installed beside the code.
    for profile in ("fastdds_profile.xml", "fastdds_localhost.xml", "fastdds_shm.xml"):
        assert list(par4_prefix.rglob(f"par4_msgs_py/{profile}")), f"{profile} not installed"
    index = Path("share/ament_index/resource_index/packages")
    assert (par4_prefix / index / "par4").is_file()
    assert (msgs_prefix / index / "par4_msgs").is_file()
    # The README's `source install/setup.bash` (colcon-bash; setup.sh alone was there before).
    sourced = subprocess.run(["bash", "-c", f"source {install / 'setup.bash'} && echo $AMENT_PREFIX_PATH"],
                             env=env, capture_output=True, text=True, timeout=60)
    assert sourced.returncode == 0 and str(par4_prefix) in sourced.stdout, sourced.stderr

    site = msgs_prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    assert (site / "par4_msgs" / "srv" / "_solve_ik.py").is_file(), f"no generated par4_msgs in {site}"
    assert list((site / "par4_msgs").glob("par4_msgs_s__rosidl_typesupport_c*.so"))

    # The install tree's par4_msgs (not the venv's copy) imports and round-trips a request.
    run_env = dict(env)
    run_env["PYTHONPATH"] = str(site)
    # What the wheels' ros_wheels_bootstrapper would set, but in a fixed order: install tree first.
    venv_site = venv / site.relative_to(msgs_prefix)
    lib_path = [msgs_prefix / "lib", venv / "lib", *sorted(venv_site.glob("ros_*.libs"))]
    run_env["LD_LIBRARY_PATH"] = os.pathsep.join(map(str, lib_path))
    run_env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
    check = (
        "import par4_msgs; from par4_msgs.srv import SolveIK\n"
        "from rclpy.serialization import serialize_message, deserialize_message\n"
        "r = SolveIK.Request(); r.poses.joint_names = ['x', 'y', 'z', 'theta']\n"
        "assert deserialize_message(serialize_message(r), SolveIK.Request) == r\n"
        "print(par4_msgs.__file__)\n"
    )
    out = subprocess.run(
        [str(venv / "bin" / "python"), "-c", check],
        cwd=tmp_path,
        env=run_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith(str(site)), out.stdout
