"""The structure-exploiting covariance arithmetic of one IKF step.

Prediction. ``F = I + E`` where E has a dozen entries in rows 0, 1, 2, 6, and
``Q = G V G^T + diag(q)``. Both are folded into one product with a 9x17 matrix
``M = [F | G*sqrt(V) | sqrt(q*dt)]`` and a block-diagonal 17x17 ``D``::

        M = [ F (9x9) | wheel R, wheel L, gyro (9x3) | param noise (9x5) ]
        D = [ P 0 ]
            [ 0 I ]                P' = M D M^T = F P F^T + G V G^T + diag(q) dt

With a :class:`~.blocks.StateLayout` whose blocks add states (mode ``ogcd``), ``F``
grows by the blocks' identity rows and coupling entries and ``M`` by their
random-walk columns; the same two products (compiled or numpy) serve any size.

``M`` lives in a work array: only the non-identity entries of F and the noise
columns are written each step, through precomputed index arrays, so the step
costs two small matrix products instead of building F and Q densely.

Scalar update with a sparse row ``h`` (``h`` touches columns 3..8 for update A,
only column 2 for update B)::

        u = P h^T          s = h u + R          K = u / s
        P' = (I - K h) P (I - K h)^T + R K K^T            (Joseph form)
           = P - K u^T - u K^T + s K K^T                  (expanded: h P h^T + R = s)
           = P - (t + t^T),   t = K (u - s K / 2)^T        (one outer product)

``t + t^T`` is exactly symmetric, so P stays exactly symmetric. When the
measurement noise is correlated with the state (update A, ``C = cov(x, v)``,
``h C = 0``) the caller passes ``u = P h^T + C``: the same expression is then the
correlated-noise Joseph form ``(I-Kh)P(I-Kh)^T + K R K^T - (I-Kh) C K^T - K C^T (I-Kh)^T``
at the optimal gain ``K = u/s`` (the reference implementation in the tests
evaluates that form densely).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from . import compiled
from .model import F_PATTERN, G_PATTERN, PARAM_ROWS
from .state import N_STATES

if TYPE_CHECKING:
    from .blocks import StateLayout

__all__ = ["Propagator", "scalar_update", "scalar_update_consider", "scalar_update_numpy"]

_N_NOISE = 3


class Propagator:
    """Work arrays for ``P' = F P F^T + Q`` with F and Q given by their sparse entries.

    Per kind, one work array ``M`` holds the identity block and zeros; each step
    overwrites F's entries, the scaled noise columns and the parameter noise
    ``sqrt(q * dt)`` (recomputed only when ``dt`` changes) through one precomputed
    array of flat indices into ``M``.
    """

    __slots__ = ("_templates", "_flat", "_gcol", "_d", "_rates", "_dt_s", "_param_std", "_n", "compiled")

    def __init__(self, param_rw_var_per_s: tuple[float, ...], *, use_compiled: bool | None = None,
                 layout: StateLayout | None = None) -> None:
        #: the product in one compiled call (:mod:`.compiled`), else the numpy products
        available = compiled.AVAILABLE
        self.compiled = available if use_compiled is None else bool(use_compiled and available)
        if available:
            compiled.warm()  # scalar_update is compiled too, whatever this propagator uses
        if len(param_rw_var_per_s) != len(PARAM_ROWS):
            raise ValueError(f"need {len(PARAM_ROWS)} parameter random-walk rates")
        # a layout with blocks (blocks.py) adds its states after the nine: identity rows, their random
        # walks after the parameters', and its coupling entries after F's; without one, the nine states
        n_states = N_STATES if layout is None else layout.n_states
        rw_rows = PARAM_ROWS if layout is None else layout.random_walk_rows()
        coupling = () if layout is None else layout.coupling_pattern()
        rates = tuple(param_rw_var_per_s) + (() if layout is None else layout.block_rw_var_per_s())
        self._n = n_states
        self._rates = tuple(float(r) for r in rates)
        n_cols = n_states + _N_NOISE + len(rw_rows)
        self._templates: dict[int, np.ndarray] = {}
        self._flat: dict[int, np.ndarray] = {}
        self._gcol = {kind: tuple(c for _, c in pattern) for kind, pattern in G_PATTERN.items()}
        param_rows = list(rw_rows)
        param_cols = [n_states + _N_NOISE + k for k in range(len(rw_rows))]
        for kind, f_pat in F_PATTERN.items():
            template = np.zeros((n_states, n_cols))
            template[:, :n_states] = np.eye(n_states)
            self._templates[kind] = template
            # the order of the values predict() writes: F's entries, G's scaled entries, parameter noise,
            # then the blocks' coupling entries of F
            rows = [r for r, _ in f_pat] + [r for r, _ in G_PATTERN[kind]] + param_rows + [r for r, _ in coupling]
            cols = ([c for _, c in f_pat] + [n_states + c for _, c in G_PATTERN[kind]] + param_cols
                    + [c for _, c in coupling])
            self._flat[kind] = np.ravel_multi_index((np.array(rows), np.array(cols)), template.shape)
        self._d = np.zeros((n_cols, n_cols))
        self._d[n_states:, n_states:] = np.eye(n_cols - n_states)
        self._dt_s = math.nan
        self._param_std: tuple[float, ...] = (0.0,) * len(rw_rows)  # no parameter noise before set_dt

    def predict(self, p: np.ndarray, kind: int, f_values: tuple[float, ...], g_values: tuple[float, ...],
                noise_var: tuple[float, float, float], coupling_values: tuple[float, ...] = ()) -> np.ndarray:
        """Return ``F P F^T + Q`` (a new array, exactly symmetric). Call :meth:`set_dt` first.

        ``coupling_values``: the layout's block coupling entries of F (``StateLayout.coupling_values``).
        """
        m = self._templates[kind]  # the work array: every step writes the same entries, the rest is fixed
        std = (math.sqrt(noise_var[0]), math.sqrt(noise_var[1]), math.sqrt(noise_var[2]))
        m.put(self._flat[kind], f_values + tuple([v * std[c] for c, v in zip(self._gcol[kind], g_values)])
              + self._param_std + coupling_values)
        if self.compiled:
            return compiled.predict_kernel(p, m)
        d = self._d
        d[:self._n, :self._n] = p
        fpf = m.dot(d).dot(m.T)  # ndarray.dot: the least call overhead for 9x17 products
        out = fpf + fpf.T  # a new array: ``fpf += fpf.T`` would copy its overlapping operand first
        out *= 0.5
        return out

    def transition(self, kind: int) -> np.ndarray:
        """F of the newest :meth:`predict` of this kind: a read-only view of the work array, valid until the next."""
        f = self._templates[kind][:, :self._n]
        f.flags.writeable = False
        return f

    def set_dt(self, dt_s: float) -> None:
        """The parameter-noise entries ``sqrt(q * dt)`` of this step length (recomputed when it changes)."""
        if dt_s != self._dt_s:
            self._param_std = tuple([math.sqrt(rate * dt_s) for rate in self._rates])
            self._dt_s = dt_s


def scalar_update(p: np.ndarray, u: np.ndarray, s: float, innovation: float) -> tuple[np.ndarray, np.ndarray]:
    """Joseph-form scalar update from ``u = P h^T (+ C)`` and ``s = h P h^T + R``.

    Returns the updated covariance and the error-state estimate ``K * innovation``
    (compiled when :data:`.compiled.AVAILABLE`: the same element-wise operations in the same
    order as :func:`scalar_update_numpy`, so the same floats).
    """
    if compiled.AVAILABLE:
        return compiled.scalar_update_kernel(p, u, s, innovation)
    return scalar_update_numpy(p, u, s, innovation)


def scalar_update_consider(p: np.ndarray, u: np.ndarray, s: float, innovation: float, consider: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scalar_update` with the gain's rows ``consider`` zero (Schmidt's consider states, blocks.py).

    With ``k_c = 0`` the Joseph form ``P - (k u^T + u k^T) + s k k^T`` leaves ``P[c, c]`` as it was, updates
    ``P[x, c]`` by ``-k_x u_c^T`` as the full update would, and the estimate of the consider states stays.
    """
    k = u / s
    k[consider] = 0.0
    return _joseph_with_gain(p, u, s, k, innovation)


def scalar_update_numpy(p: np.ndarray, u: np.ndarray, s: float, innovation: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`scalar_update` as numpy expressions (the path without numba)."""
    return _joseph_with_gain(p, u, s, u / s, innovation)


def _joseph_with_gain(p: np.ndarray, u: np.ndarray, s: float, k: np.ndarray, innovation: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``P - (k u^T + u k^T) + s k k^T`` and ``k * innovation`` for the gain ``k`` (the optimal ``u / s``, or
    that with the consider rows zero), in the compiled kernel's order of operations."""
    t = np.multiply.outer(k, u - (0.5 * s) * k)
    tt = t + t.T  # a new array: ``t += t.T`` would copy its overlapping operand first
    np.subtract(p, tt, out=tt)  # P - (t + t^T)
    return tt, k * innovation
