"""cyclerail.hoist: the split right-hand side equals the original (values, vmap, gradients), the
packing keeps every vector at <= 512 bytes, and on this jax version the split does not fall back."""

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import cyclerail as cr
from cyclerail import cycle, hoist, simulation as sim

PS = cr.load_params("xpi_default")
OPS = [cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500),
       cr.operating_point(speed_rpm=700, imv_current_A=1.45, injection_time_ms=1.8, rail_pressure_bar=1500)]


def _setup(op, fixed=True):
    P = PS.params
    y0t = cycle.initial_state(P, op, fixed)
    y0, unravel = jax.flatten_util.ravel_pytree(y0t)

    def f(t, y, a):
        return sim._flat_field(t, y, (a[0], a[1], fixed, unravel, a[2]))

    return P, y0, f


def _states(y0, n=4, seed=0):
    """Perturbed states around y0 (valves part open, pressures moved) and times over a revolution."""
    rng = np.random.default_rng(seed)
    ys = y0[None, :] * (1.0 + 0.2 * rng.standard_normal((n, y0.size))) + 0.05 * rng.standard_normal((n, y0.size))
    return jnp.asarray(rng.uniform(0.0, 0.08, n)), jnp.asarray(ys)


@pytest.mark.parametrize("fixed", [True, False])
def test_split_field_equals_the_field(fixed):
    op = OPS[1]
    P, y0, f = _setup(op, fixed)
    ts, ys = _states(y0)

    @jax.jit
    def both(P, op, t, y):
        args = (P, op, cycle.precompute(P, op))
        g, packed = hoist.split_field(f, args, jnp.zeros(()), y0)
        assert g is not f, hoist.LAST_FALLBACK
        assert all(c.ndim == 1 and c.size <= hoist.CHUNK and c.dtype == jnp.float64 for c in packed)
        return f(t, y, args), g(t, y, packed)

    for t, y in zip(ts, ys):
        a, b = both(P, op, t, y)
        assert np.all(np.isfinite(np.asarray(a)))
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-13, atol=1e-12)


def test_split_field_under_vmap_and_grad():
    """Batched over operating points, and d(RHS)/d(parameter) through the hoisted part."""
    P, y0, f = _setup(OPS[0])
    ops = jax.tree.map(lambda *a: jnp.stack(a), *OPS)
    t, y = 0.013, y0 * 1.01

    def rhs(P, op, split):
        args = (P, op, cycle.precompute(P, op))
        if split:
            g, packed = hoist.split_field(f, args, jnp.zeros(()), y0)
            return g(t, y, packed)
        return f(t, y, args)

    for split in (False, True):
        out = jax.jit(jax.vmap(lambda o, s=split: rhs(P, o, s)))(ops)
        if not split:
            ref = out
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-13, atol=1e-12)

    def scalar(clearance, split):
        P2 = eqx.tree_at(lambda q: q.leakage.clearance, P, clearance)
        return jnp.sum(rhs(P2, OPS[0], split) ** 2)

    c0 = P.leakage.clearance
    g_plain = jax.jit(jax.grad(lambda c: scalar(c, False)))(c0)
    g_split = jax.jit(jax.grad(lambda c: scalar(c, True)))(c0)
    assert np.isfinite(g_plain) and g_plain != 0.0
    np.testing.assert_allclose(float(g_split), float(g_plain), rtol=1e-10)


def test_pack_round_trip_mixed_leaves():
    leaves = [jnp.arange(5.0), jnp.asarray(3, dtype=jnp.int64), jnp.asarray(True), jnp.ones((3, 4)),
              jnp.linspace(0, 1, 70), jnp.asarray(2.5), jnp.zeros((0,))]
    chunks, unpack = hoist.pack(leaves)
    # a leaf larger than a chunk gets its own vector; all others are packed into <= 64 elements
    assert [c.size for c in chunks] == [5 + 1 + 1 + 12, 70, 1 + 0]
    back = unpack(chunks)
    for a, b in zip(leaves, back):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
