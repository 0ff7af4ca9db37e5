"""A simulated run with RunSpec(capture_path=...) writes one pcapng that tshark decodes (I2C, CAN, serial).

Times are checked against the rule the writer documents: capture time =
SIM_EPOCH_NS + the simulated clock's nanoseconds (the session starts at clock 0),
so a tick recorded at clock instant ``now`` must carry exactly
``SIM_EPOCH_NS + round(now * 1e9)``.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import pytest

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.reader import read_capture
from firmware_bridge.capture.replay import ReplayStream
from firmware_bridge.capture.session import CaptureSession
from firmware_bridge.capture.writer import SIM_EPOCH_NS
from firmware_bridge.config import default_config
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.simulate import RunSpec, simulate_run

pytestmark = pytest.mark.module_time(s=10)  # the longest modules start first (tests/conftest.py)

HAVE_TSHARK = shutil.which("tshark") is not None
SYNC0 = bytes.fromhex("FAFB03000000")  # devices.md 2.4: header, length 3, SYNC0, checksum 0x0000


def _run(tmp: Path, name: str, **gyro: object) -> tuple[Path, object]:
    cfg = default_config()
    if gyro:
        cfg = cfg.replace(gyro=dataclasses.replace(cfg.gyro, **gyro))
    path = tmp / f"{name}.pcapng"
    result = simulate_run(RunSpec(route="umbmark-cw", seed=3, modes=("ogc",), capture_path=str(path), config=cfg))
    return path, result


@pytest.fixture(scope="module")
def i2c_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("cap"), "i2c")


@pytest.fixture(scope="module")
def can_run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("cap"), "can", source="can-adc", transport="emu:can")


def tshark(path: Path, *fields: str, display_filter: str) -> list[list[str]]:
    cmd = ["tshark", "-r", str(path), "-T", "fields", "-E", "separator=|", "-Y", display_filter]
    for f in fields:
        cmd += ["-e", f]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return [line.split("|") for line in out.stdout.splitlines()]


def _epoch(t_ns: int) -> str:
    return f"{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}"


def test_one_interface_per_bus_with_the_documented_link_types(i2c_run):
    path, _ = i2c_run
    kinds = {}
    for rec in read_capture(path):
        kinds.setdefault(rec.interface, rec.linktype)
    assert kinds == {"events": 252, "pioneer": 250, "i2c-1": 209}


def test_serial_directions_and_the_handshake_bytes(i2c_run):
    path, _ = i2c_run
    serial = [r for r in read_capture(path) if r.interface == "pioneer"]
    # the driver speaks first: SYNC0 out, and the robot echoes SYNC0 in
    assert serial[0].direction == "out" and serial[0].payload.data == SYNC0
    assert serial[0].payload.event == lt.RTAC_DATA_TX_START
    first_in = next(r for r in serial if r.direction == "in")
    assert first_in.payload.data.startswith(SYNC0) and first_in.payload.event == lt.RTAC_DATA_RX_START
    assert all(r.payload.is_tx == (r.direction == "out") for r in serial)


def test_tick_events_carry_their_clock_instant_as_the_record_time(i2c_run):
    path, result = i2c_run
    ticks = [r for r in read_capture(path) if isinstance(r.payload, dict) and r.payload["kind"] == "tick"]
    assert len(ticks) == result.counts["ticks"] > 100
    assert [t.payload["i"] for t in ticks] == list(range(len(ticks)))
    for t in ticks[:50]:
        assert t.t_ns == SIM_EPOCH_NS + round(t.payload["now"] * 1e9)
    # ticks 0.1 s apart on the scheduler's absolute grid
    assert ticks[1].t_ns - ticks[0].t_ns == 100_000_000


def test_compass_register_reads_are_write_then_read_at_0x60(i2c_run):
    path, _ = i2c_run
    i2c = [r for r in read_capture(path) if r.interface == "i2c-1" and isinstance(r.payload, lt.I2cMessage)]
    reads = [k for k, r in enumerate(i2c) if r.payload.address == 0x60 and r.payload.is_read]
    assert len(reads) > 100
    for k in reads[:100]:
        w, r = i2c[k - 1].payload, i2c[k].payload
        assert (w.address, w.is_read, w.data) == (0x60, False, b"\x01")  # register 1 (bearing byte)
        assert len(r.data) == 3
        word = r.data[1] << 8 | r.data[2]  # CMPS03 registers 2-3: bearing x10, high byte first
        assert 0 <= word <= 3599
        assert i2c[k - 1].direction == "out" and i2c[k].direction == "in"


@pytest.mark.skipif(not HAVE_TSHARK, reason="tshark not installed")
def test_tshark_decodes_0x60_reads_and_serial_with_exact_times(i2c_run):
    path, _ = i2c_run
    recs = list(read_capture(path))
    mine = [(_epoch(r.t_ns), "1") for r in recs
            if isinstance(r.payload, lt.I2cMessage) and r.payload.address == 0x60 and r.payload.is_read]
    rows = tshark(path, "frame.time_epoch", "frame.p2p_dir", display_filter="i2c.addr == 0x60 && i2c.flags & 1")
    assert [tuple(r) for r in rows] == mine
    serial = [(_epoch(r.t_ns), "1" if r.direction == "in" else "0") for r in recs if r.interface == "pioneer"]
    rows = tshark(path, "frame.time_epoch", "frame.p2p_dir", display_filter="rtacser")
    assert [tuple(r) for r in rows] == serial
    assert {d for _, d in serial} == {"0", "1"}


@pytest.mark.skipif(not HAVE_TSHARK, reason="tshark not installed")
def test_tshark_decodes_the_can_gyro_frames(can_run):
    path, _ = can_run
    recs = [r for r in read_capture(path) if r.linktype == lt.LINKTYPE_CAN_SOCKETCAN]
    assert len(recs) > 1000 and {r.direction for r in recs} == {"in"}
    rows = tshark(path, "frame.time_epoch", "frame.p2p_dir", "can.id", "frame.interface_name", display_filter="can")
    assert [tuple(r) for r in rows] == [(_epoch(r.t_ns), "1", str(0x120), "can0") for r in recs]


def test_the_robot_link_reopened_reuses_its_interface(tmp_path):
    clock = SimClock()
    session = CaptureSession(tmp_path / "s.pcapng", clock=clock, threaded=False)
    a = session.wrap_stream(ReplayStream(clock), "pioneer")
    b = session.wrap_stream(ReplayStream(clock), "pioneer")
    i1 = session.wrap_i2c(object(), "i2c-1")
    i2 = session.wrap_i2c(object(), "i2c-1")
    assert a.iface_id == b.iface_id and i1.iface_id == i2.iface_id != a.iface_id
    with pytest.raises(ValueError):
        session.wrap_i2c(object(), "pioneer")
    a.write(b"\x01")
    clock.advance(0.5)
    b.write(b"\x02")
    session.close()
    recs = [r for r in read_capture(tmp_path / "s.pcapng") if r.interface == "pioneer"]
    assert [(r.payload.data, r.t_ns - SIM_EPOCH_NS) for r in recs] == [(b"\x01", 0), (b"\x02", 500_000_000)]
    assert Counter(r.interface for r in read_capture(tmp_path / "s.pcapng")) == {"events": 1, "pioneer": 2}
