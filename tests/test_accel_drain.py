"""The accelerometer's drain instants: a lead before each tick, the FIFO at most half full between drains.

Expected figures from the arithmetic in ``runtime/accel_drain.py``'s docstring (not from the code): the
FIFO's 32 entries, half of them at 100 Hz last 160 ms and at 200 Hz 80 ms; one entry on a 100 kHz bus
9 bytes of 9 clocks plus START/STOP, 0.83 ms; the lead 2 ms plus FIFO_STATUS and the drain's entries.
"""

from __future__ import annotations

import math

import pytest

from firmware_bridge.runtime.accel_drain import AccelDrainSchedule


class _Due:
    """A scheduler's next deadline, moved by hand."""

    def __init__(self, due=None):
        self.due = due

    def __call__(self):
        return self.due


@pytest.mark.parametrize(("odr_hz", "tick_hz", "period_s", "entries"), [
    (100, 10, 0.100, 10),   # the default: one drain a tick
    (200, 10, 0.050, 10),   # 100 ms > 80 ms of half the FIFO: two drains a tick
    (100, 5, 0.100, 10),    # 200 ms > 160 ms: two drains a tick
    (100, 50, 0.020, 2),    # one a tick
    (100, 100, 0.020, 2),   # ticks faster than 50 Hz: every second tick
    (200, 40, 0.025, 5),
])
def test_the_drain_period_keeps_the_fifo_half_empty_and_at_most_50_hz(odr_hz, tick_hz, period_s, entries):
    s = AccelDrainSchedule(odr_hz, 1.0 / tick_hz, _Due())
    assert s.period_s == pytest.approx(period_s, rel=1e-12)
    assert s.entries_per_drain == pytest.approx(entries, rel=1e-12)
    assert s.lead_s == pytest.approx(0.002 + (1 + entries) * 0.00083, rel=1e-12)


def test_before_the_ticks_run_it_drains_every_20_ms():
    s = AccelDrainSchedule(100, 0.1, _Due(None))
    assert s.next_wake_s(3.0) == pytest.approx(3.02)


def test_once_the_ticks_run_each_drain_is_the_lead_before_a_deadline():
    due = _Due(10.0)
    s = AccelDrainSchedule(100, 0.1, due)
    lead = 0.002 + 11 * 0.00083
    assert s.next_wake_s(9.95) == pytest.approx(10.0 - lead)
    # the drain ran (the tick not yet): the next is the next tick's
    assert s.next_wake_s(10.0 - lead + 0.0003) == pytest.approx(10.1 - lead)
    due.due = 10.1  # the tick ran
    assert s.next_wake_s(10.0005) == pytest.approx(10.1 - lead)
    # a reader that woke late (after its tick) drains at once, then goes back on the grid
    due.due = 10.2
    assert s.next_wake_s(10.1 + 0.004) == pytest.approx(10.2 - lead)


def test_with_two_drains_a_tick_they_are_half_a_period_apart_ending_before_the_tick():
    s = AccelDrainSchedule(200, 0.1, _Due(5.0))
    lead = 0.002 + 11 * 0.00083
    assert s.next_wake_s(4.9) == pytest.approx(4.95 - lead)
    assert s.next_wake_s(4.95 - lead) == pytest.approx(5.0 - lead)


def test_at_100_hz_ticks_the_same_every_second_tick_keeps_its_drain():
    due = _Due(1.0)
    s = AccelDrainSchedule(100, 0.01, due)
    lead = 0.002 + 3 * 0.00083
    wakes, t = [], 0.999
    for _ in range(10):
        t = s.next_wake_s(t)  # the reader sleeps until t, drains, asks again
        wakes.append(t)
        due.due = 1.0 + 0.01 * math.ceil((t - 1.0) / 0.01 - 1e-9)  # the ticks up to t have run
    assert wakes == pytest.approx([1.0 - lead + 0.02 * j for j in range(1, 11)])


def test_ticks_restarted_off_the_old_grid_move_the_drains_with_them():
    due = _Due(2.0)
    s = AccelDrainSchedule(100, 0.1, due)
    lead = 0.002 + 11 * 0.00083
    assert s.next_wake_s(1.95) == pytest.approx(2.0 - lead)
    due.due = None
    assert s.next_wake_s(2.5) == pytest.approx(2.52)
    due.due = 3.037  # a new start, 37 ms off the old grid
    assert s.next_wake_s(2.99) == pytest.approx(3.037 - lead)


@pytest.mark.parametrize(("rate", "tick"), [(0, 0.1), (100, 0), (float("nan"), 0.1), (100, float("inf"))])
def test_a_bad_rate_or_period_is_refused(rate, tick):
    with pytest.raises(ValueError):
        AccelDrainSchedule(rate, tick, _Due())
