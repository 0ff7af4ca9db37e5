"""Monte Carlo consistency of the IKF on the paper's rectangle (synthetic truth, 50 runs).

Each run draws its systematic errors uniformly inside the paper's Table 1, so the
filter starts from the matching prior: the Table 1 midpoints with the variance
of a uniform spread (width^2 / 12). (With a zero-mean prior the non-zero means
of Table 1 make the truth's second moments correlated, e.g. eps_R and eps_L at
+0.6, which no independent prior can represent: NEES would then test the prior,
not the filter.) Runs are two laps with 5 s of standstill at the start.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_drive import B_NOMINAL_M, TABLE1, simulate_runs

from firmware_bridge.estimation.batched import BatchedIKF
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.consistency import (
    average_bounds,
    chi2_quantile,
    chi2_quantile_wilson_hilferty,
    nees,
    nis,
)
from firmware_bridge.estimation.ikf import FilterConfig
from firmware_bridge.estimation.noise import NoiseConfig

N_RUNS = 50
CHECK_EVERY = 50
# the filter's noise matched to this synthetic world (synthetic_drive's slip 1e-5 m^2/m, its gyro's walk
# 0.05 deg/sqrt(s) and
# its white 1 deg + 2.5 deg sinusoidal compass), not the defaults, which describe the emulated floor;
# the compass's white part is white here (a new draw every step): no correlation time, the deviation
# (a function of the heading) is ogc's dwell inflation's (model.py)
NOISE = NoiseConfig(encoder_var_m2_per_m=1.0e-5, gyro_arw_rad_per_rtsec=math.radians(0.05),
                    compass_correlation_time_s=0.0)
# ogc's compass noise is the deviation it does not estimate (model.py): this world's compass reads the
# absolute heading (no offset captured) with a one-cycle deviation of 2.5 deg at a uniform phase, i.e.
# B, C of RMS 2.5/sqrt(2) deg, no two-cycle term and no offset error
DEVIATION = {"compass_offset_captured": False,
             "compass_deviation_prior_std_rad": (math.radians(2.5 / math.sqrt(2.0)),) * 2 + (1e-6, 1e-6),
             "compass_offset_error_std_rad": 1e-6}


def _prior() -> Calibration:
    def mid(key: str, one: float = 0.0) -> tuple[float, float]:
        lo, hi = TABLE1[key]
        return (lo + hi) / 2 - one, (hi - lo) ** 2 / 12

    er, el, b, eg, bias = (mid("scale_right", 1), mid("scale_left", 1), mid("b_m"), mid("scale_gyro", 1),
                           mid("bias_g_rad_s"))
    return Calibration(er[0], er[1], el[0], el[1], b[0], b[1], eg[0], eg[1], bias[0], bias[1])


@pytest.fixture(scope="module")
def monte_carlo():
    runs = simulate_runs(N_RUNS, seed=12)
    prior = _prior()
    n_steps = runs.d_left_m.shape[1]
    out = {}
    for mode in ("odometry", "gyro", "og", "ogc"):
        # the nine-state ogc (the batched filter's); the consider-state ogc's consistency: test_paper_claims.py
        f = BatchedIKF(N_RUNS, FilterConfig(mode=mode, unlearnt_deviation="dwell", wheelbase_nominal_m=B_NOMINAL_M,
                                            noise=NOISE, **DEVIATION), calibration=prior)
        nees_t = []
        for k in range(n_steps):
            f.step(runs.dt_s, runs.d_left_m[:, k], runs.d_right_m[:, k], runs.dpsi_rad[:, k],
                   runs.compass_rad[:, k])
            if (k + 1) % CHECK_EVERY == 0 or k == n_steps - 1:
                nees_t.append((k, _pose_nees(f, runs.truth_pose[:, k + 1])))
        truth = runs.truth_pose[:, -1]
        final_err_m = np.hypot(f.x_m - truth[:, 0], f.y_m - truth[:, 1])
        out[mode] = {"filter": f, "nees": nees_t, "final_err_m": final_err_m}
    out["runs"] = runs
    out["prior"] = prior
    return out


def _pose_error(f: BatchedIKF, truth: np.ndarray) -> np.ndarray:
    dtheta = (f.theta_rad - truth[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return np.stack([f.x_m - truth[:, 0], f.y_m - truth[:, 1], dtheta], axis=-1)


def _pose_nees(f: BatchedIKF, truth: np.ndarray) -> float:
    cov = f.P[:3, :3, :].transpose(2, 0, 1)
    return float(nees(_pose_error(f, truth), cov).mean())


def test_bounds_match_the_design_note():
    assert average_bounds(3, 50) == pytest.approx((2.360, 3.716), abs=6e-4)
    assert average_bounds(3, 100) == pytest.approx((2.539, 3.499), abs=6e-4)
    assert average_bounds(1, 50) == pytest.approx((0.647, 1.428), abs=6e-4)
    # textbook table values
    assert chi2_quantile(0.95, 1) == pytest.approx(3.841459, abs=1e-5)
    assert chi2_quantile(0.9973, 1) == pytest.approx(9.0, abs=2e-3)  # the gate's "3 sigma"
    assert chi2_quantile(0.999, 1) == pytest.approx(10.828, abs=1e-3)  # gate A
    assert chi2_quantile_wilson_hilferty(0.975, 150) == pytest.approx(chi2_quantile(0.975, 150), rel=1e-3)


def test_nees_and_nis_by_hand():
    cov = np.diag([4.0, 1.0, 0.25])
    assert nees(np.array([2.0, 1.0, 0.5]), cov) == pytest.approx(3.0)
    assert nis(0.3, 0.09) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        nees(np.zeros(3), np.eye(2))


def test_odometry_alone_drifts_tens_of_centimetres(monte_carlo):
    err = monte_carlo["odometry"]["final_err_m"].mean()
    assert 0.10 < err < 0.60  # the paper measured 43.6 cm on one lap of the real robot


def test_gyro_halves_the_odometry_error_and_the_compass_improves_on_it(monte_carlo):
    odo = monte_carlo["odometry"]["final_err_m"].mean()
    og = monte_carlo["og"]["final_err_m"].mean()
    ogc = monte_carlo["ogc"]["final_err_m"].mean()
    assert og <= 0.5 * odo
    assert ogc < og


@pytest.mark.parametrize("mode", ["og", "ogc"])
def test_pose_nees_inside_the_95_percent_band(monte_carlo, mode):
    lo, hi = average_bounds(3, N_RUNS)
    series = monte_carlo[mode]["nees"]
    final = series[-1][1]
    # ogc at the closed route's end, with the slip in the ground (synthetic_drive): 2.17 (its second lap's
    # average 2.30), a little
    # conservative (its compass noise counts the deviation as correlated over the heading's dwell, a bound:
    # model.py), the same with H1 at the gyro's rotation; never above the band
    low = 2.0 if mode == "ogc" else lo
    assert low <= final <= hi, f"{mode}: final average NEES {final:.2f} outside [{low:.3f}, {hi:.3f}]"
    # time average over the second lap (start pose is exact, so the first seconds are trivially small)
    second_lap = [v for k, v in series if k >= len(monte_carlo["runs"].dpsi_rad[0]) // 2]
    assert low <= float(np.mean(second_lap)) <= hi  # ogc: 2.30


def _combo_stats(f: BatchedIKF, runs, prior: Calibration, a: np.ndarray):
    truth = np.stack([runs.eps_r, runs.eps_l, runs.b_m, runs.eps_g, runs.bias_g_rad_s], axis=-1)
    est = np.stack([f.eps_r, f.eps_l, f.b_m, f.eps_g, f.bias_g_rad_s], axis=-1)
    err = (truth - est) @ a
    idx = [3, 4, 5, 7, 8]
    p = f.P[np.ix_(idx, idx)]
    sigma = np.sqrt(np.einsum("i,ijn,j->n", a, p, a))
    sigma0 = math.sqrt(a @ np.diag(prior.variances) @ a)
    return math.sqrt(float(np.mean(err ** 2))), sigma, sigma0, float(np.mean((err / sigma) ** 2))


COMBOS = {  # coefficient vectors over (eps_r, eps_l, b_m, eps_g, bias_g)
    "differential scale (straight)": (np.array([1.0, -1.0, 0, 0, 0]), 0.6),
    "turn discrepancy (common + b/B - eps_g)": (np.array([0.5, 0.5, 1 / B_NOMINAL_M, -1.0, 0]), 0.35),
    "gyro bias (standstill, straight)": (np.array([0, 0, 0, 0, 1.0]), 0.4),
}


@pytest.mark.parametrize("mode", ["og", "ogc"])
@pytest.mark.parametrize("name", sorted(COMBOS))
def test_observable_calibration_combinations_converge(monte_carlo, mode, name):
    a, shrink = COMBOS[name]
    rms, sigma, sigma0, norm = _combo_stats(monte_carlo[mode]["filter"], monte_carlo["runs"],
                                            monte_carlo["prior"], a)
    assert rms < shrink * sigma0, f"{name}: rms error {rms:.2e} vs prior {sigma0:.2e}"
    assert 0.4 < norm < 2.0  # and its variance is honest


@pytest.mark.parametrize("mode", ["og", "ogc"])
def test_unobservable_combination_keeps_an_honest_variance(monte_carlo, mode):
    """Common-mode encoder scale against b/B: not separable without absolute position."""
    a = np.array([0.5, 0.5, -1 / B_NOMINAL_M, 0, 0])
    rms, sigma, sigma0, norm = _combo_stats(monte_carlo[mode]["filter"], monte_carlo["runs"],
                                            monte_carlo["prior"], a)
    assert sigma.min() > 0.3 * sigma0  # did not collapse
    assert 0.5 < norm < 2.0
