"""Where estimates go: JSON lines, CSV, UDP datagrams, CAN pose frames.

A tick hands each estimate (a plain dict, the JSON-lines schema of the README)
to :class:`SinkSet.emit`, which never blocks: in real time each sink has a
bounded queue drained by its own thread (named ``sink-<name>``), where the
formatting and the I/O happen; a full queue drops the record and counts it. A
sink whose write fails counts the error, logs it once per minute and keeps
going. In lockstep simulation (``threaded=False``) records are written inline,
so output is deterministic.

JSON-lines schema (one object per tick)::

    t (s), tick, x_m, y_m, theta_rad, cov (3x3 nested lists: x, y, theta),
    valid (bool), calib {eps_r, eps_l, b_m, eps_g, bias_g_rad_s},
    updates {"A": ..., "B": ...}  each "applied" | "rejected" | "skipped" | "off"
            (modes oga, ogca: also "C", "C_lat", update C along and across the track),
    mode, compass_state, link, ...
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import queue
import socket
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, TextIO

log = logging.getLogger(__name__)

__all__ = ["Sink", "JsonLinesSink", "CsvSink", "UdpSink", "CanPoseSink", "SinkSet", "CSV_COLUMNS", "to_json_line",
           "json_safe"]

CSV_COLUMNS = (
    "t", "tick", "x_m", "y_m", "theta_rad",
    "cov_xx", "cov_xy", "cov_xtheta", "cov_yy", "cov_ytheta", "cov_thetatheta",
    "valid", "eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s", "update_a", "update_b",
    "update_c", "update_c_lat",  # modes oga, ogca (empty in the others)
)


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "tolist"):
        return value.tolist()
    return value


def to_json_line(record: Mapping[str, Any]) -> str:
    """One record as a compact JSON line (NaN/inf become null, so every line is valid JSON).

    Encoded as it is first (the usual record has no NaN: one C-level pass); only
    when that refuses a NaN or inf is a cleaned copy encoded.
    """
    try:
        return json.dumps(record, default=_jsonable, allow_nan=False, separators=(",", ":")) + "\n"
    except ValueError:
        return json.dumps(_clean(record), default=_jsonable, allow_nan=False, separators=(",", ":")) + "\n"


def json_safe(value: Any) -> Any:
    """``value`` with NaN/inf as None and numpy values as lists, for strict JSON (``allow_nan=False``)."""
    return _clean(value)


def _clean(record: Any) -> Any:
    if isinstance(record, Mapping):
        return {k: _clean(v) for k, v in record.items()}
    if isinstance(record, (list, tuple)):
        return [_clean(v) for v in record]
    if hasattr(record, "tolist"):  # numpy arrays and scalars: their NaNs too
        return _clean(record.tolist())
    return _jsonable(record)


class Sink(ABC):
    name = "sink"
    #: 0: the sink's thread writes each item as it comes. > 0: it wakes at most once per this many
    #: seconds and writes everything queued meanwhile (fewer wake-ups for many small items; the
    #: queue must hold a period's worth)
    batch_period_s = 0.0

    def __init__(self) -> None:
        self.written = 0
        self.errors = 0
        self._last_error_log = -1e18

    @abstractmethod
    def write(self, record: Mapping[str, Any]) -> None: ...

    def flush(self) -> None:  # noqa: B027 - optional hook, most sinks send at once
        """Push buffered output to its destination."""

    def close(self) -> None:
        self.flush()

    def _error(self, exc: BaseException) -> None:
        self.errors += 1
        now = time.monotonic()
        if now - self._last_error_log > 60:
            self._last_error_log = now
            log.warning("sink %s: write failed (%s); %d errors so far, continuing", self.name, exc, self.errors)


class _TextFileSink(Sink):
    """A sink writing text to a file path, ``-`` (stdout) or an open text stream; it closes only
    a file it opened itself. A path is opened (created or truncated) at the first record, so a
    run that produced nothing leaves no empty file (and an older file there untouched)."""

    def __init__(self, target: str | TextIO, *, newline: str | None = None) -> None:
        super().__init__()
        self._path: str | None = None
        self._newline = newline
        self._fh: TextIO | None
        if isinstance(target, str) and target != "-":
            self._fh, self._owns, self._path = None, True, target
        elif isinstance(target, str):
            self._fh, self._owns = sys.stdout, False
        else:
            self._fh, self._owns = target, False

    def _file(self) -> TextIO:
        if self._fh is None:
            assert self._path is not None
            self._fh = open(self._path, "w", encoding="utf-8", newline=self._newline)  # noqa: SIM115
        return self._fh

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        self.flush()
        if self._owns and self._fh is not None:
            self._fh.close()


class JsonLinesSink(_TextFileSink):
    """JSON lines to a file path or ``-`` (stdout). Each line is written whole and flushed."""

    name = "jsonl"

    def write(self, record: Mapping[str, Any]) -> None:
        (self._fh or self._file()).write(to_json_line(record))
        self.written += 1


def csv_row(record: Mapping[str, Any]) -> list[Any]:
    cov = record.get("cov") or [[math.nan] * 3] * 3
    calib = record.get("calib") or {}
    updates = record.get("updates") or {}
    return [
        record.get("t"), record.get("tick"), record.get("x_m"), record.get("y_m"), record.get("theta_rad"),
        cov[0][0], cov[0][1], cov[0][2], cov[1][1], cov[1][2], cov[2][2],
        int(bool(record.get("valid"))),
        calib.get("eps_r"), calib.get("eps_l"), calib.get("b_m"), calib.get("eps_g"), calib.get("bias_g_rad_s"),
        updates.get("A"), updates.get("B"), updates.get("C"), updates.get("C_lat"),
    ]


class CsvSink(_TextFileSink):
    """CSV with the header :data:`CSV_COLUMNS` (written with the first record)."""

    name = "csv"

    def __init__(self, target: str | TextIO) -> None:
        super().__init__(target, newline="")
        self._writer: Any = None

    def write(self, record: Mapping[str, Any]) -> None:
        if self._writer is None:
            self._writer = csv.writer(self._file())
            self._writer.writerow(CSV_COLUMNS)
        self._writer.writerow(csv_row(record))
        self.written += 1


def parse_host_port(text: str, default_port: int) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        return text or "127.0.0.1", default_port
    try:
        return host or "127.0.0.1", int(port)
    except ValueError as exc:
        raise ValueError(f"bad address {text!r}: port must be a number") from exc


class UdpSink(Sink):
    """One JSON datagram per estimate to ``host:port`` (loopback by default)."""

    name = "udp"

    def __init__(self, address: str = "127.0.0.1:9870") -> None:
        super().__init__()
        host, port = parse_host_port(address, 9870)
        if port == 0:
            raise ValueError(f"{address!r}: port 0 is no destination; give the listener's port")
        try:  # once, here: a name that does not resolve is the config's mistake, not every datagram's
            info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError) as exc:
            raise ValueError(f"{address!r}: cannot resolve {host!r} ({exc})") from None
        self.address = info[0][4][:2]
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def write(self, record: Mapping[str, Any]) -> None:
        try:
            self._sock.sendto(to_json_line(record).encode(), self.address)
            self.written += 1
        except OSError as exc:  # no listener, network down: count and go on
            self._error(exc)

    def close(self) -> None:
        self._sock.close()


class CanPoseSink(Sink):
    """Pose broadcast as CAN frames laid out in the shipped DBC (``firmware_bridge/data/bridge.dbc``)."""

    name = "can"

    def __init__(self, bus: Any) -> None:
        super().__init__()
        from firmware_bridge.protocols import can_frames
        from firmware_bridge.transport.can_bus import to_message

        self._encode = can_frames.encode_pose_frames
        self._to_message = to_message
        self._bus = bus
        self._seq = 0

    def write(self, record: Mapping[str, Any]) -> None:
        try:
            for frame in self._encode(x_m=record["x_m"], y_m=record["y_m"], theta_rad=record["theta_rad"],
                                      valid=bool(record.get("valid")), sequence=self._seq % 256):
                self._bus.send(self._to_message(frame))
            self._seq += 1
            self.written += 1
        except Exception as exc:  # a CAN bus error must not stop the other sinks
            self._error(exc)

    def close(self) -> None:
        shutdown = getattr(self._bus, "shutdown", None)
        if shutdown is not None:
            shutdown()


class _Worker:
    _STOP = object()

    def __init__(self, sink: Sink, maxsize: int) -> None:
        self.sink = sink
        self.queue: queue.Queue[Any] = queue.Queue(maxsize)
        self.dropped = 0
        self._closing = threading.Event()
        self.thread = threading.Thread(target=self._run, name=f"sink-{sink.name}", daemon=True)
        self.thread.start()

    def put(self, record: Mapping[str, Any]) -> None:
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        last_flush = time.monotonic()
        batch_s = self.sink.batch_period_s
        get = self.queue.get
        while True:
            item = get()
            while True:  # with a batch period, everything queued meanwhile in one wake-up
                if item is self._STOP:
                    return
                try:
                    self.sink.write(item)
                except Exception as exc:
                    self.sink._error(exc)
                if not batch_s:
                    break
                try:
                    item = self.queue.get_nowait()
                except queue.Empty:
                    break
                # between two items, let a thread waiting for the GIL (the tick) have it: a batch
                # written in one go would hold it for the whole batch (~1 ms for 0.1 s of MCAP items)
                time.sleep(0)
            if self.queue.empty() or time.monotonic() - last_flush > 1.0:
                try:
                    self.sink.flush()
                except Exception as exc:
                    self.sink._error(exc)
                last_flush = time.monotonic()
            if batch_s:
                self._closing.wait(batch_s)

    def close(self, timeout_s: float) -> None:
        self.queue.put(self._STOP)  # blocking put: everything queued before it is written
        self._closing.set()  # no batch pause from here on
        self.thread.join(timeout_s)


class SinkSet:
    """All sinks of a run. ``emit`` never blocks the tick."""

    def __init__(self, sinks: list[Sink], *, threaded: bool = True, queue_size: int = 1024) -> None:
        self.sinks = sinks
        self.threaded = threaded
        self._workers = [_Worker(s, queue_size) for s in sinks] if threaded else []
        self._worker_of = {id(w.sink): w for w in self._workers}

    def emit(self, record: Mapping[str, Any]) -> None:
        if self.threaded:
            for w in self._workers:
                w.put(record)
            return
        for s in self.sinks:
            try:
                s.write(record)
            except Exception as exc:
                s._error(exc)

    def submit(self, sink: Sink, item: Any) -> None:
        """Hand ``item`` to ``sink`` alone (the raw samples only the ROS sinks take), never blocking:
        the same bounded queue and drop count as :meth:`emit`."""
        if self.threaded:
            self._worker_of[id(sink)].put(item)
            return
        try:
            sink.write(item)
        except Exception as exc:
            sink._error(exc)

    def stats(self) -> dict[str, dict[str, int]]:
        dropped = {w.sink.name: w.dropped for w in self._workers}
        return {s.name: {"written": s.written, "errors": s.errors, "dropped": dropped.get(s.name, 0)}
                for s in self.sinks}

    def close(self, timeout_s: float = 5.0) -> None:
        """Drain every queue, flush and close every sink."""
        for w in self._workers:
            w.close(timeout_s)
        for s in self.sinks:
            try:
                s.close()
            except Exception as exc:
                s._error(exc)


def records_to_csv_text(records: list[Mapping[str, Any]]) -> str:
    """CSV text of ``records`` (used by tests and tools)."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(CSV_COLUMNS)
    for r in records:
        w.writerow(csv_row(r))
    return buf.getvalue()
