"""Fleet replay: many captures, one task each, one Parquet row per capture and mode.

``firmware-bridge replay A.pcapng B.pcapng ... | DIR --summary OUT.parquet [--out DIR] [--executor ...]``

A :class:`ReplayTask` is the capture's path, the config (plain dicts) and the
modes; :func:`run_replay_task` replays it through the one station
(:class:`~firmware_bridge.capture.replay.CaptureReplay`), counting over its
records as they come, and returns plain data: the capture's ``replay --json``
summary and its rows (:data:`FLEET_COLUMNS`). The robot's name and serial are
what the driver decoded from the recorded SYNC2 reply and CONFIGpac
(``station.robot.robot_info``, ``station.robot.config``); the start time is the
capture's session block's timestamp. The capture (and ``--out DIR``) must be
reachable under the same path by every worker (shared storage on a cluster).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_bridge.cluster.montecarlo import config_from_plain, config_to_plain
from firmware_bridge.cluster.tables import Column
from firmware_bridge.config import BridgeConfig
from firmware_bridge.errors import CaptureError
from firmware_bridge.estimation.accel_update import UPDATE_NAMES
from firmware_bridge.runtime.simulate import CALIBRATION_NAMES

__all__ = ["ReplayTask", "run_replay_task", "fleet_captures", "fleet_command", "FLEET_COLUMNS", "DEVICES"]

DEVICES = ("robot", "encoders", "gyro", "compass", "accel")
#: the updates a record may carry: A and B in every mode's record, C (along the track) and C_lat (across it)
#: only in oga and ogca's (estimation/accel_update.py); a row's columns of an update it lacks are null
UPDATES = ("A", "B") + UPDATE_NAMES
_ROTATED = re.compile(r"^(?P<stem>.+)\.(?P<n>\d+)\.pcapng$")


@dataclass(frozen=True)
class ReplayTask:
    path: str
    config: Mapping[str, Any] = field(default_factory=dict)
    modes: tuple[str, ...] | None = None
    out_path: str | None = None  # this capture's JSON lines
    name: str | None = None  # the capture as the user named it (default: path)

    @property
    def shown(self) -> str:
        return self.name or self.path


def replay_label(task: ReplayTask) -> str:
    return f"capture {task.shown}"


FLEET_COLUMNS: list[Column] = [
    Column("file", "string", "the capture"),
    Column("mode", "string", "the fusion mode of the row's estimates"),
    Column("robot_name", "string", "the robot's name (its SYNC2 reply)"),
    Column("robot_serial", "string", "its serial number (its CONFIGpac; null if it sent none)"),
    Column("robot_model", "string", "the model the driver chose (SYNC2 subtype, or the config's)"),
    Column("start_time", "timestamp", "when the capture started (its session block), UTC"),
    Column("duration_s", "float64", "capture time covered"),
    Column("ticks", "int64", "ticks replayed"),
    Column("records", "int64", "estimates of this mode"),
    Column("distance_m", "float64", "distance driven: the sum of |left + right| / 2 of the fused increments"),
    Column("identical_to_capture", "bool", "every tick's records equal the recorded run's (null: none recorded)"),
    Column("x_m", "float64", "final pose"), Column("y_m", "float64", "final pose"),
    Column("theta_rad", "float64", "final heading"), Column("valid", "bool", "the final estimate is valid"),
    Column("cov_xx", "float64", "final pose covariance (m^2, m rad, rad^2)"), Column("cov_xy", "float64", ""),
    Column("cov_xtheta", "float64", ""), Column("cov_yy", "float64", ""), Column("cov_ytheta", "float64", ""),
    Column("cov_thetatheta", "float64", ""),
] + [c for name in CALIBRATION_NAMES for c in (
    Column(name, "float64", f"final estimate of {name}"), Column(f"{name}_sigma", "float64", "its std"))] + [
    Column("update_a_applied", "int64", "updates A applied"), Column("update_a_rejected", "int64", "... rejected"),
    Column("update_a_acceptance", "float64", "applied / (applied + rejected); null without any"),
    Column("update_b_applied", "int64", "updates B applied"), Column("update_b_rejected", "int64", "... rejected"),
    Column("update_b_resets", "int64", "heading resets to a recovered compass"),
    Column("update_b_acceptance", "float64", "applied / (applied + rejected + resets); null without any"),
    Column("compass_failures", "int64", "times the compass state became failed"),
    Column("nis_a_mean", "float64", "mean NIS of update A (applied and rejected)"),
    Column("nis_b_mean", "float64", "mean NIS of update B"),
    Column("update_c_applied", "int64", "updates C along the track applied (null: a mode without C)"),
    Column("update_c_rejected", "int64", "... rejected (a slip the accelerometer saw)"),
    Column("update_c_acceptance", "float64", "applied / (applied + rejected); null without any"),
    Column("update_c_lat_applied", "int64", "updates C across the track applied (null: a mode without C)"),
    Column("update_c_lat_rejected", "int64", "... rejected"),
    Column("update_c_lat_acceptance", "float64", "applied / (applied + rejected); null without any"),
    Column("nis_c_mean", "float64", "mean NIS of update C along the track"),
    Column("nis_c_lat_mean", "float64", "mean NIS of update C across it"),
] + [Column(f"{d}_ok_fraction", "float64", f"fraction of ticks with {d} ok (null: no such device in the run)")
     for d in DEVICES] + [
    Column("decode_drops", "int64", "P2OS decoder drops (bad checksums, garbage, ...)"),
    Column("bad_records", "int64", "capture records that could not be replayed"),
    Column("warnings", "int64", "replay warnings"),
]


class _ModeCounts:
    """What one mode's records add up to."""

    def __init__(self) -> None:
        self.records = 0
        self.updates: Counter[str] = Counter()
        self.nis_sum = dict.fromkeys(UPDATES, 0.0)
        self.nis_n = dict.fromkeys(UPDATES, 0)
        self.seen: set[str] = set()  # the updates and devices the records carried
        self.ok: Counter[str] = Counter()
        self.compass_failures = 0
        self._compass_state = "ok"
        self.last: dict[str, Any] | None = None

    def add(self, rec: Mapping[str, Any]) -> None:
        self.records += 1
        for key, outcome in rec["updates"].items():
            self.seen.add(key)
            self.updates[f"{key}:{outcome}"] += 1
            nis = rec["nis"].get(key)
            if nis is not None:
                self.nis_sum[key] += nis
                self.nis_n[key] += 1
        health = rec["health"]
        for device in DEVICES:
            if device in health:
                self.seen.add(device)
                self.ok[device] += health[device] == "ok"
        state = rec["compass_state"]
        if state == "failed" and self._compass_state != "failed":
            self.compass_failures += 1
        self._compass_state = state
        self.last = dict(rec)


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def _row(path: str, mode: str, counts: _ModeCounts, summary: Mapping[str, Any], robot: Mapping[str, Any],
         distance_m: float) -> dict[str, Any]:
    last = counts.last or {}
    cov = last.get("cov") or [[math.nan] * 3] * 3
    u = counts.updates
    stats = summary["stats"]
    row: dict[str, Any] = {
        "file": path, "mode": mode, **robot, "duration_s": summary["duration_s"], "ticks": summary["ticks"],
        "records": counts.records, "distance_m": distance_m, "identical_to_capture": summary["identical_to_capture"],
        "x_m": last.get("x_m"), "y_m": last.get("y_m"), "theta_rad": last.get("theta_rad"), "valid": last.get("valid"),
        "cov_xx": cov[0][0], "cov_xy": cov[0][1], "cov_xtheta": cov[0][2], "cov_yy": cov[1][1],
        "cov_ytheta": cov[1][2], "cov_thetatheta": cov[2][2],
        "update_a_applied": u["A:applied"], "update_a_rejected": u["A:rejected"],
        "update_a_acceptance": _ratio(u["A:applied"], u["A:applied"] + u["A:rejected"]),
        "update_b_applied": u["B:applied"], "update_b_rejected": u["B:rejected"], "update_b_resets": u["B:reset"],
        "update_b_acceptance": _ratio(u["B:applied"], u["B:applied"] + u["B:rejected"] + u["B:reset"]),
        "compass_failures": counts.compass_failures,
        "nis_a_mean": _ratio(counts.nis_sum["A"], counts.nis_n["A"]),  # type: ignore[arg-type]
        "nis_b_mean": _ratio(counts.nis_sum["B"], counts.nis_n["B"]),  # type: ignore[arg-type]
        "decode_drops": sum(v for k, v in stats.items() if k.startswith("p2os_")),
        "bad_records": stats.get("undecodable_records", 0) + stats.get("bad_records", 0),
        "warnings": len(summary["warnings"]),
    }
    for key in UPDATE_NAMES:
        col = key.lower()
        carried = key in counts.seen
        applied, rejected = u[f"{key}:applied"], u[f"{key}:rejected"]
        row[f"update_{col}_applied"] = applied if carried else None
        row[f"update_{col}_rejected"] = rejected if carried else None
        row[f"update_{col}_acceptance"] = _ratio(applied, applied + rejected)
        row[f"nis_{col}_mean"] = _ratio(counts.nis_sum[key], counts.nis_n[key])  # type: ignore[arg-type]
    for name in CALIBRATION_NAMES:
        row[name] = (last.get("calib") or {}).get(name)
        row[f"{name}_sigma"] = (last.get("calib_sigma") or {}).get(name)
    for device in DEVICES:
        row[f"{device}_ok_fraction"] = _ratio(counts.ok[device], counts.records) if device in counts.seen else None
    return row


def run_replay_task(task: ReplayTask) -> dict[str, Any]:
    """What a worker runs for one capture: ``{"path", "summary" (replay --json's), "rows"}``."""
    from firmware_bridge.capture.replay import CaptureReplay
    from firmware_bridge.capture.replay_cli import summary_of
    from firmware_bridge.capture.session import first_session
    from firmware_bridge.runtime.outputs import AtomicFile
    from firmware_bridge.runtime.sinks import JsonLinesSink, json_safe

    cfg = config_from_plain(task.config)
    counts: dict[str, _ModeCounts] = {}
    target = AtomicFile(task.out_path, encoding="utf-8") if task.out_path else None
    sink = JsonLinesSink(target.open()) if target is not None else None

    def on_record(rec: dict[str, Any]) -> None:
        counts.setdefault(rec["mode"], _ModeCounts()).add(rec)
        if sink is not None:
            sink.write(rec)

    distance = [0.0]

    def on_tick(inputs: Any, records: Any) -> None:
        inc = inputs.increment
        if inc is not None and inc.t1_s > inc.t0_s:
            distance[0] += abs(inc.d_left_m + inc.d_right_m) / 2.0

    ok = False
    try:
        replay = CaptureReplay(task.path, cfg, modes=list(task.modes) if task.modes else None, on_record=on_record)
        replay.station.bridge.tick_listeners.append(on_tick)
        result = replay.run()
        if result.records == 0:
            raise CaptureError("nothing to replay: no estimate came out of it (no packets, or the run ended "
                               "before its first tick)", path=task.shown)
        ok = True
    finally:
        if sink is not None:
            sink.close()
        if target is not None:
            target.commit() if ok else target.discard()
    summary = json_safe(summary_of(task.shown, result))
    robot = replay.station.robot
    session = first_session(task.path)
    identity = {"robot_name": robot.robot_info.name if robot.robot_info is not None else None,
                "robot_serial": robot.config.serial if robot.config is not None else None,
                "robot_model": robot.params.subclass if robot.params is not None else None,
                "start_time": int(session["_t_ns"]) if session else None}
    rows = [_row(task.shown, mode, c, summary, identity, distance[0]) for mode, c in counts.items()]
    return {"path": task.shown, "summary": summary, "rows": json_safe(rows)}


# -- the command ---------------------------------------------------------------------------------------------
def fleet_captures(paths: Sequence[str], *, logs_allowed: bool = True) -> list[str]:
    """The captures named: files as given, a folder's ``*.pcapng`` (rotated successors ``X.N.pcapng``
    of a present ``X.pcapng`` are part of it, not captures of their own). ArgumentTypeError if none
    or if a path is missing or not a capture. ``logs_allowed``: the command takes one sensor log
    instead (replay), which the message for a log among several says; tune takes none."""
    out: list[str] = []
    for text in paths:
        p = Path(text)
        if p.is_dir():
            found = sorted(str(f) for f in p.glob("*.pcapng") if f.is_file() and not _is_successor(f))
            if not found:
                raise argparse.ArgumentTypeError(f"folder {text!r} holds no .pcapng capture")
            out.extend(found)
        elif not p.is_file():
            raise argparse.ArgumentTypeError(f"{text}: no such capture")
        elif p.suffix.lower() == ".csv":
            raise argparse.ArgumentTypeError(
                f"{text}: a sensor log; replay several captures (.pcapng) or one log" if logs_allowed
                else f"{text}: a sensor log; tune takes captures (.pcapng) only, whose raw bus traffic it replays")
        else:
            out.append(text)
    if len(set(map(os.path.realpath, out))) != len(out):
        raise argparse.ArgumentTypeError("a capture is named twice")
    return out


def _is_successor(path: Path) -> bool:
    m = _ROTATED.match(path.name)
    return bool(m) and (path.parent / f"{m.group('stem')}.pcapng").exists()


def jsonl_paths(captures: Sequence[str], out_dir: str) -> list[str]:
    """``DIR/<capture name>.jsonl`` per capture; ArgumentTypeError if two would share one."""
    names = [Path(c).stem + ".jsonl" for c in captures]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise argparse.ArgumentTypeError(f"two captures would write {os.path.join(out_dir, dup[0])}: give "
                                         "captures of different names")
    return [os.path.join(out_dir, n) for n in names]


def fleet_command(args: Any, cfg: BridgeConfig) -> int:
    """``replay`` of several captures (the parser checked the options and listed ``args.captures``)."""
    import json

    from firmware_bridge.cluster.executor import ExecutorSpec, run_tasks
    from firmware_bridge.cluster.tables import write_table
    from firmware_bridge.runtime.progress import Progress
    from firmware_bridge.runtime.sinks import json_safe

    captures: list[str] = args.captures
    plain = config_to_plain(cfg)
    modes = tuple(args.modes) if args.modes else None
    outs: list[str | None] = list(jsonl_paths(captures, args.out)) if args.out else [None] * len(captures)
    if args.out:
        Path(args.out).mkdir(exist_ok=True)  # its parent exists (checked when parsed)
    # absolute paths: a worker's working folder is not this one (on a cluster: the same shared storage)
    tasks = [ReplayTask(os.path.abspath(c), plain, modes, os.path.abspath(o) if o else None, name=c)
             for c, o in zip(captures, outs)]
    progress = Progress("captures", unit="capture", enabled=not args.no_progress)
    with progress.start(len(tasks)):
        outcome = run_tasks(run_replay_task, tasks, executor=args.executor or ExecutorSpec(), workers=args.workers,
                            label=replay_label, progress=progress, name="replay")
    done = outcome.succeeded
    if args.summary and outcome.exit_code != 2:  # every capture bad input: nothing to write, nothing overwritten
        write_table(args.summary, [row for r in done for row in r["rows"]], FLEET_COLUMNS)
    for failure in outcome.failures:
        print(f"firmware-bridge: replay: {failure}", file=sys.stderr)
    if args.json:
        print(json.dumps(json_safe({"captures": [r["summary"] for r in done],
                                    "failed": [f.record("capture") for f in outcome.failures]}),
                         indent=2, allow_nan=False))
    else:
        for r in done:
            s = r["summary"]
            finals = ", ".join(f"{m} x={f['x_m']:+.3f} y={f['y_m']:+.3f} th={f['theta_rad']:+.3f}"
                               for m, f in s["final"].items())
            print(f"{s['file']}: {s['records']} records, {s['ticks']} ticks over {s['duration_s']:.1f} s; {finals}",
                  file=sys.stderr)
    return outcome.exit_code
