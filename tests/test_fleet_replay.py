"""Fleet replay: three captures of two robots to one Parquet table, read back with pyarrow.

Each row is checked against what that capture's own ``replay --json`` and ``replay --out``
say (final pose, counts, the last record's covariance and calibration, counts over its
records), against the capture's recorded tick events (distance driven) and against the
robots the emulators were told to be (name, serial, model).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_bridge.capture.reader import read_capture
from firmware_bridge.cli import main
from firmware_bridge.config import default_config
from firmware_bridge.runtime.simulate import RunSpec, simulate_run

pq = pytest.importorskip("pyarrow.parquet")
pytestmark = [pytest.mark.slow, pytest.mark.module_time(s=20)]

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = {"alpha-1": ("Alpha", "FB-A-0001", "p2dx", 1), "alpha-2": ("Alpha", "FB-A-0001", "p2dx", 2),
          "bravo-1": ("Bravo", "FB-B-0002", "p3dx", 3)}


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "firmware_bridge", "-q", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fleet")
    base = default_config()
    for stem, (name, serial, model, seed) in ROBOTS.items():
        cfg = base.replace(emulation=dataclasses.replace(base.emulation, robot_name=name, robot_serial=serial,
                                                         robot_model=model))
        simulate_run(RunSpec(route="rectangle", seed=seed, modes=("ogc",), capture_path=str(d / f"{stem}.pcapng"),
                             config=cfg))
    return d


def _records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _distance_from_tick_events(path: Path) -> float:
    total = 0.0
    for rec in read_capture(path):
        ev = rec.payload
        if isinstance(ev, dict) and ev.get("kind") == "tick" and ev.get("inc") and ev["inc"][1] > ev["inc"][0]:
            total += abs(ev["inc"][2] + ev["inc"][3]) / 2.0
    return total


def _session_t_ns(path: Path) -> int:
    return next(rec.t_ns for rec in read_capture(path) if isinstance(rec.payload, dict)
                and rec.payload.get("kind") == "session")


def test_three_captures_of_two_robots_give_one_row_each_equal_to_their_own_replays(captures, tmp_path, capsys):
    paths = [captures / f"{stem}.pcapng" for stem in ROBOTS]
    proc = _cli(["replay", *map(str, paths), "--summary", str(tmp_path / "fleet.parquet"), "--out",
                 str(tmp_path / "jsonl"), "--workers", "2", "--json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "captures: 3/3 (100%)" in proc.stderr  # the progress reporter
    table = pq.read_table(tmp_path / "fleet.parquet")
    rows = {Path(r["file"]).stem: r for r in table.to_pylist()}
    assert table.num_rows == 3 and set(rows) == set(ROBOTS)
    assert str(table.schema.field("start_time").type) == "timestamp[ns, tz=UTC]"
    fleet_json = {Path(s["file"]).stem: s for s in json.loads(proc.stdout)["captures"]}
    for stem, (name, serial, model, _) in ROBOTS.items():
        row, path = rows[stem], captures / f"{stem}.pcapng"
        assert main(["-q", "replay", str(path), "--json", "--no-progress", "--out",
                     str(tmp_path / f"own-{stem}.jsonl")]) == 0  # its own replay, here
        summary = json.loads(capsys.readouterr().out)
        recs = _records(tmp_path / f"own-{stem}.jsonl")
        # the fleet's JSON lines are the capture's own, byte for byte
        assert (tmp_path / "jsonl" / f"{stem}.jsonl").read_bytes() == (tmp_path / f"own-{stem}.jsonl").read_bytes()
        assert (row["robot_name"], row["robot_serial"], row["robot_model"]) == (name, serial, model)
        assert row["start_time"].timestamp() * 1e9 == pytest.approx(_session_t_ns(path), abs=1e3)
        assert row["mode"] == "ogc"
        for key in ("ticks", "records", "duration_s", "identical_to_capture"):
            assert row[key] == summary[key], key
        assert summary["identical_to_capture"] is True
        final = summary["final"]["ogc"]
        assert (row["x_m"], row["y_m"], row["theta_rad"], row["valid"]) == (
            final["x_m"], final["y_m"], final["theta_rad"], final["valid"])
        cov = recs[-1]["cov"]
        assert [row[k] for k in ("cov_xx", "cov_xy", "cov_xtheta", "cov_yy", "cov_ytheta", "cov_thetatheta")] == \
            [cov[0][0], cov[0][1], cov[0][2], cov[1][1], cov[1][2], cov[2][2]]
        for name_ in ("eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s"):
            assert row[name_] == recs[-1]["calib"][name_] and row[f"{name_}_sigma"] == recs[-1]["calib_sigma"][name_]
        applied_a = sum(r["updates"]["A"] == "applied" for r in recs)
        rejected_a = sum(r["updates"]["A"] == "rejected" for r in recs)
        applied_b = sum(r["updates"]["B"] == "applied" for r in recs)
        assert (row["update_a_applied"], row["update_a_rejected"], row["update_b_applied"]) == (
            applied_a, rejected_a, applied_b)
        assert row["update_a_acceptance"] == pytest.approx(applied_a / (applied_a + rejected_a), rel=1e-12)
        nis_a = [r["nis"]["A"] for r in recs if r["nis"]["A"] is not None]
        assert row["nis_a_mean"] == pytest.approx(sum(nis_a) / len(nis_a), rel=1e-12)
        for device in ("robot", "encoders", "gyro", "compass"):
            assert row[f"{device}_ok_fraction"] == pytest.approx(
                sum(r["health"][device] == "ok" for r in recs) / len(recs), rel=1e-12)
        # no accelerometer on these robots, no update C in ogc: null, not a zero that reads as "never ok"
        assert row["accel_ok_fraction"] is None
        assert all(row[f"{c}"] is None for c in ("update_c_applied", "update_c_rejected", "update_c_acceptance",
                                                  "update_c_lat_applied", "nis_c_mean", "nis_c_lat_mean"))
        assert row["compass_failures"] == 0 and row["decode_drops"] == sum(
            v for k, v in summary["stats"].items() if k.startswith("p2os_"))
        assert row["distance_m"] == pytest.approx(_distance_from_tick_events(path), rel=1e-12)
        assert row["distance_m"] > 8.0  # a 2.5 m x 2.0 m rectangle is 9 m
        assert fleet_json[stem]["final"] == summary["final"]
    # two robots, told apart by what they reported
    assert {(r["robot_name"], r["robot_serial"]) for r in rows.values()} == {("Alpha", "FB-A-0001"),
                                                                            ("Bravo", "FB-B-0002")}


def test_a_folder_with_a_corrupt_capture_still_writes_the_others_and_names_it(captures, tmp_path):
    folder = tmp_path / "day"
    folder.mkdir()
    for stem in ("alpha-1", "bravo-1"):
        os.symlink(captures / f"{stem}.pcapng", folder / f"{stem}.pcapng")
    (folder / "broken.pcapng").write_bytes(b"\x0a\x0d\x0d\x0a" + b"\xff" * 60)  # an SHB header, then garbage
    proc = _cli(["replay", str(folder), "--summary", str(tmp_path / "f.parquet"), "--workers", "2"], tmp_path)
    assert proc.returncode == 1
    failed = [ln for ln in proc.stderr.splitlines() if "broken.pcapng" in ln]
    # bad input: named once and not decoded again (a retry is for a worker that died or a passing fault)
    assert len(failed) == 1 and "bad input, not retried: " in failed[0] and "firmware-bridge: replay:" in failed[0]
    rows = pq.read_table(tmp_path / "f.parquet").to_pylist()
    assert sorted(Path(r["file"]).stem for r in rows) == ["alpha-1", "bravo-1"]


def test_captures_that_are_all_bad_input_are_named_each_and_exit_2(tmp_path):
    """Nothing replayed and every capture malformed: the command's input was wrong (exit 2, as `replay` of one
    bad file), each capture one line, no summary table; a folder with good captures beside a bad one is exit 1
    (above)."""
    (tmp_path / "a.pcapng").write_bytes(b"\x0a\x0d\x0d\x0a" + b"\xff" * 60)  # an SHB's type, then garbage
    (tmp_path / "b.pcapng").write_bytes(b"\x00" * 64)  # not a pcapng at all
    proc = _cli(["replay", "a.pcapng", "b.pcapng", "--workers", "2", "--no-progress", "--summary", "s.parquet"],
                tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert not (tmp_path / "s.parquet").exists()  # nothing written (an older table would not be overwritten)
    lines = proc.stderr.splitlines()
    assert len(lines) == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("firmware-bridge: replay: capture a.pcapng: bad input, not retried: ")
    assert lines[1].startswith("firmware-bridge: replay: capture b.pcapng: bad input, not retried: ")
    assert "not a pcapng file" in lines[1]


def test_update_c_columns_count_the_records_of_the_accelerometer_modes(tmp_path):
    """One capture with the accelerometer, modes og and ogca: ogca's row counts its updates C (along and across
    the track) as its JSON lines do; og's row, on the same robot, has none (null) but the accelerometer's health."""
    cap = tmp_path / "ogca.pcapng"
    simulate_run(RunSpec(route="rectangle", seed=5, modes=("og", "ogca"), capture_path=str(cap)))
    proc = _cli(["replay", str(cap), "--summary", str(tmp_path / "f.parquet"), "--out", str(tmp_path / "jsonl"),
                 "--modes", "og,ogca", "--workers", "1"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = {r["mode"]: r for r in pq.read_table(tmp_path / "f.parquet").to_pylist()}
    recs = _records(tmp_path / "jsonl" / "ogca.jsonl")
    assert set(rows) == {"og", "ogca"}
    for mode, row in rows.items():
        mine = [r for r in recs if r["mode"] == mode]
        assert row["accel_ok_fraction"] == pytest.approx(
            sum(r["health"]["accel"] == "ok" for r in mine) / len(mine), rel=1e-12)
        assert row["accel_ok_fraction"] > 0.9
    og = rows["og"]
    assert og["update_c_applied"] is None and og["update_c_lat_rejected"] is None and og["nis_c_mean"] is None
    row, mine = rows["ogca"], [r for r in recs if r["mode"] == "ogca"]
    for key, col in (("C", "c"), ("C_lat", "c_lat")):
        applied = sum(r["updates"][key] == "applied" for r in mine)
        rejected = sum(r["updates"][key] == "rejected" for r in mine)
        assert (row[f"update_{col}_applied"], row[f"update_{col}_rejected"]) == (applied, rejected)
        assert applied > 500  # a lap of 10 Hz ticks, nearly all applied on today's floor
        assert row[f"update_{col}_acceptance"] == pytest.approx(applied / (applied + rejected), rel=1e-12)
        nis = [r["nis"][key] for r in mine if r["nis"][key] is not None]
        assert row[f"nis_{col}_mean"] == pytest.approx(sum(nis) / len(nis), rel=1e-12)
