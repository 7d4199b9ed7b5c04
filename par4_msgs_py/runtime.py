"""What every par4 node shares: its main() shape, parameters declared from config/, topic endpoints.

Parameters are declared with their defaults from config/par4.yaml (the `/**` section and the
node's own), so the YAML is the single source of truth for values and `--params-file` / `-p`
override it as in any ROS 2 node; what each parameter is (type, unit, range, read-only or live)
comes from config/parameter_schema.yaml (par4_control.param_schema).
"""

from __future__ import annotations

import array
import gc
import math
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from par4_control import param_schema
from par4_control.config import ConfigError, load_node_params

from .convert import msg_class, qos_profile
from .wiring import TOPICS, QoS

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


def publisher(node: Node, key: str):
    t = TOPICS[key]
    return node.create_publisher(msg_class(t), t.relative, qos_profile(t.qos))


def subscription(node: Node, key: str, callback: Callable, raw: bool = False, qos: QoS | None = None):
    """A reader of wiring topic `key`, with the topic's QoS or another of the wiring's (qos)."""
    t = TOPICS[key]
    return node.create_subscription(msg_class(t), t.relative, callback, qos_profile(qos or t.qos), raw=raw)


def realtime_scheduling(priority: int) -> str:
    """Put every thread of this process (the executor's and the middleware's) on SCHED_FIFO at
    `priority`, so a 200 Hz loop is not starved by ordinary work on a small machine; fall back to
    a raised nice value, then to nothing. Returns what is in force, for /diagnostics and the log.
    The kernel's RT throttling (sched_rt_runtime_us) keeps a runaway from locking the machine."""
    if priority <= 0:
        return "default (realtime_priority 0)"
    tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(min(priority, 99)))
        return f"SCHED_FIFO {min(priority, 99)}"
    except (OSError, AttributeError) as exc:
        try:
            os.setpriority(os.PRIO_PROCESS, 0, -10)
            return f"nice -10 (SCHED_FIFO refused: {exc})"
        except OSError as exc2:
            return f"default (SCHED_FIFO refused: {exc}; nice refused: {exc2})"


def make_executor(message_info: bool = False):
    """rclpy's EventsExecutor (rclpy.experimental in Jazzy's 7.1): it reacts to a message without
    rebuilding a wait set per callback, which halves the lockstep round trip here (1.07 -> 0.45 ms
    p50 state -> command). PAR4_EXECUTOR=single selects the classic SingleThreadedExecutor.

    A node that judges its inputs by their message info (publication sequence numbers: see
    par4_msgs_py.sources) gets the classic executor: rclpy 7.1's EventsExecutor fails on
    subscription callbacks that take the message info ("SystemError: null argument to internal
    routine"), and a guard that ran beside the loop instead of on the sample itself would let the
    first message of a second source through."""
    if message_info or os.environ.get("PAR4_EXECUTOR", "events") == "single":
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


@contextmanager
def stop_on_signals() -> Iterator[list[int]]:
    """SIGINT/SIGTERM append to the yielded list instead of interrupting: loops check it between
    callbacks (rclpy's own handlers would shut the context down mid-callback). Restored on exit.
    Use with rclpy.init(..., signal_handler_options=SignalHandlerOptions.NO).

    Once a stop is asked for, a further SIGINT is ignored to the end of the process: a terminal's
    Ctrl-C reaches every node and `ros2 launch` forwards its own SIGINT on top, which must not kill
    a node on its way out (exit -2). SIGTERM then ends the process at once, even inside native
    code: that is launch's escalation for a node that did not stop in time."""
    stop: list[int] = []

    def on_signal(signum, frame) -> None:
        stop.append(signum)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        if not stop:  # stopping on a signal: leave the late-SIGINT guard in force
            for sig, handler in previous.items():
                signal.signal(sig, handler)


def run_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Jazzy demo shape: init, spin, Ctrl-C / external shutdown, destroy, try_shutdown.

    SIGINT and SIGTERM end the spin between callbacks, never inside one, so a node's last tick
    is published whole (rclpy's own handler would shut the context down mid-callback). The node
    may set `exit_code` (int) and call `rclpy.try_shutdown()` to stop with that status.
    """
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    with stop_on_signals() as stop:
        return _spin(factory, stop)


def _spin(factory: Callable[[], Node], stop: list[int]) -> int:
    node = None
    code = 0
    why = "shutdown"
    try:
        node = factory()
        # Start-up objects never die: move them out of the collector's view, and collect young
        # objects less often, so a 200 Hz loop is not paused by full collections of them.
        gc.freeze()
        gc.set_threshold(50_000, 20, 100)
        executor = make_executor(bool(getattr(node, "MESSAGE_INFO", False)))
        executor.add_node(node)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        if stop:
            why = f"signal {signal.Signals(stop[0]).name}"
    except (KeyboardInterrupt, ExternalShutdownException):
        why = "interrupted"
    except ConfigError as exc:
        print(f"[par4] configuration refused: {exc}", file=sys.stderr)
        code = 2
    except BaseException as exc:
        why = f"exception {exc!r}"
        raise
    finally:
        if node is not None:
            if hasattr(node, "safe_stop"):  # an actuator node: torque off before anything else
                node.safe_stop(why)
            code = code or int(getattr(node, "exit_code", 0) or 0)
            node.destroy_node()
        rclpy.try_shutdown()
    return code
