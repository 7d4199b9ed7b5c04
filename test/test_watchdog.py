"""par4_sim.watchdog: whole periods counted; one period excused per silence, and only after the
bridge itself overran a tick (a host stall); a merely slow bridge is never excused."""

from __future__ import annotations

from par4_sim.watchdog import Watchdog

T = 0.005


def silence(wd: Watchdog, periods: int, t0: float = 0.0, tick_cost: float = 0.0003) -> float:
    """`periods` silent periods on the 5 ms grid; each tick sends its state `tick_cost` after it began."""
    t = t0
    for _ in range(periods):
        t += T
        wd.silent_period(t, t - T, t - T + tick_cost)
    return t


def test_limit_minus_one_silent_periods_are_tolerated_the_limit_trips():
    wd = Watchdog(limit=3, period=T)
    silence(wd, 2)
    assert not wd.expired
    wd.command()
    silence(wd, 3)
    assert wd.expired and wd.missed == 3


def test_the_period_after_a_tick_the_host_froze_is_excused_once():
    wd = Watchdog(limit=3, period=T)
    # The tick began at 0.978 and stalled 22 ms: its state went out 0.8 ms before the overdue tick.
    wd.silent_period(1.0, 0.978, 1.0 - 0.0008)
    assert wd.missed == 0 and wd.excused_total == 1
    silence(wd, 2, t0=1.0)
    assert not wd.expired  # the commander had two whole periods, not three
    silence(wd, 1, t0=1.01)
    assert wd.expired
    # A second freeze in the same silence is not excused again.
    wd2 = Watchdog(limit=3, period=T)
    wd2.silent_period(1.0, 0.978, 0.9992)
    wd2.silent_period(1.03, 1.005, 1.0295)
    assert wd2.excused_total == 1 and wd2.missed == 1


def test_a_slow_bridge_is_never_excused():
    wd = Watchdog(limit=3, period=T)
    silence(wd, 3, tick_cost=0.004)  # every state out 4 ms into its period: late, but no overrun
    assert wd.expired and wd.excused_total == 0


def test_a_new_silence_may_be_excused_again():
    wd = Watchdog(limit=3, period=T)
    wd.silent_period(1.0, 0.978, 0.9992)
    wd.command()
    wd.silent_period(2.0, 1.97, 1.999)
    assert wd.excused_total == 2 and wd.missed == 0


def test_lockstep_refusals_count_and_a_changed_limit_applies_at_once():
    wd = Watchdog(limit=3, period=T)
    wd.invalid()
    wd.invalid()
    assert not wd.expired
    wd.limit = 2
    assert wd.expired
