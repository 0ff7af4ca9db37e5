"""ADXL345 register map and codec against the data sheet (docs/adxl345.md), and the emulator's register file.

Byte vectors come from the note's table (derived there from the data sheet's
register and bit definitions, the arithmetic shown); none is produced by our codec.
"""

from __future__ import annotations

import errno
import math
import statistics

import pytest

from emulators.adxl345 import Adxl345Emulator
from emulators.i2c import EmulatedSMBus
from firmware_bridge.errors import DecodeError
from firmware_bridge.protocols import adxl345 as reg
from firmware_bridge.runtime.clock import SimClock

A = 0x53
G = 9.80665

# DS Table 19: name -> (address, access, reset)
DATASHEET_MAP = {
    "DEVID": (0x00, "R", 0xE5), "THRESH_TAP": (0x1D, "RW", 0), "OFSX": (0x1E, "RW", 0), "OFSY": (0x1F, "RW", 0),
    "OFSZ": (0x20, "RW", 0), "DUR": (0x21, "RW", 0), "LATENT": (0x22, "RW", 0), "WINDOW": (0x23, "RW", 0),
    "THRESH_ACT": (0x24, "RW", 0), "THRESH_INACT": (0x25, "RW", 0), "TIME_INACT": (0x26, "RW", 0),
    "ACT_INACT_CTL": (0x27, "RW", 0), "THRESH_FF": (0x28, "RW", 0), "TIME_FF": (0x29, "RW", 0),
    "TAP_AXES": (0x2A, "RW", 0), "ACT_TAP_STATUS": (0x2B, "R", 0), "BW_RATE": (0x2C, "RW", 0x0A),
    "POWER_CTL": (0x2D, "RW", 0), "INT_ENABLE": (0x2E, "RW", 0), "INT_MAP": (0x2F, "RW", 0),
    "INT_SOURCE": (0x30, "R", 0x02), "DATA_FORMAT": (0x31, "RW", 0), "DATAX0": (0x32, "R", 0),
    "DATAX1": (0x33, "R", 0), "DATAY0": (0x34, "R", 0), "DATAY1": (0x35, "R", 0), "DATAZ0": (0x36, "R", 0),
    "DATAZ1": (0x37, "R", 0), "FIFO_CTL": (0x38, "RW", 0), "FIFO_STATUS": (0x39, "R", 0),
}


def test_register_map_is_the_datasheet_table():
    assert {r.name: (r.address, r.access, r.reset) for r in reg.REGISTERS} == DATASHEET_MAP
    assert reg.DEVID_VALUE == 0o345 == 0xE5
    assert reg.ADDRESSES == (0x53, 0x1D)
    assert (0x53 << 1, 0x53 << 1 | 1, 0x1D << 1, 0x1D << 1 | 1) == (0xA6, 0xA7, 0x3A, 0x3B)


@pytest.mark.parametrize(("built", "byte"), [
    (lambda: reg.bw_rate(100), 0x0A), (lambda: reg.bw_rate(200), 0x0B), (lambda: reg.bw_rate(3200), 0x0F),
    (lambda: reg.bw_rate(100, low_power=True), 0x1A),
    (lambda: reg.DataFormat(range_g=4, full_res=True).encode(), 0x09),
    (lambda: reg.DataFormat(range_g=16, full_res=True).encode(), 0x0B),
    (lambda: reg.fifo_ctl(reg.FIFO_STREAM, 16), 0x90), (lambda: reg.fifo_ctl(reg.FIFO_BYPASS), 0x00),
    (lambda: reg.power_ctl(measure=True), 0x08), (lambda: reg.power_ctl(measure=False), 0x00),
])
def test_configuration_bytes_are_the_notes_vectors(built, byte):
    assert built() == byte


def test_rate_codes_and_bad_rate():
    assert reg.RATE_HZ_BY_CODE[0x0A] == 100.0 and reg.RATE_HZ_BY_CODE[0x0B] == 200.0
    assert reg.RATE_HZ_BY_CODE[0x0D] == 800.0 and reg.RATE_HZ_BY_CODE[0x0F] == 3200.0
    with pytest.raises(ValueError, match="not an ADXL345 output data rate"):
        reg.bw_rate(150)


def test_format_fields_round_trip_and_resolution():
    assert reg.DataFormat.decode(0x0B) == reg.DataFormat(range_g=16, full_res=True)
    assert reg.DataFormat.decode(0x04) == reg.DataFormat(range_g=2, justify_left=True)
    assert [reg.DataFormat(range_g=g, full_res=True).bits for g in (2, 4, 8, 16)] == [10, 11, 12, 13]
    assert [reg.DataFormat(range_g=g).bits for g in (2, 4, 8, 16)] == [10, 10, 10, 10]
    # scale factors of the data sheet: 3.9 mg/LSB full resolution; 3.9/7.8/15.6/31.2 in 10-bit mode
    assert reg.g_per_lsb(reg.DataFormat(range_g=16, full_res=True)) * 1000 == pytest.approx(3.9, abs=0.01)
    assert [round(reg.g_per_lsb(reg.DataFormat(range_g=g)) * 1000, 1) for g in (2, 4, 8, 16)] == \
        [3.9, 7.8, 15.6, 31.2]
    assert reg.code_limits(reg.DataFormat(range_g=2, full_res=True)) == (-512, 511)
    assert reg.code_limits(reg.DataFormat(range_g=16, full_res=True)) == (-4096, 4095)
    assert reg.code_limits(reg.DataFormat(range_g=16)) == (-512, 511)


@pytest.mark.parametrize(("data", "codes"), [
    (bytes.fromhex("000000000001"), (0, 0, 256)),      # level, at rest: z = +1 g
    (bytes.fromhex("0000000000ff"), (0, 0, -256)),     # upside down
    (bytes.fromhex("800000000000"), (128, 0, 0)),      # x = +0.5 g
    (bytes.fromhex("00fe00000000"), (-512, 0, 0)),     # clipped at -2 g
    (bytes.fromhex("ff0100000000"), (511, 0, 0)),      # clipped at +2 g
])
def test_decode_data_block_vectors(data, codes):
    fmt = reg.DataFormat(range_g=2, full_res=True)
    assert reg.decode_xyz(data, fmt) == codes
    assert reg.decode_xyz(list(data)) == codes  # smbus2 hands a list of ints


def test_decode_checks_the_resolution_and_justification():
    assert reg.decode_xyz(bytes.fromhex("ff0f00000000"), reg.DataFormat(range_g=16, full_res=True))[0] == 4095
    with pytest.raises(DecodeError, match="outside -512..511"):  # 0x0FFF is no 10-bit sign-extended code
        reg.decode_xyz(bytes.fromhex("ff0f00000000"), reg.DataFormat(range_g=2, full_res=True))
    left = reg.DataFormat(range_g=2, justify_left=True)
    assert reg.decode_xyz(bytes.fromhex("000000000040"), left) == (0, 0, 256)  # 256 << 6 = 0x4000
    assert reg.encode_xyz((0, 0, 256), left) == bytes.fromhex("000000000040")
    with pytest.raises(DecodeError, match="low 6 bits"):
        reg.decode_xyz(bytes.fromhex("010000000000"), left)
    with pytest.raises(DecodeError, match="6 bytes"):
        reg.decode_xyz(b"\x00" * 5)
    with pytest.raises(DecodeError, match="not a byte"):
        reg.decode_xyz([0, 0, 0, 0, 0, 300])


def test_fifo_status_vectors():
    assert reg.decode_fifo_status(0x0A) == reg.FifoStatus(10, False)
    assert reg.decode_fifo_status(0x20) == reg.FifoStatus(32, False)
    assert reg.decode_fifo_status(0x85).triggered
    for bad in (0x21, 0x3F, 0x40 | 3):  # 33 entries, 63 entries, bit 6 set: a working part never sends them
        with pytest.raises(DecodeError):
            reg.decode_fifo_status(bad)


def test_counts_clip_at_the_range():
    full2 = reg.DataFormat(range_g=2, full_res=True)
    assert reg.g_to_counts(3.0, full2) == 511 and reg.g_to_counts(-3.0, full2) == -512
    assert reg.g_to_counts(1.0, full2) == 256 and reg.g_to_counts(0.5, full2) == 128
    assert reg.g_to_counts(20.0, reg.DataFormat(range_g=16, full_res=True)) == 4095
    assert reg.g_to_counts(1.0, reg.DataFormat(range_g=8)) == 64  # 10-bit: 64 LSB/g at +-8 g


# -- the emulator's register file, exercised with plain SMBus calls -------------------------------
def configured(clock, rate_code=0x0A, fifo=0x90, fmt=0x09, **kw):
    bus = EmulatedSMBus(1)
    emu = Adxl345Emulator(clock=clock, **kw)
    bus.attach(A, emu)
    for register, value in ((0x2C, rate_code), (0x31, fmt), (0x38, 0x00), (0x38, fifo), (0x2D, 0x08)):
        bus.write_byte_data(A, register, value)
    return bus, emu


def test_reset_state_reads_as_the_datasheet():
    bus = EmulatedSMBus(1)
    bus.attach(A, Adxl345Emulator())
    assert bus.read_byte_data(A, 0x00) == 0xE5
    assert bus.read_byte_data(A, 0x2C) == 0x0A
    assert bus.read_byte_data(A, 0x30) == 0x02  # INT_SOURCE reset value: Watermark (0 entries >= 0 samples)
    assert bus.read_i2c_block_data(A, 0x2D, 5) == [0, 0, 0, 0x02, 0]  # POWER_CTL..DATA_FORMAT, auto-increment


def test_multi_byte_write_auto_increments_and_read_only_ignores_writes():
    bus = EmulatedSMBus(1)
    bus.attach(A, Adxl345Emulator())
    bus.write_i2c_block_data(A, 0x1E, [0x7F, 0x02, 0xFE])
    assert bus.read_i2c_block_data(A, 0x1E, 3) == [0x7F, 0x02, 0xFE]
    bus.write_byte_data(A, 0x00, 0x00)
    bus.write_byte_data(A, 0x39, 0x10)
    assert bus.read_byte_data(A, 0x00) == 0xE5 and bus.read_byte_data(A, 0x39) == 0


@pytest.mark.parametrize(("rate_code", "per_100ms"), [(0x0A, 10), (0x0B, 20)])
def test_samples_at_the_output_data_rate(rate_code, per_100ms):
    clock = SimClock()
    bus, emu = configured(clock, rate_code=rate_code)
    assert bus.read_byte_data(A, 0x39) == 0
    clock.advance(0.05)
    assert bus.read_byte_data(A, 0x39) == per_100ms // 2
    clock.advance(0.05)
    assert bus.read_byte_data(A, 0x39) == per_100ms
    bus.write_byte_data(A, 0x2D, 0x00)  # standby: no more samples, the FIFO kept
    clock.advance(0.1)
    assert bus.read_byte_data(A, 0x39) == per_100ms and emu.samples == per_100ms


def test_the_sample_instants_are_the_output_data_clocks_not_the_writes():
    # the emulator's output data clock runs on its own grid from power-up (its creation here, t = 0):
    # measure switched on at any instant takes the grid's next instants, 10 ms apart at 100 Hz
    clock = SimClock()
    bus = EmulatedSMBus(1)
    emu = Adxl345Emulator(clock=clock)
    bus.attach(A, emu)
    clock.advance(0.0237)
    bus.write_byte_data(A, 0x38, 0x80)  # stream mode
    bus.write_byte_data(A, 0x2D, 0x08)  # measure
    clock.advance(0.05)
    assert list(emu.sample_times_s) == pytest.approx([0.03, 0.04, 0.05, 0.06, 0.07])
    bus.write_byte_data(A, 0x2D, 0x00)
    clock.advance(0.0111)
    bus.write_byte_data(A, 0x2D, 0x08)  # again, off the grid
    clock.advance(0.03)
    assert list(emu.sample_times_s)[5:] == pytest.approx([0.09, 0.10, 0.11])


def test_level_sample_reads_plus_one_g_on_z():
    clock = SimClock()
    bus, _ = configured(clock)
    clock.advance(0.01)
    assert bus.read_i2c_block_data(A, 0x32, 6) == [0x00, 0x00, 0x00, 0x00, 0x00, 0x01]


def test_stream_mode_keeps_the_newest_32_and_flags_overrun():
    clock = SimClock()
    n = {"k": 0}

    def ramp():  # x code = sample number (full resolution, 256 LSB/g)
        n["k"] += 1
        return (n["k"] * G / 256, 0.0, 0.0)

    bus, emu = configured(clock, fmt=0x0B, accel_m_s2=ramp)
    clock.advance(0.5)  # 50 samples into 32 places
    assert bus.read_byte_data(A, 0x39) == 32
    assert bus.read_byte_data(A, 0x30) & 0x01  # Overrun
    assert emu.samples_lost == 18
    first = bus.read_i2c_block_data(A, 0x32, 6)
    assert first[0] | first[1] << 8 == 19  # samples 1..18 were overwritten
    assert not bus.read_byte_data(A, 0x30) & 0x01  # cleared by the data read
    assert bus.read_byte_data(A, 0x39) == 31


def test_fifo_mode_stops_collecting_when_full():
    clock = SimClock()
    n = {"k": 0}

    def ramp():
        n["k"] += 1
        return (n["k"] * G / 256, 0.0, 0.0)

    bus, emu = configured(clock, fifo=0x40 | 16, fmt=0x0B, accel_m_s2=ramp)
    clock.advance(0.5)
    assert bus.read_byte_data(A, 0x39) == 32 and emu.samples_lost == 18
    first = bus.read_i2c_block_data(A, 0x32, 6)
    assert first[0] | first[1] << 8 == 1  # the oldest is kept; new samples were dropped


def test_watermark_and_data_ready():
    clock = SimClock()
    bus, _ = configured(clock, fifo=0x80 | 16)
    clock.advance(0.15)  # 15 entries
    assert bus.read_byte_data(A, 0x30) & 0x82 == 0x80  # DATA_READY, no Watermark
    clock.advance(0.01)
    assert bus.read_byte_data(A, 0x30) & 0x02
    bus.read_i2c_block_data(A, 0x32, 6)  # back to 15
    assert not bus.read_byte_data(A, 0x30) & 0x02


def test_every_data_read_pops_one_entry_even_a_single_byte():
    clock = SimClock()
    bus, _ = configured(clock)
    clock.advance(0.1)
    bus.read_byte_data(A, 0x32)  # only DATAX0: still one FIFO level gone (the data sheet's warning)
    assert bus.read_byte_data(A, 0x39) == 9
    bus.read_i2c_block_data(A, 0x30, 10)  # INT_SOURCE..FIFO_STATUS in one burst: touches the data, one pop
    assert bus.read_byte_data(A, 0x39) == 8
    bus.write_byte_data(A, 0x38, 0x00)  # bypass empties the FIFO
    assert bus.read_byte_data(A, 0x39) == 0


def test_bypass_mode_overrun_when_unread_data_is_replaced():
    clock = SimClock()
    bus, emu = configured(clock, fifo=0x00)
    clock.advance(0.01)
    assert bus.read_byte_data(A, 0x30) & 0x81 == 0x80
    clock.advance(0.01)
    assert bus.read_byte_data(A, 0x30) & 0x01 and emu.samples_lost == 1
    bus.read_i2c_block_data(A, 0x32, 6)
    assert bus.read_byte_data(A, 0x30) & 0x81 == 0


def test_saturation_offset_bias_and_scale():
    clock = SimClock()
    bus, _ = configured(clock, fmt=0x08, accel_m_s2=(3.0 * G, -3.0 * G, G))  # +-2 g full resolution
    clock.advance(0.01)
    assert bus.read_i2c_block_data(A, 0x32, 6) == [0xFF, 0x01, 0x00, 0xFE, 0x00, 0x01]
    bus, _ = configured(clock, fmt=0x0B, accel_m_s2=(0.0, 0.0, G))
    bus.write_byte_data(A, 0x1E, 0x7F)  # OFSX = +2 g nominal: 127 * 15.6 mg = 1.981 g = 507.2 LSB
    clock.advance(0.01)
    x0, x1 = bus.read_i2c_block_data(A, 0x32, 2)
    assert x0 | x1 << 8 == 507
    bus, _ = configured(clock, fmt=0x0B, accel_m_s2=(G, 0.0, 0.0), scale_error=(0.1, 0, 0),
                        bias_m_s2=(0.5 * G / 256 * 10, 0, 0))
    clock.advance(0.01)
    x0, x1 = bus.read_i2c_block_data(A, 0x32, 2)
    assert x0 | x1 << 8 == round(1.1 * 256 + 5)  # (1.1 g + 5 LSB of bias) = 286.6 -> 287


@pytest.mark.parametrize(("rate_code", "rate_hz"), [(0x0A, 100.0), (0x0B, 200.0)])
def test_white_noise_at_the_datasheet_figure(rate_code, rate_hz):
    clock = SimClock()
    bus, emu = configured(clock, rate_code=rate_code, fmt=0x08, noise_scale=1.0, seed=3)
    xs, zs = [], []
    for _ in range(6000):  # sample and drain one by one (without the clock's help)
        emu.tick()
        x, _y, z = reg.decode_xyz(bus.read_i2c_block_data(A, 0x32, 6))
        xs.append(x)
        zs.append(z - 256)
    factor = math.sqrt(max(1.0, rate_hz / 100.0))  # x sqrt(2) per doubling above 100 Hz
    quant = 1.0 / 12.0  # rounding to the LSB adds 1/12 LSB^2 of variance
    assert statistics.pstdev(xs) == pytest.approx(math.sqrt((0.75 * factor) ** 2 + quant), rel=0.05)
    assert statistics.pstdev(zs) == pytest.approx(math.sqrt((1.1 * factor) ** 2 + quant), rel=0.05)
    assert abs(statistics.fmean(xs)) < 0.05


def test_vibration_only_while_moving():
    clock = SimClock()
    moving = {"on": False}
    bus, emu = configured(clock, fmt=0x0B, vibration_m_s2=(0.5, 0.5, 0.5), moving=lambda: moving["on"], seed=1)
    still = []
    for _ in range(200):
        emu.tick()
        still.append(reg.decode_xyz(bus.read_i2c_block_data(A, 0x32, 6))[0])
    moving["on"] = True
    shaken = []
    for _ in range(2000):
        emu.tick()
        shaken.append(reg.decode_xyz(bus.read_i2c_block_data(A, 0x32, 6))[0])
    assert set(still) == {0}
    assert statistics.pstdev(shaken) == pytest.approx(0.5 / G * 256, rel=0.1)  # 13 LSB rms


def test_faults_dead_garbage_stuck_and_power_cycle():
    clock = SimClock()
    n = {"k": 0}

    def ramp():
        n["k"] += 1
        return (n["k"] * G / 256, 0.0, G)

    bus, emu = configured(clock, fmt=0x0B, accel_m_s2=ramp, seed=2)
    emu.dead = True
    with pytest.raises(OSError) as info:
        bus.read_byte_data(A, 0x00)
    assert info.value.errno == errno.EREMOTEIO
    emu.dead = False
    clock.advance(0.05)
    emu.garbage = True
    reads = [bus.read_i2c_block_data(A, 0x00, 8) for _ in range(20)]
    assert any(r[0] != 0xE5 for r in reads) and len({tuple(r) for r in reads}) > 1
    emu.garbage = False
    assert bus.read_byte_data(A, 0x39) == 5  # garbage popped nothing
    emu.stuck = True
    clock.advance(0.1)
    assert bus.read_byte_data(A, 0x39) == 15  # samples keep coming ...
    blocks = [tuple(bus.read_i2c_block_data(A, 0x32, 6)) for _ in range(15)]
    assert [b[0] for b in blocks[:5]] == [1, 2, 3, 4, 5]
    assert set(blocks[4:]) == {blocks[4]}  # ... with the codes frozen at the last value before the fault
    emu.power_cycle()
    assert bus.read_byte_data(A, 0x2D) == 0 and bus.read_byte_data(A, 0x39) == 0
    assert bus.read_byte_data(A, 0x2C) == 0x0A
    clock.advance(0.1)
    assert emu.samples == 15  # standby after the reset: no sampling
