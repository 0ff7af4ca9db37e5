"""When the station drains the ADXL345's FIFO: just before each tick, not on a free-running period.

A drain costs a thread wake-up and a FIFO_STATUS read whatever it brings, and the
tick only needs the samples of its encoder interval by the time it runs. So once
the ticks run, the accelerometer reader drains on the ticks' grid, a lead ahead
of each deadline::

    ticks       ... | due_k                     | due_k+1 ...        period T (the scheduler's)
    drains      ... ^ due_k - lead              ^ due_k+1 - lead     period D, D = T / k or T * m

    D = T / k    k = ceil(T / D_max)   the FIFO half full at most between drains:
                                       D_max = 16 entries / ODR (160 ms at 100 Hz, 80 ms at 200 Hz)
    D = T * m    m = floor(D_min / T)  ticks faster than D_min = 20 ms: every m-th tick (T = 10 ms: m = 2)
    lead        = 2 ms + (1 + entries per drain) * 0.83 ms

The lead is the drain's time on the wire of a 100 kHz bus (the CMPS03's speed;
FIFO_STATUS and each 6-byte entry about 0.83 ms: START, address, register,
repeated START, address, data, STOP) and 2 ms for the reader's wake-up and the
bus the ADS1115's gyro reads share, so that on a robot the drain has ended when
the tick asks for the interval. At the default 10 Hz tick and 100 Hz output rate
that is one drain a tick of 10 entries, lead 11.1 ms; at 200 Hz two drains a tick.
A drain that ends after its tick loses nothing: its samples come after the
tick's interval was asked for, and the interval holds the last acceleration for
its tail, as it does for the part that no drain has reached yet.

Before the ticks run (connecting to the robot, the standstill calibration) there
is no deadline to lead: the reader drains every :data:`STARTUP_PERIOD_S`, as
often as the robot reader runs, so that the first tick finds its interval
covered as well as the later ones.

Bus time: a drain of 10 entries holds a 100 kHz bus for about 9 ms, once a tick,
where 50 drains of 2 entries held it 2.5 ms each; the bus time per second is the
same. One of the ADS1115's 100 Hz gyro reads a tick may then wait for it (the
gyro's samples are stamped when read, so such a sample is up to that late).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from firmware_bridge.protocols.adxl345 import FIFO_DEPTH

__all__ = ["AccelDrainSchedule", "STARTUP_PERIOD_S", "MIN_DRAIN_PERIOD_S", "ENTRY_WIRE_TIME_S", "LEAD_MARGIN_S"]

#: drains before the ticks run, and the shortest drain period once they do (50 Hz)
STARTUP_PERIOD_S = 0.02
MIN_DRAIN_PERIOD_S = 0.02
#: one 6-byte entry (or the FIFO_STATUS read) on a 100 kHz bus: 9 bytes of 9 clocks plus START/STOP
ENTRY_WIRE_TIME_S = 0.00083
#: the reader's wake-up and the gyro reads that share the bus
LEAD_MARGIN_S = 0.002


class AccelDrainSchedule:
    """The instants the accelerometer reader drains the FIFO at (module docstring).

    ``rate_hz`` is the ADXL345's output data rate, ``tick_period_s`` the scheduler's period and
    ``next_due_s`` the scheduler's next deadline (``None`` while the ticks do not run).
    """

    def __init__(self, rate_hz: float, tick_period_s: float, next_due_s: Callable[[], float | None]) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if not (math.isfinite(tick_period_s) and tick_period_s > 0):
            raise ValueError(f"tick_period_s must be > 0, got {tick_period_s!r}")
        self.rate_hz = float(rate_hz)
        self.tick_period_s = float(tick_period_s)
        self._next_due_s = next_due_s
        max_period_s = (FIFO_DEPTH // 2) / self.rate_hz
        if tick_period_s >= MIN_DRAIN_PERIOD_S:
            self.period_s = tick_period_s / math.ceil(tick_period_s / max_period_s - 1e-9)
        else:
            self.period_s = tick_period_s * math.floor(MIN_DRAIN_PERIOD_S / tick_period_s + 1e-9)
        self.entries_per_drain = self.period_s * self.rate_hz
        self.lead_s = LEAD_MARGIN_S + (1.0 + math.ceil(self.entries_per_drain - 1e-9)) * ENTRY_WIRE_TIME_S
        self._origin_s: float | None = None  # a deadline of the ticks' grid, the drains' reference

    def next_wake_s(self, now_s: float) -> float:
        """The first drain instant after ``now_s``: on the grid ``origin - lead + j * period`` once
        the ticks run (``origin`` a deadline of theirs, so that with ``period = m * T`` the same
        m-th ticks keep their drain), else ``now_s`` plus the start-up period."""
        due = self._next_due_s()
        if due is None:
            self._origin_s = None
            return now_s + STARTUP_PERIOD_S
        origin, T = self._origin_s, self.tick_period_s
        if origin is None or abs((due - origin) / T - round((due - origin) / T)) > 1e-6:
            origin = self._origin_s = due  # the first deadline seen, or the ticks restarted off the old grid
        anchor = origin - self.lead_s
        # strictly after now, also when now is that instant up to rounding (a simulated clock's ns)
        return anchor + (math.floor((now_s - anchor) / self.period_s + 1e-6) + 1) * self.period_s
