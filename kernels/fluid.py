"""Fluid properties of the test fluid (ISO 4113), thesis section 2.2, equations (2.1)-(2.4).

Pure jnp functions, SI units in and out (p in Pa, T in K, ρ in kg/m³, μ in Pa·s), safe under
``jit``/``vmap``/``grad``; scalars and arrays broadcast elementwise.

* :func:`kolade_density` — equation of state of Kolade et al., thesis (2.1);
* :func:`bulk_modulus` — isothermal bulk modulus ρ/(∂ρ/∂p)_T, thesis (2.2), by autodiff of (2.1);
* :func:`viscosity` — dynamic viscosity (Andrade/Vogel in T × Barus in p; the thesis used a
  table from its ref. [3], which is not public);
* :func:`vapor_pressure` — thesis (2.3);
* :func:`isentropic_temperature_rise` — thesis (2.4), written about a reference pressure;
* :func:`vapor_density` — ideal gas, used by the cavitating chamber of thesis (2.30).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cyclerail.kernels.smooth import positive_guard

#: Universal gas constant, J/(mol K) (CODATA 2018, exact).
R_GAS = 8.314462618

#: Floor (Pa) of the positivity guard on the base ``p + a1 T + a2`` of (2.1) (the identity above
#: 2e5 Pa). For the shipped coefficients the base is ≳ 6e7 Pa over 0 < p ≤ 4000 bar,
#: 273 ≤ T ≤ 420 K.
KOLADE_BASE_WIDTH_PA = 1.0e5

#: Floor (K) of the positivity guard on T in (2.1) and in the viscosity law
#: (:func:`~cyclerail.kernels.smooth.positive_guard`: the identity for T ≥ 2 K); it only prevents
#: NaN for nonsensical (non-positive) temperatures.
TEMPERATURE_GUARD_WIDTH_K = 1.0


def _positive_T(T):
    # exactly T for T >= 2 K; >= 1 K always (no NaN in T**a5, sqrt)
    return positive_guard(jnp.asarray(T, dtype=float), TEMPERATURE_GUARD_WIDTH_K)


def kolade_density(p, T, a):
    """Liquid density ρ(p, T) of Kolade et al., thesis (2.1), kg/m³.

    ``ρ = a0 + (p + a1·T + a2)^(a3+1) / (a3+1) + p·(a4·T^a5 + a6) + a7·√T``

    Unit convention (the printed equation fixes no units; here it is evaluated **in plain SI**):
    ``p`` in Pa (absolute), ``T`` in K, ``ρ`` in kg/m³. The coefficients therefore carry the
    units a0 [kg/m³], a1 [Pa/K], a2 [Pa], a3 [-], a4 [kg/(m³ Pa K^a5)], a5 [-],
    a6 [kg/(m³ Pa)], a7 [kg/(m³ K^½)]; the power term has no free amplitude, so its magnitude
    depends on the pressure unit — coefficients fitted with another unit (bar, MPa) are NOT
    interchangeable with these. The shipped set is fitted by ``cyclerail.fitting.fluid_fit``.

    Args:
        p: pressure, Pa (absolute). Valid fit range 1-3000 bar; finite for any real p.
        T: temperature, K (fit range 293-393 K).
        a: array of the 8 coefficients a0..a7 (SI convention above).

    Returns:
        density, kg/m³.

    Guard (deviation from the printed formula, only outside the physical range): the base
    ``x = p + a1·T + a2`` is replaced by ``positive_guard(x, w)`` with ``w = 1e5 Pa``, which is
    ≥ w > 0, so the power of a non-positive number (NaN/inf value or gradient) can never occur;
    it is exactly ``x`` for ``x ≥ 2w``, and for the shipped coefficients x > 5e7 Pa over
    0 < p ≤ 4000 bar, 273 ≤ T ≤ 420 K. Below p ≈ -a1·T - a2
    (≈ -1300 bar, unphysical) the power term freezes and β loses its meaning.
    ``T`` is guarded the same way (``positive_guard(T, 1 K)``) for ``T**a5`` and ``√T``.
    """
    a = jnp.asarray(a, dtype=float)
    p = jnp.asarray(p, dtype=float)
    T = _positive_T(T)
    w = KOLADE_BASE_WIDTH_PA
    base = positive_guard(p + a[1] * T + a[2], w)  # >= w > 0, exactly the base above 2w
    s = a[3] + 1.0
    return a[0] + base**s / s + p * (a[4] * T ** a[5] + a[6]) + a[7] * jnp.sqrt(T)


def kolade_density_derivative(p, T, a):
    """``(ρ, (∂ρ/∂p)_T)`` of thesis (2.1) by forward-mode autodiff; kg/m³ and kg/(m³ Pa).

    Arguments as :func:`kolade_density`; ``p`` and ``T`` are broadcast against each other.
    """
    p = jnp.asarray(p, dtype=float)
    T = jnp.asarray(T, dtype=float)
    p, T = jnp.broadcast_arrays(p, T)
    return jax.jvp(lambda q: kolade_density(q, T, a), (p,), (jnp.ones_like(p),))


def bulk_modulus(p, T, a):
    """Isothermal (tangent) bulk modulus β = ρ / (∂ρ/∂p)_T, thesis (2.2), Pa.

    The derivative is the exact autodiff derivative of (2.1) (:func:`kolade_density`), not a
    separate fit. Thesis (2.2) writes ``ρ0 (∂p/∂ρ)_T`` with ρ0 the local density (appendix A);
    we use the local ρ(p, T), i.e. the tangent modulus ``-V (∂p/∂V)_T``.

    Args:
        p: pressure, Pa. T: temperature, K. a: the 8 Kolade coefficients (SI, see
        :func:`kolade_density`).

    Returns:
        bulk modulus, Pa (≈1.5 GPa at 1 bar, 40 °C for ISO 4113).
    """
    rho, drho_dp = kolade_density_derivative(p, T, a)
    return rho / drho_dp


def viscosity(p, T, mu_ref, T_ref, vogel_B, vogel_C, alpha_p, p_ref):
    """Dynamic viscosity μ(p, T), Pa·s: Vogel (Andrade for C = 0) in T times Barus in p.

    ``μ = μ_ref · exp(B/(T - C) - B/(T_ref - C)) · exp(α_p · (p - p_ref))``

    The thesis (section 2.2) takes μ(p, T) from a table of its ref. [3], which is not public; this
    smooth (C∞) correlation replaces it. Barus' exponential overestimates μ above ≈1500 bar for
    hydrocarbons; with α_p ≈ 1.2e-8 1/Pa the factor is ≈11 at 2000 bar.

    Args:
        p: pressure, Pa. T: temperature, K.
        mu_ref: dynamic viscosity at (p_ref, T_ref), Pa·s.
        T_ref: reference temperature, K.
        vogel_B: Vogel/Andrade temperature coefficient, K.
        vogel_C: Vogel temperature offset, K (0 → Andrade ``ln μ = A + B/T``); T - C is
            guarded positive (``positive_guard``, 1 K floor), exact for T - C ≥ 2 K.
        alpha_p: Barus pressure-viscosity coefficient, 1/Pa.
        p_ref: reference pressure, Pa.

    Returns:
        dynamic viscosity, Pa·s.
    """
    p = jnp.asarray(p, dtype=float)
    dT = _positive_T(jnp.asarray(T, dtype=float) - vogel_C)
    dT_ref = _positive_T(jnp.asarray(T_ref, dtype=float) - vogel_C)
    return mu_ref * jnp.exp(vogel_B / dT - vogel_B / dT_ref + alpha_p * (p - p_ref))


def vapor_pressure(T, c1, c2):
    """Vapor pressure ``p_v = C1 · exp(C2 / T)``, thesis (2.3), Pa.

    Args:
        T: temperature, K (guarded positive, exact for T ≥ 2 K).
        c1: pre-factor C1, Pa.
        c2: exponent coefficient C2, K (negative: C2 = -ΔH_vap/R in the Clausius-Clapeyron
            reading of (2.3)).

    Returns:
        vapor pressure, Pa.
    """
    return c1 * jnp.exp(c2 / _positive_T(T))


def isentropic_temperature_rise(p, p_ref, b1, b2):
    """Isentropic temperature rise ``ΔT = b1·(p - p_ref) + b2·(p - p_ref)²``, thesis (2.4), K.

    Deviation from the printed ``T(p) = a2 p² + a1 p``: the polynomial is written in the pressure
    rise ``p - p_ref`` above the initial (reference) pressure, so that ΔT(p_ref) = 0 exactly, as
    the text describes ("increase ... from an initial pressure to the final pressure p"); the
    coefficients are renamed b1, b2 to avoid a clash with the a0..a7 of (2.1).

    Args:
        p: final pressure, Pa. p_ref: initial (reference) pressure, Pa.
        b1: linear coefficient, K/Pa. b2: quadratic coefficient, K/Pa².

    Returns:
        temperature rise, K (negative for p < p_ref).
    """
    dp = jnp.asarray(p, dtype=float) - p_ref
    return dp * (b1 + b2 * dp)


def vapor_density(p, T, molar_mass):
    """Ideal-gas vapor density ``ρ_v = p·M / (R·T)``, kg/m³ (gas branch of thesis (2.30)).

    Args:
        p: pressure, Pa. T: temperature, K (guarded positive).
        molar_mass: mean molar mass of the vapor, kg/mol.

    Returns:
        vapor density, kg/m³.
    """
    return jnp.asarray(p, dtype=float) * molar_mass / (R_GAS * _positive_T(T))
