"""Stuck-sensor detection: a sensor that keeps answering with the very same raw value.

A stale sensor (no reading at all) is caught by the feeds' ages; a *stuck* one
keeps delivering fresh-looking samples whose raw value never changes (a frozen
register file, an ADC input pinned, an encoder counter that stopped). One
:class:`StuckDetector` per input watches the raw values as they arrive::

    raw value   v v v v v v v v w w ...
    run length  1 2 3 4 5 6 7 8 1 2       (identical consecutive raw values)
    moving?     . . M M M M M M . .       (the *other* sensors say the robot moves)
    run_moving  0 0 1 2 3 4 5 6 0 0

    stuck  <=>  run_moving >= identical_n                      (identical while moving)
           or   run        >= still_identical_n  (if given)    (identical for very long, moving or not)
    stale  <=>  no reading for timeout_s (a few periods)

Why conditioned on motion: at standstill a gyro legitimately returns the same
quantised counts often (a 10-bit GYROpac A/D has 0.24 deg/s steps, about its
noise), and a compass on a still robot may repeat its 0.1 deg word; only while
the encoders report motion must their outputs change. The encoders themselves
are judged while the gyro reports a clear rotation (``|rate| >= 0.1 rad/s``): a frozen counter during a turn. Driving straight with frozen
encoders is not detectable this way (the gyro sees no rotation) -- the P2OS
link watchdog and the compass/gyro updates still bound the damage.

Recovery is immediate: the first different raw value clears ``stuck``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

__all__ = ["StuckDetector", "StuckLimits", "DEFAULT_LIMITS", "rotating", "attach_stuck_detectors"]


@dataclass(frozen=True, slots=True)
class StuckLimits:
    """Thresholds of one input; ``still_identical_n`` None = never stuck at standstill."""

    identical_n: int
    still_identical_n: int | None = None
    timeout_s: float | None = None

    def __post_init__(self) -> None:
        if self.identical_n < 2:
            raise ValueError(f"identical_n must be >= 2, got {self.identical_n}")
        if self.still_identical_n is not None and self.still_identical_n < self.identical_n:
            raise ValueError("still_identical_n must be >= identical_n")
        if self.timeout_s is not None and not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s}")


#: Defaults per input (periods: compass 0.1 s, gyro 0.01-0.025 s, encoder packets 0.1 s).
#: Gyro ("moving" = the encoders moved): 50 identical raw counts while moving (0.5 s at
#: 100 Hz; the 16-bit ADS1115 has ~20 counts of noise, the 12-bit CAN node ~3, so a live
#: gyro never repeats that long; the 10-bit GYROpac at 40 Hz repeats a count for a few
#: samples at most), 1000 at standstill (10-25 s). Compass ("moving" = the encoders show
#: a turn, since driving straight the heading legitimately stays put): 20 identical words
#: (2 s of turning); never at standstill (a still robot's compass may repeat forever, and
#: fusing it is harmless). Encoders ("moving" = the gyro shows >= 0.1 rad/s, 5.7 deg/s, far
#: above any bias): 3 packets (0.3 s), short, because every frozen increment fused before the
#: detection misplaces the motion made meanwhile.
#: Accelerometer ("moving" = the encoders moved; fed the raw (x, y, z) codes of each ADXL345
#: sample): 20 identical triples while moving (0.2 s at 100 Hz; the part's noise is 0.75/0.75/1.1
#: LSB rms on x/y/z at 100 Hz, so one axis repeats its code about a third of the time and all
#: three together a few times in a row at most); never at standstill (an accelerometer at rest
#: with little noise may legitimately repeat).
DEFAULT_LIMITS: dict[str, StuckLimits] = {
    "accel": StuckLimits(identical_n=20, still_identical_n=None),
    "gyro": StuckLimits(identical_n=50, still_identical_n=1000),
    "compass": StuckLimits(identical_n=20, still_identical_n=None),
    "encoders": StuckLimits(identical_n=3, still_identical_n=None),
}


class StuckDetector:
    """Runs of identical raw readings of one input, judged against :class:`StuckLimits`.

    ``moving`` (a callable, evaluated at each reading) says whether the other
    sensors report motion; None means "always judge as moving".
    """

    def __init__(self, name: str, limits: StuckLimits, *, moving: Callable[[], bool] | None = None) -> None:
        self.name = name
        self.limits = limits
        self.moving = moving
        self._lock = threading.Lock()
        self._last: Hashable | None = None
        self.run = 0
        self.run_moving = 0
        self.max_run = 0  # longest run of identical readings seen (diagnostics)
        self.last_arrival_s: float | None = None
        self.readings = 0
        self.stuck = False
        self.episodes = 0  # times it became stuck
        self.stuck_readings = 0  # readings that arrived while stuck (not fused)

    def observe(self, t_s: float, raw: Hashable) -> bool:
        """Record one raw reading; returns True when the input is (now) stuck."""
        pred = self.moving
        return self.observe_moving(t_s, raw, True if pred is None else bool(pred()))

    def observe_moving(self, t_s: float, raw: Hashable, moving: bool) -> bool:
        """:meth:`observe` with what ``moving`` said when the reading arrived (a feed that works
        its readings off later asks the predicate at arrival and passes the answer here)."""
        with self._lock:  # one reading per sample of every sensor (100 Hz gyro): locals, no max()
            readings = self.readings = self.readings + 1
            self.last_arrival_s = t_s
            if readings > 1 and raw == self._last:
                run = self.run = self.run + 1
                run_moving = self.run_moving = self.run_moving + moving
                if run > self.max_run:
                    self.max_run = run
            else:
                run = self.run = 1
                run_moving = self.run_moving = 1 if moving else 0
                if self.max_run < 1:
                    self.max_run = 1
            self._last = raw
            lim = self.limits
            still_n = lim.still_identical_n
            stuck = run_moving >= lim.identical_n or (still_n is not None and run >= still_n)
            if stuck:
                if not self.stuck:
                    self.episodes += 1
                self.stuck_readings += 1
            self.stuck = stuck
            return stuck

    def state(self, now_s: float) -> str:
        """``"waiting"`` (nothing yet), ``"stale"`` (timeout), ``"stuck"`` or ``"ok"``."""
        last = self.last_arrival_s
        if last is None:
            return "waiting"
        timeout = self.limits.timeout_s
        if timeout is not None and now_s - last > timeout:
            return "stale"
        return "stuck" if self.stuck else "ok"


def rotating(rate_rad_s: Callable[[], float | None], threshold_rad_s: float = 0.1) -> Callable[[], bool]:
    """A ``moving`` predicate for the encoders' detector: the gyro reports a clear rotation."""

    def check() -> bool:
        r = rate_rad_s()
        return r is not None and math.isfinite(r) and abs(r) >= threshold_rad_s

    return check


def attach_stuck_detectors(encoders: Any, gyro: Any = None, compass: Any = None, *, accel: Any = None,
                           limits: dict[str, StuckLimits] | None = None) -> dict[str, StuckDetector]:
    """Give each feed its detector (``feed.stuck``), each judged by what the *other* inputs report.

    The feeds call ``feed.stuck.observe(t, raw)`` on every push; the bridge reads
    ``feed.stuck.stuck`` into its health and does not fuse a stuck input.
    """
    lim = {**DEFAULT_LIMITS, **(limits or {})}
    out: dict[str, StuckDetector] = {}
    gyro_rate = (lambda: gyro.last_rate_rad_s) if gyro is not None else (lambda: None)
    out["encoders"] = encoders.stuck = StuckDetector("encoders", lim["encoders"], moving=rotating(gyro_rate))
    if gyro is not None:
        out["gyro"] = gyro.stuck = StuckDetector("gyro", lim["gyro"], moving=lambda: encoders.moving)
    if compass is not None:
        out["compass"] = compass.stuck = StuckDetector("compass", lim["compass"], moving=lambda: encoders.turning)
    if accel is not None:
        out["accel"] = accel.stuck = StuckDetector("accel", lim["accel"], moving=lambda: encoders.moving)
    return out
