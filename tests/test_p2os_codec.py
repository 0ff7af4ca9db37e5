"""P2OS framing and client commands against the byte vectors of devices.md 2.3 and real-clients.md."""

from __future__ import annotations

import pytest

from firmware_bridge.errors import DecodeError
from firmware_bridge.protocols.p2os_commands import (
    ARG_NEGATIVE,
    ARG_POSITIVE,
    Command,
    decode_command,
    encode_command,
)
from firmware_bridge.protocols.p2os_framing import Frame, P2osFrameDecoder, checksum, decode, encode_frame


def reference_checksum(body: bytes) -> int:
    """The rule of devices.md 2.3, written independently: big-endian pairs, odd byte XORed in."""
    words = [body[i] * 256 + body[i + 1] for i in range(0, len(body) - 1, 2)]
    c = sum(words) % 65536
    if len(body) % 2 == 1:
        c = c ^ body[len(body) - 1]
    return c


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# (name, command, argument, literal bytes from the manual table)
TABLE_2_3 = [
    ("SYNC0/PULSE", 0, None, "FA FB 03 00 00 00"),
    ("SYNC1/OPEN", 1, None, "FA FB 03 01 00 01"),
    ("SYNC2/CLOSE", 2, None, "FA FB 03 02 00 02"),
    ("ENABLE 1", 4, 1, "FA FB 06 04 3B 01 00 05 3B"),
    ("VEL +200", 11, 200, "FA FB 06 0B 3B C8 00 D3 3B"),
    ("VEL -200", 11, -200, "FA FB 06 0B 1B C8 00 D3 1B"),
    ("RVEL -30", 21, -30, "FA FB 06 15 1B 1E 00 33 1B"),
    ("SETA -300", 5, -300, "FA FB 06 05 1B 2C 01 31 1C"),
    ("MOVE -500", 8, -500, "FA FB 06 08 1B F4 01 FC 1C"),
    ("SONAR 0", 28, 0, "FA FB 06 1C 3B 00 00 1C 3B"),
    ("ENCODER 2", 19, 2, "FA FB 06 13 3B 02 00 15 3B"),
    ("HOSTBAUD 2", 50, 2, "FA FB 06 32 3B 02 00 34 3B"),
    ("SETO", 7, None, "FA FB 03 07 00 07"),
    ("STOP", 29, None, "FA FB 03 1D 00 1D"),
    ("E_STOP", 55, None, "FA FB 03 37 00 37"),
    ("SAY tune", 15, bytes([0x01, 0x06, 0x02, 0x45]), "FA FB 09 0F 2B 04 01 06 02 45 19 6B"),
]

# commands seen on the wire in real-clients.md
REAL_CLIENT_COMMANDS = [
    ("OPEN 1", 1, 1, "fa fb 06 01 3b 01 00 02 3b"),
    ("CONFIG 1", 18, 1, "fa fb 06 12 3b 01 00 13 3b"),
    ("BATTERYINFO 1", 62, 1, "fa fb 06 3e 3b 01 00 3f 3b"),
    ("SETV 800", 6, 800, "fa fb 06 06 3b 20 03 26 3e"),
    ("SETA 300", 5, 300, "fa fb 06 05 3b 2c 01 31 3c"),
    ("SETRV 200", 10, 200, "fa fb 06 0a 3b c8 00 d2 3b"),
    ("SETRA -100", 23, -100, "fa fb 06 17 1b 64 00 7b 1b"),
    ("ENABLE 0", 4, 0, "fa fb 06 04 3b 00 00 04 3b"),
    ("CLOSE 1", 2, 1, "fa fb 06 02 3b 01 00 03 3b"),
    ("RVEL 10", 21, 10, "fa fb 06 15 3b 0a 00 1f 3b"),
    ("GYRO 1", 58, 1, "fa fb 06 3a 3b 01 00 3b 3b"),
    ("GETAUX 0", 43, 0, "fa fb 06 2b 3b 00 00 2b 3b"),
]


@pytest.mark.parametrize("name,cmd,arg,literal", TABLE_2_3 + REAL_CLIENT_COMMANDS)
def test_checksum_rule_matches_the_literal_bytes(name, cmd, arg, literal):
    wire = h(literal)
    n = wire[2]
    body = wire[3:3 + n - 2]
    ck = wire[3 + n - 2] * 256 + wire[3 + n - 1]
    assert len(wire) == n + 3
    assert reference_checksum(body) == ck, name
    assert checksum(body) == ck, name


@pytest.mark.parametrize("name,cmd,arg,literal", TABLE_2_3 + REAL_CLIENT_COMMANDS)
def test_encode_command_gives_the_manual_bytes(name, cmd, arg, literal):
    assert encode_command(cmd, arg) == h(literal), name


@pytest.mark.parametrize("name,cmd,arg,literal", TABLE_2_3 + REAL_CLIENT_COMMANDS)
def test_decode_command_recovers_number_and_signed_argument(name, cmd, arg, literal):
    frames = P2osFrameDecoder().feed(h(literal))
    assert len(frames) == 1
    decoded = decode_command(frames[0])
    assert decoded.number == cmd
    assert decoded.arg == arg
    assert not decoded.dangling_arg_type


def test_negative_integer_is_sign_and_magnitude_not_twos_complement():
    wire = encode_command(Command.VEL, -200)
    assert wire[4] == ARG_NEGATIVE and wire[5:7] == bytes([200, 0])
    assert encode_command(Command.VEL, 200)[4] == ARG_POSITIVE


def test_dangling_arg_type_byte_is_tolerated():
    frames = P2osFrameDecoder().feed(h("fa fb 04 07 3b 07 3b"))
    assert len(frames) == 1
    cmd = decode_command(frames[0])
    assert cmd.number == Command.SETO and cmd.arg is None and cmd.dangling_arg_type


def test_tty2_string_argument_from_p2os():
    frames = P2osFrameDecoder().feed(h("fa fb 0c 2a 2b 07 ff 30 30 00 a0 31 ef 94 e9"))
    cmd = decode_command(frames[0])
    assert cmd.number == Command.TTY2
    assert cmd.arg == h("ff 30 30 00 a0 31 ef")


def test_malformed_arguments_raise_decode_error():
    with pytest.raises(DecodeError):
        decode_command(Frame(11, bytes([0x3B, 0xC8])))  # one byte of a two-byte int
    with pytest.raises(DecodeError):
        decode_command(Frame(42, bytes([0x2B, 9, 0x41])))  # says 9 characters, has 1
    with pytest.raises(DecodeError):
        decode_command(Frame(11, bytes([0x77, 1, 0])))  # unknown argument type


def test_encode_rejects_out_of_range_arguments():
    with pytest.raises(ValueError):
        encode_command(Command.VEL, 70000)
    with pytest.raises(ValueError):
        encode_command(Command.SAY, b"x" * 200)
    with pytest.raises(ValueError):
        encode_frame(0x32, bytes(198))


def test_junk_before_header_is_skipped_and_counted():
    dec = P2osFrameDecoder()
    frames = dec.feed(b"WMS2\r" + h("fa fb 03 00 00 00"))
    assert frames == [Frame(0, b"")]
    assert dec.stats["junk_bytes"] == 5


def test_pure_decode_reports_need_more_and_consumption():
    wire = h("FA FB 06 0B 3B C8 00 D3 3B")
    for cut in range(len(wire)):
        assert decode(wire[:cut]) == (0, None) or wire[:cut] == b""
    assert decode(wire + b"\xfa") == (9, Frame(0x0B, h("3B C8 00")))
    stats: dict[str, int] = {}
    assert decode(b"xyz" + wire, stats) == (3, None)
    assert stats["junk_bytes"] == 3


def test_bad_checksum_is_dropped_and_next_frame_decodes():
    good = h("FA FB 06 04 3B 01 00 05 3B")
    bad = bytearray(good)
    bad[-1] ^= 0x01
    dec = P2osFrameDecoder()
    assert dec.feed(bytes(bad) + good) == [Frame(4, h("3B 01 00"))]
    assert dec.stats["bad_checksum"] == 1
    assert dec.stats["frames"] == 1


@pytest.mark.parametrize("length_byte", [0x00, 0x02, 0xC9, 0xFF])
def test_impossible_lengths_are_counted_and_resynced(length_byte):
    good = h("FA FB 03 1D 00 1D")
    dec = P2osFrameDecoder()
    frames = dec.feed(bytes([0xFA, 0xFB, length_byte, 0x11, 0x22]) + good)
    assert frames == [Frame(0x1D, b"")]
    assert dec.stats["bad_length"] == 1


def test_header_hidden_inside_a_rejected_frame_is_found():
    # a corrupt header claims 20 bytes; a real STOP frame sits inside them
    stop = h("FA FB 03 1D 00 1D")
    junk = bytes([0xFA, 0xFB, 20]) + stop + bytes(20)
    dec = P2osFrameDecoder()
    assert dec.feed(junk) == [Frame(0x1D, b"")]
    assert dec.stats["bad_checksum"] == 1


def test_split_frames_in_every_chunking_give_the_same_frames():
    stream = b"WMS2\r" + b"".join(h(v) for _, _, _, v in TABLE_2_3)
    expected = P2osFrameDecoder().feed(stream)
    assert len(expected) == len(TABLE_2_3)
    for size in (1, 2, 3, 5, 7, 13):
        dec = P2osFrameDecoder()
        got = []
        for i in range(0, len(stream), size):
            got += dec.feed(stream[i:i + size])
        assert got == expected
        assert dec.buffered == 0


def test_truncated_frame_waits_then_completes():
    wire = h("FA FB 06 13 3B 02 00 15 3B")
    dec = P2osFrameDecoder()
    assert dec.feed(wire[:5]) == []
    assert dec.buffered == 5
    assert dec.feed(wire[5:]) == [Frame(0x13, h("3B 02 00"))]
