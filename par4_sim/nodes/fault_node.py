"""fault_injector: imposes a scenario's faults by publishing the fault state the plant applies.

Each state carries the time from which it is in force ("stamp"); the injector publishes the whole
schedule as soon as the reference trajectory's start is known (event times count from it), again
when each state takes effect, and periodically, so a bag always holds the truth and the plant can
apply every change at exactly its tick, whatever the processes' timing.
"""

from __future__ import annotations

import time

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.time import Time

from par4_control.nodes.parameters import declare_from_config
from par4_msgs_py.convert import pack
from par4_msgs_py.runtime import end_process, publisher, run_node, subscription
from par4_msgs_py.wiring import FAULT_LAYOUT
from par4_sim import scenario as scen
from par4_sim.faults import FaultState
from par4_sim.scenario import Scenario

HAND_OVER = 2.0  # s at most, at the end, for the schedule's readers to have it (under launch's 5 s before SIGTERM)


class FaultInjector(Node):
    def __init__(self) -> None:
        super().__init__("fault_injector")
        params = declare_from_config(self, "fault_injector")
        path = str(params["scenario"])
        self.scenario = scen.load(path) if path else Scenario()  # ScenarioError -> refused at start
        self.pub = publisher(self, "fault_state")
        subscription(self, "reference", self.on_reference)
        self.t0: float | None = None
        self.current = 0.0  # stamp of the state in force
        self.readers_seen = 0  # most schedule readers matched at once (destroy_node: who had it)
        self.publish_state(0.0, self.scenario.initial)
        self.create_timer(float(params["publish_period"]), self.on_timer)
        self.get_logger().info(
            f"scenario {self.scenario.name!r}: {self.scenario.description} ({len(self.scenario.events)} events)"
        )

    def publish_state(self, stamp: float, state: FaultState) -> None:
        self.pub.publish(pack(FAULT_LAYOUT, state.to_array(stamp)))
        self.readers_seen = max(self.readers_seen, self.pub.get_subscription_count())

    def on_reference(self, msg) -> None:
        t0 = Time.from_msg(msg.header.stamp).nanoseconds * 1e-9
        if self.t0 == t0:
            return
        self.t0 = t0
        changes = self.scenario.change_times()
        for t, (stamp, state) in zip(changes, self.scenario.schedule(t0)[1:], strict=True):  # ahead of time
            self.publish_state(stamp, state)
            self.get_logger().info(f"scheduled at t = {stamp:.3f} s: {self.describe(t)}")

    def describe(self, t: float) -> str:
        return ", ".join(f"{e.field} = {e.value:g}" for e in self.scenario.events if e.time == t)

    def on_timer(self) -> None:
        """Re-publish the state in force (and announce a change when its time has come)."""
        if self.t0 is None:
            self.publish_state(0.0, self.scenario.initial)
            return
        since, state = self.scenario.in_force(self.get_clock().now().nanoseconds * 1e-9 - self.t0)
        stamp = 0.0 if since is None else self.t0 + since
        if stamp != self.current:
            self.get_logger().info(f"in force since t = {stamp:.3f} s: {self.describe(since)}")
            self.current = stamp
        self.publish_state(stamp, state)

    def destroy_node(self) -> None:
        """Before leaving, let every reader the graph expects (the plant, a recorder) have the
        schedule: once this node is gone, so is its transient-local copy, and a reader that found
        it late (seconds, on a loaded machine) would never get it. Bounded: never hangs a stop. Once
        as many readers as expected were matched, they have had it (reliable, acknowledged below):
        one that left since (the plant, stopped first) is not waited for."""
        want, deadline = int(self.get_parameter("wait_for_subscribers").value), time.monotonic() + HAND_OVER
        while max(self.readers_seen, self.pub.get_subscription_count()) < want and time.monotonic() < deadline:
            self.readers_seen = max(self.readers_seen, self.pub.get_subscription_count())
            time.sleep(0.05)
        if not self.pub.wait_for_all_acked(Duration(seconds=max(0.1, deadline - time.monotonic()))):
            self.get_logger().warning("not every reader acknowledged the fault schedule")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(FaultInjector, args)  # a ScenarioError is a ConfigError: refused, status 2


if __name__ == "__main__":
    end_process(main())
