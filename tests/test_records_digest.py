"""The per-tick digest of the capture (``records_digest``): its bytes are marshal format 2,
written out here by hand from the format (CPython's Python/marshal.c: one type byte per value,
lengths and ints as little-endian int32, floats as IEEE-754 binary64), and every field counts."""

from __future__ import annotations

import copy
import hashlib
import math
import struct

import pytest

from firmware_bridge.runtime.tick_inputs import records_digest


def _u(s: str) -> bytes:  # TYPE_UNICODE 'u', int32 length, UTF-8
    b = s.encode()
    return b"u" + struct.pack("<i", len(b)) + b


def _g(x: float) -> bytes:  # TYPE_BINARY_FLOAT 'g'
    return b"g" + struct.pack("<d", x)


RECORD = {"t": 1.5, "tick": 3, "mode": "ogc", "cov": [[0.25, -1e-9]], "valid": True,
          "nis": {"A": None, "B": 0.125}, "health": {"gyro": "ok"}}

# [ 1 record ] { key value ... 0 }
HAND = (b"[" + struct.pack("<i", 1) + b"{"
        + _u("t") + _g(1.5)
        + _u("tick") + b"i" + struct.pack("<i", 3)
        + _u("mode") + _u("ogc")
        + _u("cov") + b"[" + struct.pack("<i", 1) + b"[" + struct.pack("<i", 2) + _g(0.25) + _g(-1e-9)
        + _u("valid") + b"T"
        + _u("nis") + b"{" + _u("A") + b"N" + _u("B") + _g(0.125) + b"0"
        + _u("health") + b"{" + _u("gyro") + _u("ok") + b"0"
        + b"0")


def test_the_digest_is_blake2b_of_the_format_written_by_hand():
    assert records_digest([RECORD]) == hashlib.blake2b(HAND, digest_size=8).hexdigest()


def test_equal_records_built_apart_have_equal_digests():
    # strings made at run time (not interned) and a deep copy: same values, other objects
    other = copy.deepcopy(RECORD)
    other["mode"] = "".join(["o", "g", "c"])
    other["health"] = {"".join(["gy", "ro"]): "".join(["o", "k"])}
    assert records_digest([other]) == records_digest([RECORD])
    assert records_digest((RECORD,)) == records_digest([RECORD])  # any sequence of records


@pytest.mark.parametrize("change", [
    lambda r: r.__setitem__("t", math.nextafter(1.5, 2.0)),  # one ulp
    lambda r: r["cov"][0].__setitem__(1, math.nextafter(-1e-9, 0.0)),
    lambda r: r.__setitem__("tick", 4),
    lambda r: r.__setitem__("mode", "og"),
    lambda r: r.__setitem__("valid", False),
    lambda r: r["nis"].__setitem__("A", 0.0),
    lambda r: r["health"].__setitem__("gyro", "stale"),
    lambda r: r.__setitem__("extra", None),
    lambda r: r.update({"t": r.pop("t")}),  # the same fields in another order
])
def test_every_field_and_the_key_order_count(change):
    r = copy.deepcopy(RECORD)
    change(r)
    assert records_digest([r]) != records_digest([RECORD])


def test_zero_signs_differ_and_a_nan_equals_itself():
    assert records_digest([{"x": 0.0}]) != records_digest([{"x": -0.0}])
    assert records_digest([{"x": math.nan}]) == records_digest([{"x": float("nan")}])


def test_a_value_marshal_cannot_write_still_gets_a_digest():
    class Odd:
        def __repr__(self) -> str:
            return "Odd()"

    assert records_digest([{"x": Odd()}]) == records_digest([{"x": Odd()}])
    assert records_digest([{"x": Odd()}]) != records_digest([{"x": "Odd()"}])
