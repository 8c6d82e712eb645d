"""Low-pressure system components: gear pump, relief valve, filter, air bleed, venturi.

Thesis section 2.5, equations (2.6)–(2.9). The low-pressure side runs at 8–12 bar, so all
fluid properties are constants supplied by the caller (thesis 2.5). SI units throughout:
pressures Pa, lengths m, areas m², density kg/m³, viscosity Pa·s, speeds rad/s, mass flows kg/s.

Orifice flow (thesis (2.6)) ``ṁ = C·A·sqrt(2ρ(p_up − p_down))`` is
:func:`cyclerail.kernels.orifice.mass_flow` (smooth signed square root
:func:`cyclerail.kernels.smooth.signed_sqrt`, laminar linear core below ``dp_width``), and the
filter uses its exact inverse :func:`cyclerail.kernels.orifice.pressure_drop`. No
cavitation/choking cap is applied (``p_vapor=None``): on the low-pressure side the downstream pressures (≥ atmospheric) are far above the
fuel's vapour pressure. The default laminar-core width ``dp_width = 100 Pa`` is chosen well below
the smallest pressure drop of interest on this side (the suction filter's ~1 kPa at nominal flow;
a 1 kPa width would already change its flow by ~15 %).
"""

from __future__ import annotations

import jax.numpy as jnp

from cyclerail.kernels import orifice, smooth

__all__ = [
    "gear_pump_flow",
    "relief_valve_lift",
    "relief_valve_area",
    "relief_valve_flow",
    "filter_outlet_pressure",
    "fixed_orifice_flow",
    "venturi_suction_flow",
]


def _orifice_mass_flow(cd_area, rho, p_up, p_down, dp_width):
    """Thesis (2.6) via :func:`orifice.mass_flow` (no vapour floor), kg/s."""
    return orifice.mass_flow(1.0, cd_area, rho, p_up, p_down, dp_width=dp_width)


def _smooth_clamp(x, upper, width):
    """Smooth clip of ``x`` to [0, upper]: ``ramp(x) − ramp(x − upper)`` (width ``width``, ``smooth.ramp``).

    Evaluated in the mirrored form ``upper − (ramp(upper − x) − ramp(−x))`` for
    ``x > upper/2`` (identical mathematically, via ramp(y) = y + ramp(−y)) so that the
    result never exceeds ``upper`` by rounding and stays monotone next to the stop. Both branches
    are finite everywhere, so the ``where`` is grad-safe.
    """
    low = smooth.ramp(x, width) - smooth.ramp(x - upper, width)
    high = upper - (smooth.ramp(upper - x, width) - smooth.ramp(-x, width))
    return jnp.where(x > 0.5 * upper, high, low)


def gear_pump_flow(omega, displacement, rho, dp, clearance, mu, constant_leak, *, omega_width=10.0):
    """Net delivery of the low-pressure gear pump, thesis (2.7)–(2.8), kg/s.

    ``ṁ = ρ·V·ω/(2π) − ρ·δ³·Δp/(12·μ) − ṁ_c·tanh(ω/ω_w)``

    * (2.7) geometric flow ``ρ·V_LPP·N/60``; here the speed is the SI angular speed ω in rad/s
      (N/60 rev/s = ω/2π), so ``displacement`` is per revolution.
    * (2.8) gear/wall leakage as plane Poiseuille flow with plate length = width (W/L = 1).
      Linear in Δp: it flows back through the gaps for Δp > 0 and forward for Δp < 0, also at
      standstill — a gear pump is no check valve, so the net flow may physically go negative at
      very low speed and high Δp. No clipping is applied.
    * the constant "fluid carried back between the meshing gears" term of the thesis' grey-box
      model. Deviation: it is multiplied by ``tanh(ω/omega_width)`` so that it vanishes with the
      gear motion that causes it (a constant would pump backwards at standstill, which is not
      physical) and stays smooth and odd in ω. With omega_width = 10 rad/s (default) this is
      the thesis' constant to 1e-5 relative above 60 rad/s (≈ 570 rpm, idle) and to 4e-9 above
      100 rad/s. The net flow stays increasing in ω at low speed as long as
      ``constant_leak < ρ·V·omega_width/(2π)`` (5 g/s for 4 cm³/rev and 10 rad/s).

    Args:
        omega: pump shaft speed, rad/s (= engine speed × drive ratio).
        displacement: theoretical displacement per revolution V_LPP, m³/rev.
        rho: fuel density (constant on the LP side), kg/m³.
        dp: pressure rise over the pump p_outlet − p_inlet, Pa.
        clearance: effective gear/wall clearance δ, m (fitted, thesis: by Cummins).
        mu: dynamic viscosity, Pa·s.
        constant_leak: constant back-flow between the gears ṁ_c, kg/s (≥ 0).
        omega_width: speed scale of the smooth fade of ṁ_c at standstill, rad/s.

    Returns:
        Net pump mass flow, kg/s (positive = delivery into the pump outlet).
    """
    geometric = rho * displacement * omega / (2.0 * jnp.pi)
    gap_leak = rho * clearance**3 * dp / (12.0 * mu)
    return geometric - gap_leak - constant_leak * jnp.tanh(omega / omega_width)


def relief_valve_lift(p1, p2, a1, a2, preload, spring_rate, lift_max, width):
    """Lift of the massless spring-loaded relief valve, thesis (2.9), smoothly clipped, m.

    ``lift = (A1·p1 − A2·p2 − pretension)/k`` (Hooke, massless), clipped to [0, lift_max] by the
    smooth clamp ``ramp(x) − ramp(x − lift_max)`` of width ``width`` (evaluated without
    cancellation near the stop): it is inside [0, lift_max], monotone, C∞,
    ≈ width·exp(x/width) below cracking (closed) and
    lift_max − width·exp(−(x − lift_max)/width) against the stop; the error at the two kinks is
    width·ln 2. Recommended width ≈ 1e-3 of lift_max (e.g. 1e-6 m on 1–2 mm).

    Args:
        p1: pressure on the inlet (pump delivery) side, Pa.
        p2: pressure on the outlet (pump suction) side, Pa.
        a1: area on which p1 acts (opening direction), m².
        a2: area on which p2 acts (closing direction), m².
        preload: spring pretension at zero lift, N.
        spring_rate: spring rate k, N/m.
        lift_max: lift at the stop, m.
        width: smoothing width of the clip, m.

    Returns:
        Valve lift in m, in (0, lift_max).
    """
    x = (a1 * p1 - a2 * p2 - preload) / spring_rate
    return _smooth_clamp(x, lift_max, width)


def relief_valve_area(lift, d_seat, n_blend=6.0):
    """Geometric flow area of the relief valve vs lift (replaces the Cummins table), m².

    The thesis takes the effective discharge area from a table supplied by Cummins [25] that is
    not published. Representative replacement: the curtain area ``π·d_seat·lift`` saturating at
    the seat port area ``π·d_seat²/4`` (reached at lift = d_seat/4), blended smoothly by a
    p-norm ``A = A_c/(1 + (A_c/A_port)^n)^(1/n)``: A ≈ A_c at small lift (relative error
    (A_c/A_port)^n/n), → A_port at large lift, 2^(−1/n)·A_port (0.89 for n = 6) at the corner.
    Positive for positive lift, monotone and C∞. Multiply by a discharge coefficient for flow.

    Args:
        lift: valve lift (≥ 0), m.
        d_seat: seat (port) diameter, m.
        n_blend: sharpness of the curtain/port blend (default 6).

    Returns:
        Flow area, m².
    """
    a_curtain = jnp.pi * d_seat * lift
    a_port = 0.25 * jnp.pi * d_seat * d_seat
    r = a_curtain / a_port
    return a_curtain / (1.0 + r**n_blend) ** (1.0 / n_blend)


def relief_valve_flow(p1, p2, a1, a2, preload, spring_rate, lift_max, d_seat, cd, rho, width,
                      *, dp_width=1e2, n_blend=6.0):
    """Mass flow through the LP relief valve from side 1 to side 2, thesis (2.9) + (2.6), kg/s.

    Lift from :func:`relief_valve_lift`, area from :func:`relief_valve_area` (curtain area
    saturating at the port area, the representative replacement of the Cummins lift–area
    table), flow from the orifice equation (2.6) with a smooth signed sqrt (``dp_width``, Pa).
    Below the cracking pressure ``A1·p1 − A2·p2 < pretension`` the lift, and hence the flow,
    vanish like ``width·exp(x/width)`` (closed).

    Args:
        p1, p2: inlet (pump delivery) and outlet (pump suction) pressures, Pa.
        a1, a2, preload, spring_rate, lift_max, width: see :func:`relief_valve_lift`
            (m², m², N, N/m, m, m).
        d_seat: seat diameter, m.
        cd: discharge coefficient, –.
        rho: fuel density, kg/m³.
        dp_width: laminar-core width of the signed sqrt, Pa (default 100 Pa).
        n_blend: curtain/port blend sharpness (default 6).

    Returns:
        Mass flow p1 side → p2 side, kg/s.
    """
    lift = relief_valve_lift(p1, p2, a1, a2, preload, spring_rate, lift_max, width)
    area = relief_valve_area(lift, d_seat, n_blend)
    return _orifice_mass_flow(cd * area, rho, p1, p2, dp_width)


def filter_outlet_pressure(p_in, mdot, cd_area, rho, *, dp_width=1e2):
    """Outlet pressure of the (first) fuel filter from inlet pressure and flow, thesis 2.5/(2.6).

    The thesis' cross-coupling filter model: (2.6) ``ṁ = CA·sqrt(2ρ(p_in − p_out))`` solved for
    p_out. Signed for reverse flow: with ``y = ṁ/(CA·sqrt(2ρ))`` the pressure drop is
    ``p_in − p_out = y·sqrt((y² + sqrt(y⁴ + 4w²))/2)``, the exact inverse of the smooth orifice
    ``y = Δp/(Δp² + w²)^(1/4)`` of :func:`orifice.mass_flow` (``w = dp_width``), computed by
    :func:`orifice.pressure_drop`, so the filter is consistent with the orifices of the model. For |Δp| ≫ w it is the printed
    ``ṁ|ṁ|/(2ρ(CA)²)``; it is odd in ṁ (reverse flow raises the outlet pressure) and C∞.

    Args:
        p_in: filter inlet pressure, Pa.
        mdot: mass flow through the filter, inlet → outlet, kg/s.
        cd_area: effective flow area C·A of the filter, m².
        rho: fuel density, kg/m³.
        dp_width: laminar-core width of the smooth orifice law, Pa (> 0; default 100 Pa).

    Returns:
        Outlet pressure, Pa.
    """
    return p_in - orifice.pressure_drop(mdot, 1.0, cd_area, rho, dp_width=dp_width)


def fixed_orifice_flow(cd, diameter, rho, p_up, p_down, *, dp_width=1e2):
    """Fixed-geometry restriction, thesis 2.5 with (2.6): air-bleed orifice and venturi, kg/s.

    ``ṁ = C·(π d²/4)·sqrt(2ρ(p_up − p_down))`` with a smooth signed sqrt. The thesis models both
    the air-bleed orifice (before the IMV → tank) and the venturi as such restrictions
    discharging to atmospheric pressure, with C ≈ 0.6 (orifice plate with a hole small compared
    to the adjacent pipe) and the hole diameter as the physical dimension.

    Args:
        cd: discharge coefficient, – (thesis: ≈ 0.6).
        diameter: hole diameter, m.
        rho: fuel density, kg/m³.
        p_up: upstream pressure, Pa.
        p_down: downstream pressure (tank / atmosphere), Pa.
        dp_width: laminar-core width of the signed sqrt, Pa (default 100 Pa).

    Returns:
        Mass flow up → down, kg/s (negative for reverse flow).
    """
    area = 0.25 * jnp.pi * diameter * diameter
    return _orifice_mass_flow(cd * area, rho, p_up, p_down, dp_width)


def venturi_suction_flow(cd, diameter, rho, p_after_imv, p_tank, mdot_air_bleed=0.0, *,
                         suction_gain=0.0, p_floor=1e3, p_ramp=2e4, dp_width=1e2, one_way=True):
    """Flow sucked from the after-IMV volume to the tank by the venturi, thesis 1.1.1 / 2.5, kg/s.

    Thesis model (default): a fixed restriction from the after-IMV volume to the tank, (2.6)
    "discharging to atmospheric pressure" (C ≈ 0.6) — so the venturi drains the fuel that leaks
    past a closed IMV while that volume is above tank pressure.

    **One way** (``one_way=True``, the default): the venturi only ever takes fuel out of the
    after-IMV volume (thesis 1.1.1: it "sucks a small amount of fuel from the volume after the
    IMV ... returning it to the fuel tank"); (2.6) has no reverse branch. With the volume below
    tank pressure — a starved pump that pulls its gallery toward the vapour pressure, as the
    mean-value model's choked ICV does at every IMV-limited point — the flow is 0, not a flow
    from the return line into the gallery. The pressure drop enters the signed-sqrt orifice
    through :func:`cyclerail.kernels.smooth.positive_part` of width ``dp_width`` (C¹, exactly 0
    at and below tank pressure, exactly the two-way restriction one width above it). ``one_way=False`` is the
    signed restriction used before 2026-12-21, which let a gallery below tank pressure draw
    fuel backwards through the venturi: up to 2.4 g/s into the gallery at 29 of the 31 training points
    with the then shipped mean-value calibration (d = 0.64 mm), 22 % of the HPP inlet at case 1,
    a bypass of the IMV that the fit had learned to use.

    Optional representative extension (off by default, ``suction_gain = 0``): a jet-pump
    entrainment term proportional to the primary (air-bleed) flow,
    ``suction_gain·ṁ_bleed·smoothstep((p_after_imv − p_floor)/p_ramp)``, which can also pull
    the after-IMV volume below tank pressure. The smoothstep fades the entrainment to exactly 0
    as the volume approaches ``p_floor`` (≈ the vapour pressure), so the suction cannot drive
    the volume's pressure to non-physical values; it is C¹. Not in the thesis.

    Args:
        cd: discharge coefficient of the venturi restriction, – (thesis ≈ 0.6).
        diameter: venturi restriction diameter, m.
        rho: fuel density, kg/m³.
        p_after_imv: pressure of the volume after the IMV (HPP inlet gallery), Pa.
        p_tank: tank (atmospheric) pressure, Pa.
        mdot_air_bleed: primary (air-bleed) mass flow, kg/s (used only if suction_gain ≠ 0).
        suction_gain: entrained mass flow per unit primary mass flow, – (default 0: off).
        p_floor: pressure at which the entrainment has faded to 0, Pa (default 1 kPa).
        p_ramp: pressure span of the fade, Pa (default 20 kPa).
        dp_width: laminar-core width of the signed sqrt, Pa (default 100 Pa); also the width of
            the one-way blend.
        one_way: no reverse flow (default True, see above).

    Returns:
        Mass flow from the after-IMV volume to the tank, kg/s (≥ 0 with ``one_way``).
    """
    p_up = p_tank + smooth.positive_part(p_after_imv - p_tank, dp_width) if one_way else p_after_imv
    restriction = fixed_orifice_flow(cd, diameter, rho, p_up, p_tank, dp_width=dp_width)
    fade = smooth.smoothstep01((p_after_imv - p_floor) / p_ramp)
    return restriction + suction_gain * mdot_air_bleed * fade
