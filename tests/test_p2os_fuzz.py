"""Hypothesis: any bytes in any chunking give frames or counted drops, never another exception."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.errors import ProtocolError
from firmware_bridge.protocols.p2os_commands import decode_command
from firmware_bridge.protocols.p2os_framing import MAX_FRAME_BYTES, P2osFrameDecoder, checksum, encode_frame
from firmware_bridge.protocols.p2os_packets import decode_packet

frames_st = st.builds(encode_frame, st.integers(0, 255), st.binary(max_size=40))
noise_st = st.one_of(st.binary(max_size=60), frames_st,
                     st.sampled_from([b"\xfa", b"\xfa\xfb", b"\xfa\xfb\xc8", b"\xfa\xfb\x02", b"WMS2\r"]))


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    pieces, last = [], 0
    for p in points + [len(data)]:
        pieces.append(data[last:p])
        last = p
    return pieces


@settings(max_examples=300, deadline=None)
@given(st.lists(noise_st, max_size=12), st.lists(st.integers(0, 10_000), max_size=8))
def test_decoder_never_raises_and_accounts_for_every_byte(parts, cuts):
    data = b"".join(parts)
    dec = P2osFrameDecoder()
    frames = []
    for piece in chunked(data, cuts):
        frames += dec.feed(piece)
        assert dec.buffered <= MAX_FRAME_BYTES
    for f in frames:  # every frame delivered passed its checksum
        wire = f.encode()
        assert checksum(wire[3:-2]) == (wire[-2] << 8 | wire[-1])
        for decoder in (decode_packet, decode_command):  # payload decoders raise only ProtocolError
            try:
                decoder(f)
            except ProtocolError:
                pass
    s = dec.stats
    assert s["frames"] == len(frames)
    assert s["overflow"] == 0
    # bytes are either in a frame, counted as junk, 2 per bad header, or still buffered
    framed = sum(len(f.payload) + 6 for f in frames)
    assert framed + s["junk_bytes"] + 2 * (s["bad_length"] + s["bad_checksum"]) + dec.buffered == len(data)


@settings(max_examples=200, deadline=None)
@given(st.lists(frames_st, min_size=1, max_size=8), st.binary(max_size=30),
       st.lists(st.integers(0, 5000), max_size=6))
def test_valid_frames_after_noise_are_all_recovered_in_any_chunking(good, noise, cuts):
    # noise without a header byte cannot hide a frame
    noise = noise.replace(b"\xfa", b"")
    data = noise + b"".join(good)
    dec = P2osFrameDecoder()
    got = []
    for piece in chunked(data, cuts):
        got += dec.feed(piece)
    assert [f.encode() for f in got] == good
    assert dec.stats["junk_bytes"] == len(noise)
