"""A plain textbook IKF of the same model, written without fast.py, for comparison.

Dense F and Q from model.py (which test_ikf_jacobians checks against the
nonlinear nav), ``P = F P F^T + Q``, ``K = P H^T / S``, the dense Joseph form
``P = (I - K H) P (I - K H)^T + K R K^T``, explicit error state ``x`` and the
feedback written out from the design note. The gate and compass state machine
follow the design note's text, re-written here.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_bridge.estimation import model
from firmware_bridge.estimation.ikf import FilterConfig, initial_covariance
from firmware_bridge.estimation.nav import KIND_GYRO_HEADING, KIND_ODOMETRY, NavState, propagate


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class ReferenceIKF:
    def __init__(self, config: FilterConfig, pose=(0.0, 0.0, 0.0), calibration=None):
        self.cfg = config
        vals = (0.0,) * 5 if calibration is None else calibration.values
        self.nav = NavState(pose[0], pose[1], pose[2], pose[2], *vals)
        self.P = initial_covariance(config.noise, calibration)
        self.x = np.zeros(9)
        self.state = "ok"
        self.reject_since = None
        self.good_in_a_row = 0
        self.prev_y = None

    def _kalman(self, H: np.ndarray, R: float, z: float):
        H = H.reshape(1, 9)
        S = (H @ self.P @ H.T)[0, 0] + R
        y = z - (H @ self.x)[0]
        nis = y * y / S
        return S, y, nis

    def _apply(self, H: np.ndarray, R: float, S: float, y: float, C: np.ndarray | None = None):
        """Kalman update; C = cov(x, v) when the measurement noise is correlated with the state.

        With C: K = (P H^T + C) / S and P = (I - K H) P (I - K H)^T + K R K^T - (I - K H) C K^T - K C^T (I - K H)^T
        (the Joseph form generalised to correlated noise).
        """
        H = H.reshape(1, 9)
        C = np.zeros((9, 1)) if C is None else C.reshape(9, 1)
        S = S + (H @ C)[0, 0] * 2
        K = (self.P @ H.T + C) / S
        self.x = self.x + K[:, 0] * y
        I_KH = np.eye(9) - K @ H
        self.P = (I_KH @ self.P @ I_KH.T + K @ K.T * R - I_KH @ C @ K.T - K @ C.T @ I_KH.T)
        self._feedback()

    def _feedback(self):
        x, n = self.x, self.nav
        n.x_m -= x[0]
        n.y_m -= x[1]
        n.theta_rad -= x[2]
        n.theta_gyro_rad -= x[6]
        n.eps_r += x[3]
        n.eps_l += x[4]
        n.b_m += x[5]
        n.eps_g += x[7]
        n.bias_g_rad_s += x[8]
        self.x = np.zeros(9)

    def step(self, t, dt, dl, dr, dpsi, compass):
        cfg = self.cfg
        kind = KIND_GYRO_HEADING if cfg.mode == "gyro" else KIND_ODOMETRY
        inc = propagate(self.nav, kind, dt, dl, dr, dpsi, cfg.wheelbase_nominal_m)
        F = model.transition_matrix(inc)
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + model.process_noise(inc, cfg.noise)
        out = {"A": "off", "B": "off"}
        if cfg.mode in ("og", "ogc"):
            if dpsi is None:
                out["A"] = "skipped"
            else:
                H = model.h_update_a(inc)
                R = model.r_update_a(inc, cfg.noise)
                S, y, nis = self._kalman(H, R, model.z_update_a(inc))
                if nis <= cfg.gate_a_chi2:
                    C = np.zeros(9)
                    C[[0, 1, 2, 6]] = model.cross_covariance_a(inc, cfg.noise)
                    self._apply(H, R, S, y, C)
                    out["A"] = "applied"
                else:
                    out["A"] = "rejected"
                    self.nav.theta_rad -= y  # follow the gyro over a rejected interval
                    self.P[2, 2] += cfg.noise.gyro_arw_rad_per_rtsec ** 2 * dt
        if cfg.mode == "ogc":
            if compass is None:
                out["B"] = "skipped"
            else:
                out["B"] = self._compass(t, dt, compass)
        return out

    def _compass(self, t, dt, compass):
        cfg = self.cfg
        H = model.h_update_b()
        R = model.r_update_b(cfg.noise, dt)
        S, y, _ = self._kalman(H, R, _wrap(self.nav.theta_rad - compass))
        # the gate judges one reading with its raw variance (the note: NIS = y^2/S against chi2(1))
        nis = y * y / (self.P[2, 2] + math.radians(cfg.noise.compass_std_deg) ** 2)
        if nis <= cfg.gate_b_chi2:
            self._apply(H, R, S, y)
            self.state, self.reject_since = "ok", None
            return "applied"
        if self.state == "ok":
            self.state, self.reject_since = "rejecting", t
        if self.state == "rejecting":
            if t - self.reject_since >= cfg.compass_fail_after_s:
                self.state, self.good_in_a_row, self.prev_y = "failed", 0, y
            return "rejected"
        sigma = math.radians(cfg.noise.compass_std_deg)
        if abs(_wrap(y - self.prev_y)) <= math.sqrt(cfg.gate_b_chi2) * math.sqrt(2) * sigma:
            self.good_in_a_row += 1
        else:
            self.good_in_a_row = 0
        self.prev_y = y
        if self.good_in_a_row >= cfg.compass_recover_consistent_n:
            self.nav.theta_rad -= y
            self.P[2, :] = 0.0
            self.P[:, 2] = 0.0
            self.P[2, 2] = sigma ** 2
            self.state, self.reject_since, self.good_in_a_row = "ok", None, 0
            return "reset"
        return "rejected"
