"""The decoded sensor log: a capture's sensor readings as CSV, and the strict reader ``replay`` uses.

Format (one row per instant at which at least one sensor reported)::

    # wheelbase_m=0.357            nominal wheelbase (required by replay)
    # compass_offset_deg=123.4     theta_C = wrap(offset - bearing); absent: the first bearing
    # rate_hz=10.0                 optional: the tick rate of the run
    # tick_t0_s=2.24               optional: the first tick instant of the run
    t_s,left_m,right_m,gyro_rad_s,compass_deg,accel_x_m_s2,accel_y_m_s2
    2.2400000,12.0015,12.0007,,,,
    2.2500000,,,0.0012,,,
    2.3000000,,,0.0011,301.2,0.0213,-0.0042

* ``t_s`` -- seconds on the run's clock, strictly increasing;
* ``left_m``/``right_m`` -- cumulative distance each wheel's encoder reports
  (counts / nominal ticks per metre, systematic errors included);
* ``gyro_rad_s`` -- rate, counter-clockwise positive (after the start-up null calibration);
* ``compass_deg`` -- bearing, clockwise from north, as the CMPS03 reports it;
* ``accel_x_m_s2``/``accel_y_m_s2`` -- one ADXL345 sample (``[accel] enabled``): the specific
  force at the sensor in the body axes (x forward, y left), m/s^2, at the driver's stamp of the
  sample; both empty in every row when the capture has no accelerometer;
* an empty cell: no reading of that sensor at that time.

A log written before the accelerometer columns (header ``t_s,...,compass_deg``, 5 fields) is
read as before.

:func:`export_csv` decodes a capture with the real codecs and drivers (the
replay engine without filters) and writes the readings from the start of the
ticks on. :func:`read_sensor_csv` validates strictly: exact header, finite
numbers inside what the sensors can read (``_LIMITS``, the header lines' ``_META_RANGES``),
increasing time with at most an hour between rows, bounded line length; every problem is a
:class:`~firmware_bridge.errors.CaptureError` naming the line.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

from firmware_bridge.errors import CaptureError

__all__ = ["CSV_HEADER", "CSV_HEADER_V1", "SensorRow", "export_csv", "export_mcap", "read_sensor_csv"]

CSV_HEADER = "t_s,left_m,right_m,gyro_rad_s,compass_deg,accel_x_m_s2,accel_y_m_s2"
#: the header before the accelerometer columns (still read)
CSV_HEADER_V1 = "t_s,left_m,right_m,gyro_rad_s,compass_deg"
_FIELDS = {CSV_HEADER: 7, CSV_HEADER_V1: 5}
_MAX_LINE = 4096
_MAX_META = 64
#: what a robot's sensor can read, with a wide margin (a value past it is damage, not data): |bound| per column
_LIMITS = {"t_s": 1e10, "left_m": 1e6, "right_m": 1e6, "gyro_rad_s": 100.0,  # CRS03: 150 deg/s = 2.6 rad/s
           "accel_x_m_s2": 1000.0, "accel_y_m_s2": 1000.0}  # ADXL345: 16 g = 157 m/s^2
#: the header lines' ranges (replay_csv.py reads them)
_META_RANGES = {"tick_t0_s": (-1e10, 1e10), "rate_hz": (0.01, 100.0), "compass_offset_deg": (-360.0, 360.0),
                "gyro_bias_sigma_rad_s": (0.0, 1.0), "wheelbase_m": (0.05, 2.0)}
#: the longest pause between two rows: the replay ticks through it at the tick rate (a day of ticks at
#: 10 Hz is 864,000); a longer one is two logs run together or a damaged time
_MAX_GAP_S = 3600.0


@dataclass(frozen=True, slots=True)
class SensorRow:
    t_s: float
    left_m: float | None
    right_m: float | None
    gyro_rad_s: float | None
    compass_deg: float | None
    accel_x_m_s2: float | None = None
    accel_y_m_s2: float | None = None


def _fmt(v: float | None) -> str:
    return "" if v is None else repr(float(v))


def export_csv(capture_path: str | os.PathLike[str], out_csv: str | os.PathLike[str], cfg: Any) -> int:
    """Decode ``capture_path`` and write the sensor log to ``out_csv``; returns the number of rows."""
    from firmware_bridge.capture.replay import CaptureReplay
    from firmware_bridge.devices.samples import EncoderSample

    rows: dict[float, list[float | None]] = {}

    def on_sample(kind: str, sample: Any, ticking: bool) -> None:
        if not ticking:
            return
        row = rows.setdefault(sample.t_s, [None, None, None, None, None, None])
        if kind == "encoder":
            row[0], row[1] = sample.left_m, sample.right_m
        elif kind == "gyro":
            row[2] = sample.rate_rad_s
        elif kind == "accel":
            row[4], row[5] = sample.ax_m_s2, sample.ay_m_s2
        else:
            row[3] = sample.bearing_deg

    replay = CaptureReplay(capture_path, cfg)
    dcfg, station = replay.cfg, replay.station

    def ticking() -> bool:
        return station.startup is not None

    station.robot.add_listener(lambda s: on_sample("encoder", s, ticking()) if isinstance(s, EncoderSample) else None)
    if station.gyro_source is not None:
        station.gyro_source.add_listener(lambda s: on_sample("gyro", s, ticking()))
    if station.compass_feed is not None:
        station.compass_feed.add_listener(lambda s: on_sample("compass", s, ticking()))
    if station.accel_feed is not None:
        station.accel_feed.add_listener(lambda s: on_sample("accel", s, ticking()))
    result = replay.run()
    if not rows:  # a sensor log with a header only would read as bad input where it is used: say it here
        raise CaptureError("nothing to export: no sensor sample after the start-up in it (empty, or truncated "
                           "before the first tick)", path=os.fspath(capture_path))
    meta = {"wheelbase_m": dcfg.robot.wheelbase_m, "rate_hz": dcfg.scheduler.rate_hz}
    if station.compass is not None and station.compass.heading_offset_deg is not None:
        meta["compass_offset_deg"] = station.compass.heading_offset_deg
    if result.first_tick_s is not None:
        meta["tick_t0_s"] = result.first_tick_s
    if station.gyro_bias_prior is not None:
        meta["gyro_bias_sigma_rad_s"] = math.sqrt(station.gyro_bias_prior[1])
    with open(out_csv, "w", encoding="utf-8", newline="\n") as fh:
        for k, v in meta.items():
            fh.write(f"# {k}={v!r}\n")
        fh.write(CSV_HEADER + "\n")
        for t in sorted(rows):
            r = rows[t]
            fh.write(f"{t!r},{_fmt(r[0])},{_fmt(r[1])},{_fmt(r[2])},{_fmt(r[3])},{_fmt(r[4])},{_fmt(r[5])}\n")
    return len(rows)


def export_mcap(capture_path: str | os.PathLike[str], out_mcap: str, cfg: Any,
                modes: list[str] | None = None) -> int:
    """The capture as ROS 2 messages in MCAP: the estimates recomputed through the replay path, plus the
    raw samples (:mod:`firmware_bridge.ros.capture`), for ``modes``, else the modes the capture recorded,
    else the config's mode (as ``replay``). Returns the number of messages written."""
    from firmware_bridge.capture.session import replay_modes
    from firmware_bridge.ros.attach import build_ros_sinks
    from firmware_bridge.ros.capture import replay_into_sinks
    from firmware_bridge.runtime.sinks import SinkSet

    modes = replay_modes(capture_path, modes, cfg.filter.mode)
    ros = build_ros_sinks(cfg, modes=modes, mcap=out_mcap, foxglove="")
    sinks = SinkSet(ros, threaded=False)
    try:
        replay_into_sinks(capture_path, cfg, sinks, modes=modes)
    finally:
        sinks.close()
    return sum(s.messages for s in ros)


def _number(text: str, name: str, line_no: int, path: str) -> float | None:
    if text == "":
        return None
    try:
        v = float(text)
    except ValueError:
        raise CaptureError(f"line {line_no}: {name} {text[:40]!r} is not a number", path=path) from None
    if not math.isfinite(v):
        raise CaptureError(f"line {line_no}: {name} {text!r} is not finite", path=path)
    bound = _LIMITS.get(name)
    if bound is not None and not abs(v) <= bound:
        raise CaptureError(f"line {line_no}: {name} {text[:40]!r} is beyond what the sensor reads (|{name}| <= "
                           f"{bound:g})", path=path)
    lo_hi = _META_RANGES.get(name)
    if lo_hi is not None and not lo_hi[0] <= v <= lo_hi[1]:
        raise CaptureError(f"line {line_no}: {name}={text[:40]} outside {lo_hi[0]:g}..{lo_hi[1]:g}", path=path)
    return v


def read_sensor_csv(path: str | os.PathLike[str]) -> tuple[dict[str, float], list[SensorRow]]:
    """Read and validate a sensor log; returns (meta, rows). CaptureError names the line of any problem."""
    p = os.fspath(path)
    meta: dict[str, float] = {}
    rows: list[SensorRow] = []
    try:
        fh = open(p, encoding="utf-8", newline="")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise CaptureError(f"cannot open: {exc.strerror or exc}", path=p) from None
    with fh:
        header_seen = False
        n_fields = 0
        last_t = -math.inf
        line_no = 0
        while True:
            try:
                line = fh.readline(_MAX_LINE + 1)
            except UnicodeDecodeError as exc:
                raise CaptureError(f"line {line_no + 1}: not UTF-8 text ({exc.reason})", path=p) from None
            if not line:
                break
            line_no += 1
            if len(line) > _MAX_LINE:
                raise CaptureError(f"line {line_no}: longer than {_MAX_LINE} characters", path=p)
            text = line.rstrip("\r\n")
            if not header_seen:
                if text.startswith("#"):
                    key, sep, value = text[1:].strip().partition("=")
                    if not sep:
                        raise CaptureError(f"line {line_no}: comment line must be '# key=value'", path=p)
                    if len(meta) >= _MAX_META:
                        raise CaptureError(f"line {line_no}: more than {_MAX_META} header lines", path=p)
                    v = _number(value.strip(), key.strip(), line_no, p)
                    if v is None:
                        raise CaptureError(f"line {line_no}: {key.strip()} has no value", path=p)
                    meta[key.strip()] = v
                    continue
                if text not in _FIELDS:
                    raise CaptureError(f"line {line_no}: header must be exactly {CSV_HEADER!r} (or, without the "
                                       f"accelerometer, {CSV_HEADER_V1!r}), got {text[:80]!r}", path=p)
                header_seen = True
                n_fields = _FIELDS[text]
                continue
            if text == "":
                continue
            cells = text.split(",")
            if len(cells) != n_fields:
                raise CaptureError(f"line {line_no}: expected {n_fields} fields, got {len(cells)}", path=p)
            t = _number(cells[0], "t_s", line_no, p)
            if t is None:
                raise CaptureError(f"line {line_no}: t_s is empty", path=p)
            if not t > last_t:
                raise CaptureError(f"line {line_no}: t_s {t!r} does not increase (previous {last_t!r})", path=p)
            if last_t > -math.inf and t - last_t > _MAX_GAP_S:
                raise CaptureError(f"line {line_no}: t_s {t!r} is {t - last_t:.0f} s after the row before; more "
                                   f"than {_MAX_GAP_S:.0f} s between two rows is not one run", path=p)
            last_t = t
            left, right, gyro, comp = (_number(c, n, line_no, p) for c, n in
                                       zip(cells[1:], ("left_m", "right_m", "gyro_rad_s", "compass_deg")))
            if (left is None) != (right is None):
                raise CaptureError(f"line {line_no}: left_m and right_m must be given together", path=p)
            if comp is not None and not 0.0 <= comp < 360.0:
                raise CaptureError(f"line {line_no}: compass_deg {comp!r} outside [0, 360)", path=p)
            ax = ay = None
            if n_fields == 7:
                ax, ay = (_number(c, n, line_no, p) for c, n in zip(cells[5:], ("accel_x_m_s2", "accel_y_m_s2")))
                if (ax is None) != (ay is None):
                    raise CaptureError(f"line {line_no}: accel_x_m_s2 and accel_y_m_s2 must be given together",
                                       path=p)
            rows.append(SensorRow(t, left, right, gyro, comp, ax, ay))
        if not header_seen:
            raise CaptureError(f"no header line {CSV_HEADER!r}", path=p)
    return meta, rows
