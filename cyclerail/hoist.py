"""Hoist the parameter-only part of a right-hand side out of the integration loop.

``f(t, y, args)`` of the cycle model computes, at every stage of every step, many quantities that
depend on the parameters and the operating point only (areas from diameters, Lamé and thermal
clearance coefficients, fluid-property constants, contact damping, ...). XLA does not move them
out of diffrax's loop: they sit inside the stage branch (``cyclerail.solver``) and nested loops,
where XLA's loop-invariant code motion does not reach. :func:`split_field` partially evaluates
the traced right-hand side with ``args`` known and ``(t, y)`` unknown (JAX's own partial
evaluator, the one behind ``jax.linearize``): the known part runs once, before the loop; the loop
runs the rest on its results (the "residuals").

The residuals are passed into the loop packed in float64 vectors of at most 64 elements
(512 bytes): XLA:CPU runs a kernel sequence in its cheap sequential mode only when every buffer
it touches is at most 512 bytes (``cyclerail/solver.py``), and one operand per residual scalar
costs more than the hoisted work saves (measured: 260 loose residuals 30.4 µs per step against
29.0 without hoisting; packed 25.6 µs; 2026-12-12, production driver at 1500 rpm,
``python -m benchmarks.solver_compare --driver``).

The split is exact: the same operations on the same values, so ``g(t, y, packed) ==
f(t, y, args)`` to the last bit (tested), under ``jax.vmap`` and ``jax.grad`` alike (the known
part is an ordinary traced function of ``args``).

It uses ``jax._src.interpreters.partial_eval`` (not public API). If that import or the split
fails on another jax version, :func:`split_field` returns ``f`` and ``args`` unchanged (same
results, 6–9 % slower steps) and records why in :data:`LAST_FALLBACK`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = ["split_field", "pack", "CHUNK"]

CHUNK = 64  # float64 elements per packed residual vector (512 bytes)
LAST_FALLBACK: list = []  # reasons split_field fell back to the plain field (diagnostics, tests)


def pack(leaves, cap: int = CHUNK):
    """Pack array leaves into float64 vectors of at most ``cap`` elements (a leaf larger than
    ``cap`` gets a vector of its own). Returns ``(chunks, unpack)``, ``unpack(chunks) -> leaves``
    with the original shapes and dtypes (static slices; XLA fuses them into their consumers)."""
    specs, chunks, cur, n = [], [], [], 0
    for leaf in leaves:
        leaf = jnp.asarray(leaf)
        size = math.prod(leaf.shape)
        if cur and n + size > cap:
            chunks.append(jnp.concatenate(cur))
            cur, n = [], 0
        specs.append((len(chunks), n, size, leaf.shape, leaf.dtype))
        cur.append(jnp.ravel(leaf).astype(jnp.float64))
        n += size
    if cur:
        chunks.append(jnp.concatenate(cur))

    def unpack(ch):
        return [ch[c][o:o + s].reshape(shape).astype(dt) for c, o, s, shape, dt in specs]

    return chunks, unpack


def split_field(f, args, t, y, cap: int = CHUNK):
    """``(g, packed)`` with ``g(t, y, packed) == f(t, y, args)``: the part of ``f`` that depends
    on ``args`` only is evaluated here, once.

    Call inside the traced function that runs the solver (``args`` may be tracers, batched under
    ``vmap``); ``t`` and ``y`` are examples of the time and the flat state (shapes and dtypes only).
    ``args`` must be a pytree of arrays (close over static values in ``f``).
    """
    leaves, treedef = jax.tree.flatten(args)
    try:
        from jax._src import core as jcore
        from jax._src.interpreters import partial_eval as pe

        def flat(a, t_, y_):
            return f(t_, y_, jax.tree.unflatten(treedef, a))

        closed = jax.make_jaxpr(flat)(leaves, t, y)
        known, unknown, out_unknown, res_avals = pe.partial_eval_jaxpr_nounits(
            closed, [False] * len(leaves) + [True, True], instantiate=True)
        if out_unknown != [True]:
            raise ValueError(f"unexpected split: outputs unknown {out_unknown} (want one, unknown)")
        res = jcore.eval_jaxpr(known.jaxpr, known.consts, *leaves)
        res = res[len(res) - len(res_avals):] if res_avals else []
    except Exception as exc:  # noqa: BLE001 - any failure: the plain field (same results)
        LAST_FALLBACK.append(f"{type(exc).__name__}: {exc}")
        return f, args
    chunks, unpack = pack(res, cap) if res else ([], lambda ch: [])

    def g(t_, y_, packed):
        return jcore.eval_jaxpr(unknown.jaxpr, unknown.consts, *unpack(packed), t_, y_)[0]

    return g, chunks
