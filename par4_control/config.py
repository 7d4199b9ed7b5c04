"""Read `config/` YAML the way ROS 2 does, without ROS.

A parameter file maps node names (or the `/**` wildcard) to `ros__parameters`; nested mappings
become dotted names (`geometry.l1`). The offline core uses the same file and merge order as the
nodes, so there is one source of truth for every number.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from par4_msgs_py.errors import ConfigError

__all__ = ["CONFIG_DIR", "DEFAULT_PARAMS_FILE", "WILDCARD", "ConfigError", "find_params_file", "flatten",
           "load_node_params", "params_paths", "ParamsFiles", "read_yaml", "subtree", "drive_resolution",
           "sample_time"]

CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_PARAMS_FILE = CONFIG_DIR / "par4.yaml"
WILDCARD = "/**"


# libyaml's parser where the wheel has it (10x the pure-Python one: 1.8 against 19 ms for par4.yaml);
# the constructor and resolver are the same SafeLoader's, so the values are the same.
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_READ: dict[Path, tuple[str, Any]] = {}


def read_yaml(path: str | Path) -> Any:
    """A YAML file's document (safe types only), parsed once per process while its text is the same:
    every node of a composed process, and each of a node's own checks, reads par4.yaml and the
    schema, which cost 0.1 s a node to parse. Judged by the text, not the mtime (whose clock ticks
    in milliseconds). The caller gets its own copy to change. Raises OSError and yaml.YAMLError as
    reading and parsing do."""
    path = Path(path)
    text = path.read_text()
    key = path.resolve()
    hit = _READ.get(key)
    if hit is None or hit[0] != text:
        hit = (text, yaml.load(text, Loader=_LOADER))  # noqa: S506 - a safe loader
        _READ[key] = hit
    return copy.deepcopy(hit[1])


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> {"a.b": value}, as rcl's YAML parser names nested parameters."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def find_params_file() -> Path:
    """The installed share/par4/config/par4.yaml, or the source tree's when run from a checkout."""
    if DEFAULT_PARAMS_FILE.exists():
        return DEFAULT_PARAMS_FILE
    try:  # installed by colcon: <prefix>/share/par4/config/par4.yaml
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("par4")) / "config" / "par4.yaml"
    except Exception as exc:  # pragma: no cover - only without a checkout or an install
        raise ConfigError("cannot find config/par4.yaml") from exc


ParamsFiles = str | Path | Sequence[str | Path] | None  # one file, or several merged in order


def params_paths(path: ParamsFiles) -> list[Path]:
    """The files behind a ParamsFiles value: [the default file] for None."""
    if path is None or path == "":
        return [find_params_file()]
    if isinstance(path, str | Path):
        return [Path(path)]
    return [Path(p) for p in path] or [find_params_file()]


def load_node_params(node_name: str, path: ParamsFiles = None) -> dict[str, Any]:
    """Flat parameters of `node_name`: the `/**` section overlaid by the node's own section.

    Several files (`--params-file a --params-file b`) merge as rcl merges them: per section, a
    later file's value wins; then the node's own section over the `/**` one (so an overlay file with
    only a `plant:` section changes just the plant, whatever the base file's `/**` says)."""
    docs = []
    for p in params_paths(path):
        try:
            docs.append((p, read_yaml(p) or {}))
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"{p}: {exc}") from exc
    params: dict[str, Any] = {}
    for section in (WILDCARD, node_name, "/" + node_name):
        for p, doc in docs:
            body = doc.get(section)
            if body is None:
                continue
            if not isinstance(body, dict) or "ros__parameters" not in body:
                raise ConfigError(f"{p}: section {section!r} has no ros__parameters mapping")
            params.update(flatten(body["ros__parameters"]))
    return params


def subtree(params: dict[str, Any], prefix: str) -> dict[str, Any]:
    """The parameters below `prefix.` with the prefix stripped."""
    cut = prefix + "."
    return {k[len(cut):]: v for k, v in params.items() if k.startswith(cut)}


def drive_resolution(params_file: ParamsFiles = None) -> float:
    """N·m per DAC code of the drives (the plant section of the parameter file): what a reported
    effort can differ from the command it applied. Read from the file, not a copy of the number."""
    d = load_node_params("plant", params_file)
    try:
        return 2.0 * float(d["drive.command_full_scale"]) / 2 ** int(d["drive.command_bits"]) * \
            float(d["drive.torque_per_volt"])
    except KeyError as exc:
        raise ConfigError(f"plant drive parameter missing: {exc}") from exc


def sample_time(params_file: ParamsFiles = None) -> float:
    """The control period (s): the shared (`/**`) sample_time every node reads, stated once."""
    try:
        return float(load_node_params(WILDCARD, params_file)["sample_time"])
    except KeyError as exc:
        raise ConfigError("sample_time missing from the /** section") from exc
