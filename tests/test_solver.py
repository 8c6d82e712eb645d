"""cyclerail.solver: FastTsit5 / FastDopri5 against diffrax's own solvers and exact solutions.

The reference is diffrax.Tsit5 (same tableau, same controller): FastTsit5 must take the same
accepted/rejected steps at the same times and produce the same solution up to rounding (the only
difference is the summation order of the stage combinations). Exact solutions (worked out in the
comments) check that the reference itself is solving the right problem.
"""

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


def _assert_same_run(ref, new, *, rtol=RTOL_SAME):
    """Same accepted/rejected step counts, same step times and same states (rounding)."""
    for k in ("num_accepted_steps", "num_rejected_steps", "num_steps"):
        assert int(ref.stats[k]) == int(new.stats[k]), k
    assert ref.result == new.result
    t_ref, t_new = np.asarray(ref.ts), np.asarray(new.ts)
    ok = np.isfinite(t_ref)
    np.testing.assert_array_equal(ok, np.isfinite(t_new))
    np.testing.assert_allclose(t_new[ok], t_ref[ok], rtol=rtol, atol=0)
    for a, b in zip(jax.tree_util.tree_leaves(ref.ys), jax.tree_util.tree_leaves(new.ys)):
        a, b = np.asarray(a)[ok], np.asarray(b)[ok]
        scale = np.max(np.abs(a))
        np.testing.assert_allclose(b, a, rtol=0, atol=rtol * scale)


# --- step-for-step agreement with diffrax ------------------------------------------------------
def test_nonlinear_same_steps_as_diffrax_tsit5_and_exact():
    ref = _solve(diffrax.Tsit5(), nonlinear, Y0, T1, args=A_ROT)
    new = _solve(FastTsit5(), nonlinear, Y0, T1, args=A_ROT)
    assert int(ref.stats["num_accepted_steps"]) > 20  # a real adaptive run
    _assert_same_run(ref, new)
    # and both solve the right problem: end state vs the closed form, ~tolerance-sized error
    n = int(new.stats["num_accepted_steps"])
    exact = nonlinear_exact(T1, Y0, A_ROT)
    for k in exact:
        np.testing.assert_allclose(np.asarray(new.ys[k])[n - 1], np.asarray(exact[k]), rtol=0, atol=1e-6)


def test_stiff_linear_same_steps_including_rejections():
    # An I controller (the PI default rarely rejects here) at the stability boundary of λ = -2000.
    ctrl = diffrax.PIDController(rtol=1e-6, atol=1e-6, pcoeff=0.0, icoeff=1.0)
    ref = _solve(diffrax.Tsit5(), linear, Y0_STIFF, 0.2, ctrl=ctrl, dt0=1e-4)
    new = _solve(FastTsit5(), linear, Y0_STIFF, 0.2, ctrl=ctrl, dt0=1e-4)
    # stability-limited: Tsit5's real stability interval is |λ dt| ≲ 3.5, so dt ≲ 1.75 ms for
    # λ = -2000 → ≥ 115 steps over 0.2 s (the accuracy of the e^{-t} mode alone needs ~10), and
    # the controller, pushing dt up, keeps hitting the boundary and rejecting
    assert int(ref.stats["num_accepted_steps"]) >= 115
    assert int(ref.stats["num_rejected_steps"]) >= 5
    _assert_same_run(ref, new)
    n = int(new.stats["num_accepted_steps"])
    exact = jax.scipy.linalg.expm(M_STIFF * 0.2) @ Y0_STIFF
    np.testing.assert_allclose(np.asarray(new.ys)[n - 1], np.asarray(exact), rtol=0, atol=1e-5)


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


def test_jump_ts_reevaluates_first_stage():
    """A discontinuous RHS with jump_ts: after the jump the FSAL value must be recomputed.

    y' = -y + H(t - 0.5), y(0) = 1  →  y = e^{-t} for t < 0.5, y = 1 + (e^{-0.5} - 1) e^{-(t-0.5)}.
    A stale FSAL value (the left limit) would make the first post-jump step wrong by O(dt).
    """
    f = lambda t, y, args: -y + jnp.where(t >= 0.5, 1.0, 0.0)  # noqa: E731
    ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-9, atol=1e-9), jump_ts=jnp.array([0.5]))
    ref, new = (_solve(s, f, jnp.array([1.0]), 1.0, ctrl=ctrl) for s in (diffrax.Tsit5(), FastTsit5()))
    _assert_same_run(ref, new)
    n = int(new.stats["num_accepted_steps"])
    exact = 1 + (math.exp(-0.5) - 1) * math.exp(-0.5)
    assert abs(float(new.ys[n - 1, 0]) - exact) < 1e-8


def test_reverse_time_and_dopri5():
    ref = diffrax.diffeqsolve(diffrax.ODETerm(linear), diffrax.Dopri5(), 0.02, 0.0, -1e-4, Y0_STIFF,
                              stepsize_controller=diffrax.PIDController(rtol=1e-7, atol=1e-7),
                              saveat=diffrax.SaveAt(steps=True), max_steps=4096)
    new = diffrax.diffeqsolve(diffrax.ODETerm(linear), FastDopri5(), 0.02, 0.0, -1e-4, Y0_STIFF,
                              stepsize_controller=diffrax.PIDController(rtol=1e-7, atol=1e-7),
                              saveat=diffrax.SaveAt(steps=True), max_steps=4096)
    _assert_same_run(ref, new)
    r = _solve(diffrax.Tsit5(), nonlinear, Y0, T1, args=A_ROT, ctrl=diffrax.PIDController(rtol=1e-8, atol=1e-8))
    back = [diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), s, T1, 0.0, -0.01,
                                jax.tree_util.tree_map(lambda x: x[int(r.stats["num_accepted_steps"]) - 1], r.ys),
                                args=A_ROT, stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8))
            for s in (diffrax.Tsit5(), FastTsit5())]
    for k in Y0:  # integrating back recovers y0 (to tolerance), identically for both solvers
        np.testing.assert_allclose(np.asarray(back[1].ys[k][0]), np.asarray(back[0].ys[k][0]), rtol=RTOL_SAME)
        np.testing.assert_allclose(np.asarray(back[1].ys[k][0]), np.asarray(Y0[k]), atol=1e-6)


def test_throw_false_reports_max_steps():
    ref, new = (_solve(s, linear, Y0_STIFF, 0.05, dt0=1e-4, max_steps=8, throw=False,
                       ctrl=diffrax.PIDController(rtol=1e-6, atol=1e-6)) for s in (diffrax.Tsit5(), FastTsit5()))
    assert new.result == diffrax.RESULTS.max_steps_reached
    _assert_same_run(ref, new)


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
    single = np.stack([np.asarray(solve(u, FastTsit5())) for u in u0s])
    ref = jax.vmap(lambda u: solve(u, diffrax.Tsit5()))(u0s)
    np.testing.assert_allclose(np.asarray(batched), single, rtol=RTOL_SAME)
    np.testing.assert_allclose(np.asarray(batched), np.asarray(ref), rtol=RTOL_SAME)
    exact = jax.vmap(lambda u: nonlinear_exact(ts, dict(Y0, u=u), A_ROT)["u"])(u0s)
    np.testing.assert_allclose(np.asarray(batched), np.asarray(exact), atol=1e-7)


def test_vmap_with_jumps():
    """Batched made_jump (the lax.cond on unvmap_any) gives the unbatched answer for each member."""
    f = lambda t, y, args: -args * y + jnp.where(t >= 0.5, 1.0, 0.0)  # noqa: E731
    ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-9, atol=1e-9), jump_ts=jnp.array([0.5]))

    def solve(k, solver):
        return diffrax.diffeqsolve(diffrax.ODETerm(f), solver, 0.0, 1.0, 0.01, jnp.array([1.0]), args=k,
                                   stepsize_controller=ctrl, max_steps=4096).ys[-1, 0]

    ks = jnp.array([0.5, 1.0, 3.0])
    got = jax.vmap(lambda k: solve(k, FastTsit5()))(ks)
    ref = jnp.stack([solve(k, diffrax.Tsit5()) for k in ks])
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=RTOL_SAME)
    # closed form: y(1) = [e^{-k/2}] e^{-k/2} + (1 - e^{-k/2})/k
    exact = np.exp(-np.asarray(ks)) + (1 - np.exp(-np.asarray(ks) / 2)) / np.asarray(ks)
    np.testing.assert_allclose(np.asarray(got), exact, atol=1e-8)


def test_grad_through_recursive_checkpoint_adjoint():
    """d u(T)/d u0 and d z(T)/d a by reverse mode agree with diffrax.Tsit5 and the closed form.

    u(T) = 1/(1 + (1/u0 - 1) e^{-T})  →  du/du0 = e^{-T} / (u0^2 (1 + (1/u0 - 1) e^{-T})^2);
    z0(T) = sin(a T) for z(0) = (0, 1)  →  d z0(T)/da = T cos(a T).
    """

    def loss(p, solver):
        u0, a = p
        sol = diffrax.diffeqsolve(diffrax.ODETerm(nonlinear), solver, 0.0, T1, 0.01, dict(Y0, u=u0), args=a,
                                  stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-9),
                                  adjoint=diffrax.RecursiveCheckpointAdjoint(), max_steps=4096)
        return sol.ys["u"][-1] + sol.ys["z"][-1, 0]

    p = (jnp.asarray(0.2), jnp.asarray(A_ROT))
    g_new = jax.jit(jax.grad(lambda p: loss(p, FastTsit5())))(p)
    g_ref = jax.grad(lambda p: loss(p, diffrax.Tsit5()))(p)
    for a, b in zip(g_new, g_ref):
        assert np.isfinite(float(a))
        np.testing.assert_allclose(float(a), float(b), rtol=1e-10)
    u0, e = 0.2, math.exp(-T1)
    np.testing.assert_allclose(float(g_new[0]), e / (u0**2 * (1 + (1 / u0 - 1) * e) ** 2), rtol=1e-6)
    np.testing.assert_allclose(float(g_new[1]), T1 * math.cos(A_ROT * T1), rtol=1e-6)
