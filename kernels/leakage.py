"""Plunger leakage of the high-pressure pump: Poiseuille–Couette flow in the plunger/barrel gap.

Thesis section 2.6.4, equations (2.33)–(2.41) (cycle model). All arguments SI:
pressures Pa, lengths m, velocities m/s, temperatures K (differences), E in Pa, α in 1/K,
density kg/m³, dynamic viscosity Pa·s; mass flows kg/s.

Geometry and sign conventions used throughout
---------------------------------------------
* The pumping chamber is at the TOP end of the plunger/barrel gap, the low-pressure side
  (drain / cam box) at the BOTTOM end. ``position`` is the plunger position above bottom dead
  centre (BDC), so the plunger moves UP (``d position/dt > 0``) on the compression stroke.
* Leakage is positive from the chamber to the low side.
* Couette term: the fluid in the gap is dragged in the direction of the plunger's motion
  relative to the barrel. A plunger moving DOWN (away from the chamber, towards BDC) drags fluid
  out of the chamber end of the gap, i.e. it ADDS to the leakage. The velocity argument is
  therefore ``v_down = -d(position)/dt`` (m/s, positive when the plunger moves towards BDC).
  On the compression (upward) stroke the Couette term pulls fluid back into the chamber and
  reduces the pressure-driven leakage.

All functions are pure ``jnp``, broadcast over arrays and are ``jit``/``vmap``/``grad``-safe;
the non-smooth ``min`` and ``sqrt`` of the printed equations are replaced by the smooth
primitives of :mod:`cyclerail.kernels.smooth` with documented widths.
"""

from __future__ import annotations

import jax.numpy as jnp

from cyclerail.kernels import smooth

__all__ = [
    "leakage_length",
    "elastic_clearance_change",
    "thermal_clearance_change",
    "eccentricity_ratio_squared",
    "eccentricity_ratio",
    "clearance_factor",
    "plunger_leakage_terms",
    "plunger_leakage",
    "gap_viscosity",
]

#: Pressure scale of the Cummins eccentricity fit (2.41): the printed "2E^9" read as 2·10⁹ Pa.
ECCENTRICITY_PRESSURE_SCALE = 2.0e9
#: Velocity (m/s) at which the velocity factor of (2.41) saturates (v²/9 = 1 → |v| = 3 m/s).
ECCENTRICITY_VELOCITY_SCALE = 3.0

_LAME_MODES = ("compliant", "mean", "chamber")


def gap_viscosity(mu_a, mu_b):
    """Viscosity for the Poiseuille term of (2.33) across a gap whose two ends have ``mu_a``, ``mu_b``, Pa·s.

    Thesis (2.33) takes "the mean density between the upstream and downstream pressures" and
    leaves μ open. In the steady Reynolds flow of the gap the flux ``q = −δ³/(12μ(p))·dp/dx`` is
    the same at every axial station, so ``q·L = δ³/12 · ∫dp/μ(p)``: the Poiseuille term takes
    ``μ_eff = Δp / ∫dp/μ``, the pressure-mean of 1/μ, not the mean of μ. With ln μ linear in p
    between the ends — the Barus law of :func:`cyclerail.kernels.fluid.viscosity` at one
    temperature, where it is exact — that is the reciprocal of the logarithmic mean of 1/μ:

        μ_eff = μ_b · L / (1 − e^{−L}),   L = ln(μ_a/μ_b)   (= μ_a μ_b ln(μ_a/μ_b)/(μ_a − μ_b)),

    symmetric in its arguments, between them, and → (μ_a + μ_b)/2 as μ_a → μ_b. Barus with
    α ≈ 1.2e-8 1/Pa at 1500 bar (αΔp = 1.8): μ_eff = 2.16 μ_b, where the arithmetic mean used
    before 2026-12-21 gave 3.52 μ_b (leakage 39 % low for a given clearance); at 2500 bar
    3.16 against 10.5 μ_b (3.3× low). The clearance's own pressure dependence is integrated
    separately (``lame_pressure="compliant"`` of :func:`plunger_leakage`); the product of the two
    means is exact where either the viscosity or the clearance is uniform along the gap.
    Transcendentals: one log and one expm1 (series ``1 + L/2 + L²/12`` for ``|L| < 1e-3``,
    truncation ≤ L⁴/720; a grad-safe double ``where``).
    """
    L = jnp.log(mu_a / mu_b)
    small = jnp.abs(L) < 1e-3
    Ls = jnp.where(small, 1.0, L)
    f = jnp.where(small, 1.0 + L * (0.5 + L / 12.0), Ls / -jnp.expm1(-Ls))
    return mu_b * f


def leakage_length(position, l_min, l_max, width):
    """Leakage (sealing) length of the plunger gap, thesis (2.34): ``L = min(L_max, L_min + pos)``.

    Args:
        position: plunger position above bottom dead centre, m.
        l_min: sealing length at BDC, m.
        l_max: maximum sealing length (barrel length), m.
        width: smoothing width of the ``min``, m. The smooth min under-estimates the hard min by
            at most ``width·ln 2`` at the kink ``position = l_max - l_min``; use ≲ 1e-4 of the
            lengths' scale for a negligible error (e.g. 5e-5 m on L ≈ 20–30 mm: ≤ 0.2 %).

    Returns:
        L in m. Smooth (C∞) replacement of the printed hard ``min``.
    """
    return smooth.smooth_min(l_max, l_min + position, width)


def elastic_clearance_change(p, r_cyl_i, r_cyl_o, e_cyl, nu_cyl, r_plunger, e_plunger, nu_plunger):
    """Elastic change of the radial clearance with pressure (Lamé), thesis (2.35).

    ``Δδ(p) = p·R_ci/E_c·(ν_c + (R_co² + R_ci²)/(R_co² − R_ci²)) − p·R_p/E_p·(ν_p − 1)``

    The first term is the radial displacement of the bore of a thick-walled open cylinder
    (plane stress) under internal pressure ``p`` (hoop stress ``p(R_o²+R_i²)/(R_o²−R_i²)``,
    radial stress ``−p``): the bore GROWS. The second term is the displacement of a solid plunger
    under external pressure ``p`` (``σ_r = σ_θ = −p``, ``u = −p·R_p(1 − ν_p)/E_p``): the plunger
    SHRINKS. Both increase the clearance; since ``ν_p < 1`` the printed ``−(ν_p − 1)`` is
    ``+(1 − ν_p)`` > 0, so the printed signs are physically correct (checked, no correction).
    Linear in ``p``.

    Args:
        p: pressure acting in the gap relative to the pressure at which the nominal clearance is
            defined (≈ ambient), Pa.
        r_cyl_i: bore (inner) radius of the barrel, m.
        r_cyl_o: outer radius of the barrel, m (> r_cyl_i).
        e_cyl: Young's modulus of the barrel, Pa.
        nu_cyl: Poisson ratio of the barrel, –.
        r_plunger: plunger radius, m.
        e_plunger: Young's modulus of the plunger, Pa.
        nu_plunger: Poisson ratio of the plunger, –.

    Returns:
        Clearance change Δδ in m (positive = clearance grows).
    """
    ro2 = r_cyl_o * r_cyl_o
    ri2 = r_cyl_i * r_cyl_i
    bore = p * r_cyl_i / e_cyl * (nu_cyl + (ro2 + ri2) / (ro2 - ri2))
    plunger = -p * r_plunger / e_plunger * (nu_plunger - 1.0)
    return bore + plunger


def thermal_clearance_change(dT, alpha_cyl, r_cyl, alpha_plunger, r_plunger):
    """Thermal change of the radial clearance, thesis (2.36)–(2.37).

    Linear expansion ``ΔR = α·R·ΔT`` (2.36) of the bore and of the plunger at the same
    temperature change gives ``Δδ(T) = (α_cyl·R_cyl − α_plunger·R_plunger)·ΔT`` (2.37).

    Args:
        dT: temperature change from the nominal temperature at which the nominal clearance is
            defined, K. (Thesis: wall temperature = chamber fluid temperature, (2.4).)
        alpha_cyl: linear expansion coefficient of the barrel, 1/K.
        r_cyl: bore radius of the barrel, m.
        alpha_plunger: linear expansion coefficient of the plunger, 1/K.
        r_plunger: plunger radius, m.

    Returns:
        Clearance change in m (positive = clearance grows).
    """
    return (alpha_cyl * r_cyl - alpha_plunger * r_plunger) * dT


def eccentricity_ratio_squared(v_plunger, p, v2_width=0.02):
    """Square of the plunger eccentricity ratio, Cummins' fit thesis (2.41), without the sqrt.

    ``ε² = 1 − min(1, v²/9)·exp(−p/2e9)`` (v in m/s, p in Pa; "2E^9" read as 2·10⁹ Pa).

    Only ε² enters the clearance factor (2.40), so :func:`plunger_leakage` uses this form and
    avoids the square root (and its infinite derivative at ε = 0) altogether.

    Deviations: the hard ``min(1, v²/9)`` is a :func:`smooth.smooth_min` of width ``v2_width``
    (dimensionless, in units of v²/9; 0.02 ≈ 0.03 m/s around |v| = 3 m/s); the result is
    clipped to [0, 1], which is only active for unphysical p < 0 (or by ~e^(−1/v2_width) at v = 0).

    Args:
        v_plunger: plunger velocity relative to the barrel, m/s (sign irrelevant).
        p: pressure, Pa (the thesis' "p": chamber pressure).
        v2_width: smoothing width of the min, dimensionless.

    Returns:
        ε², dimensionless in [0, 1].
    """
    x = v_plunger * v_plunger / (ECCENTRICITY_VELOCITY_SCALE**2)
    s = smooth.smooth_min(1.0, x, v2_width)
    eps2 = 1.0 - s * jnp.exp(-p / ECCENTRICITY_PRESSURE_SCALE)
    return jnp.clip(eps2, 0.0, 1.0)


def eccentricity_ratio(v_plunger, p, v2_width=0.02, eps_floor=1e-3):
    """Plunger eccentricity ratio, thesis (2.41) as printed (Cummins' fit).

    ``ε = sqrt(1 − min(1, v²/9)·exp(−p/2e9))``, v in m/s, p in Pa.

    Discrepancy in the thesis: the text says "higher pressure or higher velocity decreases the
    eccentricity", but the printed formula makes ε DEcrease with |v| (correct w.r.t. the text)
    and INcrease with p (exp(−p/2e9) falls with p). We implement the formula as printed, since
    it is the fitted function from Cummins; at v = 0 the plunger is fully eccentric (ε = 1) at any
    pressure, and at p = 0, |v| ≥ 3 m/s it is concentric (ε = 0).

    Grad-safety: ``min`` → smooth min (see :func:`eccentricity_ratio_squared`); the square root
    is ``sqrt((ε² + eps_floor²)/(1 + eps_floor²))``, which keeps ε(ε²=1) = 1 exactly, floors ε
    at ≈ ``eps_floor`` where the printed value is 0, and has a finite derivative everywhere
    (≤ 1/(2·eps_floor) w.r.t. ε²). Prefer :func:`eccentricity_ratio_squared` where ε² suffices.

    Args:
        v_plunger: plunger velocity, m/s.
        p: pressure, Pa.
        v2_width: smoothing width of the min(1, v²/9), dimensionless (default 0.02).
        eps_floor: floor of ε for grad-safety, dimensionless (default 1e-3).

    Returns:
        ε, dimensionless in [≈eps_floor, 1].
    """
    eps2 = eccentricity_ratio_squared(v_plunger, p, v2_width)
    f2 = eps_floor * eps_floor
    return jnp.sqrt((eps2 + f2) / (1.0 + f2))


def clearance_factor(eps):
    """Eccentricity correction factor of the radial clearance, thesis (2.40).

    ``f = cbrt( (1/2π)∫₀^{2π} (ε cos α + 1)³ dα ) = cbrt(1 + 3ε²/2)``.

    Correction: the printed integrand ``(ε cos α + 1)`` lacks the cube (its mean is exactly 1 for
    every ε); the text ("integrating the cube of the clearance variation ... taking the cube
    root") and the printed right-hand side ``cbrt(1 + 3ε²/2)`` both require the cube, which is
    what is implemented. f³ = 1 + 1.5ε² is also the exact narrow-gap Poiseuille correction of an
    eccentric annulus; at ε = 1, f³ = 2.5 ("about 2.5 times" in the thesis).

    Args:
        eps: eccentricity ratio ε (2.39), dimensionless in [0, 1].

    Returns:
        f, dimensionless in [1, cbrt(2.5)].
    """
    return jnp.cbrt(1.0 + 1.5 * eps * eps)


def _cbrt_1_to_2p5(x):
    """Cube root of ``x`` ∈ [1, 2.5] (the eccentricity factor f³ = 1 + 1.5ε² of (2.40)) to
    rounding, without the transcendental: a quadratic first guess (a Chebyshev fit, relative
    error < 3.2e-3 on the interval) and three Newton steps ``g ← (2g + x/g²)/3`` (the error
    squares each step: 1e-5, 1e-10, 2.2e-16). Multiply-adds and divisions only: XLA:CPU's float64
    ``cbrt`` costs ~20 ns per element, as much as the rest of a quadrature node of the
    mean-value model's leakage. Not accurate outside [1, 2.5] (three fixed steps); the argument
    never leaves it, because ε² is clipped to [0, 1] (:func:`eccentricity_ratio_squared`)."""
    g = 0.65229907 + x * (0.39737239 - 0.04651992 * x)
    for _ in range(3):
        g = (2.0 * g + x / (g * g)) * (1.0 / 3.0)
    return g


def _clearance_at(p, dT, r_plunger, clearance_nominal, r_cyl_o, e_cyl, nu_cyl, e_plunger,
                  nu_plunger, alpha_cyl, alpha_plunger, clearance_width):
    """Local radial clearance δ0 + Δδ(p) + Δδ(T), smoothly kept > 0 (``smooth.ramp``, m)."""
    r_cyl_i = r_plunger + clearance_nominal
    raw = (
        clearance_nominal
        + elastic_clearance_change(p, r_cyl_i, r_cyl_o, e_cyl, nu_cyl, r_plunger, e_plunger,
                                   nu_plunger)
        + thermal_clearance_change(dT, alpha_cyl, r_cyl_i, alpha_plunger, r_plunger)
    )
    return smooth.ramp(raw, clearance_width)


def plunger_leakage_terms(
    p_chamber, p_low, v_down, position, rho, mu, d_plunger, clearance_nominal, dT,
    l_min, l_max, r_cyl_o, e_cyl, nu_cyl, e_plunger, nu_plunger, alpha_cyl, alpha_plunger,
    *, lame_pressure="compliant", eccentric_couette=True, length_width=5e-5,
    clearance_width=1e-8, v2_width=0.02,
):
    """Poiseuille and Couette parts of the plunger leakage, thesis (2.33)–(2.41).

    Same arguments as :func:`plunger_leakage`; returns ``(mdot_poiseuille, mdot_couette)`` in
    kg/s (positive from the chamber to the low side), whose sum is the leakage.
    """
    if lame_pressure not in _LAME_MODES:
        raise ValueError(f"lame_pressure must be one of {_LAME_MODES}, got {lame_pressure!r}")
    r_plunger = 0.5 * d_plunger
    dp = p_chamber - p_low
    length = leakage_length(position, l_min, l_max, length_width)
    geom = (r_plunger, clearance_nominal, r_cyl_o, e_cyl, nu_cyl, e_plunger, nu_plunger,
            alpha_cyl, alpha_plunger, clearance_width)

    # Eccentricity (2.41) at the chamber pressure and plunger speed; only ε² is needed (2.40).
    eps2 = eccentricity_ratio_squared(v_down, p_chamber, v2_width)
    f3 = 1.0 + 1.5 * eps2          # f(ε)³
    f = _cbrt_1_to_2p5(f3)

    p_mean = 0.5 * (p_chamber + p_low)
    if lame_pressure == "chamber":
        d_ch = _clearance_at(p_chamber, dT, *geom)
        delta3 = d_ch**3
        delta_c = d_ch
    elif lame_pressure == "mean":
        d_m = _clearance_at(p_mean, dT, *geom)
        delta3 = d_m**3
        delta_c = d_m
    else:  # "compliant": local Lamé at the local gap pressure, Reynolds flow integrated exactly
        d1 = _clearance_at(p_chamber, dT, *geom)
        d2 = _clearance_at(p_low, dT, *geom)
        delta3 = 0.25 * (d1 + d2) * (d1 * d1 + d2 * d2)
        delta_c = _clearance_at(p_mean, dT, *geom)

    area_coeff = rho * jnp.pi * d_plunger
    mdot_p = area_coeff * f3 * delta3 * dp / (12.0 * mu * length)
    f_c = f if eccentric_couette else 1.0
    mdot_c = area_coeff * f_c * delta_c * 0.5 * v_down
    return mdot_p, mdot_c


def plunger_leakage(
    p_chamber, p_low, v_down, position, rho, mu, d_plunger, clearance_nominal, dT,
    l_min, l_max, r_cyl_o, e_cyl, nu_cyl, e_plunger, nu_plunger, alpha_cyl, alpha_plunger,
    *, lame_pressure="compliant", eccentric_couette=True, length_width=5e-5,
    clearance_width=1e-8, v2_width=0.02,
):
    """Leakage mass flow past the pump plunger (chamber → low side), thesis (2.33)–(2.41).

    Thesis (2.33): ``ṁ = ρ·π·D·δ·(δ²·Δp/(12·μ·L) + v/2)`` with the effective clearance
    ``δ = f(ε)·(δ0 + Δδ(p) + Δδ(T))`` ((2.35)–(2.37), (2.40)–(2.41)) and ``L`` from (2.34).

    Sign convention: positive from the chamber to the low side. ``Δp = p_chamber − p_low``;
    ``v_down = −d(position)/dt`` is the plunger velocity towards BDC, i.e. AWAY from the chamber:
    a plunger moving down drags fluid out of the chamber and adds to the leakage; on the
    compression stroke (plunger up, v_down < 0) the Couette term reduces it. Both terms are
    linear (smooth) in Δp and v, so back-flow into the chamber (p_chamber < p_low during
    filling, or strong upward drag) comes out negative, as it physically is.

    Pressure in the Lamé term (option ``lame_pressure``, a static Python string):

    * ``"compliant"`` (default): each axial station of the gap deforms by Lamé at its LOCAL gap
      pressure, δ(x) = δ_T + k·p(x). With the steady Reynolds flow ``q = −δ³/(12μ)·dp/dx``
      integrated exactly over the gap, ``∫δ³dp = (δ₁⁴ − δ₂⁴)/(4k)``, i.e. the Poiseuille term
      uses ``δ³_eff = (δ₁+δ₂)(δ₁²+δ₂²)/4`` with δ₁ = δ(p_chamber), δ₂ = δ(p_low) (→ δ³ when
      k → 0; no division by k). The Couette term uses δ at the mean gap pressure. Reason: with
      steel barrels the elastic growth k·p reaches several µm at 2000 bar — larger than the
      nominal 1–3 µm — so neither a single end pressure nor the mean is accurate for the δ³ law
      (at kΔp = 6δ₀: "mean" gives 0.64×, "chamber" 3.4× the compliant value). "compliant"
      agrees with "mean" to first order in kΔp/δ.
    * ``"mean"``: δ at the mean gap pressure (p_chamber + p_low)/2 (linear pressure drop) in
      both terms — first-order equivalent of "compliant". Caveat: its Poiseuille term
      INcreases with p_low once k·(p_chamber − 2·p_low) > δ0 (≈ p_chamber > 400 bar for the
      representative steel barrel), an artefact of the approximation; "compliant" is exactly
      monotone (∂ṁ/∂p_chamber ∝ δ₁³ > 0, ∂ṁ/∂p_low ∝ −δ₂³ < 0).
    * ``"chamber"``: δ at the chamber pressure in both terms — as the thesis does.

    Eccentricity: ε from (2.41) at (v_down, p_chamber). As in the thesis, the factor f
    multiplies the clearance in both terms (``eccentric_couette=True``); physically the Couette
    flow of an eccentric annulus depends only on the mean clearance (factor 1), which
    ``eccentric_couette=False`` gives. The Poiseuille factor f³ = 1 + 1.5ε² is exact for a
    narrow eccentric annulus.

    Deviations from the printed equations: smooth min in (2.34) (``length_width``), smooth
    min(1, v²/9) in (2.41) (``v2_width``), the cube in the integrand of (2.40), the clearance kept
    positive by a smooth ramp (``smooth.ramp``) of width ``clearance_width`` (negligible unless a cold, large
    thermal shrink would close the gap), and the pressure choice above. The bore radius used in
    (2.35)/(2.37) is R_plunger + δ0.

    Args:
        p_chamber: pumping-chamber pressure, Pa (absolute; ≈ gauge for the Lamé term).
        p_low: pressure at the low-pressure end of the gap (cam box / drain), Pa.
        v_down: plunger velocity towards BDC (away from the chamber) = −d(position)/dt, m/s.
        position: plunger position above BDC, m.
        rho: fluid density in the gap, kg/m³ — the thesis takes the MEAN of the densities at the
            upstream and downstream pressures; the caller passes that mean.
        mu: dynamic viscosity in the gap, Pa·s.
        d_plunger: plunger diameter D, m.
        clearance_nominal: nominal radial clearance δ0 at zero pressure and nominal temperature, m.
        dT: temperature change from the nominal temperature, K.
        l_min, l_max: sealing length at BDC and maximum sealing length (2.34), m.
        r_cyl_o: outer radius of the barrel, m.
        e_cyl, nu_cyl: Young's modulus (Pa) and Poisson ratio of the barrel.
        e_plunger, nu_plunger: Young's modulus (Pa) and Poisson ratio of the plunger.
        alpha_cyl, alpha_plunger: linear expansion coefficients of barrel and plunger, 1/K.
        lame_pressure: ``"compliant"`` | ``"mean"`` | ``"chamber"`` (static), see above.
        eccentric_couette: apply f(ε) to the Couette term too (thesis) (static bool).
        length_width: smoothing width of (2.34), m (default 5e-5 m).
        clearance_width: ramp width keeping δ > 0, m (default 1e-8 m = 10 nm).
        v2_width: smoothing width of min(1, v²/9) in (2.41), dimensionless (default 0.02).

    Returns:
        Leakage mass flow, kg/s (positive chamber → low side).
    """
    mdot_p, mdot_c = plunger_leakage_terms(
        p_chamber, p_low, v_down, position, rho, mu, d_plunger, clearance_nominal, dT,
        l_min, l_max, r_cyl_o, e_cyl, nu_cyl, e_plunger, nu_plunger, alpha_cyl, alpha_plunger,
        lame_pressure=lame_pressure, eccentric_couette=eccentric_couette,
        length_width=length_width, clearance_width=clearance_width, v2_width=v2_width,
    )
    return mdot_p + mdot_c
