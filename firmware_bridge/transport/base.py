"""The byte-stream contract, shaped like pyserial's ``Serial``.

Every byte-stream backend (a real serial port, a TCP socket, an in-process
emulator, a capture tap, a fault injector) is a :class:`ByteStream`. The base
class owns the lifecycle, as python-can's ``BusABC`` does: the public
:meth:`read`/:meth:`write` check that the stream is open, do the timeout
arithmetic and call the private ``_read_internal``/``_write_internal`` hooks;
``close()`` is idempotent and the class is a context manager.

Semantics (pyserial's):

* ``read(size)`` returns up to ``size`` bytes: it blocks until ``size`` bytes
  arrived or ``timeout`` seconds passed (``timeout=None`` blocks forever,
  ``0`` never blocks). A short or empty result means the timeout ended.
* ``write(data)`` sends all of ``data`` and returns ``len(data)``.
* ``in_waiting`` is the number of bytes readable without blocking.
* A hang-up, an unplugged device or a closed peer raises
  :class:`~firmware_bridge.errors.TransportClosed` naming the port.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Self

from firmware_bridge.errors import TransportClosed

__all__ = ["ByteStream"]


class ByteStream(ABC):
    """Base class of every byte-stream transport."""

    #: the URL or path this stream was opened from, used in every error message
    port: str

    def __init__(self, port: str, *, timeout: float | None = 0.1) -> None:
        self.port = port
        self._timeout = timeout
        self._closed = False

    # -- pyserial-shaped surface ----------------------------------------------
    @property
    def timeout(self) -> float | None:
        return self._timeout

    @timeout.setter
    def timeout(self, value: float | None) -> None:
        if value is not None and value < 0:
            raise ValueError(f"timeout must be >= 0 or None, got {value!r}")
        self._timeout = value

    @property
    def is_open(self) -> bool:
        return not self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise TransportClosed("port is closed", port=self.port)

    def read(self, size: int = 1) -> bytes:
        if size < 0:
            raise ValueError(f"size must be >= 0, got {size}")
        self._check_open()
        if size == 0:
            return b""
        return self._read_internal(size, self._timeout)

    def read_available(self, max_size: int = 65536) -> bytes:
        """Return what can be read now without blocking (may be empty)."""
        self._check_open()
        n = min(self.in_waiting, max_size)
        return self._read_internal(n, 0.0) if n else b""

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._check_open()
        data = bytes(data)
        if data:
            self._write_internal(data)
        return len(data)

    def flush(self) -> None:  # noqa: B027 - optional hook
        """Wait until written data is sent (no-op for most backends)."""

    @property
    def in_waiting(self) -> int:
        self._check_open()
        return self._in_waiting_internal()

    def reset_input_buffer(self) -> None:
        """Discard bytes received but not read."""
        while self.in_waiting:
            self._read_internal(self.in_waiting, 0.0)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._close_internal()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "open" if self.is_open else "closed"
        return f"<{type(self).__name__} {self.port!r} {state}>"

    # -- backend hooks ----------------------------------------------------------
    @abstractmethod
    def _read_internal(self, size: int, timeout: float | None) -> bytes:
        """Return 1..size bytes, or b'' when ``timeout`` passed with none. Raise TransportClosed on hang-up."""

    @abstractmethod
    def _write_internal(self, data: bytes) -> None:
        """Send all of ``data``."""

    @abstractmethod
    def _in_waiting_internal(self) -> int:
        """Bytes readable without blocking."""

    def _close_internal(self) -> None:  # noqa: B027 - optional hook
        """Release the backend's resources (called once)."""
