"""pcapng at the block level: build whole blocks in memory, read them back robustly.

Every block has the same frame (all fields in the section's byte order; this
writer always writes little-endian)::

    +0  u32 block type
    +4  u32 total length (the whole block, multiple of 4)
    +8  ... body, padded to 4 bytes ...
    -4  u32 total length again

Options inside a body: ``<HH`` (code, length) + value padded to 4, ending with
option 0 / length 0.

Section Header Block (type 0x0A0D0D0A)::

    +8  u32 byte-order magic 0x1A2B3C4D   +12 u16 major 1  +14 u16 minor 0
    +16 i64 section length (-1 = unknown)  +24 options (4 shb_userappl)

Interface Description Block (type 1)::

    +8  u16 link type  +10 u16 reserved  +12 u32 snaplen (0 = none)
    +16 options: 2 if_name (text), 9 if_tsresol (1 byte; 9 = nanoseconds)

Enhanced Packet Block (type 6)::

    +8  u32 interface id  +12 u32 ts high  +16 u32 ts low   (64-bit count of if_tsresol units)
    +20 u32 captured len  +24 u32 original len  +28 packet bytes padded to 4
    ... options: 2 epb_flags (u32, bits 0-1 direction: 1 inbound, 2 outbound), 1 opt_comment

The reader never trusts a length before checking it against the bytes left in
the file and a per-block cap (:data:`MAX_BLOCK_BYTES`); a block cut short at the
end of the file (a crashed writer) ends the iteration with a warning, keeping
everything before it. A packet whose block frame is whole (its leading and trailing
lengths agree) but whose inside is unusable (a captured length past the block, an
interface never described) is skipped with a warning and counted (``skipped_blocks``):
the blocks after it are read. Structural damage elsewhere is a :class:`CaptureError`
naming the byte offset. Nothing is ever evaluated or unpickled.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

from firmware_bridge.errors import CaptureError

__all__ = [
    "BLOCK_EPB",
    "BLOCK_IDB",
    "BLOCK_SHB",
    "BYTE_ORDER_MAGIC",
    "EPB_INBOUND",
    "EPB_OUTBOUND",
    "MAX_BLOCK_BYTES",
    "Interface",
    "Packet",
    "PcapngReader",
    "epb_block",
    "idb_block",
    "shb_block",
]

BLOCK_SHB = 0x0A0D0D0A
BLOCK_IDB = 0x00000001
BLOCK_SPB = 0x00000003
BLOCK_EPB = 0x00000006
BYTE_ORDER_MAGIC = 0x1A2B3C4D

OPT_END = 0
OPT_COMMENT = 1
OPT_SHB_USERAPPL = 4
OPT_IF_NAME = 2
OPT_IF_TSRESOL = 9
OPT_EPB_FLAGS = 2

EPB_INBOUND = 1
EPB_OUTBOUND = 2

#: No block of ours is anywhere near this; a longer one is corruption or hostility.
MAX_BLOCK_BYTES = 1 << 20

_BLOCK_HEAD = "<II"  # type, total length
_SHB_BODY = "<IHHq"  # magic, major, minor, section length
_IDB_BODY = "<HHI"  # linktype, reserved, snaplen
_EPB_BODY = "<IIIII"  # iface, ts_high, ts_low, caplen, origlen

#: read-ahead of the block walker (blocks are parsed out of this buffer, not read one by one)
_CHUNK_BYTES = 1 << 18
_U32_LE = struct.Struct("<I")
_U32_BE = struct.Struct(">I")
#: per byte order: block head, u32, EPB body head, option head
_STRUCTS = {e: (struct.Struct(e + "II"), struct.Struct(e + "I"), struct.Struct(e + "IIIII"), struct.Struct(e + "HH"))
            for e in "<>"}
#: per byte order: an EPB's block head and body head in one (type, total, iface, ts_hi, ts_lo, caplen, origlen),
#: the usual option run (epb_flags code, length 4, value, then the end option's code and length), and that
#: run followed by the block trailer (the whole tail of a flags-only EPB in one unpack)
_EPB_FAST = {e: (struct.Struct(e + "IIIIIII"), struct.Struct(e + "HHIHHI")) for e in "<>"}


def _pad4(n: int) -> int:
    return (4 - n % 4) % 4


def _option(code: int, value: bytes) -> bytes:
    return struct.pack("<HH", code, len(value)) + value + b"\0" * _pad4(len(value))


def _options(opts: list[tuple[int, bytes]]) -> bytes:
    if not opts:
        return b""
    return b"".join(_option(c, v) for c, v in opts) + struct.pack("<HH", OPT_END, 0)


def _block(block_type: int, body: bytes) -> bytes:
    body += b"\0" * _pad4(len(body))
    total = len(body) + 12
    return struct.pack(_BLOCK_HEAD, block_type, total) + body + struct.pack("<I", total)


def shb_block(user_appl: str | None = "firmware-bridge") -> bytes:
    """A Section Header Block (version 1.0, section length unknown)."""
    opts = [(OPT_SHB_USERAPPL, user_appl.encode())] if user_appl else []
    return _block(BLOCK_SHB, struct.pack(_SHB_BODY, BYTE_ORDER_MAGIC, 1, 0, -1) + _options(opts))


def idb_block(linktype: int, name: str, *, tsresol: int = 9, snaplen: int = 0) -> bytes:
    """An Interface Description Block with ``if_name`` and ``if_tsresol`` (9 = ns)."""
    if not 0 <= linktype <= 0xFFFF:
        raise ValueError(f"linktype must fit in 16 bits, got {linktype}")
    opts = [(OPT_IF_NAME, name.encode()), (OPT_IF_TSRESOL, bytes([tsresol]))]
    return _block(BLOCK_IDB, struct.pack(_IDB_BODY, linktype, 0, snaplen) + _options(opts))


def epb_block(iface_id: int, t_ns: int, payload: bytes, *, flags: int | None = None,
              comment: str | None = None) -> bytes:
    """An Enhanced Packet Block; ``t_ns`` is integer nanoseconds since the epoch (if_tsresol 9)."""
    if t_ns < 0 or t_ns >= 1 << 64:
        raise ValueError(f"t_ns out of range: {t_ns}")
    opts: list[tuple[int, bytes]] = []
    if flags is not None:
        opts.append((OPT_EPB_FLAGS, struct.pack("<I", flags)))
    if comment:
        opts.append((OPT_COMMENT, comment.encode()))
    n = len(payload)
    body = struct.pack(_EPB_BODY, iface_id, t_ns >> 32, t_ns & 0xFFFFFFFF, n, n)
    body += bytes(payload) + b"\0" * _pad4(n) + _options(opts)
    return _block(BLOCK_EPB, body)


# -- reading -----------------------------------------------------------------------


@dataclass(frozen=True)
class Interface:
    """One IDB of the current section."""

    index: int
    linktype: int
    name: str
    #: timestamp units per second (1e9 for if_tsresol 9; 1e6 by default)
    units_per_s: int = 1_000_000


@dataclass(frozen=True)
class Packet:
    """One EPB (or SPB) with its interface, integer-ns time, flags and comment."""

    interface: Interface
    t_ns: int
    data: bytes
    flags: int | None = None
    comment: str | None = None
    offset: int = 0

    @property
    def direction(self) -> str | None:
        """``"in"``, ``"out"`` or None from ``epb_flags`` bits 0-1."""
        if self.flags is None:
            return None
        return {EPB_INBOUND: "in", EPB_OUTBOUND: "out"}.get(self.flags & 3)


def _tsresol_units(raw: int) -> int | None:
    if raw & 0x80:
        exp = raw & 0x7F
        return 1 << exp if exp <= 63 else None
    return 10**raw if raw <= 18 else None


@dataclass
class PcapngReader:
    """Iterate the packets of a pcapng file; problems go to ``warnings`` or raise CaptureError.

    >>> # for pkt in PcapngReader("x.pcapng"): print(pkt.interface.name, pkt.t_ns)
    """

    path: str | os.PathLike[str]
    max_block_bytes: int = MAX_BLOCK_BYTES
    warnings: list[str] = field(default_factory=list)
    interfaces: list[Interface] = field(default_factory=list)
    skipped_blocks: int = 0

    def _warn(self, offset: int, message: str) -> None:
        self.warnings.append(f"{os.fspath(self.path)} at offset {offset}: {message}")

    def _error(self, offset: int, message: str) -> CaptureError:
        return CaptureError(message, offset=offset, path=os.fspath(self.path))

    def __iter__(self) -> Iterator[Packet]:
        for iface, t_ns, data, flags, comment, offset in self.iter_raw():
            yield Packet(iface, t_ns, data, flags, comment, offset)

    def iter_raw(self) -> Iterator[tuple[Interface, int, bytes, int | None, str | None, int]]:
        """The packets as plain ``(interface, t_ns, data, flags, comment, offset)`` tuples.

        The same packets, warnings and errors as iterating :class:`Packet` objects,
        without building one object per packet (replay's hot loop reads this).
        """
        return self._iter_file()  # a generator: the file is opened at the first next(), as before

    def _iter_file(self) -> Iterator[tuple[Interface, int, bytes, int | None, str | None, int]]:
        """Walk the blocks of the file through a read-ahead buffer of ``_CHUNK_BYTES``.

        Enhanced Packet Blocks, nearly every block of a capture, are parsed inline
        (their flags/comment options included); every other block type goes
        through :meth:`_block`. Every length is checked before it is used.
        """
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            offset = 0  # file offset of the block being parsed
            buf = b""
            base = 0  # file offset of buf[0]
            endian = "<"
            seen_shb = False
            head_s, u32_s, epb_s, opt_s = _STRUCTS["<"]
            max_block = self.max_block_bytes
            interfaces = self.interfaces
            epb_head_s, flags_tail_s = _EPB_FAST["<"]
            while offset < size:
                pos = offset - base
                if seen_shb:
                    # Fastest path, a run of whole EPBs in the buffer in one of the two layouts the writer
                    # makes: [head 28 | data, padded | flags opt 8 | end opt 4 | trailer 4] or no options
                    # at all. The first block of another shape stops the run; the general walker below takes it.
                    blen = len(buf)
                    n_if = len(interfaces)
                    while pos + 28 <= blen:
                        btype_raw, total, iface_id, ts_hi, ts_lo, caplen, _orig = epb_head_s.unpack_from(buf, pos)
                        if (btype_raw != BLOCK_EPB or total < 32 or total > blen - pos or total & 3
                                or total > max_block or iface_id >= n_if):
                            break
                        data_at = pos + 28
                        opt = data_at + caplen + (-caplen & 3)
                        if opt + 16 == pos + total:
                            code, length, flags, code2, _len2, trailer = flags_tail_s.unpack_from(buf, opt)
                            if code != OPT_EPB_FLAGS or length != 4 or code2 != OPT_END or trailer != total:
                                break
                        elif opt + 4 == pos + total and u32_s.unpack_from(buf, opt)[0] == total:
                            flags = None
                        else:
                            break
                        iface = interfaces[iface_id]
                        ts = (ts_hi << 32) | ts_lo
                        units = iface.units_per_s
                        yield (iface, ts if units == 1_000_000_000 else ts * 1_000_000_000 // units,
                               buf[data_at:data_at + caplen], flags, None, offset)
                        offset += total
                        pos += total
                    if offset >= size:
                        break
                if len(buf) - pos < 8 or (btype := head_s.unpack_from(buf, pos))[1] > len(buf) - pos:
                    # refill: keep the unparsed tail, append the next chunk (or the whole block)
                    need = 8 if len(buf) - pos < 8 else head_s.unpack_from(buf, pos)[1]
                    left = size - base - len(buf)  # never ask for more than the file holds
                    buf = buf[pos:] + f.read(max(0, min(left, max(_CHUNK_BYTES, min(need, max_block)))))
                    base, pos = offset, 0
                    if len(buf) < 8:
                        self._warn(offset, f"truncated block header ({len(buf)} of 8 bytes); stopped")
                        return
                    btype = head_s.unpack_from(buf, 0)
                btype_raw, total = btype
                if btype_raw == BLOCK_SHB or not seen_shb:
                    (btype_le,) = _U32_LE.unpack_from(buf, pos)
                    if btype_le == BLOCK_SHB:
                        # The byte order is known only from the SHB's magic, after the length field.
                        if len(buf) - pos < 12:
                            self._warn(offset, "truncated section header; stopped")
                            return
                        if _U32_LE.unpack_from(buf, pos + 8)[0] == BYTE_ORDER_MAGIC:
                            endian = "<"
                        elif _U32_BE.unpack_from(buf, pos + 8)[0] == BYTE_ORDER_MAGIC:
                            endian = ">"
                        else:
                            raise self._error(offset + 8, f"bad byte-order magic 0x{buf[pos + 8:pos + 12].hex()} "
                                                          "in section header")
                        head_s, u32_s, epb_s, opt_s = _STRUCTS[endian]
                        epb_head_s, flags_tail_s = _EPB_FAST[endian]
                        seen_shb = True
                        self.interfaces = interfaces = []
                        btype_raw, total = head_s.unpack_from(buf, pos)
                    elif not seen_shb:
                        raise self._error(0, f"not a pcapng file (first block type 0x{btype_le:08x}, "
                                             f"expected section header 0x{BLOCK_SHB:08x})")
                if total < 12 or total % 4:
                    raise self._error(offset, f"bad block length {total} (block type 0x{btype_raw:08x})")
                if total > max_block:
                    raise self._error(offset, f"block length {total} exceeds the {max_block}-byte cap")
                if offset + total > size:
                    self._warn(offset, f"last block truncated ({size - offset} of {total} bytes); stopped")
                    return
                if len(buf) - pos < total:  # file shrank under us
                    self._warn(offset, "block truncated while reading; stopped")
                    return
                end = pos + total - 4  # the body is buf[pos + 8:end]
                (trailer,) = u32_s.unpack_from(buf, end)
                if trailer != total:
                    raise self._error(offset, f"trailing block length {trailer} != leading {total}")
                if btype_raw == BLOCK_EPB and total >= 32:
                    # EPB body: iface, ts_high, ts_low, caplen, origlen, data, options
                    iface_id, ts_hi, ts_lo, caplen, _orig = epb_s.unpack_from(buf, pos + 8)
                    data_at = pos + 28
                    if caplen > end - data_at:  # the block's frame is whole (both lengths agree): skip it
                        self._warn(offset, f"captured length {caplen} exceeds the block body; packet skipped")
                        self.skipped_blocks += 1
                        offset += total
                        continue
                    if iface_id >= len(interfaces):
                        self._warn(offset, f"packet names interface {iface_id}, which is not described; skipped")
                        self.skipped_blocks += 1
                        offset += total
                        continue
                    iface = interfaces[iface_id]
                    data = buf[data_at:data_at + caplen]
                    flags = comment = None
                    opt = data_at + caplen + (-caplen & 3)
                    seen_flags = seen_comment = False
                    while opt + 4 <= end:
                        code, length = opt_s.unpack_from(buf, opt)
                        opt += 4
                        if code == OPT_END:
                            break
                        if opt + length > end:
                            self._warn(offset, f"option {code} runs past the block end; options ignored")
                            break
                        if code == OPT_EPB_FLAGS and not seen_flags:
                            seen_flags = True
                            if length == 4:
                                (flags,) = u32_s.unpack_from(buf, opt)
                        elif code == OPT_COMMENT and not seen_comment:
                            seen_comment = True
                            comment = buf[opt:opt + length].decode("utf-8", "replace")
                        opt += length + (-length & 3)
                    ts = (ts_hi << 32) | ts_lo
                    units = iface.units_per_s
                    yield (iface, ts if units == 1_000_000_000 else ts * 1_000_000_000 // units,
                           data, flags, comment, offset)
                else:
                    body = buf[pos + 8:end]
                    pkt = self._block(btype_raw, body, endian, offset)
                    interfaces = self.interfaces
                    if pkt is not None:
                        yield (pkt.interface, pkt.t_ns, pkt.data, pkt.flags, pkt.comment, pkt.offset)
                offset += total

    def _parse_options(self, body: bytes, start: int, endian: str, offset: int) -> dict[int, bytes]:
        opts: dict[int, bytes] = {}
        pos = start
        while pos + 4 <= len(body):
            code, length = struct.unpack_from(endian + "HH", body, pos)
            pos += 4
            if code == OPT_END:
                break
            if pos + length > len(body):
                self._warn(offset, f"option {code} runs past the block end; options ignored")
                break
            opts.setdefault(code, body[pos:pos + length])
            pos += length + _pad4(length)
        return opts

    def _block(self, btype: int, body: bytes, endian: str, offset: int) -> Packet | None:
        if btype == BLOCK_SHB:
            if len(body) < 16:
                raise self._error(offset, "section header body too short")
            _magic, major, _minor, _slen = struct.unpack_from(endian + "IHHq", body)
            if major != 1:
                raise self._error(offset, f"unsupported pcapng major version {major}")
            return None
        if btype == BLOCK_IDB:
            if len(body) < 8:
                raise self._error(offset, "interface description body too short")
            linktype, _res, _snap = struct.unpack_from(endian + "HHI", body)
            opts = self._parse_options(body, 8, endian, offset)
            index = len(self.interfaces)
            name = opts.get(OPT_IF_NAME, f"if{index}".encode()).decode("utf-8", "replace")
            units = 1_000_000
            if OPT_IF_TSRESOL in opts and opts[OPT_IF_TSRESOL]:
                got = _tsresol_units(opts[OPT_IF_TSRESOL][0])
                if got is None:
                    self._warn(offset, f"unusable if_tsresol {opts[OPT_IF_TSRESOL][0]}; assuming microseconds")
                else:
                    units = got
            self.interfaces.append(Interface(index, linktype, name, units))
            return None
        if btype == BLOCK_EPB:
            if len(body) < 20:
                raise self._error(offset, "enhanced packet body too short")
            iface_id, ts_hi, ts_lo, caplen, _orig = struct.unpack_from(endian + "IIIII", body)
            if caplen > len(body) - 20:  # the frame around it is whole: the packet alone is lost
                self._warn(offset, f"captured length {caplen} exceeds the block body; packet skipped")
                self.skipped_blocks += 1
                return None
            if iface_id >= len(self.interfaces):
                self._warn(offset, f"packet names interface {iface_id}, which is not described; skipped")
                self.skipped_blocks += 1
                return None
            iface = self.interfaces[iface_id]
            data = body[20:20 + caplen]
            opts = self._parse_options(body, 20 + caplen + _pad4(caplen), endian, offset)
            flags = None
            if len(opts.get(OPT_EPB_FLAGS, b"")) == 4:
                (flags,) = struct.unpack(endian + "I", opts[OPT_EPB_FLAGS])
            comment = opts[OPT_COMMENT].decode("utf-8", "replace") if OPT_COMMENT in opts else None
            ts = (ts_hi << 32) | ts_lo
            t_ns = ts if iface.units_per_s == 1_000_000_000 else ts * 1_000_000_000 // iface.units_per_s
            return Packet(iface, t_ns, data, flags, comment, offset)
        # Unknown or uninteresting block types (NRB, ISB, SPB, custom): skipped by design.
        self.skipped_blocks += 1
        return None
