"""What one tick consumed, as data: the bridge's :class:`TickInputs` and its capture encoding.

The bridge's tick is two halves (:mod:`firmware_bridge.runtime.bridge`)::

    gather(tick)  feeds -> TickInputs        encoder increment, gyro integral, fresh compass,
                                              health and link, as they were at the tick's instant
    step(inputs)  TickInputs -> filters -> records

A capture records each tick's inputs (one ``tick`` event) and a digest of the
records the step produced. Replay of a real-time capture feeds the recorded
inputs through ``bridge.step``; replay of a simulated capture recomputes them
from the bytes and compares both the inputs and the digest, so that "identical"
in its result is a checked fact, not an assumption::

    {"kind": "tick", "i": 7, "now": 12.3, "link": "connected",
     "inc": [t0_s, t1_s, d_left_m, d_right_m, arrived_s, samples] | null,
     "dpsi": 0.0012 | null, "gyro_n": 1234,
     "comp": [t_s, bearing_deg, heading_rad, counter] | null,
     "health": {"robot": "ok", ...}, "est": "9f2c..."}

and, only when the tick has an accelerometer increment (``[accel] enabled``),
``"acc": [t0_s, t1_s, samples, saturated, first_s, last_s, dv_x_m_s, dv_y_m_s, ds_x_m, ds_y_m]``
(:class:`~firmware_bridge.runtime.accel_feed.AccelIncrement`).

Floats go through JSON as Python's shortest round-trip repr, so a decoded
``TickInputs`` equals the one that was encoded, bit for bit.
"""

from __future__ import annotations

import hashlib
import marshal
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware_bridge.devices.samples import CompassSample
from firmware_bridge.errors import DecodeError
from firmware_bridge.fast_init import fast_init
from firmware_bridge.runtime.accel_feed import AccelIncrement
from firmware_bridge.runtime.feeds import OdometryIncrement

__all__ = ["TickInputs", "inputs_to_event", "inputs_from_event", "records_digest"]


@fast_init  # built once per tick (and mode)
@dataclass(frozen=True, slots=True)
class TickInputs:
    """Everything the filters of one tick are given, and nothing else."""

    index: int
    now_s: float
    link: str
    health: Mapping[str, str] = field(default_factory=dict)
    increment: OdometryIncrement | None = None  # encoder increment since the last tick (None: hold the pose)
    dpsi_rad: float | None = None  # gyro rotation over the increment's interval (None: update A skipped)
    gyro_samples: int = 0  # gyro samples pushed to the feed so far
    compass: CompassSample | None = None  # the fresh compass reading fused (None: update B skipped)
    accel: AccelIncrement | None = None  # the accelerometer over the increment's interval (None: none, or not ok)

    @property
    def heading_rad(self) -> float | None:
        return None if self.compass is None else self.compass.heading_rad


def _num(v: Any, what: str) -> float:
    if type(v) is float and v - v == 0.0:  # the usual case, finite (inf - inf and nan - nan are nan)
        return v
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise DecodeError(f"tick event: {what} is not a finite number: {v!r}")
    return float(v)


def _opt_num(v: Any, what: str) -> float | None:
    return None if v is None else _num(v, what)


def _row(v: Any, n: int, what: str) -> Sequence[Any] | None:
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != n:
        raise DecodeError(f"tick event: {what} is not a list of {n} values: {v!r}")
    return v


def inputs_to_event(inputs: TickInputs, digest: str | None = None) -> dict[str, Any]:
    """The capture's ``tick`` event for ``inputs`` (see the module docstring)."""
    inc, comp = inputs.increment, inputs.compass
    ev: dict[str, Any] = {
        "kind": "tick", "i": inputs.index, "now": inputs.now_s, "link": inputs.link,
        "inc": None if inc is None else [inc.t0_s, inc.t1_s, inc.d_left_m, inc.d_right_m, inc.arrived_s,
                                         inc.samples],
        "dpsi": inputs.dpsi_rad, "gyro_n": inputs.gyro_samples,
        "comp": None if comp is None else [comp.t_s, comp.bearing_deg, comp.heading_rad, comp.counter],
        "health": dict(inputs.health),
    }
    if inputs.accel is not None:
        ev["acc"] = inputs.accel.as_list()
    if digest is not None:
        ev["est"] = digest
    return ev


def inputs_from_event(ev: Mapping[str, Any]) -> TickInputs:
    """Decode a ``tick`` event; DecodeError naming the field when it is malformed."""
    i = ev.get("i")
    if isinstance(i, bool) or not isinstance(i, int) or i < 0:
        raise DecodeError(f"tick event: index is not a whole number >= 0: {i!r}")
    link = ev.get("link", "connected")
    health = ev.get("health") or {}
    if not isinstance(link, str) or not isinstance(health, dict) or \
            not all(isinstance(k, str) and isinstance(v, str) for k, v in health.items()):
        raise DecodeError("tick event: link or health is not text")
    gyro_n = ev.get("gyro_n", 0)
    if isinstance(gyro_n, bool) or not isinstance(gyro_n, int):
        raise DecodeError(f"tick event: gyro_n is not a whole number: {gyro_n!r}")
    inc = comp = None
    r = _row(ev.get("inc"), 6, "inc")
    if r is not None:
        if isinstance(r[5], bool) or not isinstance(r[5], int):
            raise DecodeError(f"tick event: inc sample count is not a whole number: {r[5]!r}")
        inc = OdometryIncrement(*(_num(v, "inc") for v in r[:5]), r[5])
    r = _row(ev.get("comp"), 4, "comp")
    if r is not None:
        if isinstance(r[3], bool) or not isinstance(r[3], int):
            raise DecodeError(f"tick event: compass counter is not a whole number: {r[3]!r}")
        comp = CompassSample(_num(r[0], "comp"), _num(r[1], "comp"), _num(r[2], "comp"), r[3])
    return TickInputs(index=i, now_s=_num(ev.get("now"), "now"), link=link, health=dict(health), increment=inc,
                      dpsi_rad=_opt_num(ev.get("dpsi"), "dpsi"), gyro_samples=gyro_n, compass=comp,
                      accel=_accel_from(ev.get("acc")))


def _accel_from(v: Any) -> AccelIncrement | None:
    """The ``acc`` row of a tick event (absent: no accelerometer increment that tick)."""
    r = _row(v, 10, "acc")
    if r is None:
        return None
    for k in (2, 3):
        if isinstance(r[k], bool) or not isinstance(r[k], int) or r[k] < 0:
            raise DecodeError(f"tick event: acc sample count is not a whole number >= 0: {r[k]!r}")
    t0, t1, first, last, dvx, dvy, dsx, dsy = (_num(r[k], "acc") for k in (0, 1, 4, 5, 6, 7, 8, 9))
    return AccelIncrement(t0, t1, r[2], r[3], first, last, dvx, dvy, dsx, dsy)


def records_digest(records: Sequence[Mapping[str, Any]]) -> str:
    """A 64-bit digest (blake2b) of one tick's records, every field, in their key order.

    The records are serialized in marshal format version 2, which is fixed (CPython
    writes each version's format unchanged; version 2 has no back-references and no
    interning flags, so equal values give equal bytes whatever their identity): floats
    by their IEEE-754 bits, strings as UTF-8, dicts in key order, lists with their length.
    ``tests/test_records_digest.py`` checks those bytes against the format written out by
    hand. Written in C, it costs half of walking the records in Python. Records hold plain
    values (:func:`~firmware_bridge.runtime.bridge.record_from_result` makes them so); a value
    marshal cannot write at all is digested through the records' ``repr``.

    The bridge makes its records of plain Python values, with health in sorted key order
    (as a decoded tick event has it), so that equal records give equal digests.
    """
    recs = records if type(records) is list else list(records)
    try:
        data = marshal.dumps(recs, 2)
    except ValueError:  # an unmarshallable value somewhere (an arbitrary object)
        data = repr(recs).encode()
    return hashlib.blake2b(data, digest_size=8).hexdigest()
