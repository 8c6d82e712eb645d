"""The benchmark suite (benchmarks/): `python -m benchmarks --quick` runs and its report is sound.

What is asserted is structure and consistency, never speed (the machines are shared): the JSON and
markdown files exist and carry the machine description and the thesis' Table 3.1 rows; every
timed figure is finite and positive; derived figures (wall per simulated second, ratios, goal
verdicts) are the quotients/comparisons of the recorded figures; and the scipy solve_ivp
integration of the same cycle-model equations delivers the same cycle-mean flow as cyclerail's
diffrax solve within 0.1 % — a physics check that fails if either integration is wrong.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks import common, suite  # noqa: E402
from benchmarks.cycle_speed import QUICK_ROWS, SYNTHETIC  # noqa: E402

TIMED = ("wall_s", "simulated_s", "wall_per_sim_s", "compile_s", "first_s")


def _run(tmp_path, *args, timeout=900):
    out = tmp_path / "bench"
    p = subprocess.run([sys.executable, "-m", "benchmarks", "--out", str(out), *args], cwd=REPO,
                       capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads((out / "bench.json").read_text())
    md = (out / "bench.md").read_text()
    return res, md, p


def _check_rows(res):
    for r in res["rows"]:
        assert r["status"] == "ok", (r["id"], r["status"])
        for k in TIMED:
            if k in r:
                assert r[k] is not None and math.isfinite(r[k]) and r[k] > 0, (r["id"], k, r[k])
        if "simulated_s" in r and "wall_per_sim_s" in r:
            assert r["wall_per_sim_s"] == pytest.approx(r["wall_s"] / r["simulated_s"], rel=1e-12)
        if "times_s" in r:
            assert len(r["times_s"]) == r["repeats"] >= 1
            assert r["wall_s"] == pytest.approx(sorted(r["times_s"])[(len(r["times_s"]) - 1) // 2], rel=0.5)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("quick"), "--quick")


def test_quick_report_structure(quick):
    res, md, proc = quick
    m = res["machine"]
    for k in ("cpu", "cores", "devices", "jax", "jaxlib", "diffrax", "scipy", "python", "date"):
        assert m[k], k
    assert res["quick"] is True
    ids = {r["id"] for r in res["rows"]}
    assert {"cycle_single", "mv_single", "scipy_lsoda", "scipy_bdf"} <= ids
    _check_rows(res)
    c = next(r for r in res["rows"] if r["id"] == "cycle_single")
    # 2 revolutions at 1500 rpm = 0.08 s, the thesis' tested cycle length
    assert c["simulated_s"] == pytest.approx(2 * 60 / 1500, rel=1e-12)
    assert c["steps"] == c["accepted_steps"] + c["rejected_steps"] > 1000
    assert c["vs_thesis"] == pytest.approx(193.0 / 0.08 / c["wall_per_sim_s"], rel=1e-12)
    # the markdown table: header, every row, the thesis reference rows, printed as well
    assert "| # | case | status |" in md and "Machine:" in md
    assert "| ref | thesis Table 3.1, cycle model" in md and "| 2412 |" in md
    assert "| ref | thesis Table 3.1, mean-value model" in md and "| 1.776 |" in md
    for r in res["rows"]:
        assert r["case"] in md
    assert "| # | case | status |" in proc.stdout


def test_quick_scipy_same_answer(quick):
    """LSODA and BDF on cycle.vector_field deliver the cycle-mean OCV flow of cyclerail within 0.1 %."""
    res, _, _ = quick
    for method in ("lsoda", "bdf"):
        r = next(x for x in res["rows"] if x["id"] == f"scipy_{method}")
        assert r["answer_ok"] is True
        assert r["answer_rel_dev"] <= 1e-3
        assert r["answer_rel_dev"] == pytest.approx(
            abs(r["delivered_mean_g_s"] - r["ours_delivered_mean_g_s"]) / r["ours_delivered_mean_g_s"], rel=1e-9)
        # delivery over the first 45° is well under way (it starts at ~20°): the check is not 0 == 0
        assert r["ours_delivered_mean_g_s"] > 10.0
        assert r["nfev"] > r["steps"] > 100 and r["njev"] >= 1
        assert r["slowdown_vs_ours"] == pytest.approx(r["wall_per_sim_s"] / r["ours_wall_per_sim_s"], rel=1e-12)


def test_quick_ratios_and_goals_are_consistent(quick):
    res, _, _ = quick
    rows = {r["id"]: r for r in res["rows"]}
    for q in res["ratios"]:
        if q["status"] == "ok":
            num = rows.get(q["numerator"], {"wall_per_sim_s": common.THESIS["cycle"]["wall_per_sim_s"]
                                            if q["numerator"] == "thesis_cycle" else
                                            common.THESIS["mean-value"]["wall_per_sim_s"]})
            den = rows[q["denominator"]]
            fld = "compile_s" if "compile" in q["ratio"] else ("wall_s" if "(wall)" in q["ratio"] else "wall_per_sim_s")
            assert q["value"] == pytest.approx(num[fld] / den[fld], rel=1e-12), q
    g = {x["goal"]: x for x in res["goals"]}
    v = rows["cycle_single"]["wall_per_sim_s"]
    assert g["cycle_single"]["value"] == v and g["cycle_single"]["met"] == (v <= 0.5)
    assert g["compile_warm"]["met"] is None  # not run in quick mode: reported, never invented
    assert g["cycle_vs_lsoda"]["met"] is None  # quick: scipy integrates another interval


def test_thesis_reference_figures():
    """Table 3.1: mean value 0.888 s for 0.5 s (printed "<2" s/s), cycle 193 s for 0.08 s (">2000")."""
    t = common.THESIS
    assert t["cycle"]["wall_per_sim_s"] == pytest.approx(2412.5) and t["cycle"]["wall_per_sim_s"] > 2000
    assert t["mean-value"]["wall_per_sim_s"] == pytest.approx(1.776) and t["mean-value"]["wall_per_sim_s"] < 2


def test_batch_table_inside_training_envelope():
    """41 points: the 31 training rows + 10 fixed synthetic rows inside their envelope."""
    rows = list(csv.DictReader(open(common.TRAIN_CSV)))
    assert len(rows) == 31 and len(SYNTHETIC) == 10 and len(set(SYNTHETIC)) == 10
    cols = ("engine_speed_rpm", "imv_current_A", "injection_time_ms", "rail_pressure_bar")
    for j, col in enumerate(cols):
        v = [float(r[col]) for r in rows]
        for s in SYNTHETIC:
            assert min(v) <= s[j] <= max(v), (col, s)
    assert all(31 <= i < 41 for i in QUICK_ROWS)


def test_goal_verdicts_and_json_cleaning():
    rows = [{"id": "cycle_single", "status": "ok", "wall_per_sim_s": 0.7},
            {"id": "mv_single", "status": "ok", "wall_per_sim_s": 5e-4},
            {"id": "compile_warm", "status": "failed: boom", "compile_s": 1.0}]
    g = {x["goal"]: x for x in suite.goals(rows)}
    assert g["cycle_single"]["met"] is False and g["mean_value"]["met"] is True
    assert g["compile_warm"]["met"] is None  # a failed case is not a measurement
    r = {x["ratio"]: x for x in suite.ratios(rows)}
    assert r["cycle model / mean-value model, 1 point (s/s)"]["value"] == pytest.approx(1400.0)
    assert suite._clean({"a": [float("nan"), 1.0]}) == {"a": [None, 1.0]}


def test_drive_cycle_rows_record_the_rail_range_and_reject_a_limp_home_run():
    """The drive-cycle rows run the shipped mean-value calibrations (the uncalibrated reference set xpi_default trips
    the MDV at 0.19 s); a run whose MDV tripped is marked invalid and gives no goal verdict."""
    from benchmarks import meanvalue_speed as mvs

    import cyclerail as cr
    from cyclerail import meanvalue as mv

    assert set(mvs.DRIVE_CYCLE_PARAMS) == {"physical", "linear"}
    for leak, name in mvs.DRIVE_CYCLE_PARAMS.items():  # each set calibrated with the law of its row
        assert mv.preferred_leakage(cr.load_params(name)) == leak, name
    from types import SimpleNamespace

    def result(p_rail_bar, trip_s):  # the fields of a MeanValueResult that _rail_record reads
        p = np.asarray(p_rail_bar)
        return SimpleNamespace(traces={"p_rail": p}, summary={
            "min_p_rail_bar": p.min(), "max_p_rail_bar": p.max(), "mdv_tripped": float(trip_s is not None),
            "mdv_trip_time_s": float("nan") if trip_s is None else trip_s})

    ok = mvs._rail_record(result([1200.0, 1500.0, 1400.0], None))
    assert (ok["rail_min_bar"], ok["rail_median_bar"], ok["rail_max_bar"]) == (1200.0, 1400.0, 1500.0)
    assert "status" not in ok
    bad = mvs._rail_record(result([1000.0, 3100.0], 0.19))
    assert bad["status"].startswith("invalid: the MDV tripped by t = 0.19 s")
    row = mvs._mv_row("mv_drive_cycle_serial", "x", {"wall_s": 0.6}, 1200.0, 10, 1, **bad)
    g = {x["goal"]: x for x in suite.goals([row])}
    assert row["status"] == bad["status"] and g["mean_value_drive"]["met"] is None
    assert g["mean_value_drive"]["status"] == "not measured: " + bad["status"]


def test_cli_registers_bench():
    from cyclerail.cli import build_parser

    a = build_parser().parse_args(["bench", "--quick", "--cases", "cycle", "scipy", "--out", "x"])
    assert a.quick and a.cases == ["cycle", "scipy"] and a.out == "x"
    assert a.func.__module__ == "benchmarks.suite"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["bench", "--cases", "no-such-case"])


@pytest.mark.slow
def test_quick_other_cases(tmp_path):
    """The cases not in the default quick set, small: cycle batch (2 points, sharded), mean-value
    batch, stationary solves of 4 points, a calibration step on 4 training points."""
    res, md, _ = _run(tmp_path, "--quick", "--cases", "cycle-batch", "mean-value-batch", "stationary",
                      "calibration", timeout=3000)
    for r in res["rows"]:
        assert r["status"] == "ok" or r["status"].startswith("not available: "), (r["id"], r["status"])
        for k in TIMED:
            if k in r and r["status"] == "ok":
                assert math.isfinite(r[k]) and r[k] > 0, (r["id"], k)
    ids = {r["id"] for r in res["rows"] if r["status"] == "ok"}
    assert any(i.startswith("cycle_batch_map_") for i in ids) and "mv_batch" in ids
