"""Cavitating pumping chamber, thesis (2.30), and the control-volume law, thesis (2.5).

Thesis (2.30) gives the chamber pressure from the fluid mass ``m`` and the volume ``V``:

* liquid      ``m/V >= rho_L(p_v)``:             ``p`` solves ``rho_L(p) = m/V``  (first line, = (2.5))
* two-phase   ``rho_G(p_v) <= m/V < rho_L(p_v)``: ``p = p_v``                       (third line)
* vapor       ``m/V < rho_G(p_v)``:               ``p = (m/V) R T / M``              (second line)

which is continuous at both branch boundaries. :func:`pressure_from_mass` implements exactly
that (the liquid branch is inverted with ``optimistix.Newton``); it is used for initial
conditions, diagnostics and tests.

For the ODE we need a state that is (a) mass-conserving, (b) well scaled, (c) explicit, i.e. no
root find inside the right-hand side. We use a *generalized pressure* ``q`` with explicit maps
``q -> rho(q)`` and ``q -> p(q)``:

* ``q >= p_v``: ``rho = rho_L(q)``, ``p = q``  (so in the liquid, the state *is* the pressure);
* ``q <  p_v``: ``rho = rho_L(p_v) * exp((q - p_v) / beta_v)``, the liquid law continued with the
  constant bulk modulus ``beta_v = beta_L(p_v)`` (``rho`` is C¹ in ``q``), and
  ``p = max(p_v, ...)`` collapses to ``p_v`` (two-phase) until ``rho`` reaches the saturated vapor
  density, below which ``p = rho R T / M`` (vapor).

The stored mass is *defined* as ``m = rho(q) V``, so the ODE ``dq/dt = (mdot_net - rho dV/dt) /
(rho'(q) V)`` (:func:`state_rate`, which is (2.5) in the liquid) conserves mass to integration
accuracy in every branch, and ``p(q)`` equals :func:`pressure_from_mass` ``(rho(q) V, V)`` by
construction (tested). ``q - p_v`` below the vapor pressure is the volumetric strain of the
vapor pockets times ``beta_v``: a "tension" that the liquid cannot carry.
"""

from __future__ import annotations

import jax.numpy as jnp
import optimistix as optx

from cyclerail.kernels import smooth

R_GAS = 8.314462618  # J/(mol K)


def extended_density(q, rho_liquid_q, p_vapor, rho_liquid_v, beta_v):
    """Density of the chamber contents as a function of the generalized pressure ``q`` (kg/m³).

    ``rho_liquid_q`` must be the liquid density evaluated at ``max(q, p_vapor)`` (the caller
    owns the fluid model); ``rho_liquid_v``, ``beta_v``: liquid density and bulk modulus at
    ``p_vapor``. C¹ at ``q = p_vapor`` because ``d rho_L/dp = rho_L/beta``.
    """
    s = jnp.minimum(q - p_vapor, 0.0) / beta_v
    return jnp.where(q >= p_vapor, rho_liquid_q, rho_liquid_v * jnp.exp(s))


def extended_density_slope(q, rho, beta_liquid_q, p_vapor, beta_v):
    """``d rho / d q`` of :func:`extended_density` (kg/m³/Pa): ``rho/beta`` in both branches."""
    return rho / jnp.where(q >= p_vapor, beta_liquid_q, beta_v)


def pressure_from_state(q, rho, p_vapor, temperature, molar_mass, width):
    """Chamber pressure (Pa) from the generalized pressure ``q`` and density ``rho = rho(q)``.

    thesis (2.30): ``p = q`` (liquid), ``p_v`` (two-phase), ``rho R T / M`` (vapor); the corner at
    ``q = p_v`` is rounded over ``width`` Pa (smooth max, error ≤ width·ln 2) so that the
    right-hand side stays C¹ for the adaptive solver.
    """
    p_gas = rho * R_GAS * temperature / molar_mass
    floor = smooth.smooth_min(p_vapor, p_gas, width)
    return smooth.smooth_max(q, floor, width)


def state_rate(mdot_net, volume, dvolume_dt, rho, drho_dq):
    """``dq/dt`` (Pa/s) from the net inflow (kg/s) and the volume change, thesis (2.5).

    From ``d(rho V)/dt = mdot_net`` with ``rho = rho(q)``: ``dq/dt = (mdot_net - rho dV/dt) /
    (rho'(q) V)``; in the liquid ``rho' = rho/beta`` and this is exactly (2.5).
    """
    return (mdot_net - rho * dvolume_dt) / (drho_dq * volume)


def pressure_from_mass(mass, volume, rho_liquid, p_vapor, temperature, molar_mass,
                       p_max=5e8, rtol=1e-12, atol=1e-3):
    """Thesis (2.30) exactly: chamber pressure (Pa) from fluid mass (kg) and volume (m³).

    ``rho_liquid(p)`` is the liquid equation of state (a callable, e.g. the fluid model's
    compressed density at the chamber temperature). The liquid branch is solved for ``p`` with
    ``optimistix.Newton`` on ``rho_liquid(p) - m/V`` (bracketed to ``[p_vapor, p_max]``);
    the two-phase branch returns ``p_vapor``; the vapor branch the ideal gas law.
    Works on scalars; ``jax.vmap`` it for arrays.
    """
    rho = mass / volume
    rho_lv = rho_liquid(p_vapor)
    rho_gv = p_vapor * molar_mass / (R_GAS * temperature)

    def fn(p, _):
        return rho_liquid(p) - rho

    sol = optx.root_find(
        fn, optx.Newton(rtol=rtol, atol=atol), jnp.asarray(1e7, dtype=jnp.result_type(float)),
        options={"lower": p_vapor, "upper": p_max}, throw=False, max_steps=64,
    )
    p_liq = jnp.clip(sol.value, p_vapor, p_max)
    p_gas = rho * R_GAS * temperature / molar_mass
    return jnp.where(rho >= rho_lv, p_liq, jnp.where(rho >= rho_gv, p_vapor, p_gas))
