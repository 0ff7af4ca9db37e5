"""ADS1115 driver: configure the converter and read raw counts over I2C.

All register traffic is MSB first (adc-and-gyro.md 1.1)::

    configure:  write_i2c_block_data(a, 0x01, [cfg >> 8, cfg & 0xFF])   S 90 01 MSB LSB P
    read:       read_i2c_block_data(a, ptr, 2)                          S 90 ptr Sr 91 MSB LSB P

``read_word_data`` is never used: SMBus words are little-endian and would swap
the bytes. Bus errors raise the project's error tree (naming the address and
port) and are counted in :attr:`Ads1115.stats`; malformed replies raise
:class:`~firmware_bridge.errors.DecodeError` and are counted as ``bad_data``.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from firmware_bridge.errors import (
    BusTimeout,
    DecodeError,
    DeviceNotResponding,
    TransportError,
    translate_bus_errno,
)
from firmware_bridge.protocols import ads1115 as ads

__all__ = ["Ads1115"]


class Ads1115:
    """One ADS1115 on an :class:`~firmware_bridge.transport.i2c.I2cBus`."""

    def __init__(self, bus: Any, *, address: int = ads.DEFAULT_ADDRESS, port_name: str = "i2c-1") -> None:
        if address not in ads.ADDRESSES.values():
            raise ValueError(f"ADS1115 address must be one of 0x48..0x4b, got {address!r}")
        self.bus = bus
        self.address = address
        self.port_name = port_name
        self.stats: Counter[str] = Counter()
        self.config = ads.Config.decode(ads.CONFIG_RESET)

    @property
    def where(self) -> str:
        return f"0x{self.address:02x} on {self.port_name}"

    # -- bus edge ------------------------------------------------------------------------
    def _fail(self, exc: OSError) -> TransportError:
        error = exc if isinstance(exc, TransportError) else translate_bus_errno(
            exc, port=self.port_name, address=self.address)
        if isinstance(error, DeviceNotResponding):
            self.stats["no_device"] += 1
        elif isinstance(error, BusTimeout):
            self.stats["timeout"] += 1
        else:
            self.stats["bus_error"] += 1
        return error

    def _read_register(self, pointer: int) -> int:
        try:
            data = self.bus.read_i2c_block_data(self.address, pointer, 2)
        except OSError as exc:
            raise self._fail(exc) from exc
        if type(data) is list and len(data) == 2:  # what smbus2 (and every twin) returns: checked cheaply
            hi, lo = data
            if type(hi) is int and type(lo) is int and 0 <= hi <= 255 and 0 <= lo <= 255:
                return (hi << 8) | lo
        try:  # anything else: the general check (bool, numpy ints, tuples ... or garbage)
            values = list(data)
            ok = len(values) == 2 and all(isinstance(v, int) and 0 <= v <= 255 for v in values)
        except TypeError:
            ok = False
        if not ok:
            self.stats["bad_data"] += 1
            raise DecodeError(f"ADS1115 at {self.where}: register {pointer} read returned {data!r}")
        return (values[0] << 8) | values[1]

    def _write_register(self, pointer: int, value: int) -> None:
        try:
            self.bus.write_i2c_block_data(self.address, pointer, list(ads.int16_to_bytes(value)))
        except OSError as exc:
            raise self._fail(exc) from exc

    # -- public API ------------------------------------------------------------------------
    def configure(self, mux: int | tuple[int, int | None] = (0, None), pga_fs_v: float = 4.096,
                  data_rate_sps: int = 860, continuous: bool = True, *, start: bool = True) -> ads.Config:
        """Write the config register; ``mux`` is a MUX code or an (AINp, AINn|None) pair.

        Comparator off (QUE 11). In single-shot mode ``start=True`` sets OS to
        start a conversion. Returns the config written.
        """
        mux_code = ads.mux_code_for(*mux) if isinstance(mux, tuple) else mux
        cfg = ads.Config(os=1 if (start and not continuous) else 0, mux=mux_code, pga=ads.pga_code_for(pga_fs_v),
                         mode=0 if continuous else 1, dr=ads.dr_code_for(data_rate_sps), comp_que=3)
        self._write_register(ads.PTR_CONFIG, cfg.encode())
        self.config = cfg
        self.stats["config_writes"] += 1
        return cfg

    def read_config(self) -> ads.Config:
        return ads.Config.decode(self._read_register(ads.PTR_CONFIG))

    def conversion_ready(self) -> bool:
        """Single-shot: True once OS reads 1 (idle, result available)."""
        return self.read_config().os == 1

    def start_single_shot(self) -> None:
        self._write_register(ads.PTR_CONFIG, self.config.with_(os=1, mode=1).encode())

    def read_conversion_raw(self) -> int:
        """The Conversion register as a signed int16 (-32768..32767)."""
        word = self._read_register(ads.PTR_CONVERSION)
        self.stats["reads"] += 1
        return word - 0x10000 if word & 0x8000 else word

    def write_thresholds(self, lo: int, hi: int) -> None:
        self._write_register(ads.PTR_LO_THRESH, lo)
        self._write_register(ads.PTR_HI_THRESH, hi)

    def counts_to_volts(self, counts: int) -> float:
        return ads.code_to_volts(counts, self.config.full_scale_v)

    @property
    def saturated_codes(self) -> tuple[int, int]:
        return (-32768, 32767)

    def __repr__(self) -> str:
        return f"Ads1115({self.where})"
