"""The command line: config check / example exit codes and messages; the CAN pose sink on a virtual bus."""

from __future__ import annotations

import struct
import tomllib
import uuid

import can

from firmware_bridge.cli import main
from firmware_bridge.config import parse_config
from firmware_bridge.runtime.sinks import CanPoseSink


def test_config_check_ok_and_bad(tmp_path, capsys):
    good = tmp_path / "good.toml"
    good.write_text('[robot]\ntransport = "serial:///dev/ttyS0?baud=9600"\n[scheduler]\nrate_hz = 50\n')
    assert main(["config", "check", str(good)]) == 0
    assert "ok" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[sinks]\nudp_port = 9\n")
    assert main(["config", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "sinks.udp_port" in err and str(bad) in err and "unknown key" in err


def test_config_example_is_a_valid_complete_config(capsys):
    assert main(["config", "example"]) == 0
    text = capsys.readouterr().out
    cfg = parse_config(tomllib.loads(text), "<stdout>")
    assert cfg.robot.transport == "emu:pioneer" and cfg.filter.mode == "ogc"


def test_bad_capture_file_is_exit_2_naming_the_offset(tmp_path, capsys):
    f = tmp_path / "x.pcapng"
    f.write_bytes(b"\x00" * 64)
    assert main(["-q", "capture", "inspect", str(f)]) == 2
    assert "offset" in capsys.readouterr().err


def test_can_pose_sink_sends_the_dbc_layout():
    channel = f"pose-{uuid.uuid4().hex[:8]}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    sink = CanPoseSink(tx)
    try:
        sink.write({"x_m": 1.234, "y_m": -0.5, "theta_rad": -1.5, "valid": True})
        xy = rx.recv(2.0)
        th = rx.recv(2.0)
    finally:
        sink.close()  # shuts the tx bus down
        rx.shutdown()
    # bridge.dbc: POSE_XY 0x300 = X int24 mm, Y int24 mm, Sequence u8 (little-endian);
    # POSE_THETA_STATUS 0x301 = Theta int16 in 1e-4 rad, Sequence u8, Valid bit 24
    assert xy.arbitration_id == 0x300 and th.arbitration_id == 0x301
    x_mm = int.from_bytes(xy.data[0:3], "little", signed=True)
    y_mm = int.from_bytes(xy.data[3:6], "little", signed=True)
    assert (x_mm, y_mm, xy.data[6]) == (1234, -500, 0)
    theta, seq = struct.unpack_from("<hB", bytes(th.data), 0)
    assert theta == -15000 and seq == 0 and th.data[3] & 1 == 1
    assert sink.written == 1 and sink.errors == 0
