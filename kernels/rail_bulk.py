"""Rail bulk modulus in the paper's form K(P, T): paper (2).

``K(P, T) = F_t(T)·tanh(P/a) + F_p(P)`` (paper (2)). The paper names the structure but not the
functions ``F_t``, ``F_p`` or the coefficient ``a``; the choice made here (lowest order that
reproduces a diesel-like fluid over 1–3000 bar, 20–120 °C) is

- ``F_t(T) = t0 + t1·(T − T_ref)`` (Pa): the temperature-dependent part that the tanh switches
  on over the first ``a`` pascal (the stiffening of the liquid as entrained gas is dissolved).
  Fitted to the project's fluid, which has no entrained gas, ``a`` comes out at a few kPa
  (7.3 kPa for ``iso4113``), so ``tanh(P/a)`` is 1 from 0.3 bar up and ``F_t`` acts as a
  temperature-dependent offset of ``k0``; the tanh only matters for a fluid with a soft start;
- ``F_p(P) = k0 + k1·P`` (Pa): the linear pressure stiffening (``k1 ≈ dK/dP ≈ 10``).

Coefficients are fitted to the project's fluid model by
:func:`cyclerail.fluid.fit_paper_bulk_modulus` (the paper's values are not published).
Temperatures in K (the paper writes °C: only the offset ``T_ref`` changes).
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["paper_bulk_modulus"]


def paper_bulk_modulus(p, T, t0, t1, T_ref, a, k0, k1):
    """Bulk modulus ``K = (t0 + t1 (T − T_ref))·tanh(P/a) + k0 + k1·P`` (Pa): paper (2).

    Args:
        p: pressure P (Pa, absolute), any shape.
        T: fuel temperature (K).
        t0: F_t at ``T_ref`` (Pa). t1: dF_t/dT (Pa/K).
        T_ref: reference temperature of F_t (K).
        a: pressure scale of the tanh (Pa), > 0.
        k0: F_p at P = 0 (Pa). k1: dF_p/dP (-).
    Returns:
        K (Pa), broadcast of ``p`` and ``T``. Smooth (C^∞) in every argument.
    """
    return (t0 + t1 * (T - T_ref)) * jnp.tanh(p / a) + k0 + k1 * p
