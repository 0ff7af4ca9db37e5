"""A CAN "ADC node": a microcontroller that samples the gyro and sends GYRO_ADC frames.

Every ``1/rate_hz`` seconds on the clock the node converts ``voltage_source()``
with its ADC (``AdcSpec``: a 12-bit 5 V MCU ADC by default, or an ADS1115 on the
node), increments its rolling 8-bit counter and sends one GYRO_ADC frame (layout
in :mod:`firmware_bridge.protocols.can_frames`, from ``bridge.dbc``) on a
python-can bus, by default the in-process ``virtual`` channel ``"gyro"``.

Fault switches, for the next N samples (the counter still advances, as on a real
node whose transmit failed, so the receiver sees the gap):

* ``drop_next(n)``: frames not sent at all;
* ``corrupt_next(n, kind)``: ``"short"`` (the right id with DLC 5), ``"empty"`` (DLC 0),
  ``"remote"`` (a remote frame with the gyro id), ``"unknown_id"`` (the payload sent
  under id 0x7FF);
* ``stale_next(n)``: the StaleSample flag is set and the previous code repeated.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import can

from firmware_bridge.devices.crs03 import ADC12_5V, AdcSpec
from firmware_bridge.protocols.can_frames import encode_gyro_frame

__all__ = ["CanAdcNode", "CORRUPTIONS"]

CORRUPTIONS = ("short", "empty", "remote", "unknown_id")
UNKNOWN_ID = 0x7FF


class CanAdcNode:
    """Gyro ADC node on a python-can bus, driven by the clock."""

    def __init__(self, clock, voltage_source: Callable[[], float], *, channel: str = "gyro",
                 rate_hz: float = 100.0, adc: AdcSpec = ADC12_5V, supply_v: float = 5.0,
                 temperature_c: float | Callable[[], float] | None = 25.0, interface: str = "virtual",
                 bus: Any = None, first_s: float | None = None) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self._clock = clock
        self._voltage = voltage_source
        self.adc = adc
        self.supply_v = float(supply_v)
        self._temperature = temperature_c
        self._own_bus = bus is None
        self.bus = can.Bus(interface=interface, channel=channel) if bus is None else bus
        self.channel = channel
        self.period_s = 1.0 / rate_hz
        self.counter = 0  # counter of the last sample taken
        self.samples = 0
        self.frames_sent = 0
        self.last_counts: int | None = None
        self._drop = 0
        self._corrupt: list[str] = []
        self._stale = 0
        self._timer = clock.call_every(self.period_s, self._tick, first_s=first_s)

    # -- fault switches -----------------------------------------------------------
    def drop_next(self, n: int = 1) -> None:
        self._drop += n

    def corrupt_next(self, n: int = 1, kind: str = "short") -> None:
        if kind not in CORRUPTIONS:
            raise ValueError(f"unknown corruption {kind!r}; valid: {', '.join(CORRUPTIONS)}")
        self._corrupt.extend([kind] * n)

    def stale_next(self, n: int = 1) -> None:
        self._stale += n

    # -- sampling -----------------------------------------------------------------
    def _temp_c(self) -> float | None:
        t = self._temperature
        return t() if callable(t) else t

    def _tick(self) -> None:
        self.samples += 1
        self.counter = self.samples & 0xFF
        stale = self._stale > 0 and self.last_counts is not None
        if self._stale > 0:
            self._stale -= 1
        if stale:
            counts = self.last_counts
        else:
            counts = self.adc.volts_to_counts(self._voltage(), self.supply_v)
        self.last_counts = counts
        if self._drop > 0:
            self._drop -= 1
            return
        frame = encode_gyro_frame(self.counter, counts, self._temp_c(),
                                  saturated=self.adc.is_clipped(counts), stale=stale)
        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=frame.is_extended_id)
        if self._corrupt:
            kind = self._corrupt.pop(0)
            if kind == "short":
                msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data[:5], is_extended_id=False)
            elif kind == "empty":
                msg = can.Message(arbitration_id=frame.arbitration_id, data=b"", is_extended_id=False)
            elif kind == "remote":
                msg = can.Message(arbitration_id=frame.arbitration_id, is_remote_frame=True, dlc=8,
                                  is_extended_id=False)
            else:
                msg = can.Message(arbitration_id=UNKNOWN_ID, data=frame.data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanOperationError:  # the bus was shut down under the node (its owner closing): stop sending
            self._timer.cancel()
            return
        self.frames_sent += 1

    def close(self) -> None:
        self._timer.cancel()
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> CanAdcNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
