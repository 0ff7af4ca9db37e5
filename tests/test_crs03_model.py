"""CRS03 model: conversion vectors from protocols/devices.md 3 and adc-and-gyro.md 2.3, saturation, null calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_bridge.devices.crs03 import (
    ADC10_5V,
    ADC12_5V,
    ADS1115_4V096,
    ADS1115_6V144,
    AdcSpec,
    Crs03Model,
)


@pytest.mark.parametrize(("volts", "rate_deg_s"), [(0.5, -100.0), (2.5, 0.0), (4.5, 100.0), (3.0, 25.0)])
def test_documented_voltage_to_rate(volts, rate_deg_s):
    # devices.md 3 [RYO]: rate = (Vout - 2.5) / 0.020
    model = Crs03Model(ADS1115_6V144)
    assert model.volts_to_rate_deg_s(volts) == pytest.approx(rate_deg_s, abs=1e-9)


def test_ads1115_6v144_codes_for_null_and_range():
    # adc-and-gyro.md 2.3: 187.5 uV/count, null near 13333, +/-100 deg/s -> codes 2667..24000
    assert ADS1115_6V144.lsb_v() == pytest.approx(187.5e-6)
    assert ADS1115_6V144.volts_to_counts(2.5) == 13333
    assert ADS1115_6V144.volts_to_counts(0.5) == 2667
    assert ADS1115_6V144.volts_to_counts(4.5) == 24000
    model = Crs03Model(ADS1115_6V144)
    assert model.deg_s_per_count == pytest.approx(187.5e-6 / 0.020)  # 0.0094 deg/s per count
    assert model.convert(13333).rate_deg_s == pytest.approx((13333 * 187.5e-6 - 2.5) / 0.020)
    assert not model.convert(13333).saturated
    # one code inside the range end is still "at" the end: flagged
    assert model.convert(2667).saturated and model.convert(24000).saturated
    assert not model.convert(23000).saturated
    r = model.convert(24000)
    assert r.rate_rad_s == pytest.approx(math.radians(100.0))


def test_ads1115_4v096_clips_at_documented_rate():
    # adc-and-gyro.md 2.3: +/-4.096 V clips above (4.096 - 2.5)/0.020 = +79.8 deg/s
    model = Crs03Model(ADS1115_4V096)
    code = ADS1115_4V096.volts_to_counts(2.5 + 0.020 * 90.0)
    assert code == 32767
    reading = model.convert(code)
    assert reading.saturated
    assert reading.rate_deg_s == pytest.approx((4.096 * 32767 / 32768 - 2.5) / 0.020)
    assert ADS1115_4V096.volts_to_counts(2.5) == 20000  # adc-and-gyro.md 1.8 worked example, 0x4E20


def test_10bit_and_12bit_resolution():
    # devices.md 3: 10-bit at 5 V ~4.89 mV = 0.244 deg/s per count (V = counts/1023*5); 12-bit ~1.22 mV, 0.061 deg/s
    assert ADC10_5V.lsb_v() == pytest.approx(5.0 / 1023)
    assert ADC10_5V.lsb_v() * 1e3 == pytest.approx(4.89, abs=0.005)
    m10 = Crs03Model(ADC10_5V)
    assert m10.deg_s_per_count == pytest.approx(0.244, abs=0.001)
    assert m10.null_counts == pytest.approx(511.5)
    assert Crs03Model(ADC12_5V).deg_s_per_count == pytest.approx(0.061, abs=0.0005)
    assert m10.convert(1023).saturated and m10.convert(0).saturated
    assert m10.convert(512).rate_deg_s == pytest.approx((512 * 5 / 1023 - 2.5) / 0.020)


def test_sign_convention_is_configurable():
    up = Crs03Model(ADC10_5V)
    down = Crs03Model(ADC10_5V, sign=-1)
    assert up.convert(700).rate_rad_s > 0  # voltage above null = CCW for sign +1
    assert down.convert(700).rate_rad_s == pytest.approx(-up.convert(700).rate_rad_s)
    with pytest.raises(ValueError):
        Crs03Model(ADC10_5V, sign=2)


def test_ratiometric_adc_cancels_supply_but_absolute_adc_does_not():
    # The gyro at 4.8 V: null 2.4 V, scale 19.2 mV/(deg/s). A 10 deg/s turn gives 2.592 V.
    volts = 2.4 + 0.0192 * 10.0
    ratio = Crs03Model(ADC10_5V, supply_v=4.8)
    counts = ADC10_5V.volts_to_counts(volts, reference_v=4.8)
    assert counts == round(volts / (4.8 / 1023))
    assert ratio.convert(counts).rate_deg_s == pytest.approx(10.0, abs=ratio.deg_s_per_count)
    # The same counts read by a model that believes 5 V also read 10 deg/s: counts are a fraction of Vdd.
    assert Crs03Model(ADC10_5V).convert(counts).rate_deg_s == pytest.approx(10.0, abs=0.3)
    # An absolute-reference ADC needs the true supply: assuming 5 V misreads the null by (2.5-2.4)/0.02 = 5 deg/s
    code = ADS1115_6V144.volts_to_counts(2.4)
    assert Crs03Model(ADS1115_6V144).convert(code).rate_deg_s == pytest.approx(-5.0, abs=0.02)
    assert Crs03Model(ADS1115_6V144, supply_v=4.8).convert(code).rate_deg_s == pytest.approx(0.0, abs=0.02)


def test_adc_spec_rounds_to_nearest_and_clips():
    spec = AdcSpec(12, False, 5.0)
    lsb = 5.0 / 4095
    assert spec.volts_to_counts(10.4 * lsb) == 10
    assert spec.volts_to_counts(10.6 * lsb) == 11
    assert spec.volts_to_counts(-1.0) == 0
    assert spec.volts_to_counts(9.0) == 4095
    with pytest.raises(ValueError):
        AdcSpec(1, False, 5.0)
    with pytest.raises(ValueError):
        spec.volts_to_counts(float("nan"))


def _standstill_counts(null_v, std_deg_s, n, seed, spec=ADS1115_6V144):
    rng = np.random.default_rng(seed)
    volts = null_v + 0.020 * std_deg_s * rng.standard_normal(n)
    return [spec.volts_to_counts(v) for v in volts]


def test_null_calibration_at_standstill_learns_the_offset():
    model = Crs03Model(ADS1115_6V144)
    true_null_v = 2.5 + 0.020 * 0.7  # a 0.7 deg/s null offset
    result = model.calibrate_null(_standstill_counts(true_null_v, 0.2, 400, seed=1))
    assert result.accepted, result.reason
    assert result.offset_deg_s == pytest.approx(0.7, abs=0.05)
    assert model.null_v == pytest.approx(true_null_v, abs=0.020 * 0.05)
    assert result.std_deg_s == pytest.approx(0.2, rel=0.15)
    # after calibration a sample at the true null reads ~0
    assert model.convert(ADS1115_6V144.volts_to_counts(true_null_v)).rate_deg_s == pytest.approx(0.0, abs=0.05)


def test_null_calibration_rejects_motion_turning_too_few_and_clipped():
    model = Crs03Model(ADS1115_6V144)
    moving = model.calibrate_null(_standstill_counts(2.5, 5.0, 400, seed=2))
    assert not moving.accepted and "standstill" in moving.reason
    turning = model.calibrate_null(_standstill_counts(2.5 + 0.020 * 20.0, 0.2, 400, seed=3))
    assert not turning.accepted and "turning" in turning.reason
    few = model.calibrate_null([13333] * 5)
    assert not few.accepted and few.n_samples == 5
    clipped = model.calibrate_null([32767] * 50)
    assert not clipped.accepted
    assert model.null_v == 2.5  # nothing was applied


def _low_passed_counts(null_v, std_deg_s, n, rho, rng, spec=ADS1115_6V144):
    """Samples of a first-order low-passed white noise (AR(1), lag-1 correlation ``rho``)."""
    x = np.empty(n)
    x[0] = rng.standard_normal()
    innovation = math.sqrt(1.0 - rho * rho)
    for i in range(1, n):
        x[i] = rho * x[i - 1] + innovation * rng.standard_normal()
    return [spec.volts_to_counts(null_v + 0.020 * std_deg_s * v) for v in x]


@pytest.mark.parametrize("rho", [0.0, 0.53, 0.8])
def test_null_standard_error_covers_the_error_of_correlated_samples(rho):
    """The CRS03's 10 Hz low-pass makes 100 Hz samples correlated (rho ~ 0.53): the mean's error
    is then larger than std/sqrt(N), and the stated standard error must say so (normalized RMS ~ 1)."""
    rng = np.random.default_rng(17)
    model = Crs03Model(ADS1115_6V144)
    z, naive = [], []
    for _ in range(300):
        result = model.calibrate_null(_low_passed_counts(2.5, 0.2, 200, rho, rng), apply=False)
        assert result.accepted, result.reason
        err = result.offset_deg_s  # the true null is the datasheet's 2.5 V
        z.append(err / result.stderr_deg_s)
        naive.append(err / (result.std_deg_s / math.sqrt(result.n_samples)))
    nrms = math.sqrt(float(np.mean(np.square(z))))
    assert 0.85 < nrms < 1.15, nrms
    if rho > 0.5:  # std/sqrt(N) would have claimed a much smaller error than there was
        assert math.sqrt(float(np.mean(np.square(naive)))) > 1.6
