"""Config validation: every mistake names the key and the file."""

from __future__ import annotations

import dataclasses
import tomllib
import types

import pytest

from firmware_bridge.config import BridgeConfig, default_config, example_config_text, load_config
from firmware_bridge.errors import ConfigError


def test_example_sets_every_key_of_the_schema():
    data = tomllib.loads(example_config_text())
    for section in dataclasses.fields(BridgeConfig):
        if section.name == "source":
            continue
        keys = {f.name for f in dataclasses.fields(section.default_factory)}
        documented = set(data.get(section.name, {}))
        # 'noise' is documented as a commented-out table
        assert keys - documented <= {"noise"}, (section.name, keys - documented)


def test_example_values_equal_the_schema_defaults():
    cfg = default_config()
    assert cfg.robot == type(cfg.robot)()
    assert cfg.filter == type(cfg.filter)()
    assert cfg.scheduler.rate_hz == 10.0


@pytest.mark.parametrize("text, key, fragment", [
    ("[robot]\nbaud = 9600\n", "robot.baud", "unknown key"),
    ("[robt]\n", "robt", "unknown section"),
    ("[scheduler]\nrate_hz = 'fast'\n", "scheduler.rate_hz", "must be a number"),
    ("[scheduler]\nrate_hz = 250.0\n", "scheduler.rate_hz", "must be <= 100"),
    ("[filter]\nmode = 'ekf'\n", "filter.mode", "must be one of"),
    ("[compass]\naddress = 0x90\n", "compass.address", "must be <="),
    ("[compass]\nheading_offset_deg = 'north'\n", "compass.heading_offset_deg", "auto"),
    ("[robot]\nencoder_stream = 1\n", "robot.encoder_stream", "boolean"),
    ("robot = 3\n", "robot", "must be a table"),
    # a noise figure: the one named, not its table
    ("[filter.noise]\naccel_slip_std = 'high'\n", "filter.noise.accel_slip_std", "must be a number, got 'high'"),
    ("[filter.noise]\naccel_slip_std = -0.01\n", "filter.noise.accel_slip_std", "must be >= 0"),
    ("[filter.noise]\ngyro_arw_rad_per_rtsec = nan\n", "filter.noise.gyro_arw_rad_per_rtsec", "finite number"),
    ("[filter.noise]\naccel_slip_length_m = inf\n", "filter.noise.accel_slip_length_m", "finite number"),
    # TOML's nan and inf in a section's own figures (they passed every range check: nan compares false)
    ("[robot]\nticks_per_mm = nan\n", "robot.ticks_per_mm", "must be a finite number"),
    ("[robot]\nticks_per_mm = inf\n", "robot.ticks_per_mm", "must be a finite number"),
    ("[filter]\ncompass_offset_error_std_deg = nan\n", "filter.compass_offset_error_std_deg", "finite number"),
    ("[compass]\nheading_offset_deg = nan\n", "compass.heading_offset_deg", "finite number of degrees"),
    ("[compass]\nheading_offset_deg = -inf\n", "compass.heading_offset_deg", "finite number of degrees"),
    # a length of 0 divided every tick's update C (each tick failed, logged); a period of 0 failed each run
    ("[filter.noise]\naccel_slip_length_m = 0\n", "filter.noise.accel_slip_length_m", "must be > 0"),
    ("[filter.noise]\ncompass_update_period_s = 0.0\n", "filter.noise.compass_update_period_s", "must be > 0"),
    # figures that are fine alone and not together: one model of the floor's slip, the held one with a spread
    ("[filter.noise]\naccel_slip_rate_per_m = 0.2\naccel_slip_std = 0.01\naccel_slip_loss_std = 0.02\n",
     "filter.noise", "two models of the floor's slip"),
    ("[filter.noise]\naccel_slip_rate_per_m = 0.2\n", "filter.noise", "accel_slip_loss_std must be > 0"),
    # episodes closer than their own length (an onset rate of 1e6 per m made every tick divide by zero)
    ("[filter.noise]\naccel_slip_rate_per_m = 1e6\naccel_slip_loss_std = 0.025\n", "filter.noise",
     "accel_slip_rate_per_m x accel_slip_length_m must be < 1"),
])
def test_bad_config_names_key_and_file(tmp_path, text, key, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    msg = str(info.value)
    assert str(path) in msg and f"[{key}]" in msg and fragment in msg
    assert info.value.key == key


def _number_keys():
    import typing

    top = typing.get_type_hints(BridgeConfig)
    for section in dataclasses.fields(BridgeConfig):
        cls = top[section.name]
        if not dataclasses.is_dataclass(cls):
            continue
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            hint = hints[f.name]
            if hint is float or (typing.get_origin(hint) in (typing.Union, types.UnionType) and float in typing.get_args(hint)):
                yield section.name, f.name


@pytest.mark.parametrize("section, key", list(_number_keys()))
def test_no_number_key_takes_nan_or_inf(tmp_path, section, key):
    for bad in ("nan", "inf", "-inf"):
        path = tmp_path / "bad.toml"
        path.write_text(f"[{section}]\n{key} = {bad}\n")
        with pytest.raises(ConfigError) as info:
            load_config(path)
        assert info.value.key == f"{section}.{key}" and str(info.value).endswith(f"got {bad}")


def test_not_toml_and_missing_file_are_clear(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text("[robot\ntransport=")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(path)
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.toml")
    path.write_bytes(b"\xff\xfe[robot]")
    with pytest.raises(ConfigError, match="UTF-8"):
        load_config(path)


def test_integers_are_accepted_where_numbers_are_expected(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text("[scheduler]\nrate_hz = 50\n[compass]\nheading_offset_deg = 12\n")
    cfg = load_config(path)
    assert cfg.scheduler.rate_hz == 50.0 and isinstance(cfg.scheduler.rate_hz, float)
    assert cfg.compass.heading_offset_deg == 12.0


def test_a_noise_figure_that_is_a_mean_may_be_negative(tmp_path):
    path = tmp_path / "mean.toml"
    path.write_text("[filter.noise]\nprior_bias_g_mean_rad_s = -0.001\n")
    assert load_config(path).filter.noise == {"prior_bias_g_mean_rad_s": -0.001}
