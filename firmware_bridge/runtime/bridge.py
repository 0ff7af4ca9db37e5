"""The tick: encoder increments + gyro integral + fresh compass -> filters -> sinks.

One :class:`NavigationBridge` per run. Its :meth:`tick` is what the
fixed-rate scheduler calls (on its real thread on the robot, or as a periodic
event of the simulated clock); it never touches a device, only the feeds that
the readers fill::

    inc   = encoders.take()                          increments since the last tick, over [t0, t1]
    dpsi  = gyro.integrate(t0, t1)                    same interval, trapezoid, ends interpolated
    comp  = compass.take_fresh(now)                   newest unused reading younger than stale_after_s
    for each filter: step(t1, t1 - t0, dl, dr, dpsi | None, comp.heading | None)
    sinks.emit(record)                                one record per tick and mode, never blocking

With an accelerometer (``accel``, an :class:`~firmware_bridge.runtime.accel_feed.AccelFeed`), the
inputs also carry its integrals over the increment's interval (``TickInputs.accel``) while it is
``ok``; update C of modes ``oga`` and ``ogca`` uses them (:mod:`firmware_bridge.estimation.accel_update`).

Degraded operation: when the gyro is stale or stuck, update A is skipped (``dpsi`` None);
when the compass is stale or stuck, update B is skipped; when the encoders are
stuck (:mod:`firmware_bridge.runtime.watchdogs`) the pose is held; when the robot link is lost no
increments arrive, the pose is held and the record is marked ``valid: false``.
The filters step through ``step_accounted``: an increment that starts after the
previous one ended (the encoder reference was reset after a lost link: the
motion in between is lost, counted in ``encoder_gaps``) and a rejected update A
add to the pose covariance what they left unobserved (:mod:`firmware_bridge.estimation.unobserved`).
Each change of a device's health is logged once and shown in :meth:`status`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from firmware_bridge.runtime.accel_feed import AccelFeed, AccelIncrement
from firmware_bridge.runtime.feeds import CompassFeed, EncoderFeed, GyroFeed
from firmware_bridge.runtime.scheduler import Tick
from firmware_bridge.runtime.sinks import SinkSet
from firmware_bridge.runtime.tick_inputs import TickInputs
from firmware_bridge.runtime.timing import TimingStats

log = logging.getLogger(__name__)

__all__ = ["NavigationBridge", "BridgeLimits", "record_from_result"]


@dataclass(frozen=True)
class BridgeLimits:
    gyro_stale_after_s: float = 0.2
    compass_stale_after_s: float = 0.5
    gyro_hold_max_s: float = 0.03  # an interval end at most this far past the newest gyro sample is held
    max_interval_s: float = 1.0  # encoder intervals longer than this (after a gap) are not fused
    encoder_stale_after_s: float = 0.5  # encoder packets come at 10 Hz (SIP cycle): 5 missed is stale
    accel_stale_after_s: float = 0.5


def _num(v: Any) -> float | None:
    return None if v is None else float(v)


def record_from_result(result: Any, *, tick: int, mode: str, link: str, health: Mapping[str, str],
                       valid: bool, compass_on: bool = True) -> dict[str, Any]:
    """The JSON-lines record of one tick (schema in the README and :mod:`firmware_bridge.runtime.sinks`).

    Plain Python values only (the filter's numpy scalars become floats), so that equal records
    have equal ``repr`` (the capture's per-tick digest, :func:`~firmware_bridge.runtime.tick_inputs.records_digest`).
    """
    r = result
    return {
        "t": float(r.t_s),
        "tick": tick,
        "mode": mode,
        "x_m": float(r.x_m),
        "y_m": float(r.y_m),
        "theta_rad": float(r.theta_rad),
        "cov": [[float(v) for v in row] for row in r.cov_pose],
        "valid": bool(valid and r.valid),
        # the five parameters, and a mode's block states after them (ogcd: the compass deviation, dev_b_rad ...)
        "calib": {"eps_r": float(r.eps_r), "eps_l": float(r.eps_l), "b_m": float(r.b_m), "eps_g": float(r.eps_g),
                  "bias_g_rad_s": float(r.bias_g_rad_s), **{k: float(v) for k, v in r.extra.items()}},
        "calib_sigma": {"eps_r": float(r.sigma_eps_r), "eps_l": float(r.sigma_eps_l), "b_m": float(r.sigma_b_m),
                        "eps_g": float(r.sigma_eps_g), "bias_g_rad_s": float(r.sigma_bias_g_rad_s),
                        **{k: float(v) for k, v in r.extra_sigma.items()}},
        "updates": dict(r.updates),
        "nis": {k: _num(v) for k, v in r.nis.items()},
        "compass_state": r.compass_state if compass_on else "off",
        "link": link,
        "health": dict(health),
    }


@dataclass
class _Health:
    state: dict[str, str] = field(default_factory=lambda: {"robot": "starting", "encoders": "starting",
                                                           "gyro": "starting", "compass": "starting"})
    changes: int = 0

    def set(self, device: str, state: str, detail: str = "") -> None:
        old = self.state.get(device)
        if old != state:
            self.state[device] = state
            self.changes += 1
            level = logging.INFO if state == "ok" else logging.WARNING
            log.log(level, "%s: %s -> %s%s", device, old, state, f" ({detail})" if detail else "")


class NavigationBridge:
    """Feeds in, estimates out, one call of :meth:`tick` per scheduler tick."""

    def __init__(self, *, clock: Any, filters: Mapping[str, Any], encoders: EncoderFeed,
                 gyro: GyroFeed | None = None, compass: CompassFeed | None = None,
                 sinks: SinkSet | None = None, limits: BridgeLimits | None = None,
                 link_state: Callable[[], str] = lambda: "connected",
                 on_record: Callable[[dict[str, Any]], None] | None = None,
                 timing: TimingStats | None = None, accel: AccelFeed | None = None) -> None:
        if not filters:
            raise ValueError("at least one filter is needed")
        self.clock = clock
        self.filters = dict(filters)
        self.encoders = encoders
        self.gyro = gyro
        self.compass = compass
        self.sinks = sinks
        self.limits = limits or BridgeLimits()
        self.link_state = link_state
        self.on_record = on_record
        #: called once per tick after the filters stepped, with its inputs and records (captures record them)
        self.tick_listeners: list[Callable[[TickInputs, list[dict[str, Any]]], None]] = []
        self.timing = timing or TimingStats()
        self.health = _Health()
        self.last_records: dict[str, dict[str, Any]] = {}
        self.counts = {"ticks": 0, "fused": 0, "held": 0, "long_intervals": 0, "gyro_incomplete": 0,
                       "compass_stuck": 0, "encoders_stuck": 0, "encoder_gaps": 0}
        self._last_t = clock.now()
        self._last_fused_t1_s: float | None = None
        if gyro is None:
            self.health.state["gyro"] = "off"
        if compass is None:
            self.health.state["compass"] = "off"
        self.accel = accel  # health key "accel" only with an accelerometer (records stay as they were without)
        if accel is not None:
            self.health.state["accel"] = "starting"

    # -- per-device health ----------------------------------------------------------
    def _update_health(self, now: float, link: str) -> None:
        """Each device's state. Never ``ok`` for a device that has produced nothing (``waiting``); a
        disabled device is ``off``; ``stale`` when its newest sample is older than its limit."""
        self.health.set("robot", "ok" if link == "connected" else link)
        for name, feed, limit in (("encoders", self.encoders, self.limits.encoder_stale_after_s),
                                  ("gyro", self.gyro, self.limits.gyro_stale_after_s),
                                  ("compass", self.compass, self.limits.compass_stale_after_s),
                                  ("accel", self.accel, self.limits.accel_stale_after_s)):
            if feed is None:
                continue
            last = feed.last_arrival_s
            if last is None:
                self.health.set(name, "waiting")
            elif now - last > limit:
                self.health.set(name, "stale", f"no sample for {now - last:.2f} s")
            elif feed.stuck is not None and feed.stuck.stuck:
                self.health.set(name, "stuck", f"{feed.stuck.run} identical readings")
            else:
                self.health.set(name, "ok")

    # -- the tick ---------------------------------------------------------------------
    def tick(self, tick: Tick) -> None:
        """The scheduler's call: :meth:`gather` the tick's inputs from the feeds, then :meth:`step`."""
        inputs = self.gather(tick)
        inc = inputs.increment
        self.step(inputs)
        if inc is not None and inc.t1_s > inc.t0_s:
            self.timing.latency_s.add(max(0.0, self.clock.now() - inc.arrived_s))

    def gather(self, tick: Tick) -> TickInputs:
        """Take what the feeds hold for this tick (the only half that touches them)."""
        now = self.clock.now()
        link = self.link_state()
        self._update_health(now, link)
        health = self.health.state
        if health.get("encoders") == "stuck":
            # frozen counters while the gyro turns: hold the pose. Nothing is taken, so the reference
            # stays at the last packet before: once the counters move again, the motion made meanwhile
            # is fused as one increment with the gyro integral over the same interval.
            inc = None
        else:
            inc = self.encoders.take()
        compass = None
        if self.compass is not None:
            compass = self.compass.take_fresh(now, self.limits.compass_stale_after_s)
        if compass is not None and health.get("compass") == "stuck":
            compass = None  # a frozen compass is not fused (update B skipped)
        dpsi = acc = None
        if inc is not None and inc.t1_s > inc.t0_s:
            dpsi = self.gyro_increment(inc.t0_s, inc.t1_s)
            if self.accel is not None:
                acc = self.accel_increment(inc.t0_s, inc.t1_s)
        return TickInputs(index=tick.index, now_s=now, link=link, health=dict(sorted(health.items())),
                          increment=inc, dpsi_rad=None if dpsi is None else float(dpsi), gyro_samples=self.gyro.received if self.gyro is not None else 0,
                          compass=compass, accel=acc)

    def step(self, inputs: TickInputs) -> list[dict[str, Any]]:
        """Step every filter on ``inputs`` and emit one record per mode; returns the records.

        Deterministic in ``inputs`` and the bridge's own history of steps: a replay that
        feeds the recorded inputs of a run, in order, gets that run's records.
        """
        self.counts["ticks"] += 1
        health = inputs.health
        for device, state in health.items():
            self.health.set(device, state)
        if health.get("encoders") == "stuck":
            self.counts["encoders_stuck"] += 1
        if health.get("compass") == "stuck":
            self.counts["compass_stuck"] += 1  # ticks with a frozen compass (never fused)
        inc = inputs.increment
        if inc is None or not inc.t1_s > inc.t0_s:
            records = self._emit_held(inputs)
            self._notify(inputs, records)
            return records
        dt = inc.t1_s - inc.t0_s
        if dt > self.limits.max_interval_s:
            # after a link gap: the increment is real motion but no gyro interval can be trusted over it
            self.counts["long_intervals"] += 1
        self.counts["fused"] += 1
        link_ok = inputs.link == "connected"
        # motion between the last fused increment and this one's start never reaches the filters
        # (the encoder reference was reset after a lost link): they add its bound to P
        last_t1 = self._last_fused_t1_s
        gap_s = inc.t0_s - last_t1 if last_t1 is not None and inc.t0_s > last_t1 else 0.0
        if gap_s > 0.0:
            self.counts["encoder_gaps"] += 1
        self._last_fused_t1_s = inc.t1_s
        heading = inputs.heading_rad
        comp = inputs.compass  # its bearing and read time serve ogcd's deviation model (ikf.py)
        bearing, read_t = (None, None) if comp is None else (comp.bearing_deg, comp.t_s)
        records = []
        for mode, f in self.filters.items():
            result = f.step_accounted(inc.t1_s, dt, inc.d_left_m, inc.d_right_m, inputs.dpsi_rad, heading,
                                      gap_s=gap_s, compass_bearing_deg=bearing, compass_t_s=read_t,
                                      accel=inputs.accel)
            rec = record_from_result(result, tick=inputs.index, mode=mode, link=inputs.link, health=health,
                                     valid=link_ok, compass_on=self.compass is not None)
            records.append(rec)
            self._out(mode, rec)
        self._notify(inputs, records)
        return records

    def _notify(self, inputs: TickInputs, records: list[dict[str, Any]]) -> None:
        for fn in self.tick_listeners:
            fn(inputs, records)

    def gyro_increment(self, t0: float, t1: float) -> float | None:
        """The gyro's rotation over [t0, t1], or None when it cannot be trusted (stale, incomplete)."""
        if self.gyro is None or self.health.state.get("gyro") != "ok":
            return None
        g = self.gyro.integrate(t0, t1)
        if g.complete:
            return g.dpsi_rad
        # the newest sample's instant (its read time less the gyro chain's delay, feeds.GyroFeed)
        last = self.gyro.last_signal_s
        if last is not None and g.n_samples > 0 and t1 - last <= self.limits.gyro_hold_max_s \
                and g.gap_s <= self.limits.gyro_hold_max_s + (t1 - t0) / max(g.n_samples, 1):
            return g.dpsi_rad  # the interval's end is a few ms past the newest sample: rate held
        self.counts["gyro_incomplete"] += 1
        return None

    def accel_increment(self, t0: float, t1: float) -> AccelIncrement | None:
        """The accelerometer over [t0, t1], or None when there is none or it is not ``ok`` (stale, stuck)."""
        if self.accel is None or self.health.state.get("accel") != "ok":
            return None
        return self.accel.integrate(t0, t1)

    def _emit_held(self, inputs: TickInputs) -> list[dict[str, Any]]:
        """No new encoder packet this tick: repeat the last estimate of each mode, at the tick's instant."""
        self.counts["held"] += 1
        now, link, health = inputs.now_s, inputs.link, inputs.health
        compass_on = self.compass is not None
        for mode, f in self.filters.items():
            if mode not in self.last_records:  # nothing fused yet: the filter's initial state
                names = f.update_names  # A, B; and C in oga and ogca
                result = f.result(now, dict.fromkeys(names, "skipped"), dict.fromkeys(names))
                self.last_records[mode] = record_from_result(result, tick=inputs.index, mode=mode, link=link,
                                                             health=health, valid=False, compass_on=compass_on)
        records = []
        for mode, rec in self.last_records.items():
            held = dict(rec)
            held["t"] = now
            held["tick"] = inputs.index
            held["updates"] = dict.fromkeys(rec["updates"], "skipped")
            held["nis"] = dict.fromkeys(rec["nis"])
            held["link"] = link
            held["health"] = dict(health)
            held["valid"] = bool(rec["valid"] and link == "connected" and health.get("encoders") != "stuck")
            records.append(held)
            self._out(mode, held, remember=False)
        return records

    def _out(self, mode: str, rec: dict[str, Any], *, remember: bool = True) -> None:
        if remember:
            self.last_records[mode] = rec
        if self.on_record is not None:
            self.on_record(rec)
        if self.sinks is not None:
            self.sinks.emit(rec)

    def status(self) -> dict[str, Any]:
        out: dict[str, Any] = {"health": dict(self.health.state), "counts": dict(self.counts)}
        for mode, rec in self.last_records.items():
            out.setdefault("estimate", {})[mode] = {k: rec[k] for k in ("t", "x_m", "y_m", "theta_rad", "valid")}
        for name, feed in (("encoders", self.encoders), ("gyro", self.gyro), ("compass", self.compass),
                           ("accel", self.accel)):
            if feed is not None:
                age = None if feed.last_arrival_s is None else self.clock.now() - feed.last_arrival_s
                out.setdefault("feeds", {})[name] = {"received": feed.received,
                                                     "age_s": None if age is None or not math.isfinite(age) else age}
        return out
