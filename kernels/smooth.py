"""Smooth replacements for the non-smooth primitives the thesis uses (min, max, |x|, sign·sqrt).

The thesis' Simulink blocks use hard ``min``/``max`` and sign switches. An adaptive ODE solver
and a gradient both prefer functions that are at least C¹, so every kernel composes these
instead. Each takes an explicit smoothing ``width`` in the units of its argument, chosen by
the caller so that the deviation from the hard function is negligible for the physics
(e.g. 1e-9 m on a valve lift of 1e-4 m).

All functions are pure jnp and safe under ``jit``, ``vmap`` and ``grad`` (no NaN gradients,
also exactly at the switching point).
"""

from __future__ import annotations

import jax.numpy as jnp


def softplus(x, width):
    """Smooth ``max(x, 0)``: ``width * log(1 + exp(x / width))``, overflow-safe.

    Error against the hard max is at most ``width * log 2`` (at x = 0).
    """
    z = x / width
    return width * jnp.logaddexp(z, 0.0)


def smooth_max(a, b, width):
    """Smooth ``max(a, b)`` = ``b + softplus(a - b)``; symmetric in a and b."""
    return b + softplus(a - b, width)


def smooth_min(a, b, width):
    """Smooth ``min(a, b)`` = ``a - softplus(a - b)``; symmetric in a and b."""
    return a - softplus(a - b, width)


def smooth_min3(a, b, c, width):
    """Smooth minimum of three values (log-sum-exp form, exact for well-separated values)."""
    m = jnp.minimum(jnp.minimum(a, b), c)
    return m - width * jnp.log(
        jnp.exp(-(a - m) / width) + jnp.exp(-(b - m) / width) + jnp.exp(-(c - m) / width)
    )


def smooth_abs(x, width):
    """Smooth ``|x|`` = ``sqrt(x² + width²) - width`` (exactly 0 at x = 0, C∞)."""
    return jnp.sqrt(x * x + width * width) - width


def signed_sqrt(x, width):
    """Smooth ``sign(x)·sqrt(|x|)`` for orifice flow (thesis (2.6)) with a linear core.

    ``x / (x² + width²)^(1/4)``: for ``|x| ≫ width`` this is ``sign(x)·sqrt(|x|)`` (relative
    error ~ width²/(4x²)), near 0 it is linear with slope ``1/sqrt(width)``, i.e. a laminar
    regime below ``width`` (a pressure difference, in Pa, for orifice flow). C∞ and odd.
    """
    return x / jnp.sqrt(jnp.sqrt(x * x + width * width))


def smoothstep01(s):
    """Cubic smoothstep ``s²(3 - 2s)`` on ``s`` clipped to [0, 1] (the ramp of thesis (2.12))."""
    s = jnp.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def sigmoid(x, width):
    """Smooth Heaviside step: 0 for ``x ≪ -width``, 1 for ``x ≫ width``, 0.5 at 0."""
    return 0.5 * (1.0 + jnp.tanh(x / width))


def positive_part(x, width):
    """C¹ ``max(x, 0)`` that is EXACT outside ``[0, width]``: 0 for ``x ≤ 0``, ``x`` for ``x ≥ width``.

    In between the cubic blend ``x²(2·width − x)/width²`` joins value and slope at both ends
    (slope 0 at 0, slope 1 at ``width``). Unlike :func:`softplus` it is exactly zero at and
    below 0 (a closed valve has exactly zero area) and exactly the identity above ``width``; it
    is monotone, ``0 ≤ positive_part(x) ≤ max(x, 0)``, and the largest deviation from the hard
    max is ``4·width/27`` at ``x = width/3``. Only C¹ (the second derivative jumps at 0 and
    ``width``). ``width > 0``, in the units of ``x``.
    """
    xc = jnp.clip(x, 0.0, width)
    blend = xc * xc * (2.0 * width - xc) / (width * width)
    return jnp.where(x >= width, x, blend)
