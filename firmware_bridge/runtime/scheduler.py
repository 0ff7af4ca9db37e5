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

:class:`AlignedClock` is the real clock as the daemon hands it out: each
periodic callback is put on the absolute grid of its own period (due at whole
multiples of ``period`` on the monotonic clock), so that callbacks with
harmonic periods fall due at the same instants and share one wake-up of the
``clock-events`` thread::

    100 Hz gyro read   |    |    |    |    |    |    |    |    |    |    |
     50 Hz controller  |         |         |         |         |         |
     10 Hz SIP, compass|                                                 |
                       0        20        40        60        80       100 ms
    wake-ups: 100 a second instead of 100 + 50 + 10 + 10 (one timed wake-up
    of a Python thread costs 20-40 us of CPU on a small machine)

The tick thread's deadlines can then sit half a grid step away from those
instants (``FixedRateScheduler(phase_s=...)``), where the event thread is idle.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from firmware_bridge.runtime.clock import Clock, RealClock, SimClock, TimerHandle
from firmware_bridge.runtime.realtime import RealtimePolicy, apply_realtime
from firmware_bridge.runtime.timing import TimingStats

log = logging.getLogger(__name__)

__all__ = ["Tick", "FixedRateScheduler", "MAX_RATE_HZ", "AlignedClock"]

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
        state = {"due": first}

        def fire() -> None:
            if self._stop.is_set():
                return
            due = state["due"]
            state["due"] = due + self.period_s
            self._run_one(due)

        self._sim_handle = clock.call_every(self.period_s, fire, first_s=first)


class _AlignedTimer:
    __slots__ = ("due_ns", "period_ns", "fn", "cancelled")

    def __init__(self, due_ns: int, period_ns: int, fn: Callable[[], None]) -> None:
        self.due_ns = due_ns
        self.period_ns = period_ns
        self.fn = fn
        self.cancelled = False


class AlignedClock:
    """A :class:`RealClock` whose periodic callbacks are due at whole multiples of their period
    (plus ``offset_s``).

    Everything but ``call_every`` without ``first_s`` goes to the wrapped clock
    unchanged. Those periodic timers live in this object's own heap; one
    one-shot event of the wrapped clock is armed for the earliest instant due,
    and when it fires every timer due by then runs, in ``(due, registration)``
    order, on the ``clock-events`` thread. A timer that fell behind skips the
    calls it missed (never bursts), as the wrapped clock's own periodic timers
    do; a callback that raises is logged and kept in ``last_exception``.

    ``account_cpu = True`` (benchmarks) times each callback with
    ``time.thread_time`` and sums it per top-level package of the callback
    (``cpu_s_by_package``: ``"emulators"`` vs ``"firmware_bridge"``).
    """

    simulated = False

    def __init__(self, base: RealClock | None = None, *, offset_s: float = 0.0) -> None:
        """``offset_s``: the grid is ``offset_s + k * period`` (a process's own offset keeps it off
        the instants of another process on the same grid: the monotonic clock is system-wide)."""
        if not 0.0 <= offset_s < 1.0:
            raise ValueError(f"offset_s must be in [0, 1), got {offset_s!r}")
        self.base = base if base is not None else RealClock()
        self.offset_ns = int(round(offset_s * 1e9))
        self._lock = threading.Lock()
        self._heap: list[tuple[int, int, _AlignedTimer]] = []
        self._seq = itertools.count()
        # the one armed event of the wrapped clock: when it is due, its handle, its token (an event
        # re-armed earlier is cancelled; one already running when that happened sees a stale token)
        self._armed_ns: int | None = None
        self._armed_handle: TimerHandle | None = None
        self._token = 0
        self._closed = False
        self.wakeups = 0  # events of the wrapped clock this object ran (tests, benchmarks)
        self.last_exception: BaseException | None = None
        self.account_cpu = False
        self.cpu_s_by_package: dict[str, float] = {}

    # -- the wrapped clock ---------------------------------------------------------
    def now(self) -> float:
        return self.base.now()

    def now_ns(self) -> int:
        return self.base.now_ns()

    def sleep(self, seconds: float) -> None:
        self.base.sleep(seconds)

    def sleep_until(self, t_s: float) -> None:
        self.base.sleep_until(t_s)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float | None,
                 condition: threading.Condition | None = None) -> bool:
        return self.base.wait_for(predicate, timeout_s, condition)

    def call_at(self, t_s: float, fn: Callable[[], None]) -> TimerHandle:
        return self.base.call_at(t_s, fn)

    # -- aligned periodic timers ---------------------------------------------------
    def call_every(self, period_s: float, fn: Callable[[], None], *, first_s: float | None = None) -> TimerHandle:
        if period_s <= 0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        if first_s is not None:  # the caller chose its phase: keep it
            return self.base.call_every(period_s, fn, first_s=first_s)
        period_ns = int(round(period_s * 1e9))
        earliest_ns = self.base.now_ns() + period_ns - self.offset_ns
        due_ns = -(-earliest_ns // period_ns) * period_ns + self.offset_ns  # round up to the grid
        timer = _AlignedTimer(due_ns, period_ns, fn)
        with self._lock:
            if self._closed:
                raise RuntimeError("the clock is closed")
            heapq.heappush(self._heap, (timer.due_ns, next(self._seq), timer))
            self._arm()
        return TimerHandle(timer)  # type: ignore[arg-type]  # any object with .cancelled

    def _arm(self) -> None:
        """Make sure the wrapped clock fires at the earliest due instant (lock held)."""
        heap = self._heap
        while heap and heap[0][2].cancelled:
            heapq.heappop(heap)
        if not heap:
            return
        due_ns = heap[0][0]
        if self._armed_ns is None or due_ns < self._armed_ns:
            if self._armed_handle is not None:
                self._armed_handle.cancel()
            self._token += 1
            self._armed_ns = due_ns
            self._armed_handle = self.base.call_at(due_ns / 1e9, lambda token=self._token: self._fire(token))

    def _fire(self, token: int) -> None:
        due: list[_AlignedTimer] = []
        with self._lock:
            if token != self._token:
                return  # re-armed earlier meanwhile: the newer event runs what is due
            now_ns = self.base.now_ns()
            self.wakeups += 1
            self._armed_ns = None
            self._armed_handle = None
            heap = self._heap
            while heap and heap[0][0] <= now_ns:
                _, _, timer = heapq.heappop(heap)
                if timer.cancelled:
                    continue
                due.append(timer)
                timer.due_ns += timer.period_ns
                if timer.due_ns <= now_ns:  # fell behind: skip, never burst
                    timer.due_ns += ((now_ns - timer.due_ns) // timer.period_ns + 1) * timer.period_ns
                heapq.heappush(heap, (timer.due_ns, next(self._seq), timer))
            if not self._closed:
                self._arm()
        account = self.account_cpu
        for timer in due:
            if timer.cancelled:
                continue
            t0 = time.thread_time() if account else 0.0
            try:
                timer.fn()
            except Exception as exc:  # one failing callback must not starve the others
                self.last_exception = exc
                log.exception("clock callback %r failed", timer.fn)
            if account:
                package = (getattr(timer.fn, "__module__", None) or "?").split(".", 1)[0]
                self.cpu_s_by_package[package] = self.cpu_s_by_package.get(package, 0.0) + time.thread_time() - t0

    def close(self) -> None:
        """Drop every aligned timer and close the wrapped clock."""
        with self._lock:
            self._closed = True
            for _, _, timer in self._heap:
                timer.cancelled = True
            self._heap.clear()
        self.base.close()
