"""Mean-value model (thesis 2.6 "mean value model" parts, 2.7) and time-varying inputs.

Cost control: every ODE test shares ONE batched compilation (4 runs of 1 s: a geometric-limited
and an ICV-limited fixed-rail run, and the same time-varying free-rail run with the physical and
with the linear leakage; leakage choice and fixed/free rail are traced switches), plus one
reverse-mode compilation for the gradient test (linear leakage there, to halve its compile time;
the physical leakage's own gradients are tested on the algebraic function).
"""

import math
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import cyclerail as cr
from cyclerail import cycle, inputs, meanvalue as mv
from cyclerail.kernels import leakage as kleak
from cyclerail.parameters import ParameterError

PS = cr.load_params("xpi_default")
P = PS.params
N_SAVE = 201
ROWS = 6  # rows of every schedule of the shared batch (one padded-row bucket)
BAR = 1e5
LIN = mv.LinearLeakage(jnp.asarray(-0.8), jnp.asarray(-2e-4), jnp.asarray(1.2e-3), jnp.asarray(0.9))


def _const(op):
    return inputs.schedule_from_points(np.linspace(0.0, 1.0, ROWS), cr.stack([op] * ROWS))


def _tv_schedule():
    """Ramps and a step: speed 1200 -> 1800 rpm, IMV 1.30 A stepped to 1.10 A at 0.5 s, ET 4 -> 5 ms
    (with xpi_default the rail moves between ~1460 and ~2340 bar: no MDV trip)."""
    t = [0.0, 0.2, 0.5, 0.55, 0.8, 1.0]
    rpm = [1200, 1200, 1500, 1500, 1800, 1800]
    cur = [1.30, 1.30, 1.30, 1.10, 1.10, 1.10]
    et = [4.0, 4.0, 4.5, 4.5, 5.0, 5.0]
    ops = [cr.operating_point(speed_rpm=s, imv_current_A=i, injection_time_ms=e, rail_pressure_bar=1500)
           for s, i, e in zip(rpm, cur, et)]
    return inputs.schedule_from_points(t, cr.stack(ops)), (t, rpm, cur, et)


GEO = cr.operating_point(speed_rpm=1000, imv_area_percent=100, rail_pressure_bar=1500)
ICV = cr.operating_point(speed_rpm=2000, imv_area_percent=20, rail_pressure_bar=1500)
TV, TV_ROWS = _tv_schedule()
SCHEDS = {"geo": _const(GEO), "icv": _const(ICV), "tvp": TV, "tv": TV}
FIXED = {"geo": True, "icv": True, "tvp": False, "tv": False}
LEAK = {"geo": "physical", "icv": "physical", "tvp": "physical", "tv": "linear"}


def _run(order, params=PS):
    sched = inputs.stack_schedules([SCHEDS[k] for k in order])
    return mv.simulate_mean_value_batch(params, sched, fixed_rail=[FIXED[k] for k in order],
                                        leakage=[LEAK[k] for k in order], linear_leakage=LIN, n_save=N_SAVE)


ORDER = ("geo", "icv", "tvp", "tv")


@pytest.fixture(scope="module")
def batch():
    return _run(ORDER)


def test_batch_by_threads_equals_one_thread():
    """The batch dealt into 2 parts, one thread each (the CPU default on 2 cores), = one vmap. Three
    points: the parts are padded to equal size inside ``simulation._Threaded``."""
    order = ("geo", "icv", "tv")  # fixed and free rail, both leakage laws
    sched = inputs.stack_schedules([SCHEDS[k] for k in order])
    kw = dict(fixed_rail=[FIXED[k] for k in order], leakage=[LEAK[k] for k in order], linear_leakage=LIN,
              n_save=N_SAVE)
    one = mv.simulate_mean_value_batch(PS, sched, workers=1, **kw)
    two = mv.simulate_mean_value_batch(PS, sched, workers=2, **kw)
    for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "injected", "imv"):
        np.testing.assert_allclose(two.means[k], one.means[k], rtol=1e-9, err_msg=k)
    np.testing.assert_allclose(two.traces["p_rail"], one.traces["p_rail"], rtol=1e-9)
    assert two.means["hpp_delivered"].shape == (3,)


def test_batch_modes_agree_and_the_default_follows_the_leakage_law(batch):
    """``batch_mode="map"`` (the points one after the other, ``lax.map``) = the ``vmap`` batch, and
    the default picks ``vmap`` for a batch with the physical leakage law and ``map`` for one that
    runs only the linear law (measured faster that way on CPU, ``meanvalue.batch_mode_for``)."""
    assert batch.meta["batch_mode"] == "vmap"  # (mixed laws)
    mapped = mv.simulate_mean_value_batch(PS, inputs.stack_schedules([SCHEDS[k] for k in ORDER]),
                                          fixed_rail=[FIXED[k] for k in ORDER], leakage=[LEAK[k] for k in ORDER],
                                          linear_leakage=LIN, n_save=N_SAVE, batch_mode="map")
    assert mapped.meta["batch_mode"] == "map"
    # (not bitwise: vectorised code rounds differently and the adaptive steps follow: means 1.6e-8,
    # the free rail's transient 3.8e-7 measured, within the solver's rtol of 1e-6)
    for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "injected", "imv"):
        np.testing.assert_allclose(mapped.means[k], batch.means[k], rtol=1e-7, err_msg=k)
    np.testing.assert_allclose(mapped.traces["p_rail"], batch.traces["p_rail"], rtol=2e-6)
    assert mv.batch_mode_for(["linear", "linear"]) == "map"
    assert mv.batch_mode_for(["linear", "physical"]) == "vmap"
    with pytest.raises(ParameterError, match="batch_mode: one of"):
        mv.simulate_mean_value_batch(PS, inputs.stack_schedules([SCHEDS["geo"]] * 2), batch_mode="pmap")


def test_a_failed_point_of_a_batch_is_named_or_marked(batch, monkeypatch):
    """A batch point whose solve failed (here diffrax's verdict replaced, for the shared batch's
    compiled program): ``on_failure="raise"`` names it, ``"status"`` returns the other points as
    they are and the failed one with NaN numbers and its status (the cycle model's own failure is
    real in test_cycle_batch.py)."""
    real = mv._failures
    monkeypatch.setattr(mv, "_failures", lambda codes, ys: [None, "diffrax result max_steps_reached: (stand-in)"]
                        + real(codes, ys)[2:])
    with pytest.raises(mv.SimulationError, match=r"point 1 \(time-varying inputs: .*speed 2000.2000 rpm\): diffrax result max_steps_reached"):
        _run(ORDER)
    order = ORDER
    sched = inputs.stack_schedules([SCHEDS[k] for k in order])
    res = mv.simulate_mean_value_batch(PS, sched, fixed_rail=[FIXED[k] for k in order], on_failure="status",
                                       leakage=[LEAK[k] for k in order], linear_leakage=LIN, n_save=N_SAVE)
    assert res.failed == [1] and res.status[1] == "failed: diffrax result max_steps_reached: (stand-in)"
    assert res.status[0] == res.status[2] == res.status[3] == "converged"
    for name in ("means", "final", "summary"):  # the other points exactly as in the batch without a failure
        d, ref = getattr(res, name), getattr(batch, name)
        for k, v in d.items():
            assert np.isnan(v[1]), (name, k)
            np.testing.assert_array_equal(np.asarray(v)[[0, 2, 3]], np.asarray(ref[k])[[0, 2, 3]], err_msg=f"{name} {k}")
    assert np.isnan(res.traces["p_rail"][1]).all() and np.isfinite(res.traces["p_rail"][0]).all()
    assert res.point(1).status == res.status[1:2] and res.to_json()["status"] == res.status
    assert "4 points; 1 s, linear/physical leakage; params 'xpi_default'; 3 of 4 converged" in repr(res)
    assert batch.status == ["converged"] * 4


def test_trace_columns_carry_file_units(batch):
    """CSV columns as the inputs name them: the fuel temperature in °C (the model runs in K), and a
    dimensionless trace without a unit suffix."""
    cols = batch.point(2).trace_columns()
    np.testing.assert_allclose(cols["fuel_temperature_C"], 40.0, rtol=1e-12)
    assert "geometric_share" in cols and "mdv_latch" in cols and not any(c.endswith("_-") for c in cols)


def _pt(batch, key):
    return batch.point(ORDER.index(key))


# ------------------------------------------------------------------------------------ pump


def _p_open_hand():
    oc = P.ocv
    return 8 * (float(oc.preload) + float(oc.spring_rate) * float(oc.lift_set)) / (
        math.pi * (float(oc.cone_diameter) ** 2 + float(oc.poppet_diameter) ** 2))


def test_steady_state_geometric_flow_matches_hand_calculation_231(batch):
    """At 1000 rpm, IMV fully open, rail 1500 bar the geometric flow (2.31)-(2.32) limits."""
    r = _pt(batch, "geo")
    T0 = 313.15
    rho_lp = float(P.fluid.density(P.environment.tank_pressure, T0))
    p_line = r.summary["final_p_line_bar"] * BAR
    rho_hp = float(P.fluid.compressed_density(p_line + _p_open_hand(), T0))
    # (2.32) V_d = stroke R^2 pi; (2.31) with N = 1000 rpm, n_r = 2 lobes, n_cyl = 2 plungers
    v_d = 13e-3 * (4.5e-3) ** 2 * math.pi
    v_c = 0.5e-6
    m_hand = 1000 * v_d * rho_lp * 2 * 2 / 60 * (1 - (rho_hp * v_c / rho_lp - v_c) / v_d) * 1e3  # g/s
    assert r.final["hpp_inlet"] == pytest.approx(m_hand, rel=2e-4)
    assert r.final["geometric"] == pytest.approx(m_hand, rel=1e-9)
    assert r.summary["geometric_limit_share"] == 1.0
    assert r.final["icv_limit"] > 1.5 * r.final["hpp_inlet"]  # the ICV is far from limiting
    # steady state: what the IMV passes (minus the venturi) enters the pump; line passes it on
    m = r.means
    assert m["imv"] - m["venturi"] == pytest.approx(m["hpp_inlet"], rel=1e-6)
    assert m["hpp_delivered"] == pytest.approx(m["hpp_inlet"] - m["hpp_leakage"], rel=1e-12)
    assert m["orifice"] == pytest.approx(m["hpp_delivered"], rel=1e-6)
    # chamber pressure at the end of discharge = line + opening pressure (2.29), ~10 bar here
    assert r.summary["final_p_hp_bar"] - r.summary["final_p_line_bar"] == pytest.approx(_p_open_hand() / BAR, rel=1e-9)
    assert 8.0 < _p_open_hand() / BAR < 13.0


def test_icv_limit_is_active_and_choked_when_the_imv_restricts(batch):
    """20 % IMV at 2000 rpm: the gallery falls to near the vapor pressure and the choked ICV limits."""
    r = _pt(batch, "icv")
    assert r.summary["geometric_limit_share"] == 0.0
    p2 = r.summary["final_p_lp2_bar"] * BAR
    assert p2 < 0.5 * BAR  # far below the ~10 bar before the IMV: the inlet is choked
    assert r.final["hpp_inlet"] < 0.9 * r.final["geometric"]
    # hand calculation of the full-lift, one-way, choked ICV x n_plungers/2 (thesis 2.6.1, 2.6.3)
    T0 = 313.15
    pv = float(P.fluid.vapor_pressure(T0))
    assert r.final["hpp_inlet"] == pytest.approx(_icv_hand_g_s(p2, pv, T0), rel=1e-6)
    assert r.means["imv"] - r.means["venturi"] == pytest.approx(r.means["hpp_inlet"], rel=1e-6)


def _icv_hand_g_s(p_gallery, p_chamber, T0):
    """Full-lift ICV flow by hand (g/s), x n_plungers/2: (2.13)-(2.16) with D_h = 2 lift."""
    fl, ic = P.fluid, P.icv
    rho, mu = float(fl.density(P.environment.tank_pressure, T0)), float(fl.viscosity(P.environment.tank_pressure, T0))
    lift, db, dr = float(ic.lift_max), float(ic.bore_diameter), float(ic.rod_diameter)
    area = min(math.pi * db * lift, math.pi / 4 * (db**2 - dr**2))  # (2.13)
    dp = p_gallery - p_chamber
    lam = 2 * lift / mu * math.sqrt(2 * rho * dp)  # (2.15)-(2.16), D_h = 2 lift
    cd = float(ic.cd_max) * math.tanh(2 * lam / float(ic.lambda_crit))  # (2.14)
    return 2 / 2 * cd * area * math.sqrt(2 * rho * dp) * 1e3


def test_floating_plunger_icv_option_holds_the_gallery_above_the_cambox_pressure():
    """MeanValueOptions(icv_chamber="cambox"): the starved chamber fills at the cam-box pressure
    (floating plungers); the gallery sits just above it and the starved inlet is smaller than
    with the thesis's choked ICV — by hand, the same ICV law from the gallery to the cam box."""
    op = cr.operating_point(speed_rpm=2000, imv_area_percent=20, rail_pressure_bar=1500)
    fp = mv.simulate_mean_value(PS, op, 0.5, fixed_rail=True, options=mv.MeanValueOptions(icv_chamber="cambox"))
    th = mv.simulate_mean_value(PS, op, 0.5, fixed_rail=True)
    p_cb = float(P.environment.cambox_pressure)
    p2 = fp.summary["final_p_lp2_bar"] * BAR
    assert p_cb < p2 < p_cb + 0.5 * BAR
    assert fp.final["hpp_inlet"] == pytest.approx(_icv_hand_g_s(p2, p_cb, 313.15), rel=1e-6)
    assert th.final["hpp_inlet"] > 1.03 * fp.final["hpp_inlet"]
    with pytest.raises(cr.ParameterError, match="icv_chamber"):
        mv.MeanValueOptions(icv_chamber="tank")


def test_a_run_given_no_options_uses_the_leakage_law_its_set_was_fitted_with():
    """The mean-value model's shipped default ``xpi_calibrated_linear`` was fitted with the linear
    law (2.42): a run given no options uses that law with the set's own coefficients (by hand from
    its ``.leakage.json``), ``xpi_default`` (no coefficients) the physical cycle-average, and
    explicit options win."""
    import json
    from pathlib import Path

    op = cr.operating_point(speed_rpm=2000, imv_current_A=1.3, rail_pressure_bar=1500)
    mps = cr.default_params("mean-value")
    lin = mv.simulate_mean_value(mps, op, 0.5, fixed_rail=True)
    phys = mv.simulate_mean_value(mps, op, 0.5, fixed_rail=True, options=mv.MeanValueOptions())
    ref = mv.simulate_mean_value(PS, op, 0.5, fixed_rail=True)
    assert lin.meta["leakage_model"].startswith("linear")
    assert phys.meta["leakage_model"] == ref.meta["leakage_model"] == mv._LEAKAGE_RECORD["physical"]
    c = json.loads((Path(cr.parameters.__file__).parent / "xpi_calibrated_linear.leakage.json").read_text())
    p_line = lin.summary["final_p_line_bar"]  # (2.42) takes the line pressure: the rail's + the orifice drop
    assert 1500 < p_line < 1510
    hand = c["a1_g_s_per_A"] * 1.3 + c["a2_g_s_per_rpm"] * 2000 + c["a3_g_s_per_bar"] * p_line + c["a4_g_s"]
    assert lin.final["hpp_leakage"] == pytest.approx(hand, rel=1e-9)
    assert abs(phys.final["hpp_leakage"] / hand - 1) > 0.05


def test_linear_leakage_option_and_record(batch):
    """(2.42) with given coefficients; the physical default; the result records which is used."""
    r, g = _pt(batch, "tv"), _pt(batch, "tvp")
    # end of the schedule: 1.10 A, 1800 rpm; p_outlet = fuel-line pressure
    hand = -0.8 * 1.10 + (-2e-4) * 1800 + 1.2e-3 * r.summary["final_p_line_bar"] + 0.9
    assert r.final["hpp_leakage"] == pytest.approx(hand, rel=1e-9)
    assert "2.42" in r.meta["leakage_model"] and "2.33" in g.meta["leakage_model"]
    assert batch.meta["leakage_model"][ORDER.index("tv")] == r.meta["leakage_model"]
    assert r.meta["linear_leakage"]["a3_g_s_per_bar"] == pytest.approx(1.2e-3)
    # same inputs, different leakage: delivery and rail differ, the physical one is O(1 g/s)
    assert r.final["hpp_leakage"] != pytest.approx(g.final["hpp_leakage"], rel=1e-3)
    assert 0.3 < g.final["hpp_leakage"] < 3.0
    assert 0.3 < _pt(batch, "geo").final["hpp_leakage"] < 3.0


def _dense_leakage_reference(p_hp, p_in, m_stroke, speed, T0, n=4000):
    """Independent cycle-average: uniform grid in cam phase, isentrope inverted by bisection."""
    fl, hp, lk, env = P.fluid, P.hpp, P.leakage, P.environment
    h, a_pl, v_c = float(hp.stroke), math.pi / 4 * float(hp.plunger_diameter) ** 2, float(hp.dead_volume)
    rho = lambda p: np.asarray(fl.compressed_density(jnp.asarray(p), T0))  # noqa: E731
    r_in, r_hp = rho(p_in), rho(p_hp)
    phi = (np.arange(n) + 0.5) / n * 2 * np.pi
    x = h / 2 * (1 + np.cos(phi))
    dens = np.where(phi < np.pi, r_hp * v_c, r_hp * v_c + m_stroke) / (v_c + a_pl * (h - x))
    lo, hi = np.full(n, p_in), np.full(n, p_hp)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        below = rho(mid) < dens
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    p = np.where(dens <= r_in, p_in, np.where(dens >= r_hp, p_hp, 0.5 * (lo + hi)))
    v_up = -h / 2 * np.sin(phi) * speed * 2
    rho_lp = float(fl.density(env.tank_pressure, T0))
    mu_lp = float(fl.viscosity(env.tank_pressure, T0))
    tc = T0 + np.asarray(fl.temperature_rise(jnp.asarray(p)))
    mu_c = np.asarray(fl.viscosity(jnp.asarray(p), jnp.asarray(tc)))
    # Poiseuille viscosity Δp/∫dp/μ (log-linear μ between the ends), written out independently of the kernel
    d_mu = mu_c - mu_lp
    mu_eff = np.where(np.abs(d_mu) > 1e-9 * mu_lp, mu_c * mu_lp * np.log(mu_c / mu_lp) / np.where(d_mu == 0, 1, d_mu),
                      mu_lp)
    m = kleak.plunger_leakage(p, env.cambox_pressure, -v_up, x, 0.5 * (rho(p) + rho_lp), mu_eff,
                              hp.plunger_diameter, lk.clearance, tc - lk.reference_temperature, lk.length_min,
                              lk.length_max, lk.barrel_outer_radius, lk.barrel_youngs_modulus, lk.barrel_poisson_ratio,
                              lk.plunger_youngs_modulus, lk.plunger_poisson_ratio, lk.barrel_expansion,
                              lk.plunger_expansion)
    return 2 * float(np.mean(np.asarray(m)))


@pytest.mark.parametrize("p_hp_bar,p_in_bar,fill", [(2200, 2.0, 1.0), (1000, 0.03, 0.4)])
def test_physical_leakage_is_the_cycle_average_of_the_kernel(p_hp_bar, p_in_bar, fill):
    """Gauss pieces + quadratic isentrope vs a dense uniform average with exact inversion."""
    T0, speed = 313.15, 1500 * 2 * math.pi / 60
    fl, hp = P.fluid, P.hpp
    v_d, v_c = float(hp.stroke) * math.pi / 4 * float(hp.plunger_diameter) ** 2, float(hp.dead_volume)
    r_in = float(fl.compressed_density(p_in_bar * BAR, T0))
    r_hp = float(fl.compressed_density(p_hp_bar * BAR, T0))
    m_stroke = fill * r_in * (v_d + v_c) - r_hp * v_c
    c = mv._constants(P, GEO)
    got = float(_LEAK_FN(p_hp_bar * BAR, p_in_bar * BAR, m_stroke, speed, c["rho_lp"], c["mu_lp"]))
    ref = _dense_leakage_reference(p_hp_bar * BAR, p_in_bar * BAR, m_stroke, speed, T0)
    assert got == pytest.approx(ref, rel=3e-3)


_LEAK_FN = jax.jit(lambda a, b, m, w, r, mu: mv.mean_plunger_leakage(P, w, 313.15, a, b, m, r, mu))


def test_physical_leakage_gradients_finite_and_physical():
    """d(leak)/d(clearance) > 0, d(leak)/d(p_hp) > 0; finite at the incomplete-fill switch."""
    c = mv._constants(P, GEO)
    speed = 1500 * 2 * math.pi / 60
    v_full = P.hpp.dead_volume + P.hpp.stroke * math.pi / 4 * P.hpp.plunger_diameter**2
    rin = P.fluid.compressed_density(2e5, 313.15)

    def leak(clear, p_hp, m_stroke):
        q = eqx.tree_at(lambda z: z.leakage.clearance, P, clear)
        return mv.mean_plunger_leakage(q, speed, 313.15, p_hp, 2e5, m_stroke, c["rho_lp"], c["mu_lp"])

    m_full = rin * v_full - P.fluid.compressed_density(1.5e8, 313.15) * P.hpp.dead_volume
    g = jax.jit(jax.grad(leak, argnums=(0, 1, 2)))
    for m_stroke in (m_full, 0.999999 * m_full, 0.5 * m_full):
        d = [float(v) for v in g(P.leakage.clearance, 1.5e8, m_stroke)]
        assert all(np.isfinite(d))
        assert d[0] > 0 and d[1] > 0


def test_geometric_flow_limits_and_monotonicity():
    """(2.31): no decompression loss when rho_hp = rho_lp; the loss grows with rho_hp; ∝ speed."""
    w = 1500 * 2 * math.pi / 60
    v_d = 13e-3 * (4.5e-3) ** 2 * math.pi
    full = 1500 * v_d * 830.0 * 2 * 2 / 60
    assert float(mv.geometric_flow(P, w, 830.0, 830.0)) == pytest.approx(full, rel=1e-12)
    a, b = float(mv.geometric_flow(P, w, 830.0, 880.0)), float(mv.geometric_flow(P, w, 830.0, 900.0))
    assert b < a < full
    assert a == pytest.approx(full - 1500 / 60 * 4 * (880.0 - 830.0) * 0.5e-6, rel=1e-12)
    assert float(mv.geometric_flow(P, 2 * w, 830.0, 880.0)) == pytest.approx(2 * a, rel=1e-12)


_INLET = jax.jit(lambda p2, rpm: mv.hpp_mean_flows(
    P, eqx.tree_at(lambda o: o.speed, GEO, rpm * 2 * math.pi / 60), p2, 1.5e8, mv._constants(P, GEO),
    mv.MeanValueOptions(), None, False))


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 12e5), st.floats(500.0, 2300.0))
def test_inlet_is_a_smooth_min_of_geometric_and_icv(p2, rpm):
    """Inlet ≤ min(geometric, ICV) and within the documented smooth-min width of it; ICV one-way."""
    h = _INLET(p2, rpm)
    geo, icv, inlet = float(h["m_geometric"]), float(h["m_icv_limit"]), float(h["m_icv"])
    assert icv >= 0.0
    lo = min(geo, icv) - 2e-3 * geo * math.log(2) * 1.001
    assert lo <= inlet <= min(geo, icv) + 1e-15
    if p2 <= float(P.fluid.vapor_pressure(313.15)):
        assert icv == 0.0


def test_inlet_gradient_finite_at_the_switch_and_at_vapor_pressure():
    g = jax.jit(jax.grad(lambda p2: _INLET(p2, 1500.0)["m_icv"]))
    pv = float(P.fluid.vapor_pressure(313.15))
    # find the switch gallery pressure: ICV limit = geometric
    ps = np.linspace(pv + 1e3, 3e5, 400)
    d = np.array([float(_INLET(p, 1500.0)["m_icv_limit"] - _INLET(p, 1500.0)["m_geometric"]) for p in ps[::20]])
    p_sw = ps[::20][np.argmax(d > 0)]
    for p in (pv, pv + 1.0, p_sw, 1e5):
        v = float(g(p))
        assert np.isfinite(v) and v >= 0.0


# ------------------------------------------------------------------------------ system / ODE


def test_low_pressure_and_rail_flows_equal_the_cycle_model_assembly():
    """system_flows and _constants reproduce cycle.evaluate / cycle.precompute at the same state."""
    op = cr.operating_point(speed_rpm=1700, imv_current_A=1.2, injection_time_ms=2.0, rail_pressure_bar=1600)
    c = cycle.precompute(P, op)
    c_mv = mv._constants(P, op)
    for k in c_mv:
        assert float(c_mv[k]) == pytest.approx(float(c[k]), rel=1e-14), k
    rng = np.random.default_rng(3)
    n = P.structure.n_plungers
    for _ in range(2):
        p1, p2, pl, pr = rng.uniform(8, 11), rng.uniform(0.05, 9), rng.uniform(1500, 1700), rng.uniform(1450, 1650)
        y = dict(plunger_x=np.full(n, 6.0), plunger_v=np.zeros(n), icv_x=np.zeros(n), icv_v=np.zeros(n),
                 ocv_x=np.zeros(n), ocv_v=np.zeros(n), chamber_q=np.full(n, p2), p_lp1=p1, p_lp2=p2, p_line=pl,
                 p_rail=pr, mdv_latch=0.0, hpv_i=0.0, hpv_x=0.0, hpv_v=0.0)
        e = cycle.evaluate(0.0, jax.tree.map(jnp.asarray, y), P, op, False, c)
        s = mv.system_flows(P, op, c_mv, p1 * BAR, p2 * BAR, pl * BAR, pr * BAR, 0.0, 0.0, 0.0, 0.0)
        for k in ("m_lpp", "m_relief", "m_air_bleed", "m_imv", "m_venturi", "m_orifice", "m_mdv", "p_lpp_in",
                  "rho_line", "beta_line", "rho_rail", "beta_rail", "dlatch"):
            assert float(s[k]) == pytest.approx(float(e[k]), rel=1e-12, abs=1e-15), k


def test_mass_is_conserved_in_every_volume(batch):
    """Free-rail, time-varying run: stored-mass change of each volume = ∫ net flow (cum), ≤ 1e-6."""
    r = _pt(batch, "tvp")
    st_ = {k: np.asarray(v) for k, v in r.state.items()}
    m = mv.stored_masses(st_, P, TV, mv.MeanValueOptions())
    cum = r.cum  # kg
    dm = {k: np.asarray(v)[-1] - np.asarray(v)[0] for k, v in m.items()}
    c = {k: np.asarray(v)[-1] for k, v in cum.items()}
    throughput = c["lpp"]
    assert throughput > 0.01  # kg in 1 s: a real flow
    checks = {
        "lp1": c["lpp"] - c["relief"] - c["air_bleed"] - c["imv"],
        "lp2": c["imv"] - c["venturi"] - c["icv"],
        "line": c["ocv"] - c["orifice"],
        "rail": c["orifice"] - c["injected"] - c["pilot"] - c["static_leak"] - c["mdv"] - c["hpv"],
    }
    for k, flow in checks.items():
        assert abs(dm[k] - flow) <= 1e-6 * throughput, (k, dm[k], flow)
    assert abs(c["icv"] - c["leak"] - c["ocv"]) <= 1e-12 * throughput  # pump: delivered = inlet - leakage
    # the rail really moved (a meaningful balance), and no MDV trip
    assert np.ptp(r.traces["p_rail"]) > 5.0 and r.summary["mdv_tripped"] == 0.0


def test_an_imv_commanded_by_area_has_no_current_trace(batch, tmp_path):
    """A point whose IMV is commanded by area has no IMV current: its trace is NaN (an empty
    cell in the CSV), not the schedule channel's unused 0 A; a point commanded by current keeps its own."""
    geo, tv = _pt(batch, "geo"), _pt(batch, "tv")
    assert np.all(np.isnan(geo.traces["imv_current"])) and np.all(np.isfinite(geo.traces["imv_area"]))
    assert np.all(np.isfinite(tv.traces["imv_current"])) and np.all(tv.traces["imv_current"] > 0)
    import csv

    rows = list(csv.DictReader(open(geo.to_csv(tmp_path / "geo.csv"))))
    assert {r["imv_current_A"] for r in rows} == {""}  # (an empty cell: the value does not exist)


def test_the_mdv_warning_gives_the_advice_that_fits_the_run(batch, capsys):
    """The CLI's MDV-trip warning: for an IMV commanded by area it does not blame the IMV curve;
    for currents on the uncalibrated reference set it names the calibrated sets; a single run with
    the rail held gets the fixed-rail wording, as a table row does."""
    assert mv._by_area(_pt(batch, "geo")) and not mv._by_area(_pt(batch, "tv"))
    area = mv.mdv_warning("xpi_default", 0.06, True, where="row 2: ")
    assert area.startswith("WARNING: row 2: the MDV tripped at t = 0.06 s") and "IMV curve" not in area
    ref = mv.mdv_warning("xpi_default", 0.1, False)
    assert "xpi_calibrated_linear" in ref and "not the uncalibrated reference set xpi_default" in ref
    assert "IMV curve" not in mv.mdv_warning("xpi_calibrated_linear", 0.1, False)
    # with the set's provenance the advice follows the IMV curve's source, not the set's name: a
    # user's copy of the reference set gets it, a calibrated curve does not
    for name, expect in (("xpi_default", True), ("xpi_calibrated_linear", False), ("xpi_calibrated_cycle", False)):
        src = mv.imv_curve_source(cr.load_params(name))
        w = mv.mdv_warning("my_copy.toml", 0.1, False, imv_source=src)
        if expect:
            assert "is a first guess" in w and repr(src) in w and "xpi_calibrated_linear" in w, (name, w)
        else:
            assert "IMV curve" not in w, (name, w)
        assert "IMV curve" not in mv.mdv_warning("my_copy.toml", 0.1, True, imv_source=src)  # by area
    # a curve from elsewhere (a bench measurement, an override) is not called a first guess
    for src in ("measured on our flow bench, 2026-11", "override", ""):
        assert "IMV curve" not in mv.mdv_warning("my_copy.toml", 0.1, False, imv_source=src), src
    assert mv.imv_curve_source(cr.load_params("xpi_default").params) is None  # a bare pytree has no provenance
    from types import SimpleNamespace

    for fixed, text in ((True, "the fixed rail pressure is above its trigger"), (False, "In open loop")):
        mv.print_mdv_warning(SimpleNamespace(summary={"mdv_tripped": 1.0, "mdv_trip_time_s": 0.02},
                                             params_name="xpi_default", fixed_rail=fixed), False)
        assert text in capsys.readouterr().out


def test_time_varying_inputs_are_interpolated_between_rows(batch):
    r = _pt(batch, "tv")
    t, rpm, cur, et = (np.asarray(v, dtype=float) for v in TV_ROWS)
    ts = r.time_s
    np.testing.assert_allclose(r.traces["engine_speed"], np.interp(ts, t, rpm), rtol=1e-12)
    np.testing.assert_allclose(r.traces["imv_current"], np.interp(ts, t, cur), rtol=1e-12)
    np.testing.assert_allclose(r.traces["injection_time"], np.interp(ts, t, et), rtol=1e-12)
    # the IMV area follows the IMV curve at the interpolated current (shared kernel)
    area = [float(cycle.imv_effective_area(P, TV.at(float(x)))) * 1e6 for x in ts[::40]]
    np.testing.assert_allclose(r.traces["imv_area"][::40], area, rtol=1e-12)
    # and the schedule's own at(): midpoint of the IMV step
    op = TV.at(0.525)
    assert float(op.imv_current) == pytest.approx(1.2, rel=1e-12)
    assert float(op.speed) * 60 / (2 * math.pi) == pytest.approx(1500.0, rel=1e-12)
    assert float(TV.at(5.0).injection_time) == pytest.approx(5e-3)  # held after the last row


def test_batch_summary_is_the_point_by_point_summary(batch):
    """A batch's means, final flows and summary (computed for all points at once) equal those of
    each point's traces summarised alone (the single-run path), for two averaging windows; the
    batch holds fixed- and free-rail points and both leakage laws."""
    ys = {k: np.asarray(batch.traces[k]) / mv.TRACES[k][1] for k in mv.TRACES if k != "fuel_temperature"}
    ys["cum"] = {k: np.asarray(v) / mv.GRAM for k, v in batch.cum.items()}
    t = batch.time_s
    for i0 in (np.full(len(ORDER), N_SAVE // 2), np.array([0, 3, 150, N_SAVE - 2])):
        whole = mv._summarize(ys, t, i0, None)
        for i in range(len(ORDER)):
            one = mv._summarize(jax.tree.map(lambda a: a[i], ys), t[i], int(i0[i]), None)
            for d_all, d_one in zip(whole, one):
                assert set(d_all) == set(d_one)
                for k, v in d_one.items():
                    assert isinstance(v, float)
                    np.testing.assert_allclose(d_all[k][i], v, rtol=1e-12, atol=0, err_msg=f"point {i} {k}")
    np.testing.assert_array_equal(whole[2]["mdv_tripped"], batch.summary["mdv_tripped"])


def test_vmap_batch_equals_separate_runs(batch):
    """A point's result does not depend on its batch neighbours or position."""
    other = _run(("tv", "icv", "geo", "tvp"))
    for i_new, key in ((0, "tv"), (3, "tvp"), (1, "icv"), (2, "geo")):
        a, b = other.point(i_new), _pt(batch, key)
        np.testing.assert_allclose(a.traces["p_rail"], b.traces["p_rail"], rtol=1e-11)
        np.testing.assert_allclose(a.traces["m_hpp_inlet"], b.traces["m_hpp_inlet"], rtol=1e-9, atol=1e-12)
        assert a.means["hpp_delivered"] == pytest.approx(b.means["hpp_delivered"], rel=1e-9)


def test_gradients_of_the_final_rail_pressure(batch):
    """jax.grad of the final rail pressure wrt rail volume and the IMV table: finite, and equal
    to finite differences of the batched solve; the separate (unbatched) run equals the batch."""

    def final_rail(vol, table):
        q = eqx.tree_at(lambda z: (z.rail.volume, z.imv.table_effective_area), P, (vol, table))
        ys, _ = mv.solve(q, TV, n_save=2, fixed_rail=False, leakage="linear", linear_leakage=LIN,
                         options=mv.MeanValueOptions(max_steps=2048, checkpoints=2048))
        return ys["p_rail"][-1] / BAR

    vg = jax.jit(jax.value_and_grad(final_rail, argnums=(0, 1)))
    val, (g_vol, g_tab) = vg(P.rail.volume, P.imv.table_effective_area)
    # the separate run equals its batched twin to far below the solver tolerance (not bitwise:
    # vectorised code rounds differently and the adaptive steps follow)
    assert float(val) == pytest.approx(_pt(batch, "tv").summary["final_p_rail_bar"], rel=1e-7)
    assert np.isfinite(float(g_vol)) and np.all(np.isfinite(np.asarray(g_tab)))
    # central differences through the (already compiled) batched solve (steps large enough to
    # rise above the adaptive solver's noise, small enough for its curvature)

    def rail_end(q):
        return _pt(_run(ORDER, q), "tv").summary["final_p_rail_bar"]

    h = 1e-2
    vol = float(P.rail.volume)
    fd_vol = (rail_end(eqx.tree_at(lambda z: z.rail.volume, P, vol * (1 + h)))
              - rail_end(eqx.tree_at(lambda z: z.rail.volume, P, vol * (1 - h)))) / (2 * vol * h)
    assert float(g_vol) == pytest.approx(fd_vol, rel=2e-3)
    tab = P.imv.table_effective_area
    k = int(np.argmax(np.abs(np.asarray(g_tab) * np.asarray(tab))))
    h = 1e-3
    fd_tab = (rail_end(eqx.tree_at(lambda z: z.imv.table_effective_area, P, tab.at[k].mul(1 + h)))
              - rail_end(eqx.tree_at(lambda z: z.imv.table_effective_area, P, tab.at[k].mul(1 - h)))) / (
        2 * float(tab[k]) * h)
    assert float(g_tab[k]) == pytest.approx(fd_tab, rel=2e-3)
    assert float(g_tab[k]) > 0  # more IMV area -> more delivery -> higher rail pressure


def test_result_csv_json_and_plots(batch, tmp_path):
    r = _pt(batch, "tv")
    p = r.to_csv(tmp_path / "mv.csv")
    head = p.read_text().splitlines()[0].split(",")
    assert head[0] == "time_s" and "p_rail_bar" in head and "m_hpp_inlet_g_s" in head
    assert len(p.read_text().splitlines()) == N_SAVE + 1
    js = r.to_json()
    assert js["model"] == "mean-value" and "leakage_model" in js and js["summary"]["mean_hpp_inlet_g_s"] > 0
    pngs = r.plot(tmp_path)
    assert len(pngs) == 4 and all(q.stat().st_size > 5000 for q in pngs)
    cycle_means = sys.modules[cr.simulate.__module__].MEANS
    assert set(cycle_means) <= set(r.means)  # the same mean names as the cycle model


# ------------------------------------------------------------------------------ inputs


def test_rodas3_converges_with_order_three():
    """The Rosenbrock solver of the MV model: global error ∝ h³ on a nonlinear non-autonomous ODE
    with the exact solution y = (1/(1+t²), t − 1 + 1.5 e^(−t), arctan t)."""
    import diffrax

    def f(t, y, args):
        return jnp.array([-2.0 * t * y[0] ** 2, -y[1] + t, y[0]])

    exact = np.array([1 / 5, 1.0 + 1.5 * math.exp(-2.0), math.atan(2.0)])
    solver = mv.Rodas3(dynamic=(0, 1))  # y[2] does not feed back: its Jacobian column is exactly 0
    run = jax.jit(lambda dt: diffrax.diffeqsolve(diffrax.ODETerm(f), solver, 0.0, 2.0, dt, jnp.array([1.0, 0.5, 0.0]),
                                                 max_steps=256).ys[-1])
    err = [float(np.max(np.abs(np.asarray(run(2.0 / n)) - exact))) for n in (40, 80, 160)]
    assert err[0] / err[1] > 6.5 and err[1] / err[2] > 7.0


def test_rodas3_small_buffer_step_is_the_stacked_step():
    """The sequential-mode step (default, ``isolate=True``: one ``(n,)`` vector per phase, the
    Jacobian block inverted) and the first, stacked version (``isolate=False``: ``(nb, n)``
    buffers, LU) are the same method: same steps, same solution to rounding, and the same
    reverse-mode gradient."""
    import diffrax

    def f(t, y, args):
        return jnp.array([-args * t * y[0] ** 2, -y[1] + t, y[0]])

    def run(solver, k):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(f), solver, 0.0, 2.0, 0.01, jnp.array([1.0, 0.5, 0.0]), args=k,
                                  stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8), max_steps=4096)
        return sol.ys[-1], sol.stats["num_steps"]

    new = jax.jit(lambda k: run(mv.Rodas3(dynamic=(0, 1)), k))
    old = jax.jit(lambda k: run(mv.Rodas3(dynamic=(0, 1), isolate=False), k))
    (y_new, n_new), (y_old, n_old) = new(2.0), old(2.0)
    assert int(n_new) == int(n_old) > 20
    np.testing.assert_allclose(np.asarray(y_new), np.asarray(y_old), rtol=1e-12, atol=1e-14)
    g = [jax.grad(lambda k, r=r: r(k)[0][0])(2.0) for r in (lambda k: run(mv.Rodas3(dynamic=(0, 1)), k),
                                                            lambda k: run(mv.Rodas3(dynamic=(0, 1), isolate=False), k))]
    assert float(g[0]) == pytest.approx(float(g[1]), rel=1e-9) and float(g[0]) == pytest.approx(-2 / 25, rel=1e-5)


def test_schedule_segment_interpolates_as_the_whole_table():
    """``InputSchedule.segment(t)``: the two rows around t; ``at`` on it equals ``at`` on the whole
    schedule anywhere between those rows (what Rodas3's ``localize`` relies on), also at a row
    time and past the ends (clamped)."""
    s = inputs.read_inputs_csv(inputs.DRIVE_CYCLE_20MIN)
    t = np.asarray(s.time)
    probe = np.concatenate([t[[0, 1, 7, -2]], 0.5 * (t[3:9] + t[4:10]), [t[-1], t[-1] + 5.0, -1.0]])
    seg_at = jax.jit(lambda tt: s.segment(tt).at(tt))
    for tt in probe:
        a, b = s.at(tt), seg_at(tt)
        for k in ("speed", "imv_current", "injection_time", "fuel_temperature", "rail_pressure"):
            assert float(getattr(b, k)) == pytest.approx(float(getattr(a, k)), rel=1e-14, abs=1e-300), (tt, k)
    seg = s.segment(0.5 * (t[4] + t[5]))
    assert np.asarray(seg.time).tolist() == [t[4], t[5]]


def test_held_point_inputs_are_built_on_the_host_and_traced_alike():
    """The per-call host work of a mean-value run: ``constant_schedule`` of a concrete point
    builds numpy rows (no JAX dispatch per channel) and the same values as under ``jit``; a
    ParameterSet's pytree is converted to strong float64 once and reused by identity, while an
    edited set is converted anew (its Python float becomes a strong float64 leaf)."""
    import dataclasses

    import equinox as eqx

    from cyclerail import simulation as sim

    op = cr.operating_point(speed_rpm=1500, imv_current_A=1.3, injection_time_ms=2.0, rail_pressure_bar=1200)
    host = inputs.constant_schedule(op, 0.5, t0=1.0)
    traced = jax.jit(lambda o: inputs.constant_schedule(o, 0.5, t0=1.0))(op)
    assert isinstance(host.speed, np.ndarray) and isinstance(host.time, np.ndarray)
    assert np.asarray(host.time).tolist() == [1.0, 1.5] == np.asarray(traced.time).tolist()
    for k in ("speed", "imv_current", "injection_time", "fuel_temperature", "rail_pressure", "hpv_voltage"):
        assert np.asarray(getattr(host, k)).tolist() == [float(getattr(op, k))] * 2 == np.asarray(getattr(traced, k)).tolist()
    shifted = jax.jit(lambda t: inputs.constant_schedule(op, 0.5, t0=t).time)(2.0)  # a traced start time too
    assert np.asarray(shifted).tolist() == [2.0, 2.5]
    batch = inputs.constant_schedule(cr.stack([op, op]), np.array([0.5, 2.0]))
    assert np.asarray(batch.time).tolist() == [[0.0, 0.5], [0.0, 2.0]] and np.shape(batch.speed) == (2, 2)

    ps = cr.load_params("xpi_default")
    a, name = sim._as_params(ps)
    assert sim._as_params(ps)[0] is a and name == "xpi_default"
    edited = dataclasses.replace(ps, params=eqx.tree_at(lambda q: q.rail.volume, ps.params, 3.0e-5))
    b = sim._as_params(edited)[0]
    assert b is not a and not b.rail.volume.weak_type and b.rail.volume.dtype == jnp.float64
    assert float(b.rail.volume) == 3.0e-5 and float(a.rail.volume) == float(ps.params.rail.volume)


def _write(tmp_path, text):
    p = tmp_path / "in.csv"
    p.write_text(text)
    return p


def test_inputs_csv_reader_validates_at_the_edge(tmp_path):
    ok = "time_s,engine_speed_rpm,imv_current_A,injection_time_ms\n0,1000,1.2,2\n10,2000,1.0,3\n"
    s = inputs.read_inputs_csv(_write(tmp_path, ok))
    assert s.n_rows == 2 and float(s.at(5.0).speed) * 60 / (2 * math.pi) == pytest.approx(1500.0)
    assert float(s.at(5.0).fuel_temperature) == pytest.approx(313.15)
    with pytest.raises(ParameterError, match=r"in.csv:3: column engine_speed_rpm: 5000 .*\[100, 4000\] rpm"):
        inputs.read_inputs_csv(_write(tmp_path, ok.replace("10,2000", "10,5000")))
    with pytest.raises(ParameterError, match=r":3: column time_s: 0 s is not after"):
        inputs.read_inputs_csv(_write(tmp_path, ok.replace("10,2000", "0,2000")))
    with pytest.raises(ParameterError, match=r"needs a column injection_time_ms"):
        inputs.read_inputs_csv(_write(tmp_path, "time_s,engine_speed_rpm,imv_current_A\n0,1,1\n1,1,1\n"))
    with pytest.raises(ParameterError, match=r":2: column imv_current_A: missing value"):
        inputs.read_inputs_csv(_write(tmp_path, ok.replace("0,1000,1.2,2", "0,1000,,2")))
    with pytest.raises(ParameterError, match=r"column fuel_temperature_C: 150 .*\[-20, 120\]"):
        inputs.read_inputs_csv(_write(tmp_path, "time_s,engine_speed_rpm,imv_current_A,injection_time_ms,"
                                                "fuel_temperature_C\n0,1000,1,1,40\n1,1000,1,1,150\n"))
    # a fuel temperature given for a file without the column fills it; for a file with it, an error
    warm = inputs.read_inputs_csv(_write(tmp_path, ok), fuel_temperature_C=80.0)
    assert float(warm.at(5.0).fuel_temperature) == pytest.approx(353.15)
    both = "time_s,engine_speed_rpm,imv_current_A,injection_time_ms,fuel_temperature_C\n0,1000,1,1,40\n1,1000,1,1,50\n"
    with pytest.raises(ParameterError, match=r"in.csv: has a fuel_temperature_C column, and a fuel temperature of 80"):
        inputs.read_inputs_csv(_write(tmp_path, both), fuel_temperature_C=80.0)
    # a misspelled optional column is an error, not a silently used default (40 C here)
    with pytest.raises(ParameterError, match=r"unknown column\(s\) 'fuel_temp_C'; .* fuel_temperature_C"):
        inputs.read_inputs_csv(_write(tmp_path, both.replace("fuel_temperature_C", "fuel_temp_C")))
    with pytest.raises(ParameterError, match=r"in.csv:3: 5 fields, the header has 4"):
        inputs.read_inputs_csv(_write(tmp_path, ok.replace("10,2000,1.0,3", "10,2000,1.0,3,7")))
    with pytest.raises(ParameterError, match=r"in.csv:2: 5 fields, the header has 4"):  # in the first row too
        inputs.read_inputs_csv(_write(tmp_path, ok.replace("0,1000,1.2,2", "0,1000,1.2,2,7")))
    # a spreadsheet's trailing commas (an unnamed, empty column) are accepted; values under no name are not
    trail = inputs.read_inputs_csv(_write(tmp_path, ok.replace("\n", ",\n")))
    assert trail.n_rows == 2 and float(trail.at(5.0).speed) == pytest.approx(float(s.at(5.0).speed))
    with pytest.raises(ParameterError, match="a column without a name holds values"):
        inputs.read_inputs_csv(_write(tmp_path, ok.replace("injection_time_ms\n", "injection_time_ms,\n")
                                      .replace("0,1000,1.2,2", "0,1000,1.2,2,7")))
    # an HPV voltage for a set without the HPV would be ignored: an error, before anything is compiled
    hpv = inputs.read_inputs_csv(_write(tmp_path, "time_s,engine_speed_rpm,imv_current_A,injection_time_ms,"
                                                  "hpv_voltage_V\n0,1000,1,1,5\n1,1000,1,1,5\n"))
    with pytest.raises(ParameterError, match=r"hpv_voltage_V is set \(up to 5 V\).*structure.hpv_enabled"):
        mv.simulate_mean_value(cr.load_params("xpi_default"), hpv)


def test_shipped_20min_drive_cycle_is_the_generator_output_inside_the_envelope(tmp_path):
    fresh = inputs.write_drive_cycle_csv(tmp_path / "dc.csv")
    assert fresh.read_text() == inputs.DRIVE_CYCLE_20MIN.read_text()
    s = inputs.read_inputs_csv(inputs.DRIVE_CYCLE_20MIN)
    t = np.asarray(s.time)
    rpm = np.asarray(s.speed) * 60 / (2 * math.pi)
    cur, et = np.asarray(s.imv_current), np.asarray(s.injection_time) * 1e3
    assert t[0] == 0.0 and t[-1] == 1200.0
    assert 500 - 1e-6 <= rpm.min() and rpm.max() <= 2300 + 1e-6 and np.ptp(rpm) > 1500
    assert 0.85 - 1e-9 <= cur.min() and cur.max() <= 1.67 + 1e-9
    assert 0.0 <= et.min() and et.max() <= 8.0 + 1e-9
    dt = np.diff(t)
    jump = np.abs(np.diff(rpm)) + 500 * np.abs(np.diff(cur))
    assert np.any((dt <= 0.5) & (jump > 50))  # steps
    assert np.any((dt >= 3.0) & (np.abs(np.diff(rpm)) > 300))  # ramps
    cut = s.cut(60.0, 180.0)
    assert float(cut.time[-1]) == pytest.approx(120.0)
    for x in (0.0, 17.3, 119.9):
        assert float(cut.at(x).speed) == pytest.approx(float(s.at(60.0 + x).speed), rel=1e-12)


def test_a_leakage_override_that_the_linear_law_ignores_is_named():
    """``--set leakage.*`` under the linear fit (2.42) changes nothing: the CLIs print this note."""
    note = mv.unused_leakage_overrides({"leakage.clearance_um": 8.0, "rail.volume_cm3": 40.0}, "linear")
    assert "leakage.clearance_um" in note and "rail.volume_cm3" not in note and "(2.42)" in note
    assert mv.unused_leakage_overrides({"leakage.clearance_um": 8.0}, "physical") is None
    assert mv.unused_leakage_overrides({"rail.volume_cm3": 40.0}, "linear") is None
    assert mv.unused_leakage_overrides(None, "linear") is None


def test_the_pump_delivers_nothing_rather_than_drawing_back_from_the_line():
    """Delivered = max(inlet − leakage, 0), the OCV being one-way. With the linear fit (2.42) of the
    shipped set at 1510 bar line pressure the law asks for 7.93 g/s of leakage; a starved gallery
    (300 Pa above the vapor pressure, as a nearly closed IMV leaves it) lets in 4.1 g/s, which then
    all leaks. Where the pump delivers (1000 Pa: 10.5 g/s in), the flows are inlet − leakage exactly."""
    from cyclerail import cycle

    ps = cr.load_params("xpi_calibrated_linear")
    P, lin, o = ps.params, mv.linear_leakage_of(ps), mv.MeanValueOptions(leakage="linear")
    op = cr.operating_point(speed_rpm=1200, imv_current_A=2.5, injection_time_ms=3, rail_pressure_bar=1500)
    c = cycle.precompute(P, op)
    law = float(lin.flow(op.imv_current, 1200.0, 1510e5))  # kg/s
    for dp, starved in ((300.0, True), (1000.0, False)):
        h = mv.hpp_mean_flows(P, op, c["p_vapor"] + dp, 1510e5, c, o, lin)
        m_in, m_del, m_leak = (float(h[k]) for k in ("m_icv", "m_target", "m_leak"))
        assert m_del >= 0.0 and m_in == pytest.approx(m_del + m_leak, rel=1e-14)
        if starved:
            assert law > m_in and m_del == 0.0 and m_leak == m_in
        else:
            assert m_in - law > mv.DELIVERY_WIDTH and m_leak == pytest.approx(law, rel=1e-12)


def test_core_solve_takes_a_parameter_sets_law_and_refuses_placeholder_coefficients(monkeypatch):
    """``meanvalue.solve`` given the ParameterSet runs the law and coefficients the set was calibrated
    with, as the drivers do; given the bare SI pytree with the linear law it needs the coefficients
    (before, only the pytree was taken, so the shipped xpi_calibrated_linear ran the physical law:
    1014 instead of 2052 bar with the sets of that day, and leakage="linear" alone ran the
    representative placeholder coefficients). No compilation: the
    run itself is replaced by a probe of what it is handed."""
    ps = cr.load_params("xpi_calibrated_linear")
    sched = mv.constant_schedule(cr.operating_point(speed_rpm=1000, imv_current_A=1.3, injection_time_ms=2,
                                                    rail_pressure_bar=1500), 0.1)
    seen = {}

    def probe(params, sched, lin, rail0, sw, n_save, opts):
        seen.update(params=params, lin=lin, linear=sw["linear"])
        return {}, 0, 0, 0

    monkeypatch.setattr(mv, "_solve_one", probe)
    mv.solve(ps, sched, n_save=2)
    assert seen["linear"] is True and seen["params"] is ps.params
    coef = ps.linear_leakage
    assert float(seen["lin"].a3_g_s_per_bar) == pytest.approx(coef["a3_g_s_per_bar"], rel=1e-15)
    assert float(seen["lin"].a4_g_s) == pytest.approx(coef["a4_g_s"], rel=1e-15)
    mv.solve(ps.params, sched, n_save=2)  # the bare pytree: physical, as documented
    assert seen["linear"] is False
    for kw in (dict(leakage="linear"), dict(options=mv.MeanValueOptions(leakage="linear"))):
        with pytest.raises(ParameterError, match=r"linear leakage law \(2.42\) needs its coefficients"):
            mv.solve(ps.params, sched, n_save=2, **kw)
    mv.solve(ps.params, sched, n_save=2, leakage="linear", linear_leakage=mv.linear_leakage_of(ps))
    assert seen["linear"] and float(seen["lin"].a4_g_s) == pytest.approx(coef["a4_g_s"], rel=1e-15)
    with pytest.raises(ParameterError, match=r"needs its coefficients"):  # a set without (2.42) coefficients
        mv.solve(cr.load_params("xpi_calibrated"), sched, n_save=2, leakage="linear")
    mv.solve(cr.load_params("xpi_calibrated"), sched, n_save=2)  # its own law: physical
    assert seen["linear"] is False


def test_inputs_csv_shares_the_table_checks(tmp_path):
    """An inputs file gets the checks of every table (``operating.read_csv_table``): a column named
    twice is an error (``csv.DictReader`` silently kept the last one), a byte-order mark is not part
    of the first name."""
    f = tmp_path / "in.csv"
    f.write_text("time_s,engine_speed_rpm,imv_current_A,injection_time_ms,injection_time_ms\n0,1000,1.2,2,5\n1,1000,1.2,2,5\n")
    with pytest.raises(ParameterError, match=r"'injection_time_ms' appear more than once"):
        inputs.read_inputs_csv(f)
    f.write_bytes("\ufefftime_s,engine_speed_rpm,imv_current_A,injection_time_ms\n0,1000,1.2,2\n1,1000,1.2,2\n".encode("utf-8"))
    assert inputs.read_inputs_csv(f).n_rows == 2
