"""``tune``'s two steppers, each against the other in the same run: settings-steps per second.

One simulated capture (the paper's rectangle, seed 1) is decoded once; S noise settings
(``gyro_arw_rad_per_rtsec`` over a range, the config's own first) are then stepped over its
ticks, with the bridge's semantics (``firmware_bridge/tuning/stepper.py``), by

* ``BatchedStepper``: one ``BatchedIKF`` of S filters (the nine-state modes), and
* ``FilterStepper``: S ``IndirectKalmanFilter``, each through its own ``step_accounted``
  (what ``tune`` uses for modes with block states, ``ogcd``),

both in the nine-state ``ogc`` (``[filter] unlearnt_deviation = "dwell"``, which the batched filter covers), after an untimed warm-up alternately ``--repeats`` times (the order swapped each time), with
their ``InnovationStats`` checked equal (1e-12). A settings-step is one setting over one fused
tick::

    rate = S * fused ticks / wall (s)         ratio = rate(batched) / rate(per-filter)

The per-filter stepper in mode ``ogcd`` and in the default ``ogc`` (its deviation as consider states; both
15 states) is timed too: the cost of ``tune --mode ogcd`` and ``tune --mode ogc``.

    PYTHONPATH=. python3 benchmarks/bench_tune_steppers.py [--settings 64] [--repeats 2] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.config import default_config
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.simulate import RunSpec, simulate_run
from firmware_bridge.tuning.consistency import InnovationStats
from firmware_bridge.tuning.stepper import BatchedStepper, FilterStepper, batched_filters, single_filters
from firmware_bridge.tuning.streams import RecordedStream, decode_capture

__all__ = ["bench_steppers", "main"]


def _noises(settings: int) -> list[NoiseConfig]:
    base = NoiseConfig()
    values = np.linspace(4e-4, 3e-3, settings - 1).tolist()
    return [base] + [NoiseConfig(gyro_arw_rad_per_rtsec=v) for v in values]


def _run(stepper: BatchedStepper | FilterStepper, stream: RecordedStream) -> tuple[float, dict[str, Any]]:
    """Wall time of stepping ``stream`` (the stats' sums included, as ``run_tune_task`` does), and the sums."""
    stats = InnovationStats(stepper.n)
    t0 = time.perf_counter()
    for inputs in stream.ticks:
        codes = stepper.step(inputs)
        if codes is not None:
            stats.add(codes[0], codes[1], stepper.last_nis_a, stepper.last_nis_b, stepper.last_innovation_b)
    return time.perf_counter() - t0, stats.to_plain()


def bench_steppers(settings: int = 64, repeats: int = 2) -> dict[str, Any]:
    cfg = default_config()
    with tempfile.TemporaryDirectory() as d:
        path = str(Path(d) / "bench.pcapng")
        simulate_run(RunSpec(route="rectangle", seed=1, modes=("ogc",), capture_path=path))
        stream = decode_capture(path, cfg, mode="ogc")
    noises = _noises(settings)

    consider = stream.config
    nine = consider.replace(filter=dataclasses.replace(consider.filter, unlearnt_deviation="dwell"))

    def make(kind: str, mode: str, config: Any = nine) -> BatchedStepper | FilterStepper:
        if kind == "batched":
            return BatchedStepper(batched_filters(config, mode, noises, stream.startup))
        return FilterStepper(single_filters(config, mode, noises, stream.startup))

    for kind in ("batched", "per_filter"):  # warm-up (first calls, caches): not timed
        warm = make(kind, "ogc")
        for inputs in stream.ticks[:50]:
            warm.step(inputs)
    walls: dict[str, list[float]] = {"batched": [], "per_filter": []}
    fused = 0
    for r in range(repeats):
        order = ("batched", "per_filter") if r % 2 == 0 else ("per_filter", "batched")
        sums = {}
        for kind in order:
            stepper = make(kind, "ogc")
            wall, sums[kind] = _run(stepper, stream)
            walls[kind].append(wall)
            fused = stepper.fused
        for key in ("a_n", "b_n", "a_rejected", "b_rejected"):
            assert sums["batched"][key] == sums["per_filter"][key], key
        for key in ("a_sum", "b_sum", "q"):
            np.testing.assert_allclose(sums["per_filter"][key], sums["batched"][key], rtol=1e-12, equal_nan=True)
    ogcd_wall, _ = _run(make("per_filter", "ogcd"), stream)
    consider_wall, _ = _run(make("per_filter", "ogc", consider), stream)
    steps = settings * fused
    rates = {k: [steps / w for w in v] for k, v in walls.items()}
    return {"settings": settings, "fused_ticks": fused, "repeats": repeats, "mode": "ogc (nine states: dwell)",
            "batched_s": walls["batched"], "per_filter_s": walls["per_filter"],
            "batched_steps_per_s": rates["batched"], "per_filter_steps_per_s": rates["per_filter"],
            "ratio": [b / p for b, p in zip(rates["batched"], rates["per_filter"])],
            "ogcd_per_filter_s": ogcd_wall, "ogcd_per_filter_steps_per_s": steps / ogcd_wall,
            "ogc_consider_per_filter_s": consider_wall, "ogc_consider_per_filter_steps_per_s": steps / consider_wall,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}",
            "load_avg_1min": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--settings", type=int, default=64, help="noise settings, the config's own included (default 64)")
    p.add_argument("--repeats", type=int, default=2, help="alternating measurements of each stepper (default 2)")
    p.add_argument("--json", action="store_true", help="the figures as JSON")
    args = p.parse_args(argv)
    if args.settings < 2 or args.repeats < 1:
        p.error("need --settings >= 2 and --repeats >= 1")
    f = bench_steppers(args.settings, args.repeats)
    if args.json:
        print(json.dumps(f, indent=2))
        return 0
    print(f"tune steppers, mode {f['mode']}, {f['settings']} settings over one capture ({f['fused_ticks']} fused "
          f"ticks), {f['machine']}, load {f['load_avg_1min']:.1f}:")
    for r in range(f["repeats"]):
        print(f"  batched {f['batched_s'][r]:.2f} s, {f['batched_steps_per_s'][r]:,.0f} settings-steps/s; "
              f"per-filter {f['per_filter_s'][r]:.2f} s, {f['per_filter_steps_per_s'][r]:,.0f} settings-steps/s: "
              f"batched {f['ratio'][r]:.1f}x")
    print(f"  per-filter, mode ogcd: {f['ogcd_per_filter_s']:.2f} s, "
          f"{f['ogcd_per_filter_steps_per_s']:,.0f} settings-steps/s")
    print(f"  per-filter, the default ogc (consider states): {f['ogc_consider_per_filter_s']:.2f} s, "
          f"{f['ogc_consider_per_filter_steps_per_s']:,.0f} settings-steps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
