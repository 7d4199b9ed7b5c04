"""`par4 enable [on|off] [--namespace NS]`: servo enable or emergency stop at the drive bridge.

Calls /par4/enable (std_srvs/SetBool; in the cell /NS: /NS/par4/enable), as `ros2 service call
/par4/enable std_srvs/srv/SetBool "{data: false}"` would. `off` turns torque off and engages the
brakes at once, latched; `on`
re-enables if the bridge sees a fresh command stream from one source (asked again a few times,
as an operator would, while it says there was no command in the last period). Exit 0 when the
bridge did it, 1 when it refused (its reason is printed), 2 when there is no bridge.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rclpy.node import Node
from std_srvs.srv import SetBool

from par4_msgs_py.wiring import SERVICES, cell_namespace, service_name

WAIT = 10.0  # s for discovery of the service and for each answer


def request(node: Node, on: bool, tries: int = 20, wait: float = WAIT) -> tuple[bool | None, str]:
    """(True/False = the bridge's answer, None = no bridge), and its message."""
    client = node.create_client(SetBool, SERVICES["enable"].relative)
    try:
        if not client.wait_for_service(timeout_sec=wait):
            name = node.resolve_service_name(client.srv_name)
            return None, f"no {name} service (is the plant running, same ROS_DOMAIN_ID, same --namespace?)"
        res = None
        for _ in range(max(1, tries)):
            future = client.call_async(SetBool.Request(data=on))
            rclpy.spin_until_future_complete(node, future, timeout_sec=wait)
            res = future.result()
            if res is None:
                return None, "no answer"
            if res.success or "last period" not in res.message:
                break
            time.sleep(0.1)
        return bool(res.success), res.message
    finally:
        node.destroy_client(client)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="par4 enable", description=__doc__.splitlines()[0])
    parser.add_argument("state", nargs="?", choices=("on", "off"), default="on")
    parser.add_argument("--namespace", default="", metavar="NS", help="the cell's namespace (default: the root cell)")
    args = parser.parse_args(argv)
    try:
        cell = cell_namespace(args.namespace)
    except ValueError as exc:
        parser.error(str(exc))
    rclpy.init()
    node = rclpy.create_node("par4_enable", namespace=cell)  # the service name resolves in the cell
    try:
        ok, message = request(node, args.state == "on")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"{service_name('enable', cell)} {args.state}: {message}", file=sys.stdout if ok else sys.stderr)
    return 0 if ok else (2 if ok is None else 1)
