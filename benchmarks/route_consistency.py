"""Consistency on every route: each fused mode's NEES halfway and at the end, and its final error, per route.

    python3 benchmarks/route_consistency.py [--runs 20] [--seed 401] [--workers 2] [--routes r1,r2]
                                            [--modes m1,m2] [--noise '{"compass_std_deg": 4.0}'] [--json]

The issue's campaign ("Consistent on every route, not only the rectangle"): on the
rectangle, both UMBmark squares, the figure-eight and the random route, N
full-stack runs each (seeds S .. S+N-1; Table 1 errors drawn per seed, slip and
bumps on), all modes on the same sensor stream. Per route and mode it prints the
median and p90 final position error, the median heading RMSE, and the average pose
NEES (3 dof) halfway and at the end against the two-sided 95 % band of an N-run
average. A mode is flagged ``OVER`` when an average lies above the band
(overconfident) and ``under`` when below (conservative). The CI version of this
campaign is ``tests/test_route_consistency.py`` (fewer runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time

from firmware_bridge.config import default_config
from firmware_bridge.runtime.simulate import RunSpec, simulate_many, summarize

ROUTES = ("rectangle", "umbmark-cw", "umbmark-ccw", "figure-eight", "random")
MODES = ("odometry", "gyro", "og", "ogc", "ogcd")
FUSED = ("og", "ogc", "ogcd")


def campaign(route: str, runs: int, seed: int, workers: int, modes: tuple[str, ...] = MODES,
             noise: dict | None = None) -> dict:
    cfg = default_config()
    if noise:
        cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, noise=noise))
    specs = [RunSpec(route=route, seed=seed + i, modes=modes, config=cfg) for i in range(runs)]
    return summarize(simulate_many(specs, workers=workers))


def _flag(value: float, band: list[float]) -> str:
    return "OVER" if value > band[1] else "under" if value < band[0] else "ok"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=401)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--routes", default=",".join(ROUTES))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--noise", default="", help="overrides of estimation/noise.py figures, as a JSON object")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    out = {}
    for route in args.routes.split(","):
        t0 = time.perf_counter()
        summary = campaign(route, args.runs, args.seed, args.workers, tuple(args.modes.split(",")),
                           json.loads(args.noise) if args.noise else None)
        out[route] = summary
        if args.json:
            continue
        band = next(iter(summary["modes"].values()))["nees"]["bounds"]
        print(f"\n{route}: {args.runs} runs (seeds {args.seed}-{args.seed + args.runs - 1}), "
              f"{time.perf_counter() - t0:.0f} s; NEES band [{band[0]:.2f}, {band[1]:.2f}]")
        print(f"  {'mode':9} {'final med':>9} {'p90':>6} {'hdg RMSE':>8} {'NEES mid':>9} {'NEES end':>9}")
        for mode, m in summary["modes"].items():
            n = m["nees"]
            flags = "" if mode not in FUSED else (f"  mid {_flag(n['mid_route_mean'], band)}, "
                                                  f"end {_flag(n['mean'], band)}")
            print(f"  {mode:9} {m['final_error_m']['median'] * 100:6.1f} cm {m['final_error_m']['p90'] * 100:5.1f} "
                  f"{m['heading_rmse_deg']['median']:6.2f}   {n['mid_route_mean']:8.2f} {n['mean']:9.2f}{flags}")
    if args.json:
        print(json.dumps(out, indent=2, default=lambda v: None))


if __name__ == "__main__":
    main()
