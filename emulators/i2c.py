"""An in-process I2C bus shaped exactly like ``smbus2.SMBus``.

:class:`EmulatedSMBus` is a drop-in for ``smbus2.SMBus`` (same method names and
signatures, ``force=None`` included, smbus2's own ``i2c_msg`` objects accepted by
:meth:`EmulatedSMBus.i2c_rdwr`). Devices are attached by 7-bit address and see
only plain I2C messages, as a real slave does. Each SMBus call is mapped to
messages with the standard SMBus framing (capture-and-transports.md 3.2)::

    call                              implied i2c messages (one transaction)
    write_quick(a)                    W a []                    (zero-length write)
    read_byte(a)                      R a [1]
    write_byte(a, v)                  W a [v]
    read_byte_data(a, reg)            W a [reg]  +  R a [1]
    write_byte_data(a, reg, v)        W a [reg, v]
    read_word_data(a, reg)            W a [reg]  +  R a [2]      -> lo | hi << 8 (SMBus is little-endian)
    write_word_data(a, reg, v)        W a [reg, v & 0xFF, v >> 8]
    process_call(a, reg, v)           W a [reg, lo, hi]  +  R a [2]
    read_block_data(a, reg)           W a [reg]  +  R a [count, data...]
    write_block_data(a, reg, d)       W a [reg, len(d), d...]
    read_i2c_block_data(a, reg, n)    W a [reg]  +  R a [n]
    write_i2c_block_data(a, reg, d)   W a [reg, d...]
    i2c_rdwr(m1, m2, ...)             the messages as given (repeated START, one STOP)

Linux reports a NACK (absent device) as ``OSError(EREMOTEIO)``; so does this bus.
A device signals a NACK or a bus fault by raising ``OSError`` from its
``write``/``read`` hook. Writes to address 0x00 are a general call, offered to
every attached device's :meth:`I2cDevice.general_call`.

Observers (``bus.add_observer(fn)``) are called with one :class:`BusMessage` per
implied message, in order, including the one that failed (its ``errno`` set).
Faults are injected with ``bus.fail_next(address, errno, count)``.
``bus.account_cpu = True`` (benchmarks) sums the thread CPU time spent inside
:meth:`EmulatedSMBus.transfer` (bus and devices: all emulation) in ``cpu_s``, and
per calling thread's name in ``cpu_s_by_thread``.
"""

from __future__ import annotations

import ctypes
import errno as _errno
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Self

__all__ = ["BusMessage", "EmulatedSMBus", "I2cDevice", "I2C_SMBUS_BLOCK_MAX", "I2C_M_RD"]

I2C_SMBUS_BLOCK_MAX = 32
I2C_M_RD = 0x0001
GENERAL_CALL_ADDRESS = 0x00


@dataclass(frozen=True, slots=True)
class BusMessage:
    """One i2c message as it went over the (emulated) wire.

    ``data`` holds the bytes written, or the bytes read (empty when the read
    failed); ``errno`` is None on success, else the error the transfer ended with.
    """

    bus: int
    address: int
    is_read: bool
    data: bytes
    errno: int | None = None


class I2cDevice:
    """Base class of an emulated I2C slave: message-level hooks only.

    ``write(data)`` receives the bytes of one write message (the first is usually
    a register pointer); ``read(n)`` returns exactly ``n`` bytes for one read
    message. Raise ``OSError(errno.EREMOTEIO, ...)`` to NACK.
    """

    def __init__(self) -> None:
        self._bus: EmulatedSMBus | None = None
        self._address: int | None = None

    def write(self, data: bytes) -> None:  # pragma: no cover - overridden
        raise OSError(_errno.EREMOTEIO, os.strerror(_errno.EREMOTEIO))

    def read(self, n: int) -> bytes:  # pragma: no cover - overridden
        raise OSError(_errno.EREMOTEIO, os.strerror(_errno.EREMOTEIO))

    def general_call(self, data: bytes) -> None:
        """A write to address 0x00; ignored unless the device implements it."""

    def transaction_start(self) -> None:
        """Called before the first message of each transaction (START)."""

    # -- attachment -------------------------------------------------------------
    def _attached(self, bus: EmulatedSMBus, address: int) -> None:
        self._bus = bus
        self._address = address

    def _move_to(self, new_address: int) -> None:
        """Let the device change its own address (CMPS03 Rev14 address change)."""
        if self._bus is not None and self._address is not None:
            self._bus.move(self._address, new_address)

    def close(self) -> None:
        """Release timers; the bus calls this from :meth:`EmulatedSMBus.detach` / ``close_devices``."""


def _oserror(code: int, detail: str) -> OSError:
    return OSError(code, f"{os.strerror(code)}: {detail}")


def _check_address(address: int) -> None:
    if not isinstance(address, int) or not 0 <= address <= 0x7F:
        raise ValueError(f"I2C address must be a 7-bit int 0x00..0x7f, got {address!r}")


def _check_byte(value: int, what: str) -> int:
    if not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise ValueError(f"{what} must be a byte 0..255, got {value!r}")
    return value


class EmulatedSMBus:
    """In-process I2C adapter with smbus2's ``SMBus`` surface.

    >>> class Echo(I2cDevice):
    ...     def write(self, data): self.last = bytes(data)
    ...     def read(self, n): return self.last[:n].ljust(n, b"\\0")
    >>> bus = EmulatedSMBus(1); bus.attach(0x10, Echo())
    >>> bus.write_i2c_block_data(0x10, 7, [1, 2]); bus.read_i2c_block_data(0x10, 7, 3)
    [7, 0, 0]
    """

    def __init__(self, bus: int | str | None = 1, force: bool = False) -> None:
        self._lock = threading.RLock()
        self._devices: dict[int, I2cDevice] = {}
        self._observers: list[Callable[[BusMessage], None]] = []
        self._faults: dict[int, list[int]] = {}  # address -> [errno, remaining]
        self.force = force
        self.address: int | None = None
        self.fd: int | None = None
        self.bus_number = 1
        self.funcs = 0
        self.pec = 0
        self.account_cpu = False
        self.cpu_s = 0.0
        self.cpu_s_by_thread: dict[str, float] = {}
        if bus is not None:
            self.open(bus)

    # -- lifecycle --------------------------------------------------------------
    def open(self, bus: int | str) -> None:
        if isinstance(bus, int):
            self.bus_number = bus
        elif isinstance(bus, str):
            digits = bus.rsplit("-", 1)[-1]
            self.bus_number = int(digits) if digits.isdigit() else 0
        else:
            raise TypeError(f"Unexpected type(bus)={type(bus)}")
        self.fd = 1000 + self.bus_number  # never 0: smbus2's close() tests `if self.fd`

    def close(self) -> None:
        self.fd = None
        self.address = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port(self) -> str:
        return f"/dev/i2c-{self.bus_number}"

    # -- devices, observers, faults --------------------------------------------
    def attach(self, address: int, device: I2cDevice) -> I2cDevice:
        _check_address(address)
        with self._lock:
            if address in self._devices:
                raise ValueError(f"address 0x{address:02x} on {self.port} is already taken")
            self._devices[address] = device
            device._attached(self, address)
        return device

    def detach(self, address: int) -> I2cDevice:
        with self._lock:
            device = self._devices.pop(address)
        device.close()
        return device

    def move(self, old: int, new: int) -> None:
        _check_address(new)
        with self._lock:
            if new in self._devices and new != old:
                raise ValueError(f"address 0x{new:02x} on {self.port} is already taken")
            device = self._devices.pop(old)
            self._devices[new] = device
            device._attached(self, new)

    def devices(self) -> dict[int, I2cDevice]:
        with self._lock:
            return dict(self._devices)

    def close_devices(self) -> None:
        for address in list(self.devices()):
            self.detach(address)

    def add_observer(self, fn: Callable[[BusMessage], None]) -> None:
        self._observers.append(fn)

    def remove_observer(self, fn: Callable[[BusMessage], None]) -> None:
        self._observers.remove(fn)

    def fail_next(self, address: int, errno: int = _errno.EIO, count: int = 1) -> None:
        """Make the next ``count`` transactions to ``address`` fail with ``OSError(errno)``."""
        _check_address(address)
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count!r}")
        with self._lock:
            self._faults[address] = [errno, count]

    # -- the one message-level entry point --------------------------------------
    def transfer(self, address: int, messages: Iterable[tuple[bool, bytes | int]]) -> list[bytes]:
        """Run one transaction: ``(False, data)`` writes, ``(True, n)`` reads ``n`` bytes.

        Returns the bytes of each read message in order. Raises ``OSError`` as
        the Linux i2c-dev layer would (EREMOTEIO when no device answers).
        """
        if self.account_cpu:
            t0 = time.thread_time()
            try:
                return self._transfer(address, messages)
            finally:
                dt = time.thread_time() - t0
                name = threading.current_thread().name
                with self._lock:
                    self.cpu_s += dt
                    self.cpu_s_by_thread[name] = self.cpu_s_by_thread.get(name, 0.0) + dt
        return self._transfer(address, messages)

    def _transfer(self, address: int, messages: Iterable[tuple[bool, bytes | int]]) -> list[bytes]:
        _check_address(address)
        if self.fd is None:
            raise _oserror(_errno.EBADF, f"{self.port} is not open")
        with self._lock:
            results: list[bytes] = []
            if address == GENERAL_CALL_ADDRESS:
                return self._general_call(messages)
            device = self._devices.get(address)
            fault = self._faults.get(address)
            started = False
            for is_read, payload in messages:
                if is_read:
                    n = int(payload)  # type: ignore[arg-type]
                    out_data = b""
                else:
                    out_data = bytes(payload)  # type: ignore[arg-type]
                try:
                    if fault is not None:
                        fault[1] -= 1
                        if fault[1] <= 0:
                            del self._faults[address]
                        raise _oserror(fault[0], f"injected fault at 0x{address:02x} on {self.port}")
                    if device is None:
                        raise _oserror(_errno.EREMOTEIO, f"no device at 0x{address:02x} on {self.port}")
                    if not started:
                        device.transaction_start()
                        started = True
                    if is_read:
                        got = bytes(device.read(n))
                        if len(got) != n:
                            raise RuntimeError(f"device at 0x{address:02x} returned {len(got)} bytes, wanted {n}")
                        results.append(got)
                        out_data = got
                    else:
                        device.write(out_data)
                except OSError as exc:
                    self._notify(BusMessage(self.bus_number, address, is_read, b"" if is_read else out_data,
                                            exc.errno))
                    raise
                if self._observers:  # a message object only for someone who looks (a hot path)
                    self._notify(BusMessage(self.bus_number, address, is_read, out_data))
            return results

    def _general_call(self, messages: Iterable[tuple[bool, bytes | int]]) -> list[bytes]:
        for is_read, payload in messages:
            if is_read or not self._devices:
                err = _errno.EREMOTEIO
                self._notify(BusMessage(self.bus_number, 0, is_read, b"", err))
                raise _oserror(err, f"nothing answers the general call on {self.port}")
            data = bytes(payload)  # type: ignore[arg-type]
            for device in list(self._devices.values()):
                device.general_call(data)
            self._notify(BusMessage(self.bus_number, 0, False, data))
        return []

    def _notify(self, msg: BusMessage) -> None:
        for fn in list(self._observers):
            fn(msg)

    def _select(self, address: int, force: bool | None) -> None:
        self.address = address

    # -- smbus2.SMBus surface -----------------------------------------------------
    def write_quick(self, i2c_addr: int, force: bool | None = None) -> None:
        self._select(i2c_addr, force)
        self.transfer(i2c_addr, [(False, b"")])

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        self._select(i2c_addr, force)
        return self.transfer(i2c_addr, [(True, 1)])[0][0]

    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None:
        self._select(i2c_addr, force)
        self.transfer(i2c_addr, [(False, bytes([_check_byte(value, "value")]))])

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        self._select(i2c_addr, force)
        reg = _check_byte(register, "register")
        return self.transfer(i2c_addr, [(False, bytes([reg])), (True, 1)])[0][0]

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._select(i2c_addr, force)
        data = bytes([_check_byte(register, "register"), _check_byte(value, "value")])
        self.transfer(i2c_addr, [(False, data)])

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        self._select(i2c_addr, force)
        reg = _check_byte(register, "register")
        lo, hi = self.transfer(i2c_addr, [(False, bytes([reg])), (True, 2)])[0]
        return lo | (hi << 8)

    def write_word_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._select(i2c_addr, force)
        if not isinstance(value, int) or not 0 <= value <= 0xFFFF:
            raise ValueError(f"value must be a 16-bit word, got {value!r}")
        data = bytes([_check_byte(register, "register"), value & 0xFF, value >> 8])
        self.transfer(i2c_addr, [(False, data)])

    def process_call(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> int:
        self._select(i2c_addr, force)
        data = bytes([_check_byte(register, "register"), value & 0xFF, (value >> 8) & 0xFF])
        lo, hi = self.transfer(i2c_addr, [(False, data), (True, 2)])[0]
        return lo | (hi << 8)

    def read_block_data(self, i2c_addr: int, register: int, force: bool | None = None) -> list[int]:
        """SMBus block read: the device sends a count byte, then that many bytes (at most 32)."""
        self._select(i2c_addr, force)
        reg = _check_byte(register, "register")
        count = self.transfer(i2c_addr, [(False, bytes([reg])), (True, 1)])[0][0]
        count = min(count, I2C_SMBUS_BLOCK_MAX)
        # The count and the data are one read message on the wire; we ask the
        # device for the rest without a new START (same pointer position).
        device = self._devices.get(i2c_addr)
        rest = bytes(device.read(count)) if (device is not None and count) else b""
        if count:
            self._notify(BusMessage(self.bus_number, i2c_addr, True, rest))
        return list(rest)

    def write_block_data(self, i2c_addr: int, register: int, data: list[int], force: bool | None = None) -> None:
        if len(data) > I2C_SMBUS_BLOCK_MAX:
            raise ValueError(f"Data length cannot exceed {I2C_SMBUS_BLOCK_MAX} bytes")
        self._select(i2c_addr, force)
        payload = bytes([_check_byte(register, "register"), len(data), *(_check_byte(b, "data") for b in data)])
        self.transfer(i2c_addr, [(False, payload)])

    def block_process_call(self, i2c_addr: int, register: int, data: list[int],
                           force: bool | None = None) -> list[int]:
        self.write_block_data(i2c_addr, register, data, force=force)
        return self.read_block_data(i2c_addr, register, force=force)

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int,
                            force: bool | None = None) -> list[int]:
        if length > I2C_SMBUS_BLOCK_MAX:
            raise ValueError(f"Desired block length over {I2C_SMBUS_BLOCK_MAX} bytes")
        if length < 0:
            raise ValueError(f"length must be >= 0, got {length!r}")
        self._select(i2c_addr, force)
        reg = _check_byte(register, "register")
        return list(self.transfer(i2c_addr, [(False, bytes([reg])), (True, length)])[0])

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int],
                             force: bool | None = None) -> None:
        if len(data) > I2C_SMBUS_BLOCK_MAX:
            raise ValueError(f"Data length cannot exceed {I2C_SMBUS_BLOCK_MAX} bytes")
        self._select(i2c_addr, force)
        payload = bytes([_check_byte(register, "register"), *(_check_byte(b, "data") for b in data)])
        self.transfer(i2c_addr, [(False, payload)])

    def i2c_rdwr(self, *i2c_msgs: Any) -> None:
        """Combined transfer of smbus2 ``i2c_msg`` objects; read buffers are filled in place.

        All messages must address the same device (the only use the drivers make of it).
        """
        if not i2c_msgs:
            return
        addresses = {int(m.addr) for m in i2c_msgs}
        if len(addresses) != 1:
            # Run them one address group at a time, in order, still one call.
            for m in i2c_msgs:
                self.i2c_rdwr(m)
            return
        (address,) = addresses
        plan: list[tuple[bool, bytes | int]] = []
        for m in i2c_msgs:
            if int(m.flags) & I2C_M_RD:
                plan.append((True, int(m.len)))
            else:
                plan.append((False, ctypes.string_at(m.buf, int(m.len)) if m.len else b""))
        results = iter(self.transfer(address, plan))
        for m in i2c_msgs:
            if int(m.flags) & I2C_M_RD:
                data = next(results)
                if data:
                    ctypes.memmove(m.buf, data, len(data))
