"""Cycle model vs mean-value model at thesis App. D points (cyclerail.compare)."""

import json

import numpy as np
import pytest

import cyclerail as cr
from cyclerail.compare import DEFAULT_POINTS, QUANTITIES, compare_models, write_comparison


@pytest.fixture(scope="module")
def rows():
    """Cases 11 and 12 (IMV 80 % and 100 %, 1500 rpm, 1500 bar): the pump, not the IMV, limits
    the inlet — where both models describe the same physics; and case 3 (IMV 20 %, 1500 rpm), where
    the IMV limits it and the models differ for a known reason (the full table is
    ``cyclerail compare``; the starved cases are discussed in the README)."""
    ops, all_rows = cr.read_points_csv(DEFAULT_POINTS)
    idx = [i for i, r in enumerate(all_rows) if r["case"] in ("3", "11", "12")]
    sub = cr.stack([cr.operating_point(speed_rpm=float(all_rows[i]["engine_speed_rpm"]),
                                       imv_area_percent=float(all_rows[i]["imv_area_percent"]),
                                       rail_pressure_bar=float(all_rows[i]["rail_pressure_bar"])) for i in idx])
    return compare_models(cr.load_params("xpi_default"), (sub, [all_rows[i] for i in idx]), revolutions=4,
                          warmup_revolutions=2, save_step_deg=5.0)


def test_shipped_points_are_the_shared_appendix_d_table():
    shared = DEFAULT_POINTS.resolve().parents[2].parent / "shared" / "data" / DEFAULT_POINTS.name
    if not shared.exists():
        pytest.skip("../shared not present")
    assert DEFAULT_POINTS.read_text() == shared.read_text()


def test_models_agree_within_one_percent_when_the_pump_limits(rows):
    for r in (r for r in rows if r["case"] in ("11", "12")):
        for q in ("hpp_inlet", "hpp_delivered", "p_before_imv"):
            assert abs(r[f"{q}_rel_diff"]) <= 0.01, (r["case"], q, r[f"{q}_cycle"], r[f"{q}_mean_value"])
        # the leakage is the smaller number of the two (~1 g/s): 3 %
        assert abs(r["hpp_leakage_rel_diff"]) <= 0.03, (r["case"], r["hpp_leakage_cycle"], r["hpp_leakage_mean_value"])
        # mass bookkeeping of each model: inlet = delivered + leakage over whole cycles
        assert r["hpp_inlet_cycle"] == pytest.approx(r["hpp_delivered_cycle"] + r["hpp_leakage_cycle"], rel=2e-3)
        assert r["hpp_inlet_mean_value"] == pytest.approx(r["hpp_delivered_mean_value"] + r["hpp_leakage_mean_value"],
                                                          rel=1e-6)


def test_starved_inlet_differs_by_the_gallery_pressure(rows):
    """App. D case 3 (IMV 20 %, 1500 rpm): the README's finding, pinned. The mean-value model's ideal
    choked ICV pulls the gallery below the tank pressure (~0.08 bar), the cycle model's floating
    plungers and spring-loaded ICVs keep it above 1 bar; the IMV flow goes with √(p_before − p_gallery),
    so the mean-value inlet is 5–15 % higher (10.1 % on 2026-12-21; 10.7 % while the venturi still
    ran backwards into the mean-value gallery). The pressure before the IMV agrees (the LP side is
    the same kernels)."""
    (r,) = [r for r in rows if r["case"] == "3"]
    assert r["p_hpp_gallery_mean_value"] < 0.2 < 1.0 < r["p_hpp_gallery_cycle"] < 2.0
    assert 0.05 < r["hpp_inlet_rel_diff"] < 0.15, r["hpp_inlet_rel_diff"]
    assert abs(r["p_before_imv_rel_diff"]) < 0.005
    # the IMV law at the two mean pressures explains most of the gap (README: ~70 %)
    ratio = np.sqrt((r["p_before_imv_cycle"] - r["p_hpp_gallery_cycle"])
                    / (r["p_before_imv_mean_value"] - r["p_hpp_gallery_mean_value"]))
    explained = (1 - ratio) * r["hpp_inlet_mean_value"] / (r["hpp_inlet_mean_value"] - r["hpp_inlet_cycle"])
    assert 0.5 < explained < 1.0, explained


def test_comparison_files(rows, tmp_path):
    paths = write_comparison(rows, tmp_path)
    names = {p.name for p in paths}
    assert names == {"comparison.csv", "comparison.json", "comparison.md", "comparison.png"}
    data = json.loads((tmp_path / "comparison.json").read_text())
    assert data["record"] == {} and [d["case"] for d in data["rows"]] == [3, 11, 12]  # (numbers, not strings)
    for q, (_, _, unit, _) in QUANTITIES.items():  # every result column carries its unit, as in the CSV
        u = unit.replace("/", "_")
        d0, r0 = data["rows"][0], rows[0]
        assert d0[f"{q}_cycle_{u}"] == pytest.approx(r0[f"{q}_cycle"]) and np.isfinite(d0[f"{q}_mean_value_{u}"])
        assert d0[f"{q}_diff_percent"] == pytest.approx(100 * r0[f"{q}_rel_diff"])
    with open(tmp_path / "comparison.csv") as fh:
        header = fh.readline().strip().split(",")
    assert header == list(data["rows"][0]) and "hpp_inlet_cycle_g_s" in header and "p_before_imv_mean_value_bar" in header
    md = (tmp_path / "comparison.md").read_text()
    assert md.count("\n") == 5 and "hpp_inlet cycle" in md
    assert (tmp_path / "comparison.png").stat().st_size > 10_000


def test_cli_refuses_an_out_that_is_a_file_before_running(tmp_path, capsys):
    from cyclerail.cli import main

    f = tmp_path / "taken"
    f.write_text("x")
    assert main(["compare", "--out", str(f)]) == 2  # (at once: no cycle-model run first)
    assert f"--out {f}: exists and is not a directory" in capsys.readouterr().err
    assert main(["compare", "--out", str(f / "sub")]) == 2  # a directory under a file
    assert f"cannot create the directory, {f} is a file" in capsys.readouterr().err


def test_points_need_the_held_rail_pressure_and_the_table_names_the_imv_command(tmp_path):
    """The comparison holds each point's rail pressure, so a points file without
    ``rail_pressure_bar`` is an error before any solve (before: 1000 bar, silently, recorded
    nowhere); the markdown table heads the IMV column by the command the file gives (a current
    was shown under "IMV %")."""
    from cyclerail.compare import markdown_table

    f = tmp_path / "p.csv"
    f.write_text("case,imv_area_percent,engine_speed_rpm\n12,100,1500\n")
    with pytest.raises(cr.ParameterError, match=r"needs a column rail_pressure_bar"):
        compare_models(cr.load_params("xpi_default"), f)
    row = {"case": "1", "engine_speed_rpm": "1500"}
    row.update({f"{q}_{m}": 1.0 for q in QUANTITIES for m in ("cycle", "mean_value", "rel_diff")})
    by_current = markdown_table([dict(row, imv_current_A="0.5")]).splitlines()
    by_area = markdown_table([dict(row, imv_area_percent="50")]).splitlines()
    assert by_current[0].startswith("| case | IMV A | rpm |") and "| 1 | 0.5 | 1500 |" in by_current[2]
    assert by_area[0].startswith("| case | IMV % | rpm |") and "| 1 | 50 | 1500 |" in by_area[2]
