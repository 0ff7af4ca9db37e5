"""Timestamped hand-over points between reader threads and the tick thread.

Readers (one per device, on their own threads in real time, or clock events in
lockstep) push samples in; the tick takes what it needs under a short lock and
never does device I/O itself:

* :class:`EncoderFeed` -- the encoder increments since the last tick, with the
  interval they cover (arrival times of the two encoder samples);
* :class:`GyroFeed` -- the gyro rotation integrated over exactly that interval;
* :class:`CompassFeed` -- the newest compass reading if it is fresh and unused.

Each feed knows its age, so the bridge can declare a sensor stale and run
degraded (without update A or B) instead of dying; each may carry a
:class:`~firmware_bridge.runtime.watchdogs.StuckDetector` (``feed.stuck``) fed
the raw value of every sample, so a sensor that repeats itself is not fused.

Gyro timing. A gyro sample read at ``t_read`` describes the body's rotation some
time earlier: the CRS03's output low-pass plus the age of the ADC result (the
ADS1115 in continuous mode at 250 SPS, read asynchronously: on average half a
conversion, 2 ms). The CRS03-02's only response figure is "10 Hz (-3 dB, -90 deg)"
(shared/protocols/adc-and-gyro.md 2.4): -90 deg at the -3 dB point is a second-order
response (a first-order one has -45 deg there), as a Butterworth (zeta = 1/sqrt 2)
a group delay at the rates a robot turns of ``2 zeta / (2 pi 10 Hz)`` = 22.5 ms.
:class:`GyroFeed` integrates each sample at ``t_read - delay_s`` so that update A
compares the gyro and the encoders over the same physical interval.

It was 17.9 ms (the filter read as first order, 15.9 ms): on the emulated stack the
gyro increment then lagged the odometry's by 6.3 ms (z1 regressed on the true
change of yaw rate over each tick, seeds 401-405 on four routes, 6.0-6.7 ms;
``emulators/crs03.py`` is first order, and its 200 Hz stepping adds 5 ms: the mean
rate over the last step, held over the next), a deterministic error at every turn's
start and end that pulled the gyro bias learnt from the turns with their sign
(``estimation/model.py``). With 24.5 ms what the emulated stack's lag leaves is -0.2
to -0.9 ms by route, per seed within -1.3 to +0.7 ms (update A's R1 carries it:
``NoiseConfig.gyro_lag_std_s``). The
part's reading and the emulator's chain give the same figure by different routes.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from firmware_bridge.devices.samples import CompassSample, EncoderSample, GyroSample
from firmware_bridge.fast_init import fast_init

__all__ = ["OdometryIncrement", "EncoderFeed", "GyroFeed", "CompassFeed", "CRS03_GROUP_DELAY_S",
           "DEFAULT_GYRO_DELAY_S"]

#: group delay of the CRS03's output filter, "10 Hz (-3 dB, -90 deg)": second order (Butterworth), 2 zeta / omega_n
CRS03_GROUP_DELAY_S = math.sqrt(2.0) / (2.0 * math.pi * 10.0)
#: mean age of an ADS1115 continuous-mode result read at a random phase (half of 1/250 SPS)
ADS1115_250SPS_MEAN_AGE_S = 0.5 / 250.0
#: time from the body's rotation to the sample's read time, for the default gyro chain
DEFAULT_GYRO_DELAY_S = CRS03_GROUP_DELAY_S + ADS1115_250SPS_MEAN_AGE_S


@fast_init  # built once per tick (and mode)
@dataclass(frozen=True, slots=True)
class OdometryIncrement:
    t0_s: float
    t1_s: float
    d_left_m: float
    d_right_m: float
    arrived_s: float  # arrival time of the newest sample (for end-to-end latency)
    samples: int  # encoder packets consumed


class EncoderFeed:
    """Cumulative encoder samples in, increments out. Bounded: only the newest matters."""

    def __init__(self, maxlen: int = 1024) -> None:
        self._lock = threading.Lock()
        self._pending: deque[EncoderSample] = deque(maxlen=maxlen)
        self._last: EncoderSample | None = None
        self.last_arrival_s: float | None = None
        self.received = 0
        self.stuck: Any = None  # a watchdogs.StuckDetector, fed the raw tick pair
        self._prev: EncoderSample | None = None
        self.moving = False  # the last two packets differ (any wheel turned)
        self.turning = False  # ... and the wheels' difference changed by >= TURNING_M_S

    #: differential wheel speed that counts as "turning" (0.01 m/s = 1.6 deg/s on a 0.357 m base)
    TURNING_M_S = 0.01

    def push(self, sample: EncoderSample) -> None:
        with self._lock:
            self._pending.append(sample)
            self.last_arrival_s = sample.t_s
            self.received += 1
            prev, self._prev = self._prev, sample
        if prev is not None:
            dt = sample.t_s - prev.t_s
            self.moving = (sample.left_ticks, sample.right_ticks) != (prev.left_ticks, prev.right_ticks)
            diff = (sample.right_m - prev.right_m) - (sample.left_m - prev.left_m)
            self.turning = dt > 0 and abs(diff) >= self.TURNING_M_S * dt
        if self.stuck is not None:
            self.stuck.observe(sample.t_s, (sample.left_ticks, sample.right_ticks))

    def reset_reference(self) -> None:
        """Forget the last sample (after a reconnect the robot's counters restart)."""
        with self._lock:
            self._last = None
            self._prev = None
            self._pending.clear()

    def take(self) -> OdometryIncrement | None:
        """Increments since the previous take, or None if no new packet arrived."""
        with self._lock:
            if not self._pending:
                return None
            newest = self._pending[-1]
            n = len(self._pending)
            self._pending.clear()
            prev, self._last = self._last, newest
        if prev is None:
            return None  # the first packet only sets the reference
        return OdometryIncrement(prev.t_s, newest.t_s, newest.left_m - prev.left_m,
                                 newest.right_m - prev.right_m, newest.t_s, n)


class GyroFeed:
    """Gyro samples in; the rotation over a given interval out (via the shared integrator).

    Each sample is integrated at ``sample.t_s - delay_s`` (see the module docstring);
    ``last_arrival_s`` is the read time of the newest good sample (staleness),
    ``last_signal_s`` the instant it describes (the integrator's newest time).

    :meth:`push` (100 Hz and more, or every recorded read in a replay) only queues the
    sample with what the stuck detector's ``moving`` predicate says at its arrival; the
    queue is worked off in one batch (the stuck detector, the counters, the integrator)
    before anything of the feed is read, and whenever it holds :attr:`PENDING_MAX`
    samples. The results are those of working each sample at its arrival; the batch costs
    half as much per sample.
    """

    #: queued samples that make :meth:`push` work the queue off itself (memory stays bounded)
    PENDING_MAX = 256

    def __init__(self, integrator: Any, *, delay_s: float = DEFAULT_GYRO_DELAY_S) -> None:
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"delay_s must be a finite number >= 0, got {delay_s!r}")
        self._lock = threading.Lock()
        self._integrator = integrator
        self.delay_s = float(delay_s)
        self._pending: deque[tuple[GyroSample, bool]] = deque()  # (sample, moving at its arrival)
        self._stuck: Any = None
        self._last_arrival_s: float | None = None
        self._last_signal_s: float | None = None
        self._received = 0
        self._saturated = 0
        self._last_rate_rad_s: float | None = None

    def push(self, sample: GyroSample) -> None:
        """A saturated sample says only "faster than the range": it is counted, never integrated."""
        stuck = self._stuck
        moving = None if stuck is None else stuck.moving
        pending = self._pending
        pending.append((sample, True if moving is None else bool(moving())))  # deque.append: thread-safe
        if len(pending) >= self.PENDING_MAX:
            self._work_off()

    def push_many(self, samples: Iterable[GyroSample]) -> None:
        """:meth:`push` each sample in order."""
        for sample in samples:
            self.push(sample)

    def _work_off(self) -> None:
        """The queued samples, in arrival order: stuck detector, counters, integrator."""
        pending = self._pending
        if not pending:
            return
        with self._lock:
            stuck = self._stuck
            observe = stuck.observe_moving if stuck is not None else None
            add = self._integrator.add
            delay_s = self.delay_s
            popleft = pending.popleft
            while pending:
                sample, moving = popleft()
                t_s = sample.t_s
                if observe is not None:
                    observe(t_s, sample.counts, moving)
                self._received += 1
                if sample.saturated:
                    self._last_rate_rad_s = None
                    self._saturated += 1
                    continue
                rate = self._last_rate_rad_s = sample.rate_rad_s
                t_signal = t_s - delay_s
                add(t_signal, rate)
                self._last_arrival_s = t_s
                self._last_signal_s = t_signal

    # -- what the feed says (each read works the queue off first) ------------------------------
    @property
    def stuck(self) -> Any:
        """The :class:`~firmware_bridge.runtime.watchdogs.StuckDetector` fed the raw counts (or None)."""
        self._work_off()
        return self._stuck

    @stuck.setter
    def stuck(self, detector: Any) -> None:
        self._work_off()
        self._stuck = detector

    @property
    def last_arrival_s(self) -> float | None:
        self._work_off()
        return self._last_arrival_s

    @property
    def last_signal_s(self) -> float | None:
        self._work_off()
        return self._last_signal_s

    @property
    def received(self) -> int:
        self._work_off()
        return self._received

    @property
    def saturated(self) -> int:
        self._work_off()
        return self._saturated

    @property
    def last_rate_rad_s(self) -> float | None:
        self._work_off()
        return self._last_rate_rad_s

    def integrate(self, t0_s: float, t1_s: float) -> Any:
        self._work_off()
        with self._lock:
            return self._integrator.integrate(t0_s, t1_s)

    def discard_before(self, t_s: float) -> None:
        """Forget samples older than ``t_s`` (after the gyro null was re-calibrated)."""
        self._work_off()
        with self._lock:
            self._integrator.discard_before(t_s)


class CompassFeed:
    """The newest compass reading; each reading is handed to the filter once."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: CompassSample | None = None
        self._used_counter: int | None = None
        self.last_arrival_s: float | None = None
        self.received = 0
        self.stuck: Any = None  # a watchdogs.StuckDetector, fed the bearing in 0.1 deg (the raw word)
        self._listeners: list[Callable[[CompassSample], None]] = []

    def push(self, sample: CompassSample) -> None:
        if self.stuck is not None:
            self.stuck.observe(sample.t_s, round(sample.bearing_deg * 10))
        with self._lock:
            self._latest = sample
            self.last_arrival_s = sample.t_s
            self.received += 1
        for listener in self._listeners:
            listener(sample)

    def add_listener(self, fn: Callable[[CompassSample], None]) -> None:
        """Call ``fn`` with every sample pushed (after the feed holds it), as the robot's and the
        gyro sources' ``add_listener`` do."""
        self._listeners.append(fn)

    def subscribe(self, fn: Callable[[CompassSample], None]) -> Callable[[], None]:
        """:meth:`add_listener` for a while: returns the call that removes ``fn`` again."""
        self._listeners.append(fn)
        return lambda: self._listeners.remove(fn)

    def take_fresh(self, now_s: float, stale_after_s: float) -> CompassSample | None:
        with self._lock:
            s = self._latest
            if s is None or s.counter == self._used_counter or now_s - s.t_s > stale_after_s:
                return None
            self._used_counter = s.counter
            return s
