"""BatchedIKF == N independent IndirectKalmanFilter instances, to 1e-12."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_drive import random_inputs

from firmware_bridge.estimation.batched import COMPASS_STATES, UPDATE_CODES, BatchedIKF
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter

pytestmark = pytest.mark.module_time(s=11)  # the longest modules start first (tests/conftest.py)

NAV_FIELDS = ("x_m", "y_m", "theta_rad", "theta_gyro_rad", "eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s")


def _nan(v):
    return math.nan if v is None else v


def _compare(batched: BatchedIKF, singles, k: int) -> None:
    for i, f in enumerate(singles):
        p = f.P
        d = np.sqrt(np.diag(p))
        assert (np.abs(batched.P[:, :, i] - p) / np.outer(d, d)).max() < 1e-12, (k, i)
        for name in NAV_FIELDS:
            assert getattr(batched, name)[i] == pytest.approx(getattr(f.nav, name), abs=1e-12, rel=0), (k, i, name)
        assert COMPASS_STATES[batched.compass_state[i]] == f.compass_state


@pytest.mark.parametrize("n, mode, steps", [(1, "ogc", 1200), (10, "ogc", 800), (10, "og", 500),
                                            (10, "gyro", 500), (10, "odometry", 300), (100, "ogc", 400)])
def test_batched_equals_single_filters(n, mode, steps):
    cfg = FilterConfig(mode=mode, unlearnt_deviation="dwell")
    cal = Calibration(eps_r=0.001, eps_r_var=1e-6, eps_l=-0.001, eps_l_var=1e-6, b_m=0.002, b_var_m2=1e-5,
                      eps_g=0.002, eps_g_var=1e-5, bias_g_rad_s=0.001, bias_g_var_rad2_s2=1e-6)
    streams = [random_inputs(seed, steps) for seed in range(n)]
    singles = [IndirectKalmanFilter(cfg, pose=(1.0, 2.0, 0.5), calibration=cal) for _ in range(n)]
    batched = BatchedIKF(n, cfg, pose=(1.0, 2.0, 0.5), calibration=cal)
    seen = set()
    for k in range(steps):
        rows = [s[k] for s in streams]
        results = [f.step(*r) for f, r in zip(singles, rows)]
        code_a, code_b = batched.step(rows[0][1], [r[2] for r in rows], [r[3] for r in rows],
                                      [_nan(r[4]) for r in rows], [_nan(r[5]) for r in rows], t_s=rows[0][0])
        for i, res in enumerate(results):
            assert (UPDATE_CODES[code_a[i]], UPDATE_CODES[code_b[i]]) == (res.updates["A"], res.updates["B"])
            seen.add((res.updates["A"], res.updates["B"]))
        if k % 50 == 0 or k == steps - 1:
            _compare(batched, singles, k)
    if mode == "ogc" and n >= 10:  # mixed outcomes inside one batch, resets included
        assert any(b == "reset" for _, b in seen) and any(a == "rejected" for a, _ in seen)


def test_batched_rejects_bad_arguments():
    with pytest.raises(ValueError):
        BatchedIKF(0, FilterConfig())
    b = BatchedIKF(3, FilterConfig(unlearnt_deviation="dwell"))
    with pytest.raises(ValueError):
        b.step(0.0, [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError):
        b.step(0.1, [0, math.nan, 0], [0, 0, 0])


def _run_against_singles(n, cfg, streams, steps, check_every=25):
    cal = Calibration(eps_r=0.001, eps_r_var=1e-6, eps_l=-0.001, eps_l_var=1e-6, b_m=0.002, b_var_m2=1e-5,
                      eps_g=0.002, eps_g_var=1e-5, bias_g_rad_s=0.001, bias_g_var_rad2_s2=1e-6)
    singles = [IndirectKalmanFilter(cfg, pose=(0.5, -1.0, 2.0), calibration=cal) for _ in range(n)]
    batched = BatchedIKF(n, cfg, pose=(0.5, -1.0, 2.0), calibration=cal)
    seen = set()
    for k in range(steps):
        rows = [s[k] for s in streams]
        results = [f.step(*r) for f, r in zip(singles, rows)]
        code_a, code_b = batched.step(rows[0][1], [r[2] for r in rows], [r[3] for r in rows],
                                      [_nan(r[4]) for r in rows], [_nan(r[5]) for r in rows], t_s=rows[0][0])
        for i, res in enumerate(results):
            assert (UPDATE_CODES[code_a[i]], UPDATE_CODES[code_b[i]]) == (res.updates["A"], res.updates["B"])
            seen.add((res.updates["A"], res.updates["B"]))
        if k % check_every == 0 or k == steps - 1:
            _compare(batched, singles, k)
    return batched, seen


@pytest.mark.parametrize("mode", ["ogc", "og"])
def test_batched_equals_single_filters_every_gyro_present(mode):
    """Every gyro increment present at every step: the factored all-gyro prediction runs each
    step (standstills, gyro bumps -> A rejected, compass outage -> failed -> reset included)."""
    n, steps = 12, 700
    streams = [random_inputs(100 + seed, steps, p_gyro_missing=0.0) for seed in range(n)]
    assert all(r[4] is not None for s in streams for r in s)
    _, seen = _run_against_singles(n, FilterConfig(mode=mode, unlearnt_deviation="dwell"), streams, steps)
    assert any(a == "rejected" for a, _ in seen)
    if mode == "ogc":
        assert any(b == "reset" for _, b in seen)


def test_batched_switches_between_all_gyro_and_mixed_steps():
    """Steps alternate between every gyro present and one filter's gyro missing (the general
    path) and an all-missing step: the state carried across the two code paths is the same."""
    n, steps = 6, 240
    streams = [random_inputs(7 + seed, steps, p_gyro_missing=0.0, compass_outage=None) for seed in range(n)]
    for k in range(steps):
        if k % 3 == 1:  # one filter without its gyro increment
            t, dt, dl, dr, _, c = streams[k % n][k]
            streams[k % n][k] = (t, dt, dl, dr, None, c)
        elif k % 17 == 0:  # nobody has one
            for s in streams:
                t, dt, dl, dr, _, c = s[k]
                s[k] = (t, dt, dl, dr, None, c)
    _, seen = _run_against_singles(n, FilterConfig(mode="ogc", unlearnt_deviation="dwell"), streams, steps, check_every=10)
    assert ("skipped", "applied") in seen and ("applied", "applied") in seen


def test_batched_covariance_views_are_symmetric_copies():
    n = 5
    b = BatchedIKF(n, FilterConfig(mode="ogc", unlearnt_deviation="dwell"))
    streams = [random_inputs(seed, 60) for seed in range(n)]
    for k in range(60):
        rows = [s[k] for s in streams]
        b.step(rows[0][1], [r[2] for r in rows], [r[3] for r in rows], [_nan(r[4]) for r in rows],
               [_nan(r[5]) for r in rows])
    p = b.P
    assert p.shape == (9, 9, n)
    assert np.array_equal(p, p.transpose(1, 0, 2))  # exactly symmetric, as stored
    for k in range(n):
        assert np.array_equal(b.covariance(k), p[:, :, k])
        assert np.all(np.linalg.eigvalsh(p[:, :, k]) > 0)
    p[0, 0, 0] = -1.0  # a copy: the filter is untouched
    assert b.P[0, 0, 0] > 0
