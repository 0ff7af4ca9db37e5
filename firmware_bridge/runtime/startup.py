"""Start-up state as data: what a station learned or loaded before its first tick.

Everything that changes the estimates and is not in the sensor bytes is one
:class:`StartupCalibration`: the calibration file the filters start from, the
gyro null measured at standstill, the compass heading offset, and the gyro-bias
prior the null measurement leaves. ``Station.apply_startup`` applies it, in one
place, on the robot (after the standstill calibration) and in a replay (from the
capture's ``startup`` event, written when the ticks start)::

    {"kind": "startup", "clock_ns": ..., "calibration": {...} | null, "gyro_null_v": 2.5012 | null,
     "compass_offset_deg": 1.4 | null, "gyro_bias_prior": [0.0, 9.1e-10] | null}

The config sections that change estimates are recorded in the ``session``
event at the start of the capture (they are needed to build the station).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from firmware_bridge.errors import DecodeError
from firmware_bridge.estimation.calibration import Calibration

__all__ = ["StartupCalibration"]


@dataclass(frozen=True)
class StartupCalibration:
    """The start-up values of one run (None: not measured, the config's value stands)."""

    calibration: Calibration | None = None  # loaded from [calibration] file
    gyro_null_v: float | None = None  # the gyro's output at rest, measured at standstill
    compass_offset_deg: float | None = None  # bearing that means heading 0
    gyro_bias_prior: tuple[float, float] | None = None  # (bias rad/s, variance rad^2/s^2) after the null

    def prime(self, filters: Iterable[Any]) -> None:
        """Give each filter (an ``IndirectKalmanFilter`` or a ``BatchedIKF``, built from :attr:`calibration`)
        the gyro-bias prior of the standstill null, when there is one: how a station starts its filters."""
        if self.gyro_bias_prior is not None:
            for f in filters:
                f.set_gyro_bias_prior(*self.gyro_bias_prior)

    def to_event(self, clock_ns: int) -> dict[str, Any]:
        return {"kind": "startup", "clock_ns": clock_ns,
                "calibration": None if self.calibration is None else self.calibration.to_dict(),
                "gyro_null_v": self.gyro_null_v, "compass_offset_deg": self.compass_offset_deg,
                "gyro_bias_prior": None if self.gyro_bias_prior is None else list(self.gyro_bias_prior)}

    @classmethod
    def from_event(cls, ev: Mapping[str, Any]) -> StartupCalibration:
        """Decode a ``startup`` event; DecodeError naming the field when it is malformed."""
        def number(key: str) -> float | None:
            v = ev.get(key)
            if v is None:
                return None
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise DecodeError(f"startup event: {key} is not a finite number: {v!r}")
            return float(v)

        prior = ev.get("gyro_bias_prior")
        if prior is not None:
            ok = (isinstance(prior, list) and len(prior) == 2
                  and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in prior)
                  and prior[1] > 0)
            if not ok:
                raise DecodeError(f"startup event: gyro_bias_prior is not [bias, variance > 0]: {prior!r}")
            prior = (float(prior[0]), float(prior[1]))
        cal = ev.get("calibration")
        if cal is not None:
            try:
                cal = Calibration.from_dict(cal, source="the capture's startup event")
            except ValueError as exc:
                raise DecodeError(str(exc)) from None
        return cls(calibration=cal, gyro_null_v=number("gyro_null_v"),
                   compass_offset_deg=number("compass_offset_deg"), gyro_bias_prior=prior)
