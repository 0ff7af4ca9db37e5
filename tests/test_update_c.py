"""Update C (modes oga, ogca): the model and its Jacobian, the filter against the dense reference, the gate.

The emulated campaign (the issue's claims) is in ``tests/test_update_c_campaign.py``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from reference_ikf import ReferenceIKF
from synthetic_drive import random_inputs

from firmware_bridge.estimation import accel_update as au
from firmware_bridge.estimation import deviation
from firmware_bridge.estimation.batched import BatchedIKF
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.nav import KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, NavState, propagate
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.accel_feed import AccelIncrement

pytestmark = pytest.mark.module_time(s=21)  # the longest modules start first (tests/conftest.py)

B_NOM = 0.357
DT = 0.1
#: the held slip model with the slippery floor's figures (docs/update-c.md, "Slip episodes as held steps")
HELD = NoiseConfig(accel_slip_rate_per_m=0.2, accel_slip_length_m=0.25, accel_slip_loss_mean=0.05,
                   accel_slip_loss_std=0.025)


def _normalised_cov_diff(p_a: np.ndarray, p_b: np.ndarray) -> float:
    """The largest difference relative to the reference's sigmas (a state known exactly, as the held slip
    model's empty candidates: its row and column must be exactly 0 in both)."""
    d = np.sqrt(np.diag(p_b))
    zero = d == 0.0
    if zero.any():
        assert not p_a[zero, :].any() and not p_a[:, zero].any() and not p_b[zero, :].any()
        d = np.where(zero, 1.0, d)
    return float((np.abs(p_a - p_b) / np.outer(d, d)).max())


def _accel(t0: float, dt: float, dv: tuple[float, float], ds: tuple[float, float], saturated: int = 0
           ) -> AccelIncrement:
    return AccelIncrement(t0, t0 + dt, 10, saturated, t0 + 0.005, t0 + dt - 0.005, dv[0], dv[1], ds[0], ds[1])


def _with_accelerometer(seed: int, n: int, lever: tuple[float, float]):
    """random_inputs with an accelerometer over each interval: the mounting point's acceleration from the
    stream's own motion (velocity steps between intervals, the centripetal and the turn of the forward
    velocity), a tilt bias, white noise; and every kind of event: no increment, a clipped sample, slips
    (the wheels count travel the robot does not make: 15 intervals, longer than the reset time), bumps
    (a sideways shove in one interval)."""
    rng = np.random.default_rng(seed + 50)
    rx, ry = lever
    bias = (0.02, -0.03)
    u_prev = (0.0, 0.0)
    slip_left = 0
    for k, (t, dt, dl, dr, dpsi, comp) in enumerate(random_inputs(seed, n)):
        v = 0.5 * (dl + dr) / dt
        w = (dr - dl) / (B_NOM * dt)
        u = (v - w * ry, w * rx)
        du = (u[0] - u_prev[0] + rx * w * w * dt, u[1] - u_prev[1] - w * v * dt)
        u_prev = u
        dv = [du[i] + bias[i] * dt + rng.normal(0.0, 2e-3) for i in (0, 1)]
        ds = [0.5 * du[i] * dt + 0.5 * bias[i] * dt * dt + rng.normal(0.0, 1e-4) for i in (0, 1)]
        if k % 211 == 100:
            slip_left = 15
        if slip_left > 0 and v != 0.0:  # the robot goes 10 % less far than the wheels say
            slip_left -= 1
            ds[0] -= 0.1 * abs(v) * dt * math.copysign(1.0, v)
        if k % 173 == 50:
            ds[1] += 0.01
        acc = None if k % 97 == 13 else _accel(t - dt, dt, (dv[0], dv[1]), (ds[0], ds[1]), int(k % 131 == 7))
        yield (t, dt, dl, dr, dpsi, comp), acc


@pytest.mark.parametrize("mode, lever, slip", [("ogca", (0.0, 0.0), 0.0), ("ogca", (0.10, 0.05), 0.0),
                                               ("oga", (0.10, -0.04), 0.0), ("ogca", (0.10, 0.05), 0.012),
                                               ("ogca", (0.10, 0.05), "held")])
def test_update_c_equals_the_dense_reference(mode, lever, slip):
    """oga/ogca against the reference written from docs/update-c.md, every outcome of C exercised; with
    ``slip`` the floor's slip fraction is a state (``accel_slip_std``), or the held model's bank ("held")."""
    if slip == "held":
        noise = HELD
    else:
        noise = NoiseConfig(accel_slip_std=slip, accel_slip_length_m=0.125) if slip else NoiseConfig()
    cfg = FilterConfig(mode=mode, accel_lever_arm_m=lever, noise=noise)
    fast = IndirectKalmanFilter(cfg, pose=(0.5, -1.0, 3.0))
    ref = ReferenceIKF(cfg, pose=(0.5, -1.0, 3.0))
    seen = set()
    # the held model on seed 2's stream meets an exact tie after update A's timing term (docs/compass-deviation.md):
    # at tick 19 two candidates' odds are equal (1.5e65 each), w1 = 0.5 to the last digits, and each
    # implementation's rounding takes its own side of "more likely than not"; seed 3 has no tie
    for inputs, acc in _with_accelerometer(3 if slip == "held" else 2, 1200, lever):
        res = fast.step(*inputs, accel=acc)
        outcome = ref.step(*inputs, acc=acc)
        assert dict(res.updates) == outcome
        seen.update(outcome.items())
        n = (31 if slip == "held" else 14 if slip else 13) + (6 if mode == "ogca" else 0)  # ogca: the deviation's
        assert fast.P.shape == ref.P.shape == (n, n)
        # the held model's candidates have sigmas of 0.35 %, and conditioning on them divides by their
        # variances: the two implementations' rounding then reaches 4e-12 of the sigmas (not growing); without
        # it the rounding peaks at 1.06e-12 (ticks 600-800 of 1200, 3e-13 after; the stateless ogca at the
        # same ticks 9.6e-13, so not the slip state's), hence 2e-12
        assert _normalised_cov_diff(fast.P, ref.P) < (1e-11 if slip == "held" else 2e-12)
        for name in ("x_m", "y_m", "theta_rad", "theta_gyro_rad", "eps_r", "eps_l", "b_m", "eps_g",
                     "bias_g_rad_s"):
            assert getattr(fast.nav, name) == pytest.approx(getattr(ref.nav, name), abs=1e-12, rel=0)
        np.testing.assert_allclose(fast.extra[:len(ref.c)], ref.c, rtol=0, atol=1e-12)
        if mode == "ogca":  # the consider states: their estimates stay the prior's
            assert np.array_equal(fast.extra[len(ref.c):], ref.dev_c)
    for name in ("C", "C_lat"):
        assert {(name, o) for o in ("applied", "rejected", "skipped", "reset")} <= seen, seen
    if slip == "held":  # both decisions of the bank exercised (the stream's slips are episodes)
        assert fast._c.counts["slip_episodes"] >= 3 and fast._c.counts["slip_none"] >= 100
    # the biases were learnt: near the stream's (0.02, -0.03) m/s^2
    assert fast.extra[1] == pytest.approx(0.02, abs=0.01) and fast.extra[3] == pytest.approx(-0.03, abs=0.01)


# -- the model: H and the noise row against finite differences ----------------------------------------
# (true right increment, true left increment, forward acceleration m/s^2) over DT, as test_ikf_jacobians
OPERATING_POINTS = {
    "straight": (0.02, 0.02, 0.0),
    "accelerating": (0.012, 0.012, 0.3),
    "arc": (0.025, 0.015, -0.2),
    "turn_on_spot": (0.012, -0.012, 0.0),
    "standstill": (0.0, 0.0, 0.0),
    "reverse_arc": (-0.018, -0.01, 0.1),
}
TRUTHS = {"nominal": dict(eps_r=0.0, eps_l=0.0, eps_g=0.0), "offset": dict(eps_r=0.004, eps_l=-0.003, eps_g=0.005)}


def _measured(truth: dict, sr: float, sl: float, a_c: float, lever: tuple[float, float], u_true, b_true):
    """What the sensors deliver over one interval of a rigid body (written from the kinematics of
    docs/update-c.md, not from accel_update): constant yaw rate w and forward acceleration a_c, the
    wheel-axis centre moving along the body's x axis."""
    rx, ry = lever
    b_true_m = B_NOM + truth["b_m"]
    w = (sr - sl) / (b_true_m * DT)
    v0 = 0.5 * (sr + sl) / DT - 0.5 * a_c * DT
    ax = a_c - w * w * rx + b_true[0]  # the sensor's x: du_x/dt - w u_y, u_y = w r_x
    ay0 = w * (v0 - w * ry) + b_true[1]  # its y at t0: du_y/dt + w u_x, growing by w a_c t
    ds = (0.5 * ax * DT * DT, 0.5 * ay0 * DT * DT + w * a_c * DT ** 3 / 6.0)
    dv = (ax * DT, ay0 * DT + 0.5 * w * a_c * DT * DT)
    dpsi = (1 + truth["eps_g"]) * w * DT + truth["bias_g"] * DT
    assert u_true == pytest.approx((v0 - w * ry, w * rx))
    return (1 + truth["eps_r"]) * sr, (1 + truth["eps_l"]) * sl, dpsi, ds, dv, w


@pytest.mark.parametrize("gyro", [True, False])
@pytest.mark.parametrize("which", ["nominal", "offset"])
@pytest.mark.parametrize("point", list(OPERATING_POINTS))
def test_update_c_jacobian_matches_finite_differences(point, which, gyro):
    sr, sl, a_c = OPERATING_POINTS[point]
    lever = (0.10, 0.05)
    truth = {**TRUTHS[which], "b_m": 0.006, "bias_g": 0.002}
    b_true = (0.02, -0.03)
    w = (sr - sl) / ((B_NOM + truth["b_m"]) * DT)
    u_true = (0.5 * (sr + sl) / DT - 0.5 * a_c * DT - w * lever[1], w * lever[0])
    d_right, d_left, dpsi, ds, dv, _ = _measured(truth, sr, sl, a_c, lever, u_true, b_true)
    noise = NoiseConfig()

    def z(delta: np.ndarray) -> tuple[float, float]:
        # the estimate is the truth with the error delta (parameters and block: truth - estimate)
        nav = NavState(eps_r=truth["eps_r"] - delta[3], eps_l=truth["eps_l"] - delta[4], b_m=truth["b_m"] - delta[5],
                       eps_g=truth["eps_g"] - delta[7], bias_g_rad_s=truth["bias_g"] - delta[8])
        inc = propagate(nav, KIND_ODOMETRY, DT, d_left, d_right, dpsi if gyro else None, B_NOM)
        u_hat = (u_true[0] - delta[9], u_true[1] - delta[11])
        b_hat = (b_true[0] - delta[10], b_true[1] - delta[12])
        # the slip fraction (a state with the floor's slip configured): the truth's is 0 here
        rows = au.update_c_rows(inc, ds, dv, u_hat, b_hat, lever, noise, slip_hat=-delta[13])
        return rows[0].innovation_m, rows[1].innovation_m

    zero = np.zeros(14)
    z0 = z(zero)
    assert abs(z0[0]) < 1e-15  # the truth predicts its own translation along the track
    assert abs(z0[1]) <= abs(w * a_c) * DT ** 3 / 12 + 1e-15  # across: the interval's mean velocity (the note)
    nav0 = NavState(eps_r=truth["eps_r"], eps_l=truth["eps_l"], b_m=truth["b_m"], eps_g=truth["eps_g"],
                    bias_g_rad_s=truth["bias_g"])
    inc0 = propagate(nav0, KIND_ODOMETRY, DT, d_left, d_right, dpsi if gyro else None, B_NOM)
    assert inc0.kind == (KIND_ODOMETRY if gyro else KIND_ODOMETRY_NO_GYRO)
    rows = au.update_c_rows(inc0, ds, dv, u_true, b_true, lever, noise)
    h = 1e-6
    rel = 0.0 if which == "nominal" else 1.5 * 0.005
    for ch, (row, (iu, ib)) in enumerate(zip(rows, ((9, 10), (11, 12)))):
        analytic = np.zeros(14)
        for col, v in row.h_base:
            analytic[col] = v
        analytic[iu], analytic[ib] = row.h_block
        analytic[13] = row.h_slip
        for k in (3, 4, 5, 7, 8, 9, 10, 11, 12, 13):
            e = np.zeros(14)
            e[k] = h
            num = (z(e)[ch] - z(-e)[ch]) / (2 * e[k])
            assert num == pytest.approx(analytic[k], rel=rel, abs=1e-9), (ch, k, num, analytic[k])
        assert not analytic[[0, 1, 2, 6]].any()  # C sees no pose error: its correlation does (C = G V g^T)


@pytest.mark.parametrize("gyro", [True, False])
@pytest.mark.parametrize("point", ["arc", "accelerating", "turn_on_spot"])
def test_update_c_noise_row_matches_finite_differences(point, gyro):
    """g: the innovation's derivative with respect to the step's wheel and gyro noises (R and C rest on it)."""
    sr, sl, a_c = OPERATING_POINTS[point]
    lever = (0.10, 0.05)
    truth = {**TRUTHS["nominal"], "b_m": 0.006, "bias_g": 0.002}
    w = (sr - sl) / ((B_NOM + truth["b_m"]) * DT)
    u_true = (0.5 * (sr + sl) / DT - 0.5 * a_c * DT - w * lever[1], w * lever[0])
    d_right, d_left, dpsi, ds, dv, _ = _measured(truth, sr, sl, a_c, lever, u_true, (0.0, 0.0))
    noise = NoiseConfig()
    nav0 = NavState(b_m=truth["b_m"], bias_g_rad_s=truth["bias_g"])

    def z(n: np.ndarray) -> np.ndarray:
        inc = propagate(nav0.copy(), KIND_ODOMETRY, DT, d_left + n[1], d_right + n[0],
                        (dpsi + n[2]) if gyro else None, B_NOM)
        return np.array([r.innovation_m for r in au.update_c_rows(inc, ds, dv, u_true, (0.0, 0.0), lever, noise)])

    rows = au.update_c_rows(propagate(nav0.copy(), KIND_ODOMETRY, DT, d_left, d_right, dpsi if gyro else None,
                                      B_NOM), ds, dv, u_true, (0.0, 0.0), lever, noise)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1e-7
        num = (z(e) - z(-e)) / 2e-7
        for ch in (0, 1):
            expected = rows[ch].noise_row[i] if gyro or i < 2 else 0.0
            assert num[ch] == pytest.approx(expected, abs=1e-7), (i, ch, num[ch], rows[ch].noise_row)


# -- the filter ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode, base", [("ogca", "ogc"), ("oga", "og")])
def test_without_an_accelerometer_the_modes_are_their_base_modes(mode, base):
    """C skipped at every interval: the block restarts each time and is correlated with nothing, so the
    nine states evolve exactly as in the mode without C."""
    with_c = IndirectKalmanFilter(FilterConfig(mode=mode))
    without = IndirectKalmanFilter(FilterConfig(mode=base))
    accel = with_c.layout.columns(au.BLOCK_NAME)
    rest = [i for i in range(with_c.layout.n_states) if not accel.start <= i < accel.stop]  # ogca: + the deviation's
    assert len(rest) == without.layout.n_states
    for inputs in random_inputs(4, 600):
        r1, r2 = with_c.step(*inputs, accel=None), without.step(*inputs)
        assert r1.updates["C"] == r1.updates["C_lat"] == "skipped"
        assert {k: r1.updates[k] for k in ("A", "B")} == dict(r2.updates)
        np.testing.assert_allclose(with_c.P[np.ix_(rest, rest)], without.P, rtol=0, atol=1e-15)
        assert not with_c.P[np.ix_(rest, range(accel.start, accel.stop))].any()
        assert (r1.x_m, r1.y_m, r1.theta_rad) == pytest.approx((r2.x_m, r2.y_m, r2.theta_rad), abs=1e-15)


def test_the_layout_records_and_the_batched_filter():
    f = IndirectKalmanFilter(FilterConfig(mode="ogca"))
    # the accelerometer's four, then the compass deviation carried as consider states (not reported)
    assert f.layout.n_states == 19 and f.layout.state_names() == au.STATES + deviation.STATES
    assert f.layout.consider_columns() == tuple(range(13, 19))
    assert IndirectKalmanFilter(FilterConfig(mode="ogca", unlearnt_deviation="dwell")).layout.n_states == 13
    assert f.update_names == ("A", "B", "C", "C_lat")
    res = f.step(0.1, 0.1, 0.02, 0.02, 0.0, None, accel=_accel(0.0, 0.1, (0.0, 0.0), (0.0, 0.0)))
    assert set(res.updates) == set(res.nis) == {"A", "B", "C", "C_lat"}
    assert set(res.extra) == set(au.STATES) and set(res.extra_sigma) == set(au.STATES)
    assert IndirectKalmanFilter(FilterConfig(mode="ogc")).update_names == ("A", "B")
    for mode in ("oga", "ogca", "ogc"):
        with pytest.raises(ValueError, match=f"mode {mode!r} adds state"):
            BatchedIKF(4, FilterConfig(mode=mode))
    assert BatchedIKF(4, FilterConfig(mode="ogc", unlearnt_deviation="dwell")).n == 4  # the nine-state ogc
    with pytest.raises(ValueError, match="accel_lever_arm_m"):
        FilterConfig(mode="ogca", accel_lever_arm_m=(0.1, math.nan))


def _straight(f: IndirectKalmanFilter, seconds: float, *, slip: tuple[float, float] = (0.0, 0.0),
              shove: tuple[float, float] = (math.inf, 0.0), accounted: bool = False, seed: int = 1):
    """Straight ahead at 0.2 m/s, gyro exact, the accelerometer truthful (white noise as configured);
    from ``slip[0]`` s on for 1 s the wheels count 10 % more than the robot goes (``slip[1]`` > 0), at
    ``shove[0]`` s the robot is pushed ``shove[1]`` m to its left within one interval. Returns the true
    (x, y) and the outcomes of C."""
    rng = np.random.default_rng(seed)
    sigma_ds = math.sqrt(NoiseConfig().accel_vrw_m_s_per_rtsec ** 2 * DT ** 3 / 3)
    t, x, y, outcomes = 0.0, 0.0, 0.0, []
    for _ in range(round(seconds / DT)):
        t += DT
        ground = 0.2 * DT
        wheels = ground * (1.1 if slip[0] <= t < slip[0] + 1.0 and slip[1] else 1.0)
        lateral = shove[1] if shove[0] <= t < shove[0] + DT else 0.0
        x += ground
        y += lateral
        acc = _accel(t - DT, DT, (rng.normal(0, 1e-4), rng.normal(0, 1e-4)),
                     (rng.normal(0, sigma_ds), lateral + rng.normal(0, sigma_ds)))
        step = f.step_accounted if accounted else f.step
        res = step(t, DT, wheels, wheels, 0.0, None, accel=acc)
        outcomes.append((t, res.updates.get("C"), res.updates.get("C_lat")))
    return (x, y), outcomes


def test_a_slip_the_accelerometer_saw_is_followed_and_the_gate_does_not_latch():
    og, oga = IndirectKalmanFilter(FilterConfig(mode="og")), IndirectKalmanFilter(FilterConfig(mode="oga"))
    _straight(og, 20.0)
    (x_true, _), _ = _straight(oga, 20.0)  # settled: biases learnt, the gates open
    truth, outcomes = _straight(oga, 20.0, slip=(5.0, 1.0))
    (x_og, _), _ = _straight(og, 20.0, slip=(5.0, 1.0))
    x_true += truth[0]
    assert abs(og.nav.x_m - x_true) > 0.015  # og: the 20 mm the wheels counted and the robot did not go
    assert abs(oga.nav.x_m - x_true) < 0.005  # oga followed the accelerometer
    during = [c for t, c, _ in outcomes if 5.0 <= t < 6.0]
    after = [c for t, c, _ in outcomes if t >= 7.0]
    assert during.count("rejected") >= 5
    assert after.count("applied") >= len(after) - 1  # not latched: the wheels are believed again


def test_a_shove_across_the_track_is_followed():
    oga = IndirectKalmanFilter(FilterConfig(mode="oga"))
    _straight(oga, 20.0)
    y0 = oga.nav.y_m
    _, outcomes = _straight(oga, 5.0, shove=(2.0, 0.01))
    rejected = [t for t, _, c in outcomes if c != "applied"]
    assert len(rejected) == 1 and 1.95 < rejected[0] < 2.15  # that one interval, then the wheels again
    assert oga.nav.y_m - y0 == pytest.approx(0.01, abs=0.001)


def test_step_accounted_adds_what_a_rejected_c_did_not_observe():
    plain, accounted = (IndirectKalmanFilter(FilterConfig(mode="oga")) for _ in range(2))
    for f, acc in ((plain, False), (accounted, True)):
        _straight(f, 20.0, accounted=acc)
    for f, acc in ((plain, False), (accounted, True)):
        _straight(f, 8.0, slip=(2.0, 1.0), accounted=acc)
    # along the track (x): the disagreement beyond the gate, squared, summed over the rejections
    assert accounted.P[0, 0] > plain.P[0, 0] + 1e-7
    assert accounted.P[1, 1] == pytest.approx(plain.P[1, 1], rel=1e-6)


def test_a_channel_is_gated_only_once_its_bias_is_known():
    """A bias far outside what a few intervals can tell from the velocity is fused, not rejected, at the
    start: the gate opens once the bias sigma is below accel_gate_bias_std_m_s2."""
    f = IndirectKalmanFilter(FilterConfig(mode="oga"))
    outcomes = []
    for k in range(60):
        t = (k + 1) * DT
        acc = _accel(t - DT, DT, (0.2 * DT, 0.0), (0.5 * 0.2 * DT * DT, 0.0))  # a 0.2 m/s^2 bias on x
        outcomes.append(f.step(t, DT, 0.0, 0.0, 0.0, None, accel=acc).updates["C"])
    assert outcomes.count("applied") == 60
    assert f.extra[1] == pytest.approx(0.2, abs=0.01)
    assert math.sqrt(f.P[10, 10]) < NoiseConfig().accel_gate_bias_std_m_s2


def test_a_channel_rejected_too_long_restarts():
    """An accelerometer that disagrees with the wheels without a break (here: a bias step after the gate
    opened) is rejected, then reset after accel_reset_after_s: its velocity from the encoders."""
    cfg = FilterConfig(mode="oga", accel_reset_after_s=0.5)
    f = IndirectKalmanFilter(cfg)
    _straight(f, 20.0)
    outcomes = []
    for k in range(20):
        t = 40.0 + (k + 1) * DT
        acc = _accel(t - DT, DT, (0.3 * DT, 0.0), (0.5 * 0.3 * DT * DT, 0.0))
        outcomes.append(f.step(t, DT, 0.02, 0.02, 0.0, None, accel=acc).updates["C"])
    assert "reset" in outcomes
    first = outcomes.index("reset")
    assert all(o == "rejected" for o in outcomes[1:first]) and first <= 7
    assert outcomes[-1] == "applied"


def test_a_clipped_sample_skips_c_and_the_velocity_restarts_from_the_encoders():
    f = IndirectKalmanFilter(FilterConfig(mode="oga", accel_lever_arm_m=(0.1, 0.0)))
    _straight(f, 5.0)
    res = f.step(5.1, DT, 0.02, 0.02, 0.0, None, accel=_accel(5.0, DT, (0.0, 0.0), (0.0, 0.0), saturated=1))
    assert res.updates["C"] == res.updates["C_lat"] == "skipped"
    assert f.extra[0] == pytest.approx(0.2, rel=1e-3) and f.extra[2] == pytest.approx(0.0, abs=1e-5)
    assert f.P[9, 9] == NoiseConfig().accel_velocity_reset_std_m_s ** 2 and not f.P[9, :9].any()


def test_noise_figures_of_c_are_config_overrides():
    from firmware_bridge.config import parse_config
    from firmware_bridge.errors import ConfigError
    from firmware_bridge.runtime.assembly import filter_config_from

    cfg = parse_config({"accel": {"enabled": True, "lever_arm_m": [0.1, 0.02, 0.05]},
                        "filter": {"mode": "ogca", "gate_c_chi2": 6.63, "gate_c_probability": 0.01,
                                   "noise": {"accel_vrw_m_s_per_rtsec": 0.01}}}, "t.toml")
    fc = filter_config_from(cfg, "ogca")
    assert fc.accel_lever_arm_m == (0.1, 0.02) and fc.gate_c_chi2 == 6.63
    assert fc.noise == replace(NoiseConfig(), accel_vrw_m_s_per_rtsec=0.01)
    for bad, key in (({"filter": {"mode": "ogca"}}, "filter.mode"),
                     ({"filter": {"gate_c_chi2": 9.0, "gate_c_probability": 0.05}}, "filter.gate_c_probability"),
                     ({"filter": {"accel_reset_after_s": 0.0}}, "filter.accel_reset_after_s")):
        with pytest.raises(ConfigError) as info:
            parse_config(bad, "t.toml")
        assert info.value.key == key, info.value


# -- the held slip model (the floor's episodes as held steps, docs/update-c.md) ---------------------------


def _episode_run(noise: NoiseConfig, loss: float, seed: int, onset_s: float = 15.0, seconds: float = 30.0):
    """oga on a straight line: 3 s at rest, then 0.2 m/s; from ``onset_s`` on, for 0.25 m of wheel travel, the
    robot goes ``loss`` less far than the wheels say (the world's episode). The accelerometer: white at the
    configured velocity random walk (10 samples per interval), and it sees the ground's velocity steps at
    the episode's start and end. Returns the along-track error at the end (m) and the filter."""
    f = IndirectKalmanFilter(FilterConfig(mode="oga", noise=noise))
    rng = np.random.default_rng(seed)
    sigma_a = noise.accel_vrw_m_s_per_rtsec / math.sqrt(0.01)
    t = x = v_prev = 0.0
    left = 0.25
    for _ in range(round(seconds / DT)):
        t0, t = t, t + DT
        wheels = 0.0 if t0 < 3.0 else 0.2 * DT
        ground = wheels
        if wheels and t0 >= onset_s and left > 0.0:
            take = min(wheels, left)
            left -= take
            ground -= loss * take
        x += ground
        a = rng.normal(0.0, sigma_a, 10)
        ti = t0 + 0.005 + 0.01 * np.arange(10)
        step = ground / DT - v_prev  # the ground's velocity step, at the interval's start
        v_prev = ground / DT
        dv, ds = float(np.sum(a) * 0.01) + step, float(np.sum((t - ti) * a) * 0.01) + step * DT
        f.step(t, DT, wheels, wheels, 0.0, None, accel=_accel(t0, DT, (dv, 0.0), (ds, 0.0)))
    return f.nav.x_m - x, f


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_the_held_slip_model_finds_an_episode_and_gives_back_its_loss(seed):
    """A 7.5 % episode (18.75 mm lost over 0.25 m): found once, and the loss given back to within 8 mm. The
    bound from the noise: the wheels hold the accelerometer's velocity to about 2.4 mm/s before the onset
    (its random walk, 1.8 mm/s per interval, against the encoders' and the samples' 0.17 mm per interval),
    so each of the episode's two steps (onset, end) resolves the loss fraction to about 2.4/200 = 1.2 %,
    both to about 0.9 %: 2.2 mm over 0.25 m; 3 of those and the run's own 1.5 mm. A broken detector leaves
    the loss (17-20 mm on these runs; the Gauss-Markov slip state, 21-39 mm)."""
    err, f = _episode_run(HELD, 0.075, seed)
    assert f._c.counts["slip_episodes"] == 1
    assert abs(err) < 0.008
    _, quiet = _episode_run(HELD, 0.0, seed)  # no episode: none found
    assert quiet._c.counts["slip_episodes"] == 0
