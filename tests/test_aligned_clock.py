"""AlignedClock: periodic callbacks on the grid of their period share wake-ups; the tick's phase."""

from __future__ import annotations

import threading

import pytest

from firmware_bridge.runtime.clock import RealClock
from firmware_bridge.runtime.scheduler import AlignedClock, FixedRateScheduler


def test_harmonic_timers_fire_together_on_their_own_grids():
    clock = AlignedClock(RealClock(), offset_s=0.0037)
    fired: dict[str, list[tuple[int, int]]] = {"10ms": [], "20ms": [], "100ms": []}
    enough = threading.Event()

    def recorder(name: str, period_ns: int):
        def fn() -> None:
            fired[name].append((clock.wakeups, (clock.now_ns() - 3_700_000) // period_ns))
            if len(fired["100ms"]) >= 4:
                enough.set()
        return fn

    try:
        for name, period_s in (("10ms", 0.01), ("20ms", 0.02), ("100ms", 0.1)):
            clock.call_every(period_s, recorder(name, int(period_s * 1e9)))
        assert enough.wait(10.0)
    finally:
        clock.close()
    wakes_10 = {w for w, _ in fired["10ms"]}
    # every 20 ms and 100 ms call ran in a wake-up that also ran the 10 ms timer: no wake-up of their own
    assert {w for w, _ in fired["20ms"]} <= wakes_10
    assert {w for w, _ in fired["100ms"]} <= wakes_10
    assert clock.wakeups <= len(fired["10ms"]) + 1
    # due at whole multiples of the period: each call lands in a later grid cell than the one before
    for name in fired:
        cells = [c for _, c in fired[name]]
        assert all(b > a for a, b in zip(cells, cells[1:])), name
    assert len(fired["20ms"]) >= 10 and len(fired["10ms"]) >= 25


def test_cancel_first_s_and_a_failing_callback():
    clock = AlignedClock(RealClock())
    calls = {"good": 0, "cancelled": 0, "bad": 0, "phased": 0}
    done = threading.Event()

    def good() -> None:
        calls["good"] += 1
        if calls["good"] >= 20:
            done.set()

    def bad() -> None:
        calls["bad"] += 1
        raise RuntimeError("boom")

    def cancelled() -> None:
        calls["cancelled"] += 1
        handle.cancel()

    try:
        clock.call_every(0.01, good)
        clock.call_every(0.01, bad)
        handle = clock.call_every(0.01, cancelled)
        phased = clock.call_every(0.05, lambda: calls.__setitem__("phased", calls["phased"] + 1),
                                  first_s=clock.now() + 0.013)  # its own phase: the wrapped clock's timer
        assert done.wait(10.0)
        phased.cancel()
    finally:
        clock.close()
    assert calls["cancelled"] == 1
    assert calls["bad"] >= 15  # it kept being called, and the others ran after it failed
    assert isinstance(clock.last_exception, RuntimeError)
    assert calls["phased"] >= 1
    with pytest.raises(ValueError):
        clock.call_every(0.0, good)


def test_tick_deadlines_sit_at_the_phase_of_the_grid():
    clock = AlignedClock(RealClock())
    dues: list[float] = []
    enough = threading.Event()

    def tick(t) -> None:
        dues.append(t.due_s)
        if len(dues) >= 5:
            enough.set()

    sched = FixedRateScheduler(tick, rate_hz=50.0, clock=clock, phase_s=0.005)
    try:
        sched.start()
        assert enough.wait(10.0)
    finally:
        sched.stop()
        clock.close()
    for due in dues:
        cycles = (due - 0.005) / 0.02
        assert cycles == pytest.approx(round(cycles), abs=1e-6)
    assert all(b - a == pytest.approx(0.02, abs=1e-9) for a, b in zip(dues, dues[1:]))
    with pytest.raises(ValueError, match="phase_s"):
        FixedRateScheduler(tick, rate_hz=50.0, clock=clock, phase_s=0.02)
