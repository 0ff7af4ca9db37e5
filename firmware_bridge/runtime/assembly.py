"""Build a running bridge from a config: transports -> drivers -> readers -> feeds -> filters -> sinks.

:func:`build_station` is the one builder of the project: ``run`` (real clock,
device readers on threads), ``simulate`` and the tests (simulated clock,
readers as clock events), and ``replay`` (simulated clock, transports that hand
back a capture's bytes) differ only in the :class:`TransportOpeners` they give
it: :class:`~firmware_bridge.transport.registry.UrlOpeners` for real or ``emu:``
URLs, or the replay openers of :mod:`firmware_bridge.capture.replay`. The
drivers, feeds, bridge and filters are the same objects in all three.

Readers (device I/O never happens on the tick thread):

* robot -- ``PioneerRobot.service()`` every ``robot_service_period_s`` (10 ms simulated, 20 ms real)
  (its own thread in real time), listeners push encoder samples and GYROpac
  readings into the feeds; a (re)connect event from the driver resets the encoder reference;
* compass -- ``Cmps03Compass.poll()`` at its period;
* gyro -- the I2C ADC source reads at its rate (its own clock timer), the CAN source
  drains its bus, GYROpac comes with the robot's packets;
* accelerometer (``[accel] enabled``) -- ``Adxl345.service()`` (configures the part once it
  answers, then drains its FIFO) into an :class:`~firmware_bridge.runtime.accel_feed.AccelFeed`,
  a lead before each tick's deadline once the ticks run, every 20 ms before
  (:class:`~firmware_bridge.runtime.accel_drain.AccelDrainSchedule`).

A replay runs no reader on a timer: it runs each read where the capture
recorded it, in the recorded order (:meth:`Station.on_arrival` gives, per
recorded interface and I2C address, the one read the record answers), and the
robot's driver where it received bytes or changed state.

Start-up: :meth:`Station.calibrate_gyro_null` measures the gyro null and the
compass offset at standstill; :meth:`Station.apply_startup` applies a
:class:`~firmware_bridge.runtime.startup.StartupCalibration` (measured here, or
recorded in a capture) and records it in the capture.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from firmware_bridge.config import BridgeConfig
from firmware_bridge.devices.crs03 import ADC10_5V, ADS1115_6V144, AdcSpec, Crs03Model
from firmware_bridge.devices.gyro_integrator import GyroIntegrator
from firmware_bridge.devices.pioneer import PioneerRobot, robot_options
from firmware_bridge.devices.samples import EncoderSample, LinkEvent
from firmware_bridge.errors import BridgeError
from firmware_bridge.estimation.calibration import Calibration
from firmware_bridge.estimation.ikf import OFFSET_ERROR_STD_DEG, FilterConfig, IndirectKalmanFilter
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.accel_drain import STARTUP_PERIOD_S, AccelDrainSchedule
from firmware_bridge.runtime.accel_feed import AccelFeed, default_accel_delay_s
from firmware_bridge.runtime.bridge import BridgeLimits, NavigationBridge
from firmware_bridge.runtime.feeds import CompassFeed, EncoderFeed, GyroFeed
from firmware_bridge.runtime.realtime import RealtimePolicy
from firmware_bridge.runtime.scheduler import FixedRateScheduler
from firmware_bridge.runtime.sinks import SinkSet
from firmware_bridge.runtime.startup import StartupCalibration
from firmware_bridge.runtime.watchdogs import attach_stuck_detectors
from firmware_bridge.transport.registry import TransportOpeners, UrlOpeners

log = logging.getLogger(__name__)

__all__ = ["Station", "build_station", "build_filters", "filter_config_from", "compass_offset_error_std_deg",
           "NULL_WANDER_RAD_S", "TransportTaps"]

#: residual gyro-null uncertainty after a standstill calibration, beyond the mean's standard
#: error (an assumption: about 0.002 deg/s of slow wander over a run; CRS03 bias stability is a documented gap)
NULL_WANDER_RAD_S = 3.0e-5

#: capture interface names of the station's transports (a replay finds them under these names)
ROBOT_IFACE, I2C_IFACE, CAN_IFACE = "pioneer", "i2c-1", "can0"


class TransportTaps(Protocol):
    """Wrappers put around each transport as it is opened (a capture session, a fault injector)."""

    def wrap_stream(self, stream: Any, name: str) -> Any: ...

    def wrap_i2c(self, bus: Any, name: str) -> Any: ...

    def wrap_can(self, bus: Any, name: str) -> Any: ...


def compass_offset_error_std_deg(cfg: BridgeConfig, noise: NoiseConfig) -> float:
    """The sigma of the compass offset's error ``a`` (deg), the prior of ogcd's and ogc's state ``a``.

    ``[filter] compass_offset_error_std_deg`` when it is a number. ``"auto"`` (the default): an offset
    captured at the start (``[compass] heading_offset_deg = "auto"``) is the circular mean of the readings
    taken over the standstill (``Station.calibrate_gyro_null``: ``[gyro] null_calibration_s`` at the
    compass's ``period_s``; without a standstill the driver's first reading, one), so its error is the
    module's white noise (``compass_residual_std_deg``, the figure ogcd fuses each reading with, inflated as
    ogcd inflates it for ``compass_residual_correlation_time_s``) over the square root of their number:
    20 readings of 1 deg, 0.224 deg. It was 0.3 deg whatever the standstill (twice the variance of 0.22 for
    the default's 20 readings: ``a`` is learnt at the start heading only, so the prior stays in the
    heading's variance all run; ogc's and ogcd's pose NEES on 100 runs per route sat below 3 on every route,
    docs/compass-deviation.md). A configured offset's is its accuracy, which the config does not know:
    ``ikf.OFFSET_ERROR_STD_DEG``.
    """
    value = cfg.filter.compass_offset_error_std_deg
    if not isinstance(value, str):
        return float(value)
    if cfg.compass.heading_offset_deg != "auto":
        return OFFSET_ERROR_STD_DEG
    period = cfg.compass.period_s
    readings = max(1, int(round(cfg.gyro.null_calibration_s / period)))
    inflation = max(1.0, 2.0 * noise.compass_residual_correlation_time_s / period)
    return noise.compass_residual_std_deg * math.sqrt(inflation / readings)


def filter_config_from(cfg: BridgeConfig, mode: str) -> FilterConfig:
    noise = NoiseConfig(**cfg.filter.noise) if cfg.filter.noise else NoiseConfig()
    offset = cfg.compass.heading_offset_deg
    return FilterConfig(mode=mode, wheelbase_nominal_m=cfg.robot.wheelbase_m, noise=noise,
                        gate_a_chi2=cfg.filter.gate_a_chi2, gate_b_chi2=cfg.filter.gate_b_chi2,
                        compass_fail_after_s=cfg.filter.compass_fail_after_s,
                        compass_recover_consistent_n=cfg.filter.compass_recover_consistent_n,
                        # ogcd's deviation model (estimation/deviation.py): its prior, and where the offset came from
                        compass_deviation_prior_rad=tuple(math.radians(v) for v in cfg.filter.compass_deviation_deg),
                        compass_deviation_prior_std_rad=tuple(math.radians(v)
                                                              for v in cfg.filter.compass_deviation_std_deg),
                        compass_offset_error_std_rad=math.radians(compass_offset_error_std_deg(cfg, noise)),
                        compass_offset_captured=offset == "auto",
                        compass_offset_deg=0.0 if isinstance(offset, str) else float(offset),
                        # update C (oga, ogca; estimation/accel_update.py): its gate, where the sensor sits
                        gate_c_chi2=cfg.filter.gate_c_chi2, accel_reset_after_s=cfg.filter.accel_reset_after_s,
                        accel_lever_arm_m=(cfg.accel.lever_arm_m[0], cfg.accel.lever_arm_m[1]),
                        unlearnt_deviation=cfg.filter.unlearnt_deviation,
                        heading_second_order=cfg.filter.heading_second_order)


def build_filters(cfg: BridgeConfig, modes: list[str], calibration: Calibration | None = None
                  ) -> dict[str, IndirectKalmanFilter]:
    """One filter per mode, all from the same config and starting calibration."""
    return {m: IndirectKalmanFilter(filter_config_from(cfg, m), calibration=calibration) for m in modes}


@dataclass
class _Reader:
    name: str
    step: Callable[[], None]
    period_s: float
    #: the instant of the next step given the time now (the accelerometer's drains lead the ticks);
    #: None: every ``period_s``
    next_wake_s: Callable[[float], float] | None = None


@dataclass
class Station:
    """Everything one run of the bridge consists of."""

    config: BridgeConfig
    clock: Any
    robot: PioneerRobot
    bridge: NavigationBridge
    scheduler: FixedRateScheduler
    filters: dict[str, IndirectKalmanFilter]
    encoders: EncoderFeed
    gyro_feed: GyroFeed | None
    compass_feed: CompassFeed | None
    compass: Any = None
    gyro_source: Any = None
    accel: Any = None  # the Adxl345 driver ([accel] enabled), else None
    accel_feed: AccelFeed | None = None
    sinks: SinkSet | None = None
    capture: Any = None
    rig: Any = None  # the emulated rig the ``emu:`` transports run on (simulation and tests), else None
    readers: list[_Reader] = field(default_factory=list)
    closers: list[Callable[[], None]] = field(default_factory=list)
    modes: list[str] = field(default_factory=list)
    calibration: Calibration | None = None  # the calibration the filters start from
    #: (interface name, I2C address or None) -> the one read a recorded arrival answers
    arrivals: dict[tuple[str, int | None], Callable[[], None]] = field(default_factory=dict)
    null_calibration: Any = None
    compass_auto_offset: bool = False
    startup: StartupCalibration | None = None  # applied before the first tick
    _timers: list[Callable[[], None]] = field(default_factory=list)  # device timers started with the readers
    _threads: list[threading.Thread] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _handles: list[Any] = field(default_factory=list)

    @property
    def gyro_bias_prior(self) -> tuple[float, float] | None:
        return None if self.startup is None else self.startup.gyro_bias_prior

    # -- simulated clock -------------------------------------------------------------
    def start_simulated(self, *, null_calibration_s: float | None = None, capture: Any = None,
                        connect_timeout_s: float = 15.0) -> None:
        """The lockstep start-up: readers as clock events, connect to the robot, the standstill
        calibration (``null_calibration_s``, default the config's), then record ticks to
        ``capture`` if given, and start the ticks. HandshakeError if the robot never answers."""
        self.start_readers_simulated()
        self.robot.connect(timeout_s=connect_timeout_s)
        self.calibrate_gyro_null(self.config.gyro.null_calibration_s if null_calibration_s is None
                                 else null_calibration_s)
        if capture is not None:
            capture.attach_ticks(self)
        self.start_ticks_simulated()

    def start_readers_simulated(self) -> None:
        """Only the device readers (before the ticks start, e.g. for the gyro null calibration)."""
        self._record_readers_start()
        for start in self._timers:
            start()
        self.robot.start()
        for r in self.readers:
            if r.next_wake_s is None:
                self._handles.append(self.clock.call_every(r.period_s, _guarded(r)))
            else:
                self._handles.append(_Rescheduled(self.clock, _guarded(r), r.next_wake_s, self._stop))

    def start_ticks_simulated(self) -> None:
        self._ensure_startup()
        self.scheduler.attach_simulated(self.clock)

    def _record_readers_start(self) -> None:
        if self.capture is not None:
            self.capture.event({"kind": "readers", "clock_ns": self.clock.now_ns()})

    # -- start-up state ------------------------------------------------------------------
    def current_startup(self, gyro_bias_prior: tuple[float, float] | None = None) -> StartupCalibration:
        """The start-up values in force now (nothing measured: the config's and the drivers')."""
        return StartupCalibration(
            calibration=self.calibration,
            gyro_null_v=self.gyro_source.model.null_v if self.gyro_source is not None else None,
            compass_offset_deg=self.compass.heading_offset_deg if self.compass is not None else None,
            gyro_bias_prior=gyro_bias_prior)

    def apply_startup(self, startup: StartupCalibration) -> None:
        """Apply ``startup`` before the first tick (live after the standstill calibration, or from a
        capture in replay), and record it in the capture: the gyro null, the compass offset, filters
        restarted from its calibration with its gyro-bias prior; the feeds re-based so that nothing
        converted with the old null is fused."""
        if self.scheduler.ticks:
            raise RuntimeError("apply_startup after the ticks started")
        if startup.gyro_null_v is not None and self.gyro_source is not None:
            self.gyro_source.model.null_v = startup.gyro_null_v
        if startup.compass_offset_deg is not None and self.compass is not None:
            self.compass.heading_offset_deg = startup.compass_offset_deg
        self.calibration = startup.calibration
        filters = build_filters(self.config, self.modes, startup.calibration)
        startup.prime(filters.values())
        self.filters.clear()
        self.filters.update(filters)
        self.bridge.filters = self.filters
        if self.gyro_feed is not None:
            self.gyro_feed.discard_before(self.clock.now())
        self.encoders.reset_reference()
        self.startup = startup
        if self.capture is not None:
            self.capture.event(startup.to_event(self.clock.now_ns()))

    def _ensure_startup(self) -> None:
        if self.startup is None:
            self.apply_startup(self.current_startup())

    # -- gyro null at standstill ---------------------------------------------------------
    def calibrate_gyro_null(self, duration_s: float) -> Any:
        """Average the gyro's raw counts for ``duration_s`` while the encoders show no motion,
        then :meth:`apply_startup` what was measured.

        The readers must be running; on the simulated clock the clock is advanced,
        on the real clock this waits (interruptible by :meth:`stop`). Returns the
        gyro's ``NullCalibration`` (None when there is no gyro, ``duration_s`` is 0
        or the robot moved).
        """
        if duration_s <= 0 or (self.gyro_source is None and self.compass is None):
            self._ensure_startup()
            return None
        counts: list[int] = []
        bearings: list[float] = []
        unsubscribe = []
        if self.gyro_source is not None:
            unsubscribe.append(self.gyro_source.subscribe(lambda s: counts.append(s.counts)))
        if self.compass_feed is not None and self.compass_auto_offset:
            unsubscribe.append(self.compass_feed.subscribe(lambda sample: bearings.append(sample.bearing_deg)))
        first_enc = self.robot.latest_encoder
        if self.clock.simulated:
            self.clock.advance(duration_s)
        else:
            self._stop.wait(duration_s)
        last_enc = self.robot.latest_encoder
        for fn in unsubscribe:
            fn()
        moved = (first_enc is not None and last_enc is not None
                 and (first_enc.left_ticks != last_enc.left_ticks or first_enc.right_ticks != last_enc.right_ticks))
        if moved:
            log.warning("standstill calibration skipped: the robot moved")
            self._ensure_startup()
            return None
        offset = self.compass.heading_offset_deg if self.compass is not None else None
        if bearings and self.compass is not None:
            # heading 0 = the start: the circular mean of the bearings at standstill, not one noisy reading
            s_ = sum(math.sin(math.radians(b)) for b in bearings)
            c_ = sum(math.cos(math.radians(b)) for b in bearings)
            offset = math.degrees(math.atan2(s_, c_)) % 360.0
            log.info("compass heading offset %.2f deg from %d readings at standstill", offset, len(bearings))
        result = prior = None
        null_v = self.gyro_source.model.null_v if self.gyro_source is not None else None
        if self.gyro_source is not None:
            result = self.gyro_source.model.calibrate_null(counts, apply=False)
            if result.accepted:
                log.info("gyro null calibrated at standstill: %.4f V from %d samples (%.3f deg/s spread)",
                         result.null_v, result.n_samples, result.std_deg_s)
                # what is left of the bias is the mean's standard error, with a floor for the null's
                # slow wander (temperature) that a few seconds cannot see
                stderr_rad_s = math.radians(result.stderr_deg_s)  # correlated samples (Crs03Model.calibrate_null)
                prior = (0.0, stderr_rad_s ** 2 + NULL_WANDER_RAD_S ** 2)
                null_v = result.null_v
            else:
                log.warning("gyro null calibration rejected: %s", result.reason)
        self.apply_startup(StartupCalibration(calibration=self.calibration, gyro_null_v=null_v,
                                              compass_offset_deg=offset, gyro_bias_prior=prior))
        self.null_calibration = result
        return result

    # -- recorded arrivals (replay of a real-time capture) ------------------------------------
    def on_arrival(self, iface: str, address: int | None = None) -> Callable[[], None] | None:
        """The read that a recorded arrival on ``iface`` (and I2C ``address``) answers, or None."""
        return self.arrivals.get((iface, address))

    # -- real time --------------------------------------------------------------------
    def start_readers_realtime(self) -> None:
        self._record_readers_start()
        for start in self._timers:
            start()
        self.robot.start()
        for r in self.readers:
            t = threading.Thread(target=self._reader_loop, args=(r,), name=f"reader-{r.name}", daemon=True)
            t.start()
            self._threads.append(t)

    def start_ticks_realtime(self) -> None:
        self._ensure_startup()
        self.scheduler.start()

    def _reader_loop(self, r: _Reader) -> None:
        step = _guarded(r)
        clock, next_wake = self.clock, r.next_wake_s
        while not self._stop.is_set():
            step()
            if next_wake is None:
                self._stop.wait(r.period_s)
            else:
                now = clock.now()
                self._stop.wait(max(0.0, next_wake(now) - now))

    def stop(self) -> None:
        """Stop ticks and readers (the tick in progress finishes), close the robot link cleanly."""
        if self.capture is not None and not self._stop.is_set():
            self.capture.event({"kind": "stop", "clock_ns": self.clock.now_ns()})
        self.scheduler.stop()
        self._stop.set()
        for h in self._handles:
            h.cancel()
        for t in self._threads:
            t.join(2.0)
        try:
            self.robot.close()  # ENABLE 0, CLOSE
            if self.robot.stream is not None and self.robot.stream.is_open:
                self.robot.stream.flush()  # the robot must receive them before the link is closed
        except Exception as exc:  # the link may be gone already
            log.warning("closing the robot link: %s", exc)

    def close(self) -> None:
        """Release everything (after stop)."""
        for fn in reversed(self.closers):
            try:
                fn()
            except Exception as exc:
                log.warning("shutdown step failed: %s", exc)
        self.closers.clear()


class _Rescheduled:
    """A reader on a simulated clock whose next step is at ``next_wake_s(now)`` after each one."""

    def __init__(self, clock: Any, step: Callable[[], None], next_wake_s: Callable[[float], float],
                 stop: threading.Event) -> None:
        self._clock, self._step, self._next, self._stop = clock, step, next_wake_s, stop
        self._handle = clock.call_at(next_wake_s(clock.now()), self._fire)

    def _fire(self) -> None:
        if self._stop.is_set():
            return
        self._step()
        self._handle = self._clock.call_at(self._next(self._clock.now()), self._fire)

    def cancel(self) -> None:
        self._handle.cancel()


def _guarded(r: _Reader) -> Callable[[], None]:
    state = {"errors": 0}

    def run() -> None:
        try:
            r.step()
        except Exception:  # a reader must never die
            state["errors"] += 1
            if state["errors"] <= 3 or state["errors"] % 1000 == 0:
                log.exception("reader %s failed (%d errors)", r.name, state["errors"])
    return run


def _gyro_model(cfg: BridgeConfig, adc: AdcSpec, *, sign: int = 1) -> Crs03Model:
    g = cfg.gyro
    return Crs03Model(adc, null_v=g.null_v, scale_v_per_deg_s=g.scale_v_per_deg_s, supply_v=g.supply_v,
                      sign=sign, rail_check=True)


def _open_accel(cfg: BridgeConfig, clock: Any, open_i2c: Callable[[str], Any], readers: list[_Reader],
                arrivals: dict[tuple[str, int | None], Callable[[], None]]) -> tuple[Any, AccelFeed, _Reader]:
    """The ADXL345 on its I2C bus, its reader and the replay's per-read step (``[accel] enabled``).
    The reader's drain instants are set once the scheduler exists (:func:`build_station`)."""
    from firmware_bridge.devices.adxl345 import Adxl345

    a = cfg.accel
    bus = open_i2c(a.transport)
    driver = Adxl345(bus, clock, address=a.address, port_name=getattr(bus, "port", a.transport), rate_hz=a.rate_hz,
                     range_g=a.range_g, stale_after_s=a.stale_after_s)
    feed = AccelFeed(delay_s=default_accel_delay_s(a.rate_hz))
    # started by its reader once it answers (as a missing ADC is configured later): a replay's first
    # recorded read at its address is then the DEVID read that the live reader made
    reader = _Reader("accel", lambda: feed.push_many(driver.service()), STARTUP_PERIOD_S)
    readers.append(reader)
    arrivals[(I2C_IFACE, a.address)] = lambda: feed.push_many(driver.read_once())
    return driver, feed, reader


def build_station(cfg: BridgeConfig, clock: Any, *, modes: list[str] | None = None,
                  openers: TransportOpeners | None = None, rig: Any = None,
                  sinks: SinkSet | None = None, on_record: Callable[[dict[str, Any]], None] | None = None,
                  capture: Any = None, taps: TransportTaps | None = None, calibration: Calibration | None = None,
                  robot_service_period_s: float | None = None) -> Station:
    """Assemble (but do not start) a station on ``clock``.

    ``openers`` opens the transports (default: the config's URLs, ``emu:`` ones on
    ``rig``); ``capture`` (a CaptureSession) records them and the ticks; ``taps``, when
    given, wraps them instead (fault injection, which hands them on to the capture itself).
    :meth:`Station.on_arrival` gives the read that each recorded arrival answers (replay).

    ``robot_service_period_s`` defaults to 10 ms on a simulated clock (the lockstep
    runs and their results as before) and to 20 ms in real time: SIPs and encoder
    packets come at 10 Hz, so 50 Hz still services each within 20 ms of its
    arrival, with half the wake-ups of the robot reader thread.
    """
    if robot_service_period_s is None:
        robot_service_period_s = 0.01 if clock.simulated else 0.02
    if not robot_service_period_s > 0:
        raise ValueError(f"robot_service_period_s must be > 0, got {robot_service_period_s!r}")
    modes = list(modes or [cfg.filter.mode])
    openers = openers if openers is not None else UrlOpeners(clock, rig)
    wrap = taps if taps is not None else capture  # taps that record too wrap the capture themselves
    closers: list[Callable[[], None]] = []
    timers: list[Callable[[], None]] = []
    arrivals: dict[tuple[str, int | None], Callable[[], None]] = {}

    # -- robot ---------------------------------------------------------------------------
    robot_url = cfg.robot.transport

    def open_robot() -> Any:
        stream = openers.open_stream(robot_url)
        return wrap.wrap_stream(stream, ROBOT_IFACE) if wrap is not None else stream

    use_gyropac = cfg.gyro.enabled and cfg.gyro.source == "gyropac"
    robot = PioneerRobot(open_robot(), clock, **robot_options(cfg.robot), sync_timeout_s=cfg.robot.sync_timeout_s,
                         link_timeout_s=cfg.robot.link_timeout_s, pulse_period_s=cfg.robot.pulse_period_s,
                         encoder_mode=2 if cfg.robot.encoder_stream else 0, gyro=use_gyropac, reopen=open_robot)
    encoders = EncoderFeed()

    def on_robot_sample(sample: Any) -> None:
        if isinstance(sample, EncoderSample):
            encoders.push(sample)
        elif isinstance(sample, LinkEvent):
            if capture is not None:  # replay runs the driver where its state changed
                capture.event({"kind": "link", "state": sample.state, "transport_closed": sample.transport_closed})
            if sample.state == "connected":
                encoders.reset_reference()  # counters may have restarted with the robot

    robot.add_listener(on_robot_sample)
    readers = [_Reader("robot", robot.service, robot_service_period_s)]
    arrivals[(ROBOT_IFACE, None)] = robot.service

    # -- compass ---------------------------------------------------------------------------
    compass = compass_feed = None

    def open_i2c(url: str) -> Any:
        bus = openers.open_i2c(url)
        return wrap.wrap_i2c(bus, I2C_IFACE) if wrap is not None else bus

    if cfg.compass.enabled:
        from firmware_bridge.devices.cmps03 import Cmps03Compass

        url = cfg.compass.transport
        i2c_bus = open_i2c(url)
        offset = None if cfg.compass.heading_offset_deg == "auto" else float(cfg.compass.heading_offset_deg)
        compass = Cmps03Compass(i2c_bus, clock, address=cfg.compass.address, port_name=getattr(i2c_bus, "port", url),
                                period_s=cfg.compass.period_s, stale_after_s=cfg.compass.stale_after_s,
                                heading_offset_deg=offset)
        compass_feed = CompassFeed()

        def poll_compass(c: Any = compass, feed: CompassFeed = compass_feed) -> None:
            sample = c.poll()
            if sample is not None:
                feed.push(sample)

        def read_compass_once(c: Any = compass, feed: CompassFeed = compass_feed) -> None:
            sample = c.read_once()
            if not isinstance(sample, str):
                feed.push(sample)

        readers.append(_Reader("compass", poll_compass, cfg.compass.period_s))
        arrivals[(I2C_IFACE, cfg.compass.address)] = read_compass_once

    # -- gyro ------------------------------------------------------------------------------
    gyro_source = gyro_feed = None
    if cfg.gyro.enabled:
        from firmware_bridge.devices import gyro_sources as gs

        integrator = GyroIntegrator(max_gap_s=cfg.gyro.stale_after_s)
        gyro_feed = GyroFeed(integrator)
        url = cfg.gyro.transport
        if cfg.gyro.source == "i2c-adc":
            from firmware_bridge.devices.ads1115 import Ads1115

            bus = open_i2c(url)
            adc = Ads1115(bus, address=cfg.gyro.address, port_name=getattr(bus, "port", url))

            def configure_adc(adc: Any = adc) -> None:
                adc.configure((0, None), pga_fs_v=cfg.gyro.adc_full_scale_v, data_rate_sps=250, continuous=True)

            pending: Callable[[], None] | None = None
            try:
                configure_adc()
            except BridgeError as exc:  # a missing ADC is not fatal: the gyro stays "waiting" until it answers
                log.warning("gyro ADC: %s; configured when it answers", exc)
                pending = configure_adc
            spec = ADS1115_6V144 if cfg.gyro.adc_full_scale_v == 6.144 else \
                AdcSpec(16, True, cfg.gyro.adc_full_scale_v, name="ads1115")
            gyro_source = gs.I2cAdcGyroSource(adc, _gyro_model(cfg, spec), clock, rate_hz=cfg.gyro.rate_hz,
                                              stale_after_s=cfg.gyro.stale_after_s, start=False, configure=pending)
            timers.append(gyro_source.start)  # its own clock timer, started with the readers
            arrivals[(I2C_IFACE, cfg.gyro.address)] = gyro_source.read_once
        elif cfg.gyro.source == "can-adc":
            from firmware_bridge.devices.crs03 import ADC12_5V

            bus = openers.open_can(url)
            if wrap is not None:
                bus = wrap.wrap_can(bus, CAN_IFACE)
            gyro_source = gs.CanAdcGyroSource(bus, _gyro_model(cfg, ADC12_5V), clock,
                                              mode="poll" if clock.simulated else "notifier",
                                              stale_after_s=cfg.gyro.stale_after_s)
            if clock.simulated:
                readers.append(_Reader("gyro", gyro_source.pump, 1.0 / cfg.gyro.rate_hz))
            arrivals[(CAN_IFACE, None)] = gyro_source.pump
            closers.append(bus.shutdown)
        else:  # gyropac: P2OS's 10-bit A/D, below 512 = counter-clockwise
            gyro_source = gs.GyroPacSource(_gyro_model(cfg, ADC10_5V, sign=-1), clock,
                                           stale_after_s=max(cfg.gyro.stale_after_s, 0.35))
            robot.add_listener(gyro_source.listener)
        gyro_source.add_listener(gyro_feed.push)
        closers.append(gyro_source.close)

    accel = accel_feed = accel_reader = None
    if cfg.accel.enabled:
        accel, accel_feed, accel_reader = _open_accel(cfg, clock, open_i2c, readers, arrivals)

    # -- filters, bridge, scheduler ---------------------------------------------------------
    filters = build_filters(cfg, modes, calibration)
    # a repeating sensor is reported and not fused
    attach_stuck_detectors(encoders, gyro_feed, compass_feed, accel=accel_feed)
    limits = BridgeLimits(gyro_stale_after_s=cfg.gyro.stale_after_s, compass_stale_after_s=cfg.compass.stale_after_s,
                          accel_stale_after_s=cfg.accel.stale_after_s)
    bridge = NavigationBridge(clock=clock, filters=filters, encoders=encoders, gyro=gyro_feed,
                              compass=compass_feed, sinks=sinks, limits=limits, link_state=lambda: robot.state,
                              on_record=on_record, accel=accel_feed)
    policy = None
    s = cfg.scheduler
    if s.fifo_priority or s.lock_memory or s.cpu_affinity:
        policy = RealtimePolicy(fifo_priority=s.fifo_priority or None, lock_memory=s.lock_memory,
                                cpu_affinity=tuple(s.cpu_affinity))
    scheduler = FixedRateScheduler(bridge.tick, rate_hz=s.rate_hz, clock=clock, realtime=policy)
    bridge.timing = scheduler.stats
    if accel_reader is not None:  # the FIFO drained just before each tick (runtime/accel_drain.py)
        drains = AccelDrainSchedule(cfg.accel.rate_hz, scheduler.period_s, lambda: scheduler.next_due_s)
        accel_reader.next_wake_s = drains.next_wake_s
    return Station(config=cfg, clock=clock, robot=robot, bridge=bridge, scheduler=scheduler, filters=filters,
                   encoders=encoders, gyro_feed=gyro_feed, compass_feed=compass_feed, compass=compass,
                   gyro_source=gyro_source, accel=accel, accel_feed=accel_feed, sinks=sinks, capture=capture, rig=rig,
                   readers=readers, closers=closers,
                   modes=modes, calibration=calibration, arrivals=arrivals, _timers=timers,
                   compass_auto_offset=cfg.compass.enabled and cfg.compass.heading_offset_deg == "auto")
