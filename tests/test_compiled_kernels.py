"""The compiled kernels (estimation/compiled.py, numba) against the numpy path and the dense forms.

Both paths of ``Propagator.predict`` must equal the dense ``F P F^T + Q`` built
from model.py's matrices, and each other, to rounding; the compiled scalar
update does the numpy path's element-wise operations in the same order, so it
must give the same floats. Skipped where numba is not installed (the numpy path
then serves, and tests/test_fast_propagator.py covers it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.estimation import compiled, fast, model
from firmware_bridge.estimation.nav import KIND_GYRO_HEADING, KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, Increments
from firmware_bridge.estimation.noise import NoiseConfig

pytestmark = pytest.mark.skipif(not compiled.AVAILABLE, reason="numba not importable: the numpy path serves")


def _spd(rng: np.random.Generator, n: int = 9) -> np.ndarray:
    a = rng.normal(size=(n, n)) * 0.01
    return a @ a.T + np.eye(n) * 1e-4


def _inc(kind: int, dt_s: float, rng: np.random.Generator) -> Increments:
    sr, sl = rng.uniform(-0.05, 0.05, size=2)
    b = 0.357 + rng.normal() * 1e-3
    return Increments(kind, dt_s, sr, sl, 0.5 * (sr + sl), (sr - sl) / b, rng.normal() * 0.02,
                      rng.uniform(-3.0, 3.0), b)


@pytest.mark.parametrize("kind", [KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, KIND_GYRO_HEADING])
def test_compiled_predict_equals_numpy_path_and_dense_form_over_a_run(kind):
    rng = np.random.default_rng(11 + kind)
    noise = NoiseConfig()
    jit = fast.Propagator(noise.parameter_rw_var_per_s(), use_compiled=True)
    ref_prop = fast.Propagator(noise.parameter_rw_var_per_s(), use_compiled=False)
    assert jit.compiled and not ref_prop.compiled
    p_jit = p_np = _spd(rng)
    for step in range(200):
        dt_s = (0.1, 0.25, 0.01)[step % 3]
        inc = _inc(kind, dt_s, rng)
        args = (kind, model.transition_entries(inc), model.noise_entries(inc), model.noise_variances(inc, noise))
        jit.set_dt(dt_s)
        ref_prop.set_dt(dt_s)
        dense_f = model.transition_matrix(inc)
        dense = dense_f @ p_jit @ dense_f.T + model.process_noise(inc, noise)
        p_jit_next = jit.predict(p_jit, *args)
        p_np = ref_prop.predict(p_np, *args)
        scale = max(1.0, float(np.abs(dense).max()))
        np.testing.assert_allclose(p_jit_next, dense, rtol=0, atol=1e-12 * scale)
        assert np.array_equal(p_jit_next, p_jit_next.T)  # exactly symmetric, as the numpy path
        p_jit = p_jit_next
    # 200 steps of two summation orders stay together (no drift between the paths)
    np.testing.assert_allclose(p_jit, p_np, rtol=0, atol=1e-12 * max(1.0, float(np.abs(p_np).max())))


def test_compiled_scalar_update_gives_the_numpy_paths_floats_and_the_joseph_form():
    rng = np.random.default_rng(5)
    for _ in range(100):
        p = _spd(rng)
        h = np.zeros(9)
        h[rng.choice(9, size=3, replace=False)] = rng.normal(size=3)
        r = float(rng.uniform(1e-6, 1e-3))
        u = p @ h
        s = float(h @ u) + r
        y = float(rng.normal() * 0.01)
        p_jit, dx_jit = compiled.scalar_update_kernel(p, u, s, y)
        p_np, dx_np = fast.scalar_update_numpy(p, u, s, y)
        assert np.array_equal(p_jit, p_np) and np.array_equal(dx_jit, dx_np)
        k = u / s
        i_kh = np.eye(9) - np.outer(k, h)
        joseph = i_kh @ p @ i_kh.T + r * np.outer(k, k)
        np.testing.assert_allclose(p_jit, joseph, rtol=0, atol=1e-12 * max(1.0, float(np.abs(p).max())))
        np.testing.assert_allclose(dx_jit, k * y, rtol=1e-15, atol=0)


def test_compiled_predict_carries_a_nan_in_p_to_the_output():
    """An unusable covariance must stay visibly unusable (result() checks finiteness)."""
    rng = np.random.default_rng(2)
    noise = NoiseConfig()
    prop = fast.Propagator(noise.parameter_rw_var_per_s(), use_compiled=True)
    inc = _inc(KIND_ODOMETRY, 0.1, rng)
    prop.set_dt(0.1)
    p = _spd(rng)
    p[4, 4] = math.nan
    out = prop.predict(p, KIND_ODOMETRY, model.transition_entries(inc), model.noise_entries(inc),
                       model.noise_variances(inc, noise))
    assert not np.isfinite(out).all()


def test_compiled_update_a_vector_equals_p_h_plus_c_and_h_p_h():
    rng = np.random.default_rng(9)
    for _ in range(50):
        p = _spd(rng)
        h5 = rng.normal(size=5)
        c4 = rng.normal(size=4) * 1e-4
        u, hph = compiled.update_a_vector_kernel(p, *h5, *c4)
        h = np.zeros(9)
        h[[3, 4, 5, 7, 8]] = h5
        c = np.zeros(9)
        c[[0, 1, 2, 6]] = c4
        np.testing.assert_allclose(u, p @ h + c, rtol=0, atol=1e-15)
        assert hph == pytest.approx(float(h @ p @ h), rel=1e-13)


def test_filter_runs_equal_with_and_without_the_kernels(monkeypatch):
    """A whole ogc run (predict, update A with its correlation term, update B, gates, feedback)
    through the compiled kernels and through the numpy path agree to rounding."""
    from firmware_bridge.estimation.ikf import FilterConfig, IndirectKalmanFilter

    rng = np.random.default_rng(4)
    steps = []
    heading = 0.0
    for k in range(600):
        dl, dr = rng.uniform(0.0, 0.04, size=2)
        dth = (dr - dl) / 0.357
        heading += dth
        dpsi = dth + rng.normal() * 1e-4 + (0.2 if k == 300 else 0.0)  # one bump: update A rejected
        steps.append((0.1 * (k + 1), 0.1, dl, dr, dpsi, heading + rng.normal() * 0.02))
    runs = []
    for use in (True, False):
        monkeypatch.setattr(compiled, "AVAILABLE", use)
        f = IndirectKalmanFilter(FilterConfig(mode="ogc"))
        outcomes = [f.step(*s).updates["A"] for s in steps]
        runs.append((f.P.copy(), f.nav, outcomes))
    (p_jit, nav_jit, out_jit), (p_np, nav_np, out_np) = runs
    assert out_jit == out_np and "rejected" in out_jit
    np.testing.assert_allclose(p_jit, p_np, rtol=0, atol=1e-12 * float(np.abs(p_np).max()))
    for name in ("x_m", "y_m", "theta_rad", "eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s"):
        assert getattr(nav_jit, name) == pytest.approx(getattr(nav_np, name), rel=1e-9, abs=1e-12)
