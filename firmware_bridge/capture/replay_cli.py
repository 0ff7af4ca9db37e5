"""``firmware-bridge replay FILE``: a capture (.pcapng) or a sensor log (.csv) through the filter.

Prints a summary (records, capture duration, speed as a multiple of real time,
final pose per mode, drops and warnings) on stderr, or as JSON on stdout with
``--json``; ``--out FILE.jsonl`` writes every record in the daemon's
JSON-lines schema. A malformed file raises CaptureError (the CLI exits 2).
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

from firmware_bridge.config import BridgeConfig
from firmware_bridge.errors import CaptureError
from firmware_bridge.runtime.outputs import AtomicFile
from firmware_bridge.runtime.progress import Progress
from firmware_bridge.runtime.sinks import JsonLinesSink, json_safe

__all__ = ["replay_command", "summary_of"]


def _is_csv(path: str) -> bool:
    """A sensor log by its suffix (``.csv``; ``.pcapng`` is a capture whatever it holds), else by its first
    byte (a log starts with its ``#`` metadata or its ``t_s`` header)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise CaptureError(f"cannot open: {exc.strerror or exc}", path=path) from None
    if path.lower().endswith((".csv", ".pcapng")):
        return path.lower().endswith(".csv")
    return head[:1] in (b"#", b"t")


def summary_of(path: str, result: Any) -> dict[str, Any]:
    """The ``--json`` summary of one replay."""
    return {
        "file": path,
        "records": result.records,
        "ticks": result.ticks,
        "duration_s": result.duration_s,
        "wall_s": result.wall_s,
        "x_realtime": result.x_realtime if result.wall_s > 0 else None,
        "recomputed": result.recomputed,
        "identical_to_capture": result.identical_to_capture,
        "ticks_compared": result.ticks_compared,
        "ticks_differing": result.ticks_differing,
        "final": {m: {k: r[k] for k in ("t", "x_m", "y_m", "theta_rad", "valid")} for m, r in result.final.items()},
        "stats": {k: v for k, v in result.stats.items() if v},
        "warnings": list(result.warnings),
    }


def _verdict(result: Any) -> str:
    same = result.identical_to_capture
    if same is None:
        if result.other_modes:
            return "not compared: other modes than the capture's (warning below)"
        return "nothing recorded to compare with"
    if same:
        return f"identical to the capture on all {result.ticks_compared} ticks"
    return f"DIFFERS from the capture on {result.ticks_differing} of {result.ticks_compared} ticks"


def _both(first: Any, second: Any) -> Any:
    if second is None:
        return first

    def call(rec: dict[str, Any]) -> None:
        first(rec)
        second(rec)
    return call


def _ros_sinks(args: Any, cfg: BridgeConfig, modes: list[str] | None, csv_log: bool) -> tuple[Any, Any]:
    """The MCAP sink of ``--mcap`` / ``[sinks] mcap`` (inline: a replay is deterministic) and the AtomicFile it
    writes through (renamed over the target when the replay succeeds, as ``--out``), or (None, None)."""
    path = getattr(args, "mcap", None) or cfg.sinks.mcap
    if not path:
        return None, None
    from firmware_bridge.ros.attach import build_ros_sinks, start_sessions
    from firmware_bridge.runtime.sinks import SinkSet

    target = AtomicFile(path, mode="wb")
    try:
        sinks = SinkSet(build_ros_sinks(cfg, modes=modes or [cfg.filter.mode], mcap=str(target.temp_path),
                                        foxglove=""), threaded=False)
    except BaseException:
        target.discard()
        raise
    if csv_log:  # a sensor log has no session: its times are the log's, only the estimate topics are written
        start_sessions(sinks, 0, {"source": "sensor log", "stamp": "the log's t_s", "wall_minus_clock_ns": "0"},
                       None)
    return sinks, target


def replay_command(args: Any, cfg: BridgeConfig) -> int:
    """Run one replay from parsed CLI arguments (file, modes, out, mcap, realtime, rate, json, no_progress).

    ``--out`` is written under a temporary name and renamed when the replay succeeds, so a failed
    replay leaves no file behind; a file that holds nothing to replay is a CaptureError (exit 2).
    """
    from firmware_bridge.capture.replay import replay_capture
    from firmware_bridge.capture.replay_csv import replay_sensor_log

    path = str(args.file)
    modes = list(args.modes) if getattr(args, "modes", None) else None
    csv_log = _is_csv(path)
    if not csv_log:  # a capture replays the modes it recorded (else the config's)
        from firmware_bridge.capture.session import replay_modes

        modes = replay_modes(path, modes, cfg.filter.mode)
    ros, ros_target = _ros_sinks(args, cfg, modes, csv_log)
    out = getattr(args, "out", None)
    try:
        target = AtomicFile(out, encoding="utf-8") if out and out != "-" else None
        if target is not None:
            target.open()  # (its lock now: a running daemon's file is refused before the work)
    except BaseException:
        if ros_target is not None:
            ros.close()
            ros_target.discard()
        raise
    sink = None
    if out == "-":
        sink = JsonLinesSink("-")
    elif target is not None:
        sink = JsonLinesSink(target.open())  # renamed over --out only when the replay succeeds
    progress = Progress(os.path.basename(path), unit="B", unit_scale=True,
                        enabled=not getattr(args, "no_progress", False))
    ok = False
    try:
        on_record = sink.write if sink is not None else None
        with progress:  # closed without a final line when the replay fails: the error is the last line
            if csv_log:
                if ros is not None:
                    on_record = _both(ros.emit, on_record)
                result = replay_sensor_log(path, cfg, modes=modes, rate_hz=getattr(args, "rate", None),
                                           on_record=on_record, realtime=bool(getattr(args, "realtime", False)))
            else:
                if getattr(args, "rate", None) is not None:
                    raise CaptureError("--rate applies to sensor logs (.csv); a capture replays its recorded "
                                       "ticks", path=path)
                from firmware_bridge.capture.reader import capture_files

                progress.start(sum(p.stat().st_size for p in capture_files(path)))

                def on_progress(bytes_done: int, bytes_total: int) -> None:
                    if bytes_total != progress.total:  # a rotated file grew or appeared meanwhile
                        progress.start(bytes_total)
                    progress.advance_to(bytes_done)

                options: dict[str, Any] = {"modes": modes, "on_record": on_record,
                                           "realtime": bool(getattr(args, "realtime", False)), "progress": on_progress}
                if ros is not None:  # the estimates and the raw samples to the ROS sinks too
                    from firmware_bridge.ros.capture import replay_into_sinks

                    result = replay_into_sinks(path, cfg, ros, **options)
                else:
                    result = replay_capture(path, cfg, **options)
            if result.records == 0:
                raise CaptureError("nothing to replay: no estimate came out of it (no packets, or the run "
                                   "ended before its first tick)", path=path)
        ok = True
    finally:
        if sink is not None:
            sink.close()
        if ros is not None:
            ros.close()
        for done in (target, ros_target):
            if done is not None:
                if ok:
                    done.commit()
                else:
                    done.discard()
    summary = summary_of(path, result)
    if getattr(args, "json", False):
        print(json.dumps(json_safe(summary), indent=2, default=str, allow_nan=False))
    else:
        speed = f"{result.x_realtime:.0f}x real time" if result.wall_s > 0 else "-"
        lines = [f"{path}: {result.records} records from {result.ticks} ticks over {result.duration_s:.1f} s "
                 f"({speed}, {'recomputed' if result.recomputed else 'recorded tick inputs'}, "
                 f"{_verdict(result)})"]
        for mode, r in summary["final"].items():
            lines.append(f"  {mode:9s} x={r['x_m']:+.4f} m  y={r['y_m']:+.4f} m  theta={r['theta_rad']:+.4f} rad"
                         f"  valid={r['valid']}")
        if summary["stats"]:
            lines.append("  counts: " + ", ".join(f"{k}={v}" for k, v in sorted(summary["stats"].items())))
        for w in result.warnings[:20]:
            lines.append(f"  warning: {w}")
        print("\n".join(lines), file=sys.stderr)
    return 0
