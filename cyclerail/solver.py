"""Explicit embedded Runge–Kutta solvers for diffrax with Python-unrolled stages (``FastTsit5``).

Why this exists
---------------
The cycle ODE (39 states, ``cyclerail.cycle.vector_field``) is stability-limited: eigenvalues of
~1e6 1/s (chamber/ICV coupling, valve contact oscillations) hold an explicit solver at ~2 µs steps,
~470 000–550 000 steps per simulated second. The cost per step is then dominated by per-operation
overhead of XLA:CPU, not by arithmetic, and diffrax's generic Runge–Kutta step
(``AbstractRungeKutta.step``) adds a lot of it: it runs the stages in an
``eqxi.while_loop(..., kind="checkpointed", buffers=...)`` and writes every stage's ``k`` into a
``(stages, n)`` buffer with ``.at[stage].set``, reading it back with a tableau-row dot product.
Measured on the 2-core development CPU (jax 0.10.2, diffrax 0.7.2, 1500 rpm fixed-rail cycle,
PID rtol = atol = 1e-6; numbers from ``python -m benchmarks.solver_compare``, see the table in its
docstring): one right-hand-side evaluation costs ~3 µs in a plain loop (diffrax.Euler: ~3.2 µs per
step), diffrax.Tsit5 costs ~70–75 µs per step for its 6 evaluations, i.e. ~50 µs of stage-loop
overhead per step. ``scan_kind="lax"`` (a plain ``lax.while_loop``, no checkpointing) is no
better (~72 µs) and ``scan_kind="bounded"`` is worse (~118 µs): the cost is the stage buffer and
the dynamic stage loop themselves, not the checkpointing. The solvers here unroll the stages in
Python with the tableau as static Python floats and keep each stage's ``k`` as its own value (no
buffer, no loop over stages), so XLA sees one straight-line step.

What is the same as diffrax's solver of the same tableau
--------------------------------------------------------
The tableau (``diffrax.Tsit5.tableau``), the embedded error estimate ``Σ b_err,i k_i``, FSAL, the
time points (``c_i == 1`` evaluates exactly at ``t1``), the dense output (the same
``interpolation_cls``, fed the same stacked ``k``) and the solver order are taken from diffrax's
own class, so under the same step-size controller ``FastTsit5`` takes the same steps as
``diffrax.Tsit5`` and its solution agrees to rounding (tests/test_solver.py checks this; the only
difference is the summation order of the stage combinations). diffrax.Tsit5 stays the reference
implementation.

Differences, by design:

* The first FSAL value ``f(t0, y0)`` is evaluated once in :meth:`init` (outside the integration
  loop) instead of by a longer first pass of the stage loop. After a jump (``made_jump``, only
  possible with ``jump_ts``; diffrax resolves it statically to ``False`` otherwise) the first
  stage is re-evaluated under a ``lax.cond`` on ``eqxi.unvmap_any(made_jump)``, as diffrax does.
* Only plain ODE-type use is intended (``ODETerm`` or any term with ``vf``/``contr``/``prod``); the
  vector field is evaluated with ``vf`` and multiplied by the control with ``prod`` (no
  ``vf_prod`` path for "expensive" vector fields, no SDEs, no MultiTerm/IMEX).
* The vector field is traced once per stage (7 traces for Tsit5 instead of 1), so compilation
  takes longer (a few seconds more for the cycle model; see the benchmark).

Public API
----------
``FastTsit5()`` and ``FastDopri5()``: drop-in for ``diffrax.Tsit5()`` / ``diffrax.Dopri5()`` in
``diffrax.diffeqsolve`` (adaptive controllers, ``SaveAt(ts=..., fn=...)``, ``SaveAt(dense=True)``,
``ClipStepSizeController(step_ts=..., jump_ts=...)``, ``throw=False``, ``jax.vmap``,
``RecursiveCheckpointAdjoint`` reverse-mode autodiff). ``AbstractFastERK`` builds the same for
any explicit ``diffrax.ButcherTableau`` (set the class variables ``tableau``,
``interpolation_cls`` and the method ``order``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

__all__ = ["AbstractFastERK", "FastTsit5", "FastDopri5"]


def _combine(coeffs, ks, base=None):
    """``base + Σ_j coeffs[j] ks[j]`` (leaf-wise; ``coeffs`` static floats, zeros dropped).

    Written as ONE reduction over the stacked operands, ``Σ_j w_j [base, k_0, k_1, ...]_j`` with
    ``w = [1, coeffs...]``, not as an elementwise multiply–add chain. This matters on XLA:CPU:
    an elementwise result is fused into (i.e. recomputed inside) every consumer fusion, and the
    cycle model's right-hand side reads its state through ~70 tiny fusions, so an elementwise
    stage combination is evaluated ~70 times per stage (measured: 37–44 µs per Tsit5 step vs
    ~19 µs with this form). A reduction is not duplicated into its consumers: it is computed
    once and materialised, like a hand-written RK loop would.
    """
    terms = [(float(a), k) for a, k in zip(coeffs, ks) if float(a) != 0.0]
    if base is not None:
        terms = [(1.0, base)] + terms
    if not terms:
        return jtu.tree_map(jnp.zeros_like, ks[0])
    w = np.array([a for a, _ in terms])

    def leaf(*xs):
        if len(xs) == 1 and w[0] == 1.0:
            return xs[0]
        ww = jnp.asarray(w, dtype=xs[0].dtype).reshape((-1,) + (1,) * xs[0].ndim)
        return jnp.sum(ww * jnp.stack(xs), axis=0)

    return jtu.tree_map(leaf, *[x for _, x in terms])


class AbstractFastERK(diffrax.AbstractAdaptiveSolver):
    """Explicit embedded Runge–Kutta method with its stages unrolled in Python.

    Subclasses set ``tableau`` (an explicit ``diffrax.ButcherTableau``), ``interpolation_cls``
    (a diffrax local interpolation taking ``t0, t1, y0, y1, k`` with ``k`` the stacked stages) and
    ``order``. The solver state is ``f0 = f(t0, y0)`` for FSAL tableaus, ``None`` otherwise.
    """

    term_structure: ClassVar = diffrax.AbstractTerm
    tableau: ClassVar[diffrax.ButcherTableau]
    interpolation_cls: ClassVar[Callable[..., diffrax.AbstractLocalInterpolation]]

    def __check_init__(self):
        tab = type(self).tableau
        if tab.implicit:
            raise ValueError("AbstractFastERK needs an explicit tableau")

    def init(self, terms, t0, t1, y0, args):
        del t1
        if self.tableau.fsal:
            return terms.vf(t0, y0, args)
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tab = self.tableau
        dt = t1 - t0
        control = terms.contr(t0, t1)

        def k_at(c, y):
            # As diffrax: c == 1 evaluates exactly at t1 (no floating-point error).
            t = t1 if float(c) == 1.0 else t0 + float(c) * dt
            f = terms.vf(t, y, args)
            return f, terms.prod(f, control)

        if tab.fsal:
            f0 = solver_state
            if made_jump is not False:  # statically False unless jump_ts are in use
                f0 = jax.lax.cond(eqxi.unvmap_any(made_jump), lambda: terms.vf(t0, y0, args), lambda: f0)
            ks = [terms.prod(f0, control)]
        else:
            ks = [k_at(tab.c1, y0)[1]]

        f_last = None
        yi = y0
        for c_i, a_i in zip(tab.c, tab.a_lower):
            yi = _combine(a_i, ks, base=y0)
            f_last, k_i = k_at(c_i, yi)
            ks.append(k_i)

        y1 = yi if tab.ssal else _combine(tab.b_sol, ks, base=y0)
        y_error = _combine(tab.b_error, ks)
        k_stacked = jtu.tree_map(lambda *x: jnp.stack(x), *ks)
        dense_info = dict(y0=y0, y1=y1, k=k_stacked)
        new_state = f_last if tab.fsal else None
        return y1, y_error, dense_info, new_state, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


class FastTsit5(AbstractFastERK):
    """Tsitouras' 5(4) method (diffrax.Tsit5's tableau and interpolation), stages unrolled.

    7 stages, FSAL, embedded 4th-order error estimate, 5th-order dense output. Same steps and
    solution as ``diffrax.Tsit5()`` to rounding, ~2× less overhead per step on small ODEs (see the
    module docstring for the measurements).
    """

    tableau: ClassVar[diffrax.ButcherTableau] = diffrax.Tsit5.tableau
    interpolation_cls: ClassVar = diffrax.Tsit5.interpolation_cls

    def order(self, terms):
        return 5


class FastDopri5(AbstractFastERK):
    """Dormand–Prince 5(4) (diffrax.Dopri5's tableau and interpolation), stages unrolled."""

    tableau: ClassVar[diffrax.ButcherTableau] = diffrax.Dopri5.tableau
    interpolation_cls: ClassVar = diffrax.Dopri5.interpolation_cls

    def order(self, terms):
        return 5
