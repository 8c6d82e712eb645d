"""Parameter sets: schema, units, provenance, validation errors, overrides, round trip."""

import math
from pathlib import Path

import jax
import numpy as np
import pytest

from cyclerail import parameters as P
from cyclerail.parameters.schema import SCHEMA, Static


@pytest.fixture(scope="module")
def ps():
    return P.load("xpi_default")


def test_builtin_sets_load_and_are_si(ps):
    assert set(P.builtin_names()) >= {"xpi_default", "xpi_6inj"}
    p = ps.params
    assert p.rail.volume == pytest.approx(30e-6)  # 30 cm3 -> m3
    assert p.hpp.stroke == pytest.approx(13e-3)
    assert p.ocv.alpha == pytest.approx(math.radians(45))
    assert p.icv.spring_rate == pytest.approx(ps.values["icv.spring_rate_N_per_mm"] * 1e3)  # N/mm -> N/m
    assert p.injector.static_leakage_coefficient == pytest.approx(0.001 * 1e-6 / 1e5)
    assert p.structure.n_plungers == 2 and p.structure.lobes_per_plunger == 2
    assert p.structure.active_cylinders == (1, 2, 3, 4, 5)
    six = P.load("xpi_6inj")
    assert six.params.structure.active_cylinders == (1, 2, 3, 4, 5, 6)
    assert six.values["rail.volume_cm3"] == ps.values["rail.volume_cm3"]  # inherited from base


def test_the_shipped_defaults_are_the_calibrations_of_each_model(ps):
    """Issue 5: the default set is the calibration's result, one per model (they differ), each
    fitted value with its provenance; ``xpi_default`` stays the uncalibrated reference set."""
    import cyclerail as cr
    from cyclerail.meanvalue import preferred_leakage

    cyc, mvs = P.load(), cr.default_params("mean-value")
    assert cyc.name == P.default_set_name("cycle") == "xpi_calibrated_cycle" == cr.default_params().name
    assert mvs.name == "xpi_calibrated_linear" and preferred_leakage(mvs) == "linear"
    assert preferred_leakage(cyc) == "physical" and P.REFERENCE_SET == ps.name == "xpi_default"
    for cal in (cyc, mvs):
        fitted = [k for k in cal.values if cal.values[k] != ps.values[k]]
        assert "imv.table_effective_area_mm2" in fitted and "injector.nozzle_effective_area_mm2" in fitted
        assert all("calibrat" in cal.sources[k] for k in fitted), [(k, cal.sources[k]) for k in fitted]
        # the rest is the reference set's, source and all (or fitted to where it was: xpi_calibrated_linear's
        # clearance, unused by its linear leakage law, stayed at 2 um)
        assert all(cal.sources[k] == ps.sources[k] or "calibrat" in cal.sources[k]
                   for k in cal.values if "table_current" not in k)
    from cyclerail.stationary_cli import DEFAULT_PARAMS

    assert DEFAULT_PARAMS is P.DEFAULT_SETS  # one table for every command
    with pytest.raises(P.ParameterError, match="model must be one of cycle, mean-value"):
        P.default_params("cycel")


def test_every_default_value_records_its_source(ps):
    for sec, fields in SCHEMA.items():
        for f in fields:
            src = ps.sources[f"{sec}.{f.key}"]
            assert src and src != "xpi_default", f"{sec}.{f.key} has no provenance"


def test_array_leaves_are_float64_and_differentiable(ps):
    leaves = [x for x in jax.tree.leaves(ps.params)]
    assert leaves and all(x.dtype == np.float64 for x in leaves)
    g = jax.grad(lambda p: p.rail.volume * p.hpp.stroke)(ps.params)
    assert float(g.rail.volume) == pytest.approx(13e-3)


def test_unknown_key_suggests_closest(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text('base = "xpi_default"\n[rail]\nvolum_cm3 = 40\n')
    with pytest.raises(P.ParameterError, match=r"rail\.volum_cm3.*did you mean 'rail\.volume_cm3'"):
        P.load(f)
    f.write_text('base = "xpi_default"\n[rial]\nvolume_cm3 = 40\n')
    with pytest.raises(P.ParameterError, match=r"\[rial\].*did you mean 'rail'"):
        P.load(f)
    f.write_text('base = "xpi_default"\nfoo = 3\n')
    with pytest.raises(P.ParameterError, match=r"x.toml: unknown top-level key 'foo' \(only 'base'"):
        P.load(f)


def test_a_base_that_cannot_be_loaded_is_named_with_its_file(tmp_path):
    """A ``base`` that names the file itself, or a cycle of files, is an error naming the chain (not
    a RecursionError); an unknown base set is named with the file that asked for it; a chain of
    bases relative to each file loads."""
    own = tmp_path / "own.toml"
    own.write_text('base = "own.toml"\n')
    with pytest.raises(P.ParameterError, match=r"own.toml: 'base' makes a cycle: .*own.toml -> .*own.toml"):
        P.load(own)
    (tmp_path / "a.toml").write_text('base = "b.toml"\n')
    (tmp_path / "b.toml").write_text('base = "a.toml"\n')
    with pytest.raises(P.ParameterError, match=r"'base' makes a cycle: .*a.toml -> .*b.toml -> .*a.toml"):
        P.load(tmp_path / "a.toml")
    (tmp_path / "n.toml").write_text('base = "xpi_nope"\n')
    with pytest.raises(P.ParameterError, match=r"n.toml: base: unknown parameter set 'xpi_nope'"):
        P.load(tmp_path / "n.toml")
    (tmp_path / "m.toml").write_text('base = "missing.toml"\n')
    with pytest.raises(P.ParameterError, match=r"m.toml: base: parameter file not found: missing.toml"):
        P.load(tmp_path / "m.toml")
    (tmp_path / "sub").mkdir()
    (tmp_path / "c.toml").write_text('base = "xpi_default"\n[rail]\nvolume_cm3 = 30\n')
    (tmp_path / "sub" / "d.toml").write_text('base = "../c.toml"\n')
    assert P.load(tmp_path / "sub" / "d.toml").values["rail.volume_cm3"] == 30


def test_missing_key_is_named(tmp_path, ps):
    text = ps.to_toml().replace("\nvolume_factor = ", "\n#volume_factor = ")
    f = tmp_path / "m.toml"
    f.write_text(text)
    with pytest.raises(P.ParameterError, match=r"missing key 'rail\.volume_factor'"):
        P.load(f)


@pytest.mark.parametrize(
    "key,value,pattern",
    [
        ("rail.volume_cm3", -1.0, r"rail\.volume_cm3: value -1 is out of range; allowed range \[1, 1000\] cm3"),
        ("icv.cd_max", 1.2, r"icv\.cd_max.*allowed range \[0\.05, 1\] \(dimensionless\)"),
        ("hpp.plunger_mass_g", 0.0, r"hpp\.plunger_mass_g.*out of range"),
        ("icv.rod_diameter_mm", 8.0, r"icv\.rod_diameter_mm must be < icv\.bore_diameter_mm"),
        ("structure.firing_order", [1, 2, 3], r"firing_order: must be a permutation of 1\.\.6"),
        ("structure.cam_law", "harmonik", r"'harmonik' is not one of harmonic, table \(did you mean 'harmonic'\?\)"),
        ("imv.table_effective_area_mm2", [3.5, 3.0, 2.1, 2.5, 0.95, 0.44, 0.10, 0.02, 0.0], r"non-increasing"),
        ("rail.volume_cm3", "big", r"must be a number"),
        ("rail.volume_cm3", float("nan"), r"not finite"),
    ],
)
def test_non_physical_values_name_field_and_range(ps, key, value, pattern):
    with pytest.raises(P.ParameterError, match=pattern):
        ps.replace({key: value})


def test_replace_converts_once_and_records_override(ps):
    ps2 = ps.replace({"rail.volume_cm3": 40.0})
    assert ps2.params.rail.volume == pytest.approx(40e-6)
    assert ps2.sources["rail.volume_cm3"] == "override"
    assert ps2.name == ps.name + " (edited)" and ps2.replace({"rail.volume_cm3": 41.0}).name == ps2.name
    assert ps.replace({}).name == ps.name  # nothing changed: the same name
    assert ps.params.rail.volume == pytest.approx(30e-6)  # original untouched
    with pytest.raises(P.ParameterError, match="did you mean"):
        ps.replace({"rail.volumecm3": 40.0})


def test_toml_round_trip(tmp_path, ps):
    f = tmp_path / "rt.toml"
    f.write_text(ps.to_toml())
    back = P.load(f)
    assert back.values == ps.values
    assert back.sources == ps.sources


def test_save_keeps_the_linear_leakage_coefficients(tmp_path):
    """``save`` writes the (2.42) sidecar with the TOML: the saved default mean-value set loads back
    with the law it was fitted with (``to_toml`` alone would give the physical leakage)."""
    from cyclerail import meanvalue as mv

    mps = P.default_params("mean-value")
    assert mps.linear_leakage is not None
    f = mps.save(tmp_path / "sub" / "mine.toml")
    back = P.load(f)
    assert back.values == mps.values and back.linear_leakage == mps.linear_leakage
    assert mv.default_options(back).leakage == "linear" == mv.default_options(mps).leakage
    assert "leakage.json" in f.read_text().splitlines()[1]
    P.load("xpi_default").save(f)  # a set without coefficients: the stale sidecar goes
    assert not P.leakage_sidecar(f).exists() and P.load(f).linear_leakage is None


def test_show_lists_units_and_sources(ps):
    text = ps.show()
    assert "volume_cm3" in text and "shared/README: heavy-duty rail 20-40 cm3" in text
    assert "stroke_mm" in text and "13 mm stroke" in text


def test_no_eval_or_pickle_only_toml(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[rail\nvolume_cm3 = 1")
    with pytest.raises(P.ParameterError, match="not valid TOML"):
        P.load(f)


def test_static_structure_fields_are_hashable_for_jit(ps):
    structure = ps.params.structure
    hash(jax.tree_util.tree_structure(ps.params))
    for f in SCHEMA["structure"]:
        assert isinstance(f, Static)
        assert getattr(structure, f.name) is not None


def test_hpp_can_deliver_the_measured_flows(ps):
    """Sizing: the geometric HPP capacity exceeds the largest measured delivery (App. C)."""
    p = ps.params
    vd = float(p.hpp.stroke) * math.pi / 4 * float(p.hpp.plunger_diameter) ** 2
    cap_2300 = 2300 / 60 * vd * 830 * p.structure.n_plungers * p.structure.lobes_per_plunger * 1e3
    import csv

    from cyclerail.operating import TRAINING_POINTS_CSV

    rows = list(csv.DictReader(open(TRAINING_POINTS_CSV)))
    need = max(float(r["total_injected_flow_g_s"]) + float(r["pilot_leakage_flow_g_s"]) for r in rows)
    assert cap_2300 > 1.5 * need
    assert cap_2300 == pytest.approx(105.0, rel=0.05)


def test_linear_leakage_coefficients_travel_with_the_set(tmp_path):
    """A calibration with the linear leakage (2.42) writes NAME.leakage.json next to its TOML; the
    loaded set carries the coefficients (through replace and to sets based on it), and a
    mean-value run with leakage="linear" uses them."""
    import json

    from cyclerail import meanvalue as mv

    side = json.loads((Path(P.__file__).parent / "xpi_calibrated_linear.leakage.json").read_text())
    cal = P.load("xpi_calibrated_linear")
    for k in P.LINEAR_LEAKAGE_KEYS:
        assert cal.linear_leakage[k] == side[k]
    assert cal.replace({"rail.volume_cm3": 30.0}).linear_leakage == cal.linear_leakage
    assert P.load("xpi_default").linear_leakage is None
    assert mv.preferred_leakage(cal) == "linear" and mv.preferred_leakage(P.load("xpi_calibrated")) == "physical"
    # a user file based on the calibrated set inherits them; its own sidecar wins
    f = tmp_path / "mine.toml"
    f.write_text('base = "xpi_calibrated_linear"\n[rail]\nvolume_cm3 = 30\n')
    assert P.load(f).linear_leakage == cal.linear_leakage
    (tmp_path / "mine.leakage.json").write_text(json.dumps({**{k: 0.0 for k in P.LINEAR_LEAKAGE_KEYS}, "a4_g_s": 1.5}))
    assert P.load(f).linear_leakage["a4_g_s"] == 1.5
    # hand value of (2.42) with the set's coefficients: leak = a1 I + a2 N + a3 p + a4 (g/s)
    lin = mv.linear_leakage_of(cal)
    g = float(lin.flow(1.2, 1500.0, 1.6e8)) * 1e3
    assert g == pytest.approx(side["a1_g_s_per_A"] * 1.2 + side["a2_g_s_per_rpm"] * 1500
                              + side["a3_g_s_per_bar"] * 1600 + side["a4_g_s"], rel=1e-12)
    # a broken sidecar is named with the keys it needs
    (tmp_path / "mine.leakage.json").write_text('{"a1_g_s_per_A": 1.0}')
    with pytest.raises(P.ParameterError, match="a2_g_s_per_rpm"):
        P.load(f)


def test_a_file_is_checked_whole(tmp_path):
    """Every problem of a file in one error (a user pass found only the first one reported)."""
    f = tmp_path / "bad.toml"
    f.write_text('base = "xpi_default"\n[rail]\nfoo_mm = 1\nvolume_cm3 = 5000\n[injector]\nnozzle_effective_area_mm2 = "x"\n')
    with pytest.raises(P.ParameterError) as e:
        P.load(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: 3 problems:")
    assert "unknown key 'rail.foo_mm'" in msg and "rail.volume_cm3: value 5000 is out of range" in msg
    assert "injector.nozzle_effective_area_mm2: must be a number" in msg
    f.write_text('base = "xpi_default"\n[rail]\nvolume_cm3 = 5000\n')  # one problem: the message as before
    with pytest.raises(P.ParameterError, match=r"bad\.toml: rail\.volume_cm3: value 5000 is out of range"):
        P.load(f)


def test_every_problem_of_a_file_in_one_message(tmp_path):
    """Unknown keys, range errors and the relations between values are reported together (before,
    the relations waited until every range error was fixed, and stopped at the first)."""
    f = tmp_path / "t1.toml"
    f.write_text('base = "xpi_default"\n[rail]\nvolume_m3 = 3\n[icv]\nspring_rate_N_per_mm = -1\n'
                 "[structure]\nfiring_order = [1, 2, 3]\n[leakage]\nlength_min_mm = 40.0\n")
    with pytest.raises(P.ParameterError) as e:
        P.load(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: 4 problems")
    for part in ("unknown key 'rail.volume_m3'", "t1.toml: icv.spring_rate_N_per_mm: value -1 is out of range",
                 "structure.firing_order: must be a permutation of 1..6", "leakage.length_max_mm must be >= "):
        assert part in msg, part
    # a file without its base set: one line that says so, not a hundred missing keys
    g = tmp_path / "t2.toml"
    g.write_text("[rail]\nvolume_cm3 = 40\n")
    with pytest.raises(P.ParameterError, match=r"keys missing .*base = \"xpi_default\"") as e:
        P.load(g)
    assert "\n" not in str(e.value)
