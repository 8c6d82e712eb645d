"""The cycle model over time-varying inputs (cyclerail.cycle_inputs)."""

import math
import time

import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import cycle
from cyclerail.cycle_inputs import crank_angle, simulate_cycle_inputs
from cyclerail.inputs import DRIVE_CYCLE_20MIN, constant_schedule, read_inputs_csv, schedule_from_points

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


@pytest.mark.slow
@pytest.mark.parametrize("window", list(DRIVE_WINDOWS))
def test_drive_cycle_cut_cycle_model_next_to_mean_value(window):
    """The issue's slow-lane run: the cycle model over a cut of the shipped drive cycle, next to
    the mean-value model on the same inputs (progress and wall time are printed per chunk).

    With the cycle model's calibrated set: the drive cycle's IMV currents need a calibrated IMV
    curve (with the uncalibrated reference set xpi_default the rail reaches the MDV trigger within 0.2 s of either
    window and the rest is limp-home regulation; before 2026-12-13 this test ran that)."""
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
    # same inputs, same injector law: the injected mass over the cut agrees with the MV model
    # to the extent the rail pressures agree (injected ∝ sqrt(Δp))
    ratio = res.means["injected"] / mv.means["injected"]
    p_ratio = res.summary["mean_p_rail_bar"] / mv.summary["mean_p_rail_bar"]
    assert abs(ratio - 1.0) < 0.2 and abs(p_ratio - 1.0) < 0.3
