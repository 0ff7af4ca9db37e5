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
or a configured offset's error. The block's states are ``a, B, C, D, E``
(truth - estimate, rad); the note argues which are observable and when.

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
The reading is older than the tick: ``theta_c_hat = theta_hat - omega * age`` with
``age = t - t_read + T_update/2`` (the module's own update period: the reading's
age inside the module is uniform in [0, T_update]), whose spread adds
``(omega T_update)^2 / 12`` to R.

:func:`compass_heading` is the nonlinear model of what the driver delivers, which
the tests differentiate numerically against :func:`update_b_row`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from firmware_bridge.angles import wrap_pi

from .blocks import StateBlock

__all__ = ["BLOCK_NAME", "STATES", "basis", "deviation", "slope", "reference_bearing", "compass_heading",
           "UpdateB", "update_b_row", "deviation_block", "from_emulator"]

BLOCK_NAME = "compass_deviation"
#: the block's states: the offset's error a, the coefficients of sin psi, cos psi, sin 2psi, cos 2psi (rad)
STATES = ("dev_a_rad", "dev_b_rad", "dev_c_rad", "dev_d_rad", "dev_e_rad")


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
                    captured: bool = True) -> float:
    """What the driver delivers (noise-free) at the true heading ``theta_rad``, for the true block ``state``
    = (a, B, C, D, E) (the offset ``o`` is data: it was what it was, the truth decides what it means).

    ``captured``: ``o`` was read at the start heading ``theta_ref``, so the bearing ``psi0`` there solves
    ``psi0 + h(psi0) + a = o``; else ``o`` is meant as the bearing of heading 0 and ``o - a`` is. Returns
    the driver's ``theta_C = o - psi_m`` (``a`` at the start heading when captured), not wrapped.
    """
    a, coefs = state[0], tuple(state[1:])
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
    h_block: tuple[float, float, float, float, float]  # H2 at the block's states (a, B, C, D, E)
    age_var_rad2: float  # (omega T_update)^2 / 12


def update_b_row(theta_hat_rad: float, heading_c_rad: float, state: tuple[float, ...], offset_rad: float, *,
                 theta_ref_rad: float = 0.0, captured: bool = True, yaw_rate_rad_s: float = 0.0,
                 age_s: float = 0.0, update_period_s: float = 0.0) -> UpdateB:
    """z2, H2 and the age noise for one reading at the block estimate ``state`` (module docstring)."""
    a, coefs = state[0], tuple(state[1:])
    theta_c = theta_hat_rad - yaw_rate_rad_s * age_s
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
    spread = yaw_rate_rad_s * update_period_s
    return UpdateB(y, 1.0 + slope(coefs, psi), (-rho, *h_coefs), spread * spread / 12.0)  # type: ignore[arg-type]


def deviation_block(prior_mean_rad: tuple[float, ...], prior_std_rad: tuple[float, ...],
                    rw_std_rad_per_rtsec: float) -> StateBlock:
    """The ``compass_deviation`` block: five random constants (a, B, C, D, E), no coupling into the base rows."""
    if len(prior_mean_rad) != len(STATES) or len(prior_std_rad) != len(STATES):
        raise ValueError("the deviation block needs five prior means and five prior sigmas (a, B, C, D, E)")
    rw = rw_std_rad_per_rtsec * rw_std_rad_per_rtsec
    return StateBlock(BLOCK_NAME, STATES, tuple(float(v) for v in prior_mean_rad),
                      tuple(float(s) * float(s) for s in prior_std_rad), (rw,) * len(STATES),
                      description="compass offset error a and deviation B sin psi + C cos psi + D sin 2psi "
                                  "+ E cos 2psi (rad)")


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
