"""Lazily stepped CRS03 (no clock event per internal step) against the stepped model.

The lazy model computes the same steps on the same grid with the same draws
when its output is asked for, so for one seed and the same true-rate profile it
must emit the same voltages as the stepped model; its response and noise
figures are checked again from the datasheet-style formulas, and a rig built
with it must read the same ADC codes as a rig with the stepped gyro.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulators.crs03 import Crs03Emulator
from emulators.rig import EmulatedRig, RigOptions
from emulators.world import NonSystematicErrors, World, WorldParams
from firmware_bridge.runtime.clock import SimClock


def _profile(t_s: float) -> float:
    """A true yaw rate (rad/s): still, a step, a ramp, a sine, a reversal."""
    if t_s < 0.1:
        return 0.0
    if t_s < 0.4:
        return math.radians(30.0)
    if t_s < 0.7:
        return math.radians(30.0 - 100.0 * (t_s - 0.4))
    if t_s < 1.2:
        return math.radians(20.0 * math.sin(2 * math.pi * 3.0 * t_s))
    return math.radians(-45.0)


def _pair(seed: int = 5, **kwargs):
    clock = SimClock()
    stepped = Crs03Emulator(lambda: _profile(clock.now()), clock, seed=seed, internal_rate_hz=200.0, **kwargs)
    lazy = Crs03Emulator(lambda: _profile(clock.now()), clock, seed=seed, internal_rate_hz=200.0, lazy=True,
                         rate_at=_profile, **kwargs)
    return clock, stepped, lazy


@pytest.mark.parametrize("read_period_s", [0.0037, 0.005, 0.01, 0.1])
def test_lazy_emits_the_stepped_voltages_for_the_same_draws(read_period_s):
    clock, stepped, lazy = _pair(bias_rad_s=0.003, scale_error=0.004, bias_drift_rad_s_per_s=1e-3)
    pairs = []
    handle = clock.call_every(read_period_s, lambda: pairs.append((stepped.voltage(), lazy.voltage())))
    clock.advance(1.5)
    handle.cancel()
    a = np.array(pairs)
    assert len(a) >= 14
    assert np.max(np.abs(a[:, 0] - a[:, 1])) < 1e-12
    assert np.std(a[:, 0]) > 0.05  # the profile and the noise really move the output
    assert lazy.voltage() == pytest.approx(stepped.voltage(), abs=1e-12)  # both at 1.5 s now
    assert lazy.drift_rad_s == pytest.approx(stepped.drift_rad_s, abs=1e-15)


def test_lazy_answers_for_the_recent_past_after_a_later_read():
    # the ADC asks for its conversion instants after someone else read at "now"
    clock, stepped, lazy = _pair()
    seen = []
    handle = clock.call_every(0.004, lambda: seen.append((clock.now(), stepped.voltage())))
    clock.advance(0.8)
    handle.cancel()
    lazy.voltage()  # computes every step up to 0.8 s
    back = [(t, v) for t, v in seen if t > 0.8 - 0.25]  # 64 steps of 5 ms are kept
    assert len(back) > 50
    for t, v in back:
        assert lazy.voltage_at(t) == pytest.approx(v, abs=1e-12)


def test_lazy_model_schedules_no_clock_event():
    clock = SimClock()
    Crs03Emulator(lambda: 0.0, clock, lazy=True, rate_at=lambda t: 0.0, internal_rate_hz=200.0)
    assert clock.next_event_s() is None
    with pytest.raises(ValueError, match="rate_at"):
        Crs03Emulator(lambda: 0.0, clock, lazy=True)


def test_lazy_response_and_noise_figures():
    # 63 % of a step after one time constant (first-order, f_c = 10 Hz), noise std = N sqrt(pi/2 f_c)
    clock = SimClock()
    step_deg_s = 50.0
    emu = Crs03Emulator(lambda: 0.0, clock, noise_density_deg_s_rthz=0.0, lazy=True, internal_rate_hz=200.0,
                        rate_at=lambda t: math.radians(step_deg_s) if t >= 0.1 else 0.0)
    tau = 1 / (2 * math.pi * 10.0)
    clock.advance(0.1 + tau)
    rate = (emu.voltage() - 2.5) / 0.020
    assert rate / step_deg_s == pytest.approx(1 - math.exp(-1), abs=0.02)  # the 5 ms hold delays it a little

    clock = SimClock()
    emu = Crs03Emulator(lambda: 0.0, clock, noise_density_deg_s_rthz=0.05, lazy=True, rate_at=lambda t: 0.0,
                        internal_rate_hz=200.0, seed=11)
    out = []
    handle = clock.call_every(0.01, lambda: out.append((emu.voltage() - 2.5) / 0.020))
    clock.advance(30.0)
    handle.cancel()
    assert np.std(out) == pytest.approx(0.05 * math.sqrt(math.pi / 2 * 10.0), rel=0.1)  # 0.198 deg/s
    assert abs(np.mean(out)) < 0.05


def test_a_long_unread_gap_keeps_the_drift_walk_and_the_noise_level():
    # nobody reads for 16 s: the catch-up restarts settled, the drift still wanders by 1e-3 * sqrt(16)
    finals, noise = [], []
    for seed in range(40):
        clock = SimClock()
        emu = Crs03Emulator(lambda: 0.0, clock, noise_density_deg_s_rthz=0.05, bias_drift_rad_s_per_s=1e-3,
                            lazy=True, rate_at=lambda t: 0.0, internal_rate_hz=200.0, seed=seed)
        clock.advance(16.0)
        v = emu.voltage()
        finals.append(emu.drift_rad_s)
        noise.append((v - 2.5) / 0.020 - math.degrees(emu.drift_rad_s))
    assert np.std(finals) == pytest.approx(4e-3, rel=0.35)
    assert np.std(noise) == pytest.approx(0.198, rel=0.35)


def test_world_heading_at_matches_a_world_stepped_to_that_instant():
    def world(clock):
        w = World(WorldParams(nonsystematic=NonSystematicErrors()), clock=clock, heading_history=64)
        w.set_wheel_speeds(0.1, 0.3)
        return w

    clock_a, clock_b = SimClock(), SimClock()
    a, b = world(clock_a), world(clock_b)
    clock_a.advance(0.237)
    a.set_wheel_speeds(0.2, -0.1)  # a speed change between the instants asked for
    clock_a.advance(0.2)
    a.true_heading_rad()
    clock_b.advance(0.237)
    b.set_wheel_speeds(0.2, -0.1)
    for t in (0.25, 0.31, 0.4):
        clock_b.advance(t - clock_b.now())
        assert a.heading_at(t) == pytest.approx(b.true_heading_rad(), abs=1e-12)
    # before the speed change: (0.3 - 0.1) / wheelbase rad/s from 0
    assert a.heading_at(0.1) == pytest.approx(0.2 / 0.357 * 0.1, abs=1e-12)


def _adc_codes(gyro_lazy: bool) -> list[int]:
    clock = SimClock()
    rig = EmulatedRig(clock, RigOptions(seed=3, errors="none", nonsystematic=False, can_enabled=False,
                                        gyropac_enabled=False, gyro_lazy=gyro_lazy, control_period_s=0.02))
    adc = rig.adc
    adc.write(bytes([1, 0x40, 0xA3]))  # config 0x40A3: AIN0-GND, +/-6.144 V, continuous, 250 SPS, comparator off
    adc.write(bytes([0]))  # pointer to the conversion register
    codes: list[int] = []
    motor = rig.pioneer.controller
    motor.enabled = True
    turns = iter([(50.0, 30.0), (0.0, -40.0), (100.0, 10.0), (0.0, 0.0)])  # (mm/s, deg/s) commands

    def turn() -> None:
        command = next(turns, None)
        if command is not None:
            motor.set_vel(command[0])
            motor.set_rvel(command[1])

    h1 = clock.call_every(0.4, turn)
    h2 = clock.call_every(0.01, lambda: codes.append(int.from_bytes(rig.i2c.transfer(0x48, [(True, 2)])[0],
                                                                    "big", signed=True)))
    clock.advance(2.0)
    h1.cancel()
    h2.cancel()
    rig.close()
    return codes


def test_a_rig_with_the_lazy_gyro_reads_the_stepped_rigs_adc_codes():
    stepped, lazy = np.array(_adc_codes(False)), np.array(_adc_codes(True))
    assert len(stepped) == len(lazy) == 200
    assert np.ptp(stepped) > 1000  # the turns show: ~30 deg/s is ~3000 codes at 9.4 mdeg/s per code
    assert np.max(np.abs(stepped - lazy)) <= 1  # float rounding at a code boundary at most
    assert np.mean(stepped == lazy) > 0.98
