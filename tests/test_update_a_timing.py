"""Update A's timing term: the gyro increment covers the tick's interval ``tau_r`` late (model.py, R1's
``(tau_r * (w_k - w_(k-1)))^2``; ``NoiseConfig.gyro_delay_residual_s``).

* a synthetic world whose gyro reads the true rate ``tau_r`` late, the filter's own noise model otherwise:
  update A's NIS at the turns' starts and ends is about 1 with the term and several times that without
  (the rest of the drive is unaffected);
* the emulated chain (the whole stack, ``simulate``): z1 regressed on the true change of yaw rate over each
  tick gives the relative delay the filter's figure says.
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


def _mean_nis_a(tau_true_s: float, tau_model_s: float, n_runs: int = 200, n_ticks: int = 300, seed: int = 5):
    """Update A's NIS averaged over the runs, at the ticks where the rate changes and elsewhere."""
    noise = NoiseConfig(gyro_delay_residual_s=tau_model_s)
    t, w, v = _rate_profile(n_ticks)
    t0 = np.arange(n_ticks) * DT
    t1 = t0 + DT
    rot = _integral(t, w, t0, t1)  # the true rotation over each tick
    dist = _integral(t, v, t0, t1)
    gyro_rot = _integral(t, w, t0 - tau_true_s, t1 - tau_true_s)  # the gyro's, tau late
    rng = np.random.default_rng(seed)
    s_r = dist + rot * B / 2.0
    s_l = dist - rot * B / 2.0
    # the encoders count the wheels' rotation; the robot moves by it plus the slip (the filter's model)
    slip_r = rng.standard_normal((n_runs, n_ticks)) * np.sqrt(noise.encoder_var_m2_per_m * np.abs(s_r))
    slip_l = rng.standard_normal((n_runs, n_ticks)) * np.sqrt(noise.encoder_var_m2_per_m * np.abs(s_l))
    gyro_noise = rng.standard_normal((n_runs, n_ticks)) * noise.gyro_arw_rad_per_rtsec * math.sqrt(DT)
    dpsi = gyro_rot + (slip_r - slip_l) / B + gyro_noise
    # the truth is the nominal robot, which the prior (Table 1's second moments about zero) covers
    f = BatchedIKF(n_runs, FilterConfig(mode="og", noise=noise, gate_a_chi2=1e9))
    nis = np.empty((n_runs, n_ticks))
    for k in range(n_ticks):
        f.step(DT, np.full(n_runs, s_l[k]), np.full(n_runs, s_r[k]), dpsi[:, k])
        nis[:, k] = f.last_nis_a
    w_mean = rot / DT
    change = np.abs(np.diff(w_mean, prepend=0.0)) > 1e-6
    return float(nis[:, change].mean()), float(nis[:, ~change].mean()), int(change.sum())


def test_delay_var_is_the_missed_rotation_of_a_ramp():
    """On a ramp of the yaw rate (a per second) spanning several ticks, a gyro increment tau late misses
    tau * a * dt; consecutive mean rates differ by a * dt: the term is that squared."""
    noise = NoiseConfig(gyro_delay_residual_s=0.006)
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
    assert model.delay_var_a(dataclasses.replace(noise, gyro_delay_residual_s=0.0), 1.0) == 0.0


def test_update_a_is_consistent_at_the_turns_with_a_late_gyro():
    on, off, n_change = _mean_nis_a(0.006, 0.006)
    assert n_change >= 40
    # 200 runs: a mean of chi2(1) draws is 1 +- 0.03 off the ramps; on them the term's w(t1) - w(t0), taken
    # from consecutive mean rates, lags the truth by half a tick (half of it at a ramp's first tick, half
    # one tick after its last): measured 1.14
    assert 0.8 <= on <= 1.3, on
    assert 0.9 <= off <= 1.1, off
    on0, off0, _ = _mean_nis_a(0.006, 0.0)  # the same world, the term left out: the ramps' NIS 6.9
    assert on0 > 3.0 * on, (on0, on)


@pytest.mark.slow
def test_the_emulated_chains_relative_delay_is_the_filters_figure(monkeypatch):
    """The whole stack (rectangle, no systematic errors, the ideal floor): z1 = dth_O - dpsi of each tick
    regressed on the true change of yaw rate over it, w(t1) - w(t0): its slope is the gyro's lag behind the
    odometry left after runtime/feeds.py's compensation (measured 5.8-6.6 ms, seeds 1-3)."""
    from firmware_bridge.estimation.ikf import IndirectKalmanFilter
    from firmware_bridge.runtime.simulate import RunSpec, simulate_run

    rows: list[tuple[float, float, float, float, float]] = []
    advance = IndirectKalmanFilter.advance

    def recorded(self, t_s, dt_s, d_left_m, d_right_m, dpsi_rad, *args, **kwargs):
        if dpsi_rad is not None:  # the filter's inputs: the bridge's increments over [t_s - dt_s, t_s]
            rows.append((t_s, dt_s, d_left_m, d_right_m, dpsi_rad))
        return advance(self, t_s, dt_s, d_left_m, d_right_m, dpsi_rad, *args, **kwargs)

    monkeypatch.setattr(IndirectKalmanFilter, "advance", recorded)
    res = simulate_run(RunSpec(route="rectangle", seed=1, modes=("og",), errors="none", nonsystematic=False,
                               keep_trajectories=True))
    truth = res.trajectories["truth"]
    tt, th = truth[:, 0], np.unwrap(truth[:, 3])
    a = np.array(rows)
    t1, dt, dl, dr, dpsi = a.T
    t0 = t1 - dt
    z = (dr - dl) / B - dpsi  # the nominal robot: the filter's corrections are the start-up null's only
    w = np.gradient(th, tt)
    change = np.interp(t1, tt, w) - np.interp(t0, tt, w)
    tau = float(np.sum(z * change) / np.sum(change * change))
    assert len(a) > 500
    assert abs(tau - NoiseConfig().gyro_delay_residual_s) < 1.5e-3, f"relative delay {tau * 1e3:.2f} ms"
