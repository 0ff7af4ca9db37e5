"""The heading error's second order in the reported position covariance (estimation/second_order.py).

The expected figures come from the geometry, not from the code: a robot whose heading is off by ``d`` drives
two legs of ``L`` at right angles. The estimate ends at (L, L); the truth at
``(L cos d + L sin d, L cos d - L sin d)`` (estimate minus truth: ``d`` as the model note defines the heading
error). Along (1, -1) the error is ``-sqrt(2) L sin d``, first order, the linear filter's; along (1, 1) it is
``sqrt(2) L (1 - cos d)``, second order only: variance ``L^2 sigma^4`` for ``d ~ N(0, sigma^2)`` (to a
relative ``sigma^2``), which the linear filter reports as nothing.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.estimation.second_order import HeadingSecondOrder

SIGMA_D = math.radians(5.0)
LEG_M = 10.0
DT_S = 0.1
WHEELBASE_M = 0.357

# every noise and prior tiny but the start heading's: the truth below has only d
QUIET = NoiseConfig(encoder_var_m2_per_m=1e-14, initial_position_std_m=1e-7, initial_heading_std_rad=SIGMA_D,
                    prior_eps_r_std=1e-9, prior_eps_l_std=1e-9, prior_b_std_m=1e-9, prior_eps_g_std=1e-9,
                    prior_bias_g_std_rad_s=1e-9, prior_eps_r_mean=0.0, prior_eps_l_mean=0.0, prior_b_mean_m=0.0,
                    prior_eps_g_mean=0.0, encoder_scale_rw_std_per_rtsec=1e-12, wheelbase_rw_std_m_per_rtsec=1e-12,
                    gyro_scale_rw_std_per_rtsec=1e-12, gyro_bias_rw_std_rad_s_per_rtsec=1e-12)


def _two_legs() -> list[tuple[float, float]]:
    """(left, right) wheel increments: L along x at 0.2 m/s, a quarter turn on the spot, L along y."""
    leg = [(0.02, 0.02)] * int(round(LEG_M / 0.02))
    arc = 0.5 * WHEELBASE_M * (math.pi / 2) / 20
    return leg + [(-arc, arc)] * 20 + leg


def _reported_position_cov(second_order: bool) -> tuple[np.ndarray, tuple[float, float]]:
    f = IndirectKalmanFilter(FilterConfig(mode="odometry", wheelbase_nominal_m=WHEELBASE_M, noise=QUIET,
                                          heading_second_order=second_order))
    t = 0.0
    for left, right in _two_legs():
        t += DT_S
        r = f.step(t, DT_S, left, right, None, None)
    return np.array(r.cov_pose)[:2, :2], (r.x_m, r.y_m)


def test_the_estimate_ends_where_the_legs_say():
    _, (x, y) = _reported_position_cov(True)
    assert x == pytest.approx(LEG_M, abs=1e-9) and y == pytest.approx(LEG_M, abs=1e-9)


def test_the_second_order_covariance_is_the_monte_carlo_one_and_the_linear_filter_misses_it():
    d = np.random.default_rng(5).normal(0.0, SIGMA_D, 400_000)
    err = np.stack([LEG_M - LEG_M * np.cos(d) - LEG_M * np.sin(d),
                    LEG_M + LEG_M * np.sin(d) - LEG_M * np.cos(d)])  # estimate (L, L) minus truth
    mc = np.cov(err)
    with_term, _ = _reported_position_cov(True)
    without, _ = _reported_position_cov(False)
    u = np.array([1.0, 1.0]) / math.sqrt(2.0)  # second order only
    v = np.array([1.0, -1.0]) / math.sqrt(2.0)  # first order: both filters have it
    assert u @ mc @ u == pytest.approx(LEG_M ** 2 * SIGMA_D ** 4, rel=0.02)  # the geometry's figure
    assert u @ with_term @ u == pytest.approx(u @ mc @ u, rel=0.03)
    assert u @ without @ u < 1e-3 * (u @ mc @ u)
    for p in (with_term, without):
        assert v @ p @ v == pytest.approx(v @ mc @ v, rel=0.02)
    assert np.allclose(with_term, mc, rtol=0.03, atol=1e-3 * LEG_M ** 2 * SIGMA_D ** 4)


def test_only_the_modes_without_a_compass_or_blocks_carry_it():
    for mode, carries in (("odometry", True), ("gyro", True), ("og", True), ("ogc", False), ("ogcd", False),
                          ("oga", False), ("ogca", False)):
        f = IndirectKalmanFilter(FilterConfig(mode=mode))
        assert (f._second_order is not None) is carries, mode
        assert IndirectKalmanFilter(FilterConfig(mode=mode, heading_second_order=False))._second_order is None


def test_the_filters_own_covariance_and_estimates_do_not_change():
    rng = np.random.default_rng(11)
    steps = [(0.02 + rng.normal(0, 1e-3), 0.02 + rng.normal(0, 1e-3), rng.normal(0, 2e-3)) for _ in range(400)]
    filters = [IndirectKalmanFilter(FilterConfig(mode="og", heading_second_order=on)) for on in (True, False)]
    t = 0.0
    for left, right, dpsi in steps:
        t += DT_S
        a, b = (f.step(t, DT_S, left, right, (right - left) / WHEELBASE_M + dpsi, None) for f in filters)
    assert np.array_equal(filters[0].P, filters[1].P)
    assert (a.x_m, a.y_m, a.theta_rad) == (b.x_m, b.y_m, b.theta_rad)
    assert np.array(a.cov_pose)[2].tolist() == np.array(b.cov_pose)[2].tolist()  # the heading row as it was
    extra = np.array(a.cov_pose)[:2, :2] - np.array(b.cov_pose)[:2, :2]
    assert np.all(np.linalg.eigvalsh(extra) >= -1e-18) and extra.trace() > 0  # it only adds


def test_a_covariance_that_cannot_be_solved_forgets_instead_of_failing():
    term = HeadingSecondOrder(3)
    f = np.eye(3)
    f[0, 2], f[1, 2] = -0.0, 0.02
    p = np.diag([1e-4, 1e-4, 1e-3])
    term.predict(p, f, p)
    assert term.pose_covariance(p)[0] > 0
    bad = p.copy()
    bad[2, 2] = math.nan
    term.predict(p, f, bad)
    assert term.pose_covariance(p) == (0.0, 0.0, 0.0)
    singular = np.diag([1e-4, 0.0, 1e-3])  # a state known exactly: the regression on the others
    term.predict(singular, f, singular)
    assert all(math.isfinite(v) for v in term.pose_covariance(singular))


def test_the_config_key_reaches_the_filter():
    from firmware_bridge.config import default_config
    from firmware_bridge.runtime.assembly import filter_config_from as filter_config

    cfg = default_config()
    assert filter_config(cfg, "og").heading_second_order is True
    off = cfg.replace(filter=replace(cfg.filter, heading_second_order=False))
    assert filter_config(off, "og").heading_second_order is False


def test_the_compiled_kernels_equal_the_numpy_expressions():
    from firmware_bridge.estimation import compiled

    if not compiled.AVAILABLE:
        pytest.skip("numba is not available: the numpy path is the only one")
    rng = np.random.default_rng(3)
    fast_path, numpy_path = HeadingSecondOrder(9), HeadingSecondOrder(9)
    for _ in range(50):
        a = rng.normal(size=(9, 9)) * np.logspace(-5, -1, 9)  # variances over eight decades, as a filter's
        p_prev = a @ a.T
        p_prev += np.diag(0.5 * np.diag(p_prev))  # correlations well inside +-1: a conditioned regression
        f = np.eye(9)
        f[0, 2], f[1, 2], f[2, 3], f[2, 4] = rng.normal(0, 0.02, 4)
        p_pred = f @ p_prev @ f.T + np.diag(np.logspace(-12, -6, 9))
        fast_path.predict(p_prev, f, p_pred)
        numpy_path._m[0, 2, 2] += f[1, 2]
        numpy_path._m[1, 2, 2] -= f[0, 2]
        numpy_path._carry_numpy(p_prev, f, p_pred)
        scale = np.abs(numpy_path._m).max()
        assert np.abs(fast_path._m - numpy_path._m).max() <= 1e-10 * scale
        assert fast_path.pose_covariance(p_pred) == pytest.approx(numpy_path._pose_covariance_numpy(p_pred),
                                                                  rel=1e-10)
    # a covariance that is not positive definite: the kernel refuses, the numpy path takes it (least squares)
    singular = np.diag([1e-4, 0.0, 1e-3, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
    f = np.eye(9)
    f[1, 2] = 0.02
    carried, ok = compiled.second_order_carry_kernel(fast_path._m, f, singular, singular)
    assert not ok and carried is fast_path._m
    fast_path.predict(singular, f, singular)
    assert all(math.isfinite(v) for v in fast_path.pose_covariance(singular))


def test_the_first_step_compiles_nothing_more_than_warm_did():
    """warm() compiles the carry for the array type the filter passes (a read-only view of the propagator's
    work array): the first tick must not fall on a compile (about a second with an empty cache). In a fresh
    process, where nothing else has called the kernels yet."""
    import subprocess
    import sys

    from firmware_bridge.estimation import compiled

    if not compiled.AVAILABLE:
        pytest.skip("numba is not available")
    code = """
from firmware_bridge.estimation import compiled
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
f = IndirectKalmanFilter(FilterConfig(mode="og"))  # warms the kernels
kernels = (compiled.second_order_carry_kernel, compiled.second_order_cov_kernel)
before = [len(k.signatures) for k in kernels]
for i in range(3):
    f.step(0.1 * (i + 1), 0.1, 0.02, 0.021, 0.0028, None)
print(before, [len(k.signatures) for k in kernels])
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    before, after = out.stdout.strip().split("] [")
    assert before + "]" == "[" + after, out.stdout
