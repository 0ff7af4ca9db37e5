"""Record payloads for the four link types the bridge captures, as Wireshark reads them.

LINKTYPE_I2C_LINUX (209), one record per ``i2c_msg``::

    +0 u8      bus number (bits 0-6) | 0x80 when the record is an event
    +1 u32 BE  flags: data records bit 0 = read (I2C_M_RD); events: event bits
    +5 u8      address byte = (7-bit address << 1) | R/W     (data records only)
    +6 ...     the message's data bytes

  Wireshark 4.0 names event bits 0-9 (1 << 2 = "controller is operational").
  It has none for a NACK or a timeout, so the bridge uses private bits 16-18
  (:data:`I2C_EVENT_NACK`, :data:`I2C_EVENT_TIMEOUT`, :data:`I2C_EVENT_BUS_ERROR`)
  and puts the address and reason in the record's comment.

LINKTYPE_CAN_SOCKETCAN (227), 16 bytes (classic) or 72 (FD)::

    +0 u32 BE  id (bits 0-28) | 0x80000000 EFF | 0x40000000 RTR | 0x20000000 ERR
    +4 u8      data length   +5 u8 FD flags (0x01 BRS, 0x02 ESI, 0x04 FDF)   +6 u16 reserved
    +8 ...     data padded to 8 (classic) or 64 (FD) bytes

LINKTYPE_RTAC_SERIAL (250), 12-byte big-endian header then the chunk::

    +0 u32 ts_sec  +4 u32 ts_usec  (copy of the record time)
    +8 u8 event type (1 DATA_TX_START, 2 DATA_RX_START, ...)  +9 u8 UART control lines
    +10 u16 footer (0)  +12 ... payload bytes

LINKTYPE_WIRESHARK_UPPER_PDU (252), "bridge events": TLVs ``>HH`` tag, length
(string values NUL-padded to 4, padding counted), then ``0000 0000``, then the
payload. Tag 12 names the dissector; the bridge writes ``json`` (tshark 4.0
decodes it as JavaScript Object Notation) and a compact UTF-8 JSON object.

Decoders never raise anything but :class:`~firmware_bridge.errors.DecodeError`.
"""

from __future__ import annotations

import errno as _errno
import json
import re
import struct
from dataclasses import dataclass
from typing import Any

from firmware_bridge.errors import DecodeError

LINKTYPE_I2C_LINUX = 209
LINKTYPE_CAN_SOCKETCAN = 227
LINKTYPE_RTAC_SERIAL = 250
LINKTYPE_WIRESHARK_UPPER_PDU = 252

LINKTYPE_NAMES = {
    LINKTYPE_I2C_LINUX: "I2C_LINUX",
    LINKTYPE_CAN_SOCKETCAN: "CAN_SOCKETCAN",
    LINKTYPE_RTAC_SERIAL: "RTAC_SERIAL",
    LINKTYPE_WIRESHARK_UPPER_PDU: "WIRESHARK_UPPER_PDU",
}

# -- I2C ----------------------------------------------------------------------------

I2C_HEADER = ">BI"  # bus|event, flags
I2C_M_RD = 0x0001
I2C_EVENT_RECORD = 0x80
I2C_EVENT_ONLINE = 1 << 2
I2C_EVENT_OFFLINE = 1 << 3
I2C_EVENT_NACK = 1 << 16  # private: no acknowledge (EREMOTEIO/ENXIO)
I2C_EVENT_TIMEOUT = 1 << 17  # private: ETIMEDOUT
I2C_EVENT_BUS_ERROR = 1 << 18  # private: any other bus failure
I2C_EVENT_NAMES = {
    I2C_EVENT_ONLINE: "online",
    I2C_EVENT_OFFLINE: "offline",
    I2C_EVENT_NACK: "nack",
    I2C_EVENT_TIMEOUT: "timeout",
    I2C_EVENT_BUS_ERROR: "bus_error",
}


@dataclass(frozen=True)
class I2cMessage:
    """One ``i2c_msg`` as it went over the bus."""

    bus: int
    address: int
    is_read: bool
    data: bytes


@dataclass(frozen=True)
class I2cEvent:
    """A controller event or a failed transaction (``flags`` holds the event bits)."""

    bus: int
    flags: int

    @property
    def names(self) -> list[str]:
        return [name for bit, name in I2C_EVENT_NAMES.items() if self.flags & bit]


#: a failed call's event flag -> the errno a driver saw (the tap's translation, :mod:`.taps`, undone)
I2C_EVENT_ERRNO = {I2C_EVENT_NACK: _errno.EREMOTEIO, I2C_EVENT_TIMEOUT: _errno.ETIMEDOUT, I2C_EVENT_BUS_ERROR: _errno.EIO}
_AT_ADDRESS = re.compile(r" at 0x([0-9a-fA-F]{2})")


def i2c_failure(payload: bytes, comment: str | None) -> tuple[int, int] | None:
    """(address, errno) of a failed call recorded as an I2C event record: the Linux record has no
    address, the tap's comment names it (``... at 0x60 ...``); None when it does not."""
    m = _AT_ADDRESS.search(comment or "")
    if m is None:
        return None
    flags = int.from_bytes(payload[1:5], "big")
    return int(m.group(1), 16), next((e for bit, e in I2C_EVENT_ERRNO.items() if flags & bit), _errno.EIO)


def encode_i2c(msg: I2cMessage) -> bytes:
    if not 0 <= msg.bus <= 0x7F:
        raise ValueError(f"I2C bus number must be 0..127, got {msg.bus}")
    if not 0 <= msg.address <= 0x7F:
        raise ValueError(f"I2C address must be 7-bit, got 0x{msg.address:x}")
    rd = 1 if msg.is_read else 0
    return struct.pack(I2C_HEADER, msg.bus, I2C_M_RD if rd else 0) + bytes([(msg.address << 1) | rd]) + msg.data


def encode_i2c_event(bus: int, flags: int) -> bytes:
    if not 0 <= bus <= 0x7F:
        raise ValueError(f"I2C bus number must be 0..127, got {bus}")
    return struct.pack(I2C_HEADER, bus | I2C_EVENT_RECORD, flags & 0xFFFFFFFF)


def decode_i2c(payload: bytes) -> I2cMessage | I2cEvent:
    if len(payload) < 5:
        raise DecodeError(f"I2C record of {len(payload)} bytes is shorter than its 5-byte header")
    first, flags = struct.unpack_from(I2C_HEADER, payload)
    bus = first & 0x7F
    if first & I2C_EVENT_RECORD:
        return I2cEvent(bus, flags)
    if len(payload) < 6:
        raise DecodeError("I2C data record has no address byte")
    addr_byte = payload[5]
    return I2cMessage(bus, addr_byte >> 1, bool(flags & I2C_M_RD), bytes(payload[6:]))


# -- CAN ----------------------------------------------------------------------------

CAN_HEADER = ">IBBH"  # id|flags, len, fd flags, reserved
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x7FF
CANFD_BRS = 0x01
CANFD_ESI = 0x02
CANFD_FDF = 0x04


@dataclass(frozen=True)
class SocketCanRecord:
    """One SocketCAN frame as a pcapng record carries it (link type 227): classic or FD, data, remote or
    error frame. Not the codec's :class:`firmware_bridge.protocols.can_frames.CanFrame` (a classic data
    frame of the gyro DBC): this is the link layer, whatever its payload."""

    arbitration_id: int
    data: bytes = b""
    is_extended: bool = False
    is_remote: bool = False
    is_error: bool = False
    is_fd: bool = False
    bitrate_switch: bool = False
    error_state_indicator: bool = False
    #: for RTR frames, the requested length (data is empty)
    dlc: int | None = None


def encode_can(frame: SocketCanRecord) -> bytes:
    mask = CAN_EFF_MASK if frame.is_extended else CAN_SFF_MASK
    if not 0 <= frame.arbitration_id <= mask:
        raise ValueError(f"CAN id 0x{frame.arbitration_id:x} does not fit a "
                         f"{'29' if frame.is_extended else '11'}-bit identifier")
    max_len = 64 if frame.is_fd else 8
    if len(frame.data) > max_len:
        raise ValueError(f"CAN{' FD' if frame.is_fd else ''} data of {len(frame.data)} bytes exceeds {max_len}")
    can_id = frame.arbitration_id
    if frame.is_extended:
        can_id |= CAN_EFF_FLAG
    if frame.is_remote:
        can_id |= CAN_RTR_FLAG
    if frame.is_error:
        can_id |= CAN_ERR_FLAG
    fd_flags = 0
    if frame.is_fd:
        fd_flags = CANFD_FDF | (CANFD_BRS if frame.bitrate_switch else 0) | (
            CANFD_ESI if frame.error_state_indicator else 0)
    length = frame.dlc if frame.is_remote and frame.dlc is not None else len(frame.data)
    return struct.pack(CAN_HEADER, can_id, length, fd_flags, 0) + frame.data.ljust(max_len, b"\0")


def decode_can(payload: bytes) -> SocketCanRecord:
    if len(payload) < 8:
        raise DecodeError(f"CAN record of {len(payload)} bytes is shorter than its 8-byte header")
    can_id, length, fd_flags, _res = struct.unpack_from(CAN_HEADER, payload)
    is_fd = bool(fd_flags & CANFD_FDF) or len(payload) == 72
    is_remote = bool(can_id & CAN_RTR_FLAG)
    if length > (64 if is_fd else 8):
        raise DecodeError(f"CAN length {length} is too long for a {'FD' if is_fd else 'classic'} frame")
    if not is_remote and 8 + length > len(payload):
        raise DecodeError(f"CAN length {length} exceeds the record ({len(payload) - 8} data bytes)")
    extended = bool(can_id & CAN_EFF_FLAG)
    return SocketCanRecord(
        arbitration_id=can_id & CAN_EFF_MASK,
        data=b"" if is_remote else bytes(payload[8:8 + length]),
        is_extended=extended,
        is_remote=is_remote,
        is_error=bool(can_id & CAN_ERR_FLAG),
        is_fd=is_fd,
        bitrate_switch=bool(fd_flags & CANFD_BRS),
        error_state_indicator=bool(fd_flags & CANFD_ESI),
        dlc=length if is_remote else None,
    )


# -- serial (RTAC) ------------------------------------------------------------------

RTAC_HEADER = ">IIBBH"  # ts_sec, ts_usec, event, control lines, footer
RTAC_HEADER_LEN = struct.calcsize(RTAC_HEADER)
RTAC_STATUS_CHANGE = 0
RTAC_DATA_TX_START = 1
RTAC_DATA_RX_START = 2
RTAC_DATA_TX_END = 3
RTAC_DATA_RX_END = 4
RTAC_CAPTURE_DATA_LOST = 5
RTAC_CAPTURE_COMPLETE = 6
RTAC_FRAMING_ERROR = 7
RTAC_PARITY_ERROR = 8
RTAC_SERIAL_BREAK_EVENT = 9
RTAC_SERIAL_OVERFLOW_EVENT = 10
RTAC_LINE_CTS = 0x01
RTAC_LINE_DCD = 0x02
RTAC_LINE_DSR = 0x04
RTAC_LINE_RTS = 0x08
RTAC_LINE_DTR = 0x10
RTAC_LINE_RING = 0x20
RTAC_LINE_MBOK = 0x40
#: what a host port normally asserts: RTS and DTR (the tested record's 0x18)
RTAC_DEFAULT_LINES = RTAC_LINE_RTS | RTAC_LINE_DTR


@dataclass(frozen=True)
class SerialChunk:
    """One read() or write() chunk of a byte stream."""

    event: int
    data: bytes
    lines: int = RTAC_DEFAULT_LINES
    ts_sec: int = 0
    ts_usec: int = 0

    @property
    def is_tx(self) -> bool:
        return self.event == RTAC_DATA_TX_START


def encode_rtac(t_ns: int, event: int, data: bytes, *, lines: int = RTAC_DEFAULT_LINES) -> bytes:
    if not 0 <= event <= 0xFF:
        raise ValueError(f"RTAC event type must be a byte, got {event}")
    sec, rem_ns = divmod(t_ns, 1_000_000_000)
    return struct.pack(RTAC_HEADER, sec & 0xFFFFFFFF, rem_ns // 1000, event, lines & 0xFF, 0) + bytes(data)


def decode_rtac(payload: bytes) -> SerialChunk:
    if len(payload) < RTAC_HEADER_LEN:
        raise DecodeError(f"RTAC serial record of {len(payload)} bytes is shorter than its 12-byte header")
    sec, usec, event, lines, _footer = struct.unpack_from(RTAC_HEADER, payload)
    return SerialChunk(event, bytes(payload[RTAC_HEADER_LEN:]), lines, sec, usec)


# -- bridge events (UPPER_PDU with JSON) --------------------------------------------

EXP_PDU_TAG_END = 0
EXP_PDU_TAG_DISSECTOR_NAME = 12
EXP_PDU_TAG_COL_PROT_TEXT = 33
EXP_PDU_TAG_P2P_DIRECTION = 35
EVENT_DISSECTOR = "json"


def _tlv(tag: int, value: bytes) -> bytes:
    value = value + b"\0" * ((4 - len(value) % 4) % 4)
    return struct.pack(">HH", tag, len(value)) + value


def encode_upper_pdu(payload: bytes, *, dissector: str = EVENT_DISSECTOR, protocol_text: str | None = None,
                     direction: int | None = None) -> bytes:
    """Exported-PDU TLVs (dissector name, optional column text and P2P direction) then ``payload``."""
    out = _tlv(EXP_PDU_TAG_DISSECTOR_NAME, dissector.encode("ascii"))
    if protocol_text:
        out += _tlv(EXP_PDU_TAG_COL_PROT_TEXT, protocol_text.encode() + b"\0")
    if direction is not None:
        out += struct.pack(">HHI", EXP_PDU_TAG_P2P_DIRECTION, 4, direction)
    return out + struct.pack(">HH", EXP_PDU_TAG_END, 0) + bytes(payload)


def decode_upper_pdu(payload: bytes) -> tuple[dict[int, bytes], bytes]:
    """Return ({tag: value}, inner payload). Raises DecodeError on a TLV running past the end."""
    tags: dict[int, bytes] = {}
    pos = 0
    while True:
        if pos + 4 > len(payload):
            raise DecodeError("exported-PDU record ends inside its tag list")
        tag, length = struct.unpack_from(">HH", payload, pos)
        pos += 4
        if tag == EXP_PDU_TAG_END:
            return tags, bytes(payload[pos:])
        if pos + length > len(payload):
            raise DecodeError(f"exported-PDU tag {tag} of length {length} runs past the record")
        tags[tag] = bytes(payload[pos:pos + length])
        pos += length


def dissector_name(tags: dict[int, bytes]) -> str:
    return tags.get(EXP_PDU_TAG_DISSECTOR_NAME, b"").rstrip(b"\0").decode("ascii", "replace")


def encode_event(event: dict[str, Any]) -> bytes:
    """A bridge event (a dict with at least ``"kind"``) as an UPPER_PDU JSON record."""
    if "kind" not in event:
        raise ValueError("a bridge event needs a 'kind' key")
    body = json.dumps(event, separators=(",", ":"), sort_keys=True, allow_nan=False).encode()
    return encode_upper_pdu(body)


#: the tag list :func:`encode_event` writes: dissector name "json" (4 bytes, no padding), then the end tag
EVENT_PREFIX = _tlv(EXP_PDU_TAG_DISSECTOR_NAME, EVENT_DISSECTOR.encode("ascii")) + struct.pack(">HH", EXP_PDU_TAG_END, 0)


def decode_event(payload: bytes) -> dict[str, Any]:
    if payload[:len(EVENT_PREFIX)] == EVENT_PREFIX:  # the writer's exact tag list: the JSON follows it
        body = bytes(payload[len(EVENT_PREFIX):])
    else:
        tags, body = decode_upper_pdu(payload)
        name = dissector_name(tags)
        if name != EVENT_DISSECTOR:
            raise DecodeError(f"exported PDU for dissector {name!r}, not a bridge JSON event")
    try:
        obj = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise DecodeError(f"bridge event is not valid JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise DecodeError("bridge event JSON is not an object")
    return obj
