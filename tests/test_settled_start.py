"""The mean-value model's settled start (``start="settled"``): LP1, LP2 and the line start at
their equilibrium with the rail held at its initial pressure, so a held operating point has no
low-pressure start-up transient (the cold start spends ~95 % of a held point's steps there)."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import meanvalue as mv
from cyclerail import stationary
from cyclerail.cli import main
from cyclerail.parameters import ParameterError

PS = cr.load_params("xpi_default")
OPTS = mv.MeanValueOptions()  # physical leakage: xpi_default has no (2.42) coefficients
OP = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)  # the benchmark point
LOW = cr.operating_point(speed_rpm=700, imv_current_A=1.45, injection_time_ms=3.0, rail_pressure_bar=1200)
N_SAVE = 11


def _relative_rates(run, op, fixed=True):
    """max |dp/dt| / p (1/s) of LP1, LP2 and the line at the run's first saved state."""
    sched = mv.constant_schedule(op, 0.5)
    sw = mv._switches(sched, fixed, False)
    y0 = {k: jnp.asarray(v[0]) for k, v in run.state.items()}
    y0["cum"] = {k: jnp.zeros(()) for k in mv.CUM_KEYS}
    field = jax.jit(lambda t, y, P, s: mv.vector_field(t, y, (P, s, mv.LinearLeakage(), sw["fixed_rail"], OPTS,
                                                              sw["linear"])))
    d = field(sched.time[0], y0, PS.params, sched)
    return max(abs(float(d[k]) / float(y0[k])) for k in ("p_lp1", "p_lp2", "p_line"))


@pytest.fixture(scope="module")
def runs():
    kw = dict(fixed_rail=True, n_save=N_SAVE, options=OPTS)
    return {start: mv.simulate_mean_value(PS, OP, 0.5, start=start, **kw) for start in ("cold", "settled")}


def test_settled_start_is_the_rail_held_equilibrium_and_skips_the_transient(runs):
    """The settled run starts at the rail-held Newton solution (every volume's net inflow ~0 there:
    the state derivatives of LP1, LP2 and the line vanish), takes a handful of steps instead of
    ~100, and ends where the cold run has settled to after 0.5 s."""
    cold, sett = runs["cold"], runs["settled"]
    assert cold.meta["start"] == "cold" and sett.meta["start"] == "settled"
    # the cold start is the documented one: LP1 at the relief cracking pressure, line at the rail
    P = PS.params
    assert float(cold.state["p_lp1"][0]) == pytest.approx(
        float(P.environment.tank_pressure + P.relief.preload / P.relief.inlet_area) / 1e5, rel=1e-12)
    assert float(cold.state["p_line"][0]) == pytest.approx(1500.0, rel=1e-12)
    # d/dt of the settled start: 0 for LP1, LP2, line (relative to the rate that would move them
    # by their own value in 1 s), while the cold start is far from it
    for run, small in ((sett, True), (cold, False)):
        rel = _relative_rates(run, OP)
        assert (rel < 1e-6) if small else (rel > 1.0), (run.meta["start"], rel)
    n_cold = int(cold.stats["accepted_steps"] + cold.stats["rejected_steps"])
    n_sett = int(sett.stats["accepted_steps"] + sett.stats["rejected_steps"])
    assert n_sett <= 10 and n_cold >= 5 * n_sett, (n_cold, n_sett)
    for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "imv", "orifice", "icv_limit"):
        assert sett.final[k] == pytest.approx(cold.final[k], rel=1e-7), k
    # the means of the second half: the cold run's transient is over by then
    assert sett.means["hpp_delivered"] == pytest.approx(cold.means["hpp_delivered"], rel=1e-7)


def test_settled_batch_equals_single_runs_and_frees_the_rail_after_the_start(runs):
    """A batch with start="settled" (one vmapped settle solve) = the separate runs; a free-rail
    point starts with LP1, LP2 and line settled against its initial rail pressure, then its rail
    moves (the held rail is the start only)."""
    ops = cr.stack([OP, LOW])
    res = mv.simulate_mean_value_batch(PS, ops, 0.5, fixed_rail=[True, False], n_save=N_SAVE, options=OPTS,
                                       start="settled", workers=2)  # the CPU default on 2 cores
    assert res.meta["start"] == ["settled", "settled"]
    a = runs["settled"]
    np.testing.assert_allclose(res.point(0).traces["m_hpp_delivered"], a.traces["m_hpp_delivered"], rtol=1e-9)
    free = mv.simulate_mean_value(PS, LOW, 0.5, n_save=N_SAVE, options=OPTS, start="settled")
    # (not bitwise: vectorised code rounds differently and the adaptive steps follow: 4e-9 measured)
    np.testing.assert_allclose(res.point(1).traces["p_rail"], free.traces["p_rail"], rtol=1e-7)
    assert _relative_rates(free, LOW) < 1e-6  # settled against the initial rail pressure
    assert float(free.state["p_rail"][0]) == pytest.approx(1200.0, rel=1e-12)
    assert abs(free.summary["final_p_rail_bar"] - 1200.0) > 10.0  # the rail is free after the start
    # a fixed rail holds the point's pressure, whatever initial pressure is given: the start is
    # settled against the pressure held
    held = mv.simulate_mean_value(PS, OP, 0.5, fixed_rail=True, rail_pressure_bar=900.0, n_save=N_SAVE,
                                  options=OPTS, start="settled")
    assert held.meta["start"] == "settled" and _relative_rates(held, OP) < 1e-6
    # the points one after the other (batch_mode="map", settle solve and run in 2 threads) = vmap
    mapped = mv.simulate_mean_value_batch(PS, ops, 0.5, fixed_rail=[True, False], n_save=N_SAVE, options=OPTS,
                                          start="settled", workers=2, batch_mode="map")
    assert mapped.meta["start"] == ["settled", "settled"] and mapped.meta["batch_mode"] == "map"
    np.testing.assert_allclose(mapped.traces["p_rail"], res.traces["p_rail"], rtol=1e-7)
    np.testing.assert_allclose(mapped.traces["m_hpp_delivered"], res.traces["m_hpp_delivered"], rtol=1e-7)


def test_a_point_without_a_held_equilibrium_starts_cold(runs, monkeypatch):
    """Where the settle solve does not converge, that point starts cold and the record says so."""
    real = stationary.mean_value_stationary_core

    def failing(*a, **k):
        x, e, code, steps, resid = real(*a, **k)
        return x, e, jnp.ones_like(code), steps, resid

    monkeypatch.setattr(stationary, "mean_value_stationary_core", failing)
    mv._settle_compiled.cache_clear()
    try:
        res = mv.simulate_mean_value(PS, OP, 0.5, fixed_rail=True, n_save=N_SAVE, options=OPTS, start="settled")
    finally:
        mv._settle_compiled.cache_clear()
    assert res.meta["start"].startswith("cold (no rail-held equilibrium")
    np.testing.assert_array_equal(res.traces["p_lp2"], runs["cold"].traces["p_lp2"])


def test_bad_start_is_refused_before_any_compile():
    for f in (lambda: mv.simulate_mean_value(PS, OP, 0.5, start="warm"),
              lambda: mv.simulate_mean_value_batch(PS, cr.stack([OP, OP]), 0.5, start="hot"),
              lambda: mv.solve(PS.params, mv.constant_schedule(OP, 0.5), n_save=2, start=None)):
        with pytest.raises(ParameterError, match=r"start: one of \('cold', 'settled'\)"):
            f()


@pytest.mark.slow  # 61 s: the compilation of a gradient through optimistix and diffrax
def test_core_solve_with_the_settled_start_is_differentiable():
    """``meanvalue.solve(..., start="settled")`` runs the settle inside the traced function; the
    gradient of the delivered mass wrt the IMV area fraction is finite and positive at a point where
    the IMV limits the inlet (more area, more delivery), and equals a central difference."""
    sched0 = mv.constant_schedule(cr.operating_point(speed_rpm=1500, imv_area_percent=20, rail_pressure_bar=1500),
                                  0.05)

    def delivered(frac):
        s = eqx.tree_at(lambda z: z.imv_area_fraction, sched0, jnp.full_like(sched0.imv_area_fraction, frac))
        ys, _ = mv.solve(PS.params, s, n_save=2, fixed_rail=True, options=OPTS, start="settled")
        return ys["cum"]["ocv"][-1]

    f = jax.jit(jax.value_and_grad(delivered))
    v, g = f(0.2)
    h = 1e-3
    fd = (f(0.2 + h)[0] - f(0.2 - h)[0]) / (2 * h)
    assert np.isfinite(float(g)) and float(g) > 0
    assert float(g) == pytest.approx(float(fd), rel=1e-3)


def test_cli_start_option(tmp_path, capsys):
    """``cyclerail simulate --model mean-value --start settled`` records the start in summary.json
    (the cycle model refuses the option: tests/test_operating_and_cli.py). Same grid and options as
    the module's runs: the compiled programs are reused."""
    out = tmp_path / "mv"
    assert main(["simulate", "--model", "mean-value", "--params", "xpi_default", "--speed-rpm", "1500",
          "--imv-area-percent", "50", "--rail-pressure-bar", "1500", "--duration-s", "0.5", "--save-dt-s", "0.05", "--start", "settled",
          "--no-plots", "--out", str(out)]) == 0
    rec = json.loads((out / "summary.json").read_text())
    assert rec["start"] == "settled" and rec["run"]["start"] == "settled"
    assert "start: settled" in capsys.readouterr().out
