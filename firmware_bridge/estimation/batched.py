"""N independent IKFs stepped together, vectorised over N with numpy.

The same model and decisions as :class:`ikf.IndirectKalmanFilter` (tests check
equality to 1e-12), for Monte Carlo runs and parameter sweeps. Layout: the
covariances are one array ``P[i, j, n]`` (9, 9, N), so that every entry is a
contiguous N-vector and each term of the sparse algebra is one vector op.

Prediction exploits ``F = I + E`` with E only in rows R = (0, 1, 2, 6)::

    A_r = P_r + sum_c E_rc P_c                 rows r in R of F P (other rows are P's)
    (F P F^T)_rj = A_rj + sum_d E_jd A_rd      j in R;   = A_rj for j not in R
    rows/cols outside R are unchanged; the R x R block is symmetrised.

Scalar updates use ``u = P h^T``, ``s = h u + R``; with the optimal gain the
Joseph form equals ``P - u u^T / s``, written as the exactly symmetric
rank-1 downdate ``P - c c^T``, ``c = u / sqrt(s)``. Runs whose update is
skipped or rejected get a zero update (``mask = 0``).

Outcome codes (``UPDATE_CODES``): 0 off, 1 skipped, 2 applied, 3 rejected, 4 reset.
"""

from __future__ import annotations

import math

import numpy as np

from .calibration import Calibration
from .ikf import FilterConfig, initial_covariance

__all__ = ["BatchedIKF", "UPDATE_CODES", "COMPASS_STATES"]

UPDATE_CODES = ("off", "skipped", "applied", "rejected", "reset")
COMPASS_STATES = ("ok", "rejecting", "failed")
_OFF, _SKIPPED, _APPLIED, _REJECTED, _RESET = range(5)
_ROWS = (0, 1, 2, 6)
_PARAM_ROWS = (3, 4, 5, 7, 8)
_IDX_R = np.array(_ROWS)
_FEEDBACK_SIGN = np.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 1.0, -1.0, -1.0])[:, None]


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class BatchedIKF:
    """``n`` filters with one config. Poses and calibrations may differ per filter."""

    def __init__(self, n: int, config: FilterConfig, *, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 calibration: Calibration | None = None) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.n = n
        self.config = config
        cal = calibration if calibration is not None else Calibration()
        # the nav states of all filters in one (9, N) array, rows in error-state order, so that
        # the feedback is one vector operation; the named attributes are views of its rows
        self._nav = np.empty((9, n))
        self._nav[:] = np.array([pose[0], pose[1], pose[2], cal.eps_r, cal.eps_l, cal.b_m, pose[2], cal.eps_g,
                                 cal.bias_g_rad_s], dtype=float)[:, None]
        (self.x_m, self.y_m, self.theta_rad, self.eps_r, self.eps_l, self.b_m, self.theta_gyro_rad, self.eps_g,
         self.bias_g_rad_s) = self._nav
        p0 = initial_covariance(config.noise, calibration)
        self.P = np.repeat(p0[:, :, None], n, axis=2)
        self._outer = np.empty_like(self.P)
        self._rs = np.empty((4, 9, n))
        self.compass_state = np.zeros(n, dtype=np.int8)
        self._reject_since = np.full(n, math.nan)
        self._consistent_n = np.zeros(n, dtype=np.int64)
        self._last_innovation = np.full(n, math.nan)
        self.t_s = 0.0
        self._q_param = np.array(config.noise.parameter_rw_var_per_s())

    # -- helpers -----------------------------------------------------------------------------------
    def _feedback(self, dx: np.ndarray) -> None:
        """Pose/heading errors are subtracted, parameter residuals added (state.py)."""
        self._nav -= _FEEDBACK_SIGN * dx

    def _update(self, u: np.ndarray, s: np.ndarray, y: np.ndarray, mask: np.ndarray) -> None:
        """P -= c c^T with c = u / sqrt(s) where mask; error estimate K y fed back."""
        if mask.all():
            w = 1.0
            c = u / np.sqrt(s)
        else:
            w = np.where(mask, 1.0, 0.0)
            c = u * (np.sqrt(w / s))
        # preallocated (9, 9, N) buffer: a fresh 81*N array per update would cost page faults
        np.multiply(c[:, None, :], c[None, :, :], out=self._outer)
        self.P -= self._outer
        self._feedback(u * (w * y / s))

    def _entries(self, gyro, gyro_heading, sr, sl, ds, bb, dpsi, ca, sa, dt_s):
        """F's changed rows as {row: [(col, coef), ...]} and G's columns as (4, N) arrays.

        When every filter has the same kind (the common case) only that kind's
        nonzero entries are built; otherwise a superset blended with masks.
        """
        n = self.n
        dsc = ds * ca
        dss = ds * sa
        r3 = sr / bb
        r4 = -sl / bb
        r5 = (sr - sl) / (bb * bb)
        inv_b = 1.0 / bb
        k = 0.5 * ds * inv_b
        any_gh = bool(gyro_heading.any())
        all_gyro = bool(gyro.all())
        if not any_gh:
            half_b = 0.5 / bb
            e = {
                0: [(2, -dss), (3, 0.5 * sr * ca - dss * sr * half_b), (4, 0.5 * sl * ca + dss * sl * half_b),
                    (5, -0.5 * dss * r5)],
                1: [(2, dsc), (3, 0.5 * sr * sa + dsc * sr * half_b), (4, 0.5 * sl * sa - dsc * sl * half_b),
                    (5, 0.5 * dsc * r5)],
                2: [(3, r3), (4, r4), (5, r5)],
            }
            gr = [0.5 * ca - k * sa, 0.5 * sa + k * ca, inv_b, None]
            gl = [0.5 * ca + k * sa, 0.5 * sa - k * ca, -inv_b, None]
            if all_gyro:
                e[6] = [(7, dpsi), (8, np.full(n, dt_s))]
                gr[3] = np.zeros(n)
                gl[3] = np.zeros(n)
                gg = np.zeros((4, n))
                gg[3] = 1.0
            elif not gyro.any():
                e[6] = [(3, r3), (4, r4), (5, r5)]
                gr[3] = inv_b
                gl[3] = -inv_b
                gg = None
            else:
                m = np.where(gyro, 0.0, 1.0)
                e[6] = [(3, r3 * m), (4, r4 * m), (5, r5 * m), (7, dpsi), (8, np.where(gyro, dt_s, 0.0))]
                gr[3] = inv_b * m
                gl[3] = -inv_b * m
                gg = np.zeros((4, n))
                gg[3] = 1.0 - m
            return e, (np.array(gr), np.array(gl), gg)
        # gyrodometry (mode "gyro"), possibly mixed with odometry-heading steps where the gyro is missing
        g = gyro_heading
        zero = np.zeros(n)
        half_b = 0.5 / bb
        hp = 0.5 * dpsi
        ht = 0.5 * dt_s
        w = np.where
        e = {
            0: [(2, -dss), (3, w(g, 0.5 * sr * ca, 0.5 * sr * ca - dss * sr * half_b)),
                (4, w(g, 0.5 * sl * ca, 0.5 * sl * ca + dss * sl * half_b)), (5, w(g, zero, -0.5 * dss * r5)),
                (7, w(g, -dss * hp, zero)), (8, w(g, -dss * ht, zero))],
            1: [(2, dsc), (3, w(g, 0.5 * sr * sa, 0.5 * sr * sa + dsc * sr * half_b)),
                (4, w(g, 0.5 * sl * sa, 0.5 * sl * sa - dsc * sl * half_b)), (5, w(g, zero, 0.5 * dsc * r5)),
                (7, w(g, dsc * hp, zero)), (8, w(g, dsc * ht, zero))],
            2: [(3, w(g, zero, r3)), (4, w(g, zero, r4)), (5, w(g, zero, r5)), (7, w(g, dpsi, zero)),
                (8, w(g, dt_s, zero))],
            6: [(3, w(gyro, zero, r3)), (4, w(gyro, zero, r4)), (5, w(gyro, zero, r5)), (7, w(gyro, dpsi, zero)),
                (8, w(gyro, dt_s, zero))],
        }
        gr = np.array([w(g, 0.5 * ca, 0.5 * ca - k * sa), w(g, 0.5 * sa, 0.5 * sa + k * ca), w(g, zero, inv_b),
                       w(gyro, zero, inv_b)])
        gl = np.array([w(g, 0.5 * ca, 0.5 * ca + k * sa), w(g, 0.5 * sa, 0.5 * sa - k * ca), w(g, zero, -inv_b),
                       w(gyro, zero, -inv_b)])
        gg = np.array([w(g, -0.5 * dss, zero), w(g, 0.5 * dsc, zero), w(g, 1.0, zero), w(gyro, 1.0, zero)])
        return e, (gr, gl, gg)

    # -- the step ---------------------------------------------------------------------------------
    def step(self, dt_s: float, d_left_m, d_right_m, dpsi_rad=None, compass_rad=None, *,
             t_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance all filters; NaN in ``dpsi_rad``/``compass_rad`` means missing.

        Returns the per-filter outcome codes of update A and update B (see UPDATE_CODES).
        """
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        n = self.n
        cfg = self.config
        noise = cfg.noise
        self.t_s = self.t_s + dt_s if t_s is None else float(t_s)
        m_l = np.broadcast_to(np.asarray(d_left_m, dtype=float), (n,))
        m_r = np.broadcast_to(np.asarray(d_right_m, dtype=float), (n,))
        if not (np.isfinite(m_l).all() and np.isfinite(m_r).all()):
            raise ValueError("encoder increments must be finite")
        nan = np.full(n, math.nan)
        dpsi_m = nan if dpsi_rad is None else np.broadcast_to(np.asarray(dpsi_rad, dtype=float), (n,))
        comp = nan if compass_rad is None else np.broadcast_to(np.asarray(compass_rad, dtype=float), (n,))
        gyro = np.isfinite(dpsi_m)
        gyro_heading = gyro if cfg.mode == "gyro" else np.zeros(n, dtype=bool)

        # ---- nav (nav.py, vectorised) ----
        sr = m_r / (1.0 + self.eps_r)
        sl = m_l / (1.0 + self.eps_l)
        bb = cfg.wheelbase_nominal_m + self.b_m
        ds = 0.5 * (sr + sl)
        dth_o = (sr - sl) / bb
        dpsi = np.where(gyro, (np.where(gyro, dpsi_m, 0.0) - self.bias_g_rad_s * dt_s) / (1.0 + self.eps_g), 0.0)
        dth = np.where(gyro_heading, dpsi, dth_o)
        a = self.theta_rad + 0.5 * dth
        ca = np.cos(a)
        sa = np.sin(a)
        self.x_m += ds * ca
        self.y_m += ds * sa
        self.theta_rad += dth
        self.theta_gyro_rad += np.where(gyro, dpsi, dth_o)

        # ---- F and G entries (model.py, vectorised) ----
        e, gcols = self._entries(gyro, gyro_heading, sr, sl, ds, bb, dpsi, ca, sa, dt_s)
        p = self.P
        rs = self._rs  # rows R of F P
        for ii, r in enumerate(_ROWS):
            acc = rs[ii]
            acc[...] = p[r]
            for col, coef in e[r]:
                acc += coef * p[col]
        block = rs[:, _ROWS, :]  # (F P F^T)[R, R] = (F P)[R, R] + (F P)[R, :] E[R, :]^T
        for jj, j in enumerate(_ROWS):
            col_j = block[:, jj]
            for col, coef in e[j]:
                col_j += coef * rs[:, col]
        # ---- process noise G diag(v) G^T (only the R x R block), parameter random walks ----
        vr = noise.encoder_var_m2_per_m * np.abs(sr)
        vl = noise.encoder_var_m2_per_m * np.abs(sl)
        vg = np.where(gyro, noise.gyro_arw_rad_per_rtsec ** 2 * dt_s, 0.0)
        for gk, vk in zip(gcols, (vr, vl, vg)):
            if gk is not None:
                block += (gk * vk)[:, None, :] * gk[None, :, :]
        block = 0.5 * (block + block.transpose(1, 0, 2))
        for ii, r in enumerate(_ROWS):
            p[r] = rs[ii]
            p[:, r] = rs[ii]
        p[_IDX_R[:, None], _IDX_R[None, :]] = block
        for row, rate in zip(_PARAM_ROWS, self._q_param):
            p[row, row] += rate * dt_s

        code_a = np.full(n, _OFF, dtype=np.int8)
        code_b = np.full(n, _OFF, dtype=np.int8)
        # ---- update A ----
        if cfg.update_a_on:
            code_a[:] = np.where(gyro, _APPLIED, _SKIPPED)
            # model.h_update_a_entries: H1 at sR* = dS + dpsi*B/2, sL* = dS - dpsi*B/2
            d_over_b = ds / bb
            half_psi = 0.5 * dpsi
            h3, h4, h5, h7, h8 = d_over_b + half_psi, -(d_over_b - half_psi), dpsi / bb, -dpsi, -dt_s
            still = (sr == 0.0) & (sl == 0.0)  # standstill: H1 = [0, ..., 0, -dt]
            if still.any():
                h3, h4, h5, h7 = (np.where(still, 0.0, v) for v in (h3, h4, h5, h7))
            u = p[:, 3] * h3 + p[:, 4] * h4 + p[:, 5] * h5 + p[:, 7] * h7 + p[:, 8] * h8
            s = (u[3] * h3 + u[4] * h4 + u[5] * h5 + u[7] * h7 + u[8] * h8
                 + noise.encoder_var_m2_per_m * (np.abs(sr) + np.abs(sl)) / (bb * bb)
                 + noise.gyro_arw_rad_per_rtsec ** 2 * dt_s)
            # u = P H^T + C: rows (0, 1, 2, 6) of the state/measurement noise correlation (model.py)
            gr_, gl_, _ = gcols
            wr = vr / bb
            wl = -vl / bb
            u[0] += gr_[0] * wr + gl_[0] * wl
            u[1] += gr_[1] * wr + gl_[1] * wl
            u[2] += gr_[2] * wr + gl_[2] * wl
            u[6] -= vg
            y = np.where(gyro, dth_o - dpsi, 0.0)
            nis = y * y / s
            accept = gyro & (nis <= cfg.gate_a_chi2)
            rejected = gyro & ~accept
            code_a[rejected] = _REJECTED
            self._update(u, s, y, accept)
            if rejected.any():  # follow the gyro over a rejected interval (see IndirectKalmanFilter)
                self.theta_rad -= np.where(rejected, y, 0.0)
                self.P[2, 2] += np.where(rejected, noise.gyro_arw_rad_per_rtsec ** 2 * dt_s, 0.0)
        # ---- update B ----
        if cfg.update_b_on:
            self._compass(comp, dt_s, code_b)
        return code_a, code_b

    def _compass(self, comp: np.ndarray, dt_s: float, code_b: np.ndarray) -> None:
        cfg = self.config
        noise = cfg.noise
        have = np.isfinite(comp)
        code_b[:] = np.where(have, _APPLIED, _SKIPPED)
        inflation = max(1.0, 2.0 * noise.compass_correlation_time_s / dt_s)
        var_raw = noise.compass_var_rad2
        r = var_raw * inflation
        y = np.where(have, _wrap(self.theta_rad - np.where(have, comp, 0.0)), 0.0)
        u = self.P[:, 2].copy()
        p22 = u[2]
        s = p22 + r
        nis = y * y / (p22 + var_raw)
        accept = have & (nis <= cfg.gate_b_chi2)
        self._update(u, s, y, accept)
        state = self.compass_state
        if accept.all():  # the common case: nothing else to do
            state[:] = 0
            self._reject_since[:] = math.nan
            return
        was_failed = state == 2
        state[accept] = 0
        self._reject_since[accept] = math.nan
        rej = have & ~accept
        code_b[rej] = _REJECTED
        t = self.t_s
        start = rej & (state == 0)
        state[start] = 1
        self._reject_since[start] = t
        fail = rej & (state == 1) & (t - self._reject_since >= cfg.compass_fail_after_s)
        state[fail] = 2
        self._consistent_n[fail] = 0
        self._last_innovation[fail] = y[fail]
        watch = rej & was_failed
        if watch.any():
            limit = math.sqrt(cfg.gate_b_chi2) * math.sqrt(2.0) * math.sqrt(var_raw)
            consistent = np.abs(_wrap(y - self._last_innovation)) <= limit
            self._consistent_n[watch] = np.where(consistent, self._consistent_n + 1, 0)[watch]
            self._last_innovation[watch] = y[watch]
            reset = watch & (self._consistent_n >= cfg.compass_recover_consistent_n)
            if reset.any():
                self.theta_rad[reset] -= y[reset]
                self.P[2, :, reset] = 0.0
                self.P[:, 2, reset] = 0.0
                self.P[2, 2, reset] = var_raw
                state[reset] = 0
                self._reject_since[reset] = math.nan
                self._consistent_n[reset] = 0
                code_b[reset] = _RESET

    def covariance(self, k: int) -> np.ndarray:
        """The 9x9 covariance of filter ``k``."""
        return self.P[:, :, k].copy()
