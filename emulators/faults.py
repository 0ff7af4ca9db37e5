"""Fault campaigns: the emulators' fault switches flipped on a schedule, through the whole stack.

A :class:`Fault` is one named fault over ``[start_s, start_s + duration_s)``.
Each kind has one spec in :data:`FAULT_SPECS`: a :class:`SensorFault` says how it
is switched on and off in an :class:`~emulators.rig.EmulatedRig`, a
:class:`TransportFault` which transport fault windows
(:mod:`firmware_bridge.transport.faults`) it opens instead; both give its length
in the standard campaign and what the bridge should show while it lasts::

    compass_stuck    CMPS03 registers frozen             gyro_saturated  output pinned at +range
    compass_steel    steel near the robot (+45 deg)      gyro_stuck      output frozen
    compass_dead     NACK on every read                  gyro_missing    output reads 0 V
    encoders_missing no ENCODERpac sent                  encoders_frozen ENCODERpacs repeat one tick pair
    robot_watchdog   client bytes lost (watchdog trips)  link_lost       the robot cable pulled (instant)
    bump             heading kick + shove (instant)      i2c_errors      EIO on compass and ADC reads
    p2os_corrupt     bit flips on the P2OS receive side  p2os_split      1-byte reads, duplicated chunks
    i2c_garbage      corrupt / truncated / stalled I2C reads
    accel_stuck      ADXL345 codes frozen                  accel_dead      NACK on every transaction
    accel_garbage    random bytes on every ADXL345 read   (ACCEL_FAULT_SPECS: need [accel] enabled)

:func:`run_campaign` drives one route (lockstep, SimClock) with the faults and
once without, and reports per fault: the count (samples or ticks it touched),
what the bridge made of it (health states seen, updates skipped) and the
outcome (``recovered`` in how many seconds after the fault cleared, or
``degraded``), plus the final position error against the fault-free run. It
checks the invariants on every record as it goes: each record carries
``valid``; the pose covariance is symmetric positive definite; no reader or
tick raised (reader failures are logged by the station and counted here).
"""

from __future__ import annotations

import errno as _errno
import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from emulators.cmps03 import DisturbanceZone
from emulators.rig import EmulatedRig, RigOptions
from firmware_bridge.angles import wrap_pi
from firmware_bridge.config import BridgeConfig, default_config
from firmware_bridge.runtime.assembly import build_station
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.missions import make_mission
from firmware_bridge.runtime.simulate import accel_rig_options
from firmware_bridge.transport.faults import FaultSchedule, FaultTaps, FaultWindow

__all__ = ["Fault", "FaultSpec", "SensorFault", "TransportFault", "FAULT_SPECS", "FAULTS", "SENSOR_FAULTS",
           "ACCEL_FAULTS", "ACCEL_FAULT_SPECS", "ACCEL_CAMPAIGN", "TRANSPORT_FAULTS", "STANDARD_CAMPAIGN",
           "FaultCampaign", "CampaignResult", "run_campaign", "format_table", "run_soak", "consistency_summary"]

Switch = Callable[[EmulatedRig], None]


def _set(part: str, attr: str, on: Any, off: Any) -> tuple[Switch, Switch]:
    return (lambda rig: setattr(getattr(rig, part), attr, on), lambda rig: setattr(getattr(rig, part), attr, off))


def _steel_on(rig: EmulatedRig) -> None:
    x, y, _ = rig.truth_pose()
    rig.compass.position = lambda: (rig.world.x_m, rig.world.y_m)
    rig.compass.disturbance_zones = (DisturbanceZone((x, y), 1.5, 45.0),)


def _steel_off(rig: EmulatedRig) -> None:
    rig.compass.disturbance_zones = ()


def _frozen_on(rig: EmulatedRig) -> None:
    rig.pioneer.encoders_frozen = rig.pioneer.body.encoder_ticks()


def _deaf_on(rig: EmulatedRig) -> None:
    rig.pioneer.deaf_until_s = math.inf


def _i2c_errors_on(rig: EmulatedRig) -> None:
    rig.i2c.fail_next(0x60, _errno.EIO, 15)
    rig.i2c.fail_next(0x48, _errno.EIO, 60)


def _noop(rig: EmulatedRig) -> None:
    pass


@dataclass(frozen=True, slots=True)
class SensorFault:
    """A fault of an emulated device: ``on(rig)`` at its start, ``off(rig)`` at its end (a no-op for instant ones).

    ``duration_s`` is its length in the standard campaign; ``shows`` what the bridge
    should show while it lasts: ``(health device, states)``, or ``("A"|"B"|"AB", statuses)``
    of the updates, or ``("held", ...)`` (ticks with both updates skipped), or
    ``("watchdog", ...)`` (the emulated robot's watchdog stops).
    """

    name: str
    on: Switch
    off: Switch
    duration_s: float
    shows: tuple[str, tuple[str, ...]]

    def arm(self, campaign: FaultCampaign, fault: Fault) -> None:
        campaign.call_at(fault.start_s, fault, self.on, "on")
        campaign.call_at(fault.end_s, fault, self.off, "off")


@dataclass(frozen=True, slots=True)
class TransportFault:
    """A fault on a transport: fault windows ``(kind, probability, direction)`` opened on its schedule."""

    name: str
    transport: str  # "stream" | "i2c" | "can": the FaultTaps schedule it needs
    windows: tuple[tuple[str, float, str], ...]
    duration_s: float
    shows: tuple[str, tuple[str, ...]]

    def arm(self, campaign: FaultCampaign, fault: Fault) -> None:
        schedule = campaign.schedules.get(self.transport)
        if schedule is None:
            raise ValueError(f"{fault.name} needs a {self.transport} fault schedule (FaultTaps)")
        for kind, p, direction in self.windows:
            schedule.add(FaultWindow(kind, campaign.t0_s + fault.start_s, fault.duration_s, p, direction))


FaultSpec = SensorFault | TransportFault

#: every fault kind, one spec each, in the order of the standard campaign
FAULT_SPECS: tuple[FaultSpec, ...] = (
    SensorFault("compass_stuck", *_set("compass", "stuck", True, False), 5.0, ("compass", ("stuck",))),
    SensorFault("compass_steel", _steel_on, _steel_off, 6.0, ("B", ("rejected",))),
    SensorFault("compass_dead", *_set("compass", "dead", True, False), 4.0, ("compass", ("stale",))),
    SensorFault("gyro_saturated", *_set("gyro", "saturated", True, False), 2.0, ("gyro", ("stale",))),
    SensorFault("gyro_stuck", *_set("gyro", "stuck", True, False), 3.0, ("gyro", ("stuck",))),
    SensorFault("gyro_missing", *_set("gyro", "missing", True, False), 2.0, ("gyro", ("stale",))),
    SensorFault("encoders_missing", *_set("pioneer", "encoders_missing", True, False), 2.0, ("held", ("held",))),
    SensorFault("encoders_frozen", _frozen_on, lambda rig: setattr(rig.pioneer, "encoders_frozen", None), 3.0,
                ("encoders", ("stuck",))),
    SensorFault("robot_watchdog", _deaf_on, lambda rig: setattr(rig.pioneer, "deaf_until_s", -math.inf), 3.0,
                ("watchdog", ("tripped",))),
    SensorFault("bump", lambda rig: rig.world.bump(math.radians(8.0), 0.03), _noop, 0.0, ("AB", ("rejected",))),
    SensorFault("link_lost", lambda rig: rig.disconnect_robot(), _noop, 0.0,
                ("robot", ("lost", "syncing", "disconnected", "waiting"))),
    SensorFault("i2c_errors", _i2c_errors_on, _noop, 0.0, ("compass", ("stale", "ok"))),
    TransportFault("p2os_corrupt", "stream", (("corrupt", 0.3, "rx"),), 3.0, ("robot", ("ok", "lost", "syncing"))),
    TransportFault("p2os_split", "stream", (("split", 1.0, "rx"), ("duplicate", 0.2, "rx")), 3.0,
                   ("robot", ("ok",))),
    TransportFault("i2c_garbage", "i2c", (("corrupt", 0.2, "rx"), ("truncate", 0.1, "rx"), ("stall", 0.1, "rx")),
                   3.0, ("compass", ("ok", "stale"))),
)
#: The accelerometer's faults: they switch ``rig.accel`` (an :class:`~emulators.adxl345.Adxl345Emulator`),
#: which the rig builds only with ``[accel] enabled`` (``RigOptions(accel=True)``), so they are not in
#: FAULT_SPECS / SENSOR_FAULTS (the standard campaign and the soak's default draw); a campaign or soak
#: whose config enables the accelerometer takes them (:data:`ACCEL_CAMPAIGN`). Stuck: frozen codes while
#: the robot moves (the stuck detector's 20 identical samples, 0.2 s); dead and garbage: no good sample
#: for ``[accel] stale_after_s``; each recovers at the first good drain (a FIFO that overran meanwhile
#: is counted in the driver's ``overruns`` / ``samples_lost``).
ACCEL_FAULT_SPECS: tuple[SensorFault, ...] = (
    SensorFault("accel_stuck", *_set("accel", "stuck", True, False), 3.0, ("accel", ("stuck",))),
    SensorFault("accel_dead", *_set("accel", "dead", True, False), 3.0, ("accel", ("stale",))),
    SensorFault("accel_garbage", *_set("accel", "garbage", True, False), 3.0, ("accel", ("stale",))),
)
FAULTS: dict[str, FaultSpec] = {spec.name: spec for spec in FAULT_SPECS + ACCEL_FAULT_SPECS}
#: the sensor / transport faults by name (views of FAULT_SPECS)
SENSOR_FAULTS: dict[str, SensorFault] = {s.name: s for s in FAULT_SPECS if isinstance(s, SensorFault)}
TRANSPORT_FAULTS: dict[str, TransportFault] = {s.name: s for s in FAULT_SPECS if isinstance(s, TransportFault)}
#: the accelerometer's switches by name, (on, off)
ACCEL_FAULTS: dict[str, tuple[Switch, Switch]] = {s.name: (s.on, s.off) for s in ACCEL_FAULT_SPECS}


@dataclass(frozen=True, slots=True)
class Fault:
    name: str
    start_s: float
    duration_s: float = 0.0

    def __post_init__(self) -> None:
        if self.name not in FAULTS:
            raise ValueError(f"unknown fault {self.name!r}; valid: {', '.join(FAULTS)}")
        if not self.duration_s >= 0:
            raise ValueError(f"duration_s must be >= 0, got {self.duration_s}")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    @property
    def spec(self) -> FaultSpec:
        return FAULTS[self.name]


#: every fault once, 18 s apart from t = 15 s (times relative to the start of the drive)
STANDARD_CAMPAIGN: tuple[Fault, ...] = tuple(Fault(spec.name, 15.0 + 18.0 * k, spec.duration_s)
                                             for k, spec in enumerate(FAULT_SPECS))
#: the accelerometer's faults, 18 s apart after the standard campaign (needs [accel] enabled)
ACCEL_CAMPAIGN: tuple[Fault, ...] = tuple(Fault(spec.name, 15.0 + 18.0 * (len(FAULT_SPECS) + k), spec.duration_s)
                                          for k, spec in enumerate(ACCEL_FAULT_SPECS))


class FaultCampaign:
    """Flips the rig's switches (and opens the transport windows) at the faults' times on the clock."""

    def __init__(self, rig: EmulatedRig, clock: Any, faults: tuple[Fault, ...] | list[Fault], *,
                 t0_s: float = 0.0, schedules: dict[str, FaultSchedule] | None = None) -> None:
        self.rig = rig
        self.clock = clock
        self.faults = list(faults)
        self.t0_s = t0_s
        self.schedules = schedules or {}
        self.log: list[tuple[str, str, float]] = []  # (fault, "on"/"off", t)
        self._handles: list[Any] = []

    def start(self) -> None:
        for f in self.faults:
            f.spec.arm(self, f)

    def call_at(self, t_s: float, fault: Fault, fn: Switch, what: str) -> None:
        """Flip ``fn`` on the rig at ``t_s`` after the campaign's start, and log it."""
        def run() -> None:
            fn(self.rig)
            self.log.append((fault.name, what, self.clock.now()))
        self._handles.append(self.clock.call_at(self.t0_s + t_s, run))

    def cancel(self) -> None:
        for h in self._handles:
            h.cancel()


@dataclass
class CampaignResult:
    rows: list[dict[str, Any]]
    final_error_m: float
    final_error_clean_m: float
    records: int
    counts: dict[str, Any] = field(default_factory=dict)
    reader_errors: int = 0
    invalid_cov: int = 0
    missing_valid: int = 0


class _ErrorCounter(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.n = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.n += 1


def _check_accel_faults(names: list[str], cfg: BridgeConfig) -> None:
    wanted = [n for n in names if n in ACCEL_FAULTS]
    if wanted and not cfg.accel.enabled:
        raise ValueError(f"{', '.join(wanted)}: accelerometer faults need [accel] enabled in the config "
                         "(the rig has no ADXL345 without it)")


def _spd(cov: list[list[float]]) -> bool:
    c = np.asarray(cov, dtype=float)
    if not np.all(np.isfinite(c)) or not np.allclose(c, c.T, rtol=1e-9, atol=1e-15):
        return False
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        return False
    return True


def _drive(faults: list[Fault], *, seed: int, route: str, laps: int, cfg: BridgeConfig, mode: str,
           transport_seed: int) -> dict[str, Any]:
    clock = SimClock()
    rig = EmulatedRig(clock, RigOptions(seed=seed, can_enabled=cfg.gyro.source == "can-adc",
                                        **accel_rig_options(cfg)))
    schedules = {k: FaultSchedule(clock, seed=transport_seed + i) for i, k in enumerate(("stream", "i2c", "can"))}
    taps = FaultTaps(**schedules)
    recs: list[dict[str, Any]] = []
    bad = {"cov": 0, "valid": 0}

    def keep(rec: dict[str, Any]) -> None:
        if "valid" not in rec:
            bad["valid"] += 1
        if not _spd(rec["cov"]):
            bad["cov"] += 1
        recs.append({"t": rec["t"], "x": rec["x_m"], "y": rec["y_m"], "valid": rec["valid"],
                     "A": rec["updates"]["A"], "B": rec["updates"]["B"], "health": dict(rec["health"]),
                     "compass_state": rec["compass_state"], "truth": rig.truth_pose()})

    errors = _ErrorCounter()
    logging.getLogger("firmware_bridge").addHandler(errors)
    station = build_station(cfg, clock, modes=[mode], rig=rig, on_record=keep, taps=taps)
    try:
        station.start_simulated()
        campaign = FaultCampaign(rig, clock, faults, t0_s=clock.now(), schedules=schedules)
        campaign.start()
        mission = make_mission(route, laps=laps)
        mission.start(station.robot, clock.now())
        t_end = clock.now() + 3600.0
        while clock.now() < t_end:
            clock.advance(0.1)
            if mission.update(clock.now(), station.robot.latest_status):
                break
        clock.advance(1.0)
        t0 = campaign.t0_s
        full_p_ok = all(_spd(f.P.tolist()) for f in station.filters.values())
        station.stop()
        clock.advance(0.2)
    finally:
        station.close()
        logging.getLogger("firmware_bridge").removeHandler(errors)
    truth = rig.truth_pose()
    rig.close()
    last = recs[-1]
    counts = {"bridge": dict(station.bridge.counts), "robot": dict(station.robot.stats),
              "robot_decoder": dict(getattr(station.robot.decoder, "stats", {})),
              "compass": dict(station.compass.stats) if station.compass is not None else {},
              "accel": dict(station.accel.stats) if station.accel is not None else {},
              "gyro": vars(station.gyro_source.stats).copy() if station.gyro_source is not None else {},
              "transport": {k: dict(s.counts) for k, s in schedules.items()},
              "emulator": dict(rig.pioneer.stats), "filter": dict(station.filters[mode].counts),
              "full_covariance_spd": full_p_ok}
    return {"records": recs, "t0": t0, "final_error_m": math.hypot(last["x"] - truth[0], last["y"] - truth[1]),
            "counts": counts, "reader_errors": errors.n, "bad": bad, "log": campaign.log,
            "hits": {k: dict(s.hits) for k, s in schedules.items()}}


def _assess(fault: Fault, run: dict[str, Any], clean: dict[str, Any], settle_s: float) -> dict[str, Any]:
    t_on = run["t0"] + fault.start_s
    t_off = run["t0"] + fault.end_s
    during = [r for r in run["records"] if t_on <= r["t"] < max(t_off, t_on + 3.0)]
    spec = fault.spec
    key, states = spec.shows
    if isinstance(spec, TransportFault):
        hits = run["hits"][spec.transport]
        mine = {w: n for w, n in hits.items() if w.start_s == t_on and w.duration_s == fault.duration_s}
        touched = [None] * sum(mine.values())
        seen = Counter({f"{w.kind} hits": n for w, n in mine.items()})
        seen.update(f"{key} {r['health'].get(key)}" for r in during if r["health"].get(key) != "ok")
    elif key in ("A", "B"):
        touched = [r for r in during if r[key] in states]
        seen = Counter(f"{key} {r[key]}" for r in during)
    elif key == "AB":
        touched = [r for r in during if "rejected" in (r["A"], r["B"])]
        seen = Counter(f"A {r['A']}" for r in during if r["A"] == "rejected")
        seen.update(f"B {r['B']}" for r in during if r["B"] in ("rejected", "reset"))
    elif key == "held":
        touched = [r for r in during if r["A"] == "skipped" and r["B"] == "skipped"]
        seen = Counter({"held ticks": len(touched)})
    elif key == "watchdog":
        n = run["counts"]["emulator"].get("watchdog_stops", 0)
        touched, seen = [None] * n, Counter({"watchdog stops": n})
    else:
        touched = [r for r in during if r["health"].get(key) in states and r["health"].get(key) != "ok"]
        seen = Counter(f"{key} {r['health'].get(key)}" for r in during)
    # recovered: the first time after t_off from which every device is ok and records valid for 2 s
    after = [r for r in run["records"] if r["t"] >= t_off]
    t_rec = None
    for i, r in enumerate(after):
        window = [q for q in after[i:] if q["t"] < r["t"] + 2.0]
        if window and window[-1]["t"] >= r["t"] + 1.9 and all(
                q["valid"] and all(v in ("ok", "off") for v in q["health"].values()) for q in window):
            t_rec = r["t"] - t_off
            break
    err = [math.hypot(r["x"] - r["truth"][0], r["y"] - r["truth"][1]) for r in after
           if r["t"] <= t_off + settle_s]
    clean_err = [math.hypot(r["x"] - r["truth"][0], r["y"] - r["truth"][1]) for r in clean["records"]
                 if t_off <= r["t"] <= t_off + settle_s]
    return {"fault": fault.name, "t_s": fault.start_s, "duration_s": fault.duration_s, "count": len(touched),
            "seen": ", ".join(f"{k} x{v}" for k, v in seen.most_common(3)),
            "outcome": "recovered" if t_rec is not None and t_rec <= settle_s else "degraded",
            "recovery_s": t_rec,
            "error_m": err[-1] if err else math.nan, "clean_error_m": clean_err[-1] if clean_err else math.nan}


def run_campaign(faults: tuple[Fault, ...] | list[Fault] = STANDARD_CAMPAIGN, *, seed: int = 5,
                 route: str = "figure-eight", laps: int = 5, config: BridgeConfig | None = None,
                 mode: str = "ogc", settle_s: float = 12.0, transport_seed: int = 100) -> CampaignResult:
    """Drive ``route`` with ``faults`` and once without; one assessed row per fault."""
    cfg = config or default_config()
    faults = sorted(faults, key=lambda f: f.start_s)
    _check_accel_faults([f.name for f in faults], cfg)
    run = _drive(faults, seed=seed, route=route, laps=laps, cfg=cfg, mode=mode, transport_seed=transport_seed)
    clean = _drive([], seed=seed, route=route, laps=laps, cfg=cfg, mode=mode, transport_seed=transport_seed)
    rows = [_assess(f, run, clean, settle_s) for f in faults]
    return CampaignResult(rows, run["final_error_m"], clean["final_error_m"], len(run["records"]), run["counts"],
                          run["reader_errors"] + clean["reader_errors"], run["bad"]["cov"] + clean["bad"]["cov"],
                          run["bad"]["valid"] + clean["bad"]["valid"])


def format_table(result: CampaignResult) -> str:
    """The campaign as a fixed-width table (for the test output and the README)."""
    lines = [f"{'fault':<17}{'t_s':>6}{'dur_s':>6}{'count':>7}  {'outcome':<10}{'rec_s':>6}{'err_m':>8}"
             f"{'clean_m':>8}  seen"]
    for r in result.rows:
        rec = f"{r['recovery_s']:.1f}" if r["recovery_s"] is not None else "-"
        lines.append(f"{r['fault']:<17}{r['t_s']:>6.0f}{r['duration_s']:>6.1f}{r['count']:>7}  {r['outcome']:<10}"
                     f"{rec:>6}{r['error_m']:>8.3f}{r['clean_error_m']:>8.3f}  {r['seen']}")
    lines.append(f"final position error: {result.final_error_m:.3f} m with faults, "
                 f"{result.final_error_clean_m:.3f} m fault-free; records {result.records}, "
                 f"reader errors {result.reader_errors}, non-SPD covariances {result.invalid_cov}")
    return "\n".join(lines)


# -- soak ------------------------------------------------------------------------------------------
def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096
    except OSError:  # not Linux
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _queue_sizes(station: Any, rig: EmulatedRig) -> dict[str, int]:
    sizes = {"encoder_feed": len(station.encoders._pending),
             "clock_heap": len(station.clock._heap), "truth_rows": len(rig.world.truth),
             "commands_seen": len(rig.pioneer.commands_seen),
             "gyro_integrator": len(station.gyro_feed._integrator)}  # samples held (GyroIntegrator.__len__)
    if station.accel_feed is not None:
        sizes["accel_feed"] = len(station.accel_feed)
    return sizes


def consistency_summary(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean sampled NEES of the pose (3 dof) and of the heading alone (1 dof), each against two bands.

    ``band_independent``: the two-sided 95 % band of the mean of ``n`` independent
    chi-square draws (:func:`~firmware_bridge.estimation.consistency.average_bounds`).
    Samples of one run are not independent (nothing observes the position: its error
    is a random walk correlated over many samples), so that band is too narrow for
    one run; ``band_one_sample`` is the band of a single draw, which the mean of
    ``n`` draws with any correlation between them stays inside at least as often
    (the mean's spread lies between the two). ``consistent`` is judged on the latter.
    Samples in the first second (the surveyed start: zero error, a tiny covariance) are left out.
    """
    from firmware_bridge.estimation.consistency import average_bounds

    rows = [x for x in samples if "nees" in x and x["t_s"] >= 1.0]
    out: dict[str, Any] = {"n": len(rows)}
    for key, name, dof in (("nees", "pose", 3), ("nees_heading", "heading", 1)):
        values = [x[key] for x in rows]
        if not values:
            out[name] = {"mean": math.nan, "dof": dof, "band_independent": None, "band_one_sample": None,
                         "inside_independent": False, "consistent": False}
            continue
        mean = float(sum(values) / len(values))
        lo_n, hi_n = average_bounds(dof, len(values))
        lo_1, hi_1 = average_bounds(dof, 1)
        out[name] = {"mean": mean, "median": float(np.median(values)), "dof": dof,
                     "band_independent": [lo_n, hi_n], "band_one_sample": [lo_1, hi_1],
                     "inside_independent": bool(lo_n <= mean <= hi_n), "consistent": bool(lo_1 <= mean <= hi_1)}
    return out


def run_soak(duration_s: float, *, seed: int = 1, sample_every_s: float = 300.0, fault_gap_s: float = 240.0,
             capture_path: str | None = None, config: BridgeConfig | None = None,
             progress: Callable[[float], None] | None = None,
             sensor_faults: tuple[str, ...] | list[str] | None = None, transport_faults: bool = True,
             rig_options: RigOptions | None = None,
             setup: Callable[[Any, EmulatedRig], None] | None = None) -> dict[str, Any]:
    """A long lockstep run: random drives and pauses, sensor and transport faults sprinkled at random.

    ``sensor_faults`` names the sensor fault kinds drawn from (default: every one of
    :data:`SENSOR_FAULTS` but ``encoders_frozen``; an empty list: none), ``transport_faults``
    switches the random P2OS / I2C fault windows, ``rig_options`` replaces the rig's (seed
    ``seed``, no CAN node), ``setup(station, rig)`` is called once the station is built (before
    it starts: diagnostics hook into ``station.bridge`` there).

    Returns samples of (sim time, RSS bytes, queue lengths, position error, pose NEES),
    the counts, the checks (no reader error, every covariance SPD) and ``consistency``
    (:func:`consistency_summary` of the samples: mean pose / heading NEES against chi-square bands).
    """
    import random as _random

    cfg = config or default_config()
    rng = _random.Random(seed)
    sensor_names = [n for n in SENSOR_FAULTS if n != "encoders_frozen"] if sensor_faults is None \
        else list(sensor_faults)
    if sensor_faults is None and cfg.accel.enabled:
        sensor_names += list(ACCEL_FAULTS)
    for name in sensor_names:
        if name not in SENSOR_FAULTS and name not in ACCEL_FAULTS:
            raise ValueError(f"unknown sensor fault {name!r}; valid: {', '.join([*SENSOR_FAULTS, *ACCEL_FAULTS])}")
    _check_accel_faults(sensor_names, cfg)
    clock = SimClock()
    rig = EmulatedRig(clock, rig_options or RigOptions(seed=seed, can_enabled=False, **accel_rig_options(cfg)))
    t_end_faults = duration_s if transport_faults else 30.0  # an empty schedule
    stream_faults = FaultSchedule.random(clock, seed=seed, start_s=30.0, end_s=t_end_faults,
                                         kinds=("corrupt", "drop", "split", "duplicate", "truncate"),
                                         mean_gap_s=fault_gap_s, mean_duration_s=2.0, probability=0.2,
                                         direction="rx")
    i2c_faults = FaultSchedule.random(clock, seed=seed + 7, start_s=30.0, end_s=t_end_faults,
                                      kinds=("corrupt", "drop", "stall", "truncate"), mean_gap_s=fault_gap_s,
                                      mean_duration_s=2.0, probability=0.2, direction="rx")
    capture = None
    if capture_path:
        from firmware_bridge.capture.session import CaptureSession

        capture = CaptureSession(capture_path, clock=clock, threaded=False)
    taps = FaultTaps(stream=stream_faults, i2c=i2c_faults, inner=capture)
    faults, t = [], 60.0
    while sensor_names and t < duration_s - 60.0:
        faults.append(Fault(rng.choice(sensor_names), t, rng.uniform(0.5, 5.0)))
        t += rng.expovariate(1.0 / fault_gap_s) + 10.0
    bad = {"cov": 0, "records": 0}
    last: dict[str, Any] = {}

    def keep(rec: dict[str, Any]) -> None:
        bad["records"] += 1
        if not _spd(rec["cov"]):
            bad["cov"] += 1
        last["rec"] = rec

    errors = _ErrorCounter()
    logging.getLogger("firmware_bridge").addHandler(errors)
    station = build_station(cfg, clock, modes=["ogc"], rig=rig, on_record=keep, taps=taps, capture=capture)
    if setup is not None:
        setup(station, rig)
    samples: list[dict[str, Any]] = []
    try:
        station.start_simulated(capture=capture)
        t0 = clock.now()
        campaign = FaultCampaign(rig, clock, faults, t0_s=t0)
        campaign.start()
        mission, k, next_sample = None, 0, t0
        while clock.now() < t0 + duration_s:
            if mission is None:
                k += 1
                mission = (make_mission("idle", duration_s=rng.uniform(5.0, 60.0)) if rng.random() < 0.2
                           else make_mission("random", seed=seed * 1000 + k, segments=8, half_size_m=1.5))
                mission.start(station.robot, clock.now())
            clock.advance(0.1)
            if mission.update(clock.now(), station.robot.latest_status):
                mission = None
            if clock.now() >= next_sample:
                next_sample += sample_every_s
                # the newest *fused* estimate, at its own time: a held record (no encoder packet this
                # tick) repeats an older pose stamped with the tick's instant, and compared with the
                # truth at that instant it showed the motion since (up to 30 deg while turning) as error
                rec = station.bridge.last_records.get("ogc", last.get("rec"))
                rig.world.sync()
                truth = rig.world.truth.as_array()[-2000:]  # the truth at the record's time (100 s back), not now
                if rec is not None:
                    x, y, th = (float(np.interp(rec["t"], truth[:, 0], truth[:, i])) for i in (1, 2, 3))
                sample = {"t_s": clock.now() - t0, "rss_bytes": _rss_bytes(), "queues": _queue_sizes(station, rig)}
                if rec is not None:
                    e = np.array([rec["x_m"] - x, rec["y_m"] - y,
                                  wrap_pi(rec["theta_rad"] - th)])
                    sample["error_m"] = float(math.hypot(e[0], e[1]))
                    sample["nees"] = float(e @ np.linalg.solve(np.asarray(rec["cov"]), e))
                    sample["nees_heading"] = float(e[2] ** 2 / rec["cov"][2][2])
                    sample["heading_error_deg"] = float(abs(math.degrees(e[2])))
                samples.append(sample)
                if progress is not None:
                    progress(clock.now() - t0)
        station.stop()
        clock.advance(0.2)
    finally:
        station.close()
        if capture is not None:
            capture.close()
        logging.getLogger("firmware_bridge").removeHandler(errors)
    full_p_ok = all(_spd(f.P.tolist()) for f in station.filters.values())
    counts = {"bridge": dict(station.bridge.counts), "robot": dict(station.robot.stats),
              "filter": dict(station.filters["ogc"].counts), "emulator": dict(rig.pioneer.stats),
              "transport": {"stream": dict(stream_faults.counts), "i2c": dict(i2c_faults.counts)},
              "sensor_faults": dict(Counter(f.name for f in faults))}
    rig.close()
    return {"duration_s": duration_s, "samples": samples, "counts": counts, "reader_errors": errors.n,
            "records": bad["records"], "non_spd": bad["cov"], "full_covariance_spd": full_p_ok,
            "faults": len(faults), "fault_log": [(n, w, t - t0) for n, w, t in campaign.log],
            "consistency": consistency_summary(samples)}
