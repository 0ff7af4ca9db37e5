"""pcapng blocks and link-type records against the byte layouts of capture-and-transports.md section 1."""

from __future__ import annotations

import struct

import pytest

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.pcapng import PcapngReader, epb_block, idb_block, shb_block
from firmware_bridge.capture.reader import read_capture
from firmware_bridge.errors import CaptureError, DecodeError


def h(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


# -- blocks, written out by hand from the layout in the doc (1.2) ---------------------------

def test_shb_bytes_match_the_layout():
    # type 0A0D0D0A, total 28, magic 1A2B3C4D, version 1.0, section length -1, total again
    assert shb_block(user_appl=None) == h("0a0d0d0a 1c000000 4d3c2b1a 0100 0000 ffffffffffffffff 1c000000")


def test_shb_user_appl_option_is_padded_and_terminated():
    block = shb_block(user_appl="fb")
    # body 16 + option(4 + "fb" padded to 4) + end option 4 = 28 -> total 40
    assert block == h("0a0d0d0a 28000000 4d3c2b1a 0100 0000 ffffffffffffffff"
                      "0400 0200 66620000 0000 0000 28000000")


def test_idb_bytes_carry_linktype_name_and_nanosecond_resolution():
    # linktype 209, reserved, snaplen 0; if_name "i2c-1" (5 bytes, padded to 8); if_tsresol 9; end
    assert idb_block(209, "i2c-1") == h(
        "01000000 2c000000 d100 0000 00000000"
        "0200 0500 6932632d31 000000"
        "0900 0100 09 000000"
        "0000 0000 2c000000")


def test_epb_bytes_integer_ns_timestamp_flags_and_comment():
    t_ns = 1_700_000_000_000_100_000  # = 0x17979cfe_362b86a0 ns
    block = epb_block(0, t_ns, h("01 00000000 c0 02"), flags=2, comment="ok")
    assert block == h(
        "06000000 3c000000"
        "00000000 fe9c9717 a0862b36 07000000 07000000"
        "0100000000c002 00"
        "0200 0400 02000000"
        "0100 0200 6f6b0000"
        "0000 0000 3c000000")


def test_epb_rejects_negative_time():
    with pytest.raises(ValueError):
        epb_block(0, -1, b"")


# -- link-type records: the doc's tested vectors -------------------------------------------

@pytest.mark.parametrize(("msg", "wire"), [
    (lt.I2cMessage(1, 0x60, False, b"\x02"), "01 00000000 c0 02"),        # set pointer to 2
    (lt.I2cMessage(1, 0x60, True, b"\x0d\x7a"), "01 00000001 c1 0d 7a"),   # 0x0D7A = 3450 -> 345.0 deg
])
def test_i2c_records_match_the_doc(msg, wire):
    assert lt.encode_i2c(msg) == h(wire)
    assert lt.decode_i2c(h(wire)) == msg
    # recompute the address byte from the rule: (7-bit addr << 1) | R/W
    assert h(wire)[5] == (0x60 << 1) | msg.is_read


def test_i2c_event_record_controller_online():
    assert lt.encode_i2c_event(1, lt.I2C_EVENT_ONLINE) == h("81 00000004")
    ev = lt.decode_i2c(h("81 00000004"))
    assert ev == lt.I2cEvent(1, 4) and ev.names == ["online"]


def test_i2c_nack_event_is_a_private_bit_and_named():
    ev = lt.decode_i2c(lt.encode_i2c_event(3, lt.I2C_EVENT_NACK))
    assert ev.bus == 3 and ev.names == ["nack"]


@pytest.mark.parametrize(("frame", "wire"), [
    (lt.SocketCanRecord(0x123, h("11223344")), "00000123 04 00 0000 11223344 00000000"),
    (lt.SocketCanRecord(0x18FF50E5, h("0102030405060708"), is_extended=True), "98ff50e5 08 00 0000 0102030405060708"),
])
def test_can_records_match_the_doc(frame, wire):
    assert lt.encode_can(frame) == h(wire)
    assert lt.decode_can(h(wire)) == frame


def test_can_fd_record_is_72_bytes_with_fdf_and_brs():
    frame = lt.SocketCanRecord(0x42, bytes(range(12)), is_fd=True, bitrate_switch=True)
    wire = lt.encode_can(frame)
    assert len(wire) == 72 and wire[4] == 12 and wire[5] == 0x04 | 0x01
    assert lt.decode_can(wire) == frame


def test_can_rtr_keeps_requested_length():
    frame = lt.SocketCanRecord(0x7FF, b"", is_remote=True, dlc=3)
    wire = lt.encode_can(frame)
    assert wire[:5] == h("400007ff 03")
    assert lt.decode_can(wire) == frame


def test_can_rejects_ids_that_do_not_fit():
    with pytest.raises(ValueError):
        lt.encode_can(lt.SocketCanRecord(0x800, b""))


def test_rtac_record_matches_the_doc():
    t_ns = 0x6553F100 * 1_000_000_000 + 0xBB8 * 1000  # 1700000000 s + 3000 us
    wire = "6553f100 00000bb8 01 18 0000 fafb03000000"
    assert lt.encode_rtac(t_ns, lt.RTAC_DATA_TX_START, h("fafb03000000")) == h(wire)
    chunk = lt.decode_rtac(h(wire))
    assert chunk.event == 1 and chunk.lines == lt.RTAC_LINE_RTS | lt.RTAC_LINE_DTR
    assert chunk.data == h("fafb03000000") and chunk.ts_sec == 1_700_000_000 and chunk.ts_usec == 3000


def test_upper_pdu_record_matches_the_doc():
    wire = h("000c0004") + b"data" + h("00210008") + b"UART-TX\0" + h("00000000 fafb03000000")
    assert lt.encode_upper_pdu(h("fafb03000000"), dissector="data", protocol_text="UART-TX") == wire
    tags, inner = lt.decode_upper_pdu(wire)
    assert lt.dissector_name(tags) == "data" and inner == h("fafb03000000")


def test_bridge_event_is_json_behind_a_json_dissector_tag():
    wire = lt.encode_event({"kind": "tick", "n": 7})
    assert wire.startswith(h("000c0004") + b"json" + h("00000000"))
    assert wire[12:] == b'{"kind":"tick","n":7}'
    assert lt.decode_event(wire) == {"kind": "tick", "n": 7}


@pytest.mark.parametrize("bad", [b"", h("01 0000"), h("01 00000001")])
def test_short_i2c_records_are_decode_errors(bad):
    with pytest.raises(DecodeError):
        lt.decode_i2c(bad)


@pytest.mark.parametrize("bad", [h("00000123 09 00 0000") + bytes(8), h("00000123 04 00 0000 1122"), b"\0" * 7])
def test_bad_can_records_are_decode_errors(bad):
    with pytest.raises(DecodeError):
        lt.decode_can(bad)


@pytest.mark.parametrize("bad", [h("000c0010 6a736f6e"), b"\0\x0c", lt.encode_upper_pdu(b"[1]"),
                                 lt.encode_upper_pdu(b"\xff{"), lt.encode_upper_pdu(b"[" * 100000)])
def test_bad_events_are_decode_errors(bad):
    with pytest.raises(DecodeError):
        lt.decode_event(bad)


# -- reading files back -------------------------------------------------------------------

def _file(tmp_path, *blocks: bytes):
    path = tmp_path / "t.pcapng"
    path.write_bytes(b"".join(blocks))
    return path


def test_round_trip_of_the_combined_file(tmp_path):
    t0 = 1_700_000_000_000_000_000
    path = _file(
        tmp_path, shb_block(), idb_block(209, "i2c-1"), idb_block(227, "can0"), idb_block(250, "ttyS0"),
        epb_block(0, t0 + 100_000, h("01 00000000 c0 02"), flags=2),
        epb_block(0, t0 + 350_000, h("01 00000001 c1 0d 7a"), flags=1, comment="bearing 345.0"),
        epb_block(1, t0 + 1_000_000, h("00000123 04 00 0000 11223344 00000000")),
        epb_block(2, t0 + 3_000_000, h("6553f100 00000bb8 01 18 0000 fafb03000000"), flags=2),
    )
    reader = read_capture(path)
    recs = list(reader)
    assert reader.warnings == []
    assert [(r.interface, r.linktype, r.t_ns, r.direction) for r in recs] == [
        ("i2c-1", 209, t0 + 100_000, "out"), ("i2c-1", 209, t0 + 350_000, "in"),
        ("can0", 227, t0 + 1_000_000, None), ("ttyS0", 250, t0 + 3_000_000, "out")]
    assert recs[1].payload == lt.I2cMessage(1, 0x60, True, h("0d7a")) and recs[1].comment == "bearing 345.0"
    assert recs[2].payload.arbitration_id == 0x123 and recs[2].data == h("11223344")
    assert recs[3].data == h("fafb03000000")


def test_idb_without_tsresol_means_microseconds(tmp_path):
    body = struct.pack("<HHI", 250, 0, 0)
    idb = struct.pack("<II", 1, 12 + len(body)) + body + struct.pack("<I", 12 + len(body))
    path = _file(tmp_path, shb_block(), idb, epb_block(0, 1_700_000_000_000_001, b"x"))
    pkt = next(iter(PcapngReader(path)))
    assert pkt.t_ns == 1_700_000_000_000_001 * 1000


def test_big_endian_section_is_read(tmp_path):
    def be_block(btype: int, body: bytes) -> bytes:
        body += b"\0" * (-len(body) % 4)
        return struct.pack(">II", btype, len(body) + 12) + body + struct.pack(">I", len(body) + 12)
    shb = be_block(0x0A0D0D0A, struct.pack(">IHHq", 0x1A2B3C4D, 1, 0, -1))
    idb = be_block(1, struct.pack(">HHI", 227, 0, 0) + struct.pack(">HH", 9, 1) + b"\x09\0\0\0" + bytes(4))
    epb = be_block(6, struct.pack(">IIIII", 0, 1, 2, 16, 16) + h("00000123 04 00 0000 11223344 00000000"))
    pkt = next(iter(PcapngReader(_file(tmp_path, shb, idb, epb))))
    assert pkt.interface.linktype == 227 and pkt.t_ns == (1 << 32) + 2


def test_unknown_blocks_are_skipped(tmp_path):
    custom = struct.pack("<II", 0x00000BAD, 16) + b"abcd" + struct.pack("<I", 16)
    path = _file(tmp_path, shb_block(), idb_block(250, "s"), custom, epb_block(0, 5, b"q"))
    reader = PcapngReader(path)
    assert [p.data for p in reader] == [b"q"] and reader.skipped_blocks == 1


def test_unknown_linktype_records_pass_through_raw_with_a_warning(tmp_path):
    path = _file(tmp_path, shb_block(), idb_block(147, "user0"), epb_block(0, 1, b"\x01\x02"), epb_block(0, 2, b"z"))
    reader = read_capture(path)
    recs = list(reader)
    assert [r.payload for r in recs] == [b"\x01\x02", b"z"]
    assert len(reader.warnings) == 1 and "147" in reader.warnings[0]


def test_undecodable_record_is_kept_raw_and_counted(tmp_path):
    path = _file(tmp_path, shb_block(), idb_block(209, "i2c-1"), epb_block(0, 1, b"\x01\x00"),
                 epb_block(0, 2, h("01 00000000 c0 02")))
    reader = read_capture(path)
    recs = list(reader)
    assert recs[0].error is not None and recs[0].payload == b"\x01\x00"
    assert recs[1].payload == lt.I2cMessage(1, 0x60, False, b"\x02")
    assert reader.decode_errors == 1


def test_wrong_magic_is_a_capture_error_at_offset_zero(tmp_path):
    path = _file(tmp_path, h("d4c3b2a1 02000400") + bytes(16))  # a classic pcap header
    with pytest.raises(CaptureError) as info:
        list(PcapngReader(path))
    assert info.value.offset == 0


def test_trailing_length_mismatch_names_the_block_offset(tmp_path):
    good = shb_block() + idb_block(250, "s")
    bad = bytearray(epb_block(0, 1, b"abc"))
    bad[-4:] = struct.pack("<I", len(bad) + 4)
    with pytest.raises(CaptureError) as info:
        list(PcapngReader(_file(tmp_path, good, bytes(bad))))
    assert info.value.offset == len(good)


def test_truncated_last_block_keeps_the_good_part(tmp_path):
    blocks = [shb_block(), idb_block(250, "s")] + [epb_block(0, i, bytes([i]) * 5) for i in range(4)]
    data = b"".join(blocks)
    path = _file(tmp_path, data[:-7])
    reader = PcapngReader(path)
    assert [p.t_ns for p in reader] == [0, 1, 2]
    assert len(reader.warnings) == 1 and "truncated" in reader.warnings[0]
