"""Physics tests of the actuator and injector kernels: IMV, HPV, injector (paper (3)–(15), thesis 2.5.3, 2.7.1)."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cyclerail.kernels import hpv, imv, injector, smooth

RHO = 830.0  # kg/m³
NU = 2.6e-6  # m²/s

# ----------------------------------------------------------------------------- fixtures / params

# HPV: 3 mm ball on a 45° half-angle seat; S_a = π(d cosθ)²/4 = π(2.1213e-3)²/4 = 3.534e-6 m²
HPV = dict(
    spring_rate=5e4,  # N/m
    preload=10.0,  # N
    k_e=40.0,  # N/A
    active_area=math.pi * (3e-3 * math.cos(math.pi / 4)) ** 2 / 4,
    cq=0.7,
    theta=math.pi / 4,
    d_ball=3e-3,
)
P_TANK = 1e5

# Injector: 8 holes, 0.2 mm, Cd 0.8
A_NOZ = 8 * 0.8 * math.pi / 4 * (0.2e-3) ** 2  # = 2.0106e-7 m²
INJ = dict(delay_open=3e-4, delay_close=5e-4, ramp_open=2e-4, ramp_close=3e-4)

# a measured-like IMV curve: areas (m²) at currents (A), non-increasing, last one closed
CURR = jnp.array([0.4, 0.8, 1.2, 1.6, 2.0])
AREAS = jnp.array([3.0e-6, 2.5e-6, 1.5e-6, 0.5e-6, 0.0])


# ============================================================================= IMV


def test_coil_rate_hand_value():
    # (12 V − 4 Ω·1 A)/0.02 H = 400 A/s
    assert float(imv.coil_current_rate(1.0, 12.0, 4.0, 0.02)) == pytest.approx(400.0, rel=1e-14)
    # steady state V/R has zero rate
    assert float(imv.coil_current_rate(3.0, 12.0, 4.0, 0.02)) == 0.0


def test_coil_current_reaches_v_over_r_with_time_constant_l_over_r():
    v, r, l = 12.0, 4.0, 0.02  # V/R = 3 A, L/R = 5 ms
    term = diffrax.ODETerm(lambda t, i, args: imv.coil_current_rate(i, v, r, l))
    ts = jnp.array([l / r, 5 * l / r, 20 * l / r])
    sol = diffrax.diffeqsolve(
        term, diffrax.Tsit5(), 0.0, float(ts[-1]), 1e-5, jnp.array(0.0),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12),
    )
    exact = 3.0 * (1.0 - np.exp(-np.array(ts) * r / l))  # 1.8964 A at τ
    np.testing.assert_allclose(np.array(sol.ys), exact, rtol=1e-7)
    assert float(sol.ys[0]) == pytest.approx(3.0 * (1 - math.exp(-1.0)), rel=1e-7)
    assert float(sol.ys[-1]) == pytest.approx(3.0, rel=1e-8)


def test_hpv_reuses_imv_coil():
    assert hpv.coil_current_rate is imv.coil_current_rate
    assert float(hpv.magnetic_force(1.5, 40.0)) == pytest.approx(60.0)
    assert float(imv.magnetic_force(0.5, 8.0)) == pytest.approx(4.0)


def test_spool_acceleration_hand_value_free():
    # m ẍ = F − K x − F0 − ν v = 10 − 2000·1e-3 − 1 − 5·0.1 = 6.5 N; /0.01 kg = 650 m/s²
    a = imv.spool_acceleration(1e-3, 0.1, 10.0, 2000.0, 5.0, 0.01, preload=1.0)
    assert float(a) == pytest.approx(650.0, rel=1e-13)
    # with stops configured but inside the travel: identical (contact exactly zero)
    a2 = imv.spool_acceleration(
        1e-3, 0.1, 10.0, 2000.0, 5.0, 0.01, 1.0, x_max=2e-3, stop_stiffness=1e8, stop_depth=1e-6,
        stop_damping=50.0,
    )
    assert float(a2) == float(a)


def test_spool_stops_push_back():
    kw = dict(spring_rate=2000.0, damping=0.0, mass=0.01, preload=0.0, x_max=2e-3,
              stop_stiffness=1e8, stop_depth=1e-6, stop_damping=0.0)
    # half-way into the open stop: p = 0.5 µm, ramp S(0.5) = 0.5, F = 1e8·0.5·0.5e-6 = 25 N
    # net = 0 − 2000·(−0.5e-6) + 25 = 25.001 N → 2500.1 m/s²
    a = imv.spool_acceleration(-0.5e-6, 0.0, 0.0, **kw)
    assert float(a) == pytest.approx(2500.1, rel=1e-12)
    # beyond the closed seat by 2 µm (full stiffness): stop 1e8·2e-6 = 200 N against a 50 N magnet
    a = imv.spool_acceleration(2e-3 + 2e-6, 0.0, 50.0, **kw)
    expected = (50.0 - 2000.0 * (2e-3 + 2e-6) - 200.0) / 0.01
    assert float(a) == pytest.approx(expected, rel=1e-12)
    assert float(a) < 0.0
    # gradient at the contact boundaries is finite
    for x in (0.0, 2e-3):
        g = jax.grad(lambda x: imv.spool_acceleration(x, 0.0, 5.0, **kw))(x)
        assert np.isfinite(float(g))


def test_imv_flow_area_limits_and_linearity():
    amax, xmax = 4e-6, 1e-3
    assert float(imv.flow_area_from_position(0.0, xmax, amax)) == amax  # normally open
    assert float(imv.flow_area_from_position(xmax, xmax, amax)) == 0.0  # closed
    assert float(imv.flow_area_from_position(-1e-4, xmax, amax)) == amax
    assert float(imv.flow_area_from_position(2e-3, xmax, amax)) == 0.0
    # linear port uncovering: 30 % travel → 70 % area
    assert float(imv.flow_area_from_position(0.3e-3, xmax, amax)) == pytest.approx(0.7 * amax, rel=1e-14)
    x = jnp.linspace(-0.1e-3, 1.1e-3, 20001)
    a = np.array(imv.flow_area_from_position(x, xmax, amax))
    assert np.all(np.diff(a) <= 0.0) and np.all(a >= 0.0) and np.all(a <= amax)
    g = jax.vmap(jax.grad(imv.flow_area_from_position), in_axes=(0, None, None))(
        jnp.array([0.0, 1e-6, xmax, xmax - 1e-6]), xmax, amax)
    assert np.all(np.isfinite(np.array(g)))


def test_discharge_coefficient_hand_value():
    h, dp = 50e-6, 2e5
    u = math.sqrt(2 * dp / RHO)  # 21.95 m/s
    lam = h / NU * u  # flow number 422
    assert float(imv.discharge_coefficient(h, NU, dp, RHO, 0.7, 1000.0)) == pytest.approx(
        0.7 * math.tanh(2 * lam / 1000.0), rel=1e-13)
    assert float(imv.discharge_coefficient(h, NU, -dp, RHO, 0.7, 1000.0)) == pytest.approx(
        0.7 * math.tanh(2 * lam / 1000.0), rel=1e-13)  # |Δp|
    assert float(imv.discharge_coefficient(h, NU, 0.0, RHO, 0.7, 1000.0)) == 0.0
    # turbulent limit: → Cq_max
    assert float(imv.discharge_coefficient(h, NU, 1e9, RHO, 0.7, 1000.0)) == pytest.approx(0.7, rel=1e-9)
    g = jax.grad(imv.discharge_coefficient, argnums=(0, 2))(h, NU, 0.0, RHO, 0.7, 1000.0)
    assert all(np.isfinite(float(x)) for x in g)


def test_imv_mass_flow_hand_value_and_zero():
    area, h, dp = 2e-6, 50e-6, 3e5
    cq = 0.7 * math.tanh(2 * h / NU * math.sqrt(2 * dp / RHO) / 1000.0)
    expected = cq * area * math.sqrt(2 * RHO * dp)  # ρ·Cq·S·√(2Δp/ρ)
    mf = lambda pu, pd: imv.mass_flow(area, pu, pd, RHO, h, NU, 0.7, 1000.0)
    assert float(mf(4e5, 1e5)) == pytest.approx(expected, rel=1e-13)
    assert float(mf(1e5, 4e5)) == pytest.approx(-expected, rel=1e-13)  # odd in Δp
    assert float(mf(2e5, 2e5)) == 0.0
    # laminar limit at Δp = 0: slope Cq_max·S·√(2ρ)·k, k = 2h/(ν λc)·√(2/ρ)
    k = 2 * h / (NU * 1000.0) * math.sqrt(2 / RHO)
    slope = float(jax.grad(mf)(2e5, 2e5))
    assert slope == pytest.approx(0.7 * area * math.sqrt(2 * RHO) * k, rel=1e-10)
    # continuity of the slope across the series/exact switch and at tiny Δp
    for d in (1e-12, 1e-6, 1e-2):
        assert float(jax.grad(mf)(2e5 + d, 2e5)) == pytest.approx(slope, rel=1e-6)
    # closed valve (h_d = 0): no flow, finite gradient
    g = jax.grad(lambda h: imv.mass_flow(area, 4e5, 1e5, RHO, h, NU, 0.7, 1000.0))(0.0)
    assert np.isfinite(float(g))


def test_pump_filter_rate():
    # (2e-5 − 1e-5)/0.01 = 1e-3 m³/s²
    assert float(imv.pump_flow_filter_rate(1e-5, 2e-5, 0.01)) == pytest.approx(1e-3, rel=1e-14)
    assert float(imv.pump_flow_filter_rate(2e-5, 2e-5, 0.01)) == 0.0  # unit DC gain


_curve = jax.jit(imv.effective_area_from_current, static_argnames=("extrapolation",))


def test_imv_curve_interpolates_table_and_is_monotone_nonnegative():
    # at the knots the interpolant is the table (above the floor width 3e-9 m²)
    a = _curve(CURR[:-1], CURR, AREAS)
    np.testing.assert_allclose(np.array(a), np.array(AREAS[:-1]), rtol=1e-14)
    assert float(_curve(CURR[-1], CURR, AREAS)) == 0.0
    q = jnp.linspace(-1.0, 4.0, 5001)
    for ex in ("linear", "clamp"):
        a = np.array(_curve(q, CURR, AREAS, extrapolation=ex))
        assert np.all(np.isfinite(a))
        assert np.all(a >= 0.0)
        assert np.all(np.diff(a) <= 1e-22)
    # shape-preserving: no overshoot above the first value inside the table
    qi = jnp.linspace(0.4, 2.0, 2001)
    assert float(jnp.max(_curve(qi, CURR, AREAS))) <= 3.0e-6


TAB2 = jnp.array([3.0e-6, 2.5e-6, 1.5e-6, 0.8e-6, 0.4e-6])
# PCHIP end slopes (3-point formula, shape-preserving): secants δ = [−1.25, −2.5, −1.75, −1.0]e-6 m²/A
# left: 1.5·δ0 − 0.5·δ1 = −0.625e-6; right: 1.5·δ3 − 0.5·δ2 = −0.625e-6 m²/A


def test_imv_curve_extrapolation_linear_and_clamp():
    f = lambda c, ex: float(_curve(c, CURR, TAB2, extrapolation=ex))
    # right: 0.4e-6 − 0.1·0.625e-6 = 0.3375e-6 m² (linear, second difference 0)
    assert f(2.1, "linear") == pytest.approx(0.3375e-6, rel=1e-10)
    assert f(2.2, "linear") - 2 * f(2.1, "linear") + f(2.0, "linear") == pytest.approx(0.0, abs=1e-20)
    # zero crossing at 2.0 + 0.4/0.625 = 2.64 A: 0 beyond (floor), never negative
    assert f(2.7, "linear") == 0.0 and f(10.0, "linear") == 0.0
    assert f(2.6, "linear") == pytest.approx(0.4e-6 - 0.6 * 0.625e-6, rel=1e-9)
    # left: 3.0e-6 + 0.1·0.625e-6 (the thesis' linear extrapolation)
    assert f(0.3, "linear") == pytest.approx(3.0625e-6, rel=1e-10)
    # clamp: constant end values, C¹ (zero end slopes)
    assert f(0.0, "clamp") == pytest.approx(3.0e-6, rel=1e-14)
    assert f(3.0, "clamp") == pytest.approx(0.4e-6, rel=1e-14)
    g = jax.jit(jax.grad(lambda c: _curve(c, CURR, TAB2, extrapolation="clamp")))
    assert abs(float(g(2.0))) < 1e-18 and abs(float(g(0.4))) < 1e-18
    with pytest.raises(ValueError):
        imv.effective_area_from_current(1.0, CURR, TAB2, extrapolation="cubic")


def test_imv_curve_c1_at_table_ends():
    g = jax.jit(jax.grad(lambda c: _curve(c, CURR, TAB2)))
    for c in (0.4, 2.0):
        assert float(g(c)) == pytest.approx(-0.625e-6, rel=1e-9)
        assert float(g(c - 1e-9)) == pytest.approx(float(g(c + 1e-9)), rel=1e-6)


def test_imv_curve_gradient_wrt_table_is_finite():
    def loss(raw):
        tab = imv.monotone_table_from_increments(3e-6, raw)
        q = jnp.array([0.3, 0.6, 1.0, 1.9, 2.5])
        return jnp.sum(_curve(q, CURR, tab) ** 2)

    g = jax.jit(jax.grad(loss))(jnp.array([-1.0, 0.0, 1.0, 2.0]))
    assert np.all(np.isfinite(np.array(g))) and np.any(np.array(g) != 0.0)
    # and with respect to a table with a flat segment and an exact zero
    g2 = jax.jit(jax.grad(lambda a: jnp.sum(_curve(jnp.array([0.5, 1.0, 1.7, 2.2]), CURR, a))))(
        jnp.array([3e-6, 3e-6, 1e-6, 0.0, 0.0]))
    assert np.all(np.isfinite(np.array(g2)))


def test_monotone_table_hand_value():
    # raw = 0 → softplus = ln 2 → ratio 1/2 per step
    tab = imv.monotone_table_from_increments(4e-6, jnp.zeros(3))
    np.testing.assert_allclose(np.array(tab), [4e-6, 2e-6, 1e-6, 0.5e-6], rtol=1e-14)


_curve_jit = jax.jit(lambda q, tab: imv.effective_area_from_current(q, CURR, tab))
_Q = jnp.linspace(-0.5, 3.5, 801)


@settings(max_examples=60, deadline=None)
@given(
    raw=st.lists(st.floats(-30.0, 30.0), min_size=4, max_size=4),
    log_amax=st.floats(-8.0, -4.0),
)
def test_monotone_reparametrization_always_monotone(raw, log_amax):
    tab = imv.monotone_table_from_increments(10.0**log_amax, jnp.array(raw))
    t = np.array(tab)
    assert t[0] == pytest.approx(10.0**log_amax, rel=1e-14)
    assert np.all(np.diff(t) <= 0.0) and np.all(t > 0.0)
    a = np.array(_curve_jit(_Q, tab))
    assert np.all(np.isfinite(a)) and np.all(a >= 0.0)
    assert np.all(np.diff(a) <= 1e-12 * t[0])


# ============================================================================= HPV


def test_hpv_flow_area_hand_value_and_zero_at_seat():
    # π·sin(45°)·cos(45°)·3e-3·1e-4 = π·0.5·3e-7 = 4.7124e-7 m²
    assert float(hpv.flow_area(1e-4, math.pi / 4, 3e-3)) == pytest.approx(math.pi * 0.5 * 3e-7, rel=1e-13)
    # θ = 30°: sin(60°)cos(60°) = 0.4330
    assert float(hpv.flow_area(1e-4, math.pi / 6, 3e-3)) == pytest.approx(
        math.pi * math.sin(math.pi / 3) * math.cos(math.pi / 3) * 3e-7, rel=1e-13)
    assert float(hpv.flow_area(0.0, math.pi / 4, 3e-3)) == 0.0
    assert float(hpv.flow_area(-1e-6, math.pi / 4, 3e-3)) == 0.0
    g = jax.grad(hpv.flow_area)(0.0, math.pi / 4, 3e-3)
    assert np.isfinite(float(g))


def test_hpv_mass_flow_hand_value_and_zero():
    x, pr = 5e-5, 1.0e8
    area = math.pi * 0.5 * 3e-3 * x
    expected = 0.7 * area * math.sqrt(2 * RHO * (pr - P_TANK))  # ρ·Cq·S·√(2Δp/ρ)
    m = float(hpv.mass_flow(x, pr, P_TANK, RHO, 0.7, math.pi / 4, 3e-3))
    assert m == pytest.approx(expected, rel=1e-8)  # signed_sqrt core error w²/(4Δp²) = 2.5e-9
    assert float(hpv.mass_flow(x, P_TANK, P_TANK, RHO, 0.7, math.pi / 4, 3e-3)) == 0.0
    assert float(hpv.mass_flow(0.0, pr, P_TANK, RHO, 0.7, math.pi / 4, 3e-3)) == 0.0
    g = jax.grad(hpv.mass_flow, argnums=(0, 1))(0.0, P_TANK, P_TANK, RHO, 0.7, math.pi / 4, 3e-3)
    assert all(np.isfinite(float(v)) for v in g)
    g = jax.grad(hpv.mass_flow, argnums=(0, 1))(x, P_TANK, P_TANK, RHO, 0.7, math.pi / 4, 3e-3)
    assert all(np.isfinite(float(v)) for v in g)


def test_hpv_forces_hand_values():
    # F_h = 3.534e-6·(1e8 − 1e5) = 353.05 N
    # (paper (13): S_a = π(d_ball·cos 45°)²/4 = π·(2.1213 mm)²/4 = 3.5343 mm²)
    sa = HPV["active_area"]
    assert sa == pytest.approx(3.5343e-6, rel=1e-4)
    assert float(hpv.hydraulic_force(1e8, 1e5, sa)) == pytest.approx(353.05, rel=1e-4)
    # F_jet = 2·0.7·1e-7·cos(45°)·1e8 = 9.8995 N (paper (14))
    assert float(hpv.jet_force(0.7, 1e-7, math.pi / 4, 1e8)) == pytest.approx(9.8995, rel=1e-4)
    # spring: 10 N preload + 5e4 N/m · 0.1 mm = 15 N
    assert float(hpv.spring_force(1e-4, 5e4, 10.0)) == pytest.approx(15.0, rel=1e-14)


def _hpv_acc(x, v, pr, i, **over):
    p = dict(HPV, friction=2.0, seat_stiffness=5e8, seat_x_max=1e-6, seat_damping=100.0, mass=2e-3)
    p.update(over)
    return hpv.ball_acceleration(x, v, pr, P_TANK, i, **p)


def test_ball_acceleration_hand_value_and_directions():
    x, v, pr, i = 5e-5, 0.01, 1e8, 1.0
    dp = pr - P_TANK
    area = math.pi * 0.5 * 3e-3 * x
    f = (HPV["active_area"] * dp - (10.0 + 5e4 * x) - 40.0 * i
         - 2 * 0.7 * area * math.cos(math.pi / 4) * dp - 2.0 * v)
    assert float(_hpv_acc(x, v, pr, i)) == pytest.approx(f / 2e-3, rel=1e-12)
    # rail pressure opens, current closes
    assert float(jax.grad(_hpv_acc, argnums=2)(x, 0.0, pr, i)) > 0.0
    assert float(jax.grad(_hpv_acc, argnums=3)(x, 0.0, pr, i)) == pytest.approx(-40.0 / 2e-3)
    # seat contact pushes a penetrating ball out
    assert float(_hpv_acc(-1e-6, 0.0, 1e5, 0.0)) > 0.0
    # seat damper (contact.contact_force): acts while the ball moves INTO the seat, not out of it
    # at full stiffness penetration 2 µm: spring 5e8·2e-6 = 1000 N; approach 0.1 m/s → +100·0.1 N
    a_in = float(_hpv_acc(-2e-6, -0.1, P_TANK, 0.0))
    a_out = float(_hpv_acc(-2e-6, 0.1, P_TANK, 0.0))
    base = (1000.0 - (10.0 + 5e4 * -2e-6)) / 2e-3
    assert a_in == pytest.approx(base + (100.0 * 0.1 + 2.0 * 0.1) / 2e-3, rel=1e-12)
    assert a_out == pytest.approx(base - 2.0 * 0.1 / 2e-3, rel=1e-12)  # only friction
    # finite gradients at the seat (x = 0) and at Δp = 0
    g = jax.grad(_hpv_acc, argnums=(0, 1, 2))(0.0, 0.0, P_TANK, 1.0)
    assert all(np.isfinite(float(v)) for v in g)


def _static(pr, i):
    return hpv.static_lift(pr, P_TANK, i, HPV["spring_rate"], HPV["preload"], HPV["k_e"],
                           HPV["active_area"], HPV["cq"], HPV["theta"], HPV["d_ball"])


def test_static_lift_hand_value_and_equilibrium():
    pr, i = 1e8, 2.0
    dp = pr - P_TANK
    c = 2 * 0.7 * math.cos(math.pi / 4) * math.pi * 0.5 * 3e-3  # jet force per lift per Pa
    x_hand = (HPV["active_area"] * dp - 10.0 - 80.0) / (5e4 + c * dp)  # ≈ 1.7e-4 m
    x = float(_static(pr, i))
    assert x == pytest.approx(x_hand, rel=1e-13)
    # the static lift is an equilibrium of the dynamic ball model (v = 0, no seat contact)
    assert abs(float(_hpv_acc(x, 0.0, pr, i))) < 1e-9 * (HPV["active_area"] * dp / 2e-3)
    # closed below the cracking pressure: S_a·Δp < F0 + K_e·i
    assert float(_static(2e7, 2.0)) == 0.0
    assert float(hpv.static_mass_flow(2e7, P_TANK, 2.0, RHO, **HPV)) == 0.0
    g = jax.grad(_static, argnums=(0, 1))(P_TANK, 0.0)
    assert all(np.isfinite(float(v)) for v in g)


_static_jit = jax.jit(_static)


@settings(max_examples=60, deadline=None)
@given(pr=st.floats(3e7, 2.5e8), i=st.floats(0.0, 3.0), dp=st.floats(1e5, 5e7), di=st.floats(0.01, 1.0))
def test_static_lift_monotone_in_current_and_pressure(pr, i, dp, di):
    x = float(_static_jit(pr, i))
    assert np.isfinite(x) and x >= 0.0
    assert float(_static_jit(pr, i + di)) <= x  # more current → less lift
    assert float(_static_jit(pr + dp, i)) >= x  # more rail pressure → more lift
    if x > 1e-8:
        assert float(_static_jit(pr, i + di)) < x
        assert float(_static_jit(pr + dp, i)) > x


# ============================================================================= injector


def test_injections_per_second():
    assert float(injector.injections_per_second(1500.0, 6)) == pytest.approx(75.0, rel=1e-15)
    assert float(injector.injections_per_second(1500.0, 6, revs_per_injection=1)) == pytest.approx(150.0)


def _lift(t, et):
    return injector.needle_lift_fraction(t, 1e-3, et, **INJ)


def test_needle_lift_shape_full_lift():
    et = 1e-3  # t_on = 1.3 ms, full lift 1.5 ms, t_off = 2.5 ms, closed 2.8 ms
    vals = np.array(_lift(jnp.array([1.0e-3, 1.3e-3, 1.4e-3, 1.5e-3, 2.0e-3, 2.5e-3, 2.65e-3, 2.8e-3, 4e-3]), et))
    np.testing.assert_allclose(vals, [0.0, 0.0, 0.5, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-12)
    # smoothstep at a quarter of the rise: s²(3−2s) = 0.0625·2.5 = 0.15625
    assert float(_lift(1.35e-3, et)) == pytest.approx(0.15625, rel=1e-10)


def test_needle_lift_ballistic_continuous():
    t = jnp.linspace(0.0, 4e-3, 40001)
    # et = 0, delay_close 0.4 ms > delay_open 0.3 ms: s_c = (0.4 − 0.3)/0.2 = 0.5, lift reached
    # S(0.5) = 0.5 at t_off = 1.4 ms, then the fall starts from there (continuous)
    lift = lambda t: injector.needle_lift_fraction(t, 1e-3, 0.0, 3e-4, 4e-4, 2e-4, 3e-4)
    t_off = 1.4e-3
    assert float(lift(t_off - 1e-12)) == pytest.approx(0.5, abs=1e-7)
    assert float(lift(t_off + 1e-12)) == pytest.approx(0.5, abs=1e-7)
    # half-way down the fall: 0.5·(1 − S(0.5)) = 0.25
    assert float(lift(t_off + 1.5e-4)) == pytest.approx(0.25, rel=1e-10)
    y = np.array(lift(t))
    assert y.max() == pytest.approx(0.5, abs=1e-6) and y.min() == 0.0
    # et = 10 µs with the nominal delays: s_c = (0.01 + 0.5 − 0.3)/0.2 = 1.05 → full lift reached
    assert np.array(_lift(t, 1e-5)).max() == pytest.approx(1.0)
    # closing delay shorter than the opening delay and et = 0: no injection at all
    assert float(jnp.max(injector.needle_lift_fraction(t, 1e-3, 0.0, 3e-4, 2e-4, 2e-4, 3e-4))) == 0.0


_lift_jit = jax.jit(
    lambda t, et, do, dc, ro, rc: injector.needle_lift_fraction(t, 0.0, et, do, dc, ro, rc))


@settings(max_examples=60, deadline=None)
@given(
    et=st.floats(0.0, 3e-3), do=st.floats(1e-5, 6e-4), dc=st.floats(1e-5, 1e-3),
    ro=st.floats(2e-5, 5e-4), rc=st.floats(2e-5, 5e-4),
)
def test_needle_lift_bounded_and_continuous_for_any_et(et, do, dc, ro, rc):
    t = jnp.linspace(-1e-4, 5e-3, 20001)
    y = np.array(_lift_jit(t, et, do, dc, ro, rc))
    assert np.all(np.isfinite(y)) and np.all(y >= 0.0) and np.all(y <= 1.0)
    # continuity: max step between samples bounded by the steepest ramp slope (1.5/ramp)
    h = float(t[1] - t[0])
    assert np.max(np.abs(np.diff(y))) <= 1.5 * h / min(ro, rc) * (1 + 1e-9) + 1e-12
    t_off = et + dc
    left, right = _lift_jit(jnp.array([t_off - 1e-13, t_off + 1e-13]), et, do, dc, ro, rc)
    assert abs(float(left) - float(right)) < 1e-6


def test_command_edges_sorted():
    e = np.array(injector.command_edges(1e-3, 1e-3, **INJ))
    np.testing.assert_allclose(e, [1.3e-3, 1.5e-3, 2.5e-3, 2.8e-3], rtol=1e-14)
    e = np.array(injector.command_edges(1e-3, 0.0, 3e-4, 4e-4, 2e-4, 3e-4))  # ballistic
    assert np.all(np.diff(e) >= 0) and np.any(np.isclose(e, 1.4e-3, rtol=1e-14))
    e = np.array(injector.command_edges(jnp.array([0.0, 1e-2]), 1e-3, **INJ))
    assert e.shape == (2, 4)
    np.testing.assert_allclose(np.array(injector.pilot_edges(0.0, 1e-3, 2e-4, 1e-4)),
                               [0.0, 1e-4, 1.2e-3, 1.3e-3], atol=1e-18)


def test_injected_mass_flow_limits():
    m = float(injector.injected_mass_flow(1.0, 1.5e8, 1e5, RHO, A_NOZ))
    # ≈ 0.1 kg/s; smoothing error of the root w²/(4Δp²) = 1e8/(4·1.5e8²) ≈ 1.1e-9
    assert m == pytest.approx(A_NOZ * math.sqrt(2 * RHO * (1.5e8 - 1e5)), rel=1e-8)
    assert float(injector.injected_mass_flow(0.5, 1.5e8, 1e5, RHO, A_NOZ)) == pytest.approx(0.5 * m)
    assert float(injector.injected_mass_flow(1.0, 1e5, 1e5, RHO, A_NOZ)) == 0.0
    assert float(injector.injected_mass_flow(1.0, 1e5, 5e6, RHO, A_NOZ)) == 0.0  # no reverse flow
    g = jax.grad(injector.injected_mass_flow, argnums=(0, 1, 2))(1.0, 1e5, 1e5, RHO, A_NOZ)
    assert all(np.isfinite(float(v)) for v in g)


def test_injected_mass_per_injection_hand_value():
    # full lift: duration = (t_off − t_on) − ro/2 + rc/2 = (1.0 + 0.5 − 0.3) − 0.1 + 0.15 = 1.25 ms
    m = float(injector.injected_mass_per_injection(1e-3, 1.5e8, 1e5, RHO, A_NOZ, **INJ))
    rate = A_NOZ * math.sqrt(2 * RHO * (1.5e8 - 1e5))
    assert m == pytest.approx(rate * 1.25e-3, rel=1e-8)  # ≈ 125 mg
    # no injection when et + delay_close ≤ delay_open
    assert float(injector.injected_mass_per_injection(0.0, 1.5e8, 1e5, RHO, A_NOZ, 3e-4, 2e-4, 2e-4, 3e-4)) == 0.0


def _quad_mass(et, pr, pc, do, dc, ro, rc, n=400001):
    """Independent numpy trapezoid of the kernel's instantaneous flow over the lift shape."""
    t = np.linspace(-1e-4, et + dc + rc + max(do, 0.0) + 2e-4, n)
    y = np.array(injector.injected_mass_flow(
        injector.needle_lift_fraction(jnp.array(t), 0.0, et, do, dc, ro, rc), pr, pc, RHO, A_NOZ))
    return np.trapezoid(y, t)


@pytest.mark.parametrize(
    "et,do,dc,ro,rc",
    [(1e-3, 3e-4, 5e-4, 2e-4, 3e-4),  # full lift
     (0.0, 3e-4, 4e-4, 2e-4, 3e-4),  # ballistic, s_c = 0.5
     (2e-5, 3e-4, 3e-4, 2e-4, 1e-4),  # ballistic, s_c = 0.1
     (3e-4, 1e-4, 2e-4, 4e-4, 1e-4)],  # s_c = 1 exactly
)
def test_closed_form_mass_equals_quadrature(et, do, dc, ro, rc):
    pr, pc = 1.2e8, 5e6
    closed = float(injector.injected_mass_per_injection(et, pr, pc, RHO, A_NOZ, do, dc, ro, rc))
    quad = _quad_mass(et, pr, pc, do, dc, ro, rc)
    assert closed > 0.0
    assert closed == pytest.approx(quad, rel=1e-6)


def test_pilot_closed_form_equals_quadrature_and_hand_value():
    a_p, et, dpc, ramp = 2e-9, 1e-3, 2e-4, 1e-4
    t = np.linspace(-1e-4, 2e-3, 400001)
    w = injector.pilot_window(jnp.array(t), 0.0, et, dpc, ramp)
    y = np.array(injector.pilot_mass_flow(w, 1.5e8, 3e5, RHO, a_p))
    closed = float(injector.pilot_mass_per_injection(et, 1.5e8, 3e5, RHO, a_p, dpc, ramp))
    assert closed == pytest.approx(np.trapezoid(y, t), rel=1e-6)
    # full window: duration = (et + dpc) − ramp/2 + ramp/2 = 1.2 ms
    assert closed == pytest.approx(a_p * math.sqrt(2 * RHO * (1.5e8 - 3e5)) * 1.2e-3, rel=1e-8)
    wv = np.array(w)
    assert wv.min() >= 0.0 and wv.max() == pytest.approx(1.0)


def test_leakage_fraction_and_mean_flows():
    assert float(injector.static_leakage(1.5e8, 1e5, 1e-12)) == pytest.approx(1.499e-4, rel=1e-13)
    assert float(injector.pilot_fraction_flow(0.02, 0.15)) == pytest.approx(0.003)
    kw = dict(p_cyl=1e5, p_return=3e5, rho=RHO, nozzle_area_eff=A_NOZ, **INJ, pilot_area_eff=2e-9,
              delay_pilot_close=2e-4, pilot_ramp=1e-4, k_leak=1e-12)
    fl = injector.mean_injector_flows(1500.0, 6, 1e-3, 1.5e8, **kw)
    m_inj = float(injector.injected_mass_per_injection(1e-3, 1.5e8, 1e5, RHO, A_NOZ, **INJ))
    m_pil = float(injector.pilot_mass_per_injection(1e-3, 1.5e8, 3e5, RHO, 2e-9, 2e-4, 1e-4))
    assert float(fl.injected) == pytest.approx(75.0 * m_inj, rel=1e-14)
    assert float(fl.pilot) == pytest.approx(75.0 * m_pil, rel=1e-14)
    assert float(fl.leakage) == pytest.approx(6 * 1e-12 * (1.5e8 - 3e5), rel=1e-14)
    # jit- and vmap-able (NamedTuple pytree) over speed
    out = jax.jit(jax.vmap(lambda n: injector.mean_injector_flows(n, 6, 1e-3, 1.5e8, **kw)))(
        jnp.array([1000.0, 2000.0]))
    np.testing.assert_allclose(np.array(out.injected), [50.0 * m_inj, 100.0 * m_inj], rtol=1e-13)


def test_injector_gradients_at_switching_points():
    # et → 0 with t_off = t_on exactly (s_c = 0), s_c = 1, and the ramp edges in t
    m = lambda et, dc: injector.injected_mass_per_injection(et, 1.5e8, 1e5, RHO, A_NOZ, 3e-4, dc, 2e-4, 3e-4)
    for et, dc in [(0.0, 3e-4), (0.0, 2e-4), (0.0, 5e-4), (1e-4, 4e-4)]:
        g = jax.grad(m, argnums=(0, 1))(et, dc)
        assert all(np.isfinite(float(v)) for v in g)
    # at s_c = 0 the slope dm/det is 0 (S(0) = 0 and S'(0) = 0); at s_c = 1 it is the full rate
    assert float(jax.grad(m)(0.0, 3e-4)) == 0.0
    rate = A_NOZ * math.sqrt(2 * RHO * (1.5e8 - 1e5))
    assert float(jax.grad(m)(1e-4, 4e-4)) == pytest.approx(rate, rel=1e-8)
    lift = lambda t, et: injector.needle_lift_fraction(t, 0.0, et, **INJ)
    for t in (3e-4, 5e-4, 1.5e-3, 1.8e-3):
        g = jax.grad(lift, argnums=(0, 1))(t, 1e-3)
        assert all(np.isfinite(float(v)) for v in g)
    g = jax.grad(lift, argnums=(0, 1))(4e-4, 0.0)  # ballistic t_off = 0.5 ms, inside the rise
    assert all(np.isfinite(float(v)) for v in g)


_mass_jit = jax.jit(lambda et, pr: injector.injected_mass_per_injection(et, pr, 5e6, RHO, A_NOZ, **INJ))


@settings(max_examples=80, deadline=None)
@given(et=st.floats(0.0, 4e-3), det=st.floats(1e-7, 1e-3), pr=st.floats(1e6, 2.5e8), dpr=st.floats(1e4, 5e7))
def test_injected_mass_monotone_in_et_and_pressure(et, det, pr, dpr):
    m = float(_mass_jit(et, pr))
    assert np.isfinite(m) and m >= 0.0
    assert float(_mass_jit(et + det, pr)) >= m
    assert float(_mass_jit(et, pr + dpr)) >= m
    if m > 0.0:
        assert float(_mass_jit(et + det, pr)) > m
        assert float(_mass_jit(et, pr + dpr)) > m


def test_positive_part_helper():
    x = jnp.array([-1.0, 0.0, 1.0 / 3.0, 1.0, 2.0])
    # cubic blend x²(2w − x)/w² at x = w/3: (1/9)(5/3) = 5/27
    np.testing.assert_allclose(np.array(smooth.positive_part(x, 1.0)), [0, 0, 5 / 27, 1, 2], rtol=1e-14)
    g = jax.vmap(jax.grad(smooth.positive_part), in_axes=(0, None))(x, 1.0)
    np.testing.assert_allclose(np.array(g), [0, 0, 1.0, 1, 1], rtol=1e-14)  # 4x/w − 3x²/w² at 1/3 = 1


def test_ramp_and_guard_helpers():
    """smooth.ramp: the hard max beyond one width, C² (value, slope, curvature continuous at ±w),
    convex and ≥ max(x, 0) by at most 3w/16; ramp(y) = y + ramp(−y) (the mirrored clip forms rely
    on it). smooth.positive_guard: the identity above 2·floor, ≥ floor everywhere."""
    w = 0.7
    x = jnp.linspace(-3.0, 3.0, 6001)
    r = np.asarray(smooth.ramp(x, w))
    hard = np.maximum(np.asarray(x), 0.0)
    out = np.abs(np.asarray(x)) >= w
    np.testing.assert_array_equal(r[out], hard[out])
    assert np.all(r >= hard) and np.max(r - hard) == pytest.approx(3 * w / 16, rel=1e-12)
    assert float(smooth.ramp(0.0, w)) == pytest.approx(3 * w / 16, rel=1e-15)
    np.testing.assert_allclose(r, np.asarray(x + smooth.ramp(-x, w)), atol=1e-15)
    d1 = jax.vmap(jax.grad(smooth.ramp), in_axes=(0, None))
    d2 = jax.vmap(jax.grad(jax.grad(smooth.ramp)), in_axes=(0, None))
    for edge in (-w, w):
        e = jnp.array([edge * (1 - 1e-9), edge * (1 + 1e-9)])
        np.testing.assert_allclose(np.asarray(d1(e, w)), np.asarray(d1(e, w))[::-1], atol=1e-8)
        assert np.all(np.abs(np.asarray(d2(e, w))) < 1e-7)
    assert np.all(np.asarray(d2(x, w)) >= 0.0) and np.all(np.diff(r) >= 0.0)
    g = np.asarray(smooth.positive_guard(x, 0.5))
    np.testing.assert_array_equal(g[np.asarray(x) >= 1.0], np.asarray(x)[np.asarray(x) >= 1.0])
    assert np.all(g >= 0.5) and np.all(np.isfinite(np.asarray(jax.vmap(jax.grad(smooth.positive_guard),
                                                                      in_axes=(0, None))(x, 0.5))))
