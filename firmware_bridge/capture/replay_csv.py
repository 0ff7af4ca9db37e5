"""Replay a decoded sensor log (CSV, :mod:`firmware_bridge.capture.export`) through the bridge.

A sensor log holds samples, not bytes: they go straight into the feeds, and the
bridge and filters are the station's own
(:func:`~firmware_bridge.runtime.assembly.build_filters`). No ticks are recorded
in a log: they run at ``rate_hz`` (else the log's ``# rate_hz``, else the
config's), from the log's ``# tick_t0_s`` (unless ``rate_hz`` is given) or one
period after the first row. A row at a tick's instant counts as arrived before
that tick. ``# wheelbase_m`` overrides the config's nominal wheelbase. A log with
accelerometer columns feeds them to an :class:`~firmware_bridge.runtime.accel_feed.AccelFeed`
(each sample at its stamp less half an output data period of ``[accel] rate_hz``, as the
station's), which modes ``oga`` and ``ogca`` need; the lever arm is the config's.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_bridge.capture.export import read_sensor_csv
from firmware_bridge.capture.replay_result import ReplayResult
from firmware_bridge.config import ACCEL_MODES, BridgeConfig
from firmware_bridge.devices.gyro_integrator import GyroIntegrator
from firmware_bridge.devices.samples import AccelSample, CompassSample, EncoderSample, GyroSample
from firmware_bridge.errors import CaptureError
from firmware_bridge.runtime.accel_feed import AccelFeed, default_accel_delay_s
from firmware_bridge.runtime.assembly import build_filters
from firmware_bridge.runtime.bridge import BridgeLimits, NavigationBridge
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.feeds import CompassFeed, EncoderFeed, GyroFeed
from firmware_bridge.runtime.scheduler import Tick

__all__ = ["replay_sensor_log"]


def _advance_to(clock: SimClock, t_ns: int) -> None:
    if t_ns > clock.now_ns():
        clock.advance_ns(t_ns - clock.now_ns())


def replay_sensor_log(path: str | Path, cfg: BridgeConfig, *, modes: list[str] | None = None,
                      rate_hz: float | None = None,
                      on_record: Callable[[dict[str, Any]], None] | None = None,
                      realtime: bool = False) -> ReplayResult:
    """Replay the sensor log at ``path`` (see the module docstring) and return the result."""
    meta, rows = read_sensor_csv(path)
    res = ReplayResult(recomputed=True)
    if "wheelbase_m" in meta:
        cfg = cfg.replace(robot=dataclasses.replace(cfg.robot, wheelbase_m=meta["wheelbase_m"]))
    else:
        res.warnings.append(f"{path}: no '# wheelbase_m=' line; using the config's {cfg.robot.wheelbase_m} m")
    rate = rate_hz or meta.get("rate_hz") or cfg.scheduler.rate_hz
    if not 0 < rate <= 100:
        raise CaptureError(f"tick rate {rate} Hz outside (0, 100]", path=str(path))
    period = 1.0 / rate
    if not rows:
        res.warnings.append(f"{path}: no rows")
        return res
    t0_s = meta["tick_t0_s"] if "tick_t0_s" in meta and rate_hz is None else rows[0].t_s + period
    # tick instants in integer ns, as the scheduler's clock makes them: t0 + k * period
    t0_ns, period_ns = round(t0_s * 1e9), round(period * 1e9)
    t_tick = t0_ns / 1e9
    clock = SimClock()
    encoders = EncoderFeed()
    gyro = GyroFeed(GyroIntegrator(max_gap_s=cfg.gyro.stale_after_s))
    compass = CompassFeed()
    mode_list = list(modes or [cfg.filter.mode])
    accel: AccelFeed | None = None
    if any(r.accel_x_m_s2 is not None for r in rows):
        accel = AccelFeed(delay_s=default_accel_delay_s(cfg.accel.rate_hz))
    elif any(m in ACCEL_MODES for m in mode_list):
        raise CaptureError(f"mode {next(m for m in mode_list if m in ACCEL_MODES)} needs the accelerometer, and "
                           "this log has no accel_x_m_s2,accel_y_m_s2 values", path=str(path))
    if accel is not None and not cfg.accel.enabled:  # the lever arm and rate are the config's
        cfg = cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True))
    filters = build_filters(cfg, mode_list)
    bias_sigma = meta.get("gyro_bias_sigma_rad_s")
    if bias_sigma is not None and bias_sigma > 0:  # the gyro null was measured at standstill before the log
        for f in filters.values():
            f.set_gyro_bias_prior(0.0, max(float(bias_sigma) ** 2, 1e-18))  # (1e-9 rad/s: a sigma that small is 0)
    limits = BridgeLimits(gyro_stale_after_s=cfg.gyro.stale_after_s, compass_stale_after_s=cfg.compass.stale_after_s,
                          accel_stale_after_s=cfg.accel.stale_after_s)

    def out(rec: dict[str, Any]) -> None:
        res.records += 1
        res.final[rec["mode"]] = rec
        if on_record is not None:
            on_record(rec)

    bridge = NavigationBridge(clock=clock, filters=filters, encoders=encoders, gyro=gyro, compass=compass,
                              limits=limits, on_record=out, accel=accel)
    tpm = cfg.robot.ticks_per_mm * 1000.0
    offset = meta.get("compass_offset_deg")
    n_enc = n_gyro = n_comp = n_acc = 0
    wall0 = time.perf_counter()
    i, index = 0, 0
    t_first = rows[0].t_s
    while i < len(rows):
        while i < len(rows) and rows[i].t_s < t_tick:
            r = rows[i]
            _advance_to(clock, round(r.t_s * 1e9))
            if r.left_m is not None and r.right_m is not None:
                n_enc += 1
                encoders.push(EncoderSample(r.t_s, round(r.left_m * tpm), round(r.right_m * tpm),
                                            r.left_m, r.right_m, n_enc))
            if r.gyro_rad_s is not None:
                n_gyro += 1
                gyro.push(GyroSample(r.t_s, r.gyro_rad_s, 0, n_gyro, "csv"))
            if r.compass_deg is not None:
                if offset is None:
                    offset = r.compass_deg
                n_comp += 1
                heading = math.remainder(math.radians(offset - r.compass_deg), math.tau)
                compass.push(CompassSample(r.t_s, r.compass_deg, heading, n_comp))
            if accel is not None and r.accel_x_m_s2 is not None and r.accel_y_m_s2 is not None:
                n_acc += 1
                accel.push(AccelSample(r.t_s, r.accel_x_m_s2, r.accel_y_m_s2, 0.0, (0, 0, 0), n_acc))
            i += 1
        if realtime:
            ahead = (t_tick - t_first) - (time.perf_counter() - wall0)
            if ahead > 0:
                time.sleep(ahead)
        _advance_to(clock, t0_ns + index * period_ns)  # the tick's instant, as the scheduler's clock has it
        try:
            bridge.tick(Tick(index, t_tick, t_tick, period))
        except (ValueError, ArithmeticError) as exc:  # readings inside the columns' limits the filter still refused
            raise CaptureError(f"the filter refused the log's readings at t = {t_tick:.3f} s (after data row "
                               f"{i}): {exc}", path=str(path)) from None
        index += 1
        res.ticks += 1
        if res.first_tick_s is None:
            res.first_tick_s = t_tick
        t_tick = (t0_ns + index * period_ns) / 1e9
    res.wall_s = time.perf_counter() - wall0
    res.duration_s = rows[-1].t_s - rows[0].t_s
    return res
