"""Figures in the style of the paper's Figs. 8 and 13, plus calibration against truth.

Needs matplotlib (``pip install firmware-bridge[plot]``); imported only here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["plot_run"]

COLORS = {"truth": "black", "odometry": "tab:cyan", "gyro": "tab:red", "og": "tab:blue", "ogc": "tab:green"}


def plot_run(result: Any, path: str) -> None:
    """Trajectories (Fig. 8 style), headings (Fig. 13 style) and final calibration of one run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj = result.trajectories
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2))
    ax = axes[0]
    for name, arr in traj.items():
        ax.plot(arr[:, 1], arr[:, 2], color=COLORS.get(name, None), lw=2.2 if name == "truth" else 1.2,
                ls="--" if name == "truth" else "-", label=name)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Position, {result.spec.route} (seed {result.spec.seed})")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax = axes[1]
    t0 = min(arr[0, 0] for arr in traj.values())
    for name, arr in traj.items():
        th = np.degrees(np.unwrap(arr[:, 3]))
        ax.plot(arr[:, 0] - t0, th, color=COLORS.get(name, None), lw=2.2 if name == "truth" else 1.0,
                ls="--" if name == "truth" else "-", label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("heading (deg)")
    ax.set_title("Orientation")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax = axes[2]
    names = ["eps_r", "eps_l", "b_m", "eps_g", "bias_g_rad_s"]
    scale = {"eps_r": 1e3, "eps_l": 1e3, "b_m": 1e3, "eps_g": 1e3, "bias_g_rad_s": 1e3}
    labels = ["eps_R (1e-3)", "eps_L (1e-3)", "b (mm)", "eps_G (1e-3)", "bias_G (mrad/s)"]
    xs = np.arange(len(names))
    truth = [result.truth_calibration[n] * scale[n] for n in names]
    ax.scatter(xs, truth, marker="x", s=80, color="black", label="truth", zorder=3)
    for k, mode in enumerate(m for m in ("og", "ogc") if m in result.metrics and "calibration" in result.metrics[m]):
        cal = result.metrics[mode]["calibration"]
        est = [cal[n]["estimate"] * scale[n] for n in names]
        sig = [cal[n]["sigma"] * scale[n] for n in names]
        ax.errorbar(xs + 0.15 * (k + 1), est, yerr=[2 * s for s in sig], fmt="o", color=COLORS[mode],
                    capsize=3, label=f"{mode} (2 sigma)")
    ax.set_xticks(xs, labels, rotation=20)
    ax.set_title("Calibration estimates vs truth")
    ax.grid(True, alpha=0.3)
    ax.legend()
    errors = ", ".join(f"{m} {result.metrics[m]['final_error_m'] * 100:.1f} cm" for m in result.metrics
                       if math.isfinite(result.metrics[m]["final_error_m"]))
    fig.suptitle(f"final position error: {errors}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
