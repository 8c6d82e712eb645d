"""Inlet metering valve (IMV): coil, spool, flow area, discharge, pump filter.

Equations: paper (3)–(8) (the IFAC common-rail paper, section 2.2) and thesis 2.5.3 (the
measured effective-area-versus-current curve, Fig. 2.3, used by the mean-value model).

Sign conventions
----------------
* Spool position ``x`` (m) is measured from the fully OPEN stop: ``x = 0`` open (the spring
  holds it there, thesis 2.5.3), ``x = x_max`` closed. The magnetic force is positive towards
  closing, so more current → larger ``x`` → smaller area (normally-open valve).
* Mass flows are signed, positive from ``p_up`` to ``p_down`` (kg/s).

The paper writes its dynamic equations (3), (5), (8) as Laplace transfer functions; here they are
the equivalent time-domain right-hand sides for an ODE solver (zero initial conditions give
back the transfer functions).
"""

from __future__ import annotations

import interpax
import jax.numpy as jnp

from . import contact, smooth

__all__ = [
    "coil_current_rate",
    "magnetic_force",
    "spool_acceleration",
    "flow_area_from_position",
    "discharge_coefficient",
    "mass_flow",
    "effective_area_from_current",
    "monotone_table_from_increments",
    "pump_flow_filter_rate",
]


# ----------------------------------------------------------------------------- coil and force


def coil_current_rate(current, voltage, resistance, inductance):
    """Coil current rate ``di/dt = (V − R·i)/L`` (A/s): paper (3) in the time domain.

    Paper (3) is ``I(s) = V(s) / (1 + (L/R)·s)`` as printed, which is dimensionally a
    conductance short: the current of an R–L coil is ``I = V/(R·(1 + (L/R)s))``. Corrected here to
    the physical ``L·di/dt = V − R·i`` (steady state ``V/R``, time constant ``L/R``). Also used for
    the HPV coil, paper (12).

    Args:
        current: coil current i (A).
        voltage: applied voltage V (V).
        resistance: coil resistance R (Ω).
        inductance: coil inductance L (H), > 0.
    Returns:
        di/dt (A/s).
    """
    return (voltage - resistance * current) / inductance


def magnetic_force(current, k_e):
    """Electromagnetic force ``F_e = K_e·i`` (N): paper (4).

    Args:
        current: coil current (A).
        k_e: force constant K_eimv (N/A).
    Returns:
        force (N), positive in the closing direction of the IMV (towards ``x_max``).
    """
    return k_e * current


# ----------------------------------------------------------------------------- spool dynamics


def spool_acceleration(
    x,
    v,
    force,
    spring_rate,
    damping,
    mass,
    preload=0.0,
    x_max=None,
    stop_stiffness=0.0,
    stop_depth=1e-6,
    stop_damping=0.0,
    stop_damping_zone=None,
    stop_rate_width=None,
):
    """Spool acceleration ``ẍ`` (m/s²) of ``m·ẍ + ν·ẋ + K·x + F₀ = F (+ stop forces)``: paper (5).

    Paper (5) prints ``x(s) = F(s)/(1 + (ν/K)s + (m/K)s²)``, which is missing a factor ``1/K``
    (position in m from a force in N): corrected to ``x = F/(K + ν s + m s²)``, i.e. the
    time-domain ``m ẍ + ν ẋ + K x = F``. Additions (not in the paper): a spring preload ``F₀``
    (holds the normally-open valve on its open stop until ``F > F₀``, thesis 2.5.3), and optional
    travel stops at ``x = 0`` (open stop) and ``x = x_max`` (closed seat) modelled as soft
    contacts with :func:`contact.contact_force` (thesis (2.12) stiffness ramp, damper acting
    only while approaching, never pulling). Here ν is the paper's *viscous damping
    coefficient* of (5) (N·s/m), not the kinematic viscosity used in (7).

    Args:
        x: spool position from the open stop (m).
        v: spool velocity (m/s).
        force: magnetic force towards closing (N), e.g. :func:`magnetic_force`.
        spring_rate: K, sum of both spring stiffnesses (N/m).
        damping: ν, viscous damping (N·s/m).
        mass: moving mass m (kg).
        preload: spring preload F₀ at ``x = 0`` (N), acting towards open. Default 0.
        x_max: travel (m). ``None`` (static Python value) disables both stops.
        stop_stiffness: full stop stiffness (N/m).
        stop_depth: penetration at which the full stop stiffness is reached (m).
        stop_damping: stop damping (N·s/m).
        stop_damping_zone: gap over which the stop damper ramps in (m); None → ``stop_depth``.
        stop_rate_width: None (hard approach switch of the damper) or a C¹ band (m/s), see
            :func:`contact.contact_force`.
    Returns:
        ẍ (m/s²).
    """
    net = force - spring_rate * x - preload - damping * v
    if x_max is not None:  # static configuration switch, not a traced value
        zone = stop_depth if stop_damping_zone is None else stop_damping_zone
        stop = lambda pen, rate: contact.contact_force(
            pen, rate, stop_stiffness, stop_depth, stop_damping, zone, stop_rate_width
        )
        net = net + stop(-x, -v)  # open stop at 0: penetration −x, pushes towards +x
        net = net - stop(x - x_max, v)  # closed seat at x_max: pushes towards −x
    return net / mass


# ----------------------------------------------------------------------------- areas and flow


def _clamp01(u, width):
    """Monotone C¹ clamp of ``u`` to [0, 1], exact outside two bands of ``width`` inside [0, 1]."""
    return 1.0 - smooth.positive_part(1.0 - smooth.positive_part(u, width), width)


def flow_area_from_position(x, x_max, area_max, width=1e-3):
    """Geometric IMV flow area (m²) from spool position: the ``S_imv(x_imv)`` of paper (6).

    Assumption (the paper gives no port geometry): linear port uncovering by a spool edge,
    normally open (thesis 2.5.3: the spring holds the valve open, current closes it):
    ``S = area_max·(1 − x/x_max)`` clamped to ``[0, area_max]``. The clamp is a monotone C¹ blend
    (:func:`smooth.positive_part`) over a band of ``width·x_max`` at each end, exact elsewhere:
    ``S = area_max`` exactly for ``x ≤ 0``, ``S = 0`` exactly for ``x ≥ x_max``; never negative.

    Args:
        x: spool position from the open stop (m).
        x_max: travel to full closure (m), > 0.
        area_max: fully open area (m²).
        width: relative blend width (dimensionless, fraction of the travel). Default 1e-3.
    Returns:
        area (m²), non-increasing in x.
    """
    return area_max * _clamp01(1.0 - x / x_max, width)


def _tanh_sqrt_ratio(a, k):
    """``tanh(k·√a)/√a`` for ``a ≥ 0`` (→ ``k`` as a → 0), NaN-free value and gradient."""
    z2 = k * k * a
    small = z2 < 1e-8
    a_safe = jnp.where(small, 1.0, a)
    r = jnp.sqrt(a_safe)
    big = jnp.tanh(k * r) / r
    series = k * (1.0 - z2 / 3.0)  # tanh z / z = 1 − z²/3 + O(z⁴)
    return jnp.where(small, series, big)


def _flow_number_gain(h_d, nu, rho, lambda_crit):
    """``k`` such that the tanh argument of paper (7) is ``k·√|Δp|`` (1/√Pa)."""
    return 2.0 * h_d / (nu * lambda_crit) * jnp.sqrt(2.0 / rho)


def discharge_coefficient(h_d, nu, dp, rho, cq_max, lambda_crit):
    """Flow-number discharge coefficient ``C_q = C_qmax·tanh(2λ/λ_crit)``: paper (7), thesis (2.14).

    ``λ = (h_d/ν)·√(2|Δp|/ρ)`` is the flow number (thesis (2.15) writes the same as
    ``(D_h/μ)√(2ρ|Δp|)`` with the dynamic viscosity μ = ρν). Assumption / correction: in (7) the
    paper's ν must be a KINEMATIC viscosity (m²/s) for λ to be dimensionless — the same symbol
    ν_imv is a damping coefficient (N·s/m) in (5); and h_d is a hydraulic diameter in m (the
    paper prints m²). The derivative with respect to Δp is unbounded at Δp = 0 (√|Δp|); there
    the returned gradient is 0 (double-where, no NaN). Use :func:`mass_flow` for the flow, which
    is smooth at Δp = 0.

    Args:
        h_d: hydraulic diameter (m), e.g. twice the opening of a slot.
        nu: kinematic viscosity (m²/s).
        dp: pressure difference (Pa), either sign.
        rho: density (kg/m³).
        cq_max: maximum discharge coefficient (-).
        lambda_crit: critical flow number λ_crit (-).
    Returns:
        C_q (-), in [0, cq_max).
    """
    a = jnp.abs(dp)
    pos = a > 0.0
    r = jnp.where(pos, jnp.sqrt(jnp.where(pos, a, 1.0)), 0.0)
    return cq_max * jnp.tanh(_flow_number_gain(h_d, nu, rho, lambda_crit) * r)


def mass_flow(area, p_up, p_down, rho, h_d, nu, cq_max, lambda_crit):
    """Signed IMV mass flow ``ṁ = ρ·C_q·S·√(2|Δp|/ρ)·sign(Δp)`` (kg/s): paper (6) with (7).

    Paper (6) gives the volume flow Q with the unsigned |Δp|; this returns the mass flow ρQ,
    signed (positive from ``p_up`` to ``p_down``). With the tanh discharge coefficient (7) the
    product is written as ``C_qmax·S·√(2ρ)·Δp·tanh(k√|Δp|)/√|Δp|`` (k from the flow number),
    which is exactly 0 at Δp = 0, linear there (the laminar limit of the tanh law, slope
    ``C_qmax·S·√(2ρ)·k``) and C¹ with finite gradients everywhere — no extra smoothing width is
    needed.

    Args:
        area: flow area S (m²), e.g. :func:`flow_area_from_position`.
        p_up, p_down: upstream and downstream pressures (Pa).
        rho: density (kg/m³).
        h_d: hydraulic diameter (m).
        nu: kinematic viscosity (m²/s).
        cq_max: maximum discharge coefficient (-).
        lambda_crit: critical flow number (-).
    Returns:
        mass flow (kg/s).
    """
    dp = p_up - p_down
    k = _flow_number_gain(h_d, nu, rho, lambda_crit)
    return cq_max * area * jnp.sqrt(2.0 * rho) * dp * _tanh_sqrt_ratio(jnp.abs(dp), k)


# ----------------------------------------------------------------------------- IMV curve


def effective_area_from_current(
    current, currents_table, areas_table, extrapolation="linear", floor_width=None
):
    """Effective IMV flow area ``C_d·A`` (m²) versus coil current (A): thesis 2.5.3, Fig. 2.3.

    Shape-preserving monotone cubic interpolation (interpax ``method="monotonic"``, a PCHIP-type
    C¹ spline that adds no extrema) of a non-increasing table; differentiable with respect to the
    query current AND the table arrays (for calibration; see
    :func:`monotone_table_from_increments`).

    Outside the table (static choice ``extrapolation``):

    * ``"linear"`` (default, as in the thesis, section 4: "linear extrapolation is used"):
      continued with the end slopes of the spline (C¹ joins). Below the first current the area
      keeps growing linearly (with the end slope, ≤ 0); above the last current it decreases
      linearly until it reaches 0.
    * ``"clamp"``: constant end values; the interior then uses interpax ``"monotonic-0"``
      (zero end slopes) so that the join is still C¹.

    The result is passed through the exact C¹ floor :func:`smooth.positive_part` with
    ``floor_width`` (default ``1e-3·areas_table[0]``), so it is never negative; it changes values
    only below ``floor_width`` (by at most ``0.15·floor_width``). For a non-increasing table the
    result is non-increasing in the current everywhere (monotone spline, monotone floor).

    Args:
        current: IMV current (A), any shape.
        currents_table: strictly increasing currents (A), shape (n,), n ≥ 2.
        areas_table: effective areas C_d·A (m²), non-increasing, ≥ 0, shape (n,).
        extrapolation: ``"linear"`` or ``"clamp"`` (static).
        floor_width: width of the non-negativity floor (m²); None → ``1e-3·areas_table[0]``.
    Returns:
        effective area (m²), same shape as ``current``.
    """
    if extrapolation == "linear":
        method = "monotonic"
    elif extrapolation == "clamp":
        method = "monotonic-0"
    else:
        raise ValueError(f"extrapolation must be 'linear' or 'clamp', not {extrapolation!r}")
    current = jnp.asarray(current)
    ct = jnp.asarray(currents_table)
    at = jnp.asarray(areas_table)
    shape = current.shape
    q = jnp.ravel(current)
    c0, c1 = ct[0], ct[-1]
    qc = jnp.clip(q, c0, c1)
    # the knot derivatives once (they depend on the table only); the spline's end slopes ARE
    # the first and last of them (cubic Hermite), so the extrapolation needs no second spline call
    fx = interpax.approx_df(ct, at, method, axis=0)
    a = interpax.interp1d(qc, ct, at, method=method, fx=fx)
    if extrapolation == "linear":
        slope = jnp.where(q < c0, fx[0], fx[-1])
        a = a + slope * (q - qc)  # q − qc is exactly 0 inside the table
    if floor_width is None:
        floor_width = 1e-3 * at[0]
    return smooth.positive_part(a, floor_width).reshape(shape)


def monotone_table_from_increments(a_max, raw_increments):
    """Non-increasing, strictly positive area table from an unconstrained vector (calibration).

    ``table = a_max·exp(−cumsum([0, softplus(raw)]))``: each raw entry sets the relative step
    ``table[k+1]/table[k] = exp(−softplus(raw[k])) ∈ (0, 1)`` (raw → −∞: flat step; raw → +∞:
    the area drops towards 0). Every real vector gives a valid monotone table for
    :func:`effective_area_from_current`, and the map is smooth, so an optimizer can work on
    ``raw`` freely. Steps are relative, suitable for areas spanning orders of magnitude; the last
    value can approach but never equals 0 (the floor of the interpolant makes it ≈0).

    Args:
        a_max: first (largest) table value (m²), > 0.
        raw_increments: unconstrained, shape (n − 1,).
    Returns:
        table (m²), shape (n,), ``table[0] = a_max``, non-increasing, > 0.
    """
    raw = jnp.asarray(raw_increments)
    logdec = jnp.cumsum(smooth.softplus(raw, 1.0))
    logdec = jnp.concatenate([jnp.zeros((1,), dtype=logdec.dtype), logdec])
    return a_max * jnp.exp(-logdec)


# ----------------------------------------------------------------------------- pump dynamics


def pump_flow_filter_rate(q_pump, q_imv, tau):
    """Rate of the filtered pump flow ``dQ_pmp/dt = (Q_imv − Q_pmp)/τ``: paper (8).

    The paper leaves ``G_pmp(s)`` unspecified; the default chosen here for the mean-value model is
    the first-order lag ``G_pmp(s) = 1/(1 + τ s)`` (unit DC gain: in steady state the pump
    delivers what the IMV admits; τ of the order of a pumping period). Works for volume (m³/s)
    or mass (kg/s) flows alike.

    Args:
        q_pump: current filtered pump flow (m³/s or kg/s).
        q_imv: IMV flow (same unit).
        tau: time constant τ (s), > 0.
    Returns:
        dQ_pmp/dt (unit/s).
    """
    return (q_imv - q_pump) / tau
