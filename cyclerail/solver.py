"""Explicit embedded Runge–Kutta solvers for diffrax, fast on small stiff-ish ODEs (``FastTsit5``).

Why this exists
---------------
The cycle ODE (39 states, ``cyclerail.cycle.vector_field``) is stability-limited: eigenvalues of
~1e6 1/s (chamber/ICV coupling, valve contact oscillations) hold an explicit solver at ~1.5 µs
steps, ~700 000 steps (accepted + rejected) per simulated second at 1500 rpm. Per step, the cost
is per-operation overhead of XLA:CPU, not arithmetic. One right-hand-side (RHS) evaluation costs
~3.2 µs in a plain loop (diffrax.Euler, constant steps), so Tsit5's 6 evaluations per step
should cost ~20 µs; diffrax.Tsit5 takes 50–120 µs per step (it varies a lot between processes and
with the load of the 2-core machine; 72–78 µs typical).

Measured causes (2-core CPU, jax 0.10.2, diffrax 0.7.2; ``benchmarks/solver_compare.py``):

1. XLA:CPU's thunk executor runs a sequence of kernels (a while-loop body, a conditional branch,
   the entry computation) in a cheap *sequential* mode only if every buffer the sequence touches
   is ≤ 512 bytes; otherwise it schedules the kernels as a dependency graph on the thread pool,
   which costs ~0.1 µs per kernel and more when the other core is busy (visible with
   ``TF_CPP_VMODULE=thunk_executor=3``: "is_sequential=false, small_buffers=false"). The RHS is
   ~72 small fused kernels. diffrax's stage loop writes every stage into a ``(7, 39)`` float64
   buffer (2184 bytes), so its body always runs in graph mode: ~7 µs per stage instead of ~3.
   ``SaveAt(ts=...)`` does the same to the whole step: the save buffers are carried through the
   integration loop, so even a straight-line step costs 60–66 µs instead of ~20 µs. Neither
   ``scan_kind`` ("lax": same, "bounded": ~1.6× slower) nor any XLA flag tried
   (``xla_cpu_copy_insertion_use_region_analysis``, ``xla_cpu_use_fusion_emitters=false``,
   ``xla_cpu_use_xnnpack=false``, ``xla_cpu_use_onednn=false``, ``xla_cpu_enable_fast_math``,
   ``xla_backend_optimization_level=1``, the xnn/ynn fusion types; ``xla_cpu_use_thunk_runtime``
   is gone) changes this; the 512-byte threshold is not a flag. Here the stages run as the body
   of a ``lax.cond`` whose predicate is "the step is finite": XLA:CPU gives a conditional branch
   its own thunk sequence, which touches only ``(39,)`` vectors and stays sequential.
2. An elementwise stage combination ``y0 + Σ a_ij k_j`` is fused into (recomputed inside) each
   of the RHS's ~70 consumer kernels: unrolled stages written as multiply–add chains cost
   37–44 µs per step. Written as one reduction over the stacked ``[y0, k_0, …]``
   (:func:`_combine`) it is computed once: ~19 µs per step in a bare loop (= 6 RHS).
   (``lax.optimization_barrier`` does not help: XLA:CPU removes it before fusion.)

Result on the cycle model (``python -m benchmarks.solver_compare --variants``: 2 revolutions at
1500 rpm, fixed rail, PID 1e-6, ``SaveAt(ts, fn)``; 2-core machine shared with two other jobs,
benchmark pinned to one core): diffrax.Tsit5 73.7 µs/step = 54.6 s per simulated second,
FastTsit5 20.5 µs/step = 15.2 s/s (3.6×); ``isolate_stages=False`` 60.1 µs/step (cause 1);
``unroll=False`` 21.5 µs/step. Unpinned on the same loaded machine: 109 vs 30 µs/step (3.6×).
The delivered mass over the run agrees to 2.3e-7 relative, the same as diffrax.Tsit5 against
itself with y0 moved by one ulp (1.2e-7): the model's accept/reject sequence is chaotic under
last-bit changes, so runs agree to integration accuracy, not to rounding.

What is the same as diffrax's solver of the same tableau
--------------------------------------------------------
The tableau (``diffrax.Tsit5.tableau``), the embedded error estimate ``Σ b_err,i k_i``, FSAL, the
stage times (``c_i == 1`` evaluates exactly at ``t1``), the dense output (the same
``interpolation_cls`` fed the same stacked ``k``) and the order come from diffrax's own class.
Under the same controller FastTsit5 takes the same steps as diffrax.Tsit5 on non-chaotic
problems and agrees to rounding (``tests/test_solver.py``). diffrax.Tsit5 stays the reference.

Differences, by design:

* The first FSAL value ``f(t0, y0)`` is evaluated once in :meth:`init` (outside the integration
  loop). After a jump (``made_jump``: only with ``jump_ts``, otherwise diffrax passes a static
  ``False``) it is re-evaluated under ``lax.cond(eqxi.unvmap_any(made_jump), …)``, as diffrax does.
* ODE use only (``ODETerm`` or any term with ``vf``/``contr``/``prod``): no ``vf_prod`` path for
  "expensive" vector fields, no SDEs, no ``MultiTerm``.
* ``unroll=True`` (default) traces the RHS once per stage, 7 times for Tsit5: compiling the cycle
  model takes 1.3–2.3× as long as with diffrax.Tsit5 (14.5 s instead of 6.3 s pinned, 10.7 s
  instead of 8.4 s unpinned, loaded machine). ``unroll=False`` runs the stages in a
  ``lax.fori_loop`` whose carry holds each ``k`` as its own ``(n,)`` array (no stage buffer, all
  buffers small) and traces the RHS once: 8.8 s compile (-40 %), 5 % slower steps.
  In the production driver (``cyclerail.simulation``, every state saved on a 0.5° grid) the
  stage loop is also the faster stepper (28.3 vs 31.9 µs per step, 2026-12-12,
  ``python -m benchmarks.solver_compare --driver``), so ``SolverOptions.unroll_stages`` is
  False by default there; the class default here stays ``unroll=True``.
* ``isolate_stages=False`` drops the ``lax.cond`` (for measurements).
* Under ``jax.vmap`` the buffers are ``(batch, n)``, so the 512-byte rule does not apply; per-op
  overhead is then shared by the batch anyway.

Public API
----------
``FastTsit5(unroll=True, isolate_stages=True)`` and ``FastDopri5(...)``: drop-in for
``diffrax.Tsit5()`` / ``diffrax.Dopri5()`` in ``diffrax.diffeqsolve`` (adaptive controllers,
``SaveAt(ts=..., fn=...)``, ``ClipStepSizeController(step_ts=..., jump_ts=...)``, ``throw=False``,
``jax.vmap``, reverse-mode autodiff through ``RecursiveCheckpointAdjoint``). ``AbstractFastERK``
builds the same for any explicit ``diffrax.ButcherTableau`` (set the class variables
``tableau`` and ``interpolation_cls`` and the method ``order``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

__all__ = ["AbstractFastERK", "FastTsit5", "FastDopri5"]


def _combine(coeffs, ks, base=None):
    """``base + Σ_j coeffs[j] ks[j]`` leaf-wise, as ONE reduction over the stacked operands.

    ``coeffs`` are static floats (zeros dropped), or a traced 1-D array (used by the stage loop;
    then all ``ks`` are used). The reduction ``Σ_j w_j [base, k_0, k_1, …]_j`` is materialised
    once by XLA, whereas an elementwise multiply–add chain would be recomputed inside every
    consumer kernel of the right-hand side (cause 2 in the module docstring).
    """
    if isinstance(coeffs, jax.Array):
        w, xs = coeffs, list(ks)
        if base is not None:
            w, xs = jnp.concatenate([jnp.ones((1,), w.dtype), w]), [base] + xs
    else:
        terms = [(float(a), k) for a, k in zip(coeffs, ks) if float(a) != 0.0]
        if base is not None:
            terms = [(1.0, base)] + terms
        if not terms:
            return jtu.tree_map(jnp.zeros_like, ks[0])
        if len(terms) == 1 and terms[0][0] == 1.0:
            return terms[0][1]
        w, xs = np.array([a for a, _ in terms]), [x for _, x in terms]

    def leaf(*xl):
        ww = jnp.asarray(w, dtype=xl[0].dtype).reshape((-1,) + (1,) * jnp.ndim(xl[0]))
        return jnp.sum(ww * jnp.stack(xl), axis=0)

    return jtu.tree_map(leaf, *xs)


def _nan_like(tree):
    return jtu.tree_map(lambda x: jnp.full(jnp.shape(x), jnp.nan, jnp.result_type(x)), tree)


class AbstractFastERK(diffrax.AbstractAdaptiveSolver):
    """Explicit embedded Runge–Kutta method for diffrax without a stage buffer.

    Subclasses set ``tableau`` (an explicit ``diffrax.ButcherTableau``), ``interpolation_cls``
    (a diffrax local interpolation taking ``t0, t1, y0, y1, k`` with ``k`` the stacked stages) and
    ``order``. The solver state is ``f(t0, y0)`` for FSAL tableaus, ``None`` otherwise.

    Fields: ``unroll`` (stages unrolled in Python with static coefficients, default; or a
    ``lax.fori_loop`` over stages, less compile time), ``isolate_stages`` (run the stages as a
    ``lax.cond`` branch, default; see the module docstring).
    """

    term_structure: ClassVar = diffrax.AbstractTerm
    tableau: ClassVar[diffrax.ButcherTableau]
    interpolation_cls: ClassVar[Callable[..., diffrax.AbstractLocalInterpolation]]
    unroll: bool = eqx.field(default=True, static=True)
    isolate_stages: bool = eqx.field(default=True, static=True)

    def __check_init__(self):
        if type(self).tableau.implicit:
            raise ValueError("AbstractFastERK needs an explicit tableau")

    def init(self, terms, t0, t1, y0, args):
        del t1
        return terms.vf(t0, y0, args) if self.tableau.fsal else None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tab = self.tableau
        ns = tab.num_stages

        def stages():
            dt = t1 - t0
            control = terms.contr(t0, t1)

            if tab.fsal:
                f0 = solver_state
                if made_jump is not False:  # statically False unless jump_ts are in use
                    f0 = jax.lax.cond(eqxi.unvmap_any(made_jump), lambda: terms.vf(t0, y0, args), lambda: f0)
            else:
                f0 = terms.vf(t0, y0, args)
            k0 = terms.prod(f0, control)

            if self.unroll:
                ks, f_last, yi = [k0], f0, y0
                for c_i, a_i in zip(tab.c, tab.a_lower):
                    yi = _combine(a_i, ks, base=y0)
                    # as diffrax: c == 1 evaluates exactly at t1 (no floating-point error)
                    t_i = t1 if float(c_i) == 1.0 else t0 + float(c_i) * dt
                    f_last = terms.vf(t_i, yi, args)
                    ks.append(terms.prod(f_last, control))
                ks = tuple(ks)
            else:
                a = np.zeros((ns, ns))
                for i, a_i in enumerate(tab.a_lower):
                    a[i + 1, : i + 1] = a_i
                c = np.concatenate([[0.0], tab.c])

                def body(s, carry):
                    ks, _ = carry
                    yi = _combine(jnp.asarray(a)[s], ks, base=y0)
                    c_s = jnp.asarray(c)[s]
                    f = terms.vf(jnp.where(c_s == 1.0, t1, t0 + c_s * dt), yi, args)
                    k = terms.prod(f, control)
                    ks = tuple(jtu.tree_map(_select(s == j), k, kj) for j, kj in enumerate(ks))
                    return ks, (f, yi)

                ks0 = (k0,) + tuple(jtu.tree_map(jnp.zeros_like, k0) for _ in range(ns - 1))
                ks, (f_last, yi) = jax.lax.fori_loop(1, ns, body, (ks0, (f0, y0)))
            y1 = yi if tab.ssal else _combine(tab.b_sol, ks, base=y0)
            y_error = _combine(tab.b_error, ks)
            return y1, y_error, ks, (f_last if tab.fsal else None)

        if self.isolate_stages:
            # The stages as a conditional branch: their own (small-buffer, sequential) thunk
            # sequence on XLA:CPU. True for every finite step; otherwise NaNs come out.
            def not_finite():
                k_nan = _nan_like(y0)
                return _nan_like(y0), _nan_like(y0), (k_nan,) * ns, (_nan_like(solver_state) if tab.fsal else None)

            finite = eqxi.unvmap_all(jnp.isfinite(t1 - t0))
            y1, y_error, ks, f_last = jax.lax.cond(finite, stages, not_finite)
        else:
            y1, y_error, ks, f_last = stages()
        dense_info = dict(y0=y0, y1=y1, k=jtu.tree_map(lambda *x: jnp.stack(x), *ks))
        return y1, y_error, dense_info, f_last, diffrax.RESULTS.successful


def _select(pred):
    """``lambda new, old: where(pred, new, old)`` (stage-slot update of the loop variant)."""
    return lambda new, old: jnp.where(pred, new, old)


class FastTsit5(AbstractFastERK):
    """Tsitouras' 5(4) method: diffrax.Tsit5's tableau and 5th-order interpolation, no stage buffer.

    7 stages, FSAL, embedded 4th-order error estimate. Same steps and solution as
    ``diffrax.Tsit5()`` to rounding; ~3.5× less wall time per step on the cycle model
    (module docstring).
    """

    tableau: ClassVar[diffrax.ButcherTableau] = diffrax.Tsit5.tableau
    interpolation_cls: ClassVar = diffrax.Tsit5.interpolation_cls

    def order(self, terms):
        return 5


class FastDopri5(AbstractFastERK):
    """Dormand–Prince 5(4): diffrax.Dopri5's tableau and interpolation, no stage buffer."""

    tableau: ClassVar[diffrax.ButcherTableau] = diffrax.Dopri5.tableau
    interpolation_cls: ClassVar = diffrax.Dopri5.interpolation_cls

    def order(self, terms):
        return 5


# =============================================================================================
# Linearly implicit (Rosenbrock-W) solver with a cheap, structured Jacobian approximation
# =============================================================================================
class BlockJacobian(eqx.Module):
    """Structured approximation of the Jacobian of a flat vector field, for :class:`Ros34PW2`.

    ``blocks``: static ``(n_blocks, b)`` table of flat state indices; ``shared``: flat indices
    of states that every block depends on. The approximation keeps

    * ``∂f_i/∂y_j`` for ``i, j`` in the same block (dense ``b × b`` blocks),
    * ``∂f_i/∂y_s`` for ``i`` in a block and ``s`` shared (the block rows' dependence on shared
      states), and the diagonal ``∂f_s/∂y_s`` of the shared rows,

    and sets everything else to 0 (those couplings are integrated explicitly). This is block
    lower-triangular, so ``(I/(hγ) − J) x = r`` is solved exactly: the shared states by a
    division, then each block by its own LU factorisation (``jax.scipy.linalg``).

    Cost: one linearisation and ``b + len(shared) + 1`` Jacobian–vector products, not
    ``n_blocks·b + …``: the tangent for block column ``p`` is the sum of the basis vectors
    ``e_{blocks[k, p]}`` over all blocks ``k`` (Curtis–Powell–Reid grouping). That is exact when no
    row of block ``k`` depends on a state of another block (true for the plungers of the cycle
    model); otherwise it is still a valid W-method matrix, only a less accurate one. The last
    tangent is the time direction: ``∂f/∂t`` for the stage equations of a non-autonomous problem
    whose stiff modes are driven in time (a plunger on a moving cam).

    Every array the stage solves touch is kept per block (``b × b`` float64 ≤ 512 bytes for
    ``b ≤ 8``), see the XLA:CPU note in the module docstring.
    """

    blocks: tuple = eqx.field(static=True)
    shared: tuple = eqx.field(static=True, default=())

    @property
    def idx(self):
        return np.asarray(self.blocks, dtype=np.int64).reshape(len(self.blocks), -1)

    @property
    def sidx(self):
        return np.asarray(self.shared, dtype=np.int64).reshape(-1)

    def tangents(self, n):
        idx, sidx = self.idx, self.sidx
        b, s = idx.shape[1], sidx.size
        dy = np.zeros((b + s + 1, n))
        for p in range(b):
            dy[p, idx[:, p]] = 1.0
        for q in range(s):
            dy[b + q, sidx[q]] = 1.0
        dt = np.zeros((b + s + 1,))
        dt[-1] = 1.0
        return dt, dy

    def __call__(self, fn, t, y):
        """``(f(t, y), (J_blocks, J_shared_cols, d_shared), ∂f/∂t)``.

        ``J_blocks``: tuple of ``(b, b)``; ``J_shared_cols``: tuple of ``(b, s)``; ``d_shared``: ``(s,)``.
        """
        idx, sidx = self.idx, self.sidx
        b, s = idx.shape[1], sidx.size
        dt, dy = self.tangents(y.shape[0])
        f, lin = jax.linearize(fn, t, y)
        cols = jax.vmap(lin)(jnp.asarray(dt, dtype=y.dtype), jnp.asarray(dy, dtype=y.dtype))  # (b+s+1, n)
        jb = tuple(cols[:b, idx[k]].T for k in range(idx.shape[0]))
        jc = tuple(cols[b:b + s, idx[k]].T for k in range(idx.shape[0]))
        ds = jnp.stack([cols[b + q, sidx[q]] for q in range(s)]) if s else jnp.zeros((0,), y.dtype)
        return f, (jb, jc, ds), cols[-1]

    def factor(self, jac, hg):
        """Inverses of the blocks of ``I/(hγ) − J`` and of the shared diagonal.

        Explicit ``b × b`` inverses (``jnp.linalg.inv``) once per step, so that each of the
        four stage solves is one small matrix–vector product per block: measured cheaper on
        XLA:CPU than ``lu_factor`` + four ``lu_solve`` (the triangular solves and pivot
        permutations are many tiny kernels). The blocks are well conditioned for the step
        sizes the controller takes (``I/(hγ)`` dominates as h → 0).
        """
        jb, jc, ds = jac
        b = self.idx.shape[1]
        eye = jnp.eye(b, dtype=ds.dtype)
        invs = tuple(jnp.linalg.inv(eye / hg - j) for j in jb)
        return invs, jc, 1.0 / (1.0 / hg - ds)

    def solve(self, fac, hg, r):
        """``x`` with ``(I/(hγ) − J) x = r`` for the block lower-triangular J (see class docstring)."""
        invs, jc, dinv = fac
        idx, sidx = self.idx, self.sidx
        out = r * hg
        xs = None
        if sidx.size:
            xs = r[sidx] * dinv
            out = out.at[sidx].set(xs)
        for k in range(idx.shape[0]):
            rk = r[idx[k]] if xs is None else r[idx[k]] + jc[k] @ xs
            out = out.at[idx[k]].set(invs[k] @ rk)
        return out


class AbstractRosenbrockW(diffrax.AbstractAdaptiveSolver):
    """Rosenbrock-W method (linearly implicit, order conditions hold for ANY Jacobian matrix).

    Stage equations in the transformed form of Hairer & Wanner (Solving ODEs II, IV.7, (7.25)),
    which needs no matrix–vector products with J:

        (I/(h γ) − J) u_i = f(t0 + α_i h, y0 + Σ_j a_ij u_j) + Σ_j (c_ij / h) u_j,
        y1 = y0 + Σ_j m_j u_j,   error = Σ_j (m_j − m̂_j) u_j,

    with ``a = α Γ⁻¹``, ``c = diag(1/γ) − Γ⁻¹``, ``m = b Γ⁻¹``, ``m̂ = b̂ Γ⁻¹`` from the classical
    coefficients (α, Γ, b, b̂). The ∂f/∂t term is omitted (allowed: a W-method may use any
    approximation of the Jacobian of the autonomised system, here one with a zero time column).
    J is :class:`BlockJacobian` (``jacobian``) evaluated at the start of the step: it is carried
    in the solver state together with ``f(t0, y0)``, both computed at the END of the previous
    accepted step (one linearisation gives both), so a rejected step re-uses them. Dense output:
    cubic Hermite from ``f(t0, y0)`` and ``f(t1, y1)``. Flat 1-D states and ``ODETerm`` only.
    ``jacobian_every = N`` re-linearises only every N-th accepted step (a W-method stays of order
    3 with a stale J; ``f`` and ``∂f/∂t`` are fresh every step).

    Measured on the cycle model (1500 rpm, 50 % IMV, fixed rail 1500 bar, 2 revolutions, J =
    ``cycle.stiff_jacobian``; 2-core machine under load 4–9, so only ratios in one process):
    rtol = atol = 1e-4: 12 336 + 1 377 steps (J every step) and 13 135 + 1 788 (every 4th), vs
    55 336 + 3 865 for FastTsit5 at 1e-6 — 4× fewer steps, with cycle-mean delivery within
    1.3e-5 of FastTsit5 at 1e-9. Per step 97 µs (every 4th) / 135 µs vs 54 µs for FastTsit5 in
    the bare benchmark loop (2.3× faster per simulated second), but in ``cyclerail.simulate``
    (``SaveAt(ts, fn)`` of all traces, parameters as arguments) the gain was eaten: 4.8 s vs
    4.2 s for 2 revolutions. Without ∂f/∂t the plunger-on-cam rows gave errors 1000× larger;
    with the linearisation inside the stage branch, 150 instead of ~70 µs per step.
    """

    term_structure: ClassVar = diffrax.ODETerm
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k
    alpha: ClassVar[np.ndarray]
    gamma_matrix: ClassVar[np.ndarray]
    b_sol: ClassVar[np.ndarray]
    b_emb: ClassVar[np.ndarray]
    jacobian: BlockJacobian = eqx.field(default_factory=lambda: BlockJacobian(blocks=()))
    isolate_stages: bool = eqx.field(default=True, static=True)
    isolate_jacobian: bool = eqx.field(default=True, static=True)
    jacobian_every: int = eqx.field(default=1, static=True)

    @classmethod
    def _transformed(cls):
        G = np.asarray(cls.gamma_matrix, dtype=np.float64)
        gam = float(G[0, 0])
        Gi = np.linalg.inv(G)
        a = np.asarray(cls.alpha, dtype=np.float64) @ Gi
        c = np.diag(1.0 / np.diag(G)) - Gi
        m = np.asarray(cls.b_sol) @ Gi
        mh = np.asarray(cls.b_emb) @ Gi
        t = np.asarray(cls.alpha).sum(axis=1)
        gi = G.sum(axis=1)
        return gam, a, c, m, m - mh, t, gi

    def _linearise(self, terms, t, y, args):
        fn = lambda tt, z: terms.vf(tt, z, args)  # noqa: E731
        if len(self.jacobian.blocks) == 0:
            f, ft = jax.jvp(lambda tt: fn(tt, y), (t,), (jnp.ones_like(t),))
            return f, None, ft
        if self.isolate_jacobian:
            # own conditional branch: its (tangents, n) buffers must not pull the stage branch
            # out of XLA:CPU's sequential mode (module docstring)
            return jax.lax.cond(eqxi.unvmap_all(jnp.isfinite(t)), lambda: self.jacobian(fn, t, y),
                                lambda: jtu.tree_map(lambda a: jnp.full(a.shape, jnp.nan, a.dtype),
                                                     jax.eval_shape(lambda: self.jacobian(fn, t, y))))
        return self.jacobian(fn, t, y)

    def init(self, terms, t0, t1, y0, args):
        del t1
        if jnp.ndim(y0) != 1:
            raise ValueError("AbstractRosenbrockW needs a flat 1-D state (ravel the pytree)")
        f, jac, ft = self._linearise(terms, t0, y0, args)
        return f, jac, ft, jnp.zeros((), jnp.int32)

    def _relinearise(self, terms, t, y, args, jac_old, count):
        """State for the next step: ``f, ∂f/∂t`` always; J only every ``jacobian_every`` steps."""
        if self.jacobian_every <= 1 or jac_old is None:
            f, jac, ft = self._linearise(terms, t, y, args)
            return f, jac, ft, count + 1

        def fresh():
            return self._linearise(terms, t, y, args)

        def reuse():
            f, ft = jax.jvp(lambda tt: terms.vf(tt, y, args), (t,), (jnp.ones_like(t),))
            return f, jac_old, ft

        f, jac, ft = jax.lax.cond(eqxi.unvmap_any((count + 1) % self.jacobian_every == 0), fresh, reuse)
        return f, jac, ft, count + 1

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def order(self, terms):
        return 3

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        gam, a, c, m, e, tc, gi = self._transformed()
        ns = len(m)
        has_jac = len(self.jacobian.blocks) > 0

        def stages():
            h = t1 - t0
            f0, jb, ft, count = solver_state
            if made_jump is not False:
                f0, jb, ft = jax.lax.cond(eqxi.unvmap_any(made_jump), lambda: self._linearise(terms, t0, y0, args),
                                          lambda: (f0, jb, ft))
            hg = h * gam
            if has_jac:
                fac = self.jacobian.factor(jb, hg)

            def solve(r):
                return self.jacobian.solve(fac, hg, r) if has_jac else r * hg

            us = [solve(f0 + (float(gi[0]) * h) * ft)]
            for i in range(1, ns):
                yi = _combine(a[i, :i], us, base=y0)
                ti = t1 if float(tc[i]) == 1.0 else t0 + float(tc[i]) * h
                r = terms.vf(ti, yi, args)
                ci = [(float(c[i, j]), us[j]) for j in range(i) if c[i, j] != 0.0]
                if ci:
                    r = _combine([cc for cc, _ in ci], [u for _, u in ci]) / h + r
                us.append(solve(r + (float(gi[i]) * h) * ft))
            y1 = _combine(m, us, base=y0)
            y_err = _combine(e, us)
            return y1, y_err, f0

        if self.isolate_stages:
            def not_finite():
                nan = _nan_like(y0)
                return nan, nan, nan

            finite = eqxi.unvmap_all(jnp.isfinite(t1 - t0))
            y1, y_err, f0 = jax.lax.cond(finite, stages, not_finite)
        else:
            y1, y_err, f0 = stages()
        # The linearisation at (t1, y1) for the next step, OUTSIDE the stage branch: XLA:CPU
        # judges a conditional's branch "small-buffer" (sequential) including nested branches,
        # and the Jacobian's (tangents, n) buffers would pull the stages out of that mode
        # (measured: 150 instead of ~40 µs per step).
        new_state = self._relinearise(terms, t1, y1, args, solver_state[1], solver_state[3])
        h = t1 - t0
        dense_info = dict(y0=y0, y1=y1, k=jnp.stack([f0 * h, new_state[0] * h]))
        return y1, y_err, dense_info, new_state, diffrax.RESULTS.successful


class Ros34PW2(AbstractRosenbrockW):
    """ROS34PW2 (Rang & Angermann 2005, BIT 45:761): 4-stage Rosenbrock-W method, order 3 for
    any Jacobian approximation, embedded order 2, stiffly accurate, L-stable for the exact J.

    Coefficients as in PETSc's ``TSROSWRA34PW2`` (classical α, Γ, b, b̂ form).
    """

    alpha: ClassVar = np.array([[0.0, 0.0, 0.0, 0.0],
                                [8.7173304301691801e-01, 0.0, 0.0, 0.0],
                                [8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0],
                                [0.0, 0.0, 1.0, 0.0]])
    gamma_matrix: ClassVar = np.array([
        [4.3586652150845900e-01, 0.0, 0.0, 0.0],
        [-8.7173304301691801e-01, 4.3586652150845900e-01, 0.0, 0.0],
        [-9.0338057013044082e-01, 5.4180672388095326e-02, 4.3586652150845900e-01, 0.0],
        [2.4212380706095346e-01, -1.2232505839045147e+00, 5.4526025533510214e-01, 4.3586652150845900e-01]])
    b_sol: ClassVar = np.array([2.4212380706095346e-01, -1.2232505839045147e+00, 1.5452602553351020e+00,
                                4.3586652150845900e-01])
    b_emb: ClassVar = np.array([3.7810903145819369e-01, -9.6042292212423178e-02, 5.0000000000000000e-01,
                                2.1793326075422950e-01])
