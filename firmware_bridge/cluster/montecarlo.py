"""``simulate`` as tasks: one per seed, plain records back, one Parquet row per run and mode.

A :class:`SimTask` is the seed, the run's options and the config as plain dicts
(sections by name, as a TOML file has them); :func:`run_sim_task` builds the
:class:`~firmware_bridge.runtime.simulate.RunSpec`, runs it and returns a plain
record (:func:`record_of`), which :func:`result_of` turns back into the
``RunResult`` the summary is computed from. The local pool and Dask workers run
the very same function on the very same task.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware_bridge.cluster.tables import Column
from firmware_bridge.config import BridgeConfig, parse_config
from firmware_bridge.runtime.simulate import CALIBRATION_NAMES, RunResult, RunSpec, simulate_run

__all__ = ["SimTask", "run_sim_task", "record_of", "result_of", "simulate_rows", "SIMULATE_COLUMNS",
           "config_to_plain", "config_from_plain", "sim_label"]

#: the RunSpec fields a task carries besides the seed and the config
RUN_OPTIONS = ("route", "modes", "laps", "errors", "nonsystematic", "compass_noise_deg",
               "gyro_noise_density_deg_s_rthz", "floor", "compass_deviation")


def config_to_plain(cfg: BridgeConfig) -> dict[str, Any]:
    """Every section as a plain dict (what a TOML file holds), for shipping with a task."""
    return {f.name: dataclasses.asdict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.name != "source"}


def config_from_plain(data: Mapping[str, Any], source: str = "<shipped with the task>") -> BridgeConfig:
    """The config of :func:`config_to_plain`, validated as a file is."""
    return parse_config(dict(data), source)


@dataclass(frozen=True)
class SimTask:
    """One Monte Carlo run: its seed, the run's options (:data:`RUN_OPTIONS`) and the config."""

    seed: int
    options: Mapping[str, Any] = field(default_factory=dict)
    config: Mapping[str, Any] = field(default_factory=dict)

    def spec(self) -> RunSpec:
        opts = dict(self.options)
        if "modes" in opts:
            opts["modes"] = tuple(opts["modes"])
        return RunSpec(seed=self.seed, config=config_from_plain(self.config), **opts)


def sim_label(task: SimTask) -> str:
    return f"seed {task.seed}"


def record_of(result: RunResult) -> dict[str, Any]:
    """A run's result as a plain record (no arrays: the trajectories stay with the first run)."""
    counts = {k: dict(v) if isinstance(v, Mapping) else v for k, v in result.counts.items()}
    return {"seed": result.spec.seed, "route": result.spec.route, "sim_time_s": result.sim_time_s,
            "truth_calibration": dict(result.truth_calibration), "metrics": result.metrics, "counts": counts}


def result_of(record: Mapping[str, Any], spec: RunSpec) -> RunResult:
    """The RunResult a record came from (less its trajectories), for ``summarize``."""
    return RunResult(spec, record["sim_time_s"], dict(record["truth_calibration"]), dict(record["metrics"]),
                     {}, dict(record.get("counts", {})))


def run_sim_task(task: SimTask) -> dict[str, Any]:
    """What a worker runs for one seed."""
    return record_of(simulate_run(task.spec()))


SIMULATE_COLUMNS: list[Column] = [
    Column("seed", "int64", "the run's seed (systematic errors, noise, random route)"),
    Column("route", "string", "the route driven"),
    Column("laps", "int64", "laps of the route"),
    Column("errors", "string", "systematic errors: table1 or none"),
    Column("mode", "string", "fusion mode: odometry, gyro, og, ogc"),
    Column("sim_time_s", "float64", "simulated seconds of the run"),
    Column("final_error_m", "float64", "distance between the final estimate and the true final position"),
    Column("final_error_x_m", "float64", "final x error (estimate - truth)"),
    Column("final_error_y_m", "float64", "final y error"),
    Column("final_heading_error_deg", "float64", "final heading error, wrapped"),
    Column("heading_rmse_deg", "float64", "heading RMS error over the run"),
    Column("nees", "float64", "final pose NEES e^T P^-1 e (3 dof)"),
    Column("nees_mid", "float64", "pose NEES halfway through the run"),
] + [Column(f"{name}_{kind}", "float64", f"{name}: {meaning}") for name in CALIBRATION_NAMES
     for kind, meaning in (("truth", "the world's value (bias: the residual after the start-up null)"),
                           ("estimate", "the final estimate"), ("sigma", "its final standard deviation"))]


def _num(v: Any) -> float | None:
    return None if v is None else float(v)


def simulate_rows(records: Sequence[Mapping[str, Any]], specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """One row per run and mode (:data:`SIMULATE_COLUMNS`)."""
    rows = []
    for rec, spec in zip(records, specs):
        for mode in spec.modes:
            m = rec["metrics"].get(mode, {})
            xy = m.get("final_error_xy_m") or [math.nan, math.nan]
            row: dict[str, Any] = {
                "seed": rec["seed"], "route": spec.route, "laps": spec.laps, "errors": spec.errors, "mode": mode,
                "sim_time_s": rec["sim_time_s"], "final_error_m": _num(m.get("final_error_m")),
                "final_error_x_m": float(xy[0]), "final_error_y_m": float(xy[1]),
                "final_heading_error_deg": _num(m.get("final_heading_error_deg")),
                "heading_rmse_deg": _num(m.get("heading_rmse_deg")), "nees": _num(m.get("nees")),
                "nees_mid": _num(m.get("nees_mid"))}
            cal = m.get("calibration", {})
            for name in CALIBRATION_NAMES:
                c = cal.get(name, {})
                row[f"{name}_truth"] = _num(c.get("truth", rec["truth_calibration"].get(name)))
                row[f"{name}_estimate"] = _num(c.get("estimate"))
                row[f"{name}_sigma"] = _num(c.get("sigma"))
            rows.append(row)
    return rows
