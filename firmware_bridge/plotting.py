"""Figures in the style of the paper's Figs. 8, 13 and 14, plus calibration against truth.

Needs matplotlib (``pip install firmware-bridge[plot]``); imported only here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from firmware_bridge.angles import wrap_pi

__all__ = ["plot_run"]

COLORS = {"truth": "black", "odometry": "tab:cyan", "gyro": "tab:red", "og": "tab:blue", "ogc": "tab:green",
          "ogcd": "tab:purple", "oga": "tab:olive", "ogca": "tab:brown", "compass": "tab:orange"}


def plot_run(result: Any, path: str) -> None:
    """Four panels of one run: trajectories (the paper's Fig. 8), each system's orientation (Fig. 13),
    the heading difference og - compass (Fig. 14, with the compass's true error beside it), and the
    final calibration against the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj = {k: v for k, v in result.trajectories.items() if k != "compass"}
    compass = result.trajectories.get("compass")
    fig, axes = plt.subplots(2, 2, figsize=(15, 11))
    ax = axes[0, 0]
    for name, arr in traj.items():
        ax.plot(arr[:, 1], arr[:, 2], color=COLORS.get(name, None), lw=2.2 if name == "truth" else 1.2,
                ls="--" if name == "truth" else "-", label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Fig. 8: position, {result.spec.route} (seed {result.spec.seed}, errors {result.spec.errors})")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax = axes[0, 1]
    t0 = min(arr[0, 0] for arr in traj.values())
    for name, arr in traj.items():
        th = np.degrees(np.unwrap(arr[:, 3]))
        ax.plot(arr[:, 0] - t0, th, color=COLORS.get(name, None), lw=2.2 if name == "truth" else 1.0,
                ls="--" if name == "truth" else "-", label=name)
    if compass is not None:
        ax.plot(compass[:, 0] - t0, np.degrees(np.unwrap(compass[:, 1])), color=COLORS["compass"], lw=0.8,
                alpha=0.8, label="compass")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("heading (deg)")
    ax.set_title("Fig. 13: orientation of each system")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax = axes[1, 0]
    if compass is not None and "truth" in traj:
        tc, hc = compass[:, 0], compass[:, 1]
        truth = traj["truth"]
        true_h = np.interp(tc, truth[:, 0], np.unwrap(truth[:, 3]))
        series = [("truth", true_h, "black", "truth - compass (the compass's error)")]
        for name in ("og", "ogcd"):
            if name in traj:
                arr = traj[name]
                series.append((name, np.interp(tc, arr[:, 0], np.unwrap(arr[:, 3])), COLORS[name], f"{name} - compass"))
        for name, heading, color, label in series:
            diff = np.degrees(wrap_pi(heading - hc))
            ax.plot(tc - t0, diff, color=color, lw=0.5, alpha=0.25)
            ax.plot(tc - t0, _smooth(diff, 10), color=color, lw=1.6, ls="--" if name == "truth" else "-",
                    label=f"{label}, 1 s mean")
        ax.legend()
    ax.set_xlabel("time (s)")
    ax.set_ylabel("heading difference (deg)")
    ax.set_title("Fig. 14: heading difference og - compass")
    ax.grid(True, alpha=0.3)
    ax = axes[1, 1]
    names = ["eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s"]
    labels = ["eps_R (1e-3)", "eps_L (1e-3)", "b (mm)", "eps_G (1e-3)", "bias_G (mrad/s)"]
    xs = np.arange(len(names))
    truth_cal = [result.truth_calibration[n] * 1e3 for n in names]
    ax.scatter(xs, truth_cal, marker="x", s=80, color="black", label="truth", zorder=3)
    shown = [m for m in ("og", "ogc", "ogcd") if m in result.metrics and "calibration" in result.metrics[m]]
    for k, mode in enumerate(shown):
        cal = result.metrics[mode]["calibration"]
        est = [cal[n]["estimate"] * 1e3 for n in names]
        sig = [cal[n]["sigma"] * 1e3 for n in names]
        ax.errorbar(xs + 0.15 * (k + 1), est, yerr=[2 * s_ for s_ in sig], fmt="o", color=COLORS[mode],
                    capsize=3, label=f"{mode} (2 sigma)")
    ax.set_xticks(xs, labels, rotation=20)
    ax.set_title("Calibration estimates vs truth")
    ax.grid(True, alpha=0.3)
    ax.legend()
    errors = ", ".join(f"{m} {result.metrics[m]['final_error_m'] * 100:.1f} cm" for m in result.metrics
                       if math.isfinite(result.metrics[m]["final_error_m"]))
    fig.suptitle(f"final position error: {errors}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _smooth(values: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over ``n`` samples (the ends over what there is)."""
    if len(values) < n:
        return values
    kernel = np.ones(n) / n
    num = np.convolve(values, kernel, mode="same")
    den = np.convolve(np.ones(len(values)), kernel, mode="same")
    return num / den

