"""Every fast path against the slow one it replaced.

* lazy ADS1115 continuous conversions (computed when the registers are touched or
  the input changes) vs one clock event per conversion, on a SimClock, with the
  ties the rig has (a conversion and a CRS03 step, or a timed register read, on the
  same nanosecond) and fault switches in between;
* the buffered pcapng block walker vs a plain block-by-block reference reader
  written here from the format (pcapng draft, sections 3-4);
* SimClock.firing_scheduled_ns, which the lazy ADS1115 orders itself by.
"""

from __future__ import annotations

import math
import struct

import pytest

from emulators.ads1115 import Ads1115Emulator
from emulators.crs03 import Crs03Emulator
from firmware_bridge.capture.pcapng import PcapngReader, epb_block, idb_block, shb_block
from firmware_bridge.runtime.clock import SimClock

# -- lazy ADS1115 ---------------------------------------------------------------------------

def _config_bytes(dr_code: int, mode: int) -> bytes:
    # Config register (ADS1115 datasheet 8.6.3): OS[15] MUX[14:12]=100 (AIN0/GND) PGA[11:9]=000 (6.144 V)
    # MODE[8] DR[7:5] COMP_QUE[1:0]=11
    word = (0b100 << 12) | (0 << 9) | (mode << 8) | (dr_code << 5) | 0b11
    return bytes([0x01, word >> 8, word & 0xFF])


def _rig(lazy: bool, *, read_period_s: float = 0.01, faults: bool = True, cfg_at_s: float = 0.0):
    clock = SimClock()

    def true_rate() -> float:
        return 0.6 * math.sin(2.0 * math.pi * 0.3 * clock.now())

    gyro = Crs03Emulator(true_rate, clock, seed=3, internal_rate_hz=200.0, bias_drift_rad_s_per_s=1e-4)
    adc = Ads1115Emulator({0: gyro.voltage}, clock=clock, lazy=lazy)
    reads: list[tuple[int, int]] = []

    def read() -> None:
        adc.write(b"\x00")  # pointer to the Conversion register, then read 2
        reads.append((clock.now_ns(), int.from_bytes(adc.read(2), "big")))

    def start() -> None:
        adc.write(_config_bytes(0b101, 0))  # continuous, 250 SPS
        clock.call_every(read_period_s, read)

    if cfg_at_s:
        clock.call_at(cfg_at_s, start)
    else:
        start()
    if faults:
        def set_fault(name: str, value: bool) -> None:
            setattr(gyro, name, value)
        for t, name, value in [(0.2, "saturated", True), (0.2137, "saturated", False), (0.3, "stuck", True),
                               (0.36, "stuck", False), (0.42, "missing", True), (0.4400001, "missing", False)]:
            clock.call_at(t, lambda n=name, v=value: set_fault(n, v))
    return clock, gyro, adc, reads


def _conversion_instants_ns(start_ns: int, rate_sps: int, until_ns: int) -> list[int]:
    """Where call_at(now + 1/DR) puts each conversion end, chained from ``start_ns`` (the rule, not the code)."""
    out, t = [], start_ns
    while True:
        t = max(int(round((t / 1e9 + 1.0 / rate_sps) * 1e9)), t)
        if t > until_ns:
            return out
        out.append(t)


def test_the_rig_like_case_has_ties_of_conversions_with_steps_and_reads():
    conv = set(_conversion_instants_ns(0, 250, 1_000_000_000))
    steps = {k * 5_000_000 for k in range(1, 201)}
    reads = {k * 10_000_000 for k in range(1, 101)}
    assert len(conv & steps) >= 40  # every 20 ms
    assert len(conv & reads) >= 40


@pytest.mark.parametrize("read_period_s,cfg_at_s", [(0.01, 0.0), (0.01, 0.0013), (0.0037, 0.0), (0.004, 0.0), (0.002, 0.0), (0.008, 0.004), (0.005, 0.0)])
def test_lazy_conversions_read_exactly_what_the_event_model_reads(read_period_s, cfg_at_s):
    runs = {}
    for lazy in (False, True):
        clock, gyro, adc, reads = _rig(lazy, read_period_s=read_period_s, cfg_at_s=cfg_at_s)
        clock.advance(1.0)
        runs[lazy] = (reads, adc.conversions, adc.register(0))
    assert runs[True][0] == runs[False][0]
    assert runs[True][1:] == runs[False][1:]
    assert runs[False][1] == len(_conversion_instants_ns(round(cfg_at_s * 1e9), 250, 1_000_000_000))
    assert len({v for _, v in runs[True][0]}) > 20  # a live signal, not a constant


def test_a_tie_read_sees_the_previous_conversion_an_outside_read_after_advance_sees_the_new():
    pairs = {}
    for lazy in (False, True):
        clock, gyro, adc, reads = _rig(lazy, faults=False)
        clock.advance(0.02)  # conversions at 4, 8, 12, 16, 20 ms; the timed read at 20 ms runs first
        assert reads[-1][0] == 20_000_000
        pairs[lazy] = (reads[-1][1], adc.register(0))  # after advance the conversion at 20 ms has completed
    assert pairs[True] == pairs[False]
    assert pairs[False][0] != pairs[False][1]  # the tie really separates two conversions


def test_lazy_mode_schedules_no_event_per_conversion_and_config_changes_match():
    heaps = {}
    for lazy in (False, True):
        clock, gyro, adc, reads = _rig(lazy, faults=False)
        clock.call_at(0.3, lambda a=adc: a.write(_config_bytes(0b111, 0)))  # 860 SPS from 0.3 s
        clock.call_at(0.6, lambda a=adc: a.write(_config_bytes(0b101, 1)))  # to single-shot, OS=0: stops
        clock.advance(0.5)
        heaps[lazy] = len(clock._heap)
        clock.advance(0.5)
        heaps[(lazy, "after")] = (reads, adc.conversions)
    assert heaps[(True, "after")] == heaps[(False, "after")]
    assert heaps[True] < heaps[False]  # no pending conversion event in the heap


def test_lazy_is_refused_for_inputs_that_do_not_announce_changes():
    with pytest.raises(ValueError):
        Ads1115Emulator({0: 2.5}, clock=SimClock(), lazy=True)
    assert not Ads1115Emulator({0: 2.5}, clock=SimClock()).lazy
    clock = SimClock()
    gyro = Crs03Emulator(lambda: 0.0, clock, internal_rate_hz=200.0)
    assert Ads1115Emulator({0: gyro.voltage}, clock=clock).lazy


# -- SimClock.firing_scheduled_ns -------------------------------------------------------------

def test_firing_scheduled_ns_is_when_the_running_callback_was_scheduled():
    clock = SimClock()
    seen = []
    clock.advance(0.001)
    clock.call_every(0.01, lambda: seen.append(("p", clock.now_ns(), clock.firing_scheduled_ns())))
    clock.call_at(0.005, lambda: seen.append(("o", clock.now_ns(), clock.firing_scheduled_ns())))
    assert clock.firing_scheduled_ns() is None
    clock.advance(0.025)
    assert seen == [("o", 5_000_000, 1_000_000), ("p", 11_000_000, 1_000_000), ("p", 21_000_000, 11_000_000)]
    assert clock.firing_scheduled_ns() is None


# -- pcapng: buffered walker vs a plain reference reader -----------------------------------------

def _reference_packets(path):
    """Block by block with f.read, straight from the format; (iface index, linktype, t_ns, data, flags, comment)."""
    out = []
    with open(path, "rb") as f:
        endian, ifaces = "<", []
        while True:
            head = f.read(8)
            if len(head) < 8:
                return out
            if struct.unpack("<I", head[:4])[0] == 0x0A0D0D0A:
                magic = f.read(4)
                endian = "<" if struct.unpack("<I", magic)[0] == 0x1A2B3C4D else ">"
                f.seek(-4, 1)
                ifaces = []
            btype, total = struct.unpack(endian + "II", head)
            body = f.read(total - 12)
            f.read(4)
            if btype == 1:
                linktype = struct.unpack_from(endian + "H", body)[0]
                units, pos = 10**6, 8
                while pos + 4 <= len(body):
                    code, ln = struct.unpack_from(endian + "HH", body, pos)
                    if code == 0:
                        break
                    if code == 9:
                        units = 10 ** body[pos + 4]
                    pos += 4 + ln + (-ln % 4)
                ifaces.append((len(ifaces), linktype, units))
            elif btype == 6:
                iface, hi, lo, caplen, _ = struct.unpack_from(endian + "IIIII", body)
                data = body[20:20 + caplen]
                pos = 20 + caplen + (-caplen % 4)
                flags = comment = None
                while pos + 4 <= len(body):
                    code, ln = struct.unpack_from(endian + "HH", body, pos)
                    if code == 0:
                        break
                    value = body[pos + 4:pos + 4 + ln]
                    if code == 2 and flags is None:
                        flags = struct.unpack(endian + "I", value)[0]
                    elif code == 1 and comment is None:
                        comment = value.decode()
                    pos += 4 + ln + (-ln % 4)
                idx, lt, units = ifaces[iface]
                out.append((idx, lt, ((hi << 32) | lo) * 10**9 // units, data, flags, comment))


def _be_shb_idb_epb(t_ns: int, payload: bytes) -> bytes:
    """A big-endian section built by hand (the writer only writes little-endian)."""
    def block(btype: int, body: bytes) -> bytes:
        body += b"\0" * (-len(body) % 4)
        return struct.pack(">II", btype, len(body) + 12) + body + struct.pack(">I", len(body) + 12)
    shb = block(0x0A0D0D0A, struct.pack(">IHHq", 0x1A2B3C4D, 1, 0, -1))
    idb = block(1, struct.pack(">HHI", 147, 0, 0) + struct.pack(">HH", 9, 1) + b"\x09\0\0\0" + b"\0\0\0\0")
    epb = block(6, struct.pack(">IIIII", 0, t_ns >> 32, t_ns & 0xFFFFFFFF, len(payload), len(payload)) + payload
                + b"\0" * (-len(payload) % 4) + struct.pack(">HHI", 2, 4, 1) + b"\0\0\0\0")
    return shb + idb + epb


def test_buffered_walker_matches_the_reference_reader(tmp_path):
    t0 = 1_700_000_000_123_456_789
    blobs = [shb_block(), idb_block(250, "serial"), idb_block(209, "i2c-1")]
    for k in range(3000):  # more than one read-ahead chunk, payloads of every length mod 4
        payload = bytes((k * 7 + i) & 0xFF for i in range(k % 37))
        blobs.append(epb_block(k % 2, t0 + k * 1001, payload, flags=(1 if k % 3 else 2) if k % 5 else None,
                               comment=f"rec {k} at 0x{k & 0x7F:02x}" if k % 7 == 0 else None))
        if k % 500 == 0:  # an unknown block type in between is skipped
            blobs.append(struct.pack("<II", 0x0BAD, 16) + b"\xAA\xBB\xCC\xDD" + struct.pack("<I", 16))
    blobs.append(_be_shb_idb_epb(t0 + 5, b"big-endian!"))
    path = tmp_path / "mix.pcapng"
    path.write_bytes(b"".join(blobs))
    reader = PcapngReader(path)
    fast = [(i.index, i.linktype, t, d, fl, c) for i, t, d, fl, c, _off in reader.iter_raw()]
    ref = _reference_packets(path)
    assert len(ref) == 3001
    assert fast == ref
    assert reader.skipped_blocks == 6
    assert [(p.interface.index, p.interface.linktype, p.t_ns, p.data, p.flags, p.comment)
            for p in PcapngReader(path)] == ref
    assert fast[-1][1:] == (147, t0 + 5, b"big-endian!", 1, None)


def test_buffered_walker_keeps_every_whole_block_of_a_file_cut_anywhere(tmp_path):
    t0 = 10**18
    whole = shb_block() + idb_block(209, "i2c-1") + b"".join(
        epb_block(0, t0 + k, bytes([k & 0xFF]) * (k % 9), flags=1) for k in range(400))
    full = tmp_path / "full.pcapng"
    full.write_bytes(whole)
    ends = [len(shb_block()) + len(idb_block(209, "i2c-1"))]
    for k in range(400):
        ends.append(ends[-1] + len(epb_block(0, t0 + k, bytes([k & 0xFF]) * (k % 9), flags=1)))
    for cut in (ends[0] + 3, ends[10] + 20, ends[200] - 1, len(whole) - 2):
        part = tmp_path / f"cut{cut}.pcapng"
        part.write_bytes(whole[:cut])
        reader = PcapngReader(part)
        got = [d for _i, _t, d, *_ in reader.iter_raw()]
        n_whole = sum(1 for e in ends[1:] if e <= cut)
        assert got == [bytes([k & 0xFF]) * (k % 9) for k in range(n_whole)]
        assert any("truncated" in w for w in reader.warnings)
