"""ADXL345 accelerometer driver: FIFO drained each poll -> timestamped :class:`AccelSample` in the body frame.

Start-up (:meth:`Adxl345.start`), register values from :mod:`firmware_bridge.protocols.adxl345`::

    read  DEVID (0x00)                      must be 0xE5, else a clear error naming bus and address
    write POWER_CTL   = 0x00                standby while configuring
    write BW_RATE     = 0x0A | 0x0B         100 | 200 Hz, normal power
    write DATA_FORMAT = 0x08 | range        full resolution (3.9 mg/LSB), right-justified, +-2/4/8/16 g
    write OFSX..OFSZ  = 0, 0, 0             one 3-byte write, auto-increment
    write INT_ENABLE  = 0x00                no interrupts: the bridge polls
    write FIFO_CTL    = 0x00, then 0x80 | watermark     bypass (empties the FIFO), then stream mode
    write POWER_CTL   = 0x08                measure
    read  0x2C..0x31 and FIFO_CTL back      a configuration that did not stick is an error

Why 100 or 200 Hz only: the data sheet recommends 800 Hz only with a bus of
400 kHz or more and scales the other rates with the bus speed, so a 100 kHz I2C
bus (the CMPS03's speed) carries up to 200 Hz. The FIFO's 32 entries last 320 ms
at 100 Hz and 160 ms at 200 Hz: a 10 Hz poll has 3.2x and 1.6x headroom.

One :meth:`Adxl345.poll` drains the FIFO so that no sample is lost or read twice::

    read FIFO_STATUS (0x39)                       n = Entries (0..32)
    if n == 32: read INT_SOURCE (0x30)            before the drain: reading the data clears Overrun
    n times: read 6 bytes at DATAX0 (0x32)        each read pops one entry, oldest first

Exactly ``n`` entries are read, never "until empty": a sample landing during the
drain stays for the next poll. Timestamps: the newest of the ``n`` is stamped
with the time FIFO_STATUS was read, each older one one output data period
earlier (``t_i = t_read - (n - 1 - i) / rate_hz``). Its true instant lies up to
one period before its stamp (0..10 ms at 100 Hz; the part's own filter delay is
not in the data sheet), and the stamps of successive polls stay strictly
increasing (a stamp that would not is nudged and counted in ``stamp_clamped``,
which only a drifting ODR clock can cause).

Overrun (stream mode: the oldest entry is overwritten, data lost): seen when the
FIFO is full and the OVERRUN bit is set; how many were lost is estimated from
the elapsed time since the newest sample of the previous drain,
``round((t_read - t_last) * rate_hz) - n`` (at least 1; +-1 sample). Counted in
``stats["overruns"]`` (episodes) and ``stats["samples_lost"]``, and the sample
``counter`` skips them, so a consumer sees the gap.

Bus errors never leave :meth:`poll`: they are counted by reason (``no_device``,
``timeout``, ``bus_error``), the next attempts back off exponentially, and
:attr:`stale` says when no good sample arrived within ``stale_after_s``. A
FIFO_STATUS or data block a working part cannot send (entries above 32, codes
outside the resolution) is ``bad_data``. When the FIFO stays empty for
``stale_after_s``, the configuration is read back; a part that lost it (a
brown-out resets the registers to standby) is configured again (``reconfigured``).

Readers and replay: :meth:`Adxl345.service` is what the station's reader calls
(:meth:`start` until the part answers, counted in ``stats["start_failed"]`` with
the bus errors' back-off, then :meth:`poll`); :meth:`Adxl345.read_once` makes
exactly one bus read of that same conversation, for a replay that has one
recorded read per record, so both give the same samples and counters.

Body frame: x forward, y left, z up (the bridge's convention). ``mounting`` maps
the sensor's axes to it: a string of three signed sensor axes, one per body axis
(``"x,y,z"`` = aligned; ``"-y,x,z"`` = sensor turned 90 deg: body x = -sensor y),
or a 3x3 rotation matrix ``R`` with ``body = R @ sensor``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Generator, Sequence
from typing import Any

from firmware_bridge.devices.samples import AccelSample
from firmware_bridge.errors import (
    BusTimeout,
    DecodeError,
    DeviceError,
    DeviceNotResponding,
    TransportError,
    translate_bus_errno,
)
from firmware_bridge.protocols import adxl345 as reg

__all__ = ["Adxl345", "RATES_HZ", "mounting_matrix"]

log = logging.getLogger(__name__)

RATES_HZ = (100.0, 200.0)
Matrix = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def mounting_matrix(spec: str | Sequence[Sequence[float]]) -> Matrix:
    """``"x,y,z"`` / ``"-y,x,z"`` or a 3x3 rotation -> ``R`` with ``body = R @ sensor`` (validated)."""
    if isinstance(spec, str):
        parts = [p.strip().lower() for p in spec.split(",")]
        rows: list[list[float]] = []
        for p in parts:
            sign = -1.0 if p.startswith("-") else 1.0
            axis = p.lstrip("+-")
            if axis not in ("x", "y", "z"):
                raise ValueError(f"mounting {spec!r}: each entry must be a signed sensor axis (x, -y, ...)")
            row = [0.0, 0.0, 0.0]
            row["xyz".index(axis)] = sign
            rows.append(row)
        if len(rows) != 3:
            raise ValueError(f"mounting {spec!r} needs three entries (body x, y, z)")
    else:
        rows = [[float(v) for v in row] for row in spec]
        if len(rows) != 3 or any(len(r) != 3 for r in rows):
            raise ValueError("mounting matrix must be 3x3")
    for i in range(3):
        for j in range(3):
            dot = sum(rows[i][k] * rows[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                raise ValueError(f"mounting {spec!r} is not a rotation (rows not orthonormal)")
    det = (rows[0][0] * (rows[1][1] * rows[2][2] - rows[1][2] * rows[2][1])
           - rows[0][1] * (rows[1][0] * rows[2][2] - rows[1][2] * rows[2][0])
           + rows[0][2] * (rows[1][0] * rows[2][1] - rows[1][1] * rows[2][0]))
    if det < 0:
        raise ValueError(f"mounting {spec!r} is a reflection (determinant -1), not a rotation")
    return tuple(tuple(r) for r in rows)  # type: ignore[return-value]


class Adxl345:
    """Driver for one ADXL345 on an :class:`~firmware_bridge.transport.i2c.I2cBus`."""

    def __init__(self, bus: Any, clock: Any, *, address: int = reg.ADDRESS_ALT_LOW, port_name: str = "i2c-1",
                 rate_hz: float = 100.0, range_g: int = 4, watermark: int = 16, stale_after_s: float = 0.5,
                 mounting: str | Sequence[Sequence[float]] = "x,y,z", stuck: Any = None,
                 backoff_s: float = 0.1, max_backoff_s: float = 2.0) -> None:
        if address not in reg.ADDRESSES:
            raise ValueError(f"ADXL345 address must be 0x53 (ALT ADDRESS low) or 0x1d (high), got {address!r}")
        if float(rate_hz) not in RATES_HZ:
            raise ValueError(f"rate_hz must be 100 or 200 (the rates a 100 kHz I2C bus carries), got {rate_hz!r}")
        if range_g not in reg.RANGES_G:
            raise ValueError(f"range_g must be one of {reg.RANGES_G}, got {range_g!r}")
        if not 0 <= watermark <= 31:
            raise ValueError(f"watermark must be 0..31 FIFO entries, got {watermark!r}")
        if not stale_after_s > 0 or not 0 < backoff_s <= max_backoff_s:
            raise ValueError("need stale_after_s > 0 and 0 < backoff_s <= max_backoff_s")
        self.bus = bus
        self.clock = clock
        self.address = address
        self.port_name = port_name
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.range_g = range_g
        self.watermark = watermark
        self.stale_after_s = stale_after_s
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.mounting = mounting_matrix(mounting)
        self.stuck = stuck  # a runtime.watchdogs.StuckDetector, fed the raw (x, y, z) codes of every sample
        self.format = reg.DataFormat(range_g=range_g, full_res=True)
        self._lo, self._hi = reg.code_limits(self.format)
        k = reg.STANDARD_GRAVITY_M_S2 / self.format.lsb_per_g
        self._m = tuple(tuple(k * v for v in row) for row in self.mounting)  # counts -> body m/s^2
        self._written = {reg.REG_BW_RATE: reg.bw_rate(self.rate_hz), reg.REG_DATA_FORMAT: self.format.encode(),
                         reg.REG_FIFO_CTL: reg.fifo_ctl(reg.FIFO_STREAM, watermark),
                         reg.REG_POWER_CTL: reg.power_ctl(measure=True)}
        self.stats: Counter[str] = Counter()
        self.latest: AccelSample | None = None
        self.last_error: Exception | None = None
        self.started = False
        self._counter = 0
        self._last_stamp_s = -math.inf
        self._last_check_s = -math.inf
        self._failures = 0
        self._next_try_ns = 0
        self._job: Generator[None, None, list[AccelSample]] | None = None  # a replay's conversation in progress

    # -- helpers -------------------------------------------------------------------------
    @property
    def where(self) -> str:
        return f"0x{self.address:02x} on {self.port_name}"

    def _translate(self, exc: OSError) -> TransportError:
        if isinstance(exc, TransportError):
            return exc
        return translate_bus_errno(exc, port=self.port_name, address=self.address)

    def _call(self, fn: Any, *args: Any) -> Any:
        try:
            return fn(self.address, *args)
        except OSError as exc:
            raise self._translate(exc) from exc

    def _count_failure(self, exc: OSError) -> None:
        error = self._translate(exc)
        self.last_error = error
        if isinstance(error, DeviceNotResponding):
            self.stats["no_device"] += 1
        elif isinstance(error, BusTimeout):
            self.stats["timeout"] += 1
        else:
            self.stats["bus_error"] += 1

    def _back_off(self, now_ns: int) -> None:
        self._failures += 1
        delay_s = min(self.backoff_s * 2 ** (self._failures - 1), self.max_backoff_s)
        self._next_try_ns = now_ns + int(round(delay_s * 1e9))

    # -- start-up --------------------------------------------------------------------------
    # Every bus conversation is a *job*: a generator that performs exactly one bus READ per resumption
    # (the writes before a read go with it), so that a replay, which has one recorded read per record,
    # steps it read by read (:meth:`read_once`) while a live poll runs it to the end in one call. The
    # state changes are the same either way. A job yields just before each read but its first.
    def start(self) -> None:
        """Check DEVID, then configure (module docstring). Raises with the bus and address named."""
        _finish(self._start_job())

    def _start_job(self) -> Generator[None, None, None]:
        try:
            devid = self._call(self.bus.read_byte_data, reg.REG_DEVID)
        except DeviceNotResponding as exc:
            self.stats["no_device"] += 1
            raise DeviceNotResponding(f"no ADXL345 at {self.where} (nothing acknowledges)", port=self.port_name,
                                      errno=exc.errno) from exc
        if devid != reg.DEVID_VALUE:
            shown = f"0x{devid:02x}" if isinstance(devid, int) and not isinstance(devid, bool) else repr(devid)
            raise DeviceError(f"no ADXL345 at {self.where}: DEVID (register 0x00) reads {shown}, expected 0xe5 "
                              "(another device at this address, or a wrong address)")
        yield from self._configure_job()
        self.started = True

    def _configure_job(self) -> Generator[None, None, None]:
        w = self._written
        write = self.bus.write_byte_data
        yield  # the writes go with the read-back's first read
        self._call(write, reg.REG_POWER_CTL, reg.power_ctl(measure=False))
        self._call(write, reg.REG_BW_RATE, w[reg.REG_BW_RATE])
        self._call(write, reg.REG_DATA_FORMAT, w[reg.REG_DATA_FORMAT])
        self._call(self.bus.write_i2c_block_data, reg.REG_OFSX, [0, 0, 0])
        self._call(write, reg.REG_INT_ENABLE, 0)
        self._call(write, reg.REG_FIFO_CTL, reg.fifo_ctl(reg.FIFO_BYPASS))
        self._call(write, reg.REG_FIFO_CTL, w[reg.REG_FIFO_CTL])
        self._call(write, reg.REG_POWER_CTL, w[reg.REG_POWER_CTL])
        problem = yield from self._config_problem_job(first_yield=False)
        if problem:
            raise DeviceError(f"ADXL345 at {self.where}: the configuration did not stick: {problem}")
        now_s = self.clock.now()
        self._last_stamp_s = max(self._last_stamp_s, now_s)  # the FIFO is empty now: nothing older is to come
        self._last_check_s = now_s
        self.stats["configured"] += 1

    def _config_problem_job(self, *, first_yield: bool = True) -> Generator[None, None, str | None]:
        if first_yield:
            yield
        block = self._call(self.bus.read_i2c_block_data, reg.REG_BW_RATE, 6)  # 0x2C..0x31
        yield
        fifo = self._call(self.bus.read_byte_data, reg.REG_FIFO_CTL)
        got = {reg.REG_BW_RATE: block[0], reg.REG_POWER_CTL: block[1], reg.REG_DATA_FORMAT: block[5],
               reg.REG_FIFO_CTL: fifo}
        for address, value in self._written.items():
            if got[address] != value:
                name = reg.REGISTER_BY_ADDRESS[address].name
                return f"{name} reads {got[address]!r}, wrote 0x{value:02x}"
        return None

    # -- state ----------------------------------------------------------------------------
    @property
    def stale(self) -> bool:
        return self.latest is None or self.clock.now() - self.latest.t_s > self.stale_after_s

    @property
    def is_stuck(self) -> bool:
        return self.stuck is not None and bool(self.stuck.stuck)

    # -- the poll ---------------------------------------------------------------------------
    def poll(self) -> list[AccelSample]:
        """Drain the FIFO (module docstring); [] when empty, backing off, or the bus failed."""
        if not self.started:
            raise DeviceError(f"ADXL345 at {self.where}: start() it before polling")
        now_ns = self.clock.now_ns()
        if now_ns < self._next_try_ns:
            return []
        return _finish(self._poll_job(now_ns))

    def service(self) -> list[AccelSample]:
        """What a reader calls periodically: :meth:`poll`, or, until the part answers and is configured,
        :meth:`start` (its failures counted in ``stats["start_failed"]``, :attr:`last_error`, and
        retried with the same back-off as bus errors). Never raises a bus or device error."""
        if self.started:
            return self.poll()
        now_ns = self.clock.now_ns()
        if now_ns < self._next_try_ns:
            return []
        return _finish(self._guarded_start_job(now_ns))

    def read_once(self) -> list[AccelSample]:
        """One bus read of the conversation :meth:`service` would have (the replay of a capture: one
        call per recorded read at this address). The samples of a drain come with its last read."""
        job = self._job
        if job is None:
            now_ns = self.clock.now_ns()
            job = self._job = self._poll_job(now_ns) if self.started else self._guarded_start_job(now_ns)
        try:
            next(job)
        except StopIteration as stop:
            self._job = None
            return stop.value or []
        return []

    def _guarded_start_job(self, now_ns: int) -> Generator[None, None, list[AccelSample]]:
        try:
            yield from self._start_job()
        except (DeviceError, TransportError) as exc:  # bus errors come translated (_call)
            self.stats["start_failed"] += 1
            if isinstance(exc, TransportError) and not isinstance(exc, DeviceNotResponding):
                self._count_failure(exc)  # (a NACK on DEVID is counted where it is raised)
            if str(exc) != str(self.last_error):
                log.warning("%s; retrying", exc)
            self.last_error = exc
            self._back_off(now_ns)
        else:
            self._failures = 0
        return []

    def _poll_job(self, now_ns: int) -> Generator[None, None, list[AccelSample]]:
        bus, address, clock = self.bus, self.address, self.clock
        self.stats["polls"] += 1
        try:
            status = bus.read_byte_data(address, reg.REG_FIFO_STATUS)
        except OSError as exc:
            self._count_failure(exc)
            self._back_off(now_ns)
            return []
        t_read = clock.now()
        self._failures = 0
        try:
            n = reg.decode_fifo_status(status).entries
        except DecodeError as exc:
            self.last_error = DecodeError(f"ADXL345 at {self.where}: {exc}")
            self.stats["bad_data"] += 1
            return []
        if n == 0:
            self.stats["empty_polls"] += 1
            yield from self._check_config_job(t_read)
            return []
        lost = 0
        if n >= reg.FIFO_DEPTH:
            yield
            if self._overrun_flag():
                lost = max(1, round((t_read - self._last_stamp_s) * self.rate_hz) - n)
                self.stats["overruns"] += 1
                self.stats["samples_lost"] += lost
        self._counter += lost
        return (yield from self._drain_job(n, t_read))

    def _overrun_flag(self) -> bool:
        """INT_SOURCE's Overrun bit (True when it cannot be read: a full FIFO may have overrun)."""
        try:
            source = self.bus.read_byte_data(self.address, reg.REG_INT_SOURCE)
        except OSError as exc:
            self._count_failure(exc)
            return True
        return not isinstance(source, int) or bool(source & reg.INT_OVERRUN)

    def _drain_job(self, n: int, t_read: float) -> Generator[None, None, list[AccelSample]]:
        read_block = self.bus.read_i2c_block_data
        address, period = self.address, self.period_s
        lo, hi = self._lo, self._hi
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self._m
        stuck = self.stuck
        out: list[AccelSample] = []
        for i in range(n):
            yield
            try:
                data = read_block(address, reg.REG_DATAX0, reg.DATA_BLOCK_LEN)
            except OSError as exc:  # the rest stays in the FIFO for the next poll
                self._count_failure(exc)
                break
            counter = self._counter
            self._counter += 1
            ok = False
            if type(data) is list and len(data) == 6:
                # what smbus2 returns, decoded inline (a hot path: every sample); right-justified codes
                # must be sign-extended within the resolution, checked as decode_xyz does
                b0, b1, b2, b3, b4, b5 = data
                if type(b0) is int and type(b1) is int and type(b2) is int and type(b3) is int \
                        and type(b4) is int and type(b5) is int and 0 <= min(data) and max(data) <= 255:
                    x, y, z = b0 | b1 << 8, b2 | b3 << 8, b4 | b5 << 8
                    x, y, z = x - (x >> 15 << 16), y - (y >> 15 << 16), z - (z >> 15 << 16)
                    ok = lo <= x <= hi and lo <= y <= hi and lo <= z <= hi
            if not ok:
                try:
                    x, y, z = reg.decode_xyz(data, self.format)
                except (DecodeError, TypeError, ValueError) as exc:
                    self.last_error = DecodeError(f"ADXL345 at {self.where}: {exc}")
                    self.stats["bad_data"] += 1
                    continue
            t_s = t_read - (n - 1 - i) * period
            if t_s <= self._last_stamp_s:
                t_s = self._last_stamp_s + 1e-6
                self.stats["stamp_clamped"] += 1
            self._last_stamp_s = t_s
            sample = AccelSample(t_s, m00 * x + m01 * y + m02 * z, m10 * x + m11 * y + m12 * z,
                                 m20 * x + m21 * y + m22 * z, (x, y, z), counter,
                                 x in (lo, hi) or y in (lo, hi) or z in (lo, hi))
            if stuck is not None:
                stuck.observe(t_s, sample.counts)
            out.append(sample)
        if out:
            self.latest = out[-1]
            self.stats["ok"] += len(out)
        return out

    def _check_config_job(self, t_read: float) -> Generator[None, None, None]:
        """FIFO empty for stale_after_s: read the configuration back; configure again if it was lost."""
        newest = self.latest.t_s if self.latest is not None else self._last_check_s
        if t_read - max(newest, self._last_check_s) <= self.stale_after_s:
            return
        self._last_check_s = t_read
        try:
            problem = yield from self._config_problem_job()
            if problem:
                self.last_error = DeviceError(f"ADXL345 at {self.where}: configuration lost ({problem})")
                yield from self._configure_job()
                self.stats["reconfigured"] += 1
        except (OSError, DeviceError, TypeError, IndexError) as exc:
            if isinstance(exc, OSError):
                self._count_failure(exc)
            else:
                self.last_error = exc
                self.stats["bad_data"] += 1

    def __repr__(self) -> str:
        return f"Adxl345({self.where}, rate_hz={self.rate_hz:g}, range_g={self.range_g})"


def _finish(job: Generator[None, None, Any]) -> Any:
    """Run a job to its end (the live way: every read at once) and return its value."""
    try:
        while True:
            next(job)
    except StopIteration as stop:
        return stop.value
