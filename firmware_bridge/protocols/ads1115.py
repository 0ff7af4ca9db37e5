"""TI ADS1115 register map, config-register codec and code <-> volts (no I/O).

Pointer byte (adc-and-gyro.md 1.1-1.2)::

    bit  7 6 5 4 3 2 | 1 0
         0 0 0 0 0 0 | P1 P0     00 Conversion (R, reset 0x0000)   01 Config (RW, reset 0x8583)
                                 10 Lo_thresh (RW, reset 0x8000)   11 Hi_thresh (RW, reset 0x7FFF)

Bus transactions, all 16-bit values MOST significant byte first::

    write register:  S [addr+W] [pointer] [MSB] [LSB] P          write_i2c_block_data(a, ptr, [msb, lsb])
    read register:   S [addr+W] [pointer] Sr [addr+R] [MSB] [LSB] P   read_i2c_block_data(a, ptr, 2)

(``read_word_data`` would return the bytes swapped: SMBus words are LSB first.)

Config register (1.3)::

    bit 15 | 14 13 12 | 11 10 9 | 8    | 7 6 5 | 4         | 3        | 2        | 1 0
        OS |   MUX    |   PGA   | MODE |  DR   | COMP_MODE | COMP_POL | COMP_LAT | COMP_QUE

    reset 0x8583 = OS 1, MUX 000 (AIN0-AIN1), PGA 010 (+/-2.048 V), MODE 1 (single-shot),
                   DR 100 (128 SPS), comparator bits 0, QUE 11 (off)
    worked example 0x42E3 = MUX 100 (AIN0-GND), PGA 001 (+/-4.096 V), continuous, 860 SPS, QUE 11

Result (1.4): two's complement, LSB = FS/2^15; clips at 0x7FFF / 0x8000. The
rounding rule at code transitions is not documented; we use round-to-nearest.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from firmware_bridge.errors import DecodeError

__all__ = [
    "DEFAULT_ADDRESS", "ADDRESSES", "PTR_CONVERSION", "PTR_CONFIG", "PTR_LO_THRESH", "PTR_HI_THRESH",
    "RESET_VALUES", "CONFIG_RESET", "PGA_FS_V", "DATA_RATES_SPS", "LSB_V", "MUX_INPUTS", "Config",
    "pga_code_for", "dr_code_for", "mux_code_for", "volts_to_code", "code_to_volts", "int16_from_bytes",
    "int16_to_bytes", "GENERAL_CALL_RESET",
]

DEFAULT_ADDRESS = 0x48
ADDRESSES = {"GND": 0x48, "VDD": 0x49, "SDA": 0x4A, "SCL": 0x4B}

PTR_CONVERSION = 0b00
PTR_CONFIG = 0b01
PTR_LO_THRESH = 0b10
PTR_HI_THRESH = 0b11
CONFIG_RESET = 0x8583
RESET_VALUES = {PTR_CONVERSION: 0x0000, PTR_CONFIG: CONFIG_RESET, PTR_LO_THRESH: 0x8000, PTR_HI_THRESH: 0x7FFF}
GENERAL_CALL_RESET = 0x06  # byte written to address 0x00

#: PGA code -> full scale (V); codes 5..7 are all +/-0.256 V
PGA_FS_V: tuple[float, ...] = (6.144, 4.096, 2.048, 1.024, 0.512, 0.256, 0.256, 0.256)
#: DR code -> samples per second
DATA_RATES_SPS: tuple[int, ...] = (8, 16, 32, 64, 128, 250, 475, 860)
#: full scale -> LSB size (V): 187.5, 125, 62.5, 31.25, 15.625, 7.8125 uV
LSB_V = {fs: fs / 32768.0 for fs in PGA_FS_V}
#: MUX code -> (positive input, negative input or None for GND)
MUX_INPUTS: tuple[tuple[int, int | None], ...] = (
    (0, 1), (0, 3), (1, 3), (2, 3), (0, None), (1, None), (2, None), (3, None),
)


def _field(value: int, name: str, bits: int) -> int:
    if not isinstance(value, int) or not 0 <= value < (1 << bits):
        raise ValueError(f"{name} must be 0..{(1 << bits) - 1}, got {value!r}")
    return value


@dataclass(frozen=True, slots=True)
class Config:
    """The config register's fields as codes (see the module docstring)."""

    os: int = 1
    mux: int = 0
    pga: int = 2
    mode: int = 1  # 1 single-shot / power-down, 0 continuous
    dr: int = 4
    comp_mode: int = 0
    comp_pol: int = 0
    comp_lat: int = 0
    comp_que: int = 3

    def __post_init__(self) -> None:
        for name, bits in (("os", 1), ("mux", 3), ("pga", 3), ("mode", 1), ("dr", 3), ("comp_mode", 1),
                           ("comp_pol", 1), ("comp_lat", 1), ("comp_que", 2)):
            _field(getattr(self, name), name, bits)

    def encode(self) -> int:
        return (self.os << 15 | self.mux << 12 | self.pga << 9 | self.mode << 8 | self.dr << 5
                | self.comp_mode << 4 | self.comp_pol << 3 | self.comp_lat << 2 | self.comp_que)

    @classmethod
    def decode(cls, word: int) -> Config:
        if not isinstance(word, int) or not 0 <= word <= 0xFFFF:
            raise DecodeError(f"config word {word!r} is not 16-bit")
        return cls(os=word >> 15 & 1, mux=word >> 12 & 7, pga=word >> 9 & 7, mode=word >> 8 & 1, dr=word >> 5 & 7,
                   comp_mode=word >> 4 & 1, comp_pol=word >> 3 & 1, comp_lat=word >> 2 & 1, comp_que=word & 3)

    @property
    def full_scale_v(self) -> float:
        return PGA_FS_V[self.pga]

    @property
    def data_rate_sps(self) -> int:
        return DATA_RATES_SPS[self.dr]

    @property
    def continuous(self) -> bool:
        return self.mode == 0

    @property
    def conversion_time_s(self) -> float:
        return 1.0 / self.data_rate_sps

    def with_(self, **changes: int) -> Config:
        return replace(self, **changes)


def pga_code_for(full_scale_v: float) -> int:
    for code, fs in enumerate(PGA_FS_V):
        if abs(fs - full_scale_v) < 1e-9:
            return code
    raise ValueError(f"full scale {full_scale_v!r} V is not one of {sorted(set(PGA_FS_V))}")


def dr_code_for(data_rate_sps: int) -> int:
    if data_rate_sps in DATA_RATES_SPS:
        return DATA_RATES_SPS.index(data_rate_sps)
    raise ValueError(f"data rate {data_rate_sps!r} SPS is not one of {list(DATA_RATES_SPS)}")


def mux_code_for(positive: int, negative: int | None = None) -> int:
    """(0, None) -> AIN0-GND (100); (0, 1) -> AIN0-AIN1 (000); ..."""
    key = (positive, negative)
    if key in MUX_INPUTS:
        return MUX_INPUTS.index(key)
    raise ValueError(f"input pair {key!r} is not available; choose from {list(MUX_INPUTS)}")


def volts_to_code(volts: float, full_scale_v: float) -> int:
    """Round-to-nearest, clipped to 0x8000..0x7FFF (as a signed int -32768..32767)."""
    code = round(volts / (full_scale_v / 32768.0))
    return max(-32768, min(32767, int(code)))


def code_to_volts(code: int, full_scale_v: float) -> float:
    return code * full_scale_v / 32768.0


def int16_from_bytes(msb: int, lsb: int) -> int:
    value = (msb << 8) | lsb
    return value - 0x10000 if value & 0x8000 else value


def int16_to_bytes(value: int) -> bytes:
    """Signed (-32768..32767) or unsigned (0..0xFFFF) 16-bit value, MSB first."""
    if not -32768 <= value <= 0xFFFF:
        raise ValueError(f"{value!r} does not fit 16 bits")
    return (value & 0xFFFF).to_bytes(2, "big")
