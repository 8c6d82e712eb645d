"""cyclerail.solver: FastTsit5 / FastDopri5 against diffrax's own solvers and exact solutions.

The reference is diffrax.Tsit5 (same tableau, same controller). FastTsit5 combines the stages in a
different summation order, so results agree to rounding, not bit for bit. How far "rounding"
carries is set by the step-size controller, not by the solver: the embedded error estimate
Σ b_err,i k_i is a cancellation of O(dt f) terms down to O(rtol), so it keeps only ~5–8
significant digits, and a last-bit change of the stages moves the next step size by ~1e-8
relative. Measured: diffrax.Tsit5 against *itself* with y0 moved by one ulp shifts the step times
of the smooth problem below by 3e-8, FastTsit5 against diffrax.Tsit5 by 4e-8; the dense
solution at fixed times agrees to 1.5e-15. On a stiff problem run at its stability boundary with
rejections the accept/reject sequence is chaotic under any last-bit change (diffrax.Tsit5 under
the one-ulp perturbation takes 151 instead of 150 steps); there the test is that FastTsit5's
deviation from diffrax.Tsit5 is no larger than diffrax's own one-ulp sensitivity.

Exact solutions (worked out in the comments) check that the reference itself solves the right
problem. To keep the file fast, times, tolerances and parameters are passed as arrays (dynamic
under diffrax's ``filter_jit``) so that tests with the same structure share one compilation.
"""

import dataclasses
import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cyclerail.solver import FastDopri5, FastTsit5

RTOL_SAME = 1e-12  # "same solution": rounding-level agreement
VARIANTS = {"unrolled": FastTsit5(), "stage-loop": FastTsit5(unroll=False)}
F = jnp.asarray  # dynamic scalars → shared compilations


# --- test problems ---------------------------------------------------------------------------
# Nonlinear, non-autonomous, pytree state:
#   u' = u (1 - u)            logistic:   u(t) = 1 / (1 + (1/u0 - 1) e^{-t})
#   w' = -2 t w               Gaussian:   w(t) = w0 exp(-t^2)
#   z' = a [z1, -z0]          rotation:   z(t) = R(-a t) z0, with a = args
def nonlinear(t, y, args):
    a = args
    return dict(u=y["u"] * (1 - y["u"]), w=-2 * t * y["w"], z=a * jnp.stack([y["z"][1], -y["z"][0]]))


def nonlinear_exact(t, y0, a):
    """Closed form (numpy, independent of JAX)."""
    t = np.asarray(t)
    u0, w0, z0 = float(y0["u"]), float(y0["w"]), np.asarray(y0["z"])
    u = 1 / (1 + (1 / u0 - 1) * np.exp(-t))
    w = w0 * np.exp(-(t**2))
    c, s = np.cos(a * t), np.sin(a * t)
    z = np.stack([c * z0[0] + s * z0[1], -s * z0[0] + c * z0[1]], axis=-1)
    return dict(u=u, w=w, z=z)


Y0 = dict(u=F(0.2), w=F(1.5), z=jnp.array([0.0, 1.0]))
A_ROT = 3.0
T1 = 3.0

# Stiff-ish linear: y' = M y with eigenvalues -1, -2000 and -50 ± 400 i (stiffness ratio 2000), so
# an explicit solver at rtol 1e-6 is held near the stability limit of the fast mode, like the
# cycle model. Exact: y(t) = expm(M t) y0.
_S = np.array([[1.0, 0.3, -0.2, 0.1], [0.2, 1.0, 0.4, -0.3], [-0.1, 0.5, 1.0, 0.2], [0.3, -0.2, 0.1, 1.0]])
_D = np.array([[-1.0, 0, 0, 0], [0, -2000.0, 0, 0], [0, 0, -50.0, 400.0], [0, 0, -400.0, -50.0]])
M_STIFF = jnp.asarray(_S @ _D @ np.linalg.inv(_S))
Y0_STIFF = jnp.array([1.0, -0.5, 0.25, 2.0])


def linear_exact(t):
    """expm(M t) y0 = S expm(D t) S⁻¹ y0 with expm(D t) in closed form (numpy)."""
    c, s = np.cos(400 * t), np.sin(400 * t)
    e = np.exp(-50 * t)
    expd = np.array([[np.exp(-t), 0, 0, 0], [0, np.exp(-2000 * t), 0, 0], [0, 0, e * c, e * s], [0, 0, -e * s, e * c]])
    return _S @ expd @ np.linalg.solve(_S, np.asarray(Y0_STIFF))


def linear(t, y, args):
    return M_STIFF @ y


def pid(rtol, atol, pcoeff=0.0, icoeff=1.0):
    return diffrax.PIDController(rtol=F(rtol), atol=F(atol), pcoeff=F(pcoeff), icoeff=F(icoeff))


N_TS = 13


def _solve(solver, f, y0, t1, *, args=None, ctrl=None, dt0=1e-2, saveat=None, max_steps=4096, **kw):
    """One solve saving every step (``ys[0]``) and ``N_TS`` dense points on [0, t1] (``ys[1]``)."""
    if saveat is None:
        ts = jnp.linspace(0.0, t1, N_TS)
        saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(steps=True), diffrax.SubSaveAt(ts=ts)])
    return diffrax.diffeqsolve(
        diffrax.ODETerm(f), solver, F(0.0), F(t1), F(dt0), y0, args=args,
        stepsize_controller=ctrl if ctrl is not None else pid(1e-8, 1e-8),
        saveat=saveat, max_steps=max_steps, **kw,
    )


def _steps(sol):
    return dataclasses.replace(sol, ts=sol.ts[0], ys=sol.ys[0])


def _last(sol):
    """State after the last accepted step (from the steps=True output)."""
    n = int(sol.stats["num_accepted_steps"])
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[n - 1], sol.ys[0])


def _assert_same_run(ref, new, *, t_rtol=1e-6, y_rtol=1e-6):
    """Same accepted/rejected step counts, same step times and states (to controller rounding).

    ``t_rtol = 1e-6``: measured 4e-8 (module docstring), 25× margin; a wrong tableau
    coefficient, a stale FSAL value or a wrong error estimate moves the steps by ≥ 1e-4.
    """
    for k in ("num_accepted_steps", "num_rejected_steps", "num_steps"):
        assert int(ref.stats[k]) == int(new.stats[k]), k
    assert ref.result == new.result
    ref, new = _steps(ref), _steps(new)
    t_ref, t_new = np.asarray(ref.ts), np.asarray(new.ts)
    ok = np.isfinite(t_ref)
    np.testing.assert_array_equal(ok, np.isfinite(t_new))
    np.testing.assert_allclose(t_new[ok], t_ref[ok], rtol=t_rtol, atol=0)
    for a, b in zip(jax.tree_util.tree_leaves(ref.ys), jax.tree_util.tree_leaves(new.ys)):
        a, b = np.asarray(a)[ok], np.asarray(b)[ok]
        np.testing.assert_allclose(b, a, rtol=0, atol=y_rtol * np.max(np.abs(a)))


def _assert_close_tree(a, b, rtol):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        np.testing.assert_allclose(y, x, rtol=0, atol=rtol * np.max(np.abs(x)))


# --- step-for-step agreement with diffrax ------------------------------------------------------
@pytest.mark.parametrize("variant", ["unrolled", "stage-loop"])
def test_nonlinear_same_steps_as_diffrax_tsit5_and_exact(variant):
    ref, new = (_solve(s, nonlinear, Y0, T1, args=F(A_ROT)) for s in (diffrax.Tsit5(), VARIANTS[variant]))
    assert int(ref.stats["num_accepted_steps"]) > 20  # a real adaptive run
    _assert_same_run(ref, new)
    # the solution itself (dense output at fixed times, independent of where the steps fall)
    _assert_close_tree(ref.ys[1], new.ys[1], RTOL_SAME)
    # and both solve the right problem: end state vs the closed form, ~tolerance-sized error
    exact = nonlinear_exact(T1, Y0, A_ROT)
    for k in exact:
        np.testing.assert_allclose(np.asarray(new.ys[1][k])[-1], np.asarray(exact[k]), rtol=0, atol=1e-6)


def test_stiff_linear_same_steps():
    """Stiffness ratio 2000, PI controller, no rejections: the same steps as diffrax.Tsit5."""
    ctrl = pid(1e-6, 1e-6, pcoeff=0.3, icoeff=0.3)
    ref, new = (_solve(s, linear, Y0_STIFF, 0.1, ctrl=ctrl, dt0=1e-4) for s in (diffrax.Tsit5(), FastTsit5()))
    ts = np.asarray(new.ts[0])[np.isfinite(np.asarray(new.ts[0]))]
    # explicit method near its stability limit: |λ_fast| dt reaches > 1 (Tsit5's limit is ≈ 3.5)
    assert 2000 * np.max(np.diff(ts)) > 1.0
    _assert_same_run(ref, new, t_rtol=1e-8, y_rtol=1e-8)  # measured 9e-11 for both
    np.testing.assert_allclose(_last(new), linear_exact(0.1), rtol=0, atol=1e-5)


def test_stiff_at_stability_boundary_deviation_is_rounding_sized():
    """I controller at the stability boundary of λ = -2000: step acceptance is chaotic.

    diffrax.Tsit5 itself changes its accept/reject sequence when y0 moves by one ulp, so FastTsit5
    must (a) deviate from diffrax.Tsit5 no more than 10× diffrax's own one-ulp deviation (dense
    output at fixed times), (b) take the same number of steps within ±3, (c) solve the problem
    (expm solution) to tolerance.
    """
    ctrl = pid(1e-6, 1e-6, pcoeff=0.0, icoeff=1.0)
    run = lambda s, y0: _solve(s, linear, y0, 0.2, ctrl=ctrl, dt0=1e-4)  # noqa: E731
    ref = run(diffrax.Tsit5(), Y0_STIFF)
    ulp = run(diffrax.Tsit5(), Y0_STIFF * (1 + 2.0**-52))
    new = run(FastTsit5(), Y0_STIFF)
    assert int(ref.stats["num_rejected_steps"]) >= 5  # really at the boundary
    d_ulp = float(jnp.max(jnp.abs(ulp.ys[1] - ref.ys[1])))
    d_new = float(jnp.max(jnp.abs(new.ys[1] - ref.ys[1])))
    assert d_new <= 10 * d_ulp + 1e-14, (d_new, d_ulp)
    for k in ("num_accepted_steps", "num_rejected_steps"):
        assert abs(int(new.stats[k]) - int(ref.stats[k])) <= 3
    exact = np.stack([linear_exact(t) for t in np.linspace(0.0, 0.2, N_TS)])
    np.testing.assert_allclose(np.asarray(new.ys[1]), exact, rtol=0, atol=1e-5)


def test_fast_dopri5_same_steps_as_diffrax_dopri5():
    ctrl = pid(1e-6, 1e-6, pcoeff=0.3, icoeff=0.3)
    ref, new = (_solve(s, linear, Y0_STIFF, 0.1, ctrl=ctrl, dt0=1e-4) for s in (diffrax.Dopri5(), FastDopri5()))
    _assert_same_run(ref, new, t_rtol=1e-8, y_rtol=1e-8)
    _assert_close_tree(ref.ys[1], new.ys[1], 1e-10)


def test_saveat_fn_clip_controller_throw_false():
    """SaveAt(ts, fn) through the interpolation, step_ts via ClipStepSizeController, throw=False.

    (Dense output against diffrax.Tsit5 at fixed times: test_nonlinear_same_steps….)
    """
    ts = jnp.linspace(0.0, T1, 17)
    fn = lambda t, y, args: dict(u=y["u"], r2=jnp.sum(y["z"] ** 2))  # noqa: E731
    step_ts = jnp.array([0.7, 1.3, 2.9])
    ctrl = diffrax.ClipStepSizeController(pid(1e-8, 1e-8), step_ts=step_ts)
    new = _solve(FastTsit5(), nonlinear, Y0, T1, args=F(A_ROT), ctrl=ctrl, throw=False,
                 saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(steps=True), diffrax.SubSaveAt(ts=ts, fn=fn)]))
    assert new.result == diffrax.RESULTS.successful
    # the steps land exactly on step_ts
    t_steps = np.asarray(new.ts[0])
    for t in np.asarray(step_ts):
        assert np.min(np.abs(t_steps[np.isfinite(t_steps)] - t)) == 0.0
    # the rotation preserves |z|^2 = 1 and u follows the logistic curve (closed form)
    np.testing.assert_allclose(np.asarray(new.ys[1]["r2"]), 1.0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(new.ys[1]["u"]), nonlinear_exact(ts, Y0, A_ROT)["u"], atol=1e-7)


def test_reverse_time():
    """Integrating t: T → 0 from the exact y(T) recovers y0 (closed form)."""
    yT = jax.tree_util.tree_map(jnp.asarray, nonlinear_exact(T1, Y0, A_ROT))
    back = diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), FastTsit5(), T1, 0.0, -0.01, yT, args=F(A_ROT),
                               stepsize_controller=pid(1e-8, 1e-8))
    for k in Y0:
        np.testing.assert_allclose(np.asarray(back.ys[k][0]), np.asarray(Y0[k]), atol=1e-6)


# --- order of convergence --------------------------------------------------------------------
def test_order_of_convergence_constant_steps():
    """Global error at T ∝ h^5: halving h divides the error by ~32 (log2 ratio ≈ 5)."""
    exact = nonlinear_exact(T1, Y0, A_ROT)

    @jax.jit
    def err(h):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), FastTsit5(), 0.0, T1, h, Y0, args=A_ROT,
                                  stepsize_controller=diffrax.ConstantStepSize(), max_steps=512)
        return jnp.sqrt(sum(jnp.sum((sol.ys[k][-1] - exact[k]) ** 2) for k in exact))

    hs = T1 / np.array([16, 32, 64, 128])
    errs = np.array([float(err(h)) for h in hs])
    slopes = np.log2(errs[:-1] / errs[1:])
    assert np.all(slopes > 4.5), slopes
    assert np.all(slopes < 6.0), slopes  # not accidentally super-convergent: a real test


# --- transformations -------------------------------------------------------------------------
def test_vmap_matches_individual_solves():
    """vmap over initial conditions (each batch member gets its own steps) = one-by-one solves."""
    solve = lambda u0: _solve(FastTsit5(), nonlinear, dict(Y0, u=u0), T1, args=F(A_ROT)).ys[1]["u"]  # noqa: E731
    u0s = jnp.array([0.05, 0.2, 0.6, 0.9])
    batched = jax.jit(jax.vmap(solve))(u0s)
    np.testing.assert_allclose(np.asarray(batched[1]), np.asarray(solve(u0s[1])), rtol=RTOL_SAME)
    ts = np.linspace(0.0, T1, N_TS)
    exact = np.stack([nonlinear_exact(ts, dict(Y0, u=u), A_ROT)["u"] for u in np.asarray(u0s)])
    np.testing.assert_allclose(np.asarray(batched), exact, atol=1e-7)


def test_jump_ts_reevaluates_first_stage_also_under_vmap():
    """A discontinuous RHS with jump_ts: after the jump the FSAL value must be recomputed.

    y' = -k y + H(t - 0.5), y(0) = 1  →  y(0.5) = e^{-k/2}, then y → 1/k + (y(0.5) - 1/k) e^{-k(t-0.5)},
    so y(1) = e^{-k} + (1 - e^{-k/2}) / k. A stale FSAL value (the left limit f = -k y) in the
    first post-jump step would force a rejection (step counts differ) and miss y(1) by O(1e-3).
    FastTsit5 runs batched over k (the lax.cond on unvmap_any(made_jump) under vmap); member
    k = 1 is compared step for step with unbatched diffrax.Tsit5.
    """
    f = lambda t, y, args: -args * y + jnp.where(t >= 0.5, 1.0, 0.0)  # noqa: E731
    ctrl = diffrax.ClipStepSizeController(pid(1e-9, 1e-9), jump_ts=jnp.array([0.5]))
    solve = lambda k, s: _solve(s, f, jnp.array([1.0]), 1.0, args=k, ctrl=ctrl, max_steps=256)  # noqa: E731
    ks = jnp.array([0.5, 1.0, 3.0])
    batched = jax.jit(jax.vmap(lambda k: solve(k, FastTsit5())))(ks)
    new = jax.tree_util.tree_map(lambda x: x[1], batched)  # member k = 1
    ref = solve(F(1.0), diffrax.Tsit5())
    # y' = -y at rtol 1e-9: the error estimate keeps only ~5 digits here, step times agree to
    # ~7e-6 (measured)
    _assert_same_run(ref, new, t_rtol=1e-4, y_rtol=1e-4)
    exact = np.exp(-np.asarray(ks)) + (1 - np.exp(-np.asarray(ks) / 2)) / np.asarray(ks)
    np.testing.assert_allclose(np.asarray(batched.ys[1][:, -1, 0]), exact, rtol=0, atol=1e-8)
    np.testing.assert_allclose(float(_last(new)[0]), exact[1], rtol=0, atol=1e-8)


@pytest.mark.parametrize("variant", ["stage-loop", pytest.param("unrolled", marks=pytest.mark.slow)])
def test_grad_through_recursive_checkpoint_adjoint(variant):
    """d u(T)/d u0 and d z(T)/d a by reverse mode agree with the closed form.

    u(T) = 1/(1 + (1/u0 - 1) e^{-T})  →  du/du0 = e^{-T} / (u0^2 (1 + (1/u0 - 1) e^{-T})^2);
    z0(T) = sin(a T) for z(0) = (0, 1)  →  d z0(T)/da = T cos(a T).
    """

    def loss(p, solver):
        u0, a = p
        sol = diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), solver, 0.0, T1, 0.01, dict(Y0, u=u0), args=a,
                                  stepsize_controller=pid(1e-9, 1e-9),
                                  adjoint=diffrax.RecursiveCheckpointAdjoint(), max_steps=256)
        return sol.ys["u"][-1] + sol.ys["z"][-1, 0]

    p = (F(0.2), F(A_ROT))
    g = jax.jit(jax.grad(lambda p: loss(p, VARIANTS[variant])))(p)
    assert all(np.isfinite(float(x)) for x in g)
    u0, e = 0.2, math.exp(-T1)
    np.testing.assert_allclose(float(g[0]), e / (u0**2 * (1 + (1 / u0 - 1) * e) ** 2), rtol=1e-6)
    np.testing.assert_allclose(float(g[1]), T1 * math.cos(A_ROT * T1), rtol=1e-6)


# --- Ros34PW2: linearly implicit Rosenbrock-W method with a structured Jacobian ----------------
from cyclerail.solver import BlockJacobian, Ros34PW2  # noqa: E402

# Non-autonomous, nonlinear 4-state problem: a pendulum driven in time, a state it drives, and
# a stiff (rate 50) first-order lag of the pendulum angle.
def _driven(t, y, args):
    return jnp.stack([y[1], -jnp.sin(y[0]) + 0.1 * jnp.cos(3 * t), -y[2] * y[0] + jnp.sin(t),
                      -50.0 * (y[3] - y[0])])


Y0_DRIVEN = jnp.array([1.0, 0.0, 1.0, 0.5])
JACOBIANS = {"none (explicit W)": BlockJacobian(blocks=()),
             "dense": BlockJacobian(blocks=((0, 1, 2, 3),)),
             "blocks + shared": BlockJacobian(blocks=((2,), (3,)), shared=(0, 1))}


@pytest.fixture(scope="module")
def driven_reference():
    return diffrax.diffeqsolve(diffrax.ODETerm(_driven), diffrax.Tsit5(), 0.0, 2.0, 1e-3, Y0_DRIVEN,
                               stepsize_controller=diffrax.PIDController(rtol=1e-13, atol=1e-13),
                               max_steps=100_000).ys[-1]


@pytest.mark.parametrize("name", list(JACOBIANS))
def test_ros34pw2_is_third_order_for_any_jacobian_approximation(name, driven_reference):
    """The W-method property: order 3 whatever matrix stands in for J (here: 0, exact, partial).

    Constant steps h = 2/80 … 2/320 (small enough for the explicit variant's stability on the
    rate-50 mode); halving h must divide the global error by 2³ = 8 (observed order 2.8–3.2).
    """
    errs = []
    for n in (80, 160, 320):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(_driven), Ros34PW2(jacobian=JACOBIANS[name]), 0.0, 2.0,
                                  2.0 / n, Y0_DRIVEN, max_steps=1000)
        errs.append(float(jnp.max(jnp.abs(sol.ys[-1] - driven_reference))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 2.8) & (orders < 3.2)), (errs, orders)


def test_block_jacobian_values_and_grouping():
    """Blocks, shared columns, shared diagonal and ∂f/∂t equal jax.jacfwd entries (hand-checked rows)."""
    bj = JACOBIANS["blocks + shared"]
    t, y = 0.3, jnp.array([0.7, -0.2, 1.3, 0.4])
    f, (jb, jc, ds), ft = bj(lambda tt, z: _driven(tt, z, None), t, y)
    full = np.asarray(jax.jacfwd(_driven, argnums=1)(t, y, None))
    np.testing.assert_allclose(np.asarray(f), np.asarray(_driven(t, y, None)), rtol=1e-14)
    # block (2,): ∂f2/∂y2 = -y0; block (3,): ∂f3/∂y3 = -50
    np.testing.assert_allclose([float(jb[0][0, 0]), float(jb[1][0, 0])], [-0.7, -50.0], rtol=1e-14)
    np.testing.assert_allclose(np.asarray(jc[0]), full[2:3, 0:2], rtol=1e-14)  # row 2, columns 0,1
    np.testing.assert_allclose(np.asarray(jc[1]), full[3:4, 0:2], rtol=1e-14)
    np.testing.assert_allclose(np.asarray(ds), [full[0, 0], full[1, 1]], rtol=1e-14)
    # ∂f/∂t = (0, -0.3 sin 3t, cos t, 0)
    np.testing.assert_allclose(np.asarray(ft), [0.0, -0.3 * math.sin(0.9), math.cos(0.3), 0.0], atol=1e-14)


def test_ros34pw2_is_stable_far_beyond_the_explicit_limit():
    """Stiff linear system (eigenvalues −1, −2000, −50 ± 400i) with h = 0.01, i.e. h·2000 = 20:

    an explicit method diverges (Tsit5's real stability interval is ~3.5), the W-method with the
    exact (dense) Jacobian is L-stable and matches expm(M t) y0; with J = 0 it blows up too.
    """
    h, n = 0.01, 100
    exact = linear_exact(1.0)
    good = diffrax.diffeqsolve(diffrax.ODETerm(linear), Ros34PW2(jacobian=BlockJacobian(blocks=((0, 1, 2, 3),))),
                               0.0, 1.0, h, Y0_STIFF, max_steps=n + 1).ys[-1]
    np.testing.assert_allclose(np.asarray(good), exact, rtol=2e-3, atol=2e-4)
    bad = diffrax.diffeqsolve(diffrax.ODETerm(linear), Ros34PW2(), 0.0, 1.0, h, Y0_STIFF, max_steps=n + 1).ys[-1]
    assert not np.all(np.abs(np.asarray(bad)) < 10.0)


def test_ros34pw2_adaptive_with_stale_jacobian_matches_exact():
    """Adaptive (PID, rtol 1e-8) with J refreshed only every 4th step: still the exact solution."""
    ts = jnp.linspace(0.0, 1.0, 5)
    for every in (1, 4):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(linear),
                                  Ros34PW2(jacobian=BlockJacobian(blocks=((0, 1, 2, 3),)), jacobian_every=every),
                                  0.0, 1.0, 1e-4, Y0_STIFF, saveat=diffrax.SaveAt(ts=ts),
                                  stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8), max_steps=20_000)
        np.testing.assert_allclose(np.asarray(sol.ys[-1]), linear_exact(1.0), rtol=1e-5, atol=1e-7)
        # dense output (cubic Hermite) between steps
        np.testing.assert_allclose(np.asarray(sol.ys[2]), linear_exact(0.5), rtol=1e-5, atol=1e-7)
