"""``firmware-bridge bench``: the performance figures, each beside its baseline, measured here.

Rows (issue "Performance"; noisy shared machines, so each figure is a ratio
against a baseline run in the same process, or a throughput with its baseline)::

    row            figure                               baseline / check beside it        target
    ikf_step       project us per IKF step              FilterPy, same model (1e-12)      ratio <= 0.5
    batched        filter-steps/s at N = 1000           N = 1, 10, 100 rows               >= 2e6 /s
    replay         capture s per wall s (1 h capture)   the live run that made it;        >= 500x
                                                        final estimate identical
    simulate       simulated s per wall s, one mode     all four modes; CPU time          >= 100x
    loop           tick lateness p99 at 50 Hz (ms)      SCHED_FIFO case                   < 1 ms
    loop-cpu       process CPU % of a core at 10 Hz     daemon / emulated devices split   < 5 %
                   (the emulators run in the process; the target is judged on the whole
                   process, and the daemon's own share is shown beside it)
    loop-accel     the accelerometer reader's CPU %     the loop-cpu case of the same run  < 1 %
                   at 10 Hz outside the emulated bus    (accel off): the process difference
                   (reading the ADXL345's FIFO)

The benchmark code lives in ``benchmarks/`` of a source checkout (loaded from
there by path; an installed wheel has no benchmarks: the command then exits 2 with one line).
FilterPy is a test extra: without it the ikf_step row says so instead of failing.

``run_benchmarks(quick)`` returns the JSON document (``--json``)::

    {"ikf_step": {"project_us": f, "filterpy_us": f|null, "ratio": f|null, ...},
     "batched": {"n": 1000, "steps_per_s": f}, "batched_all": [{"n", "steps_per_s"}, ...],
     "replay_x_realtime": f|null, "replay": {...}, "simulate_x_realtime": f, "simulate": {...},
     "loop": {"rate_hz": 50.0, "lateness_p99_ms": f, ...}, "loop_cases": [...], "errors": {row: why}}
"""

from __future__ import annotations

import importlib.util
import json
import logging
import math
import platform
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["Workload", "QUICK", "FULL", "run_benchmarks", "format_table", "bench_command"]

log = logging.getLogger(__name__)

_BENCH_DIR = Path(__file__).resolve().parents[1] / "benchmarks"


@dataclass(frozen=True)
class Workload:
    """How much each row runs (the figures get less noisy with more)."""

    ikf_steps: int = 4000
    batched_ns: tuple[int, ...] = (1, 10, 100, 1000)
    batched_steps: int = 200
    replay_laps: int = 48  # ~75 s per rectangle lap: 48 = one hour of capture
    simulate_repeats: int = 3
    simulate_all_modes: bool = True
    simulate_runs: int = 0  # >0: also time simulate_many with this many runs (all modes)
    loop_seconds: float = 20.0
    loop_rates_hz: tuple[float, ...] = (50.0,)
    loop_cpu_rate_hz: float = 10.0  # CPU use is judged at this rate
    loop_fifo: bool = True
    loop_mcap: bool = True  # also the CPU case with the MCAP sink (needs the ros extra)
    loop_accel: bool = True  # also the CPU case with the accelerometer read ([accel] enabled)
    ros_repeats: int = 3
    skip: tuple[str, ...] = field(default_factory=tuple)  # row names not to run


QUICK = Workload(ikf_steps=500, batched_steps=30, replay_laps=2, simulate_repeats=1, simulate_all_modes=False,
                 loop_seconds=3.0, loop_fifo=False, ros_repeats=1)
FULL = Workload(simulate_runs=100)


def _load(name: str) -> ModuleType:
    path = _BENCH_DIR / f"{name}.py"
    if not path.exists():
        raise FileNotFoundError(f"{path.name} not found: run from a source checkout (benchmarks/ holds the code)")
    module_name = f"_firmware_bridge_bench_{name}"
    if module_name in sys.modules:
        return sys.modules[module_name]
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def _row_ikf(w: Workload, out: dict[str, Any]) -> None:
    bench = _load("bench_ikf")
    r = bench.bench_ikf_step(w.ikf_steps)
    out["ikf_step"] = {"project_us": float(r["project_us"]),
                       "filterpy_us": None if r["filterpy_us"] is None else float(r["filterpy_us"]),
                       "ratio": None if r["ratio"] is None else float(r["ratio"]),
                       "max_diff": r.get("max_diff"), "note": r.get("note", "")}


def _row_batched(w: Workload, out: dict[str, Any]) -> None:
    bench = _load("bench_ikf")
    rows = [{"n": int(r["n"]), "steps_per_s": float(r["steps_per_s"])}
            for r in bench.bench_batched(w.batched_ns, w.batched_steps)]
    out["batched_all"] = rows
    out["batched"] = max(rows, key=lambda r: r["n"])


def _row_replay(w: Workload, out: dict[str, Any]) -> None:
    bench = _load("bench_replay")
    r = bench.run(w.replay_laps)
    out["replay"] = r
    out["replay_x_realtime"] = float(r["x_realtime"])


def _row_simulate(w: Workload, out: dict[str, Any]) -> None:
    bench = _load("bench_simulate")
    one = bench.bench_simulate(("ogc",), repeats=w.simulate_repeats)
    out["simulate"] = {"one_mode": one}
    out["simulate_x_realtime"] = float(one["x_realtime"])
    if w.simulate_all_modes:
        from firmware_bridge.estimation.ikf import MODES

        out["simulate"]["all_modes"] = bench.bench_simulate(MODES, repeats=w.simulate_repeats)
    if w.simulate_runs:
        out["simulate"]["many"] = bench.bench_simulate_many(w.simulate_runs)


def _row_loop(w: Workload, out: dict[str, Any]) -> None:
    bench = _load("bench_loop")
    cases = [bench.LoopCase(rate, w.loop_seconds) for rate in w.loop_rates_hz]
    if w.loop_fifo:
        cases.append(bench.LoopCase(w.loop_rates_hz[0], w.loop_seconds, fifo_priority=50))
    if w.loop_cpu_rate_hz not in w.loop_rates_hz:
        cases.append(bench.LoopCase(w.loop_cpu_rate_hz, w.loop_seconds))
    mcap = w.loop_mcap and importlib.util.find_spec("mcap_ros2") is not None
    if mcap:
        cases.append(bench.LoopCase(w.loop_cpu_rate_hz, w.loop_seconds, mcap=True))
    if w.loop_accel:
        cases.append(bench.LoopCase(w.loop_cpu_rate_hz, w.loop_seconds, accel=True))
    results = [bench.bench_loop(c) for c in cases]
    out["loop_cases"] = results
    main = results[0]
    cpu_row = next(r for r in results if r["rate_hz"] == w.loop_cpu_rate_hz and "mcap" not in r["case"]
                   and "accel" not in r["case"])
    accel_row = next((r for r in results if "accel" in r["case"]), None)
    mcap_row = next((r for r in results if "mcap" in r["case"]), None)
    fifo = next((r for r in results if "fifo" in r["case"]), None)
    out["loop"] = {"rate_hz": float(main["rate_hz"]), "lateness_p99_ms": float(main["lateness_p99_ms"]),
                   "lateness_p50_ms": float(main["lateness_p50_ms"]),
                   "lateness_max_ms": float(main["lateness_max_ms"]),
                   "fifo_lateness_p99_ms": None if fifo is None else float(fifo["lateness_p99_ms"]),
                   "fifo": None if fifo is None else fifo["realtime"].get("sched_fifo"),
                   "cpu_rate_hz": float(cpu_row["rate_hz"]), "cpu_pct": float(cpu_row["cpu_pct"]),
                   "tick_thread_cpu_pct": cpu_row["tick_thread_cpu_pct"],
                   "daemon_cpu_pct": cpu_row.get("daemon_cpu_pct"),
                   "emulator_cpu_pct": cpu_row.get("emulator_cpu_pct"),
                   "events_thread_cpu_pct": cpu_row.get("events_thread_cpu_pct"),
                   "clock_wakeups_per_s": cpu_row.get("clock_wakeups_per_s"),
                   "events_thread_runs_per_s": cpu_row.get("events_thread_runs_per_s")}
    if mcap_row is not None:
        out["loop_mcap"] = {"rate_hz": float(mcap_row["rate_hz"]), "cpu_pct": float(mcap_row["cpu_pct"]),
                            "baseline_cpu_pct": float(cpu_row["cpu_pct"]),
                            "cost_cpu_pct": float(mcap_row["cpu_pct"] - cpu_row["cpu_pct"]),
                            # the sink's own thread (its share of the cost the difference above measures)
                            "sink_thread_cpu_pct": mcap_row["threads_cpu_pct"].get("sink-mcap"),
                            "lateness_p99_ms": float(mcap_row["lateness_p99_ms"]),
                            "baseline_lateness_p99_ms": float(cpu_row["lateness_p99_ms"]),
                            "mcap_bytes": mcap_row.get("mcap_bytes"), "seconds": float(mcap_row["seconds"])}
    elif w.loop_mcap:
        out["errors"]["loop-mcap"] = "needs the ros extra (pip install 'firmware-bridge[ros]')"
    if accel_row is not None:
        out["loop_accel"] = {"rate_hz": float(accel_row["rate_hz"]),
                             "fifo_cpu_pct": accel_row.get("accel_fifo_cpu_pct"),
                             "reader_thread_cpu_pct": accel_row.get("accel_reader_cpu_pct"),
                             "reader_bus_cpu_pct": accel_row.get("accel_bus_cpu_pct"),
                             "samples_per_s": accel_row.get("accel_samples_per_s"),
                             "cpu_pct": float(accel_row["cpu_pct"]), "baseline_cpu_pct": float(cpu_row["cpu_pct"]),
                             "cost_cpu_pct": float(accel_row["cpu_pct"] - cpu_row["cpu_pct"]),
                             "daemon_cost_cpu_pct": None if accel_row.get("daemon_cpu_pct") is None
                             or cpu_row.get("daemon_cpu_pct") is None
                             else float(accel_row["daemon_cpu_pct"] - cpu_row["daemon_cpu_pct"]),
                             "tick_thread_cpu_pct": accel_row["tick_thread_cpu_pct"],
                             "baseline_tick_thread_cpu_pct": cpu_row["tick_thread_cpu_pct"],
                             "seconds": float(accel_row["seconds"])}


def _row_mcap(w: Workload, out: dict[str, Any]) -> None:
    if importlib.util.find_spec("mcap_ros2") is None:
        raise RuntimeError("needs the ros extra (pip install 'firmware-bridge[ros]')")
    bench = _load("bench_ros")
    out["mcap"] = bench.bench_sinks(w.ros_repeats)


_ROWS = (("ikf_step", _row_ikf), ("batched", _row_batched), ("replay", _row_replay),
         ("simulate", _row_simulate), ("loop", _row_loop), ("mcap", _row_mcap))


def run_benchmarks(quick: bool = False, *, workload: Workload | None = None,
                   progress: Any = None) -> dict[str, Any]:
    """Run every row (``workload`` overrides the quick/full sizes); a failing row is reported, not raised."""
    w = workload or (QUICK if quick else FULL)
    out: dict[str, Any] = {
        "ikf_step": {"project_us": None, "filterpy_us": None, "ratio": None},
        "batched": {"n": max(w.batched_ns), "steps_per_s": None},
        "replay_x_realtime": None, "simulate_x_realtime": None,
        "loop": {"rate_hz": float(w.loop_rates_hz[0]), "lateness_p99_ms": None},
        "errors": {}, "quick": bool(quick),
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": _cpu_count()},
    }
    for name, fn in _ROWS:
        if name in w.skip:
            out["errors"][name] = "skipped"
            continue
        if progress is not None:
            progress(name)
        t0 = time.perf_counter()
        try:
            fn(w, out)
        except Exception as exc:  # one row failing must not lose the others
            log.debug("bench row %s failed:\n%s", name, traceback.format_exc())
            out["errors"][name] = f"{type(exc).__name__}: {exc}"
        out.setdefault("row_seconds", {})[name] = round(time.perf_counter() - t0, 3)
    return out


def _cpu_count() -> int:
    import os

    return os.cpu_count() or 1


def _num(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return format(value, fmt)


def _verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("meets" if ok else "MISSES")


def format_table(res: dict[str, Any]) -> str:
    """The human table: figure, baseline beside it, target, verdict."""
    errors = res.get("errors", {})
    lines = [f"{'row':<10} {'figure':<34} {'baseline / check':<48} {'target':<12} verdict"]

    def row(name: str, figure: str, baseline: str, target: str, ok: bool | None) -> None:
        if name in errors:
            figure, baseline, ok = "not available", errors[name], None
        lines.append(f"{name:<10} {figure:<34} {baseline:<48} {target:<12} {_verdict(ok)}")

    ikf = res["ikf_step"]
    ratio = ikf.get("ratio")
    base = (f"FilterPy {_num(ikf.get('filterpy_us'), '.1f')} us, ratio {_num(ratio, '.2f')}"
            if ikf.get("filterpy_us") is not None else (ikf.get("note") or "FilterPy n/a"))
    row("ikf_step", f"{_num(ikf.get('project_us'), '.1f')} us/step", base, "ratio <= 0.5",
        None if ratio is None else ratio <= 0.5)
    b = res["batched"]
    others = ", ".join(f"N={r['n']}: {r['steps_per_s']:.3g}" for r in res.get("batched_all", []) if r["n"] != b["n"])
    row("batched", f"N={b['n']}: {_num(b.get('steps_per_s'), ',.0f')} steps/s", others, ">= 2e6/s",
        None if b.get("steps_per_s") is None else b["steps_per_s"] >= 2e6)
    rx = res.get("replay_x_realtime")
    rep = res.get("replay", {})
    rbase = ""
    if rep:
        rbase = (f"{rep['live']['sim_s']:.0f} s capture; live run {rep['live']['x_realtime']:.0f}x; "
                 f"identical={rep['replay']['identical']}")
    row("replay", f"{_num(rx, '.0f')}x real time", rbase, ">= 500x", None if rx is None else rx >= 500)
    sx = res.get("simulate_x_realtime")
    sim = res.get("simulate", {})
    sbase = ""
    if "all_modes" in sim:
        sbase = f"4 modes {sim['all_modes']['x_realtime']:.0f}x"
    if "one_mode" in sim:
        sbase += f"; CPU {sim['one_mode']['x_realtime_cpu']:.0f}x" if sbase else \
            f"CPU {sim['one_mode']['x_realtime_cpu']:.0f}x"
    row("simulate", f"{_num(sx, '.0f')}x real time (ogc)", sbase, ">= 100x", None if sx is None else sx >= 100)
    if "many" in sim:
        m = sim["many"]
        row("sim-runs", f"--runs {m['runs']}: {m['wall_s']:.1f} s wall",
            f"serial {m['serial_per_run_s']:.2f} s/run; x{m['speedup']:.2f} on {m['workers']}", "< 60 s",
            m["wall_s"] < 60)
    lp = res["loop"]
    p99 = lp.get("lateness_p99_ms")
    lbase = ""
    if lp.get("fifo_lateness_p99_ms") is not None:
        lbase = f"SCHED_FIFO p99 {lp['fifo_lateness_p99_ms']:.3f} ms ({lp.get('fifo')})"
    elif lp.get("fifo"):
        lbase = f"SCHED_FIFO: {lp['fifo']}"
    row("loop", f"{lp['rate_hz']:g} Hz lateness p99 {_num(p99, '.3f')} ms", lbase, "< 1 ms",
        None if p99 is None else p99 < 1.0)
    if lp.get("cpu_pct") is not None:
        if lp.get("daemon_cpu_pct") is not None:
            split = (f"daemon {_num(lp.get('daemon_cpu_pct'), '.2f')} % + emulators "
                     f"{_num(lp.get('emulator_cpu_pct'), '.2f')} %; tick {_num(lp.get('tick_thread_cpu_pct'), '.2f')} %")
        else:
            split = f"tick thread {_num(lp.get('tick_thread_cpu_pct'), '.2f')} %; emulators in-process"
        row("loop-cpu", f"{lp['cpu_rate_hz']:g} Hz: {lp['cpu_pct']:.1f} % of a core (process)", split, "< 5 %",
            lp["cpu_pct"] < 5.0)
    m = res.get("mcap")
    if m or "mcap" in errors:
        m = m or {}
        row("mcap", f"{m.get('mcap_records_per_s', 0):,.0f} records/s; all {m.get('mcap_items_per_s', 0):,.0f} items/s",
            f"JSON lines {m.get('jsonl_records_per_s', 0):,.0f} records/s; {m.get('mcap_x_realtime', 0):.0f}x real time",
            "-", None)
    lm = res.get("loop_mcap")
    if lm:
        row("loop-mcap", f"{lm['rate_hz']:g} Hz: {lm['cpu_pct']:.1f} % (+{lm['cost_cpu_pct']:.2f} %)",
            f"without MCAP {lm['baseline_cpu_pct']:.1f} %; sink thread {_num(lm.get('sink_thread_cpu_pct'), '.2f')} %; "
            f"p99 {lm['lateness_p99_ms']:.2f} vs {lm['baseline_lateness_p99_ms']:.2f} ms", "< 5 %", lm["cpu_pct"] < 5.0)
    la = res.get("loop_accel")
    if la and la.get("fifo_cpu_pct") is not None:
        row("loop-accel", f"{la['rate_hz']:g} Hz: reading the FIFO {la['fifo_cpu_pct']:.2f} % of a core",
            f"reader thread {_num(la.get('reader_thread_cpu_pct'), '.2f')} % (emulated bus "
            f"{_num(la.get('reader_bus_cpu_pct'), '.2f')} %); process {la['cpu_pct']:.1f} % vs "
            f"{la['baseline_cpu_pct']:.1f} % without", "< 1 %", la["fifo_cpu_pct"] < 1.0)
    for name, why in errors.items():
        if name not in {"ikf_step", "batched", "replay", "simulate", "loop", "mcap"}:
            lines.append(f"{name}: {why}")
    return "\n".join(lines)


def _finite(value: Any) -> Any:
    """NaN/inf -> None, recursively, so that ``--json`` is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def bench_command(args: Any) -> int:
    """CLI entry: ``firmware-bridge bench [--quick] [--json]``."""
    if not _BENCH_DIR.is_dir():  # an installed wheel: every row would say so; one line instead (exit 2)
        from firmware_bridge.errors import UsageError

        raise UsageError("bench needs a source checkout installed in place: its benchmarks/ folder is not "
                         "beside this install; in a clone of the repository, pip install -e '.[test]'")
    quiet = bool(getattr(args, "json", False))
    loggers = [logging.getLogger(name) for name in ("firmware_bridge", "emulators")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:  # the benchmarks' own warnings (deliberate overloads) are not news
        lg.setLevel(logging.ERROR)

    def progress(name: str) -> None:
        if not quiet:
            print(f"running {name} ...", file=sys.stderr, flush=True)

    try:
        res = run_benchmarks(bool(getattr(args, "quick", False)), progress=progress)
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
    if quiet:
        print(json.dumps(_finite(res), default=str, indent=1, allow_nan=False))
    else:
        print(format_table(res))
    return 0
