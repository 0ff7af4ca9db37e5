"""N independent IKFs stepped together, vectorised over N with numpy.

The same model and decisions as :class:`ikf.IndirectKalmanFilter` (tests check
equality to 1e-12), for Monte Carlo runs and parameter sweeps.

Layout. P is symmetric, so only its upper triangle is stored, packed row by
row into one array ``_pk[k, n]`` (45, N), every entry a contiguous N-vector
(each term of the sparse algebra is one vector op over all filters). The rows
are in the order ``_PERM`` = (0, 1, 2, 6 | 3, 4, 5, 7, 8): the states R = (0, 1,
2, 6) that the prediction changes first, so that every entry it rewrites is
in the first 30 rows::

    position p:  0  1  2  3  4  5  6  7  8         (state _PERM[p])
    k:   p = 0: (0,0) (0,1) ... (0,8)      k =  0 ..  8  \\
         p = 1:       (1,1) ... (1,8)      k =  9 .. 16   | entries with a state in R:
         p = 2:             ...            k = 17 .. 23   | rewritten by the prediction
         p = 3:             ...            k = 24 .. 29  /
         p = 4 .. 8: the parameter block   k = 30 .. 44     (only + q dt on its diagonal)
    _PIDX[i, j] = _PIDX[j, i] = k for states i, j;   P (the (9, 9, N) view) = _pk[_PIDX]

One step, with ``F = I + E`` and E only in rows R::

    p    = _pk[_PIDX]                          (9, 9, N), the previous P, state order
    A_r  = P_r + sum_c E_rc P_c                rows r in R of F P (other rows are P's)
    (F P F^T)_rj = A_rj + sum_d E_jd A_rd      j in R (+ G V G^T; upper triangle stored);  = A_rj for j not in R
    update A:  u1 = P' h1^T + C,  s1 = h1 u1 + R1          (P' rows 3, 4, 5, 7, 8 from _pk)
    update B:  u2 = P1 e2 = P'[2] - c1 c1[2],  s2 = u2[2] + R2
    _pk -= c1 c1^T + c2 c2^T                   one rank-2 pass over the 45 entries, c = u / sqrt(s)
                                               (factors gathered: c[_PU] * c[_QU])

With the optimal gain the Joseph form equals ``P - u u^T / s`` (fast.py), and
two sequential scalar updates are ``P - c1 c1^T - c2 c2^T`` with ``u2`` taken
from the once-updated P; so the (45, N) array is rewritten once per step.
Runs whose update is skipped or rejected get a zero update (``mask = 0``).
The vectors u, c, K y and the nav states (``_nav``) are kept in the storage
order too, so nothing is permuted per step.

For the common step (every gyro increment present, heading from odometry) the
rows of F P use F's factored form (model.py)::

    V = (sR P3 - sL P4)/B + (sR - sL)/B^2 P5     the heading increment's error row
    U = (sR P3 + sL P4)/2                        the distance increment's error row
    M = P2 + V/2                                 the midpoint heading's error row
    A0 = P0 + c U - dS s M,   A1 = P1 + s U + dS c M,   A2 = P2 + V,   A6 = P6 + dpsi P7 + dt P8

and the block ``A E^T`` the same expressions on the columns of A.

Outcome codes (``UPDATE_CODES``): 0 off, 1 skipped, 2 applied, 3 rejected, 4 reset.

Per-filter noise (``noise=`` a sequence of N :class:`NoiseConfig`): every noise figure
becomes an (N,) vector in the same expressions (encoder and gyro variances, the parameter
random walks, the compass variance and its correlation inflation, ogc's compass noise: the
residual variance, the update period, the dwell's window and its cap, each filter's heading
histogram, the bump lever arm, the initial covariance), so one batch steps N noise settings
over one sensor stream (tuning). The readings' bearings and read times (``compass_bearing_deg``,
``compass_t_s``) are what the bridge gives the single filter: ogc's compass noise needs them.
Modes with block states (``ogcd``, the consider-state ``ogc``, ``oga``, ``ogca``) are the single filter's
only: the constructor refuses them; ``unlearnt_deviation = "dwell"`` is the nine-state ogc it covers.
With one setting for all they stay scalars (the Monte Carlo path, unchanged).

The bridge's entry point is :meth:`BatchedIKF.step_accounted`, as for the single filter:
the step plus what :mod:`.unobserved` adds for an encoder gap, a rejected update A and a
run of rejections the gyro's health check then confirms (one :class:`RejectionRun` per
filter, as three (N,) arrays). After each step ``last_nis_a``, ``last_innovation_a``,
``last_s_a``, ``last_nis_b`` and ``last_innovation_b`` hold each filter's NIS, signed
innovation and (A) innovation variance, NaN where the update was off or skipped.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from firmware_bridge.angles import wrap_pi

from . import model
from .calibration import Calibration
from .ikf import FilterConfig, initial_covariance, layout_for
from .model import PARAM_ROWS
from .noise import NoiseConfig
from .state import PARAMETER_STATES, ErrorState

__all__ = ["BatchedIKF", "UPDATE_CODES", "COMPASS_STATES"]

UPDATE_CODES = ("off", "skipped", "applied", "rejected", "reset")
COMPASS_STATES = ("ok", "rejecting", "failed")
_OFF, _SKIPPED, _APPLIED, _REJECTED, _RESET = range(5)
_PARAM_ROWS = PARAM_ROWS  # (3, 4, 5, 7, 8)
_ROWS = tuple(int(s) for s in ErrorState if s not in PARAMETER_STATES)  # (0, 1, 2, 6)

# ---- packed storage (see module docstring) ----
_PERM = _ROWS + _PARAM_ROWS
_PU, _QU = np.triu_indices(9)  # positions p <= q
_N_PACKED = _PU.size
_PIDX = np.empty((9, 9), dtype=np.intp)
for _k, (_p, _q) in enumerate(zip(_PU, _QU)):
    _PIDX[_PERM[_p], _PERM[_q]] = _PIDX[_PERM[_q], _PERM[_p]] = _k
_SYM81 = _PIDX.ravel()
_ROW_START = tuple(int(_PIDX[_PERM[p], _PERM[p]]) for p in range(9)) + (_N_PACKED,)
_N_R_ENTRIES = _ROW_START[len(_ROWS)]  # 30: entries (i, j) with i or j in R
#: the work array W (52, N) holds rs = rows R of F P (36 rows, state order r*9 + j) and then the
#: symmetric R x R block of P' (16 rows, 36 + a*4 + b for R[a], R[b]); packed entries 0..29 of P'
#: gather from it: R x R entries from the block, R x parameter entries from rs
_SRC_R = np.array([36 + 4 * _PU[k] + _QU[k] if _QU[k] < 4 else _PU[k] * 9 + _PERM[_QU[k]]
                   for k in range(_N_R_ENTRIES)], dtype=np.intp)
#: row 2 of P' in storage order from W (R x R entries from the block's upper triangle, as stored)
_SRC_ROW2 = np.array([36 + 4 * min(2, q) + max(2, q) if q < 4 else 2 * 9 + _PERM[q] for q in range(9)],
                     dtype=np.intp)
_PARAM_DIAG = np.array([_PIDX[r, r] for r in _PARAM_ROWS], dtype=np.intp)
#: P' rows 3, 4, 5, 7, 8 (all columns, storage order) as one gather from the packed array
_PARAM_ROWS_SYM = _PIDX[np.ix_(_PARAM_ROWS, _PERM)].ravel()
_K00, _K11, _K22 = int(_PIDX[0, 0]), int(_PIDX[1, 1]), int(_PIDX[2, 2])
_ROW8, _K88 = _PIDX[8].copy(), int(_PIDX[8, 8])
_ROW2 = _PIDX[2].copy()
_PERM_IDX = np.array(_PERM, dtype=np.intp)


def _as_vector(values, n: int) -> np.ndarray:
    """``values`` (a scalar or N values) as a float (N,) array; an (N,) float64 array as is
    (np.broadcast_to costs microseconds per call)."""
    if type(values) is np.ndarray and values.dtype == np.float64 and values.shape == (n,):
        return values
    return np.broadcast_to(np.asarray(values, dtype=float), (n,))


def _noises(noise: NoiseConfig | Sequence[NoiseConfig] | None, config: FilterConfig, n: int
            ) -> tuple[NoiseConfig, ...] | None:
    """The per-filter noise settings, or None when all ``n`` filters share one."""
    if noise is None or isinstance(noise, NoiseConfig):
        return None
    noises = tuple(noise)
    if len(noises) != n or not all(isinstance(nz, NoiseConfig) for nz in noises):
        raise ValueError(f"noise must be one NoiseConfig or a sequence of {n} of them, got {len(noises)} items")
    if all(nz == noises[0] for nz in noises):
        return None
    return noises


class BatchedIKF:
    """``n`` filters with one config. Poses and calibrations may differ per filter; so may the noise
    figures (``noise``: one :class:`NoiseConfig` per filter; default ``config.noise`` for all)."""

    def __init__(self, n: int, config: FilterConfig, *, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 calibration: Calibration | None = None,
                 noise: NoiseConfig | Sequence[NoiseConfig] | None = None) -> None:
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        if layout_for(config).extended:
            raise ValueError(f"the batched filter covers the nine-state modes; mode {config.mode!r} adds state "
                             "blocks (use IndirectKalmanFilter; unlearnt_deviation='dwell' is the nine-state ogc)")
        noises = _noises(noise, config, n)
        if noises is None:  # one setting for all: scalars, as before
            if isinstance(noise, NoiseConfig) and noise != config.noise:
                config = dataclasses.replace(config, noise=noise)
            elif noise is not None and not isinstance(noise, NoiseConfig):
                config = dataclasses.replace(config, noise=noise[0])
        self.n = n
        self.config = config
        #: the noise of each filter (None: ``config.noise`` for all)
        self.noises: tuple[NoiseConfig, ...] | None = noises
        cal = calibration if calibration is not None else Calibration()
        # the nav states of all filters in one (9, N) array, rows in the storage order of the error
        # states (_PERM), so that the feedback is two vector operations (pose and heading errors are
        # subtracted, parameter residuals added: state.py); the named attributes are views of its rows
        self._nav = np.empty((9, n))
        self._nav[:] = np.array([pose[0], pose[1], pose[2], pose[2], cal.eps_r, cal.eps_l, cal.b_m, cal.eps_g,
                                 cal.bias_g_rad_s], dtype=float)[:, None]
        (self.x_m, self.y_m, self.theta_rad, self.theta_gyro_rad, self.eps_r, self.eps_l, self.b_m, self.eps_g,
         self.bias_g_rad_s) = self._nav
        if noises is None:
            p0 = initial_covariance(config.noise, calibration)
            self._pk = np.repeat(p0[_PERM_IDX[_PU], _PERM_IDX[_QU]][:, None], n, axis=1)
        else:
            packed: dict[NoiseConfig, np.ndarray] = {}
            self._pk = np.empty((_N_PACKED, n))
            for k, nz in enumerate(noises):
                if nz not in packed:
                    packed[nz] = initial_covariance(nz, calibration)[_PERM_IDX[_PU], _PERM_IDX[_QU]]
                self._pk[:, k] = packed[nz]
        # preallocated work arrays (fresh large arrays every step would cost page faults)
        self._full = np.empty((81, n))
        self._w = np.empty((52, n))
        self._rs = self._w[:36].reshape(4, 9, n)
        self._block = self._w[36:].reshape(4, 4, n)
        self._param_rows = np.empty((45, n))
        self._h = np.empty((5, n))
        self._s9 = np.empty((3, 9, n))
        self._s4 = np.empty((3, 4, n))
        self._s18 = np.empty((2, 9, n))
        self._s8 = np.empty((4, 2, n))
        self._cs = np.empty((2, n))
        self._dd = np.empty((2, n))
        self._kw = np.empty((2, n))
        self._g = np.empty((2, 3, n))
        self._gv = np.empty((2, 3, n))
        self._q3 = np.empty((2, 3, 3, n))
        self.compass_state = np.zeros(n, dtype=np.int8)
        self._odo_rate = np.zeros(n)  # the odometry's corrected mean yaw rate of the previous step (update A's R1)
        self._reject_since = np.full(n, math.nan)
        self._consistent_n = np.zeros(n, dtype=np.int64)
        self._last_innovation = np.full(n, math.nan)
        # ogc's compass noise (IndirectKalmanFilter._ogc_compass_var, model.r_update_b): the deviation's
        # second moments, the start heading, and per filter the heading held since when
        self._theta_ref = float(pose[2])
        self._deviation_m2 = config.deviation_second_moments()
        self.t_s = 0.0
        self._qdt_dt_s = math.nan
        self._qdt: list = [0.0] * 5
        if noises is None:
            nz = config.noise
            self._q_param = np.array(nz.parameter_rw_var_per_s())
            self._arw_var: float | np.ndarray = nz.gyro_arw_rad_per_rtsec ** 2
            self._k_e: float | np.ndarray = nz.encoder_var_m2_per_m
            self._lag_std: float | np.ndarray = nz.gyro_lag_std_s
            self._compass_var: float | np.ndarray = nz.compass_var_rad2
            self._compass_tau_s: float | np.ndarray = nz.compass_correlation_time_s
            self._lever_m: float | np.ndarray = nz.bump_lever_arm_m
            # ogc's compass noise: what is left of a reading once its deviation is modelled, and the
            # correlation of the deviation while the heading is held
            self._residual_var: float | np.ndarray = nz.compass_residual_var_rad2
            self._decorrelation_rad: float | np.ndarray = math.radians(nz.compass_decorrelation_deg)
            self._dwell_max_s: float | np.ndarray = nz.compass_dwell_max_s
            self._update_period_s: float | np.ndarray = nz.compass_update_period_s
        else:
            def col(fn) -> np.ndarray:
                return np.array([fn(nz) for nz in noises], dtype=float)

            self._q_param = np.array([nz.parameter_rw_var_per_s() for nz in noises], dtype=float).T.copy()
            self._arw_var = col(lambda nz: nz.gyro_arw_rad_per_rtsec ** 2)
            self._k_e = col(lambda nz: nz.encoder_var_m2_per_m)
            self._lag_std = col(lambda nz: nz.gyro_lag_std_s)
            self._compass_var = col(lambda nz: nz.compass_var_rad2)
            self._compass_tau_s = col(lambda nz: nz.compass_correlation_time_s)
            self._lever_m = col(lambda nz: nz.bump_lever_arm_m)
            self._residual_var = col(lambda nz: nz.compass_residual_var_rad2)
            self._decorrelation_rad = col(lambda nz: math.radians(nz.compass_decorrelation_deg))
            self._dwell_max_s = col(lambda nz: nz.compass_dwell_max_s)
            self._update_period_s = col(lambda nz: nz.compass_update_period_s)
        # the time at each heading bin (model.HeadingDwell's histogram, one column per filter; a filter's
        # bins are compass_decorrelation_deg / WINDOW wide, so their number may differ per filter)
        limits = np.broadcast_to(np.asarray(self._decorrelation_rad, dtype=float), (n,))
        dwells = [model.HeadingDwell(float(v)) for v in limits]
        self._dwell_live = limits > 0.0
        self._dwell_on = bool(self._dwell_live.any())
        self._dwell_nbins = np.array([len(d.bins) for d in dwells], dtype=np.intp)
        self._dwell_fine_rad = np.where(self._dwell_live, limits / model.HeadingDwell.WINDOW, 1.0)
        self._dwell = np.zeros((int(self._dwell_nbins.max()), n))
        self._no = np.zeros(n, dtype=bool)  # read-only masks
        self._yes = np.ones(n, dtype=bool)
        nan = np.full(n, math.nan)
        nan.flags.writeable = False
        self._nan = nan
        #: per filter after each step: NIS, signed innovation (and for A its variance S); NaN: not computed
        self.last_nis_a = self.last_innovation_a = self.last_s_a = nan
        self.last_nis_b = self.last_innovation_b = nan
        # step_accounted: the rejection runs (unobserved.RejectionRun per filter) and the last rates
        self._run_n = np.zeros(n, dtype=np.int64)
        self._run_sum_rad = np.zeros(n)
        self._run_covered_rad2 = np.zeros(n)
        self._last_speed_m_s: float | np.ndarray = 0.0
        self._last_yaw_rate_rad_s: float | np.ndarray = 0.0

    # -- covariance access -------------------------------------------------------------------------
    @property
    def P(self) -> np.ndarray:
        """All covariances as a (9, 9, N) array ``P[i, j, n]`` (a fresh copy: writing to it changes nothing)."""
        return self._pk[_PIDX]

    def covariance(self, k: int) -> np.ndarray:
        """The 9x9 covariance of filter ``k``."""
        return self._pk[_PIDX, k]

    # -- helpers -----------------------------------------------------------------------------------
    def _feedback(self, dx: np.ndarray) -> None:
        """``dx`` in storage order: pose/heading errors are subtracted, parameter residuals added."""
        nav = self._nav
        nav[:4] -= dx[:4]
        nav[4:] += dx[4:]

    @staticmethod
    def _gain(u: np.ndarray, s: np.ndarray, y: np.ndarray, mask: np.ndarray | None
              ) -> tuple[np.ndarray, np.ndarray]:
        """(c, dx): the downdate vector c = u / sqrt(s) and the error estimate K y = u y / s, both
        zero where ``mask`` is False (``None``: applied everywhere)."""
        if mask is None:
            inv_s = 1.0 / s
            return u * np.sqrt(inv_s), u * (y * inv_s)
        w = np.where(mask, 1.0, 0.0)
        w /= s
        return u * np.sqrt(w), u * (w * y)

    def _downdate(self, cs: list[np.ndarray]) -> None:
        """_pk -= sum c c^T over the packed upper triangle (c in storage order): the factors of
        every entry gathered as (45, N) arrays, so a few large operations do it."""
        t = None
        for c in cs:
            term = c.take(_PU, axis=0)
            term *= c.take(_QU, axis=0)
            if t is None:
                t = term
            else:
                t += term
        if t is not None:
            self._pk -= t

    def _predict_fast(self, p, rs, block, sr, sl, ds, bb, dpsi, cs, dscs, dt_s, vr, vl, vg):
        """Rows R of F P into ``rs``, the R x R block of F P F^T + G V G^T into ``block`` (upper
        triangle used), for the kind where every filter has its gyro increment and the heading
        comes from odometry (module docstring). ``cs`` = (cos a, sin a), ``dscs`` = dS * cs.
        Rows 0 and 1 share U and M, so they are computed as one (2, ...) operation with the
        coefficient pairs (c, s) and (-dS s, dS c). Returns G's wheel columns in rows (0, 1, 2)."""
        mul = np.multiply
        inv_b = 1.0 / bb
        r3 = sr * inv_b
        r4 = sl * inv_b
        r5 = r3 - r4
        r5 *= inv_b
        hsr = 0.5 * sr
        hsl = 0.5 * sl
        dd = self._dd  # (-dS s, dS c)
        np.negative(dscs[1], out=dd[0])
        dd[1] = dscs[0]
        cs_col = cs[:, None, :]
        dd_col = dd[:, None, :]
        # rows: A_r = P_r + sum_c E_rc P_c   (scratch buffers stay warm in the cache)
        v, u, t = self._s9
        t2 = self._s18
        mul(p[3], r3, out=v)
        v -= mul(p[4], r4, out=t)
        v += mul(p[5], r5, out=t)
        mul(p[3], hsr, out=u)
        u += mul(p[4], hsl, out=t)
        np.add(p[2], v, out=rs[2])
        v *= 0.5
        v += p[2]  # now M
        a01 = rs[0:2]
        mul(u, cs_col, out=a01)
        a01 += p[0:2]
        a01 += mul(v, dd_col, out=t2)
        a6 = rs[3]
        mul(p[7], dpsi, out=a6)
        a6 += p[6]
        a6 += mul(p[8], dt_s, out=t)
        # block: the same expressions on the columns of A
        x = [rs[:, j] for j in range(9)]
        v, u, t = self._s4
        t2 = self._s8
        mul(x[3], r3, out=v)
        v -= mul(x[4], r4, out=t)
        v += mul(x[5], r5, out=t)
        mul(x[3], hsr, out=u)
        u += mul(x[4], hsl, out=t)
        np.add(x[2], v, out=block[:, 2])
        v *= 0.5
        v += x[2]
        b01 = block[:, 0:2]
        mul(u[:, None, :], cs, out=b01)
        b01 += rs[:, 0:2]
        b01 += mul(v[:, None, :], dd, out=t2)
        b6 = block[:, 3]
        mul(x[7], dpsi, out=b6)
        b6 += x[6]
        b6 += mul(x[8], dt_s, out=t)
        # process noise: wheel noises into (0, 1, 2), gyro noise into theta_G (model.noise_entries):
        # G[0:2, R] = (c, s)/2 + (-k s, k c),  G[0:2, L] = (c, s)/2 - (-k s, k c),  k = dS / (2B)
        hcs = 0.5 * cs
        kw = self._kw
        mul(dd, 0.5 * inv_b, out=kw)  # (-k s, k c)
        g = self._g
        np.add(hcs, kw, out=g[0, :2])
        np.subtract(hcs, kw, out=g[1, :2])
        g[0, 2] = inv_b
        np.negative(inv_b, out=g[1, 2])
        gv = self._gv
        mul(g[0], vr, out=gv[0])
        mul(g[1], vl, out=gv[1])
        q, t = self._q3
        mul(gv[0][:, None, :], g[0][None, :, :], out=q)
        q += mul(gv[1][:, None, :], g[1][None, :, :], out=t)
        block[:3, :3] += q
        block[3, 3] += vg
        return g

    def _predict_generic(self, p, rs, block, gyro, gyro_heading, sr, sl, ds, bb, dpsi, ca, sa, dt_s, vr, vl, vg):
        """As :meth:`_predict_fast` for any mix of kinds, from F's and G's entries; returns G's
        wheel columns (rows R)."""
        e, (gr, gl, gg) = self._entries_generic(gyro, gyro_heading, sr, sl, ds, bb, dpsi, ca, sa, dt_s)
        for ii, r in enumerate(_ROWS):
            acc = rs[ii]
            np.copyto(acc, p[r])
            for col, coef in e[r]:
                acc += coef * p[col]
        np.copyto(block, rs[:, _ROWS, :])  # (F P F^T)[R, R] = (F P)[R, R] + (F P)[R, :] E[R, :]^T
        for jj, j in enumerate(_ROWS):
            col_j = block[:, jj]
            for col, coef in e[j]:
                col_j += coef * rs[:, col]
        for gk, vk in ((gr, vr), (gl, vl), (gg, vg)):
            if gk is not None:
                block += (gk * vk)[:, None, :] * gk[None, :, :]
        if gg is None:  # the gyro noise enters theta_G only
            block[3, 3] += vg
        return gr, gl

    def _entries_generic(self, gyro, gyro_heading, sr, sl, ds, bb, dpsi, ca, sa, dt_s):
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
                e[6] = [(7, dpsi), (8, dt_s)]
                gr[3] = np.zeros(n)
                gl[3] = np.zeros(n)
                gg = None  # gyro noise only in theta_G: the caller adds it to the (6, 6) entry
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
             t_s: float | None = None, compass_bearing_deg=None, compass_t_s=None) -> tuple[np.ndarray, np.ndarray]:
        """Advance all filters; NaN in ``dpsi_rad``/``compass_rad`` means missing; ``compass_bearing_deg``
        (the readings' bearings) gives the compass offset as IndirectKalmanFilter takes it (else the config's),
        ``compass_t_s`` (their read times) the reading's age in ogc's compass noise (else read at the tick).

        Returns the per-filter outcome codes of update A and update B (see UPDATE_CODES).
        """
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        n = self.n
        cfg = self.config
        self.t_s = self.t_s + dt_s if t_s is None else float(t_s)
        m_l = _as_vector(d_left_m, n)
        m_r = _as_vector(d_right_m, n)
        # one sum is finite only if every term is (the exact check only when it is not)
        if not math.isfinite(float(np.add.reduce(m_l)) + float(np.add.reduce(m_r))) and not (
                np.isfinite(m_l).all() and np.isfinite(m_r).all()):
            raise ValueError("encoder increments must be finite")
        if dpsi_rad is None:
            dpsi_m = None
            gyro = self._no
            all_gyro = any_gyro = False
        else:
            dpsi_m = _as_vector(dpsi_rad, n)
            if math.isfinite(float(np.add.reduce(dpsi_m))):  # every increment present (the usual case)
                gyro = self._yes
                all_gyro = any_gyro = True
            else:
                gyro = np.isfinite(dpsi_m)
                all_gyro = bool(gyro.all())
                any_gyro = all_gyro or bool(gyro.any())
        heading_from_gyro = cfg.mode == "gyro" and any_gyro
        gyro_heading = gyro if heading_from_gyro else self._no

        # ---- nav (nav.py, vectorised) ----
        sr = m_r / (1.0 + self.eps_r)
        sl = m_l / (1.0 + self.eps_l)
        bb = cfg.wheelbase_nominal_m + self.b_m
        ds = sr + sl
        ds *= 0.5
        dth_o = sr - sl
        dth_o /= bb
        if all_gyro:
            dpsi = dpsi_m - self.bias_g_rad_s * dt_s
            dpsi /= 1.0 + self.eps_g
        elif any_gyro:
            dpsi = np.where(gyro, (np.where(gyro, dpsi_m, 0.0) - self.bias_g_rad_s * dt_s) / (1.0 + self.eps_g), 0.0)
        else:
            dpsi = np.zeros(n)
        dth = np.where(gyro_heading, dpsi, dth_o) if heading_from_gyro else dth_o
        odo_rate = dth_o / dt_s
        rate_change = odo_rate - self._odo_rate  # update A's timing term (model.delay_var_a)
        self._odo_rate = odo_rate
        a = 0.5 * dth
        a += self.theta_rad
        cs = self._cs
        np.cos(a, out=cs[0])
        np.sin(a, out=cs[1])
        ca, sa = cs
        dscs = ds * cs
        self._nav[0:2] += dscs  # x, y
        self.theta_rad += dth
        self.theta_gyro_rad += dpsi if all_gyro else np.where(gyro, dpsi, dth_o)

        # ---- prediction: rows R of F P F^T + Q (model.py, vectorised) ----
        pk = self._pk
        full = self._full
        np.take(pk, _SYM81, axis=0, out=full, mode="clip")  # mode="clip": no buffered copy
        p = full.reshape(9, 9, n)
        rs = self._rs
        block = self._block
        vr = np.abs(sr)
        vr *= self._k_e
        vl = np.abs(sl)
        vl *= self._k_e
        vg_step = self._arw_var * dt_s
        vg = vg_step if all_gyro else np.where(gyro, vg_step, 0.0)
        if all_gyro and not heading_from_gyro:
            gr, gl = self._predict_fast(p, rs, block, sr, sl, ds, bb, dpsi, cs, dscs, dt_s, vr, vl, vg)
        else:
            gr, gl = self._predict_generic(p, rs, block, gyro, gyro_heading, sr, sl, ds, bb, dpsi, ca, sa, dt_s,
                                           vr, vl, vg)
        # only the block's upper triangle is stored (P stays exactly symmetric; the two halves of
        # F P F^T differ by rounding only)
        np.take(self._w, _SRC_R, axis=0, out=pk[:_N_R_ENTRIES], mode="clip")
        if dt_s != self._qdt_dt_s:  # parameter random walks
            q = self._q_param * dt_s
            self._qdt = q.tolist() if q.ndim == 1 else list(q)  # five floats, or five (N,) rows
            self._qdt_dt_s = dt_s
        for k, q in zip(_PARAM_DIAG, self._qdt):  # parameter random walks (5 rows: cheaper than fancy +=)
            pk[k] += q

        self.last_nis_a = self.last_innovation_a = self.last_s_a = self._nan
        self.last_nis_b = self.last_innovation_b = self._nan
        code_a = np.full(n, _APPLIED if cfg.update_a_on and all_gyro else _OFF, dtype=np.int8)
        code_b = np.full(n, _OFF, dtype=np.int8)
        downdates: list[np.ndarray] = []
        c1 = None
        v_rejected = None
        # ---- update A ----
        if cfg.update_a_on:
            if not all_gyro:
                code_a[:] = np.where(gyro, _APPLIED, _SKIPPED)
            # model.h_update_a_entries: H1 in columns (3, 4, 5, 7, 8) at the odometry's increments
            # (sR/B, -sL/B, dth_O/B, -dth_O, -dt): no noise of z1 in H1
            h = self._h
            np.divide(sr, bb, out=h[0])
            np.divide(sl, bb, out=h[1])
            np.negative(h[1], out=h[1])
            np.divide(dth_o, bb, out=h[2])
            np.negative(dth_o, out=h[3])
            h[4] = -dt_s
            if not (vr.all() or vl.all()):  # some wheel increment is zero: any standstill?
                still = (sr == 0.0) & (sl == 0.0)  # standstill: H1 = [0, ..., 0, -dt]
                if still.any():
                    h[:4, still] = 0.0
            rows = self._param_rows
            np.take(pk, _PARAM_ROWS_SYM, axis=0, out=rows, mode="clip")  # P' rows 3, 4, 5, 7, 8
            u = np.einsum("cjn,cn->jn", rows.reshape(5, 9, n), h)  # P' h^T, storage order
            s = np.einsum("cn,cn->n", u[4:], h)
            s += (vr + vl) / (bb * bb)  # R1 (model.r_update_a)
            s += vg_step
            v_delay = rate_change * self._lag_std
            v_delay *= v_delay
            s += v_delay
            # u = P H^T + C: rows (0, 1, 2, 6) of the state/measurement noise correlation (model.py)
            wr = vr / bb
            wl = vl / bb
            u[:3] += gr[:3] * wr - gl[:3] * wl
            u[3] -= vg  # theta_G
            y = dth_o - dpsi
            nis = y * y / s
            if all_gyro:
                accept = nis <= cfg.gate_a_chi2
                self.last_nis_a, self.last_innovation_a, self.last_s_a = nis, y, s
            else:
                self.last_nis_a = np.where(gyro, nis, math.nan)
                self.last_innovation_a = np.where(gyro, y, math.nan)
                self.last_s_a = np.where(gyro, s, math.nan)
                y = np.where(gyro, y, 0.0)
                accept = gyro & (nis <= cfg.gate_a_chi2)
            if all_gyro and accept.all():
                c1, dx = self._gain(u, s, y, None)
            else:
                rejected = gyro & ~accept
                code_a[rejected] = _REJECTED
                c1, dx = self._gain(u, s, y, accept)
                if rejected.any():  # follow the gyro over a rejected interval (see IndirectKalmanFilter)
                    self.theta_rad -= np.where(rejected, y, 0.0)
                    v_rejected = np.where(rejected, vg_step + v_delay, 0.0)
            self._feedback(dx)
            downdates.append(c1)
        # ---- update B ----
        reset = None
        if cfg.update_b_on:
            u2 = self._w.take(_SRC_ROW2, axis=0)  # row 2 of P'
            if c1 is not None:
                u2 -= c1 * c1[2]  # row 2 of the once-updated P
            if v_rejected is not None:
                u2[2] += v_rejected
            rate = (dpsi if all_gyro else np.where(gyro, dpsi, dth_o)) / dt_s  # the heading's rate this step
            age_s = 0.0 if compass_t_s is None else np.nan_to_num(self.t_s - _as_vector(compass_t_s, n))
            c2, reset = self._compass(compass_rad, u2, dt_s, code_b, compass_bearing_deg, rate, age_s)
            if c2 is not None:
                downdates.append(c2)
        if downdates:
            self._downdate(downdates)
        if v_rejected is not None:
            pk[_K22] += v_rejected
        if reset is not None:
            idx = np.flatnonzero(reset)
            pk[np.ix_(_ROW2, idx)] = 0.0
            cv = self._compass_var
            pk[_K22, idx] = cv if isinstance(cv, float) else cv[idx]
        return code_a, code_b

    # -- the bridge's entry point: the step plus what was not observed (unobserved.py) ------------
    def step_accounted(self, t_s: float, dt_s: float, d_left_m, d_right_m, dpsi_rad=None, compass_rad=None, *,
                       gap_s: float = 0.0, compass_bearing_deg=None, compass_t_s=None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` plus the covariance of what was not observed, as
        :meth:`IndirectKalmanFilter.step_accounted` adds it for each filter (:mod:`.unobserved`)::

            gap of T s before this increment      var(x), var(y) += (v T)^2, var(theta) += (omega T)^2
                                                  (v, omega: each filter's last increment's rates)
            update A rejected with innovation y   var(x), var(y) += (lever y)^2,
                                                  var(theta) += (|y| - sqrt(gate_A S_A))^2  (the run's owed)
            update A skipped during a run         var(theta) += (sum y)^2 - what the run already added
            update A applied                      the run ends

        ``gap_s`` is the bridge's (one for all filters: they share the increments); ``compass_bearing_deg``
        and ``compass_t_s`` as for :meth:`step`.
        """
        if not (gap_s >= 0.0 and math.isfinite(gap_s)):
            raise ValueError(f"gap_s must be a finite number >= 0, got {gap_s!r}")
        if gap_s > 0.0:
            d = np.abs(self._last_speed_m_s) * gap_s
            a = np.abs(self._last_yaw_rate_rad_s) * gap_s
            self._inflate_diag(d * d, a * a)
        code_a, code_b = self.step(dt_s, d_left_m, d_right_m, dpsi_rad, compass_rad, t_s=t_s,
                                   compass_bearing_deg=compass_bearing_deg, compass_t_s=compass_t_s)
        if self.config.update_a_on:
            rejected = code_a == _REJECTED
            if rejected.any():
                y = np.where(rejected, self.last_innovation_a, 0.0)
                explained = np.sqrt(self.config.gate_a_chi2 * np.where(rejected, self.last_s_a, 0.0))
                excess = np.maximum(0.0, np.abs(y) - explained)
                owed = np.where(rejected, excess * excess, 0.0)
                self._run_n += rejected
                self._run_sum_rad += y
                self._run_covered_rad2 += owed
                r_y = self._lever_m * y
                self._inflate_diag(r_y * r_y, owed)
            applied = code_a == _APPLIED
            if applied.any():
                self._run_n[applied] = 0
                self._run_sum_rad[applied] = 0.0
                self._run_covered_rad2[applied] = 0.0
            lost = (code_a == _SKIPPED) & (self._run_n > 0)
            if lost.any():  # the gyro is unavailable: a run of rejections before it was the fault's
                need = self._run_sum_rad * self._run_sum_rad
                add = np.where(lost, np.maximum(0.0, need - self._run_covered_rad2), 0.0)
                self._run_covered_rad2 = np.where(lost, np.maximum(self._run_covered_rad2, need),
                                                  self._run_covered_rad2)
                self._inflate_diag(0.0, add)
        m_l = _as_vector(d_left_m, self.n)
        m_r = _as_vector(d_right_m, self.n)
        self._last_speed_m_s = 0.5 * (m_l + m_r) / dt_s
        self._last_yaw_rate_rad_s = (m_r - m_l) / (self.config.wheelbase_nominal_m * dt_s)
        return code_a, code_b

    def _inflate_diag(self, pos_var_m2, heading_var_rad2) -> None:
        """Add ``diag(pos, pos, heading)`` (scalars or (N,)) to each filter's pose covariance."""
        pk = self._pk
        pk[_K00] += pos_var_m2
        pk[_K11] += pos_var_m2
        pk[_K22] += heading_var_rad2

    def inflate_pose(self, block) -> None:
        """Add a symmetric positive semi-definite pose block (x, y, theta): a (3, 3) for all filters
        or a (3, 3, N) one per filter (:meth:`IndirectKalmanFilter.inflate_pose`)."""
        q = np.asarray(block, dtype=float)
        if q.shape == (3, 3):
            q = np.repeat(q[:, :, None], self.n, axis=2)
        if q.shape != (3, 3, self.n) or not np.all(np.isfinite(q)) or not np.array_equal(q, q.transpose(1, 0, 2)):
            raise ValueError(f"need a finite symmetric (3, 3) or (3, 3, {self.n}) block, got shape {q.shape}")
        for k in range(self.n):
            ev = np.linalg.eigvalsh(q[:, :, k])
            if ev.min() < -1e-15 * max(1.0, float(np.abs(q[:, :, k]).max())):
                raise ValueError(f"the pose block of filter {k} is not positive semi-definite")
        for i in range(3):
            for j in range(i, 3):
                self._pk[_PIDX[i, j]] += q[i, j]

    def set_gyro_bias_prior(self, bias_rad_s: float, variance_rad2_s2: float) -> None:
        """Restart every filter's gyro-bias estimate from an independent measurement (the null at
        standstill): row and column 8 of P cleared, its variance set (as the single filter does)."""
        if not (math.isfinite(bias_rad_s) and variance_rad2_s2 > 0.0):
            raise ValueError(f"need a finite bias and a variance > 0, got {bias_rad_s!r}, {variance_rad2_s2!r}")
        self._pk[_ROW8] = 0.0
        self._pk[_K88] = variance_rad2_s2
        self.bias_g_rad_s[:] = float(bias_rad_s)

    def _ogc_compass_var(self, comp: np.ndarray, bearing_deg, rate: np.ndarray, age_s) -> np.ndarray:
        """model.ogc_compass_var for every filter: the deviation it does not estimate at each one's heading,
        plus the rotation since the reading (``age_s`` = t - t_read, 0 when the read time is not given)."""
        cfg = self.config
        if bearing_deg is None:
            psi0 = np.full(self.n, math.radians(cfg.compass_offset_deg))
        else:
            bearing = _as_vector(bearing_deg, self.n)
            psi0 = np.where(np.isfinite(bearing), wrap_pi(comp + np.radians(bearing)), math.radians(cfg.compass_offset_deg))
        captured = cfg.compass_offset_captured
        psi = psi0 - (self.theta_rad - self._theta_ref) if captured else psi0 - self.theta_rad
        m2 = self._deviation_m2
        var = self._residual_var + m2[0]
        for k, (f, m) in enumerate(zip((np.sin, np.cos, np.sin, np.cos), m2[1:5])):
            arg = psi if k < 2 else 2.0 * psi
            d = f(arg) - (f(psi0 if k < 2 else 2.0 * psi0) if captured else 0.0)
            var = var + m * d * d
        period = self._update_period_s
        mean_age = age_s + 0.5 * period  # the reading's age: t - t_read plus uniform in [0, T_update] in the module
        return var + rate * rate * (mean_age * mean_age + period * period / 12.0)

    def _compass(self, compass_rad, u: np.ndarray, dt_s: float, code_b: np.ndarray, bearing_deg=None,
                 rate: np.ndarray | None = None, age_s=0.0) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Update B from ``u = P e2``: feeds back, runs the gate state machine, returns the
        downdate vector (None: nothing fused) and the mask of heading resets (None: none)."""
        n = self.n
        cfg = self.config
        if compass_rad is None:
            code_b[:] = _SKIPPED
            comp = np.full(n, math.nan)
            have = np.zeros(n, dtype=bool)
        else:
            comp = _as_vector(compass_rad, n)
            have = np.isfinite(comp)
        all_have = bool(have.all())
        rate = np.zeros(n) if rate is None else rate
        var_raw = self._ogc_compass_var(np.where(have, comp, 0.0), bearing_deg, rate, age_s)
        # the time at the present heading over all visits (model.HeadingDwell), for the filters with a reading
        t = self.t_s
        if self._dwell_on:
            k = np.floor_divide(np.mod(self.theta_rad, 2.0 * math.pi), self._dwell_fine_rad).astype(np.intp)
            k %= self._dwell_nbins
            cols = np.flatnonzero(have & self._dwell_live)
            self._dwell[k[cols], cols] += dt_s
            half = model.HeadingDwell.WINDOW // 2
            window = (k[None, :] + np.arange(-half, half + 1)[:, None]) % self._dwell_nbins[None, :]
            dwell = np.where(have & self._dwell_live, self._dwell[window, np.arange(n)[None, :]].sum(axis=0), 0.0)
        else:
            dwell = np.zeros(n)
        tau = np.maximum(self._compass_tau_s, np.minimum(dwell, self._dwell_max_s))
        r = var_raw * np.maximum(1.0, 2.0 * tau / dt_s)
        if all_have:
            code_b[:] = _APPLIED
            y = wrap_pi(self.theta_rad - comp)
        else:
            code_b[:] = np.where(have, _APPLIED, _SKIPPED)
            y = np.where(have, wrap_pi(self.theta_rad - np.where(have, comp, 0.0)), 0.0)
        p22 = u[2]
        s = p22 + r
        nis = y * y / (p22 + var_raw)
        accept = nis <= cfg.gate_b_chi2
        if not all_have:
            accept &= have
            if have.any():
                self.last_nis_b = np.where(have, nis, math.nan)
                self.last_innovation_b = np.where(have, y, math.nan)
        else:
            self.last_nis_b, self.last_innovation_b = nis, y
        state = self.compass_state
        if accept.all():  # the common case: nothing else to do
            c, dx = self._gain(u, s, y, None)
            self._feedback(dx)
            state[:] = 0
            self._reject_since[:] = math.nan
            return c, None
        c, dx = self._gain(u, s, y, accept)
        self._feedback(dx)
        c = c if accept.any() else None
        was_failed = state == 2
        state[accept] = 0
        self._reject_since[accept] = math.nan
        rej = have & ~accept
        code_b[rej] = _REJECTED
        start = rej & (state == 0)
        state[start] = 1
        self._reject_since[start] = t
        fail = rej & (state == 1) & (t - self._reject_since >= cfg.compass_fail_after_s)
        state[fail] = 2
        self._consistent_n[fail] = 0
        self._last_innovation[fail] = y[fail]
        watch = rej & was_failed
        reset = None
        if watch.any():
            limit = math.sqrt(cfg.gate_b_chi2) * math.sqrt(2.0) * np.sqrt(self._compass_var)
            consistent = np.abs(wrap_pi(y - self._last_innovation)) <= limit
            self._consistent_n[watch] = np.where(consistent, self._consistent_n + 1, 0)[watch]
            self._last_innovation[watch] = y[watch]
            reset = watch & (self._consistent_n >= cfg.compass_recover_consistent_n)
            if reset.any():
                self.theta_rad[reset] -= y[reset]
                state[reset] = 0
                self._reject_since[reset] = math.nan
                self._consistent_n[reset] = 0
                code_b[reset] = _RESET
            else:
                reset = None
        return c, reset
