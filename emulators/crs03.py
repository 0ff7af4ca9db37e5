"""CRS03-02 rate gyro emulator: true yaw rate in, analog output voltage out.

Signal chain, evolved on the clock every ``1/internal_rate_hz`` seconds::

    true rate (rad/s, CCW) --x(1+scale_error)--+ bias + drift(t) + white noise
        --> first-order low-pass (bandwidth_hz, -3 dB; exact discretisation
            y[k+1] = a y[k] + (1-a) x[k], a = exp(-2 pi f_c dt))
        --> clamp to +/-range_deg_s
        --> V = Vdd/2 + mounting_sign * 0.020 V/(deg/s) * Vdd/5 V * rate   (ratiometric)
        --> clamp to the rails [0, Vdd]

``voltage()`` may be called at any time: between internal steps the filter
state is propagated exactly (input held) to ``clock.now()``, so readers at any
rate (an ADC at 860 SPS, a CAN node at 100 Hz, GYROpac at 10 Hz) see the same
underlying signal, and nothing random is drawn by a read.

Error model (datasheet figures are missing, adc-and-gyro.md 2.4 - these are
labelled assumptions, all configurable):

* ``noise_density_deg_s_rthz`` = 0.05 (deg/s)/sqrt(Hz), the ADXRS150 class figure,
  white rate noise before the output filter, so the output noise standard
  deviation is ``density * sqrt(pi/2 * bandwidth_hz)`` (0.198 deg/s at 10 Hz).
* ``bias_rad_s``: constant null offset; ``bias_drift_rad_s_per_s``: density of a
  bias random walk, i.e. the bias wanders by that much (1 sigma) over the first
  second and by ``sqrt(T)`` times that over T seconds.
* ``scale_error``: relative scale-factor error (0.004 = +0.4 %).

Fault switches (attributes, set any time): ``saturated`` (output pinned at the
+range rail), ``stuck`` (output frozen at its present value), ``missing`` (the
output is disconnected and reads 0 V, which every reader sees as out of range).
Everything is seeded (``seed``), so runs on a SimClock are reproducible.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["Crs03Emulator"]

DEG = math.pi / 180.0
_NORMAL_BLOCK = 1024


class Crs03Emulator:
    """One CRS03 gyro whose output is a voltage at the current clock time."""

    def __init__(self, true_rate_rad_s: Callable[[], float], clock, *, scale_error: float = 0.0,
                 bias_rad_s: float = 0.0, bias_drift_rad_s_per_s: float = 0.0,
                 noise_density_deg_s_rthz: float = 0.05, bandwidth_hz: float = 10.0, supply_v: float = 5.0,
                 scale_v_per_deg_s: float = 0.020, range_deg_s: float = 100.0, mounting_sign: int = +1,
                 seed: int = 0, internal_rate_hz: float = 1000.0) -> None:
        if not bandwidth_hz > 0:
            raise ValueError(f"bandwidth_hz must be > 0, got {bandwidth_hz}")
        if not internal_rate_hz > 2 * bandwidth_hz:
            raise ValueError(f"internal_rate_hz ({internal_rate_hz}) must exceed twice the bandwidth")
        if noise_density_deg_s_rthz < 0 or bias_drift_rad_s_per_s < 0:
            raise ValueError("noise density and drift must be >= 0")
        if mounting_sign not in (-1, 1):
            raise ValueError(f"mounting_sign must be +1 or -1, got {mounting_sign!r}")
        if not supply_v > 0:
            raise ValueError(f"supply_v must be > 0, got {supply_v}")
        self._true_rate = true_rate_rad_s
        self._clock = clock
        self.scale_error = float(scale_error)
        self.bias_rad_s = float(bias_rad_s)
        self.bias_drift_rad_s_per_s = float(bias_drift_rad_s_per_s)
        self.noise_density_deg_s_rthz = float(noise_density_deg_s_rthz)
        self.bandwidth_hz = float(bandwidth_hz)
        self.supply_v = float(supply_v)
        self.scale_v_per_deg_s = float(scale_v_per_deg_s)
        self.range_deg_s = float(range_deg_s)
        self.mounting_sign = mounting_sign
        self.period_s = 1.0 / float(internal_rate_hz)
        self.tau_s = 1.0 / (2.0 * math.pi * self.bandwidth_hz)
        self._a = math.exp(-self.period_s / self.tau_s)
        # white noise of one-sided density N sampled at fs has variance N^2 fs / 2
        self._noise_std_deg_s = self.noise_density_deg_s_rthz * math.sqrt(float(internal_rate_hz) / 2.0)
        self._rng = np.random.default_rng(seed)
        # standard normals drawn in blocks: the same sequence as one draw per call, far fewer calls
        self._normals: list[float] = []
        self._normal_i = 0
        self.drift_rad_s = 0.0
        #: called just before the output's state changes (a step, a fault switch): lets a
        #: reader that samples lazily (the ADS1115 emulator) take its samples due before it
        self._change_listeners: list[Callable[[], None]] = []
        self._saturated = False
        self._missing = False
        self._stuck_v: float | None = None
        self._t_last = clock.now()
        self._x_deg_s = self._input_deg_s(noise=True)  # filter input held over the step
        self._y_deg_s = self._x_deg_s  # start settled
        self._timer = clock.call_every(self.period_s, self._step)

    @property
    def stuck(self) -> bool:
        """Fault: the output freezes at the value it had when this was set."""
        return self._stuck_v is not None

    @stuck.setter
    def stuck(self, value: bool) -> None:
        self._changing()
        self._stuck_v = self._live_voltage() if value else None

    @property
    def saturated(self) -> bool:
        """Fault: the output is pinned at the +range rail."""
        return self._saturated

    @saturated.setter
    def saturated(self, value: bool) -> None:
        self._changing()
        self._saturated = bool(value)

    @property
    def missing(self) -> bool:
        """Fault: the output is disconnected and reads 0 V."""
        return self._missing

    @missing.setter
    def missing(self, value: bool) -> None:
        self._changing()
        self._missing = bool(value)

    # -- lazy readers ------------------------------------------------------------
    def add_change_listener(self, fn: Callable[[], None]) -> None:
        """Call ``fn()`` just before the output's state changes (each step, each fault switch).

        Between two such calls :meth:`voltage_at` is exact for any instant since
        the last one, which is what a lazily sampling reader needs.
        """
        self._change_listeners.append(fn)

    def _changing(self) -> None:
        for fn in self._change_listeners:
            fn()

    # -- signal ---------------------------------------------------------------
    def _standard_normal(self) -> float:
        i = self._normal_i
        if i >= len(self._normals):
            self._normals = self._rng.standard_normal(_NORMAL_BLOCK).tolist()
            i = 0
        self._normal_i = i + 1
        return self._normals[i]

    def _input_deg_s(self, *, noise: bool) -> float:
        rate = self._true_rate() * (1.0 + self.scale_error) + self.bias_rad_s + self.drift_rad_s
        rate_deg_s = rate / DEG
        if noise and self._noise_std_deg_s > 0:
            rate_deg_s += self._noise_std_deg_s * self._standard_normal()
        return rate_deg_s

    def _step(self) -> None:
        now = self._clock.now()
        dt = now - self._t_last
        if dt <= 0:
            return
        if self._change_listeners:
            self._changing()
        a = self._a if abs(dt - self.period_s) < 1e-12 else math.exp(-dt / self.tau_s)
        self._y_deg_s = a * self._y_deg_s + (1.0 - a) * self._x_deg_s
        if self.bias_drift_rad_s_per_s > 0:
            self.drift_rad_s += self.bias_drift_rad_s_per_s * math.sqrt(dt) * self._standard_normal()
        self._t_last = now
        self._x_deg_s = self._input_deg_s(noise=True)

    def rate_deg_s(self) -> float:
        """The filtered rate (deg/s, about the sensor axis) at ``clock.now()``, before clamping."""
        dt = self._clock.now() - self._t_last
        if dt <= 0:
            return self._y_deg_s
        a = math.exp(-dt / self.tau_s)
        return a * self._y_deg_s + (1.0 - a) * self._x_deg_s

    def voltage(self) -> float:
        """Output voltage at ``clock.now()`` (ratiometric, clamped at +/-range and the rails)."""
        if self._missing:
            return 0.0
        if self._stuck_v is not None:
            return self._stuck_v
        return self._live_voltage()

    def voltage_at(self, t_s: float) -> float:
        """What :meth:`voltage` returned, or will return, at ``t_s``.

        Exact for ``t_s`` from the last state change (step or fault switch, see
        :meth:`add_change_listener`) up to the next one; the input is held.
        """
        if self._missing:
            return 0.0
        if self._stuck_v is not None:
            return self._stuck_v
        return self._live_voltage(t_s)

    def _live_voltage(self, now_s: float | None = None) -> float:
        if self._saturated:
            rate = self.range_deg_s
        else:  # rate_deg_s() inlined: every ADC conversion and CAN frame comes through here
            dt = (self._clock.now() if now_s is None else now_s) - self._t_last
            if dt <= 0:
                rate = self._y_deg_s
            else:
                a = math.exp(-dt / self.tau_s)
                rate = a * self._y_deg_s + (1.0 - a) * self._x_deg_s
        rate = max(-self.range_deg_s, min(self.range_deg_s, rate))
        scale = self.scale_v_per_deg_s * self.supply_v / 5.0
        volts = self.supply_v / 2.0 + self.mounting_sign * scale * rate
        return max(0.0, min(self.supply_v, volts))

    @property
    def output_noise_std_deg_s(self) -> float:
        """Expected standard deviation of the output noise: density * sqrt(pi/2 * f_c)."""
        return self.noise_density_deg_s_rthz * math.sqrt(math.pi / 2.0 * self.bandwidth_hz)

    def close(self) -> None:
        self._timer.cancel()
