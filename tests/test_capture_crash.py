"""Crash safety: a child writing a capture is SIGKILLed; what it reported flushed is all there.

The child writes records continuously through a threaded CaptureWriter and
prints one line per flush (from the writer's ``on_flush`` hook). The parent
reads those lines from the pipe (no sleeping), kills the child with SIGKILL
after a few flushes, then reads the file back.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap

import pytest

from firmware_bridge.capture.reader import read_capture

CHILD = textwrap.dedent("""
    import sys, threading
    from firmware_bridge.capture import linktypes as lt
    from firmware_bridge.capture.writer import CaptureWriter
    from firmware_bridge.runtime.clock import RealClock

    flushed = threading.Event()

    def on_flush(stats):
        print("flushed", stats["records"], stats["dropped"], flush=True)
        flushed.set()

    w = CaptureWriter(sys.argv[1], clock=RealClock(), flush_interval_s=0.02, on_flush=on_flush)
    ser = w.add_interface("ttyS0", lt.LINKTYPE_RTAC_SERIAL)
    ev = w.add_interface("events", lt.LINKTYPE_WIRESHARK_UPPER_PDU)
    i = 0
    while True:
        for _ in range(100):
            t = w.timestamp_ns()
            w.write(ser, t, lt.encode_rtac(t, lt.RTAC_DATA_RX_START, i.to_bytes(4, "big") * 8), direction="in")
            if i % 10 == 0:
                w.write_event(ev, {"kind": "tick", "i": i})
            i += 1
        flushed.wait()  # pace the producer by the writer's flushes; the parent kills us meanwhile
        flushed.clear()
""")


def test_sigkilled_writer_leaves_a_readable_file_with_every_flushed_record(tmp_path):
    path = tmp_path / "crash.pcapng"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
    reported = []
    try:
        for line in child.stdout:  # blocks on the pipe, not on a timer
            word, records, dropped = line.split()
            assert word == "flushed"
            reported.append((int(records), int(dropped)))
            if len([r for r in reported if r[0] > 0]) >= 5:
                break
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
        child.stdout.close()
        child.stderr.close()
    assert child.returncode == -signal.SIGKILL
    last_records, last_dropped = reported[-1]
    assert last_records > 0 and last_dropped == 0

    reader = read_capture(path)
    recs = list(reader)  # a torn last block would be a warning, never an exception
    serial = [int.from_bytes(r.data[:4], "big") for r in recs if r.interface == "ttyS0"]
    ticks = [r.payload["i"] for r in recs if r.interface == "events"]
    assert len(recs) >= last_records  # everything reported flushed is on disk
    assert serial == list(range(len(serial)))  # no gaps, no duplicates, in order
    assert ticks == list(range(0, ticks[-1] + 1, 10))
    assert all(w.startswith(str(path)) for w in reader.warnings)

    if shutil.which("tshark"):
        out = subprocess.run(["tshark", "-r", str(path), "-T", "fields", "-e", "frame.number"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert len(out.stdout.split()) == len(recs)


@pytest.mark.parametrize("cut", [1, 5, 13, 27])
def test_file_torn_mid_block_keeps_every_whole_block(tmp_path, sim_clock, cut):
    from firmware_bridge.capture import linktypes as lt
    from firmware_bridge.capture.writer import CaptureWriter

    path = tmp_path / "torn.pcapng"
    w = CaptureWriter(path, clock=sim_clock, threaded=False)
    ser = w.add_interface("ttyS0", lt.LINKTYPE_RTAC_SERIAL)
    for i in range(10):
        w.write(ser, None, bytes([i]) * 40)
    w.close()
    data = path.read_bytes()
    path.write_bytes(data[:-cut])  # as if the OS had written only part of the last block
    reader = read_capture(path)
    assert [r.raw[0] for r in reader] == list(range(9))
    assert len(reader.warnings) == 1 and "truncated" in reader.warnings[0]
