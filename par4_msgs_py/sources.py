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
which is not evidence: a restarted controller is obeyed again without a conflict. The count of
matched publishers (rclpy's get_publishers_info_by_topic) is reported beside this but never used to
refuse: a publisher that exists and never sends does not take the cell away from the one that does.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class _Stream:
    last_seq: int
    last_time: float


@dataclass
class SourceGuard:
    grace: float = 0.1  # s: a stream silent longer than this may be followed by a new one (restart)
    hold: float = 1.0  # s: input refused after the last evidence of a second source
    streams: list[_Stream] = field(default_factory=list)
    conflict_until: float = float("-inf")
    conflicts: int = 0  # messages that were evidence of a second source
    refused: int = 0  # messages refused (evidence or inside a hold)
    _last: _Stream | None = None

    def admit(self, seq: int | None, now: float) -> bool:
        """Whether a message with publication sequence number `seq`, arriving at `now` (s, a
        monotonic clock), may be used. A missing number (older middleware) is admitted."""
        if seq is None:
            return not self.in_conflict(now)
        self.streams = [s for s in self.streams if now - s.last_time <= self.hold]
        active = [s for s in self.streams if now - s.last_time <= self.grace]
        below = [s for s in self.streams if s.last_seq < seq]
        # Prefer the exact continuation, then the most recently heard, then the largest number.
        stream = max(below, key=lambda s: (s.last_seq == seq - 1, s.last_time, s.last_seq)) if below else None
        if stream is None:
            evidence = bool(active)  # a new counter while another one still sends
            stream = _Stream(seq, now)
            self.streams.append(stream)
        else:  # back to another counter while the last one still sends
            evidence = stream is not self._last and self._last in active and stream in active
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
        lists more than one publisher. A spoofer that sends right after every genuine sample can
        starve the genuine one at a depth-1 reader, so the numbers alone would soon look like one
        (restarted) stream again; a publisher that never sent still takes nothing away, since only
        evidence starts a conflict."""
        self.conflict_until = now + self.hold

    def active_senders(self, now: float) -> int:
        """Streams heard within `grace`: 1 in normal operation, 2+ while a second source sends."""
        return sum(1 for s in self.streams if now - s.last_time <= self.grace)
