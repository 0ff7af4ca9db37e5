"""GyroIntegrator: known rate profiles integrate to known angles; end interpolation; gaps; pruning."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.devices.gyro_integrator import GyroIntegrator


def _filled(rate, t_end=2.0, period=0.01, t_start=0.0, **kw):
    integ = GyroIntegrator(**kw)
    n = int(round((t_end - t_start) / period))
    for k in range(n + 1):
        t = t_start + k * period
        integ.add(t, rate(t))
    return integ


def test_constant_rate_integrates_exactly_over_an_off_grid_interval():
    integ = _filled(lambda t: 0.5)
    inc = integ.integrate(0.123, 0.789)
    assert inc.dpsi_rad == pytest.approx(0.5 * (0.789 - 0.123), abs=1e-12)
    assert inc.dt_s == pytest.approx(0.666)
    assert inc.n_samples == 66  # samples at 0.13 ... 0.78
    assert inc.complete
    assert inc.gap_s == pytest.approx(0.01, abs=1e-9)


def test_ramp_integrates_exactly_because_interpolation_is_linear():
    integ = _filled(lambda t: 2.0 * t)  # integral of 2t from a to b is b^2 - a^2
    inc = integ.integrate(0.105, 0.555)
    assert inc.dpsi_rad == pytest.approx(0.555**2 - 0.105**2, abs=1e-12)


def test_sinusoid_within_trapezoid_error_bound():
    w = 2 * math.pi * 1.0
    integ = _filled(lambda t: math.sin(w * t), period=0.01)
    a, b = 0.137, 0.652
    exact = (math.cos(w * a) - math.cos(w * b)) / w
    inc = integ.integrate(a, b)
    # trapezoid error <= (b - a) h^2 max|r''| / 12 = 0.515 * 1e-4 * w^2 / 12 = 1.7e-4 (ends add less)
    assert inc.dpsi_rad == pytest.approx(exact, abs=2.5e-4)
    # holding the last sample instead (a one-sample lag) would be off by far more than that
    held = sum(math.sin(w * (0.13 + 0.01 * k)) * 0.01 for k in range(52))
    assert abs(held - exact) > 10 * 2.5e-4


def test_quantised_rate_within_quantisation():
    q = math.radians(0.244)  # one 10-bit count of a CRS03 at 5 V
    true = lambda t: 0.3 + 0.2 * t  # noqa: E731
    integ = _filled(lambda t: round(true(t) / q) * q)
    inc = integ.integrate(0.2, 1.7)
    exact = 0.3 * 1.5 + 0.1 * (1.7**2 - 0.2**2)
    assert abs(inc.dpsi_rad - exact) <= 0.5 * q * 1.5 + 1e-12


def test_ends_are_interpolated_between_neighbours():
    integ = GyroIntegrator()
    integ.add(0.0, 0.0)
    integ.add(0.1, 1.0)
    integ.add(0.2, 1.0)
    # from 0.05 (r=0.5) to 0.1: 0.5*(0.5+1)*0.05 = 0.0375; 0.1..0.15 at 1.0: 0.05
    inc = integ.integrate(0.05, 0.15, discard=False)
    assert inc.dpsi_rad == pytest.approx(0.0875, abs=1e-15)
    assert inc.n_samples == 1 and inc.complete
    # inside one sample gap: integral of t from 0.025 to 0.075 is (0.075^2 - 0.025^2)/2 / 0.1 * 1.0
    inc = integ.integrate(0.025, 0.075, discard=False)
    assert inc.dpsi_rad == pytest.approx((0.075**2 - 0.025**2) / 2 / 0.1, abs=1e-15)
    assert inc.n_samples == 0 and inc.complete and inc.gap_s == pytest.approx(0.05)


def test_gap_inside_the_interval_is_reported_and_can_mark_incomplete():
    integ = GyroIntegrator(max_gap_s=0.05)
    for k in range(51):
        integ.add(0.01 * k, 1.0)
    for k in range(80, 101):
        integ.add(0.01 * k, 1.0)
    inc = integ.integrate(0.4, 0.9, discard=False)
    assert inc.gap_s == pytest.approx(0.3)
    assert not inc.complete  # the gap exceeds max_gap_s
    assert inc.dpsi_rad == pytest.approx(0.5)  # constant rate still integrates exactly across it
    ok = integ.integrate(0.1, 0.3, discard=False)
    assert ok.complete and ok.gap_s == pytest.approx(0.01)


def test_interval_beyond_the_last_sample_is_incomplete_and_held():
    integ = _filled(lambda t: 2.0, t_end=0.5)
    inc = integ.integrate(0.4, 0.6)
    assert not inc.complete
    assert inc.gap_s == pytest.approx(0.1)
    assert inc.dpsi_rad == pytest.approx(0.4)
    before = _filled(lambda t: 1.0, t_start=1.0, t_end=2.0).integrate(0.9, 1.2)
    assert not before.complete and before.gap_s == pytest.approx(0.1)


def test_empty_integrator():
    inc = GyroIntegrator().integrate(1.0, 1.5)
    assert (inc.dpsi_rad, inc.n_samples, inc.complete) == (0.0, 0, False)
    assert inc.gap_s == pytest.approx(0.5)
    with pytest.raises(ValueError):
        GyroIntegrator().integrate(2.0, 1.0)


def test_old_samples_are_discarded_but_the_next_interval_stays_exact():
    integ = _filled(lambda t: 2.0 * t)
    integ.integrate(0.0, 0.505)
    assert len(integ) == 201 - 50  # samples up to 0.49 dropped, 0.50 kept for interpolation
    inc = integ.integrate(0.505, 1.005)
    assert inc.dpsi_rad == pytest.approx(1.005**2 - 0.505**2, abs=1e-12)
    assert inc.complete


def test_bounded_and_refuses_out_of_order():
    integ = GyroIntegrator(max_samples=10)
    for k in range(100):
        integ.add(k * 0.01, 0.0)
    assert len(integ) == 10
    assert not integ.add(0.5, 1.0)
    assert not integ.add(0.99, 1.0)  # equal time is refused too
    assert integ.out_of_order == 2


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=2.0), min_size=1, max_size=8))
def test_adjacent_intervals_add_up_to_the_whole(cuts):
    w = 2 * math.pi * 0.7
    integ = _filled(lambda t: math.cos(w * t) + 0.1, t_end=2.0)
    edges = sorted({0.0, 2.0, *cuts})
    whole = integ.integrate(0.0, 2.0, discard=False).dpsi_rad
    parts = sum(integ.integrate(a, b).dpsi_rad for a, b in zip(edges, edges[1:]))
    assert parts == pytest.approx(whole, abs=1e-12)
