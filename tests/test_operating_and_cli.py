"""Operating points (edge validation, CSV tables) and the command line."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cyclerail as cr
from cyclerail import cli, operating

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def test_operating_point_converts_to_si():
    op = cr.operating_point(speed_rpm=1500, imv_current_A=1.2, injection_time_ms=2.0, fuel_temperature_C=40,
                            rail_pressure_bar=1500)
    assert float(op.speed) == pytest.approx(1500 * 2 * np.pi / 60)
    assert float(op.injection_time) == pytest.approx(2e-3)
    assert float(op.fuel_temperature) == pytest.approx(313.15)
    assert float(op.rail_pressure) == pytest.approx(1.5e8)
    assert float(op.imv_by_area) == 0.0
    assert "1500 rpm" in op.describe() and "1.2 A" in op.describe()


@pytest.mark.parametrize(
    "kw,pattern",
    [
        (dict(speed_rpm=50, imv_current_A=1.0), r"speed_rpm: 50 is outside the allowed range \[100, 4000\] rpm"),
        (dict(speed_rpm=1500, imv_area_percent=120), r"imv_area_percent: 120 is outside .*\[0, 100\]"),
        (dict(speed_rpm=1500), r"imv_current_A or imv_area_percent"),
        (dict(speed_rpm=1500, imv_current_A=1, imv_area_percent=50), r"not both"),
        (dict(speed_rpm=1500, imv_current_A=1, rail_pressure_bar=-3), r"rail_pressure_bar"),
        (dict(speed_rpm="fast", imv_current_A=1), r"speed_rpm: must be a number"),
    ],
)
def test_bad_operating_point_names_field_and_range(kw, pattern):
    with pytest.raises(cr.ParameterError, match=pattern):
        cr.operating_point(**kw)


def test_shipped_training_points_are_the_shared_table():
    shared = SHARED / operating.TRAINING_POINTS_CSV.name
    if not shared.exists():
        pytest.skip("../shared not present")
    assert operating.TRAINING_POINTS_CSV.read_text() == shared.read_text()


def test_read_shipped_tables():
    from cyclerail.compare import DEFAULT_POINTS

    ops, rows = operating.read_points_csv(operating.TRAINING_POINTS_CSV)
    assert ops.batch_shape == (31,)
    assert float(ops.imv_current[0]) == pytest.approx(1.61)
    assert rows[0]["case"] == "1"
    ops2, _ = operating.read_points_csv(DEFAULT_POINTS)
    assert ops2.batch_shape == (12,)
    assert float(ops2.imv_area_fraction[11]) == pytest.approx(1.0)
    assert float(ops2.imv_by_area[0]) == 1.0


def test_csv_errors_name_the_row(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("engine_speed_rpm,imv_current_A\n1500,1.2\n99999,1.0\n")
    with pytest.raises(cr.ParameterError, match=r"p\.csv:3: speed_rpm"):
        operating.read_points_csv(f)
    f.write_text("rpm,imv_current_A\n1500,1.2\n")
    with pytest.raises(cr.ParameterError, match="engine_speed_rpm"):
        operating.read_points_csv(f)


def test_cli_version_and_help(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--version"])
    assert cr.__version__ in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    for sub in ("params", "fluid", "simulate"):
        assert sub in out


def test_cli_params_show_and_check(tmp_path, capsys):
    assert cli.main(["params", "show"]) == 0
    out = capsys.readouterr().out
    assert "rail" in out and "volume_cm3" in out and "<-" in out
    assert cli.main(["params", "show", "xpi_default", "--set", "rail.volume_cm3=40"]) == 0
    assert "= 40 cm3" in capsys.readouterr().out
    good = tmp_path / "g.toml"
    good.write_text('base = "xpi_default"\n[rail]\nvolume_cm3 = { value = 35.0, source = "my rail" }\n')
    assert cli.main(["params", "check", str(good)]) == 0
    assert "OK" in capsys.readouterr().out
    bad = tmp_path / "b.toml"
    bad.write_text('base = "xpi_default"\n[rail]\nvolume_cm3 = 0.5\n')
    assert cli.main(["params", "check", str(bad)]) == 2
    assert "rail.volume_cm3" in capsys.readouterr().err


def test_cli_fluid_writes_png(tmp_path, capsys):
    assert cli.main(["fluid", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "fluid_properties.png").stat().st_size > 10_000
    assert (tmp_path / "fluid_properties.csv").exists()


def test_console_script_runs_simulate(tmp_path):
    """The installed `cyclerail` command: a short simulation writes CSV, JSON and PNGs, and JAX's
    persistent compilation cache stores its cycle-model program (none would be stored if it held a
    host callback, e.g. an equinox runtime check: simulate_cli.cacheable_checks)."""
    out = tmp_path / "run"
    cache = tmp_path / "jax-cache"
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
    env.pop("EQX_ON_ERROR", None)  # (set, it would keep equinox's checks as they are)
    r = subprocess.run(
        [sys.executable, "-m", "cyclerail", "simulate", "--speed-rpm", "1500", "--imv-area-percent", "50",
         "--rail-pressure-bar", "1500", "--revolutions", "2", "--warmup-revolutions", "0",
         "--save-step-deg", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=600, env=env,
    )
    assert r.returncode == 0, r.stderr
    assert any(f.name.startswith("jit__solve_one") for f in cache.iterdir()), sorted(f.name for f in cache.iterdir())
    for f in ("traces.csv", "summary.json", "chamber_pressure.png", "icv.png", "ocv_flow.png", "leakage.png",
              "rail_and_flows.png"):
        assert (out / f).exists(), f
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"]["mean_hpp_delivered_g_s"] > 10
    assert summary["run"]["versions"]["jax"]
    assert summary["run"]["parameters"] == "xpi_calibrated_cycle"  # the shipped default of the cycle model
    r = subprocess.run([sys.executable, "-m", "cyclerail", "simulate", "--speed-rpm", "99999", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "speed_rpm" in r.stderr


def test_cli_simulate_points_table(tmp_path, capsys):
    """`cyclerail simulate --points FILE.csv`: one summary row per point, extra columns pass through."""
    pts = tmp_path / "pts.csv"
    pts.write_text("case,imv_area_percent,engine_speed_rpm,rail_pressure_bar\n7,30,1500,1500\n8,70,1800,1400\n")
    out = tmp_path / "table"
    assert cli.main(["simulate", "--points", str(pts), "--revolutions", "2", "--warmup-revolutions", "0",
                     "--save-step-deg", "5", "--out", str(out)]) == 0
    assert "2/2 points" in capsys.readouterr().out
    import csv

    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["case"] for r in rows] == ["7", "8"] and all(r["status"] == "converged" for r in rows)
    assert float(rows[1]["mean_hpp_delivered_g_s"]) > float(rows[0]["mean_hpp_delivered_g_s"]) > 0
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["summary"]) == 2
    header = (out / "traces.csv").open().readline()
    assert header.startswith("point,crank_angle_deg")
