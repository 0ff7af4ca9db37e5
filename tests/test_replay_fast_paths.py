"""The replay speed-ups against the paths they shortcut (each must give the very same result).

* SIP / ENCODERpac struct decoding vs the field-by-field reader, on documented
  byte vectors, on arbitrary payloads, and on every frame of a real capture;
* the P2OS checksum (one struct unpack) vs the rule of devices.md 2.3;
* ``Crs03Model.rate_and_saturation`` vs ``convert`` on every code, after a null
  change and after the ADC or the supply is replaced;
* the ADS1115 reply fast check vs the general check;
* the pcapng EPB fast path vs the general walker, on option layouts it must hand over;
* the JSON event prefix vs the exported-PDU TLV walk;
* ``GyroFeed.push_many`` vs ``push`` one by one.
"""

from __future__ import annotations

import json
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.pcapng import PcapngReader, idb_block, shb_block
from firmware_bridge.devices.ads1115 import Ads1115
from firmware_bridge.devices.crs03 import ADC10_5V, ADC12_5V, ADS1115_4V096, ADS1115_6V144, Crs03Model
from firmware_bridge.devices.gyro_integrator import GyroIntegrator
from firmware_bridge.devices.samples import EncoderSample, GyroSample
from firmware_bridge.errors import CaptureError, DecodeError
from firmware_bridge.protocols.p2os_framing import MAX_FRAME_BYTES, P2osFrameDecoder, checksum
from firmware_bridge.protocols.p2os_framing import decode as p2os_decode
from firmware_bridge.protocols.p2os_packets import EncoderPacket, MotorSip
from firmware_bridge.runtime.feeds import EncoderFeed, GyroFeed
from firmware_bridge.runtime.watchdogs import attach_stuck_detectors

# -- P2OS ------------------------------------------------------------------------------------


def _sip_payload(*, sonar: list[tuple[int, int]], tail: bytes) -> bytes:
    """A SIP laid out by hand from devices.md 2.7 (little-endian)."""
    return (bytes.fromhex("2381")      # XPOS 0x8123: 15 bits -> 0x0123
            + bytes.fromhex("ffff")    # YPOS 0xFFFF -> 0x7FFF
            + bytes.fromhex("00f0")    # THPOS i16 0xF000 = -4096
            + bytes.fromhex("9cff")    # LVEL -100
            + bytes.fromhex("6400")    # RVEL 100
            + bytes([123])             # BATTERY 12.3 V
            + bytes.fromhex("0301")    # STALL+BUMPERS 0x0103
            + bytes.fromhex("fdff")    # CONTROL -3
            + bytes.fromhex("0100")    # FLAGS 1 (motors on)
            + bytes([45])              # COMPASS
            + bytes([len(sonar)])
            + b"".join(bytes([d]) + struct.pack("<H", r) for d, r in sonar)
            + tail)


def test_sip_byte_vector_decodes_to_the_documented_fields():
    tail = bytes([7, 1, 2, 3, 4]) + struct.pack("<H", 131) + bytes([0xFE]) + struct.pack("<h", -25)
    sip = MotorSip.from_payload(0x33, _sip_payload(sonar=[(0, 500), (7, 65535)], tail=tail))
    assert (sip.status_type, sip.xpos, sip.ypos, sip.thpos, sip.left_vel, sip.right_vel) == \
        (0x33, 0x0123, 0x7FFF, -4096, -100, 100)
    assert (sip.battery, sip.stall_bumpers, sip.control, sip.flags, sip.compass) == (123, 0x0103, -3, 1, 45)
    assert sip.sonar == ((0, 500), (7, 65535))
    assert (sip.grip_state, sip.anport, sip.analog, sip.digin, sip.digout) == (7, 1, 2, 3, 4)
    assert (sip.battery_x10, sip.charge_state, sip.rot_vel) == (131, -2, -25)
    assert sip.fault_flags is None and sip.flags3 is None  # absent: the payload ended before them
    assert sip.moving and sip.motors_on


@pytest.mark.parametrize("cut", [0, 5, 18, 19, 20, 24])
def test_short_sips_fail_as_the_field_reader_does(cut):
    payload = _sip_payload(sonar=[(1, 2), (3, 4)], tail=b"")[:cut]  # 19 fixed bytes + 6 of sonar announced
    with pytest.raises(DecodeError) as fast:
        MotorSip.from_payload(0x32, payload)
    with pytest.raises(DecodeError) as ref:
        MotorSip._from_payload_fields(0x32, payload)
    assert str(fast.value) == str(ref.value) and "truncated at byte" in str(fast.value)


@settings(max_examples=400, deadline=None)
@given(st.binary(min_size=0, max_size=90), st.sampled_from([0x30, 0x32, 0x33, 0x34]), st.integers(0, 6))
def test_sip_struct_path_equals_the_field_reader(data, type_id, sonar_count):
    payload = data[:18] + bytes([sonar_count]) + data[19:] if len(data) > 18 else data
    try:
        ref = MotorSip._from_payload_fields(type_id, payload)
    except DecodeError as exc:
        with pytest.raises(DecodeError, match=str(exc).replace("(", r"\(").replace(")", r"\)")):
            MotorSip.from_payload(type_id, payload)
        return
    got = MotorSip.from_payload(type_id, payload)
    assert got == ref and repr(got) == repr(ref) and hash(got) == hash(ref)
    assert got.encode() == ref.encode()


def test_encoder_packet_vector():
    pkt = EncoderPacket.from_payload(0x90, bytes.fromhex("01000000" "ffffffff"))
    assert (pkt.left, pkt.right) == (1, -1)
    with pytest.raises(DecodeError, match="truncated at byte 4"):
        EncoderPacket.from_payload(0x90, bytes.fromhex("01000000ffff"))


@pytest.mark.parametrize("frame_hex", ["FA FB 03 00 00 00", "FA FB 03 07 00 07", "FA FB 06 04 3B 01 00 05 3B",
                                       "FA FB 06 0B 1B C8 00 D3 1B", "FA FB 06 05 1B 2C 01 31 1C"])
def test_checksum_on_the_documented_frames(frame_hex):
    frame = bytes.fromhex(frame_hex)
    assert checksum(frame[3:-2]) == (frame[-2] << 8) | frame[-1]


def test_checksum_odd_length_rule():
    # 0x2001 + 0x0304 = 0x2305; the odd byte 0xF0 is XORed into the low byte: 0x23F5
    assert checksum(bytes([0x20, 0x01, 0x03, 0x04, 0xF0])) == 0x23F5
    # the sum wraps at 16 bits: 0xFFFF + 0x0002 = 0x0001
    assert checksum(bytes([0xFF, 0xFF, 0x00, 0x02])) == 0x0001


def _rule_checksum(data: bytes) -> int:
    c = 0
    for i in range(0, len(data) - 1, 2):
        c = (c + (data[i] << 8 | data[i + 1])) & 0xFFFF
    return c ^ data[-1] if len(data) % 2 else c


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=600))
def test_checksum_equals_the_rule(data):
    assert checksum(data) == checksum(bytearray(data)) == checksum(memoryview(data)) == _rule_checksum(data)


# -- CRS03 / ADS1115 -------------------------------------------------------------------------


@pytest.mark.parametrize("rail_check", [False, True])
@pytest.mark.parametrize("adc", [ADS1115_6V144, ADS1115_4V096, ADC10_5V, ADC12_5V])
def test_rate_and_saturation_equals_convert_on_every_code(adc, rail_check):
    model = Crs03Model(adc, sign=-1 if adc is ADC10_5V else 1, rail_check=rail_check)
    step = 1 if adc.bits <= 12 else 7
    codes = list(range(adc.min_code, adc.max_code + 1, step)) + [adc.min_code, adc.max_code]
    lsb_v = adc.lsb_v(5.0)
    rails_v = (0.5, 4.5)  # CRS03-02 at 5 V: 2.5 V +- 100 deg/s * 20 mV
    flagged_by_rail = 0
    for null_v in (model.null_v, model.null_v + 0.013):
        model.null_v = null_v
        for c in codes:
            r = model.convert(c)
            assert model.rate_and_saturation(c) == (r.rate_rad_s, r.saturated)
            volts = c * lsb_v
            # the rule, from the datasheet: the code's clip, the range from the calibrated null,
            # and (rail_check) within one code of a rail; away from those edges nothing is flagged
            near_rail = volts <= rails_v[0] + lsb_v * 1.001 or volts >= rails_v[1] - lsb_v * 1.001
            rate_deg_s = abs(volts - null_v) / 0.020
            near_range = rate_deg_s >= 100.0 - 1.001 * lsb_v / 0.020
            clipped = c in (adc.min_code, adc.max_code)
            if not (near_rail or near_range or clipped):
                assert not r.saturated
            elif clipped or rate_deg_s >= 100.0:
                assert r.saturated
            if rail_check and volts >= rails_v[1] and rate_deg_s < 100.0 - 1.001 * lsb_v / 0.020 and not clipped:
                assert r.saturated  # at the rail though the calibrated null says < range: only the rail check
                flagged_by_rail += 1
    if rail_check and adc.full_scale_v > 4.5:
        assert flagged_by_rail > 0  # the shifted null (+13 mV) left codes only the rail check catches


def test_rate_and_saturation_follows_a_new_adc_and_supply():
    model = Crs03Model(ADC12_5V)
    model.supply_v = 4.8  # ratiometric: the code's volts scale with the supply
    model.adc = ADC10_5V
    for c in (0, 1, 300, 511, 512, 1022, 1023):
        r = model.convert(c)
        assert model.rate_and_saturation(c) == (r.rate_rad_s, r.saturated)
        assert model.counts_to_volts(c) == c * (4.8 / 1023)  # 10-bit ratiometric: counts / 1023 * supply
    assert model.rate_and_saturation(1023)[1]  # the clip of the *new* ADC


class _Bus:
    def __init__(self, reply):
        self.reply = reply

    def read_i2c_block_data(self, addr, reg, n):
        return self.reply


@pytest.mark.parametrize("reply, expected", [
    ([0x12, 0x34], 0x1234), ([0xFF, 0xFF], -1), ([0x80, 0x00], -32768),
    ((0x12, 0x34), 0x1234), (bytearray(b"\x7f\xff"), 32767), ([True, False], 256),  # the general check
    ([0x12], None), ([0x12, 0x34, 0x56], None), ([256, 0], None), ([-1, 0], None), ([1.0, 2], None),
    (None, None), ("ab", None),
])
def test_ads1115_reply_checks(reply, expected):
    adc = Ads1115(_Bus(reply), address=0x48, port_name="test")
    if expected is None:
        with pytest.raises(DecodeError, match="0x48 on test"):
            adc.read_conversion_raw()
        assert adc.stats["bad_data"] == 1
    else:
        assert adc.read_conversion_raw() == expected
        assert adc.stats["bad_data"] == 0


# -- pcapng / events ------------------------------------------------------------------------


def _opt(code: int, value: bytes) -> bytes:
    return struct.pack("<HH", code, len(value)) + value + b"\0" * (-len(value) % 4)


def _epb_with_options(t_ns: int, payload: bytes, options: bytes) -> bytes:
    body = struct.pack("<IIIII", 0, t_ns >> 32, t_ns & 0xFFFFFFFF, len(payload), len(payload))
    body += payload + b"\0" * (-len(payload) % 4) + options
    return struct.pack("<II", 6, len(body) + 12) + body + struct.pack("<I", len(body) + 12)


def test_option_layouts_the_fast_path_hands_over(tmp_path):
    end = struct.pack("<HH", 0, 0)
    flags = _opt(2, struct.pack("<I", 2))
    cases = [  # (options, expected flags, expected comment), read from the pcapng option rules
        (b"", None, None),
        (end, None, None),
        (flags + end, 2, None),
        (flags, 2, None),  # no end option: the block end ends the list
        (flags + _opt(1, b"nack at 0x60") + end, 2, "nack at 0x60"),
        (_opt(1, b"first") + flags + end, 2, "first"),
        (_opt(0x0BAD, b"xyz") + flags + end, 2, None),  # an unknown option before the flags
        (flags + _opt(2, struct.pack("<I", 1)) + end, 2, None),  # flags twice: the first one counts
        (_opt(2, b"\x01\x00") + end, None, None),  # flags of the wrong length are not flags
    ]
    path = tmp_path / "opts.pcapng"
    path.write_bytes(shb_block() + idb_block(209, "i2c-1")
                     + b"".join(_epb_with_options(1000 + k, bytes([k]) * 5, o) for k, (o, _f, _c) in enumerate(cases)))
    got = [(t, d, f, c) for _i, t, d, f, c, _o in PcapngReader(path).iter_raw()]
    assert got == [(1000 + k, bytes([k]) * 5, f, c) for k, (_o, f, c) in enumerate(cases)]


def test_a_run_of_fast_blocks_stops_at_the_first_bad_one(tmp_path):
    end = struct.pack("<HH", 0, 0)
    flags = _opt(2, struct.pack("<I", 1))
    good = [_epb_with_options(2000 + k, bytes([k]) * (3 + k), flags + end if k % 2 else b"") for k in range(4)]
    stray = bytearray(_epb_with_options(3000, b"xx", flags + end))
    stray[8:12] = struct.pack("<I", 7)  # interface 7 is not described: skipped with a warning, the run goes on
    bad = bytearray(_epb_with_options(4000, b"yy", flags + end))
    bad[-4:] = struct.pack("<I", len(bad) + 4)  # the trailing length disagrees: an error at that block
    head = shb_block() + idb_block(209, "i2c-1")
    path = tmp_path / "run.pcapng"
    path.write_bytes(head + good[0] + good[1] + bytes(stray) + good[2] + good[3] + bytes(bad) + good[0])
    reader = PcapngReader(path)
    got = []
    with pytest.raises(CaptureError) as err:
        for _i, t, d, f, _c, off in reader.iter_raw():
            got.append((t, d, f, off))
    starts = [len(head)]
    for block in (good[0], good[1], bytes(stray), good[2], good[3]):
        starts.append(starts[-1] + len(block))
    assert got == [(2000, b"\x00" * 3, None, starts[0]), (2001, b"\x01" * 4, 1, starts[1]),
                   (2002, b"\x02" * 5, None, starts[3]), (2003, b"\x03" * 6, 1, starts[4])]
    assert err.value.offset == starts[5] and "trailing block length" in str(err.value)
    assert reader.skipped_blocks == 1 and any("interface 7" in w for w in reader.warnings)


def test_event_prefix_and_tlv_walk_agree():
    ev = {"kind": "tick", "i": 3, "now": 0.30000000000000004, "enc": [4, 0.3]}
    written = lt.encode_event(ev)
    assert written.startswith(lt.EVENT_PREFIX) and lt.decode_event(written) == ev
    # the same JSON behind another (valid) tag list takes the TLV walk and decodes the same
    other = lt.encode_upper_pdu(json.dumps(ev).encode(), protocol_text="bridge")
    assert not other.startswith(lt.EVENT_PREFIX) and lt.decode_event(other) == ev
    with pytest.raises(DecodeError, match="not valid JSON"):
        lt.decode_event(lt.EVENT_PREFIX + b"{not json")
    with pytest.raises(DecodeError, match="not an object"):
        lt.decode_event(lt.EVENT_PREFIX + b"[1, 2]")
    with pytest.raises(DecodeError, match="not a bridge JSON event"):
        lt.decode_event(lt.encode_upper_pdu(b"{}", dissector="p2os"))


# -- feeds -------------------------------------------------------------------------------------


def _gyro_stream():
    out = []
    for k in range(300):
        counts = 13333 if 100 <= k < 170 else 13333 + (k * 37) % 19  # a run of identical counts
        out.append(GyroSample(k * 0.01, 0.001 * (k % 23), counts, k, "i2c-adc", saturated=k % 41 == 0))
    out.append(GyroSample(1.5, 0.2, 1, 301, "i2c-adc"))  # out of order: refused by the integrator
    return out


def _feed_state(feed: GyroFeed, encoders: EncoderFeed):
    s = feed.stuck
    inc = feed.integrate(0.5, 2.9)
    return (feed.received, feed.saturated, feed.last_rate_rad_s, feed.last_arrival_s, feed.last_signal_s,
            s.run, s.run_moving, s.max_run, s.episodes, s.stuck_readings, s.stuck, inc)


def test_push_many_equals_push_one_by_one():
    states = []
    for batch in (False, True):
        encoders = EncoderFeed()
        feed = GyroFeed(GyroIntegrator())
        attach_stuck_detectors(encoders, feed)
        samples = _gyro_stream()
        encoders.push(EncoderSample(0.0, 0, 0, 0.0, 0.0, 1))
        encoders.push(EncoderSample(0.1, 10, 12, 0.001, 0.0012, 2))  # moving: the gyro's stuck run counts
        if batch:
            feed.push_many(samples[:150])
            feed.push_many(samples[150:])
        else:
            for s in samples:
                feed.push(s)
        states.append(_feed_state(feed, encoders))
    assert states[0] == states[1]
    assert states[0][8] == 1  # the identical run made it stuck once (50 identical while moving)


# -- on a real capture ----------------------------------------------------------------------


def test_every_frame_of_a_simulated_capture_decodes_the_same_both_ways(tmp_path):
    from firmware_bridge.runtime.simulate import RunSpec, simulate_run

    path = tmp_path / "run.pcapng"
    simulate_run(RunSpec(route="rectangle", laps=1, seed=3, modes=("og",), capture_path=str(path)))
    decoder, sips = P2osFrameDecoder(), 0
    for pkt in PcapngReader(path):
        if pkt.interface.linktype != lt.LINKTYPE_RTAC_SERIAL or pkt.flags != 1:
            continue
        for frame in decoder.feed(pkt.data[lt.RTAC_HEADER_LEN:]):
            if frame.type_id in MotorSip.TYPE_IDS:
                sips += 1
                fast = MotorSip.from_payload(frame.type_id, frame.payload)
                assert fast == MotorSip._from_payload_fields(frame.type_id, frame.payload)
    assert sips > 500  # one lap: ~75 s of SIPs at 10 Hz
    assert decoder.stats["bad_checksum"] == 0


def test_assembly_and_replay_build_their_gyro_model_with_the_rail_check():
    from firmware_bridge.config import default_config
    from firmware_bridge.runtime.assembly import _gyro_model

    model = _gyro_model(default_config(), ADS1115_6V144)
    assert type(model) is Crs03Model and model.rail_check
    model.null_v = 2.505  # a calibrated null 5 mV up: the pinned output reads 99.75 deg/s from it
    assert model.rate_and_saturation(ADS1115_6V144.volts_to_counts(4.5))[1]


# -- P2OS frames decoded in place -------------------------------------------------------------


def _reference_feed(state: dict, chunk: bytes) -> list:
    """The decoder's loop on :func:`decode` (the pure codec), copying the buffer per call."""
    frames = []
    for offset in range(0, len(chunk), MAX_FRAME_BYTES):
        state["buf"] += chunk[offset:offset + MAX_FRAME_BYTES]
        while state["buf"]:
            consumed, frame = p2os_decode(state["buf"], state["stats"])
            if consumed == 0:
                break
            state["buf"] = state["buf"][consumed:]
            if frame is not None:
                frames.append(frame)
    return frames


def _frame(type_id: int, payload: bytes) -> bytes:
    body = bytes([type_id]) + payload
    ck = _rule_checksum(body)
    return b"\xfa\xfb" + bytes([len(body) + 2]) + body + bytes([ck >> 8, ck & 0xFF])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=40),
                          st.builds(_frame, st.integers(0, 255), st.binary(max_size=60)),
                          st.builds(lambda f, i: f[:i] + bytes([f[i] ^ 0x10]) + f[i + 1:] if i < len(f) else f,
                                    st.builds(_frame, st.integers(0, 255), st.binary(max_size=30)),
                                    st.integers(0, 40)),
                          st.just(b"\xfa"), st.just(b"\xfa\xfb\xff"), st.just(b"\xfa\xfb\x02")),
                max_size=12),
       st.lists(st.integers(1, 500), min_size=1, max_size=6))
def test_decoder_in_place_equals_the_decode_loop(pieces, cuts):
    stream = b"".join(pieces)
    dec = P2osFrameDecoder()
    ref = {"buf": b"", "stats": {"frames": 0, "junk_bytes": 0, "bad_length": 0, "bad_checksum": 0, "overflow": 0}}
    pos, k, got = 0, 0, []
    while pos < len(stream):
        n = cuts[k % len(cuts)]
        chunk = stream[pos:pos + n]
        frames = dec.feed(chunk)
        assert frames == _reference_feed(ref, chunk)
        assert dec.stats == ref["stats"] and dec.buffered == len(ref["buf"])
        got += frames
        pos, k = pos + n, k + 1
    good = [p for p in pieces if len(p) >= 5 and p[:2] == b"\xfa\xfb" and p[2] + 3 == len(p)
            and _rule_checksum(p[3:-2]) == (p[-2] << 8 | p[-1])]
    if len(good) == len(pieces):  # nothing but good frames: each one comes out, in order
        assert [(f.type_id, f.payload) for f in got] == [(p[3], p[4:-2]) for p in good]


# -- gyro integral ------------------------------------------------------------------------------


def _reference_integral(ts: list[float], rs: list[float], t0: float, t1: float) -> tuple[float, int, float]:
    """Trapezoid over the interpolated ends and the samples inside; closed-interval count; longest gap."""
    def rate(x: float) -> float:
        if x <= ts[0]:
            return rs[0]
        if x >= ts[-1]:
            return rs[-1]
        j = next(i for i in range(len(ts)) if ts[i] > x)
        w = (x - ts[j - 1]) / (ts[j] - ts[j - 1])
        return rs[j - 1] + w * (rs[j] - rs[j - 1])
    pts = [(t0, rate(t0))] + [(a, b) for a, b in zip(ts, rs) if t0 < a < t1] + [(t1, rate(t1))]
    dpsi = 0.0
    for (ta, ra), (tb, rb) in zip(pts, pts[1:]):
        dpsi += 0.5 * (rb + ra) * (tb - ta)
    n = sum(1 for a in ts if t0 <= a <= t1)
    before = [a for a in ts if a <= t0]
    after = [a for a in ts if a >= t1]
    edges = sorted({*(a for a in ts if t0 < a < t1), before[-1] if before else t0, after[0] if after else t1})
    gap = max((min(b, t1) - max(a, t0) for a, b in zip(edges, edges[1:])), default=0.0)
    return dpsi, n, max(gap, 0.0)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.integers(1, 40), min_size=1, max_size=25), st.integers(-10, 600), st.integers(0, 300),
       st.lists(st.floats(-3.0, 3.0), min_size=25, max_size=25))
def test_integral_equals_the_trapezoid_rule(steps_ms, t0_ms, span_ms, rates):
    ts, acc = [], 0
    for s in steps_ms:
        acc += s
        ts.append(acc / 1000.0)
    rs = rates[:len(ts)]
    t0, t1 = t0_ms / 1000.0, (t0_ms + span_ms) / 1000.0
    integ = GyroIntegrator(max_samples=100)
    for a, b in zip(ts, rs):
        integ.add(a, b)
    got = integ.integrate(t0, t1)
    dpsi, n, gap = _reference_integral(ts, rs, t0, t1)
    assert got.dpsi_rad == pytest.approx(dpsi, rel=1e-12, abs=1e-15)
    assert got.n_samples == n
    assert got.gap_s == pytest.approx(gap, rel=1e-12, abs=1e-15)
    assert got.complete == (ts[0] <= t0 and t1 <= ts[-1])
