"""Cam lift laws of the high-pressure pump (thesis 2.6: two lobes per plunger, pump at crank speed).

The lift ``x(theta)`` is the plunger position above bottom dead centre imposed by the cam
surface at cam angle ``theta`` (rad); top dead centre (``x = stroke``) at ``theta = 0``. Two laws:

* :func:`harmonic_lift` — the smooth default, ``x = h/2 (1 + cos(n theta))`` for ``n`` lobes;
* :func:`table_lift` — a tabulated lift over one lobe, interpolated by a periodic cubic spline
  (interpax), so any measured cam profile can be used.

:func:`kinematics` returns lift and cam-surface velocity ``dx/dt = x'(theta) * omega`` by
forward-mode autodiff of either law (no hand-derived derivative to keep in sync).
"""

from __future__ import annotations

import interpax
import jax
import jax.numpy as jnp


def harmonic_lift(theta, stroke, lobes):
    """Harmonic lift law (m): ``stroke/2 · (1 + cos(lobes · theta))``; C∞, TDC at theta = 0."""
    return 0.5 * stroke * (1.0 + jnp.cos(lobes * theta))


def table_lift(theta, table_angle, table_lift_values, lobes):
    """Tabulated lift law (m): periodic cubic spline through ``(table_angle, lift)`` over one lobe.

    ``table_angle`` (rad) must start at 0 and span one lobe period ``2π/lobes``; the last
    point may repeat the first at the period end (interpax folds it). C² and periodic.
    """
    period = 2.0 * jnp.pi / lobes
    return interpax.interp1d(theta, table_angle, table_lift_values, method="cubic2", period=period)


def kinematics(lift_fn, theta, omega):
    """Lift (m) and surface velocity (m/s) at cam angle ``theta`` (rad), speed ``omega`` (rad/s)."""
    x, dx_dtheta = jax.jvp(lift_fn, (theta,), (jnp.ones_like(theta),))
    return x, dx_dtheta * omega
