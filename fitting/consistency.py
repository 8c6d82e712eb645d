"""What the measured data allow: lower bounds on the error any model of a given class must make.

A calibration goal ("injected flow within 3 % at every training point") is only reachable if the
data themselves are consistent with the model class. This module computes, from the data alone,
the smallest worst-case relative error that *any* model of a stated class can reach, so a report
can say "not met, and no law of this kind can meet it" where that is so.

Injector law of the mean-value model (thesis (2.43), paper (15)): the injected flow is
``injections/s × m(ET, p_rail)`` with the mass per injection ``m`` a function of the energising
time and the rail pressure only (fuel temperature and cylinder pressure are constant in the
training file), non-decreasing in both: a longer command or a higher pressure cannot inject less
(``kernels.injector.injected_mass_per_injection``). Nothing in it depends on the speed. The
injections per second are exact (speed, 5 active injectors, one injection per two revolutions),
so the relative error of the flow equals the relative error of ``m``.

The bound is that of weighted L∞ isotonic regression on a partial order (Ubhaya 1974; Stout,
"L∞ isotonic regression for linear, multidimensional, and tree orders", 2015): over all functions
``f`` non-decreasing in the order, ``min_f max_i w_i |f_i − y_i| = max_{i ⪯ j} w_i w_j (y_i − y_j) /
(w_i + w_j)``. With ``w_i = 1/y_i`` (relative error) the pair term is ``(y_i − y_j)/(y_i + y_j)``:
a pair where the smaller command at no higher pressure injected more. The bound is attained, so it
is the exact optimum of the class, not merely a lower bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MonotoneBound", "monotone_relative_bound", "injector_law_bound"]


@dataclass(frozen=True)
class MonotoneBound:
    """The least worst-case relative error of a monotone law, and the pair of points that sets it."""

    percent: float  # min over non-decreasing laws of max_i |f_i − y_i|/y_i, in %
    pair: tuple | None  # (i, j): i ⪯ j (componentwise) with y_i > y_j; None if the data are monotone
    value: float | None  # the law's value at both points of the pair in the optimum: 2 y_i y_j/(y_i + y_j)


def monotone_relative_bound(keys, y) -> MonotoneBound:
    """``min_f max_i |f(x_i) − y_i|/y_i`` over ``f`` non-decreasing in every column of ``keys``.

    Args:
        keys: (n, d) array, the order coordinates (``i ⪯ j`` when ``keys[i] <= keys[j]`` in every
            column; equal keys are comparable both ways).
        y: (n,) positive values.
    Returns:
        :class:`MonotoneBound` (module docstring: the pair formula, exact for weighted L∞).
    """
    x = np.asarray(keys, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.shape[0] != y.shape[0]:
        raise ValueError(f"keys has {x.shape[0]} rows, y has {y.shape[0]}")
    if np.any(~np.isfinite(y)) or np.any(y <= 0):
        raise ValueError("y: positive finite values (relative errors)")
    below = np.all(x[:, None, :] <= x[None, :, :], axis=-1)  # below[i, j]: i ⪯ j
    viol = np.where(below, (y[:, None] - y[None, :]) / (y[:, None] + y[None, :]), 0.0)
    i, j = np.unravel_index(int(np.argmax(viol)), viol.shape)
    if viol[i, j] <= 0.0:
        return MonotoneBound(0.0, None, None)
    return MonotoneBound(100.0 * float(viol[i, j]), (int(i), int(j)), float(2 * y[i] * y[j] / (y[i] + y[j])))


def injector_law_bound(data, min_flow_g_s: float = 0.0, n_injectors: int = 5) -> dict:
    """The data bound on the injected flow (module docstring) for a measured table.

    Args:
        data: :class:`cyclerail.fitting.calibrate.CalibrationData` (measured rail pressure,
            injection time, speed, ``total_injected_flow_g_s``).
        min_flow_g_s: points with a smaller measured injected flow are left out (near-zero
            injections, where a relative error says little).
        n_injectors: active injectors (the test cell ran 5 of 6, shared/README); it scales every
            point alike, so it does not change the bound.
    Returns:
        dict: ``percent`` (the least max relative error of any speed-independent injector law
        monotone in energising time and rail pressure), ``cases`` (the two cases of the pair, the
        shorter command first, or ``()``), ``points`` (number of points used).
    """
    from cyclerail.kernels.injector import injections_per_second

    ops = data.ops
    flow = np.asarray(data.targets["total_injected_flow_g_s"], dtype=float)
    keep = flow > max(min_flow_g_s, 0.0)
    rate = np.asarray(injections_per_second(np.asarray(ops.speed) * 60.0 / (2.0 * np.pi), n_injectors))
    mass = flow / rate  # g per injection
    keys = np.stack([np.asarray(ops.injection_time), np.asarray(data.targets["rail_pressure_bar"])], axis=1)
    b = monotone_relative_bound(keys[keep], mass[keep])
    cases = ()
    if b.pair is not None:
        idx = np.flatnonzero(keep)
        cases = tuple(data.rows[idx[k]].get("case", str(idx[k] + 1)) for k in b.pair)
    return {"percent": b.percent, "cases": cases, "points": int(np.sum(keep))}

