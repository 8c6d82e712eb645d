"""Mechanical dump valve (MDV) of the rail: latching over-pressure protection, limp-home regulator.

Thesis 1.1.1: the rail carries an MDV that is triggered if the fuel pressure exceeds 3100 bar;
once triggered it mechanically controls the rail pressure to about 1000 bar, and the vehicle can
be driven to a workshop in limp-home mode (until the engine is stopped). The thesis excludes the
MDV from its model because it does not flow in normal operation; it publishes no equations for it,
so this is a representative model:

* a latch state ``latch ∈ [0, 1]`` (0 = armed/closed, 1 = tripped), integrated by the system ODE
  with :func:`latch_rate`. Below the trigger pressure its rate is EXACTLY zero, so a run that
  starts with ``latch = 0`` and stays below 3100 bar keeps ``latch = 0`` exactly and
  :func:`dump_flow` is exactly zero: the MDV is off in normal runs. Above the trigger the latch
  rises to 1; it never decreases (a mechanical latch is reset only by stopping the engine, i.e.
  by the initial condition of the next run);
* a proportional pressure regulator that, when latched, opens as the rail pressure rises above the
  limp-home pressure, :func:`dump_flow`.

SI units: pressures Pa, areas m², density kg/m³, rates 1/s, mass flows kg/s.
"""

from __future__ import annotations

from cyclerail.kernels import orifice, smooth

__all__ = ["latch_rate", "dump_flow"]


def latch_rate(latch, p_rail, p_trigger, rate, width, *, self_hold=0.05):
    """Time derivative of the MDV latch state, 1/s (representative model, thesis 1.1.1).

    ``d(latch)/dt = rate·(1 − latch)·[1 − (1 − T)(1 − H)]`` with

    * trigger ``T = smoothstep((p_rail − p_trigger)/width)``: exactly 0 for p_rail ≤ p_trigger,
      1 for p_rail ≥ p_trigger + width, C¹;
    * self-hold ``H = smoothstep(latch/self_hold)``: once the latch has moved past
      ``self_hold`` it completes to 1 by itself, also if the pressure falls meanwhile (a
      mechanical latch is bistable: a short over-pressure spike trips it fully rather than
      leaving it half-open). ``H(0) = 0`` with zero slope, so ``latch = 0`` stays an exact
      rest point below the trigger. Pass ``self_hold=None`` to disable (then the latch only
      moves while the pressure is above the trigger).

    The rate is ≥ 0 for latch ≤ 1, so the latch never decreases; the factor ``(1 − latch)``
    makes 1 a stable rest point (an overshoot above 1 is pulled back). The latch approaches 1 as
    ``1 − exp(−rate·t)``: choose ``rate`` ≫ 1/(duration of an over-pressure event), e.g.
    1e3–1e4 1/s (the mechanism trips within ~1 ms). Recommended ``width`` ≈ 1e6 Pa (10 bar).

    Args:
        latch: latch state, – in [0, 1].
        p_rail: rail pressure, Pa.
        p_trigger: trigger pressure, Pa (thesis: 3100 bar = 3.1e8 Pa).
        rate: latching rate, 1/s.
        width: pressure span of the smooth trigger above p_trigger, Pa.
        self_hold: latch level above which tripping completes by itself, – (static; None = off).

    Returns:
        d(latch)/dt, 1/s.
    """
    trig = smooth.smoothstep01((p_rail - p_trigger) / width)
    if self_hold is None:
        drive = trig
    else:
        hold = smooth.smoothstep01(latch / self_hold)
        drive = 1.0 - (1.0 - trig) * (1.0 - hold)
    return rate * (1.0 - latch) * drive


def dump_flow(latch, p_rail, p_tank, p_limp, area_max, gain_width, cd, rho, *, dp_width=1e5):
    """Mass flow of the tripped MDV from the rail to the tank, kg/s (representative, thesis 1.1.1).

    A proportional (spring-loaded) regulator: flow area
    ``A = latch·area_max·smoothstep((p_rail − p_limp)/gain_width)`` — closed at and below the
    limp-home pressure, opening C¹-smoothly over ``gain_width`` above it, fully open above
    ``p_limp + gain_width`` — and orifice flow (thesis (2.6)) with a smooth signed sqrt,
    ``ṁ = cd·A·sqrt(2ρ)·signed_sqrt(p_rail − p_tank, dp_width)`` (:func:`orifice.mass_flow`,
    no vapour floor). The rail then settles where
    the pump delivery equals the dump flow, i.e. inside [p_limp, p_limp + gain_width] as long as
    ``cd·area_max·sqrt(2ρ·p_limp)`` exceeds the pump delivery (≈ 1 mm² with cd 0.7 passes
    ≈ 0.29 kg/s at 1000 bar, far above any HPP delivery). ``gain_width`` sets the regulator's
    droop (e.g. 1e7 Pa = 100 bar). Exactly zero when latch = 0 (normal runs).

    Args:
        latch: MDV latch state, – in [0, 1] (see :func:`latch_rate`).
        p_rail: rail pressure, Pa.
        p_tank: tank (return) pressure, Pa.
        p_limp: limp-home regulation pressure, Pa (thesis: ≈ 1000 bar = 1e8 Pa).
        area_max: fully open flow area, m².
        gain_width: pressure span over which the regulator opens fully, Pa.
        cd: discharge coefficient, –.
        rho: fuel density (upstream, rail), kg/m³.
        dp_width: laminar-core width of the signed sqrt, Pa (default 1e5 Pa; irrelevant in
            practice since the valve is closed unless p_rail ≥ p_limp ≫ p_tank).

    Returns:
        Mass flow rail → tank, kg/s.
    """
    opening = smooth.smoothstep01((p_rail - p_limp) / gain_width)
    area = latch * area_max * opening
    return orifice.mass_flow(cd, area, rho, p_rail, p_tank, dp_width=dp_width)
