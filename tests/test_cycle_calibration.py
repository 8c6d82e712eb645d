"""Cycle-model calibration by space mapping on the mean-value model (issue 5,
``fitting/cycle_calibration.py``).

The default tests use the mean-value model with the cam-box ICV law (``icv_chamber="cambox"``,
a different starved-inlet physics) as a cheap stand-in for the cycle model: the parameter
extraction reproduces the fine model's rail balance, and a fine model equal to the coarse one
maps to factors 1. That one space-mapping iteration lowers the fine model's loss is tested in
``tests/test_calibration.py`` (it shares that file's compiled loss). The slow lane runs one
iteration with the cycle model itself on four points.
"""

import dataclasses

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


def test_cli_checks_the_numeric_options_before_reading_anything(capsys, tmp_path):
    """``calibrate --steps -1 5`` and the like: exit 2 naming the option and its range, before the
    data file is read (a missing file would otherwise be the first error)."""
    from cyclerail.cli import main

    missing = str(tmp_path / "none.csv")
    for args, msg in ((["--steps", "-1", "5"], "--steps N_EQ N_OUT: integers >= 0, not both 0, got -1 5"),
                      (["--steps", "0", "0"], "not both 0"), (["--lr", "0"], "--lr: > 0, got 0"),
                      (["--cv-folds", "1"], "--cv-folds: 0 (none) or an integer >= 2, got 1"),
                      (["--checkpoint-every", "0"], "--checkpoint-every: an integer >= 1"),
                      (["--imv-smoothness", "-2"], "--imv-smoothness: >= 0, got -2")):
        assert main(["calibrate", "--data", missing, "--out", str(tmp_path / "x.toml"), *args]) == 2, args
        assert msg in capsys.readouterr().err, args
    # before anything is read or fitted: outputs that could not be written at the end (before: a
    # traceback after the whole fit), and the cycle model's options given to the mean-value model
    # (before: silently ignored)
    (tmp_path / "adir").mkdir()
    afile = tmp_path / "afile"
    afile.write_text("")
    for args, msg in ((["--out", str(tmp_path / "adir")], f"--out {tmp_path / 'adir'}: is a directory"),
                      (["--out", str(afile / "x.toml")], f"cannot write there, {afile} is a file"),
                      (["--report-dir", str(afile)], f"--report-dir {afile}: exists and is not a directory"),
                      (["--revolutions", "6"], "--revolutions: cycle model only (--model cycle)"),
                      (["--verify", "--sm-steps", "10"], "--sm-steps, --verify: cycle model only")):
        assert main(["calibrate", "--data", missing, "--out", str(tmp_path / "x.toml"), *args]) == 2, args
        assert msg in capsys.readouterr().err, args


def test_cli_interrupted_fit_names_its_checkpoint(capsys, tmp_path, monkeypatch):
    """Ctrl-C during the fit: exit status 130 and the checkpoint to --resume from (before: a
    KeyboardInterrupt traceback)."""
    from cyclerail.cli import main

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(C, "calibrate", interrupted)
    assert main(["calibrate", "--data", str(TRAIN), "--cv-folds", "0", "--out", str(tmp_path / "fit.toml")]) == 130
    err = capsys.readouterr().err
    assert f"interrupted: the fit's last checkpoint is {tmp_path / 'fit'}.ckpt.json (written every 25 steps)" in err
    assert "--resume" in err


def test_cli_checks_the_data_before_fitting(capsys, tmp_path):
    """More folds than points (before: accepted, and a traceback at the first empty fold after
    the whole run) and a measured flow that cannot be (negative): exit 2 naming them."""
    from cyclerail.cli import main

    out = ["--out", str(tmp_path / "x.toml")]
    assert main(["calibrate", "--data", str(TRAIN), "--cv-folds", "40", *out]) == 2
    assert "--cv-folds: 0 (none) or an integer in [2, 31] (the points of" in capsys.readouterr().err
    rows = TRAIN.read_text().splitlines()
    head = rows[0].split(",")
    bad = rows[1].split(",")
    bad[head.index("total_flow_g_s")] = "-14.2"
    f = tmp_path / "neg.csv"
    f.write_text("\n".join([rows[0], ",".join(bad)] + rows[2:]) + "\n")
    assert main(["calibrate", "--data", str(f), "--cv-folds", "0", *out]) == 2
    assert "row 1: total_flow_g_s: a measured flow in [0, 1000] g/s, got '-14.2'" in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists()
