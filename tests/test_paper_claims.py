"""The seed paper's claims, checked on the whole emulated stack (issue "The estimator ... simulate").

50 full-stack runs of the paper's rectangle (world -> emulators -> bytes ->
drivers -> ticks -> the five filters), systematic errors drawn uniformly inside
Table 1, slip and bumps on, seeds 401-450 (the seeds of every campaign: on seeds
1-50 the standstill null measurement happened to be off by only 0.67 of its stated
sigma, against 0.90-1.01 on 210 other seeds, which put every mode's NEES below the
band once that sigma was right). What is asserted is what the data show; what the
paper claims and the data do not show is asserted the other way round (so that
a change which makes it hold is noticed) and reported in the README:

* odometry's final error is *not* in the tens of centimetres for the typical
  run here (median 8.3 cm, p90 22.9 cm on seeds 401-450): the mission closes its loop on the
  robot's own odometry and most Table 1 draws are far from the paper robot's
  corner of the ranges.

Consistency: average final pose NEES of og and ogc inside the 95 % band of 50
runs; the observable calibration combinations (ikf-model.md "observability")
converge with an honest variance, the unobservable one keeps its variance.

Each run's final filter state (estimates and the full parameter covariance,
for the combinations' sigmas) is taken from the station that ``simulate_run``
builds, in the worker process.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
import pytest

from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.simulate import RunResult, RunSpec, chi2_mean_bounds, summarize

pytestmark = [pytest.mark.slow, pytest.mark.module_time(s=76)]

N_RUNS = 50
SEED0 = 401  # the seeds of every route campaign (tests/test_route_consistency.py, benchmarks/route_consistency.py)
B_NOMINAL_M = 0.357
PARAMS = ("eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s")
PARAM_ROWS = [3, 4, 5, 7, 8]


def _run_one(seed: int) -> tuple[RunResult, dict[str, tuple[list[float], list[list[float]]]]]:
    """One full-stack run; also the final (estimates, 5x5 parameter covariance) of each filter."""
    import logging

    import firmware_bridge.runtime.simulate as sim

    logging.getLogger().setLevel(logging.ERROR)
    grabbed: dict[str, Any] = {}
    build = sim.build_station

    def keep_station(*args: Any, **kwargs: Any) -> Any:
        grabbed["station"] = station = build(*args, **kwargs)
        return station

    sim.build_station = keep_station
    try:
        result = sim.simulate_run(RunSpec(seed=seed))
    finally:
        sim.build_station = build
    params = {}
    for mode, f in grabbed["station"].filters.items():
        n = f.nav
        params[mode] = ([n.eps_r, n.eps_l, n.b_m, n.eps_g, n.bias_g_rad_s],
                        f.P[np.ix_(PARAM_ROWS, PARAM_ROWS)].tolist())
    return result, params


@pytest.fixture(scope="module")
def campaign() -> dict[str, Any]:
    seeds = list(range(SEED0, SEED0 + N_RUNS))
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        out = list(pool.map(_run_one, seeds))
    results = [r for r, _ in out]
    return {"results": results, "params": [p for _, p in out], "summary": summarize(results)}


def _final_errors_m(campaign: dict[str, Any], mode: str) -> np.ndarray:
    return np.array([r.metrics[mode]["final_error_m"] for r in campaign["results"]])


def test_every_run_completed_the_rectangle(campaign):
    for r in campaign["results"]:
        assert r.counts["bridge"]["fused"] > 500, r.spec.seed  # ~75 s of 10 Hz ticks fused
        for mode in ("odometry", "gyro", "og", "ogc"):
            assert math.isfinite(r.metrics[mode]["final_error_m"])


def test_og_halves_odometry_and_beats_the_gyro_baseline_and_ogc_beats_both(campaign):
    med = {m: float(np.median(_final_errors_m(campaign, m))) for m in ("odometry", "gyro", "og", "ogc")}
    assert med["og"] <= 0.5 * med["odometry"], med  # the paper: 15.1 vs 43.6 cm
    assert med["og"] <= med["gyro"], med
    assert med["ogc"] < med["gyro"], med
    assert med["ogc"] < med["og"], med


def test_odometry_error_as_measured_not_as_in_the_paper(campaign):
    """Asserted as measured (module docstring): flip it if the stack changes so the paper's claim holds."""
    odo = _final_errors_m(campaign, "odometry")
    assert np.median(odo) < 0.10  # the paper: 43.6 cm; here ~8 cm for the median draw
    assert np.percentile(odo, 90) > 0.10  # tens of centimetres only for the worse draws


def test_ogc_heading_error_is_bounded_by_the_compass_accuracy(campaign):
    accuracy_deg = NoiseConfig().compass_std_deg  # CMPS03: 3-4 deg
    final = np.abs([r.metrics["ogc"]["final_heading_error_deg"] for r in campaign["results"]])
    rmse = np.array([r.metrics["ogc"]["heading_rmse_deg"] for r in campaign["results"]])
    og_final = np.abs([r.metrics["og"]["final_heading_error_deg"] for r in campaign["results"]])
    detail = f"ogc final {np.sort(final)[-5:]}, rmse {np.sort(rmse)[-5:]}, og final {np.sort(og_final)[-5:]}"
    assert np.percentile(final, 90) < accuracy_deg, detail
    assert np.percentile(rmse, 90) < accuracy_deg, detail
    # the emulated compass itself can be off by twice its deviation amplitude (3 deg) at some bearings
    assert final.max() < 2 * accuracy_deg, detail
    # Not asserted, as measured: ogc's final heading error (RMS 1.5 deg over 50 runs) is NOT smaller
    # than og's (1.4 deg): the 3 deg heading-dependent deviation the compass feeds in on the legs
    # costs as much as it saves; ogc's gain is in position (median final error) and its bounded heading.
    assert np.sqrt(np.mean(og_final ** 2)) < 2 * accuracy_deg, detail


def test_ogc_final_pose_nees_inside_the_95_percent_band(campaign):
    lo, hi = chi2_mean_bounds(3, N_RUNS)
    assert (lo, hi) == pytest.approx((2.360, 3.716), abs=2e-3)  # the design note's figures
    nees = np.array([r.metrics["ogc"]["nees"] for r in campaign["results"]])
    assert lo <= nees.mean() <= hi, f"ogc: average NEES {nees.mean():.2f} outside [{lo:.2f}, {hi:.2f}]"
    assert campaign["summary"]["modes"]["ogc"]["nees"]["inside"]


@pytest.mark.parametrize("mode", ["odometry", "gyro", "og"])
def test_other_modes_are_not_overconfident(campaign, mode):
    """At the end of the route, measured (seeds 401-450, the ninth stop, their reported covariance with the
    heading error's second order): odometry 2.70 and gyro 2.57 inside the band; og 2.33 *below* it
    (conservative; 3.06, 2.70 and 2.35 without the second order). The route is closed: errors that close with it (a rectangle
    scaled by a common-mode encoder error still ends at its start) count in P but not in the final
    error. None is above the band; halfway round every mode is inside (next test)."""
    lo, hi = chi2_mean_bounds(3, N_RUNS)
    nees = np.array([r.metrics[mode]["nees"] for r in campaign["results"]])
    assert 0.5 < nees.mean() <= hi, f"{mode}: average NEES {nees.mean():.2f} above {hi:.2f}"


@pytest.mark.parametrize("mode", ["odometry", "gyro", "og", "ogc", "ogcd"])
def test_pose_nees_halfway_round_is_inside_the_band(campaign, mode):
    """Measured (seeds 401-450, the seventh stop): odometry 3.14, gyro 2.69, og 2.93, ogc 3.08, ogcd 2.75
    in [2.36, 3.72]."""
    lo, hi = chi2_mean_bounds(3, N_RUNS)
    nees = np.array([r.metrics[mode]["nees_mid"] for r in campaign["results"]])
    assert lo <= nees.mean() <= hi, f"{mode}: mid-route NEES {nees.mean():.2f} outside [{lo:.2f}, {hi:.2f}]"


def _combination(campaign: dict[str, Any], mode: str, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per run: error (truth - estimate) of a.params and its filter sigma sqrt(a P a^T)."""
    err, sigma = [], []
    for r, p in zip(campaign["results"], campaign["params"]):
        est, cov = p[mode]
        truth = np.array([r.truth_calibration[k] for k in PARAMS])
        err.append(float(a @ (truth - np.array(est))))
        sigma.append(math.sqrt(float(a @ np.array(cov) @ a)))
    return np.array(err), np.array(sigma)


def _prior_sigma(a: np.ndarray) -> float:
    return math.sqrt(float(a @ np.array(NoiseConfig().prior_parameter_cov()) @ a))


OBSERVABLE = {  # coefficient vectors over (eps_r, eps_l, b_m, eps_g, bias_g)
    "differential encoder scale": np.array([1.0, -1.0, 0.0, 0.0, 0.0]),
    "gyro bias": np.array([0.0, 0.0, 0.0, 0.0, 1.0]),
}


@pytest.mark.parametrize("mode", ["og", "ogc"])
@pytest.mark.parametrize("name", sorted(OBSERVABLE))
def test_observable_combinations_converge_with_an_honest_variance(campaign, mode, name):
    a = OBSERVABLE[name]
    err, sigma = _combination(campaign, mode, a)
    z = err / sigma
    assert np.median(sigma) < 0.5 * _prior_sigma(a)  # learnt: the variance shrank
    assert np.mean(np.abs(z) < 3.0) >= 0.95  # each run's error within ~3 sigma
    assert 0.5 < math.sqrt(float(np.mean(z ** 2))) < 1.5  # normalized RMS about 1
    assert abs(float(np.mean(z))) < 3.0 / math.sqrt(N_RUNS) + 0.2  # no systematic pull


@pytest.mark.parametrize("mode", ["og", "ogc"])
def test_common_mode_scale_against_wheelbase_keeps_its_variance(campaign, mode):
    """(eps_R + eps_L)/2 against b/B: not separable without absolute position.

    Moving the parameters along ``v`` (common-mode scale +t, wheelbase -t*B) leaves every
    turn's discrepancy (common + b/B - eps_g) and the differential unchanged, so no
    measurement here carries information along it: the information ``v^T P^-1 v`` must
    stay what the prior gave (it must not grow as if something had been learnt).
    """
    v = np.array([1.0, 1.0, -B_NOMINAL_M, 0.0, 0.0])
    info0 = float(v @ np.linalg.solve(np.array(NoiseConfig().prior_parameter_cov()), v))
    ratios = []
    for p in campaign["params"]:
        cov = np.array(p[mode][1])
        ratios.append(float(v @ np.linalg.solve(cov, v)) / info0)
    ratios = np.array(ratios)
    assert ratios.max() < 1.5, f"information along the unobservable direction grew: {np.sort(ratios)[-5:]}"
    assert ratios.min() > 0.5  # nor did the variance grow without cause


def test_ogcd_is_consistent_and_ends_closest(campaign):
    """The compass deviation learnt (mode ogcd, docs/compass-deviation.md): measured (seeds 401-450, the
    seventh stop) its final NEES 2.48 in [2.36, 3.72] (ogc's 2.69), median final error 0.7 cm against ogc's
    1.0 and og's 2.7."""
    lo, hi = chi2_mean_bounds(3, N_RUNS)
    nees = np.array([r.metrics["ogcd"]["nees"] for r in campaign["results"]])
    assert lo <= nees.mean() <= hi, f"ogcd: average NEES {nees.mean():.2f} outside [{lo:.2f}, {hi:.2f}]"
    med = {m: float(np.median(_final_errors_m(campaign, m))) for m in ("og", "ogc", "ogcd")}
    assert med["ogcd"] <= med["ogc"] <= med["og"], med
