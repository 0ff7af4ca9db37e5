"""Update C (modes oga, ogca): the accelerometer against og and ogc on the paper's rectangle, two floors.

    python3 benchmarks/update_c.py [--runs 50] [--seed 401] [--workers 2] [--lever-arm 0.10,0,0.05] [--json]

Two campaigns of N full-stack runs each (seeds S .. S+N-1, Table 1 errors drawn per seed; og, ogc,
ogca and oga on the same sensor stream, the emulated ADXL345 at ``--lever-arm`` from the wheel-axis
centre, the same figure in ``[accel] lever_arm_m``): the slippery floor (``simulate --floor
slippery``; the filter told the floor's slip episodes, the held slip model's ``accel_slip_rate_per_m``,
``accel_slip_length_m``, ``accel_slip_loss_mean`` and ``accel_slip_loss_std``, as simulate takes them from
the floor) and today's. Per mode the median, mean and 90th percentile of the final position error,
the pose NEES halfway and at the end against the 95 % band of an N-run average, and for ogca the
accelerometer block's biases against the rig's tilt. It prints the issue's claims with the figures
they rest on (the slippery floor: ogca's final error at least 30 % below ogc's, its NEES in the band;
today's floor: ogca no worse than ogc). ``tests/test_update_c_campaign.py`` asserts a shorter version.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time

import numpy as np

from firmware_bridge.config import default_config
from firmware_bridge.runtime.simulate import RunSpec, simulate_many, summarize

MODES = ("og", "ogc", "ogca", "oga")


def campaign(runs: int, seed: int, workers: int, floor: str, lever: list[float]) -> tuple[dict, list]:
    cfg = default_config()
    cfg = cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, lever_arm_m=lever))
    specs = [RunSpec(seed=seed + i, modes=MODES, floor=floor, config=cfg) for i in range(runs)]
    results = simulate_many(specs, workers=workers)
    return summarize(results), results


def paired(runs: list, a: str = "ogca", b: str = "ogc") -> tuple[float, float]:
    """The mean over runs of a's final error less b's (m), and its standard error."""
    d = np.array([r.metrics[a]["final_error_m"] - r.metrics[b]["final_error_m"] for r in runs])
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d)))


def claims(slippery: dict, today: dict, today_runs: list) -> dict[str, bool]:
    s, t = slippery["modes"], today["modes"]
    lo, hi = s["ogca"]["nees"]["bounds"]
    mean_diff, se = paired(today_runs)
    return {
        "slippery: ogca final error (median) >= 30 % below ogc's":
            s["ogca"]["final_error_m"]["median"] <= 0.7 * s["ogc"]["final_error_m"]["median"],
        "slippery: ogca NEES in band, halfway": lo <= s["ogca"]["nees"]["mid_route_mean"] <= hi,
        "slippery: ogca NEES in band, at the end": lo <= s["ogca"]["nees"]["mean"] <= hi,
        "today: ogca final error (median) no worse than ogc's":
            t["ogca"]["final_error_m"]["median"] <= t["ogc"]["final_error_m"]["median"],
        "today: ogca final error no worse than ogc's, run by run (mean difference < 2 standard errors)":
            mean_diff < 2.0 * se,
        "today: ogca NEES in band, halfway and at the end":
            lo <= t["ogca"]["nees"]["mid_route_mean"] <= hi and lo <= t["ogca"]["nees"]["mean"] <= hi,
    }


def _print(title: str, summary: dict) -> None:
    band = summary["modes"]["ogc"]["nees"]["bounds"]
    print(f"\n{title}: {summary['runs']} runs, NEES band [{band[0]:.2f}, {band[1]:.2f}]")
    print(f"  {'mode':5} {'final med':>10} {'mean':>8} {'p90':>8} {'NEES mid':>9} {'NEES end':>9}")
    for mode, m in summary["modes"].items():
        fe = m["final_error_m"]
        print(f"  {mode:5} {fe['median'] * 100:7.2f} cm {fe['mean'] * 100:5.2f} cm {fe['p90'] * 100:5.2f} cm "
              f"{m['nees']['mid_route_mean']:9.2f} {m['nees']['mean']:9.2f}")
    cal = summary["modes"]["ogca"]["calibration"]
    print("  ogca's accelerometer biases (medians over runs, m/s^2): "
          + ", ".join(f"{k} {cal[k]['estimate']:+.4f} +- {cal[k]['sigma']:.4f}" for k in ("accel_bx_m_s2", "accel_by_m_s2")))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=401)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--lever-arm", default="0.10,0,0.05", help="x,y[,z] m, as [accel] lever_arm_m")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    lever = [float(v) for v in args.lever_arm.split(",")]
    logging.basicConfig(level=logging.CRITICAL)
    t0 = time.perf_counter()
    slippery, slippery_runs = campaign(args.runs, args.seed, args.workers, "slippery", lever)
    today, today_runs = campaign(args.runs, args.seed, args.workers, "default", lever)
    verdict = claims(slippery, today, today_runs)
    if args.json:  # with each run's final error per mode, and the paired differences they give
        runs = {name: {"final_error_m": [{"seed": args.seed + i, **{m: r.metrics[m]["final_error_m"] for m in MODES}}
                                         for i, r in enumerate(rs)],
                       "paired_m": {f"{a}-{b}": dict(zip(("mean", "std_error"), paired(rs, a, b)))
                                    for a, b in (("ogca", "ogc"), ("oga", "og"))}}
                for name, rs in (("slippery", slippery_runs), ("today", today_runs))}
        print(json.dumps({"slippery": slippery, "today": today, "runs": runs, "claims": verdict}, indent=2,
                         default=lambda v: None))
        return
    _print(f"slippery floor, rectangle, accelerometer at {lever}", slippery)
    _print(f"today's floor, rectangle, accelerometer at {lever}", today)
    for name, runs in (("slippery", slippery_runs), ("today", today_runs)):
        for a, b in (("ogca", "ogc"), ("oga", "og")):
            m, se = paired(runs, a, b)
            print(f"  {name}: {a} - {b} final error, run by run: {m * 100:+.2f} +- {se * 100:.2f} cm (mean, its std error)")
    print(f"\nclaims ({time.perf_counter() - t0:.0f} s):")
    for name, ok in verdict.items():
        print(f"  {'yes' if ok else 'NO '}  {name}")


if __name__ == "__main__":
    main()
