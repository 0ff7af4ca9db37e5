"""P2OS packet framing and checksum (both directions), pure and incremental.

Frame layout (devices.md 2.2)::

    byte   0     1     2     3          4 .. N        N+1    N+2
         +-----+-----+-----+----------+-------------+------+------+
         | FA  | FB  |  N  | type/cmd | data (LE)   | ck_H | ck_L |
         +-----+-----+-----+----------+-------------+------+------+
                       N = 1 (type) + len(data) + 2 (checksum); whole frame = N + 3 bytes

Checksum (devices.md 2.3) over the N-2 bytes from the type byte to the last data
byte: sum the bytes pairwise as big-endian 16-bit words modulo 65536; an odd
byte left over is XORed into the low byte; sent high byte first.

:func:`decode` is the pure core, ``decode(buffer) -> (consumed, frame_or_None)``:
``(0, None)`` means "need more bytes"; ``(n, None)`` with ``n > 0`` means ``n``
bytes were dropped (the reason is counted into ``stats`` when given);
``(n, frame)`` is one good frame. :class:`P2osFrameDecoder` keeps the buffer and
takes arbitrary chunks. Bad input never raises: it is counted and skipped, and
the decoder resynchronises at the next ``FA FB`` candidate.
"""

from __future__ import annotations

import struct
from collections.abc import MutableMapping
from dataclasses import dataclass

__all__ = [
    "HEADER", "MIN_LENGTH", "MAX_LENGTH", "MAX_FRAME_BYTES", "DROP_REASONS",
    "Frame", "checksum", "encode_frame", "decode", "P2osFrameDecoder",
]

HEADER = b"\xfa\xfb"
#: smallest N: the type byte plus the two checksum bytes
MIN_LENGTH = 3
#: P2OS drops commands with N > 200 (PBMAN p. 36); a SIP's N is below 201
MAX_LENGTH = 200
MAX_FRAME_BYTES = MAX_LENGTH + 3
MAX_PAYLOAD = MAX_LENGTH - 3

#: every reason a byte can be dropped, as a key of ``stats``
DROP_REASONS = ("junk_bytes", "bad_length", "bad_checksum")


@dataclass(frozen=True, slots=True)
class Frame:
    """One checked frame: the type (server) or command (client) byte and the data after it."""

    type_id: int
    payload: bytes

    def encode(self) -> bytes:
        return encode_frame(self.type_id, self.payload)


#: ``>nH`` structs by word count n, for the frame sizes P2OS uses (built on first use)
_WORD_STRUCTS: dict[int, struct.Struct] = {}


def checksum(body: bytes | bytearray | memoryview) -> int:
    """P2OS checksum of ``body`` = the type byte and the data (devices.md 2.3).

    The big-endian 16-bit words are unpacked at once and summed (a sum taken
    modulo 65536 at the end equals the running sum modulo 65536).
    """
    data = bytes(body)
    return _checksum_at(data, 0, len(data))


def _checksum_at(buf: bytes | bytearray, start: int, n: int) -> int:
    """:func:`checksum` of ``buf[start:start + n]``, read in place (no copy of the bytes)."""
    words = n >> 1
    fmt = _WORD_STRUCTS.get(words)
    if fmt is None:
        fmt = struct.Struct(f">{words}H")
        if words <= MAX_LENGTH:
            _WORD_STRUCTS[words] = fmt
    c = sum(fmt.unpack_from(buf, start)) & 0xFFFF
    if n & 1:
        c ^= buf[start + n - 1]
    return c


def encode_frame(type_id: int, payload: bytes | bytearray = b"") -> bytes:
    """Frame ``type_id`` + ``payload``; ValueError if it cannot fit in one frame."""
    if not 0 <= type_id <= 0xFF:
        raise ValueError(f"type/command byte must be 0..255, got {type_id}")
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the P2OS limit of {MAX_PAYLOAD}")
    body = bytes([type_id]) + bytes(payload)
    ck = checksum(body)
    return HEADER + bytes([len(body) + 2]) + body + bytes([ck >> 8, ck & 0xFF])


def _count(stats: MutableMapping[str, int] | None, key: str, n: int = 1) -> None:
    if stats is not None:
        stats[key] = stats.get(key, 0) + n


def decode(buffer: bytes | bytearray | memoryview,
           stats: MutableMapping[str, int] | None = None) -> tuple[int, Frame | None]:
    """Look at the start of ``buffer``; return ``(consumed, frame_or_None)``.

    * junk before a header: consumes the junk (a trailing lone ``FA`` is kept);
    * N < 3 or N > 200: consumes the two header bytes (``bad_length``);
    * checksum mismatch: consumes the two header bytes (``bad_checksum``), so a
      real header hidden inside the rejected bytes is found on the next call;
    * incomplete frame: ``(0, None)``.
    """
    buf = bytes(buffer)
    start = buf.find(HEADER)
    if start < 0:
        keep = 1 if buf.endswith(HEADER[:1]) else 0
        junk = len(buf) - keep
        if junk:
            _count(stats, "junk_bytes", junk)
        return junk, None
    if start > 0:
        _count(stats, "junk_bytes", start)
        return start, None
    if len(buf) < 3:
        return 0, None
    length = buf[2]
    if length < MIN_LENGTH or length > MAX_LENGTH:
        _count(stats, "bad_length")
        return 2, None
    total = length + 3
    if len(buf) < total:
        return 0, None
    body = buf[3:total - 2]
    wire_ck = (buf[total - 2] << 8) | buf[total - 1]
    if checksum(body) != wire_ck:
        _count(stats, "bad_checksum")
        return 2, None
    _count(stats, "frames")
    return total, Frame(body[0], body[1:])


class P2osFrameDecoder:
    """Incremental decoder: ``feed(chunk) -> list[Frame]`` for arbitrary chunks.

    ``stats`` counts ``frames`` and every drop by reason (:data:`DROP_REASONS`,
    plus ``overflow`` if ``max_buffer`` were ever exceeded). The buffer never
    holds more than one maximal frame's worth of bytes between calls.
    """

    def __init__(self, *, max_buffer: int = 4 * MAX_FRAME_BYTES) -> None:
        if max_buffer < MAX_FRAME_BYTES:
            raise ValueError(f"max_buffer must be >= {MAX_FRAME_BYTES}, got {max_buffer}")
        self.max_buffer = max_buffer
        self._buf = bytearray()
        self.stats: dict[str, int] = {"frames": 0, "junk_bytes": 0, "bad_length": 0,
                                      "bad_checksum": 0, "overflow": 0}

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget a partial frame (e.g. after a reconnect)."""
        self._buf.clear()

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        frames: list[Frame] = []
        data = memoryview(bytes(chunk))
        step = MAX_FRAME_BYTES
        buf, stats = self._buf, self.stats
        # Take a big chunk in slices so the buffer stays small. Frames are decoded in place
        # (_decode_at: decode() of buf[pos:] without copying it); the consumed bytes are
        # dropped once per slice.
        for offset in range(0, len(data), step):
            buf += data[offset:offset + step]
            n = len(buf)
            pos = 0
            while pos < n:
                consumed, frame = _decode_at(buf, pos, n, stats)
                if consumed == 0:
                    break
                pos += consumed
                if frame is not None:
                    frames.append(frame)
            if pos:
                del buf[:pos]
            if len(buf) > self.max_buffer:  # cannot happen with MAX_LENGTH; kept as a guard
                stats["overflow"] += len(buf)
                buf.clear()
        return frames


def _decode_at(buf: bytearray, pos: int, n: int, stats: MutableMapping[str, int]) -> tuple[int, Frame | None]:
    """:func:`decode` of ``buf[pos:n]`` (same results, same counts), reading ``buf`` in place."""
    start = buf.find(HEADER, pos)
    if start < 0:
        junk = n - pos - (1 if buf[n - 1] == 0xFA else 0)  # a trailing lone FA is kept
        if junk:
            _count(stats, "junk_bytes", junk)
        return junk, None
    if start > pos:
        _count(stats, "junk_bytes", start - pos)
        return start - pos, None
    if n - pos < 3:
        return 0, None
    length = buf[pos + 2]
    if length < MIN_LENGTH or length > MAX_LENGTH:
        _count(stats, "bad_length")
        return 2, None
    total = length + 3
    if n - pos < total:
        return 0, None
    end = pos + total - 2  # the body is buf[pos + 3:end], the checksum buf[end:end + 2]
    if _checksum_at(buf, pos + 3, length - 2) != (buf[end] << 8) | buf[end + 1]:
        _count(stats, "bad_checksum")
        return 2, None
    _count(stats, "frames")
    return total, Frame(buf[pos + 3], bytes(buf[pos + 4:end]))
