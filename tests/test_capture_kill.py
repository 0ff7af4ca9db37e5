"""A real ``firmware-bridge run --capture`` process killed with SIGKILL leaves a capture that still replays.

The child runs the daemon on emulated hardware with JSON status lines on
stderr every 0.3 s; the parent reads them through ``select`` (no sleeping) and
kills the child once the capture has been flushed a few times with ticks in
it. Then tshark opens the file, and replay reproduces the estimates the child
wrote to its JSON-lines output for every tick both contain.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import signal
import subprocess
import sys
import time

from firmware_bridge.capture.reader import read_capture
from firmware_bridge.capture.replay import replay_capture
from firmware_bridge.config import load_config

CONFIG = """
[gyro]
null_calibration_s = 0.3
[sinks]
status_period_s = 0.3
"""


def _status_lines(proc: subprocess.Popen, deadline_s: float):
    buf = b""
    fd = proc.stderr.fileno()
    while time.monotonic() < deadline_s:
        ready, _, _ = select.select([fd], [], [], max(0.0, deadline_s - time.monotonic()))
        if not ready:
            break
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        buf += chunk
        *lines, buf = buf.split(b"\n")
        for line in lines:
            if line.startswith(b'{"status"'):
                yield json.loads(line)["status"]


def test_sigkilled_run_capture_opens_in_tshark_and_replays(tmp_path):
    cfg_path = tmp_path / "bridge.toml"
    cfg_path.write_text(CONFIG)
    cap, out = tmp_path / "killed.pcapng", tmp_path / "killed.jsonl"
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_bridge", "-q", "run", "--config", str(cfg_path), "--duration", "30",
         "--capture", str(cap), "--out", str(out), "--status-json"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    flushed_with_ticks = 0
    last_bytes = 0
    try:
        for status in _status_lines(proc, time.monotonic() + 60):
            written = status.get("capture", {}).get("bytes", 0)
            # a flush counts once 5 ticks have run: it carries their tick events, so the replay
            # and the live output share at least 3 ticks however the flushes fall
            if status["bridge"]["ticks"] >= 5 and written > last_bytes:
                flushed_with_ticks += 1
            last_bytes = written
            if flushed_with_ticks >= 3:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stderr.close()
    assert flushed_with_ticks >= 3, "the child never reported flushed captures with ticks"
    assert proc.returncode == -signal.SIGKILL

    if shutil.which("tshark"):
        t = subprocess.run(["tshark", "-r", str(cap), "-T", "fields", "-e", "frame.interface_name"],
                           capture_output=True, text=True, timeout=120)
        assert t.returncode == 0, t.stderr
        assert {"pioneer", "i2c-1", "events"} <= set(t.stdout.split())

    tick_events = [r.payload["i"] for r in read_capture(cap)
                   if isinstance(r.payload, dict) and r.payload.get("kind") == "tick"]
    assert tick_events, "no tick reached the file"
    cfg = load_config(cfg_path)
    replayed: list[dict] = []
    result = replay_capture(cap, cfg, on_record=replayed.append)
    assert result.ticks == len(tick_events)
    assert replayed[-1]["tick"] == tick_events[-1]  # up to the last whole block

    live = {}
    for line in out.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:  # the kill may cut the last line
            continue
        live[rec["tick"]] = rec
    common = [r for r in replayed if r["tick"] in live]
    assert len(common) >= 3
    for r in common:
        a, b = live[r["tick"]], json.loads(json.dumps(r))
        assert (a["x_m"], a["y_m"], a["theta_rad"], a["cov"]) == (b["x_m"], b["y_m"], b["theta_rad"], b["cov"])
