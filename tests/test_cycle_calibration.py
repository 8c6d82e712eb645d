"""Cycle-model calibration by space mapping on the mean-value model (issue 5,
``fitting/cycle_calibration.py``).

The default tests use the mean-value model with the cam-box ICV law (``icv_chamber="cambox"``,
a different starved-inlet physics) as a cheap stand-in for the cycle model: the parameter
extraction reproduces the fine model's rail balance, a fine model equal to the coarse one maps
to factors 1, and one space-mapping iteration lowers the fine model's loss. The slow lane runs
one iteration with the cycle model itself on four points.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import meanvalue as mv
from cyclerail.fitting import calibrate as C
from cyclerail.fitting import cycle_calibration as CC

TRAIN = cr.operating.TRAINING_POINTS_CSV
IDX = [3, 12, 19, 30]  # cases 5, 16, 25, 41: 500-2300 rpm, 0.85-1.45 A
CAMBOX = mv.MeanValueOptions(leakage="physical", icv_chamber="cambox")


@pytest.fixture(scope="module")
def setup():
    base = cr.load_params("xpi_calibrated")
    cal = C.Calibration(base, leakage="physical")
    data = C.load_data(TRAIN).subset(IDX)
    return base, cal, data


def test_extraction_reproduces_the_fine_balance_and_is_identity_for_the_coarse_model(setup):
    base, cal, data = setup
    ps = cal.parameter_set(cal.theta0())
    # fine = the coarse model itself: every factor is 1
    same = CC.fixed_rail_outputs(ps, data, model="mean-value", options=cal.options)
    s1, good1 = CC._extract(ps, data, same, cal, progress=False)
    assert good1.all()
    np.testing.assert_allclose(s1, 1.0, atol=1e-6)
    # fine = the cam-box law: the starved inlet takes more, so the surrogate needs other areas ...
    fine = CC.fixed_rail_outputs(ps, data, model="mean-value", options=CAMBOX)
    s, good = CC._extract(ps, data, fine, cal, progress=False)
    assert good.all() and np.max(np.abs(s - 1.0)) > 0.02
    # ... and with them the surrogate's fixed-rail balance is the fine model's
    scaled = dataclasses.replace(data, ops=C.scaled_imv_op(ps.params, data.ops, jnp.asarray(s)))
    sur = CC.fixed_rail_outputs(ps, scaled, model="mean-value", options=cal.options)
    np.testing.assert_allclose(sur["balance_g_s"], fine["balance_g_s"], atol=1e-3)
    # the fine model's equation error is the calibration's phase-1 rail pressure
    ee = CC.equation_error(data, fine)
    p = np.asarray(data.targets["rail_pressure_bar"])
    sens = 0.5 * (fine["flows"]["injected"] + fine["flows"]["pilot"]) + fine["flows"]["static_leakage"] \
        + fine["flows"]["hpp_leakage"] + 1e-3
    np.testing.assert_allclose(ee["pred"]["rail_pressure_bar"], p * (1 + fine["balance_g_s"] / sens), rtol=1e-12)


def test_one_space_mapping_iteration_lowers_the_fine_loss(setup, tmp_path):
    base, cal, data = setup
    res = CC.calibrate_cycle(data, base, iterations=1, steps=12, lr=0.02, fine_model="mean-value",
                             fine_options=CAMBOX, cal=cal, progress=False, fast_compile=True,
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
    path = C.write_toml(res.calibration, tmp_path / "fit.toml", base_name="xpi_calibrated")
    ps = cr.load_params(path)
    v = res.calibration.parameter_set.values
    assert ps.values["leakage.clearance_um"] == pytest.approx(v["leakage.clearance_um"], rel=1e-5)
    # resuming a finished run re-evaluates only the chosen parameters (no new surrogate fit)
    again = CC.calibrate_cycle(data, base, iterations=1, steps=12, lr=0.02, fine_model="mean-value",
                               fine_options=CAMBOX, cal=cal, progress=False, fast_compile=True,
                               checkpoint=tmp_path / "sm", resume=True)
    assert again.best == 1 and again.fine["loss"] == pytest.approx(f1, rel=1e-9)
    # a finished run resumed with one more iteration fits again from its last fine evaluation
    more = CC.calibrate_cycle(data, base, iterations=2, steps=12, lr=0.02, fine_model="mean-value",
                              fine_options=CAMBOX, cal=cal, progress=False, fast_compile=True,
                              checkpoint=tmp_path / "sm", resume=True)
    assert len(more.iterations) == 3 and more.iterations[1]["fine_loss"] == pytest.approx(f1, rel=1e-9)


def test_cli_refuses_what_the_cycle_calibration_cannot_do(capsys):
    from cyclerail.cli import main

    assert main(["calibrate", "--data", str(TRAIN), "--model", "cycle", "--leakage", "linear", "--out", "x.toml"]) == 2
    assert "physical HPP leakage" in capsys.readouterr().err
    assert main(["calibrate", "--data", str(TRAIN), "--model", "cycle", "--cv-folds", "5", "--out", "x.toml"]) == 2
    assert "cross-validation" in capsys.readouterr().err
    assert main(["calibrate", "--data", str(TRAIN), "--model", "cycle", "--revolutions", "2", "--out", "x.toml"]) == 2
    assert "at least 3" in capsys.readouterr().err


@pytest.mark.slow
def test_cycle_model_space_mapping_on_four_points():
    base = cr.load_params("xpi_calibrated")
    data = C.load_data(TRAIN).subset(IDX)
    res = CC.calibrate_cycle(data, base, iterations=1, steps=40, revolutions=4, progress=False)
    f0, f1 = (r["fine_loss"] for r in res.iterations)
    assert np.isfinite(f0) and f1 < f0, (f0, f1)
    assert all(r["fine_failed"] == 0 for r in res.iterations)
