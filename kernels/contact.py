"""Seat / stop contact of valve bodies and plungers: thesis text under (2.11) and (2.12).

Thesis 2.6.1: "The contact forces are described as a combination of viscous damping and nonlinear
spring forces ... When the valve is sufficiently close to the seat or stop and the separation
between them is decreasing, a damping force proportional to the velocity of the valve body
relative to the seat or stop is applied. When the separation between them is large enough or small
but increasing, no damping is applied. When the valve starts to penetrate the seat or stop, a
spring force ... is applied according to Hook's law where the spring rate or stiffness is described
by equation (2.12)".

Sign conventions (for the assembler)
------------------------------------
* ``penetration`` x (m): overlap of the two bodies, ``x > 0`` in contact, ``x < 0`` separated
  (−x is the gap). For a valve on its seat ``x = −lift``; on its stop ``x = lift − lift_max``.
* ``penetration_rate`` ẋ (m/s): ``ẋ > 0`` = approaching. Seat: ``ẋ = −v_valve``; stop:
  ``ẋ = v_valve``.
* The returned force is the magnitude pushing the bodies APART (N). On a valve it acts in the
  opening direction at the seat and in the closing direction at the stop.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import smooth

__all__ = [
    "contact_stiffness",
    "spring_force",
    "elastic_energy",
    "damping_weight",
    "contact_force",
    "critical_damping",
]


def contact_stiffness(penetration, k_max, x_max):
    """Contact spring rate ``k·s²(3 − 2s)``, ``s = clip(x/x_max, 0, 1)`` (N/m): thesis (2.12).

    0 for ``x ≤ 0`` (separated), ``k_max`` for ``x ≥ x_max`` (full contact stiffness at and
    beyond the maximum penetration depth), cubic smoothstep in between. Printed (2.12) uses
    ``min(x, x_max)``; the clip at 0 (no stiffness while separated) is implied by the text.

    Args:
        penetration: x (m).
        k_max: maximum contact stiffness k (N/m).
        x_max: penetration at which the full stiffness is reached (m), > 0.
    Returns:
        stiffness (N/m).
    """
    return k_max * smooth.smoothstep01(penetration / x_max)


def spring_force(penetration, k_max, x_max):
    """Contact spring force ``stiffness(x)·x`` (N, ≥ 0): Hooke's law with the rate of (2.12).

    ``F = k x_max (3s³ − 2s⁴)`` for ``0 ≤ x ≤ x_max`` and ``k x`` beyond: C¹ in x (slope 0 at
    x = 0, slope ``k`` from both sides at x = x_max; the second derivative jumps at x_max,
    −6k/x_max → 0). The thesis writes "stiffness·x" (secant stiffness), not ∫stiffness dx;
    this is followed. Elastic energy: :func:`elastic_energy`.
    """
    x = jnp.maximum(penetration, 0.0)
    return contact_stiffness(penetration, k_max, x_max) * x


def elastic_energy(penetration, k_max, x_max):
    """Elastic energy stored in the contact spring, ``E(x) = ∫₀ˣ spring_force`` (J).

    ``E = k x_max² (3s⁴/4 − 2s⁵/5)`` for ``0 ≤ x ≤ x_max`` (``s = x/x_max``), i.e. ``0.35 k x_max²``
    at ``x_max``, then ``0.35 k x_max² + k (x² − x_max²)/2``; 0 when separated. ``dE/dx`` is
    :func:`spring_force` (conservative spring; all dissipation is in the damper).
    """
    s = jnp.clip(penetration / x_max, 0.0, 1.0)
    e_in = k_max * x_max * x_max * (0.75 * s**4 - 0.4 * s**5)
    x = jnp.maximum(penetration, x_max)
    return e_in + 0.5 * k_max * (x * x - x_max * x_max)


def damping_weight(penetration, damping_zone):
    """Ramp in of the contact damper over the approach zone (-), thesis text under (2.11).

    ``smoothstep01((x + zone)/zone)``: 0 for a gap ≥ ``damping_zone`` (x ≤ −zone), rising C¹ to
    1 at contact (x ≥ 0). The thesis switches the damper on "sufficiently close" without saying
    how; a C¹ ramp keeps the force continuous in x.

    Args:
        penetration: x (m).
        damping_zone: gap below which the damper acts (m), > 0.
    """
    return smooth.smoothstep01((penetration + damping_zone) / damping_zone)


def contact_force(
    penetration, penetration_rate, k_max, x_max, damping, damping_zone, rate_width=None
):
    """Total contact force pushing the bodies apart (N, ≥ 0): thesis (2.12) and the text under it.

    ``F = stiffness(x)·x + c·w(x)·max(ẋ, 0)`` with the (2.12) spring (:func:`spring_force`),
    the zone weight ``w`` (:func:`damping_weight`) and the damper acting only while the bodies
    approach (ẋ > 0), as the thesis states ("small but increasing [separation]: no damping").

    Non-sticky by construction: the spring part is ≥ 0 and the damper acts only while
    approaching, where ``c·ẋ > 0`` pushes apart; while separating (ẋ < 0) no damping is applied,
    so the total can never pull the bodies together (GT-FUEL-style contact never pulls) and no
    clamp is needed. (A symmetric damper ``c·ẋ`` would pull during rebound.) Consequences: the
    energy of an impact is dissipated on approach only, the rebound is elastic; and the damper
    already acts in the approach zone before touching (a squeeze-film-like cushion).

    Continuity: ``F`` is continuous in ``(x, ẋ)``; C¹ in x; in ẋ it has a kink at ẋ = 0 (the
    thesis' hard switch) unless ``rate_width`` (m/s) is given, in which case
    ``max(ẋ, 0)`` is replaced by the exact-outside-the-band C¹ floor
    :func:`smooth.positive_part`.

    Args:
        penetration: x (m), > 0 in contact.
        penetration_rate: ẋ (m/s), > 0 approaching.
        k_max: full contact stiffness (N/m).
        x_max: penetration of full stiffness (m).
        damping: viscous damping coefficient c (N·s/m), ≥ 0 (e.g. a fraction of
            :func:`critical_damping`).
        damping_zone: gap over which the damper ramps in (m), > 0.
        rate_width: None (hard switch) or a C¹ band for ẋ (m/s).
    Returns:
        force (N), ≥ 0.
    """
    if rate_width is None:
        approach = jnp.maximum(penetration_rate, 0.0)
    else:
        approach = smooth.positive_part(penetration_rate, rate_width)
    f_spring = spring_force(penetration, k_max, x_max)
    f_damp = damping * damping_weight(penetration, damping_zone) * approach
    return f_spring + f_damp


def critical_damping(k_max, mass):
    """Critical damping ``c_crit = 2·sqrt(k·m)`` (N·s/m) of a mass on the full contact stiffness.

    Args:
        k_max: contact stiffness (N/m).
        mass: moving mass (kg).
    """
    return 2.0 * jnp.sqrt(k_max * mass)
