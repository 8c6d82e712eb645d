"""Tests of the hydraulic-valve kernels: orifice (thesis 2.4, (2.6), (2.14)–(2.15)), contact
((2.12) and text), ICV ((2.10)–(2.16)) and OCV ((2.17)–(2.29)).

Reference values are computed independently with ``math``/``numpy`` from the PRINTED equations
(not from the kernels' rearranged forms), plus a brute-force geometric minimisation of the OCV
flow sections that does not use the thesis' tan β formula at all.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cyclerail.kernels import contact, icv, ocv, orifice

BAR = 1e5
RHO = 830.0  # kg/m³, ISO 4113-like
MU = 2.2e-3  # Pa·s (ν ≈ 2.65 mm²/s)
CD_MAX = 0.7
LAM_CRIT = 100.0
P_VAP = 2e3  # Pa

# representative ICV: bore 4 mm, rod 1.5 mm, lift ≲ 0.3 mm
ICV_D, ICV_ROD = 4e-3, 1.5e-3
# representative OCV: bore 3.5 mm, seat contact 4.5 mm, poppet 6 mm, α = 40°, σ = 38°
OCV_D, OCV_DC, OCV_DP = 3.5e-3, 4.5e-3, 6e-3
OCV_A, OCV_S = math.radians(40.0), math.radians(38.0)
LIFT_SET = 0.1e-3

GEOMS = [  # (D_bore, D_cone, α°, σ°): both sides of tan²α = 1/2 (35.26°)
    (3.5e-3, 4.5e-3, 40.0, 38.0),
    (3.0e-3, 4.0e-3, 30.0, 29.0),
    (4.0e-3, 5.0e-3, 45.0, 44.0),
    (3.5e-3, 5.0e-3, 35.0, 32.0),
    (3.2e-3, 4.2e-3, 45.0, 42.0),
]


def _finite(x):
    return bool(np.all(np.isfinite(np.asarray(x))))


# jitted once (eager optimistix / many small ops are slow on CPU)
_crit = jax.jit(ocv.critical_lift)
_a1 = jax.jit(ocv.area_a1)
_a2 = jax.jit(ocv.area_a2)
_garea = jax.jit(ocv.geometric_area)
_garea_grad = jax.jit(jax.vmap(jax.grad(ocv.geometric_area), in_axes=(0, None, None, None, None)))


# ----------------------------------------------------------------------------------------------
# printed-formula references (plain math)
# ----------------------------------------------------------------------------------------------


def ref_s0(dc, d, a, s):  # (2.22)
    return (dc - d) * math.cos(a) / (2.0 * math.tan(s)) * (math.tan(a) - math.tan(s))


def ref_a1(lift, d, a, s0):  # (2.19)–(2.21), literally
    h = lift * math.sin(a) + s0
    m1 = 0.25 * (d * math.sin(a) / h * (1.0 / math.tan(a) ** 2 + 1.0) - 1.0 / math.tan(a))
    tb = m1 - math.sqrt(m1 * m1 - 0.5)
    cb = 1.0 / math.sqrt(1.0 + tb * tb)
    return math.pi * d * h / cb * (1.0 - h / d * (math.cos(a) + math.sin(a) * tb))


def ref_a2(lift, dc, s):  # (2.23)–(2.25), literally
    m2 = 0.25 * (dc / lift * (1.0 + 1.0 / math.tan(s) ** 2) + 1.0 / math.tan(s))
    tb = m2 - math.sqrt(m2 * m2 - 0.5)
    cb = 1.0 / math.sqrt(1.0 + tb * tb)
    h = lift * math.sin(s)
    return math.pi * dc * h / cb * (1.0 + h / dc * (math.cos(s) - math.sin(s) * tb))


def brute_a1(lift, d, dc, a, s, n=400001):
    """Smallest frustum between the bore-edge circle and the lifted lower poppet cone."""
    e_r, e_z = d / 2, -(dc - d) / (2 * math.tan(s))  # bore edge = bottom of the seat cone
    u = np.linspace(0.0, dc / (2 * math.sin(a)), n)  # along the poppet cone from its edge to tip
    q_r, q_z = dc / 2 - u * math.sin(a), lift - u * math.cos(a)
    return float(np.min(np.pi * (e_r + q_r) * np.hypot(q_r - e_r, q_z - e_z)))


def brute_a2(lift, dc, s, n=400001):
    """Smallest frustum between the lifted poppet-edge circle and the seat cone."""
    u = np.linspace(-dc / 2, dc / 2, n)  # along the seat through the contact point
    q_r, q_z = dc / 2 + u * math.sin(s), u * math.cos(s)
    return float(np.min(np.pi * (dc / 2 + q_r) * np.hypot(q_r - dc / 2, q_z - lift)))


# ----------------------------------------------------------------------------------------------
# orifice
# ----------------------------------------------------------------------------------------------


def test_flow_number_and_cd_hand_values():
    d_h, dp = 4e-4, 50 * BAR
    lam = 4e-4 / 2.2e-3 * math.sqrt(2 * 830.0 * 5e6)  # ≈ 1.657e4
    assert float(orifice.flow_number(d_h, RHO, MU, dp)) == pytest.approx(lam, rel=1e-13)
    assert float(orifice.flow_number(d_h, RHO, MU, -dp)) == pytest.approx(lam, rel=1e-13)
    assert float(orifice.flow_number(d_h, RHO, MU, 0.0)) == 0.0
    g = jax.grad(orifice.flow_number, argnums=3)(d_h, RHO, MU, 0.0)
    assert _finite(g)
    cd = orifice.discharge_coefficient(30.0, 0.7, 100.0)
    assert float(cd) == pytest.approx(0.7 * math.tanh(0.6), rel=1e-14)
    assert float(orifice.discharge_coefficient(1e5, 0.7, 100.0)) == pytest.approx(0.7, rel=1e-14)


def test_mass_flow_fixed_cd():
    cd, area = 0.6, 1e-6
    dp = 10 * BAR
    ref = cd * area * math.sqrt(2 * 830.0 * dp)  # (2.6): ≈ 2.4445e-2 kg/s
    m = float(orifice.mass_flow(cd, area, RHO, 11 * BAR, 1 * BAR))
    assert m == pytest.approx(ref, rel=1e-6)  # laminar core 1e3 Pa: rel. error ~ w²/4Δp² = 2.5e-7
    # exact zero, odd symmetry, finite slope at Δp = 0
    assert float(orifice.mass_flow(cd, area, RHO, 5 * BAR, 5 * BAR)) == 0.0
    assert float(orifice.mass_flow(cd, area, RHO, 1 * BAR, 11 * BAR)) == pytest.approx(-m, rel=1e-14)
    g = jax.grad(orifice.mass_flow, argnums=(3, 4))(cd, area, RHO, 5 * BAR, 5 * BAR)
    assert _finite(g) and float(g[0]) > 0 and float(g[0]) == pytest.approx(-float(g[1]))
    # laminar core: slope at 0 is C A sqrt(2ρ)/sqrt(w)
    assert float(g[0]) == pytest.approx(cd * area * math.sqrt(2 * RHO) / math.sqrt(1e3), rel=1e-12)


def test_mass_flow_choked_at_vapor_pressure():
    cd, area, pv = 0.6, 1e-6, 5e4
    f = jax.jit(lambda pu, pd: orifice.mass_flow(cd, area, RHO, pu, pd, p_vapor=pv))
    # once downstream is below vapor pressure, lowering it further does not increase the flow
    m1, m2 = float(f(10 * BAR, 0.1e4)), float(f(10 * BAR, -1e5))
    m_vap = float(orifice.mass_flow(cd, area, RHO, 10 * BAR, pv))
    assert m1 == pytest.approx(m_vap, rel=1e-6) and m2 == pytest.approx(m_vap, rel=1e-9)
    # downstream well above p_vapor: unaffected
    assert float(f(10 * BAR, 3 * BAR)) == pytest.approx(
        float(orifice.mass_flow(cd, area, RHO, 10 * BAR, 3 * BAR)), rel=1e-12
    )
    # reverse flow: the (now receiving) upstream side clamps, and the kernel stays odd
    assert float(f(0.0, 10 * BAR)) == pytest.approx(-m_vap, rel=1e-6)
    assert float(f(0.0, 10 * BAR)) == pytest.approx(-float(f(10 * BAR, 0.0)), rel=1e-14)


def test_flow_number_mass_flow_hand_value_and_limits():
    area, d_h, dp = 2e-6, 3e-5, 20 * BAR
    lam = d_h / MU * math.sqrt(2 * RHO * dp)
    cd = CD_MAX * math.tanh(2 * lam / LAM_CRIT)
    ref = cd * area * math.sqrt(2 * RHO * dp)
    f = orifice.flow_number_mass_flow
    m = float(f(area, d_h, RHO, MU, 21 * BAR, 1 * BAR, CD_MAX, LAM_CRIT))
    assert m == pytest.approx(ref, rel=1e-12)
    assert float(f(area, d_h, RHO, MU, 1 * BAR, 21 * BAR, CD_MAX, LAM_CRIT)) == pytest.approx(-ref)
    # turbulent limit: Cd → Cd_max
    big = float(f(area, 1e-3, RHO, MU, 2000 * BAR, 1 * BAR, CD_MAX, LAM_CRIT))
    assert big == pytest.approx(CD_MAX * area * math.sqrt(2 * RHO * 1999 * BAR), rel=1e-12)


def test_flow_number_mass_flow_linear_and_smooth_at_zero_dp():
    area, d_h = 2e-6, 3e-5
    f = jax.jit(lambda dp: orifice.flow_number_mass_flow(area, d_h, RHO, MU, 1e6 + dp, 1e6, CD_MAX, LAM_CRIT))
    slope_ref = 4 * RHO * CD_MAX * area * d_h / (MU * LAM_CRIT)  # laminar limit of tanh·sqrt
    assert float(f(0.0)) == 0.0
    g0 = float(jax.grad(f)(0.0))
    assert g0 == pytest.approx(slope_ref, rel=1e-12)
    for dp in (1e-6, 1e-2, 1.0):  # ∝ Δp near 0 (relative correction ∝ |Δp|)
        assert float(f(dp)) / dp == pytest.approx(slope_ref, rel=1e-4)
        assert float(f(-dp)) == pytest.approx(-float(f(dp)), rel=1e-14)
    # C¹: the derivative is continuous through 0
    assert float(jax.grad(f)(1e-3)) == pytest.approx(g0, rel=1e-3)
    assert float(jax.grad(f)(-1e-3)) == pytest.approx(g0, rel=1e-3)


def test_flow_number_mass_flow_degenerate_geometry_no_nan():
    f = orifice.flow_number_mass_flow
    for area, d_h, dp in [(0.0, 0.0, 0.0), (0.0, 1e-4, 100 * BAR), (1e-6, 0.0, 100 * BAR), (0.0, 0.0, -5.0)]:
        val = f(area, d_h, RHO, MU, 1e6 + dp, 1e6, CD_MAX, LAM_CRIT)
        assert float(val) == 0.0
        grads = jax.grad(f, argnums=(0, 1, 4, 5))(area, d_h, RHO, MU, 1e6 + dp, 1e6, CD_MAX, LAM_CRIT)
        assert _finite(grads)


def test_pressure_drop_inverts_mass_flow():
    cd, area = 0.6, 1.5e-6
    for mdot in (-0.03, -1e-5, 0.0, 2e-6, 0.02):
        dp_hard = float(orifice.pressure_drop(mdot, cd, area, RHO))
        assert dp_hard == pytest.approx(mdot * abs(mdot) / (2 * RHO * (cd * area) ** 2), rel=1e-13, abs=1e-12)
        dp = orifice.pressure_drop(mdot, cd, area, RHO, dp_width=1e3)
        back = float(orifice.mass_flow(cd, area, RHO, 5e5 + dp, 5e5, dp_width=1e3))
        assert back == pytest.approx(mdot, rel=1e-10, abs=1e-16)
    assert _finite(jax.grad(orifice.pressure_drop)(0.0, cd, area, RHO))
    assert _finite(jax.grad(lambda m: orifice.pressure_drop(m, cd, area, RHO, dp_width=1e3))(0.0))


# ----------------------------------------------------------------------------------------------
# contact
# ----------------------------------------------------------------------------------------------

K, XMAX, C_D, ZONE = 5e8, 2e-6, 150.0, 5e-6


def test_contact_stiffness_values():
    assert float(contact.contact_stiffness(0.5 * XMAX, K, XMAX)) == pytest.approx(0.5 * K)  # s²(3−2s)=¼·2
    assert float(contact.contact_stiffness(0.25 * XMAX, K, XMAX)) == pytest.approx(K * 0.0625 * 2.5)
    for x in (XMAX, 1.5 * XMAX, 10 * XMAX):
        assert float(contact.contact_stiffness(x, K, XMAX)) == pytest.approx(K, rel=1e-15)
    for x in (0.0, -1e-9, -1e-3):
        assert float(contact.contact_stiffness(x, K, XMAX)) == 0.0
        assert float(contact.contact_force(x, -0.3, K, XMAX, C_D, ZONE)) == 0.0  # separating
    # separated beyond the damping zone: no force at all, even when approaching fast
    assert float(contact.contact_force(-1.01 * ZONE, 5.0, K, XMAX, C_D, ZONE)) == 0.0
    # full contact: k x (+ c ẋ when approaching)
    x = 3 * XMAX
    assert float(contact.contact_force(x, 0.0, K, XMAX, C_D, ZONE)) == pytest.approx(K * x)
    assert float(contact.contact_force(x, 0.2, K, XMAX, C_D, ZONE)) == pytest.approx(K * x + C_D * 0.2)
    assert float(contact.contact_force(x, -0.2, K, XMAX, C_D, ZONE)) == pytest.approx(K * x)
    assert float(contact.critical_damping(4e8, 1e-3)) == pytest.approx(2 * math.sqrt(4e5))


def test_contact_spring_c1_and_energy():
    fs = jax.jit(jax.vmap(jax.grad(lambda x: contact.spring_force(x, K, XMAX))))
    e = jax.jit(jax.vmap(jax.grad(lambda x: contact.elastic_energy(x, K, XMAX))))
    eps = 1e-6 * XMAX
    xs = jnp.array([-eps, 0.0, eps, XMAX - eps, XMAX, XMAX + eps])
    g = np.asarray(fs(xs))
    assert _finite(g)
    assert g[0] == 0.0 and abs(g[1]) < 1e-20 * K and g[2] == pytest.approx(0.0, abs=1e-4 * K)
    assert g[3] == pytest.approx(K, rel=1e-5) and g[5] == pytest.approx(K, rel=1e-12)  # C¹ at x_max
    # dE/dx = spring force, E(x_max) = 0.35 k x_max²
    xx = jnp.linspace(-XMAX, 3 * XMAX, 41)
    np.testing.assert_allclose(e(xx), contact.spring_force(xx, K, XMAX), rtol=1e-12, atol=1e-9)
    assert float(contact.elastic_energy(XMAX, K, XMAX)) == pytest.approx(0.35 * K * XMAX**2)
    # gradients of the full force at the switching points
    gf = jax.grad(contact.contact_force, argnums=(0, 1))
    for x, v in [(0.0, 0.0), (XMAX, 0.0), (-ZONE, 0.1), (0.0, 0.1), (XMAX, -0.1)]:
        assert _finite(gf(x, v, K, XMAX, C_D, ZONE))
        assert _finite(jax.grad(contact.contact_force, argnums=(0, 1))(x, v, K, XMAX, C_D, ZONE, 1e-3))


def test_contact_force_continuous():
    f = jax.jit(contact.contact_force)
    for x0 in (-ZONE, 0.0, XMAX):
        for v0 in (-0.1, 0.0, 0.1):
            f0 = float(f(x0, v0, K, XMAX, C_D, ZONE))
            for dx, dv in [(1e-12, 0), (-1e-12, 0), (0, 1e-9), (0, -1e-9)]:
                assert abs(float(f(x0 + dx, v0 + dv, K, XMAX, C_D, ZONE)) - f0) < 1e-2
    # damping ramps in over the approach zone: half way → smoothstep(0.5) = 0.5
    assert float(f(-0.5 * ZONE, 1.0, K, XMAX, C_D, ZONE)) == pytest.approx(0.5 * C_D)


_contact_jit = jax.jit(contact.contact_force)


@settings(max_examples=80, deadline=None)
@given(
    x=st.floats(-3 * ZONE, 20 * XMAX),
    v=st.floats(-10.0, 10.0),
    c=st.floats(0.0, 1e3),
)
def test_contact_never_pulls(x, v, c):
    f = float(_contact_jit(x, v, K, XMAX, c, ZONE))
    assert math.isfinite(f) and f >= 0.0
    if v <= 0.0:  # separating (or at rest): pure spring
        assert f == pytest.approx(float(contact.spring_force(x, K, XMAX)), rel=1e-14, abs=0.0)


# ----------------------------------------------------------------------------------------------
# ICV
# ----------------------------------------------------------------------------------------------


def test_icv_force_and_areas_hand_values():
    p1, p2 = 8 * BAR, 3 * BAR
    ref = 8e5 * math.pi * (4e-3**2 - 1.5e-3**2) / 4 - 3e5 * math.pi * 4e-3**2 / 4  # (2.11)
    assert float(icv.pressure_force(p1, p2, ICV_D, ICV_ROD)) == pytest.approx(ref, rel=1e-14)
    # equal pressures: the rod area closes
    assert float(icv.pressure_force(5e5, 5e5, ICV_D, ICV_ROD)) == pytest.approx(-5e5 * math.pi * 1.5e-3**2 / 4)
    lc = (4e-3**2 - 1.5e-3**2) / (4 * 4e-3)  # (2.13): 0.859375 mm
    assert float(icv.critical_lift(ICV_D, ICV_ROD)) == pytest.approx(lc, rel=1e-14)
    at = math.pi * (4e-3**2 - 1.5e-3**2) / 4
    assert float(icv.curtain_area(lc, ICV_D)) == pytest.approx(at, rel=1e-14)
    assert float(icv.hydraulic_diameter(0.2e-3)) == pytest.approx(0.4e-3, rel=1e-14)
    # below the critical lift: curtain; above: throat (within the smoothing)
    for lift in (1e-6, 0.1e-3, 0.3e-3, 0.5 * lc, 0.95 * lc):
        assert float(icv.geometric_area(lift, ICV_D, ICV_ROD)) == pytest.approx(math.pi * ICV_D * lift, rel=1e-12)
    for lift in (1.05 * lc, 2 * lc, 10e-3):
        assert float(icv.geometric_area(lift, ICV_D, ICV_ROD)) == pytest.approx(at, rel=1e-12)
    # tie at lift_crit: below the hard min by at most π D w ln2
    a_c = float(icv.geometric_area(lc, ICV_D, ICV_ROD))
    assert at - math.pi * ICV_D * icv.LIFT_WIDTH * math.log(2) * 1.0001 <= a_c <= at
    # closed valve: exactly zero area, no leakage
    for lift in (0.0, -1e-6):
        assert float(icv.geometric_area(lift, ICV_D, ICV_ROD)) == 0.0
        assert float(icv.mass_flow(lift, 8 * BAR, 1 * BAR, RHO, MU, ICV_D, ICV_ROD, CD_MAX, LAM_CRIT)) == 0.0


def test_icv_mass_flow_hand_value_symmetry_choking():
    lift, p1, p2 = 0.25e-3, 6 * BAR, 4 * BAR
    a = math.pi * ICV_D * lift
    lam = 2 * lift / MU * math.sqrt(2 * RHO * 2e5)
    ref = CD_MAX * math.tanh(2 * lam / LAM_CRIT) * a * math.sqrt(2 * RHO * 2e5)
    args = (RHO, MU, ICV_D, ICV_ROD, CD_MAX, LAM_CRIT)
    m = float(icv.mass_flow(lift, p1, p2, *args))
    assert m == pytest.approx(ref, rel=1e-9)
    assert float(icv.mass_flow(lift, p2, p1, *args)) == pytest.approx(-m, rel=1e-14)
    assert float(icv.mass_flow(lift, p1, p1, *args)) == 0.0
    # cavitating chamber: flow stops growing once p2 < p_vapor
    m_v = float(icv.mass_flow(lift, p1, P_VAP, *args))
    for p in (0.5 * P_VAP - 1e4, -1e5):
        assert float(icv.mass_flow(lift, p1, p, *args, P_VAP)) == pytest.approx(m_v, rel=1e-6)


def test_icv_gradients_at_switching_points():
    args = (RHO, MU, ICV_D, ICV_ROD, CD_MAX, LAM_CRIT, P_VAP)
    g = jax.grad(icv.mass_flow, argnums=(0, 1, 2))
    for lift, p1, p2 in [(0.0, 6e5, 4e5), (0.0, 5e5, 5e5), (0.2e-3, 5e5, 5e5), (-1e-6, 5e5, 1e5),
                         (float(icv.critical_lift(ICV_D, ICV_ROD)), 5e5, 1e5), (0.2e-3, 5e5, P_VAP)]:
        assert _finite(g(lift, p1, p2, *args))
    ga = jax.grad(icv.geometric_area, argnums=(0, 1, 2))
    for lift in (0.0, 1e-7, float(icv.critical_lift(ICV_D, ICV_ROD))):
        assert _finite(ga(lift, ICV_D, ICV_ROD))
    assert float(jax.grad(icv.geometric_area)(0.0, ICV_D, ICV_ROD)) == 0.0  # C¹ start
    assert float(jax.grad(icv.geometric_area)(1e-4, ICV_D, ICV_ROD)) == pytest.approx(math.pi * ICV_D)


# ----------------------------------------------------------------------------------------------
# OCV
# ----------------------------------------------------------------------------------------------


def test_ocv_printed_formulas_hand_values():
    s0 = ref_s0(OCV_DC, OCV_D, OCV_A, OCV_S)  # ≈ 28.34 µm
    assert float(ocv.seat_offset(OCV_DC, OCV_D, OCV_A, OCV_S)) == pytest.approx(s0, rel=1e-13)
    assert float(ocv.throat_area(OCV_D)) == pytest.approx(math.pi * OCV_D**2 / 4, rel=1e-15)
    for lift in (1e-6, 0.1e-3, 0.3e-3, 0.5e-3, 1.5e-3):
        assert float(ocv.area_a1(lift, OCV_D, OCV_A, s0)) == pytest.approx(ref_a1(lift, OCV_D, OCV_A, s0), rel=1e-12)
        assert float(ocv.area_a2(lift, OCV_DC, OCV_S)) == pytest.approx(ref_a2(lift, OCV_DC, OCV_S), rel=1e-10)
    assert float(ocv.hydraulic_diameter(0.3e-3, OCV_A)) == pytest.approx(2 * 0.3e-3 * math.sin(OCV_A))
    # q (2.28) and force (2.27), first (unreduced) line of (2.27)
    lift, p1, p2 = 0.05e-3, 1800 * BAR, 1500 * BAR
    q = 1 - math.exp(-3 * 2 * lift / LIFT_SET)
    assert float(ocv.q_factor(lift, LIFT_SET)) == pytest.approx(q, rel=1e-14)
    ann = (OCV_DP**2 - OCV_DC**2) / 4 * math.pi
    ref_f = p1 * OCV_DC**2 / 4 * math.pi + (p1 + p2) / 2 * ann * q - p2 * OCV_DC**2 / 4 * math.pi - p2 * ann * q
    assert float(ocv.pressure_force(p1, p2, lift, OCV_DC, OCV_DP, LIFT_SET)) == pytest.approx(ref_f, rel=1e-12)
    assert float(ocv.q_factor(0.0, LIFT_SET)) == 0.0 and float(ocv.q_factor(-1e-6, LIFT_SET)) == 0.0


def test_ocv_opening_pressure_balances_spring():
    f_spring = 40.0  # N
    p_open = float(ocv.opening_pressure(f_spring, OCV_DC, OCV_DP))
    assert p_open == pytest.approx(8 * 40.0 / ((OCV_DC**2 + OCV_DP**2) * math.pi), rel=1e-14)
    big = 100 * LIFT_SET  # q = 1 to machine precision
    f = float(ocv.pressure_force(1500 * BAR + p_open, 1500 * BAR, big, OCV_DC, OCV_DP, LIFT_SET))
    assert f == pytest.approx(f_spring, rel=1e-9)
    q = 0.4
    p_q = float(ocv.opening_pressure(f_spring, OCV_DC, OCV_DP, q=q))
    lift_q = -LIFT_SET / 6 * math.log(1 - q)
    assert float(ocv.pressure_force(p_q, 0.0, lift_q, OCV_DC, OCV_DP, LIFT_SET)) == pytest.approx(f_spring, rel=1e-12)


@pytest.mark.parametrize("lift", [0.02e-3, 0.2e-3, 0.6e-3, 1.5e-3])
def test_ocv_sections_are_minimal_frusta(lift):
    """Independent geometry: minimise the frustum area over all sections between edge and cone."""
    s0 = ref_s0(OCV_DC, OCV_D, OCV_A, OCV_S)
    assert float(ocv.area_a1(lift, OCV_D, OCV_A, s0)) == pytest.approx(brute_a1(lift, OCV_D, OCV_DC, OCV_A, OCV_S), rel=1e-8)
    assert float(ocv.area_a2(lift, OCV_DC, OCV_S)) == pytest.approx(brute_a2(lift, OCV_DC, OCV_S), rel=1e-8)


def test_ocv_a1_peak_is_the_throat():
    """For tan²α ≤ ½ the A1 section peaks at h = D cos α/2 with exactly the bore disc area."""
    for deg in (20.0, 30.0, 35.0):
        a = math.radians(deg)
        lift = OCV_D * math.cos(a) / 2 / math.sin(a)  # s0 = 0
        assert ref_a1(lift, OCV_D, a, 0.0) == pytest.approx(math.pi * OCV_D**2 / 4, rel=1e-12)
        assert float(ocv.area_a1(lift, OCV_D, a, 0.0)) == pytest.approx(math.pi * OCV_D**2 / 4, rel=1e-12)
        assert ref_a1(0.98 * lift, OCV_D, a, 0.0) < math.pi * OCV_D**2 / 4


@pytest.mark.parametrize("geom", GEOMS)
def test_ocv_area_limits_and_saturation(geom):
    d, dc, ad, sd = geom
    a, s = math.radians(ad), math.radians(sd)
    at = math.pi * d * d / 4
    s0 = ocv.seat_offset(dc, d, a, s)
    lc = float(_crit(d, dc, a, s))
    assert 0.5e-3 < lc < 5e-3
    hard = min(float(_a1(lc, d, a, s0)), float(_a2(lc, dc, s)))
    assert hard == pytest.approx(at, rel=1e-8)
    # closed at lift 0 (A2(0) = 0), A1(0) = the seated-gap section > 0
    assert float(_a2(0.0, dc, s)) == 0.0 and float(_garea(0.0, d, dc, a, s)) == 0.0
    assert float(_a1(0.0, d, a, s0)) > 0.0
    # saturation at the throat beyond the critical lift, up to absurd lifts; ≤ throat everywhere
    lifts = jnp.concatenate([jnp.linspace(0.0, 0.99 * lc, 300), jnp.linspace(1.02 * lc, 30e-3, 300)])
    area = np.asarray(_garea(lifts, d, dc, a, s))
    assert _finite(area) and np.all(area <= at) and np.all(area >= 0)
    np.testing.assert_allclose(area[300:], at, rtol=1e-12)
    assert np.all(area[:300] < at)
    # A1, A2 continuous and increasing over 0..30 mm (incl. their domain edges)
    fine = jnp.linspace(0.0, 30e-3, 200001)
    for arr in (_a1(fine, d, a, s0), _a2(fine, dc, s)):
        arr = np.asarray(arr)
        assert _finite(arr) and np.all(np.diff(arr) >= 0.0)
        assert np.max(np.abs(np.diff(arr))) < 1e-2 * at  # no jumps (step 1.5e-7 m)
    ga = _garea_grad(fine[::100], d, dc, a, s)
    assert _finite(ga) and np.all(np.asarray(ga) >= 0.0)


def test_ocv_continuation_is_c1_at_domain_edges():
    d, dc, a, s = OCV_D, OCV_DC, OCV_A, OCV_S
    s0 = float(ocv.seat_offset(dc, d, a, s))
    h_end1 = float(ocv._h_end_a1(d, a))
    l1 = (h_end1 - s0) / math.sin(a)
    h_dom2 = float(ocv._h_dom(dc, math.cos(s), math.sin(s)))
    l2 = h_dom2 / math.sin(s)
    g1 = jax.grad(ocv.area_a1)
    g2 = jax.grad(ocv.area_a2)
    for lift, fn, gfn, args in [(l1, ocv.area_a1, g1, (d, a, s0)), (l2, ocv.area_a2, g2, (dc, s))]:
        eps = 1e-9 * lift
        lo, mid, hi = (float(fn(lift + k * eps, *args)) for k in (-1, 0, 1))
        assert abs(hi - lo) < 1e-6 * mid
        # C¹: slopes just below and just above the switch agree (the continuation ramp adds
        # curvature only over `width`, so probe within 1e-12·lift of the switch)
        glo, ghi = float(gfn(lift - 1e-3 * eps, *args)), float(gfn(lift + 1e-3 * eps, *args))
        assert _finite([glo, ghi]) and glo > 0 and ghi == pytest.approx(glo, rel=1e-5)
        # and the slope keeps growing to the curtain-like π·D·sin over the ramp width
        assert float(gfn(lift + 1e-6, *args)) > glo


def test_ocv_mass_flow_values_and_gradients():
    args = (RHO, MU, OCV_D, OCV_DC, OCV_A, OCV_S, CD_MAX, LAM_CRIT)
    lift, p1, p2 = 0.2e-3, 1700 * BAR, 1500 * BAR
    s0 = ref_s0(OCV_DC, OCV_D, OCV_A, OCV_S)
    area = min(ref_a1(lift, OCV_D, OCV_A, s0), ref_a2(lift, OCV_DC, OCV_S), math.pi * OCV_D**2 / 4)
    lam = 2 * lift * math.sin(OCV_A) / MU * math.sqrt(2 * RHO * 200 * BAR)
    ref = CD_MAX * math.tanh(2 * lam / LAM_CRIT) * area * math.sqrt(2 * RHO * 200 * BAR)
    m = float(ocv.mass_flow(lift, p1, p2, *args))
    assert m == pytest.approx(ref, rel=1e-9)
    assert float(ocv.mass_flow(lift, p2, p1, *args)) == pytest.approx(-m, rel=1e-14)
    assert float(ocv.mass_flow(lift, p1, p1, *args)) == 0.0
    assert float(ocv.mass_flow(0.0, p1, p2, *args)) == 0.0
    assert float(ocv.mass_flow(-1e-6, p1, p2, *args)) == 0.0
    g = jax.jit(jax.grad(ocv.mass_flow, argnums=(0, 1, 2, 5, 6, 7, 8)))
    for l0, q1, q2 in [(0.0, p1, p2), (0.0, p1, p1), (lift, p1, p1), (1e-7, p1, p2), (5e-3, p1, p2)]:
        assert _finite(g(l0, q1, q2, *args))
    assert _finite(jax.grad(ocv.pressure_force, argnums=(2,))(0.0, p2, 0.0, OCV_DC, OCV_DP, LIFT_SET))
    gl = jax.jit(jax.grad(ocv.critical_lift, argnums=(0, 1, 2, 3)))(OCV_D, OCV_DC, OCV_A, OCV_S)
    assert _finite(gl) and float(gl[0]) > 0  # a wider bore needs more lift to saturate
    # vmap-able
    lcs = jax.vmap(ocv.critical_lift, in_axes=(0, None, None, None))(jnp.array([3.4e-3, 3.5e-3]), OCV_DC, OCV_A, OCV_S)
    assert float(lcs[1]) == pytest.approx(float(_crit(OCV_D, OCV_DC, OCV_A, OCV_S)), rel=1e-9)


# ----------------------------------------------------------------------------------------------
# property tests over the operating envelope
# ----------------------------------------------------------------------------------------------

_ocv_flow = jax.jit(
    lambda lift, p1, p2: ocv.mass_flow(lift, p1, p2, RHO, MU, OCV_D, OCV_DC, OCV_A, OCV_S, CD_MAX, LAM_CRIT, p_vapor=P_VAP)
)
_icv_flow = jax.jit(lambda lift, p1, p2: icv.mass_flow(lift, p1, p2, RHO, MU, ICV_D, ICV_ROD, CD_MAX, LAM_CRIT, P_VAP))
_ocv_grad = jax.jit(jax.grad(_ocv_flow, argnums=(0, 1, 2)))
_icv_grad = jax.jit(jax.grad(_icv_flow, argnums=(0, 1, 2)))
_ocv_area = jax.jit(lambda l: ocv.geometric_area(l, OCV_D, OCV_DC, OCV_A, OCV_S))
_icv_area = jax.jit(lambda l: icv.geometric_area(l, ICV_D, ICV_ROD))

DP = st.floats(-3000 * BAR, 3000 * BAR)
LIFT = st.floats(0.0, 0.6e-3)
P_BASE = 1500 * BAR


@settings(max_examples=80, deadline=None)
@given(lift=LIFT, dpa=DP, dpb=DP)
def test_flows_finite_and_monotone_in_dp(lift, dpa, dpb):
    lo, hi = min(dpa, dpb), max(dpa, dpb)
    for flow, grad in ((_ocv_flow, _ocv_grad), (_icv_flow, _icv_grad)):
        m_lo = float(flow(lift, P_BASE + lo, P_BASE))
        m_hi = float(flow(lift, P_BASE + hi, P_BASE))
        assert math.isfinite(m_lo) and math.isfinite(m_hi)
        assert m_lo <= m_hi
        # the same Δp ordering produced by lowering the downstream pressure instead
        assert float(flow(lift, P_BASE, P_BASE - lo)) <= float(flow(lift, P_BASE, P_BASE - hi))
        assert _finite(grad(lift, P_BASE + lo, P_BASE)) and _finite(grad(lift, P_BASE, P_BASE - hi))
        if lift > 1e-6 and hi > 1.0:
            assert m_hi > 0.0
        if lift > 1e-6 and lo < -1.0:
            assert m_lo < 0.0


@settings(max_examples=80, deadline=None)
@given(la=LIFT, lb=LIFT)
def test_areas_monotone_in_lift(la, lb):
    lo, hi = min(la, lb), max(la, lb)
    for area, a_max in ((_ocv_area, math.pi * OCV_D**2 / 4), (_icv_area, math.pi * (ICV_D**2 - ICV_ROD**2) / 4)):
        a_lo, a_hi = float(area(lo)), float(area(hi))
        assert 0.0 <= a_lo <= a_hi <= a_max


@settings(max_examples=60, deadline=None)
@given(
    d=st.floats(3e-3, 4e-3),
    ddc=st.floats(0.5e-3, 1.5e-3),
    ad=st.floats(30.0, 45.0),
    dsig=st.floats(0.2, 4.0),
    lift=st.floats(0.0, 0.6e-3),
    dl=st.floats(1e-7, 0.1e-3),
)
def test_ocv_geometry_envelope(d, ddc, ad, dsig, lift, dl):
    a, s = math.radians(ad), math.radians(ad - dsig)
    a_lo, a_hi = (float(v) for v in _ocv_area_geom(jnp.array([lift, lift + dl]), d, d + ddc, a, s))
    assert math.isfinite(a_lo) and 0.0 <= a_lo <= a_hi <= math.pi * d * d / 4
    assert _finite(_ocv_area_grad(lift, d, d + ddc, a, s))


_ocv_area_geom = _garea
_ocv_area_grad = jax.jit(jax.grad(ocv.geometric_area, argnums=(0, 1, 2, 3, 4)))
