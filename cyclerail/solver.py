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
