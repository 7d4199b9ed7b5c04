"""Only a lockstep plant advertises /clock: in real time nothing would ever tick on it, and a node
started with use_sim_time would wait on it forever."""

from __future__ import annotations

import pytest
from nodeproc import stop_node
from test_plant_node import Probe, start_plant

from par4_msgs_py.wiring import TOPICS


@pytest.mark.parametrize("mode,clock_publishers", [("realtime", 0), ("lockstep", 1)])
def test_clock_is_advertised_only_in_lockstep(ros_env, mode, clock_publishers):
    probe = Probe()
    proc = start_plant(ros_env, f"clock_mode:={mode}")
    try:
        node = probe.node
        assert probe.spin_until(lambda: node.count_publishers(TOPICS["diagnostics"].name) >= 1), "plant not up"
        # Discovery is per endpoint: give the clock's a moment after the diagnostics one.
        probe.spin_until(lambda: node.count_publishers(TOPICS["clock"].name) >= 1, limit=3.0)
        assert node.count_publishers(TOPICS["clock"].name) == clock_publishers
    finally:
        stop_node(proc)
        probe.close()
