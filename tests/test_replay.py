"""Replay: the capture of a run gives the live run's estimates; sensor-log CSV; hostile input.

* simulated live run -> capture -> replay: every record identical (dict equality),
  each mode, for the I2C ADC gyro and the CAN gyro, with replay recomputing
  everything from the bytes (a simulated capture is exact);
* real-time daemon run (``run_daemon``) -> capture -> replay: identical to its
  JSON-lines output, using the ticks' recorded consumption;
* CSV export -> replay of the CSV: identical estimates on the common ticks
  (tolerance 1e-9; the log has no tick records, so ties at a tick instant are
  resolved by rule, which here matches what the live run did);
* hostile files: clear CaptureError with the offset, or the good part replayed with a warning.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from pathlib import Path

import pytest

from firmware_bridge import cli
from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.export import CSV_HEADER_V1, export_csv, read_sensor_csv
from firmware_bridge.capture.replay import replay_capture
from firmware_bridge.capture.replay_csv import replay_sensor_log
from firmware_bridge.capture.writer import CaptureWriter
from firmware_bridge.config import default_config
from firmware_bridge.errors import CaptureError
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.daemon import run_daemon
from firmware_bridge.runtime.simulate import RunSpec, simulate_run

pytestmark = pytest.mark.module_time(s=29)  # the longest modules start first (tests/conftest.py)

MODES = ("ogc", "og", "gyro", "odometry")


def _live(tmp: Path, name: str, **gyro: object) -> tuple[Path, list[dict], object]:
    cfg = default_config()
    if gyro:
        cfg = cfg.replace(gyro=dataclasses.replace(cfg.gyro, **gyro))
    path = tmp / f"{name}.pcapng"
    records: list[dict] = []
    simulate_run(RunSpec(route="rectangle", seed=5, modes=MODES, capture_path=str(path), config=cfg),
                 on_record=records.append)
    return path, records, cfg


@pytest.fixture(scope="module")
def live_i2c(tmp_path_factory):
    return _live(tmp_path_factory.mktemp("rp"), "i2c")


@pytest.mark.parametrize("mode", MODES)
def test_replay_of_a_simulated_run_is_identical_to_it(live_i2c, mode):
    path, live, cfg = live_i2c
    replayed: list[dict] = []
    result = replay_capture(path, default_config(), modes=list(MODES), on_record=replayed.append)
    assert result.recomputed  # a simulated capture: nothing taken from the recorded tick inputs
    assert result.identical_to_capture is True and result.ticks_compared == result.ticks > 500
    assert result.stats["tick_inputs_differing"] == 0
    mine = [r for r in live if r["mode"] == mode]
    theirs = [r for r in replayed if r["mode"] == mode]
    assert len(mine) > 500
    assert theirs == mine
    assert result.stats["i2c_mismatches"] == 0 and result.stats["bad_records"] == 0


def test_a_replay_with_other_modes_says_so_and_compares_nothing(live_i2c):
    path, live, _ = live_i2c
    replayed: list[dict] = []
    result = replay_capture(path, default_config(), modes=["ogc"], on_record=replayed.append)
    # the capture's digests are of the four modes' records: one mode's cannot match them
    assert result.identical_to_capture is None and result.ticks_compared == 0 and result.ticks > 500
    assert result.other_modes
    (warning,) = [w for w in result.warnings if "recorded with modes" in w]
    assert "ogc,og,gyro,odometry" in warning and "--modes ogc,og,gyro,odometry" in warning
    assert replayed == [r for r in live if r["mode"] == "ogc"]  # its records are still the live run's


def test_a_replay_without_modes_replays_the_recorded_ones(live_i2c):
    """No --modes: the capture's own modes (its ``modes`` event), not the given config's single mode."""
    path, live, _ = live_i2c
    cfg = default_config()
    assert cfg.filter.mode == "ogc"  # one of the capture's four: alone it would compare nothing
    replayed: list[dict] = []
    result = replay_capture(path, cfg, on_record=replayed.append)
    assert not result.other_modes and result.identical_to_capture is True and result.ticks_compared > 500
    assert replayed == live


def _edited(path: Path, tmp: Path, old: bytes, new: bytes) -> Path:
    """A copy of the capture with one event's JSON text changed in place (same length: pcapng blocks stay whole)."""
    raw = path.read_bytes()
    assert raw.count(old) == 1 and len(old) == len(new)
    out = tmp / path.name
    out.write_bytes(raw.replace(old, new))
    return out


@pytest.mark.parametrize("old, new", [
    (b'{"kind":"modes"', b'{"kind":"xodes"'),  # a capture from before the bridge recorded its modes
    (b'"modes":["ogc","og","gyro"', b'"modes":["ogc","og","gyrx"'),  # a mode this build does not know
], ids=["no-modes-event", "unknown-mode"])
def test_a_capture_without_usable_recorded_modes_replays_the_config_mode(live_i2c, tmp_path, old, new):
    path, live, _ = live_i2c
    edited = _edited(path, tmp_path, old, new)
    replayed: list[dict] = []
    result = replay_capture(edited, default_config(), on_record=replayed.append)
    assert {r["mode"] for r in replayed} == {"ogc"}  # the config's mode
    assert replayed == [r for r in live if r["mode"] == "ogc"]
    # without the event nothing says the digests are of other modes: they are compared, and differ;
    # with an unreadable list the replay still knows they are not its own
    if old.startswith(b'{"kind"'):
        assert result.identical_to_capture is False and not result.other_modes
    else:
        assert result.other_modes and result.identical_to_capture is None


def test_replay_of_a_can_gyro_run_is_identical_to_it(tmp_path):
    path, live, cfg = _live(tmp_path, "can", source="can-adc", transport="emu:can")
    replayed: list[dict] = []
    replay_capture(path, default_config(), modes=list(MODES), on_record=replayed.append)
    assert replayed == live
    # the CAN gyro really mattered: update A was applied in the og mode
    assert any(r["updates"]["A"] == "applied" for r in live if r["mode"] == "og")


def test_replay_differs_when_a_byte_differs(live_i2c, tmp_path):
    """Equality above is not vacuous: flip one compass data byte and the ogc estimates change."""
    path, live, _ = live_i2c
    raw = bytearray(path.read_bytes())
    reads = []
    from firmware_bridge.capture.reader import read_capture

    for rec in read_capture(path):
        if isinstance(rec.payload, lt.I2cMessage) and rec.payload.address == 0x60 and rec.payload.is_read:
            reads.append(rec)
    target = reads[len(reads) // 2]
    pos = target.offset + 28 + 6 + 2  # EPB body at +28, I2C header 6 bytes, low byte of the bearing word
    raw[pos] ^= 0x05
    bad = tmp_path / "flipped.pcapng"
    bad.write_bytes(bytes(raw))
    replayed: list[dict] = []
    replay_capture(bad, default_config(), modes=["ogc"], on_record=replayed.append)
    mine = [r for r in live if r["mode"] == "ogc"]
    assert len(replayed) == len(mine) and replayed != mine


def test_realtime_daemon_capture_replays_to_its_jsonl(tmp_path):
    cfg = default_config()
    cfg = cfg.replace(gyro=dataclasses.replace(cfg.gyro, null_calibration_s=0.3),
                      sinks=dataclasses.replace(cfg.sinks, status_period_s=0))
    out, cap = tmp_path / "live.jsonl", tmp_path / "live.pcapng"
    assert run_daemon(cfg, duration_s=3.0, out=str(out), capture_path=str(cap), install_signals=False) == 0
    live = [json.loads(line) for line in out.read_text().splitlines()]
    replayed: list[dict] = []
    result = replay_capture(cap, cfg, on_record=replayed.append)
    assert not result.recomputed  # real clock: the recorded tick inputs are used
    assert result.identical_to_capture is True
    assert len(live) > 10 and len(replayed) == len(live)
    keys = ("t", "tick", "mode", "x_m", "y_m", "theta_rad", "cov", "calib", "calib_sigma", "updates", "valid")
    for a, b in zip(live, replayed):
        b = json.loads(json.dumps(b))  # the same JSON round trip the sink did
        assert {k: a[k] for k in keys} == {k: b[k] for k in keys}
    # its own recomputation from the bytes alone stays within micro-radians per tick, over the same samples:
    # a tick whose live gather counted another number of gyro samples than the capture holds before it (a
    # sample captured before the tick reached the feed after its gather, on a loaded machine) is counted apart
    assert result.stats["dpsi_disagreements"] == 0
    other = result.stats["dpsi_ticks_other_samples"]
    assert len(result.dpsi_diffs_rad) >= 10 and len(result.dpsi_diffs_rad) >= 4 * other
    assert result.stats["dpsi_max_diff_nrad"] < 100_000
    # and the count is the recorded gyro_n against the replayed feed's: one tick's count edited (same length,
    # so the blocks stay whole) is one tick more counted apart, one compared less, the estimates unchanged
    raw = bytearray(cap.read_bytes())
    tick = raw.index(b'"kind":"tick"', len(raw) // 2)
    while raw.rindex(b'"inc":', 0, tick) < raw.rindex(b'"gyro_n":', 0, tick) or \
            raw[raw.rindex(b'"inc":', 0, tick) + 6] != ord("["):  # a tick with an increment (keys are sorted)
        tick = raw.index(b'"kind":"tick"', tick + 1)
    at = raw.rindex(b'"gyro_n":', 0, tick) + len(b'"gyro_n":')
    while chr(raw[at + 1]).isdigit():
        at += 1
    raw[at] = ord("1") if raw[at] != ord("1") else ord("2")  # the count's last digit
    edited = tmp_path / "edited.pcapng"
    edited.write_bytes(bytes(raw))
    again = replay_capture(edited, cfg)
    assert again.identical_to_capture is True
    assert again.stats["dpsi_ticks_other_samples"] == other + 1
    assert len(again.dpsi_diffs_rad) == len(result.dpsi_diffs_rad) - 1


def _wrapped_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))


def test_csv_export_replays_to_the_capture_replay(live_i2c, tmp_path):
    path, live, _ = live_i2c
    csv_path = tmp_path / "log.csv"
    rows = export_csv(path, csv_path, default_config())
    meta, parsed = read_sensor_csv(csv_path)
    assert rows == len(parsed) > 1000
    assert meta["wheelbase_m"] == 0.357 and "compass_offset_deg" in meta
    via_csv: list[dict] = []
    replay_sensor_log(csv_path, default_config(), modes=list(MODES), on_record=via_csv.append)
    by_key = {(r["tick"], r["mode"]): r for r in via_csv}
    common = [r for r in live if (r["tick"], r["mode"]) in by_key]
    assert len(common) == len(live)
    for a in common:
        b = by_key[(a["tick"], a["mode"])]
        assert a["t"] == b["t"]
        assert abs(a["x_m"] - b["x_m"]) <= 1e-9 and abs(a["y_m"] - b["y_m"]) <= 1e-9
        assert _wrapped_diff(a["theta_rad"], b["theta_rad"]) <= 1e-9


def test_csv_wheelbase_header_overrides_the_config(tmp_path):
    text = "\n".join(["# wheelbase_m=0.5", CSV_HEADER_V1] + [f"{0.1 * k:.1f},{0.01 * k},{0.02 * k},," for k in range(1, 30)])
    p = tmp_path / "turn.csv"
    p.write_text(text + "\n")
    res = replay_sensor_log(p, default_config(), modes=["odometry"])
    # right wheel 0.01 m per step more than the left over 28 steps: dtheta = 0.28 / b
    assert res.final["odometry"]["theta_rad"] == pytest.approx(0.28 / 0.5, rel=1e-9)


@pytest.mark.parametrize("body, line, what", [
    ("t_s,left_m,right_m,gyro,compass_deg\n", 1, "header"),
    (f"{CSV_HEADER_V1}\n0.1,1,1,,\n0.1,2,2,,\n", 3, "does not increase"),
    (f"{CSV_HEADER_V1}\n0.1,nan,1,,\n", 2, "not finite"),
    (f"{CSV_HEADER_V1}\n0.1,1,1,,\n0.2,1,1\n", 3, "5 fields"),
    (f"{CSV_HEADER_V1}\n0.1,abc,1,,\n", 2, "not a number"),
    (f"# wheelbase_m\n{CSV_HEADER_V1}\n", 1, "key=value"),
    (f"{CSV_HEADER_V1}\n0.1,1,,,\n", 2, "together"),
])
def test_bad_sensor_logs_name_the_line(tmp_path, body, line, what):
    p = tmp_path / "bad.csv"
    p.write_text(body)
    with pytest.raises(CaptureError, match=rf"line {line}: .*{what}"):
        read_sensor_csv(p)


# -- hostile captures -------------------------------------------------------------------------

def test_wrong_magic_is_exit_2_with_the_offset(tmp_path, capsys):
    p = tmp_path / "x.pcapng"
    p.write_bytes(b"\xd4\xc3\xb2\xa1" + bytes(60))  # a classic pcap header, not pcapng
    assert cli.main(["-q", "replay", str(p), "--no-progress"]) == 2
    assert "at offset 0" in capsys.readouterr().err


def test_truncated_capture_replays_its_good_part(live_i2c, tmp_path):
    path, live, _ = live_i2c
    data = path.read_bytes()
    cut = tmp_path / "cut.pcapng"
    cut.write_bytes(data[: len(data) // 2 + 3])  # mid-block
    replayed: list[dict] = []
    result = replay_capture(cut, default_config(), modes=list(MODES), on_record=replayed.append)
    assert any("truncated" in w for w in result.warnings)
    assert 0 < len(replayed) < len(live)
    assert replayed == live[: len(replayed)]


def test_absurd_block_length_stops_with_a_warning_naming_the_offset(live_i2c, tmp_path):
    path, live, _ = live_i2c
    from firmware_bridge.capture.reader import read_capture

    recs = list(read_capture(path))
    victim = recs[len(recs) // 3]
    raw = bytearray(path.read_bytes())
    struct.pack_into("<I", raw, victim.offset + 4, 0x7FFFFFF0)
    p = tmp_path / "absurd.pcapng"
    p.write_bytes(bytes(raw))
    replayed: list[dict] = []
    result = replay_capture(p, default_config(), modes=["ogc"], on_record=replayed.append)
    assert any(f"offset {victim.offset}" in w for w in result.warnings)
    assert 0 < len(replayed) < len([r for r in live if r["mode"] == "ogc"])


def test_unknown_link_type_is_skipped_with_a_warning(live_i2c, tmp_path):
    path, _, _ = live_i2c
    raw = bytearray(path.read_bytes())
    # the IDBs follow the SHB; find the I2C one (link type 209) and make it 147 (USER0)
    shb_len = struct.unpack_from("<I", raw, 4)[0]
    pos = shb_len
    changed = False
    while not changed:
        btype, blen = struct.unpack_from("<II", raw, pos)
        if btype == 1 and struct.unpack_from("<H", raw, pos + 8)[0] == 209:
            struct.pack_into("<H", raw, pos + 8, 147)
            changed = True
        pos += blen
    p = tmp_path / "user0.pcapng"
    p.write_bytes(bytes(raw))
    result = replay_capture(p, default_config(), modes=["ogc"])
    assert any("147" in w for w in result.warnings)
    assert result.ticks > 100
    # without compass and gyro reads, the ticks still ran: the filter saw them stale
    assert result.final["ogc"]["health"]["compass"] != "ok"


def test_hostile_events_are_counted_not_raised(tmp_path):
    clock = SimClock()
    p = tmp_path / "evil.pcapng"
    w = CaptureWriter(p, clock=clock, threaded=False)
    ev = w.add_interface("events", lt.LINKTYPE_WIRESHARK_UPPER_PDU)
    w.write_event(ev, {"kind": "session", "clock_ns": 0, "simulated": True,
                       "config": {"robot": {"ticks_per_mm": "lots"}}})
    w.close()
    with pytest.raises(CaptureError, match="robot.ticks_per_mm"):
        replay_capture(p, default_config())
    p2 = tmp_path / "evil2.pcapng"
    w = CaptureWriter(p2, clock=clock, threaded=False)
    ev = w.add_interface("events", lt.LINKTYPE_WIRESHARK_UPPER_PDU)
    w.write_event(ev, {"kind": "session", "clock_ns": 0, "simulated": True})
    for bad in ({"kind": "tick", "now": "soon", "i": 0}, {"kind": "tick", "now": 1.0, "i": "x"},
                {"kind": "tick", "now": 1.0, "i": 1, "enc": [1]}, {"kind": "startup", "gyro_null_v": [1, 2]},
                {"kind": "tick", "now": 2.0, "i": 2, "gyro_n": {"a": 1}}):
        w.write_event(ev, bad)
    w.write(ev, None, b"\x00\x0c\x00\x04json\x00\x00\x00\x00{not json")
    w.close()
    result = replay_capture(p2, default_config())
    assert result.stats["bad_records"] >= 3
    assert result.stats["undecodable_records"] == 1
