"""``firmware-bridge simulate``: the whole stack in lockstep on simulated time, Monte Carlo over seeds.

One run::

    SimClock -> EmulatedRig (world + device emulators, found through the ``emu`` plugin)
             -> transports (bytes really cross them) -> drivers -> readers -> feeds
             -> scheduler ticks -> one IKF per mode, all fed the *same* sensor stream
    mission (route) drives the robot through the driver, as a user program would

Per run and mode: final position error (m), heading RMSE (deg), the final pose
NEES ``e^T P^-1 e`` (3 dof) and the final calibration estimates with their
sigmas against the truth. Over runs: median and 90th percentile, the average
NEES with its 95% chi-square band (``N * mean`` is chi-square with ``3N`` dof).
Runs go to a process pool (one per core).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware_bridge.config import ACCEL_MODES, BridgeConfig, default_config
from firmware_bridge.estimation.ikf import MODES
from firmware_bridge.runtime.assembly import build_station
from firmware_bridge.runtime.clock import SimClock
from firmware_bridge.runtime.missions import route_mission
from firmware_bridge.transport.registry import UrlOpeners, load_emulator_backend, parse_url

log = logging.getLogger(__name__)

__all__ = ["RunSpec", "RunResult", "simulate_run", "simulate_many", "summarize", "chi2_mean_bounds",
           "CALIBRATION_NAMES", "DEFAULT_MODES", "accel_rig_options", "simulation_config"]

CALIBRATION_NAMES = ("eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s")
#: the modes a run steps unless told otherwise: all but those with update C (oga, ogca), which need the
#: accelerometer (asking for them enables the emulated ADXL345; the other modes' figures are unchanged by it)
DEFAULT_MODES = tuple(m for m in MODES if m not in ACCEL_MODES)
MAX_ROUTE_S = 6 * 3600.0


def chi2_mean_bounds(dof_per_run: int, runs: int, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided ``prob`` band of the average of ``runs`` chi-square(dof_per_run) values.

    ``runs * mean`` is chi-square with ``k = runs * dof_per_run`` dof; its quantiles
    come from the Wilson-Hilferty cube-root approximation (accurate to ~1e-3 here:
    [2.360, 3.716] for 3 dof and 50 runs, as design/ikf-model.md gives).
    """
    from statistics import NormalDist

    k = dof_per_run * runs
    z = NormalDist().inv_cdf(0.5 + prob / 2)

    def q(zz: float) -> float:
        return k * (1 - 2 / (9 * k) + zz * math.sqrt(2 / (9 * k))) ** 3

    return q(-z) / runs, q(z) / runs


@dataclass(frozen=True)
class RunSpec:
    route: str = "rectangle"
    seed: int = 1
    modes: tuple[str, ...] = DEFAULT_MODES
    laps: int = 1
    errors: str = "table1"  # table1 | none | paper | table1-corner-K (emulators.rig.RigOptions)
    nonsystematic: bool = True
    compass_deviation: bool = True  # False: the emulated compass without its heading-dependent deviation
    compass_noise_deg: float = 1.0
    gyro_noise_density_deg_s_rthz: float = 0.05  # the emulated gyro's white rate noise (issue 16: tune's truth)
    floor: str = "default"  # the world's slip and bumps (emulators.world.FLOORS): "default", "slippery"
    capture_path: str | None = None
    config: BridgeConfig | None = None
    keep_trajectories: bool = False


@dataclass
class RunResult:
    spec: RunSpec
    sim_time_s: float
    truth_calibration: dict[str, float]
    metrics: dict[str, dict[str, Any]]  # per mode
    trajectories: dict[str, np.ndarray] = field(default_factory=dict)  # mode -> (t, x, y, theta); "truth"
    counts: dict[str, Any] = field(default_factory=dict)


def _wrap(a: np.ndarray | float) -> Any:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def _pose_nees(e: np.ndarray, cov: Any) -> float:
    """e^T P^-1 e for a pose error (x, y, theta) and its 3x3 covariance."""
    try:
        return float(e @ np.linalg.solve(np.array(cov), e))
    except np.linalg.LinAlgError:
        return math.inf


def accel_rig_options(cfg: BridgeConfig) -> dict[str, Any]:
    """The emulated rig's ADXL345 as ``[accel]`` says (none unless it is enabled on an ``emu:`` bus)."""
    if not cfg.accel.enabled or parse_url(cfg.accel.transport).scheme != "emu":
        return {}
    return {"accel": True, "accel_address": cfg.accel.address, "accel_lever_arm_m": tuple(cfg.accel.lever_arm_m)}


def floor_filter_noise(floor: str) -> dict[str, float]:
    """The ``[filter] noise`` figures of an emulated floor's slip episodes (the held slip model of oga/ogca,
    docs/update-c.md: ``accel_slip_rate_per_m``, ``accel_slip_length_m``, ``accel_slip_loss_mean``,
    ``accel_slip_loss_std``), the floor's own parameters (``NonSystematicErrors``: onset rate per metre
    between episodes, length in wheel travel, the common loss' mean and sigma); empty for a floor without
    episodes."""
    from emulators.world import FLOORS

    ns = FLOORS[floor]()
    if ns.slip_episode_rate_per_m <= 0.0:
        return {}
    return {"accel_slip_rate_per_m": ns.slip_episode_rate_per_m, "accel_slip_length_m": ns.slip_episode_length_m,
            "accel_slip_loss_mean": ns.slip_episode_loss_mean, "accel_slip_loss_std": ns.slip_episode_loss_sigma}


def simulation_config(spec: RunSpec) -> BridgeConfig:
    """The run's config: ``spec.config`` (else the default), with the emulated accelerometer enabled when a
    mode has update C (oga, ogca) and the config leaves ``[accel]`` off (its other keys as given), and on a
    floor with slip episodes the filter told their figures (:func:`floor_filter_noise`, as one configures
    ``[filter] noise`` for a floor) unless the config gives them."""
    cfg = spec.config or default_config()
    if any(m in ACCEL_MODES for m in spec.modes):
        if not cfg.accel.enabled:
            cfg = cfg.replace(accel=dataclasses.replace(cfg.accel, enabled=True, transport="emu:i2c"))
        # a config that chose the Gauss-Markov model of the slip is told none of the held model's figures
        gauss_markov = float(cfg.filter.noise.get("accel_slip_std", 0.0)) > 0.0
        told = {} if gauss_markov else {k: v for k, v in floor_filter_noise(spec.floor).items()
                                        if k not in cfg.filter.noise}
        if told:
            cfg = cfg.replace(filter=dataclasses.replace(cfg.filter, noise={**cfg.filter.noise, **told}))
    return cfg


def simulate_run(spec: RunSpec, *, on_record: Callable[[dict[str, Any]], None] | None = None,
                 on_station: Callable[[Any], None] | None = None) -> RunResult:
    """One lockstep run of the whole stack on one route and seed (``on_station(station)`` once it is built)."""
    cfg = simulation_config(spec)
    plugin = load_emulator_backend("emu")
    clock = SimClock()
    rig = plugin.build_rig(clock, plugin.RigOptions(seed=spec.seed, errors=spec.errors,
                                                    nonsystematic=spec.nonsystematic,
                                                    compass_deviation=spec.compass_deviation,
                                                    compass_noise_deg=spec.compass_noise_deg,
                                                    gyro_noise_density_deg_s_rthz=spec.gyro_noise_density_deg_s_rthz,
                                                    robot_name=cfg.emulation.robot_name,
                                                    robot_serial=cfg.emulation.robot_serial,
                                                    can_enabled=cfg.gyro.source == "can-adc",
                                                    encoder_packets=cfg.emulation.encoder_packets,
                                                    robot_model=cfg.emulation.robot_model,
                                                    floor=spec.floor, **accel_rig_options(cfg)))
    records: dict[str, list[tuple[float, float, float, float, list[list[float]], dict[str, Any], dict]]] = {
        m: [] for m in spec.modes}

    def keep(rec: dict[str, Any]) -> None:
        records[rec["mode"]].append((rec["t"], rec["x_m"], rec["y_m"], rec["theta_rad"], rec["cov"],
                                     rec["calib"], rec["calib_sigma"]))
        if on_record is not None:
            on_record(rec)

    capture = None
    if spec.capture_path:
        from firmware_bridge.capture.session import CaptureSession

        capture = CaptureSession(spec.capture_path, clock=clock, threaded=False, config=cfg)
    calibration = None
    if cfg.calibration.file:  # a simulation starts from a calibration file as the daemon does
        from firmware_bridge.estimation.calibration import Calibration

        calibration = Calibration.load(cfg.calibration.file)
    station = build_station(cfg, clock, modes=list(spec.modes), openers=UrlOpeners(clock, rig), rig=rig, on_record=keep,
                            capture=capture, calibration=calibration)
    if on_station is not None:  # e.g. the ROS sinks subscribe to the samples (issue 15)
        on_station(station)
    compass_track: list[tuple[float, float]] = []  # (t, heading) of every reading, for the plots
    if spec.keep_trajectories and station.compass_feed is not None:
        station.compass_feed.add_listener(lambda c: compass_track.append((c.t_s, c.heading_rad)))
    # a tick that raises in a simulation is a fault of the run (of its config, or a bug), not of the world's
    # timing as it can be live: the run stops at it and fails with its error (simulate names the seed)
    station.scheduler.stop_on_error = True
    try:
        station.start_simulated(capture=capture)
        mission = route_mission(spec.route, laps=spec.laps, seed=spec.seed)  # seed: the random route
        mission.start(station.robot, clock.now())
        t_end = clock.now() + MAX_ROUTE_S
        while clock.now() < t_end:
            clock.advance(0.1)
            if mission.update(clock.now(), station.robot.latest_status):
                break
            if station.scheduler.errors:
                break
        clock.advance(1.0)  # let the robot settle and the last packets arrive
        station.stop()
        clock.advance(0.2)
        if station.scheduler.errors:
            exc = station.scheduler.last_exception
            raise RuntimeError(f"tick failed: {type(exc).__name__}: {exc}") from exc
    finally:
        station.close()
        if capture is not None:
            capture.close()
    truth = rig.truth_array()
    offset = station.startup.compass_offset_deg if station.startup is not None else None
    truth_cal = rig.true_calibration(compass_offset_deg=offset if cfg.compass.heading_offset_deg == "auto" else None)
    cal = station.null_calibration
    if cal is not None and cal.accepted and station.gyro_source is not None:
        # the start-up null calibration removed part of the bias: the filter sees only the residual
        model = station.gyro_source.model
        shift_rad_s = math.radians((cal.null_v - cfg.gyro.null_v) / model.scale_v_per_deg_s) * model.sign
        truth_cal["bias_g_rad_s"] -= shift_rad_s
    counts = {"bridge": dict(station.bridge.counts), "robot": dict(station.robot.stats),
              "ticks": station.scheduler.ticks, "bumps": rig.bumps_applied}
    if spec.floor != "default":
        counts["slip_episodes"] = rig.slip_episodes
    rig.close()
    metrics: dict[str, dict[str, Any]] = {}
    trajectories: dict[str, np.ndarray] = {}
    tt, tx, ty, tth = truth[:, 0], truth[:, 1], truth[:, 2], np.unwrap(truth[:, 3])
    for mode, recs in records.items():
        if not recs:
            metrics[mode] = {"final_error_m": math.nan, "heading_rmse_deg": math.nan, "nees": math.nan}
            continue
        t = np.array([r[0] for r in recs])
        x = np.array([r[1] for r in recs])
        y = np.array([r[2] for r in recs])
        th = np.array([r[3] for r in recs])
        true_x = np.interp(t, tt, tx)
        true_y = np.interp(t, tt, ty)
        true_th = np.interp(t, tt, tth)
        dth = _wrap(th - true_th)
        e = np.array([x[-1] - true_x[-1], y[-1] - true_y[-1], dth[-1]])
        nees = _pose_nees(e, recs[-1][4])
        # a closed route hides errors that close with it (a scaled rectangle still ends at its start):
        # the pose NEES halfway round is the other check
        k = len(recs) // 2
        nees_mid = _pose_nees(np.array([x[k] - true_x[k], y[k] - true_y[k], dth[k]]), recs[k][4])
        calib, sigma = recs[-1][5], recs[-1][6]
        metrics[mode] = {
            "final_error_m": float(math.hypot(e[0], e[1])),
            "final_error_xy_m": [float(e[0]), float(e[1])],
            "final_heading_error_deg": float(math.degrees(e[2])),
            "heading_rmse_deg": float(math.degrees(math.sqrt(float(np.mean(dth ** 2))))),
            "nees": nees,
            "nees_mid": nees_mid,
            # the five parameters, and the mode's block states (ogcd: the deviation coefficients)
            "calibration": {k: {"estimate": calib[k], "sigma": sigma[k], "truth": truth_cal.get(k, math.nan)}
                            for k in calib},
        }
        if spec.keep_trajectories:
            trajectories[mode] = np.column_stack([t, x, y, th])
    if spec.keep_trajectories:
        trajectories["truth"] = truth[:, :4]
        if compass_track:
            trajectories["compass"] = np.array(compass_track)  # (t, theta_C) of each reading
    return RunResult(spec, float(clock.now()), truth_cal, metrics, trajectories, counts)


def _run_quiet(spec: RunSpec) -> RunResult:
    logging.getLogger().setLevel(logging.ERROR)
    return simulate_run(spec)


def simulate_many(specs: Sequence[RunSpec], *, workers: int | None = None,
                  progress: Callable[[int, int], None] | None = None) -> list[RunResult]:
    """Run ``specs`` on a process pool (one worker per core by default), results in spec order."""
    workers = workers or min(len(specs), os.cpu_count() or 1)
    if workers <= 1 or len(specs) == 1:
        out = []
        for i, s in enumerate(specs):
            out.append(simulate_run(s))
            if progress:
                progress(i + 1, len(specs))
        return out
    results: list[RunResult | None] = [None] * len(specs)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(_run_quiet, s): i for i, s in enumerate(specs)}
        done = 0
        from concurrent.futures import as_completed

        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            done += 1
            if progress:
                progress(done, len(specs))
    return [r for r in results if r is not None]


def _pct(values: list[float], q: float) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.percentile(finite, q)) if finite else math.nan


def summarize(results: Sequence[RunResult]) -> dict[str, Any]:
    """The ``--json`` summary (a stable interface, documented in the README)."""
    if not results:
        raise ValueError("no runs to summarize")
    spec = results[0].spec
    n = len(results)
    lo, hi = chi2_mean_bounds(3, n)
    modes: dict[str, Any] = {}
    for mode in spec.modes:
        rs = [r for r in results if mode in r.metrics]
        ms = [r.metrics[mode] for r in rs]
        fe = [m["final_error_m"] for m in ms]
        hr = [m["heading_rmse_deg"] for m in ms]
        nees = [m["nees"] for m in ms]
        nees_mid = [m.get("nees_mid", math.nan) for m in ms]
        finite = [i for i, v in enumerate(fe) if math.isfinite(v)]
        worst = max(finite, key=lambda i: fe[i]) if finite else None
        entry: dict[str, Any] = {
            "final_error_m": {"median": _pct(fe, 50), "p90": _pct(fe, 90), "mean": float(np.nanmean(fe)),
                              "rms": float(np.sqrt(np.nanmean(np.square(fe)))),
                              "max": fe[worst] if worst is not None else math.nan,
                              # the run that ended worst (with --errors table1-corners: which corner)
                              "worst": None if worst is None else {"seed": rs[worst].spec.seed,
                                                                   "errors": rs[worst].spec.errors}},
            # the final error's mean x and y (estimate - truth): its direction, as the paper reports it
            "final_error_xy_m": {"mean": [float(np.nanmean([m["final_error_xy_m"][k] for m in ms]))
                                          if ms and all("final_error_xy_m" in m for m in ms) else math.nan
                                          for k in (0, 1)]},
            "heading_rmse_deg": {"median": _pct(hr, 50), "p90": _pct(hr, 90)},
            "nees": {"mean": float(np.mean(nees)), "bounds": [lo, hi],
                     "inside": bool(lo <= float(np.mean(nees)) <= hi),
                     "mid_route_mean": float(np.mean(nees_mid)),
                     "mid_route_inside": bool(lo <= float(np.mean(nees_mid)) <= hi)},
            "calibration": {},
        }
        names = list(CALIBRATION_NAMES) + [k for k in (ms[0].get("calibration", {}) if ms else {})
                                           if k not in CALIBRATION_NAMES]
        for k in names:
            est = np.array([m["calibration"][k]["estimate"] for m in ms if "calibration" in m])
            sig = np.array([m["calibration"][k]["sigma"] for m in ms if "calibration" in m])
            tru = np.array([m["calibration"][k]["truth"] for m in ms if "calibration" in m])
            if est.size == 0:
                continue
            err = est - tru
            entry["calibration"][k] = {
                "estimate": float(np.median(est)), "sigma": float(np.median(sig)), "truth": float(np.median(tru)),
                "rmse": float(np.sqrt(np.mean(err ** 2))),
                "normalized_rms": float(np.sqrt(np.mean((err / np.where(sig > 0, sig, np.nan)) ** 2))),
            }
        modes[mode] = entry
    return {"route": spec.route, "runs": n, "errors": spec.errors, "seeds": [r.spec.seed for r in results],
            "sim_time_s": float(np.mean([r.sim_time_s for r in results])), "modes": modes}
