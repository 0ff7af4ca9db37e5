"""An in-process byte pipe on a clock: the wire between a driver and an emulator.

::

    StreamPair(clock, "pioneer")
        .host   --write-->  [ buffer host->device ]  --read-->  .device
        .host   <--read---  [ buffer device->host ] <--write--  .device

Both ends are :class:`~firmware_bridge.transport.base.ByteStream` objects. A
read with a timeout waits through ``clock.wait_for(pred, timeout, condition)``:
on a SimClock that runs the scheduled events (so the emulator answers in
lockstep), on a RealClock it blocks on the pair's ``threading.Condition``,
which every write notifies. :meth:`StreamPair.disconnect` simulates unplugging:
both ends then raise TransportClosed on any read or write, as does the other
end after one end is closed. Buffers are bounded: bytes written into a full
buffer are dropped and counted (``dropped_bytes``), like a UART overrun.
"""

from __future__ import annotations

import threading

from firmware_bridge.errors import TransportClosed
from firmware_bridge.runtime.clock import Clock
from firmware_bridge.transport.base import ByteStream

__all__ = ["StreamPair", "PipeEnd"]

DEFAULT_BUFFER_BYTES = 64 * 1024


class PipeEnd(ByteStream):
    """One end of a :class:`StreamPair`."""

    def __init__(self, pair: StreamPair, name: str, rx: bytearray, tx: bytearray) -> None:
        super().__init__(f"{pair.name}:{name}", timeout=0.1)
        self._pair = pair
        self._rx = rx
        self._tx = tx
        self.dropped_bytes = 0

    @property
    def condition(self) -> threading.Condition:
        """Notified on every write and on disconnect (for ``clock.wait_for``)."""
        return self._pair.condition

    def _check_link(self) -> None:
        if self._pair.disconnected:
            raise TransportClosed("peer disconnected", port=self.port)

    def _take(self, size: int) -> bytes:
        with self._pair.condition:
            data = bytes(self._rx[:size])
            del self._rx[:size]
            if data:
                self._pair.condition.notify_all()  # a writer may wait in flush()
            return data

    def _read_internal(self, size: int, timeout: float | None) -> bytes:
        self._check_link()
        if timeout != 0 and len(self._rx) < size:
            self._pair.clock.wait_for(lambda: len(self._rx) >= size or self._pair.disconnected,
                                      timeout, self._pair.condition)
            self._check_link()
        return self._take(size)

    def _write_internal(self, data: bytes) -> None:
        self._check_link()
        with self._pair.condition:
            room = self._pair.max_buffer_bytes - len(self._tx)
            if room < len(data):
                self.dropped_bytes += len(data) - max(room, 0)
                data = data[:max(room, 0)]
            self._tx += data
            self._pair.condition.notify_all()

    def _in_waiting_internal(self) -> int:
        self._check_link()
        return len(self._rx)

    def flush(self, timeout_s: float = 1.0) -> None:
        """Wait until the peer has read what this end wrote (or the link dropped), as a UART drains."""
        self._check_open()
        self._pair.clock.wait_for(lambda: not self._tx or self._pair.disconnected, timeout_s,
                                  self._pair.condition)

    def _close_internal(self) -> None:
        self._pair.disconnect()


class StreamPair:
    """Two connected :class:`PipeEnd` byte streams, ``host`` and ``device``."""

    def __init__(self, clock: Clock, name: str = "pipe", *,
                 max_buffer_bytes: int = DEFAULT_BUFFER_BYTES) -> None:
        if max_buffer_bytes <= 0:
            raise ValueError(f"max_buffer_bytes must be > 0, got {max_buffer_bytes}")
        self.clock = clock
        self.name = name
        self.max_buffer_bytes = max_buffer_bytes
        self.condition = threading.Condition()
        self.disconnected = False
        to_device = bytearray()
        to_host = bytearray()
        self.host = PipeEnd(self, "host", rx=to_host, tx=to_device)
        self.device = PipeEnd(self, "device", rx=to_device, tx=to_host)

    def disconnect(self) -> None:
        """Unplug: both ends raise TransportClosed from now on."""
        with self.condition:
            self.disconnected = True
            self.condition.notify_all()
