"""Filter consistency checks: NEES, NIS and chi-square bounds of their Monte Carlo averages.

For N runs, N times the average NEES of a d-dimensional error is chi-square with
N*d degrees of freedom if the filter is consistent (Bar-Shalom, Li, Kirubarajan,
"Estimation with Applications to Tracking and Navigation", Sec. 5.4). The
two-sided 95 % band of the average is therefore::

    [ chi2_quantile(0.025, N*d) / N ,  chi2_quantile(0.975, N*d) / N ]
    N = 50, d = 3: [2.360, 3.716]      N = 100, d = 3: [2.539, 3.499]
    N = 50, d = 1: [0.647, 1.428]

No scipy at run time: quantiles by bisection on the regularised lower incomplete
gamma function (series / continued fraction, Numerical Recipes 6.2), or the
Wilson-Hilferty cube-root normal approximation.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

__all__ = ["nees", "nis", "chi2_cdf", "chi2_quantile", "chi2_quantile_wilson_hilferty", "average_bounds"]


def nees(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``e^T P^-1 e`` for errors ``(..., d)`` and covariances ``(..., d, d)``."""
    e = np.asarray(error, dtype=float)
    p = np.asarray(cov, dtype=float)
    if p.shape[-2:] != (e.shape[-1], e.shape[-1]):
        raise ValueError(f"covariance shape {p.shape} does not match error shape {e.shape}")
    sol = np.linalg.solve(p, e[..., None])[..., 0]
    return np.einsum("...i,...i->...", e, sol)


def nis(innovation: np.ndarray | float, s: np.ndarray | float) -> np.ndarray:
    """Scalar normalised innovation squared ``y^2 / S``."""
    y = np.asarray(innovation, dtype=float)
    return y * y / np.asarray(s, dtype=float)


def _gamma_p(a: float, x: float) -> float:
    """Regularised lower incomplete gamma P(a, x)."""
    if x <= 0.0:
        return 0.0
    log_front = a * math.log(x) - x - math.lgamma(a)
    if x < a + 1.0:  # series
        term = total = 1.0 / a
        ap = a
        for _ in range(10_000):
            ap += 1.0
            term *= x / ap
            total += term
            if abs(term) < abs(total) * 1e-16:
                break
        return total * math.exp(log_front)
    # continued fraction for Q(a, x) (modified Lentz)
    tiny = 1e-300
    b = x + 1.0 - a
    c = 1.0 / tiny
    d = 1.0 / b
    h = d
    for i in range(1, 10_000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = tiny if abs(d) < tiny else d
        c = b + an / c
        c = tiny if abs(c) < tiny else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-16:
            break
    return 1.0 - math.exp(log_front) * h


def chi2_cdf(x: float, dof: int) -> float:
    if dof < 1:
        raise ValueError(f"dof must be >= 1, got {dof}")
    return _gamma_p(0.5 * dof, 0.5 * x)


def chi2_quantile_wilson_hilferty(p: float, dof: int) -> float:
    """Cube-root normal approximation (relative error < 1e-3 for dof >= 10)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    z = NormalDist().inv_cdf(p)
    k = float(dof)
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


def chi2_quantile(p: float, dof: int) -> float:
    """Exact quantile (bisection on chi2_cdf to 1e-12 relative)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    lo, hi = 0.0, max(1.0, 2.0 * chi2_quantile_wilson_hilferty(p, dof))
    while chi2_cdf(hi, dof) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, dof) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


def average_bounds(dof: int, n_runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the average over ``n_runs`` of a chi-square(dof) statistic."""
    if n_runs < 1:
        raise ValueError(f"n_runs must be >= 1, got {n_runs}")
    alpha = 1.0 - confidence
    k = dof * n_runs
    return chi2_quantile(alpha / 2, k) / n_runs, chi2_quantile(1 - alpha / 2, k) / n_runs
