"""What the filter knows it did not observe: rejected update A, encoder gaps; the gyro's rail check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.devices.crs03 import ADS1115_6V144, Crs03Model
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.unobserved import RejectionRun, gap_inflation, rejected_a_inflation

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


def test_rejection_run_owes_each_square_and_then_the_square_of_the_summed_disagreement():
    run = RejectionRun()
    assert run.gyro_lost() == 0.0  # no run: nothing owed
    assert run.rejected(0.1) == pytest.approx(0.01)  # each rejection: its own y^2 at once
    assert run.rejected(0.05) == pytest.approx(0.0025)
    # the gyro found faulty: the run's 0.15 rad squared in all, less the 0.0125 already added
    assert run.gyro_lost() == pytest.approx(0.15 ** 2 - 0.0125)
    assert run.gyro_lost() == 0.0  # owed once
    assert run.rejected(0.05) == pytest.approx(0.0025)
    assert run.gyro_lost() == pytest.approx(0.2 ** 2 - 0.15 ** 2 - 0.0025)
    assert run.rejected(-0.15) == pytest.approx(0.0225)
    assert run.gyro_lost() == 0.0  # the sum shrank: nothing more owed (variance is never taken back)
    run.applied()
    assert run.rejected(0.3) == pytest.approx(0.09)
    assert run.n == 1 and run.gyro_lost() == 0.0  # a lone rejection's y^2 is all it owes
    run.applied()
    assert run.gyro_lost() == 0.0  # ended by an applied update A, nothing owed
    # the part of |y| the gate explains (sqrt(chi2 * S)) is not owed: 0.1 - 0.04; nothing inside it
    assert run.rejected(-0.1, 0.04) == pytest.approx(0.06 ** 2)
    assert run.rejected(0.03, 0.04) == 0.0
    with pytest.raises(ValueError):
        run.rejected(0.1, -1.0)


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


def test_a_lone_rejection_adds_its_disagreement_to_heading_and_lever_arm_to_position():
    # one rejected tick between applied ones (a bump the gyro saw, or a gyro reading the bus corrupted):
    # the heading variance grows by (|y| - sqrt(chi2_A * S_A))^2 over the plain step's (the disagreement
    # beyond what the model's noise explains), the position by (lever * y)^2 per axis
    f = IndirectKalmanFilter(FilterConfig(mode="og"))
    g = IndirectKalmanFilter(FilterConfig(mode="og"))
    _straight(f, 50)
    _straight(g, 50, step=g.step)
    kick = math.radians(8.0)
    res = f.step_accounted(5.0, DT, 0.02, 0.02, kick, None)
    plain = g.step(5.0, DT, 0.02, 0.02, kick, None)
    assert res.updates["A"] == "rejected"
    y = 0.0 - kick  # z1 = odometry rotation (0) - gyro rotation
    explained = math.sqrt(FilterConfig().gate_a_chi2 * f.last_rejected_a_s)
    assert 0.0 < explained < 0.05 * abs(y)  # an 8 deg kick is almost all beyond the gate
    assert res.cov_pose[2][2] - plain.cov_pose[2][2] == pytest.approx((abs(y) - explained) ** 2, rel=1e-6)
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
    models = ((lambda: Crs03Model(ADS1115_6V144), False), (lambda: Crs03Model(ADS1115_6V144, rail_check=True), True))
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


def test_corrupted_gyro_readings_between_good_ones_stay_covered():
    # The cause of the 24 h soak's 5 h and 10 h heading NEES of ~57 (seed 1): an I2C "corrupt" window
    # (3.0 s before the 5 h sample, 3.75 s at 43 s before the 10 h one) flipped bits in the ADS1115
    # conversion register. A flipped bit turns one 10 ms gyro sample into a wrong rate inside the rails, so
    # no health check trips; each corrupted increment is a *lone* rejected update A (applied ones between),
    # the heading follows the corrupted gyro, and P grew by the gyro's noise only: 4-5 deg of error
    # against a 0.63 deg sigma, which the compass (R inflated for its correlation) pulls back over minutes.
    # Now each rejection owes the heading its disagreement beyond the gate, squared.
    # The robot drives straight (truth heading 0); glitches of 0.3-1 deg, random sign, on 8 of 20 ticks.
    rng = np.random.default_rng(11)
    gate = FilterConfig().gate_a_chi2
    nees, nees_plain = [], []
    for _ in range(200):
        f = IndirectKalmanFilter(FilterConfig(mode="og"))
        g = IndirectKalmanFilter(FilterConfig(mode="og"))
        _straight(f, 20)
        _straight(g, 20, step=g.step)
        hit = set(rng.choice(20, size=8, replace=False).tolist())
        owed_rad2 = 0.0
        for k in range(20):
            dpsi = 0.0
            if k in hit:
                dpsi = math.radians(rng.uniform(0.3, 1.0)) * rng.choice((-1.0, 1.0))
            res = f.step_accounted(2.0 + k * DT, DT, 0.02, 0.02, dpsi, None)
            plain = g.step(2.0 + k * DT, DT, 0.02, 0.02, dpsi, None)
            assert res.updates["A"] == plain.updates["A"] == ("rejected" if k in hit else "applied")
            assert res.theta_rad == pytest.approx(plain.theta_rad, abs=1e-12)  # the same heading followed
            if k in hit:  # y = 0 - dpsi: either sensor may have been the wrong one
                owed_rad2 += (abs(dpsi) - math.sqrt(gate * f.last_rejected_a_s)) ** 2
        # heading variance: the plain step's plus what the rejections owed (the rule, summed here)
        assert res.cov_pose[2][2] == pytest.approx(plain.cov_pose[2][2] + owed_rad2, rel=1e-6)
        nees.append(res.theta_rad ** 2 / res.cov_pose[2][2])
        nees_plain.append(plain.theta_rad ** 2 / plain.cov_pose[2][2])
    # 1 dof: owing all of y^2 gives a mean of 1.0 here (E[(sum s_i g_i)^2] = sum g_i^2); the ~0.12 deg
    # the gate explains of each 0.3-1 deg glitch is not owed (the nominal runs' marginal rejections at
    # turn starts keep og's NEES in its band, tests/test_paper_claims.py), measured 1.6
    assert float(np.mean(nees)) <= 2.0
    assert float(np.mean(nees_plain)) > 20.0  # the plain step: the gyro's noise alone
