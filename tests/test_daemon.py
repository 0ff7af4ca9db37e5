"""The daemon on emulated hardware, real clock: one estimate per tick, clean shutdown, status."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from firmware_bridge.config import default_config
from firmware_bridge.runtime.daemon import run_daemon, stop_on_signal


def _records(path):
    lines = path.read_text().splitlines()
    return [json.loads(line) for line in lines]


def test_run_without_config_gives_one_estimate_per_tick_and_stops_cleanly(tmp_path, caplog):
    cfg = default_config()
    cfg = cfg.replace(gyro=type(cfg.gyro)(**{**cfg.gyro.__dict__, "null_calibration_s": 0.5}),
                      sinks=type(cfg.sinks)(**{**cfg.sinks.__dict__, "status_period_s": 0.5}))
    out = tmp_path / "x.jsonl"
    seen = {}
    enough = threading.Event()
    stop = threading.Event()

    def started(station):
        seen["station"] = station
        # stop once 20 ticks ran (an event set from the tick's sink path would be racier)
        def watch():
            while not stop.is_set():
                if station.scheduler.ticks >= 20:
                    enough.set()
                    stop.set()
                    return
                stop.wait(0.05)
        threading.Thread(target=watch, name="watch-ticks", daemon=True).start()

    caplog.set_level("INFO", logger="firmware_bridge.daemon")
    code = run_daemon(cfg, out=str(out), stop_event=stop, install_signals=False, on_started=started,
                      duration_s=30)
    assert code == 0
    assert enough.is_set()
    station = seen["station"]
    recs = _records(out)
    ticks = station.scheduler.ticks
    assert ticks >= 20
    # one record per tick of the configured mode, ticks numbered without holes
    assert [r["tick"] for r in recs] == list(range(ticks))
    assert {r["mode"] for r in recs} == {"ogc"}
    for r in recs:
        assert {"t", "x_m", "y_m", "theta_rad", "cov", "valid", "calib", "updates"} <= r.keys()
        assert len(r["cov"]) == 3 and all(len(row) == 3 for row in r["cov"])
    ts = [r["t"] for r in recs[1:]]
    assert all(b >= a for a, b in zip(ts, ts[1:]))
    # the emulated robot saw ENABLE 0 then CLOSE at shutdown
    names = [c[1] for c in station.rig.pioneer.commands_seen]
    assert "ENABLE" in names and names[-1] == "CLOSE"
    enable_args = [c[2] for c in station.rig.pioneer.commands_seen if c[1] == "ENABLE"]
    assert enable_args[-1] == 0
    assert any(m.startswith("status: robot=") for m in caplog.messages)
    # the status after the stop says it is, and whose the health is: robot closed, health the last tick's
    final = [m for m in caplog.messages if m.startswith("final status (stopped): ")]
    assert len(final) == 1 and caplog.messages.index(final[0]) > max(
        i for i, m in enumerate(caplog.messages) if m.startswith("status: "))
    assert "robot=disconnected" in final[0] and "health_at_last_tick={" in final[0] and " health=" not in final[0]


@pytest.mark.slow
def test_sigterm_mid_run_exits_0_with_complete_output(tmp_path):
    out = tmp_path / "run.jsonl"
    cfgfile = tmp_path / "c.toml"
    cfgfile.write_text("[gyro]\nnull_calibration_s = 0.2\n[sinks]\nstatus_period_s = 0.2\n")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "firmware_bridge", "run", "--config", str(cfgfile),
                             "--out", str(out), "--duration", "60"],
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        # wait for three status lines after the ticks started (read the pipe; no sleeping)
        statuses = 0
        for line in proc.stderr:
            if "status: robot=connected" in line:
                statuses += 1
                if statuses >= 3:
                    break
        assert statuses >= 3, "daemon never reported a connected status"
        proc.send_signal(signal.SIGTERM)
        rest = proc.stderr.read()
        code = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0, rest
    lines = out.read_text().splitlines()
    assert len(lines) >= 3
    for line in lines:  # every line complete and valid JSON
        json.loads(line)
    assert "session ended (CLOSE)" in rest


def test_the_signal_handler_does_not_take_the_lock_of_the_event_its_thread_may_hold():
    # A signal handler runs in the main thread between bytecodes, possibly inside stop.wait() with the
    # event's (non-reentrant) lock held: a handler calling stop.set() there hangs for good (the suite saw
    # it). Here a thread plays the main thread: it holds the event's lock and runs the handler.
    stop = threading.Event()
    handler = stop_on_signal(stop)
    returned = threading.Event()

    def main_thread_inside_wait() -> None:
        with stop._cond:  # what Event.wait holds around its Condition.wait
            handler(signal.SIGTERM, None)
            returned.set()

    t = threading.Thread(target=main_thread_inside_wait, daemon=True)
    t.start()
    assert returned.wait(5.0), "the handler blocked on the event's lock"
    t.join(5.0)
    assert stop.wait(5.0)  # and the stop still happens, once the lock is free
