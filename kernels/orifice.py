"""Orifice flow: thesis (2.6) with choking (section 2.4) and the flow-number discharge
coefficient of GT-FUEL, thesis (2.14)–(2.15).

Conventions
-----------
* Mass flow is signed, in kg/s, positive from ``p_up`` to ``p_down``.
* ``Δp = p_up − p_down`` (Pa). All pressures absolute, in Pa.
* Choked flow (thesis 2.4, text under (2.6)): "if p_downstream drops to the vapor pressure of the
  fluid, the flow through the orifice will not increase with a further decrease in downstream
  pressure". When ``p_vapor`` is given, BOTH pressures are floored smoothly at ``p_vapor``
  (``smooth_max(p, p_vapor, p_width)``) before Δp is formed, so the receiving side of either flow
  direction clamps (forward flow: downstream; reverse flow: upstream) and the kernel stays odd
  under the exchange ``p_up ↔ p_down``. The floor also acts on the sending side, which is
  harmless: a liquid source below its vapor pressure does not exist in the models here.

Two flavours of (2.6):

* :func:`mass_flow` — fixed ``C`` (filters, air-bleed, venturi, rail orifice). The square root is
  :func:`smooth.signed_sqrt` with a laminar core of width ``dp_width`` (Pa), so the flow is C∞
  and exactly 0 at Δp = 0.
* :func:`flow_number_mass_flow` — ``C_d = C_d,max tanh(2λ/λ_crit)`` with the flow number
  ``λ = D_h/μ·sqrt(2ρ|Δp|)``. Then ``ṁ = C_d,max A tanh(k v) v sign(Δp)`` with
  ``v = sqrt(2ρ|Δp|)`` and ``k = 2 D_h/(μ λ_crit)``. Since ``v·tanh(kv) = k v² tanhc(kv)`` with
  ``tanhc(z) = tanh(z)/z`` (smooth, even, ``tanhc(0) = 1``),
  ``ṁ = C_d,max A k 2ρ Δp tanhc(k sqrt(2ρ|Δp|))``: LINEAR in Δp near 0 (slope
  ``4ρ C_d,max A D_h/(μ λ_crit)``, the laminar limit of GT-FUEL's Cd law), exactly 0 at Δp = 0
  and C¹ there (the next term is ∝ Δp·|Δp|). No artificial laminar width is needed. The
  implementation uses that product form, with double-``where`` guards on ``sqrt`` and
  ``tanh(z)/z``, so value and gradient are finite also at Δp = 0, ``A = 0`` and ``D_h = 0``.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import smooth

__all__ = [
    "flow_number",
    "discharge_coefficient",
    "mass_flow",
    "flow_number_mass_flow",
    "pressure_drop",
    "DP_WIDTH",
    "P_WIDTH",
]

DP_WIDTH = 1e3  # Pa; laminar core of the fixed-Cd signed root (0.01 bar, LP Δp ~ 1e5–1e6 Pa)
P_WIDTH = 1e3  # Pa; smoothing of the vapor-pressure floor (p_vapor ~ 1e2–1e4 Pa)


def _safe_sqrt(x):
    """``sqrt(x)`` for ``x > 0``, exactly 0 (with gradient 0) for ``x ≤ 0``: double-where."""
    pos = x > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def _tanhc(z):
    """``tanh(z)/z``, smooth and even, ``= 1`` at 0; Taylor series below ``|z| = 1e-3``."""
    small = jnp.abs(z) < 1e-3
    zs = jnp.where(small, 1.0, z)
    z2 = z * z
    return jnp.where(small, 1.0 - z2 / 3.0 + 2.0 * z2 * z2 / 15.0, jnp.tanh(zs) / zs)


def _choked(p_up, p_down, p_vapor, p_width):
    """Pressures floored smoothly at the vapor pressure (thesis 2.4, choked flow)."""
    if p_vapor is None:
        return p_up, p_down
    return (
        smooth.smooth_max(p_up, p_vapor, p_width),
        smooth.smooth_max(p_down, p_vapor, p_width),
    )


def flow_number(d_h, rho, mu, dp):
    """Flow number ``λ = D_h/μ·sqrt(2ρ|Δp|)`` (-): thesis (2.15).

    A Reynolds number built on the isentropic (Bernoulli) velocity ``sqrt(2|Δp|/ρ)``:
    ``λ = ρ·D_h·sqrt(2|Δp|/ρ)/μ``. ``λ ≥ 0``; at ``Δp = 0`` it is exactly 0 and, by the
    double-``where`` guard, its reported gradient there is 0 (the true one-sided derivative in Δp
    is infinite: λ ∝ sqrt|Δp|). :func:`flow_number_mass_flow` therefore does not differentiate
    through λ but uses the product form that is smooth at Δp = 0.

    Args:
        d_h: hydraulic diameter D_h (m), ≥ 0.
        rho: density ρ (kg/m³).
        mu: dynamic viscosity μ (Pa·s).
        dp: pressure difference p_2 − p_1 (Pa), either sign.
    Returns:
        λ (-).
    """
    return d_h / mu * _safe_sqrt(2.0 * rho * jnp.abs(dp))


def discharge_coefficient(lam, cd_max, lam_crit):
    """``C_d = C_d,max·tanh(2λ/λ_crit)`` (-): thesis (2.14) (GT-FUEL valve Cd law).

    Args:
        lam: flow number λ (-).
        cd_max: turbulent (large-λ) discharge coefficient (-).
        lam_crit: critical flow number λ_crit (-).
    Returns:
        C_d (-).
    """
    return cd_max * jnp.tanh(2.0 * lam / lam_crit)


def mass_flow(cd, area, rho, p_up, p_down, p_vapor=None, dp_width=DP_WIDTH, p_width=P_WIDTH):
    """Signed orifice mass flow ``ṁ = C·A·sqrt(2ρ·Δp)`` (kg/s): thesis (2.6), choked at p_vapor.

    ``sign(Δp)·sqrt(|Δp|)`` is replaced by :func:`smooth.signed_sqrt` (``Δp/(Δp²+w²)^¼``),
    a laminar core below ``dp_width``: exact to relative ``w²/(4Δp²)`` above it, odd, C∞,
    exactly 0 at Δp = 0. Deviation from (2.6): the printed equation has no sign/reverse-flow
    treatment; here flow reverses with Δp.

    Args:
        cd: discharge coefficient C (-).
        area: flow area A (m²), ≥ 0.
        rho: density ρ (kg/m³) (the caller picks the upstream/mean value).
        p_up, p_down: upstream and downstream pressure (Pa).
        p_vapor: vapor pressure (Pa) or None (no choking). Both sides are floored at it.
        dp_width: laminar-core width of the signed root (Pa), default 1e3.
        p_width: smoothing width of the vapor-pressure floor (Pa), default 1e3.
    Returns:
        ṁ (kg/s), positive from up to down.
    """
    pu, pd = _choked(p_up, p_down, p_vapor, p_width)
    return cd * area * jnp.sqrt(2.0 * rho) * smooth.signed_sqrt(pu - pd, dp_width)


def flow_number_mass_flow(
    area, d_h, rho, mu, p_up, p_down, cd_max, lam_crit, p_vapor=None, p_width=P_WIDTH
):
    """Orifice mass flow with the flow-number Cd (kg/s): thesis (2.6) + (2.14) + (2.15).

    ``ṁ = C_d,max·tanh(2λ/λ_crit)·A·sign(Δp)·sqrt(2ρ|Δp|)``, evaluated as
    ``C_d,max·A·k·2ρ·Δp·tanhc(k·sqrt(2ρ|Δp|))`` with ``k = 2 D_h/(μ λ_crit)``: identical for
    Δp ≠ 0, exactly 0 at Δp = 0, linear near 0 (slope ``4ρ C_d,max A D_h/(μ λ_crit)``), C¹,
    odd and monotone increasing in Δp. λ is formed with the (choked) Δp that drives the flow.
    Finite with finite gradients at Δp = 0, ``area = 0`` and ``d_h = 0``
    (``area ≥ 0``, ``d_h ≥ 0`` are the caller's job).

    Args:
        area: geometric flow area A (m²).
        d_h: hydraulic diameter D_h (m).
        rho: density ρ (kg/m³).
        mu: dynamic viscosity μ (Pa·s).
        p_up, p_down: upstream / downstream pressure (Pa).
        cd_max: C_d,max (-).
        lam_crit: λ_crit (-).
        p_vapor: vapor pressure (Pa) or None. Both sides floored at it (choked flow, 2.4).
        p_width: smoothing width of the vapor floor (Pa).
    Returns:
        ṁ (kg/s), positive from up to down.
    """
    pu, pd = _choked(p_up, p_down, p_vapor, p_width)
    dp = pu - pd
    k = 2.0 * d_h / (mu * lam_crit)
    v = _safe_sqrt(2.0 * rho * jnp.abs(dp))
    return cd_max * area * k * 2.0 * rho * dp * _tanhc(k * v)


def pressure_drop(mdot, cd, area, rho, dp_width=None):
    """Signed pressure drop ``Δp = ṁ|ṁ|/(2ρ(C·A)²)`` (Pa): inverse of thesis (2.6).

    Used for the cross-coupling filter model (thesis 2.5: "re-arranging the equation of orifice
    flow, equation (2.6), solving for p_downstream"): ``p_out = p_in − pressure_drop(ṁ, ...)``.

    With ``dp_width=None`` this is the exact inverse of the hard (2.6) (C¹ in ṁ, exactly 0 at 0).
    With ``dp_width = w`` it is the exact inverse of :func:`mass_flow` (no vapor floor) with the
    same laminar core: solving ``y = x/(x²+w²)^¼`` for x gives
    ``x = y·sqrt((y² + sqrt(y⁴ + 4w²))/2)``, ``y = ṁ/(C·A·sqrt(2ρ))`` (C∞).

    Args:
        mdot: mass flow (kg/s), positive in → out.
        cd: discharge coefficient (-).
        area: flow area (m²), > 0.
        rho: density (kg/m³).
        dp_width: None, or the laminar width (Pa) used in :func:`mass_flow`.
    Returns:
        Δp = p_up − p_down (Pa).
    """
    y = mdot / (cd * area * jnp.sqrt(2.0 * rho))
    if dp_width is None:
        return y * jnp.abs(y)
    y2 = y * y
    return y * jnp.sqrt(0.5 * (y2 + jnp.sqrt(y2 * y2 + 4.0 * dp_width * dp_width)))
