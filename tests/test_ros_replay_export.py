"""``replay --mcap`` and ``capture export --mcap``: a capture through the replay path into ROS 2 messages.

A simulated run writes a capture and its own MCAP; the replay of the capture
recomputes the estimates (identical on a simulated capture) and decodes the
raw samples from the recorded bytes, so its MCAP must carry the same messages
on every topic the capture can give (all but /ground_truth), at the same
stamps. Files are read with rosbags (not the writer's library).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("mcap_ros2")
rosbags_highlevel = pytest.importorskip("rosbags.highlevel")

from firmware_bridge.cli import main  # noqa: E402

pytestmark = pytest.mark.module_time(s=14)  # the longest modules start first (tests/conftest.py)


def _read(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with rosbags_highlevel.AnyReader([path]) as reader:
        for con, t_ns, raw in reader.messages():
            out.setdefault(con.topic, []).append((t_ns, bytes(raw), reader.deserialize(raw, con.msgtype)))
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay_mcap")
    cap, sim, rep, exp = d / "run.pcapng", d / "sim.mcap", d / "replay.mcap", d / "export.mcap"
    assert main(["-q", "simulate", "--route", "rectangle", "--modes", "ogc", "--seed", "2", "--capture", str(cap),
                 "--mcap", str(sim), "--out", str(d / "sim")]) == 0
    assert main(["-q", "replay", str(cap), "--mcap", str(rep), "--out", str(d / "replay.jsonl"), "--no-progress"]) == 0
    assert main(["-q", "capture", "export", str(cap), "--mcap", str(exp)]) == 0
    return {"sim": _read(sim), "replay": _read(rep), "export": _read(exp),
            "replay_jsonl": [json.loads(line) for line in (d / "replay.jsonl").read_text().splitlines()]}


def test_replayed_odom_equals_the_replays_json_lines(files):
    msgs, recs = files["replay"]["/odom"], files["replay_jsonl"]
    assert len(msgs) == len(recs) > 500
    for (_, _, m), rec in zip(msgs, recs):
        p = m.pose.pose
        assert abs(p.position.x - rec["x_m"]) <= 1e-9 and abs(p.position.y - rec["y_m"]) <= 1e-9
        assert abs(math.remainder(2 * math.atan2(p.orientation.z, p.orientation.w) - rec["theta_rad"],
                                  math.tau)) <= 1e-9


def test_the_replay_gives_the_live_runs_messages_on_every_topic_the_capture_holds(files):
    sim, rep = files["sim"], files["replay"]
    assert set(rep) == set(sim) - {"/ground_truth"}
    for topic in ("/odom", "/tf", "/calibration", "/wheels", "/compass", "/imu/gyro"):
        assert len(rep[topic]) > 500
        assert [(t, raw) for t, raw, _ in rep[topic]] == [(t, raw) for t, raw, _ in sim[topic]], topic
    assert len(rep["/diagnostics"]) == len(sim["/diagnostics"])  # their bridge counts come from the live station


def test_capture_export_writes_the_same_file_content_as_replay(files):
    exp, rep = files["export"], files["replay"]
    assert set(exp) == set(rep)
    for topic in exp:
        if topic == "/diagnostics":  # carries the replay's own sink counts
            assert len(exp[topic]) == len(rep[topic])
            continue
        assert [(t, raw) for t, raw, _ in exp[topic]] == [(t, raw) for t, raw, _ in rep[topic]], topic


def test_without_modes_replay_and_export_run_the_modes_the_capture_recorded(tmp_path, capsys):
    cap, exp = tmp_path / "two.pcapng", tmp_path / "two.mcap"
    assert main(["-q", "simulate", "--route", "rectangle", "--modes", "og,ogc", "--seed", "3",
                 "--capture", str(cap), "--out", str(tmp_path / "sim")]) == 0
    capsys.readouterr()
    assert main(["-q", "replay", str(cap), "--json", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["identical_to_capture"] is True and set(summary["final"]) == {"og", "ogc"}
    assert main(["-q", "capture", "export", str(cap), "--mcap", str(exp)]) == 0
    topics = _read(exp)
    assert len(topics["/odom/og"]) == len(topics["/odom/ogc"]) > 500
