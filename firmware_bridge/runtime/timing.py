"""Timing statistics of a fixed-rate loop: lateness, compute time, overruns, latency.

Samples are kept in fixed-size ring buffers (memory stays flat on a 24-hour
run); percentiles are over the most recent ``window`` ticks, maxima and counts
over the whole run.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["RingStat", "TimingStats", "TimingSummary"]


class RingStat:
    """A bounded window of float samples with whole-run count and max."""

    def __init__(self, window: int = 10_000) -> None:
        if window <= 0:
            raise ValueError("window must be > 0")
        self._buf = np.zeros(window, dtype=np.float64)
        self._n = 0
        self.max = 0.0
        self._lock = threading.Lock()

    def add(self, value: float) -> None:
        with self._lock:
            self._buf[self._n % self._buf.size] = value
            self._n += 1
            if value > self.max:
                self.max = value

    @property
    def count(self) -> int:
        return self._n

    def percentile(self, q: float) -> float:
        with self._lock:
            n = min(self._n, self._buf.size)
            if n == 0:
                return float("nan")
            return float(np.percentile(self._buf[:n], q))


@dataclass(frozen=True)
class TimingSummary:
    ticks: int
    overruns: int
    skipped_ticks: int
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    compute_p50_ms: float
    compute_p99_ms: float
    compute_max_ms: float
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float

    def to_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


class TimingStats:
    """What the scheduler and the bridge record per tick."""

    def __init__(self, window: int = 10_000) -> None:
        self.lateness_s = RingStat(window)
        self.compute_s = RingStat(window)
        self.latency_s = RingStat(window)  # sample arrival -> estimate out
        self.overruns = 0  # ticks whose compute ran past the next deadline
        self.skipped_ticks = 0  # deadlines dropped because the loop was late (skip, never burst)

    def summary(self) -> TimingSummary:
        ms = 1e3
        return TimingSummary(
            ticks=self.lateness_s.count,
            overruns=self.overruns,
            skipped_ticks=self.skipped_ticks,
            lateness_p50_ms=self.lateness_s.percentile(50) * ms,
            lateness_p99_ms=self.lateness_s.percentile(99) * ms,
            lateness_max_ms=self.lateness_s.max * ms,
            compute_p50_ms=self.compute_s.percentile(50) * ms,
            compute_p99_ms=self.compute_s.percentile(99) * ms,
            compute_max_ms=self.compute_s.max * ms,
            latency_p50_ms=self.latency_s.percentile(50) * ms,
            latency_p99_ms=self.latency_s.percentile(99) * ms,
            latency_max_ms=self.latency_s.max * ms,
        )
