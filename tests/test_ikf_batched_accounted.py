"""BatchedIKF with one noise setting per filter, stepped as the bridge steps its filters
(``step_accounted``: encoder gaps, rejected updates A, a run of rejections the gyro's health check
confirms), equals N single IndirectKalmanFilter.step_accounted, to 1e-12; its per-filter NIS and
innovations are the ones the single filters report."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from synthetic_drive import random_inputs

from firmware_bridge.estimation.batched import COMPASS_STATES, UPDATE_CODES, BatchedIKF
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.noise import NoiseConfig

NAV_FIELDS = ("x_m", "y_m", "theta_rad", "theta_gyro_rad", "eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s")
CAL = Calibration(eps_r=0.001, eps_r_var=1e-6, eps_l=-0.001, eps_l_var=1e-6, b_m=0.002, b_var_m2=1e-5,
                  eps_g=0.002, eps_g_var=1e-5, bias_g_rad_s=0.001, bias_g_var_rad2_s2=1e-6)


def _variants(n: int) -> list[NoiseConfig]:
    """n different settings of every figure the batched step vectorises."""
    rng = np.random.default_rng(42)
    base = NoiseConfig()
    out = []
    for _ in range(n):
        out.append(dataclasses.replace(
            base, encoder_var_m2_per_m=base.encoder_var_m2_per_m * rng.uniform(0.3, 30),
            gyro_arw_rad_per_rtsec=base.gyro_arw_rad_per_rtsec * rng.uniform(0.2, 5),
            compass_std_deg=rng.uniform(1.0, 8.0), compass_correlation_time_s=rng.uniform(0.0, 6.0),
            bump_lever_arm_m=rng.uniform(0.0, 0.4),
            gyro_bias_rw_std_rad_s_per_rtsec=base.gyro_bias_rw_std_rad_s_per_rtsec * rng.uniform(0.1, 10),
            encoder_scale_rw_std_per_rtsec=base.encoder_scale_rw_std_per_rtsec * rng.uniform(0.1, 10),
            initial_heading_std_rad=rng.uniform(1e-4, 1e-2),
            # ogc's compass noise (the deviation it does not estimate, held while the heading is held)
            compass_residual_std_deg=rng.uniform(0.3, 3.0), compass_decorrelation_deg=rng.choice([0.0, 20.0, 45.0]),
            compass_dwell_max_s=rng.uniform(5.0, 90.0), compass_update_period_s=rng.uniform(0.02, 0.2)))
    return out


def _reading_of(row, k: int, offset_deg: float = 37.0):
    """The compass reading's bearing (theta_C = offset - bearing) and read time (up to 0.15 s before the tick)."""
    if row[5] is None:
        return math.nan, math.nan
    return (offset_deg - math.degrees(row[5])) % 360.0, row[0] - 0.15 * ((k * 7919) % 100) / 100.0


def _stream_with_faults(seed: int, steps: int):
    """random_inputs plus what the bridge's accounting is for: encoder gaps (increments that start
    after the previous one ended) and runs of gyro outliers (updates A rejected) that end with the
    gyro missing (its health check tripped: the run owes its summed error)."""
    rows = [list(r) for r in random_inputs(seed, steps, p_gyro_missing=0.03)]
    gaps = {}
    for k in range(40, steps, 97):  # a run of 4 outliers of one sign, then 3 ticks without the gyro
        for j in range(4):
            if k + j < steps and rows[k + j][4] is not None:
                rows[k + j][4] += 0.05 * (j + 1)
        for j in range(4, 7):
            if k + j < steps:
                rows[k + j][4] = None
    for k in range(70, steps, 131):
        gaps[k] = 0.3 + 0.1 * (k % 7)
    return [tuple(r) for r in rows], gaps


def _nan(v):
    return math.nan if v is None else v


@pytest.mark.parametrize("mode, shared, timed", [("ogc", True, False), ("ogc", False, False), ("ogc", False, True),
                                                 ("og", True, False), ("gyro", True, False), ("odometry", True, False)])
def test_batched_with_noise_per_filter_equals_single_filters_stepped_accounted(mode, shared, timed):
    """``timed``: each reading with its bearing and read time, as the bridge passes them (ogc's compass
    noise takes the offset from the bearing and the rotation since the read)."""
    n, steps = 8, 700
    noises = _variants(n)
    cfg = FilterConfig(mode=mode, unlearnt_deviation="dwell")
    streams = [_stream_with_faults(3 if shared else 10 + i, steps) for i in range(n)]
    gaps = streams[0][1]
    singles = [IndirectKalmanFilter(dataclasses.replace(cfg, noise=nz), pose=(0.5, -1.0, 0.3), calibration=CAL)
               for nz in noises]
    batched = BatchedIKF(n, cfg, pose=(0.5, -1.0, 0.3), calibration=CAL, noise=noises)
    for f in singles:
        f.set_gyro_bias_prior(0.0005, 4e-8)
    batched.set_gyro_bias_prior(0.0005, 4e-8)
    seen = set()
    for k in range(steps):
        rows = [s[0][k] for s in streams]
        gap = gaps.get(k, 0.0)
        if timed:
            reads = [_reading_of(r, k + i) for i, r in enumerate(rows)]
            results = [f.step_accounted(*r, gap_s=gap, compass_bearing_deg=None if r[5] is None else b,
                                        compass_t_s=None if r[5] is None else t)
                       for f, r, (b, t) in zip(singles, rows, reads)]
            extra = {"compass_bearing_deg": [b for b, _ in reads], "compass_t_s": [t for _, t in reads]}
        else:
            results = [f.step_accounted(*r, gap_s=gap) for f, r in zip(singles, rows)]
            extra = {}
        code_a, code_b = batched.step_accounted(rows[0][0], rows[0][1], [r[2] for r in rows], [r[3] for r in rows],
                                                [_nan(r[4]) for r in rows], [_nan(r[5]) for r in rows], gap_s=gap,
                                                **extra)
        for i, res in enumerate(results):
            got = (UPDATE_CODES[code_a[i]], UPDATE_CODES[code_b[i]])
            assert got == (res.updates["A"], res.updates["B"]), (k, i)
            seen.add(got)
            for key, nis in (("A", batched.last_nis_a[i]), ("B", batched.last_nis_b[i])):
                want = res.nis[key]
                if want is None:
                    assert math.isnan(nis), (k, i, key)
                else:
                    assert nis == pytest.approx(want, rel=1e-9, abs=1e-12), (k, i, key)
        if k % 25 == 0 or k == steps - 1:
            for i, f in enumerate(singles):
                d = np.sqrt(np.diag(f.P))
                assert (np.abs(batched.covariance(i) - f.P) / np.outer(d, d)).max() < 1e-12, (k, i)
                for name in NAV_FIELDS:
                    assert getattr(batched, name)[i] == pytest.approx(getattr(f.nav, name), abs=1e-12, rel=0)
                assert COMPASS_STATES[batched.compass_state[i]] == f.compass_state
    if mode in ("og", "ogc"):
        # the stream reached every accounting branch: rejected A, and A skipped after a run of rejections
        assert any(a == "rejected" for a, _ in seen)
        assert any(a == "skipped" for a, _ in seen)
        assert sum(f.counts["A_rejected"] for f in singles) >= n * 4


def test_the_innovations_are_signed_and_their_squares_over_s_are_the_nis():
    n = 3
    b = BatchedIKF(n, FilterConfig(mode="ogc", unlearnt_deviation="dwell"), noise=_variants(n))
    for r in random_inputs(5, 120, p_gyro_missing=0.0, p_compass_missing=0.0, compass_outage=None):
        b.step_accounted(r[0], r[1], r[2], r[3], r[4], r[5])
        np.testing.assert_allclose(b.last_innovation_a ** 2 / b.last_s_a, b.last_nis_a, rtol=1e-12)
    assert np.all(np.isfinite(b.last_innovation_b))
    b.step_accounted(12.1, 0.1, 0.0, 0.0, None, None)  # nothing to compare: NaN, not 0
    assert np.all(np.isnan(b.last_nis_a)) and np.all(np.isnan(b.last_nis_b)) and np.all(np.isnan(b.last_s_a))


def test_the_gap_inflation_uses_the_last_increment_rates():
    """A gap of T s after an increment at (v, omega) adds (vT)^2 to var(x), var(y) and (omega T)^2
    to var(theta) (unobserved.gap_inflation), per filter, before the step."""
    cfg = FilterConfig(mode="odometry")
    b = BatchedIKF(2, cfg)
    b.step_accounted(0.1, 0.1, [0.02, 0.01], [0.02, 0.03])
    before = b.P[:3, :3].copy()
    single = [IndirectKalmanFilter(cfg) for _ in range(2)]
    for f, (dl, dr) in zip(single, [(0.02, 0.02), (0.01, 0.03)]):
        f.step_accounted(0.1, 0.1, dl, dr, None, None)
    b._inflate_diag(0.0, 0.0)  # no-op: the helper adds exactly what it is given
    np.testing.assert_array_equal(b.P[:3, :3], before)
    b.step_accounted(1.2, 0.1, [0.0, 0.0], [0.0, 0.0], gap_s=1.0)
    for i, (dl, dr) in enumerate([(0.02, 0.02), (0.01, 0.03)]):
        v, w = (dl + dr) / 2 / 0.1, (dr - dl) / (0.357 * 0.1)
        single[i].step_accounted(1.2, 0.1, 0.0, 0.0, None, None, gap_s=1.0)
        np.testing.assert_allclose(b.covariance(i), single[i].P, rtol=1e-12, atol=1e-18)
        # the gap's own share is at least (v T)^2 / (omega T)^2 on top of the standstill step
        assert b.P[0, 0, i] - before[0, 0, i] >= v * v * 0.999
        assert b.P[2, 2, i] - before[2, 2, i] >= w * w * 0.999


def test_bad_noise_lists_and_pose_blocks_are_value_errors():
    cfg = FilterConfig(unlearnt_deviation="dwell")
    with pytest.raises(ValueError, match="sequence of 3"):
        BatchedIKF(3, cfg, noise=[NoiseConfig(), NoiseConfig()])
    b = BatchedIKF(2, cfg)
    with pytest.raises(ValueError):
        b.inflate_pose(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError):
        b.step_accounted(0.1, 0.1, 0.0, 0.0, gap_s=-1.0)
    with pytest.raises(ValueError):
        b.set_gyro_bias_prior(0.0, 0.0)


def test_one_setting_for_all_is_the_scalar_path_with_that_setting():
    nz = dataclasses.replace(NoiseConfig(), gyro_arw_rad_per_rtsec=0.003)
    b = BatchedIKF(4, FilterConfig(unlearnt_deviation="dwell"), noise=[nz] * 4)
    assert b.noises is None and b.config.noise == nz
    single = IndirectKalmanFilter(FilterConfig(noise=nz, unlearnt_deviation="dwell"))
    for r in random_inputs(1, 200):
        b.step_accounted(*r[:4], _nan(r[4]), _nan(r[5]))
        single.step_accounted(*r)
    np.testing.assert_allclose(b.covariance(3), single.P, rtol=1e-10, atol=1e-20)
