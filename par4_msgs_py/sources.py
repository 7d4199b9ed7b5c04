"""One source per input, judged by who actually sends (no rclpy: plain logic, tested offline).

rclpy 7.1's message info carries `publication_sequence_number`, counted per publisher, but no
publisher GID. A single publisher's numbers only ever increase (reliable DDS delivers in order per
writer; a depth-1 reader may skip some). Two publishers that both send interleave two counters, and
an interleaving of two increasing counters is never increasing for long: within two messages of
the intruder either a number repeats or goes back. So each message is assigned to the stream whose
last number is the largest one below it; a message that starts a new stream while another stream
is still sending, or that returns to a stream other than the last one, is evidence of a second
source. Evidence refuses the input for `hold` seconds (every message, from whichever stream: the
receiver cannot know which one is genuine).

A restarted publisher starts a new stream after the old one fell silent (longer than `grace`),
which is not evidence by the numbers alone: a restarted controller is obeyed again without a
conflict. But the same picture arises when the *reader* was silent (its process stalled) and a
spoofer that sends right after every genuine sample is all a depth-1 reader holds when it wakes:
the genuine counter is then never heard again. So a node passes the graph's count of matched
publishers (rclpy's get_publishers_info_by_topic) as `publishers`, and the guard asks it only at
an ambiguous moment — a new counter after the followed one fell silent, a counter that jumped
further over a gap than its own rate explains, or a hold about to end after evidence. With two or
more publishers listed then, the input is refused as a conflict: the receiver cannot tell a
restart from a takeover. A publisher that exists and never sends still takes nothing away from the
stream that does, gaps or not, nor from the first stream a reader hears. A dead publisher the
graph still lists (until its DDS lease ends) holds a restarted one off as long. Only a reader that
can miss samples needs the graph (the controller's depth-1 joint states); one that gets every
sample (the bridge's commands, a stream 1000 deep) sees every counter and passes no `publishers`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar


@dataclass
class _Stream:
    last_seq: int
    last_time: float
    first_seq: int = 0
    first_time: float = 0.0

    def __post_init__(self) -> None:
        self.first_seq, self.first_time = self.last_seq, self.last_time

    def explains(self, seq: int, now: float) -> bool:
        """Whether `seq` at `now` is this stream's own continuation by its rate so far: after a
        gap the reader skipped what the one publisher sent meanwhile, at most twice its own rate
        (rate 0 on a short history) and ten numbers beyond that."""
        span = self.last_time - self.first_time
        rate = (self.last_seq - self.first_seq) / span if span >= 0.05 else 0.0
        return seq - self.last_seq <= 2.0 * rate * (now - self.last_time) + 10


@dataclass
class SourceGuard:
    grace: float = 0.1  # s: a stream silent longer than this may be followed by a new one (restart)
    hold: float = 1.0  # s: input refused after the last evidence of a second source
    streams: list[_Stream] = field(default_factory=list)
    conflict_until: float = float("-inf")
    conflicts: int = 0  # messages that were evidence of a second source
    refused: int = 0  # messages refused (evidence or inside a hold)
    _last: _Stream | None = None
    _asked_for: float = float("nan")  # the hold whose expiry the graph was asked about
    _FAST_PATH: ClassVar[bool] = True  # off: every message takes the general path (test_sources)

    def admit(self, seq: int | None, now: float, publishers: Callable[[], int] | None = None) -> bool:
        """Whether a message with publication sequence number `seq`, arriving at `now` (s, a
        monotonic clock), may be used. A missing number (older middleware) is admitted.
        `publishers` counts the topic's matched publishers; it is called only at an ambiguous
        moment or an expiring hold (see the module's docstring)."""
        if publishers is not None and self.expiring(now) and self._asked_for != self.conflict_until:
            self._asked_for = self.conflict_until  # one graph query per expiring hold
            if publishers() > 1:
                self.rearm(now)  # evidence was seen and both publishers are still there
        if seq is None:
            return not self.in_conflict(now)
        prev = self._last
        if (self._FAST_PATH and prev is not None and seq == prev.last_seq + 1 and len(self.streams) == 1
                and self.streams[0] is prev and now - prev.last_time <= self.grace and now >= self.conflict_until):
            # The one stream's next number, in time, no hold in force: what the general case below
            # concludes (no evidence, nothing ambiguous, admitted), without its lists, every period.
            prev.last_seq, prev.last_time = seq, now
            return True
        gap = prev is not None and now - prev.last_time > self.grace
        self.streams = [s for s in self.streams if now - s.last_time <= self.hold or s is prev]
        active = [s for s in self.streams if now - s.last_time <= self.grace]
        below = [s for s in self.streams if s.last_seq < seq]
        # Prefer the exact continuation, then the most recently heard, then the largest number.
        stream = max(below, key=lambda s: (s.last_seq == seq - 1, s.last_time, s.last_seq)) if below else None
        if stream is None:
            evidence = bool(active)  # a new counter while another one still sends
            ambiguous = prev is not None  # a new counter after silence: a restart, or a takeover
            stream = _Stream(seq, now)
            self.streams.append(stream)
        else:  # back to another counter while the last one still sends
            evidence = stream is not prev and prev in active and stream in active
            ambiguous = gap and not stream.explains(seq, now)  # a jump the gap does not explain
        if not evidence and ambiguous and publishers is not None and not self.in_conflict(now):
            evidence = publishers() > 1  # the graph lists another publisher that could have sent it
        stream.last_seq, stream.last_time = seq, now
        self._last = stream
        if evidence:
            self.conflicts += 1
            self.conflict_until = now + self.hold
        if self.in_conflict(now):
            self.refused += 1
            return False
        return True

    def in_conflict(self, now: float) -> bool:
        return now < self.conflict_until

    def expiring(self, now: float) -> bool:
        """A conflict's hold has just ended (within one more hold): the moment to ask the graph
        whether the second publisher is still there (see rearm)."""
        return self.conflicts > 0 and self.conflict_until <= now < self.conflict_until + self.hold

    def rearm(self, now: float) -> None:
        """Refuse for another `hold`: after evidence of a second source, while the graph still
        lists more than one publisher (admit asks as the hold expires). A spoofer that sends right
        after every genuine sample can starve the genuine one at a depth-1 reader, so the numbers
        alone would soon look like one (restarted) stream again."""
        self.conflict_until = now + self.hold

    def active_senders(self, now: float) -> int:
        """Streams heard within `grace`: 1 in normal operation, 2+ while a second source sends."""
        return sum(1 for s in self.streams if now - s.last_time <= self.grace)
