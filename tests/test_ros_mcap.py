"""The MCAP of a simulated run, read back by a reader that shares nothing with the writer.

rosbags (its own MCAP container reader, its own ``.msg`` parser and CDR
deserializer) opens the file and decodes every message of every topic against
the definitions embedded in it; the standard types are decoded a second time
against rosbags' own copy of the ROS 2 Humble definitions, which must give the
same values (the embedded text is wire-compatible with the real types). The
poses are compared with the JSON lines the same run wrote, the raw samples
with what test listeners on the same station saw.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap_ros2")
rosbags_highlevel = pytest.importorskip("rosbags.highlevel")

from rosbags.typesys import Stores, get_typestore  # noqa: E402

from firmware_bridge.config import default_config  # noqa: E402
from firmware_bridge.devices.samples import EncoderSample  # noqa: E402
from firmware_bridge.estimation.noise import NoiseConfig  # noqa: E402
from firmware_bridge.ros.attach import attach_ros_outputs, build_ros_sinks  # noqa: E402
from firmware_bridge.runtime.simulate import RunSpec, simulate_run  # noqa: E402
from firmware_bridge.runtime.simulate_cli import _emulated  # noqa: E402
from firmware_bridge.runtime.sinks import JsonLinesSink, SinkSet  # noqa: E402

MODES = ("og", "ogc")
HUMBLE = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap")
    cfg = _emulated(default_config(), None)
    mcap_path, jsonl_path = out / "run.mcap", out / "run.jsonl"
    ros = build_ros_sinks(cfg, modes=MODES, mcap=str(mcap_path), foxglove="", ground_truth=True)
    sinks = SinkSet([JsonLinesSink(str(jsonl_path)), *ros], threaded=False)
    seen: dict[str, list] = defaultdict(list)
    box = {}

    def on_station(station):
        attach_ros_outputs(station, sinks, source="simulate")
        box["station"] = station
        station.robot.add_listener(lambda s: seen["encoder"].append(s) if isinstance(s, EncoderSample) else None)
        station.gyro_source.add_listener(seen["gyro"].append)
        station.compass_feed.add_listener(seen["compass"].append)

    try:
        result = simulate_run(RunSpec(route="rectangle", seed=3, modes=MODES, config=cfg), on_record=sinks.emit,
                              on_station=on_station)
    finally:
        sinks.close()
    records = [json.loads(line) for line in jsonl_path.read_text().splitlines()]
    messages: dict[str, list] = defaultdict(list)
    humble: dict[str, list] = defaultdict(list)
    with rosbags_highlevel.AnyReader([Path(mcap_path)]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for con, t_ns, raw in reader.messages():
            messages[con.topic].append((t_ns, reader.deserialize(raw, con.msgtype)))
            if con.msgtype in HUMBLE.types:
                humble[con.topic].append(HUMBLE.deserialize_cdr(raw, con.msgtype))
    return {"records": records, "messages": messages, "humble": humble, "types": types, "seen": seen,
            "result": result, "path": mcap_path, "station": box["station"], "cfg": cfg}


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def test_every_topic_has_its_standard_type_and_messages(run):
    assert run["types"] == {
        "/odom": "nav_msgs/msg/Odometry", "/tf": "tf2_msgs/msg/TFMessage", "/imu/gyro": "sensor_msgs/msg/Imu",
        "/compass": "sensor_msgs/msg/Imu", "/wheels": "sensor_msgs/msg/JointState",
        "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray", "/calibration": "firmware_bridge_msgs/msg/Calibration",
        "/odom/og": "nav_msgs/msg/Odometry", "/odom/ogc": "nav_msgs/msg/Odometry",
        "/ground_truth": "nav_msgs/msg/Odometry"}
    for topic in run["types"]:
        assert run["messages"][topic], topic


def _tree(msg):
    """A decoded message as plain nested values (field names from the message's own type)."""
    if hasattr(msg, "__dataclass_fields__"):
        return {name: _tree(getattr(msg, name)) for name in msg.__dataclass_fields__ if name != "__msgtype__"}
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list):
        return [_tree(v) for v in msg]
    return msg


def test_the_standard_types_decode_the_same_against_the_published_definitions(run):
    assert set(run["humble"]) == set(run["types"]) - {"/calibration"}
    for topic, real in run["humble"].items():
        ours = run["messages"][topic]
        assert len(ours) == len(real)
        for (_, a), b in zip(ours, real):
            assert _tree(a) == _tree(b), topic


def test_stamps_strictly_increase_on_every_topic_and_equal_the_log_time(run):
    for topic, msgs in run["messages"].items():
        stamps = []
        for log_ns, msg in msgs:
            header = msg.transforms[0].header if topic == "/tf" else msg.header
            stamps.append(_ns(header.stamp))
            assert log_ns == stamps[-1], topic
        assert all(b > a for a, b in zip(stamps, stamps[1:])), topic


def test_odom_is_the_configured_mode_and_each_mode_has_its_own_topic_equal_to_the_json_lines(run):
    by_mode = defaultdict(list)
    for rec in run["records"]:
        by_mode[rec["mode"]].append(rec)
    # [filter] mode = ogc (the built-in config) is among the modes: /odom carries it
    for topic, mode in (("/odom", "ogc"), ("/odom/og", "og"), ("/odom/ogc", "ogc")):
        msgs, recs = run["messages"][topic], by_mode[mode]
        assert len(msgs) == len(recs) > 500  # one per tick
        last_ns = -1
        for (_, m), rec in zip(msgs, recs):
            assert m.header.frame_id == "odom" and m.child_frame_id == "base_link"
            p = m.pose.pose
            assert abs(p.position.x - rec["x_m"]) <= 1e-9 and abs(p.position.y - rec["y_m"]) <= 1e-9
            assert p.position.z == 0.0
            assert abs(math.remainder(_yaw(p.orientation) - rec["theta_rad"], math.tau)) <= 1e-9
            assert math.isclose(math.hypot(p.orientation.z, p.orientation.w), 1.0, abs_tol=1e-12)
            # the stamp is the record's t, or (a held tick's instant met by the next packet) 1 ns after the last
            t_ns, want = _ns(m.header.stamp), round(rec["t"] * 1e9)
            assert t_ns == want or (want <= last_ns and t_ns == last_ns + 1)
            last_ns = t_ns


def test_pose_covariance_is_symmetric_with_the_filter_block_and_large_unobserved_entries(run):
    recs = [r for r in run["records"] if r["mode"] == "ogc"]
    for (_, m), rec in zip(run["messages"]["/odom"], recs):
        c = np.asarray(m.pose.covariance).reshape(6, 6)
        assert np.array_equal(c, c.T)
        block = c[np.ix_([0, 1, 5], [0, 1, 5])]
        assert np.allclose(block, np.asarray(rec["cov"]), rtol=0, atol=1e-15)
        for k in (2, 3, 4):  # z, roll, pitch: not observed, so large, never zero
            assert c[k, k] >= 1e3
            assert not np.any(np.delete(c[k], k))
        t = np.asarray(m.twist.covariance).reshape(6, 6)
        assert np.array_equal(t, t.T) and np.all(np.diag(t) >= 1e3)


def test_twist_is_the_fused_increment_over_its_interval(run):
    msgs = run["messages"]["/odom"]
    # mid-route, driving straight at 0.2 m/s (the mission's speed): the forward speed agrees
    speeds = [m.twist.twist.linear.x for _, m in msgs]
    assert 0.15 < float(np.percentile(speeds, 75)) < 0.25
    poses = [(_ns(m.header.stamp) / 1e9, m.pose.pose.position.x, m.pose.pose.position.y) for _, m in msgs]
    for i in range(100, len(msgs) - 1, 37):
        (t0, x0, y0), (t1, x1, y1) = poses[i], poses[i + 1]
        v = msgs[i + 1][1].twist.twist.linear
        if (x1, y1) != (x0, y0) and t1 > t0:
            assert math.hypot(v.x, v.y) == pytest.approx(math.hypot(x1 - x0, y1 - y0) / (t1 - t0), rel=1e-6)


def test_tf_carries_odom_to_base_link_at_the_odom_pose(run):
    for (_, tf), (_, odom) in zip(run["messages"]["/tf"], run["messages"]["/odom"]):
        (tr,) = tf.transforms
        assert (tr.header.frame_id, tr.child_frame_id) == ("odom", "base_link")
        assert tr.header.stamp == odom.header.stamp
        assert (tr.transform.translation.x, tr.transform.translation.y) == \
            (odom.pose.pose.position.x, odom.pose.pose.position.y)
        assert _yaw(tr.transform.rotation) == _yaw(odom.pose.pose.orientation)


def test_calibration_carries_the_five_parameters_and_their_sigmas(run):
    recs = [r for r in run["records"] if r["mode"] == "ogc"]
    msgs = run["messages"]["/calibration"]
    assert len(msgs) == len(recs)
    for (_, m), rec in zip(msgs, recs):
        assert m.mode == "ogc"
        for name in ("eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s"):
            assert getattr(m, name) == rec["calib"][name]
            assert getattr(m, f"{name}_sigma") == rec["calib_sigma"][name]


def test_gyro_samples_are_imu_angular_velocity_z_with_orientation_marked_absent(run):
    seen = [s for s in run["seen"]["gyro"] if not s.saturated]
    msgs = run["messages"]["/imu/gyro"]
    assert len(msgs) == len(seen) > 5000
    # the filter's angle random walk (its config, noise.py) as a density over the gyro's sample rate
    cfg = run["cfg"]
    noise = NoiseConfig(**cfg.filter.noise) if cfg.filter.noise else NoiseConfig()
    assert cfg.gyro.rate_hz == 100.0
    var = noise.gyro_arw_rad_per_rtsec ** 2 * cfg.gyro.rate_hz
    for (_, m), s in zip(msgs, seen):
        assert m.angular_velocity.z == s.rate_rad_s and m.angular_velocity.x == m.angular_velocity.y == 0.0
        assert _ns(m.header.stamp) == round(s.t_s * 1e9) and m.header.frame_id == "base_link"
        assert m.orientation_covariance[0] == -1.0 and m.linear_acceleration_covariance[0] == -1.0
        assert m.angular_velocity_covariance[8] == pytest.approx(var, rel=1e-12)
        assert min(m.angular_velocity_covariance[0], m.angular_velocity_covariance[4]) >= 1e3


def test_compass_readings_are_imu_orientation_with_the_heading_and_its_variance(run):
    seen = run["seen"]["compass"]
    msgs = run["messages"]["/compass"]
    assert len(msgs) == len(seen) > 500
    for (_, m), s in zip(msgs, seen):
        assert abs(math.remainder(_yaw(m.orientation) - s.heading_rad, math.tau)) <= 1e-12
        assert m.orientation_covariance[8] == pytest.approx(math.radians(3.5) ** 2, rel=1e-12)
        assert m.angular_velocity_covariance[0] == -1.0 and m.linear_acceleration_covariance[0] == -1.0


def test_wheels_are_joint_positions_in_metres_per_encoder_packet(run):
    seen = run["seen"]["encoder"]
    msgs = run["messages"]["/wheels"]
    assert len(msgs) == len(seen) > 500
    for (_, m), s in zip(msgs, seen):
        assert list(m.name) == ["left_wheel_joint", "right_wheel_joint"]
        assert list(m.position) == [s.left_m, s.right_m]
    # a lap of the 2.5 m x 2.0 m rectangle: the wheels' mean (the centre's path) rolled about 9 m
    assert float(np.mean(msgs[-1][1].position)) == pytest.approx(9.0, abs=0.3)


def test_diagnostics_come_per_status_period_with_device_health_and_filter_state(run):
    msgs = run["messages"]["/diagnostics"]
    recs = [r for r in run["records"] if r["mode"] == "ogc"]
    span_s = recs[-1]["t"] - recs[0]["t"]
    assert len(msgs) == pytest.approx(span_s / 5.0, abs=1.5)  # status_period_s = 5 in the built-in config
    names = {s.name for s in msgs[-1][1].status}
    assert {"firmware_bridge: robot", "firmware_bridge: gyro", "firmware_bridge: compass",
            "firmware_bridge: encoders", "firmware_bridge: filter og", "firmware_bridge: filter ogc",
            "firmware_bridge: bridge"} <= names
    robot = next(s for s in msgs[-1][1].status if s.name == "firmware_bridge: robot")
    assert robot.level == 0 and robot.message == "ok"


def test_ground_truth_follows_the_emulated_world(run):
    truth = run["station"].rig.world.truth.as_array()
    msgs = run["messages"]["/ground_truth"]
    assert len(msgs) > 500
    for _, m in msgs[::25]:
        t = _ns(m.header.stamp) / 1e9
        p = m.pose.pose.position
        assert p.x == pytest.approx(np.interp(t, truth[:, 0], truth[:, 1]), abs=2e-3)
        assert p.y == pytest.approx(np.interp(t, truth[:, 0], truth[:, 2]), abs=2e-3)


def test_the_file_is_a_rosbag2_style_mcap_with_the_session_metadata(run):
    from mcap.reader import make_reader

    with open(run["path"], "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["clock"]["source"] == "simulated"
    session = meta["session"]
    assert json.loads(session["robot"])["config"]["wheelbase_m"] == 0.357
    assert json.loads(session["config"])["filter"]["mode"] == "ogc"
    startup = json.loads(session["startup_calibration"])
    assert startup["gyro_null"]["accepted"] is True
    assert startup["compass_heading_offset_deg"] == run["station"].compass.heading_offset_deg
    assert {"python", "mcap", "mcap-ros2-support"} <= json.loads(session["versions"]).keys()
