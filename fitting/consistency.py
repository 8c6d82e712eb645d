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

IMV area each point needs (:func:`required_imv_area`): at the *measured* rail pressure (rail
held), the IMV effective area at which the model's rail balance closes, point by point. A model
whose IMV area is a function of the current alone must need one area per current; how the
needed areas of one current spread over speed is what the rest of the model (pump inlet, LP
system, leakage, injector) fails to carry, whatever the IMV curve. Both models: the mean-value
stationary solve with the rail held (the calibration's equation error, thesis (2.43) balance),
or fixed-rail cycle-model batch runs (the cycle-mean rail balance of
:func:`cyclerail.stationary.cycle_stationary`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["MonotoneBound", "monotone_relative_bound", "injector_law_bound", "required_imv_area",
           "imv_area_plot"]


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
    from cyclerail.units import UNITS

    ops = data.ops
    flow = np.asarray(data.targets["total_injected_flow_g_s"], dtype=float)
    keep = flow > max(min_flow_g_s, 0.0)
    rate = np.asarray(injections_per_second(np.asarray(ops.speed) / UNITS["rpm"][0], n_injectors))
    mass = flow / rate  # g per injection
    keys = np.stack([np.asarray(ops.injection_time), np.asarray(data.targets["rail_pressure_bar"])], axis=1)
    b = monotone_relative_bound(keys[keep], mass[keep])
    cases = ()
    if b.pair is not None:
        idx = np.flatnonzero(keep)
        cases = tuple(data.rows[idx[k]].get("case", str(idx[k] + 1)) for k in b.pair)
    return {"percent": b.percent, "cases": cases, "points": int(np.sum(keep))}


@functools.lru_cache(maxsize=8)
def _mv_balance_fn(so, linear: bool):
    """Compiled rail balance (g/s) of the mean-value model with the rail held at each point's
    ``rail_pressure`` (:func:`cyclerail.stationary.held_rail_balance`; NaN where it fails), vmapped;
    ``fn(P, ops, lin) -> (balance, flows)``, flows (g/s) by the names of
    :func:`cyclerail.stationary.flows_from_evaluation`. One compilation per options."""
    import jax
    import jax.numpy as jnp

    from cyclerail import stationary as st

    from cyclerail import meanvalue as mv

    @jax.jit
    def balance(P, ops, lin):
        def one(op):
            g, e, code = st.held_rail_balance(P, op, opts=so, lin=lin, linear=linear)
            return jnp.where(code == 0, g, jnp.nan), st.flows_from_evaluation(e)
        return jax.vmap(one)(ops)

    def call(P, ops, lin):
        # one pytree structure per options: the physical law never reads ``lin`` (None), the
        # linear one reads the default coefficients when given None, as held_rail_balance does;
        # a set that carries coefficients and one that does not would otherwise compile twice
        # (measured: a second 16-s compilation in the space-mapping test)
        if not linear:
            lin = None
        elif lin is None:
            lin = mv.LinearLeakage()
        return balance(P, ops, lin)

    return call


def required_imv_area(params, data, *, model: str = "mean-value", opts=None, max_iter: int = 8,
                      tol_g_s: float | None = None, revolutions: int = 4, warmup_revolutions: int = 2,
                      progress=None, target_g_s=None) -> dict:
    """The IMV effective area (% of ``imv.max_effective_area``) at which the model's rail balance
    closes at each point's measured rail pressure (module docstring).

    A secant iteration in ln(area) per point, vectorized over the table (each iteration one
    compiled batch call), started at the set's own IMV curve at the point's current and 5 % above
    it, steps limited to a factor e^0.5, the area to ≤ 100 %.

    Args:
        params: a :class:`cyclerail.parameters.ParameterSet` (its linear-leakage coefficients, if
            it carries them, are used with the mean-value model's linear law).
        data: :class:`cyclerail.fitting.calibrate.CalibrationData` (speed, current, injection
            time, measured rail pressure).
        model: ``"mean-value"`` or ``"cycle"``.
        opts: :class:`cyclerail.meanvalue.MeanValueOptions` (default: the set's leakage law) or
            :class:`cyclerail.simulation.SolverOptions` for the cycle model.
        max_iter: secant steps after the two starting evaluations.
        tol_g_s: |rail balance| (g/s) counted as closed (default 1e-6 mean-value, 0.05 cycle: the
            cycle means of a few revolutions are not smooth in the area to better than that).
        revolutions, warmup_revolutions: of each fixed-rail cycle run.
        progress: optional ``progress(done, total)`` over the batch evaluations.
        target_g_s: per-point rail balance (g/s) to reach instead of 0 (the parameter extraction of
            :mod:`cyclerail.fitting.cycle_calibration`: the area at which the mean-value model
            reproduces another model's balance); ``balance_g_s`` is then the remaining difference.
    Returns:
        dict of (n,) arrays: ``area_percent`` (needed), ``curve_percent`` (the set's curve at the
        current), ``balance_g_s`` (rail net inflow at the needed area), ``converged`` (bool).
    """
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from cyclerail import meanvalue as mv
    from cyclerail import stationary as st

    if model not in ("mean-value", "cycle"):
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"model: 'mean-value' or 'cycle', got {model!r}")
    from cyclerail import cycle

    P = params.params
    rows = data.rows
    a_max = float(P.imv.max_effective_area)
    # the set's own curve at each point's current (the model's function, spline and all)
    curve = np.asarray(jax.vmap(lambda op: cycle.imv_effective_area(P, op))(data.ops), dtype=float) / a_max
    curve = np.clip(curve, 1e-4, 1.0)

    base = eqx.tree_at(lambda o: (o.imv_by_area, o.rail_pressure), data.ops,
                       (jnp.ones(len(rows)), jnp.asarray(data.targets["rail_pressure_bar"]) * 1e5))

    def ops_at(frac):  # the measured points, IMV commanded by area, rail at the measured pressure
        return eqx.tree_at(lambda o: o.imv_area_fraction, base, jnp.asarray(frac, dtype=jnp.float64))

    if model == "mean-value":
        o = mv.MeanValueOptions(leakage=mv.preferred_leakage(params)) if opts is None else opts
        lin = mv.linear_leakage_of(params, None)
        linear = o.leakage == "linear"
        balance = _mv_balance_fn(st._mv_options(mv._compile_key(o)), linear)

        def g(frac):
            return np.asarray(balance(P, ops_at(frac), lin)[0], dtype=float)
        tol = 1e-6 if tol_g_s is None else tol_g_s
    else:
        from cyclerail import simulation as sim

        so = sim.SolverOptions() if opts is None else opts

        def g(frac):
            res = sim.simulate_batch(params, ops_at(frac), revolutions=revolutions,
                                     warmup_revolutions=warmup_revolutions, save_step_deg=2.0, fixed_rail=True,
                                     options=so)
            return np.asarray(st._cycle_rail_balance(res)[0], dtype=float)
        tol = 0.05 if tol_g_s is None else tol_g_s
    if target_g_s is not None:
        g0, target = g, np.broadcast_to(np.asarray(target_g_s, dtype=float), curve.shape)

        def g(frac):  # noqa: F811 - the balance relative to the target
            return g0(frac) - target
    total = max_iter + 2
    xa = np.log(curve)
    xb = np.where(curve * 1.05 <= 1.0, xa + np.log(1.05), xa - np.log(1.05))  # (fully open: step down)
    ga = g(np.exp(xa))
    if progress is not None:
        progress(1, total)
    gb = g(np.exp(xb))
    if progress is not None:
        progress(2, total)
    for k in range(max_iter):
        done = np.abs(gb) <= tol
        if done.all():
            break
        d = gb - ga
        ok = np.isfinite(d) & (np.abs(d) > 1e-14)
        xn = np.where(ok, xb - gb * (xb - xa) / np.where(ok, d, 1.0), xb)
        xn = np.clip(xn, xb - 0.5, np.minimum(xb + 0.5, 0.0))
        xn = np.where(done | ~np.isfinite(xn), xb, xn)
        xa, ga = xb, gb
        xb = xn
        gb = np.where(done, gb, g(np.exp(xb)))
        if progress is not None:
            progress(k + 3, total)
    return {"area_percent": 100 * np.exp(xb), "curve_percent": 100 * curve, "balance_g_s": gb,
            "converged": np.isfinite(gb) & (np.abs(gb) <= tol)}


def imv_area_plot(params, data, out_dir, needed: dict | None = None, title: str = ""):
    """``imv_area_needed.png``: the IMV area each point needs (:func:`required_imv_area`, mean-value
    model unless ``needed`` is given) against its current, coloured by speed, over the set's own
    curve. Points of one current that do not sit on one area show what the IMV curve cannot
    absorb. Returns the path."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cyclerail import cycle
    from cyclerail.operating import operating_point

    r = required_imv_area(params, data) if needed is None else needed
    P = params.params
    a_max = float(P.imv.max_effective_area)
    cur = np.array([float(row["imv_current_A"]) for row in data.rows])
    rpm = np.array([float(row["engine_speed_rpm"]) for row in data.rows])
    grid = np.linspace(max(0.0, cur.min() - 0.1), cur.max() + 0.1, 200)
    op0 = operating_point(speed_rpm=1500.0, imv_current_A=1.0)
    curve = jax.vmap(lambda i: cycle.imv_effective_area(P, eqx.tree_at(lambda o: o.imv_current, op0, i)))(
        jnp.asarray(grid))
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    ax.plot(grid, 100 * np.asarray(curve) / a_max, "k-", lw=1, label=f"IMV curve of {params.name}")
    ok = np.asarray(r["converged"])
    sc = ax.scatter(cur[ok], r["area_percent"][ok], c=rpm[ok], cmap="viridis", s=28, zorder=3,
                    label="area the point needs (rail balance closed at the measured pressure)")
    if (~ok).any():
        ax.scatter(cur[~ok], r["area_percent"][~ok], facecolors="none", edgecolors="r", s=40, zorder=3,
                   label="not closed (last iterate)")
    fig.colorbar(sc, ax=ax, label="engine speed (rpm)")
    ax.set_yscale("log")
    ax.set_xlabel("IMV current (A)")
    ax.set_ylabel("IMV effective area (% of max)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("IMV area needed per measured point (fitting/consistency.py)" + title, fontsize=9)
    fig.tight_layout()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "imv_area_needed.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

