"""Two "hosts" on this machine for the two-host tests and bench: network namespaces joined by a veth
pair (root only; nothing leaves the machine: the addresses exist only inside the namespaces).

The controller host is 10.213.0.1/24, the plant (drive) host 10.213.0.2/24, each with its loopback
up and a multicast route on the veth (what a LAN host's default route gives it). Processes started
in them see only that link, so DDS finds the other side by discovery over it alone:
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (multicast, a LAN's default) or, for networks without
multicast, LOCALHOST with ROS_STATIC_PEERS naming the other host. Fast DDS is limited to UDPv4 here:
two machines never share memory, and on one kernel its shared-memory transport could otherwise
carry what a cut link should stop.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

CONTROLLER, PLANT = "controller", "plant"
# Each host's share of the graph (`par4 launch --nodes`).
SIDES = {CONTROLLER: "controller,trajectory_generator,ik_service,fault_injector", PLANT: "plant,recorder"}
ADDRESSES = {CONTROLLER: "10.213.0.1", PLANT: "10.213.0.2"}
PREFIX = 24


class HostsError(RuntimeError):
    pass


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise HostsError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc


def unavailable() -> str | None:
    """Why two namespaced hosts cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "`ip netns` needs root"
    probe = f"par4probe{os.getpid()}"
    proc = _ip("netns", "add", probe, check=False)
    if proc.returncode != 0:
        return f"`ip netns add` is not permitted here: {proc.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """with Hosts() as h: h.popen(h.PLANT, [...]); h.link(False) cuts the link, h.link(True) restores it."""

    CONTROLLER, PLANT = CONTROLLER, PLANT

    def __init__(self, tag: str | None = None) -> None:
        tag = tag or str(os.getpid() % 10**6)
        self.ns = {CONTROLLER: f"par4c{tag}", PLANT: f"par4p{tag}"}
        self.dev = {CONTROLLER: f"p4c{tag}", PLANT: f"p4p{tag}"}  # <= 15 characters

    def up(self) -> Hosts:
        try:
            for host in (CONTROLLER, PLANT):
                _ip("netns", "add", self.ns[host])
            _ip("link", "add", self.dev[CONTROLLER], "type", "veth", "peer", "name", self.dev[PLANT])
            for host in (CONTROLLER, PLANT):
                ns, dev = self.ns[host], self.dev[host]
                _ip("link", "set", dev, "netns", ns)
                _ip("-n", ns, "addr", "add", f"{ADDRESSES[host]}/{PREFIX}", "dev", dev)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "link", "set", dev, "up")
                _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        except Exception:
            self.down()
            raise
        return self

    def down(self) -> None:
        for host in (CONTROLLER, PLANT):  # deleting a namespace deletes its end of the veth pair, and so both
            _ip("netns", "del", self.ns[host], check=False)

    def __enter__(self) -> Hosts:
        return self.up()

    def __exit__(self, *exc) -> None:
        self.down()

    def link(self, up: bool, host: str = CONTROLLER) -> None:
        """Cut (False) or restore (True) the link at `host`'s end, as a pulled cable would."""
        _ip("-n", self.ns[host], "link", "set", self.dev[host], "up" if up else "down")
        if up:  # the kernel drops the device's routes with it
            _ip("-n", self.ns[host], "route", "replace", "224.0.0.0/4", "dev", self.dev[host])

    def env(self, base: Mapping[str, str], host: str, discovery: str = "SUBNET") -> dict[str, str]:
        """`base` for a process on `host`: discovery "SUBNET" (multicast) or "static" (LOCALHOST
        range plus ROS_STATIC_PEERS = the other host)."""
        env = dict(base, FASTDDS_BUILTIN_TRANSPORTS="UDPv4", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        env.pop("ROS_STATIC_PEERS", None)
        if discovery == "SUBNET":
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        elif discovery == "static":
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
            env["ROS_STATIC_PEERS"] = ADDRESSES[PLANT if host == CONTROLLER else CONTROLLER]
        else:
            raise ValueError(f"discovery must be SUBNET or static, got {discovery!r}")
        return env

    def popen(self, host: str, cmd: Sequence[str], env: Mapping[str, str], **kwargs) -> subprocess.Popen:
        """`cmd` on `host` (ip netns exec execs it: the Popen is the command itself)."""
        return subprocess.Popen(["ip", "netns", "exec", self.ns[host], *cmd], env=dict(env), **kwargs)


def launch_cmd(mode: str, bag_dir: Path, logs: Path, host: str | None, duration: float,
               timeout: float = 300.0) -> list[str]:
    """`par4 launch` for `host`'s share of the graph (None: the whole graph, on one host); both
    hosts get the same arguments but --nodes, so every node's parameters are the whole graph's."""
    cmd = [sys.executable, "-m", "par4_tools.cli", "launch", "--mode", mode, "--duration", str(duration),
           "--bag", str(bag_dir), "--log-dir", str(logs), "--timeout", str(timeout)]
    return cmd + (["--nodes", SIDES[host]] if host else [])
