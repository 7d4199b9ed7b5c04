"""Test-wide ROS environment: a private DDS domain per test run, discovery on this host only,
so parallel runs (and other sessions on the machine) never hear each other."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _private_domain() -> int:
    # 1..101 are valid for Fast DDS on one host with the default port mapping; spread by pid.
    return 1 + (os.getpid() % 100)


os.environ.setdefault("ROS_DOMAIN_ID", str(_private_domain()))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "1")


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for child processes: the same private domain, the repo on PYTHONPATH."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    return env
