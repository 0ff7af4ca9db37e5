"""CaptureWriter: one pcapng session file (or a rotated set), fed from any thread.

``write()`` only puts a small tuple on a bounded queue: it never blocks the
caller, and when the queue is full the record is dropped and counted. A
background thread named ``capture-writer`` turns records into whole pcapng
blocks, gathers them in memory and writes them with one ``write`` on an
unbuffered file at least every ``flush_interval_s`` (``fsync`` optional), so a
crash loses at most the last interval and the file only ever ends in a whole
block (or, if the OS itself was interrupted, in a truncated one the reader
drops with a warning).

With ``threaded=False`` there is no thread: ``write`` appends to the pending
buffer in the caller and the output depends only on the calls made, which
lockstep simulation needs for byte-identical captures.

Rotation (``max_bytes``): ``run.pcapng`` fills first, then ``run.1.pcapng``,
``run.2.pcapng`` ...; each is a complete pcapng with its own SHB and every IDB.

Timestamps are integer nanoseconds since the epoch: ``timestamp_ns()`` is one
wall-clock anchor (``time.time_ns()`` when the writer starts, or the fixed
``wall_anchor_ns`` given, by default :data:`SIM_EPOCH_NS` on a simulated clock)
plus the clock's monotonic ``now_ns()`` since then.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_bridge.capture import linktypes
from firmware_bridge.capture.pcapng import EPB_INBOUND, EPB_OUTBOUND, epb_block, idb_block, shb_block
from firmware_bridge.errors import OutputFailed
from firmware_bridge.runtime.clock import Clock

__all__ = ["SIM_EPOCH_NS", "CaptureWriter", "rotated_path"]

log = logging.getLogger(__name__)

#: fixed anchor for simulated runs: 2023-11-14T22:13:20Z
SIM_EPOCH_NS = 1_700_000_000_000_000_000
_BATCH_BYTES = 256 * 1024
_DIRECTIONS = {None: None, "in": EPB_INBOUND, "out": EPB_OUTBOUND}
_STOP = object()


def rotated_path(path: str | os.PathLike[str], index: int) -> Path:
    """``run.pcapng`` -> ``run.pcapng`` (0), ``run.1.pcapng`` (1), ``run.2.pcapng`` ..."""
    p = Path(path)
    if index == 0:
        return p
    if p.suffix:
        return p.with_name(f"{p.stem}.{index}{p.suffix}")
    return p.with_name(f"{p.name}.{index}")


class CaptureWriter:
    """Write timestamped records for several interfaces into one pcapng session."""

    def __init__(self, path: str | os.PathLike[str], *, clock: Clock, max_bytes: int | None = None,
                 flush_interval_s: float = 1.0, threaded: bool = True, queue_size: int = 65536,
                 fsync: bool = False, wall_anchor_ns: int | None = None,
                 on_flush: Callable[[dict[str, Any]], None] | None = None,
                 user_appl: str = "firmware-bridge") -> None:
        if max_bytes is not None and max_bytes < 4096:
            raise ValueError(f"max_bytes must be at least 4096, got {max_bytes}")
        if flush_interval_s <= 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.path = Path(path)
        self.clock = clock
        self.max_bytes = max_bytes
        self.flush_interval_s = flush_interval_s
        self.threaded = threaded
        self.fsync = fsync
        self._on_flush = on_flush
        self._user_appl = user_appl
        if wall_anchor_ns is None:
            wall_anchor_ns = SIM_EPOCH_NS if getattr(clock, "simulated", False) else time.time_ns()
        self.wall_anchor_ns = wall_anchor_ns
        self._mono_anchor_ns = clock.now_ns()

        self._lock = threading.Lock()
        self._interfaces: list[tuple[str, int]] = []  # registered (caller side)
        self._dropped = 0
        self._closed = False
        self.last_exception: BaseException | None = None

        # writer-side state (touched only by the writer thread, or the caller when not threaded)
        self._file_ifaces: list[bytes] = []  # IDB blocks, in id order
        self._pending = bytearray()
        self._fd: int | None = None
        self._file_index = 0
        self._file_bytes = 0
        self._file_records = 0
        self._records = 0
        self._bytes = 0
        self._files: list[Path] = []
        self._next_flush = time.monotonic() + flush_interval_s
        self._open_file(0)

        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._run, name="capture-writer", daemon=True)
            self._thread.start()

    # -- caller side ---------------------------------------------------------------------
    def timestamp_ns(self) -> int:
        """Now, as integer epoch nanoseconds (anchor + monotonic time since the writer started)."""
        return self.wall_anchor_ns + (self.clock.now_ns() - self._mono_anchor_ns)

    def add_interface(self, name: str, linktype: int) -> int:
        """Register a bus or port; returns the interface id to pass to :meth:`write`.

        A name registered before gives its interface again (the robot link re-opened, two
        devices on one I2C bus); with another link type it is a ValueError.
        """
        if not name:
            raise ValueError("interface name must not be empty")
        block = idb_block(linktype, name)
        with self._lock:
            if self._closed or self.last_exception is not None:
                raise OutputFailed(f"{self.path}: capture writer is closed or failed")
            for known_id, (known, known_type) in enumerate(self._interfaces):
                if known == name:
                    if known_type != linktype:
                        raise ValueError(f"capture interface {name!r} already exists with link type {known_type}")
                    return known_id
            iface_id = len(self._interfaces)
            self._interfaces.append((name, linktype))
            if self.threaded:
                self._queue.put(("idb", block))  # never dropped: may wait if the queue is full
            else:
                self._handle_idb(block)
        return iface_id

    def interface(self, iface_id: int) -> tuple[str, int]:
        """(name, linktype) of a registered interface."""
        return self._interfaces[iface_id]

    def write(self, iface_id: int, t_ns: int | None, payload: bytes, *, direction: str | None = None,
              comment: str | None = None) -> bool:
        """Record ``payload`` on interface ``iface_id`` at ``t_ns`` (None: now). Returns False if dropped.

        ``direction`` is ``"in"``, ``"out"`` or None. Never blocks; never raises for a full queue
        or a closed writer (the record is counted as dropped instead).
        """
        if direction not in _DIRECTIONS:
            raise ValueError(f"direction must be 'in', 'out' or None, got {direction!r}")
        if not 0 <= iface_id < len(self._interfaces):
            raise ValueError(f"unknown interface id {iface_id} (have {len(self._interfaces)})")
        if t_ns is None:
            t_ns = self.timestamp_ns()
        item = (iface_id, t_ns, bytes(payload), _DIRECTIONS[direction], comment)
        if self._closed or self.last_exception is not None:
            self._count_drop()
            return False
        if not self.threaded:
            with self._lock:
                try:
                    self._handle_record(item)
                    if time.monotonic() >= self._next_flush:
                        self._flush_pending()
                except OSError as exc:  # as in the thread: keep the reason, count, never raise here
                    self.last_exception = exc
                    self._dropped += 1
                    log.error("capture writer for %s failed: %s", self.path, exc)
                    return False
            return True
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self._count_drop()
            return False
        return True

    def write_event(self, iface_id: int, event: dict[str, Any], *, t_ns: int | None = None) -> bool:
        """Record a bridge event (a JSON object with a ``"kind"``) on an UPPER_PDU interface."""
        return self.write(iface_id, t_ns, linktypes.encode_event(event))

    def _count_drop(self) -> None:
        with self._lock:
            self._dropped += 1

    def flush(self) -> None:
        """Synchronous mode: write what is pending now (OutputFailed if that fails). Threaded: no-op."""
        if not self.threaded:
            with self._lock:
                if self.last_exception is not None:
                    return
                try:
                    self._flush_pending()
                except OSError as exc:
                    self.last_exception = exc
                    raise OutputFailed(f"{self.path}: capture write failed: {exc}") from exc

    @property
    def stats(self) -> dict[str, Any]:
        """records and bytes written, records dropped, files started, queue depth."""
        return {
            "records": self._records,
            "bytes": self._bytes,
            "dropped": self._dropped,
            "files": [str(p) for p in self._files],
            "queued": self._queue.qsize() if self.threaded else 0,
        }

    def close(self) -> None:
        """Drain the queue, write everything and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        if self._thread is not None:
            if self._thread.is_alive():
                self._queue.put(_STOP)
                self._thread.join()
            self._thread = None
            while True:  # only left if the thread failed: count them as dropped
                try:
                    rest = self._queue.get_nowait()
                except queue.Empty:
                    break
                if rest is not _STOP and not (isinstance(rest, tuple) and rest[0] == "idb"):
                    self._dropped += 1
        elif self.last_exception is None:
            try:
                self._flush_pending()
            except OSError as exc:
                self.last_exception = exc
        self._close_file()
        if self.last_exception is not None:
            raise OutputFailed(f"{self.path}: capture writer failed: {self.last_exception}") from self.last_exception

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer side -----------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            timeout = max(0.0, self._next_flush - time.monotonic())
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = None
            try:
                if item is _STOP:
                    while True:  # drain what raced in before the stop marker
                        try:
                            rest = self._queue.get_nowait()
                        except queue.Empty:
                            break
                        if rest is not _STOP:
                            self._dispatch(rest)
                    self._flush_pending()
                    return
                if item is not None:
                    self._dispatch(item)
                if len(self._pending) >= _BATCH_BYTES or time.monotonic() >= self._next_flush:
                    self._flush_pending()
            except OSError as exc:  # disk full, file removed ...: stop writing, keep the reason
                self.last_exception = exc
                log.error("capture writer for %s failed: %s", self.path, exc)
                return

    def _dispatch(self, item: Any) -> None:
        if isinstance(item, tuple) and item[0] == "idb":
            self._handle_idb(item[1])
        else:
            self._handle_record(item)

    def _handle_idb(self, block: bytes) -> None:
        self._file_ifaces.append(block)
        self._append(block)

    def _handle_record(self, item: tuple[int, int, bytes, int | None, str | None]) -> None:
        iface_id, t_ns, payload, flags, comment = item
        block = epb_block(iface_id, t_ns, payload, flags=flags, comment=comment)
        if (self.max_bytes is not None and self._file_records > 0
                and self._file_bytes + len(self._pending) + len(block) > self.max_bytes):
            self._rotate()
        self._append(block)
        self._file_records += 1
        self._records += 1

    def _append(self, block: bytes) -> None:
        self._pending += block

    def _open_file(self, index: int) -> None:
        path = rotated_path(self.path, index)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._file_index = index
        self._file_bytes = 0
        self._file_records = 0
        self._files.append(path)
        self._pending += shb_block(self._user_appl)
        for idb in self._file_ifaces:
            self._pending += idb

    def _rotate(self) -> None:
        self._flush_pending()
        self._close_file()
        self._open_file(self._file_index + 1)

    def _flush_pending(self) -> None:
        self._next_flush = time.monotonic() + self.flush_interval_s
        if self._fd is None or not self._pending:
            return
        view = memoryview(self._pending)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        written = len(self._pending)
        self._file_bytes += written
        self._bytes += written
        self._pending = bytearray()
        if self.fsync:
            os.fsync(self._fd)
        if self._on_flush is not None:
            self._on_flush(self.stats)

    def _close_file(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)
