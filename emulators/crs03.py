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

Stepped or lazy (``lazy``): by default each internal step is a clock event
(``call_every(1/internal_rate_hz)``), which a lockstep simulation needs (its
random streams and event order are pinned). With ``lazy=True`` there is no
event: the steps are computed when the output is asked for, in one go, on the
very same grid and with the very same draws::

    step k at  t_k = t_0 + k * period        (integer ns, as call_every puts them)
    y_k     = a_k y_(k-1) + (1 - a_k) x_(k-1)      a_k = exp(-(t_k - t_(k-1)) / tau)
    drift_k = drift_(k-1) + drift_density * sqrt(t_k - t_(k-1)) * n      (n ~ N(0, 1), if drift > 0)
    x_k     = deg(rate_at(t_k) * (1 + scale_error) + bias + drift_k) + sigma * n'

so for the same seed and a ``rate_at(t)`` that returns what the stepped
model's ``true_rate_rad_s()`` returns at ``t``, both emit the same voltages
(tests/test_crs03_lazy.py). A real-time rig uses it: 200 clock events a
second cost more CPU than the arithmetic they run (a timed thread wake-up is
20-40 us). The last ``history_steps`` step states are kept, so
:meth:`voltage_at` stays exact for instants up to that far back even after a
later read has computed past them; a catch-up over more than
``max_catchup_s`` (nobody read for that long) restarts settled
``settle_s`` before the read instead of computing every step (the filter forgets
in a few ``tau``; the drift walk takes one draw for the skipped span).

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
import threading
from collections import deque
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
                 seed: int = 0, internal_rate_hz: float = 1000.0, lazy: bool = False,
                 rate_at: Callable[[float], float] | None = None, history_steps: int = 64,
                 max_catchup_s: float = 2.0) -> None:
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
        if lazy and rate_at is None:
            raise ValueError("lazy stepping needs rate_at(t_s): the true rate at a step instant in the past")
        if history_steps < 1:
            raise ValueError(f"history_steps must be >= 1, got {history_steps}")
        self._true_rate = true_rate_rad_s
        self._rate_at = rate_at
        self.lazy = bool(lazy)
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
        #: called just before the output's state changes (a step of the stepped model, a fault
        #: switch): lets a reader that samples lazily (the ADS1115 emulator) take its samples due
        #: before it (a lazy model's steps need no call: voltage_at covers its recent past)
        self._change_listeners: list[Callable[[], None]] = []
        self._saturated = False
        self._missing = False
        self._stuck_v: float | None = None
        self._t_last = clock.now()
        self._x_deg_s = self._input_deg_s(noise=True, t_s=self._t_last if self.lazy else None)  # held over the step
        self._y_deg_s = self._x_deg_s  # start settled
        self._timer = None
        # lazy stepping: the next step's instant (ns), recent step states (t_s, y, x), a lock for readers
        self._period_ns = int(round(self.period_s * 1e9))
        self._next_ns = clock.now_ns() + self._period_ns
        self._max_catchup_steps = max(int(max_catchup_s / self.period_s), 1)
        self._settle_steps = max(int(10.0 * self.tau_s / self.period_s) + 1, 1)
        self._history: deque[tuple[float, float, float]] = deque(maxlen=history_steps)
        self._history.append((self._t_last, self._y_deg_s, self._x_deg_s))
        self._lazy_lock = threading.Lock()
        if not self.lazy:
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
        the last one, which is what a lazily sampling reader needs. A lazy model
        calls it on fault switches only: its :meth:`voltage_at` is exact for any
        instant within its step history, whenever the steps were computed.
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

    def _input_deg_s(self, *, noise: bool, t_s: float | None = None) -> float:
        true = self._true_rate() if t_s is None else self._rate_at(t_s)  # type: ignore[misc]
        rate = true * (1.0 + self.scale_error) + self.bias_rad_s + self.drift_rad_s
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

    # -- lazy stepping ------------------------------------------------------------
    def _advance_to_ns(self, t_ns: int) -> None:
        """Lazy mode: compute every step due at or before ``t_ns`` (see the module docstring)."""
        next_ns = self._next_ns
        if next_ns > t_ns:
            return
        period_ns = self._period_ns
        pending = (t_ns - next_ns) // period_ns + 1
        if pending > self._max_catchup_steps:  # nobody read for long: restart settled, close to t_ns
            skip = pending - self._settle_steps
            t_skip_s = (next_ns + (skip - 1) * period_ns) / 1e9
            if self.bias_drift_rad_s_per_s > 0:
                self.drift_rad_s += (self.bias_drift_rad_s_per_s * math.sqrt(t_skip_s - self._t_last)
                                     * self._standard_normal())
            self._t_last = t_skip_s
            self._x_deg_s = self._input_deg_s(noise=True, t_s=t_skip_s)
            self._y_deg_s = self._x_deg_s
            self._history.append((t_skip_s, self._y_deg_s, self._x_deg_s))
            next_ns += skip * period_ns
        period_s, a_nominal, tau_s = self.period_s, self._a, self.tau_s
        drift_density = self.bias_drift_rad_s_per_s
        history = self._history
        while next_ns <= t_ns:
            now = next_ns / 1e9
            dt = now - self._t_last
            a = a_nominal if abs(dt - period_s) < 1e-12 else math.exp(-dt / tau_s)
            self._y_deg_s = a * self._y_deg_s + (1.0 - a) * self._x_deg_s
            if drift_density > 0:
                self.drift_rad_s += drift_density * math.sqrt(dt) * self._standard_normal()
            self._t_last = now
            self._x_deg_s = self._input_deg_s(noise=True, t_s=now)
            history.append((now, self._y_deg_s, self._x_deg_s))
            next_ns += period_ns
        self._next_ns = next_ns

    def _state_at(self, t_s: float) -> tuple[float, float, float]:
        """Lazy mode: the step state ``(t_k, y_k, x_k)`` in force at ``t_s`` (computing steps up to it)."""
        self._advance_to_ns(int(round(t_s * 1e9)))
        if t_s >= self._t_last:
            return self._t_last, self._y_deg_s, self._x_deg_s
        history = self._history
        for i in range(len(history) - 1, -1, -1):  # a read of the recent past: a few entries back
            if history[i][0] <= t_s:
                return history[i]
        return history[0]  # older than the history: the oldest state kept (an approximation)

    def _filtered_deg_s(self, t_s: float) -> float:
        if self.lazy:
            with self._lazy_lock:
                t_last, y, x = self._state_at(t_s)
        else:
            t_last, y, x = self._t_last, self._y_deg_s, self._x_deg_s
        dt = t_s - t_last
        if dt <= 0:
            return y
        a = math.exp(-dt / self.tau_s)
        return a * y + (1.0 - a) * x

    def rate_deg_s(self) -> float:
        """The filtered rate (deg/s, about the sensor axis) at ``clock.now()``, before clamping."""
        return self._filtered_deg_s(self._clock.now())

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
        elif self.lazy:
            rate = self._filtered_deg_s(self._clock.now() if now_s is None else now_s)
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
        if self._timer is not None:
            self._timer.cancel()
