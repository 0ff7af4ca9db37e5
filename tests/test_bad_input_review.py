"""The tenth stop's bad-input review (a fuzz of replay, sensor logs, calibration files, configs and
transport URLs): each input that leaked a Python exception (KeyError, TypeError, OverflowError,
ValueError, RecursionError) or hung, now a project error naming the file, the line or the key."""

from __future__ import annotations

import json

import pytest

from firmware_bridge.capture import linktypes as lt
from firmware_bridge.capture.export import read_sensor_csv
from firmware_bridge.capture.session import EVENTS_INTERFACE, recorded_modes
from firmware_bridge.capture.writer import CaptureWriter
from firmware_bridge.cli import main
from firmware_bridge.config import check_transports, load_config
from firmware_bridge.errors import CaptureError, ConfigError
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.runtime.clock import SimClock

HEADER = "t_s,left_m,right_m,gyro_rad_s,compass_deg"


def _events_capture(path, *events):
    w = CaptureWriter(path, clock=SimClock(), threaded=False)
    iface = w.add_interface(EVENTS_INTERFACE, lt.LINKTYPE_WIRESHARK_UPPER_PDU)
    for i, event in enumerate(events):
        w.write_event(iface, event, t_ns=1_000 + i)
    w.close()
    return path


# -- captures whose events are damaged --------------------------------------------------------------------------

@pytest.mark.parametrize("session", [
    {"kind": "session"},                                   # no clock_ns: KeyError
    {"kind": "session", "clock_ns": "x"},                  # ValueError
    {"kind": "session", "clock_ns": None},                 # TypeError
    {"kind": "session", "clock_ns": 1e300},                # OverflowError (a float, and past int64)
    {"kind": "session", "clock_ns": 2**70},
    {"kind": "session", "clock_ns": True},
    {"kind": "session", "clock_ns": 0, "simulated": "yes"},
    {"kind": "session", "clock_ns": 0, "simulated": True, "config": [1, 2]},
])
@pytest.mark.parametrize("command", [["replay", "{f}"], ["capture", "export", "{f}", "--csv", "{d}/o.csv"]])
def test_a_damaged_session_event_is_bad_input(tmp_path, session, command, capsys):
    f = _events_capture(tmp_path / "s.pcapng", session)
    code = main([a.format(f=f, d=tmp_path) for a in command])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err[-1].startswith("firmware-bridge: bad input file:") and "session event" in err[-1], err
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("modes", [[[1]], [{"a": 1}], ["og", ["og"]], "og", [], ["og", "og"], ["nope"]])
def test_an_unusable_modes_event_is_no_modes_not_a_crash(tmp_path, modes):
    f = _events_capture(tmp_path / "m.pcapng", {"kind": "session", "clock_ns": 0, "simulated": True},
                        {"kind": "modes", "modes": modes})
    assert recorded_modes(f) is None


def test_a_usable_modes_event_is_read(tmp_path):
    f = _events_capture(tmp_path / "m.pcapng", {"kind": "session", "clock_ns": 0, "simulated": True},
                        {"kind": "modes", "modes": ["og", "ogcd"]})
    assert recorded_modes(f) == ["og", "ogcd"]


# -- sensor logs -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, words", [
    (f"{HEADER}\n0.1,0,0,0,10\n1700000000.0,0,0,0,10\n", "more than 3600 s between two rows"),  # hung: 13 days of ticks
    (f"# tick_t0_s=1e300\n{HEADER}\n0.1,0,0,0,10\n", "tick_t0_s=1e300 outside"),
    (f"# rate_hz=5e-324\n{HEADER}\n0.1,0,0,0,10\n", "rate_hz=5e-324 outside"),
    (f"{HEADER}\n0.1,1e306,1e306,0,10\n", "left_m '1e306' is beyond what the sensor reads"),
    (f"# gyro_bias_sigma_rad_s=1e200\n{HEADER}\n0.1,0,0,0,10\n", "gyro_bias_sigma_rad_s=1e200 outside"),
    (f"{HEADER}\n0.1,0,0,1e300,10\n", "gyro_rad_s '1e300' is beyond"),
    (f"{HEADER},accel_x_m_s2,accel_y_m_s2\n0.1,0,0,0,10,1e300,1e300\n", "accel_x_m_s2 '1e300' is beyond"),
    (f"{HEADER}\n1e11,0,0,0,10\n", "t_s '1e11' is beyond"),
    (f"# wheelbase_m=7\n{HEADER}\n0.1,0,0,0,10\n", "wheelbase_m=7 outside 0.05..2"),
])
def test_a_sensor_log_past_what_a_sensor_reads_is_refused_naming_the_line(tmp_path, text, words):
    f = tmp_path / "log.csv"
    f.write_text(text)
    with pytest.raises(CaptureError) as exc:
        read_sensor_csv(f)
    assert words in str(exc.value) and "line " in str(exc.value)


def test_a_tiny_bias_sigma_replays(tmp_path, capsys):
    # 1e-200 squared is 0, which the filter refuses as a variance: the replay floors it instead of failing
    f = tmp_path / "log.csv"
    f.write_text(f"# gyro_bias_sigma_rad_s=1e-200\n# wheelbase_m=0.357\n{HEADER}\n0.1,0,0,0,10\n0.2,0,0,0,10\n")
    assert main(["replay", str(f), "--modes", "og"]) == 0
    assert "2 records from 2 ticks" in capsys.readouterr().err


# -- calibration files -------------------------------------------------------------------------------------------

def _calibration_text(**override):
    data = Calibration(*([0.001, 1e-6] * 5)).to_dict()
    data.update(override)
    return json.dumps(data)


@pytest.mark.parametrize("text, words", [
    (_calibration_text(eps_r=10 ** 400), "[eps_r] is too large"),
    ('{"eps_r": ' + "1" * 5000 + "}", "not a calibration file"),
    ("[" * 100_000 + "]" * 100_000, "not a calibration file"),
])
def test_a_hostile_calibration_file_is_a_config_error(tmp_path, text, words):
    f = tmp_path / "cal.json"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        Calibration.load(f)
    assert words in str(exc.value) and "cal.json" in str(exc.value)


@pytest.mark.parametrize("what", ["missing", "folder"])
def test_a_calibration_path_that_is_no_file_is_a_config_error(tmp_path, what):
    f = tmp_path / "cal.json"
    if what == "folder":
        f.mkdir()
    with pytest.raises(ConfigError) as exc:
        Calibration.load(f)
    assert "cannot read the calibration file" in str(exc.value)


# -- configs and transport URLs ----------------------------------------------------------------------------------------

BIG = "1" + "0" * 400


@pytest.mark.parametrize("text, key", [
    (f"[robot]\nticks_per_mm = {BIG}\n", "robot.ticks_per_mm"),
    (f"[emulation]\nseed = {BIG}\n", "emulation.seed"),
    (f"[accel]\nlever_arm_m = [{BIG}, 0]\n", "accel.lever_arm_m[0]"),
    (f"[filter]\ncompass_deviation_deg = [0, 0, {BIG}, 0]\n", "filter.compass_deviation_deg[2]"),
    (f"[filter.noise]\nencoder_var_m2_per_m = {BIG}\n", "filter.noise.encoder_var_m2_per_m"),
    (f"[robot.params]\nangle_conv_rad = {BIG}\n", "robot.params.angle_conv_rad"),
    ('[sinks]\nfoxglove = "h:\u00b2"\n', "sinks.foxglove"),
    ('[passthrough]\nlisten = "h:\u00b2"\n', "passthrough.listen"),
])
def test_config_values_python_cannot_hold_are_config_errors(tmp_path, text, key):
    f = tmp_path / "c.toml"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    assert f"[{key}]" in str(exc.value)


@pytest.mark.parametrize("section, url, words", [
    ("robot", "tcp://[::1", "is malformed"),
    ("compass", "i2c:\u00b2", "neither a bus number"),
    ("robot", "tcp://127.0.0.1:1?connect_timeout_s=-1", "connect_timeout_s must be a number of seconds > 0"),
    ("robot", "tcp://127.0.0.1:1?timeout=nan", "timeout must be a number of seconds > 0"),
])
def test_malformed_transport_urls_are_config_errors(tmp_path, section, url, words):
    f = tmp_path / "c.toml"
    f.write_text(f'[{section}]\ntransport = "{url}"\n', encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        check_transports(load_config(f))
    assert words in str(exc.value) and f"{section}.transport" in str(exc.value)
