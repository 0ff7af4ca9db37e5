"""One exception tree for the whole bridge.

Every class mixes in the stdlib type a caller would naturally catch, so that
``except TimeoutError`` or ``except ValueError`` keep working::

    BridgeError(Exception)
    ├── ConfigError(BridgeError, ValueError)          bad key/type/value in a config (names key + file)
    ├── TransportError(BridgeError, OSError)          anything that went wrong on a bus or port
    │   ├── TransportTimeout(TransportError, TimeoutError)
    │   ├── TransportClosed(TransportError, ConnectionError)   port closed / peer hung up / unplugged
    │   ├── PortNotFound(TransportError, FileNotFoundError)    /dev/ttyUSB0 or /dev/i2c-1 missing
    │   ├── PortPermission(TransportError, PermissionError)
    │   ├── UnknownBackend(TransportError, ValueError)         unknown URL scheme / option
    │   └── BusError(TransportError)                           I2C / CAN level failure
    │       ├── DeviceNotResponding(BusError)                  NACK, absent address (EREMOTEIO, ENXIO)
    │       └── BusTimeout(BusError, TimeoutError)             ETIMEDOUT, clock stretching too long
    ├── ProtocolError(BridgeError, ValueError)        bytes that do not form a valid message
    │   ├── FrameError(ProtocolError)                 bad header, length or checksum
    │   └── DecodeError(ProtocolError)                a valid frame whose payload is malformed
    ├── DeviceError(BridgeError)                      a device misbehaves at the driver level
    │   ├── HandshakeError(DeviceError, TimeoutError) P2OS SYNC failed
    │   ├── LinkLost(DeviceError, ConnectionError)    no packets for longer than the link timeout
    │   └── SensorStale(DeviceError)                  no good reading within the freshness limit
    ├── CaptureError(BridgeError, ValueError)         malformed capture or log (names offset)
    ├── OutputInUse(BridgeError, BlockingIOError)     another process holds an output's lock (names pid)
    ├── OutputFailed(BridgeError, OSError)            an output could not be written on (disk full, removed)
    ├── UsageError(BridgeError, ValueError)           an option that cannot be honoured (missing extra, unwritable output)
    └── EstimationError(BridgeError, ArithmeticError) the filter lost positive definiteness etc.

Messages name the port, bus or address ("no device at 0x60 on /dev/i2c-1").
"""

from __future__ import annotations

import errno as _errno


class BridgeError(Exception):
    """Root of every error raised by firmware_bridge."""


class ConfigError(BridgeError, ValueError):
    """A config file or option is wrong. The message names the key and the file."""

    def __init__(self, message: str, *, key: str | None = None, source: str | None = None) -> None:
        self.key = key
        self.source = source
        where = ""
        if source:
            where += f"{source}: "
        if key:
            where += f"[{key}] "
        super().__init__(where + message)


class TransportError(BridgeError, OSError):
    """A bus or port failed. ``port`` names it."""

    def __init__(self, message: str, *, port: str | None = None, errno: int | None = None) -> None:
        self.port = port
        text = f"{port}: {message}" if port else message
        if errno is not None:
            OSError.__init__(self, errno, text)
        else:
            OSError.__init__(self, text)
        self.message = text

    def __str__(self) -> str:
        return self.message


class TransportTimeout(TransportError, TimeoutError):
    """An operation did not complete within its timeout."""


class TransportClosed(TransportError, ConnectionError):
    """The port is closed, the peer hung up or the device was unplugged."""


class PortNotFound(TransportError, FileNotFoundError):
    """The device node or host does not exist."""


class PortPermission(TransportError, PermissionError):
    """The device node exists but cannot be opened by this user."""


class UnknownBackend(TransportError, ValueError):
    """An unknown URL scheme or backend option. The message lists the valid ones."""


class BusError(TransportError):
    """An I2C or CAN transaction failed at the bus level."""

    def __init__(self, message: str, *, port: str | None = None, address: int | None = None,
                 errno: int | None = None) -> None:
        self.address = address
        if address is not None:
            message = f"{message} (address 0x{address:02x})"
        super().__init__(message, port=port, errno=errno)


class DeviceNotResponding(BusError):
    """No acknowledge from the device: absent, unpowered or wrong address."""


class BusTimeout(BusError, TimeoutError):
    """The bus transaction timed out."""


class ProtocolError(BridgeError, ValueError):
    """Bytes that do not form a valid message."""


class FrameError(ProtocolError):
    """Bad header, length or checksum."""


class DecodeError(ProtocolError):
    """A well-framed message whose payload cannot be decoded."""


class DeviceError(BridgeError):
    """A device misbehaves at the driver level."""


class HandshakeError(DeviceError, TimeoutError):
    """The P2OS SYNC handshake failed."""


class LinkLost(DeviceError, ConnectionError):
    """No packets arrived for longer than the link timeout."""


class SensorStale(DeviceError):
    """No good reading arrived within the freshness limit."""


class CaptureError(BridgeError, ValueError):
    """A capture or sensor log is malformed. ``offset`` is the byte (or line) where."""

    def __init__(self, message: str, *, offset: int | None = None, path: str | None = None) -> None:
        self.offset = offset
        self.path = path
        where = path or ""
        if offset is not None:
            where += f" at offset {offset}"
        super().__init__(f"{where.strip()}: {message}" if where else message)


class OutputInUse(BridgeError, BlockingIOError):
    """Another process holds the lock on an output file. ``path`` and the holder's ``pid`` are named."""

    def __init__(self, path: str, pid: int | None) -> None:
        self.path = path
        self.pid = pid
        holder = f"pid {pid}" if pid is not None else "a process whose pid is not known"
        super().__init__(f"{path}: in use by another firmware-bridge ({holder}); give each one its own file")


class OutputFailed(BridgeError, OSError):
    """Writing an output failed part-way (the disk filled up, the file system went away): a fault of the
    run (exit 1), not of its input or options. The message names the file."""


class UsageError(BridgeError, ValueError):
    """A command-line option or config key that cannot be honoured here: an optional extra that is
    not installed, an output file that cannot be created. The CLI exits 2."""


class EstimationError(BridgeError, ArithmeticError):
    """The filter cannot continue (e.g. the covariance is no longer positive definite)."""


# errno values that mean "the device did not answer", as Linux i2c adapters report them.
NO_DEVICE_ERRNOS = frozenset({_errno.EREMOTEIO, _errno.ENXIO, _errno.ENODEV})


def with_article(noun: str) -> str:
    """``noun`` with its indefinite article, for messages: "an integer", "a number", "an I2C bus"."""
    return f"{'an' if noun[:1].lower() in 'aeio' or noun.startswith(('I2C', 'HOST')) else 'a'} {noun}"


def translate_bus_errno(exc: OSError, *, port: str, address: int | None) -> TransportError:
    """Map an ``OSError`` raised by a kernel bus call to the project's error tree.

    ``EREMOTEIO``/``ENXIO``/``ENODEV`` -> DeviceNotResponding, ``ETIMEDOUT`` -> BusTimeout,
    ``ENOENT`` -> PortNotFound, ``EACCES``/``EPERM`` -> PortPermission, anything else -> BusError.
    """
    code = exc.errno
    reason = exc.strerror or str(exc)
    if code in NO_DEVICE_ERRNOS:
        where = f"no device at 0x{address:02x} on {port}" if address is not None else f"no device on {port}"
        exc_out = DeviceNotResponding(f"{where} ({reason})", port=None, errno=code)
        exc_out.address, exc_out.port = address, port
        return exc_out
    if code == _errno.ETIMEDOUT:
        return BusTimeout(f"bus timeout ({reason})", port=port, address=address, errno=code)
    if code == _errno.ENOENT:
        return PortNotFound(f"no such bus device ({reason})", port=port, errno=code)
    if code in (_errno.EACCES, _errno.EPERM):
        return PortPermission(f"permission denied ({reason})", port=port, errno=code)
    return BusError(f"bus error ({reason})", port=port, address=address, errno=code)
