"""The fault-injecting wrappers on the simulated clock: each kind does exactly what it says, is counted,
and is reproducible from the seed. Byte vectors are written here by hand, not produced by a codec."""

from __future__ import annotations

import errno

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from emulators.cmps03 import Cmps03Emulator
from emulators.i2c import EmulatedSMBus
from emulators.stream import StreamPair
from firmware_bridge.devices.crs03 import ADC12_5V, Crs03Model
from firmware_bridge.devices.gyro_sources import CanAdcGyroSource
from firmware_bridge.errors import (
    BusTimeout,
    DeviceNotResponding,
    ProtocolError,
    TransportClosed,
    translate_bus_errno,
)
from firmware_bridge.protocols.can_frames import GYRO_ADC_ID, decode_gyro_frame
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.transport.faults import (
    FAULT_KINDS,
    FaultSchedule,
    FaultWindow,
    FaultyI2c,
    FaultyStream,
    make_faulty_can,
)

SIP_LIKE = bytes([0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00])  # a P2OS header, count 3, zero payload and checksum


def _pipe(windows, seed=0):
    clock = SimClock()
    pair = StreamPair(clock, "t")
    schedule = FaultSchedule(clock, windows, seed=seed)
    return clock, pair, FaultyStream(pair.host, schedule), schedule


def _received(clock, pair, fs, chunks, at_s):
    out = bytearray()
    for t, chunk in zip(at_s, chunks):
        clock.sleep_until(t)
        pair.device.write(chunk)
        out += fs.read_available()
    clock.advance(1.0)
    out += fs.read_available()
    return bytes(out)


def test_no_window_passes_bytes_unchanged():
    clock, pair, fs, schedule = _pipe([])
    assert _received(clock, pair, fs, [SIP_LIKE, b"\x01\x02"], [0.1, 0.2]) == SIP_LIKE + b"\x01\x02"
    fs.write(b"\xfa\xfb\x03\x00\x00\x00")
    assert pair.device.read_available() == b"\xfa\xfb\x03\x00\x00\x00"
    assert sum(schedule.counts.values()) == 0


def test_drop_only_inside_its_window():
    clock, pair, fs, schedule = _pipe([FaultWindow("drop", 1.0, 1.0, direction="rx")])
    got = _received(clock, pair, fs, [b"A", b"B", b"C"], [0.5, 1.5, 2.5])
    assert got == b"AC"
    assert schedule.counts["drop"] == 1 and fs.stats["rx_dropped_bytes"] == 1


def test_corrupt_flips_exactly_one_bit():
    clock, pair, fs, _ = _pipe([FaultWindow("corrupt", 0.0, 10.0, direction="rx")], seed=4)
    got = _received(clock, pair, fs, [SIP_LIKE], [0.1])
    assert len(got) == len(SIP_LIKE)
    flipped = sum(bin(a ^ b).count("1") for a, b in zip(got, SIP_LIKE))
    assert flipped == 1


def test_duplicate_delivers_a_chunk_twice():
    clock, pair, fs, _ = _pipe([FaultWindow("duplicate", 0.0, 10.0, direction="rx")])
    assert _received(clock, pair, fs, [b"\x10\x20"], [0.1]) == b"\x10\x20\x10\x20"


def test_truncate_keeps_a_strict_prefix():
    clock, pair, fs, _ = _pipe([FaultWindow("truncate", 0.0, 10.0, direction="rx")], seed=2)
    got = _received(clock, pair, fs, [SIP_LIKE], [0.1])
    assert len(got) < len(SIP_LIKE) and SIP_LIKE.startswith(got)


def test_split_returns_one_byte_per_read():
    clock, pair, fs, _ = _pipe([FaultWindow("split", 0.0, 10.0)])
    pair.device.write(SIP_LIKE)
    fs.timeout = 0.5
    parts = [fs.read(6) for _ in range(6)]
    assert parts == [bytes([b]) for b in SIP_LIKE]


def test_delay_holds_bytes_for_delay_s():
    clock, pair, fs, _ = _pipe([FaultWindow("delay", 0.0, 10.0, direction="rx", delay_s=0.3)])
    clock.advance(0.1)
    pair.device.write(b"\x55")
    assert fs.read_available() == b""
    clock.advance(0.2)
    assert fs.read_available() == b""
    clock.advance(0.11)
    assert fs.read_available() == b"\x55"


def test_blocking_read_waits_through_a_delay_on_the_sim_clock():
    clock, pair, fs, _ = _pipe([FaultWindow("delay", 0.0, 10.0, direction="rx", delay_s=0.3)])
    pair.device.write(b"\x66")
    fs.timeout = 1.0
    t0 = clock.now()
    assert fs.read(1) == b"\x66"
    assert 0.3 <= clock.now() - t0 < 0.35


def test_stall_holds_everything_then_releases_it_intact():
    clock, pair, fs, schedule = _pipe([FaultWindow("stall", 1.0, 2.0, direction="rx")])
    clock.advance(1.5)
    pair.device.write(SIP_LIKE)
    assert fs.in_waiting == 0 and fs.read_available() == b""
    clock.advance(1.6)  # t = 3.1, window over
    assert fs.read_available() == SIP_LIKE
    assert schedule.counts["stall"] >= 1


def test_tx_drop_does_not_reach_the_device():
    clock, pair, fs, _ = _pipe([FaultWindow("drop", 0.0, 1.0, direction="tx")])
    fs.write(b"\x01")
    clock.advance(1.0)
    fs.write(b"\x02")
    assert pair.device.read_available() == b"\x02"


def test_disconnect_raises_then_works_again():
    clock, pair, fs, _ = _pipe([FaultWindow("disconnect", 1.0, 1.0)])
    clock.advance(1.2)
    pair.device.write(b"\x07")
    with pytest.raises(TransportClosed) as info:
        fs.read_available()
    assert "faulty:" in str(info.value)  # names the port
    with pytest.raises(TransportClosed):
        fs.write(b"\x00")
    clock.advance(1.0)
    assert fs.read_available() == b"\x07"


def test_probability_and_seed_make_runs_reproducible():
    def run(seed):
        clock, pair, fs, schedule = _pipe([FaultWindow("drop", 0.0, 100.0, probability=0.5, direction="rx")],
                                          seed=seed)
        chunks = [bytes([i]) for i in range(200)]
        return _received(clock, pair, fs, chunks, [0.01 * (i + 1) for i in range(200)]), schedule.counts["drop"]

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a != c
    got, dropped = a
    assert len(got) == 200 - dropped
    assert 60 < dropped < 140  # p = 0.5 over 200 chunks


def test_random_schedule_is_seeded_and_inside_its_span():
    clock = SimClock()
    s1 = FaultSchedule.random(clock, seed=3, start_s=10.0, end_s=500.0)
    s2 = FaultSchedule.random(clock, seed=3, start_s=10.0, end_s=500.0)
    assert s1.windows == s2.windows and len(s1.windows) > 10
    assert all(10.0 <= w.start_s and w.end_s <= 500.0 + 1e-9 for w in s1.windows)
    assert {w.kind for w in s1.windows} <= set(FAULT_KINDS)


def test_window_arguments_are_checked():
    with pytest.raises(ValueError, match="unknown fault kind"):
        FaultWindow("melt", 0.0, 1.0)
    with pytest.raises(ValueError, match="probability"):
        FaultWindow("drop", 0.0, 1.0, probability=1.5)


# -- I2C ------------------------------------------------------------------------------------
def _i2c(windows, seed=0):
    clock = SimClock()
    bus = EmulatedSMBus(1)
    bus.attach(0x60, Cmps03Emulator(123.4, clock=clock))  # bearing word 1234 = 0x04D2
    return clock, FaultyI2c(bus, FaultSchedule(clock, windows, seed=seed))


def test_i2c_clean_read_passes_the_register_bytes():
    _, bus = _i2c([])
    assert bus.read_i2c_block_data(0x60, 2, 2) == [0x04, 0xD2]


@pytest.mark.parametrize(("kind", "code", "mapped"), [("drop", errno.EREMOTEIO, DeviceNotResponding),
                                                      ("stall", errno.ETIMEDOUT, BusTimeout)])
def test_i2c_errors_carry_the_linux_errno(kind, code, mapped):
    _, bus = _i2c([FaultWindow(kind, 0.0, 1.0)])
    with pytest.raises(OSError) as info:
        bus.read_i2c_block_data(0x60, 2, 2)
    assert info.value.errno == code
    assert isinstance(translate_bus_errno(info.value, port="/dev/i2c-1", address=0x60), mapped)


def test_i2c_corrupt_and_truncate_and_duplicate():
    _, bus = _i2c([FaultWindow("corrupt", 0.0, 1.0)], seed=5)
    got = bus.read_i2c_block_data(0x60, 2, 2)
    assert sum(bin(a ^ b).count("1") for a, b in zip(got, [0x04, 0xD2])) == 1
    clock, bus = _i2c([FaultWindow("truncate", 0.0, 1.0)], seed=1)
    got = bus.read_i2c_block_data(0x60, 2, 2)
    assert got in ([0xFF, 0xFF], [0x04, 0xFF])
    clock, bus = _i2c([FaultWindow("duplicate", 1.0, 1.0)])
    first = bus.read_i2c_block_data(0x60, 2, 2)
    bus.inner.devices()[0x60]._truth = lambda: 200.0  # the bearing changes
    clock.advance(1.5)  # the compass re-samples; the fault window is open
    assert bus.read_i2c_block_data(0x60, 2, 2) == first  # the previous answer repeated
    clock.advance(1.0)
    assert bus.read_i2c_block_data(0x60, 2, 2) == [0x07, 0xD0]  # 2000 = 200.0 deg


# -- CAN ------------------------------------------------------------------------------------
@pytest.fixture
def can_pair():
    tx = can.Bus(interface="virtual", channel="faults-test")
    rx_inner = can.Bus(interface="virtual", channel="faults-test")
    yield tx, rx_inner
    tx.shutdown()


FRAME = bytes([0x01, 0x00, 0x08, 0x00, 0x19, 0x00, 0x00, 0x00])


def _frames(bus, clock, n=10):
    out = []
    for _ in range(n):
        msg = bus.recv(timeout=0)
        if msg is not None:
            out.append(msg)
    return out


def test_can_faults(can_pair):
    tx, inner = can_pair
    clock = SimClock()
    schedule = FaultSchedule(clock, [FaultWindow("drop", 1.0, 1.0), FaultWindow("duplicate", 2.0, 1.0),
                                     FaultWindow("corrupt", 3.0, 1.0), FaultWindow("truncate", 4.0, 1.0),
                                     FaultWindow("delay", 5.0, 1.0, delay_s=0.5),
                                     FaultWindow("disconnect", 7.0, 1.0)], seed=9)
    bus = make_faulty_can(inner, schedule)
    try:
        results = {}
        for t, name in ((0.5, "clean"), (1.5, "drop"), (2.5, "duplicate"), (3.5, "corrupt"), (4.5, "truncate"),
                        (5.2, "delay")):
            clock.sleep_until(t)
            tx.send(can.Message(arbitration_id=0x120, data=FRAME, is_extended_id=False))
            results[name] = _frames(bus, clock)
        assert [bytes(m.data) for m in results["clean"]] == [FRAME]
        assert results["drop"] == [] and schedule.counts["drop"] == 1
        assert [bytes(m.data) for m in results["duplicate"]] == [FRAME, FRAME]
        (c,) = results["corrupt"]
        assert sum(bin(a ^ b).count("1") for a, b in zip(c.data, FRAME)) == 1
        (tr,) = results["truncate"]
        assert tr.dlc < 8 and FRAME.startswith(bytes(tr.data))
        assert results["delay"] == []
        clock.sleep_until(5.8)
        assert [bytes(m.data) for m in _frames(bus, clock)] == [FRAME]
        clock.sleep_until(7.5)
        with pytest.raises(can.CanError):
            bus.recv(timeout=0)
        clock.sleep_until(8.5)
        tx.send(can.Message(arbitration_id=0x120, data=FRAME, is_extended_id=False))
        assert [bytes(m.data) for m in _frames(bus, clock)] == [FRAME]
    finally:
        bus.shutdown()


# -- hostile CAN traffic into the gyro source (hypothesis) --------------------------------------------

frame = st.builds(
    lambda ident, data, remote, error, ext: can.Message(
        arbitration_id=ident, data=b"" if remote else data, is_remote_frame=remote, is_error_frame=error,
        is_extended_id=ext, dlc=len(data) if not remote else 8),
    st.one_of(st.just(GYRO_ADC_ID), st.integers(0, 0x7FF)), st.binary(max_size=8), st.booleans(),
    st.booleans(), st.booleans())


@settings(max_examples=150, deadline=None)
@given(st.lists(frame, max_size=30))
def test_any_can_traffic_gives_samples_or_counted_drops(frames):
    clock = SimClock()
    source = CanAdcGyroSource(None, Crs03Model(ADC12_5V), clock, mode="poll")
    delivered = 0
    for msg in frames:
        try:
            decode_gyro_frame(msg)
        except ProtocolError:
            pass  # the clear error of the tree; anything else fails the test
        delivered += source.handle_message(msg) is not None
    s = source.stats
    dropped = s.corrupt_frames + s.unknown_frames + s.duplicates + s.stale_frames
    assert delivered + dropped == len(frames)
    assert delivered == s.samples
