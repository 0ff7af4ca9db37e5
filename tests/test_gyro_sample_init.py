"""GyroSample's fast constructor (devices/samples.py) keeps the dataclass's contract.

The slot-descriptor ``__init__`` must set every field in declaration order, take
the same positional and keyword arguments and defaults, and leave the instance
frozen, comparable and hashable like the generated one would.
"""

from __future__ import annotations

import dataclasses

import pytest

from firmware_bridge.devices.samples import GyroSample


def test_fields_positional_keyword_and_defaults():
    names = [f.name for f in dataclasses.fields(GyroSample)]
    assert names == ["t_s", "rate_rad_s", "counts", "counter", "source", "saturated", "temperature_c"]
    a = GyroSample(1.5, -0.25, 12345, 7, "i2c-adc")
    assert (a.t_s, a.rate_rad_s, a.counts, a.counter, a.source, a.saturated, a.temperature_c) == \
        (1.5, -0.25, 12345, 7, "i2c-adc", False, None)
    b = GyroSample(t_s=1.5, rate_rad_s=-0.25, counts=12345, counter=7, source="i2c-adc", temperature_c=21.0,
                   saturated=True)
    assert (b.saturated, b.temperature_c) == (True, 21.0)
    assert dataclasses.astuple(b) == (1.5, -0.25, 12345, 7, "i2c-adc", True, 21.0)


def test_frozen_equal_hashable_and_replaceable():
    a = GyroSample(1.0, 0.1, 100, 5, "can-adc")
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.t_s = 2.0  # type: ignore[misc]
    assert a == GyroSample(1.0, 0.1, 100, 5, "can-adc", False, None)
    assert a != GyroSample(1.0, 0.1, 100, 6, "can-adc")
    assert hash(a) == hash(GyroSample(1.0, 0.1, 100, 5, "can-adc"))
    r = dataclasses.replace(a, t_s=3.0, saturated=True)
    assert (r.t_s, r.saturated, r.counter) == (3.0, True, 5)


def test_missing_or_unknown_arguments_are_type_errors():
    with pytest.raises(TypeError):
        GyroSample(1.0, 0.1, 100, 5)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        GyroSample(1.0, 0.1, 100, 5, "x", bogus=1)  # type: ignore[call-arg]
