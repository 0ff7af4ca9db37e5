"""Integrate gyro rate samples over exactly the interval the scheduler asks for.

Update A of the filter compares the odometry rotation with the gyro rotation
over the *same* interval (design/ikf-model.md, "Aligning the gyro with the
encoder interval"), so the integral runs from ``t0_s`` to ``t1_s`` exactly::

    rate
     |        s1 ___ s2
     |   r0 _/       \\___ s3      r1
     |  s0 /|              \\_____|__ s4
     |     |                      |
     +-----t0--------------------t1-----> t
           ^ interpolated          ^ interpolated between s3 and s4

    dpsi = trapezoid over (t0, r0), s1, s2, s3, (t1, r1)

with ``r0``/``r1`` interpolated linearly between the neighbouring samples.
Holding the last sample instead would lag by one sample period and put a
spurious innovation at every turn start.

Coverage: if ``t1`` lies beyond the newest sample (or ``t0`` before the
oldest), the missing end is held at the nearest sample's rate and the
increment is marked ``complete=False``. ``gap_s`` is the longest stretch of
the interval between two consecutive samples (an uncovered end counts as a
gap from the interval's edge to the nearest sample).

Samples are kept in time order, bounded by ``max_samples``; after an
integration, everything older than the last sample at or before ``t1`` is
discarded (the next interval starts at ``t1`` and needs only that one).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

__all__ = ["GyroIncrement", "GyroIntegrator"]


@dataclass(frozen=True, slots=True)
class GyroIncrement:
    """The gyro's rotation over ``[t1_s - dt_s, t1_s]``.

    ``n_samples`` counts the samples inside the closed interval, ``gap_s`` is
    the longest uncovered stretch, ``complete`` is False when an end of the
    interval lies outside the samples held (or the gap exceeds the limit).
    """

    dpsi_rad: float
    dt_s: float
    n_samples: int
    gap_s: float
    complete: bool


class GyroIntegrator:
    """Timestamped rate samples in, angle increments over arbitrary intervals out."""

    def __init__(self, *, max_samples: int = 4096, max_gap_s: float | None = None) -> None:
        if max_samples < 2:
            raise ValueError(f"max_samples must be >= 2, got {max_samples}")
        if max_gap_s is not None and not max_gap_s > 0:
            raise ValueError(f"max_gap_s must be > 0 or None, got {max_gap_s}")
        self.max_samples = max_samples
        self.max_gap_s = max_gap_s
        self._t: list[float] = []
        self._r: list[float] = []
        self.out_of_order = 0  # samples refused because they were not newer than the last one

    def __len__(self) -> int:
        return len(self._t)

    @property
    def last_t_s(self) -> float | None:
        return self._t[-1] if self._t else None

    def add(self, t_s: float, rate_rad_s: float) -> bool:
        """Append one sample; refuses (counts, returns False) a sample not newer than the last."""
        t = self._t
        if t and t_s <= t[-1]:
            self.out_of_order += 1
            return False
        t.append(float(t_s))
        self._r.append(float(rate_rad_s))
        if len(t) > self.max_samples:
            drop = len(t) - self.max_samples
            del t[:drop]
            del self._r[:drop]
        return True

    def add_sample(self, sample: object) -> bool:
        """Append a :class:`~firmware_bridge.devices.samples.GyroSample` (uses ``t_s``, ``rate_rad_s``)."""
        return self.add(sample.t_s, sample.rate_rad_s)  # type: ignore[attr-defined]

    def _rate_at(self, t_s: float) -> tuple[float, bool]:
        """Rate at ``t_s``: linear between neighbours, held beyond the ends (covered=False)."""
        t, r = self._t, self._r
        if t_s <= t[0]:
            return r[0], t_s == t[0]
        if t_s >= t[-1]:
            return r[-1], t_s == t[-1]
        i = bisect.bisect_right(t, t_s)  # t[i-1] <= t_s < t[i]
        ta, tb = t[i - 1], t[i]
        w = (t_s - ta) / (tb - ta)
        return r[i - 1] + w * (r[i] - r[i - 1]), True

    def integrate(self, t0_s: float, t1_s: float, *, discard: bool = True) -> GyroIncrement:
        """Trapezoidal integral of the rate over ``[t0_s, t1_s]`` (see the module docstring)."""
        if t1_s < t0_s:
            raise ValueError(f"t1_s ({t1_s}) must not be before t0_s ({t0_s})")
        dt_s = t1_s - t0_s
        if not self._t:
            return GyroIncrement(0.0, dt_s, 0, dt_s, False)
        t, r = self._t, self._r
        r0, covered0 = self._rate_at(t0_s)
        r1, covered1 = self._rate_at(t1_s)
        lo = bisect.bisect_right(t, t0_s)  # first sample strictly after t0
        hi = bisect.bisect_left(t, t1_s)   # first sample at or after t1
        # trapezoid over (t0, r0), the samples strictly inside, (t1, r1), summed left to right
        dpsi = 0.0
        ta, ra = t0_s, r0
        for k in range(lo, hi):
            tb, rb = t[k], r[k]
            dpsi += 0.5 * (rb + ra) * (tb - ta)
            ta, ra = tb, rb
        dpsi += 0.5 * (r1 + ra) * (t1_s - ta)
        n_samples = bisect.bisect_right(t, t1_s) - bisect.bisect_left(t, t0_s)
        gap_s = self._longest_gap(t0_s, t1_s, lo, hi)
        complete = covered0 and covered1
        if self.max_gap_s is not None and gap_s > self.max_gap_s:
            complete = False
        if discard:
            self.discard_before(t1_s)
        return GyroIncrement(dpsi, dt_s, n_samples, gap_s, complete)

    def _longest_gap(self, t0_s: float, t1_s: float, lo: int, hi: int) -> float:
        """Longest stretch of ``[t0_s, t1_s]`` between consecutive samples (``lo``, ``hi``: the bisections
        of :meth:`integrate`), each stretch clipped to the interval."""
        t = self._t
        # Sample times bracketing the interval: the last at/before t0 .. the first at/after t1.
        i0 = max(lo - 1, 0)
        i1 = min(hi, len(t) - 1)
        edges = [t0_s] if t[i0] > t0_s else []
        edges += t[i0:i1 + 1]
        if t[i1] < t1_s:
            edges.append(t1_s)
        longest = 0.0
        a = edges[0]
        for k in range(1, len(edges)):
            b = edges[k]
            g = (t1_s if t1_s < b else b) - (t0_s if t0_s > a else a)  # min(b, t1) - max(a, t0)
            if g > longest:
                longest = g
            a = b
        return longest

    def discard_before(self, t_s: float) -> None:
        """Drop samples older than the last one at or before ``t_s`` (it is kept for interpolation)."""
        i = bisect.bisect_right(self._t, t_s) - 1
        if i > 0:
            del self._t[:i]
            del self._r[:i]
