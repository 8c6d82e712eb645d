"""Physics tests of the plunger-leakage, low-pressure-system and MDV kernels.

Thesis (2.6)–(2.9) (low-pressure system), (2.33)–(2.41) (plunger leakage), 1.1.1 (MDV).
Reference values are computed independently with plain numpy/math (hard min/sqrt, textbook
Lamé stresses, numerical quadrature), not by calling the kernels.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cyclerail.kernels import leakage, lowpressure, mdv, orifice

# ----------------------------------------------------------------------------------------------
# Representative parameters (cyclerail/parameters/xpi_default.toml, [leakage] and friends)
# ----------------------------------------------------------------------------------------------
D = 9e-3            # plunger diameter, m
R = 0.5 * D
DELTA0 = 2e-6       # nominal radial clearance, m
L_MIN, L_MAX = 20e-3, 30e-3
R_O = 12e-3
E_C, NU_C, A_C = 208e9, 0.30, 11.5e-6
E_P, NU_P, A_P = 208e9, 0.29, 11.0e-6
RHO, MU = 840.0, 3e-3

GEOM = dict(d_plunger=D, l_min=L_MIN, l_max=L_MAX, r_cyl_o=R_O, e_cyl=E_C, nu_cyl=NU_C,
            e_plunger=E_P, nu_plunger=NU_P, alpha_cyl=A_C, alpha_plunger=A_P)


def _leak_fn(mode="compliant", terms=False, **opts):
    base = leakage.plunger_leakage_terms if terms else leakage.plunger_leakage

    def f(p_ch, p_low, v_down, position, dT, clearance, rho=RHO, mu=MU):
        return base(p_ch, p_low, v_down, position, rho, mu, GEOM["d_plunger"], clearance, dT,
                    GEOM["l_min"], GEOM["l_max"], GEOM["r_cyl_o"], GEOM["e_cyl"],
                    GEOM["nu_cyl"], GEOM["e_plunger"], GEOM["nu_plunger"], GEOM["alpha_cyl"],
                    GEOM["alpha_plunger"], lame_pressure=mode, **opts)

    return jax.jit(f)


LEAK = {m: _leak_fn(m) for m in ("compliant", "mean", "chamber")}
LEAK_TERMS = {m: _leak_fn(m, terms=True) for m in ("compliant", "mean", "chamber")}


# ---------------------------------- independent numpy model ----------------------------------
def np_clearance(p, dT, delta0=DELTA0, e_c=E_C, e_p=E_P):
    """δ0 + Lamé (from the stresses) + thermal, plain numpy."""
    ri = R + delta0
    sig_t = p * (R_O**2 + ri**2) / (R_O**2 - ri**2)    # hoop stress at the bore
    sig_r = -p                                          # radial stress at the bore
    u_bore = ri / e_c * (sig_t - NU_C * sig_r)          # plane stress, bore grows
    u_plunger = R / e_p * (-p - NU_P * (-p))            # solid cylinder, σr = σθ = −p: shrinks
    u_thermal = (A_C * ri - A_P * R) * dT
    return delta0 + u_bore - u_plunger + u_thermal


def np_eps2(v, p):
    return 1.0 - min(1.0, v * v / 9.0) * math.exp(-p / 2e9)


def np_length(pos):
    return min(L_MAX, L_MIN + pos)


def simpson(y, x):
    n = len(x) - 1
    assert n % 2 == 0
    h = (x[-1] - x[0]) / n
    return h / 3 * (y[0] + y[-1] + 4 * y[1:-1:2].sum() + 2 * y[2:-1:2].sum())


# ============================================ leakage =========================================
def test_leakage_length_limits_and_kink():
    f = jax.jit(lambda pos: leakage.leakage_length(pos, L_MIN, L_MAX, 5e-5))
    assert float(f(2e-3)) == pytest.approx(L_MIN + 2e-3, rel=1e-12)
    assert float(f(13e-3)) == pytest.approx(L_MAX, rel=1e-12)
    kink = L_MAX - L_MIN
    # smooth min (kernels.smooth.ramp) under-estimates the hard min by 3·width/16 at the kink,
    # never over-estimates, and is the hard min beyond one width from it
    assert float(f(kink)) == pytest.approx(L_MAX - 3.0 * 5e-5 / 16.0, rel=1e-12)
    assert float(f(kink + 5e-5)) == L_MAX and float(f(kink - 5e-5)) == pytest.approx(L_MIN + kink - 5e-5, rel=1e-15)
    g = jax.grad(f)(kink)
    assert np.isfinite(g) and float(g) == pytest.approx(0.5, rel=1e-9)
    assert float(jax.grad(f)(2e-3)) == pytest.approx(1.0, abs=1e-12)


def test_lame_matches_stress_solution_and_is_linear_positive():
    ri = R + DELTA0
    f = jax.jit(lambda p: leakage.elastic_clearance_change(p, ri, R_O, E_C, NU_C, R, E_P, NU_P))
    for p in (1e7, 1.5e8, 3e8):
        assert float(f(p)) == pytest.approx(np_clearance(p, 0.0) - DELTA0, rel=1e-12)
    assert float(f(0.0)) == 0.0
    d1 = float(f(1e8))
    assert d1 > 0.0                                  # bore grows + plunger shrinks
    assert float(f(2e8)) == pytest.approx(2.0 * d1, rel=1e-12)   # linear in p
    # hand number: 4.502e-3/208e9*(0.3+1.3276) + 4.5e-3*0.71/208e9 ≈ 5.06e-14 m/Pa
    assert d1 / 1e8 == pytest.approx(5.06e-14, rel=2e-3)


def test_thermal_clearance_change_hand_value():
    # (11.5e-6*4.502e-3 - 11e-6*4.5e-3)*30 = (5.1773e-8 - 4.95e-8)*30 = 6.819e-8 m
    got = float(leakage.thermal_clearance_change(30.0, A_C, R + DELTA0, A_P, R))
    assert got == pytest.approx((11.5e-6 * 4.502e-3 - 11e-6 * 4.5e-3) * 30.0, rel=1e-12)
    assert got == pytest.approx(6.819e-8, rel=1e-3)
    assert float(leakage.thermal_clearance_change(0.0, A_C, R, A_P, R)) == 0.0


def test_eccentricity_ratio_values_and_trends():
    ecc = jax.jit(leakage.eccentricity_ratio)
    # v = 0: fully eccentric at any pressure
    for p in (0.0, 1e8, 3e8):
        assert float(ecc(0.0, p)) == pytest.approx(1.0, abs=1e-12)
    # mid-range hand value: sqrt(1 - 4/9*exp(-0.05))
    assert float(ecc(2.0, 1e8)) == pytest.approx(math.sqrt(np_eps2(2.0, 1e8)), rel=1e-6)
    # v >= 3 m/s and p = 0: printed value is 0; we floor at ~eps_floor
    assert float(ecc(5.0, 0.0)) == pytest.approx(1e-3, rel=1e-3)
    # printed formula: eps DEcreases with |v| and INcreases with p (text says otherwise)
    assert float(ecc(1.0, 1e8)) > float(ecc(2.0, 1e8)) > float(ecc(2.9, 1e8))
    assert float(ecc(2.0, 2e8)) > float(ecc(2.0, 1e8))
    assert float(ecc(-2.0, 1e8)) == pytest.approx(float(ecc(2.0, 1e8)), rel=1e-14)


@pytest.mark.parametrize("v, p", [(0.0, 1e8), (3.0, 1e8), (-3.0, 0.0), (10.0, 0.0), (3.0, 0.0)])
def test_eccentricity_gradients_finite_at_switching_points(v, p):
    for fn in (leakage.eccentricity_ratio, leakage.eccentricity_ratio_squared):
        gv, gp = jax.grad(fn, argnums=(0, 1))(v, p)
        assert np.isfinite(gv) and np.isfinite(gp)


def test_clearance_factor_limits_and_numeric_integration():
    cf = jax.jit(leakage.clearance_factor)
    assert float(cf(0.0)) == 1.0
    assert float(cf(1.0)) == pytest.approx(2.5 ** (1 / 3), rel=1e-14)
    alpha = np.linspace(0.0, 2 * np.pi, 257)[:-1]       # uniform grid: exact for trig polynomials
    for eps in (0.0, 0.3, 0.7, 1.0):
        mean_cube = np.mean((eps * np.cos(alpha) + 1.0) ** 3)
        assert float(cf(eps)) == pytest.approx(np.cbrt(mean_cube), rel=1e-12)
        # the printed integrand (without the cube) averages to 1 for every eps: a typo
        assert np.mean(eps * np.cos(alpha) + 1.0) == pytest.approx(1.0, abs=1e-12)
    assert float(jax.grad(leakage.clearance_factor)(0.0)) == 0.0


def test_newton_cube_root_is_the_cube_root_to_rounding_on_its_interval():
    """The leakage kernel's cube root of f³ = 1 + 1.5ε² ∈ [1, 2.5] (no transcendental): equal to
    numpy's cbrt to a few ulp on the whole interval, and the same as clearance_factor, with the
    same derivative."""
    x = np.linspace(1.0, 2.5, 200_001)
    got = np.asarray(jax.jit(leakage._cbrt_1_to_2p5)(jnp.asarray(x)))
    assert np.max(np.abs(got / np.cbrt(x) - 1.0)) < 1e-15
    for eps in (0.0, 0.4, 1.0):
        assert float(leakage._cbrt_1_to_2p5(1.0 + 1.5 * eps**2)) == pytest.approx(float(leakage.clearance_factor(eps)),
                                                                                 rel=1e-15)
    d = float(jax.grad(leakage._cbrt_1_to_2p5)(1.7))
    assert d == pytest.approx(1.0 / (3.0 * 1.7 ** (2.0 / 3.0)), rel=1e-13)


def test_plunger_leakage_hand_value_chamber_and_mean_modes():
    p_ch, p_low, v, pos, dT = 1.5e8, 3e5, -1.2, 4e-3, 15.0
    eps2 = np_eps2(v, p_ch)
    f = (1 + 1.5 * eps2) ** (1 / 3)
    length = np_length(pos)
    dp = p_ch - p_low
    for mode, p_lame in (("chamber", p_ch), ("mean", 0.5 * (p_ch + p_low))):
        de = f * np_clearance(p_lame, dT)
        # thesis (2.33) with δ_eff = f·(δ0 + Δδ(p) + Δδ(T))
        ref = RHO * np.pi * D * de * (de**2 * dp / (12 * MU * length) + 0.5 * v)
        got = float(LEAK[mode](p_ch, p_low, v, pos, dT, DELTA0))
        assert got == pytest.approx(ref, rel=1e-9), mode


def test_plunger_leakage_compliant_matches_reynolds_integration():
    """Compliant mode = ∫δ(p)³dp/Δp over the gap (Simpson, exact for the cubic)."""
    p_ch, p_low, v, pos, dT = 2.2e8, 5e5, 0.8, 11e-3, -5.0
    pp = np.linspace(p_low, p_ch, 101)
    delta3 = simpson(np_clearance(pp, dT) ** 3, pp) / (p_ch - p_low)
    f3 = 1 + 1.5 * np_eps2(v, p_ch)
    length = np_length(pos)
    ref_p = RHO * np.pi * D * f3 * delta3 * (p_ch - p_low) / (12 * MU * length)
    ref_c = RHO * np.pi * D * f3 ** (1 / 3) * np_clearance(0.5 * (p_ch + p_low), dT) * 0.5 * v
    mp, mc = LEAK_TERMS["compliant"](p_ch, p_low, v, pos, dT, DELTA0)
    # kink of L at pos = 10 mm: 1 mm away = 20 widths → relative error ~ e^-20 · 5e-5/L
    assert float(mp) == pytest.approx(ref_p, rel=1e-9)
    assert float(mc) == pytest.approx(ref_c, rel=1e-9)


def test_mode_ordering_at_high_pressure():
    # δ³ is convex in p: cube of the mean clearance < mean of the cube < cube at the chamber
    args = (2e8, 3e5, 0.0, 5e-3, 0.0, DELTA0)
    m = {k: float(fn(*args)) for k, fn in LEAK.items()}
    assert m["mean"] < m["compliant"] < m["chamber"]
    # and they all coincide when the barrel is rigid
    rigid = dict(GEOM, e_cyl=1e30, e_plunger=1e30)
    vals = [float(leakage.plunger_leakage(2e8, 3e5, 0.0, 5e-3, RHO, MU, D, DELTA0, 0.0,
                                          L_MIN, L_MAX, R_O, rigid["e_cyl"], NU_C,
                                          rigid["e_plunger"], NU_P, A_C, A_P, lame_pressure=k))
            for k in ("compliant", "mean", "chamber")]
    assert vals[0] == pytest.approx(vals[1], rel=1e-12)
    assert vals[0] == pytest.approx(vals[2], rel=1e-12)


@pytest.mark.parametrize("mode", ["compliant", "mean", "chamber"])
def test_zero_leakage_at_zero_dp_and_zero_velocity(mode):
    for p in (1e5, 1e8, 2.5e8):
        assert float(LEAK[mode](p, p, 0.0, 5e-3, 20.0, DELTA0)) == 0.0


@pytest.mark.parametrize("mode", ["compliant", "mean", "chamber"])
def test_pure_couette_at_zero_dp(mode):
    p, v, dT = 1.2e8, 1.7, 10.0
    f = (1 + 1.5 * np_eps2(v, p)) ** (1 / 3)
    ref = RHO * np.pi * D * f * np_clearance(p, dT) * 0.5 * v
    got = float(LEAK[mode](p, p, v, 5e-3, dT, DELTA0))
    assert got == pytest.approx(ref, rel=1e-9)
    # sign convention: plunger moving DOWN (away from the chamber) drags fuel OUT of it
    assert got > 0.0
    assert float(LEAK[mode](p, p, -v, 5e-3, dT, DELTA0)) == pytest.approx(-got, rel=1e-12)
    # without eccentricity on the Couette term (mean-clearance physics)
    plain = _leak_fn(mode, eccentric_couette=False)
    assert float(plain(p, p, v, 5e-3, dT, DELTA0)) == pytest.approx(ref / f, rel=1e-9)


def test_poiseuille_scales_with_clearance_cubed():
    rigid = jax.jit(lambda c: leakage.plunger_leakage(
        1.5e8, 3e5, 0.0, 5e-3, RHO, MU, D, c, 0.0, L_MIN, L_MAX, R_O, 1e30, NU_C, 1e30, NU_P,
        A_C, A_P))
    r = float(rigid(4e-6)) / float(rigid(2e-6))
    assert r == pytest.approx(8.0, rel=1e-9)
    # absolute hand value (ε = 1 at v = 0 → f³ = 2.5), L = 25 mm:
    # 840·π·9e-3·2.5·(2e-6)³·(1.497e8)/(12·3e-3·25e-3)
    ref = 840 * math.pi * 9e-3 * 2.5 * 8e-18 * (1.5e8 - 3e5) / (12 * 3e-3 * 25e-3)
    assert float(rigid(2e-6)) == pytest.approx(ref, rel=1e-9)


@pytest.mark.parametrize("mode", ["compliant", "mean", "chamber"])
@pytest.mark.parametrize(
    "p_ch, p_low, v, pos",
    [
        (3e5, 3e5, 0.0, 5e-3),        # Δp = 0 and v = 0
        (1e8, 1e8, 1.0, 5e-3),        # Δp = 0
        (1e8, 3e5, 3.0, 5e-3),        # v² = 9 (saturation of the eccentricity fit)
        (1e8, 3e5, -3.0, 5e-3),
        (1e8, 3e5, 0.5, L_MAX - L_MIN),  # kink of the leakage length
        (2e3, 3e5, -2.0, 0.0),        # filling stroke, chamber near vapour pressure
    ],
)
def test_leakage_gradients_finite_at_switching_points(mode, p_ch, p_low, v, pos):
    grads = jax.grad(LEAK[mode], argnums=(0, 1, 2, 3, 4, 5))(p_ch, p_low, v, pos, 5.0, DELTA0)
    assert all(np.isfinite(float(g)) for g in grads)
    if v >= 0.0:
        # more chamber pressure → more leakage (with v_down < 0 the pressure-grown clearance also
        # strengthens the upward back-drag, which can win at low Δp: not asserted there)
        assert float(grads[0]) > 0.0
    if p_ch != p_low or v != 0.0:
        assert float(grads[5]) != 0.0


def test_clearance_guard_keeps_leakage_finite_and_small_when_gap_closes():
    # a strongly negative thermal change closes the nominal gap: δ → softplus → ≈ 0, no NaN
    fn = LEAK["compliant"]
    big_shrink = -1e4   # K, absurd on purpose: (α_c R_i − α_p R)·ΔT ≈ −2.3e-5 m
    assert float(fn(2e6, 1e5, 0.0, 5e-3, 0.0, DELTA0)) > 0.0
    assert float(fn(2e6, 1e5, 0.0, 5e-3, big_shrink, DELTA0)) == 0.0
    g = jax.grad(fn, argnums=4)(2e6, 1e5, 0.0, 5e-3, big_shrink, DELTA0)
    assert np.isfinite(float(g))
    assert abs(float(fn(2e6, 1e5, 1.0, 5e-3, big_shrink, DELTA0))) < 1e-9


_env = dict(
    p_ch=st.floats(1e3, 3.2e8), p_low=st.floats(1e5, 1.5e6), v=st.floats(-4.0, 4.0),
    pos=st.floats(0.0, 13e-3), dT=st.floats(-20.0, 60.0), c=st.floats(0.5e-6, 5e-6),
)


@settings(max_examples=80, deadline=None)
@given(**_env)
def test_property_leakage_finite_and_monotone_in_dp(p_ch, p_low, v, pos, dT, c):
    for mode in ("compliant", "chamber"):
        mp, mc = LEAK_TERMS[mode](p_ch, p_low, v, pos, dT, c)
        assert np.isfinite(float(mp)) and np.isfinite(float(mc))
        # Poiseuille part: increasing in the chamber pressure, decreasing in the low pressure
        mp_up, _ = LEAK_TERMS[mode](p_ch * 1.01 + 1e3, p_low, v, pos, dT, c)
        mp_lo, _ = LEAK_TERMS[mode](p_ch, p_low * 1.01 + 1e3, v, pos, dT, c)
        assert float(mp_up) > float(mp)
        assert float(mp_lo) < float(mp)
        assert np.sign(float(mp)) == np.sign(p_ch - p_low) or p_ch == p_low
        # total leakage monotone in Δp when the drag does not oppose it
        vv = abs(v)
        tot = float(LEAK[mode](p_ch, p_low, vv, pos, dT, c))
        tot_up = float(LEAK[mode](p_ch * 1.01 + 1e3, p_low, vv, pos, dT, c))
        assert tot_up > tot
    g = jax.grad(LEAK["compliant"], argnums=(0, 2, 5))(p_ch, p_low, v, pos, dT, c)
    assert all(np.isfinite(float(x)) for x in g)


@settings(max_examples=80, deadline=None)
@given(**_env)
def test_property_leakage_monotone_in_clearance(p_ch, p_low, v, pos, dT, c):
    fn = LEAK_TERMS["compliant"]
    mp, mc = fn(p_ch, p_low, v, pos, dT, c)
    mp2, mc2 = fn(p_ch, p_low, v, pos, dT, c * 1.05)
    assert abs(float(mp2)) >= abs(float(mp))     # |Poiseuille| grows with the clearance
    assert abs(float(mc2)) >= abs(float(mc))     # |Couette| grows with the clearance
    if p_ch > p_low and v > 0:                   # both terms push out of the chamber
        assert float(mp2 + mc2) > float(mp + mc)


# ========================================= low pressure ======================================
GP = jax.jit(lowpressure.gear_pump_flow)


def test_gear_pump_linear_in_speed_at_zero_dp_and_hand_value():
    v_lpp, delta, mdot_c = 4e-6, 15e-6, 1e-3
    w = np.array([100.0, 200.0, 300.0, 400.0])
    q0 = np.array([float(GP(x, v_lpp, RHO, 0.0, delta, MU, 0.0)) for x in w])
    np.testing.assert_allclose(q0, RHO * v_lpp * w / (2 * np.pi), rtol=1e-13)   # proportional
    q = np.array([float(GP(x, v_lpp, RHO, 0.0, delta, MU, mdot_c)) for x in w])
    np.testing.assert_allclose(np.diff(q) / np.diff(w), RHO * v_lpp / (2 * np.pi), rtol=1e-8)
    # hand value at 1500 rpm (157.08 rad/s), Δp = 8 bar:
    # 840·4e-6·25 − 840·(15e-6)³·8e5/(12·3e-3) − 1e-3 = 0.084 − 6.3e-5 − 1e-3
    w1500 = 1500 * 2 * np.pi / 60
    ref = 840 * 4e-6 * 25 - 840 * (15e-6) ** 3 * 8e5 / (12 * 3e-3) - 1e-3
    assert float(GP(w1500, v_lpp, RHO, 8e5, delta, MU, mdot_c)) == pytest.approx(ref, rel=1e-9)
    # standstill: only the (physical) back-leak through the gaps remains, no constant term
    assert float(GP(0.0, v_lpp, RHO, 8e5, delta, MU, mdot_c)) == pytest.approx(
        -840 * (15e-6) ** 3 * 8e5 / (12 * 3e-3), rel=1e-12)
    g = jax.grad(lowpressure.gear_pump_flow, argnums=(0, 3))(0.0, v_lpp, RHO, 0.0, delta, MU,
                                                             mdot_c)
    assert all(np.isfinite(float(x)) for x in g)


@settings(max_examples=60, deadline=None)
@given(w=st.floats(0.0, 400.0), dp=st.floats(-2e5, 2e6))
def test_property_gear_pump_decreasing_in_dp_increasing_in_speed(w, dp):
    args = (4e-6, RHO)
    q = float(GP(w, *args, dp, 15e-6, MU, 1e-3))
    assert float(GP(w, *args, dp + 1e4, 15e-6, MU, 1e-3)) < q
    assert float(GP(w + 1.0, *args, dp, 15e-6, MU, 1e-3)) > q


# relief valve: 6 mm seat, A1 = A2 = 28.3 mm², preload 25.5 N → cracking Δp = 9.01 bar
A_RV, F0, K_RV, LMAX_RV, D_RV, W_RV = 28.3e-6, 25.5, 5e3, 2e-3, 6e-3, 1e-6
P_CRACK = F0 / A_RV           # Δp at which the lift becomes positive, Pa
RV_LIFT = jax.jit(lambda p1, p2: lowpressure.relief_valve_lift(
    p1, p2, A_RV, A_RV, F0, K_RV, LMAX_RV, W_RV))
RV_FLOW = jax.jit(lambda p1, p2: lowpressure.relief_valve_flow(
    p1, p2, A_RV, A_RV, F0, K_RV, LMAX_RV, D_RV, 0.65, RHO, W_RV))


def test_relief_valve_lift_hand_value_closed_and_stop():
    p2 = 1e5
    # Δp = crack + 1 bar: lift = 28.3e-6·1e5/5e3 = 0.566 mm (Hooke, massless, thesis (2.9))
    assert float(RV_LIFT(p2 + P_CRACK + 1e5, p2)) == pytest.approx(28.3e-6 * 1e5 / 5e3, rel=1e-9)
    # closed below cracking: lift and flow vanish
    for dp_below in (1e4, 1e5, 5e5):        # ≥ 57 smoothing widths of lift below cracking
        assert float(RV_LIFT(p2 + P_CRACK - dp_below, p2)) < 1e-12
        assert abs(float(RV_FLOW(p2 + P_CRACK - dp_below, p2))) < 1e-12
    assert float(RV_FLOW(p2, p2)) == 0.0
    # stop: Δp = crack + 10 bar → hard lift 5.66 mm, clipped to 2 mm
    assert float(RV_LIFT(p2 + P_CRACK + 1e6, p2)) == pytest.approx(LMAX_RV, rel=1e-12)
    # kink error of kernels.smooth.ramp: 3·width/16
    assert float(RV_LIFT(p2 + P_CRACK, p2)) == pytest.approx(3.0 * W_RV / 16.0, rel=1e-6)


@pytest.mark.parametrize("extra", [0.0, LMAX_RV * K_RV / A_RV])   # cracking point, stop
def test_relief_valve_gradients_finite_at_kinks(extra):
    p1 = 1e5 + P_CRACK + extra
    for fn in (RV_LIFT, RV_FLOW):
        g1, g2 = jax.grad(fn, argnums=(0, 1))(p1, 1e5)
        assert np.isfinite(float(g1)) and np.isfinite(float(g2))
        assert float(g1) > 0.0


def test_relief_valve_flow_hand_values():
    p2 = 1e5
    # small lift: area ≈ curtain π·d·lift (port blend error (4·lift/d)^6/6 ≈ 1e-7)
    p1 = p2 + P_CRACK + 2e4
    lift = A_RV * 2e4 / K_RV                      # 0.1132 mm
    ref = 0.65 * np.pi * D_RV * lift * np.sqrt(2 * RHO * (p1 - p2))
    assert float(RV_FLOW(p1, p2)) == pytest.approx(ref, rel=1e-5)
    # at the stop (2 mm > d/4 = 1.5 mm, curtain/port = 1.33): blended just below the port area
    p1 = p2 + P_CRACK + 2e6
    port = 0.65 * np.pi / 4 * D_RV**2 * np.sqrt(2 * RHO * (p1 - p2))
    curtain = 0.65 * np.pi * D_RV * LMAX_RV * np.sqrt(2 * RHO * (p1 - p2))
    r = curtain / port
    assert float(RV_FLOW(p1, p2)) == pytest.approx(curtain / (1 + r**6) ** (1 / 6), rel=1e-9)
    assert float(RV_FLOW(p1, p2)) < min(port, curtain)
    # large lift limit of the area law → port area
    big = float(lowpressure.relief_valve_area(1.0, D_RV))
    assert big == pytest.approx(np.pi / 4 * D_RV**2, rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(p1=st.floats(0.0, 3e6), p2=st.floats(0.0, 3e5))
def test_property_relief_valve(p1, p2):
    lift = float(RV_LIFT(p1, p2))
    assert 0.0 <= lift <= LMAX_RV
    assert float(RV_LIFT(p1 + 1e4, p2)) >= lift
    q = float(RV_FLOW(p1, p2))
    assert np.isfinite(q)
    if p1 >= p2:
        assert q >= 0.0
    assert float(RV_FLOW(p1 + 1e4, p2)) >= q


def test_fixed_orifice_air_bleed_hand_value_and_sign():
    # air bleed d = 0.65 mm, Cd = 0.6, 9 bar over atmosphere (xpi_default header: ≈ 8 g/s)
    q = float(lowpressure.fixed_orifice_flow(0.6, 0.65e-3, 830.0, 10.013e5, 1.013e5))
    ref = 0.6 * np.pi / 4 * (0.65e-3) ** 2 * np.sqrt(2 * 830 * 9e5)
    # smooth signed sqrt: relative deviation w²/(4Δp²) = 1e4/(4·8.1e11) = 3.1e-9
    assert q == pytest.approx(ref * (1 - 3.09e-9), rel=1e-10)
    assert q == pytest.approx(7.7e-3, rel=0.02)
    q_rev = float(lowpressure.fixed_orifice_flow(0.6, 0.65e-3, 830.0, 1.013e5, 10.013e5))
    assert q_rev == pytest.approx(-q, rel=1e-14)
    g = jax.grad(lowpressure.fixed_orifice_flow, argnums=3)(0.6, 0.65e-3, 830.0, 1e5, 1e5)
    assert np.isfinite(float(g)) and float(g) > 0


def test_filter_outlet_pressure_inverse_of_orifice_and_reverse_flow():
    ca, p_in = 40e-6, 1.5e5
    w = 100.0
    fop = jax.jit(functools.partial(lowpressure.filter_outlet_pressure, dp_width=w))
    mdot = 0.2
    # printed rearrangement p_out = p_in − ṁ²/(2ρ(CA)²) = 1.5e5 − 0.04/(2·840·1.6e-9)
    #                                                  = 1.5e5 − 14881 Pa
    hard = p_in - mdot**2 / (2 * RHO * ca**2)
    assert p_in - hard == pytest.approx(14881.0, rel=1e-4)
    p_out = float(fop(p_in, mdot, ca, RHO))
    # the smooth law deviates by ≈ w²/(2Δp) ≈ 0.34 Pa
    assert p_out == pytest.approx(hard, abs=w**2 / (p_in - hard))
    # exact inverse of the smooth orifice law with the same width, both flow directions
    for m in (-0.05, -1e-4, 0.0, 1e-4, 0.02, 0.05):
        po = float(fop(p_in, m, ca, RHO))
        back = float(orifice.mass_flow(1.0, ca, RHO, p_in, po, dp_width=w))
        assert back == pytest.approx(m, rel=1e-10, abs=1e-15)
        if m < 0:
            assert po > p_in            # reverse flow raises the outlet pressure
    g = jax.grad(lowpressure.filter_outlet_pressure, argnums=1)(p_in, 0.0, ca, RHO)
    assert np.isfinite(float(g)) and float(g) < 0


def test_venturi_default_is_fixed_restriction_and_optional_suction():
    args = (0.6, 0.3e-3, 830.0)
    p_after, p_tank = 3e5, 1.013e5
    base = float(lowpressure.fixed_orifice_flow(*args, p_after, p_tank))
    assert float(lowpressure.venturi_suction_flow(*args, p_after, p_tank, 8e-3)) == base
    with_suction = float(lowpressure.venturi_suction_flow(*args, p_after, p_tank, 8e-3,
                                                          suction_gain=0.1))
    assert with_suction == pytest.approx(base + 0.1 * 8e-3, rel=1e-12)
    # entrainment fades out as the volume approaches the floor pressure: never below it (and the
    # one-way restriction passes nothing below tank pressure)
    at_floor = float(lowpressure.venturi_suction_flow(*args, 1e3, p_tank, 8e-3, suction_gain=0.1))
    assert at_floor == 0.0
    g = jax.grad(lambda p: lowpressure.venturi_suction_flow(*args, p, p_tank, 8e-3,
                                                            suction_gain=0.1))(1e3)
    assert np.isfinite(float(g))


def test_venturi_is_one_way_below_tank_pressure():
    """Thesis 1.1.1: the venturi only sucks fuel out of the after-IMV volume. A gallery below tank
    pressure (a starved pump) gets no flow from the return line; above tank + dp_width the flow is
    exactly the two-way restriction (the signed sqrt of (2.6)); in between continuous and monotone."""
    cd, d, rho, p_tank, w = 0.6, 0.64e-3, 807.0, 1.013e5, 1e2
    vent = jax.jit(lambda p, one_way=True: lowpressure.venturi_suction_flow(cd, d, rho, p, p_tank,
                                                                            one_way=one_way), static_argnums=1)
    # hand value of (2.6) at 1 bar above the tank: 0.6·π/4·(0.64 mm)²·sqrt(2·807·1e5)
    # = 0.6 · 3.2170e-7 m² · 12 704 kg/(m²·s) = 2.4522 g/s (the signed sqrt's 100 Pa laminar
    # core moves it by (w/Δp)²/4 = 2.5e-7)
    hand = 0.6 * np.pi / 4 * (0.64e-3) ** 2 * np.sqrt(2 * 807.0 * 1e5)
    assert float(vent(p_tank + 1e5)) == pytest.approx(hand, rel=1e-6)
    assert hand == pytest.approx(2.4522e-3, rel=1e-4)
    for p in (1e3, 0.5e5, p_tank - 1.0, p_tank):         # gallery at or below tank pressure
        assert float(vent(p)) == 0.0
        assert float(vent(p, False)) <= 0.0                 # the old signed law: reverse flow
    assert float(vent(1e3, False)) == pytest.approx(-hand * np.sqrt((p_tank - 1e3) / 1e5), rel=1e-6)
    ps = p_tank + np.linspace(-2 * w, 3 * w, 501)
    m = np.array([float(vent(p)) for p in ps])
    assert np.all(np.diff(m) >= 0.0) and np.all(m >= 0.0)
    assert np.max(np.abs(np.diff(m))) < 0.02 * float(vent(p_tank + 3 * w))   # no jump at the kink
    beyond = ps > p_tank + w
    np.testing.assert_allclose(m[beyond], [float(vent(p, False)) for p in ps[beyond]], rtol=1e-14)
    g = jax.grad(lambda p: lowpressure.venturi_suction_flow(cd, d, rho, p, p_tank))
    assert float(g(p_tank - 1e4)) == 0.0 and float(g(p_tank + 1e5)) > 0.0


# ============================================== MDV ===========================================
P_TRIG, P_LIMP, BAND = 3.1e8, 1e8, 1e7
LATCH_RATE = jax.jit(lambda lat, p: mdv.latch_rate(lat, p, P_TRIG, 5e3, 1e6))
DUMP = jax.jit(lambda lat, p: mdv.dump_flow(lat, p, 1.013e5, P_LIMP, 1e-6, BAND, 0.7, 830.0))


def test_latch_rate_zero_below_trigger_positive_above():
    for p in (0.0, 1e8, 2.5e8, 3.0999e8, P_TRIG):
        assert float(LATCH_RATE(0.0, p)) == 0.0          # exactly: the MDV is off in normal runs
    assert float(LATCH_RATE(0.0, P_TRIG + 2e6)) == pytest.approx(5e3, rel=1e-12)
    assert float(LATCH_RATE(1.0, P_TRIG + 2e6)) == 0.0
    assert float(LATCH_RATE(0.5, 1e8)) > 0.0              # past self-hold: completes by itself
    no_hold = mdv.latch_rate(0.5, 1e8, P_TRIG, 5e3, 1e6, self_hold=None)
    assert float(no_hold) == 0.0
    for lat, p in ((0.0, P_TRIG), (0.0, P_TRIG + 1e6), (0.0, 2e8), (1.0, 3.2e8), (0.05, 1e8)):
        g = jax.grad(LATCH_RATE, argnums=(0, 1))(lat, p)
        assert all(np.isfinite(float(x)) for x in g)


def _simulate_rail(p0, mdot_in, t_end, dt=1e-5, latch0=0.0, k_bulk=1.6e9, volume=30e-6):
    """Explicit-Euler rail (dp/dt = K/(ρV)·(ṁ_in − ṁ_dump)) with the MDV latch state."""
    def step(state, _):
        p, lat = state
        dp = k_bulk / (830.0 * volume) * (mdot_in - DUMP(lat, p))
        return (p + dt * dp, lat + dt * LATCH_RATE(lat, p)), (p, lat)

    n = int(round(t_end / dt))
    _, (ps, lats) = jax.lax.scan(step, (jnp.asarray(p0), jnp.asarray(latch0)), None, length=n)
    return np.asarray(ps), np.asarray(lats)


def test_mdv_off_in_normal_run_trips_above_trigger_and_regulates_to_limp_home():
    # normal run: pressure held at 2500 bar, no net inflow → latch stays exactly 0, no dump flow
    ps, lats = _simulate_rail(2.5e8, 0.0, 0.02)
    assert np.all(lats == 0.0) and np.all(ps == 2.5e8)
    # runaway (stuck-open IMV, 30 g/s excess) from 2500 bar: pressure rises past 3100 bar, the
    # MDV trips and pulls the rail down to the limp-home band, where it stays
    mdot_in = 0.03
    ps, lats = _simulate_rail(2.5e8, mdot_in, 0.12)
    assert ps.max() > P_TRIG and ps.max() < P_TRIG + 5e6
    assert lats[-1] == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.diff(lats) >= 0.0)                    # the latch never decreases
    tail = ps[-2000:]
    assert np.all(tail > P_LIMP) and np.all(tail < P_LIMP + BAND)
    # equilibrium by hand: 0.7·1e-6·s(x)·sqrt(2·830·(p − p_tank)) = ṁ_in, s = smoothstep, bisection
    def dump_np(p):
        x = min(max((p - P_LIMP) / BAND, 0.0), 1.0)
        return 0.7 * 1e-6 * x * x * (3 - 2 * x) * math.sqrt(2 * 830 * (p - 1.013e5))
    lo, hi = P_LIMP, P_LIMP + BAND
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if dump_np(mid) < mdot_in else (lo, mid)
    assert ps[-1] == pytest.approx(lo, rel=1e-6)


def test_short_spike_trips_latch_fully_and_it_stays_after_pressure_falls():
    def run(latch0, pressure_of_t, n, dt=1e-5):
        step = jax.jit(lambda lat, p: lat + dt * LATCH_RATE(lat, p))
        ts = np.arange(n) * dt
        lat = jnp.asarray(latch0)
        lat_hist = []
        for p in pressure_of_t(ts):
            lat = step(lat, p)
            lat_hist.append(float(lat))
        return np.array(lat_hist)

    # 0.2 ms above trigger, then 1000 bar for 5 ms
    prof = lambda ts: np.where(ts < 2e-4, P_TRIG + 5e6, 1e8)  # noqa: E731
    hist = run(0.0, prof, 520)
    assert hist[19] > 0.05 and hist[19] < 0.9             # partly moved during the spike
    assert hist[-1] == pytest.approx(1.0, abs=1e-6)        # ...and completed afterwards
    assert np.all(np.diff(hist) >= 0.0)
    # never above trigger → stays exactly 0
    hist0 = run(0.0, lambda ts: np.full_like(ts, 3.0e8), 50)
    assert np.all(hist0 == 0.0)


def test_dump_flow_zero_when_unlatched_or_below_limp_and_monotone():
    for p in (5e7, 1e8, 2e8, 3.2e8):
        assert float(DUMP(0.0, p)) == 0.0
    for p in (1e6, 5e7, P_LIMP):
        assert float(DUMP(1.0, p)) == 0.0
    # fully open hand value at 1150 bar: 0.7·1e-6·sqrt(2·830·(1.15e8 − 1.013e5)) = 0.3057 kg/s;
    # smooth signed sqrt (dp_width 1e5 Pa) is low by w²/(4Δp²) = 1.9e-7
    hand = 0.7e-6 * math.sqrt(2 * 830 * (1.15e8 - 1.013e5))
    assert float(DUMP(1.0, 1.15e8)) == pytest.approx(hand * (1 - 1.894e-7), rel=1e-9)
    ps = np.linspace(0.9e8, 1.3e8, 41)
    q = np.array([float(DUMP(1.0, p)) for p in ps])
    assert np.all(np.diff(q) >= 0.0) and q[-1] > 0.0
    for lat, p in ((0.0, 2e8), (1.0, P_LIMP), (0.0, P_LIMP), (1.0, P_LIMP + BAND)):
        g = jax.grad(DUMP, argnums=(0, 1))(lat, p)
        assert all(np.isfinite(float(x)) for x in g)
    assert float(jax.grad(DUMP, argnums=0)(0.0, 2e8)) > 0.0


@settings(max_examples=60, deadline=None)
@given(lat=st.floats(0.0, 1.0), p=st.floats(0.0, 3.5e8))
def test_property_mdv_rates_and_flows(lat, p):
    r = float(LATCH_RATE(lat, p))
    assert np.isfinite(r) and r >= 0.0
    q = float(DUMP(lat, p))
    assert np.isfinite(q) and q >= 0.0
    assert float(DUMP(lat, p + 1e5)) >= q


def test_kernels_broadcast_over_arrays_and_vmap():
    p = jnp.linspace(1e5, 3e8, 7)
    v = jnp.linspace(-3.0, 3.0, 7)
    batched = LEAK["compliant"](p, 3e5, v, 5e-3, 0.0, DELTA0)
    looped = np.array([float(LEAK["compliant"](float(a), 3e5, float(b), 5e-3, 0.0, DELTA0))
                       for a, b in zip(p, v)])
    np.testing.assert_allclose(np.asarray(batched), looped, rtol=1e-13)
    vm = jax.vmap(LEAK["compliant"], in_axes=(0, None, 0, None, None, None))(p, 3e5, v, 5e-3, 0.0,
                                                                           DELTA0)
    np.testing.assert_allclose(np.asarray(vm), looped, rtol=1e-13)
    assert RV_FLOW(jnp.linspace(0.0, 2e6, 5), 1e5).shape == (5,)
    assert DUMP(jnp.array([0.0, 1.0]), jnp.array([2e8, 2e8])).shape == (2,)
    assert LATCH_RATE(jnp.zeros(3), jnp.array([1e8, 3.2e8, 3.3e8])).shape == (3,)


def test_gap_viscosity_is_the_reynolds_mean_of_a_barus_fluid():
    """(2.33)'s Poiseuille term over a gap whose viscosity follows Barus, μ = μ0·exp(α(p − p0)): the
    steady flux is δ³/(12 L)·∫dp/μ, so μ_eff = Δp/∫dp/μ = μ0·αΔp/(1 − e^(−αΔp)) — by hand 2.157 μ0 at
    αΔp = 1.8 (1500 bar, α = 1.2e-8 1/Pa); the arithmetic mean (1 + e^1.8)/2 = 3.525 μ0 is 63 % high."""
    mu0, alpha = 2.6e-3, 1.2e-8
    mu = lambda p: mu0 * np.exp(alpha * p)  # noqa: E731
    dp = 1.5e8
    got = float(leakage.gap_viscosity(mu(dp), mu0))
    assert got == pytest.approx(mu0 * 1.8 / (1 - np.exp(-1.8)), rel=1e-12)
    assert got / mu0 == pytest.approx(2.157, abs=1e-3)
    # against a numerical ∫dp/μ (trapezoid on 20 001 nodes)
    ps = np.linspace(0.0, dp, 20001)
    integral = np.sum(0.5 * (1 / mu(ps[1:]) + 1 / mu(ps[:-1])) * np.diff(ps))
    assert got == pytest.approx(dp / integral, rel=1e-7)
    # symmetric, between its arguments, the arithmetic mean in the limit of equal ends, finite gradients there
    assert float(leakage.gap_viscosity(mu0, mu(dp))) == pytest.approx(got, rel=1e-14)
    assert mu0 < got < mu(dp)
    for eps in (0.0, 1e-9, 1e-5, 2e-3):
        a, b = mu0 * (1 + eps), mu0
        assert float(leakage.gap_viscosity(a, b)) == pytest.approx(0.5 * (a + b), rel=max(eps * eps / 6, 1e-15))
    g = jax.grad(lambda a: leakage.gap_viscosity(a, mu0))
    assert float(g(mu0)) == pytest.approx(0.5, rel=1e-12) and np.isfinite(float(g(mu(dp))))
