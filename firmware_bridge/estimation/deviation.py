"""The compass's heading-dependent deviation as states: the model, update B of ``ogcd``, its Jacobian.

Derivation and observability: ``docs/compass-deviation.md``. With ``psi`` the
magnetic bearing (clockwise from north, rad) in the compass's own frame, the
CMPS03 reads ``psi_m = psi + h(psi) + n`` with the harmonics::

    h(psi) = B sin psi + C cos psi + D sin 2psi + E cos 2psi

and the driver delivers ``theta_C = wrap(o - psi_m)`` (``o`` = its heading offset).
The constant term of the issue's ``A + h(psi)`` is folded into the frame (a
constant offset of the bearing axis cannot be told from the axis itself: the
coefficients are those of ``h`` along the compass's bearings); what is left of A
is the error ``a`` of the offset ``o``: the noise averaged into a captured offset,
or a configured offset's error. A reading also shows the heading of a moment
before it was read: the module updates on its own clock (every ``T_update``), so
its latest sample is ``tau`` old, somewhere in [0, T_update] and slowly drifting
with the two clocks. The block's states are ``a, B, C, D, E`` (rad) and ``tau``
(s), each truth - estimate; the note argues which are observable and when.

Update B of ``ogcd`` (``captured``: ``o`` was read at the filter's start heading
``theta_ref``, so that ``psi0 + h(psi0) + a = o`` at the bearing ``psi0`` there)::

    psi0_hat solves  psi0 + h_hat(psi0) = o - a_hat     (fixed point, |h'| << 1)
    psi_hat  = psi0_hat - (theta_c_hat - theta_ref)      theta_c_hat = the fused heading at the reading's instant
    z2 = wrap(theta_c_hat - theta_ref - theta_C + h_hat(psi0_hat) - h_hat(psi_hat) + a_hat)
    H2[theta] = 1 + h_hat'(psi_hat)
    H2[a]     = -rho,        rho = (1 + h_hat'(psi_hat)) / (1 + h_hat'(psi0_hat))
    H2[c_k]   = phi_k(psi_hat) - rho phi_k(psi0_hat)
    phi = (sin psi, cos psi, sin 2psi, cos 2psi),  h' = B cos psi - C sin psi + 2D cos 2psi - 2E sin 2psi

With a configured offset (``captured`` False: ``o`` is meant to be the bearing of
heading 0) ``psi0_hat = o - a_hat``, ``theta_ref = 0``, the reference terms drop
(``h_hat(psi0)`` and ``rho phi(psi0)``) and ``rho = 1 + h_hat'(psi_hat)``.
The reading is of another instant than the tick's estimate::

    theta_c_hat = theta_hat - omega (t - t_read + tau_hat)       omega: this step's yaw rate
    H2[tau]     = omega (1 + h_hat'(psi_hat))

(a latency unmodelled, the constant innovation ``omega * tau`` of a long turn was
learnt as offset error and came back with the opposite sign on the next turn
the other way: 1.2 deg of heading error on the figure-eight's second circle).

:func:`compass_heading` is the nonlinear model of what the driver delivers, which
the tests differentiate numerically against :func:`update_b_row`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_bridge.angles import wrap_pi

from .blocks import StateBlock

__all__ = ["BLOCK_NAME", "STATES", "basis", "deviation", "slope", "reference_bearing", "compass_heading",
           "UpdateB", "update_b_row", "deviation_block", "from_emulator", "noise_variance"]

BLOCK_NAME = "compass"
#: the block's states: the offset's error a, the coefficients of sin psi, cos psi, sin 2psi, cos 2psi (rad),
#: and the reading's latency (s)
STATES = ("dev_a_rad", "dev_b_rad", "dev_c_rad", "dev_d_rad", "dev_e_rad", "compass_lag_s")


def basis(psi_rad: float) -> tuple[float, float, float, float]:
    """(sin psi, cos psi, sin 2 psi, cos 2 psi)."""
    s, c = math.sin(psi_rad), math.cos(psi_rad)
    return (s, c, 2.0 * s * c, c * c - s * s)


def deviation(coefs: tuple[float, ...], psi_rad: float) -> float:
    """h(psi) = B sin psi + C cos psi + D sin 2psi + E cos 2psi (rad) for ``coefs`` = (B, C, D, E)."""
    return sum(k * p for k, p in zip(coefs, basis(psi_rad)))


def slope(coefs: tuple[float, ...], psi_rad: float) -> float:
    """d'(psi) = B cos psi - C sin psi + 2 D cos 2psi - 2 E sin 2psi."""
    s1, c1, s2, c2 = basis(psi_rad)
    b, c, d, e = coefs
    return b * c1 - c * s1 + 2.0 * d * c2 - 2.0 * e * s2


def reference_bearing(coefs: tuple[float, ...], offset_rad: float) -> float:
    """The bearing ``psi0`` at which a noise-free compass reads ``offset_rad``: ``psi0 + h(psi0) = o``."""
    psi = offset_rad
    for _ in range(30):  # a contraction: |d'| is a few hundredths for any plausible deviation
        nxt = offset_rad - deviation(coefs, psi)
        if abs(nxt - psi) < 1e-15:
            return nxt
        psi = nxt
    return psi


def compass_heading(theta_rad: float, state: tuple[float, ...], offset_rad: float, *, theta_ref_rad: float = 0.0,
                    captured: bool = True, yaw_rate_rad_s: float = 0.0, age_s: float = 0.0) -> float:
    """What the driver delivers (noise-free) at the true heading ``theta_rad`` (at the tick), for the true
    block ``state`` = (a, B, C, D, E, tau) (the offset ``o`` is data: it was what it was, the truth decides
    what it means); the module's sample is of ``age_s + tau`` before the tick, at ``yaw_rate_rad_s``.

    ``captured``: ``o`` was read at the start heading ``theta_ref``, so the bearing ``psi0`` there solves
    ``psi0 + h(psi0) + a = o``; else ``o`` is meant as the bearing of heading 0 and ``o - a`` is. Returns
    the driver's ``theta_C = o - psi_m`` (``a`` at the start heading when captured), not wrapped.
    """
    a, coefs, tau = state[0], tuple(state[1:5]), state[5]
    theta_rad = theta_rad - yaw_rate_rad_s * (age_s + tau)
    if captured:
        psi = reference_bearing(coefs, offset_rad - a) - (theta_rad - theta_ref_rad)
    else:
        psi = offset_rad - a - theta_rad
    return offset_rad - (psi + deviation(coefs, psi))


@dataclass(frozen=True, slots=True)
class UpdateB:
    """One linearised compass update of ``ogcd``: innovation, H entries, the extra noise of the reading's age."""

    innovation_rad: float
    h_theta: float  # H2 at the heading error state
    h_block: tuple[float, ...]  # H2 at the block's states (a, B, C, D, E, tau)


def update_b_row(theta_hat_rad: float, heading_c_rad: float, state: tuple[float, ...], offset_rad: float, *,
                 theta_ref_rad: float = 0.0, captured: bool = True, yaw_rate_rad_s: float = 0.0,
                 age_s: float = 0.0) -> UpdateB:
    """z2 and H2 for one reading at the block estimate ``state`` (module docstring); ``age_s`` = t - t_read."""
    a, coefs, tau = state[0], tuple(state[1:5]), state[5]
    theta_c = theta_hat_rad - yaw_rate_rad_s * (age_s + tau)
    if captured:
        psi0 = reference_bearing(coefs, offset_rad - a)
        psi = psi0 - (theta_c - theta_ref_rad)
        rho = (1.0 + slope(coefs, psi)) / (1.0 + slope(coefs, psi0))
        h_coefs = tuple(p - rho * p0 for p, p0 in zip(basis(psi), basis(psi0)))
        y = wrap_pi(theta_c - theta_ref_rad - heading_c_rad + deviation(coefs, psi0) - deviation(coefs, psi) + a)
    else:
        psi = offset_rad - a - theta_c
        rho = 1.0 + slope(coefs, psi)
        h_coefs = basis(psi)
        y = wrap_pi(theta_c - heading_c_rad - deviation(coefs, psi) + a)
    h_theta = 1.0 + slope(coefs, psi)
    return UpdateB(y, h_theta, (-rho, *h_coefs, yaw_rate_rad_s * h_theta))


def noise_variance(second_moments: tuple[float, ...], psi_rad: float, psi0_rad: float, *, captured: bool = True
                   ) -> float:
    """The variance the deviation adds to a reading at bearing ``psi`` when it is *not* estimated (mode ogc).

    ``second_moments`` of (a, B, C, D, E) under their prior (rad^2: sigma^2 + mean^2, the filter assuming
    them zero). The reading's error is ``a + h(psi0) - h(psi)`` (captured; ``h(psi)`` configured), so
    ``var = E[a^2] + sum_k E[c_k^2] (phi_k(psi) - phi_k(psi0))^2``: small near the heading where the offset
    was captured, up to twice the one-cycle second moment opposite it.
    """
    var = second_moments[0]
    phi0 = basis(psi0_rad) if captured else (0.0, 0.0, 0.0, 0.0)
    for m2, p, p0 in zip(second_moments[1:5], basis(psi_rad), phi0):
        d = p - p0
        var += m2 * d * d
    return var


def deviation_block(prior_mean: tuple[float, ...], prior_std: tuple[float, ...], rw_std_per_rtsec: tuple[float, ...],
                    *, consider: bool = False) -> StateBlock:
    """The ``compass`` block: six random walks (a, B, C, D, E in rad, tau in s), no coupling into the base rows;
    ``consider``: carried, not estimated (``ogc``; blocks.py)."""
    n = len(STATES)
    if len(prior_mean) != n or len(prior_std) != n or len(rw_std_per_rtsec) != n:
        raise ValueError("the compass block needs six prior means, sigmas and random walks (a, B, C, D, E, tau)")
    return StateBlock(BLOCK_NAME, STATES, tuple(float(v) for v in prior_mean),
                      tuple(float(s) * float(s) for s in prior_std), tuple(float(w) * float(w) for w in rw_std_per_rtsec),
                      description="compass offset error a, deviation B sin psi + C cos psi + D sin 2psi "
                                  "+ E cos 2psi (rad), reading latency tau (s)", consider=consider)


def from_emulator(amp_deg: float, phase_deg: float, amp2_deg: float = 0.0, phase2_deg: float = 0.0, *,
                  offset_deg: float = 0.0) -> tuple[float, float, float, float]:
    """(B, C, D, E) in rad, in the compass's frame, of the emulated CMPS03's deviation.

    The emulator adds ``offset + amp sin(b + phase) + amp2 sin(2b + phase2)`` at the *true* bearing b;
    along the compass's bearings ``psi = b + offset`` that is ``h(psi)`` with the sinusoids' phases
    shifted by the offset: ``B = amp cos(phase - offset)``, ``C = amp sin(phase - offset)``, and the
    two-cycle term the same with ``2 offset``.
    """
    p1 = math.radians(phase_deg - offset_deg)
    p2 = math.radians(phase2_deg - 2.0 * offset_deg)
    a1, a2 = math.radians(amp_deg), math.radians(amp2_deg)
    return (a1 * math.cos(p1), a1 * math.sin(p1), a2 * math.cos(p2), a2 * math.sin(p2))
