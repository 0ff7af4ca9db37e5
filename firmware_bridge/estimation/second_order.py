"""The heading error's second order in the position, for the pose covariance the modes without a compass report.

The main system's position is the odometry's increments along its heading. About the estimate, with the
error convention of the model note (estimate minus truth, ``d`` the heading error), one step's position
error is::

    dS (cos theta^ - cos(theta^ - d)) = -dS sin(theta^) d + dS cos(theta^) d^2 / 2 + O(d^3)
    dS (sin theta^ - sin(theta^ - d)) =  dS cos(theta^) d + dS sin(theta^) d^2 / 2 + O(d^3)

The filter's F keeps the first terms (``F[0, 2] = -dS sin``, ``F[1, 2] = dS cos``). The second ones are
coherent: while ``d`` persists they add up leg after leg (for a constant ``d``, to ``d^2 / 2`` times the
distance made good), and in a mode whose heading nothing absolute corrects (odometry, gyro, og) ``d``
grows to degrees on a route that turns far one way (the gyro scale's residual times the net heading change).
No per-step noise term models that, so the linear filter's pose covariance is overconfident there
(``docs/compass-deviation.md``, "og at the end of the random route": og's end NEES 4.12 over 200 seeds
of the random route, 3.46 with this term; 3.36 with the truth's second order taken out of each run's error).

What is carried, for i = x, y, is a symmetric matrix ``M_i`` over the error state such that the summed
second-order position error is ``x^T M_i x / 2`` of the *current* error state ``x``: each prediction adds
the step's ``dS cos`` (x) and ``dS sin`` (y) at the heading entry, then carries ``M_i`` to the predicted
state by the regression of the previous error on the predicted one (``A = P_prev F^T P_pred^-1``,
``M <- A^T M A``). An optimal update leaves it as it is (the regression of the prior error on the posterior
one is the identity: the innovation is independent of the posterior error). For ``x ~ N(0, P)`` the term's
covariance is ``tr(M_i P M_l P) / 2`` and it is uncorrelated with ``x`` (odd moments vanish): it is added to
the reported position block only, the filter's own P is unchanged, so every gain and estimate stays the
linear filter's. Its mean, ``tr(M_i P) / 2``, is not taken off the position (measured on the prototype: 3.40
instead of 3.45).

Left out: the part of past heading errors the current state no longer explains (the gyro's white noise
since then), and the covariance the rejected-A and gap inflations add outside the prediction (taken as
leaving the regression as it is). The modes with a compass bound the heading error to a fraction of a
degree, where the term is below a millimetre; they do not carry it.
"""

from __future__ import annotations

import numpy as np

from . import compiled

__all__ = ["HeadingSecondOrder"]

_HEADING = 2  # the heading error's index in the error state (state.py)


class HeadingSecondOrder:
    """``M_x``, ``M_y`` of the summed second-order position error over the current error state (module doc)."""

    __slots__ = ("_m",)

    def __init__(self, n_states: int) -> None:
        self._m = np.zeros((2, n_states, n_states))

    def predict(self, p_prev: np.ndarray, f: np.ndarray, p_pred: np.ndarray) -> None:
        """Add the step with transition ``f`` (from ``p_prev`` to ``p_pred = f p_prev f^T + Q``) and carry ``M``.

        A ``p_pred`` that cannot be solved against (singular, not finite) forgets what was carried: the
        reported covariance then restarts from the linear filter's, it does not turn into NaN.
        """
        m = self._m
        m[0, _HEADING, _HEADING] += f[1, _HEADING]  # dS cos(theta^)
        m[1, _HEADING, _HEADING] -= f[0, _HEADING]  # dS sin(theta^)
        if compiled.AVAILABLE:  # the same algebra in one call (Cholesky); its refusals go the numpy way below
            carried, ok = compiled.second_order_carry_kernel(m, f, p_prev, p_pred)
            if ok:
                self._m = carried
                return
        self._carry_numpy(p_prev, f, p_pred)

    def _carry_numpy(self, p_prev: np.ndarray, f: np.ndarray, p_pred: np.ndarray) -> None:
        """:meth:`predict`'s carry as numpy expressions (the path without numba, and its refusals)."""
        m = self._m
        # A^T = P_pred^-1 F P_prev, solved on P_pred scaled to unit diagonal: the states' variances span
        # ten decades (a position in m^2 beside a scale error's 1e-10), their correlations do not
        scale = np.sqrt(np.diag(p_pred))
        if not (np.isfinite(scale).all() and np.isfinite(p_prev).all()):
            m[:] = 0.0
            return
        scale[scale == 0.0] = 1.0  # a state known exactly: its row of the correlation is zero (lstsq below)
        corr = p_pred / np.outer(scale, scale)
        rhs = (f @ p_prev) / scale[:, None]
        try:
            z = np.linalg.solve(corr, rhs)
        except np.linalg.LinAlgError:
            z = np.linalg.lstsq(corr, rhs, rcond=None)[0]  # singular: the regression on what is random
        gt = z / scale[:, None]
        carried = gt @ m @ gt.T  # both matrices at once: (2, n, n)
        if np.isfinite(carried).all():
            self._m = carried
        else:
            m[:] = 0.0

    def pose_covariance(self, p: np.ndarray) -> tuple[float, float, float]:
        """``(xx, xy, yy)`` of the term's covariance, ``tr(M_i P M_l P) / 2``, under the error covariance ``p``."""
        if compiled.AVAILABLE:
            return compiled.second_order_cov_kernel(self._m, p)
        return self._pose_covariance_numpy(p)

    def _pose_covariance_numpy(self, p: np.ndarray) -> tuple[float, float, float]:
        """:meth:`pose_covariance` as numpy expressions (the path without numba)."""
        a = self._m[0] @ p
        b = self._m[1] @ p
        # tr(A B) = sum(A * B^T)
        return (0.5 * float(np.sum(a * a.T)), 0.5 * float(np.sum(a * b.T)), 0.5 * float(np.sum(b * b.T)))
