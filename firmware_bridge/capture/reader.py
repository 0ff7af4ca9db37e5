"""Read a capture (one pcapng file or a rotated set) as decoded records.

Each EPB becomes a :class:`CaptureRecord` whose ``payload`` is decoded per link
type::

    209 I2C_LINUX       -> I2cMessage(bus, address, is_read, data) | I2cEvent(bus, flags)
    227 CAN_SOCKETCAN   -> SocketCanRecord(arbitration_id, data, is_extended, is_remote, ...)
    250 RTAC_SERIAL     -> SerialChunk(event, data, lines)   (``data`` is the chunk)
    252 UPPER_PDU/json  -> dict (a bridge event);  other dissector names -> raw bytes
    anything else       -> raw bytes, with one warning per interface

A record whose payload does not decode is still returned, with ``payload`` the
raw bytes and ``error`` the reason, and counted in the warnings: bad data is
data. Structural damage of the file raises
:class:`~firmware_bridge.errors.CaptureError` with the offset; a truncated last
block ends the iteration with a warning.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.pcapng import Packet, PcapngReader
from firmware_bridge.capture.writer import rotated_path
from firmware_bridge.errors import DecodeError

__all__ = ["CaptureReader", "CaptureRecord", "RawRecords", "capture_files", "decode_payload", "read_capture"]

Payload = lt.I2cMessage | lt.I2cEvent | lt.SocketCanRecord | lt.SerialChunk | dict[str, Any] | bytes


@dataclass(frozen=True)
class CaptureRecord:
    interface: str
    linktype: int
    t_ns: int
    direction: str | None
    payload: Payload
    raw: bytes
    comment: str | None = None
    error: str | None = None
    file: str = ""
    offset: int = 0

    @property
    def data(self) -> bytes:
        """The bytes on the wire: serial chunk, I2C message data, CAN data; raw otherwise."""
        p = self.payload
        if isinstance(p, lt.SerialChunk | lt.I2cMessage | lt.SocketCanRecord):
            return p.data
        return p if isinstance(p, bytes) else b""


def decode_payload(linktype: int, raw: bytes) -> Payload:
    """Decode one record's bytes; raises DecodeError only. Unknown link types pass through raw."""
    if linktype == lt.LINKTYPE_I2C_LINUX:
        return lt.decode_i2c(raw)
    if linktype == lt.LINKTYPE_CAN_SOCKETCAN:
        return lt.decode_can(raw)
    if linktype == lt.LINKTYPE_RTAC_SERIAL:
        return lt.decode_rtac(raw)
    if linktype == lt.LINKTYPE_WIRESHARK_UPPER_PDU:
        tags, inner = lt.decode_upper_pdu(raw)
        if lt.dissector_name(tags) == lt.EVENT_DISSECTOR:
            return lt.decode_event(raw)
        return inner
    return bytes(raw)


def capture_files(path: str | os.PathLike[str]) -> list[Path]:
    """``path`` followed by its rotated successors ``stem.1.suffix``, ``stem.2.suffix`` ... that exist."""
    files = [Path(path)]
    i = 1
    while (p := rotated_path(path, i)).exists():
        files.append(p)
        i += 1
    return files


@dataclass
class CaptureReader:
    """Iterable of :class:`CaptureRecord`; ``warnings`` fills in as it goes."""

    paths: list[Path]
    warnings: list[str] = field(default_factory=list)
    decode_errors: int = 0

    def __iter__(self) -> Iterator[CaptureRecord]:
        for path in self.paths:
            reader = PcapngReader(path)
            warned_types: set[tuple[int, int]] = set()
            try:
                for pkt in reader:
                    yield self._record(pkt, str(path), warned_types)
            finally:
                self.warnings.extend(reader.warnings)

    def _record(self, pkt: Packet, path: str, warned: set[tuple[int, int]]) -> CaptureRecord:
        iface = pkt.interface
        error = None
        try:
            payload = decode_payload(iface.linktype, pkt.data)
        except DecodeError as exc:
            payload, error = bytes(pkt.data), str(exc)
            self.decode_errors += 1
            self.warnings.append(f"{path} at offset {pkt.offset}: {iface.name}: {exc}")
        if iface.linktype not in lt.LINKTYPE_NAMES and (iface.index, iface.linktype) not in warned:
            warned.add((iface.index, iface.linktype))
            self.warnings.append(f"{path}: interface {iface.name!r} has unknown link type "
                                 f"{iface.linktype}; its records are passed through raw")
        return CaptureRecord(iface.name, iface.linktype, pkt.t_ns, pkt.direction, payload, pkt.data,
                             pkt.comment, error, path, pkt.offset)


def read_capture(path: str | os.PathLike[str], *, follow_rotation: bool = True) -> CaptureReader:
    """Records of ``path`` (and, by default, of its rotated successors), in file order."""
    return CaptureReader(capture_files(path) if follow_rotation else [Path(path)])


class RawRecords:
    """The raw packets of a capture and its rotated successors, in file order, fast (no decode objects).

    Iterating gives one ``(file_no, path, packets)`` per file; ``packets`` yields
    ``(iface, t_ns, data, epb_flags, comment, offset)`` as :meth:`PcapngReader.iter_raw`
    does (interface ids are per file), straight from the reader unless
    ``progress(bytes_done, bytes_total)`` (called every 4096 packets and at the end) or
    ``realtime`` (the packets paced at their recorded spacing) is asked for. The readers'
    warnings (truncation, unknown blocks) collect in ``warnings`` once a file is done; a
    malformed file raises CaptureError where it stops being readable.
    """

    def __init__(self, path: str | os.PathLike[str], *, progress: Any = None, realtime: bool = False) -> None:
        self.files = capture_files(path)
        self.total_bytes = sum(p.stat().st_size for p in self.files)
        self.progress, self.realtime = progress, realtime
        self.warnings: list[str] = []
        self._first_ns: int | None = None
        self._wall0 = 0.0

    def __iter__(self) -> Iterator[tuple[int, Path, Iterator[tuple[Any, int, bytes, int | None, str | None, int]]]]:
        import time

        self._wall0, done_before = time.perf_counter(), 0
        for file_no, path in enumerate(self.files):
            reader = PcapngReader(path)
            packets = reader.iter_raw()
            if self.progress is not None or self.realtime:
                packets = self._paced(packets, done_before)
            try:
                yield file_no, path, packets
            finally:
                self.warnings.extend(reader.warnings)
                done_before += path.stat().st_size
        if self.progress is not None:
            self.progress(self.total_bytes, self.total_bytes)

    def _paced(self, packets: Iterator[Any], done_before: int) -> Iterator[Any]:
        import time

        progress, realtime, n = self.progress, self.realtime, 0
        for packet in packets:
            n += 1
            if progress is not None and not n & 4095:
                progress(done_before + packet[5], self.total_bytes)
            if realtime:
                t = packet[1]
                if self._first_ns is None:
                    self._first_ns = t
                if (ahead := (t - self._first_ns) / 1e9 - (time.perf_counter() - self._wall0)) > 0:
                    time.sleep(ahead)
            yield packet
