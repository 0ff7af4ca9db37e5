"""Benchmark of the lockstep simulation: the full stack, bytes through the transports.

``bench_simulate`` times one ``simulate_run`` (one route, one seed) and gives
simulated seconds per wall second, with the process CPU time beside the wall
time (on a shared 2-core machine the wall figure is noisy, CPU time less so).
``bench_simulate_many`` times ``simulate_many`` on a process pool against the
same runs' serial cost measured first in this process (a few of them), so the
pool's speed-up is a ratio with its baseline beside it::

    serial  : k runs, one after another, here          -> per_run_s
    pool    : N runs on W workers (one per core)        -> wall_s
    speedup = N * per_run_s / wall_s      (at most W)

    python3 benchmarks/bench_simulate.py [--modes ogc] [--runs 100] [--workers 2]
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from typing import Any

from firmware_bridge.estimation.ikf import MODES
from firmware_bridge.runtime.simulate import RunSpec, simulate_many, simulate_run

__all__ = ["bench_simulate", "bench_simulate_many", "main"]


def bench_simulate(modes: tuple[str, ...] = ("ogc",), *, route: str = "rectangle", seed: int = 1,
                   repeats: int = 1) -> dict[str, Any]:
    """Simulated seconds per wall second of one run (best of ``repeats``)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    rows = []
    for _ in range(repeats):
        cpu0, wall0 = time.process_time(), time.perf_counter()
        result = simulate_run(RunSpec(route=route, seed=seed, modes=tuple(modes)))
        wall_s = time.perf_counter() - wall0
        cpu_s = time.process_time() - cpu0
        rows.append({"route": route, "modes": list(modes), "seed": seed, "sim_s": result.sim_time_s,
                     "wall_s": wall_s, "cpu_s": cpu_s, "x_realtime": result.sim_time_s / wall_s,
                     "x_realtime_cpu": result.sim_time_s / cpu_s if cpu_s > 0 else float("inf"),
                     "ticks": result.counts.get("ticks")})
    return min(rows, key=lambda row: row["wall_s"])


def bench_simulate_many(runs: int = 100, *, workers: int | None = None, modes: tuple[str, ...] = MODES,
                        route: str = "rectangle", serial_runs: int = 2) -> dict[str, Any]:
    """``simulate --runs N``: pool wall time against the serial per-run cost measured here first."""
    if runs < 1 or serial_runs < 1:
        raise ValueError("runs and serial_runs must be >= 1")
    workers = workers or min(runs, os.cpu_count() or 1)
    t0 = time.perf_counter()
    for seed in range(1, serial_runs + 1):
        simulate_run(RunSpec(route=route, seed=seed, modes=tuple(modes)))
    per_run_s = (time.perf_counter() - t0) / serial_runs
    specs = [RunSpec(route=route, seed=seed, modes=tuple(modes)) for seed in range(1, runs + 1)]
    t0 = time.perf_counter()
    results = simulate_many(specs, workers=workers)
    wall_s = time.perf_counter() - t0
    return {"route": route, "modes": list(modes), "runs": runs, "workers": workers, "wall_s": wall_s,
            "serial_per_run_s": per_run_s, "serial_estimate_s": per_run_s * runs,
            "speedup": per_run_s * runs / wall_s, "completed": len(results),
            "sim_s_per_run": sum(r.sim_time_s for r in results) / max(len(results), 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modes", default="ogc", help="comma-separated modes of the single run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--runs", type=int, default=0, help="also time simulate_many with this many runs")
    parser.add_argument("--workers", type=int)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    for modes in (tuple(args.modes.split(",")), MODES):
        r = bench_simulate(modes, repeats=args.repeats)
        print(f"simulate {r['route']} modes={','.join(r['modes'])}: {r['sim_s']:.1f} s simulated in "
              f"{r['wall_s']:.3f} s wall ({r['x_realtime']:.0f}x real time; CPU {r['cpu_s']:.3f} s, "
              f"{r['x_realtime_cpu']:.0f}x)")
    if args.runs:
        m = bench_simulate_many(args.runs, workers=args.workers)
        print(f"simulate --runs {m['runs']} ({','.join(m['modes'])}) on {m['workers']} workers: {m['wall_s']:.1f} s "
              f"wall; serial {m['serial_per_run_s']:.2f} s/run -> {m['serial_estimate_s']:.1f} s; "
              f"speed-up {m['speedup']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
