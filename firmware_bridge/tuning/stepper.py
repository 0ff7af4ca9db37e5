"""The bridge's step for N filters at once: recorded :class:`TickInputs` into N noise settings.

:meth:`NavigationBridge.step` for each mode's filter is, per tick::

    no increment, or t1 <= t0        hold: no filter step (the record repeats the last estimate)
    else                             dt = t1 - t0; gap = t0 - (t1 of the last fused increment), when > 0
                                     filter.step_accounted(t1, dt, d_left, d_right, dpsi | None,
                                                           compass heading | None, gap_s=gap,
                                                           its bearing and read time, accel)

Two steppers do exactly that, with one interface (``step`` returns the update codes
of A and B per filter in the batched filter's ``UPDATE_CODES``, or None for a held
tick; ``last_nis_a``, ``last_nis_b``, ``last_innovation_b`` are (N,) arrays, NaN
where the update was off or skipped, the value where it was applied, rejected or
reset):

* :class:`BatchedStepper`: one :class:`BatchedIKF` of N settings (the nine-state
  modes; vectorised over N);
* :class:`FilterStepper`: N :class:`IndirectKalmanFilter`, each stepped through its
  own ``step_accounted`` (any mode, block states included; the cost of N single
  filters).

:func:`stepper_for` picks the batched one when the mode's state layout
(``ikf.layout_for``) has no blocks, the per-filter one when it has. Both are built
as ``Station.apply_startup`` builds the bridge's filters (the config's filter
section, the start-up calibration, the gyro-bias prior of the standstill null), so
that a setting equal to the config's reproduces the replay's own filter
(tests/test_tune.py checks it to 1e-12).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from firmware_bridge.config import BridgeConfig
from firmware_bridge.estimation.batched import UPDATE_CODES, BatchedIKF
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.ikf import IndirectKalmanFilter, layout_for
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.assembly import filter_config_from
from firmware_bridge.runtime.startup import StartupCalibration
from firmware_bridge.runtime.tick_inputs import TickInputs

__all__ = ["BatchedStepper", "FilterStepper", "batched_filters", "single_filters", "stepper_for"]

_CODE = {name: np.int8(i) for i, name in enumerate(UPDATE_CODES)}


def _calibration(startup: StartupCalibration | None) -> Calibration | None:
    return startup.calibration if startup is not None else None


def batched_filters(cfg: BridgeConfig, mode: str, noises: Sequence[NoiseConfig],
                    startup: StartupCalibration | None) -> BatchedIKF:
    """One filter per setting, started as the station starts its filters."""
    f = BatchedIKF(len(noises), filter_config_from(cfg, mode), calibration=_calibration(startup), noise=list(noises))
    if startup is not None:
        startup.prime([f])
    return f


def single_filters(cfg: BridgeConfig, mode: str, noises: Sequence[NoiseConfig],
                   startup: StartupCalibration | None) -> list[IndirectKalmanFilter]:
    """One :class:`IndirectKalmanFilter` per setting, started as the station starts its filters."""
    fc, calibration = filter_config_from(cfg, mode), _calibration(startup)
    out = [IndirectKalmanFilter(dataclasses.replace(fc, noise=nz), calibration=calibration) for nz in noises]
    if startup is not None:
        startup.prime(out)
    return out


def stepper_for(cfg: BridgeConfig, mode: str, noises: Sequence[NoiseConfig],
                startup: StartupCalibration | None) -> BatchedStepper | FilterStepper:
    """The batched stepper when ``mode``'s state layout is the nine states, else the per-filter one
    (decided by ``layout_for(...).extended``, not by the mode's name)."""
    if layout_for(filter_config_from(cfg, mode), _calibration(startup)).extended:
        return FilterStepper(single_filters(cfg, mode, noises, startup))
    return BatchedStepper(batched_filters(cfg, mode, noises, startup))


class _BridgeTicks:
    """The bridge's choice per tick: hold, or fuse with the encoder gap before the increment."""

    def __init__(self) -> None:
        self._last_fused_t1_s: float | None = None
        self.fused = self.held = self.encoder_gaps = 0

    def _gap_s(self, inputs: TickInputs) -> float | None:
        """None for a held tick; else the gap (s) between the last fused increment and this one."""
        inc = inputs.increment
        if inc is None or not inc.t1_s > inc.t0_s:
            self.held += 1
            return None
        self.fused += 1
        last = self._last_fused_t1_s
        gap_s = inc.t0_s - last if last is not None and inc.t0_s > last else 0.0
        if gap_s > 0.0:
            self.encoder_gaps += 1
        self._last_fused_t1_s = inc.t1_s
        return gap_s


class BatchedStepper(_BridgeTicks):
    """Steps a :class:`BatchedIKF` on recorded tick inputs with the bridge's semantics."""

    def __init__(self, filters: BatchedIKF) -> None:
        super().__init__()
        self.filters = filters
        self.n = filters.n

    @property
    def last_nis_a(self) -> np.ndarray:
        return self.filters.last_nis_a

    @property
    def last_nis_b(self) -> np.ndarray:
        return self.filters.last_nis_b

    @property
    def last_innovation_b(self) -> np.ndarray:
        return self.filters.last_innovation_b

    def step(self, inputs: TickInputs) -> tuple[np.ndarray, np.ndarray] | None:
        """The update codes of A and B per filter, or None for a held tick (no filter step)."""
        gap_s = self._gap_s(inputs)
        if gap_s is None:
            return None
        inc = inputs.increment
        comp = inputs.compass  # its bearing and read time: ogc's compass noise (as NavigationBridge.step)
        bearing, read_t = (None, None) if comp is None else (comp.bearing_deg, comp.t_s)
        return self.filters.step_accounted(inc.t1_s, inc.t1_s - inc.t0_s, inc.d_left_m, inc.d_right_m,
                                           inputs.dpsi_rad, inputs.heading_rad, gap_s=gap_s,
                                           compass_bearing_deg=bearing, compass_t_s=read_t)


class FilterStepper(_BridgeTicks):
    """Steps N :class:`IndirectKalmanFilter` on recorded tick inputs, each as ``NavigationBridge.step``
    steps its filter (``step_accounted``), with :class:`BatchedStepper`'s outputs."""

    def __init__(self, filters: Sequence[IndirectKalmanFilter]) -> None:
        super().__init__()
        if not filters:
            raise ValueError("at least one filter is needed")
        self.filters = list(filters)
        self.n = n = len(self.filters)
        nan = np.full(n, math.nan)
        nan.flags.writeable = False
        self.last_nis_a = self.last_nis_b = self.last_innovation_b = nan

    def step(self, inputs: TickInputs) -> tuple[np.ndarray, np.ndarray] | None:
        """The update codes of A and B per filter, or None for a held tick (no filter step)."""
        gap_s = self._gap_s(inputs)
        if gap_s is None:
            return None
        inc = inputs.increment
        t1, dt, dl, dr = inc.t1_s, inc.t1_s - inc.t0_s, inc.d_left_m, inc.d_right_m
        dpsi, heading, accel = inputs.dpsi_rad, inputs.heading_rad, inputs.accel
        comp = inputs.compass  # its bearing and read time serve ogc's compass noise and ogcd's deviation
        bearing, read_t = (None, None) if comp is None else (comp.bearing_deg, comp.t_s)
        n = self.n
        code_a = np.empty(n, dtype=np.int8)
        code_b = np.empty(n, dtype=np.int8)
        nis_a = np.empty(n)
        nis_b = np.empty(n)
        innovation_b = np.empty(n)
        nan = math.nan
        for i, f in enumerate(self.filters):
            r = f.step_accounted(t1, dt, dl, dr, dpsi, heading, gap_s=gap_s, compass_bearing_deg=bearing,
                                 compass_t_s=read_t, accel=accel)
            upd, nis = r.updates, r.nis
            code_a[i] = _CODE[upd["A"]]
            code_b[i] = _CODE[upd["B"]]
            v = nis["A"]
            nis_a[i] = nan if v is None else v
            v = nis["B"]
            nis_b[i] = nan if v is None else v
            innovation_b[i] = f.last_innovation_b_rad
        self.last_nis_a, self.last_nis_b, self.last_innovation_b = nis_a, nis_b, innovation_b
        return code_a, code_b
