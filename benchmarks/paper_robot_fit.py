"""Which Table 1 values the paper's experiment implies: a least-squares fit to its final positions.

    python3 benchmarks/paper_robot_fit.py [--seeds 3] [--workers 2] [--grid 3,3,4,4,2] [--refine] [--json]
    python3 benchmarks/paper_robot_fit.py --gyro-scale 0.0078,0.016,9 [--seeds 3] [--json]

The paper reports where its robot's odometry and its odometry + gyro (og) ended
after one counter-clockwise lap of the 2.5 m x 2.0 m rectangle: estimate - truth
(24.4, -36.1) cm and (8.7, -12.4) cm. Table 1 bounds the five systematic errors
(left and right encoder scale, wheelbase error, gyro scale, gyro bias). This fits
all five at once to those four numbers, in sign and size::

    r(p) = mean over seeds 1..S of (odo_x, odo_y, og_x, og_y)(p)  -  (24.4, -36.1, 8.7, -12.4) cm
    p*   = argmin |r(p)|^2  over Table 1's box

where ``(odo_x, ...)(p)`` is the full-stack run (``simulate --errors paper`` with
the robot's errors set to ``p``; slip, bumps, the compass's errors and the noise
drawn from the seed as usual), the same seeds at every ``p`` (common random
numbers: the noise is no part of the fit, and no seed is chosen). Stage 1 is a grid
over the box (``--grid``: points per parameter, ends included); stage 2
(``--refine``) a bounded trust-region least squares (scipy) from the grid's best
point. It prints the best points with their residuals and each coordinate.

``--gyro-scale LO,HI,N``: the gyro scale error alone, on N points from LO to HI
(above Table 1's top allowed: the paper gives Table 1 as the detail of its Figs. 11
and 12, the *estimates*, and an estimate is no bound on the truth; odometry does not
depend on the gyro), the four others at ``emulators.world.PAPER_ERRORS``: the same
residual, of which only og's two coordinates move (docs/paper-experiment.md).
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from emulators.world import TABLE1_RANGES

#: the paper's final positions, estimate - truth, cm: odometry x, y, og x, y
TARGET_CM = np.array([24.4, -36.1, 8.7, -12.4])
#: the five parameters in emulators.world.SystematicErrors' names; Table 1's bounds (eps = ratio - 1)
KEYS = ("eps_left", "eps_right", "wheelbase_error_m", "gyro_scale_error", "gyro_bias_rad_s")
BOUNDS = {k: TABLE1_RANGES[k] for k in KEYS}


def _run(args: tuple[tuple[float, ...], int]) -> list[float]:
    """One full-stack run of the paper's robot with the errors ``values``: (odo_x, odo_y, og_x, og_y) in cm."""
    values, seed = args
    logging.getLogger().setLevel(logging.ERROR)
    import emulators.world as world
    from firmware_bridge.runtime.simulate import RunSpec, simulate_run

    world.PAPER_ERRORS.update(dict(zip(KEYS, values)))  # this worker's paper robot (a process of its own)
    r = simulate_run(RunSpec(seed=seed, errors="paper", modes=("odometry", "og")))
    return [100.0 * v for v in r.metrics["odometry"]["final_error_xy_m"] + r.metrics["og"]["final_error_xy_m"]]


def evaluate(points: list[tuple[float, ...]], seeds: int, workers: int) -> np.ndarray:
    """The mean (odo_x, odo_y, og_x, og_y) over seeds 1..S at each point, cm, shape (len(points), 4)."""
    jobs = [(p, s) for p in points for s in range(1, seeds + 1)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        out = np.array(list(pool.map(_run, jobs, chunksize=4)))
    return out.reshape(len(points), seeds, 4).mean(axis=1)


def _row(p: tuple[float, ...], xy: np.ndarray) -> dict:
    r = xy - TARGET_CM
    return {"values": dict(zip(KEYS, (float(v) for v in p))), "odometry_cm": xy[:2].round(1).tolist(),
            "og_cm": xy[2:].round(1).tolist(), "odometry_norm_cm": round(float(np.hypot(*xy[:2])), 1),
            "og_norm_cm": round(float(np.hypot(*xy[2:])), 1), "residual_cm": round(float(np.linalg.norm(r)), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="seeds 1..S at every point (default 3)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--grid", default="3,3,4,4,2", help="grid points per parameter, in KEYS order")
    ap.add_argument("--refine", action="store_true", help="least squares from the grid's best point")
    ap.add_argument("--top", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--gyro-scale", default="", metavar="LO,HI,N",
                    help="scan the gyro scale error alone (the others at PAPER_ERRORS), N points from LO to HI")
    args = ap.parse_args()
    if args.gyro_scale:
        gyro_scale_scan(args)
        return
    counts = [int(c) for c in args.grid.split(",")]
    axes = [np.linspace(*BOUNDS[k], n) if n > 1 else np.array([np.mean(BOUNDS[k])]) for k, n in zip(KEYS, counts)]
    points = [tuple(float(v) for v in p) for p in itertools.product(*axes)]
    t0 = time.perf_counter()
    xy = evaluate(points, args.seeds, args.workers)
    res = np.linalg.norm(xy - TARGET_CM, axis=1)
    order = np.argsort(res)
    out: dict = {"target_cm": TARGET_CM.tolist(), "seeds": args.seeds, "grid": dict(zip(KEYS, counts)),
                 "grid_s": round(time.perf_counter() - t0, 1),
                 "grid_best": [_row(points[i], xy[i]) for i in order[:args.top]]}
    if args.refine:
        from scipy.optimize import least_squares

        lo = np.array([BOUNDS[k][0] for k in KEYS])
        hi = np.array([BOUNDS[k][1] for k in KEYS])
        span = hi - lo
        start = (np.array(points[order[0]]) - lo) / span  # the fit in units of each parameter's range

        def resid(u: np.ndarray) -> np.ndarray:
            return evaluate([tuple(lo + span * np.clip(u, 0.0, 1.0))], args.seeds, args.workers)[0] - TARGET_CM

        fit = least_squares(resid, np.clip(start, 1e-6, 1 - 1e-6), bounds=(0.0, 1.0), diff_step=0.05,
                            max_nfev=40)
        best = tuple(float(v) for v in lo + span * fit.x)
        out["refined"] = _row(best, fit.fun + TARGET_CM)
        out["refine_evaluations"] = int(fit.nfev)
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"target (cm): odometry ({TARGET_CM[0]}, {TARGET_CM[1]}), og ({TARGET_CM[2]}, {TARGET_CM[3]}); "
          f"{len(points)} grid points x {args.seeds} seeds in {out['grid_s']} s")
    for row in out["grid_best"] + ([out["refined"]] if "refined" in out else []):
        v = row["values"]
        print(f"  eps_L {v['eps_left']:+.4f} eps_R {v['eps_right']:+.4f} b {v['wheelbase_error_m'] * 1e3:4.1f} mm "
              f"eps_G {v['gyro_scale_error']:+.4f} bias {v['gyro_bias_rad_s']:+.4f}: odometry {row['odometry_cm']} "
              f"|{row['odometry_norm_cm']}|, og {row['og_cm']} |{row['og_norm_cm']}|, residual {row['residual_cm']} cm")


def gyro_scale_scan(args: argparse.Namespace) -> None:
    """The residual along the gyro scale error alone, the other four at ``PAPER_ERRORS``."""
    from emulators.world import PAPER_ERRORS

    lo, hi, n = args.gyro_scale.split(",")
    base = [PAPER_ERRORS[k] for k in KEYS]
    i = KEYS.index("gyro_scale_error")
    points = [tuple(base[:i] + [float(g)] + base[i + 1:]) for g in np.linspace(float(lo), float(hi), int(n))]
    t0 = time.perf_counter()
    xy = evaluate(points, args.seeds, args.workers)
    rows = [_row(p, v) for p, v in zip(points, xy)]
    best = min(rows, key=lambda r: r["residual_cm"])
    if args.json:
        print(json.dumps({"target_cm": TARGET_CM.tolist(), "seeds": args.seeds, "scan": rows, "best": best,
                          "scan_s": round(time.perf_counter() - t0, 1)}, indent=2))
        return
    print(f"target (cm): odometry ({TARGET_CM[0]}, {TARGET_CM[1]}), og ({TARGET_CM[2]}, {TARGET_CM[3]}); "
          f"gyro scale alone, {len(points)} points x {args.seeds} seeds in {time.perf_counter() - t0:.1f} s")
    for row in rows:
        print(f"  eps_G {row['values']['gyro_scale_error']:.4f}: odometry {row['odometry_cm']} "
              f"|{row['odometry_norm_cm']}|, og {row['og_cm']} |{row['og_norm_cm']}|, residual {row['residual_cm']} cm"
              + ("  <- best" if row is best else ""))


if __name__ == "__main__":
    main()
