"""Parameters through the raw rcl_interfaces services, the way a hostile client calls them: every value
outside its schema spec is refused with a reason and the old value stays; descriptors carry the
schema's description, unit and range. Plus, in-process, the schema check runs before a node's own
callback, so a node never acts on a value that is then refused."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from nodeproc import start_node, stop_node
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python

REPO = Path(__file__).resolve().parent.parent
WAIT = 30.0  # s: generous bound for start-up and discovery, never a timing assertion


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _start(module: str, *params: str) -> subprocess.Popen:
    return start_node(module, _env(), *params)


class Client:
    """The standard parameter services of one node, called directly."""

    def __init__(self, node, target: str) -> None:
        self.node = node
        self.clients = {srv: node.create_client(srv, f"/{target}/{name}") for srv, name in (
            (SetParameters, "set_parameters"), (GetParameters, "get_parameters"),
            (DescribeParameters, "describe_parameters"), (ListParameters, "list_parameters"))}

    def call(self, srv, request):
        client = self.clients[srv]
        deadline = time.monotonic() + WAIT
        while not client.service_is_ready():
            assert time.monotonic() < deadline, f"{client.srv_name} never appeared"
            rclpy.spin_once(self.node, timeout_sec=0.05)
        future = client.call_async(request)
        while not future.done():
            assert time.monotonic() < deadline + WAIT, f"{client.srv_name} did not answer"
            rclpy.spin_once(self.node, timeout_sec=0.05)
        return future.result()

    def set(self, name: str, value, type_: Parameter.Type | None = None):
        prm = Parameter(name, type_, value) if type_ is not None else Parameter(name, value=value)
        return self.call(SetParameters, SetParameters.Request(parameters=[prm.to_parameter_msg()])).results[0]

    def get(self, name: str):
        res = self.call(GetParameters, GetParameters.Request(names=[name]))
        return parameter_value_to_python(res.values[0])

    def describe(self, *names: str):
        res = self.call(DescribeParameters, DescribeParameters.Request(names=list(names)))
        return {d.name: d for d in res.descriptors}


@pytest.fixture(scope="module")
def graph():
    """The plant (lockstep, idle until a controller exists) and the controller (real time, zero torque
    without states): both answer parameter services as soon as they are up."""
    procs = [_start("par4_sim.nodes.plant_node"), _start("par4_control.nodes.controller_node")]
    rclpy.init()
    node = rclpy.create_node("param_hostile_client")
    try:
        yield Client(node, "plant"), Client(node, "controller")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in procs:
            stop_node(p)


def refused(result, *words: str) -> bool:
    return not result.successful and all(w in result.reason for w in words)


def test_plant_refuses_what_its_schema_does_not_allow_and_keeps_the_old_value(graph):
    plant, _ = graph
    old = plant.get("watchdog_periods")
    assert isinstance(old, int)
    for bad in (0, -5, 21, 1_000_000):  # out of range (rclpy's IntegerRange from the schema)
        r = plant.set("watchdog_periods", bad)
        assert refused(r, "watchdog_periods", "20"), (bad, r.reason)
    assert refused(plant.set("watchdog_periods", 1e6), "type")  # a double for an integer
    assert refused(plant.set("watchdog_periods", "two"), "type")
    assert refused(plant.set("watchdog_periods", math.nan), "type")
    assert plant.get("watchdog_periods") == old
    # Read-only: the start pose, the period, an array of the wrong length, NaN.
    pose = plant.get("initial_pose")
    assert refused(plant.set("initial_pose", [0.0, 0.0, -0.45, 0.0]), "read-only")
    assert refused(plant.set("initial_pose", [0.0, 0.0]), "read-only")
    assert refused(plant.set("sample_time", math.nan), "read-only")
    assert plant.get("initial_pose") == pose and plant.get("sample_time") == 0.005
    assert refused(plant.set("geometry.l1", 0.2), "read-only")
    # In range: accepted and echoed.
    assert plant.set("watchdog_periods", 3).successful
    assert plant.get("watchdog_periods") == 3


def test_controller_refuses_with_parameter_value_range_and_unit(graph):
    _, ctrl = graph
    limit = ctrl.get("torque_limit")
    r = ctrl.set("torque_limit", [200.0, 95.0, 95.0, 95.0])  # gain_check alone accepted this
    assert refused(r, "torque_limit", "200.0", "(0, 95]", "N·m"), r.reason
    r = ctrl.set("torque_limit", [0.0, 95.0, 95.0, 95.0])
    assert refused(r, "torque_limit", "(0, 95]", "N·m") and "positive definite" not in r.reason, r.reason
    assert ctrl.get("torque_limit") == limit
    r = ctrl.set("kp", [600.0, 600.0, 600.0])  # wrong length
    assert refused(r, "kp", "has 3 values", "4 values", "N·m/rad"), r.reason
    r = ctrl.set("m_bar", [math.nan, 0.007, 0.007, 0.007])  # NaN in an array (no rclpy range for arrays)
    assert refused(r, "m_bar", "nan", "not finite", "kg·m²"), r.reason
    r = ctrl.set("kd", [5, 5, 5, 5])  # an integer array for a double array
    assert refused(r, "type"), r.reason
    r = ctrl.set("state_timeout", math.nan)  # NaN scalar: rclpy's FloatingPointRange from the schema
    assert refused(r, "state_timeout", "nan"), r.reason
    r = ctrl.set("delay_steps", 60)  # the stall of issue 8: bounded now
    assert refused(r, "delay_steps", "10"), r.reason
    r = ctrl.set("controller_type", "lqr")
    assert refused(r, "controller_type", "'lqr'", "pd, spd, spd_tde"), r.reason
    assert refused(ctrl.set("sample_time", 0.001), "read-only")
    assert ctrl.get("delay_steps") == 1 and ctrl.get("controller_type") == "spd_tde"
    assert ctrl.get("m_bar") == [0.007125] * 4
    assert ctrl.set("torque_limit", [50.0, 50.0, 50.0, 50.0]).successful  # in range: the gain check decides
    assert ctrl.get("torque_limit") == [50.0] * 4


def test_controller_describes_its_parameters_from_the_schema(graph):
    _, ctrl = graph
    d = ctrl.describe("delay_steps", "state_timeout", "torque_limit", "controller_type", "sample_time",
                      "geometry.l1")
    assert [(r.from_value, r.to_value) for r in d["delay_steps"].integer_range] == [(1, 10)]
    assert "[periods]" in d["delay_steps"].description
    fp = d["state_timeout"].floating_point_range
    assert len(fp) == 1 and fp[0].from_value == 0.0 and math.isinf(fp[0].to_value)
    assert "[s]" in d["state_timeout"].description and not d["state_timeout"].read_only
    tl = d["torque_limit"]
    assert "4 values" in tl.additional_constraints and "(0, 95] N·m" in tl.additional_constraints
    assert "peak" in tl.description and "95 N·m" in tl.description
    assert "pd, spd, spd_tde" in d["controller_type"].additional_constraints
    assert d["sample_time"].read_only and d["geometry.l1"].read_only
    assert "[m]" in d["geometry.l1"].description


def test_an_override_outside_its_spec_is_refused_at_start(ros_env):
    proc = subprocess.run([sys.executable, "-m", "par4_sim.nodes.plant_node", "--ros-args",
                           "-p", "watchdog_periods:=50"], env=ros_env, capture_output=True, text=True,
                          timeout=WAIT * 2)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "configuration refused" in proc.stderr and "watchdog_periods" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "par4_control.nodes.controller_node", "--ros-args",
                           "-p", "torque_limit:=[200.0, 95.0, 95.0, 95.0]"], env=ros_env, capture_output=True,
                          text=True, timeout=WAIT * 2)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "torque_limit" in proc.stderr and "(0, 95]" in proc.stderr


def test_schema_check_runs_before_the_nodes_own_callback():
    """rclpy calls the newest on-set callback first; a node callback registered after
    declare_from_config must still never see a value the schema refuses."""
    from rcl_interfaces.msg import SetParametersResult

    from par4_control.nodes.parameters import declare_from_config

    ctx = rclpy.Context()  # the module's client holds the default context
    rclpy.init(context=ctx)
    node = rclpy.create_node("controller", context=ctx)
    try:
        declare_from_config(node, "controller")
        seen: list[tuple[str, object]] = []

        def own(params):
            seen.extend((p.name, p.value) for p in params)
            return SetParametersResult(successful=True)

        node.add_on_set_parameters_callback(own)
        results = node.set_parameters([Parameter("torque_limit", value=[500.0, 95.0, 95.0, 95.0])])
        assert not results[0].successful and "(0, 95]" in results[0].reason
        assert seen == []
        assert list(node.get_parameter("torque_limit").value) == [95.0] * 4
        assert node.set_parameters([Parameter("torque_limit", value=[90.0] * 4)])[0].successful
        assert seen == [("torque_limit", [90.0] * 4)]
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_dump_then_load_restores_a_node_without_a_failure(graph):
    """Issue 11 item 4: `ros2 param dump` -> `ros2 param load` sets every parameter, read-only ones
    included; setting one to the value it has is a no-op, a different value is still refused."""
    for client in graph:
        names = client.call(ListParameters, ListParameters.Request()).result.names
        values = client.call(GetParameters, GetParameters.Request(names=names)).values
        dump = [Parameter(n, value=parameter_value_to_python(v)) for n, v in zip(names, values, strict=True)]
        request = SetParameters.Request(parameters=[p.to_parameter_msg() for p in dump])
        results = client.call(SetParameters, request).results
        failed = [(n, r.reason) for n, r in zip(names, results, strict=True) if not r.successful]
        assert failed == [] and len(results) == len(names) > 40
    plant, ctrl = graph
    assert plant.set("geometry.l1", plant.get("geometry.l1")).successful
    assert refused(plant.set("geometry.l1", plant.get("geometry.l1") + 0.01), "read-only")
    assert refused(ctrl.set("sample_time", 0.005 * 2), "read-only")
