"""The cycle model over time-varying inputs (cyclerail.cycle_inputs)."""

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import cycle
from cyclerail.cycle_inputs import crank_angle, simulate_cycle_inputs
from cyclerail.inputs import DRIVE_CYCLE_20MIN, constant_schedule, read_inputs_csv, schedule_from_points
from cyclerail.kernels import injector, smooth

PS = cr.load_params("xpi_default")
RPM = 2 * math.pi / 60


def test_crank_angle_is_the_integral_of_the_piecewise_linear_speed():
    ops = cr.stack([cr.operating_point(speed_rpm=r, imv_area_percent=50, rail_pressure_bar=1500)
                    for r in (600.0, 1200.0, 1200.0)])
    sched = schedule_from_points([1.0, 3.0, 4.0], ops)
    w0, w1 = 600 * RPM, 1200 * RPM
    # hand: trapezoid of a linear ramp, then constant; before/after the table: constant speed
    assert float(crank_angle(sched, 1.0)) == pytest.approx(0.0, abs=1e-12)
    assert float(crank_angle(sched, 2.0)) == pytest.approx(w0 * 1.0 + 0.5 * (w1 - w0) / 2.0 * 1.0, rel=1e-13)
    assert float(crank_angle(sched, 3.0)) == pytest.approx(0.5 * (w0 + w1) * 2.0, rel=1e-13)
    assert float(crank_angle(sched, 3.5)) == pytest.approx(0.5 * (w0 + w1) * 2.0 + 0.5 * w1, rel=1e-13)
    assert float(crank_angle(sched, 5.0)) == pytest.approx(0.5 * (w0 + w1) * 2.0 + 2.0 * w1, rel=1e-13)
    assert float(crank_angle(sched, 0.5)) == pytest.approx(-0.5 * w0, rel=1e-13)


def _one_rev(rpm):
    return 2 * math.pi / (rpm * RPM)


def test_constant_inputs_reproduce_the_constant_point_driver():
    """A constant schedule through the warped-time right-hand side, in two chunks with a state
    carried across, gives the constant-point free-rail run (same ODE, same steps) to 1e-6."""
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500, injection_time_ms=1.0)
    T = 2 * _one_rev(1500)
    res = simulate_cycle_inputs(PS, constant_schedule(op, T), save_dt_s=T / 4, chunk_s=T / 2)
    ref = cr.simulate(PS, op, revolutions=2, warmup_revolutions=0, fixed_rail=False, save_step_deg=10.0)
    assert res.stats["chunks"] == 2
    assert res.pressures["p_rail"][-1] == pytest.approx(ref.summary["final_p_rail_bar"], rel=1e-6)
    for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "injected", "pilot", "imv", "venturi"):
        assert res.means[k] == pytest.approx(ref.means[k], rel=1e-5, abs=1e-6), k
    # flows per saved interval average to the run mean
    dt = np.diff(res.time_s)
    assert np.sum(res.flows["hpp_delivered"] * dt) / T == pytest.approx(res.means["hpp_delivered"], rel=1e-12)
    # traces.csv names its flows as the mean-value model's traces of the same run (m_<flow>_g_s)
    cols = res.trace_columns()
    assert {"m_hpp_inlet_g_s", "m_static_leakage_g_s", "m_injected_g_s", "p_rail_bar"} <= set(cols)
    assert np.isnan(cols["m_hpp_inlet_g_s"][0])  # (the first row has no interval: an empty cell in the CSV)


def test_speed_ramp_conserves_rail_mass_and_counts_injections():
    """A speed ramp (1200 → 1800 rpm) over two revolutions: the rail mass balance closes and the
    crank angle is the integrated speed (same compiled chunk solve as the constant test)."""
    lo = cr.operating_point(speed_rpm=1200, imv_area_percent=50, rail_pressure_bar=1500, injection_time_ms=1.0)
    hi = cr.operating_point(speed_rpm=1800, imv_area_percent=50, rail_pressure_bar=1500, injection_time_ms=1.0)
    T = 2 * _one_rev(1500)
    sched = schedule_from_points([0.0, T], cr.stack([lo, hi]))
    res = simulate_cycle_inputs(PS, sched, save_dt_s=T / 4, chunk_s=T / 2)
    y0 = cycle.initial_state(PS.params, sched.first(), False)
    m0 = cycle.stored_masses(y0, PS.params, sched.first())["rail"]
    y1 = {k: (jnp.asarray(v) if not isinstance(v, dict) else v) for k, v in res.final_state.items()}
    m1 = cycle.stored_masses(y1, PS.params, sched.at(T))["rail"]
    c = {k: float(np.sum(v)) * 1e-3 for k, v in res.final_state["cum"].items()}
    net = c["orifice"] - c["injected"] - c["pilot"] - c["static_leak"] - c["mdv"] - c["hpv"]
    assert float(m1 - m0) == pytest.approx(net, rel=1e-6, abs=1e-9)
    assert np.all(np.isfinite(res.pressures["p_rail"]))
    # crank angle at the end: the mean speed (1500 rpm) times T = two revolutions
    assert float(crank_angle(sched, T)) == pytest.approx(4 * math.pi, rel=1e-12)


def test_bad_inputs_named():
    with pytest.raises(cr.ParameterError, match="save_dt_s"):
        op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
        simulate_cycle_inputs(PS, constant_schedule(op, 0.1), save_dt_s=100.0)
    # a spacing longer than the run would save its two ends only (a "mean" pressure of two samples)
    with pytest.raises(cr.ParameterError, match="span of 0.1 s"):
        simulate_cycle_inputs(PS, constant_schedule(op, 0.1), save_dt_s=0.2)


# Windows of the shipped 20-minute drive cycle (start s, end s) for the slow lane. Measured cost
# of the cycle model on drive-like inputs (2026-12-12, 2-core CPU): the first second of the
# 2-minute window (1334 rpm, IMV 1.33 A -> 1.53 A, throttled) took 673 s wall including the
# compilation, on a machine shared with the test suite; the whole window needs many hours here.
DRIVE_WINDOWS = {
    # 2200 rpm, the load step at 602.6 s (IMV 1.12 -> 0.85 A, ET 2.49 -> 4.55 ms)
    "5s-load-step": (600.0, 605.0),
    # the 2-minute cut: a throttled 1334 rpm phase (IMV 1.33-1.62 A), the step to
    # 2200 rpm, load steps at 2200-2230 rpm, a nearly closed IMV (1.67 A), the drop to 1674 rpm
    "2min": (546.0, 666.0),
}


def _check_drive_window(ps, sched, res, mv):
    """The physics asserted on a cycle-model run ``res`` over ``sched`` and the mean-value run
    ``mv`` on the same inputs (see the test's docstring); returns the measured numbers."""
    P = ps.params
    inj, env = P.injector, P.environment
    n = len(P.structure.active_cylinders)
    t = np.asarray(res.time_s)
    dt = np.diff(t)
    # 1. every control volume of the cycle model: stored-mass change = integrated in - out
    y0 = cycle.initial_state(P, sched.first(), False)
    y1 = {k: (jnp.asarray(v) if not isinstance(v, dict) else v) for k, v in res.final_state.items()}
    masses = jax.jit(cycle.stored_masses)  # (eager: ~9 s of op-by-op compiles; jitted ~1 s)
    m0 = masses(y0, P, sched.first())
    m1 = masses(y1, P, sched.at(float(sched.time[-1])))
    c = {k: (np.asarray(res.final_state["cum"][k]) - np.asarray(y0["cum"][k])) * 1e-3 for k in y0["cum"]}  # kg
    balance = {
        "chamber": (c["icv"], c["ocv"] + c["leak"]),
        "lp1": (c["lpp"], c["relief"] + c["air_bleed"] + c["imv"]),
        "lp2": (c["imv"], c["venturi"] + np.sum(c["icv"])),
        "line": (np.sum(c["ocv"]), c["orifice"]),
        "rail": (c["orifice"], c["injected"] + c["pilot"] + c["static_leak"] + c["mdv"] + c["hpv"]),
    }
    for vol, (inflow, outflow) in balance.items():
        err = np.abs(np.asarray(m1[vol]) - np.asarray(m0[vol]) - (inflow - outflow)) / np.maximum(np.abs(inflow), 1e-12)
        assert np.all(err <= 1e-6), (vol, err)
    # 2. exact time-mean rail pressures: the static leakage is linear in it, n*k*(p - p_tank)
    nk, p_tank = n * float(inj.static_leakage_coefficient), float(env.tank_pressure)
    p_int = np.asarray(res.flows["static_leakage"]) * 1e-3 / nk + p_tank  # Pa, mean over each saved interval
    p_cyc = res.means["static_leakage"] * 1e-3 / nk + p_tank
    p_mv = mv.means["static_leakage"] * 1e-3 / nk + p_tank
    # (bookkeeping, not physics: the interval flows and the run's mean come from the same cum state)
    assert np.sum(p_int * dt) / np.sum(dt) == pytest.approx(p_cyc, rel=1e-9)
    # 3. the injector law (2.43) x closed-form masses at the pressure the rail had (interval means),
    #    the inputs at 10 points per interval
    K = 10
    tt = (t[:-1, None] + (np.arange(K)[None, :] + 0.5) / K * dt[:, None]).ravel()
    op = jax.vmap(sched.at)(jnp.asarray(tt))
    p = np.repeat(p_int, K)
    fl = injector.mean_injector_flows(
        op.speed * 60 / (2 * math.pi), n, op.injection_time, p, env.cylinder_pressure, p_tank,
        P.fluid.density(p, op.fuel_temperature), inj.nozzle_effective_area, inj.delay_open, inj.delay_close,
        inj.ramp_open, inj.ramp_close, inj.pilot_effective_area, inj.pilot_close_delay, inj.pilot_ramp,
        inj.static_leakage_coefficient)
    gate = smooth.smoothstep01(op.injection_time / cycle.ET_GATE_S)
    span = t[-1] - t[0]
    law = {k: 1e3 * float(jnp.sum((gate * getattr(fl, k)).reshape(-1, K).mean(axis=1) * dt)) / span
           for k in ("injected", "pilot")}
    out = dict(injected_vs_law=res.means["injected"] / law["injected"], pilot_vs_law=res.means["pilot"] / law["pilot"])
    assert abs(out["injected_vs_law"] - 1.0) < 0.02 and abs(out["pilot_vs_law"] - 1.0) < 0.01, out
    # 4. next to the mean-value model: the App. D gap of the pump inlet, the rail balance, sqrt(dp)
    out.update(inlet_ratio=res.means["hpp_inlet"] / mv.means["hpp_inlet"],
               injected_ratio=res.means["injected"] / mv.means["injected"], p_ratio=p_cyc / p_mv,
               p_cyc_bar=p_cyc / 1e5, p_mv_bar=p_mv / 1e5)
    assert 0.88 <= out["inlet_ratio"] <= 1.02, out
    assert out["injected_ratio"] == pytest.approx(out["inlet_ratio"], rel=0.02), out
    sqrt_ratio = math.sqrt((p_cyc - float(env.cylinder_pressure)) / (p_mv - float(env.cylinder_pressure)))
    assert out["injected_ratio"] == pytest.approx(sqrt_ratio, rel=0.03), out
    return out


@pytest.mark.slow
@pytest.mark.parametrize("window", list(DRIVE_WINDOWS))
def test_drive_cycle_cut_cycle_model_next_to_mean_value(window):
    """The issue's slow-lane run: the cycle model over a cut of the shipped drive cycle, next to
    the mean-value model on the same inputs (progress and wall time are printed per chunk).

    With the cycle model's calibrated set: the drive cycle's IMV currents need a calibrated IMV
    curve (with the uncalibrated reference set xpi_default the rail reaches the MDV trigger within 0.2 s of either
    window and the rest is limp-home regulation; before 2026-12-13 this test ran that).

    What is asserted (:func:`_check_drive_window`), and where the numbers come from (measured on
    the 5-s window 2026-12-22, 2-core CPU; the 2-minute cut does not finish in a session, ~8-9 h,
    and is unmeasured: its bounds are the same physics):

    1. Mass conservation of every control volume over the cut (chambers, LP1, gallery, line, rail):
       stored-mass change = integrated in − out, ≤ 1e-6 of the inflow (measured ≤ 3.2e-8, chambers;
       rail 5e-14), as the constant-point test in test_cycle.py.
    2. The exact time-mean rail pressure of each model from its static injector leakage, which is
       linear in it (paper (15) F_lkg = n·k·(p − p_tank)): cumulative masses average exactly, where
       the saved states (every 0.1 s) alias the cycle model's rail pulsation (each ~0.4 g injection
       takes 1.6 % of the ~26 g in the 30-cm³ rail: several hundred bar at β ≈ 2.5–3 GPa; the saved
       samples, which ``summary["mean_p_rail_bar"]`` averages, read 1240–1850 bar after the start in
       a pattern that repeats every 0.6 s = 11 engine cycles): 1514 bar against the summary's 1580
       (mean-value model 1649 bar).
    3. Same injector law in both models: the cycle model's injected and pilot masses over the cut
       equal the mean-value closed forms (thesis (2.43) × the needle-lift and pilot-window
       integrals, kernels/injector.py) at the pressure the rail had in each saved interval (the
       inputs sampled 10 times per interval, the ET step at 602.6 s included): measured −0.53 % and
       −0.04 %, bounds 2 % and 1 %; the injected residual is where the injections sit in the rail's
       pulsation. An injection per revolution instead of per 2 misses it by 2×; the energising-time
       step 0.2 s off (the warped crank time of cycle_inputs) moves the ratios by 2–3 % (measured by
       shifting the law's inputs 0.2 s either way: injected −3.0 / +2.0 %, pilot ∓2.2 %).
    4. Next to the mean-value model: where the IMV limits the inlet the mean-value model's pump
       takes 7–11 % more than the cycle model's (README "Cycle model vs mean-value model", App. D
       cases 2–5, 9), where the plungers limit it within 0.5 %: inlet ratio cycle/MV in
       [1/1.11, 1/0.995] = [0.90, 1.005], widened to [0.88, 1.02] for the transient and the other
       set (measured 0.946). Rail balance: the injected ratio follows the inlet ratio (leakage,
       pilot and the stored mass a few % of the flow; measured 0.9495 against 0.9464, bound 2 %);
       injected ∝ √Δp at the same energising times: the injected ratio is √(p ratio) of item 2
       (0.9581, measured 0.9 % off: the pulsation phase of item 3 and the spread of p over the cut;
       bound 3 %). Before: |injected ratio − 1| < 0.2 and |ratio of the aliased sample means − 1| < 0.3.
    """
    from cyclerail.meanvalue import simulate_mean_value

    ps = cr.load_params("xpi_calibrated_cycle")
    sched = read_inputs_csv(DRIVE_CYCLE_20MIN).cut(*DRIVE_WINDOWS[window])
    t_start = time.perf_counter()
    res = simulate_cycle_inputs(ps, sched, save_dt_s=0.1, chunk_s=1.0,
                                progress=lambda d, t: print(f"  {d:.1f}/{t:.0f} s simulated, "
                                                            f"{time.perf_counter() - t_start:.0f} s wall", flush=True))
    print(f"cycle model: {time.perf_counter() - t_start:.0f} s wall for {float(sched.time[-1]):g} s simulated")
    mv = simulate_mean_value(ps, sched, save_dt_s=0.1)
    assert np.all(np.isfinite(res.pressures["p_rail"]))
    assert not mv.summary["mdv_tripped"] and np.max(res.pressures["p_rail"]) < 3000.0  # normal operation
    print("cycle:", res.summary, "\nmean-value:", mv.summary)
    print("cycle means:", res.means, "\nmean-value means:", mv.means)
    print("checks:", _check_drive_window(ps, sched, res, mv))
