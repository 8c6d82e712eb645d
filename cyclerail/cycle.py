"""The crank-angle-resolved cycle model of the whole XPI system: one ODE ``f(t, y, args)``.

Composition of the kernels (``cyclerail.kernels``) into the system of thesis Fig. 1.1:

    tank ─filter─▶ LPP ─▶ [LP1: before IMV] ─IMV─▶ [LP2: HPP gallery] ─ICV_k─▶ [chamber_k] ─OCV_k─▶
        ▲            ▲  relief ◀─┘   │ air bleed        │ venturi              │ leakage_k
        └────────────┴───────────────┴──────────────────┴──────────────────────┘ (to tank)
    ─▶ [line] ─orifice─▶ [rail] ─▶ injectors (injected, pilot, static leakage), MDV, HPV

Physics (equation numbers: thesis = Källkvist 2011, paper = IFAC common-rail paper):

* low-pressure side with constant fluid properties (thesis 2.5): gear LPP (2.7)–(2.8) behind the
  suction filter (cross-coupling restriction), massless relief valve (2.9) back to the LPP inlet,
  air bleed and venturi to tank (2.6), the IMV as an orifice whose effective area comes from the
  IMV curve (thesis Fig. 2.3, a monotone table) or from an area fraction (App. D);
* per plunger ``k``: a floating plunger driven up by the cam through the contact force (2.12) and
  down by the chamber pressure; the ICV (2.10)–(2.16) and OCV (2.17)–(2.28) as mass–spring–contact
  valves with flow-number discharge coefficients (2.14)–(2.15); the cavitating chamber (2.30) whose
  volume follows the plunger; Poiseuille–Couette plunger leakage with Lamé and thermal clearance
  and eccentricity (2.33)–(2.41). Chamber fluid follows the isentrope from the inlet temperature
  (2.4), as the thesis assumes for chamber fluid and walls;
* high-pressure side (thesis 2.7): fuel line and rail volumes with p,T-dependent fluid (2.5), taken
  at the inlet temperature T0 and the isothermal bulk modulus (2.2). A modelling choice: thesis 2.2
  computes every property at T0 + ΔT(p) of (2.4). Fuel delivered into the rail does arrive
  isentropically heated (+22 K at 1500 bar, 40 °C), but it dwells there for 0.6–3 s (30 g in line
  and rail against 10–50 g/s delivered) against their steel, so the fluid is taken as back at T0 for
  its density, and the pressure dynamics as isothermal (the thesis needed a rail 5× softer, not
  stiffer, to match step responses). What the choice moves: at 1500 bar, 40 °C, ρ 864.7 against 853.1
  kg/m³ at T0 + ΔT (the nozzle flow ∝ √ρ by 0.7 %; moving both models' line and rail to T0 + ΔT
  shifts the stationary rail pressures of the 31 training points by 0.01–1.07 % before any refit),
  and β 3.08 GPa against 2.92 GPa isothermal at T0 + ΔT or 3.83 GPa along the isentrope
  (``Fluid.compressed_bulk_modulus``, what the chamber uses). Orifice (2.6), injectors fired per
  cylinder at their crank angles in firing order with delays and a ramped rate shape (paper (15),
  thesis (2.43)), pilot (control) flow and static leakage; the MDV (thesis 1.1.1) and the optional
  HPV with its coil (paper (9)–(14)).

State vector (one place; a dict pytree, every leaf in *solver units* so that one ``atol`` fits all):

==================  ============  ======  =========================================================
name                shape         unit    meaning
==================  ============  ======  =========================================================
plunger_x           (n_plungers,) mm      plunger position above BDC (0 … stroke)
plunger_v           (n_plungers,) m/s     plunger velocity, + up (compressing)
icv_x, icv_v        (n_plungers,) mm, m/s ICV lift (0 = seated) and velocity, + opening
ocv_x, ocv_v        (n_plungers,) mm, m/s OCV lift and velocity, + opening
chamber_q           (n_plungers,) bar     generalized chamber pressure (kernels.chamber): = pressure
                                          in the liquid, continues below the vapor pressure as the
                                          cavitation "tension"; chamber mass = rho(q)·V exactly
p_lp1, p_lp2        ()            bar     LP volume before the IMV, HPP inlet gallery after it
p_line, p_rail      ()            bar     fuel line, rail (constant in fixed-rail mode)
mdv_latch           ()            -       MDV trigger state 0 … 1 (thesis 1.1.1)
hpv_i, hpv_x, hpv_v ()            A,mm,m/s HPV coil current, ball lift, velocity (paper (11)–(12))
cum                 dict          g       cumulative mass through every flow path (for cycle means
                                          and the mass balance of every volume)
==================  ============  ======  =========================================================

Why these variables: positions in mm, pressures in bar and masses in g are all O(1–3000) with
similar absolute resolution needs, so one scalar ``rtol``/``atol`` controls every state sensibly.
Pressure (not mass) is the state of the liquid volumes because it is what every kernel needs and
``dp/dt = beta/(rho V)(mdot - rho dV/dt)`` with ``beta = rho/(d rho/dp)`` from the *same* density
function (autodiff) is the exact time derivative of ``m = rho(p) V``: mass is conserved to
integration accuracy (tested against the ``cum`` integrals). For the chamber the generalized
pressure ``q`` extends this through the two-phase and vapor branches of (2.30) without a root
find in the right-hand side.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from cyclerail.kernels import (
    cam, chamber, contact, hpv, icv, imv, injector, leakage, lowpressure, mdv, ocv, orifice, smooth,
)

MM = 1e-3  # solver length unit (m)
BAR = 1e5  # solver pressure unit (Pa)
GRAM = 1e-3  # solver mass unit (kg)

# Smoothing widths of the assembly (documented choices; each is negligible for the physics).
CHAMBER_CORNER_PA = 2e3  # liquid/two-phase corner of (2.30): 0.02 bar, vs ICV drops of ~1 bar
LP_DP_WIDTH_PA = 1e3  # laminar core of the LP orifices' signed sqrt (0.01 bar)
HP_DP_WIDTH_PA = 1e5  # laminar core of the line→rail orifice (1 bar, vs ~20 bar mean drop)
CONTACT_ZONE_FRACTION = 0.1  # damper ramps in over a gap of 0.1 × contact penetration depth
MDV_LATCH_RATE = 1e4  # 1/s, MDV trigger dynamics
MDV_TRIGGER_WIDTH_PA = 5e5  # 5 bar trigger band
ET_GATE_S = 1e-5  # injections need an energising time; gate ramps 0 -> 1 over ET 0 … 10 µs

CUM_SCALAR = ("lpp", "relief", "air_bleed", "imv", "venturi", "orifice", "injected", "pilot",
              "static_leak", "mdv", "hpv")
CUM_PLUNGER = ("icv", "ocv", "leak")


# --------------------------------------------------------------------------------------------
# static geometry of the structure
# --------------------------------------------------------------------------------------------
def plunger_cam_offsets(structure) -> np.ndarray:
    """Cam-angle offsets of the plungers (rad): evenly spaced discharge events."""
    n, lobes = structure.n_plungers, structure.lobes_per_plunger
    return np.arange(n) * (2 * math.pi / (n * lobes))


def injector_tdc_angles(structure) -> np.ndarray:
    """Crank angle (rad) of firing TDC of each *active* cylinder (four-stroke, 720° cycle)."""
    fo = list(structure.firing_order)
    step = 4 * math.pi / structure.n_cylinders
    return np.array([fo.index(c) * step for c in structure.active_cylinders], dtype=np.float64)


def _lift_fn(params):
    s, h = params.structure, params.hpp
    if s.cam_law == "harmonic":
        return lambda th: cam.harmonic_lift(th, h.stroke, s.lobes_per_plunger)
    return lambda th: cam.table_lift(th, h.cam_table_angle, h.cam_table_lift, s.lobes_per_plunger)


def imv_effective_area(params, op):
    """IMV effective area Cd·A (m²): from the area fraction (App. D) or the current (Fig. 2.3)."""
    a_curve = imv.effective_area_from_current(op.imv_current, params.imv.table_current,
                                              params.imv.table_effective_area)
    a_frac = op.imv_area_fraction * params.imv.max_effective_area
    return op.imv_by_area * a_frac + (1.0 - op.imv_by_area) * a_curve


def _valve_forces(x, v, p_force, mass, k_spring, preload, lift_max, k_c, x_c, c):
    """Net force on a check valve: pressure − spring + seat contact − stop contact (N)."""
    zone = CONTACT_ZONE_FRACTION * x_c
    seat = contact.contact_force(-x, -v, k_c, x_c, c, zone)
    stop = contact.contact_force(x - lift_max, v, k_c, x_c, c, zone)
    return p_force - (preload + k_spring * x) + seat - stop


# --------------------------------------------------------------------------------------------
# the system: every pressure and flow at (t, y)
# --------------------------------------------------------------------------------------------
def precompute(params, op) -> dict:
    """Everything of the right-hand side that depends on parameters and operating point only.

    Computed once per solve and passed in ``args``, so that the adaptive loop does not recompute
    it at every stage (XLA does not hoist it out of diffrax's stage loop by itself).
    """
    P, S, fl = params, params.structure, params.fluid
    T0 = op.fuel_temperature
    p_tank = P.environment.tank_pressure
    pv = fl.vapor_pressure(T0)
    ic, oc, hp = P.icv, P.ocv, P.hpp
    return dict(
        # low-pressure fluid: constant properties (thesis 2.5)
        rho_lp=fl.density(p_tank, T0), mu_lp=fl.viscosity(p_tank, T0), beta_lp=fl.bulk_modulus(p_tank, T0),
        # chamber fluid at the vapor pressure (continuation of (2.30) below it)
        p_vapor=pv, rho_v=fl.compressed_density(pv, T0), beta_v=fl.compressed_bulk_modulus(pv, T0),
        a_plunger=0.25 * jnp.pi * hp.plunger_diameter**2,
        cam_offsets=hp.phase + jnp.asarray(plunger_cam_offsets(S)),
        c_cam=hp.cam_contact_damping_ratio * contact.critical_damping(hp.cam_contact_stiffness, hp.plunger_mass),
        c_icv=ic.contact_damping_ratio * contact.critical_damping(ic.contact_stiffness, ic.mass),
        c_ocv=oc.contact_damping_ratio * contact.critical_damping(oc.contact_stiffness, oc.mass),
        a_imv=imv_effective_area(P, op),
        a_orifice=0.25 * jnp.pi * P.orifice.diameter**2,
        soi=jnp.asarray(injector_tdc_angles(S)) - P.injector.start_of_injection,
        injection_gate=smooth.smoothstep01(op.injection_time / ET_GATE_S),
    )


def low_pressure_flows(params, c: dict, omega, p_lp1, p_lp2) -> dict:
    """Flows of the low-pressure system (kg/s), thesis 2.5, shared by the cycle and mean-value models.

    Gear LPP (2.7)–(2.8) behind the suction filter (cross-coupling restriction: its outlet
    pressure from the flow, with one fixed-point pass on that flow — the filter drop is a small
    fraction of the pump head), massless relief valve (2.9) from the LPP outlet back to its inlet,
    air bleed to tank, the IMV as an orifice with the effective area ``c["a_imv"]`` and the venturi
    from the HPP gallery to tank; constant fluid properties ``c["rho_lp"]``, ``c["mu_lp"]``.
    """
    P = params
    p_tank = P.environment.tank_pressure
    rho_lp, mu_lp = c["rho_lp"], c["mu_lp"]
    lp, rv = P.lpp, P.relief
    omega_lpp = omega * lp.speed_ratio

    def lpp_and_relief(p_in):
        m_pump = lowpressure.gear_pump_flow(omega_lpp, lp.displacement, rho_lp, p_lp1 - p_in,
                                            lp.gear_clearance, mu_lp, lp.constant_leak)
        m_rel = lowpressure.relief_valve_flow(p_lp1, p_in, rv.inlet_area, rv.outlet_area, rv.preload,
                                              rv.spring_rate, rv.lift_max, rv.seat_diameter, rv.cd,
                                              rho_lp, 1e-6)
        return m_pump, m_rel

    m_pump0, m_rel0 = lpp_and_relief(p_tank)
    p_lpp_in = lowpressure.filter_outlet_pressure(p_tank, m_pump0 - m_rel0, lp.filter_effective_area, rho_lp)
    m_lpp, m_relief = lpp_and_relief(p_lpp_in)
    return dict(
        p_lpp_in=p_lpp_in, m_lpp=m_lpp, m_relief=m_relief,
        m_air_bleed=lowpressure.fixed_orifice_flow(P.air_bleed.cd, P.air_bleed.diameter, rho_lp, p_lp1, p_tank),
        m_imv=orifice.mass_flow(1.0, c["a_imv"], rho_lp, p_lp1, p_lp2, dp_width=LP_DP_WIDTH_PA),
        m_venturi=lowpressure.venturi_suction_flow(P.venturi.cd, P.venturi.diameter, rho_lp, p_lp2, p_tank),
    )


def evaluate(t, y, params, op, fixed_rail: bool, c: dict | None = None):
    """All physical quantities (SI) of the system at time ``t`` and state ``y``.

    ``c`` is :func:`precompute` ``(params, op)`` (computed here when not given). Returns a dict;
    :func:`vector_field` turns it into ``dy/dt``, the save function into traces.
    """
    if c is None:
        c = precompute(params, op)
    P, S, fl = params, params.structure, params.fluid
    env, hp = P.environment, P.hpp
    T0 = op.fuel_temperature
    omega = op.speed
    p_tank, p_cb = env.tank_pressure, env.cambox_pressure
    rho_lp, mu_lp = c["rho_lp"], c["mu_lp"]

    # ---- cam and plungers
    theta = omega * t
    cam_angle = theta - c["cam_offsets"]
    x_cam, v_cam = cam.kinematics(_lift_fn(P), cam_angle, omega)
    xp, vp = y["plunger_x"] * MM, y["plunger_v"]
    a_pl = c["a_plunger"]
    vol = hp.dead_volume + a_pl * (hp.stroke - xp)
    dvol = -a_pl * vp

    # ---- chamber fluid (2.30) on the isentrope from the inlet temperature (2.4)
    q = y["chamber_q"] * BAR
    pv, rho_v, beta_v = c["p_vapor"], c["rho_v"], c["beta_v"]
    qq = jnp.maximum(q, pv)
    rho_q = fl.compressed_density(qq, T0)
    beta_q = fl.compressed_bulk_modulus(qq, T0)
    rho_c = chamber.extended_density(q, rho_q, pv, rho_v, beta_v)
    drho_c = chamber.extended_density_slope(q, rho_c, beta_q, pv, beta_v)
    T_c = T0 + fl.temperature_rise(qq)
    p_c = chamber.pressure_from_state(q, rho_c, pv, T_c, fl.molar_mass_kg_per_mol, CHAMBER_CORNER_PA)
    mu_c = fl.viscosity(p_c, T_c)

    # ---- LP and HP volume pressures
    p_lp1, p_lp2 = y["p_lp1"] * BAR, y["p_lp2"] * BAR
    p_line = y["p_line"] * BAR
    p_rail = op.rail_pressure if fixed_rail else y["p_rail"] * BAR
    rho_line, beta_line = fl.density(p_line, T0), fl.bulk_modulus(p_line, T0)
    rho_rail, beta_rail = fl.density(p_rail, T0), fl.bulk_modulus(p_rail, T0)
    mu_line = fl.viscosity(p_line, T0)

    # ---- ICV (2.10)-(2.16): gallery -> chamber, upstream fluid properties
    ic = P.icv
    xi, vi = y["icv_x"] * MM, y["icv_v"]
    fwd_i = p_lp2 >= p_c
    m_icv = icv.mass_flow(xi, p_lp2, p_c, jnp.where(fwd_i, rho_lp, rho_c), jnp.where(fwd_i, mu_lp, mu_c),
                          ic.bore_diameter, ic.rod_diameter, ic.cd_max, ic.lambda_crit, p_vapor=pv)
    f_icv = _valve_forces(xi, vi, icv.pressure_force(p_lp2, p_c, ic.bore_diameter, ic.rod_diameter),
                          ic.mass, ic.spring_rate, ic.preload, ic.lift_max,
                          ic.contact_stiffness, ic.contact_penetration, c["c_icv"])

    # ---- OCV (2.17)-(2.28): chamber -> line
    oc = P.ocv
    xo, vo = y["ocv_x"] * MM, y["ocv_v"]
    fwd_o = p_c >= p_line
    m_ocv = ocv.mass_flow(xo, p_c, p_line, jnp.where(fwd_o, rho_c, rho_line), jnp.where(fwd_o, mu_c, mu_line),
                          oc.bore_diameter, oc.cone_diameter, oc.alpha, oc.sigma, oc.cd_max, oc.lambda_crit)
    f_ocv = _valve_forces(xo, vo, ocv.pressure_force(p_c, p_line, xo, oc.cone_diameter, oc.poppet_diameter,
                                                     oc.lift_set),
                          oc.mass, oc.spring_rate, oc.preload, oc.lift_max,
                          oc.contact_stiffness, oc.contact_penetration, c["c_ocv"])

    # ---- plunger leakage (2.33)-(2.41): chamber -> cam box; v_down = -v_up drags fluid out
    lk = P.leakage
    m_leak = leakage.plunger_leakage(
        p_c, p_cb, -vp, xp, 0.5 * (rho_c + rho_lp), leakage.gap_viscosity(mu_c, mu_lp), hp.plunger_diameter,
        lk.clearance, T_c - lk.reference_temperature, lk.length_min, lk.length_max,
        lk.barrel_outer_radius, lk.barrel_youngs_modulus, lk.barrel_poisson_ratio,
        lk.plunger_youngs_modulus, lk.plunger_poisson_ratio, lk.barrel_expansion, lk.plunger_expansion)

    # ---- floating plunger: cam contact up, chamber pressure down
    k_cam, x_cam_c = hp.cam_contact_stiffness, hp.cam_contact_penetration
    f_cam = contact.contact_force(x_cam - xp, v_cam - vp, k_cam, x_cam_c, c["c_cam"],
                                  CONTACT_ZONE_FRACTION * x_cam_c)
    f_plunger = f_cam - (p_c - p_cb) * a_pl

    # ---- low-pressure system (thesis 2.5)
    lpf = low_pressure_flows(P, c, omega, p_lp1, p_lp2)
    m_lpp, m_relief, m_air, m_imv, m_vent = (lpf[k] for k in ("m_lpp", "m_relief", "m_air_bleed", "m_imv",
                                                             "m_venturi"))
    p_lpp_in, a_imv = lpf["p_lpp_in"], c["a_imv"]

    # ---- fuel line -> rail orifice
    a_or = c["a_orifice"]
    fwd_r = p_line >= p_rail
    m_orifice = orifice.mass_flow(P.orifice.cd, a_or, jnp.where(fwd_r, rho_line, rho_rail), p_line, p_rail,
                                  dp_width=HP_DP_WIDTH_PA)

    # ---- injectors: per active cylinder, periodic in the 720° cycle
    inj = P.injector
    t_local = jnp.mod(theta - c["soi"], 4 * jnp.pi) / omega
    et = op.injection_time
    # no command, no injection: the delays alone must not open needle or pilot valve at ET = 0
    gate = c["injection_gate"]
    lift = gate * injector.needle_lift_fraction(t_local, 0.0, et, inj.delay_open, inj.delay_close,
                                                inj.ramp_open, inj.ramp_close)
    m_inj_each = injector.injected_mass_flow(lift, p_rail, env.cylinder_pressure, rho_rail,
                                             inj.nozzle_effective_area)
    window = gate * injector.pilot_window(t_local, 0.0, et, inj.pilot_close_delay, inj.pilot_ramp)
    m_pilot_each = injector.pilot_mass_flow(window, p_rail, p_tank, rho_rail, inj.pilot_effective_area)
    n_act = len(S.active_cylinders)
    m_static = n_act * injector.static_leakage(p_rail, p_tank, inj.static_leakage_coefficient)

    # ---- MDV (thesis 1.1.1)
    if S.mdv_enabled:
        md = P.mdv
        latch = y["mdv_latch"]
        dlatch = mdv.latch_rate(latch, p_rail, md.trigger_pressure, MDV_LATCH_RATE, MDV_TRIGGER_WIDTH_PA)
        m_mdv = mdv.dump_flow(latch, p_rail, p_tank, md.limp_home_pressure, md.max_area,
                              md.regulation_band, md.cd, rho_rail)
    else:
        dlatch, m_mdv = jnp.zeros(()), jnp.zeros(())

    # ---- HPV (paper (9)-(14)), optional
    if S.hpv_enabled:
        hv = P.hpv
        i_h, x_h, v_h = y["hpv_i"], y["hpv_x"] * MM, y["hpv_v"]
        di_h = imv.coil_current_rate(i_h, op.hpv_voltage, hv.resistance, hv.inductance)
        k_s = hv.seat_contact_stiffness
        a_h = hpv.ball_acceleration(x_h, v_h, p_rail, p_tank, i_h, hv.mass, hv.spring_rate, hv.preload,
                                    hv.friction, hv.force_constant, hv.active_area, hv.cq,
                                    hv.seat_semi_angle, hv.ball_diameter, k_s, hv.seat_contact_penetration,
                                    seat_damping=0.7 * contact.critical_damping(k_s, hv.mass))
        m_hpv = hpv.mass_flow(x_h, p_rail, p_tank, rho_rail, hv.cq, hv.seat_semi_angle, hv.ball_diameter)
    else:
        di_h = a_h = m_hpv = jnp.zeros(())
        x_h = v_h = jnp.zeros(())

    return dict(
        theta=theta, p_chamber=p_c, q_chamber=q, rho_chamber=rho_c, drho_chamber=drho_c, T_chamber=T_c,
        volume_chamber=vol, dvolume_chamber=dvol, p_vapor=pv,
        x_cam=x_cam, v_cam=v_cam, x_plunger=xp, v_plunger=vp, f_cam=f_cam, f_plunger=f_plunger,
        x_icv=xi, v_icv=vi, f_icv=f_icv, x_ocv=xo, v_ocv=vo, f_ocv=f_ocv,
        p_lp1=p_lp1, p_lp2=p_lp2, p_lpp_in=p_lpp_in, p_line=p_line, p_rail=p_rail,
        rho_lp=rho_lp, rho_line=rho_line, beta_line=beta_line, rho_rail=rho_rail, beta_rail=beta_rail,
        m_icv=m_icv, m_ocv=m_ocv, m_leak=m_leak,
        m_lpp=m_lpp, m_relief=m_relief, m_air_bleed=m_air, m_imv=m_imv, m_venturi=m_vent,
        m_orifice=m_orifice, m_injected=jnp.sum(m_inj_each), m_injected_each=m_inj_each,
        m_pilot=jnp.sum(m_pilot_each), m_static_leak=m_static, m_mdv=m_mdv, m_hpv=m_hpv,
        needle_lift=lift, imv_area=a_imv,
        dlatch=dlatch, di_hpv=di_h, a_hpv=a_h, x_hpv=x_h, v_hpv=v_h,
    )


def rail_volume(params):
    return params.rail.volume * params.rail.volume_factor


def vector_field(t, y, args):
    """``dy/dt`` (solver units per second). ``args = (params, op, fixed_rail, constants)``."""
    params, op, fixed_rail, c = args
    P = params
    e = evaluate(t, y, params, op, fixed_rail, c)
    lp_beta = c["beta_lp"]

    m_ch = e["m_icv"] - e["m_ocv"] - e["m_leak"]
    dq = chamber.state_rate(m_ch, e["volume_chamber"], e["dvolume_chamber"], e["rho_chamber"], e["drho_chamber"])
    m_lp1 = e["m_lpp"] - e["m_relief"] - e["m_air_bleed"] - e["m_imv"]
    m_lp2 = e["m_imv"] - e["m_venturi"] - jnp.sum(e["m_icv"])
    m_line = jnp.sum(e["m_ocv"]) - e["m_orifice"]
    m_rail = e["m_orifice"] - e["m_injected"] - e["m_pilot"] - e["m_static_leak"] - e["m_mdv"] - e["m_hpv"]
    v_rail = rail_volume(P)
    dp_rail = jnp.zeros(()) if fixed_rail else e["beta_rail"] / (e["rho_rail"] * v_rail) * m_rail

    d = dict(
        plunger_x=e["v_plunger"] / MM,
        plunger_v=e["f_plunger"] / P.hpp.plunger_mass,
        icv_x=e["v_icv"] / MM,
        icv_v=e["f_icv"] / P.icv.mass,
        ocv_x=e["v_ocv"] / MM,
        ocv_v=e["f_ocv"] / P.ocv.mass,
        chamber_q=dq / BAR,
        p_lp1=lp_beta / (e["rho_lp"] * P.lp_volumes.before_imv_volume) * m_lp1 / BAR,
        p_lp2=lp_beta / (e["rho_lp"] * P.lp_volumes.after_imv_volume) * m_lp2 / BAR,
        p_line=e["beta_line"] / (e["rho_line"] * P.line.volume) * m_line / BAR,
        p_rail=dp_rail / BAR,
        mdv_latch=e["dlatch"],
        hpv_i=e["di_hpv"],
        hpv_x=e["v_hpv"] / MM,
        hpv_v=e["a_hpv"],
        cum=cumulative_rates(e),
    )
    return d


def cumulative_rates(e) -> dict:
    """Mass flow of every path (g/s), integrated into the ``cum`` states."""
    out = {k: e[f"m_{k}"] / GRAM for k in CUM_SCALAR}
    out.update({k: e[f"m_{k}"] / GRAM for k in CUM_PLUNGER})
    return out


def initial_state(params, op, fixed_rail: bool):
    """Start of a run: plungers on the cam, valves seated, gallery pressure in every chamber.

    The LP volumes start at the relief valve's cracking pressure (LP1) and half-way to tank (LP2),
    the line and rail at the operating point's rail pressure. The first revolution(s) are a
    warm-up that the cycle means skip.
    """
    P, S = params, params.structure
    n = S.n_plungers
    cam_angle = -P.hpp.phase - jnp.asarray(plunger_cam_offsets(S))
    x_cam, v_cam = cam.kinematics(_lift_fn(P), cam_angle, op.speed)
    p_tank = P.environment.tank_pressure
    p_lp1 = p_tank + P.relief.preload / P.relief.inlet_area
    p_lp2 = 0.5 * (p_lp1 + p_tank)
    z = jnp.zeros((n,))
    f = jnp.zeros(())
    return dict(
        plunger_x=x_cam / MM, plunger_v=v_cam,
        icv_x=z, icv_v=z, ocv_x=z, ocv_v=z,
        chamber_q=jnp.full((n,), p_lp2 / BAR),
        p_lp1=p_lp1 / BAR, p_lp2=p_lp2 / BAR,
        p_line=op.rail_pressure / BAR, p_rail=op.rail_pressure / BAR,
        mdv_latch=f, hpv_i=f, hpv_x=f, hpv_v=f,
        cum={**{k: f for k in CUM_SCALAR}, **{k: z for k in CUM_PLUNGER}},
    )


def flat_state_index(y) -> dict:
    """Flat positions (numpy int arrays) of every leaf of state ``y`` in ``ravel_pytree(y)``."""
    leaves, treedef = jax.tree.flatten(y)
    sizes = [int(np.size(leaf)) for leaf in leaves]
    starts = np.cumsum([0] + sizes[:-1])
    return jax.tree.unflatten(treedef, [np.arange(a, a + n).reshape(np.shape(leaf))
                                        for a, n, leaf in zip(starts, sizes, leaves)])


STIFF_BLOCK_STATES = ("chamber_q", "icv_x", "icv_v", "ocv_x", "ocv_v", "plunger_x", "plunger_v")
STIFF_SHARED_STATES = ("p_lp2", "p_line", "p_lp1")


def stiff_jacobian(y):
    """The Jacobian structure the linearly implicit solver (``solver.Ros34PW2``) keeps.

    Measured on the default point (``python -m benchmarks.stiffness --point 1500,50%,0,1500``; eigen-analysis with
    ``jax.jacfwd`` of the flat field along a trajectory): the step size of an explicit method is
    held by (a) each chamber coupled to its open ICV, a real eigenvalue −(1.8–2.8)·10⁶ 1/s during
    intake = ``G β/(ρ V)`` with the ICV conductance ``G = ṁ/(2Δp)`` ≈ 7e-7 kg/(s·Pa) at
    ~0.5 bar intake drop, β ≈ 1.5 GPa and V ≈ 1 cm³ — the liquid's compressibility against a
    wide-open valve, physical, not an artefact of a smoothing width — and (b) the valves and
    plungers on their seat/stop/cam contacts (5–7·10⁵ rad/s, k/m of the contact stiffness).
    Both live in the per-plunger block below; the chamber rows also depend on the gallery and
    line pressures (kept as shared columns: without them the W-method is unstable above
    h ≈ 1e-5 s). The gallery/line rows' dependence on the plungers (≤ 1.6e5 1/s) can stay
    explicit (W-method step operator stable up to 1e-4 s, measured).
    """
    from cyclerail.solver import BlockJacobian

    ix = flat_state_index(y)
    n = int(np.size(ix["chamber_q"]))
    blocks = tuple(tuple(int(np.ravel(ix[name])[k]) for name in STIFF_BLOCK_STATES) for k in range(n))
    shared = tuple(int(np.ravel(ix[name])[0]) for name in STIFF_SHARED_STATES)
    return BlockJacobian(blocks=blocks, shared=shared)


def stored_masses(y, params, op) -> dict:
    """Fluid mass (kg) held in each control volume for state ``y`` (mass-balance checks).

    Chamber: ``rho(q) V`` (kernels.chamber); line and rail: ``rho(p) V``; LP volumes: the linear
    constant-property law ``rho_lp V (1 + (p - p_tank)/beta_lp)`` whose time derivative is exactly
    the LP pressure equation of :func:`vector_field`.
    """
    c = precompute(params, op)
    e = evaluate(0.0, y, params, op, False, c)  # t only moves the cam and injectors: not used here
    P = params
    p_tank = P.environment.tank_pressure
    lp = lambda p, v: c["rho_lp"] * v * (1.0 + (p - p_tank) / c["beta_lp"])  # noqa: E731
    return dict(
        chamber=e["rho_chamber"] * (P.hpp.dead_volume + c["a_plunger"] * (P.hpp.stroke - y["plunger_x"] * MM)),
        lp1=lp(y["p_lp1"] * BAR, P.lp_volumes.before_imv_volume),
        lp2=lp(y["p_lp2"] * BAR, P.lp_volumes.after_imv_volume),
        line=P.fluid.density(y["p_line"] * BAR, op.fuel_temperature) * P.line.volume,
        rail=P.fluid.density(y["p_rail"] * BAR, op.fuel_temperature) * rail_volume(P),
    )
