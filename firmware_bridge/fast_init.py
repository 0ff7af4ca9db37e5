"""A faster ``__init__`` for the frozen, slotted dataclasses built on the hot paths.

A frozen dataclass's generated ``__init__`` sets each field through
``object.__setattr__`` (about 0.3 us a field on a 2-core machine: 6 us for the
filter's 20-field ``StepResult``, built once per mode and tick; 1 us for a gyro
sample, 100 a second live and one per recorded read in a replay). :func:`fast_init`
replaces it with one that sets the fields through their slot descriptors, with the
same signature: the same positional and keyword parameters, the same defaults and
default factories, the same errors for a missing or an unknown argument. The class
stays frozen (assignment raises ``FrozenInstanceError``), equal, hashable and
``dataclasses.replace``-able: only the constructor changes.

    @fast_init
    @dataclass(frozen=True, slots=True)
    class Sample: ...
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

__all__ = ["fast_init"]

T = TypeVar("T", bound=type)

_FACTORY: Any = object()  # a parameter left out whose field has a default factory


def fast_init(cls: T) -> T:
    """Give the frozen, slotted dataclass ``cls`` an ``__init__`` through its slot descriptors."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__}: fast_init is for frozen dataclasses with slots=True")
    fields = dataclasses.fields(cls)
    if any(not f.init or f.kw_only for f in fields) or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: fast_init takes only positional init fields and no __post_init__")
    namespace: dict[str, Any] = {"_FACTORY": _FACTORY}
    args, body = [], []
    for k, f in enumerate(fields):
        namespace[f"_set{k}"] = cls.__dict__[f.name].__set__
        if f.default is not dataclasses.MISSING:
            namespace[f"_default{k}"] = f.default
            args.append(f"{f.name}=_default{k}")
        elif f.default_factory is not dataclasses.MISSING:
            namespace[f"_factory{k}"] = f.default_factory
            args.append(f"{f.name}=_FACTORY")
            body.append(f"    if {f.name} is _FACTORY:\n        {f.name} = _factory{k}()")
        else:
            args.append(f.name)
        body.append(f"    _set{k}(self, {f.name})")
    source = f"def __init__(self, {', '.join(args)}):\n" + "\n".join(body) + "\n"
    exec(compile(source, f"<fast_init {cls.__qualname__}>", "exec"), namespace)  # noqa: S102 (as dataclasses does)
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = f"{cls.__name__}'s fields through their slot descriptors (firmware_bridge.fast_init)."
    cls.__init__ = init  # type: ignore[misc]
    return cls
