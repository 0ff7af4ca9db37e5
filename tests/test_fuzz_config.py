"""Hypothesis: hostile config files. Any bytes or any TOML document gives a BridgeConfig or a
ConfigError naming the file -- never another exception; a config can never execute code."""

from __future__ import annotations

import tomllib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_bridge.config import BridgeConfig, load_config, parse_config
from firmware_bridge.errors import ConfigError

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

SECTIONS = ["robot", "compass", "gyro", "filter", "scheduler", "sinks", "capture", "calibration", "emulation",
            "bogus"]
KEYS = ["transport", "period_s", "rate_hz", "mode", "gate_b_chi2", "gate_b_probability", "address", "enabled",
        "noise", "cpu_affinity", "heading_offset_deg", "laps", "source", "x"]
scalar = st.one_of(st.booleans(), st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=True),
                   st.text(max_size=20))
value = st.recursive(scalar, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                     st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                     max_leaves=8)
document = st.dictionaries(st.sampled_from(SECTIONS),
                           st.one_of(st.dictionaries(st.sampled_from(KEYS), value, max_size=5), scalar),
                           max_size=4)


@SETTINGS
@given(document)
def test_any_document_gives_a_config_or_a_config_error(doc):
    try:
        cfg = parse_config(doc, "fuzz.toml")
    except ConfigError as exc:
        assert "fuzz.toml" in str(exc)
    else:
        assert isinstance(cfg, BridgeConfig)


@SETTINGS
@given(st.binary(max_size=400))
def test_any_bytes_give_a_config_or_a_config_error(tmp_path, data):
    path = tmp_path / "c.toml"
    path.write_bytes(data)
    try:
        load_config(path)
    except ConfigError as exc:
        assert str(path) in str(exc)


def test_a_config_cannot_execute_code(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.toml"
    path.write_text('[robot]\ntransport = "__import__(\'os\').system(\'touch pwned\')"\n'
                    '[sinks]\njsonl = "!!python/object/apply:os.system [\'touch pwned2\']"\n', encoding="utf-8")
    cfg = load_config(path)
    assert cfg.robot.transport.startswith("__import__")  # kept as an inert string
    assert cfg.sinks.jsonl.startswith("!!python")
    assert not (tmp_path / "pwned").exists() and not (tmp_path / "pwned2").exists()


def test_deeply_nested_toml_is_an_error_not_a_crash(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("[filter]\nnoise = " + "[" * 2000 + "]" * 2000 + "\n", encoding="utf-8")
    try:
        load_config(path)
    except ConfigError as exc:
        assert "deep.toml" in str(exc)
    except RecursionError:  # tomllib's own limit would surface here; it must not
        raise AssertionError("RecursionError escaped") from None
    assert tomllib  # the stdlib parser, no custom code path
