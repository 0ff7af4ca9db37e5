"""BatchedIKF == N independent IndirectKalmanFilter instances, to 1e-12."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_drive import random_inputs

from firmware_bridge.estimation.batched import COMPASS_STATES, UPDATE_CODES, BatchedIKF
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter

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
    cfg = FilterConfig(mode=mode)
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
    b = BatchedIKF(3, FilterConfig())
    with pytest.raises(ValueError):
        b.step(0.0, [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError):
        b.step(0.1, [0, math.nan, 0], [0, 0, 0])
