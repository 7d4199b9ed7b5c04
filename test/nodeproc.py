"""Start one par4 node as its own process with `-p` overrides, and stop it as Ctrl-C would.

No --params-file: the nodes' defaults are config/par4.yaml already, and rcl would let the file's
node section win over -p. Output goes to a pipe read at stop: keep such nodes short-lived and
quiet, or give them a file (a full pipe blocks a node's logging, and with it its loop)."""

from __future__ import annotations

import subprocess
import sys


def start_node(module: str, env: dict[str, str], *params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop_node(proc: subprocess.Popen, sig: int = 2) -> str:
    """SIGINT (default) or another signal, then its output; SIGKILL if it does not end in 15 s."""
    proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out
