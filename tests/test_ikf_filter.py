"""Behaviour of the IKF: fast path vs the textbook reference, gates, feedback, modes, calibration."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from reference_ikf import ReferenceIKF
from synthetic_drive import random_inputs

from firmware_bridge.angles import wrap_pi
from firmware_bridge.errors import ConfigError
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter

pytestmark = pytest.mark.module_time(s=10)  # the longest modules start first (tests/conftest.py)

DT = 0.1


def _normalised_cov_diff(p_a: np.ndarray, p_b: np.ndarray) -> float:
    d = np.sqrt(np.diag(p_b))
    return float((np.abs(p_a - p_b) / np.outer(d, d)).max())


@pytest.mark.parametrize("mode", ["odometry", "gyro", "og", "ogc"])
@pytest.mark.parametrize("seed", [1, 2])
def test_fast_path_equals_textbook_reference(mode, seed):
    cfg = FilterConfig(mode=mode)
    fast = IndirectKalmanFilter(cfg, pose=(0.5, -1.0, 3.0))
    ref = ReferenceIKF(cfg, pose=(0.5, -1.0, 3.0))
    seen = set()
    for inputs in random_inputs(seed, 1500):
        res = fast.step(*inputs)
        outcome = ref.step(*inputs)
        assert dict(res.updates) == outcome
        seen.update(outcome.items())
        assert _normalised_cov_diff(fast.P, ref.P) < 1e-12
        for name in ("x_m", "y_m", "theta_rad", "theta_gyro_rad", "eps_r", "eps_l", "b_m", "eps_g",
                     "bias_g_rad_s"):
            assert getattr(fast.nav, name) == pytest.approx(getattr(ref.nav, name), abs=1e-12, rel=0)
    if mode == "ogc":  # the sequence really exercised every outcome
        assert seen >= {("A", "applied"), ("A", "rejected"), ("A", "skipped"), ("B", "applied"),
                        ("B", "rejected"), ("B", "skipped"), ("B", "reset")}
    if mode == "og":
        assert ("B", "off") in seen and ("A", "rejected") in seen


def _with_deviation_and_timing(seed: int, n: int, offset_deg: float = 23.0):
    """random_inputs whose compass has a heading-dependent deviation (a one- and a two-cycle term, a few
    degrees), with each reading's bearing (theta_C = offset - bearing) and its read time (up to 0.15 s
    before the tick)."""
    rng = np.random.default_rng(seed + 100)
    for t, dt, dl, dr, dpsi, comp in random_inputs(seed, n):
        if comp is None:
            yield (t, dt, dl, dr, dpsi, None), None, None
            continue
        comp = float(wrap_pi(comp + 0.04 * math.sin(comp + 0.7) - 0.02 * math.cos(2 * comp)))
        yield (t, dt, dl, dr, dpsi, comp), (offset_deg - math.degrees(comp)) % 360.0, t - rng.uniform(0.0, 0.15)


@pytest.mark.parametrize("mode", ["ogc", "ogcd"])
@pytest.mark.parametrize("captured", [True, False])
def test_the_compass_models_with_bearings_and_read_times_equal_the_reference(mode, captured):
    """ogc's compass noise and ogcd's block (six more states, update B from the deviation model) against
    the dense reference, each reading with its bearing and read time as the bridge gives them."""
    cfg = FilterConfig(mode=mode, compass_offset_captured=captured, compass_offset_deg=23.0)
    fast = IndirectKalmanFilter(cfg, pose=(0.5, -1.0, 3.0))
    ref = ReferenceIKF(cfg, pose=(0.5, -1.0, 3.0))
    seen = set()
    for inputs, bearing, read_t in _with_deviation_and_timing(1, 700):
        res = fast.step(*inputs, compass_bearing_deg=bearing, compass_t_s=read_t)
        outcome = ref.step(*inputs, bearing, read_t)
        assert dict(res.updates) == outcome
        seen.update(outcome.items())
        assert fast.P.shape == ref.P.shape
        assert _normalised_cov_diff(fast.P, ref.P) < 1e-12
        for name in ("x_m", "y_m", "theta_rad", "theta_gyro_rad", "eps_r", "eps_l", "b_m", "eps_g",
                     "bias_g_rad_s"):
            assert getattr(fast.nav, name) == pytest.approx(getattr(ref.nav, name), abs=1e-12, rel=0)
        if mode == "ogcd":
            np.testing.assert_allclose(fast.extra, ref.c, rtol=0, atol=1e-12)
    assert seen >= {("B", "applied"), ("B", "rejected"), ("B", "reset")}
    if mode == "ogcd":  # the block learnt something: the coefficients moved off their prior
        assert np.abs(fast.extra[1:5]).max() > 1e-3


def test_covariance_stays_symmetric_positive_definite():
    f = IndirectKalmanFilter(FilterConfig(mode="ogc"))
    for inputs in random_inputs(3, 1500):
        f.step(*inputs)
        assert np.array_equal(f.P, f.P.T)
        assert np.linalg.eigvalsh(f.P).min() > 0.0


def _consistent_dpsi(f: IndirectKalmanFilter, d_left: float, d_right: float) -> float:
    """The raw gyro increment that, with the filter's current calibration, agrees exactly with odometry."""
    n = f.nav
    b_hat = f.config.wheelbase_nominal_m + n.b_m
    dth_o = (d_right / (1 + n.eps_r) - d_left / (1 + n.eps_l)) / b_hat
    return dth_o * (1 + n.eps_g) + n.bias_g_rad_s * DT


def test_feedback_resets_error_mean_but_keeps_covariance():
    f = IndirectKalmanFilter(FilterConfig(mode="og"))
    prior_sigma = f.step(0.0, DT, 0.0, 0.0, 0.0, None).sigma_eps_r
    # a turn where the gyro sees 1 % less rotation than odometry: the filter learns from it
    r1 = f.step(DT, DT, -0.01, 0.01, 0.99 * 0.02 / 0.357, None)
    assert r1.updates["A"] == "applied"
    learnt = (r1.eps_r, r1.eps_l, r1.b_m, r1.eps_g, r1.bias_g_rad_s)
    assert max(abs(v) for v in learnt) > 1e-5
    assert r1.sigma_eps_r < prior_sigma  # covariance kept: what was learnt stays learnt
    # next step: measurements that agree with the corrected system. With the error mean reset
    # to zero the innovation is exactly zero and nothing moves; a stale error mean would move it.
    r2 = f.step(2 * DT, DT, 0.015, 0.02, _consistent_dpsi(f, 0.015, 0.02), None)
    assert r2.updates["A"] == "applied"
    assert r2.nis["A"] == pytest.approx(0.0, abs=1e-20)
    assert (r2.eps_r, r2.eps_l, r2.b_m, r2.eps_g, r2.bias_g_rad_s) == pytest.approx(learnt, abs=1e-15)


@pytest.mark.parametrize("heading_deg", [0.0, 180.0])
def test_compass_innovation_is_wrapped(heading_deg):
    """Bearings 359.9 and 0.1 deg (theta_C = wrap(offset - bearing)) straddle the wrap: 0.2 deg apart."""
    theta0 = math.radians(heading_deg)
    # the offset configured, not captured: the bearing 0 means heading theta0 (ogc's deviation model, as ogcd's,
    # reads a captured offset as the start bearing meaning heading 0 at the start heading; deviation.py)
    f = IndirectKalmanFilter(FilterConfig(mode="ogc", compass_offset_captured=False, compass_offset_deg=heading_deg),
                             pose=(0.0, 0.0, theta0))
    offset = theta0  # map alignment such that bearing 0 <-> the start heading
    for k, bearing_deg in enumerate([359.9, 0.1] * 20):
        theta_c = wrap_pi(offset - math.radians(bearing_deg))
        r = f.step(k * DT, DT, 0.0, 0.0, 0.0, theta_c)
        assert r.updates["B"] == "applied"
        assert r.nis["B"] < 0.01  # a 360 deg error would be NIS ~ 1e2 or more
    assert abs(wrap_pi(f.nav.theta_rad - theta0)) < math.radians(0.1)


def _warm_ogc(n: int = 50, **cfg) -> IndirectKalmanFilter:
    f = IndirectKalmanFilter(FilterConfig(mode="ogc", **cfg))
    for k in range(n):
        f.step(k * DT, DT, 0.02, 0.02, 0.0, 0.0)
    return f


def test_gate_rejects_compass_outlier_and_counts_it():
    f = _warm_ogc()
    twin = _warm_ogc()
    r = f.step(5.0, DT, 0.02, 0.02, 0.0, math.radians(40.0))
    twin.step(5.0, DT, 0.02, 0.02, 0.0, None)
    assert r.updates["B"] == "rejected" and r.nis["B"] > f.config.gate_b_chi2
    assert f.counts["B_rejected"] == 1
    assert r.compass_state == "rejecting"
    assert f.nav.theta_rad == twin.nav.theta_rad  # not fused
    r = f.step(5.1, DT, 0.02, 0.02, 0.0, 0.0)
    assert r.updates["B"] == "applied" and r.compass_state == "ok"


def test_gate_rejects_a_gyro_bump_instead_of_learning_it():
    f = _warm_ogc()
    before = (f.nav.eps_r, f.nav.eps_l, f.nav.b_m, f.nav.eps_g, f.nav.bias_g_rad_s)
    r = f.step(5.0, DT, 0.02, 0.02, 0.15, None)  # a bump: 0.15 rad in 0.1 s while driving straight
    assert r.updates["A"] == "rejected" and f.counts["A_rejected"] == 1
    assert (f.nav.eps_r, f.nav.eps_l, f.nav.b_m, f.nav.eps_g, f.nav.bias_g_rad_s) == before


def test_compass_gate_does_not_latch_and_recovers_with_heading_reset():
    f = _warm_ogc(compass_fail_after_s=3.0, compass_recover_consistent_n=5)
    offset = math.radians(60.0)  # a steel beam: the compass is off by 60 deg from now on
    states = [f.step(5.0 + k * 0.1, DT, 0.02, 0.02, 0.0, offset).compass_state for k in range(30)]
    assert states == ["rejecting"] * 30  # 2.9 s of continuous rejection
    r = f.step(8.0, DT, 0.02, 0.02, 0.0, offset)
    assert r.compass_state == "failed" and r.updates["B"] == "rejected"
    # the compass is consistent with itself: after 5 consistent readings the heading is reset to it
    outcomes = [f.step(8.0 + k * 0.1, DT, 0.02, 0.02, 0.0, offset).updates["B"] for k in range(1, 6)]
    t = 8.5
    assert outcomes == ["rejected"] * 4 + ["reset"]
    assert f.counts["B_resets"] == 1
    assert f.nav.theta_rad == pytest.approx(offset, abs=1e-12)
    assert f.P[2, 2] == pytest.approx(math.radians(f.config.noise.compass_std_deg) ** 2)
    r = f.step(t + DT, DT, 0.02, 0.02, 0.0, offset)
    assert r.updates["B"] == "applied" and r.compass_state == "ok"


def test_failed_compass_is_reaccepted_when_back_inside_the_gate():
    f = _warm_ogc(compass_fail_after_s=1.0)
    t = 5.0
    for _ in range(15):
        r = f.step(t, DT, 0.02, 0.02, 0.0, math.radians(90.0))
        t += DT
    assert r.compass_state == "failed"
    r = f.step(t, DT, 0.02, 0.02, 0.0, 0.0)  # the compass agrees with the filter again
    assert r.updates["B"] == "applied" and r.compass_state == "ok"


def test_standstill_teaches_the_gyro_bias():
    rng = np.random.default_rng(7)
    f = IndirectKalmanFilter(FilterConfig(mode="og"))
    bias_true = 0.0021
    sigma_step = f.config.noise.gyro_arw_rad_per_rtsec * math.sqrt(DT)
    prior = f.step(0.0, DT, 0.0, 0.0, bias_true * DT, None).sigma_bias_g_rad_s
    for k in range(1, 300):
        r = f.step(k * DT, DT, 0.0, 0.0, bias_true * DT + rng.normal(0, sigma_step), None)
    assert r.updates["A"] == "applied"
    # information from 300 samples: sigma = arw / sqrt(T) = 8.7e-4 / sqrt(30) = 1.6e-4 rad/s
    assert r.sigma_bias_g_rad_s == pytest.approx(f.config.noise.gyro_arw_rad_per_rtsec / math.sqrt(30.0),
                                                 rel=0.1)
    assert r.sigma_bias_g_rad_s < prior / 10
    assert abs(r.bias_g_rad_s - bias_true) < 4 * r.sigma_bias_g_rad_s
    # and it did not invent an odometry error out of it
    assert abs(r.eps_r) < 1e-9 and abs(r.b_m) < 1e-9


def test_calibration_round_trip_and_next_start_begins_calibrated(tmp_path):
    f = IndirectKalmanFilter(FilterConfig(mode="ogc"))
    for inputs in random_inputs(5, 600, compass_outage=None):
        f.step(*inputs)
    cal = f.calibration()
    assert cal.bias_g_var_rad2_s2 < f.config.noise.prior_bias_g_std_rad_s ** 2 / 10
    path = tmp_path / "cal.json"
    cal.save(path)
    on_disk = json.loads(path.read_text())
    assert on_disk["schema_version"] == 2 and on_disk["bias_g_rad_s"] == cal.bias_g_rad_s
    loaded = Calibration.load(path)
    assert loaded == cal
    g = IndirectKalmanFilter(FilterConfig(mode="ogc"), calibration=loaded)
    r = g.result(0.0, {}, {})
    assert (r.eps_r, r.eps_l, r.b_m, r.eps_g, r.bias_g_rad_s) == cal.values
    assert r.sigma_bias_g_rad_s == pytest.approx(math.sqrt(cal.bias_g_var_rad2_s2))
    assert r.sigma_eps_r == pytest.approx(math.sqrt(cal.eps_r_var))
    # an uncalibrated start is back at the priors
    r0 = IndirectKalmanFilter(FilterConfig(mode="ogc")).result(0.0, {}, {})
    assert r0.bias_g_rad_s == 0.0 and r0.sigma_bias_g_rad_s == pytest.approx(2.1e-3)


@pytest.mark.parametrize("content, key", [
    ("{not json", None),
    ('{"schema": "firmware-bridge/calibration", "schema_version": 3}', "schema_version"),
    ('{"schema": "something-else", "schema_version": 1}', "schema"),
    ('[1, 2]', None),
])
def test_malformed_calibration_file_is_a_config_error(tmp_path, content, key):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(ConfigError) as info:
        Calibration.load(path)
    assert str(path) in str(info.value)
    assert info.value.key == key


def test_calibration_file_missing_key_or_wrong_type(tmp_path):
    good = Calibration(eps_r=0.001, eps_r_var=1e-6).to_dict()
    for mutate, key in ((lambda d: d.pop("b_m"), "b_m"), (lambda d: d.update(eps_g="0.1"), "eps_g")):
        d = dict(good)
        mutate(d)
        path = tmp_path / "c.json"
        path.write_text(json.dumps(d))
        with pytest.raises(ConfigError) as info:
            Calibration.load(path)
        assert info.value.key == key
    d = dict(good, eps_r_var=-1.0)
    path.write_text(json.dumps(d))
    with pytest.raises(ConfigError, match="variance"):
        Calibration.load(path)


def test_modes_switch_updates():
    inputs = (0.0, DT, 0.01, 0.012, 0.004, 0.01)
    got = {m: dict(IndirectKalmanFilter(FilterConfig(mode=m)).step(*inputs).updates)
           for m in ("odometry", "gyro", "og", "ogc")}
    assert got == {"odometry": {"A": "off", "B": "off"}, "gyro": {"A": "off", "B": "off"},
                   "og": {"A": "applied", "B": "off"}, "ogc": {"A": "applied", "B": "applied"}}
    missing = IndirectKalmanFilter(FilterConfig(mode="ogc")).step(0.0, DT, 0.01, 0.012, None, None)
    assert dict(missing.updates) == {"A": "skipped", "B": "skipped"}
    with pytest.raises(ValueError, match="mode"):
        FilterConfig(mode="kalman")


def test_gyro_mode_takes_heading_from_the_calibrated_gyro():
    cal = Calibration(eps_g=0.01, bias_g_rad_s=0.001)
    f = IndirectKalmanFilter(FilterConfig(mode="gyro"), calibration=cal)
    # odometry says 0.056 rad, the gyro 0.05 rad raw
    r = f.step(0.0, DT, 0.0, 0.02, 0.05, None)
    expected = (0.05 - 0.001 * DT) / 1.01
    assert r.theta_rad == pytest.approx(expected, abs=1e-15)
    assert r.theta_gyro_rad == pytest.approx(expected, abs=1e-15)
    assert r.x_m == pytest.approx(0.01 * math.cos(expected / 2), abs=1e-15)
    assert r.eps_g == 0.01  # nothing learnt


def test_odometry_mode_covariance_grows_honestly():
    f = IndirectKalmanFilter(FilterConfig(mode="odometry"))
    r0 = f.step(0.0, DT, 0.0, 0.0, None, None)
    for k in range(200):
        r = f.step(k * DT, DT, 0.02, 0.02, None, None)
    # 4 m straight, lateral error by hand: differential scale (d = deps_R - deps_L) turns the
    # heading by d*L/B, so y ~ d*L^2/(2B); slip noise (var 2*k_e*s/B^2 of heading per step)
    # gives var 2*k_e*L^3/(3*B^2); the start heading 1 mrad gives 1e-3*L.
    noise = f.config.noise
    L, B, k_e = 4.0, 0.357, noise.encoder_var_m2_per_m
    # prior of d: the second moments about zero (var_r + var_l - 2 E[eps_r eps_l], noise.py)
    prior = noise.prior_parameter_cov()
    var_d = prior[0][0] + prior[1][1] - 2 * prior[0][1]
    var_scale = var_d * (L ** 2 / (2 * B)) ** 2
    var_slip = 2 * k_e * L ** 3 / (3 * B ** 2)
    var_start = (1e-3 * L) ** 2
    lateral_sigma = math.sqrt(r.cov_pose[1][1])
    assert lateral_sigma == pytest.approx(math.sqrt(var_scale + var_slip + var_start), rel=0.03)
    assert r.cov_pose[0][0] > r0.cov_pose[0][0]
    assert r.sigma_eps_r == pytest.approx(r0.sigma_eps_r, rel=1e-3)  # nothing learnt


def test_bad_inputs():
    f = IndirectKalmanFilter(FilterConfig(mode="ogc"))
    with pytest.raises(ValueError):
        f.step(0.0, 0.0, 0.0, 0.0, None, None)
    with pytest.raises(ValueError):
        f.step(0.0, DT, math.nan, 0.0, None, None)
    r = f.step(0.0, DT, 0.0, 0.0, math.nan, math.inf)  # non-finite sensor values are missing data
    assert dict(r.updates) == {"A": "skipped", "B": "skipped"} and r.valid
    d = r.to_dict()
    assert json.loads(json.dumps(d))["updates"] == {"A": "skipped", "B": "skipped"}
    assert len(d["cov_pose"]) == 3


def test_benchmark_project_and_filterpy_agree():
    """The benchmark's FilterPy twin of the model gives the same numbers (and its API is callable)."""
    import importlib.util
    from pathlib import Path

    pytest.importorskip("filterpy")
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_ikf.py"
    spec = importlib.util.spec_from_file_location("bench_ikf", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    r = bench.bench_ikf_step(60)
    assert r["max_diff"] < 1e-12 and r["filterpy_us"] > 0 and r["ratio"] > 0 and r["consider_ratio"] > 0
    assert r["og_second_order_ratio"] > 0 and r["og_linear_us"] > 0
    rows = bench.bench_batched((1, 4), 5)
    assert [row["n"] for row in rows] == [1, 4] and all(row["steps_per_s"] > 0 for row in rows)


def test_heading_dwell_is_the_window_sum_everywhere_including_across_zero():
    """ogc's dwell (model.HeadingDwell): the time at headings within the window, bin by bin as written
    out here, whether the window lies inside the histogram or wraps past 0 / 2 pi."""
    import math as _m

    from firmware_bridge.estimation.model import HeadingDwell

    d = HeadingDwell(_m.radians(9.0))
    n, w = len(d.bins), HeadingDwell.WINDOW
    fine = _m.radians(9.0) / w
    visits = [0.0, 0.5 * fine, 2 * _m.pi - 0.5 * fine, 1.0, 3.0, 2 * _m.pi - 3 * fine, 1.0 + fine, 7 * fine]
    expect_bins = [0.0] * n
    for k, theta in enumerate(visits):
        dt = 0.1 * (k + 1)
        b = int((theta % (2 * _m.pi)) // fine) % n
        expect_bins[b] += dt
        expect = sum(expect_bins[(b - w // 2 + j) % n] for j in range(w))
        assert d.update(theta, dt) == expect
