"""Gradient calibration (issue 5): a short calibration on four measured points — the loss falls, the
implicit gradients through the stationary root match finite differences, an interrupted run
resumes to the same result, the written TOML loads with its provenance. The full calibration,
its goals and the 5-fold cross-validation are in the slow lane.

All default tests share one compiled ``value_and_grad`` (4 points, XLA level 0).
"""

import dataclasses
import math
import tomllib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import meanvalue as mv
from cyclerail.fitting import calibrate as C

TRAIN = cr.operating.TRAINING_POINTS_CSV
IDX = [3, 12, 19, 30]  # cases 5, 16, 25, 41: 500-2300 rpm, 0.85-1.45 A


@pytest.fixture(scope="module")
def setup():
    base = cr.load_params("xpi_default")
    cal = C.Calibration(base)
    data = C.load_data(TRAIN).subset(IDX)
    return base, cal, data


@pytest.fixture(scope="module")
def short(setup):
    """A short calibration on the four points (equation-error then output-error steps)."""
    base, cal, data = setup
    return C.calibrate(data, base, steps=(8, 8), lr=0.05, progress=False, cal=cal, fast_compile=True)


def _loss(cal, data, theta, fixed):
    vg = C.value_and_grad_fn(cal, None, True)
    tg, sg = C._arrays(data)
    (val, aux), g = vg(theta, data.ops, tg, sg, jnp.ones(data.n), jnp.full((data.n,), float(fixed)))
    return float(val), aux, g


def test_parametrisation_round_trip_and_bounds(setup):
    base, cal, data = setup
    th = cal.theta0()
    vals = cal.values(th)
    for k in C.FIT_PARAMS:
        lo, hi, _ = C.FIT_PARAMS[k]
        v0 = min(max(float(base.values[k]), lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))
        assert vals[k] == pytest.approx(v0, rel=1e-9), k
    # any unconstrained vector maps inside the bounds and to a monotone IMV table
    wild = jax.tree.map(lambda a: a + 40.0 * jnp.sign(jnp.sin(jnp.arange(jnp.size(a)) + 1.0)).reshape(jnp.shape(a)), th)
    v = cal.values(wild)
    for k, (lo, hi, _) in C.FIT_PARAMS.items():
        assert lo <= v[k] <= hi, k
    a = np.asarray(v["imv.table_effective_area_mm2"])
    assert np.all(np.diff(a) <= 0) and np.all(a >= 0)
    cal.parameter_set(wild)  # validated by the schema (ranges, monotone table)


def test_gradients_match_finite_differences(setup, short):
    """Implicit differentiation through the stationary root finds (optimistix) against central
    differences of the same loss: equation-error phase at the start, output-error phase (free
    rail: the gradient of the predicted rail pressure) after the short calibration."""
    base, cal, data = setup
    for fixed, th in ((1.0, cal.theta0()), (0.0, short.theta)):
        val, aux, g = _loss(cal, data, th, fixed)
        assert np.all(np.asarray(aux["ok"])), aux["ok"]
        for key, j in (("injector.nozzle_effective_area_mm2", None), ("leakage.clearance_um", None),
                       ("imv_raw", 6), ("injector.delay_close_ms", None)):
            h = 1e-5
            e = jax.tree.map(jnp.zeros_like, th)
            e[key] = e[key].at[j].set(1.0) if j is not None else jnp.ones_like(e[key])
            lp, _, _ = _loss(cal, data, jax.tree.map(lambda a, b: a + h * b, th, e), fixed)
            lm, _, _ = _loss(cal, data, jax.tree.map(lambda a, b: a - h * b, th, e), fixed)
            fd = (lp - lm) / (2 * h)
            ad = float(g[key][j]) if j is not None else float(g[key])
            assert ad == pytest.approx(fd, rel=2e-3, abs=1e-6 * max(1.0, abs(val))), (fixed, key, ad, fd)


def test_short_calibration_loss_falls_and_resume(setup, short, tmp_path):
    base, cal, data = setup
    kw = dict(steps=(8, 8), lr=0.05, progress=False, cal=cal, fast_compile=True)
    full = short
    h = np.array([r[2] for r in full.loss_history])
    assert h[7] < 0.5 * h[0]  # equation-error phase
    assert full.final_loss < 0.8 * h[8]  # output-error phase (the goal quantity) keeps falling
    assert full.final_loss < 0.15 * h[0]
    # an interrupted run (stopped after 11 steps, checkpoints every 4) resumes to the same result
    ck = tmp_path / "fit"
    C.calibrate(data, base, checkpoint=ck, checkpoint_every=4, stop_after=11, **kw)
    assert (tmp_path / "fit.ckpt.json").exists()
    res = C.calibrate(data, base, checkpoint=ck, checkpoint_every=4, resume=True, **kw)
    for k in full.theta:
        np.testing.assert_allclose(np.asarray(res.theta[k]), np.asarray(full.theta[k]), rtol=1e-10, atol=1e-12)
    assert res.final_loss == pytest.approx(full.final_loss, rel=1e-10)
    # the checkpoint holds its run's settings: another fit does not resume from it (it used to
    # take the step count and, with another leakage law, fail deep in deserialisation)
    for other, why in ((dict(kw, steps=(5, 5)), r"steps \[8, 8\] there, \[5, 5\] now"),
                       (dict(kw, lr=0.1), r"lr 0.05 there, 0.1 now")):
        with pytest.raises(cr.ParameterError, match=r"--resume: the checkpoint .*fit.ckpt.json is of another fit: " + why):
            C.calibrate(data, base, checkpoint=ck, resume=True, **other)
    with pytest.raises(cr.ParameterError, match=r"inputs_sha256"):  # other data, same settings
        C.calibrate(data.subset(np.arange(data.n)[::-1]), base, checkpoint=ck, resume=True, **kw)
    # the TOML: base set + fitted keys with provenance, loads through the schema
    path = C.write_toml(res, tmp_path / "fit.toml")
    doc = tomllib.loads(path.read_text())
    assert doc["base"] == "xpi_default"
    src = doc["injector"]["nozzle_effective_area_mm2"]["source"]
    assert "stationary_points_train.csv" in src and "final loss" in src
    ps = cr.load_params(str(path))
    assert ps.values["injector.nozzle_effective_area_mm2"] == pytest.approx(
        res.parameter_set.values["injector.nozzle_effective_area_mm2"], rel=1e-5)
    assert ps.values["imv.table_current_A"] == list(C.IMV_GRID_A)
    assert math.isfinite(res.final_loss)
    # a fit started from a parameter FILE names that file as its base (relative to the output), so
    # the written set is the fitted keys on top of exactly that base: before, it always said
    # xpi_default and dropped the base's own values (up to 500 bar off at a user's 6-injector base)
    mine = base.replace({"lp_volumes.after_imv_volume_cm3": 11.0, "structure.active_cylinders": [1, 2, 3, 4, 5, 6]})
    mine.save(tmp_path / "bases" / "mine.toml")
    from_file = dataclasses.replace(res, base=str(tmp_path / "bases" / "mine.toml"))
    out = C.write_toml(from_file, tmp_path / "fits" / "fit.toml")
    assert tomllib.loads(out.read_text())["base"] == "../bases/mine.toml"
    back = cr.load_params(str(out))
    assert back.values["lp_volumes.after_imv_volume_cm3"] == 11.0
    assert list(back.values["structure.active_cylinders"]) == [1, 2, 3, 4, 5, 6]
    for k in C.FIT_PARAMS:
        assert back.values[k] == pytest.approx(res.parameter_set.values[k], rel=1e-5), k
    with pytest.raises(cr.ParameterError, match="neither a built-in set nor a parameter file"):
        C.write_toml(dataclasses.replace(res, base=mine.name), tmp_path / "fit2.toml")  # in memory only
    with pytest.raises(cr.ParameterError, match="is the base set the fit starts from"):  # refit in place
        C.write_toml(from_file, tmp_path / "bases" / "mine.toml")
    (tmp_path / "bases" / "mine.txt").write_text((tmp_path / "bases" / "mine.toml").read_text())
    assert C.base_reference(str(tmp_path / "bases" / "mine.txt"), tmp_path / "fit.toml") == str(
        (tmp_path / "bases" / "mine.txt").resolve())  # not .toml: absolute (a relative one reads as a set name)


def test_one_space_mapping_iteration_lowers_the_fine_loss(setup, short, tmp_path):
    """Cycle-model calibration by space mapping (``fitting/cycle_calibration.py``) with the mean-value
    model's cam-box ICV law as a cheap stand-in fine model, started at the short calibration
    (every point solves there): one iteration lowers the fine loss, the surrogate's gradients with
    the IMV factors match central differences, a finished run resumes and extends. Shares the
    compiled loss of the other tests (the factors are a traced argument)."""
    from cyclerail.fitting import cycle_calibration as CC

    base, cal, data = setup
    CAMBOX = mv.MeanValueOptions(leakage="physical", icv_chamber="cambox")
    res = CC.calibrate_cycle(data, base, iterations=1, steps=12, lr=0.02, fine_model="mean-value",
                             fine_options=CAMBOX, cal=cal, progress=False, fast_compile=True, theta_start=short.theta,
                             checkpoint=tmp_path / "sm")
    f0, f1 = (r["fine_loss"] for r in res.iterations)
    assert f1 < 0.9 * f0, (f0, f1)
    assert res.best == 1 and res.calibration.model == "cycle"
    assert res.calibration.final_loss == pytest.approx(f1)
    # the surrogate's implicit gradients (free rail, IMV factors applied) match central differences
    vg = C.value_and_grad_fn(cal, None, True)  # the compilation the fit used
    tg, sg = C._arrays(data)
    s = jnp.asarray(res.iterations[0]["imv_scale"])
    th = res.calibration.theta

    def loss(t):
        (v, aux), g = vg(t, data.ops, tg, sg, jnp.ones(data.n), jnp.zeros(data.n), imv_scale=s)
        return float(v), aux, g

    val, aux, g = loss(th)
    assert np.all(np.asarray(aux["ok"]))
    for key, j in (("imv_raw", 6), ("leakage.clearance_um", None)):
        h = 1e-5
        e = jax.tree.map(jnp.zeros_like, th)
        e[key] = e[key].at[j].set(1.0) if j is not None else jnp.ones_like(e[key])
        fd = (loss(jax.tree.map(lambda a, b: a + h * b, th, e))[0] - loss(jax.tree.map(lambda a, b: a - h * b, th, e))[0]) / (2 * h)
        ad = float(g[key][j]) if j is not None else float(g[key])
        assert ad == pytest.approx(fd, rel=2e-3, abs=1e-6 * max(1.0, abs(val))), (key, ad, fd)
    # the written set loads and carries the fitted values
    path = C.write_toml(res.calibration, tmp_path / "fit.toml", base_name="xpi_default")
    ps = cr.load_params(path)
    v = res.calibration.parameter_set.values
    assert ps.values["leakage.clearance_um"] == pytest.approx(v["leakage.clearance_um"], rel=1e-5)
    # resuming a finished run re-evaluates only the chosen parameters (no new surrogate fit)
    again = CC.calibrate_cycle(data, base, iterations=1, steps=12, lr=0.02, fine_model="mean-value",
                               fine_options=CAMBOX, cal=cal, progress=False, fast_compile=True, theta_start=short.theta,
                               checkpoint=tmp_path / "sm", resume=True)
    assert again.best == 1 and again.fine["loss"] == pytest.approx(f1, rel=1e-9)
    # a finished run resumed with one more iteration fits again from its last fine evaluation
    more = CC.calibrate_cycle(data, base, iterations=2, steps=12, lr=0.02, fine_model="mean-value",
                              fine_options=CAMBOX, cal=cal, progress=False, fast_compile=True, theta_start=short.theta,
                              checkpoint=tmp_path / "sm", resume=True)
    assert len(more.iterations) == 3 and more.iterations[1]["fine_loss"] == pytest.approx(f1, rel=1e-9)
    # ... but not with other surrogate steps: the checkpoint records its fit
    with pytest.raises(cr.ParameterError, match=r"sm.json is of another fit: steps 12 there, 13 now"):
        CC.calibrate_cycle(data, base, iterations=2, steps=13, lr=0.02, fine_model="mean-value",
                           fine_options=CAMBOX, cal=cal, progress=False, fast_compile=True, theta_start=short.theta,
                           checkpoint=tmp_path / "sm", resume=True)


# held-out rail pressure of the 5-fold CV in the slow test below, as fractions: measured 10.7 % median and
# 31.5 % max (2026-12-21, 100 + 300 steps per fold); bounds with a margin, well above the 7 % goal
HELD_OUT_MEDIAN, HELD_OUT_MAX = 0.15, 0.45


@pytest.mark.slow
def test_full_calibration_goals_and_cross_validation(tmp_path):
    """The shipped mean-value calibration procedure (linear HPP leakage (2.42) fitted too) on the
    31 training points, and the 5-fold CV. Asserts the levels reached with some margin (training:
    rail max 13.6 %, median 6.5 % since the refit of 2026-12-21; 12.8 % / 6.2 % before, with the
    venturi running backwards); the issue's 5 %/2 %/3 %/7 % goals are NOT
    met by the mean-value model (see the closing note of issue 5 for the numbers and why)."""
    data = C.load_data(TRAIN)
    base = cr.load_params("xpi_default")
    cal = C.Calibration(base, leakage="linear")
    res = C.calibrate(data, base, steps=(200, 600), lr=0.04, progress=False, cal=cal)
    pred = C.predict(res.parameter_set, data, linear_leakage=res.linear_leakage)
    err = C.errors_table(pred, data)
    assert err["rail_pressure_bar"]["median_abs_percent"] < 8
    assert err["rail_pressure_bar"]["max_abs_percent"] < 16
    assert err["total_flow_g_s"]["median_abs_percent"] < 8
    cv = C.cross_validate(data, base, k=5, steps=(100, 300), lr=0.04, progress=False, cal=cal)
    conv = np.array([s == "converged" for s in cv["pred"]["status"]])
    assert conv.sum() >= 28
    assert np.all(np.isfinite(cv["pred"]["rail_pressure_bar"][conv]))
    # the held-out rail pressure (the CV goal is 7 %, not met): the level reached, with a margin,
    # so that a change that makes the calibration generalise worse shows here
    held = np.abs(np.asarray(cv["pred"]["rail_pressure_bar"])[conv] / np.asarray(data.targets["rail_pressure_bar"])[conv] - 1)
    print(f"held-out rail pressure: median {100 * np.median(held):.2f} %, max {100 * np.max(held):.2f} %")
    assert np.median(held) < HELD_OUT_MEDIAN and np.max(held) < HELD_OUT_MAX
    paths = C.report_plots(data, pred, tmp_path, cv)
    assert all(p.exists() for p in paths)


def test_fitted_set_carries_its_own_leakage_law_not_the_bases():
    """A fit based on the linear-leakage set: a physical fit's set carries no (2.42) coefficients
    (so predict() uses the physical law), a linear fit's carries the fitted ones."""
    from cyclerail import meanvalue as mv
    from cyclerail.parameters import load

    base = load("xpi_calibrated_linear")
    phys = C.Calibration(base, leakage="physical")
    assert phys.parameter_set(phys.theta0()).linear_leakage is None
    assert mv.preferred_leakage(phys.parameter_set(phys.theta0())) == "physical"
    lin = C.Calibration(base, leakage="linear")
    th = lin.theta0()
    got = lin.parameter_set(th).linear_leakage
    want = lin.linear_leakage(th).as_dict()
    assert {k: got[k] for k in want} == want


def _linear_log_raw(slope_per_A):
    """IMV increments giving ``ln a`` linear in current (slope < 0, 1/A) on :data:`C.IMV_GRID_A`."""
    step = -slope_per_A * np.diff(np.asarray(C.IMV_GRID_A))  # softplus(raw) = ln a_k - ln a_{k+1}
    return jnp.asarray(np.log(np.expm1(step)))


def test_imv_smoothness_prior_zero_for_linear_log_area_positive_for_kink():
    raw = _linear_log_raw(-2.5)
    from cyclerail.kernels import imv

    table = np.asarray(imv.monotone_table_from_increments(1.0, raw))
    assert np.allclose(np.diff(np.log(table)) / np.diff(C.IMV_GRID_A), -2.5)
    assert float(C.imv_smoothness_penalty(raw)) == pytest.approx(0.0, abs=1e-18)
    # a kink inside the measured range (slope -2.5 -> -3.5 /A at 1.35 A): R = Δs²/(q·m)
    g = np.asarray(C.IMV_GRID_A)
    slope = np.where(g[:-1] < 1.35 - 1e-9, -2.5, -3.5)
    kinked = jnp.asarray(np.log(np.expm1(-slope * np.diff(g))))
    q = C.IMV_SLOPE_SIGMA ** 2 / (1.67 - 0.85)
    assert float(C.imv_smoothness_penalty(kinked)) == pytest.approx(1.0 / (q * 0.1), rel=1e-9)
    # a kink outside the measured currents (the closure beyond 1.67 A) is not penalised
    outside = jnp.asarray(np.log(np.expm1(-np.where(g[:-1] < 1.67 - 1e-9, -2.5, -9.0) * np.diff(g))))
    assert float(C.imv_smoothness_penalty(outside)) == pytest.approx(0.0, abs=1e-18)
    # the node spacing normalises: the same slope change over the 0.06 A intervals costs more
    k2 = np.where(g[:-1] < 1.61 - 1e-9, -2.5, -3.5)
    assert float(C.imv_smoothness_penalty(jnp.asarray(np.log(np.expm1(-k2 * np.diff(g)))))) == \
        pytest.approx(1.0 / (q * 0.06), rel=1e-9)


def test_prior_weights_add_to_the_data_loss_and_weight_zero_is_the_old_loss(setup):
    """Weight 0 (the old loss: mean of the per-point squared scaled errors, no extra term) and a
    positive weight: the loss grows by exactly weight·R/n, its gradient by weight·∇R/n, and the
    copy with the prior shares the compiled physics (no second compilation of the loss)."""
    base, cal, data = setup
    th = cal.theta0()
    th["imv_raw"] = th["imv_raw"].at[7].add(1.0)  # a kink at 1.35/1.45 A

    # weight 0 is the setup's calibration: the compiled loss the other tests share
    assert cal.imv_smoothness == 0.0 and cal.scalar_prior == 0.0
    v0, a0, g0 = _loss(cal, data, th, 1.0)
    assert "penalty" not in a0 and np.all(np.asarray(a0["ok"]))
    assert float(v0) == pytest.approx(float(np.mean(np.asarray(a0["per_point"]))), rel=1e-12)
    w = 7.0
    cw = cal.with_priors(imv_smoothness=w)
    compiled = C.value_and_grad_fn(cal, None, True)  # (the wrapper of the one compiled program)
    cache_before = len(C._VG_CACHE)
    vw, aw, gw = _loss(cw, data, th, 1.0)
    assert len(C._VG_CACHE) == cache_before + 1  # only the priors' own small function was added
    assert C.value_and_grad_fn(cal, None, True) is compiled
    r = float(C.imv_smoothness_penalty(th["imv_raw"]))
    assert r > 0
    assert float(aw["penalty"]) == pytest.approx(w * r / data.n, rel=1e-10)
    assert float(vw) == pytest.approx(float(v0) + w * r / data.n, rel=1e-10)
    g_r = jax.grad(C.imv_smoothness_penalty)(th["imv_raw"])
    np.testing.assert_allclose(np.asarray(gw["imv_raw"]), np.asarray(g0["imv_raw"]) + w * np.asarray(g_r) / data.n,
                               rtol=1e-10, atol=1e-14)
    for k in C.FIT_PARAMS:
        if k in gw:
            assert float(gw[k]) == pytest.approx(float(g0[k]), rel=1e-12, abs=1e-300), k



def test_make_loss_adds_the_priors_to_the_data_loss(setup, monkeypatch):
    """``make_loss`` (the uncompiled loss a user may transform themselves) is the data loss plus
    penalty/n, the same sum ``value_and_grad_fn`` forms outside its compiled program (the data
    loss stubbed here: the physics is tested above)."""
    base, cal, data = setup
    monkeypatch.setattr(C, "_data_loss", lambda c, o=None: lambda th, ops, t, s, w, f, sc=None: (jnp.asarray(2.0), {}))
    th = cal.theta0()
    th["imv_raw"] = th["imv_raw"].at[7].add(1.0)
    w = jnp.ones(data.n)
    v, aux = C.make_loss(cal.with_priors(imv_smoothness=7.0))(th, None, None, None, w, None)
    pen = 7.0 * float(C.imv_smoothness_penalty(th["imv_raw"])) / data.n
    assert float(aux["penalty"]) == pytest.approx(pen, rel=1e-12) and float(v) == pytest.approx(2.0 + pen, rel=1e-12)
    v, aux = C.make_loss(cal)(th, None, None, None, w, None)
    assert float(v) == 2.0 and "penalty" not in aux
    # the scalar prior is zero at the base values and positive away from them
    assert float(C.scalar_prior_penalty(cal, cal.theta0())) == pytest.approx(0.0, abs=1e-18)
    th2 = dict(cal.theta0())
    th2["injector.nozzle_effective_area_mm2"] = th2["injector.nozzle_effective_area_mm2"] + 0.5
    assert float(C.scalar_prior_penalty(cal, th2)) > 0


def test_linear_fit_starts_from_the_sets_own_coefficients():
    """A calibration based on a fitted set starts from that set's (2.42) coefficients (its
    sidecar), not the representative ones; the uncalibrated reference set xpi_default still starts from those."""
    ps = cr.load_params("xpi_calibrated_linear")
    lin = C.Calibration(ps, leakage="linear").linear_leakage(C.Calibration(ps, leakage="linear").theta0())
    for k, v in lin.as_dict().items():
        assert v == pytest.approx(ps.linear_leakage[k], rel=1e-12), k
    d0 = C.Calibration(cr.load_params("xpi_default"), leakage="linear")
    ref = cr.meanvalue.LinearLeakage().as_dict()
    for k, v in d0.linear_leakage(d0.theta0()).as_dict().items():
        assert v == pytest.approx(ref[k], rel=1e-12), k


def test_equation_error_phase_that_stalls_hands_over_to_the_output_error_phase(monkeypatch, capsys):
    """When every backtracked step of phase 1 (rail held) fails, the fit starts phase 2 from the
    last parameters that solved instead of aborting (the loop logic, with a stand-in loss whose
    rail-held solve works at the first 3 parameter vectors it sees and 'diverges' at any other)."""
    data = C.load_data(TRAIN).subset([0, 1, 2])
    calls = {"free": 0}
    seen = []

    def fake_vg(cal, opts=None, fast_compile=False):
        def vg(theta, ops, tg, sg, w, fixed):
            held = bool(np.all(np.asarray(fixed) > 0.5))
            key = tuple(np.concatenate([np.ravel(np.asarray(v)) for v in jax.tree.leaves(theta)]).tolist())
            if held:
                if len(seen) < 3 and key not in seen:
                    seen.append(key)
                elif key not in seen:
                    raise ValueError("stand-in: the rail-held root find diverged")
            else:
                calls["free"] += 1
            g = jax.tree.map(lambda a: jnp.ones_like(a), theta)
            return (jnp.asarray(10.0 - calls["free"]), {"ok": jnp.ones(data.n), "n_failed": jnp.asarray(0.0),
                                                        "penalty": jnp.asarray(0.0)}), g
        return vg

    monkeypatch.setattr(C, "value_and_grad_fn", fake_vg)
    res = C.calibrate(data, cr.load_params("xpi_default"), steps=(10, 4), progress=False)
    err = capsys.readouterr().err
    assert "starting the output-error phase" in err
    phases = [h[1] for h in res.loss_history]
    assert phases[:3] == [1, 1, 1] and phases[3:] == [2, 2, 2, 2]  # 3 phase-1 steps, then all of phase 2
    assert res.stopped_early is None and np.isfinite(res.final_loss)


def test_load_data_names_an_empty_target_cell(tmp_path):
    """A measured table with an empty target cell: an error naming the row and the column (before, a
    ValueError traceback from float(''))."""
    lines = open(TRAIN).read().splitlines()
    head = lines[0].split(",")
    row = lines[1].split(",")
    row[head.index("total_flow_g_s")] = ""
    f = tmp_path / "t.csv"
    f.write_text("\n".join([lines[0], ",".join(row)] + lines[2:4]) + "\n")
    with pytest.raises(cr.ParameterError, match=r"row 1: total_flow_g_s must be a measured number, got ''"):
        C.load_data(f)
