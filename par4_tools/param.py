"""`par4 param list|get|set NODE [NAME [VALUE]]`: what `ros2 param` does, over the same standard
parameter services (rcl_interfaces/srv/ListParameters, GetParameters, SetParameters)."""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
import yaml
from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python

WAIT = 5.0  # s for discovery of the node's services


def _call(node, srv_type, name: str, request):
    client = node.create_client(srv_type, name)
    deadline = time.monotonic() + WAIT
    while not client.service_is_ready():
        if time.monotonic() > deadline:
            raise TimeoutError(f"no service {name}: is the node running (same ROS_DOMAIN_ID)?")
        rclpy.spin_once(node, timeout_sec=0.05)
    future = client.call_async(request)
    while not future.done():  # spin_once loop: spin_until_future_complete costs ~10 ms here
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() > deadline + WAIT:
            raise TimeoutError(f"{name} did not answer")
    return future.result()


def parse_value(text: str):
    """A value as `ros2 param set` reads it: YAML (1.5, [1.0, 2.0], true, text)."""
    value = yaml.safe_load(text)
    return text if value is None else value


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 param", description=__doc__.splitlines()[0])
    parser.add_argument("verb", choices=("list", "get", "set"))
    parser.add_argument("node", help="node name, e.g. controller or /controller")
    parser.add_argument("name", nargs="?")
    parser.add_argument("value", nargs="?")
    args = parser.parse_args(argv)
    target = args.node if args.node.startswith("/") else "/" + args.node
    if args.verb in ("get", "set") and not args.name:
        parser.error(f"{args.verb} needs a parameter name")
    if args.verb == "set" and args.value is None:
        parser.error("set needs a value")
    rclpy.init(args=None)
    node = rclpy.create_node("par4_param_client")
    try:
        if args.verb == "list":
            res = _call(node, ListParameters, f"{target}/list_parameters", ListParameters.Request())
            for name in sorted(res.result.names):
                print(name)
            return 0
        if args.verb == "get":
            res = _call(node, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=[args.name]))
            if not res.values or res.values[0].type == 0:
                print(f"parameter {args.name!r} is not set on {target}", file=sys.stderr)
                return 1
            print(parameter_value_to_python(res.values[0]))
            return 0
        param = Parameter(args.name, value=parse_value(args.value))
        request = SetParameters.Request(parameters=[param.to_parameter_msg()])
        res = _call(node, SetParameters, f"{target}/set_parameters", request)
        result = res.results[0]
        if result.successful:
            print("Set parameter successful")
            return 0
        print(f"Setting parameter failed: {result.reason}", file=sys.stderr)
        return 1
    except TimeoutError as exc:
        print(exc, file=sys.stderr)
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
