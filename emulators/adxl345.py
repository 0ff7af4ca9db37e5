"""ADXL345 emulator: the register file and FIFO behind an I2C address, and a world-driven source.

:class:`Adxl345Emulator` answers as the part does (register map and bit layouts in
:mod:`firmware_bridge.protocols.adxl345`; figures from the data sheet, Rev. E)::

    bus.attach(0x53, Adxl345Emulator(accel_m_s2=(0.0, 0.0, 9.80665), clock=clock))

* ``accel_m_s2`` is the true specific force in the SENSOR frame, a tuple or a
  zero-argument callable (e.g. :class:`WorldAccelSource`), in m/s^2; at rest
  on a level floor (0, 0, +g).
* Registers: a write message ``[reg, d0, d1, ...]`` sets the pointer and writes
  with auto-increment; read-only registers ignore writes; a read message returns
  bytes from the pointer with auto-increment. Reserved 0x01..0x1C and anything
  past 0x39 read 0 (**assumption**; "do not access" in the data sheet), and the
  pointer wraps from 0xFF to 0x00.
* Sampling: while POWER_CTL's Measure bit is set, one sample every 1/ODR on the
  clock (BW_RATE's rate code), at the instants of an output data clock that runs
  on its own grid from power-up (``origin + k / ODR``, the origin the emulator's
  creation): the first sample is the grid's next instant after Measure is set
  (0 to 1 period; the data sheet's turn-on time, 1.1 ms + 1/ODR, is not modelled).
  When the driver writes thus never moves the instants at which the world is
  asked for its acceleration (a world whose random slips are drawn per step would
  otherwise depend on it).
  Without a clock: in bypass mode a fresh sample at the start of each
  transaction, in the FIFO modes only through :meth:`tick`.
* FIFO (FIFO_CTL): bypass (the data registers hold the newest sample; Overrun
  when a sample replaces one not yet read), FIFO (collects 32 then drops new
  samples: Overrun), stream (holds the newest 32: the oldest is overwritten,
  Overrun), trigger (handled as stream: no trigger event is modelled). In the
  FIFO modes the data registers show the oldest entry and any read message that
  touches DATAX0..DATAZ1 pops it when it ends; an empty FIFO keeps showing the
  last value. Entries counts what the FIFO holds, at most 32: the 33rd value the
  data sheet places in the output filter is not modelled (**assumption**).
  Writing bypass mode empties the FIFO (**assumption**, what drivers rely on).
  Overrun is set when a new sample meets a full FIFO (our reading of "set when
  FIFO is filled": the moment data is lost) and cleared by a data read;
  Watermark is ``entries >= samples`` (in every mode, which gives the reset
  value 0x02 of INT_SOURCE); DATA_READY is "the FIFO holds data"
  (bypass: an unread sample). The true count of lost samples is :attr:`samples_lost`.
* Output: codes rounded to the nearest LSB and clipped at the range
  (DATA_FORMAT's FULL_RES, range and Justify bits), OFSX..OFSZ added at
  15.6 mg/LSB. A format change applies to samples taken after it.

Error model, all off unless configured (``ideal``)::

    g_i = ((1 + scale_error_i) * a_i + bias_m_s2_i) / g  +  noise_i  +  vibration_i  +  ofs_i * 15.6 mg

* ``noise_scale`` = 1 gives the data sheet's typical noise (Table 1, 100 Hz,
  full resolution): 0.75 / 0.75 / 1.1 LSB rms on x / y / z, i.e. 2.9 / 2.9 /
  4.3 mg rms at 3.9 mg/LSB (noise densities 290 / 290 / 430 ug/sqrt(Hz),
  Figure 52); the same in LSB below 100 Hz and x sqrt(2) per doubling above
  ("Noise Performance", p. 33).
* ``vibration_m_s2``: white, per axis (rms), only while ``moving()`` is true:
  the floor and the drive train shaking the body (**assumption**: white at the
  sample rate; real vibration is coloured and aliases into the 50 Hz band).
* The mounting tilt is geometry, not a sensor error: :class:`WorldAccelSource`
  puts gravity through it.

Faults (switches, as the other emulators): ``stuck`` (samples keep coming at the
ODR with the codes frozen at their last value), ``dead`` (NACK: every message
raises EREMOTEIO), ``garbage`` (every read message returns random bytes;
nothing is popped or cleared). :meth:`power_cycle` resets the registers
(standby, bypass, FIFO empty) as a brown-out does.
"""

from __future__ import annotations

import errno as _errno
import math
import os
import random
import threading
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from emulators.i2c import I2cDevice
from firmware_bridge.devices.adxl345 import mounting_matrix
from firmware_bridge.protocols import adxl345 as reg

__all__ = ["Adxl345Emulator", "WorldAccelSource", "NOISE_LSB_RMS_100HZ", "NOISE_DENSITY_UG_RTHZ", "tilt_matrix"]

G = reg.STANDARD_GRAVITY_M_S2
#: typical noise at 100 Hz ODR, full resolution (Table 1): x, y, z in LSB rms (LSB = 1/256 g)
NOISE_LSB_RMS_100HZ = (0.75, 0.75, 1.1)
#: typical noise density (Figure 52): x, y, z in ug/sqrt(Hz) (for reference; the model uses the rms above)
NOISE_DENSITY_UG_RTHZ = (290.0, 290.0, 430.0)
_DATA = range(reg.REG_DATAX0, reg.REG_DATAX0 + reg.DATA_BLOCK_LEN)
_WRITABLE = frozenset(r.address for r in reg.REGISTERS if r.access == "RW")

Vec3 = tuple[float, float, float]
Source = Vec3 | Sequence[float] | Callable[[], Sequence[float]]


def _vec3(value: Sequence[float] | float, name: str) -> Vec3:
    if isinstance(value, int | float):
        return (float(value),) * 3  # type: ignore[return-value]
    out = tuple(float(v) for v in value)
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be three finite numbers (x, y, z), got {value!r}")
    return out  # type: ignore[return-value]


class Adxl345Emulator(I2cDevice):
    def __init__(self, accel_m_s2: Source = (0.0, 0.0, G), *, clock: Any = None, seed: int = 0,
                 bias_m_s2: Sequence[float] = (0.0, 0.0, 0.0), scale_error: Sequence[float] | float = 0.0,
                 noise_scale: float = 0.0, vibration_m_s2: Sequence[float] = (0.0, 0.0, 0.0),
                 moving: Callable[[], bool] | None = None) -> None:
        super().__init__()
        if callable(accel_m_s2):
            self._truth: Callable[[], Sequence[float]] = accel_m_s2
        else:
            fixed = _vec3(accel_m_s2, "accel_m_s2")
            self._truth = lambda: fixed
        if not (math.isfinite(noise_scale) and noise_scale >= 0):
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale!r}")
        self.clock = clock
        self.bias_m_s2 = _vec3(bias_m_s2, "bias_m_s2")
        self.scale_error = _vec3(scale_error, "scale_error")
        self.noise_scale = float(noise_scale)
        self.vibration_m_s2 = _vec3(vibration_m_s2, "vibration_m_s2")
        self.moving = moving
        self._rng = random.Random(seed)
        self.stuck = False
        self.dead = False
        self.garbage = False
        self._lock = threading.RLock()
        self._timer: Any = None
        #: the output data clock's origin: it runs on its own grid from power-up, measure gates it
        self._odr_origin_s = clock.now() if clock is not None else 0.0
        self.samples = 0  # samples taken
        self.samples_lost = 0  # samples overwritten (stream) or dropped (FIFO mode) unread: the truth
        self.sample_times_s: deque[float] = deque(maxlen=4096)  # when each of the last samples was taken
        self._reset_state()

    # -- state -------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self._format_cache: tuple[int, reg.DataFormat] | None = None
        self._regs = bytearray(reg.RESET_VALUES)
        self._pointer = 0
        self._fifo: deque[tuple[int, int, int]] = deque()
        self._hold: tuple[int, int, int] = (0, 0, 0)  # what the data registers show when nothing is queued
        self._unread = False  # bypass: the data registers hold a sample not read yet
        self._overrun = False
        self._last_codes: tuple[int, int, int] | None = None
        self._touched_data = False

    def power_cycle(self) -> None:
        """A brown-out: every register back to its reset value, the FIFO empty, sampling stopped."""
        with self._lock:
            self._stop_timer()
            self._reset_state()

    def close(self) -> None:
        with self._lock:
            self._stop_timer()

    @property
    def format(self) -> reg.DataFormat:
        raw = self._regs[reg.REG_DATA_FORMAT]
        cached = self._format_cache
        if cached is None or cached[0] != raw:  # decoded once per distinct register value
            cached = self._format_cache = (raw, reg.DataFormat.decode(raw))
        return cached[1]

    @property
    def fifo_mode(self) -> int:
        return self._regs[reg.REG_FIFO_CTL] >> 6

    @property
    def measuring(self) -> bool:
        return bool(self._regs[reg.REG_POWER_CTL] & reg.POWER_MEASURE)

    @property
    def rate_hz(self) -> float:
        return reg.RATE_HZ_BY_CODE[self._regs[reg.REG_BW_RATE] & 0x0F]

    @property
    def fifo_entries(self) -> int:
        with self._lock:
            return len(self._fifo)

    def registers(self) -> bytes:
        """The stored register file 0x00..0x39 (computed registers as a read would return them)."""
        with self._lock:
            return bytes(self._read_register(a, peek=True) for a in range(reg.REGISTER_FILE_SIZE))

    # -- the model ------------------------------------------------------------------------------
    def noise_g_rms(self) -> Vec3:
        """Per-axis noise of one sample at the current ODR (g rms), ``noise_scale`` times the typical."""
        factor = self.noise_scale * math.sqrt(max(1.0, self.rate_hz / 100.0)) / reg.LSB_PER_G_FULL_RES
        return tuple(n * factor for n in NOISE_LSB_RMS_100HZ)  # type: ignore[return-value]

    def measured_g(self) -> Vec3:
        """One draw of the error model (advances the random generator), in g, before quantization."""
        a = tuple(float(v) for v in self._truth())
        if len(a) != 3:
            raise ValueError(f"the accel source must give three numbers (x, y, z), got {a!r}")
        out = [((1.0 + s) * ai + b) / G for ai, s, b in zip(a, self.scale_error, self.bias_m_s2)]
        if self.noise_scale:
            for i, sigma in enumerate(self.noise_g_rms()):
                out[i] += self._rng.gauss(0.0, sigma)
        if any(self.vibration_m_s2) and self.moving is not None and self.moving():
            for i, sigma in enumerate(self.vibration_m_s2):
                out[i] += self._rng.gauss(0.0, sigma) / G
        ofs = self._regs[reg.REG_OFSX:reg.REG_OFSX + 3]
        for i, o in enumerate(ofs):
            out[i] += (o - 256 if o & 0x80 else o) * reg.OFFSET_G_PER_LSB
        return out[0], out[1], out[2]

    def _sample(self) -> None:
        with self._lock:
            if not self.measuring:
                return
            if self.stuck and self._last_codes is not None:
                codes = self._last_codes
            else:
                fmt = self.format
                lo, hi = reg.code_limits(fmt)
                k = fmt.lsb_per_g
                gx, gy, gz = self.measured_g()  # rounded to the nearest code, clipped at the range
                codes = (max(lo, min(hi, round(gx * k))), max(lo, min(hi, round(gy * k))),
                         max(lo, min(hi, round(gz * k))))
            self._last_codes = codes
            self.samples += 1
            if self.clock is not None:
                self.sample_times_s.append(self.clock.now())
            mode = self.fifo_mode
            fifo = self._fifo
            if mode == reg.FIFO_BYPASS:
                if self._unread:
                    self._overrun = True
                    self.samples_lost += 1
                self._hold = codes
                self._unread = True
            elif len(fifo) >= reg.FIFO_DEPTH:
                self._overrun = True
                self.samples_lost += 1
                if mode != reg.FIFO_FIFO:  # stream / trigger: the oldest goes
                    fifo.popleft()
                    fifo.append(codes)
            else:
                fifo.append(codes)

    def tick(self, n: int = 1) -> None:
        """Take ``n`` samples now (for use without a clock)."""
        for _ in range(n):
            self._sample()

    # -- timing -----------------------------------------------------------------------------------
    def _stop_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _restart_timer(self) -> None:
        """Sample at the ODR from the next instant of the output data clock's grid (``origin + k / ODR``,
        the origin at power-up): when the driver writes POWER_CTL or BW_RATE does not move the
        sample instants, only which of them are taken (and so neither what the world is asked when)."""
        self._stop_timer()
        if self.clock is not None and self.measuring:
            period = 1.0 / self.rate_hz
            k = math.floor((self.clock.now() - self._odr_origin_s) / period + 1e-6) + 1
            self._timer = self.clock.call_every(period, self._sample, first_s=self._odr_origin_s + k * period)

    # -- registers ----------------------------------------------------------------------------------
    def _shown(self) -> tuple[int, int, int]:
        if self.fifo_mode != reg.FIFO_BYPASS and self._fifo:
            return self._fifo[0]
        return self._hold

    def _read_register(self, address: int, *, peek: bool = False) -> int:
        if address == reg.REG_INT_SOURCE:
            queued = self._unread if self.fifo_mode == reg.FIFO_BYPASS else bool(self._fifo)
            # entries >= Samples, in every mode: at reset (bypass, Samples 0, empty) this gives the
            # data sheet's reset value 0x02 of INT_SOURCE
            watermark = len(self._fifo) >= self._regs[reg.REG_FIFO_CTL] & 0x1F
            return ((reg.INT_DATA_READY if queued else 0) | (reg.INT_WATERMARK if watermark else 0)
                    | (reg.INT_OVERRUN if self._overrun else 0))
        if address in _DATA:
            if not peek:
                self._touched_data = True
            return reg.encode_xyz(self._shown(), self.format)[address - reg.REG_DATAX0]
        if address == reg.REG_FIFO_STATUS:
            return 0 if self.fifo_mode == reg.FIFO_BYPASS else len(self._fifo)
        return self._regs[address] if address < reg.REGISTER_FILE_SIZE else 0

    def _write_register(self, address: int, value: int) -> None:
        if address not in _WRITABLE:
            return  # read-only or reserved: ignored
        old = self._regs[address]
        self._regs[address] = value
        if address == reg.REG_FIFO_CTL and value >> 6 == reg.FIFO_BYPASS:
            self._fifo.clear()
        elif address == reg.REG_POWER_CTL and (old ^ value) & reg.POWER_MEASURE:
            self._restart_timer()
        elif address == reg.REG_BW_RATE and (old ^ value) & 0x0F and self.measuring:
            self._restart_timer()

    def _data_read_done(self) -> None:
        """A read message touched the data registers: pop one entry (FIFO modes), clear the flags."""
        self._touched_data = False
        if self.fifo_mode == reg.FIFO_BYPASS:
            self._unread = False
        elif self._fifo:
            self._hold = self._fifo.popleft()
        self._overrun = False

    # -- I2C hooks ----------------------------------------------------------------------------------
    def _nack_if_dead(self) -> None:
        if self.dead:
            raise OSError(_errno.EREMOTEIO, os.strerror(_errno.EREMOTEIO))

    def transaction_start(self) -> None:
        self._nack_if_dead()
        if self.clock is None and self.fifo_mode == reg.FIFO_BYPASS:
            self._sample()

    def write(self, data: bytes) -> None:
        self._nack_if_dead()
        if not data:
            return  # quick write: ACK only
        with self._lock:
            self._pointer = data[0]
            for value in data[1:]:
                self._write_register(self._pointer, value)
                self._pointer = (self._pointer + 1) & 0xFF

    def read(self, n: int) -> bytes:
        self._nack_if_dead()
        with self._lock:
            if self.garbage:
                return bytes(self._rng.getrandbits(8) for _ in range(n))
            pointer = self._pointer
            if pointer == reg.REG_DATAX0 and n == reg.DATA_BLOCK_LEN:  # one sample: the hot path of a drain
                out = bytearray(reg.encode_xyz(self._shown(), self.format))
                self._pointer = pointer + n
                self._touched_data = True
            else:
                out = bytearray()
                for _ in range(n):
                    out.append(self._read_register(self._pointer))
                    self._pointer = (self._pointer + 1) & 0xFF
            if self._touched_data:
                self._data_read_done()
            return bytes(out)


def tilt_matrix(roll_rad: float, pitch_rad: float) -> tuple[Vec3, Vec3, Vec3]:
    """``R_y(pitch) @ R_x(roll)``: a sensor tilted by ``roll`` about body x, then ``pitch`` about body y."""
    cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    return ((cp, sp * sr, sp * cr), (0.0, cr, -sr), (-sp, cp * sr, cp * cr))


def _matmul(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> tuple[Vec3, Vec3, Vec3]:
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))  # type: ignore[return-value]


class WorldAccelSource:
    """The specific force at the sensor's mounting point, in the sensor frame, from the world's truth.

    ``world`` is anything with ``truth_now()`` giving ``t_s, x_m, y_m, theta_rad,
    v_m_s, omega_rad_s`` (:class:`emulators.world.World`). Each call (the
    emulator calls once per sample) takes the true pose now and returns::

        p_k = (x, y) + R(theta) (rx, ry)                  the mounting point in the map frame
        a   = second difference of p over the last three calls (non-uniform steps allowed),
              in the body frame at the middle instant:   a_body = R(theta_(k-1))^T a_map
        f_body   = (a_body_x, a_body_y, +g)                 level floor: no vertical motion
        f_sensor = (R_tilt @ R_mount)^T f_body

    Differencing the true positions (slip and bumps included, which the wheel
    speeds do not show) is what makes the double integral of the samples equal
    the mounting point's true displacement. For a rigid body it gives, up to
    O((omega dt)^2), the textbook terms at the lever arm ``r``::

        a_body = (dv/dt - alpha ry - omega^2 rx,   v omega + alpha rx - omega^2 ry)

    The value describes the middle instant, one call (one output data period)
    before the sample's time. Before three calls it is gravity alone (the robot
    starts at rest). ``R_mount`` is the nominal sensor-to-body axis mapping (the
    driver's ``mounting``); ``R_tilt`` = :func:`tilt_matrix` (``tilt_rad`` = roll,
    pitch) is the small mounting error the driver does not know: at rest
    ``f_sensor_body = (-g sin(pitch), g cos(pitch) sin(roll), g cos(pitch) cos(roll))``.
    """

    def __init__(self, world: Any, *, lever_arm_m: Sequence[float] = (0.0, 0.0, 0.0),
                 mounting: str | Sequence[Sequence[float]] = "x,y,z", tilt_rad: Sequence[float] = (0.0, 0.0),
                 gravity_m_s2: float = G, moving_speed_m_s: float = 1e-3) -> None:
        arm = tuple(float(v) for v in lever_arm_m)
        if len(arm) not in (2, 3) or not all(math.isfinite(v) for v in arm):
            raise ValueError(f"lever_arm_m must be (x, y) or (x, y, z) in metres, got {lever_arm_m!r}")
        tilt = tuple(float(v) for v in tilt_rad)
        if len(tilt) != 2 or not all(math.isfinite(v) for v in tilt):
            raise ValueError(f"tilt_rad must be (roll, pitch), got {tilt_rad!r}")
        self.world = world
        self.lever_arm_m = arm
        self.gravity_m_s2 = float(gravity_m_s2)
        self.moving_speed_m_s = moving_speed_m_s
        r_true = _matmul(tilt_matrix(*tilt), mounting_matrix(mounting))
        self._rt = tuple(tuple(r_true[j][i] for j in range(3)) for i in range(3))  # transpose: body -> sensor
        self._hist: deque[tuple[float, float, float, float]] = deque(maxlen=3)
        self._last: Vec3 = self._to_sensor(0.0, 0.0)
        self._speed = 0.0
        self._rate = 0.0

    def _to_sensor(self, ax: float, ay: float) -> Vec3:
        f = (ax, ay, self.gravity_m_s2)
        rt = self._rt
        return (rt[0][0] * f[0] + rt[0][1] * f[1] + rt[0][2] * f[2],
                rt[1][0] * f[0] + rt[1][1] * f[1] + rt[1][2] * f[2],
                rt[2][0] * f[0] + rt[2][1] * f[1] + rt[2][2] * f[2])

    def body_acceleration_m_s2(self) -> tuple[float, float]:
        """The planar acceleration of the mounting point in the body frame from the last three calls."""
        if len(self._hist) < 3:
            return 0.0, 0.0
        (t0, x0, y0, _), (t1, x1, y1, th1), (t2, x2, y2, _) = self._hist
        d01, d12 = t1 - t0, t2 - t1
        ax = ((x2 - x1) / d12 - (x1 - x0) / d01) / (0.5 * (t2 - t0))
        ay = ((y2 - y1) / d12 - (y1 - y0) / d01) / (0.5 * (t2 - t0))
        c, s = math.cos(th1), math.sin(th1)
        return c * ax + s * ay, -s * ax + c * ay

    def __call__(self) -> Vec3:
        truth = self.world.truth_now()
        t = float(truth.t_s)
        self._speed, self._rate = float(truth.v_m_s), float(truth.omega_rad_s)
        if self._hist and t <= self._hist[-1][0]:
            return self._last  # called twice at one instant: the same value
        th = float(truth.theta_rad)
        rx, ry = self.lever_arm_m[0], self.lever_arm_m[1]
        c, s = math.cos(th), math.sin(th)
        self._hist.append((t, truth.x_m + c * rx - s * ry, truth.y_m + s * rx + c * ry, th))
        self._last = self._to_sensor(*self.body_acceleration_m_s2())
        return self._last

    def moving(self) -> bool:
        """The robot moves (for the emulator's vibration): speed or turn rate at the last call."""
        return abs(self._speed) > self.moving_speed_m_s or abs(self._rate) > self.moving_speed_m_s
