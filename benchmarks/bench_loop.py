"""Benchmark of the real-time loop: the whole daemon on emulated devices, real clock.

Each case runs ``run_daemon`` (emulated rig on the RealClock in this process,
the robot driving the rectangle, JSON-lines estimates to ``os.devnull`` through
the threaded sink) and, once the ticks run, measures for ``seconds``:

* tick lateness (start of the tick - its absolute deadline) p50/p99/max and the
  tick's compute time, from the scheduler's own statistics;
* CPU use: process CPU time (``resource.getrusage``) over wall time, in percent
  of one core, minus the CPU of the background load thread when there is one
  (that thread measures its own ``time.thread_time``): ``cpu_pct``, daemon and
  emulators together. The emulated devices run in the same process, so it is
  split (``daemon_cpu_pct`` + ``emulator_cpu_pct``): emulator work is what the
  emulators' own clock callbacks take (controller, SIPs, compass updates, world;
  timed per callback by the benchmark's instrumented RealClock, handed to
  ``run_daemon``) plus the time inside the
  emulated I2C bus (the ADS1115 and CRS03 and CMPS03 models behind each read;
  on a robot that is the kernel's i2c-dev); everything else is the daemon's,
  including the clock-events thread's wake-ups. Per-thread figures
  (``threads_cpu_pct``) come from ``/proc/self/task/<tid>/schedstat`` (the
  scheduler's exact run time; ``stat``'s utime/stime are tick-sampled, which
  misses or over-counts short periodic wake-ups) where it exists.
* the clock-events thread's wake-ups a second: the clock's own count
  (``clock_wakeups_per_s``) and, independently, how often the kernel put that
  thread on a CPU (``events_thread_runs_per_s``, schedstat's third field).
* with ``accel`` (``[accel] enabled``, the emulated ADXL345 at 100 Hz on the
  I2C bus): the accelerometer reader thread's CPU (``reader-accel``, exact from
  schedstat), the part of it spent inside the emulated bus (the ADXL345's
  register file: on a robot the kernel's i2c-dev), and the rest, what the
  daemon itself spends reading the FIFO (``accel_fifo_cpu_pct``: the driver's
  drains (one a tick at 10 Hz and 100 Hz), the feed, the stuck detector, the thread's wake-ups).

Cases (``--matrix``)::

    baseline            default scheduling, gc on, no load
    load=cpu            a CPU-bound pure-Python thread in the same process (the GIL)
    load=cpu si=1ms     ... with sys.setswitchinterval(0.001)      (default 5 ms)
    load=cpu si=0.2ms   ... with sys.setswitchinterval(0.0002)
    load=alloc          a thread making cyclic garbage (gc collections stop every thread)
    load=alloc gc=off   ... with gc.disable() for the run
    load=alloc gc=freeze ... gc.freeze() after start-up (long-lived objects out of the young scans)
    fifo                SCHED_FIFO 50 for the tick thread, where permitted (else it says why)

    python3 benchmarks/bench_loop.py [--seconds 60] [--rates 50,100] [--matrix]
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import resource
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from firmware_bridge.config import BridgeConfig, default_config
from firmware_bridge.runtime.clock import RealClock, TimerHandle
from firmware_bridge.runtime.daemon import own_grid_offset_s, run_daemon

__all__ = ["LoopCase", "bench_loop", "default_matrix", "main"]

_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


@dataclass(frozen=True)
class LoopCase:
    rate_hz: float = 50.0
    seconds: float = 60.0
    load: str = "none"  # "none" | "cpu" | "alloc"
    switch_interval_s: float | None = None  # None = leave Python's (5 ms)
    gc_mode: str = "on"  # "on" | "off" | "freeze"
    fifo_priority: int = 0
    mcap: bool = False  # also the MCAP sink (ROS 2 messages of every record and raw sample) to a temp file
    accel: bool = False  # [accel] enabled: the emulated ADXL345 read by its reader (the FIFO's cost)

    def __post_init__(self) -> None:
        if self.load not in ("none", "cpu", "alloc"):
            raise ValueError(f"load must be none, cpu or alloc, got {self.load!r}")
        if self.gc_mode not in ("on", "off", "freeze"):
            raise ValueError(f"gc_mode must be on, off or freeze, got {self.gc_mode!r}")
        if not self.seconds > 0:
            raise ValueError(f"seconds must be > 0, got {self.seconds!r}")

    @property
    def label(self) -> str:
        parts = [f"{self.rate_hz:g} Hz"]
        if self.load != "none":
            parts.append(f"load={self.load}")
        if self.switch_interval_s is not None:
            parts.append(f"si={self.switch_interval_s * 1e3:g}ms")
        if self.gc_mode != "on":
            parts.append(f"gc={self.gc_mode}")
        if self.fifo_priority:
            parts.append(f"fifo={self.fifo_priority}")
        if self.mcap:
            parts.append("mcap")
        if self.accel:
            parts.append("accel")
        return " ".join(parts)


def _thread_cpu_s(native_id: int | None) -> float | None:
    """CPU time of one thread of this process, from /proc (Linux); None elsewhere.

    ``schedstat``'s first field (ns on the CPU, exact); ``stat``'s utime + stime
    (tick-sampled) where schedstat is missing.
    """
    if native_id is None:
        return None
    try:
        with open(f"/proc/self/task/{native_id}/schedstat", encoding="ascii") as f:
            return int(f.read().split()[0]) / 1e9
    except (OSError, ValueError, IndexError):
        pass
    try:
        with open(f"/proc/self/task/{native_id}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # fields 14, 15 of stat(5)


def _thread_runs(native_id: int | None) -> int | None:
    """How many times a thread of this process was put on a CPU (schedstat's third field; Linux), or None."""
    if native_id is None:
        return None
    try:
        with open(f"/proc/self/task/{native_id}/schedstat", encoding="ascii") as f:
            return int(f.read().split()[2])
    except (OSError, ValueError, IndexError):
        return None


def _threads_by_name() -> dict[str, int | None]:
    return {t.name: t.native_id for t in threading.enumerate()}


class _Load(threading.Thread):
    """Background work in the same process: pure-Python arithmetic, or cyclic garbage for the gc."""

    def __init__(self, kind: str) -> None:
        super().__init__(name=f"bench-load-{kind}", daemon=True)
        self.kind = kind
        self.stop = threading.Event()
        self.cpu_s = 0.0
        self.iterations = 0

    def run(self) -> None:
        t0 = time.thread_time()
        n = 0
        while not self.stop.is_set():
            if self.kind == "cpu":
                x = 0
                for i in range(20_000):
                    x += i * i
            else:
                for _ in range(2_000):
                    a: list[Any] = []
                    a.append(a)  # a reference cycle: only the cyclic gc frees it
            n += 1
        self.iterations = n
        self.cpu_s = time.thread_time() - t0


class _GcWatch:
    """Counts the cyclic collections and their longest pause (gc.callbacks)."""

    def __init__(self) -> None:
        self.collections = 0
        self.max_pause_s = 0.0
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.collections += 1
            self.max_pause_s = max(self.max_pause_s, time.perf_counter() - self._t0)


class _AccountingClock(RealClock):
    """The daemon's real clock, timing each clock callback per top-level package while ``account`` is set.

    ``cpu_s_by_package``: ``time.thread_time`` spent in the callbacks of
    ``"emulators"`` vs ``"firmware_bridge"`` (the package of the callback's module).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.account = False
        self.cpu_s_by_package: dict[str, float] = {}

    def _timed(self, fn: Callable[[], None]) -> Callable[[], None]:
        package = (getattr(fn, "__module__", None) or "?").split(".", 1)[0]

        def timed() -> None:
            if not self.account:
                fn()
                return
            t0 = time.thread_time()
            try:
                fn()
            finally:
                self.cpu_s_by_package[package] = self.cpu_s_by_package.get(package, 0.0) + time.thread_time() - t0

        return timed

    def call_at(self, t_s: float, fn: Callable[[], None]) -> TimerHandle:
        return super().call_at(t_s, self._timed(fn))

    def call_every(self, period_s: float, fn: Callable[[], None], *, first_s: float | None = None) -> TimerHandle:
        return super().call_every(period_s, self._timed(fn), first_s=first_s)


class _EmulatorMeter:
    """CPU the emulated devices take during the measured span, and the clock's wake-ups.

    The accounting clock times each clock callback per package; the emulated
    I2C bus times its transfers. Both are switched on only here.
    """

    def __init__(self, clock: _AccountingClock, station: Any) -> None:
        self.clock = clock
        rig = getattr(station, "rig", None)
        self.bus = getattr(rig, "i2c", None) if rig is not None else None
        self.clock.account = True
        self._cb0 = self.clock.cpu_s_by_package.get("emulators", 0.0)
        self._wake0 = self.clock.wakeups
        self._wakes = 0
        self.bus_by_thread_s: dict[str, float] = {}
        if self.bus is not None:
            self.bus.account_cpu = True
            self._bus0 = self.bus.cpu_s
            self._by_thread0 = dict(self.bus.cpu_s_by_thread)

    def stop(self) -> float:
        cb = self.clock.cpu_s_by_package.get("emulators", 0.0) - self._cb0
        self._wakes = self.clock.wakeups - self._wake0
        self.clock.account = False
        bus = 0.0
        if self.bus is not None:
            bus = self.bus.cpu_s - self._bus0
            self.bus.account_cpu = False
            self.bus_by_thread_s = {k: v - self._by_thread0.get(k, 0.0) for k, v in self.bus.cpu_s_by_thread.items()}
        return cb + bus

    def wakeups_per_s(self, wall_s: float) -> float:
        return self._wakes / wall_s


def _config(case: LoopCase) -> BridgeConfig:
    cfg = default_config()
    return cfg.replace(
        scheduler=replace(cfg.scheduler, rate_hz=case.rate_hz, fifo_priority=case.fifo_priority),
        gyro=replace(cfg.gyro, null_calibration_s=0.5),
        sinks=replace(cfg.sinks, status_period_s=0.0),
        accel=replace(cfg.accel, enabled=case.accel, lever_arm_m=[0.10, 0.0, 0.05]),
    )


def bench_loop(case: LoopCase) -> dict[str, Any]:
    """Run one case; lateness percentiles, compute time and CPU use over the measured span."""
    cfg = _config(case)
    stop = threading.Event()
    started = threading.Event()
    seen: dict[str, Any] = {}

    def on_started(station: Any) -> None:
        seen["station"] = station
        started.set()

    old_si = sys.getswitchinterval()
    gc_was_enabled = gc.isenabled()
    result: dict[str, Any] = {"case": case.label, "rate_hz": case.rate_hz}
    tmp = tempfile.TemporaryDirectory() if case.mcap else None
    mcap = os.path.join(tmp.name, "loop.mcap") if tmp is not None else None
    clock = _AccountingClock(grid_offset_s=own_grid_offset_s())
    daemon = threading.Thread(target=lambda: seen.__setitem__("code", run_daemon(
        cfg, out=os.devnull, stop_event=stop, install_signals=False, on_started=on_started,
        duration_s=case.seconds + 60.0, mcap=mcap, clock=clock)), name="bench-daemon", daemon=True)
    load = _Load(case.load) if case.load != "none" else None
    watch = _GcWatch()
    try:
        if case.switch_interval_s is not None:
            sys.setswitchinterval(case.switch_interval_s)
        daemon.start()
        if not started.wait(60.0):
            raise RuntimeError("the daemon did not start its ticks within 60 s")
        if case.gc_mode == "off":
            gc.disable()
        elif case.gc_mode == "freeze":
            gc.freeze()
        gc.callbacks.append(watch)
        if load is not None:
            load.start()
        station = seen["station"]
        names = _threads_by_name()
        meter = _EmulatorMeter(clock, station)
        threads0 = {name: _thread_cpu_s(tid) for name, tid in names.items()}
        runs0 = _thread_runs(names.get("clock-events"))
        ticks0 = station.scheduler.ticks
        accel0 = station.accel_feed.received if station.accel_feed is not None else 0
        drains0 = station.accel.stats["polls"] if station.accel is not None else 0
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        wall0 = time.monotonic()
        stop.wait(case.seconds)  # the measured span (stop is only set below)
        wall_s = time.monotonic() - wall0
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        # threads started during the span (the mission) count from zero
        threads1 = {name: _thread_cpu_s(tid) for name, tid in {**names, **_threads_by_name()}.items()}
        for name in threads1.keys() - threads0.keys():
            threads0[name] = 0.0
        emulator_cpu_s = meter.stop()
        runs1 = _thread_runs(names.get("clock-events"))
        tick_cpu0, events_cpu0 = threads0.get(station.scheduler.name), threads0.get("clock-events")
        tick_cpu1, events_cpu1 = threads1.get(station.scheduler.name), threads1.get("clock-events")
        threads_pct = {name: round(100.0 * (threads1[name] - c0) / wall_s, 3) for name, c0 in threads0.items()
                       if c0 is not None and threads1.get(name) is not None and not name.startswith("bench-load")}
        ticks = station.scheduler.ticks - ticks0
        if load is not None:
            load.stop.set()
            load.join()
        summary = station.scheduler.stats.summary().to_dict()
        process_cpu_s = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        load_cpu_s = load.cpu_s if load is not None else 0.0
        daemon_cpu_s = process_cpu_s - load_cpu_s
        result.update(
            seconds=wall_s, ticks=ticks, expected_ticks=round(wall_s * case.rate_hz),
            lateness_p50_ms=summary["lateness_p50_ms"], lateness_p99_ms=summary["lateness_p99_ms"],
            lateness_max_ms=summary["lateness_max_ms"], compute_p50_ms=summary["compute_p50_ms"],
            compute_p99_ms=summary["compute_p99_ms"], overruns=summary["overruns"],
            skipped_ticks=summary["skipped_ticks"],
            cpu_pct=100.0 * daemon_cpu_s / wall_s, process_cpu_pct=100.0 * process_cpu_s / wall_s,
            load_cpu_pct=100.0 * load_cpu_s / wall_s,
            emulator_cpu_pct=100.0 * emulator_cpu_s / wall_s,
            daemon_cpu_pct=100.0 * (daemon_cpu_s - emulator_cpu_s) / wall_s,
            threads_cpu_pct=threads_pct,
            clock_wakeups_per_s=meter.wakeups_per_s(wall_s),
            events_thread_runs_per_s=None if runs0 is None or runs1 is None else (runs1 - runs0) / wall_s,
            tick_thread_cpu_pct=None if tick_cpu0 is None or tick_cpu1 is None
            else 100.0 * (tick_cpu1 - tick_cpu0) / wall_s,
            events_thread_cpu_pct=None if events_cpu0 is None or events_cpu1 is None
            else 100.0 * (events_cpu1 - events_cpu0) / wall_s,
            realtime=dict(station.scheduler.realtime_result),
            gc_collections=watch.collections, gc_max_pause_ms=watch.max_pause_s * 1e3,
        )
        if case.accel:
            reader_pct = threads_pct.get("reader-accel")
            bus_pct = 100.0 * meter.bus_by_thread_s.get("reader-accel", 0.0) / wall_s
            result.update(accel_reader_cpu_pct=reader_pct, accel_bus_cpu_pct=bus_pct,
                          accel_fifo_cpu_pct=None if reader_pct is None else reader_pct - bus_pct,
                          accel_samples_per_s=(station.accel_feed.received - accel0) / wall_s,
                          accel_drains_per_s=(station.accel.stats["polls"] - drains0) / wall_s)
    finally:
        if watch in gc.callbacks:
            gc.callbacks.remove(watch)
        stop.set()
        if load is not None and load.is_alive():
            load.stop.set()
            load.join()
        daemon.join(30.0)
        sys.setswitchinterval(old_si)
        if case.gc_mode == "freeze":
            gc.unfreeze()
        if gc_was_enabled:
            gc.enable()
        if tmp is not None:
            if mcap is not None and os.path.exists(mcap):
                result["mcap_bytes"] = os.path.getsize(mcap)
            tmp.cleanup()
    result["exit_code"] = seen.get("code")
    return result


def default_matrix(rates: tuple[float, ...] = (50.0, 100.0), seconds: float = 60.0, *,
                   full: bool = True) -> list[LoopCase]:
    cases: list[LoopCase] = []
    for rate in rates:
        cases.append(LoopCase(rate, seconds))
        if not full:
            continue
        cases += [LoopCase(rate, seconds, load="cpu"),
                  LoopCase(rate, seconds, load="cpu", switch_interval_s=0.001),
                  LoopCase(rate, seconds, load="cpu", switch_interval_s=0.0002),
                  LoopCase(rate, seconds, load="alloc"),
                  LoopCase(rate, seconds, load="alloc", gc_mode="off"),
                  LoopCase(rate, seconds, load="alloc", gc_mode="freeze"),
                  LoopCase(rate, seconds, fifo_priority=50)]
    return cases


def _fmt(r: dict[str, Any]) -> str:
    rt = ", ".join(f"{k}: {v}" for k, v in r["realtime"].items())
    tick_cpu = "-" if r["tick_thread_cpu_pct"] is None else f"{r['tick_thread_cpu_pct']:.2f}"
    own = "-" if r.get("daemon_cpu_pct") is None else f"{r['daemon_cpu_pct']:.2f}"
    emu = "-" if r.get("emulator_cpu_pct") is None else f"{r['emulator_cpu_pct']:.2f}"
    return (f"{r['case']:<28} {r['ticks']:>6} {r['lateness_p50_ms']:>7.3f} {r['lateness_p99_ms']:>7.3f} "
            f"{r['lateness_max_ms']:>8.2f} {r['compute_p99_ms']:>8.3f} {r['overruns']:>5} "
            f"{r['cpu_pct']:>6.2f} {own:>6} {emu:>6} {tick_cpu:>6} {r['gc_collections']:>5} "
            f"{r['gc_max_pause_ms']:>6.2f}  {rt}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="measured span per case (default 60)")
    parser.add_argument("--rates", default="50,100", help="comma-separated tick rates (Hz)")
    parser.add_argument("--matrix", action="store_true",
                        help="also the load / switch-interval / gc / SCHED_FIFO cases at each rate")
    parser.add_argument("--mcap", action="store_true", help="also each rate with the MCAP sink (the ros extra)")
    parser.add_argument("--accel", action="store_true",
                        help="also each rate with the accelerometer read ([accel] enabled): the FIFO's cost")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    rates = tuple(float(r) for r in args.rates.split(","))
    print(f"{'case':<28} {'ticks':>6} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>8} {'comp p99':>8} {'over':>5} "
          f"{'cpu %':>6} {'own %':>6} {'emu %':>6} {'tick %':>6} {'gc n':>5} {'gc ms':>6}  "
          "(lateness; cpu = process minus load thread = own (daemon) + emu (emulated devices))")
    cases = default_matrix(rates, args.seconds, full=args.matrix)
    if args.mcap:
        cases += [LoopCase(rate, args.seconds, mcap=True) for rate in rates]
    if args.accel:
        cases += [LoopCase(rate, args.seconds, accel=True) for rate in rates]
    for case in cases:
        r = bench_loop(case)
        print(_fmt(r), flush=True)
        if case.accel and r.get("accel_fifo_cpu_pct") is not None:
            print(f"{'':<28} accel reader {r['accel_reader_cpu_pct']:.3f} % = in the emulated bus "
                  f"{r['accel_bus_cpu_pct']:.3f} % + reading the FIFO {r['accel_fifo_cpu_pct']:.3f} % "
                  f"({r['accel_samples_per_s']:.0f} samples/s in {r['accel_drains_per_s']:.1f} drains/s)",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
