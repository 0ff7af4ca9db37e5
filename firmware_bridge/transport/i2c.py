"""The I2C contract (smbus2's ``SMBus`` surface) and the real smbus2 backend.

Every I2C bus the drivers see, real or emulated, has the :class:`I2cBus` shape.
:class:`Smbus2Bus` wraps ``smbus2.SMBus`` on a Linux ``/dev/i2c-N`` adapter and
translates every ``OSError`` at this edge with
:func:`~firmware_bridge.errors.translate_bus_errno`, naming the bus and address::

    errno                       raised as                message names
    EREMOTEIO(121)/ENXIO/ENODEV DeviceNotResponding      /dev/i2c-1 ... (address 0x60)
    ETIMEDOUT                   BusTimeout               /dev/i2c-1 ... (address 0x60)
    EIO and anything else       BusError                 /dev/i2c-1 ... (address 0x60)
    ENOENT (no /dev/i2c-N)      PortNotFound             /dev/i2c-1
    EACCES/EPERM                PortPermission           /dev/i2c-1

URLs: ``i2c:1`` or ``i2c:/dev/i2c-1``, option ``force=1`` (use I2C_SLAVE_FORCE).
smbus2 is imported only inside this module, and only when a bus is opened.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, Self, TypeVar, runtime_checkable

from firmware_bridge.errors import TransportClosed, TransportError, UnknownBackend, translate_bus_errno
from firmware_bridge.transport.registry import TransportUrl, parse_bool_option

__all__ = ["I2cBus", "Smbus2Bus", "open_smbus", "bus_path", "i2c_read_msg", "i2c_write_msg"]

T = TypeVar("T")
VALID_OPTIONS = ("force",)


@runtime_checkable
class I2cBus(Protocol):
    """smbus2 ``SMBus`` surface used by the drivers (``force`` overrides per call)."""

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int: ...
    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None: ...
    def write_quick(self, i2c_addr: int, force: bool | None = None) -> None: ...
    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int: ...
    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None: ...
    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int: ...
    def write_word_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None: ...
    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int,
                            force: bool | None = None) -> list[int]: ...
    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int],
                             force: bool | None = None) -> None: ...
    def i2c_rdwr(self, *i2c_msgs: Any) -> None: ...
    def close(self) -> None: ...
    def __enter__(self) -> Any: ...
    def __exit__(self, *exc: object) -> None: ...


def bus_path(bus: int | str) -> str:
    return f"/dev/i2c-{bus}" if isinstance(bus, int) else bus


def i2c_read_msg(address: int, length: int) -> Any:
    """An smbus2 ``i2c_msg`` read, for :meth:`I2cBus.i2c_rdwr` (works on emulated buses too)."""
    from smbus2 import i2c_msg

    return i2c_msg.read(address, length)


def i2c_write_msg(address: int, data: bytes | list[int]) -> Any:
    from smbus2 import i2c_msg

    return i2c_msg.write(address, list(data))


class Smbus2Bus:
    """A real Linux I2C adapter through smbus2, with errors from the project's tree."""

    def __init__(self, bus: int | str, *, force: bool = False) -> None:
        import smbus2

        self.port = bus_path(bus)
        try:
            self._bus: Any = smbus2.SMBus(bus, force=force)
        except OSError as exc:
            raise translate_bus_errno(exc, port=self.port, address=None) from exc
        self._closed = False

    def _call(self, address: int | None, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        if self._closed:
            raise TransportClosed("bus is closed", port=self.port)
        try:
            return fn(*args, **kwargs)
        except TransportError:
            raise
        except OSError as exc:
            raise translate_bus_errno(exc, port=self.port, address=address) from exc

    # -- SMBus surface ---------------------------------------------------------------
    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        return self._call(i2c_addr, self._bus.read_byte, i2c_addr, force=force)

    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None:
        self._call(i2c_addr, self._bus.write_byte, i2c_addr, value, force=force)

    def write_quick(self, i2c_addr: int, force: bool | None = None) -> None:
        self._call(i2c_addr, self._bus.write_quick, i2c_addr, force=force)

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return self._call(i2c_addr, self._bus.read_byte_data, i2c_addr, register, force=force)

    def write_byte_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._call(i2c_addr, self._bus.write_byte_data, i2c_addr, register, value, force=force)

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        """SMBus word: LOW byte first. Wrong for MSB-first registers (CMPS03, ADS1115)."""
        return self._call(i2c_addr, self._bus.read_word_data, i2c_addr, register, force=force)

    def write_word_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._call(i2c_addr, self._bus.write_word_data, i2c_addr, register, value, force=force)

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int,
                            force: bool | None = None) -> list[int]:
        return self._call(i2c_addr, self._bus.read_i2c_block_data, i2c_addr, register, length, force=force)

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int],
                             force: bool | None = None) -> None:
        self._call(i2c_addr, self._bus.write_i2c_block_data, i2c_addr, register, data, force=force)

    def i2c_rdwr(self, *i2c_msgs: Any) -> None:
        addresses = {int(m.addr) for m in i2c_msgs}
        address = next(iter(addresses)) if len(addresses) == 1 else None
        self._call(address, self._bus.i2c_rdwr, *i2c_msgs)

    # -- lifecycle -------------------------------------------------------------------
    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._bus.close()
            except OSError as exc:
                raise translate_bus_errno(exc, port=self.port, address=None) from exc

    @property
    def is_open(self) -> bool:
        return not self._closed

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Smbus2Bus({self.port!r}{', closed' if self._closed else ''})"



def smbus_settings(parsed_url: TransportUrl, **opts: Any) -> tuple[int | str, bool]:
    """``(bus, force)`` of ``i2c:1`` / ``i2c:/dev/i2c-1``, checked without opening the adapter."""
    options: dict[str, Any] = {**parsed_url.options, **opts}
    unknown = sorted(set(options) - set(VALID_OPTIONS))
    if unknown:
        raise UnknownBackend(f"unknown i2c option(s) {', '.join(unknown)}; valid: {', '.join(VALID_OPTIONS)}",
                             port=parsed_url.raw)
    target = parsed_url.target.strip()
    bus: int | str
    if target.isascii() and target.isdigit():
        bus = int(target)
    elif target.startswith("/"):
        bus = target
    else:
        raise UnknownBackend(f"i2c target {target!r} is neither a bus number (i2c:1) nor a path "
                             "(i2c:/dev/i2c-1)", port=parsed_url.raw)
    return bus, parse_bool_option("force", options.get("force", False))


def open_smbus(parsed_url: TransportUrl, **opts: Any) -> Smbus2Bus:
    """Open ``i2c:1`` / ``i2c:/dev/i2c-1``. Options: ``force`` (from the URL query or keyword)."""
    bus, force = smbus_settings(parsed_url, **opts)
    return Smbus2Bus(bus, force=force)
