r"""Outlet check valve (OCV) of the high-pressure pump: double-conical poppet on a conical seat,
thesis (2.17)–(2.29).

Geometry (thesis Fig. 2.6, worked out here because the thesis only prints the result)
------------------------------------------------------------------------------------
Axisymmetric, lengths in m, angles in rad, all half-angles measured from the valve axis.

* The SEAT is a cone of half-angle σ, from the bore (diameter ``D_bore``, its lower edge ``E``)
  widening upwards. The POPPET has a lower cone of half-angle α that dips into the bore and,
  above it, an edge of diameter ``D_cone`` (the "lowest part of the upper cone") that rests on
  the seat. With ``α > σ`` the poppet touches the seat only on the circle ``D_cone`` and leaves a
  wedge gap that is widest at the bore edge: the perpendicular distance from ``E`` to the lower
  poppet cone when seated is (2.22)
  ``S0 = (D_cone − D_bore)/(2 tan σ)·(tan α − tan σ)·cos α`` (axial seat height × radial gap at
  ``E`` × cos α). Lifting the poppet by ``lift`` moves its lower cone away from ``E`` by
  ``lift·sin α`` (normal component), and the poppet edge away from the seat by ``lift·sin σ``.
* A flow section spanning a circle of radius ``R`` (the fixed edge) and a cone of half-angle γ at
  perpendicular distance ``h`` is a frustum whose generatrix leaves the edge at an angle β from
  the perpendicular; its length is ``h/cos β`` and its far end lies ``h tan β`` along the cone
  from the foot of the perpendicular. Its area is ``π·(mean diameter)·(length)``:
  ``A(β) = π h sqrt(1+t²)·(2R + κh − h sin γ·t)``, ``t = tan β``, with κ = −cos α for A1
  (edge E, inner lower poppet cone: the foot lies ``h cos α`` radially inwards; β towards the
  cone tip) and κ = +cos σ for A2 (poppet edge, outer seat cone: the foot lies ``h cos σ``
  outwards; β down the seat). The flow section is the SMALLEST such frustum:
  ``dA/dt = 0 ⇔ 2b t² − a t + b = 0`` with ``a = 2R + κh``, ``b = h sin γ``, whose smaller root
  (the minimum; the larger is a maximum) is ``t = M − sqrt(M² − 1/2)``, ``M = a/(4b)``. With
  R = D_bore/2, h = lift sin α + S0 this is exactly (2.19)–(2.21); with R = D_cone/2,
  h = lift sin σ it is exactly (2.23)–(2.25) (using ``sin α (1/tan²α + 1) = 1/sin α``). So the
  printed equations are correct; they are evaluated here in the algebraically identical,
  division-free form ``t = 2b/(a + sqrt(a² − 8b²))``, finite at lift = 0 (where M → ∞, t → 0).
  A brute-force minimisation over β in the tests confirms the minimum-section reading.

Where the formulas leave their domain, and what is done there
-------------------------------------------------------------
* ``M² ≥ 1/2 ⇔ a ≥ 2√2 b ⇔ h ≤ h_dom = 2R/(2√2 sin γ − κ)``. Beyond h_dom the frustum family
  has no interior minimum (tanβ complex), and for A1 the bracket of (2.19) eventually turns
  negative (the generatrix would cross the axis).
* A1 (κ = −cos α) has its maximum inside the domain iff ``tan²α ≤ 1/2`` (α ≤ 35.26°): there
  ``t = tan α`` (β = α: a horizontal section), ``h = D_bore cos α/2``, the far end is ON THE AXIS
  and ``A1 = π D_bore²/4`` EXACTLY — the section has become the full bore disc, i.e. the poppet
  tip has reached the bore plane and the throat takes over. For α > 35.26° A1 increases up to
  h_dom, where ``A1(h_dom) = (3√3/2)·π D_bore² sin α/(cos α + 2√2 sin α)² ≥ π D_bore²/4``
  (equality only at tan α = 1/√2). So in both cases A1 reaches the throat area inside its valid,
  increasing range; beyond that point it only has to stay ≥ the throat.
* A2 (κ = +cos σ) has no interior maximum; it is increasing up to h_dom (which only exists for
  tan σ > 1/(2√2)), where ``A2 ≥ 0.325 π D_cone² > A_throat`` (since D_cone ≥ D_bore).
* Hence each area is evaluated at ``min(h, h_end)`` with ``h_end`` = the A1 peak or
  ``(1 − 1e-6)·h_dom`` (whichever comes first; 1e-6 keeps sqrt(a² − 8b²) away from 0) and is
  continued beyond h_end by ``A'(h_end)·(h − h_end) + π·2R·positive_part(h − h_end, width)``:
  value and slope match (C¹), monotone increasing, finite for every lift ≥ 0, and only ever
  above the throat, where (2.17)'s min discards it. ``sqrt(a² − 8b²)`` is additionally guarded by
  a double ``where``.

Further conventions
-------------------
* ``lift`` (m) ≥ 0 open, lift < 0 = penetration into the seat (contact model with
  penetration = −lift); the flow area is exactly 0 for lift ≤ 0 because A2(0) = 0.
* ``p1`` = pumping chamber (upstream), ``p2`` = pump outlet; force positive = OPENING; mass flow
  positive chamber → outlet.
* The model needs ``α ≥ σ`` (so S0 ≥ 0: contact on D_cone). For σ > α the printed S0 is
  negative (the poppet would first touch at the bore edge); h1 is then floored at 0, which keeps
  everything finite but is not a model of that geometry.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import optimistix as optx

from . import orifice, smooth

__all__ = [
    "throat_area",
    "seat_offset",
    "area_a1",
    "area_a2",
    "geometric_area",
    "critical_lift",
    "hydraulic_diameter",
    "q_factor",
    "pressure_force",
    "opening_pressure",
    "mass_flow",
    "LIFT_WIDTH",
]

LIFT_WIDTH = 1e-7  # m
_SQRT8 = 2.0 * math.sqrt(2.0)
_DOMAIN_MARGIN = 1e-6


def _tan_beta(a, b):
    """Smaller root of ``2b t² − a t + b = 0``: ``M − sqrt(M² − 1/2)`` = ``2b/(a + sqrt(a²−8b²))``."""
    disc = a * a - 8.0 * b * b
    ok = disc > 0.0
    root = jnp.where(ok, jnp.sqrt(jnp.where(ok, disc, 1.0)), 0.0)
    return 2.0 * b / (a + root)


def _frustum(h, d0, kappa, s_g):
    """Minimal frustum area and its h-derivative (envelope theorem) at perpendicular gap h."""
    a = d0 + kappa * h
    b = h * s_g
    t = _tan_beta(a, b)
    sec = jnp.sqrt(1.0 + t * t)
    area = jnp.pi * h * sec * (a - b * t)
    slope = jnp.pi * sec * (d0 + 2.0 * h * (kappa - s_g * t))  # ∂A/∂h at fixed optimal t
    return area, slope


def _h_dom(d0, kappa, s_g):
    """Largest gap with a real tan β: ``a = 2√2 b``; 1000·d0 if the domain is unbounded."""
    den = jnp.maximum(_SQRT8 * s_g - kappa, 1e-3)
    return (1.0 - _DOMAIN_MARGIN) * d0 / den


def _continued(h, h_end, d0, kappa, s_g, width):
    """Frustum area at min(h, h_end), continued C¹ and increasing beyond h_end."""
    a_end, slope_end = _frustum(h_end, d0, kappa, s_g)
    area, _ = _frustum(jnp.minimum(h, h_end), d0, kappa, s_g)
    over = h - h_end
    ext = slope_end * jnp.maximum(over, 0.0) + jnp.pi * d0 * smooth.positive_part(over, width)
    return area + ext


def throat_area(d_bore):
    """Throat area ``π D_bore²/4`` (m²): thesis (2.18)."""
    return 0.25 * jnp.pi * d_bore * d_bore


def seat_offset(d_cone, d_bore, alpha, sigma):
    """Seated gap at the bore edge ``S0 = (D_cone − D_bore) cos α/(2 tan σ)·(tan α − tan σ)`` (m):
    thesis (2.22).

    Perpendicular distance from the bore edge to the lower poppet cone with the poppet seated on
    the circle D_cone (see module docstring). ≥ 0 iff α ≥ σ.

    Args:
        d_cone: seat-contact (poppet edge) diameter (m).
        d_bore: bore diameter (m).
        alpha: lower poppet cone half-angle (rad).
        sigma: seat cone half-angle (rad).
    """
    return (d_cone - d_bore) * jnp.cos(alpha) / (2.0 * jnp.tan(sigma)) * (
        jnp.tan(alpha) - jnp.tan(sigma)
    )


def _h_end_a1(d_bore, alpha):
    """End of the valid, increasing range of A1 in gap h: the peak (tan²α ≤ ½) or h_dom."""
    s, c = jnp.sin(alpha), jnp.cos(alpha)
    h_dom = _h_dom(d_bore, -c, s)
    h_peak = jnp.where(jnp.tan(alpha) ** 2 <= 0.5, 0.5 * d_bore * c, h_dom)
    return jnp.minimum(h_peak, h_dom)


def area_a1(lift, d_bore, alpha, s0, width=LIFT_WIDTH):
    """Area A1 between the bore edge and the lower poppet cone (m²): thesis (2.19)–(2.21).

    ``A1 = π D_bore h/cos β1·[1 − h/D_bore·(cos α + sin α tan β1)]``, ``h = lift sin α + S0``,
    ``tan β1 = M1 − sqrt(M1² − ½)`` with
    ``M1 = ¼[D_bore sin α/h·(1/tan²α + 1) − 1/tan α] = (D_bore − h cos α)/(4 h sin α)``,
    evaluated division-free (see module docstring). Valid and increasing up to the A1 peak
    (= π D_bore²/4 exactly, α ≤ 35.26°) or the edge of the real-tanβ domain (α > 35.26°, where
    A1 ≥ π D_bore²/4); continued C¹ and increasing beyond (only matters above the throat).
    ``lift`` is floored at 0 (hard; :func:`geometric_area` applies the C¹ floor first).

    Args:
        lift: poppet lift (m).
        d_bore: bore diameter (m).
        alpha: lower cone half-angle (rad).
        s0: seated gap S0 (m), from :func:`seat_offset`.
        width: width of the C¹ ramp of the continuation (m).
    Returns:
        A1 (m²).
    """
    s = jnp.sin(alpha)
    h = jnp.maximum(s0 + jnp.maximum(lift, 0.0) * s, 0.0)
    return _continued(h, _h_end_a1(d_bore, alpha), d_bore, -jnp.cos(alpha), s, width)


def area_a2(lift, d_cone, sigma, width=LIFT_WIDTH):
    """Area A2 between the poppet edge (D_cone) and the seat cone (m²): thesis (2.23)–(2.25).

    ``A2 = π D_cone h/cos β2·[1 + h/D_cone·(cos σ − sin σ tan β2)]``, ``h = lift sin σ``,
    ``tan β2 = M2 − sqrt(M2² − ½)``,
    ``M2 = ¼[D_cone/lift·(1 + 1/tan²σ) + 1/tan σ] = (D_cone + h cos σ)/(4 h sin σ)``,
    evaluated division-free: ``A2(0) = 0`` with slope ``π D_cone sin σ``. Increasing; continued
    C¹ beyond the real-tanβ domain (exists only for tan σ > 1/(2√2), far above the throat).

    Args:
        lift: poppet lift (m).
        d_cone: seat-contact diameter (m).
        sigma: seat cone half-angle (rad).
        width: width of the C¹ ramp of the continuation (m).
    Returns:
        A2 (m²).
    """
    s, c = jnp.sin(sigma), jnp.cos(sigma)
    h = jnp.maximum(lift, 0.0) * s
    return _continued(h, _h_dom(d_cone, c, s), d_cone, c, s, width)


def geometric_area(lift, d_bore, d_cone, alpha, sigma, width=LIFT_WIDTH):
    """OCV geometric flow area ``min(A1, A2, A_throat)`` (m², ≥ 0): thesis (2.17).

    The lift enters through :func:`smooth.positive_part` (exactly 0 for lift ≤ 0 → A2 = 0 →
    closed), the min is :func:`smooth.smooth_min3` with area width ``π D_bore·width`` (below the
    hard min by at most ``π D_bore width·ln 3``, ~exp(−Δ/w) away from ties), and a final
    ``max(·, 0)`` removes the exponentially small log-sum-exp undershoot at lift ≤ 0.

    Args:
        lift: poppet lift (m).
        d_bore, d_cone: bore and seat-contact diameters (m).
        alpha, sigma: poppet-cone and seat half-angles (rad), α ≥ σ.
        width: lift smoothing (m), default 1e-7.
    Returns:
        area (m²).
    """
    lp = smooth.positive_part(lift, width)
    s0 = seat_offset(d_cone, d_bore, alpha, sigma)
    a1 = area_a1(lp, d_bore, alpha, s0, width)
    a2 = area_a2(lp, d_cone, sigma, width)
    a = smooth.smooth_min3(a1, a2, throat_area(d_bore), jnp.pi * d_bore * width)
    return jnp.maximum(a, 0.0)


def critical_lift(d_bore, d_cone, alpha, sigma, rtol=1e-10, atol=1e-13):
    """Lift (m) at which the (hard) ``min(A1, A2)`` reaches the throat area π D_bore²/4.

    Beyond it :func:`geometric_area` equals the throat (within its smoothing). Found by
    ``optimistix.Bisection`` on the monotone ``min(A1, A2) − A_throat`` (bracket expanded if
    needed); differentiable through optimistix' implicit adjoint where the crossing is
    transversal. Scalar arguments (vmap for arrays).

    Args:
        d_bore, d_cone: bore and seat-contact diameters (m).
        alpha, sigma: half-angles (rad).
        rtol, atol: bisection tolerances (-, m).
    Returns:
        lift_crit (m).
    """
    s0 = seat_offset(d_cone, d_bore, alpha, sigma)
    a_t = throat_area(d_bore)

    def fn(lift, args):
        return jnp.minimum(area_a1(lift, d_bore, alpha, s0), area_a2(lift, d_cone, sigma)) - a_t

    # First guess: where the plain curtain of the poppet edge equals the throat.
    upper = jnp.asarray(2.0 * a_t / (jnp.pi * d_cone * jnp.sin(sigma)), dtype=float)
    sol = optx.root_find(
        fn,
        optx.Bisection(rtol=rtol, atol=atol, expand_if_necessary=True),
        0.5 * upper,
        options=dict(lower=jnp.zeros_like(upper), upper=upper),
        max_steps=512,
    )
    return sol.value


def hydraulic_diameter(lift, alpha, width=LIFT_WIDTH):
    """Hydraulic diameter ``D_h ≈ 2·lift·sin α`` (m, ≥ 0): thesis (2.26) (GT-FUEL approximation).

    Twice the perpendicular gap opened by the lift; ``lift⁺ = positive_part(lift, width)``.
    """
    return 2.0 * smooth.positive_part(lift, width) * jnp.sin(alpha)


def q_factor(lift, lift_set, width=None):
    """Seat-pressure factor ``q = 1 − exp(−3·2 lift/lift_set)`` (-): thesis (2.28).

    0 on the seat, → 1 (0.9975 at lift_set) as the valve opens. Deviation: for lift < 0
    (penetration) the printed formula turns negative; lift is floored at 0 (hard by default: q
    is continuous with a slope jump 0 → 6/lift_set at 0; with ``width`` (m) the C¹ floor
    :func:`smooth.positive_part` is used).

    Args:
        lift: poppet lift (m).
        lift_set: lift of (almost) full seat pressure (m).
        width: None or a C¹ floor width (m).
    """
    lp = jnp.maximum(lift, 0.0) if width is None else smooth.positive_part(lift, width)
    return -jnp.expm1(-6.0 * lp / lift_set)


def pressure_force(p1, p2, lift, d_cone, d_poppet, lift_set, width=None):
    """Net pressure force on the OCV poppet (N, positive = opening): thesis (2.27).

    ``F = (p1 − p2)·π/4·[D_cone² + (D_poppet² − D_cone²)·q(lift)/2]``: the chamber pressure acts
    inside the seat circle, the outlet pressure on the top; the seat annulus between D_cone and
    D_poppet sees the mean (p1 + p2)/2 from below in proportion q (thesis (2.27), second line,
    which is what its first line reduces to).

    Args:
        p1: chamber pressure (Pa).
        p2: outlet pressure (Pa).
        lift: poppet lift (m).
        d_cone: seat-contact diameter (m).
        d_poppet: poppet diameter (m).
        lift_set: see :func:`q_factor` (m).
        width: optional C¹ floor of the lift in q (m).
    """
    q = q_factor(lift, lift_set, width)
    dc2 = d_cone * d_cone
    return (p1 - p2) * 0.25 * jnp.pi * (dc2 + 0.5 * (d_poppet * d_poppet - dc2) * q)


def opening_pressure(spring_force, d_cone, d_poppet, q=1.0):
    """OCV opening pressure ``p_open = 8 F_spring/(π (D_cone² + D_poppet²))`` (Pa): thesis (2.29).

    The Δp at which (2.27) with q = 1 balances the spring; general q:
    ``F/(π D_cone²/4 + π (D_poppet² − D_cone²) q/8)``. Mean-value model:
    ``p_chamber = p_outlet + p_open``.

    Args:
        spring_force: spring force at the lift considered (N).
        d_cone, d_poppet: diameters (m).
        q: seat-pressure factor (-), default 1.
    """
    dc2 = d_cone * d_cone
    return spring_force / (0.25 * jnp.pi * dc2 + 0.125 * jnp.pi * (d_poppet * d_poppet - dc2) * q)


def mass_flow(
    lift,
    p1,
    p2,
    rho,
    mu,
    d_bore,
    d_cone,
    alpha,
    sigma,
    cd_max,
    lam_crit,
    width=LIFT_WIDTH,
    p_vapor=None,
    p_width=orifice.P_WIDTH,
):
    """OCV mass flow chamber → outlet (kg/s): thesis (2.6) + (2.14)–(2.15) + (2.17) + (2.26).

    ``ṁ = C_d,max tanh(2λ/λ_crit)·A_geom(lift)·sign(Δp) sqrt(2ρ|Δp|)``, ``λ = D_h/μ sqrt(2ρ|Δp|)``,
    ``D_h = 2 lift sin α``, via :func:`orifice.flow_number_mass_flow` (exactly 0 at Δp = 0 and
    at lift ≤ 0, linear near Δp = 0). Signed (reverse flow negative); optional vapor floor.

    Args:
        lift: poppet lift (m).
        p1: chamber pressure (Pa).
        p2: outlet pressure (Pa).
        rho: density (kg/m³).
        mu: dynamic viscosity (Pa·s).
        d_bore, d_cone: diameters (m).
        alpha, sigma: half-angles (rad).
        cd_max, lam_crit: Cd law (-).
        width: lift smoothing (m).
        p_vapor: vapor pressure (Pa) or None.
        p_width: vapor-floor smoothing (Pa).
    Returns:
        ṁ (kg/s).
    """
    area = geometric_area(lift, d_bore, d_cone, alpha, sigma, width)
    d_h = hydraulic_diameter(lift, alpha, width)
    return orifice.flow_number_mass_flow(
        area, d_h, rho, mu, p1, p2, cd_max, lam_crit, p_vapor=p_vapor, p_width=p_width
    )
