"""``firmware-bridge calibrate compass``: options -> a station -> the four-point procedure -> the report.

All transports emulated (the built-in example): a lockstep run on a simulated clock
(seconds instead of the procedure's two to three minutes), with the emulated
module's true deviation in the report. Any real transport: the real clock, the
robot really turns (mind the space around it).
"""

from __future__ import annotations

import json
import sys
import threading
from typing import Any

from firmware_bridge.config import BridgeConfig
from firmware_bridge.runtime.compass_calibration import (
    CompassCalibrator,
    format_report,
    run_compass_calibration,
)

__all__ = ["calibrate_command"]


def calibrate_command(args: Any, cfg: BridgeConfig) -> int:
    if not (cfg.compass.enabled and cfg.gyro.enabled):
        print("firmware-bridge: calibrate compass needs the compass and the gyro ([compass] and [gyro] enabled)",
              file=sys.stderr)
        return 2
    from firmware_bridge.runtime.assembly import build_station
    from firmware_bridge.runtime.clock import RealClock, SimClock
    from firmware_bridge.transport.registry import UrlOpeners, load_plugin, parse_url

    urls = [cfg.robot.transport, cfg.compass.transport] + ([cfg.gyro.transport] if cfg.gyro.source != "gyropac" else [])
    emulated = [parse_url(u).scheme == "emu" for u in urls]
    clock: Any = SimClock() if all(emulated) else RealClock()
    rig = None
    if any(emulated):
        plugin = load_plugin("emu")
        e = cfg.emulation
        rig = plugin.build_rig(clock, plugin.RigOptions(seed=e.seed, errors=e.errors,
                                                        can_enabled=cfg.gyro.source == "can-adc",
                                                        gyropac_enabled=cfg.gyro.source == "gyropac",
                                                        encoder_packets=e.encoder_packets, robot_model=e.robot_model,
                                                        robot_name=e.robot_name, robot_serial=e.robot_serial))
    holder: dict[str, CompassCalibrator] = {}

    def forward(rec: dict[str, Any]) -> None:
        cal = holder.get("cal")
        if cal is not None:
            cal.on_record(rec)

    station = build_station(cfg, clock, modes=["gyro"], openers=UrlOpeners(clock, rig), rig=rig,
                            on_record=forward)
    stop = threading.Event()
    try:
        if clock.simulated:
            station.start_simulated()
            wait = clock.advance
        else:
            station.start_readers_realtime()
            station.robot.connect(timeout_s=15.0)
            station.calibrate_gyro_null(cfg.gyro.null_calibration_s)
            station.start_ticks_realtime()
            wait = stop.wait
        holder["cal"] = CompassCalibrator(station, wait)
        truth = None
        if rig is not None:
            module = rig.compass

            def truth(bearing_deg: float) -> float:  # the emulated module's deviation at that reading
                return module.deviation_deg((bearing_deg - module.offset_deg) % 360.0)
        report = run_compass_calibration(holder["cal"], start_bearing_deg=args.start_bearing_deg,
                                         n_headings=args.headings, truth=truth)
    finally:
        stop.set()
        station.stop()
        station.close()
        if rig is not None:
            rig.close()
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print(format_report(report))
    return 0
