"""``firmware-bridge calibrate compass``: the CMPS03's four-point calibration, driven by the robot.

The module's own procedure (devices.md 1.4; :meth:`Cmps03Compass.calibrate_point`):
point it exactly at magnetic N, E, S and W in turn and write 255 to register 15 at
each. A robot can do the pointing if it knows one bearing: ``start_bearing_deg``,
the robot's magnetic bearing at the start (checked with a needle compass; the
procedure's own instruction), from which it turns on its gyro to each cardinal point.
The residual deviation is measured before and after::

    sweep    at rest at n headings of a full turn (and back at the start): the compass heading
             theta_C against the gyro-integrated heading theta_G (the bridge's gyro baseline,
             mode "gyro"), r_k = wrap(theta_C - theta_G) averaged over hold_s at each stop
    closure  the compass reads the same at the start heading after the turn, so r_n - r_0 is
             the gyro's drift over the turn (scale error times 360 deg, plus bias times time):
             removed in proportion to the rotation, r_k -= (k/n) (r_n - r_0)
    residual r_k less its mean (the offset is not the deviation): RMS and largest |r_k|, and the
             fit B sin psi + C cos psi + D sin 2psi + E cos 2psi over the compass bearings psi_k

so the residual is measured against the gyro (the only reference a robot carries);
on emulated hardware it is also given against the truth: the emulated module's own
deviation over the bearings of the sweep. The closure also gives the gyro's scale
over the turn, which corrects the turns to the four points.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from firmware_bridge.angles import wrap_pi

__all__ = ["Sweep", "CalibrationReport", "CompassCalibrator", "run_compass_calibration", "format_report"]

CARDINALS_DEG = (0.0, 90.0, 180.0, 270.0)



@dataclass
class Sweep:
    """The residual deviation over a full turn (module docstring), in degrees."""

    bearings_deg: list[float]  # the compass bearing at each stop
    residual_deg: list[float]  # r_k after the closure correction, less its mean
    rms_deg: float
    max_deg: float
    fit_deg: dict[str, float]  # B, C, D, E over the bearings
    closure_deg: float  # r_n - r_0: the gyro's drift over the turn
    truth_rms_deg: float | None = None  # emulation: the module's true deviation over the same bearings
    truth_max_deg: float | None = None


@dataclass
class CalibrationReport:
    before: Sweep
    after: Sweep
    points: list[dict[str, float]] = field(default_factory=list)  # per cardinal: target, gyro heading, bearing
    gyro_scale_from_closure: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class CompassCalibrator:
    """Drives a started station's robot through sweeps and the four points (module docstring).

    ``wait(dt)`` lets time pass (a simulated clock advances, a real one sleeps); the heading
    comes from the station's records of mode ``gyro``, the compass from its feed.
    """

    def __init__(self, station: Any, wait: Callable[[float], None], *, max_rate_deg_s: float = 20.0,
                 tolerance_deg: float = 0.15, settle_s: float = 0.6, hold_s: float = 1.0,
                 timeout_s: float = 60.0) -> None:
        if "gyro" not in station.filters:
            raise ValueError("the station needs a filter of mode 'gyro' (its gyro-integrated heading)")
        if station.compass_feed is None:
            raise ValueError("the station has no compass")
        self.station = station
        self.wait = wait
        self.max_rate_deg_s = max_rate_deg_s
        self.tolerance_rad = math.radians(tolerance_deg)
        self.settle_s = settle_s
        self.hold_s = hold_s
        self.timeout_s = timeout_s
        self.scale = 1.0  # gyro rotation per true rotation, from a sweep's closure
        self._heading: float | None = None
        self._compass: list[tuple[float, float, float]] = []  # (t, theta_C, bearing)
        self._lock = threading.Lock()
        station.compass_feed.add_listener(self._on_compass)

    # -- inputs ------------------------------------------------------------------------------
    def on_record(self, rec: dict[str, Any]) -> None:
        """The station's record callback: keeps the gyro baseline's heading (unwrapped here)."""
        if rec.get("mode") != "gyro" or not rec.get("valid", False):
            return
        theta = float(rec["theta_rad"])
        with self._lock:
            if self._heading is None:
                self._heading = theta
            else:
                self._heading += wrap_pi(theta - self._heading)

    def _on_compass(self, sample: Any) -> None:
        with self._lock:
            self._compass.append((sample.t_s, sample.heading_rad, sample.bearing_deg))

    def heading(self) -> float:
        with self._lock:
            if self._heading is None:
                raise RuntimeError("no gyro heading yet (is the station ticking?)")
            return self._heading

    # -- motion ------------------------------------------------------------------------------
    def turn_to(self, target_rad: float) -> None:
        """Turn on the spot until the gyro heading (scale-corrected) is within tolerance, then stop and settle."""
        robot = self.station.robot
        robot.enable_motors(True)
        waited = 0.0
        while waited < self.timeout_s:
            err = target_rad - self.heading() / self.scale
            if abs(err) < self.tolerance_rad:
                break
            rate = max(1.0, min(self.max_rate_deg_s, 1.5 * math.degrees(abs(err))))
            robot.rvel(int(round(math.copysign(rate, err))))
            self.wait(0.1)
            waited += 0.1
        robot.rvel(0)
        robot.stop()
        self.wait(self.settle_s)

    def hold(self) -> tuple[float, float, float]:
        """At rest for hold_s: the mean of (theta_C - theta_G) over the readings, the mean bearing, theta_G."""
        with self._lock:
            self._compass.clear()  # only the readings taken while holding still
        self.wait(self.hold_s)
        theta_g = self.heading()
        with self._lock:
            readings = list(self._compass)
        if not readings:
            raise RuntimeError("no compass reading while holding still")
        diff = [wrap_pi(h - theta_g) for _, h, _ in readings]
        s = sum(math.sin(math.radians(b)) for _, _, b in readings)
        c = sum(math.cos(math.radians(b)) for _, _, b in readings)
        return (math.atan2(sum(math.sin(d) for d in diff), sum(math.cos(d) for d in diff)),
                math.degrees(math.atan2(s, c)) % 360.0, theta_g)

    # -- the procedure -----------------------------------------------------------------------
    def sweep(self, n: int, truth: Callable[[float], float] | None = None) -> Sweep:
        """Stops at n headings of a full counter-clockwise turn and back at the start (module docstring)."""
        if n < 5:
            raise ValueError("a sweep needs at least 5 headings (four harmonics and a mean)")
        start = self.heading() / self.scale
        r, bearings = [], []
        for k in range(n + 1):
            self.turn_to(start + 2.0 * math.pi * k / n)
            diff, bearing, _ = self.hold()
            r.append(diff)
            bearings.append(bearing)
        closure = wrap_pi(r[n] - r[0])
        corrected = np.array([r[k] - closure * k / n for k in range(n)])
        corrected = np.unwrap(corrected)
        residual = corrected - corrected.mean()
        psi = np.radians(bearings[:n])
        basis = np.column_stack([np.sin(psi), np.cos(psi), np.sin(2 * psi), np.cos(2 * psi), np.ones(n)])
        coef = np.linalg.lstsq(basis, residual, rcond=None)[0]
        # theta_C = theta - [d(psi) - d(psi0)]: the residual is minus the deviation (up to a constant)
        fit = {name: -math.degrees(float(v)) for name, v in zip("BCDE", coef[:4])}
        sw = Sweep([float(b) for b in bearings[:n]], [math.degrees(v) for v in residual],
                   math.degrees(float(np.sqrt(np.mean(residual ** 2)))), math.degrees(float(np.abs(residual).max())),
                   fit, math.degrees(closure))
        if truth is not None:
            dev = np.array([truth(b) for b in bearings[:n]])
            dev -= dev.mean()
            sw.truth_rms_deg = float(np.sqrt(np.mean(dev ** 2)))
            sw.truth_max_deg = float(np.abs(dev).max())
        return sw

    def four_points(self, start_bearing_deg: float) -> list[dict[str, float]]:
        """Turn to magnetic N, E, S, W (from the start bearing, on the gyro) and store each point."""
        compass = self.station.compass
        start = self.heading() / self.scale
        out = []
        for cardinal in CARDINALS_DEG:
            # heading is counter-clockwise, bearing clockwise: the target is start + (start bearing - cardinal)
            delta = math.radians(math.remainder(start_bearing_deg - cardinal, 360.0))
            self.turn_to(start + delta)
            _, bearing, theta_g = self.hold()
            done = compass.calibrate_point()
            out.append({"cardinal_deg": cardinal, "gyro_heading_deg": math.degrees(theta_g / self.scale),
                        "compass_bearing_deg": bearing, "points_done": float(done)})
        self.turn_to(start)  # back to where it started
        return out


def run_compass_calibration(cal: CompassCalibrator, *, start_bearing_deg: float = 0.0, n_headings: int = 16,
                            truth: Callable[[float], float] | None = None) -> CalibrationReport:
    """Sweep, the four points, sweep again (module docstring); the calibrator's station must be ticking
    and its records reach :meth:`CompassCalibrator.on_record`."""
    cal.wait(0.5)  # a first gyro record
    before = cal.sweep(n_headings, truth)
    # the closure is the gyro's drift over one turn: r_n - r_0 = -2 pi (s - 1) for a gyro reading s times
    # the true rotation; s corrects the turns to the four points (and the second sweep)
    cal.scale = 1.0 - math.radians(before.closure_deg) / (2.0 * math.pi)
    points = cal.four_points(start_bearing_deg)
    after = cal.sweep(n_headings, truth)
    return CalibrationReport(before, after, points, cal.scale)


def format_report(report: CalibrationReport) -> str:
    lines = ["CMPS03 four-point calibration (residual deviation: compass against the gyro-integrated heading at rest",
             "at each heading of a full turn, the gyro's drift over the turn removed by the closure at the start)"]
    for p in report.points:
        lines.append(f"  point {int(p['points_done'])}: magnetic {p['cardinal_deg']:5.1f} deg, gyro heading "
                     f"{p['gyro_heading_deg']:+7.2f} deg, compass read {p['compass_bearing_deg']:6.2f} deg")
    lines.append(f"  gyro scale over a turn (closure): {report.gyro_scale_from_closure:.5f}")
    for name, sw in (("before", report.before), ("after", report.after)):
        fit = " ".join(f"{k} {v:+.2f}" for k, v in sw.fit_deg.items())
        text = f"  {name:6}: residual RMS {sw.rms_deg:.2f} deg, max {sw.max_deg:.2f} deg (fit {fit} deg)"
        if sw.truth_rms_deg is not None:
            text += f"; truth (emulated module): RMS {sw.truth_rms_deg:.2f} deg, max {sw.truth_max_deg:.2f} deg"
        lines.append(text)
    return "\n".join(lines)
