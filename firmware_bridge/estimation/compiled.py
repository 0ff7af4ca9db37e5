"""Compiled kernels (numba) for the covariance arithmetic of one IKF step.

A 9-state step is a few thousand flops; through numpy it is some thirty small
array calls of a microsecond or more each, so the call overhead, not the
arithmetic, is the cost. These kernels do the same algebra as the numpy
expressions in :mod:`.fast` (``M D M^T`` and the one-outer-product Joseph
update) in one call each. The sums run in another order than numpy's BLAS
calls, so results agree to rounding (tests: 1e-12 against the numpy path and
the dense reference), not bit for bit.

``AVAILABLE`` is False when numba cannot be imported (a platform without
wheels): :mod:`.fast` then keeps its numpy path. ``FIRMWARE_BRIDGE_NO_JIT=1``
forces the numpy path (to compare, or to debug). Loading the kernels costs a
process about half a second at the first call, so :func:`warm` is called when
a filter is built, before any tick runs.

Compiled code is cached per user, never inside the installed package: numba's
default (``__pycache__`` beside this file) leaves files pip did not install
and will not remove, and such a leftover ``firmware_bridge/`` folder in
site-packages shadows a later editable install. The folder is
``NUMBA_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/firmware-bridge/numba``
(``~/.cache/firmware-bridge/numba``); when it cannot be written, nothing is
cached (each process compiles, a few seconds).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["AVAILABLE", "CACHE_DIR", "predict_kernel", "scalar_update_kernel", "update_a_vector_kernel", "warm",
           "cache_dir", "second_order_carry_kernel", "second_order_cov_kernel"]

AVAILABLE = False
predict_kernel = None
scalar_update_kernel = None
update_a_vector_kernel = None
second_order_carry_kernel = None
second_order_cov_kernel = None
_warm = False
#: where the compiled kernels are cached (None: not cached); set when numba is imported
CACHE_DIR: str | None = None


def cache_dir(numba_cache_dir: str | None = None) -> str | None:
    """The per-user folder for the compiled kernels (made if need be), or None if it cannot be written.

    ``numba_cache_dir`` is numba's own setting (``NUMBA_CACHE_DIR``), which wins when set."""
    if numba_cache_dir:
        base = Path(numba_cache_dir)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        root = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
        base = root / "firmware-bridge" / "numba"
    try:
        base.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=base):  # numba's own test of a usable cache folder
            pass
    except OSError:
        return None
    return str(base)


def warm() -> None:
    """Load (or compile) the kernels now: the first call costs about half a second, which
    must not fall on the first tick. Filters call it when they are built; idempotent."""
    global _warm
    if AVAILABLE and not _warm:
        p = np.eye(9)
        predict_kernel(p, np.zeros((9, 17)))
        scalar_update_kernel(p, np.ones(9), 2.0, 0.0)
        update_a_vector_kernel(p, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        m2 = np.zeros((2, 9, 9))
        f = np.zeros((9, 17))[:, :9]  # the type the filter passes: Propagator.transition's read-only view
        f.flags.writeable = False
        second_order_carry_kernel(m2, f, p, p)
        second_order_cov_kernel(m2, p)
        _warm = True

if os.environ.get("FIRMWARE_BRIDGE_NO_JIT", "") not in ("1", "true", "yes"):
    try:
        import numba
    except ImportError:  # no wheel for this platform: the numpy path serves
        numba = None
    if numba is not None:
        # nogil=False on purpose: a kernel lasts a microsecond, and releasing the GIL for it hands the
        # interpreter to another runnable thread (the clock-events thread) for up to the switch
        # interval: with nogil=True the daemon's 50 Hz tick lateness p99 rose from 0.27 to 1.9 ms
        CACHE_DIR = cache_dir(numba.config.CACHE_DIR or None)
        _njit = numba.njit(cache=CACHE_DIR is not None, nogil=False, fastmath=False, error_model="numpy")

        def _jit(func: Any) -> Any:
            """``_njit(func)`` with numba's cache folder set to ours while numba picks the cache's place
            (at decoration): numba's setting for everything else in the process is left as it was."""
            saved = numba.config.CACHE_DIR
            numba.config.CACHE_DIR = CACHE_DIR or saved
            try:
                return _njit(func)
            finally:
                numba.config.CACHE_DIR = saved

        @_jit
        def _sparse_f_times(m: np.ndarray, p: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
            """``F P`` for ``F`` the first ``n`` columns of ``m`` (mostly zeros: the zero entries are skipped)."""
            ns = p.shape[0]
            a = np.empty((ns, p.shape[1]))
            for i in range(ns):
                for j in range(p.shape[1]):
                    acc = 0.0
                    for k in range(ns):
                        fik = m[i, k]
                        if fik != 0.0:
                            acc += fik * p[k, j]
                    a[i, j] = acc
            return a

        @_jit
        def _predict(p: np.ndarray, m: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
            """``F P F^T + N N^T`` with ``M = [F | N]`` (9 x n), exactly symmetric."""
            ns = p.shape[0]
            nc = m.shape[1]
            a = _sparse_f_times(m, p)  # A = F P
            out = np.empty((ns, ns))
            for i in range(ns):  # A F^T + N N^T, upper triangle, mirrored
                for j in range(i, ns):
                    acc = 0.0
                    for k in range(ns):
                        fjk = m[j, k]
                        if fjk != 0.0:
                            acc += a[i, k] * fjk
                    acc2 = 0.0
                    for k in range(ns):  # the lower half, for the same symmetrisation as numpy's path
                        fik = m[i, k]
                        if fik != 0.0:
                            acc2 += a[j, k] * fik
                    q = 0.0
                    for k in range(ns, nc):
                        q += m[i, k] * m[j, k]
                    v = 0.5 * ((acc + q) + (acc2 + q))
                    out[i, j] = v
                    out[j, i] = v
            return out

        @_jit
        def _scalar_update(p: np.ndarray, u: np.ndarray, s: float, innovation: float
                           ) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
            """``P - (t + t^T)``, ``t = K (u - s K / 2)^T``, ``K = u / s``; and ``K * innovation``."""
            n = p.shape[0]
            k = np.empty(n)
            w = np.empty(n)
            dx = np.empty(n)
            half_s = 0.5 * s
            for i in range(n):
                k[i] = u[i] / s
                w[i] = u[i] - half_s * k[i]
                dx[i] = k[i] * innovation
            out = np.empty((n, n))
            for i in range(n):
                for j in range(i, n):
                    v = p[i, j] - (k[i] * w[j] + k[j] * w[i])
                    out[i, j] = v
                    out[j, i] = v
            return out, dx

        @_jit
        def _update_a_vector(p: np.ndarray, h3: float, h4: float, h5: float, h7: float, h8: float,
                             c0: float, c1: float, c2: float, c6: float
                             ) -> tuple[np.ndarray, float]:  # pragma: no cover - compiled
            """Update A's ``u = P h^T + C`` and ``h P h^T`` for ``h`` in columns (3, 4, 5, 7, 8) and
            ``C`` in rows (0, 1, 2, 6) (ikf.py)."""
            n = p.shape[0]
            u = np.empty(n)
            for i in range(n):
                u[i] = p[i, 3] * h3 + p[i, 4] * h4 + p[i, 5] * h5 + p[i, 7] * h7 + p[i, 8] * h8
            hph = u[3] * h3 + u[4] * h4 + u[5] * h5 + u[7] * h7 + u[8] * h8
            u[0] += c0
            u[1] += c1
            u[2] += c2
            u[6] += c6
            return u, hph

        @_jit
        def _second_order_carry(m: np.ndarray, f: np.ndarray, p_prev: np.ndarray, p_pred: np.ndarray
                                ) -> tuple[np.ndarray, bool]:  # pragma: no cover - compiled
            """``G^T M_c G`` for c = 0, 1, ``G^T = P_pred^-1 F P_prev`` by Cholesky on ``P_pred`` scaled to unit
            diagonal (second_order.py); ``ok`` False (and M as it was) when that is not positive definite or
            anything is not finite: the caller's numpy path decides then."""
            n = p_pred.shape[0]
            scale = np.empty(n)
            for i in range(n):
                v = p_pred[i, i]
                if not (v > 0.0 and v < np.inf):
                    return m, False
                scale[i] = np.sqrt(v)
            low = np.zeros((n, n))  # Cholesky factor of the correlation matrix
            for j in range(n):
                acc = p_pred[j, j] / (scale[j] * scale[j])
                for k in range(j):
                    acc -= low[j, k] * low[j, k]
                if not acc > 0.0:
                    return m, False
                d = np.sqrt(acc)
                low[j, j] = d
                for i in range(j + 1, n):
                    acc = p_pred[i, j] / (scale[i] * scale[j])
                    for k in range(j):
                        acc -= low[i, k] * low[j, k]
                    low[i, j] = acc / d
            fp = _sparse_f_times(f, p_prev)
            gt = np.empty((n, n))
            col = np.empty(n)
            for c in range(n):  # column c of (F P_prev) / scale, then the two triangular solves, then / scale
                for i in range(n):
                    col[i] = fp[i, c] / scale[i]
                for i in range(n):
                    acc = col[i]
                    for k in range(i):
                        acc -= low[i, k] * col[k]
                    col[i] = acc / low[i, i]
                for i in range(n - 1, -1, -1):
                    acc = col[i]
                    for k in range(i + 1, n):
                        acc -= low[k, i] * col[k]
                    col[i] = acc / low[i, i]
                for i in range(n):
                    gt[i, c] = col[i] / scale[i]
            out = np.empty_like(m)
            tmp = np.empty((n, n))
            for c in range(m.shape[0]):
                for i in range(n):  # tmp = G^T M_c
                    for j in range(n):
                        acc = 0.0
                        for k in range(n):
                            acc += gt[i, k] * m[c, k, j]
                        tmp[i, j] = acc
                for i in range(n):  # out = tmp G, symmetric
                    for j in range(i, n):
                        acc = 0.0
                        for k in range(n):
                            acc += tmp[i, k] * gt[j, k]
                        if not (acc - acc == 0.0):  # NaN or inf
                            return m, False
                        out[c, i, j] = acc
                        out[c, j, i] = acc
            return out, True

        @_jit
        def _second_order_cov(m: np.ndarray, p: np.ndarray) -> tuple[float, float, float]:  # pragma: no cover
            """``tr(M_i P M_l P) / 2`` for (i, l) = (0, 0), (0, 1), (1, 1) (second_order.py)."""
            n = p.shape[0]
            a = np.empty((2, n, n))
            for c in range(2):
                for i in range(n):
                    for j in range(n):
                        acc = 0.0
                        for k in range(n):
                            acc += m[c, i, k] * p[k, j]
                        a[c, i, j] = acc
            xx = xy = yy = 0.0
            for i in range(n):
                for j in range(n):
                    xx += a[0, i, j] * a[0, j, i]
                    xy += a[0, i, j] * a[1, j, i]
                    yy += a[1, i, j] * a[1, j, i]
            return 0.5 * xx, 0.5 * xy, 0.5 * yy

        predict_kernel = _predict
        second_order_carry_kernel = _second_order_carry
        second_order_cov_kernel = _second_order_cov
        update_a_vector_kernel = _update_a_vector
        scalar_update_kernel = _scalar_update
        AVAILABLE = True
