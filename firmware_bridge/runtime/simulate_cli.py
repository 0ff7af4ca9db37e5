"""``firmware-bridge simulate``: options -> runs -> summary table / JSON, per-run files, plot."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from firmware_bridge.config import BridgeConfig
from firmware_bridge.runtime.outputs import atomic_write
from firmware_bridge.runtime.progress import Progress
from firmware_bridge.runtime.simulate import RunSpec, simulate_run, summarize
from firmware_bridge.runtime.sinks import json_safe, to_json_line

__all__ = ["simulate_command", "format_summary"]

_GYRO_TRANSPORT = {"i2c-adc": "emu:i2c", "can-adc": "emu:can", "gyropac": "emu:pioneer"}


def _emulated(cfg: BridgeConfig, gyro_source: str | None) -> BridgeConfig:
    """Every transport emulated (simulate runs on the rig whatever the config says)."""
    gyro = cfg.gyro
    if gyro_source:
        gyro = dataclasses.replace(gyro, source=gyro_source)
    gyro = dataclasses.replace(gyro, transport=_GYRO_TRANSPORT[gyro.source])
    return cfg.replace(robot=dataclasses.replace(cfg.robot, transport="emu:pioneer"),
                       compass=dataclasses.replace(cfg.compass, transport="emu:i2c"), gyro=gyro,
                       accel=dataclasses.replace(cfg.accel, transport="emu:i2c"))


#: the corners of Table 1's box (emulators.world.SystematicErrors.corner): bit k of the corner's number
#: puts parameter k (emulators.world.TABLE1_PAPER_KEYS order) at its high end
N_CORNERS = 32
CORNER_PARAMS = ("eps_l", "eps_r", "b_m", "eps_g", "bias_g")


#: the paper's final position errors (its Section 6: one lap of the rectangle), estimate - truth, cm
PAPER_FINAL_XY_CM = {"odometry": (24.4, -36.1), "og": (8.7, -12.4)}


def paper_table(summary: dict[str, Any]) -> dict[str, Any]:
    """``--errors paper``: per mode the paper's final error beside ours (the mean x, y over the runs and the
    median distance), and ours / the paper's where it has one."""
    out = {}
    for mode, m in summary["modes"].items():
        ours = m["final_error_m"]["median"] * 100.0
        xy = [v * 100.0 for v in m.get("final_error_xy_m", {}).get("mean", [math.nan, math.nan])]
        paper = PAPER_FINAL_XY_CM.get(mode)
        norm = math.hypot(*paper) if paper else None
        out[mode] = {"paper_xy_cm": list(paper) if paper else None, "paper_cm": norm, "ours_xy_cm": xy,
                     "ours_cm": ours, "ratio": ours / norm if norm else None}
    return out


def corner_label(errors: str | None) -> str:
    """``table1-corner-6`` -> ``corner 6 (high: eps_r, b_m)``."""
    if not errors or not errors.startswith("table1-corner-"):
        return str(errors)
    k = int(errors.rsplit("-", 1)[1])
    high = [name for bit, name in enumerate(CORNER_PARAMS) if (k >> bit) & 1]
    return f"corner {k} (high: {', '.join(high) or 'none'}; the others low)"


def format_summary(summary: dict[str, Any]) -> str:
    lines = [f"route {summary['route']}, {summary['runs']} run(s), {summary['sim_time_s']:.1f} s simulated each"
             + (f", errors {summary['errors']}" if summary.get("errors", "table1") != "table1" else ""),
             f"{'mode':9} {'final err median':>17} {'p90':>8} {'heading RMSE med':>17} {'p90':>7} "
             f"{'NEES mean':>10} {'95% band':>15}"]
    for mode, m in summary["modes"].items():
        fe, hr, ne = m["final_error_m"], m["heading_rmse_deg"], m["nees"]
        lines.append(f"{mode:9} {fe['median'] * 100:14.1f} cm {fe['p90'] * 100:5.1f} cm {hr['median']:13.2f} deg "
                     f"{hr['p90']:5.2f} {ne['mean']:10.2f}   [{ne['bounds'][0]:.2f}, {ne['bounds'][1]:.2f}]")
    if "paper" in summary:
        lines.append("the paper's robot, final position error estimate - truth (cm; ours: mean x, y and median):")
        for mode, row in summary["paper"].items():
            ours = f"({row['ours_xy_cm'][0]:+.1f}, {row['ours_xy_cm'][1]:+.1f}) {row['ours_cm']:5.1f}"
            paper = (f"({row['paper_xy_cm'][0]:+.1f}, {row['paper_xy_cm'][1]:+.1f}) {row['paper_cm']:5.1f}"
                     f"   ours / paper {row['ratio']:.2f}" if row["paper_xy_cm"] else "-")
            lines.append(f"  {mode:9} ours {ours}   paper {paper}")
    if summary.get("errors") == "table1-corners":
        lines.append("worst corner per mode (final position error):")
        for mode, m in summary["modes"].items():
            w = m["final_error_m"].get("worst") or {}
            lines.append(f"  {mode:9} {m['final_error_m']['max'] * 100:6.1f} cm  at {corner_label(w.get('errors'))}")
    for mode in ("og", "ogc", "ogcd"):
        cal = summary["modes"].get(mode, {}).get("calibration")
        if not cal:
            continue
        lines.append(f"calibration ({mode}): name  estimate  sigma  truth  (medians over runs; rmse; nrms)")
        for name, c in cal.items():
            lines.append(f"  {name:13} {c['estimate']:+.5f} {c['sigma']:.5f} {c['truth']:+.5f}  rmse {c['rmse']:.5f}"
                         f"  nrms {c['normalized_rms']:.2f}")
    return "\n".join(lines)


def _write_run(out_dir: Path, result: Any, records: list[dict[str, Any]]) -> None:
    seed = result.spec.seed
    with atomic_write(out_dir / f"estimates_seed{seed}.jsonl", encoding="utf-8") as fh:
        for rec in records:
            fh.write(to_json_line(rec))
    truth = result.trajectories.get("truth")
    if truth is not None:
        with atomic_write(out_dir / f"truth_seed{seed}.csv", encoding="utf-8", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "x_m", "y_m", "theta_rad"])
            for row in truth:
                w.writerow([f"{v:.9g}" for v in row])
    with atomic_write(out_dir / f"metrics_seed{seed}.json", encoding="utf-8") as fh:
        json.dump(json_safe({"seed": seed, "truth_calibration": result.truth_calibration, "metrics": result.metrics}),
                  fh, indent=2, allow_nan=False)


def _first_run(spec: RunSpec, cfg: BridgeConfig, mcap: str, keep: Any) -> Any:
    """The first run, with its ROS 2 messages to ``mcap`` (inline, deterministic) when asked."""
    if not mcap:
        return simulate_run(spec, on_record=keep)
    from firmware_bridge.ros.attach import attach_ros_outputs, build_ros_sinks
    from firmware_bridge.runtime.sinks import SinkSet

    sinks = SinkSet(build_ros_sinks(cfg, modes=spec.modes, mcap=mcap, foxglove="", ground_truth=True),
                    threaded=False)

    def on_record(rec: dict[str, Any]) -> None:
        sinks.emit(rec)
        if keep is not None:
            keep(rec)

    try:
        return simulate_run(spec, on_record=on_record,
                            on_station=lambda station: attach_ros_outputs(station, sinks, source="simulate"))
    finally:
        sinks.close()


def _report_failures(command: str, failures: list[Any]) -> None:
    for failure in failures:
        print(f"firmware-bridge: {command}: {failure}", file=sys.stderr)


def _check_filter_noise(spec: RunSpec) -> None:
    """The filter's figures as the run takes them (the config's, with what the floor tells: :func:`simulation_config`)
    are refused here in one line, before any run, if they do not go together."""
    from firmware_bridge.errors import UsageError
    from firmware_bridge.estimation.noise import figures_problem
    from firmware_bridge.runtime.simulate import simulation_config

    noise = simulation_config(spec).filter.noise
    problem = figures_problem(noise)
    if problem is not None:
        told = "" if noise == spec.config.filter.noise else f" (with what --floor {spec.floor} tells the filter)"
        raise UsageError(f"[filter] noise{told}: {problem}")


def simulate_command(args: Any, cfg: BridgeConfig) -> int:
    """Run ``simulate`` from parsed CLI arguments (options checked by the parser).

    Runs are tasks (:mod:`firmware_bridge.cluster.montecarlo`) on ``--executor`` (default: the local
    process pool). A run that failed twice (or once on bad input) is reported on stderr with its
    seed; the summary (and ``--summary``'s rows) of the others is still written, and the exit code is
    then 1 (2 when every run failed on its input). A malformed calibration file is a config error before
    any run (exit 2), as for ``run``.
    """
    from firmware_bridge.cluster.executor import ExecutorSpec, run_tasks
    from firmware_bridge.cluster.montecarlo import (
        RUN_OPTIONS,
        SimTask,
        config_to_plain,
        record_of,
        result_of,
        run_sim_task,
        sim_label,
    )

    cfg = _emulated(cfg, args.gyro_source)
    laps = args.laps if args.laps is not None else 1
    corners = args.errors == "table1-corners"  # one run per corner of Table 1's box, all on one seed
    n_runs = N_CORNERS if corners else args.runs
    specs = [RunSpec(route=args.route, seed=args.seed if corners else args.seed + i, modes=tuple(args.modes),
                     laps=laps, errors=f"table1-corner-{i}" if corners else args.errors,
                     nonsystematic=not args.no_slip, compass_noise_deg=args.compass_noise_deg,
                     compass_deviation=not getattr(args, "no_compass_deviation", False),
                     gyro_noise_density_deg_s_rthz=getattr(args, "gyro_noise_deg_s_rthz", 0.05),
                     floor=getattr(args, "floor", "default"),
                     config=cfg, capture_path=args.capture if i == 0 else None,
                     keep_trajectories=bool(args.plot or args.out) and i == 0)
             for i in range(n_runs)]
    _check_filter_noise(specs[0])
    if cfg.calibration.file:  # read here first: a malformed file is the config's error (exit 2), not every run's
        from firmware_bridge.estimation.calibration import Calibration

        Calibration.load(cfg.calibration.file)
    plain = config_to_plain(cfg)
    if plain["calibration"]["file"]:  # opened by the workers, whose folder is not this one
        plain["calibration"]["file"] = os.path.abspath(plain["calibration"]["file"])
    tasks = [SimTask(s.seed, {k: getattr(s, k) for k in RUN_OPTIONS}, plain) for s in specs]
    mcap = getattr(args, "mcap", None) or cfg.sinks.mcap
    first_here = bool(args.capture or args.plot or args.out or mcap)  # outputs of the first run: in this process
    first_records: list[dict[str, Any]] = []
    out_dir = Path(args.out) if args.out else None
    progress = Progress("runs", unit="run", enabled=not getattr(args, "no_progress", False))
    first = None
    with progress.start(len(specs)):
        if first_here:  # it may capture, plot, write files and an MCAP
            first = _first_run(specs[0], cfg, mcap, first_records.append if out_dir is not None else None)
            progress.advance(1)
        outcome = run_tasks(run_sim_task, tasks[1:] if first_here else tasks,
                            executor=getattr(args, "executor", None) or ExecutorSpec(),
                            workers=args.workers, label=sim_label, progress=progress, name="simulate")
    records = ([record_of(first)] if first is not None else []) + outcome.results
    results = [first if i == 0 and first is not None else result_of(rec, spec)
               for i, (rec, spec) in enumerate(zip(records, specs)) if rec is not None]
    _report_failures("simulate", outcome.failures)
    failed = [f.record("seed", int) for f in outcome.failures]  # (sim_label: "seed N")
    if not results:
        if outcome.exit_code == 1:  # (2: every run failed on its input, each named above)
            print("firmware-bridge: simulate: no run succeeded", file=sys.stderr)
        if args.json:  # a document still (as fleet replay's and tune's): the runs and why each failed
            print(json.dumps({"runs": 0, "failed": failed}, indent=2))
        return outcome.exit_code
    summary = summarize(results)
    if failed:
        summary["failed"] = failed
    if getattr(args, "summary", None):
        from firmware_bridge.cluster.montecarlo import SIMULATE_COLUMNS, simulate_rows
        from firmware_bridge.cluster.tables import write_table

        ok = [(rec, spec) for rec, spec in zip(records, specs) if rec is not None]
        write_table(args.summary, simulate_rows([r for r, _ in ok], [s for _, s in ok]), SIMULATE_COLUMNS)
    if out_dir is not None and first is not None:
        out_dir.mkdir(exist_ok=True)  # its parent exists (checked when parsed)
        _write_run(out_dir, first, first_records)
        with atomic_write(out_dir / "summary.json", encoding="utf-8") as fh:
            json.dump(json_safe(summary), fh, indent=2, allow_nan=False)
    if corners:
        summary["errors"] = "table1-corners"
    if args.errors == "paper":
        summary["paper"] = paper_table(summary)
    if args.plot and first is not None:
        from firmware_bridge.plotting import plot_run
        from firmware_bridge.runtime.outputs import atomic_path

        with atomic_path(args.plot, keep_suffix=True) as tmp:  # matplotlib takes the format from the suffix
            plot_run(first, str(tmp))
    if args.json:
        print(json.dumps(json_safe(summary), indent=2, allow_nan=False))
    else:
        print(format_summary(summary))
    return 1 if outcome.failures else 0
