"""The compass deviation learnt online (mode ogcd) against og and ogc on the paper's rectangle.

    python3 benchmarks/compass_deviation.py [--runs 50] [--laps 3] [--seed 401] [--workers 2] [--json]

Two campaigns of N full-stack runs each (seeds S .. S+N-1, Table 1 errors drawn per
seed, slip and bumps on; og, ogc and ogcd on the same sensor stream):

* deviation on (the emulated CMPS03's one-cycle deviation of up to 3 deg): per mode the
  median heading RMSE, the median final position error, the pose NEES halfway and at
  the end against the 95 % band of an N-run average, and ogcd's compass block (offset
  error a, deviation B..E, latency) against the emulator's truth: median estimate,
  median sigma, median truth, RMS error and RMS error in sigmas (1 is honest);
* deviation off (the compass's heading-dependent deviation removed, its offset kept):
  the same figures, to show that ogcd does not invent a deviation.

It prints the issue's claims with the figures they rest on: ogcd's heading RMSE at
least 30 % below og's and ogc's, its final error no worse than ogc's, its NEES in the
band; with the deviation off, ogcd no worse than ogc. ``tests/test_compass_deviation.py``
asserts a shorter version (12 runs of 3 laps with the deviation on, 6 of 2 laps with it off).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time

from firmware_bridge.runtime.simulate import RunSpec, simulate_many, summarize

MODES = ("og", "ogc", "ogcd")
BLOCK = ("dev_a_rad", "dev_b_rad", "dev_c_rad", "dev_d_rad", "dev_e_rad", "compass_lag_s")


def campaign(runs: int, laps: int, seed: int, workers: int, deviation: bool) -> tuple[dict, list]:
    specs = [RunSpec(seed=seed + i, laps=laps, modes=MODES, compass_deviation=deviation) for i in range(runs)]
    results = simulate_many(specs, workers=workers)
    return summarize(results), results


def claims(on: dict, off: dict) -> dict[str, bool]:
    m, f = on["modes"], off["modes"]
    h = {k: m[k]["heading_rmse_deg"]["median"] for k in MODES}
    lo, hi = m["ogcd"]["nees"]["bounds"]
    return {
        "ogcd heading RMSE >= 30 % below og": h["ogcd"] <= 0.7 * h["og"],
        "ogcd heading RMSE >= 30 % below ogc": h["ogcd"] <= 0.7 * h["ogc"],
        "ogcd final error no worse than ogc": m["ogcd"]["final_error_m"]["median"] <= m["ogc"]["final_error_m"]["median"],
        "ogcd NEES in band, halfway": lo <= m["ogcd"]["nees"]["mid_route_mean"] <= hi,
        "ogcd NEES in band, at the end": lo <= m["ogcd"]["nees"]["mean"] <= hi,
        "deviation off: ogcd final error no worse than ogc":
            f["ogcd"]["final_error_m"]["median"] <= f["ogc"]["final_error_m"]["median"],
        "deviation off: ogcd heading RMSE no worse than ogc":
            f["ogcd"]["heading_rmse_deg"]["median"] <= f["ogc"]["heading_rmse_deg"]["median"],
    }


def _print_runs(results: list, n: int = 5) -> None:
    print(f"  ogcd's deviation in the first {n} runs, estimate +- sigma against the emulator's truth (deg):")
    for r in results[:n]:
        cal = r.metrics["ogcd"]["calibration"]
        cells = "  ".join(f"{k[4].upper()} {math.degrees(cal[k]['estimate']):+5.2f} +- {math.degrees(cal[k]['sigma']):4.2f}"
                          f" ({math.degrees(cal[k]['truth']):+5.2f})" for k in BLOCK[1:5])
        print(f"    seed {r.spec.seed}: {cells}")


def _print(title: str, summary: dict) -> None:
    band = summary["modes"]["ogcd"]["nees"]["bounds"]
    print(f"\n{title}: {summary['runs']} runs, NEES band [{band[0]:.2f}, {band[1]:.2f}]")
    print(f"  {'mode':5} {'hdg RMSE med':>12} {'final med':>10} {'final p90':>10} {'NEES mid':>9} {'NEES end':>9}")
    for mode, m in summary["modes"].items():
        print(f"  {mode:5} {m['heading_rmse_deg']['median']:9.2f} deg {m['final_error_m']['median'] * 100:7.1f} cm "
              f"{m['final_error_m']['p90'] * 100:7.1f} cm {m['nees']['mid_route_mean']:9.2f} {m['nees']['mean']:9.2f}")
    cal = summary["modes"]["ogcd"]["calibration"]
    print("  ogcd's compass block (medians over runs; deg, the latency in ms):")
    print(f"    {'state':14} {'estimate':>9} {'sigma':>7} {'truth':>8} {'rmse':>7} {'nrms':>5}")
    for name in BLOCK:
        c = cal[name]
        k = 1000.0 if name.endswith("_s") else math.degrees(1.0)
        print(f"    {name:14} {c['estimate'] * k:+9.3f} {c['sigma'] * k:7.3f} {c['truth'] * k:+8.3f} "
              f"{c['rmse'] * k:7.3f} {c['normalized_rms']:5.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--seed", type=int, default=401)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    t0 = time.perf_counter()
    on, on_runs = campaign(args.runs, args.laps, args.seed, args.workers, True)
    off, _ = campaign(args.runs, args.laps, args.seed, args.workers, False)
    verdict = claims(on, off)
    if args.json:
        print(json.dumps({"deviation_on": on, "deviation_off": off, "claims": verdict}, indent=2,
                         default=lambda v: None))
        return
    _print(f"deviation on, rectangle x{args.laps} laps", on)
    _print_runs(on_runs)
    _print(f"deviation off, rectangle x{args.laps} laps", off)
    print(f"\nclaims ({time.perf_counter() - t0:.0f} s):")
    for name, ok in verdict.items():
        print(f"  {'yes' if ok else 'NO '}  {name}")


if __name__ == "__main__":
    main()
