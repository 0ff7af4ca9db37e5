"""estimation/fast.py against the dense textbook forms built from model.py's matrices.

``Propagator.predict`` = F P F^T + Q (dense F from ``transition_matrix``, dense Q
from ``process_noise``) for every kind, across changes of the step length and
back (the parameter noise is recomputed only when dt changes); ``scalar_update``
= the Joseph form ``(I - K h) P (I - K h)^T + K R K^T``.
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware_bridge.estimation import model
from firmware_bridge.estimation.fast import Propagator, scalar_update
from firmware_bridge.estimation.nav import KIND_GYRO_HEADING, KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, Increments
from firmware_bridge.estimation.noise import NoiseConfig


def _spd(rng: np.random.Generator, n: int = 9) -> np.ndarray:
    a = rng.normal(size=(n, n)) * 0.01
    return a @ a.T + np.eye(n) * 1e-4


def _inc(kind: int, dt_s: float, rng: np.random.Generator) -> Increments:
    sr, sl = rng.uniform(0.0, 0.05, size=2)
    b = 0.357 + rng.normal() * 1e-3
    return Increments(kind, dt_s, sr, sl, 0.5 * (sr + sl), (sr - sl) / b, rng.normal() * 0.02,
                      rng.uniform(-3.0, 3.0), b)


@pytest.mark.parametrize("kind", [KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, KIND_GYRO_HEADING])
def test_predict_equals_dense_f_p_ft_plus_q_across_step_lengths(kind):
    rng = np.random.default_rng(7 + kind)
    noise = NoiseConfig()
    prop = Propagator(noise.parameter_rw_var_per_s())
    p = _spd(rng)
    for dt_s in (0.1, 0.1, 0.25, 0.1, 0.1000000001, 3.0):  # repeated, changed and returned-to lengths
        inc = _inc(kind, dt_s, rng)
        prop.set_dt(dt_s)
        fast = prop.predict(p, kind, model.transition_entries(inc), model.noise_entries(inc),
                            model.noise_variances(inc, noise))
        f = model.transition_matrix(inc)
        ref = f @ p @ f.T + model.process_noise(inc, noise)
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))
        assert np.array_equal(fast, fast.T)
        # the parameter random walks of *this* dt are in it: q_i * dt on the parameter diagonal
        for row, rate in zip(model.PARAM_ROWS, noise.parameter_rw_var_per_s()):
            assert fast[row, row] - (f @ p @ f.T)[row, row] == pytest.approx(rate * dt_s, rel=1e-6, abs=1e-18)
        p = fast


def test_predict_before_set_dt_adds_no_parameter_noise():
    rng = np.random.default_rng(3)
    noise = NoiseConfig()
    inc = _inc(KIND_ODOMETRY, 0.1, rng)
    p = _spd(rng)
    out = Propagator(noise.parameter_rw_var_per_s()).predict(
        p, KIND_ODOMETRY, model.transition_entries(inc), model.noise_entries(inc), model.noise_variances(inc, noise))
    f, g = model.transition_matrix(inc), model.noise_matrix(inc)
    ref = f @ p @ f.T + g @ np.diag(model.noise_variances(inc, noise)) @ g.T
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-15)


def test_scalar_update_equals_the_joseph_form_and_leaves_its_input_alone():
    rng = np.random.default_rng(11)
    p = _spd(rng)
    before = p.copy()
    h = np.zeros(9)
    h[[3, 4, 5, 7, 8]] = rng.normal(size=5)
    r = 2e-6
    u = p @ h
    s = float(h @ u) + r
    new_p, dx = scalar_update(p, u, s, 0.003)
    k = (p @ h) / s
    i_kh = np.eye(9) - np.outer(k, h)
    joseph = i_kh @ p @ i_kh.T + r * np.outer(k, k)
    np.testing.assert_allclose(new_p, joseph, rtol=0, atol=1e-12 * np.abs(joseph).max())
    np.testing.assert_allclose(dx, k * 0.003, rtol=1e-15)
    assert np.array_equal(new_p, new_p.T)
    assert np.array_equal(p, before)  # the caller's P is not written


def test_predict_alternating_kinds_on_one_propagator_matches_each_dense_step():
    rng = np.random.default_rng(5)
    noise = NoiseConfig()
    prop = Propagator(noise.parameter_rw_var_per_s())
    p = _spd(rng)
    for kind in (KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, KIND_ODOMETRY, KIND_GYRO_HEADING, KIND_ODOMETRY_NO_GYRO):
        inc = _inc(kind, 0.1, rng)
        prop.set_dt(0.1)
        fast = prop.predict(p, kind, model.transition_entries(inc), model.noise_entries(inc),
                            model.noise_variances(inc, noise))
        f = model.transition_matrix(inc)
        ref = f @ p @ f.T + model.process_noise(inc, noise)
        np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))
        p = fast
