"""The accelerometer in the one station: ``[accel] enabled`` wires the ADXL345 in live, simulated and replayed runs.

A lockstep rectangle with the emulated ADXL345 at 0x53 (driven by the world): every fused tick's inputs
carry the accelerometer's integrals over the encoder interval, which follow the world's true velocity
changes; the capture records its I2C traffic on ``i2c-1`` (tshark reads it) and the tick events their
``acc`` rows; the replay is identical, record for record and tick input for tick input; the sensor-log
export has a row per accelerometer sample. The same for a real-time daemon run.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess

import numpy as np
import pytest

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.export import CSV_HEADER, export_csv, read_sensor_csv
from firmware_bridge.capture.reader import read_capture
from firmware_bridge.capture.replay import replay_capture
from firmware_bridge.config import default_config
from firmware_bridge.runtime.daemon import run_daemon
from firmware_bridge.runtime.simulate import RunSpec, simulate_run

pytestmark = pytest.mark.module_time(s=13)  # the longest modules start first (tests/conftest.py)

MODES = ("ogc", "og")


def _accel_config(**accel):
    cfg = default_config()
    return cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, **accel),
                       sinks=dataclasses.replace(cfg.sinks, status_period_s=0))


@pytest.fixture(scope="module")
def lockstep_timing():
    """Filled by ``lockstep``: the simulated instants of the accelerometer's drains and of the ticks."""
    return {}


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory, lockstep_timing):
    tmp = tmp_path_factory.mktemp("accel")
    path = tmp / "accel.pcapng"
    records, ticks, seen = [], [], lockstep_timing

    drains, tick_times = [], []

    def on_station(station):
        seen["station"] = station
        station.bridge.tick_listeners.append(lambda inputs, recs: ticks.append(inputs))
        station.bridge.tick_listeners.append(lambda inputs, recs: tick_times.append(station.clock.now()))
        service = station.accel.service  # the reader looks it up at each drain

        def timed_service():
            drains.append(station.clock.now())
            return service()
        station.accel.service = timed_service
        seen["drains"], seen["tick_times"] = drains, tick_times

    simulate_run(RunSpec(route="rectangle", seed=3, modes=MODES, capture_path=str(path), config=_accel_config()),
                 on_record=records.append, on_station=on_station)
    return path, records, ticks, seen["station"]


def test_the_station_reads_the_accelerometer_and_reports_its_health(lockstep):
    _, records, ticks, station = lockstep
    assert station.accel is not None and station.accel.started and station.accel.address == 0x53
    assert station.accel.stats["configured"] == 1 and station.accel.stats["bad_data"] == 0
    assert station.accel_feed.received > 7000  # 100 Hz over the run
    assert {r["health"]["accel"] for r in records} == {"ok"}
    assert station.bridge.status()["feeds"]["accel"]["received"] == station.accel_feed.received


def test_once_the_ticks_run_the_fifo_is_drained_once_a_tick_its_lead_before_it(lockstep, lockstep_timing):
    _, _, _, station = lockstep
    seen = lockstep_timing
    drains, ticks = np.array(seen["drains"]), np.array(seen["tick_times"])
    assert len(ticks) > 700
    # before the first tick: every 20 ms, as the robot reader (the standstill calibration's seconds)
    before = drains[drains < ticks[0] - 0.1]
    assert len(before) > 100 and np.allclose(np.diff(before), 0.02, atol=1e-6)
    # then one drain between consecutive ticks, 2 ms + (FIFO_STATUS + 10 entries) x 0.83 ms before the tick
    lead = 0.002 + 11 * 0.00083
    after = drains[drains > ticks[0]]
    following = ticks[np.searchsorted(ticks, after)[:-1]]
    assert len(after) >= len(ticks) - 2
    assert np.allclose(following - after[:-1], lead, atol=1e-6)
    assert station.accel.stats["overruns"] == 0 and station.accel.stats["samples_lost"] == 0


def test_every_fused_tick_carries_the_accelerometer_over_its_encoder_interval(lockstep):
    _, _, ticks, _ = lockstep
    fused = [t for t in ticks if t.increment is not None and t.increment.t1_s > t.increment.t0_s]
    assert len(fused) > 700 and all(t.accel is not None for t in fused)
    for t in fused:
        a, inc = t.accel, t.increment
        assert (a.t0_s, a.t1_s) == (inc.t0_s, inc.t1_s)
        # 100 Hz over an encoder interval of ~0.1 s. The last sample's signal instant is its stamp less
        # 5 ms, and the newest stamp is the drain's time, 11.13 ms before the tick (t1 is not after it):
        # at most 16.13 ms short of t1
        assert 8 <= a.samples <= 12 and inc.t0_s < a.first_s <= a.last_s <= inc.t1_s
        assert inc.t1_s - a.last_s <= 0.002 + 11 * 0.00083 + 0.005 + 1e-9
    # consecutive intervals tile the time: no sample counted twice or left out
    assert all(b.accel.t0_s == a.accel.t1_s for a, b in zip(fused, fused[1:]))


def test_the_accelerometer_follows_the_true_velocity_changes(lockstep):
    _, _, ticks, station = lockstep
    truth = station.rig.truth_array()  # t, x, y, theta, v, omega (the world's record, 20 Hz)
    fused = [t for t in ticks if t.accel is not None]
    dv = np.array([t.accel.dv_x_m_s for t in fused])
    dt = np.array([t.accel.t1_s - t.accel.t0_s for t in fused])
    true_dv = np.array([np.interp(t.accel.t1_s, truth[:, 0], truth[:, 4]) - np.interp(t.accel.t0_s, truth[:, 0],
                                                                                      truth[:, 4]) for t in fused])
    assert np.sum(np.abs(true_dv) > 0.01) > 20  # the rectangle's starts and stops
    # dv = slope * true dv + bias * dt: the mounting tilt leaks gravity into x as a constant
    (slope, bias), *_ = np.linalg.lstsq(np.column_stack([true_dv, dt]), dv, rcond=None)
    resid = dv - slope * true_dv - bias * dt
    assert slope == pytest.approx(1.0, abs=0.1)
    assert 0.005 < abs(bias) < 0.05  # g sin(0.002 rad) = 0.0196 m/s^2 (the rig's tilt)
    # the data sheet's noise plus the rig's vibration, ~0.06 m/s^2 per sample, over ~10 samples of 10 ms
    assert float(np.sqrt(np.mean(resid ** 2))) < 0.004


def test_the_capture_holds_the_accelerometer_and_replays_identically(lockstep):
    path, records, ticks, station = lockstep
    events = [r.payload for r in read_capture(path) if isinstance(r.payload, dict)]
    (session,) = [e for e in events if e.get("kind") == "session"]
    assert session["config"]["accel"]["enabled"] is True
    tick_events = [e for e in events if e.get("kind") == "tick"]
    assert sum("acc" in e for e in tick_events) == sum(t.accel is not None for t in ticks) > 700
    replayed: list[dict] = []
    # the replay is given the default config (accel off): the capture's session turns it on
    result = replay_capture(path, default_config(), modes=list(MODES), on_record=replayed.append)
    assert result.recomputed and result.identical_to_capture is True
    assert result.ticks_compared == result.ticks == len(ticks)
    assert result.stats["tick_inputs_differing"] == 0 and result.stats["i2c_mismatches"] == 0
    assert result.stats["i2c_unused_reads"] == 0 and replayed == records


def test_the_i2c_records_of_the_accelerometer_are_every_sample_once(lockstep):
    path, _, _, station = lockstep
    msgs = [r.payload for r in read_capture(path) if r.interface == "i2c-1"]
    accel = [m for m in msgs if isinstance(m, lt.I2cMessage) and m.address == 0x53]
    # a data read: the pointer to DATAX0 (0x32) written, then the 6 bytes read
    samples = [b for a, b in zip(accel, accel[1:]) if not a.is_read and a.data == b"\x32" and b.is_read]
    assert all(len(m.data) == 6 for m in samples)
    assert len(samples) == station.accel.stats["ok"] == station.accel_feed.received


@pytest.mark.tshark
@pytest.mark.skipif(shutil.which("tshark") is None, reason="tshark not installed (apt-get install tshark)")
def test_tshark_opens_the_capture_and_finds_the_accelerometer_reads(lockstep):
    path, _, _, station = lockstep
    out = subprocess.run(["tshark", "-r", str(path), "-Y", "i2c.addr == 0x53 && i2c.flags & 1", "-T", "fields",
                          "-e", "frame.interface_name", "-e", "data.data"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    rows = [line.split("\t") for line in out.stdout.splitlines()]
    assert {r[0] for r in rows} == {"i2c-1"} and rows[0][1] == "a7e5"  # DEVID first, address byte included
    # the reads tshark finds are the capture's: every sample's 6 bytes (a7 + 12 hex digits), and the
    # start-up's one 6-byte read-back of BW_RATE..DATA_FORMAT
    mine = [r.payload for r in read_capture(path) if r.interface == "i2c-1"]
    reads = [m.data.hex() for m in mine if isinstance(m, lt.I2cMessage) and m.address == 0x53 and m.is_read]
    assert [r[1] for r in rows] == ["a7" + d for d in reads]
    assert sum(len(r[1]) == 14 for r in rows) == station.accel_feed.received + 1


def test_the_sensor_log_has_a_row_per_accelerometer_sample(lockstep, tmp_path):
    path, _, _, station = lockstep
    out = tmp_path / "log.csv"
    export_csv(path, out, default_config())
    assert [line for line in out.read_text().splitlines() if not line.startswith("#")][0] == CSV_HEADER
    _, rows = read_sensor_csv(out)
    acc = [r for r in rows if r.accel_x_m_s2 is not None]
    assert all(r.accel_y_m_s2 is not None for r in acc)
    # from the start of the ticks on: all but the standstill calibration's samples
    assert 0.9 * station.accel_feed.received < len(acc) <= station.accel_feed.received
    assert abs(np.median([r.accel_x_m_s2 for r in acc])) < 0.1  # at rest and cruising: ~0 forward


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """A short capture without the accelerometer (the default config)."""
    path = tmp_path_factory.mktemp("plain") / "plain.pcapng"
    records: list[dict] = []
    simulate_run(RunSpec(route="idle", seed=2, modes=("ogc",), capture_path=str(path), config=default_config()),
                 on_record=records.append)
    return path, records


def test_without_the_accelerometer_nothing_changes(plain, tmp_path):
    path, records = plain
    assert "accel" not in records[-1]["health"]
    events = [r.payload for r in read_capture(path) if isinstance(r.payload, dict)]
    assert not any("acc" in e for e in events if e.get("kind") == "tick")
    out = tmp_path / "log.csv"
    export_csv(path, out, default_config())
    _, rows = read_sensor_csv(out)
    assert rows and all(r.accel_x_m_s2 is None and r.accel_y_m_s2 is None for r in rows)
    lines = [line for line in out.read_text().splitlines() if not line.startswith("#")]
    assert lines[0] == CSV_HEADER and all(line.endswith(",,") for line in lines[1:])  # the two columns empty


def test_a_capture_without_an_accel_section_replays_without_one(plain, tmp_path):
    path, records = plain
    # the session event without "accel": what a capture from before the accelerometer holds. The same
    # length keeps the blocks whole: the section's key is renamed to one the replay does not know.
    raw = bytearray(path.read_bytes())
    at = raw.index(b'"config":{"accel":{') + len(b'"config":{')
    raw[at:at + 7] = b'"xxxxx"'
    old = tmp_path / "old.pcapng"
    old.write_bytes(bytes(raw))
    (session,) = [r.payload for r in read_capture(old) if isinstance(r.payload, dict)
                  and r.payload.get("kind") == "session"]
    assert "accel" not in session["config"]
    for capture in (path, old):  # recorded off / not recorded: off, whatever the given config says
        replayed: list[dict] = []
        result = replay_capture(capture, _accel_config(), modes=["ogc"], on_record=replayed.append)
        assert result.identical_to_capture is True and replayed == records


def test_a_real_time_daemon_run_with_the_accelerometer_replays_identically(tmp_path, capsys):
    cfg = _accel_config()
    cfg = cfg.replace(gyro=dataclasses.replace(cfg.gyro, null_calibration_s=0.3))
    out, cap = tmp_path / "live.jsonl", tmp_path / "live.pcapng"
    assert run_daemon(cfg, duration_s=3.0, out=str(out), capture_path=str(cap), install_signals=False,
                      status_json=True) == 0
    live = [json.loads(line) for line in out.read_text().splitlines()]
    assert live and live[-1]["health"]["accel"] == "ok"
    # the final status carries the driver's counts: 100 Hz in whole drains, none lost
    (final,) = [json.loads(line) for line in capsys.readouterr().err.splitlines()
                if line.startswith("{") and '"final": true' in line]
    a = final["status"]["accel"]
    assert a["configured"] == 1 and a["ok"] == final["status"]["feeds"]["accel"]["received"] > 200
    assert a.get("overruns", 0) == 0 and a.get("samples_lost", 0) == 0 and a.get("bad_data", 0) == 0
    ticks = [r.payload for r in read_capture(cap) if isinstance(r.payload, dict) and r.payload.get("kind") == "tick"]
    assert sum("acc" in e for e in ticks) > 10
    replayed: list[dict] = []
    result = replay_capture(cap, default_config(), on_record=replayed.append)
    assert not result.recomputed and result.identical_to_capture is True
    assert [json.loads(json.dumps(r)) for r in replayed] == live


def test_config_check_checks_the_accelerometer_bus(tmp_path, capsys):
    from firmware_bridge import cli

    bad = tmp_path / "bad.toml"
    bad.write_text('[accel]\nenabled = true\ntransport = "i2c:/dev/i2c-1?speed=fast"\n')
    assert cli.main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[accel.transport]" in err[0] and "speed" in err[0]
    off = tmp_path / "off.toml"
    off.write_text('[accel]\nenabled = false\ntransport = "i2c:/dev/i2c-1?speed=fast"\n')  # not opened: not checked
    assert cli.main(["config", "check", str(off)]) == 0
