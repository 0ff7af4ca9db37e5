"""ADS1115: config codec against adc-and-gyro.md 1.3/1.8, emulator timing, driver on both bus paths."""

from __future__ import annotations

import errno

import pytest
from fake_i2c_kernel import FakeI2cKernel

from emulators.ads1115 import Ads1115Emulator
from emulators.i2c import BusMessage, EmulatedSMBus
from firmware_bridge.devices.ads1115 import Ads1115
from firmware_bridge.errors import BusError, DeviceNotResponding
from firmware_bridge.protocols import ads1115 as ads
from firmware_bridge.transport import open_i2c

ADDR = 0x48


# -- codec: documented vectors, recomputed from the bit layout ----------------------
def test_reset_config_0x8583_fields():
    cfg = ads.Config.decode(0x8583)
    assert (cfg.os, cfg.mux, cfg.pga, cfg.mode, cfg.dr) == (1, 0b000, 0b010, 1, 0b100)
    assert (cfg.comp_mode, cfg.comp_pol, cfg.comp_lat, cfg.comp_que) == (0, 0, 0, 0b11)
    assert cfg.full_scale_v == 2.048 and cfg.data_rate_sps == 128 and not cfg.continuous
    assert ads.Config().encode() == 0x8583  # the dataclass defaults are the reset state
    assert (1 << 15 | 0b010 << 9 | 1 << 8 | 0b100 << 5 | 0b11) == 0x8583


def test_worked_example_0x42e3():
    cfg = ads.Config(os=0, mux=0b100, pga=0b001, mode=0, dr=0b111, comp_que=0b11)
    assert cfg.encode() == 0x42E3
    assert (0b100 << 12 | 0b001 << 9 | 0b111 << 5 | 0b11) == 0x42E3
    assert ads.Config.decode(0x42E3) == cfg
    assert ads.Config.decode(0xC2E3) == cfg.with_(os=1)  # the CSDN variant with OS = 1


@pytest.mark.parametrize(("volts", "fs", "code"), [
    (2.5, 4.096, 0x4E20),        # 2.5 / 125 uV = 20000
    (2.5, 6.144, 13333),         # 2.5 / 187.5 uV = 13333.3 -> 13333 = 0x3415
    (4.5, 4.096, 0x7FFF),        # clips
    (-5.0, 2.048, -32768),       # 0x8000
    (4.096 / 32768, 4.096, 1),   # +FS/2^15 -> 0x0001
    (-4.096 / 32768, 4.096, -1),  # 0xFFFF
])
def test_volts_to_code_vectors(volts, fs, code):
    assert ads.volts_to_code(volts, fs) == code
    assert 13333 == 0x3415


def test_lsb_sizes_and_bad_choices():
    assert ads.LSB_V[6.144] == pytest.approx(187.5e-6) and ads.LSB_V[0.256] == pytest.approx(7.8125e-6)
    with pytest.raises(ValueError, match="not one of"):
        ads.pga_code_for(5.0)
    with pytest.raises(ValueError, match="860"):
        ads.dr_code_for(1000)
    with pytest.raises(ValueError):
        ads.Config(mux=8)


# -- emulator --------------------------------------------------------------------------
def test_reset_registers_and_conversion_zero_until_first_conversion():
    emu = Ads1115Emulator({0: 2.5})
    assert [emu.register(p) for p in range(4)] == [0x0000, 0x8583, 0x8000, 0x7FFF]


def test_worked_example_bus_bytes_through_the_driver():
    bus = EmulatedSMBus(1)
    bus.attach(ADDR, Ads1115Emulator({0: 2.5}))
    seen: list[BusMessage] = []
    bus.add_observer(seen.append)
    adc = Ads1115(bus)
    adc.configure((0, None), pga_fs_v=4.096, data_rate_sps=860, continuous=True)
    assert seen[0].data == bytes([0x01, 0x42, 0xE3])  # S 90 01 42 E3 P
    assert adc.read_conversion_raw() == 20000
    assert seen[-2].data == b"\x00" and seen[-1].data == bytes([0x4E, 0x20])  # S 90 00 / S 91 4E 20
    # the SMBus word read would have swapped it
    assert bus.read_word_data(ADDR, 0) == 0x204E


def test_continuous_timing_on_simclock(sim_clock):
    clock = sim_clock
    volts = {"v": 1.0}
    bus = EmulatedSMBus(1)
    emu = bus.attach(ADDR, Ads1115Emulator({0: lambda: volts["v"]}, clock=clock))
    adc = Ads1115(bus)
    adc.configure((0, None), pga_fs_v=4.096, data_rate_sps=8, continuous=True)  # 125 ms per conversion
    assert adc.read_conversion_raw() == 0
    clock.advance(0.124)
    assert adc.read_conversion_raw() == 0
    clock.advance(0.001)
    assert adc.read_conversion_raw() == 8000  # 1.0 V / 125 uV
    volts["v"] = 2.0
    clock.advance(0.125)
    assert adc.read_conversion_raw() == 16000
    assert emu.conversions == 2
    # a rate change: the conversion in progress finishes at the old rate (t = 0.375)
    adc.configure((0, None), pga_fs_v=4.096, data_rate_sps=860, continuous=True)
    clock.advance(0.124)
    assert emu.conversions == 2
    clock.advance(0.001)
    assert emu.conversions == 3
    clock.advance(0.1005)
    assert emu.conversions == 3 + 86  # then back to back at 860 SPS: 0.1005 s * 860 = 86.4
    adc.configure((0, None), continuous=False, start=False)
    clock.advance(1.0)
    count = emu.conversions
    clock.advance(1.0)
    assert emu.conversions == count  # powered down: no more conversions
    emu.close()


def test_single_shot_os_bit_and_timing(sim_clock):
    clock = sim_clock
    bus = EmulatedSMBus(1)
    bus.attach(ADDR, Ads1115Emulator({1: 0.5, 3: 0.25}, clock=clock))
    adc = Ads1115(bus)
    adc.configure((1, 3), pga_fs_v=1.024, data_rate_sps=128, continuous=False)
    assert not adc.conversion_ready()
    assert clock.wait_for(adc.conversion_ready, timeout_s=0.1)
    assert clock.now() == pytest.approx(1 / 128)
    assert adc.read_conversion_raw() == 8000  # 0.25 V differential / 31.25 uV
    assert adc.counts_to_volts(8000) == pytest.approx(0.25)


def test_inputs_limited_to_supply_and_pga_clipping():
    bus = EmulatedSMBus(1)
    bus.attach(ADDR, Ads1115Emulator({0: 7.0, 1: -1.0}, vdd_v=5.0))
    adc = Ads1115(bus)
    adc.configure((0, None), pga_fs_v=6.144, data_rate_sps=860, continuous=True)
    assert adc.read_conversion_raw() == round(5.0 / 187.5e-6)  # limited to VDD = 26667
    adc.configure((1, None), pga_fs_v=6.144, data_rate_sps=860, continuous=True)
    assert adc.read_conversion_raw() == 0
    adc.configure((0, None), pga_fs_v=2.048, data_rate_sps=860, continuous=True)
    assert adc.read_conversion_raw() == 0x7FFF
    negative = EmulatedSMBus(1)
    negative.attach(ADDR, Ads1115Emulator({0: 0.0, 1: 3.0}))
    adc = Ads1115(negative)
    adc.configure((0, 1), pga_fs_v=2.048, data_rate_sps=860, continuous=True)
    assert adc.read_conversion_raw() == -32768  # -3 V differential clips to 0x8000


def test_thresholds_and_general_call_reset():
    bus = EmulatedSMBus(1)
    emu = bus.attach(ADDR, Ads1115Emulator({0: 1.0}))
    adc = Ads1115(bus)
    adc.write_thresholds(0x0000, 0x8000)  # Adafruit's RDY-mode values
    assert emu.register(2) == 0x0000 and emu.register(3) == 0x8000
    bus.write_i2c_block_data(ADDR, 0, [0x12, 0x34])  # conversion is read-only
    assert emu.register(0) == 0
    bus.write_byte(0x00, 0x06)  # general call reset
    assert [emu.register(p) for p in range(4)] == [0x0000, 0x8583, 0x8000, 0x7FFF]


# -- driver on the real smbus2 code path, errors ---------------------------------------
def test_driver_through_real_smbus2_over_fake_kernel():
    with FakeI2cKernel() as kernel, open_i2c("i2c:1") as bus:
        kernel.bus(1).attach(ADDR, Ads1115Emulator({0: 2.5}))
        adc = Ads1115(bus, port_name=bus.port)
        adc.configure((0, None), pga_fs_v=6.144, data_rate_sps=860, continuous=True)
        assert adc.read_config() == ads.Config.decode(0x42E3).with_(pga=0)
        assert adc.read_conversion_raw() == 13333
        with pytest.raises(DeviceNotResponding, match="0x49"):
            Ads1115(bus, address=0x49, port_name=bus.port).read_conversion_raw()
        kernel.bus(1).fail_next(ADDR, errno.EIO)
        with pytest.raises(BusError, match="/dev/i2c-1"):
            adc.read_conversion_raw()
        assert adc.stats["bus_error"] == 1


def test_driver_translates_raw_oserrors_from_an_emulated_bus():
    bus = EmulatedSMBus(1)
    adc = Ads1115(bus, port_name="/dev/i2c-1")
    with pytest.raises(DeviceNotResponding) as info:
        adc.read_conversion_raw()
    assert "0x48" in str(info.value) and "/dev/i2c-1" in str(info.value)
    assert adc.stats["no_device"] == 1
    with pytest.raises(ValueError):
        Ads1115(bus, address=0x50)
