"""CRS03 emulator: determinism, bias/scale, 10 Hz first-order response, noise density, drift, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulators.crs03 import Crs03Emulator
from firmware_bridge.devices.crs03 import ADS1115_6V144, Crs03Model
from firmware_bridge.runtime.clock import SimClock

DEG = math.pi / 180


def _record(emu, clock, duration_s, period_s=0.01):
    out = []
    handle = clock.call_every(period_s, lambda: out.append(emu.voltage()))
    clock.advance(duration_s)
    handle.cancel()
    return np.array(out)


def _volts_to_deg_s(v, supply_v=5.0):
    return (v - supply_v / 2) / (0.020 * supply_v / 5.0)


def test_same_seed_same_signal_other_seed_differs():
    runs = []
    for seed in (7, 7, 8):
        clock = SimClock()
        emu = Crs03Emulator(lambda: 0.3, clock, seed=seed, bias_drift_rad_s_per_s=1e-3)
        runs.append(_record(emu, clock, 1.0))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


def test_bias_and_scale_error_without_noise():
    clock = SimClock()
    rate = math.radians(50.0)
    emu = Crs03Emulator(lambda: rate, clock, scale_error=0.01, bias_rad_s=math.radians(0.5),
                        noise_density_deg_s_rthz=0.0)
    clock.advance(0.5)
    # V = 2.5 + 0.020 * (50 * 1.01 + 0.5)
    assert emu.voltage() == pytest.approx(2.5 + 0.020 * (50.0 * 1.01 + 0.5), abs=1e-9)


def test_step_response_reaches_63_percent_after_one_time_constant():
    clock = SimClock()
    step_deg_s = 50.0
    emu = Crs03Emulator(lambda: math.radians(step_deg_s) if clock.now() >= 0.1 else 0.0, clock,
                        noise_density_deg_s_rthz=0.0, bandwidth_hz=10.0)
    clock.advance(0.1)
    assert emu.voltage() == pytest.approx(2.5, abs=1e-9)
    tau = 1 / (2 * math.pi * 10.0)
    clock.advance(tau)
    fraction = _volts_to_deg_s(emu.voltage()) / step_deg_s
    assert fraction == pytest.approx(1 - math.exp(-1), abs=0.005)  # 0.632
    clock.advance(2 * tau)
    assert _volts_to_deg_s(emu.voltage()) / step_deg_s == pytest.approx(1 - math.exp(-3), abs=0.005)


def test_step_response_is_the_same_seen_between_internal_steps():
    # voltage() between internal steps propagates the filter exactly: a 100 Hz and a 1 kHz emulator agree
    values = []
    for rate_hz in (100.0, 1000.0):
        clock = SimClock()
        emu = Crs03Emulator(lambda c=clock: math.radians(40.0) if c.now() >= 0.05 else 0.0, clock,
                            noise_density_deg_s_rthz=0.0, internal_rate_hz=rate_hz)
        clock.advance(0.05 + 0.0237)
        values.append(emu.voltage())
    assert values[0] == pytest.approx(values[1], abs=1e-9)


def test_noise_level_matches_density():
    clock = SimClock()
    density = 0.05  # (deg/s)/sqrt(Hz)
    emu = Crs03Emulator(lambda: 0.0, clock, noise_density_deg_s_rthz=density, seed=3)
    rates = _volts_to_deg_s(_record(emu, clock, 20.0))
    expected = density * math.sqrt(math.pi / 2 * 10.0)  # first-order low-pass noise bandwidth
    assert expected == pytest.approx(0.198, abs=0.001)
    assert np.std(rates) == pytest.approx(expected, rel=0.1)
    assert abs(np.mean(rates)) < 0.05


def test_bias_drift_spread_grows_as_sqrt_time_and_ignores_internal_rate():
    spreads = []
    for rate_hz in (100.0, 400.0):
        finals = []
        for seed in range(40):
            clock = SimClock()
            emu = Crs03Emulator(lambda: 0.0, clock, noise_density_deg_s_rthz=0.0, bias_drift_rad_s_per_s=1e-3,
                                internal_rate_hz=rate_hz, seed=seed)
            clock.advance(16.0)
            finals.append(emu.drift_rad_s)
        spreads.append(np.std(finals))
    # expected 1e-3 * sqrt(16) = 4e-3 rad/s; 40 runs estimate a std to about +/-11 %
    for spread in spreads:
        assert spread == pytest.approx(4e-3, rel=0.35)


def test_saturation_and_rails():
    clock = SimClock()
    rate = {"v": math.radians(150.0)}
    emu = Crs03Emulator(lambda: rate["v"], clock, noise_density_deg_s_rthz=0.0)
    clock.advance(0.5)
    assert emu.voltage() == pytest.approx(4.5)
    model = Crs03Model(ADS1115_6V144)
    assert model.convert(ADS1115_6V144.volts_to_counts(emu.voltage())).saturated
    rate["v"] = -rate["v"]
    clock.advance(0.5)
    assert emu.voltage() == pytest.approx(0.5)


def test_fault_switches():
    clock = SimClock()
    rate = {"v": math.radians(20.0)}
    emu = Crs03Emulator(lambda: rate["v"], clock, noise_density_deg_s_rthz=0.0)
    clock.advance(0.5)
    live = emu.voltage()
    assert live == pytest.approx(2.5 + 0.020 * 20.0, abs=1e-6)
    emu.stuck = True
    rate["v"] = math.radians(-30.0)
    clock.advance(0.5)
    assert emu.voltage() == live
    emu.stuck = False
    assert emu.voltage() == pytest.approx(2.5 - 0.020 * 30.0, abs=1e-6)
    emu.saturated = True
    assert emu.voltage() == pytest.approx(4.5)
    emu.saturated = False
    emu.missing = True
    assert emu.voltage() == 0.0
    assert Crs03Model(ADS1115_6V144).convert(ADS1115_6V144.volts_to_counts(0.0)).saturated


def test_mounting_sign_and_ratiometric_supply():
    clock = SimClock()
    emu = Crs03Emulator(lambda: math.radians(10.0), clock, noise_density_deg_s_rthz=0.0, mounting_sign=-1,
                        supply_v=4.8)
    clock.advance(0.5)
    # null 2.4 V, scale 0.020 * 4.8 / 5 = 19.2 mV/(deg/s), inverted mounting
    assert emu.voltage() == pytest.approx(2.4 - 0.0192 * 10.0, abs=1e-9)
    with pytest.raises(ValueError):
        Crs03Emulator(lambda: 0.0, clock, internal_rate_hz=15.0)
