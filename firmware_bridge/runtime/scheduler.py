"""The fixed-rate loop that runs the filter tick.

On the robot it is a named thread with absolute deadlines: ``due += period``
and sleep only what remains, so jitter does not accumulate into drift (the
pattern of python-can's ``ThreadBasedCyclicSendTask``). When a tick runs late
by more than a period, the missed deadlines are *skipped* (counted, never
burst), and a warning is logged at most every ``warn_interval_s``. The loop
stops by a ``threading.Event``; an exception in the tick is kept in
``last_exception``, logged, counted, and the loop goes on (a robot's navigation
must not die of one bad tick) unless ``stop_on_error`` is set.

The same tick code runs stepped on a simulated clock for tests and
``simulate``: :meth:`FixedRateScheduler.attach_simulated` registers the tick
as a periodic event of a :class:`~firmware_bridge.runtime.clock.SimClock`.

The daemon's real clock puts periodic callbacks on the grid of their period
(``RealClock(grid_offset_s=...)``, see :mod:`firmware_bridge.runtime.clock`),
so that the 100 Hz gyro reads, the emulated controller, SIPs and compass share
the wake-ups of the ``clock-events`` thread.
The tick thread's deadlines can then sit half a grid step away from those
instants (``FixedRateScheduler(phase_s=...)``), where the event thread is idle.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from firmware_bridge.runtime.clock import Clock, SimClock, TimerHandle
from firmware_bridge.runtime.realtime import RealtimePolicy, apply_realtime
from firmware_bridge.runtime.timing import TimingStats

log = logging.getLogger(__name__)

__all__ = ["Tick", "FixedRateScheduler", "MAX_RATE_HZ"]

MAX_RATE_HZ = 100.0


@dataclass(frozen=True, slots=True)
class Tick:
    """What each tick is told: its number, its deadline and when it really started."""

    index: int
    due_s: float
    started_s: float
    period_s: float


class FixedRateScheduler:
    """Call ``tick(Tick)`` at ``rate_hz`` on absolute deadlines."""

    def __init__(self, tick: Callable[[Tick], None], *, rate_hz: float = 10.0, clock: Clock,
                 name: str = "ikf-tick", realtime: RealtimePolicy | None = None,
                 stop_on_error: bool = False, warn_interval_s: float = 5.0,
                 phase_s: float | None = None) -> None:
        """``phase_s`` (real thread only): deadlines at whole multiples of the period on the
        monotonic clock plus ``phase_s``, instead of one period after the start."""
        if not 0 < rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}], got {rate_hz!r}")
        if phase_s is not None and not 0.0 <= phase_s < 1.0 / rate_hz:
            raise ValueError(f"phase_s must be in [0, period), got {phase_s!r}")
        self.phase_s = phase_s
        self._tick = tick
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.clock = clock
        self.name = name
        self.realtime = realtime
        self.stop_on_error = stop_on_error
        self.warn_interval_s = warn_interval_s
        self.stats = TimingStats()
        self.errors = 0
        self.last_exception: BaseException | None = None
        self.realtime_result: dict[str, str] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._index = 0
        self._last_warn_s = -1e18
        self._sim_handle: TimerHandle | None = None
        self._next_due_s: float | None = None

    # -- one tick, shared by both modes ----------------------------------------
    def _run_one(self, due_s: float) -> None:
        started = self.clock.now()
        self.stats.lateness_s.add(max(0.0, started - due_s))
        info = Tick(self._index, due_s, started, self.period_s)
        self._index += 1
        t0 = time.perf_counter()
        try:
            self._tick(info)
        except Exception as exc:
            self.errors += 1
            self.last_exception = exc
            log.exception("tick %d failed", info.index)
            if self.stop_on_error:
                self._stop.set()
        finally:
            self.stats.compute_s.add(time.perf_counter() - t0)

    # -- real thread -------------------------------------------------------------
    def start(self) -> None:
        if self.clock.simulated:
            raise ValueError("use attach_simulated() with a SimClock; start() runs a real thread")
        if self._thread is not None:
            raise RuntimeError("scheduler already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name=self.name, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        if self.realtime is not None:
            self.realtime_result = apply_realtime(self.realtime)
        period = self.period_s
        due = self.clock.now() + period
        if self.phase_s is not None:  # on the grid k * period + phase, the first one a period or more away
            due = (int((due - self.phase_s) // period) + 1) * period + self.phase_s
        while not self._stop.is_set():
            self._next_due_s = due
            remaining = due - self.clock.now()
            if remaining > 0 and self._stop.wait(remaining):
                break
            self._run_one(due)
            due += period
            now = self.clock.now()
            if now >= due:
                # The tick (or the OS) made us late: skip the missed deadlines, never burst.
                missed = int((now - due) // period) + 1
                self.stats.overruns += 1
                self.stats.skipped_ticks += missed
                due += missed * period
                if now - self._last_warn_s >= self.warn_interval_s:
                    self._last_warn_s = now
                    log.warning("%s missed its %.0f Hz rate: %d tick(s) skipped (%d overruns so far)",
                                self.name, self.rate_hz, missed, self.stats.overruns)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the loop to stop after the tick in progress, and wait for it."""
        self._stop.set()
        if self._sim_handle is not None:
            self._sim_handle.cancel()
            self._sim_handle = None
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("%s did not stop within %.1f s", self.name, timeout_s)
            self._thread = None

    @property
    def next_due_s(self) -> float | None:
        """The deadline of the next tick on this scheduler's clock, or None while the ticks do not run
        (what the accelerometer's drains lead: :mod:`firmware_bridge.runtime.accel_drain`)."""
        if self._stop.is_set():
            return None
        return self._next_due_s

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def ticks(self) -> int:
        return self._index

    # -- simulated clock ------------------------------------------------------------
    def attach_simulated(self, clock: SimClock | None = None) -> None:
        """Run the ticks as periodic events of a simulated clock (lockstep)."""
        clock = clock or self.clock  # type: ignore[assignment]
        if not isinstance(clock, SimClock):
            raise ValueError("attach_simulated needs a SimClock")
        self.clock = clock
        first = clock.now() + self.period_s
        self._next_due_s = first

        def fire() -> None:
            if self._stop.is_set():
                return
            due = self._next_due_s
            assert due is not None  # set above, and only ever advanced
            self._next_due_s = due + self.period_s
            self._run_one(due)

        self._sim_handle = clock.call_every(self.period_s, fire, first_s=first)

