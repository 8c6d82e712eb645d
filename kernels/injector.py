"""Injector flows: injected, pilot (control) and static leakage: paper (15), thesis 2.7.1 (2.43).

Paper (15) splits the injector's rail outflow into ``F_inj`` (injected), ``F_ctrl`` (control /
pilot-valve flow) and ``F_lkg`` (static leakage). The thesis (2.7.1) models the time-averaged
injected flow as injections per second (2.43) × mass per injection, and the pilot leakage as a
fraction of the injected flow.

Needle-lift shape of one injection (crank-angle-resolved model)
---------------------------------------------------------------
With the command (energising) window ``[t_soe, t_soe + et]``:

* ``t_on = t_soe + delay_open``: hydraulic opening delay, then the lift rises as
  ``S((t − t_on)/ramp_open)`` (``S`` = cubic smoothstep, C¹) to full lift;
* ``t_off = t_soe + et + delay_close``: the needle starts to close from the lift it has reached,
  ``L_c = S((t_off − t_on)/ramp_open)``, and falls as ``L_c·(1 − S((t − t_off)/ramp_close))``.

The lift is continuous for every ``et ≥ 0`` (ballistic injections with ``L_c < 1`` included; it
is identically 0 when ``t_off ≤ t_on``), C¹ except at ``t_off`` in the ballistic case, and within
[0, 1]. Its time integral has the closed form used by :func:`injected_mass_per_injection`, so
the mean-value model and the crank-angle model agree exactly at constant pressure. The times
where the rate shape is not C² are returned by :func:`command_edges` (for diffrax ``jump_ts``).

Sign convention: all flows are mass flows out of the rail (kg/s), ≥ 0.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from . import smooth

__all__ = [
    "needle_lift_fraction",
    "command_edges",
    "injected_mass_flow",
    "injected_mass_per_injection",
    "pilot_window",
    "pilot_edges",
    "pilot_mass_flow",
    "pilot_mass_per_injection",
    "static_leakage",
    "injections_per_second",
    "InjectorFlows",
    "mean_injector_flows",
    "pilot_fraction_flow",
]

_DP_WIDTH = 1e4  # Pa (0.1 bar); one-sided orifice root smoothing on Δp of 1e7–2.5e8 Pa


# ----------------------------------------------------------------------------- lift shape


def _shape(t, t_on, t_off, ramp_up, ramp_down):
    """Normalized lift of one window: rise from t_on over ramp_up, fall from t_off over ramp_down."""
    rise = smooth.smoothstep01((t - t_on) / ramp_up)
    lift_at_close = smooth.smoothstep01((t_off - t_on) / ramp_up)
    fall = 1.0 - smooth.smoothstep01((t - t_off) / ramp_down)
    return jnp.where(t < t_off, rise, lift_at_close * fall)


def _shape_integral(t_on, t_off, ramp_up, ramp_down):
    """Closed-form ``∫ _shape dt`` over all t (s).

    Rise: ``ramp_up·G(s_c)`` with ``s_c = (t_off − t_on)/ramp_up`` and ``G(s) = ∫₀^s S`` =
    ``s³ − s⁴/2`` on [0, 1], ``s − 1/2`` beyond, 0 below. Fall: ``L_c·ramp_down·∫₀¹(1 − S) =
    L_c·ramp_down/2``.
    """
    s = (t_off - t_on) / ramp_up
    # where (not clip/maximum, whose gradient is 1/2 at a tie) keeps G' = S exact at s = 0, 1
    sc = jnp.where(s < 0.0, 0.0, jnp.where(s > 1.0, 1.0, s))
    g = jnp.where(s > 1.0, s - 0.5, sc**3 - 0.5 * sc**4)
    lift_at_close = smooth.smoothstep01(s)
    return ramp_up * g + 0.5 * ramp_down * lift_at_close


def needle_lift_fraction(t, t_soe, et, delay_open, delay_close, ramp_open, ramp_close):
    """Normalized needle lift (0..1) of one injection: the lift shape behind paper (15) F_inj.

    See the module docstring for the shape (opening delay, smoothstep rise, full lift, closing
    delay after the end of energising, smoothstep fall from the lift reached — ballistic
    injections stay continuous). Not an equation of the sources: the paper and the thesis give
    only the time-averaged injected flow.

    Args:
        t: time (s).
        t_soe: start of energising (command edge) (s).
        et: energising time (s), ≥ 0.
        delay_open: hydraulic delay from command start to needle motion (s).
        delay_close: delay from command end to the start of needle closing (s).
        ramp_open, ramp_close: durations of the opening / closing ramps (s), > 0.
    Returns:
        lift fraction (-), in [0, 1].
    """
    t_on = t_soe + delay_open
    t_off = t_soe + et + delay_close
    return _shape(t, t_on, t_off, ramp_open, ramp_close)


def command_edges(t_soe, et, delay_open, delay_close, ramp_open, ramp_close):
    """Sorted times (s) where the needle-lift shape has kinks: for diffrax ``jump_ts``.

    ``[t_on, t_on + ramp_open, t_off, t_off + ramp_close]`` sorted (with ``t_on = t_soe +
    delay_open``, ``t_off = t_soe + et + delay_close``); the second derivative jumps at each, and
    for a ballistic injection the first derivative jumps at ``t_off``. Times at which nothing
    happens (e.g. ``t_on + ramp_open`` of a ballistic injection) are harmless as jump times.

    Returns:
        array (..., 4) of times (s).
    """
    t_on = t_soe + delay_open
    t_off = t_soe + et + delay_close
    t_on, t_off, ramp_open, ramp_close = jnp.broadcast_arrays(t_on, t_off, ramp_open, ramp_close)
    edges = jnp.stack([t_on, t_on + ramp_open, t_off, t_off + ramp_close], axis=-1)
    return jnp.sort(edges, axis=-1)


# ----------------------------------------------------------------------------- orifice root


def _one_sided_root(dp, dp_width):
    """Smooth ``√max(Δp, 0)`` (√Pa): exactly 0 for Δp ≤ 0 (no reverse flow), C¹, finite gradient."""
    return smooth.signed_sqrt(smooth.positive_part(dp, dp_width), dp_width)


# ----------------------------------------------------------------------------- injected flow


def injected_mass_flow(lift_fraction, p_rail, p_cyl, rho, nozzle_area_eff, dp_width=_DP_WIDTH):
    """Injected mass flow ``ṁ = y·(C_d A)·√(2ρ·Δp⁺)`` (kg/s): paper (15) F_inj, orifice (thesis (2.6)).

    The nozzle discharge coefficient is folded into ``nozzle_area_eff``; the lift fraction ``y``
    scales the effective area (needle-seat throttling). One-sided: exactly 0 for
    ``p_rail ≤ p_cyl`` (no reverse flow into the rail), smooth through Δp = 0 with a laminar-like
    core below ``dp_width``. The paper gives volume flows; this returns mass flow.

    Args:
        lift_fraction: normalized needle lift (-), :func:`needle_lift_fraction`.
        p_rail: rail (injector inlet) pressure (Pa).
        p_cyl: cylinder (back) pressure (Pa).
        rho: fuel density at the nozzle (kg/m³).
        nozzle_area_eff: effective nozzle area C_d·A at full lift (m²).
        dp_width: smoothing width of the one-sided root (Pa).
    Returns:
        mass flow (kg/s), ≥ 0.
    """
    return (
        lift_fraction
        * nozzle_area_eff
        * jnp.sqrt(2.0 * rho)
        * _one_sided_root(p_rail - p_cyl, dp_width)
    )


def injected_mass_per_injection(
    et,
    p_rail,
    p_cyl,
    rho,
    nozzle_area_eff,
    delay_open,
    delay_close,
    ramp_open,
    ramp_close,
    dp_width=_DP_WIDTH,
):
    """Mass of one injection at constant pressure (kg), closed form: ∫ :func:`injected_mass_flow` dt.

    Exactly the time integral of ``injected_mass_flow(needle_lift_fraction(t, ...), ...)`` at
    constant pressures (see the module docstring for the lift integral). Non-decreasing in ``et``
    and in ``p_rail``; exactly 0 when ``et + delay_close ≤ delay_open``.

    Args: as :func:`needle_lift_fraction` (s) and :func:`injected_mass_flow` (Pa, kg/m³, m²).
    Returns:
        mass per injection (kg).
    """
    duration = _shape_integral(delay_open, et + delay_close, ramp_open, ramp_close)
    return injected_mass_flow(1.0, p_rail, p_cyl, rho, nozzle_area_eff, dp_width) * duration


# ----------------------------------------------------------------------------- pilot flow


def pilot_window(t, t_soe, et, delay_pilot_close, ramp):
    """Smooth 0..1 indicator of the open pilot (control) valve during one injection.

    Opens at the command edge ``t_soe`` over ``ramp``, stays open during energising and closes
    ``delay_pilot_close`` after its end over ``ramp`` (same continuous shape as the needle lift,
    with zero opening delay; a very short window never reaches 1).

    Args:
        t, t_soe, et, delay_pilot_close, ramp: times (s); ramp > 0.
    Returns:
        indicator (-), in [0, 1].
    """
    return _shape(t, t_soe, t_soe + et + delay_pilot_close, ramp, ramp)


def pilot_edges(t_soe, et, delay_pilot_close, ramp):
    """Sorted kink times (s) of :func:`pilot_window`, for diffrax ``jump_ts``. Shape (..., 4)."""
    return command_edges(t_soe, et, 0.0, delay_pilot_close, ramp, ramp)


def pilot_mass_flow(active, p_rail, p_return, rho, pilot_area_eff, dp_width=_DP_WIDTH):
    """Pilot-valve (control) mass flow ``active·(C_d A)_pilot·√(2ρΔp⁺)`` (kg/s): paper (15) F_ctrl.

    The control flow is the rail fuel that leaves through the control chamber and the open pilot
    valve to the return (thesis 2.7.1) — modelled as one effective orifice, rail → return,
    one-sided.

    Args:
        active: pilot-valve open indicator (-), :func:`pilot_window`.
        p_rail, p_return: rail and leak-off (return) pressures (Pa).
        rho: density (kg/m³).
        pilot_area_eff: effective area of the control path (m²).
        dp_width: smoothing width (Pa).
    Returns:
        mass flow (kg/s), ≥ 0.
    """
    return active * pilot_area_eff * jnp.sqrt(2.0 * rho) * _one_sided_root(p_rail - p_return, dp_width)


def pilot_mass_per_injection(
    et, p_rail, p_return, rho, pilot_area_eff, delay_pilot_close, ramp, dp_width=_DP_WIDTH
):
    """Pilot (control) mass per injection at constant pressure (kg): closed-form ∫ pilot flow dt.

    Exactly ``∫ pilot_mass_flow(pilot_window(t, ...), ...) dt``. Units as in those functions.
    """
    duration = _shape_integral(0.0, et + delay_pilot_close, ramp, ramp)
    return pilot_mass_flow(1.0, p_rail, p_return, rho, pilot_area_eff, dp_width) * duration


def pilot_fraction_flow(injected_flow, fraction):
    """Thesis 2.7.1 alternative: pilot leakage = ``fraction × injected flow`` (kg/s).

    Args:
        injected_flow: injected mass flow (kg/s) (instantaneous or time-averaged).
        fraction: least-squares fitted ratio (-) (thesis Fig. 2.8).
    Returns:
        pilot leakage (kg/s).
    """
    return fraction * injected_flow


def static_leakage(p_rail, p_return, k_leak):
    """Static (laminar) injector leakage ``k_leak·(p_rail − p_return)`` (kg/s): paper (15) F_lkg.

    Laminar gap flow is linear in Δp (cf. thesis (2.8)); linear, hence also reverse if
    ``p_return > p_rail`` (never the case in operation).

    Args:
        p_rail, p_return: pressures (Pa).
        k_leak: leakage conductance (kg/s per Pa).
    Returns:
        mass flow (kg/s) for one injector.
    """
    return k_leak * (p_rail - p_return)


# ----------------------------------------------------------------------------- mean value


def injections_per_second(speed_rpm, n_injectors, revs_per_injection=2):
    """Injections per second ``N·n_inj/(60·n_r)`` (1/s): thesis (2.43).

    Args:
        speed_rpm: engine speed N (rpm).
        n_injectors: number of active injectors n_inj.
        revs_per_injection: crank revolutions per injection of one injector n_r (2 for a
            four-stroke engine with one injection per cycle).
    Returns:
        injections per second (1/s), all injectors together.
    """
    return speed_rpm * n_injectors / (60.0 * revs_per_injection)


class InjectorFlows(NamedTuple):
    """Time-averaged injector flows out of the rail, all injectors together (kg/s)."""

    injected: jnp.ndarray
    pilot: jnp.ndarray
    leakage: jnp.ndarray


def mean_injector_flows(
    speed_rpm,
    n_injectors,
    et,
    p_rail,
    p_cyl,
    p_return,
    rho,
    nozzle_area_eff,
    delay_open,
    delay_close,
    ramp_open,
    ramp_close,
    pilot_area_eff,
    delay_pilot_close,
    pilot_ramp,
    k_leak,
    revs_per_injection=2,
    dp_width=_DP_WIDTH,
):
    """Time-averaged injected, pilot and static-leakage flows (kg/s): thesis (2.43) × masses, paper (15).

    ``injected = inj/s · m_inj``, ``pilot = inj/s · m_pilot`` (closed forms at the given constant
    pressures), ``leakage = n_injectors · k_leak·(p_rail − p_return)``. For the thesis'
    proportional pilot model use :func:`pilot_fraction_flow` on ``injected`` instead.

    Args: speed_rpm (rpm), n_injectors (-), et (s), pressures (Pa), rho (kg/m³), areas (m²),
        delays and ramps (s), k_leak (kg/s/Pa), revs_per_injection (-), dp_width (Pa).
    Returns:
        :class:`InjectorFlows` (injected, pilot, leakage), kg/s.
    """
    rate = injections_per_second(speed_rpm, n_injectors, revs_per_injection)
    m_inj = injected_mass_per_injection(
        et, p_rail, p_cyl, rho, nozzle_area_eff, delay_open, delay_close, ramp_open, ramp_close,
        dp_width,
    )
    m_pil = pilot_mass_per_injection(
        et, p_rail, p_return, rho, pilot_area_eff, delay_pilot_close, pilot_ramp, dp_width
    )
    leak = n_injectors * static_leakage(p_rail, p_return, k_leak)
    return InjectorFlows(rate * m_inj, rate * m_pil, leak)
