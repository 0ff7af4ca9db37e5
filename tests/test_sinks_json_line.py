"""to_json_line: compact, NaN/inf as null anywhere (numpy included), plain records unchanged."""

from __future__ import annotations

import math

import numpy as np

from firmware_bridge.runtime.sinks import JsonLinesSink, to_json_line


def test_plain_record_is_one_compact_line():
    rec = {"t": 1.5, "tick": 3, "cov": [[1.0, 0.0], [0.0, 2.0]], "valid": True, "updates": {"A": "applied"}}
    assert to_json_line(rec) == '{"t":1.5,"tick":3,"cov":[[1.0,0.0],[0.0,2.0]],"valid":true,"updates":{"A":"applied"}}\n'


def test_nan_and_inf_become_null_at_any_depth_and_in_numpy_values():
    rec = {"a": math.nan, "b": np.array([1.0, np.nan]), "c": np.float64("inf"),
           "d": [1, {"e": -math.inf}], "f": np.float64(2.5), "g": (np.int64(4),)}
    assert to_json_line(rec) == '{"a":null,"b":[1.0,null],"c":null,"d":[1,{"e":null}],"f":2.5,"g":[4]}\n'


def test_the_jsonl_sink_writes_what_to_json_line_gives(tmp_path):
    path = tmp_path / "out.jsonl"
    sink = JsonLinesSink(str(path))
    sink.write({"x_m": math.nan, "tick": 0})
    sink.write({"x_m": 0.25, "tick": 1})
    sink.close()
    assert path.read_text() == '{"x_m":null,"tick":0}\n{"x_m":0.25,"tick":1}\n'
