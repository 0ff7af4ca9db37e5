"""What the filter knows it did not observe: rejected update A, encoder gaps; the gyro's rail check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.devices.crs03 import ADS1115_6V144, Crs03Model
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.unobserved import RejectionRun, gap_inflation, rejected_a_inflation
from firmware_bridge.runtime.assembly import RailCheckedCrs03Model

DT = 0.1
B = 0.357


def _straight(f, n: int, *, speed_m_s: float = 0.2, step=None) -> None:
    d = speed_m_s * DT
    for k in range(n):
        (step or f.step_accounted)(k * DT, DT, d, d, 0.0, None)


def test_rejected_a_block_by_hand():
    # y = 0.1 rad about a 0.2 m lever: position (0.02 m)^2 per axis; the heading gets what it is owed
    q = np.array(rejected_a_inflation(0.1, 0.2))
    assert q == pytest.approx(np.diag([4e-4, 4e-4, 0.0]), abs=1e-15)
    assert np.array(rejected_a_inflation(-0.1, 0.2)) == pytest.approx(q)
    assert np.array(rejected_a_inflation(0.05, 0.2, 0.0225)) == pytest.approx(
        np.diag([1e-4, 1e-4, 0.0225]), abs=1e-15)


def test_rejection_run_owes_the_square_of_the_summed_disagreement():
    run = RejectionRun()
    assert run.gyro_lost() == 0.0  # no run: nothing owed
    run.rejected(0.1)
    run.rejected(0.05)
    assert run.gyro_lost() == pytest.approx(0.15 ** 2)  # the gyro found faulty: the run's 0.15 rad
    assert run.gyro_lost() == 0.0  # owed once
    run.rejected(0.05)
    assert run.gyro_lost() == pytest.approx(0.2 ** 2 - 0.15 ** 2)
    run.rejected(-0.15)
    assert run.gyro_lost() == 0.0  # the sum shrank: nothing more owed (variance is never taken back)
    run.applied()
    run.rejected(0.3)
    assert run.n == 1 and run.gyro_lost() == pytest.approx(0.09)
    run.applied()
    assert run.gyro_lost() == 0.0  # a bump: ended by an applied update A, nothing owed


@pytest.mark.parametrize("args", [(math.nan, 0.2), (0.1, -1.0), (0.1, math.inf), (0.1, 0.2, -1.0)])
def test_rejected_a_block_refuses_bad_numbers(args):
    with pytest.raises(ValueError):
        rejected_a_inflation(*args)


@pytest.mark.parametrize("args", [(-1.0, 0.2, 0.0), (math.nan, 0.2, 0.0), (1.0, math.inf, 0.0)])
def test_gap_block_refuses_bad_numbers(args):
    with pytest.raises(ValueError):
        gap_inflation(*args)


def test_inflate_pose_adds_the_block_and_refuses_non_psd():
    f = IndirectKalmanFilter(FilterConfig(mode="ogc"))
    before = f.P.copy()
    q = np.array([[0.01, 0.002, 0.0], [0.002, 0.02, 0.0], [0.0, 0.0, 0.003]])
    f.inflate_pose(q)
    assert f.P[:3, :3] - before[:3, :3] == pytest.approx(q, abs=1e-15)
    assert np.array_equal(f.P[3:, :], before[3:, :]) and np.array_equal(f.P[:, 3:], before[:, 3:])
    for bad in (np.diag([1.0, -1.0, 1.0]), np.array([[1.0, 0.5, 0], [0.0, 1.0, 0], [0, 0, 1.0]]), np.eye(2),
                np.diag([1.0, math.nan, 1.0])):
        with pytest.raises(ValueError):
            f.inflate_pose(bad)


def test_step_accounted_is_step_when_nothing_was_missed():
    rng = np.random.default_rng(3)
    # same inputs through both entry points, every update applied: identical state and covariance
    a = IndirectKalmanFilter(FilterConfig(mode="ogc"))
    b = IndirectKalmanFilter(FilterConfig(mode="ogc"))
    for k in range(300):
        dl, dr = 0.02 + 1e-4 * rng.standard_normal(2)
        dpsi = (dr - dl) / B + 1e-4 * rng.standard_normal()
        comp = 0.01 * rng.standard_normal()
        ra = a.step(k * DT, DT, dl, dr, dpsi, comp)
        rb = b.step_accounted(k * DT, DT, dl, dr, dpsi, comp)
        assert ra.updates["A"] != "rejected"
        assert ra == rb
    assert np.array_equal(a.P, b.P)


def test_a_gyro_stuck_at_a_rate_stays_covered():
    # The encoders are right (the robot drives straight), the gyro keeps reporting 50 deg/s (stuck at a
    # rate) for 5 ticks before its health check trips (dpsi None). The filter follows it on every rejected
    # tick; once the gyro is found faulty, the heading error it took on must be inside its covariance.
    f = IndirectKalmanFilter(FilterConfig(mode="og"))
    _straight(f, 50)
    g = IndirectKalmanFilter(FilterConfig(mode="og"))
    _straight(g, 50, step=g.step)
    rate = math.radians(50.0)
    for k in range(1, 6):
        res = f.step_accounted(5.0 + k * DT, DT, 0.02, 0.02, rate * DT, None)
        plain = g.step(5.0 + k * DT, DT, 0.02, 0.02, rate * DT, None)
        assert res.updates["A"] == plain.updates["A"] == "rejected"
        assert plain.theta_rad == pytest.approx(res.theta_rad, abs=1e-12)  # the same heading taken on
    res = f.step_accounted(5.6, DT, 0.02, 0.02, None, None)
    plain = g.step(5.6, DT, 0.02, 0.02, None, None)
    error = res.theta_rad - 0.0  # truth: still heading 0
    assert abs(error) == pytest.approx(5 * rate * DT, rel=0.05)
    assert error ** 2 / res.cov_pose[2][2] <= 1.0
    assert error ** 2 / plain.cov_pose[2][2] > 100.0  # the plain step: the gyro's noise alone


def test_a_lone_bump_adds_position_not_heading():
    # one rejected tick (a bump the gyro saw) between applied ones: the heading variance is the plain
    # step's, the position variance grows by (lever * y)^2 per axis
    f = IndirectKalmanFilter(FilterConfig(mode="og"))
    g = IndirectKalmanFilter(FilterConfig(mode="og"))
    _straight(f, 50)
    _straight(g, 50, step=g.step)
    kick = math.radians(8.0)
    res = f.step_accounted(5.0, DT, 0.02, 0.02, kick, None)
    plain = g.step(5.0, DT, 0.02, 0.02, kick, None)
    assert res.updates["A"] == "rejected"
    y = 0.0 - kick  # z1 = odometry rotation (0) - gyro rotation
    assert res.cov_pose[2][2] == pytest.approx(plain.cov_pose[2][2], rel=1e-9)
    lever = FilterConfig().noise.bump_lever_arm_m
    assert res.cov_pose[0][0] - plain.cov_pose[0][0] == pytest.approx((lever * y) ** 2, rel=0.01)
    assert res.cov_pose[1][1] - plain.cov_pose[1][1] == pytest.approx((lever * y) ** 2, rel=0.01)


def test_an_encoder_gap_adds_the_motion_bound_before_the_step():
    f = IndirectKalmanFilter(FilterConfig(mode="og"))
    _straight(f, 20, speed_m_s=0.3)
    ref = IndirectKalmanFilter(FilterConfig(mode="og"))
    _straight(ref, 20, speed_m_s=0.3)
    f.step_accounted(2.0 + 2.5, DT, 0.03, 0.03, 0.0, None, gap_s=2.5)
    ref.step_accounted(2.0 + 2.5, DT, 0.03, 0.03, 0.0, None)
    # 2.5 s at the last increment's 0.3 m/s: (0.75 m)^2 more in x and in y (the robot drove along x)
    assert f.P[0, 0] - ref.P[0, 0] == pytest.approx(0.75 ** 2, rel=0.02)
    assert f.P[1, 1] - ref.P[1, 1] == pytest.approx(0.75 ** 2, rel=0.02)
    assert np.all(np.linalg.eigvalsh(f.P) > 0)


def test_the_rail_check_catches_a_pinned_output_after_the_null_moved():
    # CRS03 at 5 V: 20 mV per deg/s, +-100 deg/s; rails at 2.5 +- 2.0 V. A standstill calibration found the
    # null 0.25 deg/s (5 mV) above the datasheet's 2.5 V: the pinned output then converts to 99.75 deg/s.
    rail_counts = ADS1115_6V144.volts_to_counts(4.5)
    models = ((lambda: Crs03Model(ADS1115_6V144), False), (lambda: Crs03Model(ADS1115_6V144, rail_check=True), True),
              (lambda: RailCheckedCrs03Model(ADS1115_6V144), True))  # the alias keeps the check on
    for make, expect in models:
        m = make()
        m.null_v = 2.5 + 0.005
        reading = m.convert(rail_counts)
        assert reading.rate_deg_s == pytest.approx(99.75, abs=0.01)
        assert reading.saturated is expect
    m = Crs03Model(ADS1115_6V144, rail_check=True)
    m.null_v = 2.505
    rate, saturated = m.rate_and_saturation(rail_counts)  # the sources' per-sample path agrees
    assert saturated and math.degrees(rate) == pytest.approx(99.75, abs=0.01)
    for volts in (2.5, 3.5, 1.5, 4.45, 0.55):  # 0, +-50, +-97.5 deg/s: inside the range
        counts = ADS1115_6V144.volts_to_counts(volts)
        assert not m.rate_and_saturation(counts)[1] and not m.convert(counts).saturated
    assert m.rate_and_saturation(ADS1115_6V144.volts_to_counts(0.5))[1]  # the negative rail


def test_corrupted_gyro_readings_between_good_ones_are_not_covered_yet():
    # The cause of the 24 h soak's 5 h and 10 h heading NEES of ~57 (seed 1): an I2C "corrupt" window
    # (3.0 s before the 5 h sample, 3.75 s at 43 s before the 10 h one) flipped bits in the ADS1115
    # conversion register. A flipped bit turns one 10 ms gyro sample into a wrong rate inside the rails, so
    # no health check trips; each corrupted increment is a *lone* rejected update A (applied ones between),
    # the heading follows the corrupted gyro, and P grows by the gyro's noise only: 4-5 deg of error
    # against a 0.63 deg sigma, which the compass (R inflated for its correlation) pulls back over minutes.
    # Asserted the other way round, so that a fix is noticed (see the lead's report): owing each lone
    # rejection y^2 covers it (computed here by the rule), but the same y^2 on the nominal rectangle's
    # rejections (turn starts, the world's bumps) takes og's mid-route NEES to 2.28, below its band
    # [2.36, 3.72] (tests/test_paper_claims.py); the corrupted sample has to be caught in the gyro source.
    # The robot drives straight (truth heading 0); glitches of 0.3-1 deg, random sign, on 8 of 20 ticks.
    rng = np.random.default_rng(11)
    nees, nees_owed = [], []
    for _ in range(200):
        f = IndirectKalmanFilter(FilterConfig(mode="og"))
        _straight(f, 20)
        hit = set(rng.choice(20, size=8, replace=False).tolist())
        owed_rad2 = 0.0
        for k in range(20):
            dpsi = 0.0
            if k in hit:
                dpsi = math.radians(rng.uniform(0.3, 1.0)) * rng.choice((-1.0, 1.0))
            res = f.step_accounted(2.0 + k * DT, DT, 0.02, 0.02, dpsi, None)
            assert res.updates["A"] == ("rejected" if k in hit else "applied")
            if k in hit:
                owed_rad2 += dpsi ** 2  # y = 0 - dpsi: either sensor may have been the wrong one
        nees.append(res.theta_rad ** 2 / res.cov_pose[2][2])
        nees_owed.append(res.theta_rad ** 2 / (res.cov_pose[2][2] + owed_rad2))
    assert abs(res.theta_rad) > 0.0  # the heading followed the glitches
    assert float(np.mean(nees)) > 20.0  # today: overconfident (1 dof: the mean should be <= 1)
    # independent glitches of random sign: E[(sum s_i g_i)^2] = sum g_i^2, so with the squares owed each
    # trial's NEES has mean at most 1 (per-trial std ~1.3: the mean of 200 within 1.3 is 3 sigma)
    assert float(np.mean(nees_owed)) <= 1.3
