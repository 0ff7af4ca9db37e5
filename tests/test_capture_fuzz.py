"""Hostile capture files: the reader gives CaptureError with an offset, or good records plus warnings.

Never another exception, and never an allocation driven by an untrusted length.
"""

from __future__ import annotations

import struct
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.inspect import format_inspection, inspect_capture
from firmware_bridge.capture.pcapng import MAX_BLOCK_BYTES, epb_block, idb_block, shb_block
from firmware_bridge.capture.reader import read_capture
from firmware_bridge.errors import CaptureError

T0 = 1_700_000_000_000_000_000
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def good_file() -> bytes:
    blocks = [shb_block(), idb_block(209, "i2c-1"), idb_block(227, "can0"), idb_block(250, "ttyS0"),
              idb_block(252, "events")]
    for i in range(6):
        blocks.append(epb_block(0, T0 + i, lt.encode_i2c(lt.I2cMessage(1, 0x60, bool(i % 2), bytes([i, 2]))),
                                flags=1 + i % 2))
        blocks.append(epb_block(1, T0 + i, lt.encode_can(lt.SocketCanRecord(0x120 + i, bytes([i]) * 4))))
        blocks.append(epb_block(2, T0 + i, lt.encode_rtac(T0, 2, bytes.fromhex("FAFB03000000")), comment="c"))
        blocks.append(epb_block(3, T0 + i, lt.encode_event({"kind": "tick", "i": i})))
    return b"".join(blocks)


GOOD = good_file()


def check_read(path) -> tuple[int, list[str]]:
    """Read everything; only CaptureError (with an offset) may escape. Returns (records, warnings)."""
    reader = read_capture(path)
    n = 0
    try:
        for rec in reader:
            n += 1
            assert isinstance(rec.t_ns, int)
    except CaptureError as exc:
        assert exc.offset is not None and exc.offset >= 0
        assert str(path) in str(exc)
    return n, reader.warnings


def check_inspect(path) -> None:
    try:
        text = format_inspection(inspect_capture(path))
    except CaptureError as exc:
        assert exc.offset is not None
    else:
        assert "records" in text


@SETTINGS
@given(st.binary(max_size=2048))
def test_random_bytes(tmp_path, data):
    path = tmp_path / "rand.pcapng"
    path.write_bytes(data)
    check_read(path)
    check_inspect(path)


@SETTINGS
@given(st.binary(max_size=512))
def test_random_bytes_after_a_valid_header(tmp_path, data):
    path = tmp_path / "tail.pcapng"
    path.write_bytes(shb_block() + idb_block(250, "s") + data)
    check_read(path)
    check_inspect(path)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, len(GOOD) - 1), st.integers(0, 255)), min_size=1, max_size=8),
       st.integers(0, len(GOOD)))
def test_corrupted_and_truncated_good_file(tmp_path, flips, keep):
    data = bytearray(GOOD)
    for pos, value in flips:
        data[pos] = value
    path = tmp_path / "mut.pcapng"
    path.write_bytes(bytes(data[:keep]))
    check_read(path)
    check_inspect(path)


def _boundaries(data: bytes) -> list[int]:
    """Offsets where blocks start, plus the end (written from the <II> block frame rule)."""
    out, pos = [0], 0
    while pos < len(data):
        pos += struct.unpack_from("<I", data, pos + 4)[0]
        out.append(pos)
    return out


BOUNDS = _boundaries(GOOD)
HEADER_BLOCKS = 5  # SHB + 4 IDBs, then one EPB per record


@SETTINGS
@given(st.integers(0, len(GOOD)))
def test_truncation_only_loses_the_torn_block(tmp_path, keep):
    path = tmp_path / "cut.pcapng"
    path.write_bytes(GOOD[:keep])
    reader = read_capture(path)
    n = len(list(reader))
    whole_blocks = sum(1 for end in BOUNDS[1:] if end <= keep)
    assert n == max(0, whole_blocks - HEADER_BLOCKS)
    if keep in BOUNDS:
        assert reader.warnings == []
    else:
        assert len(reader.warnings) == 1 and "truncated" in reader.warnings[0]


@SETTINGS
@given(st.integers(0, 0xFFFF).filter(lambda t: t not in lt.LINKTYPE_NAMES), st.binary(max_size=64))
def test_unknown_linktype_passes_records_raw(tmp_path, linktype, payload):
    path = tmp_path / "unk.pcapng"
    path.write_bytes(shb_block() + idb_block(linktype, "x") + epb_block(0, T0, payload))
    reader = read_capture(path)
    (rec,) = list(reader)
    assert rec.payload == payload and rec.linktype == linktype
    assert any(str(linktype) in w for w in reader.warnings)


# Measured in a child process: tracemalloc's peak counts every thread of the process, and a pytest
# worker may still run threads of earlier tests (a CI run saw 3.8 MB from them inside this window).
_PEAK_OF_READING = """
import sys, tracemalloc
from firmware_bridge.capture.reader import read_capture
from firmware_bridge.errors import CaptureError
tracemalloc.start()
try:
    list(read_capture(sys.argv[1]))
except CaptureError as err:
    _, peak = tracemalloc.get_traced_memory()
    print(err.offset, peak)
else:
    print("no error")
"""


@pytest.mark.parametrize("claimed", [0xFFFFFFF0, 0x7FFFFFFC, MAX_BLOCK_BYTES + 4])
def test_absurd_block_length_is_refused_without_allocating(tmp_path, claimed):
    head = shb_block() + idb_block(250, "s")
    path = tmp_path / "huge.pcapng"
    path.write_bytes(head + struct.pack("<II", 6, claimed) + bytes(64))
    child = subprocess.run([sys.executable, "-c", _PEAK_OF_READING, str(path)],
                           capture_output=True, text=True, timeout=60, check=True)
    offset, peak = child.stdout.split()
    assert int(offset) == len(head)
    assert int(peak) < 1 << 20  # far below the claimed size (the cap itself is 1 MiB)


def test_the_in_process_reader_refuses_an_absurd_length_at_its_offset(tmp_path):
    head = shb_block() + idb_block(250, "s")
    path = tmp_path / "huge.pcapng"
    path.write_bytes(head + struct.pack("<II", 6, 0xFFFFFFF0) + bytes(64))
    with pytest.raises(CaptureError) as info:
        list(read_capture(path))
    assert info.value.offset == len(head)


def test_length_within_cap_but_past_eof_is_a_truncation_warning(tmp_path):
    head = shb_block() + idb_block(250, "s") + epb_block(0, T0, b"ok")
    path = tmp_path / "short.pcapng"
    path.write_bytes(head + struct.pack("<II", 6, 4096) + bytes(100))
    reader = read_capture(path)
    assert [r.raw for r in reader] == [b"ok"]
    assert any("truncated" in w for w in reader.warnings)


@pytest.mark.parametrize("bad_len", [0, 4, 13, 11])
def test_impossible_block_lengths(tmp_path, bad_len):
    head = shb_block()
    path = tmp_path / "bad.pcapng"
    path.write_bytes(head + struct.pack("<II", 1, bad_len) + bytes(16))
    with pytest.raises(CaptureError) as info:
        list(read_capture(path))
    assert info.value.offset == len(head)


def test_bad_byte_order_magic(tmp_path):
    data = bytearray(shb_block())
    data[8:12] = b"\xde\xad\xbe\xef"
    path = tmp_path / "magic.pcapng"
    path.write_bytes(bytes(data))
    with pytest.raises(CaptureError) as info:
        list(read_capture(path))
    assert info.value.offset == 8


def test_packet_for_undescribed_interface_is_skipped_with_warning(tmp_path):
    path = tmp_path / "noif.pcapng"
    path.write_bytes(shb_block() + idb_block(250, "s") + epb_block(5, T0, b"x") + epb_block(0, T0, b"y"))
    reader = read_capture(path)
    assert [r.raw for r in reader] == [b"y"]
    assert any("interface 5" in w for w in reader.warnings)


def test_captured_length_past_block_skips_that_packet_only(tmp_path):
    # the block's frame is whole (its leading and trailing lengths agree): the damage is inside one
    # packet, so that packet is skipped and counted and the records after it are kept
    block = bytearray(epb_block(0, T0, b"abcd"))
    struct.pack_into("<I", block, 20, 9999)  # captured length
    head = shb_block() + idb_block(250, "s")
    path = tmp_path / "cap.pcapng"
    path.write_bytes(head + epb_block(0, T0, b"before") + bytes(block) + epb_block(0, T0 + 1, b"after"))
    reader = read_capture(path)
    assert [r.raw for r in reader] == [b"before", b"after"]
    at = len(head) + len(epb_block(0, T0, b"before"))
    assert any(f"at offset {at}" in w and "captured length 9999 exceeds the block body" in w for w in reader.warnings)


def test_a_minimal_epb_claiming_data_it_has_no_room_for_is_skipped(tmp_path):
    # 32 bytes, the smallest EPB (pcapng spec 4.3): type 6, length 32, interface 0, timestamp 0, captured
    # length 4, original 4, no data, trailer 32: the 4 bytes it claims are not in it
    from firmware_bridge.capture.pcapng import PcapngReader

    short = struct.pack("<II", 6, 32) + struct.pack("<IIIII", 0, 0, 0, 4, 4) + struct.pack("<I", 32)
    head = shb_block() + idb_block(250, "s")
    path = tmp_path / "cap.pcapng"
    path.write_bytes(head + short + epb_block(0, T0 + 1, b"after"))
    reader = PcapngReader(path)
    assert [p.data for p in reader] == [b"after"]
    assert reader.skipped_blocks == 1
    assert any("captured length 4 exceeds the block body" in w for w in reader.warnings)
