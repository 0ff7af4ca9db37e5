"""Simulated soak: the whole stack in lockstep for hours of simulated time, faults sprinkled.

    python3 benchmarks/soak_simulated.py [--hours 24] [--seed 1] [--capture soak.pcapng]

Random drives and pauses (``random``/``idle`` missions), sensor faults from
``emulators.faults.SENSOR_FAULTS`` and P2OS / I2C transport faults at random
times. Prints one line per sample (sim time, RSS, queue lengths, position error,
pose and heading NEES) and a summary: RSS growth after the first hour (the truth record fills
its fixed ring buffer during the first simulated hour), largest queue lengths,
reader errors, covariance checks, the consistency verdict (mean sampled pose NEES,
3 dof, and heading NEES, 1 dof, against chi-square bands: ``emulators.faults.consistency_summary``),
and, with --capture, whether the file reads back.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

from emulators.faults import run_soak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sample-every-s", type=float, default=1800.0)
    ap.add_argument("--capture", default=None, help="also capture every transport to this pcapng file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    t0 = time.perf_counter()
    result = run_soak(args.hours * 3600.0, seed=args.seed, sample_every_s=args.sample_every_s,
                      capture_path=args.capture)
    wall_s = time.perf_counter() - t0
    for s in result["samples"]:
        print(f"t={s['t_s'] / 3600:6.2f} h  rss={s['rss_bytes'] / 1e6:7.1f} MB  "
              f"err={s.get('error_m', float('nan')):6.3f} m  nees={s.get('nees', float('nan')):7.2f}  "
              f"nees_heading={s.get('nees_heading', float('nan')):6.2f}  "
              f"queues={json.dumps(s['queues'])}")
    after_1h = [s["rss_bytes"] for s in result["samples"] if s["t_s"] >= 3600.0]
    growth = (after_1h[-1] - after_1h[0]) / 1e6 if len(after_1h) > 1 else float("nan")
    peaks = {k: max(s["queues"][k] for s in result["samples"]) for k in result["samples"][0]["queues"]}
    print(f"simulated {args.hours:g} h in {wall_s:.0f} s wall ({args.hours * 3600 / wall_s:.0f}x real time)")
    print(f"RSS growth after the first hour: {growth:.1f} MB; peak queue lengths: {json.dumps(peaks)}")
    print(f"records {result['records']}, non-SPD covariances {result['non_spd']}, "
          f"full covariance SPD at the end {result['full_covariance_spd']}, reader errors {result['reader_errors']}")
    c = result["consistency"]
    for name in ("pose", "heading"):
        v = c[name]
        if v["band_one_sample"] is None:
            continue
        print(f"mean sampled {name} NEES {v['mean']:.2f} ({v['dof']} dof, {c['n']} samples; median {v['median']:.2f}): "
              f"one-sample 95% band [{v['band_one_sample'][0]:.2f}, {v['band_one_sample'][1]:.2f}] "
              f"{'inside: consistent' if v['consistent'] else 'OUTSIDE: not consistent'}; "
              f"band for {c['n']} independent samples [{v['band_independent'][0]:.2f}, {v['band_independent'][1]:.2f}] "
              f"{'inside' if v['inside_independent'] else 'outside'}")
    errs = [s["error_m"] for s in result["samples"] if "error_m" in s]
    if errs:
        print(f"position error: final {errs[-1]:.3f} m, max {max(errs):.3f} m; sensor faults {result['faults']}")
    print(f"counts: {json.dumps(result['counts'])}")
    if args.capture:
        from firmware_bridge.capture.reader import read_capture

        reader = read_capture(args.capture)
        n = sum(1 for _ in reader)
        print(f"capture: {n} records read back, {reader.decode_errors} decode errors, {len(reader.warnings)} warnings")


if __name__ == "__main__":
    main()
