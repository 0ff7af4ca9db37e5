"""The bridge's step for N filters at once: recorded :class:`TickInputs` into one :class:`BatchedIKF`.

:meth:`NavigationBridge.step` for each mode's filter is, per tick::

    no increment, or t1 <= t0        hold: no filter step (the record repeats the last estimate)
    else                             dt = t1 - t0; gap = t0 - (t1 of the last fused increment), when > 0
                                     filter.step_accounted(t1, dt, d_left, d_right, dpsi | None,
                                                           compass heading | None, gap_s=gap,
                                                           its bearing and read time)

:class:`BatchedStepper` does exactly that with one :class:`BatchedIKF` of N noise
settings, and :func:`batched_filters` builds it as ``Station.apply_startup`` builds
the bridge's filters (the config's filter section, the start-up calibration, the
gyro-bias prior of the standstill null), so that a setting equal to the config's
reproduces the replay's own filter (tests/test_tune.py checks it to 1e-12).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from firmware_bridge.config import BridgeConfig
from firmware_bridge.estimation.batched import BatchedIKF
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.assembly import filter_config_from
from firmware_bridge.runtime.startup import StartupCalibration
from firmware_bridge.runtime.tick_inputs import TickInputs

__all__ = ["BatchedStepper", "batched_filters"]


def batched_filters(cfg: BridgeConfig, mode: str, noises: Sequence[NoiseConfig],
                    startup: StartupCalibration | None) -> BatchedIKF:
    """One filter per setting, started as the station starts its filters."""
    fc = filter_config_from(cfg, mode)
    calibration = startup.calibration if startup is not None else None
    f = BatchedIKF(len(noises), fc, calibration=calibration, noise=list(noises))
    if startup is not None and startup.gyro_bias_prior is not None:
        f.set_gyro_bias_prior(*startup.gyro_bias_prior)
    return f


class BatchedStepper:
    """Steps a :class:`BatchedIKF` on recorded tick inputs with the bridge's semantics."""

    def __init__(self, filters: BatchedIKF) -> None:
        self.filters = filters
        self._last_fused_t1_s: float | None = None
        self.fused = self.held = self.encoder_gaps = 0

    def step(self, inputs: TickInputs) -> tuple[np.ndarray, np.ndarray] | None:
        """The update codes of A and B per filter, or None for a held tick (no filter step)."""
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
        comp = inputs.compass  # its bearing and read time: ogc's compass noise (as NavigationBridge.step)
        bearing, read_t = (None, None) if comp is None else (comp.bearing_deg, comp.t_s)
        return self.filters.step_accounted(inc.t1_s, inc.t1_s - inc.t0_s, inc.d_left_m, inc.d_right_m,
                                           inputs.dpsi_rad, inputs.heading_rad, gap_s=gap_s,
                                           compass_bearing_deg=bearing, compass_t_s=read_t)
