"""CaptureWriter: rotation into complete numbered files, the threaded queue (drops, draining), determinism."""

from __future__ import annotations

import os
import shutil
import subprocess
import threading

import pytest

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.pcapng import BLOCK_SHB, PcapngReader
from firmware_bridge.capture.reader import capture_files, read_capture
from firmware_bridge.capture.writer import SIM_EPOCH_NS, CaptureWriter, rotated_path
from firmware_bridge.errors import CaptureError, OutputFailed
from firmware_bridge.runtime.clock import RealClock, SimClock


def chunk(i: int) -> bytes:
    return lt.encode_rtac(0, lt.RTAC_DATA_TX_START, i.to_bytes(4, "big") * 20)


def test_rotated_names():
    assert str(rotated_path("run.pcapng", 0)) == "run.pcapng"
    assert str(rotated_path("d/run.pcapng", 2)) == "d/run.2.pcapng"
    assert str(rotated_path("run", 1)) == "run.1"


def test_rotation_gives_complete_files_in_order(tmp_path, sim_clock):
    path = tmp_path / "run.pcapng"
    max_bytes = 4096
    w = CaptureWriter(path, clock=sim_clock, max_bytes=max_bytes, threaded=False)
    ser = w.add_interface("ttyS0", lt.LINKTYPE_RTAC_SERIAL)
    ev = w.add_interface("events", lt.LINKTYPE_WIRESHARK_UPPER_PDU)
    for i in range(200):
        w.write(ser, None, chunk(i), direction="out")
        if i % 50 == 0:
            w.write_event(ev, {"kind": "tick", "i": i})
        sim_clock.advance(0.001)
    w.close()
    files = capture_files(path)
    assert [str(f) for f in files] == w.stats["files"]
    assert len(files) >= 5  # 200 x ~120-byte blocks cannot fit in 4 KiB files
    seen = []
    for f in files:
        data = f.read_bytes()
        assert len(data) <= max_bytes
        assert int.from_bytes(data[:4], "little") == BLOCK_SHB  # each file starts its own section
        reader = PcapngReader(f)
        pkts = list(reader)
        assert reader.warnings == []
        assert [(i.name, i.linktype) for i in reader.interfaces] == [("ttyS0", 250), ("events", 252)]
        seen += [p.data for p in pkts if p.interface.name == "ttyS0"]
    assert seen == [chunk(i) for i in range(200)]
    recs = list(read_capture(path))  # follows the rotated set
    assert [r.t_ns - SIM_EPOCH_NS for r in recs if r.interface == "ttyS0"] == [i * 1_000_000 for i in range(200)]
    assert [r.payload["i"] for r in recs if r.interface == "events"] == [0, 50, 100, 150]


@pytest.mark.tshark
def test_every_rotated_file_opens_in_tshark(tmp_path, sim_clock):
    if shutil.which("tshark") is None:
        pytest.skip("tshark not installed")
    path = tmp_path / "run.pcapng"
    w = CaptureWriter(path, clock=sim_clock, max_bytes=4096, threaded=False)
    ser = w.add_interface("ttyS0", lt.LINKTYPE_RTAC_SERIAL)
    for i in range(100):
        w.write(ser, None, chunk(i), direction="in")
    w.close()
    total = 0
    for f in capture_files(path):
        out = subprocess.run(["tshark", "-r", str(f), "-T", "fields", "-e", "frame.interface_name"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        names = out.stdout.split()
        assert set(names) == {"ttyS0"}
        total += len(names)
    assert total == 100


def test_interface_added_mid_file_is_in_later_files(tmp_path, sim_clock):
    path = tmp_path / "late.pcapng"
    w = CaptureWriter(path, clock=sim_clock, max_bytes=4096, threaded=False)
    ser = w.add_interface("ttyS0", lt.LINKTYPE_RTAC_SERIAL)
    for i in range(40):
        w.write(ser, None, chunk(i))
    can = w.add_interface("can0", lt.LINKTYPE_CAN_SOCKETCAN)
    for i in range(80):
        w.write(can, None, lt.encode_can(lt.SocketCanRecord(0x120, bytes([i]))))
    w.close()
    files = capture_files(path)
    last = PcapngReader(files[-1])
    assert {p.interface.name for p in last} == {"can0"}
    assert [i.name for i in last.interfaces] == ["ttyS0", "can0"]
    assert [r.data[0] for r in read_capture(path) if r.interface == "can0"] == list(range(80))


def test_synchronous_mode_is_byte_for_byte_deterministic(tmp_path):
    def run(name: str) -> bytes:
        clock = SimClock()
        w = CaptureWriter(tmp_path / name, clock=clock, threaded=False)
        i2c = w.add_interface("i2c-1", lt.LINKTYPE_I2C_LINUX)
        for i in range(50):
            w.write(i2c, None, lt.encode_i2c(lt.I2cMessage(1, 0x60, i % 2 == 1, bytes([i]))),
                    direction="in" if i % 2 else "out")
            clock.advance(0.0001)
        w.close()
        return (tmp_path / name).read_bytes()

    assert run("a.pcapng") == run("b.pcapng")


def test_threaded_writer_keeps_every_record_of_many_threads(tmp_path):
    clock = RealClock()
    w = CaptureWriter(tmp_path / "mt.pcapng", clock=clock, flush_interval_s=0.05)
    ifaces = [w.add_interface(f"t{k}", lt.LINKTYPE_RTAC_SERIAL) for k in range(4)]
    start = threading.Barrier(4)

    def producer(k: int) -> None:
        start.wait(timeout=10)
        for i in range(2000):
            w.write(ifaces[k], None, i.to_bytes(4, "big"))

    threads = [threading.Thread(target=producer, args=(k,), name=f"producer-{k}") for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    w.close()
    assert w.stats["dropped"] == 0 and w.stats["records"] == 8000
    per = {f"t{k}": [] for k in range(4)}
    times = []
    for r in read_capture(tmp_path / "mt.pcapng"):
        per[r.interface].append(int.from_bytes(r.raw, "big"))
        times.append(r.t_ns)
    assert all(v == list(range(2000)) for v in per.values())  # each thread's order kept
    assert min(times) > 1_600_000_000 * 10**9  # a real wall-clock date on a real clock


def test_full_queue_drops_and_counts_without_blocking(tmp_path):
    entered, release = threading.Event(), threading.Event()
    armed = threading.Event()

    def on_flush(stats):
        # hold on the flush that wrote "first" (the file's header and interface block may be flushed alone
        # before it, with "first" still queued): from then on the queue is empty
        if armed.is_set() and stats["records"] >= 1 and not entered.is_set():
            entered.set()
            release.wait(timeout=10)  # hold the writer thread: the queue now fills up

    w = CaptureWriter(tmp_path / "drop.pcapng", clock=RealClock(), flush_interval_s=0.01, queue_size=4,
                      on_flush=on_flush)
    try:
        ser = w.add_interface("ttyS0", lt.LINKTYPE_RTAC_SERIAL)
        armed.set()
        assert w.write(ser, None, b"first")  # the hold starts once it is written
        assert entered.wait(timeout=10)
        accepted = [w.write(ser, None, bytes([i])) for i in range(10)]
        assert accepted == [True] * 4 + [False] * 6
        assert w.stats["dropped"] == 6
    finally:
        release.set()
        w.close()
    assert [r.raw for r in read_capture(tmp_path / "drop.pcapng")] == [b"first", b"\0", b"\1", b"\2", b"\3"]
    assert w.stats["records"] == 5


def test_writes_after_close_are_dropped_not_raised(tmp_path, sim_clock):
    w = CaptureWriter(tmp_path / "c.pcapng", clock=sim_clock, threaded=False)
    ser = w.add_interface("s", lt.LINKTYPE_RTAC_SERIAL)
    w.close()
    w.close()  # idempotent
    assert w.write(ser, None, b"late") is False and w.stats["dropped"] == 1


def test_bad_arguments_are_value_errors(tmp_path, sim_clock):
    with pytest.raises(ValueError):
        CaptureWriter(tmp_path / "x.pcapng", clock=sim_clock, max_bytes=10, threaded=False)
    w = CaptureWriter(tmp_path / "x.pcapng", clock=sim_clock, threaded=False)
    try:
        s = w.add_interface("s", lt.LINKTYPE_RTAC_SERIAL)
        with pytest.raises(ValueError):
            w.write(s, None, b"", direction="sideways")
        with pytest.raises(ValueError):
            w.write(s + 1, None, b"")
    finally:
        w.close()


@pytest.mark.parametrize("threaded", [False, True])
def test_disk_full_is_counted_and_reported_at_close(threaded):
    full = "/dev/full"  # the standard Linux device whose writes fail with ENOSPC
    if not os.path.exists(full):
        pytest.skip("no /dev/full")
    clock = SimClock() if not threaded else RealClock()
    w = CaptureWriter(full, clock=clock, threaded=threaded, flush_interval_s=0.01)
    ser = w.add_interface("s", lt.LINKTYPE_RTAC_SERIAL)
    for i in range(3):
        w.write(ser, None, bytes([i]))
    if not threaded:
        with pytest.raises(OutputFailed):
            w.flush()
    with pytest.raises(OutputFailed) as info:  # the run's fault (exit 1), not a malformed input (CaptureError)
        w.close()
    assert "No space" in str(info.value)
    assert not isinstance(info.value, CaptureError)
    if not threaded:
        assert w.write(ser, None, b"late") is False
