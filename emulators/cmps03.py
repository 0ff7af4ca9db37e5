"""CMPS03 compass emulator: a 16-byte register file behind an I2C address.

Register layout and Rev14 codes come from :mod:`firmware_bridge.protocols.cmps03`.
Behaviour (devices.md 1.2-1.4):

* A write message ``[reg, d0, d1, ...]`` sets the pointer to ``reg`` and writes
  each data byte with auto-increment. Only registers 12..15 are writable;
  writes to read-only registers are ignored (the pointer still moves).
* A read message returns bytes from the pointer with auto-increment.
  **Assumption (undocumented on the module):** the pointer wraps from 15 to 0,
  as in a 16-byte file, so a 17-byte read from 0 ends with register 0 again.
* Registers 12..14 read 0; register 15 reads 0 until written, then the last
  command byte (one user saw 0 then 255 after writing 255).
* The bearing is sampled at ``update_period_s`` on the clock (not on every read),
  from ``first_sample_s`` (the module's own clock: its phase against the host's polls
  decides how old a reading is); without a clock it is sampled at the start of each
  transaction.
* Error model, off unless configured: ``measured = true + offset_deg +
  deviation_amp_deg * sin(true + deviation_phase_deg) + deviation2_amp_deg *
  sin(2 true + deviation2_phase_deg) + N(0, noise_deg) + disturbance``.
* Four-point calibration (255 to register 15 at headings near N, E, S and W, in
  any order; the documented procedure wants each point *exactly* on its cardinal,
  checked with a needle compass): the module takes each point to be its
  cardinal ``c_k`` and learns the one-cycle (hard-iron) correction from the four
  errors ``e_k = (true_k - c_k) + deviation(true_k)`` (offset excluded)::

        B' = (e_E - e_W) / 2,   C' = (e_N - e_S) / 2     correction B' sin b + C' cos b

  so exact points remove the one-cycle term, points off their cardinals leave about
  half their pointing errors' difference as one-cycle deviation, and the two-cycle
  (soft-iron) term and the offset stay (at exact cardinals they do not enter B', C'). This is the emulator's model
  of the module's procedure, not its firmware.
* Disturbance zones: callables ``f(position) -> deg`` or :class:`DisturbanceZone`
  (steel near a point) evaluated at ``position()`` (x, y in metres).
* Fault switches: ``stuck`` (registers frozen at the last sample), ``dead``
  (NACK: every message raises EREMOTEIO), ``torn_reads`` (byte 1 of a read is
  served from the previous sample, as if an update landed mid-read).
* Rev14 (revision >= 14): 0x55 0x5A 0xA5 to 12..14 then 0x10/0x11/0x12 to 15
  sets the scan period 300/100/33 ms, 0xF2 restores factory calibration;
  0xA0 0xAA 0xA5 then an 8-bit address 0xC0..0xCE moves the device on the bus.
"""

from __future__ import annotations

import errno as _errno
import math
import os
import random
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from emulators.i2c import I2cDevice
from firmware_bridge.angles import wrap_360
from firmware_bridge.protocols import cmps03 as reg

__all__ = ["Cmps03Emulator", "DisturbanceZone"]

Position = tuple[float, float]


@dataclass(frozen=True)
class DisturbanceZone:
    """Steel near ``center_m``: adds up to ``peak_deg`` inside ``radius_m`` (linear fall-off)."""

    center_m: Position
    radius_m: float
    peak_deg: float

    def __call__(self, position: Position | None) -> float:
        if position is None:
            return 0.0
        d = math.hypot(position[0] - self.center_m[0], position[1] - self.center_m[1])
        return self.peak_deg * max(0.0, 1.0 - d / self.radius_m) if self.radius_m > 0 else 0.0


class Cmps03Emulator(I2cDevice):
    def __init__(self, bearing_deg: float | Callable[[], float] = 0.0, *, clock: Any = None,
                 revision: int = 8, update_period_s: float = 0.1, noise_deg: float = 0.0,
                 deviation_amp_deg: float = 0.0, deviation_phase_deg: float = 0.0, offset_deg: float = 0.0,
                 deviation2_amp_deg: float = 0.0, deviation2_phase_deg: float = 0.0,
                 disturbance_zones: Sequence[Callable[[Position | None], float]] = (), seed: int = 0,
                 position: Callable[[], Position] | None = None, first_sample_s: float | None = None) -> None:
        super().__init__()
        if update_period_s <= 0:
            raise ValueError(f"update_period_s must be > 0, got {update_period_s!r}")
        if not 0 <= revision <= 255:
            raise ValueError(f"revision must be a byte, got {revision!r}")
        self._truth = bearing_deg if callable(bearing_deg) else (lambda v=float(bearing_deg): v)
        self.clock = clock
        self.revision = revision
        self.update_period_s = update_period_s
        self.noise_deg = noise_deg
        self.deviation_amp_deg = deviation_amp_deg
        self.deviation_phase_deg = deviation_phase_deg
        self._factory_deviation = (deviation_amp_deg, deviation_phase_deg)
        self.deviation2_amp_deg = deviation2_amp_deg
        self.deviation2_phase_deg = deviation2_phase_deg
        self.offset_deg = offset_deg
        self.disturbance_zones = tuple(disturbance_zones)
        self.position = position
        self._rng = random.Random(seed)
        self.stuck = False
        self.dead = False
        self.torn_reads = False
        self._lock = threading.RLock()
        self._regs = bytearray(reg.REGISTER_FILE_SIZE)
        self._prev_byte1 = 0
        self._pointer = 0
        self._unlock: list[int] = []
        self._unlocked: tuple[int, ...] | None = None
        self.calibration_points_deg: list[float] = []
        self.calibrated = False
        self.samples = 0
        #: clock time of the newest sample, and the ages of the samples reads returned (sum, count):
        #: the latency a driver's reading carries (the truth of ogcd's compass_lag_s)
        self.last_sample_s: float | None = None
        self.read_age_sum_s = 0.0
        self.read_age_n = 0
        self._regs[reg.REG_REVISION] = revision
        self._timer = None
        self._sample()
        if clock is not None:
            # the module updates on its own clock: first_sample_s (absolute) sets its phase against the host's
            self._timer = clock.call_every(update_period_s, self._sample, first_s=first_sample_s)

    # -- the model -----------------------------------------------------------------
    @property
    def true_bearing_deg(self) -> float:
        return wrap_360(float(self._truth()))

    def measured_bearing_deg(self) -> float:
        """One draw of the error model (advances the noise generator)."""
        true = self.true_bearing_deg
        value = true + self.offset_deg
        if self.deviation_amp_deg:
            value += self.deviation_amp_deg * math.sin(math.radians(true + self.deviation_phase_deg))
        if self.deviation2_amp_deg:
            value += self.deviation2_amp_deg * math.sin(math.radians(2.0 * true + self.deviation2_phase_deg))
        if self.noise_deg:
            value += self._rng.gauss(0.0, self.noise_deg)
        if self.disturbance_zones:
            pos = self.position() if self.position is not None else None
            value += sum(zone(pos) for zone in self.disturbance_zones)
        return wrap_360(value)

    def _sample(self) -> None:
        with self._lock:
            if self.stuck:
                return
            bearing = self.measured_bearing_deg()
            self._prev_byte1 = self._regs[reg.REG_BEARING_BYTE]
            self._regs[reg.REG_BEARING_BYTE] = reg.bearing_deg_to_byte(bearing)
            self._regs[2:4] = reg.encode_word_be(reg.bearing_deg_to_word(bearing))
            # Test registers: the two KMZ51 bridge differences (arbitrary 1000-count scale).
            rad = math.radians(bearing)
            self._regs[4:6] = (int(round(1000 * math.cos(rad))) & 0xFFFF).to_bytes(2, "big")
            self._regs[6:8] = (int(round(1000 * math.sin(rad))) & 0xFFFF).to_bytes(2, "big")
            self.samples += 1
            self.last_sample_s = self.clock.now() if self.clock is not None else None

    def set_update_period(self, period_s: float) -> None:
        with self._lock:
            self.update_period_s = period_s
            if self._timer is not None:
                self._timer.cancel()
                self._timer = self.clock.call_every(period_s, self._sample)

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def registers(self) -> bytes:
        """A copy of the 16 registers (for tests and the capture inspector)."""
        with self._lock:
            return bytes(self._regs)

    # -- I2C hooks -------------------------------------------------------------------
    def _nack_if_dead(self) -> None:
        if self.dead:
            raise OSError(_errno.EREMOTEIO, os.strerror(_errno.EREMOTEIO))

    def transaction_start(self) -> None:
        self._nack_if_dead()
        if self.clock is None:
            self._sample()

    def write(self, data: bytes) -> None:
        self._nack_if_dead()
        if not data:
            return  # quick write: ACK only
        with self._lock:
            self._pointer = data[0] % reg.REGISTER_FILE_SIZE
            for value in data[1:]:
                self._write_register(self._pointer, value)
                self._pointer = (self._pointer + 1) % reg.REGISTER_FILE_SIZE

    def read(self, n: int) -> bytes:
        self._nack_if_dead()
        with self._lock:
            if self.clock is not None and self.last_sample_s is not None and self._pointer <= reg.REG_BEARING_WORD:
                self.read_age_sum_s += self.clock.now() - self.last_sample_s
                self.read_age_n += 1
            out = bytearray()
            for _ in range(n):
                value = self._regs[self._pointer]
                if self.torn_reads and self._pointer == reg.REG_BEARING_BYTE:
                    value = self._prev_byte1
                out.append(value)
                self._pointer = (self._pointer + 1) % reg.REGISTER_FILE_SIZE
            return bytes(out)

    # -- writable registers 12..15 ---------------------------------------------------
    def _write_register(self, address: int, value: int) -> None:
        if address < reg.REG_UNLOCK:
            return  # read-only: ignored
        if address < reg.REG_COMMAND:
            expected_index = address - reg.REG_UNLOCK
            if expected_index == 0:
                self._unlock = [value]
            elif len(self._unlock) == expected_index:
                self._unlock.append(value)
            else:
                self._unlock = []
            self._unlocked = tuple(self._unlock) if len(self._unlock) == 3 else None
            return
        self._regs[reg.REG_COMMAND] = value
        unlocked, self._unlocked, self._unlock = self._unlocked, None, []
        if value == reg.CMD_CALIBRATE and unlocked is None:
            self._calibration_point()
        elif unlocked is not None and reg.is_rev14(self.revision):
            self._rev14_command(unlocked, value)

    def deviation_deg(self, true_bearing_deg: float) -> float:
        """The heading-dependent part of the error at a true bearing (no offset, no noise)."""
        out = 0.0
        if self.deviation_amp_deg:
            out += self.deviation_amp_deg * math.sin(math.radians(true_bearing_deg + self.deviation_phase_deg))
        if self.deviation2_amp_deg:
            out += self.deviation2_amp_deg * math.sin(math.radians(2.0 * true_bearing_deg + self.deviation2_phase_deg))
        return out

    def _calibration_point(self) -> None:
        self.calibration_points_deg.append(self.true_bearing_deg)
        if len(self.calibration_points_deg) < 4:
            return
        points, self.calibration_points_deg = self.calibration_points_deg, []
        by_sector = {int(((p + 45.0) % 360.0) // 90.0): p for p in points}
        if set(by_sector) != {0, 1, 2, 3}:
            return
        # each point taken as its cardinal: the one-cycle fit of the four errors (module docstring)
        err = {k: math.remainder(p - 90.0 * k, 360.0) + self.deviation_deg(p) for k, p in by_sector.items()}
        b_fit = 0.5 * (err[1] - err[3])
        c_fit = 0.5 * (err[0] - err[2])
        phase = math.radians(self.deviation_phase_deg)
        b = self.deviation_amp_deg * math.cos(phase) - b_fit  # amp sin(x + phase) = B sin x + C cos x
        c = self.deviation_amp_deg * math.sin(phase) - c_fit
        self.deviation_amp_deg = math.hypot(b, c)
        self.deviation_phase_deg = math.degrees(math.atan2(c, b)) if self.deviation_amp_deg else 0.0
        self.calibrated = True

    def _rev14_command(self, unlocked: tuple[int, ...], value: int) -> None:
        if unlocked == reg.UNLOCK_COMMAND:
            if value in reg.SCAN_PERIOD_S_BY_CMD:
                self.set_update_period(reg.SCAN_PERIOD_S_BY_CMD[value])
            elif value == reg.CMD_RESTORE_FACTORY:
                self.deviation_amp_deg, self.deviation_phase_deg = self._factory_deviation
                self.calibrated = False
        elif unlocked == reg.UNLOCK_ADDRESS and value in reg.ADDRESS_CHOICES_8BIT:
            self._move_to(value >> 1)
