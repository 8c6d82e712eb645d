"""The cycle model in batches, under tighter tolerances, and when the solver fails.

(Split from ``test_cycle.py`` so that the two halves run on different workers of the parallel
suite; the same module-scoped parameter set.)
"""

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import cycle, simulation as sim


@pytest.fixture(scope="module")
def ps():
    return cr.load_params("xpi_default")


# batch = singles: no need of a periodic state. One grid for every run of this file, so that the
# runs share their compiled programs (the single-point one and the one-point batch task)
BATCH_KW = dict(revolutions=2, warmup_revolutions=0, save_step_deg=5.0, fixed_rail=True)


def test_convergence_under_1000x_tighter_tolerance(ps):
    """Cycle means (from the integrated flows, not the saved grid) at the production tolerance
    and at 1e-9 (the production run shares the single-point program of the batch tests below)."""
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    base = cr.simulate(ps, op, **BATCH_KW)
    tight = cr.simulate(ps, op, options=cr.SolverOptions(rtol=1e-9, atol=1e-9), **BATCH_KW)
    for k in ("hpp_delivered", "hpp_inlet", "hpp_leakage"):
        assert base.means[k] == pytest.approx(tight.means[k], rel=1e-3), k


BATCH_POINTS = [(800, 30, 0.0), (1000, 60, 1.0), (1200, 90, 0.5), (1400, 20, 2.0),
                (1600, 50, 0.0), (1800, 70, 1.5), (2000, 40, 0.3), (2200, 100, 3.0)]


def _batch_points():
    return [cr.operating_point(speed_rpm=s, imv_area_percent=a, injection_time_ms=et, rail_pressure_bar=1500)
            for s, a, et in BATCH_POINTS]


def test_vmapped_vector_field_equals_unbatched_to_1e12(ps):
    """The batched right-hand side is the per-point right-hand side (8 points, two states each)."""
    P = ps.params
    ops = cr.stack(_batch_points())
    flat = jax.flatten_util.ravel_pytree

    def rhs(op, t, scale):
        c = cycle.precompute(P, op)
        y = cycle.initial_state(P, op, False)
        y = jax.tree.map(lambda a: a * scale, y)
        return flat(cycle.vector_field(t, y, (P, op, False, c)))[0]

    batched_fn = jax.jit(jax.vmap(rhs, in_axes=(0, None, None)))
    one_fn = jax.jit(rhs)
    for t, scale in ((1.3e-3, 1.0), (7.7e-3, 1.01)):
        batched = batched_fn(ops, t, scale)
        for i, op in enumerate(_batch_points()):
            np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(one_fn(op, t, scale)),
                                       rtol=1e-12, atol=1e-12)




N_SAVE_BATCH = int(round(BATCH_KW["revolutions"] * 360 / BATCH_KW["save_step_deg"])) + 1


def _single_fn():
    return sim._compiled(BATCH_KW["revolutions"], N_SAVE_BATCH, True, cr.SolverOptions(), False)


@pytest.fixture(scope="module")
def singles(ps):
    """The 8 points one by one, and how many traces they added to the single-point program (the
    lru-cached program is process-wide: another test file on this worker with the same settings
    may have traced it already, with other parameter structures)."""
    before = _single_fn()._cache_size()
    runs = [cr.simulate(ps, op, **BATCH_KW) for op in _batch_points()]
    return runs, _single_fn()._cache_size() - before


@pytest.mark.parametrize("mode", ["map", pytest.param("vmap", marks=pytest.mark.slow)])
def test_batch_agrees_with_separate_runs_and_compiles_once(ps, singles, mode):
    """8 points in one batched, sharded call = 8 separate runs, to the solver tolerance.

    Not to 1e-10: valve impacts make the trajectory sensitive to rounding — diffrax's own Tsit5
    moves the cycle-mean delivery by ~1e-7 when y0 moves by one ulp (benchmarks/solver_compare.py)
    — and vectorized code rounds differently from scalar code, so an adaptive batch and a single
    run take slightly different steps. At throttled, cavitating points (plunger lift-off, bouncing
    valves) the motion is irregular from cycle to cycle and the 2-revolution means of two such
    runs differed by up to 2.5 % (1400 rpm, 20 % IMV: 25.39 vs 26.02 g/s); elsewhere by < 1e-4.
    The right-hand sides themselves agree to 1e-12 (test above).
    """
    pts = _batch_points()
    batch = cr.simulate_batch(ps, cr.stack(pts), batch_mode=mode, **BATCH_KW)
    singles, added = singles
    for i, one in enumerate(singles):
        starved = one.summary["cavitation_share"].max() > 0.05
        rel = 5e-2 if starved else 2e-3
        assert one.means["hpp_delivered"] == pytest.approx(batch.means["hpp_delivered"][i], rel=rel), i
        assert one.means["injected"] == pytest.approx(batch.means["injected"][i], rel=rel, abs=1e-9), i
    assert sum(s.summary["cavitation_share"].max() <= 0.05 for s in singles) >= 4  # most are regular
    assert added <= 1  # 8 different points through the single-point path: at most one new trace


def test_python_float_edits_reuse_the_compiled_program(ps):
    """A parameter edited with a Python float (a weakly typed leaf) runs the program compiled for
    the set itself (``simulation.strong_float64`` at the entry): no second compilation."""
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    fn = _single_fn()
    cr.simulate(ps, op, **BATCH_KW)  # (compiled by the tests above)
    n = fn._cache_size()
    edited = eqx.tree_at(lambda p: p.rail.volume, ps.params, 3.0e-5)
    cr.simulate(edited, op, **BATCH_KW)
    assert fn._cache_size() == n
    t = sim.strong_float64({"a": 0.5, "b": jnp.where(True, 0.0, 1.0), "n": 3, "k": jnp.arange(2)})
    assert all(not t[k].weak_type and t[k].dtype == jnp.float64 for k in ("a", "b"))
    assert t["n"] == 3 and t["k"].dtype == jnp.arange(2).dtype


def test_a_failed_point_is_named_or_marked_and_costs_the_batch_nothing(ps):
    """Issue 3: a failed solve raises naming the point and diffrax's result; with
    ``on_failure="status"`` the batch returns the other points unchanged (bitwise their run alone)
    and the failed one with NaN numbers and its status. The step budget fails the 100-rpm point
    only: its 2 revolutions last 40× as long as those at 4000 rpm (~8 800 steps per revolution)."""
    kw = dict(BATCH_KW, options=cr.SolverOptions(max_steps_per_revolution=20_000), batch_mode="map")
    fast = cr.operating_point(speed_rpm=4000, imv_area_percent=100, rail_pressure_bar=1500)
    slow = cr.operating_point(speed_rpm=100, imv_area_percent=100, rail_pressure_bar=1500)
    ops = cr.stack([fast, slow])
    with pytest.raises(cr.SimulationError, match=r"point 1 \(speed 100 rpm.*diffrax result max_steps_reached") as e:
        cr.simulate_batch(ps, ops, **kw)
    assert "4000 rpm" not in str(e.value)
    res = cr.simulate_batch(ps, ops, on_failure="status", **kw)
    assert res.failed == [1] and res.status[0] == "converged"
    assert res.status[1].startswith("failed: diffrax result max_steps_reached")
    assert res.status[1].endswith("(cyclerail: SolverOptions.max_steps_per_revolution)")
    alone = cr.simulate_batch(ps, cr.stack([fast]), **kw)
    for k, v in res.means.items():
        assert v[0] == alone.means[k][0], k
        assert np.isnan(v[1]), k
    assert all(np.isnan(v[1]).all() for v in res.summary.values())
    assert np.isnan(res.traces["p_chamber"][1]).all() and np.isfinite(res.traces["p_chamber"][0]).all()
    assert res.point(1).status == res.status[1:2] and res.to_json()["status"] == res.status
    assert res.point(-1).status == res.status[1:2]
    assert repr(res).startswith("CycleResult(2 points; 2 revolutions, fixed rail; params 'xpi_default'; 1 of 2 "
                                "converged; traces p_chamber") and len(repr(res)) < 1000  # not the arrays
    with pytest.raises(cr.parameters.ParameterError, match="on_failure: one of"):
        cr.simulate_batch(ps, ops, on_failure="skip", **kw)
    for method in ("to_csv", "plot"):  # one point's outputs: the batch says how to get them
        with pytest.raises(ValueError, match=rf"res.point\(i\).{method}\(...\) for point i of this batch of 2"):
            getattr(res, method)("unused")


def test_simulate_points_writes_every_row_and_exits_3_naming_a_failed_one(tmp_path, monkeypatch, capsys):
    """``cyclerail simulate --points``: a point whose solve fails gets status "failed: ..." and
    empty numbers in summary.csv, the other rows are written in full, and the command exits 3
    (a solver failure) naming the row. (The step budget of the test above, given to the CLI's
    solver options; the same compiled program.)"""
    import csv
    import functools
    import json

    from cyclerail import cli

    monkeypatch.setattr(sim, "SolverOptions", functools.partial(sim.SolverOptions, max_steps_per_revolution=20_000))
    pts = tmp_path / "pts.csv"
    pts.write_text("engine_speed_rpm,imv_area_percent,rail_pressure_bar,note\n4000,100,1500,fast\n100,100,1500,slow\n")
    out = tmp_path / "out"
    rc = cli.main(["simulate", "--params", "xpi_default", "--points", str(pts), "--revolutions", "2",
                   "--warmup-revolutions", "0", "--save-step-deg", "5", "--no-plots", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 3
    assert "1 of 2 points failed" in cap.err and "row 2 (speed 100 rpm" in cap.err and "row 1" not in cap.err
    assert "WARNING: row 2" in cap.out
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["note"] for r in rows] == ["fast", "slow"]
    assert rows[0]["status"] == "converged" and float(rows[0]["mean_hpp_delivered_g_s"]) > 50
    assert rows[1]["status"].startswith("failed: diffrax result max_steps_reached")
    assert rows[1]["mean_hpp_delivered_g_s"] == "" and rows[1]["peak_chamber_pressure_bar_1"] == ""
    js = json.loads((out / "summary.json").read_text())
    assert js["status"] == [r["status"] for r in rows] and js["summary"][1]["mean_hpp_delivered_g_s"] is None


_THREAD_KW = dict(BATCH_KW, batch_mode="map")  # (the batch test above compiled this one-point program)
_THREAD_PTS = [(1500, 50, 1.0), (1900, 80, 2.0)]

_SUBPROCESS = """
import json, sys
import cyclerail as cr, jax
assert jax.local_device_count() == 2, jax.local_device_count()
ps = cr.load_params("xpi_default")
pts = [cr.operating_point(speed_rpm=s, imv_area_percent=a, injection_time_ms=et, rail_pressure_bar=1500)
       for s, a, et in json.loads(sys.argv[1])]
res = cr.simulate_batch(ps, cr.stack(pts), **json.loads(sys.argv[2]))
print("MEANS", json.dumps([float(v) for v in res.means["hpp_delivered"]]))
"""


@pytest.fixture(scope="module")
def thread_reference(ps):
    """Each point alone through the one-thread batch path: the program every part runs."""
    pts = [cr.operating_point(speed_rpm=s, imv_area_percent=a, injection_time_ms=et, rail_pressure_bar=1500)
           for s, a, et in _THREAD_PTS]
    alone = [cr.simulate_batch(ps, cr.stack([p]), workers=1, **_THREAD_KW) for p in pts]
    return cr.stack(pts), alone


def test_threaded_batch_is_bitwise_the_one_thread_program(ps, thread_reference):
    """Two points, two threads on one device (the CPU default, simulation._Threaded): each thread
    runs the 1-point program, so every point equals its run alone bit for bit. (A 2-point program
    rounds differently: 2.7e-7 relative in the delivered flow here, see the test above.)"""
    ops, alone = thread_reference
    fn1 = sim._compiled_batch(2, N_SAVE_BATCH, True, cr.SolverOptions(), 1, "map", 1, False)  # the 2-rev, 5° program
    n_compiled = fn1._cache_size()
    assert n_compiled >= 1  # (the fixture compiled it)
    two = cr.simulate_batch(ps, ops, workers=2, **_THREAD_KW)
    assert fn1._cache_size() == n_compiled  # the threads ran the 1-thread program: no new compilation
    for i, one in enumerate(alone):
        assert two.means["hpp_delivered"][i] == one.means["hpp_delivered"][0], i
        np.testing.assert_array_equal(two.traces["p_chamber"][i], one.traces["p_chamber"][0])


@pytest.mark.slow  # ~50 s (a fresh process compiles for each device); the default is one device
def test_batch_over_two_host_devices_in_a_subprocess(thread_reference):
    """CYCLERAIL_HOST_DEVICES=2 (opt-in): the parts run on two host devices, same answers."""
    import json
    import os
    import subprocess
    import sys

    _, alone = thread_reference
    env = {**os.environ, "CYCLERAIL_HOST_DEVICES": "2"}
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if "xla_force_host_platform_device_count" not in f)
    kw = {k: v for k, v in _THREAD_KW.items()}
    p = subprocess.run([sys.executable, "-c", _SUBPROCESS, json.dumps(_THREAD_PTS), json.dumps(kw)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    got = json.loads([ln for ln in p.stdout.splitlines() if ln.startswith("MEANS")][-1].split(" ", 1)[1])
    np.testing.assert_allclose(got, [float(a.means["hpp_delivered"][0]) for a in alone], rtol=1e-12)
