"""Fluid properties (thesis section 2.2, (2.1)-(2.4)): kernels, Fluid module, loader, fit, report."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cyclerail.fitting import fluid_fit
from cyclerail.fluid import Fluid, load_fluid
from cyclerail.fluid_report import fluid_report, fluid_table
from cyclerail.kernels import fluid as kf

DATA = Path(__file__).resolve().parent.parent / "cyclerail" / "data"
P_ATM = 101325.0

# Bounds on the shipped fit (what fluid_fit reaches; see fluid_iso4113.toml): a regression
# that worsens the fit beyond these fails.
RMS_BOUND_KG_M3 = 0.25
MAX_BOUND_KG_M3 = 1.0
BETA_RMS_BOUND = 0.01
BETA_MAX_BOUND = 0.04


# Independent plain-numpy re-implementation of the documented reference correlation
# (Murnaghan EOS, values of the CSV header), used to check off-grid points.
def murnaghan(p_Pa, T_K):
    tc = T_K - 273.15
    rho0 = 825.5 * (1.0 - 8.7e-4 * (tc - 15.0))
    k0 = 1.5e9 * np.exp(-5.5e-3 * (tc - 40.0))
    dp = p_Pa - P_ATM
    return rho0 * (1.0 + 10.5 * dp / k0) ** (1.0 / 10.5), k0 + 10.5 * dp


@pytest.fixture(scope="module")
def fluid_and_prov():
    return load_fluid("iso4113")


@pytest.fixture(scope="module")
def fluid(fluid_and_prov):
    return fluid_and_prov[0]


@pytest.fixture(scope="module")
def ref():
    return fluid_fit.read_reference_csv(DATA / "iso4113_reference.csv")


@pytest.fixture(scope="module")
def jitted(fluid):
    # jit once (fluid passed as a pytree argument, p and T traced: no recompiles per example)
    def jit(f):
        g = jax.jit(f)
        return lambda p, T: g(fluid, jnp.float64(p), jnp.float64(T))

    rho = jit(lambda fl, p, T: fl.density(p, T))
    beta = jit(lambda fl, p, T: fl.bulk_modulus(p, T))
    drho_dp = jit(jax.grad(lambda fl, p, T: fl.density(p, T), 1))
    drho_dT = jit(jax.grad(lambda fl, p, T: fl.density(p, T), 2))
    dbeta_dp = jit(jax.grad(lambda fl, p, T: fl.bulk_modulus(p, T), 1))
    return rho, beta, drho_dp, drho_dT, dbeta_dp


# ---------------------------------------------------------------- reference data set


def test_reference_csv_header_and_hand_values(ref):
    text = (DATA / "iso4113_reference.csv").read_text()
    assert text.startswith("#") and "Murnaghan" in text
    header = next(line for line in text.splitlines() if not line.startswith("#"))
    assert header.split(",") == list(fluid_fit.CSV_COLUMNS)
    assert len(ref["pressure_bar"]) == 61 * 11
    assert ref["pressure_bar"].min() == 1.0 and ref["pressure_bar"].max() == 3000.0
    assert ref["temperature_C"].min() == 20.0 and ref["temperature_C"].max() == 120.0
    # Row (1 bar, 40 C), by hand: rho0 = 825.5*(1 - 8.7e-4*25) = 807.545375;
    # dp = 1e5 - 101325 = -1325 Pa; (1 + 10.5*(-1325)/1.5e9)^(1/10.5) = 1 - 1325/1.5e9
    # -> rho = 807.545375*(1 - 8.833e-7) = 807.544662; beta = 1.5e9 - 10.5*1325 = 1.49998609 GPa.
    i = np.flatnonzero((ref["pressure_bar"] == 1.0) & (ref["temperature_C"] == 40.0))[0]
    assert ref["density_kg_m3"][i] == pytest.approx(807.544662, abs=2e-6)
    assert ref["bulk_modulus_GPa"][i] == pytest.approx(1.49998609, abs=1e-8)
    # nu(1 bar, 40 C) = 2.6 mm2/s * exp(1.2e-8 * -1325) * (rho(1 atm)/rho(1 bar)) ~ 2.59996
    assert ref["kinematic_viscosity_mm2_s"][i] == pytest.approx(2.6 * math.exp(-1.59e-5), rel=1e-6)
    # (2000 bar, 40 C): beta = 1.5 GPa + 10.5*(2e8 - 101325) Pa = 3.598936 GPa
    j = np.flatnonzero((ref["pressure_bar"] == 2000.0) & (ref["temperature_C"] == 40.0))[0]
    assert ref["bulk_modulus_GPa"][j] == pytest.approx(3.5989361, abs=1e-7)
    # internal consistency mu = rho * nu
    assert np.allclose(ref["dynamic_viscosity_mPa_s"],
                       ref["density_kg_m3"] * ref["kinematic_viscosity_mm2_s"] * 1e-3, rtol=1e-7)


def test_reference_csv_is_reproducible(tmp_path, ref):
    new = fluid_fit.read_reference_csv(fluid_fit.write_reference_csv(tmp_path / "r.csv"))
    for k in fluid_fit.CSV_COLUMNS:
        np.testing.assert_allclose(new[k], ref[k], rtol=1e-12, atol=0)


# ---------------------------------------------------------------- fit quality


def test_fit_residuals_against_shipped_csv(fluid, ref):
    p = jnp.asarray(ref["pressure_bar"] * 1e5)
    T = jnp.asarray(ref["temperature_C"] + 273.15)
    r = np.asarray(fluid.density(p, T)) - ref["density_kg_m3"]
    kerr = np.asarray(fluid.bulk_modulus(p, T)) / (ref["bulk_modulus_GPa"] * 1e9) - 1.0
    rms, rmax = float(np.sqrt(np.mean(r**2))), float(np.abs(r).max())
    krms, kmax = float(np.sqrt(np.mean(kerr**2))), float(np.abs(kerr).max())
    print(f"\nKolade fit vs ISO 4113 reference: density RMS {rms:.4f} kg/m3, max {rmax:.4f} kg/m3 "
          f"(rel {rmax / 800:.2e}); bulk modulus RMS {100 * krms:.2f} %, max {100 * kmax:.2f} %")
    assert rms < RMS_BOUND_KG_M3 and rmax < MAX_BOUND_KG_M3
    assert krms < BETA_RMS_BOUND and kmax < BETA_MAX_BOUND
    # The TOML provenance reports the same RMS (to the printed 3 decimals).
    src = load_fluid()[1]["kolade_a"]
    assert f"density RMS {rms:.3f} kg/m3" in src


@settings(max_examples=60, deadline=None)
@given(st.floats(1.0, 3000.0), st.floats(20.0, 120.0))
def test_off_grid_agreement_with_correlation(jitted, p_bar, t_c):
    rho, beta, *_ = jitted
    p, T = p_bar * 1e5, t_c + 273.15
    rho_ref, beta_ref = murnaghan(p, T)
    assert abs(float(rho(p, T)) - rho_ref) < MAX_BOUND_KG_M3
    assert abs(float(beta(p, T)) / beta_ref - 1.0) < BETA_MAX_BOUND


# ---------------------------------------------------------------- ISO 4113 constraints


def test_iso4113_constraints(fluid):
    rho15 = float(fluid.density(P_ATM, 288.15))
    assert 820.0 <= rho15 <= 830.0  # ISO 4113: 0.820-0.830 g/mL at 15 C
    nu40 = float(fluid.kinematic_viscosity(P_ATM, 313.15)) * 1e6
    assert 2.45 <= nu40 <= 2.75  # mm2/s at 40 C
    beta40 = float(fluid.bulk_modulus(1e5, 313.15))
    assert 1.3e9 <= beta40 <= 1.6e9
    assert 3.4e9 <= float(fluid.bulk_modulus(2000e5, 313.15)) <= 4.0e9


# ---------------------------------------------------------------- physics / monotonicity


@settings(max_examples=80, deadline=None)
@given(st.floats(1.0, 3000.0), st.floats(20.0, 120.0))
def test_monotonicity_envelope(jitted, p_bar, t_c):
    rho, beta, drho_dp, drho_dT, dbeta_dp = jitted
    p, T = p_bar * 1e5, t_c + 273.15
    assert float(beta(p, T)) > 0.0
    assert float(drho_dp(p, T)) > 0.0  # density increases with pressure
    assert float(drho_dT(p, T)) < 0.0  # and decreases with temperature
    assert float(dbeta_dp(p, T)) > 0.0  # bulk modulus increases with pressure
    # slope dbeta/dp near the Murnaghan K1 = 10.5 of the reference (loosely: a fit of (2.1))
    assert 5.0 < float(dbeta_dp(p, T)) < 20.0


@settings(max_examples=50, deadline=None)
@given(st.floats(1.0, 3000.0), st.floats(20.0, 120.0))
def test_bulk_modulus_is_rho_over_drho_dp(jitted, p_bar, t_c):
    """(2.2) by autodiff equals ρ divided by a central finite difference of (2.1)."""
    rho, beta, *_ = jitted
    p, T, h = p_bar * 1e5, t_c + 273.15, 1e4
    fd = (float(rho(p + h, T)) - float(rho(p - h, T))) / (2 * h)
    assert float(beta(p, T)) == pytest.approx(float(rho(p, T)) / fd, rel=1e-5)


def test_kolade_formula_by_hand():
    # Coefficients chosen so every term is easy at p = 1e7 Pa, T = 400 K:
    # base = p + a1*T + a2 = 1e7 + 0 + 9e7 = 1e8; a3 = -0.5 -> base^0.5/0.5 = 1e4/0.5 = 2e4;
    # p*(a4*T^a5 + a6) = 1e7*(1e-9*400^1 + 0) = 4; a7*sqrt(400) = 2*20 = 40; a0 = 1 -> 20045.
    a = jnp.array([1.0, 0.0, 9e7, -0.5, 1e-9, 1.0, 0.0, 2.0])
    assert float(kf.kolade_density(1e7, 400.0, a)) == pytest.approx(20045.0, rel=1e-12)
    # d rho/dp = base^a3 + a4 T^a5 = 1e-4 + 4e-7 -> beta = 20045 / 1.004e-4
    assert float(kf.bulk_modulus(1e7, 400.0, a)) == pytest.approx(20045.0 / 1.004e-4, rel=1e-10)


def test_guard_keeps_base_positive_and_gradients_finite(fluid):
    a = fluid.kolade_a
    # shipped coefficients: the base stays far above the guard width on the extended envelope
    P, T = jnp.meshgrid(jnp.linspace(0.0, 4000e5, 41), jnp.linspace(273.0, 420.0, 15))
    assert float(jnp.min(P + a[1] * T + a[2])) > 100 * kf.KOLADE_BASE_WIDTH_PA
    # far outside (p < -c): guarded -> finite value and gradient (no NaN from a negative power)
    for p in (-5e8, -1e9):
        val, g = jax.value_and_grad(kf.kolade_density, argnums=(0, 1, 2))(p, 300.0, a)
        assert np.isfinite(float(val)) and all(np.all(np.isfinite(np.asarray(x))) for x in g)


@pytest.mark.parametrize("p_bar,t_c", [(0.0, 0.0), (1.0, 20.0), (3000.0, 120.0), (4000.0, 146.85)])
def test_gradients_finite(fluid, p_bar, t_c):
    p, T = p_bar * 1e5, t_c + 273.15
    for f in (fluid.density, fluid.bulk_modulus, fluid.viscosity, fluid.compressed_bulk_modulus):
        g = jax.grad(f, argnums=(0, 1))(p, T)
        assert all(np.isfinite(float(x)) for x in g)
    # wrt every coefficient leaf (the Fluid module itself)
    for method in (Fluid.density, Fluid.bulk_modulus, Fluid.compressed_bulk_modulus):
        gf = eqx.filter_grad(lambda fl: method(fl, p, T))(fluid)
        leaves = jax.tree_util.tree_leaves(gf)
        assert len(leaves) == 12 and all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
        assert np.any(np.asarray(gf.kolade_a) != 0.0)


def test_second_derivative_bulk_modulus_wrt_coefficients(fluid):
    g = jax.grad(lambda a: kf.bulk_modulus(1500e5, 333.15, a))(fluid.kolade_a)
    assert g.shape == (8,) and np.all(np.isfinite(np.asarray(g)))


def test_broadcast_jit_vmap(fluid):
    p = jnp.linspace(1e5, 3000e5, 7)
    T = 350.0
    eager = fluid.bulk_modulus(p, T)
    assert eager.shape == (7,)
    np.testing.assert_allclose(
        jax.jit(lambda fl, q: fl.bulk_modulus(q, T))(fluid, p), eager, rtol=1e-13)
    np.testing.assert_allclose(jax.vmap(fluid.bulk_modulus, (0, None))(p, T), eager, rtol=1e-13)
    assert fluid.density(2e8, jnp.array([300.0, 350.0])).shape == (2,)
    assert fluid.compressed_bulk_modulus(p, jnp.full(7, 320.0)).shape == (7,)


# ---------------------------------------------------------------- viscosity, (2.3), (2.4), vapor


def test_viscosity(fluid):
    mu40 = float(fluid.viscosity(fluid.reference_pressure_Pa, 313.15))
    assert mu40 == pytest.approx(float(fluid.viscosity_ref_Pa_s), rel=1e-14)
    # Barus: mu(1000 bar)/mu(1 atm) = exp(1.2e-8 * (1e8 - 101325)) = exp(1.198784) = 3.3163
    ratio = float(fluid.viscosity(1e8, 313.15)) / mu40
    assert ratio == pytest.approx(math.exp(1.2e-8 * (1e8 - P_ATM)), rel=1e-12)
    # Andrade B = 1800 K: mu(20 C)/mu(40 C) = exp(1800*(1/293.15 - 1/313.15)) = exp(0.39216)
    assert float(fluid.viscosity(P_ATM, 293.15)) / mu40 == pytest.approx(
        math.exp(1800 * (1 / 293.15 - 1 / 313.15)), rel=1e-12)
    T = jnp.linspace(293.15, 393.15, 11)
    assert np.all(np.diff(np.asarray(fluid.viscosity(2e7, T))) < 0)


def test_vapor_pressure(fluid):
    # constructed as p_v(40 C) = 300 Pa with C2 = -40 kJ/mol / R
    assert float(fluid.vapor_pressure(313.15)) == pytest.approx(300.0, rel=1e-12)
    assert float(fluid.vapor_c2_K) == pytest.approx(-40e3 / 8.314462618, rel=1e-12)
    pv = np.asarray(fluid.vapor_pressure(jnp.linspace(293.15, 393.15, 11)))
    assert np.all(np.diff(pv) > 0) and 50.0 < pv[0] < 500.0 and 1e3 < pv[-1] < 2e4
    # kernel formula by hand: 2.0 * exp(-100/200) = 1.21306
    assert float(kf.vapor_pressure(200.0, 2.0, -100.0)) == pytest.approx(2 * math.exp(-0.5))


def test_isentropic_temperature_rise(fluid):
    p_ref = float(fluid.reference_pressure_Pa)
    assert float(fluid.temperature_rise(p_ref)) == 0.0
    # 100 bar above 1 atm: 0.016*100 - 1e-6*100^2 = 1.59 K
    assert float(fluid.temperature_rise(p_ref + 100e5)) == pytest.approx(1.59, rel=1e-12)
    # mean rise per 100 bar, by hand: (0.016*dp - 1e-6*dp^2)/dp*100 = 1.6 - 1e-4*dp (dp in bar):
    # 1.59, 1.5, 1.4, 1.3 K at 100, 1000, 2000, 3000 bar (was the band 1.2-1.6 K, which with the
    # 100-bar value above still passed any b2 in [-1.34e-6, +0.03e-6] K/bar^2: a 34 % error)
    for dp_bar in (100.0, 1000.0, 2000.0, 3000.0):
        per100 = float(fluid.temperature_rise(p_ref + dp_bar * 1e5)) / dp_bar * 100
        assert per100 == pytest.approx(1.6 - 1e-4 * dp_bar, rel=1e-12)
    assert float(kf.isentropic_temperature_rise(3.0, 1.0, 2.0, 0.5)) == pytest.approx(6.0)


def test_compressed_density_and_isentropic_bulk_modulus(fluid):
    """The isentropic bulk modulus of (2.1)+(2.4) and its ratio to the isothermal one (2.2).

    Along the isentrope ρ_s(p) = ρ(p, T0 + ΔT(p)), so dρ_s/dp = (∂ρ/∂p)_T + (∂ρ/∂T)_p·dΔT/dp and
    β_s/β_T = 1/(1 − α·β_T·dΔT/dp), α = −(∂ρ/∂T)_p/ρ, all at (p, T0 + ΔT). At 1800 bar, T0 = 50 °C,
    by hand: Δp = 1798.98675 bar, ΔT = 0.016·Δp − 1e-6·Δp² = 25.5474 K (T = 75.547 °C),
    dΔT/dp = 0.016e-5 − 2e-16·1.79898675e8 = 1.24020e-7 K/Pa; the ISO 4113 reference correlation
    (Murnaghan, the CSV header; see ``murnaghan`` above) there: k0 = 1.5e9·exp(−5.5e-3·35.547) =
    1.23362 GPa, β_T = k0 + 10.5·Δp = 3.12256 GPa, α = 8.7e-4/(1 − 8.7e-4·60.547) − 5.5e-3·Δp/β_T
    = 9.18377e-4 − 3.16869e-4 = 6.01508e-4 1/K, so α·β_T·dΔT/dp = 0.232940 and β_s/β_T = 1.30368.
    The Kolade fit gives 1.30584 (measured 2026-12-22; its β_T is 0.4 % and its α 0.13 % off the
    reference there): bound 0.5 % around the reference's 1.30368. Plausibly wrong isentropes miss
    it: b1 alone (no b2) 1.433, b2·Δp without the factor 2 in dΔT/dp 1.366, α and β_T taken at T0
    instead of T0 + ΔT 1.329, no heating term 1.0. (Before: 1.05 < β_s/β_T < 1.5, which passed all
    of these but the last.)
    """
    p, T0 = 1800e5, 323.15
    dT = float(fluid.temperature_rise(p))
    assert float(fluid.compressed_density(p, T0)) == pytest.approx(
        float(fluid.density(p, T0 + dT)), rel=1e-14)
    assert float(fluid.compressed_density(p, T0)) < float(fluid.density(p, T0))  # heated
    # isentropic modulus by a central difference along the isentrope, and > isothermal
    h = 1e4
    fd = (float(fluid.compressed_density(p + h, T0)) - float(fluid.compressed_density(p - h, T0))) / (2 * h)
    beta_s = float(fluid.compressed_bulk_modulus(p, T0))
    assert beta_s == pytest.approx(float(fluid.compressed_density(p, T0)) / fd, rel=1e-5)
    beta_T = float(fluid.bulk_modulus(p, T0 + dT))
    ratio = beta_s / beta_T
    # the chain rule above with α by a central difference of (2.1) in T and dΔT/dp by hand
    assert dT == pytest.approx(0.016 * 1798.98675 - 1e-6 * 1798.98675**2, rel=1e-12)  # 25.5474 K
    rho, hT = float(fluid.density(p, T0 + dT)), 0.01
    alpha = -(float(fluid.density(p, T0 + dT + hT)) - float(fluid.density(p, T0 + dT - hT))) / (2 * hT) / rho
    dTdp = 0.016e-5 - 2e-16 * (p - P_ATM)  # 1.24020e-7 K/Pa
    assert ratio == pytest.approx(1.0 / (1.0 - alpha * beta_T * dTdp), rel=1e-6)
    # the reference correlation's value, worked by hand in the docstring
    assert ratio == pytest.approx(1.30368, rel=5e-3)


def test_vapor_density(fluid):
    # 300 Pa * 0.190 kg/mol / (8.314462618 * 313.15) = 0.0218924 kg/m3
    assert float(fluid.vapor_density(300.0, 313.15)) == pytest.approx(
        300 * 0.19 / (8.314462618 * 313.15), rel=1e-12)
    assert float(fluid.molar_mass_kg_per_mol) == pytest.approx(0.19)


# ---------------------------------------------------------------- loader


def _write_variant(tmp_path, edit) -> Path:
    lines = (DATA / "fluid_iso4113.toml").read_text().splitlines()
    path = tmp_path / "fluid_variant.toml"
    path.write_text("\n".join(edit(lines)) + "\n")
    return path


def test_loader_provenance_and_units(fluid_and_prov):
    fl, prov = fluid_and_prov
    assert set(prov) >= {"kolade_a", "vapor_c1_Pa", "isentropic_b1_K_per_bar", "molar_mass_g_per_mol"}
    assert prov["kolade_a"].startswith("fit by fitting/fluid_fit.py to cyclerail/data/iso4113_reference.csv")
    assert fl.kolade_a.shape == (8,) and fl.kolade_a.dtype == jnp.float64
    assert float(fl.isentropic_b1_K_per_Pa) == pytest.approx(0.016e-5)
    assert float(fl.isentropic_b2_K_per_Pa2) == pytest.approx(-1e-16)
    assert float(fl.viscosity_T_ref_K) == pytest.approx(313.15)
    assert float(fl.reference_pressure_Pa) == pytest.approx(P_ATM)
    # a path loads the same file
    fl2, _ = load_fluid(DATA / "fluid_iso4113.toml")
    assert float(fl2.vapor_c1_Pa) == float(fl.vapor_c1_Pa)


def test_loader_plain_number(tmp_path):
    path = _write_variant(tmp_path, lambda ls: [
        "molar_mass_g_per_mol = 200.0" if l.startswith("molar_mass_g_per_mol") else l for l in ls])
    fl, prov = load_fluid(path)
    assert float(fl.molar_mass_kg_per_mol) == pytest.approx(0.2) and prov["molar_mass_g_per_mol"] == ""


def test_loader_unknown_key_suggests_closest(tmp_path):
    path = _write_variant(tmp_path, lambda ls: [
        l.replace("vapor_c1_Pa =", "vapor_c1_pa =") for l in ls])
    with pytest.raises(ValueError, match=r"'vapor_c1_pa'.*'vapor_c1_Pa'"):
        load_fluid(path)


def test_loader_missing_key_named(tmp_path):
    path = _write_variant(tmp_path, lambda ls: [l for l in ls if not l.startswith("vapor_c2_K")])
    with pytest.raises(ValueError, match="missing key.*'vapor_c2_K'"):
        load_fluid(path)


def test_loader_bad_kolade_length(tmp_path):
    path = _write_variant(tmp_path, lambda ls: [
        "kolade_a = [1.0, 2.0]" if l.startswith("kolade_a") else l for l in ls])
    with pytest.raises(ValueError, match="kolade_a.*8 numbers"):
        load_fluid(path)


# ---------------------------------------------------------------- report


def test_fluid_report_and_table(fluid, tmp_path):
    paths = fluid_report(fluid, tmp_path, pressures_bar=[1.0, 1000.0, 2000.0],
                         temperatures_C=[20.0, 80.0])
    csv_path, png_path = paths
    assert png_path.name == "fluid_properties.png" and png_path.stat().st_size > 10_000
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with csv_path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6
    row = next(r for r in rows if float(r["pressure_bar"]) == 1000.0 and float(r["temperature_C"]) == 80.0)
    assert float(row["density_kg_m3"]) == pytest.approx(float(fluid.density(1e8, 353.15)), rel=1e-12)
    assert float(row["bulk_modulus_GPa"]) == pytest.approx(float(fluid.bulk_modulus(1e8, 353.15)) / 1e9)
    assert {"vapor_pressure_Pa", "isentropic_temperature_rise_K", "kinematic_viscosity_mm2_s"} <= set(row)
    table = fluid_table(fluid, [1.0, 2000.0], [40.0])
    lines = table.splitlines()
    assert "rho [kg/m3]" in lines[0] and len(lines) == 4
    assert f"{float(fluid.density(2000e5, 313.15)):.3f}" in lines[3]


# ---------------------------------------------------------------- full refit (slow lane)


@pytest.mark.slow
def test_refit_reproduces_shipped_coefficients(ref, fluid):
    fit = fluid_fit.fit_kolade(ref)
    print("\n" + fluid_fit.format_report(fit))
    p = jnp.asarray(ref["pressure_bar"] * 1e5)
    T = jnp.asarray(ref["temperature_C"] + 273.15)
    np.testing.assert_allclose(kf.kolade_density(p, T, fit.a), fluid.density(p, T), atol=1e-6)
