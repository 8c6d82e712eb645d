"""Operating points (edge validation, CSV tables) and the command line."""

import json
import math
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
    with pytest.raises(cr.ParameterError, match=r"p\.csv:3: engine_speed_rpm: 99999 is outside"):  # the file's column
        operating.read_points_csv(f)
    f.write_text("speed_rpm,imv_current_A\n1500,1.2\n99999,1.0\n")
    with pytest.raises(cr.ParameterError, match=r"p\.csv:3: speed_rpm: 99999 is outside"):
        operating.read_points_csv(f)
    f.write_text("rpm,imv_current_A\n1500,1.2\n")
    with pytest.raises(cr.ParameterError, match="engine_speed_rpm"):
        operating.read_points_csv(f)
    f.write_text("engine_speed_rpm,speed_rpm,imv_current_A\n1500,1200,1.2\n")
    with pytest.raises(cr.ParameterError, match="has both engine_speed_rpm and speed_rpm"):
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
    # `params list`: every built-in set, the two model defaults and the reference set named
    assert cli.main(["params", "list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    from cyclerail.parameters import builtin_names

    assert [ln.split()[0] for ln in lines[:len(builtin_names())]] == builtin_names()
    row = {ln.split()[0]: ln for ln in lines}
    assert "default of the cycle model" in row["xpi_calibrated_cycle"]
    assert "default of the mean-value model" in row["xpi_calibrated_linear"]
    assert "uncalibrated reference set" in row["xpi_default"]
    assert cli.main(["params"]) == 2  # no action: its usage on stderr, exit status 2 (was 0)
    assert "list" in capsys.readouterr().err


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
    # the error names the option the user typed, with its range
    assert r.returncode == 2 and "error: --speed-rpm: 99999 is outside the allowed range [100, 4000] rpm" in r.stderr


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
    assert len(summary["summary"]) == 2 and summary["model"] == "cycle"  # (as the mean-value model's file)
    header = (out / "traces.csv").open().readline()
    assert header.startswith("point,crank_angle_deg")


def test_cli_mean_value_points_table_warns_of_a_tripped_mdv(tmp_path, capsys):
    """`cyclerail simulate --model mean-value --points`: one summary row per point with its status;
    a row whose MDV tripped says so in its status and in a warning that fits an area command; a
    table column that --rail-pressure-bar overrode shows the value the point ran with; input columns
    named like output columns are kept as input_<name>."""
    import csv

    pts = tmp_path / "pts.csv"
    pts.write_text("case,engine_speed_rpm,imv_area_percent,rail_pressure_bar,status,mdv_tripped\n"
                   "a,500,20,900,old,x\nb,1000,40,900,old,y\n")
    out = tmp_path / "mv"
    # (row 2 trips at t ≈ 0.06 s, row 1 at ≈ 0.19 s: the run ends between them)
    assert cli.main(["simulate", "--model", "mean-value", "--points", str(pts), "--free-rail", "--duration-s", "0.12",
                     "--rail-pressure-bar", "1000", "--no-plots", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "WARNING: row 2: the MDV tripped at t = " in printed and "WARNING: row 1" not in printed
    assert "(the IMV area commanded is too large" in printed  # commanded by area: not the IMV curve
    rows = list(csv.DictReader(open(out / "summary.csv")))
    assert [r["case"] for r in rows] == ["a", "b"] and [r["rail_pressure_bar"] for r in rows] == ["1000", "1000"]
    assert rows[0]["status"] == "converged" and rows[1]["status"].startswith("converged; MDV tripped at t = ")
    assert float(rows[0]["mdv_tripped"]) == 0 and float(rows[1]["mdv_tripped"]) == 1
    assert [(r["input_status"], r["input_mdv_tripped"]) for r in rows] == [("old", "x"), ("old", "y")]
    assert "kept as input_status, input_mdv_tripped" in printed
    # summary.json: one summary per row and, as the cycle model's table, the solver's step counts
    js = json.loads((out / "summary.json").read_text())
    assert js["model"] == "mean-value" and len(js["summary"]) == 2 and js["averaging_start_s"] == pytest.approx([0.06, 0.06])
    assert len(js["stats"]["accepted_steps"]) == 2 and min(js["stats"]["accepted_steps"]) > 0


@pytest.mark.parametrize("argv,pattern", [
    (["--duration-s", "5"], r"--duration-s: mean-value model only"),
    (["--leakage", "linear"], r"--leakage: mean-value model only \(--model mean-value\)\s*$"),
    (["--model", "mean-value", "--inputs", "PTS", "--rail-pressure-bar", "-5"], r"--rail-pressure-bar: in \[1, 3000\]"),
    (["--model", "mean-value", "--pump-lag-ms", "-3"], r"--pump-lag-ms: in \[0.01, 10000\] ms, got -3.0"),
    (["--pump-lag-ms", "5"], r"--pump-lag-ms: mean-value model only"),
    (["--start", "settled"], r"--start: mean-value model only"),
    (["--save-dt-s", "0.1"], r"--save-dt-s: the cycle model saves on a crank-angle grid"),
    (["--points", "PTS", "--injection-time-ms", "2"], r"--injection-time-ms with --points: the table's columns"),
    (["--model", "mean-value", "--points", "PTS", "--speed-rpm", "900", "--fuel-temperature-C", "80"],
     r"--speed-rpm, --fuel-temperature-C with --points"),
    (["--model", "mean-value", "--points", "PTS", "--inputs", "PTS"], r"--points and --inputs: give one"),
    (["--model", "mean-value", "--inputs", "PTS", "--speed-rpm", "900"], r"--speed-rpm with --inputs"),
    (["--model", "mean-value", "--rtol", "0"], r"rtol: solver tolerance in \[1e-13, 0.1\], got 0.0"),
    (["--rtol", "2"], r"rtol: solver tolerance in \[1e-13, 0.1\], got 2.0"),
    (["--model", "mean-value", "--save-dt-s", "0"], r"--save-dt-s: a positive spacing"),
    (["--model", "mean-value", "--duration-s", "-1"], r"--duration-s: in \[0.001, 100000\] s"),
    (["--model", "mean-value", "--revolutions", "6"], r"--revolutions: cycle-model points and tables only"),
    (["--inputs", "PTS", "--save-step-deg", "1", "--warmup-revolutions", "0"],
     r"--warmup-revolutions, --save-step-deg: cycle-model points and tables only \(a time-varying run"),
    (["--points", "PTS", "--pump-lag-ms", "0"], r"--pump-lag-ms: mean-value model only"),  # 0 counts as given
    (["--model", "mean-value", "--inputs", "TEMP", "--fuel-temperature-C", "80"],
     r"has a fuel_temperature_C column, and a fuel temperature of 80 °C was given as well"),
    (["--inputs", "TEMP", "--fuel-temperature-C", "80"], r"has a fuel_temperature_C column"),
    # out of range, with an inputs file that has no such column: named as the option, not as a column
    (["--model", "mean-value", "--inputs", "PTS_T", "--fuel-temperature-C", "500"],
     r"error: --fuel-temperature-C: 500 is outside the allowed range \[-20, 120\] C"),
])
def test_cli_simulate_rejects_options_the_run_would_ignore_or_cannot_use(argv, pattern, tmp_path, capsys):
    """Options that the chosen run would silently ignore, or cannot run with, are errors (exit 2)
    that name the option, before anything compiles."""
    import re

    pts = tmp_path / "pts.csv"
    pts.write_text("engine_speed_rpm,imv_current_A,injection_time_ms\n1000,1.3,2\n")
    temp = tmp_path / "temp.csv"
    temp.write_text("time_s,engine_speed_rpm,imv_current_A,injection_time_ms,fuel_temperature_C\n"
                    "0,1000,1.3,2,40\n1,1000,1.3,2,50\n")
    inp = tmp_path / "inp.csv"
    inp.write_text("time_s,engine_speed_rpm,imv_current_A,injection_time_ms\n0,1000,1.3,2\n1,1000,1.3,2\n")
    argv = [{"PTS": str(pts), "TEMP": str(temp), "PTS_T": str(inp)}.get(v, v) for v in argv]
    assert cli.main(["simulate", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert re.search(pattern, err), err
    assert not (tmp_path / "o").exists()  # nothing ran


def test_stationary_table_needs_the_injection_time_of_every_row(tmp_path, capsys):
    """The rail balance depends on the injection time: a stationary table without the column, with a
    misspelt one or with an empty cell is an error naming it, not a run at 0 ms."""
    head = "engine_speed_rpm,imv_current_A,{col},fuel_temperature_C\n"
    for col, rows, pattern in (("injection_time_s", "1000,1.3,2,40\n", "needs a column injection_time_ms"),
                               ("injection_time_ms", "1000,1.3,2,40\n1200,1.3,,40\n",
                                r"pts.csv:3: injection_time_ms is empty")):
        pts = tmp_path / "pts.csv"
        pts.write_text(head.format(col=col) + rows)
        assert cli.main(["stationary", "--points", str(pts), "--out", str(tmp_path / "o.csv")]) == 2
        assert pattern in capsys.readouterr().err.replace(str(tmp_path) + os.sep, "")
    with pytest.raises(cr.ParameterError, match="needs a column injection_time_ms"):
        operating.read_points_csv(_write(tmp_path / "y.csv", head.format(col="other") + "1000,1.3,2,40\n"),
                                  required=("injection_time_ms",))
    # a simulate table (pump-only points, thesis App. D) may leave it out: 0 ms
    ops, _ = operating.read_points_csv(tmp_path / "y.csv")
    assert float(ops.injection_time[0]) == 0.0


@pytest.mark.parametrize("extra,pattern", [
    (["--revolutions", "6"], r"--revolutions: cycle model only \(--model cycle\)"),
    (["--max-runs", "5", "--solver", "fast_tsit5"], r"--max-runs, --solver: cycle model only"),
    (["--precision-percent", "1"], r"--precision-percent: cycle model only"),
    (["--out", "DIR"], r"--out .* is a directory; give the path of the file to write"),
    (["--out", "PTS_SUB"], r"--out .*pts.csv/o.csv: cannot write there, .*pts.csv is a file"),  # (was a traceback)
    (["--points", "CLASH"], r"has the column\(s\) status, which the output adds"),
    (["--points", "FAST"], r"fast.csv:3: engine_speed_rpm: 9000 is outside the allowed range \[100, 4000\] rpm"),
    (["--set", "rail.volume_cm3=0.5"], r"rail.volume_cm3"),  # overrides, validated before the solve
])
def test_stationary_rejects_what_it_would_ignore_or_overwrite(extra, pattern, tmp_path, capsys):
    """`cyclerail stationary`: the cycle model's options with the mean-value model, an --out that
    is a directory, an input column the output would overwrite, and a bad value named by its
    column, are errors (exit 2) before anything is solved or written."""
    import re

    files = {"PTS": "engine_speed_rpm,imv_current_A,injection_time_ms\n1000,1.3,2\n",
             "CLASH": "engine_speed_rpm,imv_current_A,injection_time_ms,status\n1000,1.3,2,x\n",
             "FAST": "engine_speed_rpm,imv_current_A,injection_time_ms\n1000,1.3,2\n9000,1.3,2\n"}
    paths = {k: _write(tmp_path / f"{k.lower()}.csv", v) for k, v in files.items()}
    (tmp_path / "dir").mkdir()
    argv = ["stationary", "--points", str(paths["PTS"]), "--out", str(tmp_path / "o.csv")]
    argv += [str(paths[v]) if v in paths else str(tmp_path / "dir") if v == "DIR"
             else str(paths["PTS"] / "o.csv") if v == "PTS_SUB" else v for v in extra]
    assert cli.main(argv) == 2  # (the last --points / --out given wins)
    assert re.search(pattern, capsys.readouterr().err)
    assert not (tmp_path / "o.csv").exists()


def _write(path, text):
    path.write_text(text)
    return path


def test_fluid_cli_names_an_unknown_data_set(capsys):
    assert cli.main(["fluid", "--fluid", "nosuch"]) == 2
    assert "no fluid data set 'nosuch' (built-in: iso4113" in capsys.readouterr().err


def test_summary_json_is_strict_json():
    """A run whose MDV did not trip has mdv_trip_time_s = NaN: written as null, not as bare NaN."""
    from cyclerail.simulation import strict_json

    s = strict_json({"a": float("nan"), "b": [np.float64(1.5), np.inf], "c": np.int64(3), "d": np.array([1.0, np.nan])})
    assert json.loads(s) == {"a": None, "b": [1.5, None], "c": 3, "d": [1.0, None]}


def test_a_failed_mean_value_solve_names_the_point_and_the_result():
    """The error of a failed solve (here a stand-in result code) carries the point and diffrax's result."""
    import diffrax

    from cyclerail import meanvalue as mv

    from cyclerail.simulation import raise_failures

    code = int(diffrax.RESULTS.max_steps_reached._value)
    failures = mv._failures(np.array([0, code, 0]), {"p_rail": np.array([[1.0, 2.0], [1.0, 2.0], [1.0, np.nan]])})
    assert failures[0] is None and failures[1].startswith("diffrax result max_steps_reached")
    assert failures[1].endswith("(cyclerail: MeanValueOptions.max_steps)")  # the option behind the limit
    assert failures[2] == "non-finite values in the solution"  # a solve diffrax accepted, with NaN in it
    with pytest.raises(mv.SimulationError, match=r"point 1 \(1000 rpm.*\): diffrax result max_steps_reached"):
        raise_failures("mean-value", ["700 rpm", "1000 rpm, 1.3 A", "900 rpm"], failures, mv.SimulationError)


def test_stationary_rows_without_a_root_carry_no_numbers():
    from cyclerail.stationary_cli import has_estimate

    assert has_estimate("mean-value", "converged") and has_estimate("cycle", "converged")
    assert has_estimate("mean-value", "mdv tripped: stationary rail pressure 4064 bar is above ...")
    assert has_estimate("cycle", "not converged: rail balance 0.3 g/s at 858 bar after 6 runs")
    for s in ("no stationary point below 5000 bar: ...", "failed: non-finite state (no stationary point found)"):
        assert not has_estimate("mean-value", s) and not has_estimate("cycle", s)
    assert not has_estimate("mean-value", "not converged: Newton stopped with a max mass-flow residual of 0.2 g/s")


def test_cli_reports_a_solver_failure_as_an_error(monkeypatch, capsys):
    """A solver failure is an error naming the point (exit 3), not a traceback; so is a --set
    without '=' (exit 2) and a range error in a parameter file names the file."""
    from cyclerail import simulate_cli
    from cyclerail.simulation import SimulationError

    def fail(a):
        raise SimulationError("cycle-model solve failed at point 0 (1500 rpm, ...): max_steps_reached")

    monkeypatch.setattr(simulate_cli, "_simulate", fail)
    assert cli.main(["simulate", "--out", "unused"]) == 3
    assert "error: cycle-model solve failed at point 0 (1500 rpm" in capsys.readouterr().err
    assert cli.main(["params", "show", "--set", "rail.volume_cm3"]) == 2
    assert "--set expects section.key=value" in capsys.readouterr().err


def test_parameter_range_errors_name_the_file(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('base = "xpi_default"\n[rail]\nvolume_cm3 = -3\n')
    with pytest.raises(cr.ParameterError, match=r"mine.toml.*rail.volume_cm3"):
        cr.load_params(f)


def test_wrong_argument_types_are_named_before_any_compile():
    """The drivers check what they are given (a user pass found raw JAX/numpy errors here)."""
    from cyclerail import meanvalue as mv

    ps = cr.load_params("xpi_default")
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    ops = cr.stack([op, op, op])
    bad = [(lambda: cr.simulate("xpi_default", op), r"params: a ParameterSet .*got str 'xpi_default'"),
           (lambda: cr.simulate(op, ps), r"params: a ParameterSet .*got OperatingPoint"),
           (lambda: cr.simulate(ps, {"speed_rpm": 1500}), r"op: an OperatingPoint .*got dict"),
           (lambda: cr.simulate(ps, ops), r"op: a single operating point, got a batch of shape \(3,\)"),
           (lambda: cr.simulate_batch(ps, op), r"ops: a batch of operating points .*got a single point"),
           (lambda: cr.simulate_batch(ps, [op, op]), r"ops: an OperatingPoint .*cr.stack.*got list"),
           (lambda: mv.simulate_mean_value(ps, op, "2"), r"duration_s: a number of seconds, got '2'"),
           (lambda: mv.simulate_mean_value(ps, op, 2.0, options="linear"), r"MeanValueOptions\(leakage='linear'\)")]
    for call, match in bad:
        with pytest.raises(cr.ParameterError, match=match):
            call()
    assert ops[1].batch_shape == () and ops[:2].batch_shape == (2,) and ops[[0, 2]].batch_shape == (2,)
    with pytest.raises(TypeError, match="cannot be indexed"):
        op[0]


def test_points_csv_from_excel_misspelt_columns_and_extra_fields(tmp_path):
    """Operating-point tables (``simulate --points``, ``stationary``): a UTF-8 byte-order mark and
    spaces after the commas are read as the names they stand for; a row with more fields than the
    header is an error, not an unnamed output column; a column that looks like a misspelt input is
    noted (it passes through unused, so its input would silently take the default); the shipped
    tables give no note."""
    import warnings

    from cyclerail.compare import DEFAULT_POINTS
    from cyclerail.operating import TRAINING_POINTS_CSV, read_points_csv

    f = tmp_path / "excel.csv"
    f.write_bytes("\ufeffengine_speed_rpm, imv_current_A, injection_time_ms, note\n1200, 1.3, 2, a\n".encode("utf-8"))
    ops, rows = read_points_csv(f)
    assert float(ops.speed[0]) == pytest.approx(1200 * 2 * math.pi / 60) and list(rows[0]) == [
        "engine_speed_rpm", "imv_current_A", "injection_time_ms", "note"]
    assert float(ops.injection_time[0]) == pytest.approx(2e-3)
    f.write_text("engine_speed_rpm,imv_current_A,injection_time_ms\n1200,1.3,2\n1200,1.3,2,5\n")
    with pytest.raises(cr.ParameterError, match=r"excel.csv:3: 4 fields, the header has 3"):
        read_points_csv(f)
    f.write_text("engine_speed_rpm,imv_current_A,injection_time_ms\n1200,1.3,2\n1200,1.3\n")  # a short row
    with pytest.raises(cr.ParameterError, match=r"excel.csv:3: 2 fields, the header has 3"):
        read_points_csv(f)
    f.write_text("engine_speed_rpm,imv_current_A,injection_time_ms,\n1200,1.3,2,\n")  # a trailing comma
    assert list(read_points_csv(f)[1][0]) == ["engine_speed_rpm", "imv_current_A", "injection_time_ms"]
    f.write_text("engine_speed_rpm,,imv_current_A,\n1500,99,1.2,\n")  # a nameless column with a value
    with pytest.raises(cr.ParameterError, match=r"a column without a name holds values"):
        read_points_csv(f)
    f.write_text("engine_speed_rpm, injection_time_ms, imv_current_A,injection_time_ms\n1500,1,1.2,2\n")
    with pytest.raises(cr.ParameterError, match=r"'injection_time_ms' appear more than once"):
        read_points_csv(f)
    # a blank cell (after a space too) of an input column is an error, not its default (or, for the
    # speed, a TypeError); leaving the column out takes the default
    # (the hint to leave the column out only where it has a default: not for the speed, the IMV
    # command, or a column the caller requires)
    for cells, col, hint in (("1500, 1.2, , 2", "fuel_temperature_C", ", or leave the column out"),
                             (", 1.2, 40, 2", "engine_speed_rpm", ": a required column"),
                             ("1500, , 40, 2", "imv_current_A", ": a required column")):
        f.write_text(f"engine_speed_rpm, imv_current_A, fuel_temperature_C, injection_time_ms\n1500, 1.2, 40, 2\n"
                     f"{cells}\n")
        with pytest.raises(cr.ParameterError, match=rf"excel.csv:3: {col} is empty \(fill it in every row{hint}"):
            read_points_csv(f)
    f.write_text("engine_speed_rpm,imv_current_A,rail_pressure_bar\n1500,1.2,\n")  # the caller gives the rail
    assert float(read_points_csv(f, rail_pressure_bar=1200.0)[0].rail_pressure[0]) == pytest.approx(1.2e8)
    f.write_text("engine_speed_rpm,imv_current_A,imv_area_percent\n1500,1.2,\n1500,,50\n")  # one IMV form per row
    assert [float(v) for v in read_points_csv(f)[0].imv_by_area] == [0.0, 1.0]
    for col, meant in (("fuel_temp_C", "fuel_temperature_C"), ("Fuel_Temperature_C", "fuel_temperature_C"),
                       ("injection_time", "injection_time_ms"), ("injection_tme_ms", "injection_time_ms"),
                       ("fuel_temperatur_C", "fuel_temperature_C")):
        f.write_text(f"engine_speed_rpm,imv_current_A,{col}\n1200,1.3,90\n")
        default = "40 C" if meant == "fuel_temperature_C" else "0 ms"
        with pytest.warns(UserWarning, match=rf"column '{col}' is not an input column \(did you mean {meant}\?\)"
                                             rf".* takes its default, {default}$"):
            ops, _ = read_points_csv(f)
        assert float(ops.fuel_temperature[0]) == pytest.approx(313.15)  # the default, as the note says
        assert float(ops.injection_time[0]) == 0.0
    # a misspelt column the caller requires: no note about a default, the error names the column
    f.write_text("engine_speed_rpm,imv_current_A,injecton_time_ms\n1200,1.3,2\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(cr.ParameterError, match=r"needs a column injection_time_ms \(is the column "
                                                    r"'injecton_time_ms' meant to be it\?\)"):
            read_points_csv(f, required=("injection_time_ms",))
    for col in ("rail_pressure", "rail_presure_bar"):
        f.write_text(f"engine_speed_rpm,imv_current_A,{col}\n1200,1.3,1500\n")
        with pytest.warns(UserWarning, match=rf"column '{col}' .*did you mean rail_pressure_bar"):
            read_points_csv(f)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_points_csv(f, rail_pressure_bar=1500.0)  # the caller gives the rail pressure: no note
        f.write_text("engine_speed_rpm,imv_current_A,rail_pressure_set_bar,oil_temperature_C,injection_timing_ms\n"
                     "1200,1.3,1500,80,3\n")
        read_points_csv(f)  # columns of their own, not misspelt inputs: no note
    f.write_text("engine_speed_rpm,imv_current_A,injection_time_ms,predicted_rail_pressure_bar,operator,"
                 "imv_current_mA\n1200,1.3,2,1500,1490,1300\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_points_csv(f)  # contains an input's name / near none: no note
        read_points_csv(TRAINING_POINTS_CSV)
        read_points_csv(DEFAULT_POINTS)


def test_simulate_refuses_an_out_that_is_a_file(tmp_path, capsys):
    from cyclerail.cli import main

    f = tmp_path / "taken"
    f.write_text("x")
    assert main(["simulate", "--model", "mean-value", "--out", str(f)]) == 2
    assert f"--out {f}: exists and is not a directory" in capsys.readouterr().err
