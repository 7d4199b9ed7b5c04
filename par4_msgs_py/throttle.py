"""Throttled logging that costs nothing when it does not log: for a control loop's thread.

rclpy's `logger.warning(msg, throttle_duration_sec=1.0)` finds its caller with `inspect` on every
call, logged or not: 0.35 ms warm on this machine, 20 ms the first time from a call site (it reads
the source). A node's message is also built before the call, and some of ours ask the ROS graph
for its text (who publishes). So a loop that logs a throttled warning on every tick pays for it on
every tick: while it waited for its plan, every period of a real-time controller did. Here the
throttle is decided first, by a dict lookup and a clock read, and only a message that goes out is
built and handed to rclpy.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable


class LogThrottle:
    def __init__(self, period: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.period, self.clock = period, clock
        self._last: dict[Hashable, float] = {}

    def due(self, key: Hashable) -> bool:
        """True at most once per `period` per key (the first call is due): log only then."""
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            return False
        self._last[key] = now
        return True
