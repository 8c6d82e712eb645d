"""Stationary operating points (issue 5): the mean-value root find against a long transient, mass
balance at the root, batch = single, the CLI on a table with an unseen row; the cycle-model
stationary solve against a free-rail transient in the slow lane.

Compile time dominates on a 2-core CPU: every default test here shares ONE compiled stationary
program (batches are padded to 8 points) and one compiled mean-value transient.
"""

import csv
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import meanvalue as mv
from cyclerail import stationary as st
from cyclerail.cycle import BAR
from cyclerail.operating import operating_point, stack

TRAIN = cr.operating.TRAINING_POINTS_CSV

# four measured points (thesis App. C cases 5, 16, 25, 41) over the speed and IMV range
POINTS = [dict(speed_rpm=500, imv_current_A=1.25, injection_time_ms=4.976, rail_pressure_bar=1500),
          dict(speed_rpm=1200, imv_current_A=1.35, injection_time_ms=2.064, rail_pressure_bar=1500),
          dict(speed_rpm=1900, imv_current_A=1.45, injection_time_ms=0.852, rail_pressure_bar=1500),
          dict(speed_rpm=2300, imv_current_A=0.85, injection_time_ms=4.308, rail_pressure_bar=1500)]


# the shipped mean-value calibration (the CLI default): linear HPP leakage (2.42) from its sidecar
PARAMS = "xpi_calibrated_linear"
OPTS = mv.MeanValueOptions(leakage="linear")


@pytest.fixture(scope="module")
def ps():
    return cr.load_params(PARAMS)


@pytest.fixture(scope="module")
def lin():
    from cyclerail.fitting.calibrate import read_leakage_sidecar
    from cyclerail.parameters import _builtin_path

    out = read_leakage_sidecar(_builtin_path(PARAMS))
    assert out is not None
    return out


@pytest.fixture(scope="module")
def ops():
    return stack([operating_point(**p) for p in POINTS])


@pytest.fixture(scope="module")
def res(ps, ops, lin):
    return st.mean_value_stationary(ps, ops, opts=OPTS, linear_leakage=lin)


def test_converged_and_physical(res):
    assert res.status == ["converged"] * 4, res.status
    p = np.asarray(res.rail_pressure_bar)
    assert np.all((p > 800) & (p < 2500)), p
    f = {k: np.asarray(v) for k, v in res.flows.items()}
    # flow bookkeeping of the measured data (shared/README): HPP delivery = injected + pilot + static
    # leakage at the stationary point; inlet = delivery + plunger leakage
    np.testing.assert_allclose(f["hpp_delivered"], f["injected"] + f["pilot"] + f["static_leakage"] + f["mdv"],
                               rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(f["imv"], f["hpp_inlet"] + f["venturi"], rtol=1e-7, atol=1e-6)  # gallery balance
    np.testing.assert_allclose(f["lpp"], f["relief"] + f["air_bleed"] + f["imv"], rtol=1e-7, atol=1e-6)  # LP1
    assert np.all(np.asarray(res.iterations) < st.StationaryOptions().max_steps)
    # every flow runs its physical way: the venturi only takes fuel out of the gallery (it pulled
    # 2.4 g/s into it at 3 of these points while it was a two-way restriction), the pump's inlet,
    # delivery and leakage are positive, the measured injector return is pilot + static leakage
    for k in ("venturi", "hpp_inlet", "hpp_delivered", "hpp_leakage", "air_bleed", "imv", "relief"):
        assert np.all(f[k] >= 0.0), (k, f[k])
    np.testing.assert_allclose(f["pilot_leakage_flow_g_s"], f["pilot"] + f["static_leakage"], rtol=1e-12)
    # the IMV-limited points (3 of these 4) have the gallery where the starved pump puts it, below
    # the tank pressure: there the one-way venturi passes exactly nothing
    below = np.asarray(res.state["p_lp2"]) < 1.0
    assert below.sum() >= 3, res.state["p_lp2"]
    assert np.all(f["venturi"][below] == 0.0)


def test_mass_balance_at_the_root(ps, ops, res, lin):
    """The vector field of the transient model vanishes at the stationary state (every volume)."""
    sched = cr.inputs.constant_schedule(ops, 1.0)

    def rates(y, s):
        d = mv.vector_field(0.0, y, (ps.params, s, lin, 0.0, OPTS, 1.0))
        return {k: d[k] for k in ("p_lp1", "p_lp2", "p_line", "p_rail")}

    d = jax.jit(jax.vmap(rates))(res.state, sched)
    for k, v in d.items():
        # bar/s; a 1e-6 g/s imbalance in the 8 cm3 gallery is ~3e-4 bar/s
        assert np.max(np.abs(np.asarray(v))) < 1e-2, (k, np.asarray(v))


def test_same_answer_as_a_long_transient(ps, ops, res, lin):
    """Cross-check: the free-rail mean-value transient from 10 % off settles on the root (0.5 %)."""
    # (two points, the extremes of speed and IMV current, one unbatched compiled run each: the
    # vmapped transient costs ~4x the compile time on this CPU)
    for i in (0, 3):
        p_stat = float(res.rail_pressure_bar[i])
        op0 = eqx.tree_at(lambda o: o.rail_pressure, jax.tree.map(lambda a: a[i], ops), jnp.asarray(1.1 * p_stat * BAR))
        tr = mv.simulate_mean_value(ps, op0, 4.0, fixed_rail=False, n_save=41, options=OPTS, linear_leakage=lin)
        p_end = float(tr.summary["final_p_rail_bar"])
        assert p_end == pytest.approx(p_stat, rel=5e-3)
        # and the transient has stopped moving (the root is its equilibrium, not a passing value)
        assert float(np.asarray(tr.traces["p_rail"])[-5]) == pytest.approx(p_end, rel=1e-3)
        assert float(tr.final["injected"]) == pytest.approx(float(res.flows["injected"][i]), rel=1e-2)


def test_batch_equals_single(ps, ops, res, lin):
    """A point solved alone gives the batch's answer (the vmapped Newton loop keeps iterating
    converged points until all are done: this checks those extra steps change nothing). Without
    ``linear_leakage`` the set's own (2.42) coefficients (its NAME.leakage.json) are used: the same."""
    one = st.mean_value_stationary(ps, jax.tree.map(lambda a: a[2], ops), opts=OPTS)
    assert one.status == ["converged"]
    assert np.ndim(one.rail_pressure_Pa) == 0
    np.testing.assert_allclose(float(one.rail_pressure_Pa), float(res.rail_pressure_Pa[2]), rtol=1e-9)
    for k in st.OUTPUT_FLOWS:
        np.testing.assert_allclose(float(one.flows[k]), float(res.flows[k][2]), rtol=1e-8)


def test_more_injection_lowers_the_rail_pressure(ps, ops, res, lin):
    """Physics: same IMV flow, 10 % longer energising time -> the rail settles lower, at the root of
    the rail balance worked by hand from the base point.

    Rail balance at a stationary point (mean-value model, paper (15)):
    ``inlet − leak(p_line) = injected(p, ET) + pilot(p, ET) + static(p)`` with, in plain math here,
    injected = thesis (2.43) ``N·n/120`` × ``A·√(2ρ(p)(p − p_cyl))·D(ET)``, the closed-form needle-lift
    integral ``D = ET + d_close − d_open − r_open/2 + r_close/2`` (full lift, kernels/injector.py);
    pilot = ``N·n/120 · A_p·√(2ρ(p)(p − p_ret))·(ET + d_pc)``; static = ``n·k·(p − p_ret)``; the linear
    plunger leakage (2.42) ``a1·I + a2·N + a3·p_line + a4`` (the set's sidecar); ρ = ρ(p, T_fuel) of
    (2.1). The pump inlet is held at the base point's (an IMV-limited pump takes what the IMV passes,
    whatever the rail: asserted unchanged at the 3 such points; at case 5, 500 rpm, whose gallery is
    above tank, the inlet is the geometric flow and rises 0.25 % as the line pressure falls, so there
    the new solve's inlet is used), and so is the line-to-rail orifice drop (0.8–21 bar; it changes
    by < 1 bar, < 0.004 g/s through a3 = 4.1e-3 g/s/bar). A numpy bisection of that balance gives
    p(1.1·ET); measured 2026-12-22 it matches the solver to ≤ 1e-4 (ratios 0.9066, 0.9002, 0.9186,
    0.8574): bound 1e-3. Plausibly wrong laws, calibrated to the same base point, land elsewhere:
    an injected flow linear in Δp by 2.3–6.6 %, D = ET (no delays) by 0.15–0.74 %, ρ left out of
    the root by 0.18–0.60 %, a pilot window of ET alone by 0.04–0.22 % (each beyond 1e-3 at one
    point at least).

    Limits bracketing it: injection alone at constant delivery gives ``(D(ET)/D(1.1·ET))²`` ≈ 0.81–0.82
    (the old comment's "(1/1.1)²", with the delays in D); the rail drops less because the plunger leakage falls with it
    (delivery +4–6 %) and the pilot window ``ET + d_pc`` grows by less than 10 %. (Before:
    0.7 < ratio < 0.97.)"""
    longer = eqx.tree_at(lambda o: o.injection_time, ops, ops.injection_time * 1.1)
    r2 = st.mean_value_stationary(ps, longer, opts=OPTS, linear_leakage=lin)
    assert r2.status == ["converged"] * 4
    p1, p2 = np.asarray(res.rail_pressure_Pa), np.asarray(r2.rail_pressure_Pa)
    assert np.all(p2 < p1)

    P = ps.params
    inj, env = P.injector, P.environment
    n = len(P.structure.active_cylinders)
    rpm = np.array([p["speed_rpm"] for p in POINTS], dtype=float)
    cur = np.array([p["imv_current_A"] for p in POINTS], dtype=float)
    et2 = 1.1e-3 * np.array([p["injection_time_ms"] for p in POINTS])
    do, dc, ro, rc, dpc = (float(getattr(inj, k)) for k in ("delay_open", "delay_close", "ramp_open",
                                                                    "ramp_close", "pilot_close_delay"))
    assert np.all(et2 / 1.1 + dc - do >= ro)  # full lift at both energising times (closed form above)
    a_n, a_p, k_s = float(inj.nozzle_effective_area), float(inj.pilot_effective_area), float(inj.static_leakage_coefficient)
    p_cyl, p_ret = float(env.cylinder_pressure), float(env.tank_pressure)
    T = np.asarray(ops.fuel_temperature, dtype=float)
    per_s = rpm * n / 120.0  # thesis (2.43), four-stroke: one injection per injector every 2 revolutions

    def outflow_g_s(p):  # injected + pilot + static leakage, g/s
        rho = np.asarray(P.fluid.density(jnp.asarray(p), jnp.asarray(T)))
        m_inj = per_s * a_n * np.sqrt(2 * rho * (p - p_cyl)) * (et2 + dc - do - ro / 2 + rc / 2)
        m_pil = per_s * a_p * np.sqrt(2 * rho * (p - p_ret)) * (et2 + dpc)
        return 1e3 * (m_inj + m_pil + n * k_s * (p - p_ret))

    gallery_above_tank = np.asarray(res.state["p_lp2"]) >= 1.0
    assert gallery_above_tank.tolist() == [True, False, False, False]
    q_in1, q_in2 = np.asarray(res.flows["hpp_inlet"]), np.asarray(r2.flows["hpp_inlet"])
    np.testing.assert_allclose(q_in2[~gallery_above_tank], q_in1[~gallery_above_tank], rtol=1e-9)
    q_in = np.where(gallery_above_tank, q_in2, q_in1)
    drop_bar = np.asarray(res.state["p_line"]) - p1 / BAR

    def balance(p):  # g/s, decreasing in p
        leak = lin.a1_g_s_per_A * cur + lin.a2_g_s_per_rpm * rpm + lin.a3_g_s_per_bar * (p / BAR + drop_bar) + lin.a4_g_s
        return q_in - leak - outflow_g_s(p)

    lo, hi = 0.5 * p1, p1.copy()
    assert np.all(balance(lo) > 0) and np.all(balance(hi) < 0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        up = balance(mid) > 0
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    np.testing.assert_allclose(p2, 0.5 * (lo + hi), rtol=1e-3)
    # the limits: injection alone at constant delivery below, no change above
    dur = lambda et: et + dc - do - ro / 2 + rc / 2  # noqa: E731
    ratio = p2 / p1
    assert np.all(ratio > (dur(et2 / 1.1) / dur(et2)) ** 2) and np.all(ratio < 1.0), ratio


def test_cli_table_with_unseen_row_and_pass_through(tmp_path, ps, res):
    from cyclerail.cli import main

    src = tmp_path / "points.csv"
    with open(src, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["case", "injection_time_ms", "imv_current_A", "engine_speed_rpm", "note", "rail_pressure_bar"])
        w.writerow([5, 4.976, 1.25, 500, "train", 1500])
        w.writerow([41, 4.308, 0.85, 2300, "train", 1500])
        w.writerow(["new", 2.5, 1.30, 1600, "never measured", ""])
    out = tmp_path / "res.csv"
    rc = main(["stationary", "--points", str(src), "--model", "mean-value", "--out", str(out), "--quiet"])
    assert rc == 0
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == 3
    assert [r["note"] for r in rows] == ["train", "train", "never measured"]  # pass-through
    assert rows[2]["case"] == "new"
    for r in rows:
        assert r["status"] == "converged"
        for k in ("predicted_rail_pressure_bar", "predicted_total_injected_flow_g_s", "predicted_pilot_leakage_flow_g_s",
                  "predicted_total_return_flow_g_s", "predicted_total_flow_g_s"):
            assert math.isfinite(float(r[k]))
    # the CLI gives the API's numbers (cases 5 and 41 are points 0 and 3 of the fixture)
    assert float(rows[0]["predicted_rail_pressure_bar"]) == pytest.approx(float(res.rail_pressure_bar[0]), rel=1e-5)
    assert float(rows[1]["predicted_rail_pressure_bar"]) == pytest.approx(float(res.rail_pressure_bar[3]), rel=1e-5)
    # the unseen point lies between its neighbours in IMV current: a plausible pressure
    assert 500 < float(rows[2]["predicted_rail_pressure_bar"]) < 3000


def test_bad_input_is_rejected_with_the_field_named(tmp_path, capsys):
    from cyclerail.cli import main

    src = tmp_path / "bad.csv"
    src.write_text("engine_speed_rpm,imv_current_A,injection_time_ms\n9000,1.2,1.0\n")
    rc = main(["stationary", "--points", str(src), "--out", str(tmp_path / "o.csv")])
    assert rc == 2  # ParameterError -> exit code 2, message names speed_rpm and its range
    for opt, val, msg in (("--revolutions", "3", "--revolutions: an even integer in [4, 400]"),
                          ("--max-runs", "2", "--max-runs: an integer in [3, 50]"),
                          ("--precision-percent", "0", "--precision-percent: in [0.01, 50]")):
        rc = main(["stationary", "--points", str(src), "--model", "cycle", opt, val, "--out", str(tmp_path / "o.csv")])
        assert rc == 2 and msg in capsys.readouterr().err
    with pytest.raises(cr.ParameterError, match="max_iter"):
        st.cycle_stationary(cr.load_params("xpi_default"), operating_point(speed_rpm=1500, imv_area_percent=50),
                            max_iter=2)
    with pytest.raises(SystemExit):  # argparse: the solver must be one of the two measured ones
        main(["stationary", "--points", str(src), "--model", "cycle", "--solver", "dopri8", "--out", "o.csv"])
    assert "invalid choice: 'dopri8'" in capsys.readouterr().err


def test_cycle_stationary_default_solver_is_the_measured_rosenbrock_w():
    """The fixed-rail runs of the cycle stationary solve: Ros34PW2 at 1e-4, J every 4 steps (the
    settings measured against FastTsit5 in ``stationary.cycle_stationary_solver``), and a
    valid ``simulate`` option set (it builds the solver with the cycle model's Jacobian blocks)."""
    from cyclerail import cycle, simulation as sim
    from cyclerail.solver import Ros34PW2

    o = st.cycle_stationary_solver()
    assert (o.solver, o.rtol, o.atol, o.jacobian_every) == ("ros34pw2", 1e-4, 1e-4, 4)
    ps = cr.load_params("xpi_default")
    op = operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    solver = o.make_solver(cycle.stiff_jacobian(cycle.initial_state(ps.params, op, True)))
    assert isinstance(solver, Ros34PW2) and solver.jacobian_every == 4
    assert len(solver.jacobian.blocks) == int(ps.params.structure.n_plungers)
    assert sim.SolverOptions().solver == "fast_tsit5"  # simulate's default is unchanged


@pytest.mark.slow
def test_mean_value_stationary_whole_training_table(ps, lin):
    ops, rows = cr.read_points_csv(TRAIN)
    r = st.mean_value_stationary(ps, ops, opts=OPTS, linear_leakage=lin)
    assert sum(s == "converged" for s in r.status) == len(rows), r.status


def test_rows_without_a_root_carry_nan_not_numbers():
    """A row without an estimate (stationary.has_estimate: no root, a failed solve, a mean-value
    Newton solve that stopped short) has NaN pressure and flows, not the search bound or the
    stopped iterate that the solvers end on; a cycle "not converged" row keeps its estimate. The
    error table counts the rows that solved, its max and median are over those."""
    from cyclerail.fitting import calibrate as C

    status = ["converged", "no stationary point below 5000 bar: ...", "not converged: Newton stopped ...",
              "mdv tripped: stationary rail pressure 3300 bar is above ...", "failed: non-finite state"]
    p, fl = st._nan_without_estimate("mean-value", status, np.array([1500e5, 5000e5, 2.78e5, 3300e5, 1e5]),
                                     {"injected": np.ones(5)})
    assert np.isnan(p[[1, 2, 4]]).all() and list(p[[0, 3]]) == [1500e5, 3300e5]
    assert list(np.isnan(fl["injected"])) == [False, True, True, False, True]
    p, _ = st._nan_without_estimate("cycle", ["not converged: rail balance 0.3 g/s ..."], np.array([858e5]), {})
    assert p[0] == 858e5
    data = C.load_data(TRAIN)
    pred = {k: np.array(v, dtype=float) for k, v in data.targets.items()}
    pred["rail_pressure_bar"] = pred["rail_pressure_bar"] * 1.1
    pred["rail_pressure_bar"][3] = 1.5 * data.targets["rail_pressure_bar"][3]
    pred["rail_pressure_bar"][[0, 5]] = np.nan
    err = C.errors_table(pred, data)["rail_pressure_bar"]
    assert err["n_solved"] == data.n - 2
    assert err["max_abs_percent"] == pytest.approx(50.0) and err["median_abs_percent"] == pytest.approx(10.0)


@pytest.mark.slow
@pytest.mark.parametrize("point, precision, bound", [
    (dict(speed_rpm=2300, imv_current_A=0.85, injection_time_ms=4.308), 0.02, 0.0),  # case 41: pump repeats
    (dict(speed_rpm=1900, imv_current_A=1.45, injection_time_ms=0.852), 0.10, 2.0),  # case 25: starved, scatters
])
def test_cycle_stationary_against_free_rail_transient(point, precision, bound):
    """Cycle model: the fixed-rail root find and a free-rail transient (started 5 % off) reach
    the same rail pressure within 0.5 % plus ``bound`` times the reported standard error. At
    case 41 the cycles repeat (scatter below 0.2 %); at case 25 the starved pump's rail balance
    scatters from cycle to cycle, and the answer is only as good as its stated scatter (at the
    default 2 % precision it ends "not converged" after 6 runs: 1535 ± 31 bar with FastTsit5,
    1556 ± 28 bar with the default Ros34PW2 since session 10; at 10 % it converges). The
    transient runs the explicit FastTsit5 of ``simulate``, so this also checks the stationary
    solve's implicit solver against it."""
    from cyclerail import simulation as sim

    ps = cr.load_params("xpi_calibrated_cycle")
    r = st.cycle_stationary(ps, operating_point(**point, rail_pressure_bar=1500), precision=precision)
    assert r.status == ["converged"], r.status
    p_c, se = float(r.rail_pressure_Pa), float(r.rail_pressure_scatter_Pa)
    assert 0 < se < (2e-3 if bound == 0 else 5e-2) * p_c
    tr = sim.simulate(ps, operating_point(**point, rail_pressure_bar=1.05 * p_c / BAR), revolutions=40,
                      warmup_revolutions=36, save_step_deg=2.0, fixed_rail=False)
    p_t = float(tr.summary["mean_p_rail_bar"]) * BAR
    assert abs(p_t - p_c) <= 5e-3 * p_c + bound * se


def test_per_cycle_rail_balance_from_cumulative_masses():
    """The per-720° rail balance of a batched fixed-rail run from its cumulative masses:
    synthetic masses that grow at a known rate in each cycle give those rates back (g/s)."""
    from types import SimpleNamespace

    revs, warm, step = 6, 2, 2.0
    theta = np.arange(0, revs * 360 + step / 2, step)
    omega = np.array([2 * math.pi * 25.0, 2 * math.pi * 10.0])  # 1500 and 600 rpm
    t = theta[None, :] * (math.pi / 180) / omega[:, None]
    rate_in = np.array([[5.0, 7.0], [3.0, 2.0]])  # g/s in cycles 1 and 2 (after the warm-up) per point
    cyc = np.clip((theta - warm * 360) // 720, 0, 1).astype(int)

    def cum(rates):  # kg: integral of a piecewise-constant rate (warm-up at the cycle-1 rate)
        r = rates[:, cyc] * 1e-3
        return np.concatenate([np.zeros((2, 1)), np.cumsum(r[:, :-1] * np.diff(t, axis=1), axis=1)], axis=1)

    zero = np.zeros_like(t)
    out = np.array([[1.0, 1.5], [0.5, 0.5]])
    res = SimpleNamespace(time_s=t, crank_angle_deg=theta, warmup_revolutions=warm, cum=dict(
        orifice=cum(rate_in), injected=cum(out)[..., None] * np.array([0.5, 0.5]), pilot=zero,
        static_leak=zero, mdv=zero, hpv=zero))
    np.testing.assert_allclose(st._per_cycle_balance(res), rate_in - out, rtol=1e-12)


@pytest.mark.slow
def test_space_mapped_step_is_the_root_of_the_shifted_mean_value_balance():
    """The mean-value side of the cycle model's stationary solve: the pressure it proposes for a
    cycle balance ``g`` at ``p`` is where the mean-value balance equals ``g_mv(p) − g``; with
    ``g = g_mv(p)`` it stays at the mean-value root; its slope is negative (more rail pressure,
    more injection and leakage)."""
    ps = cr.load_params("xpi_calibrated_cycle")
    fn = st._compiled_mv_map(mv._compile_key(st._mv_options(mv.MeanValueOptions())), st.StationaryOptions())
    ops = stack([operating_point(**p) for p in POINTS[:4]] * 2)
    n = 8
    _, _, p_mv, ok = (np.asarray(a) for a in fn(ps.params, ops, jnp.zeros(n), jnp.zeros(n)))
    assert ok.all()
    at = lambda p: eqx.tree_at(lambda q: q.rail_pressure, ops, jnp.asarray(p))  # noqa: E731
    g_mv, dg, p_same, _ = (np.asarray(a) for a in fn(ps.params, at(p_mv), jnp.zeros(n), jnp.zeros(n)))
    np.testing.assert_allclose(g_mv, 0.0, atol=1e-6)
    assert (dg < 0).all()
    p_k = 1.1 * p_mv
    g_k, _, _, _ = (np.asarray(a) for a in fn(ps.params, at(p_k), jnp.zeros(n), jnp.zeros(n)))
    g_cycle = g_k + np.linspace(-2.0, 2.0, n)  # a cycle model that differs by up to ±2 g/s
    _, _, p_next, ok = (np.asarray(a) for a in fn(ps.params, at(p_k), jnp.asarray(g_cycle), jnp.ones(n)))
    assert ok.all()
    g_next, _, _, _ = (np.asarray(a) for a in fn(ps.params, at(p_next), jnp.zeros(n), jnp.zeros(n)))
    np.testing.assert_allclose(g_next, g_k - g_cycle, atol=1e-6)


def test_a_root_where_the_pump_would_draw_back_is_no_stationary_point(ps):
    """The solver's residual is the unclamped inlet − leakage; a root where that is negative would
    need fuel drawn back through the one-way OCV and gets no numbers."""
    from cyclerail.stationary import _status_strings, has_estimate

    s = _status_strings(ps.params, [0, 0], [0.0, 0.0], [1500e5, 1500e5], delivered=[1.2, -0.3])
    assert s[0] == "converged" and s[1].startswith("no stationary point: the HPP leakage exceeds its inlet by 0.3 g/s")
    assert not has_estimate("mean-value", s[1])
