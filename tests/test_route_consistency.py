"""Consistent on every route, not only the rectangle (issue "Estimation beyond the paper").

Per route, N full-stack runs (seeds 401 .. 400+N, Table 1 errors drawn per seed, slip
and bumps on; all fused modes on the same sensor stream), asserted:

* every fused mode's (og, ogc, ogcd) average pose NEES halfway and at the end inside
  the two-sided 95 % band of an N-run average (measured at the seventh stop, 8 runs: 1.71-4.74
  on the three short routes, 3.46-5.07 on the random one (6 runs, band [1.37, 5.25]); in the
  20-run benchmark 28 of 30 are inside, ogcd 1.98 at the end of the figure-eight below and ogc
  4.44 at the end of the random route above, README);
* ogc and ogcd no worse than og in position (median final error).

The rectangle is the paper-claims campaign's (tests/test_paper_claims.py, 50 runs,
the same seeds). Here N = 8 per route (6 on the random route, three times as long) to
keep the suite's time (43 s on 2 cores alone, about 90 s of wall time inside the suite); the 20-run campaign the issue's table uses is
``benchmarks/route_consistency.py`` (its figures in the README). The band of an 8-run
average is [1.55, 4.92]: wide, but the table before the fixes (ogc at 5.4 and 6.7) is outside it.
Measured there (20 runs), the route table before the fixes had ogc at 5.4 (umbmark-cw)
and 6.7 (umbmark-ccw), og at 4.6 (figure-eight): the gyro-bias prior of the standstill
null was overconfident by 2x (devices/crs03.py), ogc counted the compass's
heading-dependent deviation as noise that decorrelates in 3 s however long the heading
was held, and took the four legs' deviations for independent (now consider states:
docs/compass-deviation.md), and the gyro's lag behind the odometry was unmodelled.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from firmware_bridge.runtime.simulate import RunResult, RunSpec, chi2_mean_bounds

pytestmark = [pytest.mark.slow, pytest.mark.module_time(s=87)]

SEED0 = 401
ROUTES = ("umbmark-cw", "umbmark-ccw", "figure-eight", "random")
#: runs per route: the random route drives 257 s, the others 70-110 s
N_RUNS = {"umbmark-cw": 8, "umbmark-ccw": 8, "figure-eight": 8, "random": 6}
FUSED = ("og", "ogc", "ogcd")


def _run(args: tuple[str, int]) -> RunResult:
    import logging

    from firmware_bridge.runtime.simulate import simulate_run

    logging.getLogger().setLevel(logging.ERROR)
    route, seed = args
    return simulate_run(RunSpec(route=route, seed=seed, modes=FUSED))


@pytest.fixture(scope="module")
def campaigns() -> dict[str, list[RunResult]]:
    jobs = [(route, SEED0 + i) for route in ROUTES for i in range(N_RUNS[route])]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        results = list(pool.map(_run, jobs))
    return {route: [r for (rt, _), r in zip(jobs, results) if rt == route] for route in ROUTES}


def _metric(results: list[RunResult], mode: str, key: str) -> np.ndarray:
    return np.array([r.metrics[mode][key] for r in results])




@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("mode", FUSED)
def test_nees_halfway_and_at_the_end_inside_the_band(campaigns, route, mode):
    lo, hi = chi2_mean_bounds(3, N_RUNS[route])
    results = campaigns[route]
    mid = float(np.mean(_metric(results, mode, "nees_mid")))
    end = float(np.mean(_metric(results, mode, "nees")))
    assert lo <= mid <= hi, f"{route} {mode}: halfway NEES {mid:.2f} outside [{lo:.2f}, {hi:.2f}]"
    assert lo <= end <= hi, f"{route} {mode}: final NEES {end:.2f} outside [{lo:.2f}, {hi:.2f}]"


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("mode", ["ogc", "ogcd"])
def test_the_compass_modes_are_no_worse_than_og_in_position(campaigns, route, mode):
    results = campaigns[route]
    og = float(np.median(_metric(results, "og", "final_error_m")))
    other = float(np.median(_metric(results, mode, "final_error_m")))
    assert other <= og, f"{route}: {mode} median final error {other * 100:.1f} cm > og's {og * 100:.1f} cm"


def test_every_run_drove_its_route(campaigns):
    for route, results in campaigns.items():
        assert len(results) == N_RUNS[route]
        for r in results:
            assert r.counts["bridge"]["fused"] > 300, (route, r.spec.seed)  # > 30 s of 10 Hz ticks fused
            assert all(np.isfinite(r.metrics[m]["final_error_m"]) for m in FUSED)
