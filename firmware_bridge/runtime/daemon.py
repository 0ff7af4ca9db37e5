"""``firmware-bridge run``: the bridge as a daemon on the robot (or on emulated hardware).

Start-up: open every transport (``emu:`` ones on an emulated rig driven by the
real clock), start the device readers, connect to the robot (retrying with
backoff for as long as it takes; the daemon never gives up on the link), measure
the gyro null at standstill, then start the fixed-rate tick. With an emulated
robot a mission drives the configured route.

With ``[passthrough] listen`` or ``pty`` (``run --passthrough``) the robot's
application reaches the robot through the bridge (:mod:`firmware_bridge.runtime.passthrough`),
started before the robot link so that a port in use fails at once (one line,
exit 1; an address this machine does not have: exit 2); with ``fused_pose`` its
SIPs carry the newest estimate of the ``[filter] mode``.

Shutdown on SIGTERM/SIGINT (or ``--duration``): the tick in progress finishes,
the readers stop, the robot gets ENABLE 0 and CLOSE, sinks and the capture are
drained, flushed and closed, the learned calibration is saved (only when
``[calibration] file`` is set: there is no default place), exit code 0.

Outputs: every file the run writes (``--out``, ``--capture``, the ``[sinks]``,
``[capture]`` and ``[calibration]`` files) must be in an existing folder, and
is locked for the run (:mod:`firmware_bridge.runtime.outputs`): a second daemon
given the same path exits 1 naming it and the first one's pid. A run that fails
before its station is built leaves no capture behind; the JSON-lines and CSV
files appear with their first record.

CPU (issue "Performance": under 5 % of a core at 10 Hz): the clock is a
:class:`~firmware_bridge.runtime.clock.RealClock` with a grid offset, so the periodic
callbacks on the clock-events thread (the 100 Hz gyro reads, and with emulated
hardware the motor controller, SIPs, compass updates) share their wake-ups, and
the tick's deadlines sit :data:`TICK_PHASE_S` after those instants, where that
thread is idle. The grid's offset is this process's own (the start time modulo
10 ms): two daemons on one machine on the same absolute grid would wake
together and fight for the cores.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from firmware_bridge.config import BridgeConfig
from firmware_bridge.errors import ConfigError
from firmware_bridge.runtime.assembly import Station, build_station
from firmware_bridge.runtime.clock import RealClock
from firmware_bridge.runtime.outputs import clash_problem, lock_outputs, output_problem
from firmware_bridge.runtime.sinks import CanPoseSink, CsvSink, JsonLinesSink, Sink, SinkSet, UdpSink
from firmware_bridge.transport import open_can
from firmware_bridge.transport.registry import load_plugin, parse_url

log = logging.getLogger("firmware_bridge.daemon")

__all__ = ["run_daemon", "build_sinks", "status_snapshot", "daemon_outputs", "check_outputs", "own_grid_offset_s",
           "stop_on_signal", "TICK_PHASE_S"]

#: tick deadlines this far after the clock-events thread's grid instants (which are 10 ms apart at
#: the default 100 Hz gyro rate): half way between them
TICK_PHASE_S = 0.005
_GRID_S = 0.01


def own_grid_offset_s() -> float:
    """This process's grid offset: the monotonic clock now, modulo the 10 ms grid (in effect random)."""
    return (time.monotonic_ns() % int(_GRID_S * 1e9)) / 1e9


def stop_on_signal(stop: threading.Event) -> Any:
    """A SIGTERM/SIGINT handler that sets ``stop`` from a short helper thread.

    A Python signal handler runs in the main thread between two bytecodes, possibly
    while that thread sits inside ``stop.wait()`` holding the event's own lock (not
    reentrant): ``stop.set()`` in the handler then waits for that lock forever. Seen
    in the test suite: a SIGTERM mid-run hung the daemon for good (its ``--duration``
    too, the main thread being stuck).
    """
    def handler(signum: int, frame: Any) -> None:
        threading.Thread(target=stop.set, name="signal-stop", daemon=True).start()

    return handler


def build_sinks(cfg: BridgeConfig, *, out: str | None, threaded: bool, clock: Any = None, rig: Any = None,
                mcap: str | None = None, foxglove: str | None = None) -> SinkSet:
    """The configured sinks (``out``, ``mcap``, ``foxglove`` override ``[sinks]`` keys; ``""`` is off)."""
    s = cfg.sinks
    sinks: list[Sink] = []
    if (s.mcap if mcap is None else mcap) or (s.foxglove if foxglove is None else foxglove):
        from firmware_bridge.ros.attach import build_ros_sinks

        # no /ground_truth in run, even on emulated hardware: it is for simulation (and would cost CPU here)
        sinks.extend(build_ros_sinks(cfg, modes=[cfg.filter.mode], mcap=mcap, foxglove=foxglove))
    jsonl = out if out is not None else s.jsonl
    if jsonl:
        sinks.append(JsonLinesSink(jsonl))
    if s.csv:
        sinks.append(CsvSink(s.csv))
    if s.udp:
        try:
            sinks.append(UdpSink(s.udp))
        except ValueError as exc:
            raise ConfigError(str(exc), key="sinks.udp", source=cfg.source) from None
    if s.can:
        opts = {"clock": clock, "rig": rig} if parse_url(s.can).scheme == "emu" else {}
        sinks.append(CanPoseSink(open_can(s.can, **opts)))
    return SinkSet(sinks, threaded=threaded, queue_size=s.queue_size)


def status_snapshot(station: Station, sinks: SinkSet, started_s: float, passthrough: Any = None) -> dict[str, Any]:
    b = station.bridge.status()
    timing = station.scheduler.stats.summary().to_dict()
    robot = station.robot
    out = {
        "uptime_s": round(station.clock.now() - started_s, 3),
        "robot": {"state": robot.state, "model": robot.params.subclass if robot.params is not None else None,
                  "model_source": robot.model_source, "odometry_source": robot.odometry_source,
                  "sips_received": robot.sips_received, "encoder_packets_received": robot.encoder_packets_received,
                  **{k: v for k, v in robot.stats.items()}},
        "health": b["health"],
        "feeds": b.get("feeds", {}),
        "bridge": b["counts"],
        "timing": timing,
        "scheduler": {"rate_hz": station.scheduler.rate_hz, "errors": station.scheduler.errors,
                      "realtime": station.scheduler.realtime_result},
        "sinks": sinks.stats(),
    }
    if station.compass is not None:
        out["compass"] = dict(station.compass.stats)
    if station.gyro_source is not None:
        st = station.gyro_source.stats
        out["gyro"] = {k: v for k, v in vars(st).items() if isinstance(v, int | float)}
    if station.accel is not None:  # the ADXL345 driver's counts: drains, samples, overruns, drops by reason
        out["accel"] = dict(station.accel.stats)
    if station.capture is not None:
        out["capture"] = station.capture.stats()
    if passthrough is not None:
        out["passthrough"] = passthrough.status()
    est = b.get("estimate")
    if est:
        out["estimate"] = est
    return out


def _pose_of(record: dict[str, Any] | None) -> tuple[float, float, float] | None:
    if record is None:
        return None
    return float(record["x_m"]), float(record["y_m"]), float(record["theta_rad"])


def _start_passthrough(cfg: BridgeConfig, station: Station, capture: Any) -> Any:
    p = cfg.passthrough
    if not (p.listen or p.pty):
        return None
    from firmware_bridge.runtime.passthrough import PassThrough

    listen = None
    if p.listen:
        host, _, port = p.listen.rpartition(":")
        listen = (host.strip("[]"), int(port))
    mode = cfg.filter.mode
    records = station.bridge.last_records
    pty = None if listen else ("" if p.pty == "auto" else p.pty)  # "auto": a pty without a symlink
    pt = PassThrough(station.robot, listen=listen, pty=pty, fused_pose=p.fused_pose,
                     pose_source=lambda: _pose_of(records.get(mode)), capture=capture)
    pt.start()
    return pt


def _status_line(snap: dict[str, Any], *, final: bool = False) -> str:
    """The status as one line; ``final`` (after the stop) labels the health as the last tick's."""
    t = snap["timing"]
    feeds = snap.get("feeds", {})
    ages = " ".join(f"{k}={v['age_s']:.2f}s" if v.get("age_s") is not None else f"{k}=never"
                    for k, v in feeds.items())
    est = next(iter(snap.get("estimate", {}).values()), None)
    pose = f"pose=({est['x_m']:.3f},{est['y_m']:.3f},{est['theta_rad']:.3f}) valid={est['valid']}" if est else "pose=-"
    r = snap["robot"]
    return (f"robot={r['state']} model={r['model']} odometry={r['odometry_source']} "
            f"{'health_at_last_tick' if final else 'health'}={snap['health']} "
            f"{pose} ticks={t['ticks']} "
            f"late p50/p99/max={t['lateness_p50_ms']:.2f}/{t['lateness_p99_ms']:.2f}/{t['lateness_max_ms']:.2f} ms "
            f"compute p99={t['compute_p99_ms']:.2f} ms overruns={t['overruns']} ages: {ages} "
            f"drops={ {k: v['dropped'] for k, v in snap['sinks'].items()} }")


def daemon_outputs(cfg: BridgeConfig, *, out: str | None, capture_path: str | None,
                   mcap: str | None = None) -> list[tuple[str, str]]:
    """The files a daemon run writes, as ``(where it was given, path)``: locked while it runs."""
    outputs = [("--out" if out is not None else "sinks.jsonl", out if out is not None else cfg.sinks.jsonl),
               ("sinks.csv", cfg.sinks.csv),
               ("--mcap" if mcap else "sinks.mcap", mcap or cfg.sinks.mcap),
               ("--capture" if capture_path else "capture.file", capture_path or cfg.capture.file),
               ("capture.can_log", cfg.capture.can_log if (capture_path or cfg.capture.file) else ""),
               ("calibration.file", cfg.calibration.file)]
    return [(where, path) for where, path in outputs if path and path != "-"]


def check_outputs(cfg: BridgeConfig, outputs: list[tuple[str, str]]) -> None:
    """The output rule (runtime/outputs.py) for the config's files: ConfigError (exit 2) naming the key."""
    for where, path in outputs:
        if where.startswith("--"):
            continue  # checked when the command line was parsed
        if where == "calibration.file" and Path(path).is_file():
            continue  # read at start, written back at the end
        problem = output_problem(path)
        if problem:
            raise ConfigError(problem, key=where, source=cfg.source)
    clash = clash_problem(outputs)
    if clash:  # two keys (or an option and a key) naming one file: each writer would wreck the other's
        raise ConfigError(clash, source=cfg.source)


def run_daemon(cfg: BridgeConfig, *, duration_s: float | None = None, out: str | None = None,
               capture_path: str | None = None, status_json: bool = False,
               stop_event: threading.Event | None = None, install_signals: bool = True,
               on_started: Any = None, on_listening: Any = None, mcap: str | None = None,
               foxglove: str | None = None, clock: RealClock | None = None) -> int:
    """Run until SIGTERM/SIGINT, ``duration_s`` or ``stop_event``. Returns the exit code.

    Every output file is checked first (ConfigError) and locked for the run (OutputInUse when
    another process holds it). ``on_started(station)`` is called once the ticks run (tests and
    embedding use it); ``on_listening(where)`` once the pass-through serves (``tcp://HOST:PORT``
    or the pty). ConfigError / TransportError when the pass-through cannot serve where configured.
    ``mcap`` / ``foxglove`` override ``[sinks] mcap`` / ``foxglove`` (the ``ros`` extra). ``clock``: the real
    clock to run on (benchmarks pass an instrumented one); by default a :class:`RealClock` on this
    process's own grid (:func:`own_grid_offset_s`).
    """
    from firmware_bridge.ros import require_extras

    require_extras(mcap=bool(cfg.sinks.mcap if mcap is None else mcap),
                   foxglove=bool(cfg.sinks.foxglove if foxglove is None else foxglove))
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
    outputs = daemon_outputs(cfg, out=out, capture_path=capture_path, mcap=mcap)
    check_outputs(cfg, outputs)
    with lock_outputs([path for _where, path in outputs]):
        return _run_locked(cfg, duration_s=duration_s, out=out, capture_path=capture_path, status_json=status_json,
                           stop_event=stop_event, install_signals=install_signals, on_started=on_started,
                           on_listening=on_listening, mcap=mcap, foxglove=foxglove, clock=clock)


def _run_locked(cfg: BridgeConfig, *, duration_s: float | None, out: str | None, capture_path: str | None,
                status_json: bool, stop_event: threading.Event | None, install_signals: bool,
                on_started: Any, on_listening: Any, mcap: str | None, foxglove: str | None,
                clock: RealClock | None) -> int:
    stop = stop_event or threading.Event()
    if install_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, stop_on_signal(stop))
    if cfg.scheduler.switch_interval_s > 0:
        sys.setswitchinterval(cfg.scheduler.switch_interval_s)
    calibration = None
    cal_path = cfg.calibration.file
    if cal_path and Path(cal_path).exists():
        from firmware_bridge.estimation.calibration import Calibration

        calibration = Calibration.load(cal_path)
        log.info("calibration loaded from %s", cal_path)
    if clock is None:
        clock = RealClock(grid_offset_s=own_grid_offset_s())
    grid_offset_s = clock.grid_offset_s or 0.0
    rig = sinks = capture = None
    try:
        urls = [cfg.robot.transport] + ([cfg.compass.transport] if cfg.compass.enabled else []) + \
            ([cfg.gyro.transport] if cfg.gyro.enabled and cfg.gyro.source != "gyropac" else []) + \
            ([cfg.accel.transport] if cfg.accel.enabled else [])
        if any(parse_url(u).scheme == "emu" for u in urls):
            from firmware_bridge.runtime.simulate import accel_rig_options

            plugin = load_plugin("emu")
            e = cfg.emulation
            # in real time only what this config reads is emulated, at a 20 ms controller loop (CPU)
            rig = plugin.build_rig(clock, plugin.RigOptions(seed=e.seed, errors=e.errors,
                                                            can_enabled=(cfg.gyro.source == "can-adc" and
                                                                         parse_url(cfg.gyro.transport).scheme
                                                                         == "emu"),  # not beside a real bus
                                                            gyropac_enabled=cfg.gyro.source == "gyropac",
                                                            control_period_s=0.02, encoder_packets=e.encoder_packets,
                                                            robot_model=e.robot_model, robot_name=e.robot_name,
                                                            robot_serial=e.robot_serial,
                                                            **accel_rig_options(cfg)))
        sinks = build_sinks(cfg, out=out, threaded=True, clock=clock, rig=rig, mcap=mcap, foxglove=foxglove)
        capture_file = capture_path or cfg.capture.file
        if cfg.capture.can_log and not capture_file:  # the CAN log is written beside a capture, not alone
            log.warning("[capture] can_log = %r is not written: it goes with a capture ([capture] file or "
                        "--capture), and this run has none", cfg.capture.can_log)
        if capture_file:
            from firmware_bridge.capture.session import CaptureSession

            capture = CaptureSession(capture_file, clock=clock, threaded=True,
                                     max_bytes=cfg.capture.max_bytes or None, can_log=cfg.capture.can_log or None,
                                     config=cfg)
        station = build_station(cfg, clock, rig=rig, sinks=sinks, capture=capture, calibration=calibration)
        from firmware_bridge.ros.attach import attach_ros_outputs

        attach_ros_outputs(station, sinks)  # the raw samples to the ROS sinks (a no-op without them)
    except BaseException:  # nothing ran: close what was opened, leave no capture of nothing behind
        if sinks is not None:
            sinks.close()
        if capture is not None:
            capture.close()
            _remove_capture(capture.path)
        if rig is not None:
            rig.close()
        clock.close()
        raise
    return _run_station(station, cfg, clock, rig, sinks, capture, stop, duration_s, status_json, on_started,
                        on_listening, grid_offset_s)


def _remove_capture(path: str) -> None:
    from firmware_bridge.capture.reader import capture_files

    for p in capture_files(path):
        Path(p).unlink(missing_ok=True)


def _run_station(station: Station, cfg: BridgeConfig, clock: Any, rig: Any, sinks: SinkSet, capture: Any,
                 stop: threading.Event, duration_s: float | None, status_json: bool, on_started: Any,
                 on_listening: Any, grid_offset_s: float) -> int:
    cal_path = cfg.calibration.file
    station.scheduler.phase_s = (grid_offset_s + TICK_PHASE_S) % station.scheduler.period_s
    started = clock.now()
    exit_code = 0
    mission_thread = None
    passthrough = None
    serving = False  # until the pass-through serves, a failure is a start-up error: its line is the last
    try:
        passthrough = _start_passthrough(cfg, station, capture)
        serving = True
        if passthrough is not None and on_listening is not None:
            on_listening(passthrough.where)
        if rig is not None:
            e = cfg.emulation
            log.info("emulated hardware: %s, route %s, seed %d, errors %s%s", e.robot_model, e.route, e.seed,
                     e.errors, "" if e.encoder_packets else ", no ENCODER packets")
        station.start_readers_realtime()
        deadline = None if duration_s is None else started + duration_s
        while not stop.is_set() and station.robot.state != "connected":
            if deadline is not None and clock.now() >= deadline:
                break
            stop.wait(0.05)
        if station.robot.state == "connected" and not stop.is_set():
            station.calibrate_gyro_null(min(cfg.gyro.null_calibration_s,
                                            max(0.0, (deadline or 1e18) - clock.now())))
        if capture is not None:
            capture.attach_ticks(station)
        station.start_ticks_realtime()
        if on_started is not None:
            on_started(station)
        if rig is not None and cfg.emulation.route != "idle":
            mission_thread = threading.Thread(target=_drive_mission, args=(station, cfg, stop), name="mission",
                                              daemon=True)
            mission_thread.start()
        period = cfg.sinks.status_period_s
        next_status = clock.now() + period if period > 0 else None
        while not stop.is_set():
            now = clock.now()
            if deadline is not None and now >= deadline:
                break
            waits = [0.5]
            if deadline is not None:
                waits.append(deadline - now)
            if next_status is not None:
                if now >= next_status:
                    _log_status(station, sinks, started, status_json, passthrough)
                    next_status += period
                waits.append(max(next_status - now, 0.0))
            stop.wait(max(min(waits), 0.0))
        if station.scheduler.last_exception is not None:
            log.warning("last tick error: %r", station.scheduler.last_exception)
    finally:
        stop.set()
        if mission_thread is not None:  # no motion command may follow the CLOSE
            mission_thread.join(2.0)
        if passthrough is not None:  # an application still connected: the robot is stopped first
            passthrough.stop()
        station.stop()  # finishes the tick, stops readers, ENABLE 0 + CLOSE
        if serving:
            _log_status(station, sinks, started, status_json, passthrough, final=True)
        if not serving:
            pass  # nothing ran: no status, and the calibration file is left as it was
        elif cal_path and cfg.calibration.save_on_exit:
            try:
                next(iter(station.filters.values())).calibration().save(cal_path)
                log.info("calibration saved to %s", cal_path)
            except OSError as exc:
                log.error("could not save calibration to %s: %s", cal_path, exc)
                exit_code = 1
        elif not cal_path:
            log.info("calibration not saved: [calibration] file is not set")
        sinks.close()
        station.close()
        if capture is not None:
            capture.close()
        if rig is not None:
            rig.close()
        clock.close()
    return exit_code


def _log_status(station: Station, sinks: SinkSet, started: float, as_json: bool, passthrough: Any = None, *,
                final: bool = False) -> None:
    """One status (``final``: the one after the stop, where the robot's state is the closed link's
    and the device health is the last tick's, so it is labelled as such)."""
    snap = status_snapshot(station, sinks, started, passthrough)
    if as_json:
        print(json.dumps({"status": snap, "final": True} if final else {"status": snap}, default=str),
              file=sys.stderr, flush=True)
    else:
        log.info("%s: %s", "final status (stopped)" if final else "status", _status_line(snap, final=final))


def _drive_mission(station: Station, cfg: BridgeConfig, stop: threading.Event) -> None:
    from firmware_bridge.runtime.missions import route_mission

    mission = route_mission(cfg.emulation.route, laps=cfg.emulation.laps, seed=cfg.emulation.seed)
    mission.start(station.robot, station.clock.now())
    while not stop.is_set():
        try:
            if mission.update(station.clock.now(), station.robot.latest_status):
                log.info("mission %s finished", cfg.emulation.route)
                return
        except Exception:
            log.exception("mission failed")
            return
        stop.wait(0.1)
