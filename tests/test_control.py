"""Control-oriented models (issue 7): linearization, identification, closed loop, tuning, CLI.

Compile budget: every test shares one parameter structure (HPV enabled), one stationary-solve
program, one Jacobian program, one closed-loop program (``N_SAVE`` saved points, scenarios padded
to the same row bucket; the controller mode is a traced switch) and one forward-mode gradient.

Operating points (800 rpm, the paper's speed):
- ``OP_HPV``: IMV 1.0 A, 1 ms injections, HPV 1.0 V — the HPV open and discharging (≈393 bar);
- ``OP_IMV``: IMV 1.55 A, 3 ms, HPV 24 V — the HPV held shut (8 A·35 N/A ≫ rail force),
  the IMV meters (≈911 bar).
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import control as C
from cyclerail import identification as ident
from cyclerail import linearize as L
from cyclerail import meanvalue as mv
from cyclerail.kernels.rail_bulk import paper_bulk_modulus
from cyclerail.parameters import ParameterError

N_SAVE = 3061  # shared by every closed/open-loop run (one compilation) ...
PAD_ROWS = 1024  # ... with every scenario padded to the same number of rows


@pytest.fixture(scope="module")
def ps():
    return cr.load_params("xpi_default").replace({"structure.hpv_enabled": True})


def _op(i, et, v):
    return cr.operating_point(speed_rpm=800, imv_current_A=i, injection_time_ms=et, rail_pressure_bar=500,
                              hpv_voltage_V=v)


@pytest.fixture(scope="module")
def pts(ps):
    out = {}
    for name, op in (("hpv", _op(1.0, 1.0, 1.0)), ("imv", _op(1.55, 3.0, 24.0))):
        st = L.stationary_point(ps.params, op)
        lin = L.linearize(ps.params, op, stationary=st, inputs=("imv", "hpv"))
        out[name] = (op, st, lin)
    return out


def _rows(op, st, events, t_end, u_imv=None):
    """Scenario rows: (time, setpoint bar, imv cmd, hpv cmd) changes given as events."""
    p0 = float(st.rail_pressure_bar)
    cur = dict(rail_pressure_setpoint_bar=p0, engine_speed_rpm=800.0,
               imv_current_A=float(op.imv_current) if u_imv is None else u_imv,
               injection_time_ms=1e3 * float(op.injection_time), hpv_voltage_V=float(op.hpv_voltage))
    rows = [dict(time_s=0.0, **cur)]
    for t, key, val in events:
        rows.append(dict(time_s=t, **cur))
        cur[key] = val
        rows.append(dict(time_s=t + 2e-4, **cur))
    rows.append(dict(time_s=t_end, **cur))
    return C.scenario_from_rows(rows)


def _run(ps, op, st, scen, ctrl):
    plant0 = C.plant_state_from_stationary(ps.params, st.state, float(op.imv_current), C.ControlOptions())
    return C.simulate_closed_loop(ps.params, ctrl, scen, plant0, n_save=N_SAVE, pad_rows=PAD_ROWS)


# ------------------------------------------------------------------------------ linearization
def test_linearization_poles_and_dc_gains(ps, pts):
    op, st, lin = pts["hpv"]
    # a stationary point: every state rate ~ 0
    assert lin.max_rate_at_point < 1e-6 and set(lin.meta["rates_at_point"]) == {f"{n}_{u.replace('/', '_')}_per_s"
                                                                              for n, u in zip(lin.state_names, lin.state_units)}
    # the HPV coil of paper (12) is a first-order lag with its own pole at -R/L: 3 ohm / 5 mH = -600 1/s,
    # decoupled from the hydraulics (nothing feeds back into the coil current)
    assert np.min(np.abs(lin.poles - (-600.0))) < 1e-6
    # stable, real poles (a passive hydraulic network behind first-order actuators)
    assert np.all(lin.poles.real < 0) and np.all(np.abs(lin.poles.imag) < 1e-6 * np.abs(lin.poles.real))
    # actuator directions: more HPV voltage closes the ball (pressure up); more IMV current closes the IMV
    _, _, lin_i = pts["imv"]
    assert lin.dc_gain("hpv") > 0 and lin_i.dc_gain("imv") < 0
    # the DC gain equals the slope of the stationary pressure (two independent stationary solves)
    dv = 0.01
    pp = [float(L.stationary_point(ps.params, _op(1.0, 1.0, 1.0 + s * dv)).rail_pressure_bar)
          for s in (-1, 1)]
    fd = (pp[1] - pp[0]) / (2 * dv)
    assert lin.dc_gain("hpv") == pytest.approx(fd, rel=2e-3)
    # G(j0) of the frequency response is the DC gain; G rolls off at high frequency (strictly proper, D = 0)
    g = lin.freqresp([1e-6, 1e6], "hpv")
    assert g[0].real == pytest.approx(lin.dc_gain("hpv"), rel=1e-6)
    assert abs(g[1]) < 1e-3 * abs(g[0])
    assert np.all(lin.D[0] == 0)


def test_a_parameter_set_brings_its_leakage_law_and_coefficients(ps, pts):
    """A set calibrated with the linear leakage (2.42), given as a ParameterSet, is linearized and
    run with that law and its own coefficients, as ``cyclerail stationary`` solves it (before,
    the control functions used the physical law, or the representative coefficients)."""
    import dataclasses

    from cyclerail import stationary

    coef = cr.load_params("xpi_calibrated_linear").linear_leakage  # the shipped fit's (2.42) coefficients
    ps_lin = dataclasses.replace(ps, linear_leakage=coef)  # same parameter structure as the other tests
    op = pts["imv"][0]
    ref = stationary.mean_value_stationary(ps_lin, op)  # the set's law, as `cyclerail stationary`
    assert bool(np.asarray(ref.converged))
    st = L.stationary_point(ps_lin, op)
    assert float(st.rail_pressure_bar) == pytest.approx(float(ref.rail_pressure_bar), rel=1e-9)
    # the physical law (the SI pytree alone, pts) puts the same point elsewhere: the law matters here
    assert abs(float(st.rail_pressure_bar) / float(pts["imv"][1].rail_pressure_bar) - 1) > 0.05
    lin = L.linearize(ps_lin, op, stationary=st, inputs=("imv", "hpv"))
    assert lin.meta["leakage_model"].startswith("linear") and lin.meta["linear_leakage"] == pytest.approx(
        {k: coef[k] for k in lin.meta["linear_leakage"]})
    # the plant of the Jacobian is the one that is stationary there (with other coefficients its
    # line pressure would drift: the (2.42) leakage leaves the line)
    assert lin.max_rate_at_point < 1e-6
    P, lin_c, opts = C.plant_of(ps_lin, C.ControlOptions())
    assert opts.mv.leakage == "linear"
    with pytest.warns(UserWarning, match="runs the physical leakage law on a set calibrated with the linear"):
        C.plant_of(ps_lin, C.ControlOptions(mv=mv.MeanValueOptions(pump_lag_s=0.01)))
    plant = C.plant_state_from_stationary(ps_lin, st.state, float(op.imv_current), opts)
    cond = {"speed": op.speed, "injection_time": op.injection_time, "fuel_temperature": op.fuel_temperature}
    rate = lambda lk: max(abs(float(v)) for v in C.plant_rhs(0.0, plant, op.imv_current, op.hpv_voltage, cond, P,  # noqa: E731
                                                              opts, lk).values())
    assert rate(lin_c) < 1e-6 and rate(None) > 1.0  # bar/s: the representative coefficients are not stationary there
    # and the closed-loop field passes them on (open loop at the point: at rest)
    y0 = C.initial_state(P, plant, C.default_controller("open"))
    scen = _rows(op, st, [], 1.0)
    d = C.closed_loop_field(jnp.asarray(0.0), y0, (P, C.default_controller("open"), scen, opts, lin_c))
    assert max(abs(float(v)) for v in d["plant"].values()) < 1e-6


def test_trim_brackets_across_an_mdv_tripped_command(ps, pts):
    """The trim's grid over the IMV current (0-2.2 A, 9 nodes) has a node (1.375 A) whose stationary
    point lies above the MDV trigger: it still brackets the target (before, it was dropped and the
    trim reported 1200 bar unreachable with a range that left out the point's own 911 bar)."""
    op, st0, _ = pts["imv"]
    o, st = L.trim(ps, op, np.int64(1200), input="imv")  # any real scalar
    assert st.status[0] == "converged" and float(st.rail_pressure_bar) == pytest.approx(1200.0, rel=1e-5)  # xtol 1e-6 A
    # more current closes the IMV: less pressure, so 1200 bar needs less than the 1.55 A of 911 bar
    assert float(st0.rail_pressure_bar) < 1200.0 and 1.375 < float(o.imv_current) < 1.55
    with pytest.raises(ParameterError, match="target_bar"):
        L.trim(ps, op, -1.0, input="imv")  # named, before any solve
    with pytest.raises(ParameterError, match="mdv.trigger_pressure"):
        L.trim(ps, op, 3050.0, input="imv")  # above the 3000-bar operating range (trigger 3100 bar)


def test_step_response_matches_small_step_nonlinear(ps, pts):
    """Linearized step response vs the nonlinear mean-value plant for a small step on each input."""
    for name, key, du in (("hpv", "hpv_voltage_V", 0.02), ("imv", "imv_current_A", -0.002)):
        op, st, lin = pts[name]
        u0 = float(op.hpv_voltage) if name == "hpv" else float(op.imv_current)
        scen = _rows(op, st, [(0.1, key, u0 + du)], 0.6)
        res = _run(ps, op, st, scen, C.default_controller("open"))
        t = res.time_s
        dy = res.traces["p_rail_bar"] - float(st.rail_pressure_bar)
        ylin = lin.response(t, res.traces[C.trace_names()[f"u_{name}"]] - u0, name)
        assert np.max(np.abs(dy[t < 0.1])) < 1e-6  # started exactly at the stationary point
        final = ylin[-1]
        assert abs(final) > 1.0  # a visible response (bar)
        assert dy[-1] == pytest.approx(final, rel=0.01)
        assert np.max(np.abs(dy - ylin)) < 0.03 * abs(final)


def test_spectral_estimate_matches_linearization(ps, pts):
    """PRBS on the HPV voltage, spectral estimate (17) of the nonlinear MV plant vs its own
    linearization where the coherence (18) exceeds 0.9."""
    op, st, lin = pts["hpv"]
    r = ident.identify_mean_value(ps.params, op, input="hpv", stationary=st, linear=lin, n_save=N_SAVE, pad_rows=PAD_ROWS,
                                  order=8,
                                  bit_time_s=4e-3, periods=3, dt_s=1e-3)
    cmp = r.compare(coherence_min=0.9, w_max=2 * np.pi * 100)  # up to 1/10 of the sampling rate
    assert cmp["n"] >= 40
    assert cmp["max_db"] < 1.0, cmp
    assert cmp["w_range"][0] < 10.0 and cmp["w_range"][1] > 300.0
    # the H1 phase agrees as well at the rail pole (|phase error| < 10 deg around 1/tau)
    w = r.estimate["w"]
    k = np.argmin(np.abs(w - abs(lin.poles[0].real)))
    ph_lin = np.degrees(np.angle(lin.freqresp(w[k], "hpv")[0]))
    assert abs(np.degrees(np.angle(r.estimate["G"][k])) - ph_lin) < 10.0


# ------------------------------------------------------------------------------ closed loop
def test_closed_loop_tracks_setpoint_steps_within_1_percent(ps, pts):
    op, st, lin = pts["imv"]
    g = L.design_pi(lin, "imv", closed_loop_time_constant_s=0.1)
    ctrl = C.Controller(C.PID(g["kp_per_bar"], g["ki_per_bar_s"], u_min=0.0, u_max=2.2), C.PID(), mode="imv")
    p0 = float(st.rail_pressure_bar)
    scen = _rows(op, st, [(0.2, "rail_pressure_setpoint_bar", 1.1 * p0), (1.5, "rail_pressure_setpoint_bar", 0.95 * p0)],
                 3.0)
    res = _run(ps, op, st, scen, ctrl)
    m = res.metrics
    assert [round(x["to_bar"]) for x in m] == [round(p0), round(1.1 * p0), round(0.95 * p0)]
    for x in m[1:]:
        assert x["within_tolerance"] and x["steady_state_error_percent"] < 1.0
        assert 0.0 < x["settling_time_s"] < 1.0
    # lambda tuning on a first-order plant: no overshoot to speak of
    assert m[1]["overshoot_percent"] < 5.0
    # every trace (closed_loop.csv's columns) names its unit; the IMV command's follows the actuator
    assert set(res.traces) == {"p_rail_bar", "setpoint_bar", "imv_current_A", "engine_speed_rpm", "injection_time_ms",
                               "imv_command_A", "imv_command_unsat_A", "imv_integrator_A", "hpv_command_V",
                               "hpv_command_unsat_V", "hpv_integrator_V", "cost_bar2_s"}
    assert res.traces["cost_bar2_s"][-1] == res.cost_bar2_s
    assert {"imv_command_V", "imv_command_unsat_V", "imv_integrator_V"} <= set(C.trace_names("voltage").values())
    # the IMV mode with a closed HPV: the HPV command stays at its feedforward value
    assert np.all(res.traces["hpv_command_V"] == pytest.approx(24.0))

    # HPV-only mode at the HPV point tracks too
    op2, st2, lin2 = pts["hpv"]
    g2 = L.design_pi(lin2, "hpv", closed_loop_time_constant_s=0.05)
    ctrl2 = C.Controller(C.PID(), C.PID(g2["kp_per_bar"], g2["ki_per_bar_s"], u_min=0.0, u_max=24.0), mode="hpv")
    p2 = float(st2.rail_pressure_bar)
    res2 = _run(ps, op2, st2, _rows(op2, st2, [(0.2, "rail_pressure_setpoint_bar", 1.05 * p2)], 1.5), ctrl2)
    assert res2.metrics[-1]["steady_state_error_percent"] < 1.0
    assert res2.traces["hpv_command_V"][-1] > float(op2.hpv_voltage)  # more voltage for more pressure


def test_anti_windup(ps, pts):
    """A setpoint above what the IMV can reach within its limits: without anti-windup the
    integrator winds up far beyond the actuator range and the return to the old setpoint
    undershoots long after; with back-calculation it does not."""
    op, st, lin = pts["imv"]
    g = L.design_pi(lin, "imv", closed_loop_time_constant_s=0.1)
    p0 = float(st.rail_pressure_bar)
    u_lo = 1.50  # the IMV may not open beyond 1.50 A: the stationary pressure there is ~1.4 p0
    # 1.4 s in saturation: the integrator winds up ~0.4 A beyond the limit without anti-windup
    scen = _rows(op, st, [(0.1, "rail_pressure_setpoint_bar", 2.0 * p0), (1.5, "rail_pressure_setpoint_bar", p0)], 3.5)
    out = {}
    for kaw in (0.0, 100.0):
        ctrl = C.Controller(C.PID(g["kp_per_bar"], g["ki_per_bar_s"], kaw_per_s=kaw, u_min=u_lo, u_max=2.2),
                            C.PID(), mode="imv")
        out[kaw] = _run(ps, op, st, scen, ctrl)
    t = out[0.0].time_s
    sat = (t > 0.5) & (t < 1.5)
    for r in out.values():  # the limit is respected and holds the pressure below the setpoint
        assert np.min(r.traces["imv_command_A"]) > u_lo - 0.01
        assert np.all(r.traces["p_rail_bar"][sat] < 1.9 * p0)
    # windup: the unsaturated command runs far beyond the limit without, stays near it with anti-windup
    assert np.min(out[0.0].traces["imv_command_unsat_A"][sat]) < u_lo - 0.2
    assert np.min(out[100.0].traces["imv_command_unsat_A"][sat]) > u_lo - 0.05
    # after the setpoint returns (t = 1.5 s): the wound-up integrator first has to unwind, so the IMV
    # stays at its open limit and the pressure stays up; with anti-windup the IMV closes at once
    unwind = (t > 1.55) & (t < 1.65)
    assert np.all(out[0.0].traces["imv_command_A"][unwind] < u_lo + 0.01)
    p_sat = float(out[0.0].traces["p_rail_bar"][np.searchsorted(t, 1.5)])  # ~1.4 p0, the open-limit pressure
    assert p_sat > 1.2 * p0
    assert np.min(out[0.0].traces["p_rail_bar"][unwind]) > 0.97 * p_sat
    assert out[100.0].traces["p_rail_bar"][unwind][-1] < 0.85 * p_sat
    m0, m1 = out[0.0].metrics[-1], out[100.0].metrics[-1]
    assert m1["rms_error_bar"] < 0.5 * m0["rms_error_bar"]
    assert m1["settling_time_s"] < m0["settling_time_s"]
    assert m0["within_tolerance"] and m1["within_tolerance"]


def test_gain_gradient_matches_finite_differences_and_tuning_descends(ps, pts):
    op, st, lin = pts["imv"]
    p0 = float(st.rail_pressure_bar)
    scen = _rows(op, st, [(0.05, "rail_pressure_setpoint_bar", 1.05 * p0)], 0.4)
    ctrl = C.Controller(C.PID(1e-5, 2e-4, u_min=0.0, u_max=2.2), C.PID(), mode="imv")
    plant0 = C.plant_state_from_stationary(ps.params, st.state, float(op.imv_current), C.ControlOptions())
    tuned, hist = C.tune_pi(ps.params, ctrl, scen, plant0, actuator="imv", steps=3, learning_rate=0.3,
                              n_save=3, pad_rows=PAD_ROWS)
    g = np.asarray(hist[0]["grad"])
    assert np.all(np.isfinite(g))
    # central differences of the same cost (the closed-loop program already compiled for the other tests)
    fn = C._compiled(N_SAVE, C.plant_of(ps.params, C.ControlOptions())[2], False)
    scen_p = scen.padded(PAD_ROWS)
    th0 = np.log([1e-5, 2e-4])

    def J(th):
        c = C._with_gains(ctrl, "imv", jnp.asarray(th))
        return float(fn(ps.params, c, scen_p, plant0)[0]["cost_bar2_s"][-1])

    h = 1e-3
    fd = [(J(th0 + h * e) - J(th0 - h * e)) / (2 * h) for e in np.eye(2)]
    assert hist[0]["cost_bar2_s"] == pytest.approx(J(th0), rel=1e-9)
    np.testing.assert_allclose(g, fd, rtol=2e-2, atol=1e-3 * np.max(np.abs(fd)))
    # higher gains track better here: the gradient points up in both, and Adam lowers the cost
    assert np.all(g < 0)
    costs = [x["cost_bar2_s"] for x in hist]
    assert costs[-1] < 0.8 * costs[0]
    assert float(tuned.imv.kp_per_bar) > 1e-5


# ------------------------------------------------------------------------------ inputs, CLI, fluid
def test_scenario_spec_and_validation(tmp_path):
    s = C.scenario_from_spec("p0:0:650,step:0.5:900,ramp:1.0:1600:3000,et:1.5:2.0,end:2.0", speed_rpm=800, imv_cmd=1.2,
                             injection_time_ms=1.0)
    t, r = np.asarray(s.time), np.asarray(s.setpoint) / 1e5
    # the ramp runs at the given 3000 bar/s: 700 bar in 0.2333 s
    i = int(np.argmax(r >= 1600 - 1e-9))
    assert (r[i] - r[i - 1]) / (t[i] - t[i - 1]) == pytest.approx(3000.0)
    assert np.asarray(s.injection_time)[-1] == pytest.approx(2e-3)
    with pytest.raises(ParameterError, match="p0"):
        C.scenario_from_spec("step:0.5:900,end:2", speed_rpm=800, imv_cmd=1.2)
    bad = tmp_path / "s.csv"
    bad.write_text("time_s,rail_pressure_setpoint_bar,engine_speed_rpm,imv_current_A\n0,650,800,1.2\n1,5000,800,1.2\n")
    with pytest.raises(ParameterError, match=r"s.csv:3: column rail_pressure_setpoint_bar: 5000 .*\[1, 3000\]"):
        C.read_scenario_csv(bad)
    with pytest.raises(ParameterError, match="kp_per_bar"):
        C.PID(kp_per_bar=-1.0).check("controller.imv")
    with pytest.raises(ParameterError, match="mode"):
        C.Controller(C.PID(), C.PID(), mode="mimo")


def test_hpv_mode_needs_the_hpv():
    ps0 = cr.load_params("xpi_default")
    op = _op(1.55, 3.0, 0.0)
    with pytest.raises(ParameterError, match="structure.hpv_enabled"):
        L.linearize(ps0.params, op, inputs=("hpv",), stationary=object())


def test_cli_linearize_writes_files(ps, pts, tmp_path, capsys):
    from cyclerail.cli import main

    out = tmp_path / "lin"
    rc = main(["linearize", "--set", "structure.hpv_enabled=true", "--op",
               "speed_rpm=800,imv_current_A=1.0,injection_time_ms=1.0,hpv_voltage_V=1.0", "--inputs", "imv,hpv",
               "--out", str(out)])
    assert rc == 0
    d = json.loads((out / "linear_model.json").read_text())
    n = len(d["state_names"])
    assert np.shape(d["A"]) == (n, n) and np.shape(d["B"]) == (n, 2) and np.shape(d["C"]) == (2, n)
    _, _, lin = pts["hpv"]
    np.testing.assert_allclose(np.asarray(d["A"]), lin.A, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.sort(d["poles_real_per_s"]), np.sort(lin.poles.real), rtol=1e-9)
    # units in the keys, the set's name, the point at its stationary rail pressure (not the 500-bar guess)
    assert set(d["x0"]) == {f"{k}_{u.replace('/', '_')}" for k, u in zip(d["state_names"], d["state_units"])}
    assert "p_rail_bar" in d["x0"] and d["u0"] == {"imv_A": pytest.approx(1.0), "hpv_V": pytest.approx(1.0)}
    # the DC gains: output and input with their units, the numbers of LinearModel.dc_gain
    assert d["dc_gain"] == {"p_rail_bar_per_imv_A": pytest.approx(lin.dc_gain("imv"), rel=1e-9),
                            "pump_flow_g_s_per_imv_A": pytest.approx(lin.dc_gain("imv", "pump_flow_g_s"), rel=1e-9),
                            "p_rail_bar_per_hpv_V": pytest.approx(lin.dc_gain("hpv"), rel=1e-9),
                            "pump_flow_g_s_per_hpv_V": pytest.approx(lin.dc_gain("hpv", "pump_flow_g_s"), rel=1e-9)}
    assert "max_rate_at_point" not in d and max(map(abs, d["rates_at_point"].values())) < 1e-6
    assert d["parameters"] == "xpi_default (edited)" and d["versions"]["cyclerail"] == cr.__version__
    assert d["point"].endswith(f"rail {d['y0']['p_rail_bar']:.5g} bar") and "rail 500 bar" not in d["point"]
    z = np.load(out / "linear_model.npz")
    assert z["B"].shape == (n, 2)
    for f in ("bode_imv.png", "bode_hpv.png"):
        assert (out / f).stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "poles (1/s)" in printed and " bar/V; pump flow / hpv: " in printed and " (g/s)/V\n" in printed


def test_linear_model_record_names_the_units_of_every_gain():
    """linear_model.json's dc_gain keys carry the output's and the input's unit (before:
    "p_rail_bar/imv", no input unit); an IMV by voltage and the HPV, both in V, keep apart."""
    lm = L.LinearModel(A=np.array([[-2.0]]), B=np.array([[4.0, 1.0, 6.0, 8.0]]), C=np.array([[1.0], [0.5]]),
                       D=np.zeros((2, 4)), state_names=["p_rail"], state_units=["bar"],
                       input_names=["imv", "hpv", "injection_time", "speed"], input_units=["V", "V", "ms", "rpm"],
                       output_names=list(L.OUTPUTS), x0={"p_rail": 900.0},
                       u0={"imv": 6.0, "hpv": 24.0, "injection_time": 3.0, "speed": 800.0},
                       y0={"p_rail_bar": 900.0, "pump_flow_g_s": 9.0}, point="")
    d = json.loads(json.dumps(lm.to_dict()))
    assert d["dc_gain"] == {"p_rail_bar_per_imv_V": 2.0, "pump_flow_g_s_per_imv_V": 1.0,
                            "p_rail_bar_per_hpv_V": 0.5, "pump_flow_g_s_per_hpv_V": 0.25,
                            "p_rail_bar_per_injection_time_ms": 3.0, "pump_flow_g_s_per_injection_time_ms": 1.5,
                            "p_rail_bar_per_speed_rpm": 4.0, "pump_flow_g_s_per_speed_rpm": 2.0}
    assert lm.dc_gain("imv") == 2.0 and lm.dc_gain("speed", "pump_flow_g_s") == 2.0  # the API: (input, output)
    assert d["u0"] == {"imv_V": 6.0, "hpv_V": 24.0, "injection_time_ms": 3.0, "speed_rpm": 800.0}
    assert set(d["x0"]) == {"p_rail_bar"} and set(d["y0"]) == {"p_rail_bar", "pump_flow_g_s"}
    # lambda tuning by hand on this first-order model: K = 2 bar/V from the IMV has the wrong sign
    # (more IMV command closes the valve: it must lower the rail pressure), named with its unit;
    # from the HPV, K = 0.5 bar/V, tau = 1/2 s: kp = tau/(|K| lam), ki = 1/(|K| lam)
    with pytest.raises(cr.ParameterError, match=r"DC gain 2 bar/V from imv has the wrong sign .*should lower"):
        L.design_pi(lm, "imv", 0.1)
    g = L.design_pi(lm, "hpv", 0.1)
    assert g["kp_per_bar"] == pytest.approx(0.5 / (0.5 * 0.1)) and g["ki_per_bar_s"] == pytest.approx(1 / (0.5 * 0.1))


def test_cli_linearize_asks_for_the_hpv_before_solving(tmp_path, capsys):
    """`--inputs hpv` on a set without the HPV is an error naming the fix, before the stationary
    solve (which would compile for a minute first) and before any output."""
    from cyclerail.cli import main

    assert main(["linearize", "--inputs", "imv,hpv", "--out", str(tmp_path / "unused")]) == 2
    assert "--set structure.hpv_enabled=true" in capsys.readouterr().err
    assert not (tmp_path / "unused").exists()
    # a malformed --op value: named, exit 2 (before: a ValueError traceback)
    assert main(["linearize", "--op", "speed_rpm=800;imv_current_A=1", "--out", str(tmp_path / "unused")]) == 2
    assert "--op: speed_rpm: a number, got '800;imv_current_A=1'" in capsys.readouterr().err
    # a trim target outside the range: named before the trim's solves
    assert main(["linearize", "--target-bar", "-1", "--out", str(tmp_path / "unused")]) == 2
    assert "target_bar (CLI --target-bar)" in capsys.readouterr().err


def test_cli_closed_loop_rejects_bad_input_before_solving(tmp_path, capsys, monkeypatch):
    """Input errors of `cyclerail closed-loop` come before its stationary solve (~25 s to compile)."""
    from cyclerail.cli import main

    def no_solve(*a, **k):
        raise AssertionError("the stationary point was solved before the input was checked")

    monkeypatch.setattr(L, "stationary_point", no_solve)

    for args, msg in ((["--mode", "hpv"], "--mode hpv needs the HPV: the set has none; add --set "
                                          "structure.hpv_enabled=true"),
                      (["--mode", "imv", "--hpv-kp", "1"], "--hpv-kp: gains of a controller that --mode imv does not run"),
                      (["--scenario", "bogus:0.1:3"], "must start with p0:0:BAR"),
                      (["--scenario", "p0:0:900,end:0.5", "--save-dt-s", "1"], "in [1e-4, 0.5] s (the scenario's span)")):
        assert main(["closed-loop", *args, "--out", str(tmp_path / "unused")]) == 2, args
        assert msg in capsys.readouterr().err, args
    assert not (tmp_path / "unused").exists()


def test_cli_imv_actuator_parameters_are_checked_before_any_solve(tmp_path, capsys, monkeypatch):
    """`--imv-actuator spool|voltage` needs imv.spool_damping > 0, which a set may have at 0 (the
    current actuator does not use it): the error comes before any solve on every path of
    `closed-loop` (before: without a scenario, after the stationary solve, ~35 s) and of `linearize`
    (before: not checked), naming the key, its range and the option."""
    from cyclerail.cli import main

    # the library: simulate_closed_loop (and tune_pi) name the ControlOptions field, before compiling
    P = cr.load_params("xpi_default").replace({"imv.spool_damping_N_s_per_m": 0.0}).params
    scen = C.constant_scenario(1.0, 900.0, 800.0, 1.55)
    with pytest.raises(ParameterError, match=r"imv.spool_damping_N_s_per_m: .* with imv_actuator='spool', got 0"):
        C.simulate_closed_loop(P, C.default_controller(), scen, {}, opts=C.ControlOptions(imv_actuator="spool"))
    # and the linearize API (stationary_point, linearize, trim), before its stationary solve
    import cyclerail.stationary as S

    monkeypatch.setattr(S, "mean_value_stationary", lambda *a, **k: pytest.fail("stationary solve before the check"))
    op = cr.operating_point(speed_rpm=800, imv_current_A=1.55, rail_pressure_bar=900.0)
    spool = C.ControlOptions(imv_actuator="spool")
    for call in (lambda: L.stationary_point(P, op, spool), lambda: L.linearize(P, op, inputs=("imv",), opts=spool),
                 lambda: L.trim(P, op, 900.0, input="imv", opts=spool)):
        with pytest.raises(ParameterError, match=r"imv.spool_damping_N_s_per_m: .* with imv_actuator='spool'"):
            call()
    monkeypatch.undo()
    _no_solve(monkeypatch)
    monkeypatch.setattr(C, "simulate_closed_loop", lambda *a, **k: pytest.fail("closed-loop solve before the check"))
    f = tmp_path / "s.csv"
    f.write_text("time_s,rail_pressure_setpoint_bar,engine_speed_rpm,imv_current_A\n0,900,800,1.55\n1,900,800,1.55\n")
    fv = tmp_path / "v.csv"
    fv.write_text("time_s,rail_pressure_setpoint_bar,engine_speed_rpm,imv_voltage_V\n0,900,800,6.2\n1,900,800,6.2\n")
    out = ["--set", "imv.spool_damping_N_s_per_m=0", "--out", str(tmp_path / "unused")]
    for act in ("spool", "voltage"):
        csv_file = fv if act == "voltage" else f
        for args in (["closed-loop"], ["closed-loop", "--design-lambda-s", "0.1"],
                     ["closed-loop", "--scenario", "p0:0:900,step:0.1:1000,end:0.5"],
                     ["closed-loop", "--scenario-csv", str(csv_file)], ["linearize"],
                     ["linearize", "--target-bar", "1000"]):
            assert main([*args, "--imv-actuator", act, *out]) == 2, (act, args)
            err = capsys.readouterr().err
            assert (f"imv.spool_damping_N_s_per_m: must be in (0, 10000] N_s_per_m with --imv-actuator {act}, "
                    "got 0") in err, (act, args, err)
    assert not (tmp_path / "unused").exists()


def test_scenario_columns_are_checked_and_defaults_replaceable(tmp_path):
    """Scenario columns: an unknown (e.g. misspelt) column is an error naming it, a close match and
    the accepted names (before, it was ignored and its channel took the default); the optional
    columns' defaults can be replaced (the CLI passes its point options)."""
    f = tmp_path / "s.csv"
    f.write_text("time_s,setpoint,rpm,A\n0,900,800,1.55\n1,900,800,1.55\n")
    with pytest.raises(ParameterError, match=r"unknown column\(s\) 'A', 'rpm' \(did you mean engine_speed_rpm\?\), "
                                             r"'setpoint' \(did you mean rail_pressure_setpoint_bar\?\); .*time_s, "
                                             r"rail_pressure_setpoint_bar"):
        C.read_scenario_csv(f)
    head = "time_s,rail_pressure_setpoint_bar,engine_speed_rpm,imv_current_A"
    f.write_text(f"{head},injection_time\n0,900,800,1.55,3\n1,900,800,1.55,3\n")
    with pytest.raises(ParameterError, match=r"'injection_time' \(did you mean injection_time_ms\?\)"):
        C.read_scenario_csv(f)
    f.write_text(f"{head},\n0,900,800,1.55,\n1,900,800,1.55,\n")  # a trailing comma: an empty unnamed column
    s = C.read_scenario_csv(f, defaults={"injection_time_ms": 3.0, "hpv_voltage_V": 24.0})
    assert np.asarray(s.injection_time) == pytest.approx(3e-3) and np.asarray(s.hpv_cmd) == pytest.approx(24.0)
    assert np.asarray(C.read_scenario_csv(f).injection_time) == pytest.approx(0.0)  # the library's default
    # rows with a trailing comma under a header without one, and a byte-order mark: accepted; a
    # value past the header's fields: an error naming the line
    f.write_bytes(f"\ufeff{head}\n0,900,800,1.55,\n1,900,800,1.55,\n".encode("utf-8"))
    assert np.asarray(C.read_scenario_csv(f).speed) == pytest.approx(800 * np.pi / 30)
    f.write_text(f"{head}\n0,900,800,1.55\n1,900,800,1.55,7\n")
    with pytest.raises(ParameterError, match=r"s.csv:3: 5 fields, the header has 4"):
        C.read_scenario_csv(f)
    f.write_text(f"{head},injection_time_ms\n0,900,800,1.55,1\n1,900,800,1.55,1\n")  # the column wins
    assert np.asarray(C.read_scenario_csv(f, defaults={"injection_time_ms": 3.0}).injection_time) == pytest.approx(1e-3)
    with pytest.raises(ParameterError, match="unknown column"):
        C.scenario_from_rows([{"time_s": 0.0, "rail_pressure_setpoint_bar": 900, "engine_speed_rpm": 800,
                               "imv_current_A": 1.5, "speed": 1}] * 2)


def _no_solve(monkeypatch):
    def no_solve(*a, **k):
        raise AssertionError("a solve ran before the options were checked")

    for name in ("stationary_point", "linearize", "trim"):
        monkeypatch.setattr(L, name, no_solve)


def test_cli_control_options_are_checked_before_any_solve(tmp_path, capsys, monkeypatch):
    """Option errors of `linearize` and `closed-loop` come before any solve (they came after 17-28 s
    of compilation) and name the option as typed, with its range (exit status 2); an --out that is
    a file is an error naming it (before: a FileExistsError traceback after the computation)."""
    from cyclerail.cli import main

    _no_solve(monkeypatch)
    afile = tmp_path / "afile"
    afile.write_text("")
    out = ["--out", str(tmp_path / "unused")]
    for args, msg in (
            (["linearize", "--inputs", "imv,hpx", *out], "--inputs: unknown input 'hpx' (did you mean hpv?); the "
                                                         "inputs are imv, hpv, injection_time, speed"),
            (["linearize", "--inputs", "imv,imv", *out], "--inputs: imv given more than once"),
            (["linearize", "--trim-input", "imv", *out], "--trim-input: only with --target-bar"),
            (["linearize", "--pump-lag-ms", "-3", *out], "--pump-lag-ms: in [0.01, 10000] ms"),
            (["closed-loop", "--pump-lag-ms", "-3", *out], "--pump-lag-ms: in [0.01, 10000] ms"),
            (["closed-loop", "--design-lambda-s", "-1", *out], "--design-lambda-s: a closed-loop time constant > 0 s"),
            (["closed-loop", "--mode", "open", "--design-lambda-s", "0.1", *out], "--mode open runs none"),
            (["closed-loop", "--imv-kp", "-1", *out], "--imv-kp: a finite gain >= 0 (A/bar, V/bar with"),
            (["closed-loop", "--save-dt-s", "3", *out], "--save-dt-s: in [1e-4, 2] s"),  # the default scenario
            # point options are named as options, keys of --op as keys
            (["closed-loop", "--speed-rpm", "99999", *out], "--speed-rpm: 99999 is outside the allowed range [100, 4000]"),
            (["linearize", "--injection-time-ms", "50", *out], "--injection-time-ms: 50 is outside the allowed range"),
            (["linearize", "--op", "speed_rpm=99999", *out], "--op: speed_rpm: 99999 is outside the allowed range"),
            (["linearize", "--out", str(afile)], f"--out {afile}: exists and is not a directory"),
            (["closed-loop", "--out", str(afile)], f"--out {afile}: exists and is not a directory"),
            (["closed-loop", "--out", str(afile / "sub")], f"{afile} is a file")):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert msg in err, (args, err)
    assert not (tmp_path / "unused").exists()
    # --scenario and --scenario-csv together: argparse's usage error (before: the CSV silently won)
    with pytest.raises(SystemExit) as e:
        main(["closed-loop", "--scenario", "p0:0:900,end:1", "--scenario-csv", str(afile), *out])
    assert e.value.code == 2
    assert "not allowed with argument --scenario" in capsys.readouterr().err


def test_cli_closed_loop_scenario_csv(tmp_path, capsys, monkeypatch):
    """`--scenario-csv`: unknown columns are an error (before: ignored); a missing injection_time_ms
    takes --injection-time-ms (before: 0 ms against a start solved at 3 ms: the rail ran away); the
    start point is the first row's conditions; options the file's columns override are an error."""
    from cyclerail.cli import main

    seen = {}

    class Stop(Exception):
        pass

    def stationary(ps, op, opts):
        seen["op"] = op
        raise Stop

    read = C.read_scenario_csv
    monkeypatch.setattr(C, "read_scenario_csv", lambda *a, **k: seen.setdefault("scen", read(*a, **k)))
    monkeypatch.setattr(L, "stationary_point", stationary)
    f = tmp_path / "s.csv"
    out = ["--out", str(tmp_path / "unused")]
    f.write_text("time_s,setpoint,rpm,A\n0,900,800,1.55\n1,900,800,1.55\n")
    assert main(["closed-loop", "--scenario-csv", str(f), *out]) == 2
    assert "unknown column(s) 'A', 'rpm' (did you mean engine_speed_rpm?)" in capsys.readouterr().err
    f.write_text("time_s,rail_pressure_setpoint_bar,engine_speed_rpm,imv_current_A\n0,900,1000,1.5\n1,900,1000,1.5\n")
    with pytest.raises(Stop):
        main(["closed-loop", "--scenario-csv", str(f), "--injection-time-ms", "2.5", "--fuel-temperature-C", "60", *out])
    assert np.asarray(seen["scen"].injection_time) == pytest.approx(2.5e-3)
    assert np.asarray(seen["scen"].fuel_temperature) == pytest.approx(333.15)
    op = seen["op"]  # the first row's conditions, the missing columns from the options
    assert float(op.speed) * 60 / (2 * np.pi) == pytest.approx(1000.0) and float(op.imv_current) == pytest.approx(1.5)
    assert float(op.injection_time) == pytest.approx(2.5e-3) and float(op.fuel_temperature) == pytest.approx(333.15)
    for args, msg in ((["--speed-rpm", "900"], "--speed-rpm: not used with --scenario-csv"),
                      (["--imv-actuator", "voltage"], "its IMV column is imv_current_A, but --imv-actuator voltage "
                                                      "needs imv_voltage_V")):
        assert main(["closed-loop", "--scenario-csv", str(f), *args, *out]) == 2, args
        assert msg in capsys.readouterr().err, args
    assert not (tmp_path / "unused").exists()


def test_cli_control_help_states_units_and_defaults(capsys):
    """The help texts: every option has one, the gains state their unit and default (those of
    default_controller), the default point's stationary pressure is the one the run gives (823.0 bar
    on xpi_default, README; the help said 910.7), --scenario-csv names its columns."""
    from cyclerail import control_cli
    from cyclerail.cli import build_parser, main

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    for cmd in ("linearize", "closed-loop"):
        missing = [a.option_strings for a in sub[cmd]._actions if not a.help]
        assert not missing, (cmd, missing)
    for cmd in ("imv", "hpv"):
        pid = getattr(C.default_controller("both"), cmd)
        assert control_cli.DEFAULT_GAINS[cmd] == pytest.approx(
            (float(pid.kp_per_bar), float(pid.ki_per_bar_s), float(pid.kd_s_per_bar)))
    scale = float(C.default_controller("imv", "voltage").imv.kp_per_bar) / float(C.default_controller().imv.kp_per_bar)
    assert control_cli.IMV_VOLTAGE_GAIN_SCALE == pytest.approx(scale)
    with pytest.raises(SystemExit):
        main(["closed-loop", "--help"])
    h = " ".join(capsys.readouterr().out.split())
    assert "default 0.00016 A/bar (0.00064 V/bar)" in h and "default 0.126 V/(bar s)" in h
    assert "823.0 bar" in h and "910.7" not in h
    for col in ("time_s", *C.SCENARIO_COLUMNS):  # every column the scenario reads
        assert col in control_cli.SCENARIO_CSV_HELP, col


def test_cli_closed_loop_records_gains_and_writes_units(ps, pts, tmp_path, capsys, monkeypatch):
    """closed_loop.csv names a unit in every column; metrics.csv writes a settling time never reached
    as an empty cell (JSON: null); summary.json records the gains used (designed, or an option),
    the scenario as given, the start point, the overrides and the package versions."""
    import csv as _csv

    from cyclerail.cli import main

    real = C.simulate_closed_loop  # the module's compiled program (saved points, padded rows)
    monkeypatch.setattr(C, "simulate_closed_loop", lambda *a, **k: real(*a, **{**k, "n_save": N_SAVE,
                                                                             "pad_rows": PAD_ROWS}))
    out = tmp_path / "loop"
    spec = "p0:0:900,step:0.1:1000,end:0.15"  # 50 ms after the step: not settled
    assert main(["closed-loop", "--set", "structure.hpv_enabled=true", "--imv-current-A", "1.55",
                 "--injection-time-ms", "3", "--hpv-voltage-V", "24", "--design-lambda-s", "0.1", "--imv-ki", "1e-3",
                 "--scenario", spec, "--save-dt-s", "1e-3", "--no-plots", "--out", str(out)]) == 0
    capsys.readouterr()
    with open(out / "closed_loop.csv") as fh:
        head = next(_csv.reader(fh))
    assert {"imv_command_A", "imv_command_unsat_A", "imv_integrator_A", "hpv_command_V", "hpv_command_unsat_V",
            "hpv_integrator_V", "cost_bar2_s"} <= set(head)
    assert not {"cost", "u_imv", "u_hpv", "integ_imv", "integ_hpv"} & set(head)
    with open(out / "metrics.csv") as fh:
        rows = list(_csv.DictReader(fh))
    d = json.loads((out / "summary.json").read_text())
    assert rows[-1]["settling_time_s"] == "" and d["metrics"][-1]["settling_time_s"] is None
    assert "nan" not in (out / "metrics.csv").read_text()
    g = L.design_pi(pts["imv"][2], "imv", 0.1)
    imv = d["controller"]["imv"]
    assert imv["kp_A_per_bar"] == pytest.approx(g["kp_per_bar"], rel=1e-6) and imv["ki_A_per_bar_s"] == 1e-3
    assert imv["gains_from"] == {"kp": "designed, --design-lambda-s 0.1", "ki": "--imv-ki", "kd": "default"}
    assert set(d["controller"]) == {"imv"} and imv["u_max_A"] == 2.2
    assert d["scenario"] == {"spec": spec} and d["parameters"] == "xpi_default (edited)"  # (the --set)
    assert d["overrides"] == {"structure.hpv_enabled": True} and d["versions"]["cyclerail"] == cr.__version__
    assert d["start_point"].endswith(f"rail {float(pts['imv'][1].rail_pressure_bar):.5g} bar")


@pytest.mark.slow
def test_control_clis_run_with_their_defaults(tmp_path, capsys):
    """`cyclerail linearize` and `cyclerail closed-loop` with no point options (800 rpm, 1.55 A,
    3 ms, xpi_default without the HPV): the default point has a stationary point (823.0 bar,
    mean-value model; 910.7 bar before the gap-viscosity correction of 2026-12-21), and the README's closed-loop scenario runs from it. (The earlier default,
    1.0 A and 1 ms, had none: the pump out-delivers the rail below the MDV trigger.)"""
    from cyclerail.cli import main

    assert main(["linearize", "--out", str(tmp_path / "lin")]) == 0
    out = capsys.readouterr().out
    assert "rail 823.0" in out and "DC gain rail pressure / imv" in out and "/ hpv" not in out
    assert main(["closed-loop", "--mode", "imv", "--scenario", "p0:0:650,step:0.5:900,ramp:1:1600:3000,end:3",
                 "--no-plots", "--out", str(tmp_path / "loop")]) == 0
    assert (tmp_path / "loop" / "metrics.csv").exists()


def test_paper_bulk_modulus_kernel_and_fit():
    # hand value: t0 tanh(P/a) + t1 (T - Tref) tanh(P/a) + k0 + k1 P at P = a (tanh 1 = 0.761594)
    K = paper_bulk_modulus(2e6, 333.15, 3e8, -5e6, 313.15, 2e6, 1.2e9, 10.0)
    assert float(K) == pytest.approx((3e8 - 20 * 5e6) * 0.7615941559557649 + 1.2e9 + 2e7, rel=1e-12)
    # smooth and finite gradient at P = 0
    g = jax.grad(paper_bulk_modulus)(0.0, 313.15, 3e8, -5e6, 313.15, 2e6, 1.2e9, 10.0)
    assert float(g) == pytest.approx(3e8 / 2e6 + 10.0)
    from cyclerail.fluid import PaperBulkFluid, fit_paper_bulk_modulus, with_paper_bulk_modulus

    P = cr.load_params("xpi_default").params
    fl, info = fit_paper_bulk_modulus(P.fluid)
    assert info["converged"] and info["max_rel_error"] < 0.03
    assert fl.coefficients()["k1"] == pytest.approx(10.5, abs=1.5)  # dK/dp of a diesel-like fluid, 10-11
    P2, _ = with_paper_bulk_modulus(P)
    assert isinstance(P2.fluid, PaperBulkFluid)
    assert float(P2.fluid.density(1e8, 313.15)) == float(P.fluid.density(1e8, 313.15))


# ------------------------------------------------------------------------------ slow lane
@pytest.mark.slow
def test_cycle_model_identification_hpv(ps, pts):
    """PRBS on the HPV voltage on the cycle model (two runs of 1.3 s simulated: with the PRBS and
    without, subtracted, see ``identify_cycle``), against the mean-value linearization.

    The cycle model's dynamic HPV ball and crank-resolved pump against the mean-value model with
    the static ball: the same rail dynamics. Measured (2026-12-12, the same experiment analysed
    offline): within 0.4 dB, median 0.07 dB, at the PRBS frequencies 12-150 rad/s; without the
    baseline the engine-order ripple put the median at 5.0 dB (max 11.7 dB)."""
    op, st, lin = pts["hpv"]
    r = ident.identify_cycle(ps.params, op, input="hpv", stationary=st, order=6, bit_time_s=8e-3, periods=2,
                             lead_s=0.3, amplitude=0.05)
    cmp = r.compare(coherence_min=0.9, w_max=150.0)
    print(cmp)
    assert cmp["n"] >= 10, cmp
    assert cmp["median_db"] < 0.5 and cmp["max_db"] < 1.5, cmp
    # the phase too (the paper's Figs 9-11 show magnitude only)
    w = r.estimate["w"]
    m = w <= 150.0
    ph_lin = lin.bode(w[m], "hpv", "p_rail_bar")[1]
    d = (r.estimate["phase_deg"][m] - ph_lin + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(d)) < 10.0, d


@pytest.mark.slow
def test_voltage_commanded_imv_actuator(ps, pts):
    """IMV by voltage (paper (3)-(5)): the linearization gains the coil pole -R/L and the spool's
    complex pair at its natural frequency; the static gain per volt is the current's gain / R."""
    op, st, lin_i = pts["imv"]
    opts = C.ControlOptions(imv_actuator="voltage")
    lin_v = L.linearize(ps.params, op, stationary=st, inputs=("imv", "hpv"), opts=opts)
    im = ps.params.imv
    R, Lh, m, k, nu = (float(getattr(im, a)) for a in ("resistance", "inductance", "spool_mass", "spool_spring_rate",
                                                        "spool_damping"))
    assert np.min(np.abs(lin_v.poles + R / Lh)) < 1e-6 * R / Lh  # 4 ohm / 15 mH = 266.7 1/s
    spool = np.roots([m, nu, k])  # m s^2 + nu s + K = 0: -700 +- 714j with the defaults
    for s in spool:
        assert np.min(np.abs(lin_v.poles - s)) < 1e-6 * abs(s)
    assert lin_v.dc_gain("imv") == pytest.approx(lin_i.dc_gain("imv") / R, rel=1e-6)
    # closed loop on the voltage command tracks a step
    g = L.design_pi(lin_v, "imv", closed_loop_time_constant_s=0.1)
    ctrl = C.Controller(C.PID(g["kp_per_bar"], g["ki_per_bar_s"], u_min=0.0, u_max=9.0), C.PID(), mode="imv")
    p0 = float(st.rail_pressure_bar)
    scen = _rows(op, st, [(0.2, "rail_pressure_setpoint_bar", 1.1 * p0)], 1.5, u_imv=None)
    scen = C.Scenario(**{**{f: getattr(scen, f) for f in ("time", "setpoint", "speed", "injection_time",
                                                          "fuel_temperature", "hpv_cmd")},
                         "imv_cmd": scen.imv_cmd * R}, imv_command="voltage")
    plant0 = C.plant_state_from_stationary(ps.params, st.state, float(op.imv_current) * R, opts)
    res = C.simulate_closed_loop(ps.params, ctrl, scen, plant0, opts=opts, n_save=N_SAVE, pad_rows=PAD_ROWS)
    assert res.metrics[-1]["steady_state_error_percent"] < 1.0
