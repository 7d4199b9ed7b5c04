"""Node parameters declared from config/: defaults from par4.yaml, descriptors and checks from the schema.

Parameters are declared with their defaults from config/par4.yaml (the `/**` section and the
node's own), so the YAML is the single source of truth for values and `--params-file` / `-p`
override it as in any ROS 2 node; what each parameter is (type, unit, range, read-only or live)
comes from config/parameter_schema.yaml (par4_control.param_schema). Every par4 node (the
simulator's too) declares its parameters here: par4_control owns the parameter files.
"""

from __future__ import annotations

import array
import math
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from par4_control import param_schema
from par4_control.config import ConfigError, load_node_params

INT64 = (-(2**63), 2**63 - 1)


def declare_from_config(node: Node, config_name: str) -> dict[str, Any]:
    """Declare every parameter of `config_name` (defaults from par4.yaml, descriptors from the
    schema) behind the schema's on-set check; return the effective values.

    An override (`-p`, `--params-file`) that fails its spec is refused at start (ConfigError).
    Read-only and live come from the schema only: the shared `/**` facts are read-only there."""
    defaults = load_node_params(config_name)
    specs = param_schema.load().for_node(config_name)
    missing = sorted(set(defaults) - set(specs))
    if missing:
        raise ConfigError(f"{config_name}: no entry in config/parameter_schema.yaml for {', '.join(missing)}")
    add_schema_check(node, specs)
    accept_unchanged_read_only(node)
    for name, value in defaults.items():
        if not node.has_parameter(name):
            try:
                node.declare_parameter(name, value, descriptor(specs[name]))
            except ParameterException as exc:
                raise ConfigError(f"{config_name}: {exc}") from exc
    return current_params(node, defaults)


def descriptor(spec: param_schema.Spec) -> ParameterDescriptor:
    """What `ros2 param describe` shows: description with unit, read-only, the range of a scalar
    number (rclpy enforces it), and the whole spec in words (open ends, arrays, choices)."""
    d = ParameterDescriptor(name=spec.name, description=spec.summary(), read_only=spec.read_only,
                            additional_constraints=spec.constraints())
    r = spec.range
    if r is not None and spec.type == "double" and not (math.isinf(r.lo) and math.isinf(r.hi)):
        d.floating_point_range = [FloatingPointRange(from_value=r.lo, to_value=r.hi, step=0.0)]
    elif r is not None and spec.type == "integer":
        lo, hi = r.integer_ends()
        d.integer_range = [IntegerRange(from_value=INT64[0] if math.isinf(lo) else int(lo),
                                        to_value=INT64[1] if math.isinf(hi) else int(hi), step=1)]
    return d


def add_schema_check(node: Node, specs: dict[str, param_schema.Spec]) -> None:
    """Refuse any value failing its spec (type, length, finiteness, range, choice), old value kept.

    It must run before the node's own callbacks, which may act on what they accept (the
    controller takes new gains in its callback): rclpy runs the newest callback first, so every
    later registration puts this check back in front."""

    def check(params) -> SetParametersResult:
        for prm in params:
            spec = specs.get(prm.name)
            reason = spec.check(prm.value) if spec is not None else None
            if reason:
                node.get_logger().warning(f"parameter change refused: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    add = node.add_on_set_parameters_callback
    add(check)

    def add_behind_check(callback) -> None:
        add(callback)
        node.remove_on_set_parameters_callback(check)
        add(check)

    node.add_on_set_parameters_callback = add_behind_check


def accept_unchanged_read_only(node: Node) -> None:
    """Setting a read-only parameter to the value it has is a successful no-op, so the operator's
    `ros2 param dump` -> `ros2 param load` round trip restores a tuning without a failure per
    read-only parameter (rclpy refuses any set of one). A different value is still refused."""
    set_atomically = node.set_parameters_atomically  # what the SetParameters services call

    def unchanged(prm: Parameter) -> bool:
        if not node.has_parameter(prm.name) or not node.describe_parameter(prm.name).read_only:
            return False
        now = node.get_parameter(prm.name)
        if now.type_ != prm.type_:
            return False
        if isinstance(prm.value, list | tuple | array.array):
            return list(now.value) == list(prm.value)
        return now.value == prm.value

    def set_parameters_atomically(parameter_list: list[Parameter]) -> SetParametersResult:
        rest = [prm for prm in parameter_list if not unchanged(prm)]
        return set_atomically(rest) if rest else SetParametersResult(successful=True)

    node.set_parameters_atomically = set_parameters_atomically


def current_params(node: Node, names: Iterable[str]) -> dict[str, Any]:
    out = {}
    for name in names:
        value = node.get_parameter(name).value
        out[name] = list(value) if isinstance(value, list | tuple) or hasattr(value, "tolist") else value
    return out
