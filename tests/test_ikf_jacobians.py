"""F, G and H1 of model.py against the nonlinear nav, by central finite differences.

The truth is one step of the same nonlinear integrator run with the *true*
parameters (so the measured increments are consistent with it); the estimate is
the truth plus an error ``delta`` (estimate - truth for pose/heading, truth -
estimate for the parameters, as state.py defines). The error after one step,
as a function of ``delta``, must have the Jacobian F; the innovation z1 must
have the Jacobian H1.
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware_bridge.estimation import model
from firmware_bridge.estimation.nav import (
    KIND_GYRO_HEADING,
    KIND_ODOMETRY,
    KIND_ODOMETRY_NO_GYRO,
    NavState,
    propagate,
)

B_NOM = 0.357
DT = 0.1
# The model (as the note writes it) drops products of two small quantities: the
# exact derivative of a corrected increment carries 1/(1 + eps_hat). So F and H1
# are exact to finite-difference precision where the current calibration
# estimates are zero ("nominal") and exact to O(eps) relative where they are not
# ("offset", tolerance 1.5*max|eps| relative). The bias and wheelbase are
# nonzero in both, so those columns are exercised with live values.
TRUTHS = {
    "nominal": NavState(x_m=1.3, y_m=-0.4, b_m=0.006, bias_g_rad_s=0.002),
    "offset": NavState(x_m=1.3, y_m=-0.4, eps_r=0.004, eps_l=-0.003, b_m=0.006, eps_g=0.005,
                       bias_g_rad_s=0.002),
}
REL_TOL = {"nominal": 0.0, "offset": 1.5 * 0.005}

# (true right increment, true left increment, true heading) in m, m, rad
OPERATING_POINTS = {
    "straight": (0.02, 0.02, 0.3),
    "arc": (0.025, 0.015, 2.2),
    "turn_on_spot": (0.012, -0.012, -1.9),
    "standstill": (0.0, 0.0, 0.8),
    "reverse_arc": (-0.018, -0.01, 3.0),
}


def _with_error(truth: NavState, delta: np.ndarray) -> NavState:
    est = truth.copy()
    est.x_m += delta[0]
    est.y_m += delta[1]
    est.theta_rad += delta[2]
    est.eps_r -= delta[3]
    est.eps_l -= delta[4]
    est.b_m -= delta[5]
    est.theta_gyro_rad += delta[6]
    est.eps_g -= delta[7]
    est.bias_g_rad_s -= delta[8]
    return est


def _error(est: NavState, truth: NavState) -> np.ndarray:
    return np.array([est.x_m - truth.x_m, est.y_m - truth.y_m, est.theta_rad - truth.theta_rad,
                     truth.eps_r - est.eps_r, truth.eps_l - est.eps_l, truth.b_m - est.b_m,
                     est.theta_gyro_rad - truth.theta_gyro_rad, truth.eps_g - est.eps_g,
                     truth.bias_g_rad_s - est.bias_g_rad_s])


def _measurements(truth: NavState, sr: float, sl: float) -> tuple[float, float, float]:
    dtheta_true = (sr - sl) / (B_NOM + truth.b_m)
    m_r = (1 + truth.eps_r) * sr
    m_l = (1 + truth.eps_l) * sl
    dpsi_meas = (1 + truth.eps_g) * dtheta_true + truth.bias_g_rad_s * DT
    return m_r, m_l, dpsi_meas


def _setup(point: str, which: str = "nominal"):
    sr, sl, theta = OPERATING_POINTS[point]
    truth = TRUTHS[which].copy()
    truth.theta_rad = theta
    truth.theta_gyro_rad = theta + 0.0  # gyro heading starts equal
    return truth, sr, sl


def _step(nav: NavState, kind: int, m_r, m_l, dpsi):
    nav = nav.copy()
    inc = propagate(nav, kind, DT, m_l, m_r, dpsi, B_NOM)
    return nav, inc


STEPS = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])


@pytest.mark.parametrize("which", sorted(TRUTHS))
@pytest.mark.parametrize("kind", [KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, KIND_GYRO_HEADING])
@pytest.mark.parametrize("point", sorted(OPERATING_POINTS))
def test_transition_matrix_matches_nonlinear_error_propagation(point, kind, which):
    truth0, sr, sl = _setup(point, which)
    m_r, m_l, dpsi = _measurements(truth0, sr, sl)
    dpsi_in = None if kind == KIND_ODOMETRY_NO_GYRO else dpsi
    truth1, inc_true = _step(truth0, kind, m_r, m_l, dpsi_in)
    # sanity of the truth construction: with true parameters the corrected increments are the true ones
    assert inc_true.ds_r_m == pytest.approx(sr, abs=1e-15)
    assert inc_true.ds_l_m == pytest.approx(sl, abs=1e-15)

    numeric = np.zeros((9, 9))
    for j in range(9):
        d = np.zeros(9)
        d[j] = STEPS[j]
        plus, _ = _step(_with_error(truth0, d), kind, m_r, m_l, dpsi_in)
        minus, _ = _step(_with_error(truth0, -d), kind, m_r, m_l, dpsi_in)
        numeric[:, j] = (_error(plus, truth1) - _error(minus, truth1)) / (2 * STEPS[j])
    # F is evaluated at the estimate; at delta = 0 the estimate is the truth
    analytic = model.transition_matrix(inc_true)
    np.testing.assert_allclose(analytic, numeric, atol=2e-8, rtol=REL_TOL[which])
    # and F is not trivially the identity where the robot moves
    if point != "standstill":
        assert np.abs(analytic - np.eye(9)).max() > 1e-3


@pytest.mark.parametrize("kind", [KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, KIND_GYRO_HEADING])
@pytest.mark.parametrize("point", sorted(OPERATING_POINTS))
def test_noise_matrix_matches_derivative_wrt_measured_increments(point, kind):
    truth0, sr, sl = _setup(point)
    m_r, m_l, dpsi = _measurements(truth0, sr, sl)
    dpsi_in = None if kind == KIND_ODOMETRY_NO_GYRO else dpsi
    truth1, inc = _step(truth0, kind, m_r, m_l, dpsi_in)
    h = 1e-7
    cols = []
    # a unit noise on the *corrected* increment is (1 + eps) on the measured one
    for which in range(3):
        outs = []
        for sign in (1, -1):
            mr, ml, dp = m_r, m_l, dpsi_in
            if which == 0:
                mr += sign * h * (1 + truth0.eps_r)
            elif which == 1:
                ml += sign * h * (1 + truth0.eps_l)
            elif dp is not None:
                dp += sign * h * (1 + truth0.eps_g)
            nav, _ = _step(truth0, kind, mr, ml, dp)
            outs.append(_error(nav, truth1))
        cols.append((outs[0] - outs[1]) / (2 * h))
    np.testing.assert_allclose(model.noise_matrix(inc), np.column_stack(cols), atol=2e-8, rtol=0)


@pytest.mark.parametrize("which", sorted(TRUTHS))
@pytest.mark.parametrize("point", sorted(OPERATING_POINTS))
def test_h1_matches_nonlinear_innovation(point, which):
    truth0, sr, sl = _setup(point, which)
    m_r, m_l, dpsi = _measurements(truth0, sr, sl)
    _, inc0 = _step(truth0, KIND_ODOMETRY, m_r, m_l, dpsi)
    assert model.z_update_a(inc0) == pytest.approx(0.0, abs=1e-15)  # noise-free truth: no disagreement
    numeric = np.zeros(9)
    for j in range(9):
        d = np.zeros(9)
        d[j] = 1e-6
        _, ip = _step(_with_error(truth0, d), KIND_ODOMETRY, m_r, m_l, dpsi)
        _, im = _step(_with_error(truth0, -d), KIND_ODOMETRY, m_r, m_l, dpsi)
        numeric[j] = (model.z_update_a(ip) - model.z_update_a(im)) / 2e-6
    np.testing.assert_allclose(model.h_update_a(inc0), numeric, atol=2e-9, rtol=REL_TOL[which])
    # standstill: only the bias column is left (it is how the bias is learnt)
    if point == "standstill":
        assert np.count_nonzero(np.abs(numeric) > 1e-9) == 1
        assert numeric[8] == pytest.approx(-DT, rel=1e-6 + REL_TOL[which])


def test_h1_hand_values_for_a_straight_step():
    """H1 from the note's formula, by hand: sR = sL = 0.02 m, B = 0.357 + 0.006 m."""
    truth0, sr, sl = _setup("straight")
    m_r, m_l, dpsi = _measurements(truth0, sr, sl)
    _, inc = _step(truth0, KIND_ODOMETRY, m_r, m_l, dpsi)
    b = 0.363
    # straight: the true rotation is zero, so the corrected gyro increment (col 7) is zero too
    expected = [0, 0, 0, 0.02 / b, -0.02 / b, 0.0, 0, 0.0, -DT]
    np.testing.assert_allclose(model.h_update_a(inc), expected, atol=1e-12)
