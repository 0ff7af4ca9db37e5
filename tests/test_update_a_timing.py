"""Update A's timing term: what the gyro feed's compensation leaves of the gyro's lag, ``tau`` (std
``sigma_tau``, ``NoiseConfig.gyro_lag_std_s``), makes the gyro increment miss ``tau (w(t1) - w(t0))``; R1 carries
``(sigma_tau (w_k - w_(k-1)))^2`` (model.py).

* the term is the rotation a late gyro misses on a ramp of the yaw rate;
* a synthetic world whose gyro reads the true rate late by a per-run lag of std sigma_tau, the filter's own
  noise model otherwise, turns in one direction only: update A's NIS at the turns' starts and ends is about 1
  and the gyro bias is learnt without a pull; a lag of one sign (6.3 ms, what the feed's former 17.9 ms left on
  the emulated chain) taken as noise in R1 pulls the bias with the turns' sign, and ignored puts the ramps' NIS
  at several times 1; taking it out of z1 from the consecutive mean rates leaves a pull of its own (so the
  mean lag belongs in the feed, runtime/feeds.py);

The emulated chain's own figure (the whole stack, ``simulate``: z1 regressed on the true change of yaw rate over
each tick, -0.7 ms left on seeds 1-5 with the feed at 24.5 ms, 6.0 ms with its former 17.9 ms) is a measurement
of docs/compass-deviation.md, not a test here: at 2.6 s it cost the suite more than it guards once the feed's
constant is fixed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from firmware_bridge.estimation import model
from firmware_bridge.estimation.batched import BatchedIKF
from firmware_bridge.estimation.ikf import FilterConfig
from firmware_bridge.estimation.nav import KIND_ODOMETRY, NavState, propagate
from firmware_bridge.estimation.noise import NoiseConfig

DT = 0.1
B = 0.357
ACCEL = math.radians(100.0)  # the emulated controller's rotational acceleration (emulators/pioneer.py)


def _rate_profile(n_ticks: int, sub: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """A drive of straights (0.2 m/s) and in-place 90 deg turns (40 deg/s, 100 deg/s^2 ramps): the yaw
    rate and the speed on a fine grid of ``sub`` points a tick."""
    t = np.arange(n_ticks * sub + 1) * (DT / sub)
    w_top = math.radians(40.0)
    ramp = w_top / ACCEL
    hold = math.radians(90.0) / w_top - ramp
    straight = 2.05  # not a multiple of the tick: the ramps start anywhere in a tick
    period = straight + 2 * ramp + hold
    u = t % period
    w = np.where(u < straight, 0.0,
                 np.minimum.reduce([np.full_like(u, w_top), (u - straight) * ACCEL, (period - u) * ACCEL]))
    v = np.where(u < straight, 0.2, 0.0)
    return t, np.clip(w, 0.0, None), v


def _integral(t: np.ndarray, f: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The integral of the fine-grid signal f from a to b (trapezoid, interpolated ends)."""
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])
    return np.interp(b, t, cum) - np.interp(a, t, cum)


def _late_gyro_world(noise: NoiseConfig, tau_true_s: float, tau_std_s: float = 0.0, n_runs: int = 200,
                     n_ticks: int = 300, seed: int = 5) -> dict[str, float]:
    """Update A's NIS averaged over the runs at the ticks where the rate changes and elsewhere, and the gyro
    bias's pull (estimate - truth) / sigma at the end: its mean and RMS over the runs."""
    t, w, v = _rate_profile(n_ticks)
    t0 = np.arange(n_ticks) * DT
    t1 = t0 + DT
    rot = _integral(t, w, t0, t1)  # the true rotation over each tick
    dist = _integral(t, v, t0, t1)
    rng = np.random.default_rng(seed)
    lag = tau_true_s + tau_std_s * rng.standard_normal(n_runs)  # each run's gyro lag
    gyro_rot = np.array([_integral(t, w, t0 - d, t1 - d) for d in lag])  # the gyro's, late
    s_r = dist + rot * B / 2.0
    s_l = dist - rot * B / 2.0
    # the encoders count the wheels' rotation; the robot moves by it plus the slip (the filter's model)
    slip_r = rng.standard_normal((n_runs, n_ticks)) * np.sqrt(noise.encoder_var_m2_per_m * np.abs(s_r))
    slip_l = rng.standard_normal((n_runs, n_ticks)) * np.sqrt(noise.encoder_var_m2_per_m * np.abs(s_l))
    gyro_noise = rng.standard_normal((n_runs, n_ticks)) * noise.gyro_arw_rad_per_rtsec * math.sqrt(DT)
    # the bias: a draw from the filter's prior (mean 0, Table 1's second moment); no scale errors
    bias = rng.standard_normal(n_runs) * math.sqrt(noise.prior_parameter_var()[4])
    dpsi = gyro_rot + (slip_r - slip_l) / B + gyro_noise + bias[:, None] * DT
    f = BatchedIKF(n_runs, FilterConfig(mode="og", noise=noise, gate_a_chi2=1e9))
    nis = np.empty((n_runs, n_ticks))
    for k in range(n_ticks):
        f.step(DT, np.full(n_runs, s_l[k]), np.full(n_runs, s_r[k]), dpsi[:, k])
        nis[:, k] = f.last_nis_a
    change = np.abs(np.diff(rot / DT, prepend=0.0)) > 1e-6
    sigma = np.sqrt([f.covariance(i)[8, 8] for i in range(n_runs)])
    pull = (f.bias_g_rad_s - bias) / sigma
    return {"ramps": float(nis[:, change].mean()), "rest": float(nis[:, ~change].mean()), "n_ramps": int(change.sum()),
            "pull_mean": float(pull.mean()), "pull_rms": float(np.sqrt(np.mean(pull ** 2)))}


def test_delay_var_is_the_missed_rotation_of_a_ramp():
    """On a ramp of the yaw rate (a per second) spanning several ticks, a gyro increment tau late misses
    tau * a * dt; consecutive mean rates differ by a * dt: R1's term is that squared, for tau = sigma_tau."""
    noise = NoiseConfig(gyro_lag_std_s=0.006)
    t, w, _ = _rate_profile(40)
    k = 22  # a tick inside the first turn's ramp up (it starts at 2.05 s, lasts 0.4 s)
    a_, b_ = np.array([k * DT]), np.array([(k + 1) * DT])
    rot = _integral(t, w, a_, b_)[0]
    late = _integral(t, w, a_ - 0.006, b_ - 0.006)[0]
    w_k, w_prev = rot / DT, _integral(t, w, a_ - DT, b_ - DT)[0] / DT
    assert model.delay_var_a(noise, w_k - w_prev) == pytest.approx((rot - late) ** 2, rel=1e-6)
    nav = NavState()
    inc = propagate(nav, KIND_ODOMETRY, DT, 0.0, 0.0, rot, B)
    assert (model.r_update_a(inc, noise, w_k - w_prev) - model.r_update_a(inc, noise)
            == pytest.approx((rot - late) ** 2, rel=1e-9))
    assert model.delay_var_a(dataclasses.replace(noise, gyro_lag_std_s=0.0), 1.0) == 0.0


def test_a_residual_lag_neither_inflates_update_a_nor_pulls_the_bias():
    sigma = 0.003  # three times the default, so that the term matters against R1's other parts on the ramps
    on = _late_gyro_world(NoiseConfig(gyro_lag_std_s=sigma), 0.0, sigma)
    assert on["n_ramps"] >= 40
    # 200 runs: a mean of chi2(1) draws is 1 +- 0.03 off the ramps, and on them (66 ticks of the same runs)
    # 1 +- 0.1 with the lag's per-run draw in common
    assert 0.85 <= on["ramps"] <= 1.2, on
    assert 0.9 <= on["rest"] <= 1.1, on
    # the bias: its pull's mean over 200 runs is 0 +- 0.07; its RMS 0.61: conservative, as each run's lag is
    # one draw for all its ticks and R1 takes it afresh each tick
    assert abs(on["pull_mean"]) < 0.25 and 0.4 < on["pull_rms"] < 1.25, on
    off = _late_gyro_world(NoiseConfig(gyro_lag_std_s=0.0), 0.0, sigma)  # the term left out: 2.4 and 1.6
    assert off["ramps"] > 1.5 * on["ramps"] and off["pull_rms"] > 1.3, (off, on)


def test_a_lag_of_one_sign_as_noise_pulls_the_bias():
    """6.3 ms, what the feed's former 17.9 ms left on the emulated chain: as noise of that size in R1 the
    gyro bias ends pulled with the turns' sign; with no term the ramps' NIS is several times 1."""
    r1_only = _late_gyro_world(NoiseConfig(gyro_lag_std_s=0.0063), 0.0063)  # pull -0.55
    assert abs(r1_only["pull_mean"]) > 0.3, r1_only
    none = _late_gyro_world(NoiseConfig(gyro_lag_std_s=0.0), 0.0063)  # 7.5, +3.2
    assert none["ramps"] > 3.0 and abs(none["pull_mean"]) > 1.0, none
    compensated = _late_gyro_world(NoiseConfig(gyro_lag_std_s=0.0), 0.0)  # the lag taken out where it arises
    assert compensated["ramps"] < 1.2 and abs(compensated["pull_mean"]) < 0.25, compensated
