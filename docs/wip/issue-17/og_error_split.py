"""og's pose error split along a route, with emulator error sources and filter figures switched one at a time.

    PYTHONPATH=. python3 docs/wip/issue-17/og_error_split.py ROUTE SEED0 N [--modes og] [--noise JSON] [--filt JSON]
                                                            [--emu JSON] [--spec JSON] [--out results.pkl]

Runs N full-stack runs (seeds SEED0 ..) of ROUTE on a process pool (``--workers``, 2) and prints the
average pose NEES halfway and at the end with the band, the per-component ratios ``e_i^2 / P_ii`` and
update A's NIS; ``--out`` pickles per run, at 20 points along the route (5 % .. 100 %, the halfway point
as ``simulate`` takes it): the pose error, its 3x3 covariance, the true heading, the second-order part of
the position error from the heading error (``nl2``: the truth's increments along the estimated heading,
less the truth's, less the part linear in the heading error about the truth's heading; taken out of the
error as ``e + nl2``, comment below), update A's counts and the final calibration.
``docs/compass-deviation.md`` ("og at the end of the random route") has what it measured.

* ``--noise``: ``[filter] noise`` figures (estimation/noise.py), ``--filt``: other FilterConfig fields;
* ``--spec``: RunSpec fields (``gyro_noise_density_deg_s_rthz``, ``nonsystematic``, ``errors``, ...);
* ``--emu``: the emulated world: ``{"zero": [...]}`` / ``{"set": {...}}`` / ``{"mul": {...}}`` on Table 1's
  drawn errors after the draw (the draw's random sequence kept: ``gyro_scale_error``, ``gyro_bias_rad_s``,
  ``eps_left`` ...), ``{"typical": {...}}`` on the default floor's slip and bumps (``slip_var_m2_per_m``,
  ``bump_rate_per_m`` ...).
"""
import argparse, dataclasses, json, logging, math, pickle, sys
import numpy as np
from concurrent.futures import ProcessPoolExecutor

ap = argparse.ArgumentParser()
ap.add_argument("route"); ap.add_argument("seed0", type=int); ap.add_argument("n", type=int)
ap.add_argument("--noise", default=""); ap.add_argument("--emu", default=""); ap.add_argument("--spec", default="")
ap.add_argument("--out", default=""); ap.add_argument("--modes", default="og"); ap.add_argument("--workers", type=int, default=2)
ap.add_argument("--filt", default="", help="FilterConfig field overrides JSON")
args = ap.parse_args()
EMU = json.loads(args.emu) if args.emu else {}

_PATCHED = False


def patch():
    # once per process: the pool's workers run many seeds, and a second wrap would apply "mul" twice
    # (before this guard, a worker's k-th run had the factor to the k-th power)
    global _PATCHED
    if _PATCHED:
        return
    _PATCHED = True
    import emulators.world as W
    if "zero" in EMU or "set" in EMU or "mul" in EMU:
        orig = W.SystematicErrors.draw.__func__
        def draw(cls, rng):
            s = orig(cls, rng)
            ch = {k: 0.0 for k in EMU.get("zero", [])}
            ch.update(EMU.get("set", {}))
            ch.update({k: getattr(s, k) * f for k, f in EMU.get("mul", {}).items()})
            return dataclasses.replace(s, **ch)
        W.SystematicErrors.draw = classmethod(draw)
    if "typical" in EMU:
        origt = W.NonSystematicErrors.typical.__func__
        def typical(cls):
            return dataclasses.replace(origt(cls), **EMU["typical"])
        W.NonSystematicErrors.typical = classmethod(typical)
        W.FLOORS["default"] = W.NonSystematicErrors.typical

FR = np.linspace(0.05, 1.0, 20)

def one(seed):
    patch()
    logging.getLogger().setLevel(logging.CRITICAL)
    from firmware_bridge.config import default_config
    from firmware_bridge.runtime import simulate as sim
    cfg = default_config()
    if args.noise:
        cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, noise={**cfg.filter.noise, **json.loads(args.noise)}))
    if args.filt:
        cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, **json.loads(args.filt)))
    modes = tuple(args.modes.split(","))
    recs = {m: [] for m in modes}
    def keep(rec):
        if rec["mode"] in recs:
            recs[rec["mode"]].append((rec["t"], rec["x_m"], rec["y_m"], rec["theta_rad"], np.array(rec["cov"], float),
                                      rec["updates"].get("A"), rec["nis"].get("A")))
    spec = sim.RunSpec(route=args.route, seed=seed, modes=modes, config=cfg, keep_trajectories=True,
                       **(json.loads(args.spec) if args.spec else {}))
    r = sim.simulate_run(spec, on_record=keep)
    tr = r.trajectories["truth"]
    tt, tx, ty, tth = tr[:, 0], tr[:, 1], tr[:, 2], np.unwrap(tr[:, 3])
    out = {"seed": seed, "truth_cal": r.truth_calibration, "modes": {}}
    # route features
    w = np.diff(tth)
    out["turned_rad"] = float(np.sum(np.abs(w)))
    out["net_rad"] = float(tth[-1] - tth[0])
    out["dur_s"] = float(tt[-1] - tt[0])
    out["dist_m"] = float(np.sum(np.hypot(np.diff(tx), np.diff(ty))))
    for m, rs in recs.items():
        t = np.array([q[0] for q in rs]); x = np.array([q[1] for q in rs]); y = np.array([q[2] for q in rs])
        th = np.array([q[3] for q in rs]); cov = np.array([q[4][:3, :3] for q in rs])
        ex = x - np.interp(t, tt, tx); ey = y - np.interp(t, tt, ty)
        eth = (th - np.interp(t, tt, tth) + math.pi) % (2 * math.pi) - math.pi
        e = np.stack([ex, ey, eth], 1)
        n = len(t)
        idx = np.minimum((FR * n).astype(int), n - 1)
        idx[-1] = n - 1
        idx[9] = n // 2  # the halfway point as simulate takes it
        nees = [float(e[i] @ np.linalg.solve(cov[i], e[i])) for i in idx]
        comp = [[float(e[i, j] ** 2 / cov[i, j, j]) for j in range(3)] for i in idx]
        # heading-rotated position (along-track / cross-track relative to the truth heading)
        met = r.metrics[m]
        cal = {k: (v["estimate"], v["sigma"], v["truth"]) for k, v in met["calibration"].items()}
        out.setdefault("true_th", np.interp(t[idx], tt, tth).tolist())
        ua = [q[5] for q in rs]; na = np.array([np.nan if q[6] is None else q[6] for q in rs])
        rate = np.abs(np.concatenate([[0.0], np.diff(th)])) / 0.1  # 100 ms ticks
        turn = rate > 0.1
        app = np.array([u == "applied" for u in ua])
        nisA = {"rej": int(sum(u == "rejected" for u in ua)), "app": int(app.sum()),
                "mean_turn": float(np.nanmean(na[app & turn])), "mean_straight": float(np.nanmean(na[app & ~turn])),
                "n_turn": int((app & turn).sum())}
        # second-order part of the position error from the heading error: truth's increments along the estimated
        # heading, less the truth's own, less the first-order (linear in the heading error) term about the truth's
        # heading. The filter linearises about its estimate, where the same term has the other sign
        # (dS (u_perp d + u d^2 / 2) about the estimate, dS (u_perp d - u d^2 / 2) about the truth): what the
        # filter's P leaves out is -nl2, and "taken out of the error" is e + nl2
        txs = np.interp(t, tt, tx); tys = np.interp(t, tt, ty); ths = np.interp(t, tt, tth)
        dsx, dsy = np.diff(txs), np.diff(tys)
        ds = np.hypot(dsx, dsy) * np.sign(np.cos(np.arctan2(dsy, dsx) - ths[1:]) + 1e-12)
        tm = 0.5 * (ths[1:] + ths[:-1]); dl = 0.5 * (eth[1:] + eth[:-1])
        nlx = ds * (np.cos(tm + dl) - np.cos(tm) + np.sin(tm) * dl)
        nly = ds * (np.sin(tm + dl) - np.sin(tm) - np.cos(tm) * dl)
        cnx = np.concatenate([[0.0], np.cumsum(nlx)]); cny = np.concatenate([[0.0], np.cumsum(nly)])
        nl2 = np.stack([cnx[idx], cny[idx]], 1).tolist()
        out["modes"][m] = {"nl2": nl2, "nisA": nisA, "nees": nees, "comp": comp, "e": e[idx].tolist(), "P": cov[idx].tolist(), "cal": cal,
                           "nees_end_sim": met["nees"], "nees_mid_sim": met["nees_mid"]}
    return out

if __name__ == "__main__":
    seeds = list(range(args.seed0, args.seed0 + args.n))
    with ProcessPoolExecutor(args.workers) as ex:
        res = list(ex.map(one, seeds))
    if args.out:
        pickle.dump({"args": vars(args), "res": res}, open(args.out, "wb"))
    from statistics import NormalDist
    k = 3 * len(res); z = NormalDist().inv_cdf(0.975)
    q = lambda zz: k * (1 - 2 / (9 * k) + zz * math.sqrt(2 / (9 * k))) ** 3 / len(res)
    print(f"{args.route} seeds {seeds[0]}-{seeds[-1]} ({len(res)} runs) band [{q(-z):.2f}, {q(z):.2f}]  noise={args.noise} emu={args.emu} spec={args.spec} filt={args.filt}")
    for m in args.modes.split(","):
        na = [r["modes"][m]["nisA"] for r in res]
        print(f"  {m}: NIS A turning {np.mean([q['mean_turn'] for q in na]):.2f} straight/still {np.mean([q['mean_straight'] for q in na]):.2f} rejected/run {np.mean([q['rej'] for q in na]):.1f}")
        ne = np.array([r["modes"][m]["nees"] for r in res]); cp = np.array([r["modes"][m]["comp"] for r in res])
        print(f"  {m}: NEES mid {ne[:, 9].mean():.2f} end {ne[:, -1].mean():.2f} | end x {cp[:, -1, 0].mean():.2f} y {cp[:, -1, 1].mean():.2f} th {cp[:, -1, 2].mean():.2f}"
              f" | mid x {cp[:, 9, 0].mean():.2f} y {cp[:, 9, 1].mean():.2f} th {cp[:, 9, 2].mean():.2f}")
