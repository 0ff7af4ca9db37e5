"""One tune task per capture: decode it once, step every setting over its ticks, return the sums.

A :class:`TuneTask` is the capture's path, the config (plain dicts), the mode and
the settings (dicts NAME -> value over the config's ``[filter] noise``; the first
is ``{}``, the config's own). :func:`run_tune_task` replays the capture once
(:func:`~firmware_bridge.tuning.streams.decode_capture`), then steps the settings
in chunks of :data:`CHUNK` with the bridge's semantics (:mod:`~firmware_bridge.tuning.stepper`):
through one :class:`BatchedIKF` each when the mode's state layout is the nine states,
else through one :class:`IndirectKalmanFilter` per setting (``stepper_for``), and returns the running sums of
:class:`~firmware_bridge.tuning.consistency.InnovationStats` as plain lists.
:func:`rank` scores the settings over all captures and sorts them by cost.

The filter section is the given config's (the one the snippet is for); the robot,
gyro and compass sections are the capture's recorded ones, as ``replay`` uses them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware_bridge.cluster.montecarlo import config_from_plain
from firmware_bridge.estimation.noise import NoiseConfig
from firmware_bridge.runtime.assembly import filter_config_from
from firmware_bridge.tuning.consistency import InnovationStats, score
from firmware_bridge.tuning.stepper import stepper_for
from firmware_bridge.tuning.streams import decode_capture

__all__ = ["TuneTask", "run_tune_task", "rank", "tune_label", "CHUNK"]

#: settings stepped together in one BatchedIKF (its arrays: ~2 kB per setting), or one chunk of single filters
CHUNK = 2048


@dataclass(frozen=True)
class TuneTask:
    path: str
    config: Mapping[str, Any] = field(default_factory=dict)
    mode: str = "ogc"
    settings: tuple[Mapping[str, float], ...] = ({},)


def tune_label(task: TuneTask) -> str:
    return f"capture {task.path}"


def run_tune_task(task: TuneTask) -> dict[str, Any]:
    """What a worker runs for one capture (module docstring)."""
    cfg = config_from_plain(task.config)
    stream = decode_capture(task.path, cfg, mode=task.mode)
    scfg = stream.config.replace(filter=cfg.filter)
    fc = filter_config_from(scfg, task.mode)
    base = dict(cfg.filter.noise)
    parts: list[dict[str, Any]] = []
    fused = 0
    for start in range(0, len(task.settings), CHUNK):
        chunk = task.settings[start:start + CHUNK]
        noises = [NoiseConfig(**{**base, **s}) for s in chunk]
        stepper = stepper_for(scfg, task.mode, noises, stream.startup)
        stats = InnovationStats(len(chunk))
        for inputs in stream.ticks:
            codes = stepper.step(inputs)
            if codes is not None:
                stats.add(codes[0], codes[1], stepper.last_nis_a, stepper.last_nis_b, stepper.last_innovation_b)
        fused = stepper.fused
        parts.append(stats.to_plain())
    merged: dict[str, Any] = {k: [v for p in parts for v in p[k]] for k in parts[0] if k != "lags"}
    merged["lags"] = parts[0]["lags"]
    return {"path": task.path, "ticks": len(stream.ticks), "fused": fused, "gates": [fc.gate_a_chi2, fc.gate_b_chi2],
            "stats": merged}


def rank(results: Sequence[Mapping[str, Any]], settings: Sequence[Mapping[str, float]],
         base_noise: Mapping[str, float]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(the settings sorted by cost, best first; the config's own setting), each with its scores and
    the whole noise override it means (``base_noise`` with the setting over it)."""
    gate_a, gate_b = results[0]["gates"]
    scores = score([r["stats"] for r in results], gate_a_chi2=gate_a, gate_b_chi2=gate_b)
    rows = [{"setting": dict(s), "noise": {**base_noise, **s}, **sc} for s, sc in zip(settings, scores)]
    current, tried = rows[0], rows[1:]
    order = sorted(range(len(tried)), key=lambda i: (tried[i]["cost"], i))
    return [tried[i] for i in order], current
