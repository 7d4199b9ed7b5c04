"""The drive bridge's command watchdog, as plain state: which periods count as silent.

A period counts against the commander when it ends without a valid command. Two refinements keep
it from turning the host's own hiccups into a trip while a dead commander still trips in time:
- the bridge takes what the middleware already delivered before it judges (see the plant node);
- after the bridge itself stalled (on a VM the host stops every process now and then: 10–20 ms
  measured, `bench/bench_safety.py`), its overdue tick comes moments after the state it sent, and
  nobody could have answered that state yet. Such a short period (less than `fair` periods from
  the state to the tick) is excused, once per silence: a bridge that is slow every period still
  trips after `limit` counted periods, at most one short period later.
"""

from __future__ import annotations

from dataclasses import dataclass

FAIR_ANSWER_TIME = 0.5  # periods: less than this between a state and the next tick is no chance to answer


@dataclass
class Watchdog:
    limit: int  # periods without a valid command before torque off (watchdog_periods)
    period: float  # s
    fair: float = FAIR_ANSWER_TIME
    missed: int = 0  # consecutive counted periods without a valid command
    excused: bool = False  # a short period of the current silence was excused
    excused_total: int = 0

    def command(self) -> None:
        """A valid command arrived."""
        self.missed, self.excused = 0, False

    def invalid(self) -> None:
        """Lockstep: the period's one command was refused, so the period ended without one."""
        self.missed += 1

    def silent_period(self, tick_at: float, state_out_at: float | None) -> None:
        """Real time: the period that ends at `tick_at` (s, monotonic) had no valid command; its
        state went out at `state_out_at`."""
        short = state_out_at is not None and tick_at - state_out_at < self.fair * self.period
        if short and not self.excused:
            self.excused = True
            self.excused_total += 1
        else:
            self.missed += 1

    @property
    def expired(self) -> bool:
        return self.missed >= self.limit
