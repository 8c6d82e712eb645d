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

    Error against the hard max is at most ``width * log 2`` (at x = 0), falling exponentially.
    Kept for parametrisations (the IMV table increments, :mod:`cyclerail.kernels.imv`), where its
    exact inverse ``log(expm1(y))`` is used; the kernels smooth with the cheaper :func:`ramp`.
    """
    z = x / width
    return width * jnp.logaddexp(z, 0.0)


def ramp(x, width):
    """Smooth ``max(x, 0)`` that is EXACT outside ``[-width, width]``; C², convex, monotone.

    ``0`` for ``x ≤ −width``, ``x`` for ``x ≥ width``, and in between the quartic
    ``x/2 + 3w/16 + 3x²/(8w) − x⁴/(16w³)``, which joins value, slope and curvature at both ends.
    ``ramp(x) ≥ max(x, 0)``, by at most ``3·width/16`` (at 0); ``ramp(y) = y + ramp(−y)``.
    The kernels' smoothing of hard max/min/clip (:func:`smooth_max`, :func:`smooth_min`, the
    relief-valve and clearance clamps): unlike :func:`softplus` it needs no ``exp``/``log1p``.
    The cycle model's right-hand side costs ~30 % less with it (3.13 µs with softplus,
    2.15–2.41 µs with this; plain loop of ``cycle.vector_field``, 2-core CPU, 2026-12-12), and
    it is the hard function away from the kink, so the physics only changes within ``width`` of
    a switch.
    """
    w = width
    xc = jnp.clip(x, -w, w)
    inner = 0.5 * xc + 3.0 * w / 16.0 + xc * xc * (3.0 / (8.0 * w) - xc * xc / (16.0 * w * w * w))
    return jnp.where(x >= w, x, jnp.where(x <= -w, jnp.zeros_like(inner), inner))


def smooth_max(a, b, width):
    """Smooth ``max(a, b)`` = ``b + ramp(a - b)``; symmetric in a and b; ≥ the hard max,
    by at most ``3·width/16`` (at ``a = b``), equal to it for ``|a − b| ≥ width``."""
    return b + ramp(a - b, width)


def smooth_min(a, b, width):
    """Smooth ``min(a, b)`` = ``a - ramp(a - b)``; symmetric in a and b; ≤ the hard min,
    by at most ``3·width/16`` (at ``a = b``), equal to it for ``|a − b| ≥ width``."""
    return a - ramp(a - b, width)


def positive_guard(x, floor):
    """``x`` kept ≥ ``floor`` > 0, EXACTLY the identity for ``x ≥ 2·floor``; C¹.

    For NaN guards on arguments that are far above ``floor`` in every physical state (a
    temperature before ``T**a``, the base of a power law): no cost in transcendentals and no
    change to the value where it matters. Below ``2·floor``: ``floor + x²/(4·floor)`` down to 0,
    ``floor`` below 0 (value and slope continuous).
    """
    c = 2.0 * floor
    xc = jnp.clip(x, 0.0, c)
    return jnp.where(x >= c, x, floor + xc * xc / (2.0 * c))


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
