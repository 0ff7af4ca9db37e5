"""``fast_init`` (firmware_bridge/fast_init.py) keeps each dataclass's contract.

The slot-descriptor ``__init__`` must set every field in declaration order, take
the same positional and keyword arguments, defaults and default factories, and
leave the instance frozen, comparable, hashable and replaceable, like the
generated one would: checked on every class that uses it, against a twin class
built by ``dataclasses`` alone from the same fields.
"""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from firmware_bridge.devices.samples import AccelSample, CompassSample, EncoderSample, GyroSample, RobotStatus
from firmware_bridge.estimation.ikf import StepResult
from firmware_bridge.fast_init import fast_init
from firmware_bridge.runtime.feeds import OdometryIncrement
from firmware_bridge.runtime.tick_inputs import TickInputs

CLASSES = [EncoderSample, RobotStatus, GyroSample, CompassSample, AccelSample, OdometryIncrement, TickInputs,
           StepResult]


def _twin(cls: type) -> type:
    """The same fields (names, defaults, factories) as a plain frozen slotted dataclass."""
    specs = []
    for f in dataclasses.fields(cls):
        kw = {}
        if f.default is not dataclasses.MISSING:
            kw["default"] = f.default
        if f.default_factory is not dataclasses.MISSING:
            kw["default_factory"] = f.default_factory
        specs.append((f.name, f.type, dataclasses.field(**kw)))
    return dataclasses.make_dataclass("Twin" + cls.__name__, specs, frozen=True, slots=True)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_the_signature_is_the_generated_ones(cls):
    mine, twin = inspect.signature(cls.__init__), inspect.signature(_twin(cls).__init__)
    assert [p.name for p in mine.parameters.values()] == [p.name for p in twin.parameters.values()]
    for p, q in zip(mine.parameters.values(), twin.parameters.values()):
        assert p.kind == q.kind
        if q.default is not inspect.Parameter.empty and not repr(q.default).startswith("<factory>"):
            assert p.default == q.default or (p.default is q.default)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_every_field_is_set_positionally_and_by_keyword(cls):
    fields = dataclasses.fields(cls)
    values = [object() for _ in fields]  # distinct markers: a field set from the wrong argument shows
    a = cls(*values)
    assert [getattr(a, f.name) for f in fields] == values
    b = cls(**{f.name: v for f, v in zip(fields, values)})
    assert [getattr(b, f.name) for f in fields] == values
    twin = _twin(cls)(*values)
    assert [getattr(twin, f.name) for f in fields] == [getattr(a, f.name) for f in fields]


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_defaults_and_factories_like_the_twin(cls):
    required = [f for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    args = [object() for _ in required]
    a, t = cls(*args), _twin(cls)(*args)
    for f in dataclasses.fields(cls):
        assert getattr(a, f.name) == getattr(t, f.name), f.name
        if f.default_factory is not dataclasses.MISSING:  # a fresh object per instance
            assert getattr(a, f.name) is not getattr(cls(*args), f.name)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_frozen_equal_hashable_replaceable_and_errors(cls):
    fields = dataclasses.fields(cls)
    values = list(range(len(fields)))
    a = cls(*values)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(a, fields[0].name, -1)
    assert a == cls(*values) and a != cls(*values[:-1], -1)
    assert hash(a) == hash(cls(*values))
    r = dataclasses.replace(a, **{fields[0].name: -5})
    assert getattr(r, fields[0].name) == -5 and getattr(r, fields[-1].name) == values[-1]
    with pytest.raises(TypeError):
        cls(*values[:1])  # missing arguments
    with pytest.raises(TypeError):
        cls(*values, bogus=1)  # an unknown keyword
    with pytest.raises(TypeError):
        cls(*values, *values)  # too many positionals


def test_it_refuses_what_it_would_get_wrong():
    @dataclasses.dataclass(frozen=True)
    class NoSlots:
        x: int

    @dataclasses.dataclass(slots=True)
    class NotFrozen:
        x: int

    @dataclasses.dataclass(frozen=True, slots=True)
    class PostInit:
        x: int

        def __post_init__(self) -> None:
            pass

    @dataclasses.dataclass(frozen=True, slots=True)
    class KwOnly:
        x: int = dataclasses.field(kw_only=True)

    for cls in (NoSlots, NotFrozen, PostInit, KwOnly):
        with pytest.raises(TypeError):
            fast_init(cls)
