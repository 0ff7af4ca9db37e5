"""``firmware-bridge tune CAPTURES... --vary NAME=LO:HI[:N] ...``: options -> tasks -> ranking -> snippet.

The ranking is a table on stderr (the best ``--top`` settings and the config's own),
the best setting a TOML snippet on stdout (``tune ... > best.toml``), or all of it
as JSON with ``--json``. A capture that failed (twice, or once on bad input) is reported
with its path; the ranking is then of the others, and the exit code is 1 (2 when every
capture was bad input: nothing to rank).
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

from firmware_bridge.config import BridgeConfig
from firmware_bridge.runtime.sinks import json_safe

__all__ = ["tune_command"]


def _num(v: Any, fmt: str = ".3f") -> str:
    return "-" if v is None else format(v, fmt)


def _line(rank: str, row: dict[str, Any], names: list[str]) -> str:
    a, b, w = row["nis_a"], row["nis_b"], row["whiteness"]
    from firmware_bridge.estimation.noise import NoiseConfig

    effective = NoiseConfig(**row["noise"])
    values = "  ".join(f"{getattr(effective, n):<12.6g}" for n in names)
    band_a = "" if a["band"] is None else f" [{a['band'][0]:.2f}, {a['band'][1]:.2f}]"
    band_b = "" if b["band"] is None else f" [{b['band'][0]:.2f}, {b['band'][1]:.2f}]"
    return (f"{rank:>7}  {values}  {_num(a['mean'])}{band_a:15}  {_num(b['mean'])}{band_b:15}  "
            f"{_num(w['q_per_dof'], '.1f'):>7}  {row['cost']:.4f}")


def tune_command(args: Any, cfg: BridgeConfig) -> int:
    from firmware_bridge.cluster.executor import ExecutorSpec, run_tasks
    from firmware_bridge.cluster.montecarlo import config_to_plain
    from firmware_bridge.runtime.progress import Progress
    from firmware_bridge.tuning.tune import TuneTask, rank, run_tune_task, tune_label
    from firmware_bridge.tuning.variants import settings, toml_snippet

    tried = settings(args.vary, args.sample, args.seed)
    every = tuple([{}] + tried)
    plain = config_to_plain(cfg)
    # absolute paths: a worker's working folder is not this one (on a cluster: the same shared storage)
    tasks = [TuneTask(os.path.abspath(path), plain, args.mode, every) for path in args.captures]
    progress = Progress("captures", unit="capture", enabled=not args.no_progress)
    with progress.start(len(tasks)):
        outcome = run_tasks(run_tune_task, tasks, executor=args.executor or ExecutorSpec(), workers=args.workers,
                            label=tune_label, progress=progress, name="tune")
    for failure in outcome.failures:
        print(f"firmware-bridge: tune: {failure}", file=sys.stderr)
    done = outcome.succeeded
    failed = [f.record("capture") for f in outcome.failures]
    if not done:
        if outcome.exit_code == 1:  # (2: every capture was bad input, each named above)
            print("firmware-bridge: tune: no capture could be tuned on", file=sys.stderr)
        if args.json:  # a document still, as fleet replay's: what was tried and why each failed
            print(json.dumps({"captures": [], "mode": args.mode, "settings": len(tried), "failed": failed},
                             indent=2))
        return outcome.exit_code
    ranking, current = rank(done, every, dict(cfg.filter.noise))
    best = ranking[0]
    how = f"{len(tried)} settings ({'seeded sample' if args.sample else 'grid'})"
    fused = sum(r["fused"] for r in done)
    snippet = (f"# firmware-bridge tune: the best of {how} over {len(done)} capture(s), mode {args.mode}, "
               f"cost {best['cost']:.4g}\n" + toml_snippet(best["noise"]))
    if args.json:
        print(json.dumps(json_safe({"captures": [r["path"] for r in done], "fused_ticks": fused, "mode": args.mode,
                                    "settings": len(tried), "ranking": ranking[:args.top], "current": current,
                                    "best": best["noise"], "snippet": snippet,
                                    "failed": failed}), indent=2, allow_nan=False))
        return outcome.exit_code
    names = [v.name for v in args.vary]
    lines = [f"tune: {how} over {len(done)} capture(s), {fused} fused ticks, mode {args.mode}; "
             f"lower cost is more consistent",
             f"{'rank':>7}  " + "  ".join(f"{n[:12]:<12}" for n in names)
             + f"  {'NIS A mean [95% band]':23}  {'NIS B mean [95% band]':23}  {'Q/dof':>7}  cost"]
    lines += [_line(str(i + 1), row, names) for i, row in enumerate(ranking[:args.top])]
    lines.append(_line("current", current, names))
    print("\n".join(lines), file=sys.stderr)
    sys.stdout.write(snippet)
    return outcome.exit_code
