"""Pure-math ground truth for the IKF tests: the paper's rectangle and random input streams.

The rectangle (seed paper, Section 6): 2.5 m x 2.0 m, counter-clockwise, 0.2 m/s,
starting at (0, 0, 0) and returning to it, with pure turns on the spot at the
corners. Both motions are integrated exactly (a straight line or a rotation in
place), so the truth has no integration error.

Errors per run, the systematic ones drawn uniformly inside the paper's Table 1::

    measured wheel increment  (1 + eps_i) * s_i + n_i,   var(n_i) = k_e * |s_i|     (slip)
    true wheelbase            B_nominal + b,  b in [0, 9] mm
    gyro increment            (1 + eps_g) * dtheta + bias * dt + n_g,  var(n_g) = arw^2 dt
    compass heading           theta + A sin(theta + phi) + n_c        (hard-iron deviation)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

B_NOMINAL_M = 0.357
TABLE1 = {  # ranges of (1 + eps) or of the value itself
    "scale_left": (0.9962, 1.0004),
    "scale_right": (0.9947, 1.0010),
    "b_m": (0.0, 0.009),
    "scale_gyro": (1.0000, 1.0078),
    "bias_g_rad_s": (-0.0004, 0.0038),
}


def rectangle_profile(dt_s: float, laps: int = 1, speed_m_s: float = 0.2, turn_rate_rad_s: float = 0.5,
                      side_x_m: float = 2.5, side_y_m: float = 2.0, pause_s: float = 0.0):
    """Per step: (forward distance m, rotation rad) of the nominal motion, as two arrays.

    Segment lengths are whole numbers of steps (the step's distance is adjusted so
    each side is exact). ``pause_s`` of standstill at the start (bias learning).
    """
    dist: list[float] = []
    rot: list[float] = []
    n_pause = int(round(pause_s / dt_s))
    dist += [0.0] * n_pause
    rot += [0.0] * n_pause
    for _ in range(laps):
        for side in (side_x_m, side_y_m, side_x_m, side_y_m):
            n = max(1, int(round(side / speed_m_s / dt_s)))
            dist += [side / n] * n
            rot += [0.0] * n
            n_turn = max(1, int(round((math.pi / 2) / turn_rate_rad_s / dt_s)))
            dist += [0.0] * n_turn
            rot += [(math.pi / 2) / n_turn] * n_turn
    return np.array(dist), np.array(rot)


@dataclass
class Runs:
    """N runs of the same route: truth, measurements and the drawn systematic errors."""

    dt_s: float
    truth_pose: np.ndarray  # (N, steps + 1, 3): x, y, theta after each step (row 0 = start)
    d_left_m: np.ndarray  # (N, steps)
    d_right_m: np.ndarray
    dpsi_rad: np.ndarray
    compass_rad: np.ndarray
    eps_l: np.ndarray  # (N,)
    eps_r: np.ndarray
    b_m: np.ndarray
    eps_g: np.ndarray
    bias_g_rad_s: np.ndarray


def simulate_runs(n_runs: int, *, seed: int, dt_s: float = 0.1, laps: int = 2, pause_s: float = 5.0,
                  encoder_var_m2_per_m: float = 1.0e-5, gyro_arw_rad_per_rtsec: float = math.radians(0.05),
                  compass_white_std_deg: float = 1.0, compass_deviation_deg: float = 2.5) -> Runs:
    rng = np.random.default_rng(seed)
    dist, rot = rectangle_profile(dt_s, laps=laps, pause_s=pause_s)
    n_steps = len(dist)

    def draw(key):
        lo, hi = TABLE1[key]
        return rng.uniform(lo, hi, n_runs)

    eps_l = draw("scale_left") - 1.0
    eps_r = draw("scale_right") - 1.0
    b_m = draw("b_m")
    eps_g = draw("scale_gyro") - 1.0
    bias = draw("bias_g_rad_s")
    phase = rng.uniform(-math.pi, math.pi, n_runs)
    b_true = B_NOMINAL_M + b_m

    # the wheels' rotation: straight sides, or the rotation in place with the *true* wheelbase; the encoders
    # count it (times their scale). The noise is slip (as emulators.world and the filter's encoder noise
    # model it): the ground travel of each wheel is its rotation plus N(0, var * |rotation|), which moves and
    # turns the robot, so the gyro senses it and the encoders do not
    s_r = dist[None, :] + rot[None, :] * b_true[:, None] / 2.0
    s_l = dist[None, :] - rot[None, :] * b_true[:, None] / 2.0
    n_r = rng.standard_normal((n_runs, n_steps)) * np.sqrt(encoder_var_m2_per_m * np.abs(s_r))
    n_l = rng.standard_normal((n_runs, n_steps)) * np.sqrt(encoder_var_m2_per_m * np.abs(s_l))
    g_r, g_l = s_r + n_r, s_l + n_l
    dtheta = (g_r - g_l) / b_true[:, None]
    dist_true = (g_r + g_l) / 2.0
    theta = np.concatenate([np.zeros((n_runs, 1)), np.cumsum(dtheta, axis=1)], axis=1)
    mid = theta[:, :-1] + dtheta / 2.0  # midpoint: the slip's turns are small
    dx = dist_true * np.cos(mid)
    dy = dist_true * np.sin(mid)
    x = np.concatenate([np.zeros((n_runs, 1)), np.cumsum(dx, axis=1)], axis=1)
    y = np.concatenate([np.zeros((n_runs, 1)), np.cumsum(dy, axis=1)], axis=1)

    d_right = (1.0 + eps_r[:, None]) * s_r
    d_left = (1.0 + eps_l[:, None]) * s_l
    n_g = rng.standard_normal((n_runs, n_steps)) * gyro_arw_rad_per_rtsec * math.sqrt(dt_s)
    dpsi = (1.0 + eps_g[:, None]) * dtheta + bias[:, None] * dt_s + n_g
    th_end = theta[:, 1:]
    deviation = math.radians(compass_deviation_deg) * np.sin(th_end + phase[:, None])
    compass = th_end + deviation + rng.standard_normal((n_runs, n_steps)) * math.radians(compass_white_std_deg)
    compass = (compass + math.pi) % (2 * math.pi) - math.pi
    return Runs(dt_s, np.stack([x, y, theta], axis=-1), d_left, d_right, dpsi, compass, eps_l, eps_r, b_m,
                eps_g, bias)


def random_inputs(seed: int, n_steps: int, *, dt_s: float = 0.1, p_gyro_missing: float = 0.05,
                  p_compass_missing: float = 0.3, p_gyro_outlier: float = 0.02,
                  p_compass_outlier: float = 0.03, compass_outage: tuple[int, int] | None = (300, 420)):
    """A random but physically plausible input stream with every kind of event.

    Straight runs, arcs, spins and standstills; missing gyro and compass samples;
    gyro bumps (A rejections), compass outliers (B rejections) and a long compass
    outage offset by 70 deg (compass declared failed, then a heading reset).
    Yields (t_s, dt_s, d_left_m, d_right_m, dpsi_rad | None, compass_rad | None).
    """
    rng = np.random.default_rng(seed)
    theta = 0.0
    t = 0.0
    out = []
    segment_left = 0
    v = w = 0.0
    for k in range(n_steps):
        if segment_left == 0:
            segment_left = int(rng.integers(10, 60))
            kind = rng.integers(0, 4)
            v = (0.0, 0.2, 0.15, 0.0)[kind] * (1 if rng.random() < 0.9 else -1)
            w = (0.0, 0.0, 0.3, 0.6)[kind] * (1 if rng.random() < 0.5 else -1)
        segment_left -= 1
        t += dt_s
        sr = (v + w * B_NOMINAL_M / 2) * dt_s
        sl = (v - w * B_NOMINAL_M / 2) * dt_s
        dth = w * dt_s
        theta += dth
        dr = 1.003 * sr + rng.normal(0, 1e-4) * (sr != 0)
        dl = 0.998 * sl + rng.normal(0, 1e-4) * (sl != 0)
        dpsi: float | None = 1.004 * dth + 0.002 * dt_s + rng.normal(0, 3e-4)
        if rng.random() < p_gyro_outlier:
            dpsi += rng.choice([-1, 1]) * 0.2
        if rng.random() < p_gyro_missing:
            dpsi = None
        comp: float | None = theta + rng.normal(0, 0.03)
        if rng.random() < p_compass_outlier:
            comp += math.radians(rng.uniform(40, 120)) * rng.choice([-1, 1])
        if compass_outage is not None and compass_outage[0] <= k < compass_outage[1]:
            comp = theta + math.radians(70) + rng.normal(0, 0.01)
        if rng.random() < p_compass_missing:
            comp = None
        if comp is not None:
            comp = (comp + math.pi) % (2 * math.pi) - math.pi
        out.append((t, dt_s, float(dl), float(dr), None if dpsi is None else float(dpsi),
                    None if comp is None else float(comp)))
    return out
