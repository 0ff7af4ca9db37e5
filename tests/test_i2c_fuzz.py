"""Hypothesis: arbitrary bus traffic against the emulators and arbitrary replies to the drivers.

Outcome classes allowed: a value, a counted drop, or a clear error from the
tree (or OSError from the emulated bus, which is what Linux gives). Never any
other exception.
"""

from __future__ import annotations

import errno

import smbus2
from hypothesis import given, settings
from hypothesis import strategies as st

from emulators.ads1115 import Ads1115Emulator
from emulators.cmps03 import Cmps03Emulator
from emulators.i2c import EmulatedSMBus
from firmware_bridge.devices.ads1115 import Ads1115
from firmware_bridge.devices.cmps03 import Cmps03Compass
from firmware_bridge.devices.samples import CompassSample
from firmware_bridge.errors import BridgeError, DecodeError, TransportError
from firmware_bridge.protocols import ads1115 as ads
from firmware_bridge.protocols import cmps03 as reg
from firmware_bridge.runtime.clock import SimClock

byte = st.integers(0, 255)
op = st.one_of(
    st.tuples(st.just("write_block"), byte, st.lists(byte, max_size=32)),
    st.tuples(st.just("read_block"), byte, st.integers(0, 32)),
    st.tuples(st.just("read_byte_data"), byte),
    st.tuples(st.just("write_byte_data"), byte, byte),
    st.tuples(st.just("read_word"), byte),
    st.tuples(st.just("write_word"), byte, st.integers(0, 0xFFFF)),
    st.tuples(st.just("write_byte"), byte),
    st.tuples(st.just("read_byte")),
    st.tuples(st.just("quick")),
    st.tuples(st.just("rdwr"), st.binary(min_size=0, max_size=8), st.integers(1, 20)),
    st.tuples(st.just("general_call"), byte),
    st.tuples(st.just("advance"), st.floats(0, 0.5)),
)


def _run(bus: EmulatedSMBus, clock: SimClock, address: int, o: tuple) -> None:
    kind = o[0]
    if kind == "write_block":
        bus.write_i2c_block_data(address, o[1], o[2])
    elif kind == "read_block":
        got = bus.read_i2c_block_data(address, o[1], o[2])
        assert len(got) == o[2] and all(0 <= b <= 255 for b in got)
    elif kind == "read_byte_data":
        assert 0 <= bus.read_byte_data(address, o[1]) <= 255
    elif kind == "write_byte_data":
        bus.write_byte_data(address, o[1], o[2])
    elif kind == "read_word":
        assert 0 <= bus.read_word_data(address, o[1]) <= 0xFFFF
    elif kind == "write_word":
        bus.write_word_data(address, o[1], o[2])
    elif kind == "write_byte":
        bus.write_byte(address, o[1])
    elif kind == "read_byte":
        assert 0 <= bus.read_byte(address) <= 255
    elif kind == "quick":
        bus.write_quick(address)
    elif kind == "rdwr":
        r = smbus2.i2c_msg.read(address, o[2])
        bus.i2c_rdwr(smbus2.i2c_msg.write(address, o[1]), r)
        assert len(list(r)) == o[2]
    elif kind == "general_call":
        bus.write_byte(0x00, o[1])
    else:
        clock.advance(o[1])


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(op, max_size=25), revision=st.sampled_from([8, 16]))
def test_arbitrary_traffic_against_cmps03_emulator(ops, revision):
    clock = SimClock()
    bus = EmulatedSMBus(1)
    emu = bus.attach(0x60, Cmps03Emulator(bearing_deg=lambda: (clock.now() * 37.0) % 360, clock=clock,
                                          revision=revision))
    for o in ops:
        address = next(iter(bus.devices()))  # Rev14 traffic may legally move the device
        try:
            _run(bus, clock, address, o)
        except OSError as exc:  # only a NACK (general call with nothing listening is not possible here)
            assert exc.errno == errno.EREMOTEIO
        regs = emu.registers()
        word = (regs[2] << 8) | regs[3]
        assert word <= reg.BEARING_WORD_MAX and regs[0] == revision
    emu.close()


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(op, max_size=25), v0=st.floats(-10, 10), v1=st.floats(-10, 10))
def test_arbitrary_traffic_against_ads1115_emulator(ops, v0, v1):
    clock = SimClock()
    bus = EmulatedSMBus(1)
    emu = bus.attach(0x48, Ads1115Emulator({0: v0, 1: v1}, clock=clock))
    for o in ops:
        try:
            _run(bus, clock, 0x48, o)
        except OSError as exc:
            assert exc.errno == errno.EREMOTEIO
        assert all(0 <= emu.register(p) <= 0xFFFF for p in range(4))
    emu.close()


class ScriptedBus:
    """Returns whatever hypothesis drew: a reply (any shape) or an OSError with any errno."""

    def __init__(self, replies: list) -> None:
        self.replies = list(replies)

    def _next(self):
        reply = self.replies.pop(0) if self.replies else []
        if isinstance(reply, int):
            raise OSError(reply, "scripted")
        return reply

    def read_i2c_block_data(self, address, register, length, force=None):
        return self._next()

    def read_byte_data(self, address, register, force=None):
        return self._next()

    def write_i2c_block_data(self, address, register, data, force=None):
        reply = self._next()
        if isinstance(reply, int):
            raise OSError(reply, "scripted")


reply = st.one_of(
    st.lists(st.integers(-5, 300), max_size=5),
    st.lists(byte, min_size=3, max_size=3),
    st.sampled_from([errno.EIO, errno.EREMOTEIO, errno.ETIMEDOUT, errno.ENXIO, errno.EAGAIN, 0]),
    st.none(),
    st.binary(max_size=4),
)


@settings(max_examples=200, deadline=None)
@given(replies=st.lists(reply, max_size=20))
def test_compass_poll_never_raises_on_arbitrary_replies(replies):
    clock = SimClock()
    compass = Cmps03Compass(ScriptedBus(replies), clock, retries=1)
    for _ in range(len(replies) + 1):
        sample = compass.poll()
        assert sample is None or (isinstance(sample, CompassSample) and 0.0 <= sample.bearing_deg < 360.0)
        clock.advance(2.0)
    assert sum(compass.stats.values()) <= 2 * (len(replies) + 1)


@settings(max_examples=200, deadline=None)
@given(replies=st.lists(reply, max_size=10))
def test_ads1115_driver_gives_values_or_clear_errors(replies):
    adc = Ads1115(ScriptedBus(replies))
    for _ in range(len(replies)):
        try:
            value = adc.read_conversion_raw()
        except (DecodeError, TransportError) as exc:
            assert isinstance(exc, BridgeError)
        else:
            assert -32768 <= value <= 32767


@given(data=st.lists(st.integers(-3, 300), max_size=5))
def test_decode_bearing_block_value_or_decode_error(data):
    try:
        r = reg.decode_bearing_block(data)
    except DecodeError:
        return
    assert 0 <= r.bearing_word <= reg.BEARING_WORD_MAX and r.bearing_deg == r.bearing_word / 10


@given(word=st.integers(0, 0xFFFF))
def test_config_decode_encode_roundtrip(word):
    assert ads.Config.decode(word).encode() == word
