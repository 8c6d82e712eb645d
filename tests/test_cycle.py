"""Physics of the assembled cycle model (issue: crank-angle-resolved cycle model).

Runs are short (a few revolutions) and shared between tests through module-scoped fixtures;
each run compiles once per static configuration (revolutions, saved points, rail mode, parameter
structure), so the 4-revolution fixed-rail tests keep the default 0.5° grid: one program for all.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import cycle
from cyclerail.kernels import ocv as kocv


@pytest.fixture(scope="module")
def ps():
    return cr.load_params("xpi_default")


@pytest.fixture(scope="module")
def ref(ps):
    """Thesis Fig. 2.5 / 3.2-3.5 conditions: 1500 rpm, 50 % IMV area, rail fixed at 1500 bar."""
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    return cr.simulate(ps, op, revolutions=4, warmup_revolutions=2, fixed_rail=True)


def _periodic(res):
    return res.crank_angle_deg >= res.warmup_revolutions * 360.0


def test_icv_reaches_stop_quickly_and_stays_open(ps, ref):
    """Thesis Fig. 2.5: the ICV reaches max lift quickly in the intake stroke and stays near it."""
    sel = _periodic(ref)
    lift = ref.traces["x_icv"][sel, 0]
    th = ref.crank_angle_deg[sel]
    lift_max = float(ps.params.icv.lift_max) * 1e3
    open_ = lift > 0.05 * lift_max
    starts = np.where(np.diff(open_.astype(int)) == 1)[0] + 1
    ends = np.where(np.diff(open_.astype(int)) == -1)[0] + 1
    assert len(starts) >= 1 and len(ends) >= 1
    s = starts[0]
    e = ends[ends > s][0]
    # reaches (within 2 %) the stop within 15 crank degrees of opening
    reach = np.where(lift[s:e] > 0.98 * lift_max)[0]
    assert reach.size and th[s + reach[0]] - th[s] < 15.0
    # and stays well open over the rest of the intake (mean lift over the open phase)
    assert lift[s:e].mean() > 0.55 * lift_max
    # open for roughly the intake stroke: half a pump cycle (90 crank deg per lobe for 2 lobes)
    assert 60.0 < th[e] - th[s] < 100.0


def test_ocv_opens_only_above_rail_plus_opening_pressure(ps, ref):
    """The OCV lifts once p_chamber exceeds p_line + p_open (thesis (2.29))."""
    P = ps.params
    p_open = float(kocv.opening_pressure(P.ocv.preload, P.ocv.cone_diameter, P.ocv.poppet_diameter)) / 1e5
    sel = _periodic(ref)
    x = ref.traces["x_ocv"][sel, 0]
    pc = ref.traces["p_chamber"][sel, 0]
    pl = ref.traces["p_line"][sel]
    starts = np.where(np.diff((x > 1e-3).astype(int)) == 1)[0] + 1
    assert len(starts) >= 1
    for s in starts:
        # just before the lift starts, the chamber has built up to the line pressure plus (most of)
        # the opening pressure; long before (mid-intake) the valve is shut
        assert pc[s] >= pl[s] + 0.5 * p_open
    # whenever the chamber is below the line, the OCV is (nearly) closed. "Below" by more than
    # 1 bar: while the open valve passes the flow the two pressures are equal to rounding, and a
    # saved sample at the closing instant may fall on either side of that
    shut = pc < pl - 1.0
    assert np.all(x[shut] < 0.02)


def test_periodic_mass_balance_of_the_pump(ref):
    """Periodic state: cycle-mean HPP inlet = delivered + leakage."""
    m = ref.means
    assert abs(m["hpp_inlet"] - m["hpp_delivered"] - m["hpp_leakage"]) < 2e-3 * m["hpp_inlet"]
    assert m["hpp_leakage"] > 0
    assert m["hpp_delivered"] > 0


def test_mass_conservation_every_volume_over_one_second(ps):
    """Stored-mass change = integrated in − out for every control volume, ≤ 1e-6 relative, 1 s."""
    P = ps.params
    op = cr.operating_point(speed_rpm=900, imv_current_A=1.25, injection_time_ms=1.5, rail_pressure_bar=1200)
    revs = 16  # ~1.07 s at 900 rpm
    res = cr.simulate(ps, op, revolutions=revs, warmup_revolutions=0, save_step_deg=10.0, fixed_rail=False)
    assert res.time_s[-1] >= 1.0
    y0 = jax.tree.map(lambda a: jnp.asarray(a[0]), res.state)
    y1 = jax.tree.map(lambda a: jnp.asarray(a[-1]), res.state)
    m0, m1 = cycle.stored_masses(y0, P, op), cycle.stored_masses(y1, P, op)
    c = {k: np.asarray(v[-1]) - np.asarray(v[0]) for k, v in res.cum.items()}  # kg
    flows = {
        "chamber": (c["icv"], c["ocv"] + c["leak"]),
        "lp1": (c["lpp"], c["relief"] + c["air_bleed"] + c["imv"]),
        "lp2": (c["imv"], c["venturi"] + np.sum(c["icv"])),
        "line": (np.sum(c["ocv"]), c["orifice"]),
        "rail": (c["orifice"], c["injected"] + c["pilot"] + c["static_leak"] + c["mdv"] + c["hpv"]),
    }
    for vol, (inflow, outflow) in flows.items():
        dm = np.asarray(m1[vol]) - np.asarray(m0[vol])
        err = np.abs(dm - (inflow - outflow)) / np.maximum(np.abs(inflow), 1e-12)
        assert np.all(err <= 1e-6), (vol, err, dm, inflow, outflow)
    # the rail actually moved (free rail) and injection happened
    assert c["injected"] > 0 and abs(float(m1["rail"] - m0["rail"])) > 0
    # the saved traces of the smooth outflows integrate to their cumulative flows (trapezoids on
    # the 10° grid; g/s · s = g; the venturi's flow follows the LP2 ripple of the intake strokes,
    # which that grid aliases: 4 % off)
    for trace, k in (("m_static_leakage", "static_leak"), ("m_air_bleed", "air_bleed")):
        assert np.trapezoid(res.traces[trace], res.time_s) * 1e-3 == pytest.approx(c[k], rel=0.02), k
    # on the uncalibrated xpi_default the pump over-delivers at 1.25 A: the rail climbs to the MDV
    # trigger within ~0.06 s and the MDV then regulates it, so the rail balance above covers its flow
    assert c["mdv"] > 0 and res.traces["m_mdv"][0] == 0 and res.traces["m_mdv"].max() > 1.0


def test_unthrottled_delivery_matches_geometric_flow(ps):
    """IMV fully open, low speed (pump not ICV-limited): the cycle-mean inlet flow is the geometric
    flow (2.31)-(2.32) with the dead volume's decompression from the end-of-discharge pressure
    (rail + OCV opening pressure (2.29), spring at its set lift), within 1 %; the delivery is that
    minus the plunger leakage. The issue's "delivery agrees with the geometric flow within 2 %"
    counts the leakage as part of the agreement; at 1500 bar it is ~6 % of the flow here, so
    the comparison is made on the inlet, where (2.31) is defined. The decompression term itself
    (~3.5 % here) is resolved: without it the formula is off by more than 2 %."""
    P = ps.params
    op = cr.operating_point(speed_rpm=700, imv_area_percent=100, rail_pressure_bar=1500)
    res = cr.simulate(ps, op, revolutions=4, warmup_revolutions=2, fixed_rail=True)
    T0 = op.fuel_temperature
    fl, hp = P.fluid, P.hpp
    from cyclerail.kernels import ocv

    # (2.29) at q = 1 with the spring force at the set lift, by hand from the kernel's parameters
    p_open = float(ocv.opening_pressure(P.ocv.preload + P.ocv.spring_rate * P.ocv.lift_set, P.ocv.cone_diameter,
                                        P.ocv.poppet_diameter))
    rho_lp = float(fl.density(P.environment.tank_pressure, T0))
    rho_hp = float(fl.compressed_density(1500e5 + p_open, T0))
    vd = float(hp.stroke) * math.pi / 4 * float(hp.plunger_diameter) ** 2
    vc = float(hp.dead_volume)
    strokes = 700 / 60 * 2 * 2  # rev/s × 2 plungers × 2 lobes
    geom = strokes * vd * rho_lp * (1 - (rho_hp * vc / rho_lp - vc) / vd) * 1e3  # g/s, (2.31)
    m = res.means
    assert m["hpp_inlet"] == pytest.approx(geom, rel=0.01)
    assert abs(m["hpp_inlet"] / (strokes * vd * rho_lp * 1e3) - 1) > 0.02  # the decompression is seen
    assert m["hpp_delivered"] == pytest.approx(geom - m["hpp_leakage"], rel=0.01)
    assert m["hpp_inlet"] == pytest.approx(m["hpp_delivered"] + m["hpp_leakage"], rel=5e-3)  # periodic state
    assert 0.02 < m["hpp_leakage"] / m["hpp_inlet"] < 0.15
    assert res.summary["cavitation_share"].max() < 0.05


def test_nearly_closed_imv_cavitates_during_intake(ps):
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=3, rail_pressure_bar=1500)
    res = cr.simulate(ps, op, revolutions=4, warmup_revolutions=2, fixed_rail=True)
    assert res.summary["cavitation_share"].min() > 0.15
    sel = _periodic(res)
    pv = float(ps.params.fluid.vapor_pressure(op.fuel_temperature)) / 1e5
    assert res.traces["p_chamber"][sel].min() <= pv * 1.5
    # throttled: far less than the unthrottled capacity
    assert res.means["hpp_inlet"] < 0.3 * 68.0


def test_plunger_lift_off_is_produced_and_handled(ps):
    """High speed, starved intake: the floating plunger separates from the cam and lands again."""
    op = cr.operating_point(speed_rpm=3000, imv_area_percent=2, rail_pressure_bar=1500)
    res = cr.simulate(ps, op, revolutions=4, warmup_revolutions=2, fixed_rail=True, save_step_deg=0.5)
    sel = _periodic(res)
    gap = res.traces["x_plunger"][sel] - res.traces["x_cam"][sel]  # > 0: plunger above the cam surface
    # starved chamber below cam-box pressure: the floating plunger is pushed up, off the cam
    # (thesis 2.6: "the pressure force will push the plunger upwards") ...
    assert gap.max() > 0.05  # mm of separation
    # ... and the rising cam catches it again: contact (penetration, gap < 0) in every revolution
    th = res.crank_angle_deg[sel]
    for r in range(res.warmup_revolutions, 4):
        in_rev = (th >= 360 * r) & (th < 360 * (r + 1))
        assert (gap[in_rev] < 0).any(axis=0).all()
    x = res.traces["x_plunger"][sel]
    assert x.min() > -0.1 and x.max() < float(ps.params.hpp.stroke) * 1e3 + 0.1  # stays in the barrel
    assert np.isfinite(res.traces["p_chamber"]).all()


def test_bad_run_settings_are_rejected_before_compiling(ps):
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    with pytest.raises(cr.ParameterError, match="even"):
        cr.simulate(ps, op, revolutions=3, warmup_revolutions=0)
    with pytest.raises(cr.ParameterError, match="save_step_deg"):
        cr.simulate(ps, op, save_step_deg=0.7)
    with pytest.raises(cr.ParameterError, match="initial_state: a cycle-model state dict"):
        cr.simulate(ps, op, initial_state={"p_rail": 1500.0})
    y = {k: v for k, v in cycle.initial_state(ps.params, op, True).items()}
    y["icv_x"] = jnp.zeros(3)
    with pytest.raises(cr.ParameterError, match=r"initial_state\['icv_x'\]: shape \(2,\) expected"):
        cr.simulate(ps, op, initial_state=y)


def test_a_run_continues_from_a_given_state(ps, ref):
    """``initial_state``: two revolutions started from ``ref``'s state after its first two repeat
    ``ref``'s last two (its averaging window): cycle means to the solver tolerance, the chamber
    pressure trace to a fraction of a bar; the cumulative masses restart at zero."""
    i = int(round(ref.warmup_revolutions * 360 / (ref.crank_angle_deg[1] - ref.crank_angle_deg[0])))
    y = jax.tree.map(lambda a: np.asarray(a)[i], ref.state)
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    cont = cr.simulate(ps, op, revolutions=2, warmup_revolutions=0, fixed_rail=True, initial_state=y)
    for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "imv", "orifice"):
        assert cont.means[k] == pytest.approx(ref.means[k], rel=1e-4), k
    assert np.abs(cont.traces["p_chamber"] - ref.traces["p_chamber"][i:]).max() < 1.0  # bar, of ~1500
    assert all(float(np.sum(np.abs(np.asarray(v)[0]))) == 0.0 for v in cont.cum.values())


def test_tabulated_cam_law_runs_and_matches_the_harmonic_it_samples(ps, ref):
    """cam_law = table with the harmonic law sampled every 15°: same delivery within 0.5 %."""
    tab = ps.replace({"structure.cam_law": "table"})
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    res = cr.simulate(tab, op, revolutions=4, warmup_revolutions=2, fixed_rail=True)
    assert res.means["hpp_delivered"] == pytest.approx(ref.means["hpp_delivered"], rel=5e-3)


def test_mdv_triggers_above_its_set_pressure_and_controls_to_limp_home(ps):
    """Thesis 1.1.1: the MDV trips above its set pressure and then holds ≈ limp-home pressure."""
    low = ps.replace({"mdv.trigger_pressure_bar": 1600.0})
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1700)
    res = cr.simulate(low, op, revolutions=2, warmup_revolutions=0, fixed_rail=False, save_step_deg=2.0)
    assert res.means["mdv"] > 1.0
    latch = res.state["mdv_latch"]
    assert latch[-1] > 0.99
    # the result says so: the first saved time with the latch past one half, in the status too
    t_trip = res.time_s[np.argmax(latch > 0.5)]
    assert res.summary["mdv_tripped"] == 1.0 and res.summary["mdv_trip_time_s"] == pytest.approx(t_trip)
    assert 0 < t_trip < res.time_s[-1] and res.status == [f"converged; MDV tripped at t = {t_trip:.3g} s"]
    p_end = res.traces["p_rail"][-60:]
    limp, band = 1000.0, 100.0
    assert np.all(p_end > limp - 20) and np.all(p_end < limp + band + 60)
    # a run below the default trigger (3100 bar): the MDV never moves. (With 50 % IMV and no
    # injection the free rail climbs ~47000 bar/s and does trip it, correctly: so throttle here.)
    op_lo = cr.operating_point(speed_rpm=1500, imv_area_percent=3, injection_time_ms=0.5, rail_pressure_bar=1700)
    normal = cr.simulate(ps, op_lo, revolutions=2, warmup_revolutions=0, fixed_rail=False, save_step_deg=2.0)
    assert normal.traces["p_rail"].max() < 3000
    assert normal.means["mdv"] == 0.0 and float(np.max(normal.state["mdv_latch"])) == 0.0
    assert normal.status == ["converged"] and normal.summary["mdv_tripped"] == 0.0
    assert np.isnan(normal.summary["mdv_trip_time_s"])


def test_hpv_flow_falls_with_coil_voltage(ps):
    """Paper (9)-(14): the HPV is pushed shut by the magnet; more voltage -> less HPV flow."""
    with_hpv = ps.replace({"structure.hpv_enabled": True})
    flows = []
    for volts in (0.0, 3.0, 12.0):
        op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500, hpv_voltage_V=volts)
        res = cr.simulate(with_hpv, op, revolutions=2, warmup_revolutions=0, fixed_rail=True, save_step_deg=5.0)
        flows.append(res.means["hpv"])
    assert flows[0] > flows[1] > flows[2] >= 0.0
    assert flows[0] > 1.0 and flows[2] < 0.05 * flows[0]
