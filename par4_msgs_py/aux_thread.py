"""Work beside a node's control loop, on a thread of its own: parameter services and slow inputs.

A node whose callbacks are a hard-real-time loop (the controller) cannot let a parameter change's
validation or a large message's deserialisation run between two of its ticks. rclpy's
EventsExecutor is single-threaded, so such work lives on a hidden helper node (`_<name>_aux`, not
listed by `ros2 node list`) spun by its own executor on a daemon thread. The helper hosts the main
node's standard parameter services under the main node's name (`/<ns>/<name>/set_parameters`
...), so `ros2 param` works as for any node, and the main node is created with
`start_parameter_services=False`. Callbacks on the helper must not touch the loop's state except by
handing over whole values (an attribute assignment, or a lock) — see the controller.
"""

from __future__ import annotations

import os
import threading
import weakref

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter_service import ParameterService


class _ServiceHost:
    """What ParameterService asks of a node: the name to serve under and where to create services."""

    def __init__(self, host: Node, target: Node) -> None:
        self.get_name = target.get_name
        self.create_service = host.create_service


class AuxThread:
    def __init__(self, node: Node) -> None:
        self.node = Node(f"_{node.get_name()}_aux", namespace=node.get_namespace(), context=node.context,
                         start_parameter_services=False, parameter_overrides=[],
                         automatically_declare_parameters_from_overrides=False)
        host = _ServiceHost(self.node, node)
        self._params = ParameterService(host)  # type: ignore[arg-type]
        self._params._node_weak_ref = weakref.ref(node)  # answer with the main node's parameters
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{node.get_name()}_aux", daemon=True)
        self._stop = threading.Event()

    def start(self) -> None:
        self._thread.start()

    def _spin(self) -> None:
        # Slow work never competes with the loop at its priority, but when the loop runs on
        # SCHED_FIFO this thread stays real-time at the lowest priority: it shares the GIL with the
        # loop, and a holder that ordinary processes could preempt would stall the loop behind it
        # (priority inversion through the GIL: one false watchdog trip in 10,000 periods under load).
        try:
            if os.sched_getscheduler(0) == os.SCHED_FIFO:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (OSError, AttributeError):
            pass
        while not self._stop.is_set() and self.node.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception as exc:  # a failing slow callback must never take the loop down
                self.node.get_logger().error(f"auxiliary callback failed: {exc!r}")

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
