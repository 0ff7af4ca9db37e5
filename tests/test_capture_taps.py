"""Taps over an in-test ByteStream, a fake SMBus-surface object and a python-can virtual bus."""

from __future__ import annotations

import errno

import can
import pytest
from smbus2 import i2c_msg

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.reader import read_capture
from firmware_bridge.capture.taps import CanTap, I2cTap, StreamTap
from firmware_bridge.capture.writer import SIM_EPOCH_NS, CaptureWriter
from firmware_bridge.errors import DeviceNotResponding
from firmware_bridge.transport.base import ByteStream


class ScriptedStream(ByteStream):
    """Reads come from a preloaded buffer; writes are kept."""

    def __init__(self, rx: bytes) -> None:
        super().__init__("test://scripted", timeout=0.0)
        self.rx = bytearray(rx)
        self.written: list[bytes] = []

    def _read_internal(self, size: int, timeout: float | None) -> bytes:
        out = bytes(self.rx[:size])
        del self.rx[:size]
        return out

    def _write_internal(self, data: bytes) -> None:
        self.written.append(data)

    def _in_waiting_internal(self) -> int:
        return len(self.rx)


class FakeCmps03Bus:
    """Just enough of smbus2.SMBus: a 16-register CMPS03 at 0x60, nothing else answers."""

    def __init__(self) -> None:
        self.regs = bytearray(16)
        self.regs[0] = 14  # software revision
        self.regs[2:4] = (3450).to_bytes(2, "big")  # 345.0 deg, high byte first
        self.closed = False

    def _check(self, addr: int) -> None:
        if addr != 0x60:
            raise OSError(errno.EREMOTEIO, "Remote I/O error")

    def read_byte_data(self, addr, reg, force=None):
        self._check(addr)
        return self.regs[reg]

    def write_byte_data(self, addr, reg, value, force=None):
        self._check(addr)
        self.regs[reg] = value

    def read_word_data(self, addr, reg, force=None):
        self._check(addr)
        return self.regs[reg] | self.regs[reg + 1] << 8  # SMBus words are little-endian

    def read_i2c_block_data(self, addr, reg, length, force=None):
        self._check(addr)
        return list(self.regs[reg:reg + length])

    def i2c_rdwr(self, *msgs):
        pointer = 0
        for m in msgs:
            self._check(m.addr)
            if m.flags & 1:
                for i in range(m.len):
                    m.buf[i] = bytes([self.regs[pointer + i]])
            else:
                pointer = list(m)[0]

    def close(self):
        self.closed = True


@pytest.fixture
def writer(tmp_path, sim_clock):
    w = CaptureWriter(tmp_path / "tap.pcapng", clock=sim_clock, threaded=False)
    yield w
    w.close()


def records(writer):
    writer.close()
    return list(read_capture(writer.path))


def test_stream_tap_records_each_chunk_with_direction_and_time(writer, sim_clock):
    inner = ScriptedStream(bytes.fromhex("FAFB0300000000FAFB"))
    tap = StreamTap(inner, writer, name="ttyS0")
    tap.write(bytes.fromhex("FAFB03000000"))
    sim_clock.advance(0.002)
    assert tap.read(6) == bytes.fromhex("FAFB03000000")
    sim_clock.advance(0.001)
    assert tap.read_available() == bytes.fromhex("00FAFB")
    assert tap.read(4) == b""  # nothing left: no record for an empty read
    tap.close()
    assert inner.written == [bytes.fromhex("FAFB03000000")] and not inner.is_open
    recs = records(writer)
    assert [(r.interface, r.direction, r.t_ns - SIM_EPOCH_NS, r.data.hex()) for r in recs] == [
        ("ttyS0", "out", 0, "fafb03000000"), ("ttyS0", "in", 2_000_000, "fafb03000000"),
        ("ttyS0", "in", 3_000_000, "00fafb")]
    assert [r.payload.event for r in recs] == [lt.RTAC_DATA_TX_START, lt.RTAC_DATA_RX_START, lt.RTAC_DATA_RX_START]
    assert recs[1].payload.ts_usec == 2000  # the RTAC header repeats the record time


def test_stream_tap_passes_timeout_through(writer):
    inner = ScriptedStream(b"")
    tap = StreamTap(inner, writer)
    tap.timeout = 0.25
    assert inner.timeout == 0.25


def test_i2c_tap_maps_smbus_calls_to_messages(writer):
    tap = I2cTap(FakeCmps03Bus(), writer, bus_number=1)
    assert tap.read_byte_data(0x60, 0) == 14
    assert tap.read_i2c_block_data(0x60, 2, 2) == [0x0D, 0x7A]
    assert tap.read_word_data(0x60, 2) == 0x7A0D
    tap.write_byte_data(0x60, 15, 0xF2)
    w, r = i2c_msg.write(0x60, [2]), i2c_msg.read(0x60, 2)
    tap.i2c_rdwr(w, r)
    assert list(r) == [0x0D, 0x7A]
    recs = records(writer)
    got = [(m.address, m.is_read, m.data.hex()) for m in (rec.payload for rec in recs)]
    assert got == [
        (0x60, False, "00"), (0x60, True, "0e"),          # byte read: write [reg] + read [1]
        (0x60, False, "02"), (0x60, True, "0d7a"),        # block read: write [reg] + read [n]
        (0x60, False, "02"), (0x60, True, "0d7a"),        # word read, bytes as on the wire
        (0x60, False, "0ff2"),                            # byte write: write [reg, value]
        (0x60, False, "02"), (0x60, True, "0d7a"),        # i2c_rdwr: one record per message
    ]
    assert all(rec.interface == "i2c-1" and rec.payload.bus == 1 for rec in recs)
    assert [rec.direction for rec in recs[:2]] == ["out", "in"]
    # the doc's tested bytes for the two records of a bearing read
    assert recs[2].raw == bytes.fromhex("0100000000c002") and recs[3].raw == bytes.fromhex("0100000001c10d7a")


def test_i2c_tap_records_nack_event_and_reraises(writer):
    tap = I2cTap(FakeCmps03Bus(), writer, bus_number=1)
    with pytest.raises(OSError) as info:
        tap.read_byte_data(0x61, 2)
    assert info.value.errno == errno.EREMOTEIO
    recs = records(writer)
    assert len(recs) == 1
    ev = recs[0].payload
    assert isinstance(ev, lt.I2cEvent) and ev.names == ["nack"]
    assert "0x61" in recs[0].comment and "read_byte_data" in recs[0].comment


def test_i2c_tap_records_bus_error_from_the_tree(writer):
    class Absent(FakeCmps03Bus):
        def read_byte_data(self, addr, reg, force=None):
            raise DeviceNotResponding("no device answered", port="/dev/i2c-1", address=addr)

    tap = I2cTap(Absent(), writer, bus_number=1)
    with pytest.raises(DeviceNotResponding):
        tap.read_byte_data(0x60, 1)
    (rec,) = records(writer)
    assert rec.payload.names == ["nack"]


def test_i2c_tap_close_closes_the_bus(writer):
    bus = FakeCmps03Bus()
    with I2cTap(bus, writer, bus_number=1):
        pass
    assert bus.closed


def test_can_tap_on_virtual_bus_records_sent_and_received(writer, sim_clock):
    peer = can.Bus(interface="virtual", channel="tap-test")
    tap = CanTap(can.Bus(interface="virtual", channel="tap-test"), writer, name="can0")
    try:
        tap.send(can.Message(arbitration_id=0x120, data=bytes.fromhex("2A204EF609000000"), is_extended_id=False))
        sim_clock.advance(0.01)
        peer.send(can.Message(arbitration_id=0x18FF50E5, data=b"\x01\x02", is_extended_id=True))
        got = tap.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x18FF50E5
        assert peer.recv(timeout=2.0).arbitration_id == 0x120
    finally:
        tap.shutdown()
        peer.shutdown()
    recs = records(writer)
    assert [(r.direction, r.payload.arbitration_id, r.payload.is_extended, r.data.hex()) for r in recs] == [
        ("out", 0x120, False, "2a204ef609000000"), ("in", 0x18FF50E5, True, "0102")]
    assert recs[1].t_ns - recs[0].t_ns == 10_000_000


@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf"])
def test_can_tap_also_writes_python_can_logs(tmp_path, writer, sim_clock, suffix):
    log_path = tmp_path / f"side{suffix}"
    peer = can.Bus(interface="virtual", channel="log-test")
    tap = CanTap(can.Bus(interface="virtual", channel="log-test"), writer, name="can0", log_path=str(log_path))
    sent = [can.Message(arbitration_id=0x100 + i, data=bytes([i] * (i + 1)), is_extended_id=False) for i in range(3)]
    try:
        for msg in sent:
            tap.send(msg)
            sim_clock.advance(0.5)
    finally:
        tap.shutdown()
        peer.shutdown()
    kwargs = {"relative_timestamp": False} if suffix == ".asc" else {}
    back = list(can.LogReader(str(log_path), **kwargs))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(m.arbitration_id, bytes(m.data)) for m in sent]
    # the same capture time as the pcapng record (to python-can's float/ms resolution)
    t0 = SIM_EPOCH_NS / 1e9
    assert [round(m.timestamp - t0, 3) for m in back] == [0.0, 0.5, 1.0]


def test_i2c_tap_maps_the_other_smbus_calls(writer):
    class Recorder:
        def __init__(self):
            self.calls = []

        def __getattr__(self, name):
            def call(*args):
                self.calls.append((name, *args))
                return {"read_byte": 0x5A}.get(name)
            return call

    bus = Recorder()
    tap = I2cTap(bus, writer, bus_number=2, name="i2c-aux")
    assert tap.read_byte(0x21) == 0x5A
    tap.write_byte(0x21, 0x07)
    tap.write_word_data(0x21, 0x10, 0xBEEF)
    tap.write_i2c_block_data(0x21, 0x20, [1, 2, 3])
    tap.write_quick(0x22)
    assert [c[0] for c in bus.calls] == ["read_byte", "write_byte", "write_word_data", "write_i2c_block_data",
                                         "write_quick"]
    recs = records(writer)
    assert [(r.interface, r.payload.address, r.payload.is_read, r.payload.data.hex()) for r in recs] == [
        ("i2c-aux", 0x21, True, "5a"), ("i2c-aux", 0x21, False, "07"),
        ("i2c-aux", 0x21, False, "10efbe"),  # SMBus word: register, then low byte first
        ("i2c-aux", 0x21, False, "20010203"), ("i2c-aux", 0x22, False, "")]
    assert recs[0].raw[:6] == bytes.fromhex("02 00000001 43")  # bus 2, read flag, (0x21 << 1) | 1
