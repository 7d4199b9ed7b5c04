"""par4_sim.watchdog: whole periods counted, one host-stall period excused per silence, never more."""

from __future__ import annotations

from par4_sim.watchdog import Watchdog

T = 0.005


def silence(wd: Watchdog, periods: int, t0: float = 0.0, state_delay: float = 0.0) -> float:
    """`periods` silent periods on the 5 ms grid; each state goes out `state_delay` after its tick."""
    t = t0
    for _ in range(periods):
        t += T
        wd.silent_period(t, t - T + state_delay)
    return t


def test_limit_minus_one_silent_periods_are_tolerated_the_limit_trips():
    wd = Watchdog(limit=3, period=T)
    silence(wd, 2)
    assert not wd.expired
    wd.command()
    silence(wd, 3)
    assert wd.expired and wd.missed == 3


def test_a_period_cut_short_by_a_bridge_stall_is_excused_once():
    wd = Watchdog(limit=3, period=T)
    # The tick stalled 22 ms: its state went out 0.8 ms before the overdue next tick.
    wd.silent_period(1.0, 1.0 - 0.0008)
    assert wd.missed == 0 and wd.excused_total == 1
    silence(wd, 2, t0=1.0)
    assert not wd.expired  # the commander had two whole periods, not three
    silence(wd, 1, t0=1.01)
    assert wd.expired


def test_a_bridge_slow_every_period_still_trips_one_period_later_at_most():
    wd = Watchdog(limit=3, period=T)
    silence(wd, 4, state_delay=0.004)  # every state out 4 ms into its period: every period "short"
    assert wd.expired and wd.excused_total == 1
    wd.command()  # a new silence may be excused once again
    wd.silent_period(2.0, 2.0 - 0.001)
    assert wd.excused_total == 2 and wd.missed == 0


def test_lockstep_refusals_count_and_a_changed_limit_applies_at_once():
    wd = Watchdog(limit=3, period=T)
    wd.invalid()
    wd.invalid()
    assert not wd.expired
    wd.limit = 2
    assert wd.expired
