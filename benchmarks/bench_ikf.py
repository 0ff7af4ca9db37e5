"""Benchmark of the IKF step against FilterPy, and of the batched filter.

``bench_ikf_step`` runs, in one process and on the same input stream, the
project's step (nav + predict + update A + update B + feedbacks, mode ogc with its nine states:
``unlearnt_deviation = "dwell"``) and the same model through FilterPy's ``KalmanFilter`` (F, Q, H, R and the update-A
cross-covariance M set per step from ``estimation.model``, then the same
feedback), checks that both give the same pose, calibration and covariance
(1e-12, covariance normalised by its diagonal) and reports microseconds per
step, and the default ogc's (the compass deviation as six consider states: 15) against it in the same
run, and og's step with the heading error's second order in its reported covariance against og's without
it (``og_second_order_ratio``). ``bench_batched`` reports filter-steps per second of ``BatchedIKF``.

FilterPy is a test extra, imported only here; when it is missing the FilterPy
figures are None and ``note`` says so.

    python3 benchmarks/bench_ikf.py [--steps 4000]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from firmware_bridge.angles import wrap_pi
from firmware_bridge.estimation import model
from firmware_bridge.estimation.batched import BatchedIKF
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter, initial_covariance
from firmware_bridge.estimation.nav import KIND_ODOMETRY, NavState, propagate

__all__ = ["bench_ikf_step", "bench_batched", "main"]

DT_S = 0.1


def _inputs(n_steps: int, seed: int = 1) -> list[tuple[float, float, float, float, float, float]]:
    """A clean drive (straights and turns, every sensor present): every update is applied."""
    rng = np.random.default_rng(seed)
    out = []
    theta = 0.0
    for k in range(n_steps):
        w = 0.4 if (k // 100) % 2 else 0.0
        v = 0.2 if w == 0.0 else 0.05
        sr = (v + w * 0.357 / 2) * DT_S
        sl = (v - w * 0.357 / 2) * DT_S
        theta += w * DT_S
        dr = 1.002 * sr + rng.normal(0, 3e-5)  # within the default encoder noise (1e-6 m^2 per m)
        dl = 0.998 * sl + rng.normal(0, 3e-5)
        dpsi = 1.003 * w * DT_S + 0.001 * DT_S + rng.normal(0, 2e-4)
        comp = wrap_pi(theta + rng.normal(0, 0.02))
        out.append((k * DT_S, DT_S, float(dl), float(dr), float(dpsi), float(comp)))
    return out


class _FilterPyIKF:
    """The same IKF written with FilterPy's KalmanFilter for the linear algebra."""

    def __init__(self, config: FilterConfig) -> None:
        from filterpy.kalman import KalmanFilter  # test extra: imported only here

        self.cfg = config
        self.nav = NavState()
        self.kf = KalmanFilter(dim_x=9, dim_z=1)
        self.kf.P = initial_covariance(config.noise, None)
        self.kf.x = np.zeros((9, 1))
        self._m2 = config.deviation_second_moments()
        self._dwell = model.HeadingDwell(math.radians(config.noise.compass_decorrelation_deg))
        self._odo_rate = 0.0  # the previous step's odometry yaw rate (update A's timing term, model.py)

    def _feedback(self) -> None:
        d = self.kf.x[:, 0]
        n = self.nav
        n.x_m -= d[0]
        n.y_m -= d[1]
        n.theta_rad -= d[2]
        n.eps_r += d[3]
        n.eps_l += d[4]
        n.b_m += d[5]
        n.theta_gyro_rad -= d[6]
        n.eps_g += d[7]
        n.bias_g_rad_s += d[8]
        self.kf.x = np.zeros((9, 1))

    def step(self, t_s, dt_s, d_left_m, d_right_m, dpsi_rad, compass_rad) -> None:
        cfg, noise, kf = self.cfg, self.cfg.noise, self.kf
        inc = propagate(self.nav, KIND_ODOMETRY, dt_s, d_left_m, d_right_m, dpsi_rad, cfg.wheelbase_nominal_m)
        kf.F = model.transition_matrix(inc)
        kf.Q = model.process_noise(inc, noise)
        kf.predict()
        # update A (correlated noise: FilterPy's M = cov(x, v))
        h = model.h_update_a(inc).reshape(1, 9)
        rate_change, self._odo_rate = inc.dtheta_odo_rad / dt_s - self._odo_rate, inc.dtheta_odo_rad / dt_s
        r = model.r_update_a(inc, noise, rate_change)
        m = np.zeros((9, 1))
        m[[0, 1, 2, 6], 0] = model.cross_covariance_a(inc, noise)
        z = model.z_update_a(inc)
        if z * z / (float((h @ kf.P @ h.T)[0, 0]) + r) <= cfg.gate_a_chi2:
            kf.M = m
            kf.update_correlated(np.array([[z]]), R=np.array([[r]]), H=h)
            self._feedback()
        else:  # a rejected update A: the heading follows the gyro over the interval (as the project does)
            self.nav.theta_rad -= z
            kf.P[2, 2] += noise.gyro_arw_rad_per_rtsec ** 2 * dt_s + model.delay_var_a(noise, rate_change)
        # update B (ogc's compass noise: the deviation it does not estimate, held while the heading is held)
        h2 = model.h_update_b().reshape(1, 9)
        y = wrap_pi(self.nav.theta_rad - compass_rad)
        var = model.ogc_compass_var(noise, self._m2, self.nav.theta_rad, 0.0, math.radians(cfg.compass_offset_deg),
                                    cfg.compass_offset_captured, inc.dpsi_rad / dt_s)
        r = model.r_update_b(noise, dt_s, self._dwell.update(self.nav.theta_rad, dt_s), var)
        if y * y / (kf.P[2, 2] + var) <= cfg.gate_b_chi2:
            kf.update(np.array([[y]]), R=np.array([[r]]), H=h2)
            self._feedback()


def _max_normalised_diff(p_a: np.ndarray, p_b: np.ndarray) -> float:
    d = np.sqrt(np.diag(p_b))
    return float((np.abs(p_a - p_b) / np.outer(d, d)).max())


def bench_ikf_step(n_steps: int = 4000, repeats: int = 3) -> dict[str, float | None | str]:
    """Microseconds per ogc step: project vs FilterPy, on identical inputs (checked to 1e-12).

    The two implementations run alternately ``repeats`` times from fresh filters and each
    reports its fastest run (as timeit does: other processes only ever slow a run down).
    """
    if n_steps < 10:
        raise ValueError("n_steps must be >= 10")
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    cfg = FilterConfig(mode="ogc", unlearnt_deviation="dwell")
    consider = FilterConfig(mode="ogc")
    og, og_linear = FilterConfig(mode="og"), FilterConfig(mode="og", heading_second_order=False)
    inputs = _inputs(n_steps)

    def timed(make, call) -> tuple[float, object]:
        f = make()
        t0 = time.perf_counter()
        for args in inputs:
            call(f, args)
        return (time.perf_counter() - t0) / n_steps * 1e6, f

    try:
        _FilterPyIKF(cfg)
        have_filterpy = True
    except ImportError:
        have_filterpy = False
    project_us = project_step_us = filterpy_us = consider_us = og_us = og_linear_us = float("inf")
    ours = theirs = None
    for _ in range(repeats):
        us, ours = timed(lambda: IndirectKalmanFilter(cfg), lambda f, a: f.advance(*a))
        project_us = min(project_us, us)
        us, _f = timed(lambda: IndirectKalmanFilter(cfg), lambda f, a: f.step(*a))
        project_step_us = min(project_step_us, us)
        us, _f = timed(lambda: IndirectKalmanFilter(consider), lambda f, a: f.advance(*a))
        consider_us = min(consider_us, us)
        # og with the heading error's second order in its reported covariance (second_order.py), and without
        us, _f = timed(lambda: IndirectKalmanFilter(og), lambda f, a: f.step(*a[:5], None))
        og_us = min(og_us, us)
        us, _f = timed(lambda: IndirectKalmanFilter(og_linear), lambda f, a: f.step(*a[:5], None))
        og_linear_us = min(og_linear_us, us)
        if have_filterpy:
            us, theirs = timed(lambda: _FilterPyIKF(cfg), lambda f, a: f.step(*a))
            filterpy_us = min(filterpy_us, us)
    out: dict[str, float | None | str] = {"project_us": project_us, "project_step_with_result_us": project_step_us,
                                          "consider_us": consider_us, "consider_ratio": consider_us / project_us,
                                          "og_us": og_us, "og_linear_us": og_linear_us,
                                          "og_second_order_ratio": og_us / og_linear_us,
                                          "filterpy_us": None, "ratio": None, "max_diff": None, "note": ""}
    if not have_filterpy:
        out["note"] = "filterpy is not installed (pip install -e '.[test]'): FilterPy figures skipped"
        return out
    a, b = ours.nav, theirs.nav
    diffs = [abs(getattr(a, f) - getattr(b, f)) for f in ("x_m", "y_m", "theta_rad", "theta_gyro_rad", "eps_r",
                                                            "eps_l", "b_m", "eps_g", "bias_g_rad_s")]
    max_diff = max(max(diffs), _max_normalised_diff(ours.P, theirs.kf.P))
    if not max_diff < 1e-12:
        raise RuntimeError(f"project and FilterPy disagree by {max_diff:.3e} (> 1e-12)")
    if ours.counts["A_applied"] != n_steps or ours.counts["B_applied"] != n_steps:
        raise RuntimeError(f"not every update was applied: {ours.counts}")
    out.update(filterpy_us=filterpy_us, ratio=project_us / filterpy_us, max_diff=max_diff)
    return out


def bench_batched(ns=(1, 10, 100, 1000), n_steps: int = 200, repeats: int = 3) -> list[dict[str, float]]:
    """Filter-steps per second of BatchedIKF (the nine-state ogc, every update applied) for each N.

    Each N runs ``repeats`` times from a fresh filter and reports the fastest run (as timeit does:
    the other processes of a shared machine only ever slow a run down).
    """
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    cfg = FilterConfig(mode="ogc", unlearnt_deviation="dwell")  # the nine-state ogc (the batched filter's)
    inputs = _inputs(n_steps)
    results = []
    for n in ns:
        ones = np.ones(n)
        rows = [(ones * a[2], ones * a[3], ones * a[4], ones * a[5]) for a in inputs]
        best = float("inf")
        for _ in range(repeats):
            f = BatchedIKF(n, cfg)
            f.step(DT_S, *rows[0])  # warm-up (allocations)
            t0 = time.perf_counter()
            for dl, dr, dp, comp in rows:
                f.step(DT_S, dl, dr, dp, comp)
            best = min(best, time.perf_counter() - t0)
        results.append({"n": n, "steps_per_s": n * n_steps / best, "us_per_batch_step": best / n_steps * 1e6})
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=4000, help="steps of the single-filter comparison")
    parser.add_argument("--batched-steps", type=int, default=200, help="steps per batched run")
    args = parser.parse_args(argv)
    r = bench_ikf_step(args.steps)
    print(f"project IKF step (predict + A + B + feedback): {r['project_us']:.1f} us"
          f"  (with StepResult: {r['project_step_with_result_us']:.1f} us)")
    print(f"the default ogc (deviation as consider states, 15 states): {r['consider_us']:.1f} us, "
          f"{r['consider_ratio']:.2f}x the nine-state step")
    print(f"og with the heading error's second order (with StepResult): {r['og_us']:.1f} us, "
          f"{r['og_second_order_ratio']:.2f}x og without it ({r['og_linear_us']:.1f} us)")
    if r["filterpy_us"] is None:
        print(r["note"])
    else:
        verdict = "meets" if r["ratio"] <= 0.5 else "MISSES"
        print(f"FilterPy KalmanFilter, same model:           {r['filterpy_us']:.1f} us")
        print(f"ratio project/FilterPy: {r['ratio']:.2f}  ({verdict} the 0.5 target); "
              f"max difference {r['max_diff']:.1e}")
    for row in bench_batched(n_steps=args.batched_steps):
        print(f"batched N={row['n']:5d}: {row['steps_per_s']:12,.0f} filter-steps/s "
              f"({row['us_per_batch_step']:.0f} us per batch step)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
