"""cyclerail.solver: FastTsit5 / FastDopri5 against diffrax's own solvers and exact solutions.

The reference is diffrax.Tsit5 (same tableau, same controller). FastTsit5 combines the stages in a
different summation order, so results agree to rounding, not bit for bit. How far "rounding"
carries is set by the step-size controller, not by the solver: the embedded error estimate
Σ b_err,i k_i is a cancellation of O(dt f) terms down to O(rtol), so it carries only ~6–8
significant digits, and a last-bit change of the stages moves the next step size by ~1e-8
relative. Measured (tests below): diffrax.Tsit5 against *itself* with y0 perturbed by one ulp moves
the step times by 3e-8 (smooth problem), FastTsit5 against diffrax.Tsit5 by 4e-8; the dense
solution at fixed times agrees to 1.5e-15. On a stiff problem run at its stability boundary with
rejections, the accept/reject sequence is chaotic under any last-bit change (diffrax.Tsit5 under
the one-ulp perturbation takes 151 instead of 150 steps); there the test is that FastTsit5's
deviation from diffrax is no larger than diffrax's own one-ulp sensitivity.

Exact solutions (worked out in the comments) check that the reference itself is solving the right
problem.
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


# --- test problems ---------------------------------------------------------------------------
# Nonlinear, non-autonomous, pytree state:
#   u' = u (1 - u)            logistic:   u(t) = 1 / (1 + (1/u0 - 1) e^{-t})
#   w' = -2 t w               Gaussian:   w(t) = w0 exp(-t^2)
#   z' = [z1, -z0] * a        rotation:   z(t) = |z0| (sin(a t + φ), cos(a t + φ)), with a = args
def nonlinear(t, y, args):
    a = args
    return dict(u=y["u"] * (1 - y["u"]), w=-2 * t * y["w"], z=a * jnp.stack([y["z"][1], -y["z"][0]]))


def nonlinear_exact(t, y0, a):
    u0, w0, z0 = y0["u"], y0["w"], y0["z"]
    u = 1 / (1 + (1 / u0 - 1) * jnp.exp(-t))
    w = w0 * jnp.exp(-(t**2))
    c, s = jnp.cos(a * t), jnp.sin(a * t)
    z = jnp.stack([c * z0[0] + s * z0[1], -s * z0[0] + c * z0[1]])
    return dict(u=u, w=w, z=z)


Y0 = dict(u=jnp.asarray(0.2), w=jnp.asarray(1.5), z=jnp.array([0.0, 1.0]))
A_ROT = 3.0
T1 = 3.0

# Stiff-ish linear: y' = M y with eigenvalues -1, -2000 and -50 ± 400 i, so an explicit solver at
# rtol 1e-6 is held at the stability boundary of the fast modes (like the cycle model) and the
# controller rejects steps. Exact: y(t) = expm(M t) y0.
_S = np.array([[1.0, 0.3, -0.2, 0.1], [0.2, 1.0, 0.4, -0.3], [-0.1, 0.5, 1.0, 0.2], [0.3, -0.2, 0.1, 1.0]])
_D = np.array([[-1.0, 0, 0, 0], [0, -2000.0, 0, 0], [0, 0, -50.0, 400.0], [0, 0, -400.0, -50.0]])
M_STIFF = jnp.asarray(_S @ _D @ np.linalg.inv(_S))
Y0_STIFF = jnp.array([1.0, -0.5, 0.25, 2.0])


def linear(t, y, args):
    return M_STIFF @ y


def _solve(solver, f, y0, t1, *, args=None, ctrl=None, saveat=None, dt0=1e-2, max_steps=20_000, **kw):
    return diffrax.diffeqsolve(
        diffrax.ODETerm(f), solver, 0.0, t1, dt0, y0, args=args,
        stepsize_controller=ctrl if ctrl is not None else diffrax.PIDController(rtol=1e-8, atol=1e-8),
        saveat=saveat if saveat is not None else diffrax.SaveAt(steps=True), max_steps=max_steps, **kw,
    )


def _assert_same_run(ref, new, *, t_rtol=1e-6, y_rtol=1e-6):
    """Same accepted/rejected step counts, same step times and states (to controller rounding).

    ``t_rtol = 1e-6``: measured 4e-8 (see the module docstring), so 25× margin; a wrong tableau
    coefficient, a stale FSAL value or a wrong error estimate changes the steps at ≥ 1e-4.
    """
    for k in ("num_accepted_steps", "num_rejected_steps", "num_steps"):
        assert int(ref.stats[k]) == int(new.stats[k]), k
    assert ref.result == new.result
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
def test_nonlinear_same_steps_as_diffrax_tsit5_and_exact():
    ts = jnp.linspace(0.0, T1, 13)
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(steps=True), diffrax.SubSaveAt(ts=ts)])
    ref, new = (_solve(s, nonlinear, Y0, T1, args=A_ROT, saveat=saveat) for s in (diffrax.Tsit5(), FastTsit5()))
    assert int(ref.stats["num_accepted_steps"]) > 20  # a real adaptive run
    steps = lambda sol: dataclasses.replace(sol, ts=sol.ts[0], ys=sol.ys[0])  # noqa: E731
    _assert_same_run(steps(ref), steps(new))
    # the solution itself (dense output at fixed times, independent of where the steps fall)
    _assert_close_tree(ref.ys[1], new.ys[1], RTOL_SAME)
    # and both solve the right problem: end state vs the closed form, ~tolerance-sized error
    exact = nonlinear_exact(T1, Y0, A_ROT)
    for k in exact:
        np.testing.assert_allclose(np.asarray(new.ys[1][k])[-1], np.asarray(exact[k]), rtol=0, atol=1e-6)


def test_stiff_linear_same_steps():
    """Stiffness ratio 2000, PI controller, no rejections: the same steps as diffrax.Tsit5."""
    ctrl = diffrax.PIDController(rtol=1e-6, atol=1e-6, pcoeff=0.3, icoeff=0.3)
    ref = _solve(diffrax.Tsit5(), linear, Y0_STIFF, 0.1, ctrl=ctrl, dt0=1e-4)
    new = _solve(FastTsit5(), linear, Y0_STIFF, 0.1, ctrl=ctrl, dt0=1e-4)
    ts = np.asarray(new.ts)[np.isfinite(np.asarray(new.ts))]
    # explicit method near its stability limit: |λ_fast| dt reaches > 1 (Tsit5's limit is ≈ 3.5)
    assert 2000 * np.max(np.diff(ts)) > 1.0
    _assert_same_run(ref, new, t_rtol=1e-8, y_rtol=1e-8)  # measured 9e-11 for both
    exact = jax.scipy.linalg.expm(M_STIFF * 0.1) @ Y0_STIFF
    np.testing.assert_allclose(np.asarray(new.ys)[len(ts) - 1], np.asarray(exact), rtol=0, atol=1e-5)


def test_stiff_at_stability_boundary_deviation_is_rounding_sized():
    """I controller at the stability boundary of λ = -2000: step acceptance is chaotic.

    diffrax.Tsit5 itself changes its accept/reject sequence when y0 moves by one ulp, so FastTsit5
    must (a) deviate from diffrax.Tsit5 no more than 10× diffrax's own one-ulp deviation (dense
    output at fixed times), (b) take the same number of steps within ±3, (c) solve the problem
    (expm solution) to tolerance.
    """
    ctrl = diffrax.PIDController(rtol=1e-6, atol=1e-6, pcoeff=0.0, icoeff=1.0)
    ts = jnp.linspace(0.0, 0.2, 17)
    run = lambda s, y0: _solve(s, linear, y0, 0.2, ctrl=ctrl, dt0=1e-4, saveat=diffrax.SaveAt(ts=ts))  # noqa: E731
    ref = run(diffrax.Tsit5(), Y0_STIFF)
    ulp = run(diffrax.Tsit5(), Y0_STIFF * (1 + 2.0**-52))
    new = run(FastTsit5(), Y0_STIFF)
    assert int(ref.stats["num_rejected_steps"]) >= 5  # really at the boundary
    d_ulp = float(jnp.max(jnp.abs(ulp.ys - ref.ys)))
    d_new = float(jnp.max(jnp.abs(new.ys - ref.ys)))
    assert d_new <= 10 * d_ulp + 1e-14, (d_new, d_ulp)
    for k in ("num_accepted_steps", "num_rejected_steps"):
        assert abs(int(new.stats[k]) - int(ref.stats[k])) <= 3
    exact = jax.vmap(lambda t: jax.scipy.linalg.expm(M_STIFF * t) @ Y0_STIFF)(ts)
    np.testing.assert_allclose(np.asarray(new.ys), np.asarray(exact), rtol=0, atol=1e-5)


def test_dense_output_saveat_fn_and_clip_controller():
    """SaveAt(ts, fn) through the interpolation, step_ts via ClipStepSizeController, throw=False."""
    ts = jnp.linspace(0.0, T1, 17)
    fn = lambda t, y, args: dict(u=y["u"], r2=jnp.sum(y["z"] ** 2))  # noqa: E731
    ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-8, atol=1e-8),
                                          step_ts=jnp.array([0.7, 1.3, 2.9]))
    out = [_solve(s, nonlinear, Y0, T1, args=A_ROT, ctrl=ctrl, saveat=diffrax.SaveAt(ts=ts, fn=fn), throw=False)
           for s in (diffrax.Tsit5(), FastTsit5())]
    ref, new = out
    assert int(ref.stats["num_steps"]) == int(new.stats["num_steps"])
    for k in ("u", "r2"):
        np.testing.assert_allclose(np.asarray(new.ys[k]), np.asarray(ref.ys[k]), rtol=RTOL_SAME, atol=0)
    # the rotation preserves |z|^2 = 1 and u follows the logistic curve (closed form)
    np.testing.assert_allclose(np.asarray(new.ys["r2"]), 1.0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(new.ys["u"]), np.asarray(nonlinear_exact(ts, Y0, A_ROT)["u"]), atol=1e-7)


def test_fast_dopri5_same_steps_as_diffrax_dopri5():
    ctrl = diffrax.PIDController(rtol=1e-7, atol=1e-7)
    ref, new = (_solve(s, linear, Y0_STIFF, 0.02, ctrl=ctrl, dt0=1e-4) for s in (diffrax.Dopri5(), FastDopri5()))
    _assert_same_run(ref, new, t_rtol=1e-8, y_rtol=1e-8)


def test_reverse_time():
    """Integrating t: T → 0 from the exact y(T) recovers y0 (closed form)."""
    yT = nonlinear_exact(T1, Y0, A_ROT)
    back = diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), FastTsit5(), T1, 0.0, -0.01, yT, args=A_ROT,
                               stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8))
    for k in Y0:
        np.testing.assert_allclose(np.asarray(back.ys[k][0]), np.asarray(Y0[k]), atol=1e-6)


# --- order of convergence --------------------------------------------------------------------
@pytest.mark.parametrize("solver, order", [(FastTsit5(), 5), (FastDopri5(), 5)])
def test_order_of_convergence_constant_steps(solver, order):
    """Global error at T ∝ h^5: halving h divides the error by ~32 (log2 ratio ≈ 5)."""
    exact = nonlinear_exact(T1, Y0, A_ROT)

    @jax.jit
    def err(h):
        sol = diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), solver, 0.0, T1, h, Y0, args=A_ROT,
                                  stepsize_controller=diffrax.ConstantStepSize(), max_steps=512)
        return jnp.sqrt(sum(jnp.sum((sol.ys[k][-1] - exact[k]) ** 2) for k in exact))

    hs = T1 / np.array([16, 32, 64, 128])
    errs = np.array([float(err(h)) for h in hs])
    slopes = np.log2(errs[:-1] / errs[1:])
    assert np.all(slopes > order - 0.5), slopes
    assert np.all(slopes < order + 1.0), slopes  # not accidentally super-convergent: a real test


# --- transformations -------------------------------------------------------------------------
def test_vmap_matches_individual_solves():
    """vmap over initial conditions (each batch member gets its own steps) = one-by-one solves."""
    ts = jnp.linspace(0.0, T1, 5)

    def solve(u0, solver):
        y0 = dict(Y0, u=u0)
        return _solve(solver, nonlinear, y0, T1, args=A_ROT, saveat=diffrax.SaveAt(ts=ts)).ys["u"]

    u0s = jnp.array([0.05, 0.2, 0.6, 0.9])
    batched = jax.jit(jax.vmap(lambda u: solve(u, FastTsit5())))(u0s)
    single = np.stack([np.asarray(solve(u, FastTsit5())) for u in u0s[::3]])
    np.testing.assert_allclose(np.asarray(batched)[::3], single, rtol=RTOL_SAME)
    exact = jax.vmap(lambda u: nonlinear_exact(ts, dict(Y0, u=u), A_ROT)["u"])(u0s)
    np.testing.assert_allclose(np.asarray(batched), np.asarray(exact), atol=1e-7)


def test_jump_ts_reevaluates_first_stage_also_under_vmap():
    """A discontinuous RHS with jump_ts: after the jump the FSAL value must be recomputed.

    y' = -k y + H(t - 0.5), y(0) = 1  →  y(0.5) = e^{-k/2}, then y → 1/k + (y(0.5) - 1/k) e^{-k(t-0.5)},
    so y(1) = e^{-k} + (1 - e^{-k/2}) / k. A stale FSAL value (the left limit f = -k y) in the
    first post-jump step would force a rejection (step counts differ) and miss y(1) by O(1e-3).
    The batched run exercises the lax.cond on unvmap_any(made_jump).
    """
    f = lambda t, y, args: -args * y + jnp.where(t >= 0.5, 1.0, 0.0)  # noqa: E731
    ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-9, atol=1e-9), jump_ts=jnp.array([0.5]))

    def solve(k, solver):
        return _solve(solver, f, jnp.array([1.0]), 1.0, args=k, ctrl=ctrl, max_steps=256)

    ref, new = solve(1.0, diffrax.Tsit5()), solve(1.0, FastTsit5())
    # y' = -y at rtol 1e-9: the error estimate keeps only ~5 digits here, so step times agree to
    # ~7e-6 (measured)
    _assert_same_run(ref, new, t_rtol=1e-4, y_rtol=1e-4)
    ks = jnp.array([0.5, 1.0, 3.0])
    exact = np.exp(-np.asarray(ks)) + (1 - np.exp(-np.asarray(ks) / 2)) / np.asarray(ks)
    def last(sol):
        return sol.ys[sol.stats["num_accepted_steps"] - 1, 0]

    batched = jax.vmap(lambda k: last(solve(k, FastTsit5())))(ks)
    np.testing.assert_allclose(np.asarray(batched), exact, rtol=0, atol=1e-8)
    np.testing.assert_allclose(float(last(new)), exact[1], rtol=0, atol=1e-8)
    np.testing.assert_allclose(float(batched[1]), float(last(new)), rtol=1e-10)


def test_grad_through_recursive_checkpoint_adjoint():
    """d u(T)/d u0 and d z(T)/d a by reverse mode agree with the closed form.

    u(T) = 1/(1 + (1/u0 - 1) e^{-T})  →  du/du0 = e^{-T} / (u0^2 (1 + (1/u0 - 1) e^{-T})^2);
    z0(T) = sin(a T) for z(0) = (0, 1)  →  d z0(T)/da = T cos(a T).
    """

    def loss(p, solver):
        u0, a = p
        sol = diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), solver, 0.0, T1, 0.01, dict(Y0, u=u0), args=a,
                                  stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-9),
                                  adjoint=diffrax.RecursiveCheckpointAdjoint(), max_steps=256)
        return sol.ys["u"][-1] + sol.ys["z"][-1, 0]

    p = (jnp.asarray(0.2), jnp.asarray(A_ROT))
    g = jax.jit(jax.grad(lambda p: loss(p, FastTsit5())))(p)
    assert all(np.isfinite(float(x)) for x in g)
    u0, e = 0.2, math.exp(-T1)
    np.testing.assert_allclose(float(g[0]), e / (u0**2 * (1 + (1 / u0 - 1) * e) ** 2), rtol=1e-6)
    np.testing.assert_allclose(float(g[1]), T1 * math.cos(A_ROT * T1), rtol=1e-6)
