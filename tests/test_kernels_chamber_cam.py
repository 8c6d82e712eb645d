"""Cavitating chamber (thesis (2.30), (2.5)) and cam lift laws."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import cyclerail as cr
from cyclerail.kernels import cam, chamber

FLUID = cr.load_params("xpi_default").params.fluid
T0 = 313.15
PV = float(FLUID.vapor_pressure(T0))
RHO_V = float(FLUID.compressed_density(PV, T0))
BETA_V = float(FLUID.compressed_bulk_modulus(PV, T0))
M = float(FLUID.molar_mass_kg_per_mol)


def state_maps(q):
    qq = jnp.maximum(q, PV)
    rho = chamber.extended_density(q, FLUID.compressed_density(qq, T0), PV, RHO_V, BETA_V)
    drho = chamber.extended_density_slope(q, rho, FLUID.compressed_bulk_modulus(qq, T0), PV, BETA_V)
    p = chamber.pressure_from_state(q, rho, PV, T0, M, 1e-9)
    return rho, drho, p


def test_liquid_branch_state_is_the_pressure():
    for p in (1e5, 1e7, 1.5e8):
        rho, _, pq = state_maps(jnp.asarray(p))
        assert float(pq) == pytest.approx(p, rel=1e-12)
        assert float(rho) == pytest.approx(float(FLUID.compressed_density(p, T0)), rel=1e-14)


@pytest.mark.parametrize("q", [1.5e8, 2e7, 1e5, PV * 1.01, PV * 0.99, -1e6, -5e8, -1.5e10])
def test_state_form_matches_thesis_2_30_from_mass(q):
    """p(q) equals the (2.30) pressure of the mass rho(q)·V in every branch."""
    V = 1.2e-6
    rho, _, p = state_maps(jnp.asarray(q))
    p_ref = chamber.pressure_from_mass(rho * V, V, lambda pp: FLUID.compressed_density(pp, T0), PV, T0, M)
    assert float(p) == pytest.approx(float(p_ref), rel=1e-8, abs=1e-6)


def test_branches_two_phase_and_vapor():
    V = 1e-6
    rl = lambda pp: FLUID.compressed_density(pp, T0)  # noqa: E731
    # two-phase: density between saturated vapor and liquid -> vapor pressure
    assert float(chamber.pressure_from_mass(0.5 * RHO_V * V, V, rl, PV, T0, M)) == pytest.approx(PV)
    # vapor: ideal gas
    rho_g = 0.1 * PV * M / (8.314462618 * T0)
    assert float(chamber.pressure_from_mass(rho_g * V, V, rl, PV, T0, M)) == pytest.approx(0.1 * PV, rel=1e-10)
    # continuity at both branch boundaries
    eps = 1e-9
    for rho_b in (RHO_V, PV * M / (8.314462618 * T0)):
        lo = float(chamber.pressure_from_mass(rho_b * (1 - eps) * V, V, rl, PV, T0, M))
        hi = float(chamber.pressure_from_mass(rho_b * (1 + eps) * V, V, rl, PV, T0, M))
        # a relative density step of 2e-9 moves the liquid pressure by beta*2e-9 (a few Pa)
        assert lo == pytest.approx(hi, abs=3 * BETA_V * eps)
        assert min(lo, hi) == pytest.approx(PV, rel=1e-6)


def test_density_is_c1_at_the_vapor_pressure_and_slope_is_rho_over_beta():
    f = lambda q: state_maps(q)[0]  # noqa: E731
    d_lo = jax.grad(f)(jnp.asarray(PV * (1 - 1e-9)))
    d_hi = jax.grad(f)(jnp.asarray(PV * (1 + 1e-9)))
    assert float(d_lo) == pytest.approx(float(d_hi), rel=1e-6)
    for q in (1e7, -1e7):
        rho, drho, _ = state_maps(jnp.asarray(q))
        assert float(drho) == pytest.approx(float(jax.grad(f)(jnp.asarray(q))), rel=1e-9)


def test_state_rate_is_the_control_volume_law_2_5():
    """Liquid: dq/dt = beta/(rho V) (mdot - rho dV/dt), thesis (2.5)."""
    q = jnp.asarray(1e8)
    rho, drho, _ = state_maps(q)
    beta = float(FLUID.compressed_bulk_modulus(q, T0))
    V, dV, mdot = 1e-6, -2e-5, 0.05
    expect = beta / (float(rho) * V) * (mdot - float(rho) * dV)
    assert float(chamber.state_rate(mdot, V, dV, rho, drho)) == pytest.approx(expect, rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.floats(-2e10, 3e8))
def test_pressure_positive_finite_and_monotone(q):
    _, drho, p = state_maps(jnp.asarray(q))
    assert np.isfinite(float(p)) and float(p) > 0 and float(drho) > 0
    g = jax.grad(lambda x: state_maps(x)[2])(jnp.asarray(q))
    assert np.isfinite(float(g)) and float(g) >= 0


def test_cam_harmonic_lift_limits_and_velocity():
    h, lobes = 13e-3, 2
    assert float(cam.harmonic_lift(0.0, h, lobes)) == pytest.approx(h)  # TDC
    assert float(cam.harmonic_lift(math.pi / 2, h, lobes)) == pytest.approx(0.0, abs=1e-15)  # BDC
    x, v = cam.kinematics(lambda t: cam.harmonic_lift(t, h, lobes), jnp.asarray(0.3), 157.0)
    assert float(v) == pytest.approx(-h / 2 * lobes * math.sin(lobes * 0.3) * 157.0, rel=1e-12)


def test_cam_table_reproduces_a_tabulated_harmonic_and_is_periodic():
    h, lobes = 13e-3, 2
    ang = np.linspace(0, math.pi, 73)[:-1]
    lift = np.asarray(cam.harmonic_lift(ang, h, lobes))
    th = jnp.linspace(-1.0, 7.0, 97)
    tab = cam.table_lift(th, jnp.asarray(ang), jnp.asarray(lift), lobes)
    np.testing.assert_allclose(np.asarray(tab), np.asarray(cam.harmonic_lift(th, h, lobes)), atol=1e-8)  # 0.01 um on 13 mm
    assert float(cam.table_lift(0.1, jnp.asarray(ang), jnp.asarray(lift), lobes)) == pytest.approx(
        float(cam.table_lift(0.1 + math.pi, jnp.asarray(ang), jnp.asarray(lift), lobes)), abs=1e-15)
