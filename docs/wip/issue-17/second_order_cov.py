"""Prototype, not in the filter: the heading error's coherent second order in the reported pose covariance.

    PYTHONPATH=. python3 docs/wip/issue-17/second_order_cov.py ROUTE SEED0 N [--modes og] [--shift] [--workers 2]

og's position is the odometry's increments along its heading, linearised about the estimate; about the
estimate, the position step's error is ``dS (u_perp d + u d^2 / 2)`` (``u`` the unit vector of the heading,
``d`` the heading error), and the filter keeps the first term only. With og's heading errors of several
degrees at the end of the random route (the gyro scale's residual times the route's net heading change),
the second term matters, and it is coherent: the same ``d`` on every leg.

This script adds its covariance to the records' ``cov`` (and so to ``simulate``'s NEES), from the filter's
own figures: for i = x, y, a matrix ``M_i`` over the error state accumulates ``dS u_i e_th e_th^T`` at each
step and is carried to the current error state by the regression of the previous state on the predicted
one (``G^T = P_pred^-1 F P_prev``; an update leaves it as it is: the regression of the prior error on the
posterior one is the identity, the innovation being independent of the posterior error). The second-order
position error is then ``x^T M_i x / 2`` with ``x ~ N(0, P)``: covariance ``tr(M_i P M_l P) / 2``, mean
``tr(M_i P) / 2`` (``--shift`` takes the mean off the reported position), uncorrelated with ``x`` (odd
moments). What it leaves out: the part of past heading errors that the current state no longer explains
(the gyro's white noise since then), and block states (``ogc``'s and ``ogcd``'s layouts have F coupling
entries this prototype does not build: nine-state modes only).

``--emu-mul`` and ``--noise`` as in og_error_split.py (``--emu '{"mul": ...}'``, ``--noise``).
It wraps ``Propagator.predict`` and ``bridge.record_from_result`` once per process and reads the
filter's ``P`` as each record is built.
``docs/compass-deviation.md`` ("og at the end of the random route") has what it measured.
"""
import argparse
import logging
from concurrent.futures import ProcessPoolExecutor

import numpy as np

ap = argparse.ArgumentParser()
ap.add_argument("route")
ap.add_argument("seed0", type=int)
ap.add_argument("n", type=int)
ap.add_argument("--modes", default="og")
ap.add_argument("--shift", action="store_true")
ap.add_argument("--workers", type=int, default=2)
ap.add_argument("--emu-mul", default="", help='JSON: Table 1 drawn errors scaled, e.g. {"gyro_scale_error": 2}')
ap.add_argument("--noise", default="", help="JSON: [filter] noise figures (estimation/noise.py)")
ap.add_argument("--errors", default="table1", help="RunSpec errors: table1 | paper | none | table1-corner-K")
args = ap.parse_args()
MODES = tuple(args.modes.split(","))
_STATE: dict[int, dict[str, np.ndarray]] = {}  # per propagator (one per filter), by id
_PATCHED = False


def patch() -> None:
    global _PATCHED
    if _PATCHED:  # once per process: a pool worker runs many seeds
        return
    _PATCHED = True
    from firmware_bridge.estimation import fast, model
    orig = fast.Propagator.predict

    def predict(self, p, kind, f_values, g_values, noise_var, coupling_values=()):
        if coupling_values:
            raise SystemExit("second_order_cov.py: nine-state modes only (this mode has block states)")
        out = orig(self, p, kind, f_values, g_values, noise_var, coupling_values)
        st = _STATE.setdefault(id(self), {"M": np.zeros((2,) + p.shape)})
        f = np.eye(p.shape[0])
        entries = dict(zip(model.F_PATTERN[kind], f_values))
        for (r, c), v in entries.items():
            f[r, c] = v
        m = st["M"]
        m[0, 2, 2] += entries[(1, 2)]   # dS cos(heading_mid): F[1, 2]
        m[1, 2, 2] -= entries[(0, 2)]   # dS sin(heading_mid): -F[0, 2]
        gt = np.linalg.solve(out, f @ p)  # G^T, G = P_prev F^T P_pred^-1
        st["M"] = np.einsum("ab,ibc,dc->iad", gt, m, gt)
        return out

    fast.Propagator.predict = predict
    if args.emu_mul:  # as og_error_split.py's --emu '{"mul": ...}': after the draw, its random sequence kept
        import dataclasses
        import json

        import emulators.world as world
        factors = json.loads(args.emu_mul)
        draw0 = world.SystematicErrors.draw.__func__

        def draw(cls, rng):
            s = draw0(cls, rng)
            return dataclasses.replace(s, **{k: getattr(s, k) * f for k, f in factors.items()})

        world.SystematicErrors.draw = classmethod(draw)


_STATIONS: list = []  # the run's station (one run at a time per process)


def _with_second_order(rec):
    f = _STATIONS[-1].filters[rec["mode"]]
    st = _STATE.get(id(f._prop))
    if st is None:
        return rec
    mp = [st["M"][i] @ f.P for i in range(2)]
    for i in range(2):
        for k in range(2):
            rec["cov"][i][k] += 0.5 * float(np.trace(mp[i] @ mp[k]))
    if args.shift:
        rec["x_m"] -= 0.5 * float(np.trace(mp[0]))
        rec["y_m"] -= 0.5 * float(np.trace(mp[1]))
    return rec


def one(seed: int) -> dict[str, tuple[float, float, float]]:
    patch()
    from firmware_bridge.runtime import bridge
    if not hasattr(bridge, "_plain_record"):  # the records are changed as they are built, before anyone reads them
        bridge._plain_record = bridge.record_from_result
        bridge.record_from_result = lambda result, **kw: _with_second_order(bridge._plain_record(result, **kw))
    logging.getLogger().setLevel(logging.CRITICAL)
    from firmware_bridge.config import default_config
    from firmware_bridge.runtime import simulate as sim
    _STATIONS.clear()
    import dataclasses as _dc
    cfg = default_config()  # the filter's own term off: this script adds its prototype of it (merged: second_order.py)
    cfg = cfg.replace(filter=_dc.replace(cfg.filter, heading_second_order=False))
    if args.noise:
        import dataclasses
        import json
        cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, noise={**cfg.filter.noise, **json.loads(args.noise)}))
    r = sim.simulate_run(sim.RunSpec(route=args.route, seed=seed, modes=MODES, config=cfg, errors=args.errors),
                         on_station=_STATIONS.append)
    _STATE.clear()
    return {m: (r.metrics[m]["nees_mid"], r.metrics[m]["nees"], r.metrics[m]["final_error_m"]) for m in MODES}


if __name__ == "__main__":
    with ProcessPoolExecutor(args.workers) as ex:
        res = list(ex.map(one, range(args.seed0, args.seed0 + args.n)))
    from firmware_bridge.runtime.simulate import chi2_mean_bounds

    lo, hi = chi2_mean_bounds(3, args.n)
    print(f"{args.route} seeds {args.seed0}-{args.seed0 + args.n - 1} band [{lo:.2f}, {hi:.2f}] shift={args.shift}")
    for m in MODES:
        a = np.array([r[m] for r in res])
        print(f"  {m}: NEES mid {a[:, 0].mean():.2f} end {a[:, 1].mean():.2f}  median final {np.median(a[:, 2]) * 100:.1f} cm")
