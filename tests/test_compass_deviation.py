"""The compass deviation as states (mode ogcd): model, Jacobian, block layout, filter, campaign, calibration file.

The campaign here is the short version of ``benchmarks/compass_deviation.py`` (50 runs, 3 laps, in the
README): 12 runs of 3 laps with the deviation on and 6 of 2 laps with it off (34 s on 2 cores alone).
"""

from __future__ import annotations

import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from synthetic_drive import random_inputs

from emulators.cmps03 import Cmps03Emulator
from firmware_bridge.errors import ConfigError
from firmware_bridge.estimation import deviation as dv
from firmware_bridge.estimation import fast, model
from firmware_bridge.estimation.blocks import Coupling, StateBlock, StateLayout
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.nav import KIND_ODOMETRY, Increments
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.simulate import RunSpec, chi2_mean_bounds, summarize

pytestmark = pytest.mark.module_time(s=76)  # the longest modules start first (tests/conftest.py)


# -- the model ---------------------------------------------------------------------------------
@pytest.mark.parametrize("captured", [True, False])
def test_update_b_jacobian_matches_finite_differences_of_the_nonlinear_model(captured):
    rng = np.random.default_rng(3 if captured else 4)
    for _ in range(25):
        state = (*rng.normal(0.0, 0.01, 1), *rng.normal(0.0, 0.05, 4), rng.uniform(0.0, 0.1))
        offset = rng.uniform(-3.0, 3.0)
        ref = rng.uniform(-1.0, 1.0) if captured else 0.0
        theta_hat, rate, age = rng.uniform(-4.0, 4.0), rng.uniform(-0.5, 0.5), rng.uniform(-0.1, 0.1)
        kw = {"theta_ref_rad": ref, "captured": captured, "yaw_rate_rad_s": rate, "age_s": age}

        def z(d_theta: float, d_state: np.ndarray, theta_hat=theta_hat, state=state, offset=offset, kw=kw) -> float:
            truth = tuple(np.array(state) + d_state)
            measured = dv.compass_heading(theta_hat - d_theta, truth, offset, **kw)
            return dv.update_b_row(theta_hat, measured, state, offset, **kw).innovation_rad

        row = dv.update_b_row(theta_hat, dv.compass_heading(theta_hat, state, offset, **kw), state, offset, **kw)
        assert abs(row.innovation_rad) < 1e-12  # the truth predicts its own reading
        h = 1e-6
        zero = np.zeros(6)
        assert (z(h, zero) - z(-h, zero)) / (2 * h) == pytest.approx(row.h_theta, abs=1e-7)
        for k in range(6):
            e = np.zeros(6)
            e[k] = h * (1e-2 if k == 5 else 1.0)  # the latency in seconds: a smaller step
            num = (z(0.0, e) - z(0.0, -e)) / (2 * e[k])
            assert num == pytest.approx(row.h_block[k], abs=1e-6), (k, num, row.h_block[k])


def test_reference_bearing_solves_its_equation_and_the_emulator_deviation_is_the_basis():
    coefs = (0.03, -0.04, 0.01, 0.02)
    for o in (-3.0, 0.4, 2.9):
        psi0 = dv.reference_bearing(coefs, o)
        assert psi0 + dv.deviation(coefs, psi0) == pytest.approx(o, abs=1e-14)
    # the emulated module's heading-dependent error, read as h(psi) along the compass's bearings psi = b + offset
    emu = Cmps03Emulator(0.0, deviation_amp_deg=2.5, deviation_phase_deg=40.0, deviation2_amp_deg=0.7,
                         deviation2_phase_deg=-100.0, offset_deg=1.8)
    b_, c_, d_, e_ = dv.from_emulator(2.5, 40.0, 0.7, -100.0, offset_deg=1.8)
    for bearing in np.linspace(0.0, 350.0, 36):
        psi = math.radians(bearing + 1.8)
        h = math.degrees(dv.deviation((b_, c_, d_, e_), psi))
        assert h == pytest.approx(emu.deviation_deg(bearing), abs=1e-9)


def test_ogc_noise_variance_is_the_second_moment_of_the_relative_deviation():
    """deviation.noise_variance = E[(a + h(psi0) - h(psi))^2] for zero-mean independent coefficients."""
    rng = np.random.default_rng(8)
    m2 = (1e-5, 4e-4, 4e-4, 1e-4, 1e-4)
    draws = rng.normal(0.0, 1.0, (200_000, 5)) * np.sqrt(m2)
    psi0 = 0.7
    assert dv.noise_variance(m2, psi0, psi0) == pytest.approx(m2[0])  # at the capture: the offset's error only
    for psi in (0.7 + math.pi / 2, 0.7 + math.pi, -1.0):
        phi, phi0 = np.array(dv.basis(psi)), np.array(dv.basis(psi0))
        err = draws[:, 0] + draws[:, 1:] @ (phi0 - phi)
        assert dv.noise_variance(m2, psi, psi0) == pytest.approx(float(np.mean(err ** 2)), rel=0.02)
        # configured offset: no reference, the absolute deviation
        err_abs = draws[:, 0] - draws[:, 1:] @ phi
        assert dv.noise_variance(m2, psi, psi0, captured=False) == pytest.approx(float(np.mean(err_abs ** 2)),
                                                                                 rel=0.02)


# -- the block layout --------------------------------------------------------------------------
def test_layout_puts_blocks_after_the_nine_and_refuses_clashes():
    a = StateBlock("a", ("a1", "a2"), (0.0, 0.0), (1.0, 1.0), (0.0, 0.0))
    b = StateBlock("b", ("b1",), (0.5,), (2.0,), (1e-6,))
    lay = StateLayout.of([a, b])
    assert lay.n_states == 12 and lay.columns("a") == slice(9, 11) and lay.columns("b") == slice(11, 12)
    assert lay.state_names() == ("a1", "a2", "b1") and lay.random_walk_rows() == (3, 4, 5, 7, 8, 9, 10, 11)
    with pytest.raises(ValueError):
        StateLayout.of([a, a])
    with pytest.raises(ValueError):
        StateLayout.of([a, StateBlock("c", ("a1",), (0.0,), (1.0,), (0.0,))])
    with pytest.raises(ValueError):
        StateBlock("bad", ("x",), (0.0,), (0.0,), (0.0,))  # a zero prior variance would freeze it
    with pytest.raises(ValueError):
        StateBlock("bad", ("x",), (0.0,), (1.0,), (0.0,), Coupling(((9, 0),), lambda inc: (0.0,)))
    with pytest.raises(KeyError):
        lay.columns("nope")


@pytest.mark.parametrize("use_compiled", [False, True])
def test_propagator_with_a_coupled_block_equals_the_dense_form(use_compiled):
    """A block with an F coupling into the base rows (as an accelerometer bias into the position would be)."""
    noise = NoiseConfig()
    coupling = Coupling(((0, 0), (1, 0)), lambda inc: (0.5 * inc.dt_s ** 2 * math.cos(inc.heading_mid_rad),
                                                        0.5 * inc.dt_s ** 2 * math.sin(inc.heading_mid_rad)))
    block = StateBlock("accel", ("bias_a_m_s2",), (0.0,), (0.01,), (1e-4,), coupling)
    lay = StateLayout.of([block])
    prop = fast.Propagator(noise.parameter_rw_var_per_s(), layout=lay, use_compiled=use_compiled)
    rng = np.random.default_rng(2)
    a = rng.normal(size=(10, 10)) * 0.01
    p = a @ a.T + np.eye(10) * 1e-4
    for step in range(50):
        dt = (0.1, 0.05)[step % 2]
        sr, sl = rng.uniform(-0.05, 0.05, 2)
        inc = Increments(KIND_ODOMETRY, dt, sr, sl, 0.5 * (sr + sl), (sr - sl) / 0.357, rng.normal() * 0.02,
                         rng.uniform(-3, 3), 0.357)
        prop.set_dt(dt)
        out = prop.predict(p, KIND_ODOMETRY, model.transition_entries(inc), model.noise_entries(inc),
                           model.noise_variances(inc, noise), lay.coupling_values(inc))
        f = np.eye(10)
        f[:9, :9] = model.transition_matrix(inc)
        f[0, 9], f[1, 9] = coupling.values(inc)
        q = np.zeros((10, 10))
        q[:9, :9] = model.process_noise(inc, noise)
        q[9, 9] = 1e-4 * dt
        dense = f @ p @ f.T + q
        d = np.sqrt(np.diag(dense))
        assert (np.abs(out - dense) / np.outer(d, d)).max() < 1e-12
        p = out


# -- the filter --------------------------------------------------------------------------------
def test_without_a_compass_ogcd_is_og_and_its_block_keeps_the_prior():
    og = IndirectKalmanFilter(FilterConfig(mode="og"))
    ogcd = IndirectKalmanFilter(FilterConfig(mode="ogcd"))
    elapsed = 0.0
    for t, dt, dl, dr, dpsi, _ in random_inputs(7, 400, compass_outage=None):
        a = og.step(t, dt, dl, dr, dpsi, None)
        b = ogcd.step(t, dt, dl, dr, dpsi, None)
        elapsed += dt
        assert (a.x_m, a.y_m, a.theta_rad) == pytest.approx((b.x_m, b.y_m, b.theta_rad), abs=1e-12)
    d = np.sqrt(np.diag(og.P))
    assert (np.abs(ogcd.P[:9, :9] - og.P) / np.outer(d, d)).max() < 1e-12
    assert np.all(ogcd.P[:9, 9:] == 0.0)  # nothing correlated the block with the rest
    block = ogcd.layout.block("compass")
    expected = np.array(block.prior_var) + np.array(block.rw_var_per_s) * elapsed  # the prior plus its random walks
    assert np.diag(ogcd.P)[9:] == pytest.approx(expected, rel=1e-9)
    assert np.all(ogcd.extra == np.array(ogcd.layout.block("compass").prior_mean))


def test_ogcd_learns_the_deviation_only_once_it_has_turned_through_headings():
    """A synthetic CMPS03 with a 3 deg one-cycle deviation: driving straight the coefficients stay near their
    prior (and nothing breaks); turning on the spot through several turns they converge to the truth."""
    truth = (0.0, math.radians(2.0), math.radians(-2.2), 0.0, 0.0, 0.0)  # a, B, C, D, E, latency
    cfg = FilterConfig(mode="ogcd")
    rng = np.random.default_rng(5)
    offset = math.radians(30.0)
    f = IndirectKalmanFilter(cfg)

    def drive(f: IndirectKalmanFilter, steps: int, rate_rad_s: float, speed_m_s: float, theta: float,
              t: float) -> tuple[float, float]:
        for _ in range(steps):
            dt = 0.1
            t += dt
            dth = rate_rad_s * dt
            half = 0.5 * dth * 0.357
            theta += dth
            theta_c = dv.compass_heading(theta, truth, offset)
            bearing = math.degrees(offset - theta_c) % 360.0
            heading_c = math.remainder(theta_c + rng.normal(0.0, math.radians(1.0)), 2 * math.pi)
            f.step(t, dt, speed_m_s * dt - half, speed_m_s * dt + half, dth, heading_c, compass_bearing_deg=bearing,
                   compass_t_s=t)
        return theta, t

    theta, t = drive(f, 600, 0.0, 0.2, 0.0, 0.0)  # a minute straight ahead
    sig = np.sqrt(np.diag(f.P))[10:14]
    prior = np.sqrt(cfg.compass_deviation_prior_std_rad)
    assert np.all(sig > 0.9 * np.array(cfg.compass_deviation_prior_std_rad)), (np.degrees(sig), prior)
    assert np.all(np.abs(f.extra[1:5]) < 3 * np.array(cfg.compass_deviation_prior_std_rad))
    theta, t = drive(f, 1200, math.radians(15.0), 0.0, theta, t)  # five turns on the spot
    sig = np.sqrt(np.diag(f.P))[10:12]
    err = np.array(f.extra[1:3]) - np.array(truth[1:3])
    assert np.all(sig < 0.25 * np.array(cfg.compass_deviation_prior_std_rad[:2]))
    assert np.all(np.abs(err) < 3.5 * sig), (np.degrees(err), np.degrees(sig))


def test_ogcd_calibration_file_keeps_the_deviation_and_old_files_still_load(tmp_path):
    f = IndirectKalmanFilter(FilterConfig(mode="ogcd"))
    for inputs in random_inputs(3, 300, compass_outage=None):
        f.step(*inputs)
    cal = f.calibration()
    assert cal.deviation is not None and len(cal.deviation) == 4
    path = tmp_path / "cal.json"
    cal.save(path)
    on_disk = json.loads(path.read_text())
    assert on_disk["schema_version"] == 2 and on_disk["compass_dev_b_rad"] == cal.deviation[0]
    loaded = Calibration.load(path)
    assert loaded == cal
    g = IndirectKalmanFilter(FilterConfig(mode="ogcd"), calibration=loaded)
    assert g.extra[1:5] == pytest.approx(cal.deviation)
    assert np.diag(g.P)[10:14] == pytest.approx(cal.deviation_var, rel=1e-9)
    # a version-1 file (the five parameters only) still loads; its deviation prior comes from the config
    v1 = {k: v for k, v in on_disk.items() if not k.startswith("compass_dev_")}
    v1["schema_version"] = 1
    path.write_text(json.dumps(v1))
    old = Calibration.load(path)
    assert old.deviation is None and old.values == cal.values
    h = IndirectKalmanFilter(FilterConfig(mode="ogcd"), calibration=old)
    assert h.extra[1:5] == pytest.approx(FilterConfig().compass_deviation_prior_rad)
    # the deviation keys come all together, and version 1 has none
    for bad in ({**on_disk, "compass_dev_e_rad": "x"}, {k: v for k, v in on_disk.items() if k != "compass_dev_c_rad"},
                {**v1, "compass_dev_b_rad": 0.0}):
        path.write_text(json.dumps(bad))
        with pytest.raises(ConfigError):
            Calibration.load(path)


# -- the emulated campaign ---------------------------------------------------------------------
# runs of 3 laps with the deviation on (the claim's), of 2 laps with it off
N_ON, N_OFF = 12, 6

def _run(spec: RunSpec):
    import logging

    from firmware_bridge.runtime.simulate import simulate_run

    logging.getLogger().setLevel(logging.ERROR)
    return simulate_run(spec)


@pytest.fixture(scope="module")
def campaign() -> dict[str, dict]:
    on = [RunSpec(seed=401 + i, laps=3, modes=("og", "ogc", "ogcd")) for i in range(N_ON)]
    off = [RunSpec(seed=401 + i, laps=2, modes=("ogc", "ogcd"), compass_deviation=False) for i in range(N_OFF)]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        results = list(pool.map(_run, on + off))
    return {"on": summarize(results[:N_ON]), "off": summarize(results[N_ON:])}


@pytest.mark.slow
def test_ogcd_beats_og_and_ogc_on_heading_and_is_consistent(campaign):
    m = campaign["on"]["modes"]
    h = {k: m[k]["heading_rmse_deg"]["median"] for k in ("og", "ogc", "ogcd")}
    # the claim, 30 % below both, is the 50-run benchmark's (benchmarks/compass_deviation.py: 0.30 against ogc's
    # 0.47 deg, 36 %, README); ogc carries the deviation as consider states and comes nearer than it did (0.72), and
    # on these 12 runs ogcd is 28 % below it (0.31 against 0.43, og 1.12): the bound here is 20 %, which fails when
    # ogcd no longer learns what ogc only allows for
    assert h["ogcd"] <= 0.7 * h["og"] and h["ogcd"] <= 0.8 * h["ogc"], h
    assert m["ogcd"]["final_error_m"]["median"] <= m["ogc"]["final_error_m"]["median"]
    lo, hi = chi2_mean_bounds(3, N_ON)
    assert lo <= m["ogcd"]["nees"]["mid_route_mean"] <= hi
    assert lo <= m["ogcd"]["nees"]["mean"] <= hi
    for name in ("dev_a_rad", "dev_b_rad", "dev_c_rad", "compass_lag_s"):  # the observed ones: learnt, honest
        c = m["ogcd"]["calibration"][name]
        assert 0.4 < c["normalized_rms"] < 1.6, (name, c)
    prior_b = FilterConfig().compass_deviation_prior_std_rad[0]
    assert m["ogcd"]["calibration"]["dev_b_rad"]["sigma"] < 0.2 * prior_b


@pytest.mark.slow
def test_with_the_deviation_off_ogcd_does_not_invent_one(campaign):
    m = campaign["off"]["modes"]
    assert m["ogcd"]["final_error_m"]["median"] <= m["ogc"]["final_error_m"]["median"]
    assert m["ogcd"]["heading_rmse_deg"]["median"] <= m["ogc"]["heading_rmse_deg"]["median"]
    for name in ("dev_b_rad", "dev_c_rad"):
        c = m["ogcd"]["calibration"][name]
        assert c["truth"] == 0.0 and c["rmse"] < 2.5 * c["sigma"], (name, c)


def test_a_replay_of_an_ogcd_run_is_identical_to_it(tmp_path):
    """The reading's bearing and read time reach ogcd through the tick inputs, so a replay recomputes them."""
    from firmware_bridge.capture.replay import replay_capture
    from firmware_bridge.config import default_config
    from firmware_bridge.runtime.simulate import simulate_run

    path = tmp_path / "ogcd.pcapng"
    live: list[dict] = []
    simulate_run(RunSpec(seed=7, modes=("ogc", "ogcd"), capture_path=str(path)), on_record=live.append)
    replayed: list[dict] = []
    result = replay_capture(path, default_config(), modes=["ogc", "ogcd"], on_record=replayed.append)
    assert result.identical_to_capture is True and result.ticks_compared > 500
    assert replayed == live
    mine = [r for r in live if r["mode"] == "ogcd"]
    assert sum(r["updates"]["B"] == "applied" for r in mine) > 500
    assert set(mine[-1]["calib"]) >= {"dev_a_rad", "dev_b_rad", "dev_e_rad", "compass_lag_s"}


@pytest.mark.parametrize("key, value", [("compass_deviation_deg", [1.0, 2.0]),
                                        ("compass_deviation_std_deg", [1.0, 1.0, 0.0, 1.0]),
                                        ("compass_offset_error_std_deg", -1.0),
                                        ("compass_offset_error_std_deg", "captured")])
def test_bad_deviation_prior_keys_are_config_errors_naming_the_key(key, value):
    from firmware_bridge.config import parse_config

    with pytest.raises(ConfigError) as info:
        parse_config({"filter": {key: value}}, "bridge.toml")
    assert info.value.key == f"filter.{key}"


@pytest.mark.parametrize("sections, expected_deg", [
    ({}, 1.0 / math.sqrt(20.0)),  # 2 s of standstill at 10 Hz: the mean of 20 readings of 1 deg
    ({"gyro": {"null_calibration_s": 8.0}}, 1.0 / math.sqrt(80.0)),
    ({"gyro": {"null_calibration_s": 0.0}}, 1.0),  # no standstill: the driver's first reading
    ({"filter": {"noise": {"compass_residual_std_deg": 2.0}}}, 2.0 / math.sqrt(20.0)),
    # readings correlated over 0.4 s (2 tau / period = 8): 20 of them count as 2.5
    ({"filter": {"noise": {"compass_residual_correlation_time_s": 0.4}}}, 1.0 / math.sqrt(2.5)),
    ({"filter": {"compass_offset_error_std_deg": 0.7}}, 0.7),  # a number is taken as given
    ({"compass": {"heading_offset_deg": 12.0}}, 0.3),  # a configured offset: its accuracy, not the standstill's
])
def test_the_captured_offsets_error_is_the_standstill_means_noise(sections, expected_deg):
    """``compass_offset_error_std_deg = "auto"``: the prior of ``a`` is what the start-up's averaging leaves."""
    from firmware_bridge.config import parse_config
    from firmware_bridge.runtime.assembly import filter_config_from

    base = {"filter": {"compass_offset_error_std_deg": "auto"}}
    for name, section in sections.items():
        base[name] = {**base.get(name, {}), **section}
    cfg = parse_config(base, "bridge.toml")
    for mode in ("ogc", "ogcd"):
        assert math.degrees(filter_config_from(cfg, mode).compass_offset_error_std_rad) == pytest.approx(expected_deg)
