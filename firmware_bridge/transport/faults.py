"""Fault-injecting transport wrappers driven by a seeded schedule on the bridge's clock.

One :class:`FaultSchedule` holds time windows; each window names a fault kind
and the probability that one operation inside it is hit. The wrappers ask the
schedule, at every read/write/transaction/frame, which faults apply *now*
(``clock.now()``), so on a :class:`~firmware_bridge.runtime.clock.SimClock`
a campaign is exactly reproducible from its seed::

    window:  kind       [start_s, start_s + duration_s)   probability   direction
             "corrupt"  [12.0, 14.0)                      0.3           "rx"

    FaultyStream (a ByteStream around a ByteStream)   FaultyI2c (SMBus surface)    FaultyCan (python-can bus)
    drop        bytes of a chunk vanish               NACK (EREMOTEIO)             frame not delivered / not sent
    duplicate   a chunk is delivered twice            the previous read repeated   frame delivered twice
    corrupt     one bit of one byte flipped           one bit of the read flipped  one bit of the payload flipped
    delay       a chunk released delay_s later        (no meaning: ignored)        frame released delay_s later
    truncate    the tail of a chunk is cut            block read ends in 0xFF      payload (and DLC) cut short
    split       1-byte blocking reads, random cuts    (no meaning: ignored)        (no meaning: ignored)
    stall       nothing moves while the window lasts  ETIMEDOUT                    nothing received (frames wait)
    disconnect  TransportClosed, works again after    ENXIO (adapter gone)         CanOperationError

Every hit is counted per kind in ``schedule.counts`` (and in the wrapper's
``stats``), so a test can compare what was injected with what the bridge
counted as dropped. The wrappers raise only what the wrapped transport could
raise itself (``TransportClosed``, ``OSError`` with an errno, ``can.CanError``),
never anything else. python-can is imported only inside :class:`FaultyCan`'s
factory, so this module is usable without it.
"""

from __future__ import annotations

import bisect
import errno as _errno
import math
import os
import random
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from firmware_bridge.errors import TransportClosed
from firmware_bridge.transport.base import ByteStream

__all__ = ["FAULT_KINDS", "FaultWindow", "FaultSchedule", "FaultyStream", "FaultyI2c", "make_faulty_can", "FaultTaps"]

FAULT_KINDS = ("drop", "duplicate", "corrupt", "delay", "truncate", "split", "stall", "disconnect")
DIRECTIONS = ("rx", "tx", "both")


@dataclass(frozen=True, slots=True)
class FaultWindow:
    """One fault kind active on ``[start_s, start_s + duration_s)`` with a per-operation probability."""

    kind: str
    start_s: float
    duration_s: float
    probability: float = 1.0
    direction: str = "both"  # "rx" (device -> host), "tx" (host -> device) or "both"
    delay_s: float = 0.05  # for "delay"

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {self.kind!r}; valid: {', '.join(FAULT_KINDS)}")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {DIRECTIONS}, got {self.direction!r}")
        if not (self.duration_s >= 0 and math.isfinite(self.start_s)):
            raise ValueError("a fault window needs a finite start_s and duration_s >= 0")
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"probability must be in [0, 1], got {self.probability!r}")
        if not self.delay_s >= 0:
            raise ValueError(f"delay_s must be >= 0, got {self.delay_s!r}")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def covers(self, t_s: float, direction: str) -> bool:
        return self.start_s <= t_s < self.end_s and self.direction in (direction, "both")


class FaultSchedule:
    """Seeded fault windows on a clock; ``hit(kind, direction)`` says whether this operation is hit."""

    def __init__(self, clock: Any, windows: Iterable[FaultWindow] = (), *, seed: int = 0) -> None:
        self.clock = clock
        self.windows: list[FaultWindow] = sorted(windows, key=lambda w: w.start_s)
        # time only moves forward: windows wait in _pending (by start), open ones sit in _open,
        # ended ones are dropped from both, so a long campaign costs O(open windows) per call
        self._pending: list[FaultWindow] = list(self.windows)
        self._open: list[FaultWindow] = []
        self.rng = random.Random(seed)
        self.counts: Counter[str] = Counter()
        self.hits: Counter[FaultWindow] = Counter()  # per window

    @classmethod
    def random(cls, clock: Any, *, seed: int, start_s: float, end_s: float, kinds: Sequence[str] = FAULT_KINDS,
               mean_gap_s: float = 10.0, mean_duration_s: float = 1.0, probability: float = 0.5,
               direction: str = "both") -> FaultSchedule:
        """Windows of random kinds, exponential gaps and durations, between ``start_s`` and ``end_s``."""
        if not (mean_gap_s > 0 and mean_duration_s > 0 and end_s >= start_s):
            raise ValueError("need mean_gap_s > 0, mean_duration_s > 0 and end_s >= start_s")
        rng = random.Random(seed)
        windows = []
        t = start_s + rng.expovariate(1.0 / mean_gap_s)
        while t < end_s:
            dur = min(rng.expovariate(1.0 / mean_duration_s), end_s - t)
            windows.append(FaultWindow(rng.choice(list(kinds)), t, dur, probability, direction))
            t += dur + rng.expovariate(1.0 / mean_gap_s)
        return cls(clock, windows, seed=seed + 1)

    def add(self, window: FaultWindow) -> None:
        self.windows.append(window)
        self.windows.sort(key=lambda w: w.start_s)
        bisect.insort(self._pending, window, key=lambda w: w.start_s)

    def _refresh(self, now: float) -> None:
        pending = self._pending
        while pending and pending[0].start_s <= now:
            self._open.append(pending.pop(0))
        if self._open:
            self._open = [w for w in self._open if w.end_s > now]

    def active(self, kind: str, direction: str = "both") -> FaultWindow | None:
        """The first window of ``kind`` covering now in ``direction`` (no random draw)."""
        now = self.clock.now()
        self._refresh(now)
        for w in self._open:
            if w.kind == kind and w.covers(now, direction):
                return w
        return None

    def hit(self, kind: str, direction: str = "both") -> FaultWindow | None:
        """The active window of ``kind`` if this operation is hit (a seeded draw), else None. Counted."""
        w = self.active(kind, direction)
        if w is None or (w.probability < 1.0 and self.rng.random() >= w.probability):
            return None
        self.counts[kind] += 1
        self.hits[w] += 1
        return w

    def flip_bit(self, data: bytes) -> bytes:
        """``data`` with one seeded bit of one byte inverted."""
        if not data:
            return data
        out = bytearray(data)
        i = self.rng.randrange(len(out))
        out[i] ^= 1 << self.rng.randrange(8)
        return bytes(out)

    def cut(self, data: bytes) -> bytes:
        """A strict prefix of ``data`` (possibly empty)."""
        return data[: self.rng.randrange(len(data))] if data else data


def _wake() -> None:
    """No-op event: a SimClock ``wait_for`` re-checks its predicate when it fires."""


class FaultyStream(ByteStream):
    """A :class:`ByteStream` that passes bytes through ``inner`` and injects the scheduled faults.

    Received bytes are fetched from ``inner`` in chunks, transformed, and kept in a
    bounded buffer (``max_buffer_bytes``; beyond it bytes are dropped and counted,
    like a UART overrun) until read. ``disconnect`` makes every call raise
    :class:`TransportClosed` while its window lasts; afterwards the stream works
    again (a cable plugged back in). ``close()`` closes ``inner``.
    """

    def __init__(self, inner: ByteStream, schedule: FaultSchedule, *, max_buffer_bytes: int = 65536) -> None:
        super().__init__(f"faulty:{inner.port}", timeout=inner.timeout)
        self.inner = inner
        self.schedule = schedule
        self.clock = schedule.clock
        self.max_buffer_bytes = max_buffer_bytes
        self._rx = bytearray()
        self._delayed: list[tuple[float, bytes]] = []
        self.stats: Counter[str] = Counter()

    # -- faults on one chunk ----------------------------------------------------------
    def _transform(self, data: bytes, direction: str) -> bytes | None:
        """Apply drop/truncate/corrupt/duplicate to ``data``; None when it was delayed instead."""
        s = self.schedule
        if s.hit("drop", direction):
            self.stats[f"{direction}_dropped_bytes"] += len(data)
            return b""
        if len(data) > 1 and s.hit("truncate", direction):
            kept = s.cut(data)
            self.stats[f"{direction}_truncated_bytes"] += len(data) - len(kept)
            data = kept
        if data and s.hit("corrupt", direction):
            data = s.flip_bit(data)
            self.stats[f"{direction}_corrupted"] += 1
        if data and s.hit("duplicate", direction):
            data = data + data
            self.stats[f"{direction}_duplicated"] += 1
        w = s.hit("delay", direction) if data else None
        if w is not None and direction == "rx":
            release_s = self.clock.now() + w.delay_s
            self._delayed.append((release_s, data))
            self.stats["rx_delayed"] += 1
            if getattr(self.clock, "simulated", False):
                self.clock.call_at(release_s, _wake)  # an event, so a simulated wait_for stops there
            return None
        return data

    def _check_disconnect(self) -> None:
        if self.schedule.hit("disconnect"):
            self.stats["disconnected_calls"] += 1
            raise TransportClosed("injected disconnect", port=self.port)

    def _buffer(self, data: bytes) -> None:
        room = self.max_buffer_bytes - len(self._rx)
        if len(data) > room:
            self.stats["rx_overrun_bytes"] += len(data) - max(room, 0)
            data = data[: max(room, 0)]
        self._rx += data

    def _release(self) -> None:
        if self._delayed:
            now = self.clock.now()
            due = [d for t, d in self._delayed if t <= now]
            if due:
                self._delayed = [(t, d) for t, d in self._delayed if t > now]
                for d in due:
                    self._buffer(d)

    def _pull(self) -> None:
        """Move what ``inner`` has now into the buffer, through the faults (unless stalled)."""
        self._release()
        if self.schedule.active("stall", "rx") is not None:
            self.schedule.hit("stall", "rx")
            return
        n = self.inner.in_waiting
        if n:
            data = self.inner.read_available(n)
            if data:
                out = self._transform(data, "rx")
                if out:
                    self._buffer(out)

    # -- ByteStream hooks ---------------------------------------------------------------
    def _read_internal(self, size: int, timeout: float | None) -> bytes:
        self._check_disconnect()
        self._pull()
        want = size
        if self.schedule.hit("split", "rx"):
            # a blocking read gets one byte; a non-blocking one a random cut of what is there, so
            # frames arrive in pieces without throttling the link below its real rate
            want = 1 if timeout != 0 or len(self._rx) <= 1 else self.schedule.rng.randrange(1, len(self._rx))
        if len(self._rx) < want and timeout != 0:
            def ready() -> bool:
                self._pull()
                return len(self._rx) >= want

            cond = getattr(self.inner, "condition", None) if not self._delayed else None
            self.clock.wait_for(ready, timeout, cond)
        data = bytes(self._rx[:want])
        del self._rx[:want]
        return data

    def _write_internal(self, data: bytes) -> None:
        self._check_disconnect()
        if self.schedule.active("stall", "tx") is not None:
            self.schedule.hit("stall", "tx")
            self.stats["tx_stalled_bytes"] += len(data)  # a stalled UART: what is written is lost
            return
        out = self._transform(data, "tx")
        if out:
            self.inner.write(out)

    def _in_waiting_internal(self) -> int:
        self._check_disconnect()
        self._pull()
        return len(self._rx)

    def flush(self) -> None:
        self.inner.flush()

    def _close_internal(self) -> None:
        self.inner.close()


# -- I2C --------------------------------------------------------------------------------
_READS = {"read_byte", "read_byte_data", "read_word_data", "read_block_data", "read_i2c_block_data",
          "process_call", "block_process_call"}
_WRITES = {"write_quick", "write_byte", "write_byte_data", "write_word_data", "write_block_data",
           "write_i2c_block_data", "i2c_rdwr"}


def _oserror(code: int, what: str) -> OSError:
    return OSError(code, f"{os.strerror(code)} (injected: {what})")


class FaultyI2c:
    """An smbus2-``SMBus``-shaped bus around ``inner`` that injects the scheduled faults per call.

    Faults raise ``OSError`` with the errno a Linux adapter gives (the drivers map
    it with :func:`~firmware_bridge.errors.translate_bus_errno`) or alter the data
    a read returns. Every other attribute is ``inner``'s.
    """

    def __init__(self, inner: Any, schedule: FaultSchedule) -> None:
        self.inner = inner
        self.schedule = schedule
        self.stats: Counter[str] = Counter()
        self._last_read: dict[tuple[Any, ...], Any] = {}

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self.inner, name)
        if name in _READS:
            return lambda *a, **k: self._read(name, attr, a, k)
        if name in _WRITES:
            return lambda *a, **k: self._write(name, attr, a, k)
        return attr

    def _errors(self, name: str, direction: str) -> None:
        s = self.schedule
        if s.hit("disconnect", direction):
            self.stats["disconnected"] += 1
            raise _oserror(_errno.ENXIO, f"{name}: adapter gone")
        if s.hit("stall", direction):
            self.stats["timeouts"] += 1
            raise _oserror(_errno.ETIMEDOUT, f"{name}: clock stretched too long")
        if s.hit("drop", direction):
            self.stats["nacks"] += 1
            raise _oserror(_errno.EREMOTEIO, f"{name}: no acknowledge")

    def _read(self, name: str, fn: Any, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        self._errors(name, "rx")
        key = (name, *args)
        s = self.schedule
        if key in self._last_read and s.hit("duplicate", "rx"):
            self.stats["repeated"] += 1
            return self._last_read[key]
        value = fn(*args, **kwargs)
        self._last_read[key] = value
        if isinstance(value, list) and len(value) > 1 and s.hit("truncate", "rx"):
            n = len(s.cut(bytes(value)))
            value = value[:n] + [0xFF] * (len(value) - n)  # the slave let go of SDA: ones
            self.stats["truncated"] += 1
        if s.hit("corrupt", "rx"):
            self.stats["corrupted"] += 1
            if isinstance(value, list) and value:
                value = list(s.flip_bit(bytes(value)))
            elif isinstance(value, int):
                value ^= 1 << s.rng.randrange(16 if name in ("read_word_data", "process_call") else 8)
        return value

    def _write(self, name: str, fn: Any, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        self._errors(name, "tx")
        return fn(*args, **kwargs)


# -- CAN ----------------------------------------------------------------------------------
def make_faulty_can(inner: Any, schedule: FaultSchedule) -> Any:
    """A python-can ``BusABC`` around ``inner`` that injects the scheduled faults per frame."""
    import can

    class FaultyCan(can.BusABC):
        """See :func:`make_faulty_can`; ``stats`` counts what was done to which frames."""

        def __init__(self) -> None:
            self.inner = inner
            self.schedule = schedule
            self.stats: Counter[str] = Counter()
            self._pending: list[tuple[float, Any]] = []
            super().__init__(channel=getattr(inner, "channel_info", "faulty"))
            self.channel_info = f"faulty:{getattr(inner, 'channel_info', '?')}"

        def _alter(self, msg: Any, direction: str) -> list[Any]:
            s = self.schedule
            if s.hit("drop", direction):
                self.stats[f"{direction}_dropped"] += 1
                return []
            if msg.dlc > 0 and not msg.is_remote_frame and s.hit("truncate", direction):
                data = s.cut(bytes(msg.data))
                msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                  is_extended_id=msg.is_extended_id, data=data)
                self.stats[f"{direction}_truncated"] += 1
            if msg.dlc > 0 and not msg.is_remote_frame and s.hit("corrupt", direction):
                msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                  is_extended_id=msg.is_extended_id, data=s.flip_bit(bytes(msg.data)))
                self.stats[f"{direction}_corrupted"] += 1
            out = [msg]
            if s.hit("duplicate", direction):
                out.append(msg)
                self.stats[f"{direction}_duplicated"] += 1
            return out

        def _recv_internal(self, timeout: float | None) -> tuple[Any, bool]:
            s = self.schedule
            if s.hit("disconnect", "rx"):
                self.stats["disconnected"] += 1
                raise can.CanOperationError("injected disconnect")
            now = s.clock.now()
            if self._pending and self._pending[0][0] <= now:
                return self._pending.pop(0)[1], False
            if s.active("stall", "rx") is not None:
                s.hit("stall", "rx")
                return None, False
            msg = self.inner.recv(timeout=timeout)
            if msg is None:
                return None, False
            frames = self._alter(msg, "rx")
            w = s.hit("delay", "rx") if frames else None
            release = now + w.delay_s if w is not None else now
            if w is not None:
                self.stats["rx_delayed"] += 1
            self._pending.extend((release, f) for f in frames)
            self._pending.sort(key=lambda p: p[0])
            if self._pending and self._pending[0][0] <= now:
                return self._pending.pop(0)[1], False
            return None, False

        def send(self, msg: Any, timeout: float | None = None) -> None:
            if self.schedule.hit("disconnect", "tx"):
                self.stats["disconnected"] += 1
                raise can.CanOperationError("injected disconnect")
            for f in self._alter(msg, "tx"):
                self.inner.send(f, timeout=timeout)

        def shutdown(self) -> None:
            super().shutdown()
            self.inner.shutdown()

    return FaultyCan()


class FaultTaps:
    """Looks like a capture's taps (``wrap_stream``/``wrap_i2c``/``wrap_can``) to ``build_station``:
    every transport the station opens goes through a fault injector with its own schedule.

    ``inner`` (optional) is a real capture, wrapped inside the injectors so that the
    capture records what the device sent, and the faults act between it and the driver.
    """

    def __init__(self, *, stream: FaultSchedule | None = None, i2c: FaultSchedule | None = None,
                 can: FaultSchedule | None = None, inner: Any = None) -> None:
        self.schedules = {"stream": stream, "i2c": i2c, "can": can}
        self.inner = inner
        self.wrapped: dict[str, list[Any]] = {"stream": [], "i2c": [], "can": []}

    def wrap_stream(self, stream: ByteStream, name: str) -> ByteStream:
        if self.inner is not None:
            stream = self.inner.wrap_stream(stream, name)
        s = self.schedules["stream"]
        out = FaultyStream(stream, s) if s is not None else stream
        self.wrapped["stream"].append(out)
        return out

    def wrap_i2c(self, bus: Any, name: str) -> Any:
        if self.inner is not None:
            bus = self.inner.wrap_i2c(bus, name)
        s = self.schedules["i2c"]
        out = FaultyI2c(bus, s) if s is not None else bus
        self.wrapped["i2c"].append(out)
        return out

    def wrap_can(self, bus: Any, name: str) -> Any:
        if self.inner is not None:
            bus = self.inner.wrap_can(bus, name)
        s = self.schedules["can"]
        out = make_faulty_can(bus, s) if s is not None else bus
        self.wrapped["can"].append(out)
        return out

    def __getattr__(self, name: str) -> Any:  # attach_ticks, close, ... of the inner capture
        if self.inner is None:
            raise AttributeError(name)
        return getattr(self.inner, name)
