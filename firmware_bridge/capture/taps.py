"""Transport taps: wrap a byte stream, an I2C bus or a CAN bus and record its traffic.

Like pyserial's ``spy://``, a tap is the transport with a recorder in between;
the driver above cannot tell the difference. Every record goes to a
:class:`~firmware_bridge.capture.writer.CaptureWriter` (which never blocks), time
stamped with ``writer.timestamp_ns()``.

* :class:`StreamTap` -- a :class:`ByteStream`; each ``read``/``write`` chunk is one
  RTAC serial (250) record: writes ``DATA_TX_START`` outbound, reads
  ``DATA_RX_START`` inbound.
* :class:`I2cTap` -- any object with smbus2's ``SMBus`` surface; each implied
  ``i2c_msg`` is one I2C (209) record (SMBus framing, capture-and-transports.md 3.2)::

      read_byte(a)                 read [1]
      write_byte(a, v)             write [v]
      read_byte_data(a, r)         write [r], read [1]
      write_byte_data(a, r, v)     write [r, v]
      read_word_data(a, r)         write [r], read [lo, hi]
      write_word_data(a, r, v)     write [r, lo, hi]
      read_i2c_block_data(a, r, n) write [r], read [n]
      write_i2c_block_data(a,r,d)  write [r, *d]
      write_quick(a)               write []
      i2c_rdwr(*msgs)              one record per message

  A failed call (``OSError``, including :class:`BusError`) records an event
  (NACK / timeout / bus error, with a comment naming the call and address) and
  re-raises unchanged.
* :class:`CanTap` -- a python-can bus; each frame sent or received is one
  SocketCAN (227) record, optionally also written through ``can.Logger``
  (``.blf``, ``.asc``, ``.log`` ...).
"""

from __future__ import annotations

import errno as _errno
import threading
from typing import Any

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.writer import CaptureWriter
from firmware_bridge.errors import NO_DEVICE_ERRNOS, BusTimeout, DeviceNotResponding
from firmware_bridge.transport.base import ByteStream

__all__ = ["CanTap", "I2cTap", "StreamTap"]


class StreamTap(ByteStream):
    """A ByteStream that records every chunk read from or written to ``inner``."""

    def __init__(self, inner: ByteStream, writer: CaptureWriter, *, name: str | None = None,
                 lines: int = lt.RTAC_DEFAULT_LINES) -> None:
        super().__init__(inner.port, timeout=inner.timeout)
        self._inner = inner
        self._writer = writer
        self._lines = lines
        self._timeout_lock = threading.Lock()
        self.iface_id = writer.add_interface(name or inner.port, lt.LINKTYPE_RTAC_SERIAL)

    @property
    def inner(self) -> ByteStream:
        return self._inner

    @property  # type: ignore[override]
    def timeout(self) -> float | None:
        return self._inner.timeout

    @timeout.setter
    def timeout(self, value: float | None) -> None:
        self._inner.timeout = value

    def _record(self, event: int, data: bytes, direction: str) -> None:
        t_ns = self._writer.timestamp_ns()
        self._writer.write(self.iface_id, t_ns, lt.encode_rtac(t_ns, event, data, lines=self._lines),
                           direction=direction)

    def read(self, size: int = 1) -> bytes:
        if size < 0:
            raise ValueError(f"size must be >= 0, got {size}")
        self._check_open()
        data = self._inner.read(size)
        if data:
            self._record(lt.RTAC_DATA_RX_START, data, "in")
        return data

    def read_available(self, max_size: int = 65536) -> bytes:
        self._check_open()
        data = self._inner.read_available(max_size)
        if data:
            self._record(lt.RTAC_DATA_RX_START, data, "in")
        return data

    def _read_internal(self, size: int, timeout: float | None) -> bytes:
        # Reached only through base-class helpers (reset_input_buffer): read with that timeout.
        with self._timeout_lock:
            saved = self._inner.timeout
            self._inner.timeout = timeout
            try:
                data = self._inner.read(size)
            finally:
                self._inner.timeout = saved
        if data:
            self._record(lt.RTAC_DATA_RX_START, data, "in")
        return data

    def _write_internal(self, data: bytes) -> None:
        self._inner.write(data)
        self._record(lt.RTAC_DATA_TX_START, data, "out")

    def _in_waiting_internal(self) -> int:
        return self._inner.in_waiting

    def flush(self) -> None:
        self._inner.flush()

    def _close_internal(self) -> None:
        self._inner.close()


def _event_flag(exc: OSError) -> tuple[int, str]:
    if isinstance(exc, DeviceNotResponding) or exc.errno in NO_DEVICE_ERRNOS:
        return lt.I2C_EVENT_NACK, "NACK"
    if isinstance(exc, BusTimeout | TimeoutError) or exc.errno == _errno.ETIMEDOUT:
        return lt.I2C_EVENT_TIMEOUT, "timeout"
    return lt.I2C_EVENT_BUS_ERROR, "bus error"


class I2cTap:
    """Wraps an smbus2-``SMBus``-shaped bus; records each implied i2c message on a 209 interface."""

    def __init__(self, bus: Any, writer: CaptureWriter, *, bus_number: int, name: str | None = None) -> None:
        if not 0 <= bus_number <= 0x7F:
            raise ValueError(f"bus_number must be 0..127, got {bus_number}")
        self._bus = bus
        self._writer = writer
        self.bus_number = bus_number
        self.iface_id = writer.add_interface(name or f"i2c-{bus_number}", lt.LINKTYPE_I2C_LINUX)

    # -- recording ---------------------------------------------------------------------
    def _msg(self, addr: int, is_read: bool, data: bytes | list[int]) -> None:
        payload = lt.encode_i2c(lt.I2cMessage(self.bus_number, addr, is_read, bytes(data)))
        self._writer.write(self.iface_id, None, payload, direction="in" if is_read else "out")

    def _failed(self, exc: OSError, call: str, addr: int) -> None:
        flag, what = _event_flag(exc)
        comment = f"{what}: {call} at 0x{addr:02x} on bus {self.bus_number}: {exc}"
        self._writer.write(self.iface_id, None, lt.encode_i2c_event(self.bus_number, flag), comment=comment)

    def _call(self, call: str, addr: int, fn: Any, *args: Any) -> Any:
        try:
            return fn(addr, *args)
        except OSError as exc:
            self._failed(exc, call, addr)
            raise

    # -- the SMBus surface -------------------------------------------------------------
    def write_quick(self, i2c_addr: int, force: bool | None = None) -> None:
        self._call("write_quick", i2c_addr, self._bus.write_quick)
        self._msg(i2c_addr, False, b"")

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        value = self._call("read_byte", i2c_addr, self._bus.read_byte)
        self._msg(i2c_addr, True, [value & 0xFF])
        return value

    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None:
        self._call("write_byte", i2c_addr, self._bus.write_byte, value)
        self._msg(i2c_addr, False, [value & 0xFF])

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        value = self._call(f"read_byte_data(reg 0x{register:02x})", i2c_addr, self._bus.read_byte_data, register)
        self._msg(i2c_addr, False, [register])
        self._msg(i2c_addr, True, [value & 0xFF])
        return value

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._call(f"write_byte_data(reg 0x{register:02x})", i2c_addr, self._bus.write_byte_data, register, value)
        self._msg(i2c_addr, False, [register, value & 0xFF])

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        value = self._call(f"read_word_data(reg 0x{register:02x})", i2c_addr, self._bus.read_word_data, register)
        self._msg(i2c_addr, False, [register])
        self._msg(i2c_addr, True, [value & 0xFF, (value >> 8) & 0xFF])
        return value

    def write_word_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._call(f"write_word_data(reg 0x{register:02x})", i2c_addr, self._bus.write_word_data, register, value)
        self._msg(i2c_addr, False, [register, value & 0xFF, (value >> 8) & 0xFF])

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int,
                            force: bool | None = None) -> list[int]:
        data = self._call(f"read_i2c_block_data(reg 0x{register:02x}, {length})", i2c_addr,
                          self._bus.read_i2c_block_data, register, length)
        self._msg(i2c_addr, False, [register])
        self._msg(i2c_addr, True, [b & 0xFF for b in data])
        return data

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int],
                             force: bool | None = None) -> None:
        self._call(f"write_i2c_block_data(reg 0x{register:02x})", i2c_addr,
                   self._bus.write_i2c_block_data, register, data)
        self._msg(i2c_addr, False, [register, *[b & 0xFF for b in data]])

    def i2c_rdwr(self, *i2c_msgs: Any) -> None:
        """Combined transfer; after it succeeds, each message (read buffers now filled) is a record."""
        addr = i2c_msgs[0].addr if i2c_msgs else 0
        try:
            self._bus.i2c_rdwr(*i2c_msgs)
        except OSError as exc:
            self._failed(exc, f"i2c_rdwr({len(i2c_msgs)} msgs)", addr)
            raise
        for msg in i2c_msgs:
            self._msg(msg.addr, bool(msg.flags & lt.I2C_M_RD), bytes(b & 0xFF for b in list(msg)))

    # -- lifecycle and everything else --------------------------------------------------
    def close(self) -> None:
        close = getattr(self._bus, "close", None)
        if close is not None:
            close()

    def __enter__(self) -> I2cTap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getattr__(self, name: str) -> Any:  # anything not recorded (funcs, pec, ...) passes through
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._bus, name)


def _frame_of(msg: Any) -> lt.SocketCanRecord:
    return lt.SocketCanRecord(
        arbitration_id=msg.arbitration_id, data=bytes(msg.data or b""),
        is_extended=bool(msg.is_extended_id), is_remote=bool(msg.is_remote_frame),
        is_error=bool(msg.is_error_frame), is_fd=bool(msg.is_fd),
        bitrate_switch=bool(msg.bitrate_switch), error_state_indicator=bool(msg.error_state_indicator),
        dlc=msg.dlc if msg.is_remote_frame else None)


class CanTap:
    """Wraps a python-can bus: every frame sent or received is a 227 record (and optionally logged).

    ``log_path`` (``.blf``, ``.asc``, ``.log``, ...) also writes the frames through
    python-can's own ``can.Logger``, time stamped with the same capture time.
    """

    def __init__(self, bus: Any, writer: CaptureWriter, *, name: str | None = None,
                 log_path: str | None = None) -> None:
        self._bus = bus
        self._writer = writer
        self.name = name or str(getattr(bus, "channel_info", "can0") or "can0")
        self.iface_id = writer.add_interface(self.name, lt.LINKTYPE_CAN_SOCKETCAN)
        self._log: Any = None
        if log_path is not None:
            import can  # python-can: only needed when a python-can log file is wanted

            self._log = can.Logger(log_path)
        self._log_lock = threading.Lock()

    def _record(self, msg: Any, direction: str) -> None:
        t_ns = self._writer.timestamp_ns()
        self._writer.write(self.iface_id, t_ns, lt.encode_can(_frame_of(msg)), direction=direction)
        if self._log is not None:
            import can

            copy = can.Message(
                timestamp=t_ns / 1e9, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
                bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
                dlc=msg.dlc, data=msg.data, channel=self.name, is_rx=direction == "in")
            with self._log_lock:
                self._log.on_message_received(copy)

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout=timeout)
        self._record(msg, "out")

    def recv(self, timeout: float | None = None) -> Any:
        msg = self._bus.recv(timeout=timeout)
        if msg is not None:
            self._record(msg, "in")
        return msg

    def __iter__(self) -> Any:
        while True:
            msg = self.recv(timeout=1.0)
            if msg is not None:
                yield msg

    def shutdown(self) -> None:
        """Shut the wrapped bus down and close the python-can log (idempotent)."""
        if self._log is not None:
            log, self._log = self._log, None
            log.stop()
        self._bus.shutdown()

    def __enter__(self) -> CanTap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._bus, name)
