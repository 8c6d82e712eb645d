"""Inlet check valve (ICV) of the high-pressure pump: flat disc on a bore, thesis (2.10)–(2.16).

Geometry (thesis Fig. 2.4): a flat disc closes a bore of diameter ``D_bore`` through which a rod
(diameter ``D_rod``) passes; the flow passes the annulus ``π(D_bore² − D_rod²)/4`` (the throat)
and then the cylindrical curtain ``π·D_bore·lift`` between the bore edge and the lifted disc.

Sign conventions (for the assembler)
------------------------------------
* ``lift`` (m) ≥ 0 open; lift < 0 is penetration into the seat (contact model,
  :mod:`cyclerail.kernels.contact` with ``penetration = −lift``); the flow area is exactly 0 for
  ``lift ≤ 0``.
* ``p1`` = inlet side (low-pressure gallery, upstream), ``p2`` = pumping chamber (downstream).
* Force positive in the OPENING direction (lift increasing); mass flow positive from inlet into
  the chamber (reverse flow, chamber → gallery, while the valve is still open, is negative).

Smoothing: one lift width ``width`` (m), default 1e-7 m on a lift of ~3e-4 m. The lift enters
through the exact-outside-the-band C¹ floor :func:`smooth.positive_part`, the min of curtain and
throat is a log-sum-exp min of width ``π·D_bore·width`` (area), i.e. the equivalent of
``width`` in lift: the area is below the hard min by at most ``π·D_bore·width·ln 2`` (at the
critical lift) and equal to it to ~exp(−Δ/width) away from it.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import orifice, smooth

__all__ = [
    "pressure_force",
    "critical_lift",
    "throat_area",
    "curtain_area",
    "geometric_area",
    "hydraulic_diameter",
    "mass_flow",
    "LIFT_WIDTH",
]

LIFT_WIDTH = 1e-7  # m


def pressure_force(p1, p2, d_bore, d_rod):
    """Net pressure force on the ICV disc (N, positive = opening): thesis (2.11).

    ``F = p1·π(D_bore² − D_rod²)/4 − p2·π·D_bore²/4``: the inlet pressure acts on the annulus
    around the rod, the chamber pressure on the whole disc ("the outlet side pressure, p2, is
    assumed to be the only pressure acting in the area between the valve and the seat"). At
    equal pressures the net force ``−p·π D_rod²/4`` closes the valve.

    Args:
        p1: inlet (gallery) pressure (Pa).
        p2: pumping-chamber pressure (Pa).
        d_bore: bore diameter (m).
        d_rod: rod diameter (m).
    Returns:
        force (N).
    """
    return 0.25 * jnp.pi * (p1 * (d_bore * d_bore - d_rod * d_rod) - p2 * d_bore * d_bore)


def throat_area(d_bore, d_rod):
    """Throat (annulus) area ``π(D_bore² − D_rod²)/4`` (m²): thesis (2.13), right-hand side."""
    return 0.25 * jnp.pi * (d_bore * d_bore - d_rod * d_rod)


def curtain_area(lift, d_bore):
    """Curtain area ``π·D_bore·lift`` (m²): thesis (2.13), left-hand side (no clamp here)."""
    return jnp.pi * d_bore * lift


def critical_lift(d_bore, d_rod):
    """Lift at which curtain = throat, ``(D_bore² − D_rod²)/(4 D_bore)`` (m): thesis (2.13)."""
    return (d_bore * d_bore - d_rod * d_rod) / (4.0 * d_bore)


def geometric_area(lift, d_bore, d_rod, width=LIFT_WIDTH):
    """ICV geometric flow area ``min(curtain(lift⁺), throat)`` (m², ≥ 0): thesis (2.13).

    The thesis computes ``min(curtain(lift), curtain(lift_crit))``, which is the same thing.
    Here ``lift⁺ = positive_part(lift, width)`` (exactly 0 for lift ≤ 0, exactly lift for
    lift ≥ width) and the min is :func:`smooth.smooth_min` with area width ``π D_bore width``;
    a final ``max(·, 0)`` removes the ~exp(−A_throat/w) undershoot of the log-sum-exp at
    lift ≤ 0, so the area is exactly 0 for a seated valve.

    Args:
        lift: valve lift (m).
        d_bore, d_rod: bore and rod diameters (m).
        width: lift smoothing width (m), default 1e-7.
    Returns:
        area (m²).
    """
    curtain = curtain_area(smooth.positive_part(lift, width), d_bore)
    a = smooth.smooth_min(curtain, throat_area(d_bore, d_rod), jnp.pi * d_bore * width)
    return jnp.maximum(a, 0.0)


def hydraulic_diameter(lift, width=LIFT_WIDTH):
    """Hydraulic diameter ``D_h = 4A/P_wet = 2·lift`` (m, ≥ 0): thesis (2.16).

    The gap between two parallel plates a distance ``lift`` apart (4A/P_wet of a thin annular
    slot). ``lift⁺ = positive_part(lift, width)``. Not capped at the critical lift (as in the
    thesis; the Cd law saturates anyway).
    """
    return 2.0 * smooth.positive_part(lift, width)


def mass_flow(
    lift,
    p1,
    p2,
    rho,
    mu,
    d_bore,
    d_rod,
    cd_max,
    lam_crit,
    p_vapor=None,
    width=LIFT_WIDTH,
    p_width=orifice.P_WIDTH,
):
    """ICV mass flow, inlet → chamber (kg/s): thesis (2.6) + (2.13)–(2.16).

    ``ṁ = C_d,max tanh(2λ/λ_crit)·A_geom(lift)·sign(Δp)·sqrt(2ρ|Δp|)``,
    ``λ = 2 lift/μ·sqrt(2ρ|Δp|)``, via :func:`orifice.flow_number_mass_flow` (smooth, linear
    near Δp = 0). Choked: the chamber side (downstream) is floored at ``p_vapor`` — the flow does
    not increase when the chamber cavitates (thesis 2.4, 2.6.3); the gallery side likewise for
    reverse flow. Signed: reverse flow is negative.

    Args:
        lift: valve lift (m).
        p1: inlet (gallery) pressure (Pa).
        p2: chamber pressure (Pa).
        rho: density (kg/m³).
        mu: dynamic viscosity (Pa·s).
        d_bore, d_rod: bore and rod diameters (m).
        cd_max: C_d,max (-).
        lam_crit: λ_crit (-).
        p_vapor: vapor pressure (Pa) or None.
        width: lift smoothing (m).
        p_width: vapor-floor smoothing (Pa).
    Returns:
        ṁ (kg/s).
    """
    area = geometric_area(lift, d_bore, d_rod, width)
    d_h = hydraulic_diameter(lift, width)
    return orifice.flow_number_mass_flow(
        area, d_h, rho, mu, p1, p2, cd_max, lam_crit, p_vapor=p_vapor, p_width=p_width
    )
