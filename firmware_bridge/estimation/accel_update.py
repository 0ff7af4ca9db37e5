"""Update C: the encoders' translation increment against the accelerometer's (modes ``oga``, ``ogca``).

Derivation, observability and the measured figures: ``docs/update-c.md``. Notation as
``model.py`` (``sR, sL, dS, B``: the corrected increments of the step; ``rho`` its rotation:
the corrected gyro increment, or odometry's when the gyro is missing; ``w = rho / dt``), the
accelerometer over the same interval as :class:`~firmware_bridge.runtime.accel_feed.AccelIncrement`
gives it (``dv = int a dt``, ``ds = int (t1 - t) a dt`` per body axis, x forward, y left), and
``r = (r_x, r_y)`` the sensor's lever arm from the wheel-axis centre (its height does not enter).

The block ``accel`` (after the nine base states, ``blocks.py``), each error truth - estimate::

    accel_ux_m_s, accel_uy_m_s     u: the mounting point's velocity in body axes at the start of
                                   the coming interval (the last fused velocity, carried to t0)
    accel_bx_m_s2, accel_by_m_s2   b: each channel's bias (the 0 g offset and g sin(tilt): gravity
                                   through a constant mounting tilt is a constant per axis)
    accel_slip                     f: only with the floor's slip configured (accel_slip_std > 0): the
                                   fraction of the encoders' translation the robot did not make (a slip
                                   episode's common loss), Gauss-Markov in wheel travel (carry_slip)

The slip fraction enters the position rows of F (``dS cos a``, ``dS sin a``: the block's coupling) and
both channels through ``E_x = dS (1 - f^) - r_y rho`` (``H_x[f] = dS``, ``H_y[f] = rho dS / 2``); the pose
is moved back by ``f^ dS`` each step (the estimate as the step was predicted), and after C the fraction is
carried over the step's wheel travel ``d``: ``f' = phi f``, ``phi = exp(-d / L)``, ``P[f,f] += sigma^2 (1 -
phi^2)`` (docs/update-c.md, "Slip as a state").

The held slip model instead (``accel_slip_rate_per_m`` > 0: a floor whose slip comes in episodes of known
rate, length and loss; docs/update-c.md, "Slip episodes as held steps"): ``accel_slip`` and
``accel_slip_2 .. _18`` are a bank of candidate episodes, one opened every ``L / 14`` of wheel travel
(``L`` = ``accel_slip_length_m``, the episode's length), each the loss ``f_c`` of an episode starting there
and held for ``L`` (its window: in F and in C's rows as ``f`` above, their sum the translation's loss), 0
after; its prior ``N(0, pi (mean^2 + std^2))``, ``pi = 1 - exp(-rate L / 14)``. One spacing after its
window the oldest candidate is decided (:meth:`UpdateC._held_after`): the Bayes factor of "an episode
there, none at the other candidates" against "none" from its loss' likelihood given the others are 0 (the
conditional posterior less its prior) and the floor's ``N(mean, std^2)``, with ``pi`` the prior
probability; the two hypotheses (none: conditioned on ``f_c = 0``; an episode: the other candidates
inside its window conditioned on 0, ``f_c`` reweighted to the floor's prior) merged by their
probabilities, then ``f_c`` dropped (it is history). C's gate on x adds an onset's variance,
``dS^2 (mean^2 + std^2)``, to S.

Kinematics: a rigid body on a level floor whose wheel-axis centre moves along the body's x
axis at ``v`` (no lateral slip there; a bump's shove is what the lateral channel sees)::

    u_x = v - w r_y,  u_y = w r_x                 du_x/dt = a_x + w u_y,  du_y/dt = a_y - w u_x
    int u_x dt = dS - r_y rho,  int u_y dt = r_x rho

so no tangential term (``alpha r``) is needed: it is in ``u``, which the accelerometer
carries; ``w u_y`` is taken as ``w^2 r_x`` and ``int (t1 - t) w u_x dt`` as ``rho E_x / 2``
(the interval's mean forward velocity). Per channel, ``E`` the encoders' (and the
gyro's) translation of the mounting point, ``T`` the accelerometer's from ``u^`` at t0::

    E_x = dS - r_y rho          T_x = u^_x dt + ds_x - b^_x dt^2/2 + r_x rho^2/2
    E_y = r_x rho               T_y = u^_y dt + ds_y - b^_y dt^2/2 - rho E_x/2
    z = E - T,   H = [dE/dx (over the nine) | dt, -dt^2/2 at (u, b) of the channel]
    R = g V g^T + q dt^3/3 + (du sigma_tau)^2,    C = G V g^T

``g`` is the noise row of ``z`` over the step's (right wheel, left wheel, gyro) noises, ``V``
their variances and ``G`` their columns in the prediction (model.py), so ``C`` is the
correlation of the predicted state with ``z``'s noise, as for update A; ``q`` is
``accel_vrw_m_s_per_rtsec^2``, ``du`` the channel's velocity change below and ``sigma_tau``
``accel_delay_std_s``. Channel x (``C`` in the records) first, then y (``C_lat``); y's ``C``
is corrected by what x's update did with the same noise, ``- k_x (g_x V g_y^T)``, and ``S = h P
h^T + R + 2 h C``. After both, each velocity is carried to t1 whatever the outcome::

    u^_x += dv_x - b^_x dt + r_x rho^2 / dt        u^_y += dv_y - b^_y dt - rho E_x / dt
    du' = du - db dt - n_dv,   P' = T P T^T + q dt e_u e_u^T - (T w) e_u^T - e_u (T w)^T

with ``w = cov(state, n_dv)``: an update with gain ``k`` used the same samples in ``z``
(``cov(n_ds, n_dv) = q dt^2/2``), ``w = k q dt^2 / 2``, then changed by the next update.

A channel rejected by its gate (``z^2 / S > gate_c_chi2``: the wheels slipped, a bump pushed
the robot sideways; either way the accelerometer saw what the wheels did not) follows the
accelerometer: the position moves by ``-z`` along the track (``(cos a, sin a)``, ``a`` the
step's midpoint heading) or across it (``(-sin a, cos a)``), the Joseph form of that unit
gain carries P; nothing is learnt. At rest (both increments exactly 0: nothing moved) a
rejected channel is not followed. ``step_accounted`` then adds what was not observed,
``(|z| - sqrt(gate_c * S))^2`` along that direction, as for a rejected update A
(``unobserved.py``, with its rule for a run of rejections ended by the sensor failing).
The gate never latches: a channel is gated only once its bias sigma is below
``accel_gate_bias_std_m_s2`` (until then every interval is fused: velocity and bias are
nearly one unknown over the first intervals), and a channel rejected for
``accel_reset_after_s`` without a break restarts (outcome ``reset``: its velocity from the
encoders, its bias at the prior variance; a run of rejections before owes its sum squared).
Without a usable accelerometer increment (none, or a sample at the clip limit) C is
skipped and the velocities restart from the encoders, ``u^ = E / dt``, rows and columns
cleared, variance ``accel_velocity_reset_std_m_s^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import model
from .blocks import Coupling, StateBlock, StateLayout
from .fast import scalar_update
from .nav import KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO, Increments
from .noise import NoiseConfig
from .state import N_STATES
from .unobserved import RejectionRun

__all__ = ["BLOCK_NAME", "STATES", "SLIP_STATE", "HELD_SLIP_STATES", "BankCoupling", "UPDATE_NAMES", "accel_block", "RowC", "update_c_rows",
           "gain_update", "carry_velocities", "carry_slip", "UpdateC"]

BLOCK_NAME = "accel"
#: the block's states: the mounting point's velocity (x forward, y left) at the interval's start, the biases
STATES = ("accel_ux_m_s", "accel_bx_m_s2", "accel_uy_m_s", "accel_by_m_s2")
#: the fifth state when the floor's slip is configured (``accel_slip_std`` > 0): the fraction of the encoders'
#: translation the wheel-axis centre did not make (a Gauss-Markov process in wheel travel)
SLIP_STATE = "accel_slip"
#: the held model (``accel_slip_rate_per_m`` > 0): candidate episodes, one started every
#: ``accel_slip_length_m / HELD_SLIP_SPACING`` of wheel travel, each the loss of an episode from its start for
#: ``accel_slip_length_m`` of travel, decided one spacing after that; the bank's columns (the first also the
#: Gauss-Markov state's name)
HELD_SLIP_SPACING = 14
HELD_SLIP_STATES = (SLIP_STATE,) + tuple(f"accel_slip_{i}" for i in range(2, HELD_SLIP_SPACING + 5))
#: a candidate's two hypotheses are merged when the episode's probability is above this (else: none, exactly)
HELD_SLIP_MERGE_MIN = 1e-3

#: the result's keys of the two channels: along the track, across it
UPDATE_NAMES = ("C", "C_lat")
_OFFSETS = ((0, 1), (2, 3))  # (u, b) of each channel within the block

Row = dict[int, float]


def _slip_coupling(inc: Increments) -> tuple[float, float]:
    """F entries of the slip fraction in the position rows: the estimate's translation less the true one is
    ``df dS`` along the step's midpoint heading."""
    return inc.ds_m * math.cos(inc.heading_mid_rad), inc.ds_m * math.sin(inc.heading_mid_rad)


class BankCoupling:
    """F entries of the held model's candidates: ``dS (cos a, sin a)`` for each one whose window is open, 0 for
    the others (``active``, kept by :class:`UpdateC`)."""

    __slots__ = ("active",)

    def __init__(self, n: int) -> None:
        self.active = [False] * n

    def __call__(self, inc: Increments) -> tuple[float, ...]:
        cx, cy = _slip_coupling(inc)
        out: list[float] = []
        for on in self.active:
            out += (cx, cy) if on else (0.0, 0.0)
        return tuple(out)


def slip_candidate_var(noise: NoiseConfig) -> float:
    """The held model's candidate onset: the fraction's prior second moment about 0, ``mean^2 + std^2``."""
    return noise.accel_slip_loss_mean ** 2 + noise.accel_slip_loss_std ** 2


def episode_odds(mu: np.ndarray, sig: np.ndarray, s0: float, prior: float, mean: float, var: float
                 ) -> tuple[list[float], list[tuple[float, float] | None]]:
    """The held model's odds of "an episode at candidate b, none at the other open ones" against "none", per
    open candidate (``mu``, ``sig`` their estimates and covariance; ``s0`` a candidate's prior variance,
    ``prior`` its prior probability, the floor's loss ``N(mean, var)``): b's loss given the others are 0 is
    ``N(mc, vc)`` (Gaussian conditioning); its likelihood that less the prior, ``1/V = 1/vc - 1/s0``, ``f =
    V mc / vc``; the Bayes factor ``N(f; mean, V + var) / N(f; 0, V)`` times the prior odds. A candidate
    nothing has been seen of has the prior odds and no fit (None); else its fit ``(f, V)``."""
    odds: list[float] = []
    fits: list[tuple[float, float] | None] = []
    n = len(mu)
    for b in range(n):
        rest = [c for c in range(n) if c != b]
        if rest:
            g = np.linalg.solve(sig[np.ix_(rest, rest)], sig[rest, b])
            mc, vc = mu[b] - float(g.dot(mu[rest])), sig[b, b] - float(g.dot(sig[rest, b]))
        else:
            mc, vc = float(mu[b]), float(sig[b, b])
        info = 1.0 / vc - 1.0 / s0 if vc > 0.0 else 0.0
        if info <= 1e-9 / s0:  # nothing seen of it: the prior odds
            odds.append(prior / (1.0 - prior))
            fits.append(None)
            continue
        v_l = 1.0 / info
        f_l = v_l * mc / vc
        log_bf = (-0.5 * (f_l - mean) ** 2 / (v_l + var) - 0.5 * math.log(v_l + var)
                  + 0.5 * f_l * f_l / v_l + 0.5 * math.log(v_l))
        odds.append(math.exp(min(math.log(prior / (1.0 - prior)) + log_bf, 700.0)))
        fits.append((f_l, v_l))
    return odds, fits


def accel_block(noise: NoiseConfig) -> StateBlock:
    """The ``accel`` block: the velocities (their noise added as they are carried, :func:`carry_velocities`:
    no random walk in the prediction) and the biases (random constants with a small random walk); with
    ``accel_slip_std`` > 0 the slip fraction after them (its Gauss-Markov step in :func:`carry_slip`; it
    enters the position rows of F)."""
    v0, b0 = noise.accel_prior_velocity_std_m_s ** 2, noise.accel_prior_bias_std_m_s2 ** 2
    rw = noise.accel_bias_rw_std_m_s2_per_rtsec ** 2
    what = ("the accelerometer's mounting point: velocity at the interval's start (m/s) and bias (m/s^2), x "
            "forward and y left")
    if noise.accel_slip_rate_per_m > 0.0:  # the held model: a bank of candidate onsets
        slip, slip_var = HELD_SLIP_STATES, slip_candidate_var(noise)
        values: Any = BankCoupling(len(slip))
        what += "; the slip episodes' candidate onsets (held losses)"
    elif noise.accel_slip_std > 0.0:
        slip, slip_var, values = (SLIP_STATE,), noise.accel_slip_std ** 2, _slip_coupling
        what += "; the wheels' slip fraction"
    else:
        return StateBlock(BLOCK_NAME, STATES, (0.0,) * 4, (v0, b0, v0, b0), (0.0, rw, 0.0, rw), description=what)
    n = len(slip)
    return StateBlock(BLOCK_NAME, STATES + slip, (0.0,) * (4 + n), (v0, b0, v0, b0) + (slip_var,) * n,
                      (0.0, rw, 0.0, rw) + (0.0,) * n,
                      coupling=Coupling(tuple((r, 4 + i) for i in range(n) for r in (0, 1)), values),
                      description=what)


@dataclass(frozen=True, slots=True)
class RowC:
    """One channel's linearised update C (module docstring) and what carrying its velocity needs."""

    innovation_m: float
    h_base: tuple[tuple[int, float], ...]  # (column, value) among the nine
    h_block: tuple[float, float]  # at the channel's (u, b)
    r_m2: float
    noise_row: tuple[float, float, float]  # g: z's noise over (right wheel, left wheel, gyro)
    du_m_s: float  # the channel's velocity change over the interval (u^ += du)
    var_dv: float  # var(n_dv) = q dt
    cov_ds_dv: float  # cov(n_ds, n_dv) = q dt^2 / 2
    encoder_m: float  # E, the encoders' translation of the mounting point on this axis
    h_slip: float = 0.0  # at the slip fraction (when it is a state): dE/df


def _rotation(inc: Increments) -> tuple[float, Row, tuple[float, float, float]]:
    """The step's rotation, its error row over the nine (estimate - truth) and its noise row."""
    if inc.kind == KIND_ODOMETRY_NO_GYRO:
        b = inc.wheelbase_m
        return (inc.dtheta_odo_rad, {3: inc.ds_r_m / b, 4: -inc.ds_l_m / b, 5: (inc.ds_r_m - inc.ds_l_m) / (b * b)},
                (1.0 / b, -1.0 / b, 0.0))
    return inc.dpsi_rad, {7: inc.dpsi_rad, 8: inc.dt_s}, (0.0, 0.0, 1.0)


def _combine(*terms: tuple[float, Row]) -> tuple[tuple[int, float], ...]:
    out: Row = {}
    for k, row in terms:
        for col, v in row.items():
            out[col] = out.get(col, 0.0) + k * v
    return tuple(sorted(out.items()))


def _noise(*terms: tuple[float, tuple[float, float, float]]) -> tuple[float, float, float]:
    return (sum(k * g[0] for k, g in terms), sum(k * g[1] for k, g in terms), sum(k * g[2] for k, g in terms))


def update_c_rows(inc: Increments, ds_m: tuple[float, float], dv_m_s: tuple[float, float],
                  u_hat_m_s: tuple[float, float], bias_hat_m_s2: tuple[float, float],
                  lever_arm_m: tuple[float, float], noise: NoiseConfig,
                  variances: tuple[float, float, float] | None = None, slip_hat: float = 0.0) -> tuple[RowC, RowC]:
    """z, H, R and the noise row of both channels (x, y) for one interval (module docstring)."""
    if inc.kind not in (KIND_ODOMETRY, KIND_ODOMETRY_NO_GYRO):
        raise ValueError("update C needs the odometry heading (kind 0 or 1)")
    dt = inc.dt_s
    rx, ry = lever_arm_m
    rho, rho_err, rho_g = _rotation(inc)
    var = model.noise_variances(inc, noise) if variances is None else variances
    q = noise.accel_vrw_m_s_per_rtsec ** 2
    tau2 = noise.accel_delay_std_s ** 2
    half_dt2 = 0.5 * dt * dt
    wheels = {3: 0.5 * inc.ds_r_m, 4: 0.5 * inc.ds_l_m}
    e_x = inc.ds_m * (1.0 - slip_hat) - ry * rho
    ex_err = dict(_combine((1.0, wheels), (-ry, rho_err)))
    ex_g = _noise((1.0, (0.5, 0.5, 0.0)), (-ry, rho_g))
    e_y = rx * rho
    rows = []
    for axis in (0, 1):
        if axis == 0:  # along the track: the centripetal w^2 r_x
            encoder = e_x
            accel = u_hat_m_s[0] * dt + ds_m[0] - bias_hat_m_s2[0] * half_dt2 + 0.5 * rx * rho * rho
            du = dv_m_s[0] - bias_hat_m_s2[0] * dt + rx * rho * rho / dt
            h = _combine((1.0, ex_err), (-rx * rho, rho_err))
            g = _noise((1.0, ex_g), (-rx * rho, rho_g))
            h_slip = inc.ds_m
        else:  # across it: the lever arm's swing r_x rho, the turn of the forward velocity rho E_x / 2
            encoder = e_y
            accel = u_hat_m_s[1] * dt + ds_m[1] - bias_hat_m_s2[1] * half_dt2 - 0.5 * rho * e_x
            du = dv_m_s[1] - bias_hat_m_s2[1] * dt - rho * e_x / dt
            h = _combine((rx + 0.5 * e_x, rho_err), (0.5 * rho, ex_err))
            g = _noise((rx + 0.5 * e_x, rho_g), (0.5 * rho, ex_g))
            h_slip = 0.5 * rho * inc.ds_m
        r = g[0] * g[0] * var[0] + g[1] * g[1] * var[1] + g[2] * g[2] * var[2] + q * dt * dt * dt / 3.0 \
            + du * du * tau2
        rows.append(RowC(encoder - accel, h, (dt, -half_dt2), r, g, du, q * dt, 0.5 * q * dt * dt, encoder, h_slip))
    return rows[0], rows[1]


def gain_update(p: np.ndarray, u: np.ndarray, s: float, k: np.ndarray) -> np.ndarray:
    """The Joseph form for any gain ``k`` with ``u = P h^T + C`` and ``s = h P h^T + R + 2 h C``:
    ``P - k u^T - u k^T + s k k^T = P - (t + t^T)``, ``t = k (u - s k / 2)^T`` (fast.py's form, exactly
    symmetric; ``k = u / s`` is the optimal update)."""
    t = np.multiply.outer(k, u - (0.5 * s) * k)
    return p - (t + t.T)


def carry_velocities(p: np.ndarray, cols: tuple[tuple[int, int], ...], dt_s: float, var_dv: tuple[float, ...],
                     w: tuple[np.ndarray | None, ...]) -> np.ndarray:
    """P with each channel's velocity carried to t1: ``du' = du - db dt - n_dv`` (module docstring).

    ``cols``: the (u, b) indices of each channel; ``w``: each channel's ``cov(state, n_dv)`` (None: 0)."""
    out = p.copy()
    for (iu, ib), var in zip(cols, var_dv):
        out[iu, :] -= dt_s * out[ib, :]
        out[:, iu] -= dt_s * out[:, ib]
        out[iu, iu] += var
    for (iu, _), wv in zip(cols, w):
        if wv is None:
            continue
        tw = wv.copy()
        for ju, jb in cols:
            tw[ju] -= dt_s * wv[jb]
        out[iu, :] -= tw
        out[:, iu] -= tw
    return out


def carry_slip(p: np.ndarray, col: int, phi: float, drive_var: float) -> np.ndarray:
    """P with the slip fraction carried over one step's wheel travel: ``df' = phi df + n``, ``var(n) =
    drive_var`` (``phi = exp(-d / L)``, ``drive_var = sigma^2 (1 - phi^2)``: stationary at ``sigma``)."""
    out = p.copy()
    out[col, :] *= phi
    out[:, col] *= phi
    out[col, col] += drive_var
    return out


class UpdateC:
    """Update C of one filter: both channels, their gates, the rejections they owe (``step_accounted``)."""

    __slots__ = ("gate_chi2", "lever_arm_m", "noise", "n", "cols", "rejected", "runs", "counts", "_last_direction",
                 "reset_after_s", "rejecting_s", "_gate_bias_var", "slip_col", "slip_cols", "slip_slots",
                 "_slip_started", "slip_bank", "slip_odometer_m")

    def __init__(self, layout: StateLayout, noise: NoiseConfig, gate_chi2: float,
                 lever_arm_m: tuple[float, float], reset_after_s: float = 1.0) -> None:
        start = layout.columns(BLOCK_NAME).start
        self.n = layout.n_states
        #: the slip fraction's column (None: not a state, accel_slip_std = 0)
        self.slip_col = start + 4 if SLIP_STATE in layout.block(BLOCK_NAME).states else None
        #: all slip columns (the held model's bank; the Gauss-Markov state alone)
        self.slip_cols = tuple(range(start + 4, start + len(layout.block(BLOCK_NAME).states)))
        self.cols = tuple((start + iu, start + ib) for iu, ib in _OFFSETS)
        self.gate_chi2 = gate_chi2
        self.lever_arm_m = (float(lever_arm_m[0]), float(lever_arm_m[1]))
        self.noise = noise
        #: per channel, the newest rejection that moved the position: (innovation m, S m^2, direction)
        self.rejected: list[tuple[float, float, tuple[float, float]] | None] = [None, None]
        self.runs = (RejectionRun(), RejectionRun())
        self._last_direction = [(1.0, 0.0), (0.0, 1.0)]  # of each channel's newest followed rejection
        self.counts = {f"{name}_{what}": 0 for name in UPDATE_NAMES
                       for what in ("applied", "rejected", "skipped", "reset")}
        #: the gate never latches: a channel rejected this long without a break restarts (velocity from the
        #: encoders, bias at its prior variance)
        self.reset_after_s = reset_after_s
        self.rejecting_s = [0.0, 0.0]  # how long each channel has been rejected without a break
        self._gate_bias_var = noise.accel_gate_bias_std_m_s2 ** 2
        #: the held slip model (accel_slip_rate_per_m > 0, docs/update-c.md, "Slip episodes as held steps"): the
        #: block's coupling that opens and closes the candidates' windows, and per bank column None (no
        #: candidate) or the odometer at its start (m)
        self.slip_bank: BankCoupling | None = None
        if self.slip_col is not None and noise.accel_slip_rate_per_m > 0.0:
            coupling = layout.block(BLOCK_NAME).coupling
            assert coupling is not None and isinstance(coupling.values, BankCoupling)
            self.slip_bank = coupling.values
        self.slip_slots: list[float | None] = [None] * len(self.slip_cols)
        self._slip_started = False
        self.slip_odometer_m = 0.0  # the wheel travel so far
        if self.slip_bank is not None:  # the candidates decided: an episode, none; a candidate not opened
            for what in ("episodes", "none", "bank_full"):
                self.counts[f"slip_{what}"] = 0

    def _restart(self, p: np.ndarray, extra: np.ndarray, inc: Increments, f_hat: float
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The velocities from the encoders, ``u^ = E / dt``: rows and columns cleared, the reset variance."""
        rho = inc.dtheta_odo_rad if inc.kind == KIND_ODOMETRY_NO_GYRO else inc.dpsi_rad
        rx, ry = self.lever_arm_m
        out = p.copy()
        dx = np.zeros(self.n)
        for (iu, _), e in zip(self.cols, (inc.ds_m * (1.0 - f_hat) - ry * rho, rx * rho)):
            out[iu, :] = 0.0
            out[:, iu] = 0.0
            out[iu, iu] = self.noise.accel_velocity_reset_std_m_s ** 2
            dx[iu] = e / inc.dt_s - float(extra[iu - N_STATES])
        return out, dx

    def update(self, p: np.ndarray, extra: np.ndarray, inc: Increments, acc: Any,
               g_entries: tuple[float, ...], variances: tuple[float, float, float]
               ) -> tuple[dict[str, str], dict[str, float | None], np.ndarray, np.ndarray]:
        """Both channels and the velocities carried to t1: (outcomes, NIS, P, dx), ``dx`` the change of the
        estimate, fed back as the filter's updates are (pose -= dx, block += dx)."""
        self.rejected = [None, None]
        usable = (acc is not None and acc.saturated == 0
                  and math.isfinite(acc.ds_x_m + acc.ds_y_m + acc.dv_x_m_s + acc.dv_y_m_s))
        active = self._active_slip_cols()
        f_hat = float(sum(extra[j - N_STATES] for j in active))
        if not usable:
            for name in UPDATE_NAMES:
                self.counts[f"{name}_skipped"] += 1
            out, dx = self._restart(p, extra, inc, f_hat)
            if self.slip_col is not None:
                out, dx = self._slip_after(out, dx, inc, extra, f_hat, f_hat)
            return dict.fromkeys(UPDATE_NAMES, "skipped"), dict.fromkeys(UPDATE_NAMES), out, dx
        u_hat = tuple(float(extra[iu - N_STATES]) for iu, _ in self.cols)
        b_hat = tuple(float(extra[ib - N_STATES]) for _, ib in self.cols)
        rows = update_c_rows(inc, (acc.ds_x_m, acc.ds_y_m), (acc.dv_x_m_s, acc.dv_y_m_s), u_hat, b_hat,  # type: ignore[arg-type]
                             self.lever_arm_m, self.noise, variances, f_hat)
        pattern = model.G_PATTERN[inc.kind]
        at_rest = inc.ds_r_m == 0.0 and inc.ds_l_m == 0.0
        c_head, s_head = math.cos(inc.heading_mid_rad), math.sin(inc.heading_mid_rad)
        directions = ((c_head, s_head), (-s_head, c_head))
        dx = np.zeros(self.n)
        gains: list[np.ndarray | None] = []
        w: list[np.ndarray | None] = []
        outcomes: dict[str, str] = {}
        nis_out: dict[str, float | None] = {}
        for ch, (row, name, (iu, ib), direction) in enumerate(zip(rows, UPDATE_NAMES, self.cols, directions)):
            h = np.zeros(self.n)
            for col, v in row.h_base:
                h[col] = v
            h[iu], h[ib] = row.h_block
            for j in active:
                h[j] = row.h_slip
            c = np.zeros(self.n)  # cov(state, noise of z): the step's wheel/gyro noise as after the prediction,
            g = row.noise_row     # less what the other channel's update already did with it
            for (r_, src), value in zip(pattern, g_entries):
                c[r_] += value * variances[src] * g[src]
            for prev, k_prev in zip(rows[:ch], gains):
                if k_prev is not None:
                    c -= k_prev * sum(prev.noise_row[i] * variances[i] * g[i] for i in range(3))
            u = p.dot(h) + c
            s = float(h.dot(p.dot(h))) + row.r_m2 + 2.0 * float(h.dot(c))
            y = row.innovation_m - float(h.dot(dx))  # sequential: after what the other channel changed
            nis = y * y / s
            nis_out[name] = nis
            if self.slip_bank is not None and ch == 0:
                # the held model's gate: beyond what the noise and an episode starting here explain
                nis = y * y / (s + row.h_slip * row.h_slip * slip_candidate_var(self.noise))
            k: np.ndarray | None
            if nis <= self.gate_chi2 or p[ib, ib] > self._gate_bias_var:  # gated once the bias is known
                p, dx_ch = scalar_update(p, u, s, y)
                k = u / s
                dx += dx_ch
                outcomes[name] = "applied"
                self.rejecting_s[ch] = 0.0
            elif self.rejecting_s[ch] >= self.reset_after_s:
                # rejected for so long that the channel's own state is the likelier culprit (a bias learnt
                # wrong lets its velocity run away): restart it, keep this interval's encoders
                k = None
                p = p.copy()
                p[[iu, ib], :] = 0.0
                p[:, [iu, ib]] = 0.0
                p[iu, iu] = self.noise.accel_velocity_reset_std_m_s ** 2
                p[ib, ib] = self.noise.accel_prior_bias_std_m_s2 ** 2
                dx[iu] = row.encoder_m / inc.dt_s - u_hat[ch] - row.du_m_s  # carried below: E / dt
                for wv in w:  # the restarted states are correlated with nothing
                    if wv is not None:
                        wv[[iu, ib]] = 0.0
                outcomes[name] = "reset"
                self.rejecting_s[ch] = 0.0
            elif at_rest:  # nothing moved: the accelerometer is the one that is off; nothing is fused
                k = None
                outcomes[name] = "rejected"
            else:  # follow the accelerometer over this interval along this axis
                k = np.zeros(self.n)
                k[0], k[1] = direction
                p = gain_update(p, u, s, k)
                dx += k * y
                outcomes[name] = "rejected"
                self.rejected[ch] = (y, s, direction)
            if outcomes[name] == "rejected":
                self.rejecting_s[ch] += inc.dt_s
            self.counts[f"{name}_{outcomes[name]}"] += 1
            # the state's correlation with the channels' velocity noise (the same samples as their n_ds)
            w = [wv if wv is None or k is None else wv - k * float(h.dot(wv)) for wv in w]
            w.append(None if k is None else k * row.cov_ds_dv)
            gains.append(k)
        p = carry_velocities(p, self.cols, inc.dt_s, (rows[0].var_dv, rows[1].var_dv), tuple(w))
        for (iu, _), row in zip(self.cols, rows):
            dx[iu] += row.du_m_s
        if self.slip_col is not None:
            p, dx = self._slip_after(p, dx, inc, extra, f_hat, f_hat + float(dx[self.slip_col]))
        return outcomes, nis_out, p, dx

    def _slip_after(self, p: np.ndarray, dx: np.ndarray, inc: Increments, extra: np.ndarray, f_start: float,
                    f_now: float) -> tuple[np.ndarray, np.ndarray]:
        """After C (applied or skipped): the slip's step (:meth:`_slip_step`), then the held model's bank
        (:meth:`_held_after`) or the Gauss-Markov fraction carried (:meth:`_carry_slip`)."""
        dx += self._slip_step(inc, f_start, f_now)
        if self.slip_bank is not None:
            return self._held_after(p, dx, inc, extra)
        return self._carry_slip(p, inc), dx

    def _active_slip_cols(self) -> tuple[int, ...]:
        """The slip columns in this step's translation: the Gauss-Markov state, or the held model's open
        candidates."""
        if self.slip_bank is None:
            return self.slip_cols
        return tuple(j for j, on in zip(self.slip_cols, self.slip_bank.active) if on)

    def _phi(self, inc: Increments) -> float:
        if self.slip_bank is not None:
            return 1.0
        return math.exp(-0.5 * (abs(inc.ds_r_m) + abs(inc.ds_l_m)) / self.noise.accel_slip_length_m)

    def _slip_step(self, inc: Increments, f_start: float, f_now: float) -> np.ndarray:
        """The change of the estimate the slip fraction makes over this step (fed back as the updates are):
        the pose back by ``f dS`` along the step's midpoint heading with ``f_start`` the estimate the
        prediction's error row was taken at (what C then learnt reaches the pose through its gain), and the
        fraction after C carried, ``f' = phi f``."""
        d = np.zeros(self.n)
        along_x, along_y = _slip_coupling(inc)
        d[0], d[1] = f_start * along_x, f_start * along_y
        assert self.slip_col is not None
        d[self.slip_col] = (self._phi(inc) - 1.0) * f_now
        return d

    # -- the held slip model (docs/update-c.md, "Slip episodes as held steps") ----------------------------
    def _held_after(self, p: np.ndarray, dx: np.ndarray, inc: Increments, extra: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """After C: the held model's bank (``extra`` the block's estimates before this step, ``dx`` the step's
        change so far). A candidate is an episode starting where it was opened, its loss held for
        ``accel_slip_length_m`` of wheel travel (its window: coupled and in C's rows), then 0; the candidates
        are independent, each with a zero-mean prior. Windows that have run their length close; one spacing
        after its window the oldest candidate is decided (:meth:`_decide_oldest`); a new candidate opens every
        spacing of travel (:meth:`_open_candidate`)."""
        assert self.slip_bank is not None
        noise = self.noise
        active = self.slip_bank.active
        d_step = 0.5 * (abs(inc.ds_r_m) + abs(inc.ds_l_m))
        f_orig = {j: float(extra[j - N_STATES]) for j in self.slip_cols}
        ell = noise.accel_slip_length_m
        spacing = ell / HELD_SLIP_SPACING
        prior = 1.0 - math.exp(-noise.accel_slip_rate_per_m * spacing)
        s0 = prior * slip_candidate_var(noise)
        slots = self.slip_slots
        if not self._slip_started:  # the block's prior: every column empty
            self._slip_started = True
            p = p.copy()
            p[self.slip_cols, :] = 0.0
            p[:, self.slip_cols] = 0.0
            dx = dx.copy()
            for j in self.slip_cols:
                dx[j] = -f_orig[j]
        self.slip_odometer_m += d_step
        odo = self.slip_odometer_m
        for i, slot in enumerate(slots):
            if slot is not None and active[i] and odo - slot >= ell:
                active[i] = False
        while True:
            alive = sorted((slot, i) for i, slot in enumerate(slots) if slot is not None)
            if not alive or active[alive[0][1]] or odo - alive[0][0] < ell + spacing:
                break
            p, dx = self._decide_oldest(p, dx, [i for _, i in alive], f_orig, s0, prior)
        newest = max((slot for slot in slots if slot is not None), default=-math.inf)
        if d_step > 0.0 and odo - newest >= spacing:
            p = self._open_candidate(p, odo, s0)
        return p, dx

    def _decide_oldest(self, p: np.ndarray, dx: np.ndarray, alive: list[int], f_orig: dict[int, float],
                       s0: float, prior: float) -> tuple[np.ndarray, np.ndarray]:
        """Decide the oldest open candidate (``alive[0]``; ``alive`` the bank's slots in their order of opening).
        Its probability of an episode, ``w = O_a / (1 + sum_b O_b)`` over the odds of :func:`episode_odds`;
        the two hypotheses, "none" (conditioned on 0) and "an episode" (the candidates that started inside its
        window conditioned on 0, its loss reweighted to the floor's prior), merged by ``w`` (moment matching);
        ``w`` above 0.5 closes those candidates too (one episode found). Below ``HELD_SLIP_MERGE_MIN``: none,
        exactly. Then the candidate is dropped (its row and column cleared: it is history)."""
        assert self.slip_bank is not None
        noise = self.noise
        active, slots = self.slip_bank.active, self.slip_slots
        m, v = noise.accel_slip_loss_mean, noise.accel_slip_loss_std ** 2
        a = alive[0]
        cols = [self.slip_cols[i] for i in alive]
        mu = np.array([f_orig[j] + float(dx[j]) for j in cols])
        odds, fits = episode_odds(mu, p[np.ix_(cols, cols)], s0, prior, m, v)
        w1 = odds[0] / (1.0 + sum(odds)) if fits[0] is not None else 0.0
        j = self.slip_cols[a]
        if not w1 > HELD_SLIP_MERGE_MIN:
            p, dx = self._reweight(p, dx, j, f_orig[j] + float(dx[j]), 0.0, 0.0)
            slots[a] = None
            active[a] = False
            self.counts["slip_none"] += 1
            return p, dx
        # the two hypotheses for this candidate, merged by their probabilities (moment matching)
        p0, dx0 = self._reweight(p, dx, j, f_orig[j] + float(dx[j]), 0.0, 0.0)
        start = slots[a]
        p1, dx1 = p, dx
        overlapping = [i for i in alive[1:] if slots[i] < start + noise.accel_slip_length_m]
        for i in overlapping:
            jj = self.slip_cols[i]
            p1, dx1 = self._reweight(p1, dx1, jj, f_orig[jj] + float(dx1[jj]), 0.0, 0.0)
        pff = float(p1[j, j])
        info = 1.0 / pff - 1.0 / s0
        v_l = 1.0 / info
        f_l = v_l * (f_orig[j] + float(dx1[j])) / pff
        pn = 1.0 / (info + 1.0 / v)
        p1, dx1 = self._reweight(p1, dx1, j, f_orig[j] + float(dx1[j]), pn * (f_l / v_l + m / v), pn)
        dxm = (1.0 - w1) * dx0 + w1 * dx1
        e0, e1 = dx0 - dxm, dx1 - dxm
        p = (1.0 - w1) * (p0 + np.outer(e0, e0)) + w1 * (p1 + np.outer(e1, e1))
        p = 0.5 * (p + p.T)
        dx = dxm
        if w1 > 0.5:
            for i in overlapping:
                jj = self.slip_cols[i]
                p[jj, :] = 0.0
                p[:, jj] = 0.0
                dx[jj] = -f_orig[jj]
                slots[i] = None
                active[i] = False
            self.counts["slip_episodes"] += 1
        else:
            self.counts["slip_none"] += 1
        p[j, :] = 0.0
        p[:, j] = 0.0
        dx[j] = -f_orig[j]
        slots[a] = None
        active[a] = False
        return p, dx

    def _open_candidate(self, p: np.ndarray, odo_m: float, s0: float) -> np.ndarray:
        """A new candidate at the odometer's ``odo_m`` in the first free column, its prior ``s0`` (the bank full:
        counted in ``slip_bank_full``, none opened)."""
        assert self.slip_bank is not None
        free = [i for i, slot in enumerate(self.slip_slots) if slot is None]
        if not free:
            self.counts["slip_bank_full"] += 1
            return p
        i = free[0]
        j = self.slip_cols[i]
        p = p.copy()
        p[j, :] = 0.0
        p[:, j] = 0.0
        p[j, j] = s0
        self.slip_slots[i] = odo_m
        self.slip_bank.active[i] = True
        return p

    def _reweight(self, p: np.ndarray, dx: np.ndarray, j: int, f_now: float, f_new: float, var_new: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The joint Gaussian with the fraction's marginal replaced by N(f_new, var_new), the other states
        as they were given f: ``K = P[:, f] / P[f, f]``, ``dx += K (f_new - f)``, ``P += K K^T (var_new -
        P[f, f])`` (``var_new = 0``: conditioned on f = f_new)."""
        pff = float(p[j, j])
        if pff <= 0.0:  # nothing to condition: the column is already known
            dx = dx.copy()
            dx[j] += f_new - f_now
            return p, dx
        k = p[:, j] / pff
        dx = dx + k * (f_new - f_now)
        p = p + np.outer(k, k) * (var_new - pff)
        if var_new == 0.0:  # exactly, not to rounding
            p[j, :] = 0.0
            p[:, j] = 0.0
        return p, dx

    def _carry_slip(self, p: np.ndarray, inc: Increments) -> np.ndarray:
        assert self.slip_col is not None
        phi = self._phi(inc)
        return carry_slip(p, self.slip_col, phi, self.noise.accel_slip_std ** 2 * (1.0 - phi * phi))

    def after_gap(self, p: np.ndarray) -> np.ndarray:
        """An encoder gap: the velocity at the next increment's start is not the one carried to the last
        one's end; each velocity's variance grows by ``accel_velocity_reset_std_m_s^2``."""
        out = p.copy()
        for iu, _ in self.cols:
            out[iu, iu] += self.noise.accel_velocity_reset_std_m_s ** 2
        return out

    def owed_block(self, outcomes: dict[str, str]) -> tuple[tuple[float, float, float], ...] | None:
        """The pose block ``step_accounted`` adds after this step's C (None: nothing owed).

        Per channel: a rejection that moved the position owes ``(|z| - sqrt(gate * S))^2`` along its
        direction; a skipped C (the accelerometer unavailable) ends a run of rejections with what the run
        owes if the sensor was the faulty one (:class:`~.unobserved.RejectionRun`); an applied C ends it."""
        block = np.zeros((2, 2))
        for ch, name in enumerate(UPDATE_NAMES):
            run, outcome, rej = self.runs[ch], outcomes.get(name), self.rejected[ch]
            if outcome == "applied":
                run.applied()
                continue
            if outcome == "rejected" and rej is not None:
                y, s, direction = rej
                owed = run.rejected(y, math.sqrt(self.gate_chi2 * s))
                self._last_direction[ch] = direction
            elif outcome in ("skipped", "reset"):  # the accelerometer unavailable, or found off: a run of
                owed = run.gyro_lost()  # rejections before was its fault (RejectionRun's rule for any sensor)
                if outcome == "reset":
                    run.applied()
            else:
                continue
            if owed > 0.0:
                d = np.array(self._last_direction[ch])
                block += owed * np.outer(d, d)
        if not block.any():
            return None
        return ((float(block[0, 0]), float(block[0, 1]), 0.0), (float(block[1, 0]), float(block[1, 1]), 0.0),
                (0.0, 0.0, 0.0))
