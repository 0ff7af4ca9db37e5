"""A mode's end NEES of the pose, of the five calibration parameters and of both together, from the filter's P.

    PYTHONPATH=. python3 docs/wip/issue-17/joint_nees.py ROUTE SEED0 N [--mode og] [--workers 2]

simulate's NEES is the pose's (3 dof); the records carry each parameter's sigma but not their
correlations, so this reads the filter's full covariance at the end of each run (pose: estimate - truth;
parameters: truth - estimate, state.py's signs) and prints the three means with their 95 % bands and each
parameter's normalized RMS. ``docs/compass-deviation.md`` ("og at the end of the random route") has what
it measured.
"""
import argparse
import logging
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("route")
ap.add_argument("seed0", type=int)
ap.add_argument("n", type=int)
ap.add_argument("--mode", default="og")
ap.add_argument("--workers", type=int, default=2)
args = ap.parse_args()
NAMES = ("eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s")
POSE, PARAMS = [0, 1, 2], [3, 4, 5, 7, 8]  # state.py: DX DY DTHETA, DEPS_R DEPS_L DB DEPS_G DBIAS_G


def one(seed):
    logging.getLogger().setLevel(logging.CRITICAL)
    from firmware_bridge.config import default_config
    from firmware_bridge.runtime import simulate as sim
    stations, last = [], {}

    def keep(rec):
        if rec["mode"] == args.mode:
            last["rec"] = rec

    r = sim.simulate_run(sim.RunSpec(route=args.route, seed=seed, modes=(args.mode,), config=default_config(),
                                     keep_trajectories=True), on_record=keep, on_station=stations.append)
    p = np.array(stations[0].filters[args.mode].P, float)
    rec, tr = last["rec"], r.trajectories["truth"]
    t = rec["t"]
    th_true = np.interp(t, tr[:, 0], np.unwrap(tr[:, 3]))
    e = np.array([rec["x_m"] - np.interp(t, tr[:, 0], tr[:, 1]), rec["y_m"] - np.interp(t, tr[:, 0], tr[:, 2]),
                  (rec["theta_rad"] - th_true + math.pi) % (2 * math.pi) - math.pi])
    ep = np.array([r.truth_calibration[k] - rec["calib"][k] for k in NAMES])
    sig = np.array([rec["calib_sigma"][k] for k in NAMES])

    def nees(v, idx):
        return float(v @ np.linalg.solve(p[np.ix_(idx, idx)], v))

    return nees(e, POSE), nees(ep, PARAMS), nees(np.concatenate([e, ep]), POSE + PARAMS), ep / sig


def band(n, dof):
    from firmware_bridge.runtime.simulate import chi2_mean_bounds

    lo, hi = chi2_mean_bounds(dof, n)
    return f"[{lo:.2f}, {hi:.2f}]"


if __name__ == "__main__":
    with ProcessPoolExecutor(args.workers) as ex:
        res = list(ex.map(one, range(args.seed0, args.seed0 + args.n)))
    a = np.array([r[:3] for r in res])
    z = np.array([r[3] for r in res])
    n = len(res)
    print(f"{args.route} {args.mode} seeds {args.seed0}-{args.seed0 + n - 1}: pose {a[:, 0].mean():.2f} {band(n, 3)}  "
          f"parameters {a[:, 1].mean():.2f} {band(n, 5)}  both {a[:, 2].mean():.2f} {band(n, 8)}")
    print("  normalized RMS " + "  ".join(f"{k} {math.sqrt(np.mean(z[:, i] ** 2)):.2f}" for i, k in enumerate(NAMES)))
