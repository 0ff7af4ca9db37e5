"""The accelerometer's hand-over point: ADXL345 samples in, the acceleration over an encoder interval out.

The accelerometer reader (:mod:`firmware_bridge.runtime.assembly`) drains the
FIFO just before each tick (:mod:`firmware_bridge.runtime.accel_drain`) and pushes the samples (body frame, x
forward, y left, m/s^2, :class:`~firmware_bridge.devices.samples.AccelSample`)
into an :class:`AccelFeed`. At each tick the bridge asks it for the interval of
that tick's encoder increment, as it asks the gyro feed, and puts the answer,
an :class:`AccelIncrement`, into the tick's inputs::

    samples     t_1  t_2  ...  t_n            signal instants t_i = stamp_i - delay_s, strictly increasing
    a(t)        piecewise linear through the samples; at t0 interpolated with the last sample
                before it (held when there is none), past the last sample held at its value
    dv   = integral_{t0}^{t1} a(t) dt                       m/s: the velocity change over the interval
    ds   = integral_{t0}^{t1} (t1 - t) a(t) dt              m:   the displacement beyond v(t0) (t1 - t0)

so that the accelerometer's translation over the interval, given the velocity
``v0`` at ``t0``, is ``v0 (t1 - t0) + ds``. Both integrals are exact for the
piecewise-linear ``a(t)`` (per segment of length h from a to b, ending c before
t1: ``h (a + b) / 2`` and ``h c (a + b) / 2 + h^2 (2 a + b) / 6``, the weight
``t1 - t`` integrated against the linear segment). Only x and y (the
plane of motion): gravity is on z, up to the mounting tilt, which leaks
``g sin(tilt)`` into x and y as a constant (a bias the filter's update C is
to estimate). Nothing here corrects the lever arm or the tilt: the samples are
the specific force at the sensor's mounting point in the body axes.

Every sample belongs to one interval: the encoder intervals follow each other
without gaps (one's ``t1`` is the next one's ``t0``), samples are counted in
the interval whose ``(t0, t1]`` holds their signal instant, and those before
``t0`` are dropped once an interval past them was asked for (the last one is
kept to interpolate the start). A sample read after the tick that asked for its
interval (the tail of the interval is up to the drain's lead plus one output
data period long) is not in that interval's ``samples``: its span is
``[first_s, last_s]``, and past ``last_s`` the acceleration is held.

Timing (``delay_s``): the driver stamps the newest sample of a drain with the
read time and each older one an output data period earlier, so a stamp is on
average half a period after the instant the sample was taken (0 to 1 period;
the part's own filter delay is not in the data sheet). The default delay is
that half period: 5 ms at 100 Hz.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from firmware_bridge.devices.samples import AccelSample

__all__ = ["AccelIncrement", "AccelFeed", "default_accel_delay_s"]


def default_accel_delay_s(rate_hz: float) -> float:
    """Mean lateness of a driver stamp at ``rate_hz``: half an output data period."""
    return 0.5 / rate_hz


@dataclass(frozen=True, slots=True)
class AccelIncrement:
    """The accelerometer over one encoder interval ``[t0_s, t1_s]`` (module docstring for the integrals).

    ``samples`` counts the samples inside ``(t0_s, t1_s]`` (by signal instant), ``saturated`` those
    of them with a code at the clip limit (their true value may be larger), ``first_s``/``last_s`` the
    signal instants of the first and last of them. ``dv_*_m_s`` the integral of the acceleration,
    ``ds_*_m`` its double integral from ``t0_s`` (the displacement beyond ``v(t0) (t1 - t0)``), in the
    body axes x (forward) and y (left).
    """

    t0_s: float
    t1_s: float
    samples: int
    saturated: int
    first_s: float
    last_s: float
    dv_x_m_s: float
    dv_y_m_s: float
    ds_x_m: float
    ds_y_m: float

    @property
    def mean_x_m_s2(self) -> float:
        """The mean forward acceleration over the interval (``dv_x / (t1 - t0)``)."""
        return self.dv_x_m_s / (self.t1_s - self.t0_s)

    @property
    def mean_y_m_s2(self) -> float:
        """The mean leftward (lateral) acceleration over the interval."""
        return self.dv_y_m_s / (self.t1_s - self.t0_s)

    def as_list(self) -> list[Any]:
        """The capture's encoding (the tick event's ``acc``)."""
        return [self.t0_s, self.t1_s, self.samples, self.saturated, self.first_s, self.last_s,
                self.dv_x_m_s, self.dv_y_m_s, self.ds_x_m, self.ds_y_m]


class AccelFeed:
    """Accelerometer samples in; the acceleration's integrals over a given interval out.

    ``last_arrival_s`` is the stamp of the newest sample (the bridge's staleness check), ``stuck``
    a :class:`~firmware_bridge.runtime.watchdogs.StuckDetector` fed the raw (x, y, z) codes of every
    sample, as the other feeds feed theirs.
    """

    def __init__(self, *, delay_s: float = 0.005, maxlen: int = 2048) -> None:
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"delay_s must be a finite number >= 0, got {delay_s!r}")
        if maxlen < 2:
            raise ValueError(f"maxlen must be >= 2, got {maxlen!r}")
        self._lock = threading.Lock()
        self.delay_s = float(delay_s)
        self._samples: deque[tuple[float, float, float, bool]] = deque(maxlen=maxlen)  # (t_signal, ax, ay, sat)
        self.last_arrival_s: float | None = None
        self.received = 0
        self.saturated = 0
        self.stuck: Any = None
        self._listeners: list[Callable[[AccelSample], None]] = []

    def __len__(self) -> int:
        return len(self._samples)

    def push(self, sample: AccelSample) -> None:
        self.push_many((sample,))

    def push_many(self, samples: Iterable[AccelSample]) -> None:
        """The samples of one drain, oldest first (their stamps increase: the driver guarantees it)."""
        stuck, delay, buf = self.stuck, self.delay_s, self._samples
        listeners = self._listeners
        for s in samples:
            if stuck is not None:
                stuck.observe(s.t_s, s.counts)
            with self._lock:
                buf.append((s.t_s - delay, s.ax_m_s2, s.ay_m_s2, s.saturated))
                self.last_arrival_s = s.t_s
                self.received += 1
                self.saturated += s.saturated
            for fn in listeners:
                fn(s)

    def add_listener(self, fn: Callable[[AccelSample], None]) -> None:
        """Call ``fn`` with every sample pushed (after the feed holds it)."""
        self._listeners.append(fn)

    def integrate(self, t0_s: float, t1_s: float) -> AccelIncrement | None:
        """The acceleration over ``[t0_s, t1_s]`` (module docstring); None when no sample lies inside.

        Drops the samples before ``t0_s`` but the last one (intervals are asked for in order)."""
        if not t1_s > t0_s:
            return None
        with self._lock:
            buf = self._samples
            while len(buf) >= 2 and buf[1][0] <= t0_s:
                buf.popleft()
            prev = buf[0] if buf and buf[0][0] <= t0_s else None
            inside = [s for s in buf if t0_s < s[0] <= t1_s]
            after = next((s for s in buf if s[0] > t1_s), None) if inside else None
        if not inside:
            return None
        # the knots of the piecewise-linear a(t) over [t0, t1]
        first = inside[0]
        if prev is not None:
            w = (t0_s - prev[0]) / (first[0] - prev[0])
            start = (t0_s, prev[1] + w * (first[1] - prev[1]), prev[2] + w * (first[2] - prev[2]))
        else:
            start = (t0_s, first[1], first[2])
        knots = [start] + [(s[0], s[1], s[2]) for s in inside]
        last = inside[-1]
        if last[0] < t1_s:
            if after is not None:
                w = (t1_s - last[0]) / (after[0] - last[0])
                knots.append((t1_s, last[1] + w * (after[1] - last[1]), last[2] + w * (after[2] - last[2])))
            else:
                knots.append((t1_s, last[1], last[2]))
        dvx = dvy = dsx = dsy = 0.0
        for (ta, xa, ya), (tb, xb, yb) in zip(knots, knots[1:]):
            h = tb - ta
            c = t1_s - tb  # time from the segment's end to t1
            dvx += 0.5 * h * (xa + xb)
            dvy += 0.5 * h * (ya + yb)
            # integral over the segment of (t1 - t) a(t): weight c + h at its start, c at its end
            dsx += h * c * 0.5 * (xa + xb) + h * h * (2.0 * xa + xb) / 6.0
            dsy += h * c * 0.5 * (ya + yb) + h * h * (2.0 * ya + yb) / 6.0
        return AccelIncrement(t0_s, t1_s, len(inside), sum(1 for s in inside if s[3]), first[0], last[0],
                              dvx, dvy, dsx, dsy)
