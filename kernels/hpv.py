"""High-pressure valve (HPV, rail discharge valve): ball on a conical seat, paper (9)–(14).

Sign conventions (checked against the paper's text, section 2.3)
-----------------------------------------------------------------
* ``x`` (m) is the ball lift from its seat; ``x > 0`` open, ``x < 0`` is penetration into the
  seat (resisted by a soft seat contact).
* Forces are positive in the OPENING direction. The rail pressure opens (``F_h``, "tends to open
  the orifice"); the spring ``F_r``, the electromagnet ``F_e`` ("both the mass-spring system and the
  electromagnetic force ... push the ball on its seat") and the jet force ``F_jet`` ("tends to
  close the orifice") close, as do friction and the seat reacts: paper (11)
  ``m ẍ = F_h − F_r − F_e − F_jet − F_ν (+ F_seat)``. So MORE CURRENT → LESS LIFT → LESS FLOW
  (a pressure-control valve that is open when unpowered).
* Mass flow is positive from the rail to the tank (kg/s).
"""

from __future__ import annotations

import jax.numpy as jnp

from . import contact, imv, smooth
from .imv import coil_current_rate  # paper (12): same R–L coil as the IMV, re-used, not copied

__all__ = [
    "coil_current_rate",
    "flow_area",
    "mass_flow",
    "hydraulic_force",
    "jet_force",
    "magnetic_force",
    "spring_force",
    "ball_acceleration",
    "static_lift",
    "static_mass_flow",
]

_LIFT_WIDTH = 1e-9  # m; smoothing of x ≥ 0 on lifts of 1e-5–1e-4 m
_DP_WIDTH = 1e4  # Pa (0.1 bar); laminar core of the orifice root on rail Δp of 1e7–2.5e8 Pa


def _area_per_lift(theta, d_ball):
    """``π·sin(π/2 − θ)·cos(π/2 − θ)·d_b = π·cos θ·sin θ·d_b`` (m), paper (10)."""
    return jnp.pi * jnp.sin(0.5 * jnp.pi - theta) * jnp.cos(0.5 * jnp.pi - theta) * d_ball


def flow_area(x, theta, d_ball, lift_width=_LIFT_WIDTH):
    """Ball-seat flow area ``S = π·sin(π/2−θ)·cos(π/2−θ)·d_b·x⁺`` (m²): paper (10).

    ``sin(π/2−θ)cos(π/2−θ) = cos θ sin θ``: the gap normal to the cone (``x sin θ``) times the
    contact-circle circumference (``π d_b cos θ``). The lift enters through the exact C¹ floor
    :func:`smooth.positive_part` (``x⁺``), so the area is exactly 0 for ``x ≤ 0`` (seated or
    penetrating) and exactly the paper's linear law for ``x ≥ lift_width``.

    Args:
        x: ball lift (m).
        theta: seat semi-angle θ (rad).
        d_ball: ball diameter d_b (m).
        lift_width: smoothing width of ``x⁺`` (m). Default 1e-9.
    Returns:
        area (m²).
    """
    return _area_per_lift(theta, d_ball) * smooth.positive_part(x, lift_width)


def mass_flow(x, p_rail, p_tank, rho, cq, theta, d_ball, lift_width=_LIFT_WIDTH, dp_width=_DP_WIDTH):
    """HPV mass flow ``ṁ = ρ·Q = C_q·S·√(2ρ·Δp)`` (kg/s), rail → tank: paper (9) with (10).

    Paper (9) is the volume flow ``Q = C_q S √(2Δp/ρ)``; this returns the mass flow ``ρQ``.
    ``C_q`` is constant (the paper: the HPV flow is always turbulent). Signed in Δp through
    :func:`smooth.signed_sqrt` (linear core below ``dp_width``) so that it is smooth and exactly 0
    at Δp = 0.

    Args:
        x: ball lift (m).
        p_rail, p_tank: rail and tank (return) pressures (Pa).
        rho: density (kg/m³).
        cq: discharge coefficient C_qhpv (-).
        theta: seat semi-angle (rad).
        d_ball: ball diameter (m).
        lift_width: smoothing of x ≥ 0 (m).
        dp_width: laminar core of the square root (Pa).
    Returns:
        mass flow (kg/s), positive rail → tank.
    """
    area = flow_area(x, theta, d_ball, lift_width)
    return cq * area * jnp.sqrt(2.0 * rho) * smooth.signed_sqrt(p_rail - p_tank, dp_width)


def hydraulic_force(p_rail, p_tank, active_area):
    """Opening pressure force ``F_h = S_a·(p_rail − p_tank)`` (N): paper (13).

    Paper (13) prints ``F_h = S_a·P_r``; the tank (return) pressure acts on the other side of the
    same seat area, so the pressure DIFFERENCE is used (identical to (13) with gauge pressures).

    Args:
        p_rail, p_tank: pressures (Pa).
        active_area: S_a, seat area the rail pressure acts on (m²) (the paper prints [m]).
    Returns:
        force (N), positive = opening.
    """
    return active_area * (p_rail - p_tank)


def jet_force(cq, area, theta, dp):
    """Jet (flow) force ``F_jet = 2·C_q·S·cos θ·Δp`` (N), closing: paper (14).

    Momentum flux of the jet leaving the seat at the cone angle. Linear in the signed Δp.

    Args:
        cq: discharge coefficient (-).
        area: flow area S (m²), :func:`flow_area`.
        theta: seat semi-angle (rad).
        dp: p_rail − p_tank (Pa).
    Returns:
        force (N), positive = closing (it is subtracted in (11)).
    """
    return 2.0 * cq * area * jnp.cos(theta) * dp


def magnetic_force(current, k_e):
    """Electromagnetic force ``F_e = K_ehpv·i`` (N), closing: paper (12).

    Paper (12) writes ``F_e(s) = K_e·V(s)/(1 + (L/R)s)``; as for the IMV the transfer function is
    split into the coil state (:func:`coil_current_rate`, imported from :mod:`imv`, with the
    missing ``1/R`` restored) and this static gain on the current.

    Args:
        current: HPV coil current (A).
        k_e: K_ehpv (N/A).
    Returns:
        force (N), positive = closing.
    """
    return imv.magnetic_force(current, k_e)


def spring_force(x, spring_rate, preload):
    """Spring force ``F_r = F₀ + k·x`` (N), closing: the F_r of paper (11).

    Args:
        x: ball lift (m).
        spring_rate: k (N/m).
        preload: F₀ at x = 0 (N).
    Returns:
        force (N), positive = closing.
    """
    return preload + spring_rate * x


def ball_acceleration(
    x,
    v,
    p_rail,
    p_tank,
    current,
    mass,
    spring_rate,
    preload,
    friction,
    k_e,
    active_area,
    cq,
    theta,
    d_ball,
    seat_stiffness,
    seat_x_max,
    seat_damping=0.0,
    lift_width=_LIFT_WIDTH,
    seat_damping_zone=None,
    seat_rate_width=None,
):
    """Ball acceleration (m/s²): paper (11) ``m ẍ = F_h − F_r − F_e − F_jet − F_ν + F_seat``.

    ``F_h`` (13, with Δp to tank), ``F_r = F₀ + k x``, ``F_e`` (12), ``F_jet`` (14),
    ``F_ν = friction·ẋ`` (viscous friction; the paper gives no law for F_ν) and, added to the
    paper, a soft seat contact ``F_seat`` (:func:`contact.contact_force`: thesis (2.12)
    stiffness ramp, damper only while approaching, never pulling) that keeps ``x ≳ 0``
    (penetration ``−x``, penetration rate ``−ẋ``).

    Args:
        x: lift (m). v: lift velocity (m/s).
        p_rail, p_tank: pressures (Pa).
        current: coil current (A) (state of :func:`coil_current_rate`).
        mass: moving mass (kg).
        spring_rate: (N/m). preload: (N).
        friction: viscous friction coefficient (N·s/m).
        k_e: magnet constant (N/A).
        active_area: S_a (m²).
        cq: discharge coefficient (-).
        theta: seat semi-angle (rad). d_ball: ball diameter (m).
        seat_stiffness: full seat contact stiffness (N/m), e.g. 1e8–1e9.
        seat_x_max: penetration at full contact stiffness (m), e.g. 1e-6.
        seat_damping: seat contact damping (N·s/m).
        lift_width: smoothing of x ≥ 0 in the flow area (m).
        seat_damping_zone: gap over which the seat damper ramps in (m); None → ``seat_x_max``.
        seat_rate_width: None or a C¹ band (m/s) for the damper's approach switch.
    Returns:
        ẍ (m/s²).
    """
    dp = p_rail - p_tank
    area = flow_area(x, theta, d_ball, lift_width)
    f_open = hydraulic_force(p_rail, p_tank, active_area)
    f_close = (
        spring_force(x, spring_rate, preload)
        + magnetic_force(current, k_e)
        + jet_force(cq, area, theta, dp)
        + friction * v
    )
    zone = seat_x_max if seat_damping_zone is None else seat_damping_zone
    f_seat = contact.contact_force(
        -x, -v, seat_stiffness, seat_x_max, seat_damping, zone, seat_rate_width
    )
    return (f_open - f_close + f_seat) / mass


def static_lift(
    p_rail,
    p_tank,
    current,
    spring_rate,
    preload,
    k_e,
    active_area,
    cq,
    theta,
    d_ball,
    lift_width=_LIFT_WIDTH,
    dp_width=_DP_WIDTH,
):
    """Equilibrium lift of paper (11) in the massless, static limit (m), closed form.

    With ``F_jet = 2 C_q cos θ·(π cos θ sin θ d_b)·x·Δp`` linear in x, ``0 = F_h − F_r − F_e − F_jet``
    is linear in x:

    ``x = (S_a Δp − F₀ − K_e i) / (k + 2 C_q cos θ·π cos θ sin θ d_b·Δp⁺)``, then ``x⁺``

    (seated when the numerator is negative; the seat penetration is neglected). ``Δp⁺`` (exact C¹
    floor over ``dp_width``) in the denominator keeps it ≥ k > 0. The lift decreases with the
    current and increases with the rail pressure (``∂x/∂Δp ∝ S_a k + (F₀ + K_e i)·2C_q…≥ 0``).

    Args: as :func:`ball_acceleration` (pressures Pa, current A, k N/m, F₀ N, K_e N/A, S_a m²,
        θ rad, d_b m), lift_width (m), dp_width (Pa).
    Returns:
        lift (m), ≥ 0.
    """
    dp = p_rail - p_tank
    jet_per_lift = 2.0 * cq * jnp.cos(theta) * _area_per_lift(theta, d_ball)
    num = active_area * dp - preload - k_e * current
    den = spring_rate + jet_per_lift * smooth.positive_part(dp, dp_width)
    return smooth.positive_part(num / den, lift_width)


def static_mass_flow(
    p_rail,
    p_tank,
    current,
    rho,
    spring_rate,
    preload,
    k_e,
    active_area,
    cq,
    theta,
    d_ball,
    lift_width=_LIFT_WIDTH,
    dp_width=_DP_WIDTH,
):
    """HPV mass flow (kg/s) at the static lift: :func:`mass_flow` ∘ :func:`static_lift`.

    For the mean-value model. Units as in those two functions.
    """
    x = static_lift(
        p_rail, p_tank, current, spring_rate, preload, k_e, active_area, cq, theta, d_ball,
        lift_width, dp_width,
    )
    return mass_flow(x, p_rail, p_tank, rho, cq, theta, d_ball, lift_width, dp_width)
