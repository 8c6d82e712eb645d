"""Stationary operating points of the mean-value and cycle models (issue 5).

For an operating point (speed, IMV current or area, injection time, fuel temperature) the
*stationary state* is the state at which every volume's mass balance is zero — for the rail,
the cycle-averaged one (thesis 2.7, (2.43)): what the HPP delivers through the orifice equals
what the injectors take (injected + pilot + static leakage), the MDV and the HPV. The rail
pressure is an *output*; ``op.rail_pressure`` is only the initial guess.

Both models are solved *directly*, as root finds, not by integrating seconds of rail transient:

Mean-value model (:func:`mean_value_stationary`)
    Newton's method (:class:`optimistix.Newton`) on the non-cumulative states of
    :mod:`cyclerail.meanvalue` (``p_lp1, p_lp2, p_line, p_rail`` in bar; with
    ``structure.hpv_enabled`` also the HPV ball lift for ``hpv_ball="dynamic"``). The residual is
    the net mass flow into each volume in g/s (the vector field times the volume's capacitance
    ``ρV/β``, so all residuals have one unit and one tolerance), computed by
    :func:`cyclerail.meanvalue.evaluate` — the same physics as the transient model, nothing
    re-written. The stationary values of the other states follow in closed form: MDV latch 0
    (armed: a stationary point above the trigger pressure is reported, status
    ``"mdv tripped ..."``), HPV coil current ``V/R`` (paper (12) at rest), pump-lag state = its
    target (paper (8) has unit DC gain). The unknowns are transformed so that the dominant flow
    laws are linear in them (``p_rail = z²``, ``p_lp2 = p_v + z²``, ``p_line = p_rail + z|z|``:
    injectors, choked ICV and orifice go as √Δp) and start from a guess built of closed-form pieces
    (:func:`_mv_initial_guess`); the iterates are kept in a box where the fluid laws are valid
    (rail ≤ :data:`P_RAIL_MAX_BAR`). Gradients with respect to the parameters come from the
    implicit function theorem (optimistix's ``ImplicitAdjoint``: one linear solve with the
    Jacobian at the root, no differentiation through the iterations). Batched by ``vmap``: one
    compilation for any number of points (batches are padded to a power of two ≥ 8).

Cycle model (:func:`cycle_stationary`)
    A root find on the rail pressure ``p`` of ``g(p) = ṁ_orifice(p) − ṁ_rail,out(p)`` (g/s),
    cycle-averaged over whole 720° injection cycles of the cycle model in fixed-rail mode, each
    run continuing from the previous run's state; the steps come from the mean-value model
    corrected by the two models' difference (space mapping), and convergence is judged against
    the cycle-to-cycle scatter of ``g`` (see the function).

Results are :class:`StationaryResult`. Output flow names (g/s), the measured quantities of
``shared/data/stationary_points_train.csv``:

- ``total_injected_flow_g_s``: injected by all active injectors
- ``pilot_leakage_flow_g_s``: what leaves the active injectors' return line: the pilot
  (control-valve) flow plus the static injector leakage, paper (15) ``F_ctrl + F_lkg``; the
  test cell's sixth scale weighed that line (thesis 2.5.3, App. C). Before 2026-12-21 the
  pilot flow alone, which left the static leakage unobserved by the data (case 1: 0.01 g/s
  measured, 0.09 g/s of static leakage in the then shipped mean-value calibration)
- ``total_return_flow_g_s``: pilot + static injector leakage + HPP plunger leakage + air bleed +
  venturi + MDV + HPV (everything that returns to tank)
- ``total_flow_g_s``: through the whole system = IMV + air bleed (``shared/README.md``)

and the model's own flows ``hpp_inlet``, ``hpp_delivered``, ``hpp_leakage``, ``imv``,
``air_bleed``, ``venturi``, ``static_leakage``, ``mdv``, ``hpv``, ``orifice`` (g/s).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from cyclerail import meanvalue as mv
from cyclerail.cycle import BAR, GRAM
from cyclerail.inputs import constant_schedule
from cyclerail.operating import OperatingPoint

__all__ = [
    "StationaryResult", "StationaryOptions", "mean_value_stationary", "mean_value_stationary_core",
    "mean_value_residual", "cycle_stationary", "OUTPUT_FLOWS", "flows_from_evaluation",
]

# measured-data names (g/s) of the stationary outputs
OUTPUT_FLOWS = ("total_injected_flow_g_s", "pilot_leakage_flow_g_s", "total_return_flow_g_s", "total_flow_g_s")

RESIDUAL_TOL_G_S = 1e-6  # |net mass flow| into every volume at an accepted stationary point (g/s)

# XLA:CPU options of the stationary programs: compile time dominates (measured on the 2-core
# development machine, 31 points: optimization level 2 compiled in 31 s and ran in 0.15 s, level 0
# compiled in 23 s and ran in 0.26 s — the run is negligible next to the compile)
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


@dataclass(frozen=True)
class StationaryOptions:
    """Static settings of the mean-value stationary solve (changing them recompiles).

    - ``rtol``, ``atol``: Newton step tolerances on the unknowns (bar); the residual must also be
      below ``atol`` g/s (optimistix Cauchy termination) and, to be reported converged, below
      :data:`RESIDUAL_TOL_G_S`
    - ``max_steps``: Newton iterations
    """

    rtol: float = 1e-10
    atol: float = 1e-8
    max_steps: int = 60


class StationaryResult(eqx.Module):
    """Stationary operating point(s), batched like the operating points.

    - ``state``: the model's state dict (solver units) at the stationary point; for the
      mean-value model usable as ``y0`` of :func:`cyclerail.meanvalue.evaluate` /
      ``vector_field`` (``cum`` = 0)
    - ``rail_pressure_Pa``: stationary rail pressure (Pa)
    - ``flows``: dict of g/s arrays (:data:`OUTPUT_FLOWS` and the model's own flows)
    - ``converged``: bool array; ``status``: list of strings ("converged" or the reason)
    - ``iterations``: root-finder iterations; ``residual_g_s``: max |net mass flow| (g/s)
    - ``model``: "mean-value" or "cycle"
    - ``rail_pressure_scatter_Pa`` (cycle model): the standard error of the stationary rail
      pressure from the cycle-to-cycle scatter of the rail balance (:func:`cycle_stationary`)
    """

    state: dict
    rail_pressure_Pa: jax.Array
    flows: dict
    converged: jax.Array
    status: list = eqx.field(static=True)
    iterations: jax.Array
    residual_g_s: jax.Array
    model: str = eqx.field(static=True, default="mean-value")
    rail_pressure_scatter_Pa: jax.Array | None = None

    @property
    def rail_pressure_bar(self):
        return self.rail_pressure_Pa / BAR

    def row(self, i: int | None = None) -> dict:
        """The outputs of point ``i`` (or of an unbatched result) as a flat dict of floats/str."""
        g = (lambda a: float(np.asarray(a))) if i is None else (lambda a: float(np.asarray(a)[i]))
        out = {"predicted_rail_pressure_bar": g(self.rail_pressure_Pa) / BAR}
        if self.rail_pressure_scatter_Pa is not None:
            out["predicted_rail_pressure_scatter_bar"] = g(self.rail_pressure_scatter_Pa) / BAR
        for k in OUTPUT_FLOWS:
            out[f"predicted_{k}"] = g(self.flows[k])
        out["status"] = self.status[0 if i is None else i]
        return out


# --------------------------------------------------------------------------------------------
# mean-value model
# --------------------------------------------------------------------------------------------
_UNKNOWNS = ("p_lp1", "p_lp2", "p_line", "p_rail")


def _unknown_names(params, opts: mv.MeanValueOptions) -> tuple:
    S = params.structure
    names = list(_UNKNOWNS)
    if S.hpv_enabled and opts.hpv_ball == "dynamic":
        names.append("hpv_x")
    return tuple(names)


def _mv_options(opts: mv.MeanValueOptions | None) -> mv.MeanValueOptions:
    opts = mv.MeanValueOptions() if opts is None else opts
    # the stationary point does not depend on the pump lag (unit DC gain): solve without it; the
    # residual is the smooth inlet − leakage (a root is accepted only where it is >= 0,
    # _status_strings), not the one-way clamp, whose zero slope would stall Newton on its way
    return dataclasses.replace(opts, pump_lag_s=None, one_way_ocv=False)


def _full_state(x: dict, params, op, opts: mv.MeanValueOptions) -> dict:
    """Mean-value state dict (solver units) from the unknowns ``x`` plus the closed-form states."""
    S = params.structure
    z = jnp.zeros(())
    y = dict(p_lp1=x["p_lp1"], p_lp2=x["p_lp2"], p_line=x["p_line"], p_rail=x["p_rail"], mdv_latch=z)
    if S.hpv_enabled:
        y["hpv_i"] = op.hpv_voltage / params.hpv.resistance  # paper (12) at rest
        if opts.hpv_ball == "dynamic":
            y["hpv_x"] = x["hpv_x"]
            y["hpv_v"] = z
    y["cum"] = {k: z for k in mv.CUM_KEYS}
    return y


def _evaluate(y, params, op, opts, lin, linear):
    sched = constant_schedule(op, 1.0)
    return mv.evaluate(0.0, y, params, sched, 0.0, opts, lin, linear)


def _balances(e: dict) -> dict:
    """Net mass flow into each volume (g/s) from a :func:`meanvalue.evaluate` dict."""
    return dict(
        p_lp1=(e["m_lpp"] - e["m_relief"] - e["m_air_bleed"] - e["m_imv"]) / GRAM,
        p_lp2=(e["m_imv"] - e["m_venturi"] - e["m_icv"]) / GRAM,
        p_line=(e["m_ocv"] - e["m_orifice"]) / GRAM,
        p_rail=(e["m_orifice"] - e["m_injected"] - e["m_pilot"] - e["m_static_leak"] - e["m_mdv"] - e["m_hpv"]) / GRAM,
    )


def mean_value_residual(x: dict, params, op: OperatingPoint, opts: mv.MeanValueOptions | None = None,
                        lin: mv.LinearLeakage | None = None, linear=None) -> dict:
    """Residual of the mean-value stationary problem at the unknowns ``x`` (dict, solver units):
    the net mass flow into LP1, LP2, line and rail (g/s) and, for a dynamic HPV ball, its net
    force (N). Zero at the stationary point. Unbatched."""
    opts = _mv_options(opts)
    y = _full_state(x, params, op, opts)
    e = _evaluate(y, params, op, opts, lin, linear)
    r = _balances(e)
    if "hpv_x" in x:
        r["hpv_x"] = e["a_hpv"] * params.hpv.mass
    return r


def held_rail_balance(params, op: OperatingPoint, *, opts: mv.MeanValueOptions | None = None,
                      sopts: StationaryOptions = StationaryOptions(), lin: mv.LinearLeakage | None = None,
                      linear=None):
    """The mean-value model's rail balance with the rail held at ``op.rail_pressure``:
    ``(balance, e, code)``. The stationary solve of LP1, LP2 and line
    (:func:`mean_value_stationary_core` with ``fixed_rail=1``), then the rail's net inflow
    ``_balances(e)["p_rail"]`` (g/s) there (the rail volume's mass balance, thesis (2.5) / paper (1); the
    injections per second of (2.43)); ``e``: :func:`meanvalue.evaluate` at that
    point, ``code``: 0 when Newton succeeded (the balance is not masked where it failed). The
    calibration's equation error (:mod:`cyclerail.fitting.consistency`) and the mean-value side of
    :func:`cycle_stationary`. jit/vmap/grad-able like the core."""
    _, e, code, _, _ = mean_value_stationary_core(params, op, opts=opts, sopts=sopts, lin=lin, linear=linear,
                                                  fixed_rail=1.0)
    return _balances(e)["p_rail"], e, code


def injector_return(flows: dict):
    """The injectors' return-line flow (g/s), the measured "pilot leakage": pilot (control) flow
    plus static leakage, paper (15) ``F_ctrl + F_lkg``."""
    return flows["pilot"] + flows["static_leakage"]


def flows_from_evaluation(e: dict) -> dict:
    """Output flows (g/s) of a stationary point from a :func:`meanvalue.evaluate` dict."""
    g = lambda k: e[k] / GRAM  # noqa: E731
    out = dict(
        hpp_inlet=g("m_icv"), hpp_delivered=g("m_ocv"), hpp_leakage=g("m_leak"), imv=g("m_imv"), lpp=g("m_lpp"),
        relief=g("m_relief"), air_bleed=g("m_air_bleed"), venturi=g("m_venturi"), orifice=g("m_orifice"),
        injected=g("m_injected"), pilot=g("m_pilot"), static_leakage=g("m_static_leak"), mdv=g("m_mdv"),
        hpv=g("m_hpv"),
    )
    out["total_injected_flow_g_s"] = out["injected"]
    out["pilot_leakage_flow_g_s"] = injector_return(out)
    out["total_return_flow_g_s"] = (out["pilot"] + out["static_leakage"] + out["hpp_leakage"] + out["air_bleed"]
                                    + out["venturi"] + out["mdv"] + out["hpv"])
    out["total_flow_g_s"] = out["imv"] + out["air_bleed"]
    return out


# Unknowns of the Newton iterations (``z``, dimensionless numbers of order 1–50) and the map to
# the states (bar): chosen so that the dominant flow laws are *linear* in the unknowns, which
# makes Newton's method converge from far away (measured: 5–12 iterations on the training table
# against frequent divergence with the pressures themselves as unknowns):
#   p_lp2  = p_ch + z_lp2²             ICV limit ∝ sqrt(p_lp2 − p_ch)            → ∝ |z_lp2|, with
#                                       p_ch the intake chamber pressure of mv.intake_chamber_pressure
#                                       (vapor pressure, or the cam-box pressure for
#                                       icv_chamber="cambox", capped at max(vapor, tank pressure)):
#                                       the gallery never falls below it, so the map is onto the roots
#   p_rail = z_rail²                    injected and pilot flows ∝ sqrt(p_rail)   → ∝ |z_rail|
#   p_line = p_rail + z_line·|z_line|   orifice flow ∝ sqrt(p_line − p_rail)     → ∝ z_line
#   p_lp1  = z_lp1                      (relief valve: already nearly linear)
def _lp2_floor_bar(params, op, opts):
    pv = params.fluid.vapor_pressure(op.fuel_temperature)
    return jnp.minimum(mv.intake_chamber_pressure(params, pv, opts),
                       jnp.maximum(pv, params.environment.tank_pressure)) / BAR


def _to_states(z: dict, params, op, opts=None) -> dict:
    pv = _lp2_floor_bar(params, op, opts)
    p_rail = z["p_rail"] ** 2
    # (line floored at 2 bar: a trial step far below a low rail must not hand the fluid laws a
    # negative pressure — never active at a root, where the line is above the rail)
    p_line = jnp.maximum(p_rail + z["p_line"] * jnp.abs(z["p_line"]), 2.0)
    x = dict(p_lp1=z["p_lp1"], p_lp2=pv + z["p_lp2"] ** 2, p_line=p_line, p_rail=p_rail)
    if "hpv_x" in z:
        x["hpv_x"] = z["hpv_x"]
    return x


def _from_states(x: dict, params, op, opts=None) -> dict:
    pv = _lp2_floor_bar(params, op, opts)
    d = x["p_line"] - x["p_rail"]
    z = dict(p_lp1=x["p_lp1"], p_lp2=jnp.sqrt(jnp.maximum(x["p_lp2"] - pv, 1e-6)),
             p_line=jnp.sign(d) * jnp.sqrt(jnp.abs(d)), p_rail=jnp.sqrt(jnp.maximum(x["p_rail"], 1e-6)))
    if "hpv_x" in x:
        z["hpv_x"] = x["hpv_x"]
    return z


def _mv_initial_guess(params, op, opts, lin=None, linear=None) -> dict:
    """Starting point of the Newton iterations (states, solver units), from closed-form pieces.

    - LP1 at the relief valve's cracking pressure (it regulates near there at every measured
      point).
    - LP2 from the two regimes of the HPP inlet (thesis 2.6.3): IMV-limited (the ICV limit is
      choked, ``ṁ ≈ c·sqrt(p_lp2 − p_ch)`` with the intake chamber pressure
      ``p_ch = mv.intake_chamber_pressure``; with the IMV ``ṁ = a·sqrt(p_lp1 − p_lp2)`` the
      balance gives ``p_lp2 = (a² p_lp1 + c² p_ch)/(a² + c²)``) or geometric-limited (the IMV passes the
      geometric flow (2.31): ``p_lp2 = p_lp1 − (ṁ_geo/a)²``) — the larger of the two.
    - rail: the HPP delivery (inlet − leakage) against the injector outflow at
      ``op.rail_pressure``, scaled by the square-root law of the injectors' nozzle flow (thesis (2.6), injections per
      second (2.43)),
      clipped to a factor 2.5 around it and to [20, 3500] bar; line: the orifice drop (2.6) that passes the delivery.

    Newton cannot start anywhere: the smooth min(geometric, ICV) has a near-zero slope on the
    wrong side, so the LP2 guess must be in the right regime (measured: from a fixed 1 bar guess
    Newton diverged at 20 of the 31 training points).
    """
    P = params
    c = mv._constants(P, op)
    rho, mu, pv = c["rho_lp"], c["mu_lp"], c["p_vapor"]
    p_tank = P.environment.tank_pressure
    p1 = p_tank + P.relief.preload / P.relief.inlet_area
    a = jnp.maximum(c["a_imv"], 1e-12) * jnp.sqrt(2.0 * rho)
    dpr = 1e5
    p_ch = mv.intake_chamber_pressure(P, pv, opts)
    cc = mv.icv_limit_flow(P, p_ch + dpr, pv, rho, mu, p_ch) / jnp.sqrt(dpr)
    p2_choked = (a**2 * p1 + cc**2 * p_ch) / (a**2 + cc**2)
    p_r0 = op.rail_pressure
    rho_hp = P.fluid.compressed_density(p_r0 + 20 * BAR + mv.ocv_opening_pressure(P), op.fuel_temperature)
    geo = mv.geometric_flow(P, op.speed, rho, rho_hp)
    p2 = jnp.clip(jnp.maximum(p2_choked, p1 - (geo / a) ** 2), _lp2_floor_bar(P, op, opts) * BAR + 0.01 * BAR,
                  p1 - 0.01 * BAR)
    x = dict(p_lp1=p1 / BAR, p_lp2=p2 / BAR, p_line=p_r0 / BAR + 10.0, p_rail=p_r0 / BAR)
    if P.structure.hpv_enabled and opts.hpv_ball == "dynamic":
        x["hpv_x"] = jnp.zeros(())
    e = _evaluate(_full_state(x, P, op, opts), P, op, opts, lin, linear)
    delivered = jnp.maximum(e["m_icv"] - e["m_leak"], 1e-6)
    out = jnp.maximum(e["m_injected"] + e["m_pilot"] + e["m_static_leak"], 1e-9)
    # (clipped to a factor 2.5 around the given pressure: where the injectors take little, the
    # balance is set by the leakages and the square-root scaling would overshoot)
    p_rail = jnp.clip(p_r0 * (delivered / out) ** 2, jnp.maximum(p_r0 / 2.5, 20 * BAR), jnp.minimum(2.5 * p_r0, 3500 * BAR))
    rho_line = P.fluid.density(p_rail, op.fuel_temperature)
    dp = (delivered / (P.orifice.cd * c["a_orifice"] * jnp.sqrt(2.0 * rho_line))) ** 2
    x.update(p_rail=p_rail / BAR, p_line=(p_rail + jnp.clip(dp, 0.1 * BAR, 500 * BAR)) / BAR)
    return jax.tree.map(lambda v: jax.lax.stop_gradient(jnp.asarray(v, dtype=jnp.float64)), x)


def _bounds(params, op, names):
    """Box of the Newton iterates (in the unknowns z): keeps every trial state inside the range
    where the fluid laws are valid (LP ≤ 50 bar, rail 1–5000 bar, line − rail in ±1000 bar)."""
    lo = dict(p_lp1=0.5 * params.environment.tank_pressure / BAR, p_lp2=0.0, p_line=-jnp.sqrt(1000.0), p_rail=1.0)
    hi = dict(p_lp1=50.0, p_lp2=jnp.sqrt(50.0), p_line=jnp.sqrt(1000.0), p_rail=jnp.sqrt(P_RAIL_MAX_BAR))
    lo["hpv_x"], hi["hpv_x"] = -1.0, 10.0
    f = lambda d: {k: jnp.asarray(d[k], dtype=jnp.float64) for k in names}  # noqa: E731
    return f(lo), f(hi)


def mean_value_stationary_core(params, op: OperatingPoint, x0: dict | None = None, *,
                               opts: mv.MeanValueOptions | None = None,
                               sopts: StationaryOptions = StationaryOptions(),
                               lin: mv.LinearLeakage | None = None, linear=None, fixed_rail=None,
                               rail_inflow_g_s=0.0):
    """Differentiable core of one (unbatched) stationary solve: ``(x, e, result, steps, resid)``.

    ``x``: the unknown states at the root (solver units, dict), ``e``: :func:`meanvalue.evaluate`
    there, ``result``: 0 when Newton succeeded, ``steps``: its iterations, ``resid``: max |net
    mass flow| (g/s) of the volumes solved for. ``x0``: initial guess (states; default
    :func:`_mv_initial_guess`). ``fixed_rail``: None or a (traced) 0/1 switch: 1 holds the rail
    at ``op.rail_pressure`` and solves only LP1, LP2 and line (the rail's net inflow is then
    ``_balances(e)["p_rail"]``: the calibration's equation error). ``rail_inflow_g_s``: an extra
    inflow (g/s) into the rail's balance (the cycle model's stationary solve shifts the mean-value
    balance by the two models' difference with it: :func:`cycle_stationary`). jit/vmap/grad-able in
    ``params`` and ``op``; gradients by implicit differentiation (optimistix ``ImplicitAdjoint``).
    """
    opts = _mv_options(opts)
    if x0 is None:
        x0 = _mv_initial_guess(params, op, opts, lin, linear)
    fixed = jnp.zeros(()) if fixed_rail is None else jnp.asarray(fixed_rail, dtype=jnp.float64)
    if fixed_rail is not None:
        x0 = {**x0, "p_rail": jnp.where(fixed > 0.5, op.rail_pressure / BAR, x0["p_rail"])}
    z0 = jax.tree.map(jax.lax.stop_gradient, _from_states(x0, params, op, opts))

    def fn(z, a):
        P, o, q = a
        r = mean_value_residual(_to_states(z, P, o, opts), P, o, opts, lin, linear)
        r["p_rail"] = r["p_rail"] + q
        if fixed_rail is not None:  # rail held: its equation pins z_rail to the given pressure
            r["p_rail"] = jnp.where(fixed > 0.5, z["p_rail"] - jnp.sqrt(o.rail_pressure / BAR), r["p_rail"])
        return r

    lo, hi = _bounds(params, op, tuple(z0))
    inflow = jnp.asarray(rail_inflow_g_s, dtype=jnp.float64)
    sol = optx.root_find(fn, optx.Newton(rtol=sopts.rtol, atol=sopts.atol), z0, args=(params, op, inflow),
                         options=dict(lower=lo, upper=hi), max_steps=sopts.max_steps, throw=False)
    x = _to_states(sol.value, params, op, opts)
    finite = jnp.all(jnp.stack([jnp.isfinite(v) for v in jax.tree.leaves(x)]))
    code = jnp.where((sol.result == optx.RESULTS.successful) & finite, 0, 1)
    y = _full_state(x, params, op, opts)
    e = _evaluate(y, params, op, opts, lin, linear)
    b = _balances(e)
    b["p_rail"] = (1.0 - fixed) * (b["p_rail"] + inflow)
    resid = jnp.max(jnp.stack([jnp.abs(v) for v in jax.tree.leaves(b)]))
    return x, e, code, sol.stats["num_steps"], resid


@functools.lru_cache(maxsize=16)
def _compiled_mv(opts: mv.MeanValueOptions, sopts: StationaryOptions, batched: bool, linear: bool):
    """One program with and without a given start: ``use_x0`` (traced 0/1) picks the given ``x0``
    or :func:`_mv_initial_guess` (a solve and a warm-started one, e.g. ``linearize.trim``'s,
    then share one compilation)."""
    def one(params, op, lin, x0, use_x0):
        guess = _mv_initial_guess(params, op, opts, lin, linear)
        start = {k: jnp.where(use_x0 > 0.5, x0[k], guess[k]) for k in guess}
        x, e, code, steps, resid = mean_value_stationary_core(params, op, start, opts=opts,
                                                              sopts=sopts, lin=lin, linear=linear)
        return x, flows_from_evaluation(e), e["p_rail"], code, steps, resid

    f = jax.vmap(one, in_axes=(None, 0, None, 0, None)) if batched else one
    return jax.jit(f, compiler_options=FAST_COMPILE)


P_RAIL_MAX_BAR = 5000.0  # upper end of the Newton box (fluid laws valid; far above the MDV trigger)


def _status_strings(params, codes, resid, p_rail, delivered=None) -> list[str]:
    """Per-point status of a mean-value stationary solve; ``delivered``: the HPP delivered flow
    (g/s) of the smooth residual, inlet − leakage: a root where it is negative would have the pump
    draw fuel back from the line through its one-way OCV, so it is no stationary point."""
    codes, resid, p_rail = (np.atleast_1d(np.asarray(a)) for a in (codes, resid, p_rail))
    delivered = np.zeros_like(p_rail) if delivered is None else np.atleast_1d(np.asarray(delivered))
    trig = float(np.asarray(params.mdv.trigger_pressure)) if params.structure.mdv_enabled else np.inf
    out = []
    for i in range(codes.size):
        if not np.isfinite(resid[i]) or not np.isfinite(p_rail[i]):
            out.append("failed: non-finite state (no stationary point found)")
        elif p_rail[i] >= 0.999 * P_RAIL_MAX_BAR * BAR and (codes[i] != 0 or resid[i] > RESIDUAL_TOL_G_S):
            out.append(f"no stationary point below {P_RAIL_MAX_BAR:.0f} bar: the HPP delivers more than the rail "
                       "can lose (the MDV would trip)")
        elif codes[i] != 0 or resid[i] > RESIDUAL_TOL_G_S:
            out.append(f"not converged: Newton stopped with a max mass-flow residual of {resid[i]:.3g} g/s")
        elif delivered[i] < 0.0:
            out.append(f"no stationary point: the HPP leakage exceeds its inlet by {-delivered[i]:.3g} g/s (the "
                       "balance would need fuel drawn back from the line through the one-way OCV)")
        elif p_rail[i] > trig:
            out.append(f"mdv tripped: stationary rail pressure {p_rail[i] / BAR:.0f} bar is above "
                       f"mdv.trigger_pressure ({trig / BAR:.0f} bar); the real system goes to limp-home")
        elif p_rail[i] < 2.0 * BAR:
            out.append(f"no rail pressure: the HPP delivers nothing at this point ({p_rail[i] / BAR:.3g} bar)")
        else:
            out.append("converged")
    return out


def has_estimate(model: str, status: str) -> bool:
    """Whether a row's predicted values mean something: not where no root was found ("failed",
    "no stationary point": the values would be the search bound or a stopped iterate, e.g. 5000
    bar) nor where the mean-value Newton solve stopped short; a cycle-model "not converged" row has
    its estimate and standard error, an "mdv tripped" row its stationary point above the trigger.
    The solvers return NaN pressure and flows for the rows without one."""
    if status.startswith(("failed", "no stationary point")):
        return False
    return not (model == "mean-value" and status.startswith("not converged"))


def _nan_without_estimate(model: str, status: list, p_rail, flows: dict):
    """Rail pressure and flows with NaN in the rows that have no estimate (:func:`has_estimate`)."""
    from cyclerail.simulation import nan_where_failed

    none = np.array([not has_estimate(model, s_) for s_ in status])
    d = nan_where_failed({"p_rail": np.asarray(p_rail, dtype=float),
                          "flows": {k: np.asarray(v, dtype=float) for k, v in flows.items()}}, none)
    return d["p_rail"], d["flows"]


def _bucket(n: int) -> int:
    """Padded batch size (one compilation serves all tables of the same bucket)."""
    return max(8, 1 << (max(n, 1) - 1).bit_length())


def mean_value_stationary(params, ops: OperatingPoint, *, opts: mv.MeanValueOptions | None = None, y0=None,
                          sopts: StationaryOptions = StationaryOptions(),
                          linear_leakage: mv.LinearLeakage | None = None, progress=None) -> StationaryResult:
    """Stationary state of the mean-value model at one or a batch of operating points.

    Args:
        params: ParameterSet or its SI pytree (``Params``).
        ops: an :class:`~cyclerail.operating.OperatingPoint`, single or batched (leading axis);
            its ``rail_pressure`` is the initial guess of the rail pressure only.
        opts: :class:`~cyclerail.meanvalue.MeanValueOptions` (leakage model etc.; the pump lag is
            irrelevant for a stationary point). Default: :func:`cyclerail.meanvalue.default_options`
            (the leakage law the set was calibrated with).
        y0: optional initial guess, a mean-value state dict (solver units) batched like ``ops``
            (e.g. a previous result's ``.state``); default: the closed-form guess of
            :func:`_mv_initial_guess`.
        sopts: :class:`StationaryOptions`.
        linear_leakage: coefficients of (2.42) when ``opts.leakage == "linear"``.
        progress: optional ``progress(done, total)`` callback; the table is then solved in chunks.
    Returns:
        :class:`StationaryResult` (``model="mean-value"``), batched like ``ops``.

    Every call runs one ``vmap``-ed program over a batch padded to a power of two (≥ 8) by
    repeating the last point, so tables of similar size (and single points) share one
    compilation.
    """
    p = getattr(params, "params", params)
    opts0 = mv.default_options(params) if opts is None else opts  # the leakage law the set was fitted with
    o = _mv_options(mv._compile_key(opts0))
    linear = opts0.leakage == "linear"
    lin = mv.linear_leakage_of(params, linear_leakage)
    single = not ops.batch_shape
    bops = jax.tree.map(lambda a: jnp.asarray(a)[None], ops) if single else ops
    n = bops.batch_shape[0]
    names = _unknown_names(p, o)
    with_x0 = y0 is not None
    if with_x0:
        x0 = {k: jnp.reshape(jnp.asarray(y0[k], dtype=jnp.float64), (n,)) for k in names}
    else:
        x0 = {k: jnp.zeros((n,)) for k in names}
    chunk = _bucket(n) if progress is None else min(_bucket(n), 32)
    fn = _compiled_mv(o, sopts, True, linear)
    use_x0 = jnp.asarray(1.0 if with_x0 else 0.0)
    parts = []
    for start in range(0, n, chunk):
        idx = np.minimum(np.arange(start, start + chunk), n - 1)
        sub = jax.tree.map(lambda a: a[idx], bops)
        out = fn(p, sub, lin, {k: v[idx] for k, v in x0.items()}, use_x0)
        k = min(chunk, n - start)
        parts.append(jax.tree.map(lambda a: np.asarray(a)[:k], out))
        if progress is not None:
            progress(start + k, n)
    x, flows, p_rail, code, steps, resid = jax.tree.map(lambda *a: np.concatenate(a), *parts)
    state = jax.vmap(lambda xx, op: _full_state(xx, p, op, o))(jax.tree.map(jnp.asarray, x), bops)
    if opts0.pump_lag_s is not None:
        state["pump_flow"] = jnp.asarray(flows["hpp_delivered"])
    status = _status_strings(p, code, resid, p_rail, flows["hpp_delivered"])
    conv = np.array([s_ == "converged" for s_ in status])
    p_rail, flows = _nan_without_estimate("mean-value", status, p_rail, flows)  # the state keeps the last iterate
    flows = {k: jnp.asarray(v) for k, v in flows.items()}
    res = dict(state=state, rail_pressure_Pa=jnp.asarray(p_rail), flows=flows, converged=jnp.asarray(conv),
               iterations=jnp.asarray(steps), residual_g_s=jnp.asarray(resid))
    if single:
        res = jax.tree.map(lambda a: a[0], res)
    return StationaryResult(status=status, model="mean-value", **res)


# --------------------------------------------------------------------------------------------
# cycle model
# --------------------------------------------------------------------------------------------
def cycle_output_flows(means: dict) -> dict:
    """Cycle-mean flows (g/s) of a cycle run, plus the same flows under the names of the
    measured columns (``total_injected_flow_g_s``, ``pilot_leakage_flow_g_s``,
    ``total_return_flow_g_s``, ``total_flow_g_s``), as :func:`flows_from_evaluation` gives them
    for the mean-value model."""
    out = dict(means)
    out["total_injected_flow_g_s"] = out["injected"]
    out["pilot_leakage_flow_g_s"] = injector_return(out)
    out["total_return_flow_g_s"] = out["total_return"]
    out["total_flow_g_s"] = out["total_flow"]
    return out


_RAIL_OUT_CUM = ("injected", "pilot", "static_leak", "mdv", "hpv")  # cum keys of the rail's outflows


def _cycle_rail_balance(res) -> tuple[np.ndarray, dict]:
    """Cycle-mean net rail inflow (g/s) of a fixed-rail batch run, and the mean flows (g/s)."""
    m = res.means
    out = m["injected"] + m["pilot"] + m["static_leakage"] + m["mdv"] + m["hpv"]
    return np.asarray(m["orifice"] - out), m


def _per_cycle_balance(res) -> np.ndarray:
    """Net rail inflow (g/s) of every whole 720° injection cycle after the warm-up of a batched
    fixed-rail run, shape (points, cycles): from the cumulative-mass traces ``res.cum`` (kg)."""
    n_save = res.time_s.shape[1]
    per = (n_save - 1) * 720 // int(round(res.crank_angle_deg[-1]))
    i0 = int(round(res.warmup_revolutions * 360 / (res.crank_angle_deg[1] - res.crank_angle_deg[0])))
    idx = np.arange(i0, n_save, per)

    def mass(key):  # kg at the cycle boundaries, summed over plungers / injectors
        c = np.asarray(res.cum[key])[:, idx]
        return c.reshape(c.shape[0], c.shape[1], -1).sum(axis=-1)

    m = mass("orifice") - sum(mass(k) for k in _RAIL_OUT_CUM)
    dt = np.diff(res.time_s[:, idx], axis=1)
    return np.diff(m, axis=1) / dt / GRAM


@functools.lru_cache(maxsize=8)
def _compiled_mv_map(opts: mv.MeanValueOptions, sopts: StationaryOptions):
    """The mean-value side of :func:`cycle_stationary`, vmapped over points:
    ``fn(P, ops, g_cycle, shift) -> (g_mv, dg_dp, p_next, ok)``: with the rail held at
    ``op.rail_pressure``, the mean-value rail balance ``g_mv`` (g/s) and its slope ``dg_dp``
    (g/s per Pa); and the rail pressure (Pa)
    of the mean-value stationary point whose rail balance is shifted by ``shift·(g_cycle − g_mv)``
    — with ``shift = 1`` the point where the mean-value model, corrected by the two models'
    difference at the current pressure, balances; with ``shift = 0`` the plain mean-value answer.
    ``ok``: both Newton solves succeeded."""
    def held(P, op, p):
        g, _, code = held_rail_balance(P, eqx.tree_at(lambda q: q.rail_pressure, op, p), opts=opts, sopts=sopts,
                                       linear=False)
        return g, code

    def one(P, op, g_cycle, shift):
        p = jnp.asarray(op.rail_pressure, dtype=jnp.float64)
        # (the slope by a forward difference over 0.1 %, both pressures in one vmap: forward mode
        # through the implicit function theorem would hand lineax the NaN Jacobian of a point
        # whose held solve failed, and lineax raises on it)
        gs, codes = jax.vmap(lambda q: held(P, op, q))(jnp.stack([p, 1.001 * p]))
        g_mv, dg = gs[0], (gs[1] - gs[0]) / (1e-3 * p)
        code_h = jnp.maximum(codes[0], codes[1])
        x, _, code, _, _ = mean_value_stationary_core(P, op, opts=opts, sopts=sopts, linear=False,
                                                      rail_inflow_g_s=shift * (g_cycle - g_mv))
        ok = (code_h == 0) & (code == 0) & jnp.isfinite(g_mv)
        return g_mv, dg, x["p_rail"] * BAR, ok

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)), compiler_options=FAST_COMPILE)


def cycle_stationary_solver():
    """The solver settings of :func:`cycle_stationary`'s fixed-rail runs: the linearly implicit
    Rosenbrock-W method ``SolverOptions(solver="ros34pw2", rtol=atol=1e-4, jacobian_every=4)``
    (:class:`cyclerail.solver.Ros34PW2`, the stiff chamber/ICV and contact modes in its per-plunger
    Jacobian block), not the explicit FastTsit5 at 1e-6 of :func:`cyclerail.simulate`.

    Measured 2026-12-13 (``python -m benchmarks.solver_compare --training-cases 1,8,15,25,41
    --revolutions 4``, 2-core Xeon, one process, xpi_calibrated_cycle, rail held at the measured
    pressure; cycle means over the last 720°): wall time FastTsit5 / Ros34PW2 = 15.8 / 10.2 s
    (case 1, 500 rpm), 69.6 / 17.6 s (case 8, 700 rpm), 34.1 / 9.3 s (case 15, 1200 rpm), 8.5 /
    4.1 s (case 25, 1900 rpm), 3.3 / 2.9 s (case 41, 2300 rpm): 1.1–3.9×, most where the pump is
    starved, which are the points that dominate a pass over the table. Ros34PW2 takes 4–10×
    fewer steps at ~2.5× the cost per step. Delivered flow and rail balance agree to 0.03 % /
    0.001 g/s (case 8), 0.1 % (41), 0.8 % / 0.06 g/s (15); at case 25 by 5 % / 0.42 g/s, within
    that point's single-cycle scatter (σ ≈ 0.35 g/s, the same with 100× tighter tolerances:
    docstring of :func:`cycle_stationary`)."""
    from cyclerail import simulation as sim

    return sim.SolverOptions(solver="ros34pw2", rtol=1e-4, atol=1e-4, jacobian_every=4)


P_CYCLE_MIN_BAR, P_CYCLE_MAX_BAR = 20.0, 3000.0  # box of the cycle model's rail-pressure iterates


def cycle_stationary(params, ops: OperatingPoint, *, revolutions: int = 4, warmup_revolutions: int = 2,
                     max_iter: int = 6, rtol: float = 1e-3, mv_result: StationaryResult | None = None,
                     mv_options: mv.MeanValueOptions | None = None, options=None, progress=None,
                     save_step_deg: float = 2.0, precision: float = 0.02) -> StationaryResult:
    """Stationary rail pressure of the cycle model: a root find on the rail pressure ``p`` of the
    cycle-averaged rail balance ``g(p) = mean ṁ_orifice − mean(ṁ_injected + ṁ_pilot + ṁ_static +
    ṁ_MDV + ṁ_HPV)`` (g/s), the rail's mass balance (thesis (2.5), paper (1)), over the pump's periodic operation.

    **Evaluations.** Each evaluation of ``g`` is one batched cycle-model run
    (:func:`cyclerail.simulation.simulate_batch`) in fixed-rail mode of ``revolutions`` at the
    current ``p`` of every point not yet converged. The first starts from rest and skips
    ``warmup_revolutions``; every later one starts from the point's state at the end of its
    previous run (``initial_state``: rail and line moved to the new pressure; the state was
    periodic at the old pressure, and the first cycle carries the step's short transient), and
    averages over all its revolutions. ``g`` is averaged over whole 720° injection
    cycles.

    **Iteration** (space mapping on the mean-value model, which shares every kernel and
    parameter). The first ``p`` is the mean-value stationary answer (``mv_result``, or solved
    here). Every run ``k`` then gives a *mapped root* ``r_k``: the root of the mean-value rail
    balance shifted by the two models' difference at the run's pressure, ``g_mv(r) + (g(p_k) −
    g_mv(p_k)) = 0`` (a mean-value stationary solve with an extra rail inflow; exact where the
    two models differ by a constant, as for the IMV-limited inlet of App. D, and it carries the
    mean-value model's curvature where ``g`` is flat). The first run's ``r_0`` is the first
    step; from then on the next pressure is the mean of the warm runs' ``r_k``, within a factor
    1.5 of the current one and in [20, 3000] bar. The reported pressure is that mean; the flows
    are the means over the same runs.

    **Cycle-to-cycle scatter.** A starved pump does not repeat exactly from one 720° cycle to the
    next (the ICVs open, close and bounce differently). Measured at case 25 of the training table
    (1900 rpm, 1.45 A): the rail balance of single cycles scatters by ~0.35 g/s where a 1 %
    change of the rail pressure moves it by 0.05 g/s, and at case 30 by σ ≈ 0.45 g/s on a 44 g/s
    delivery, the same with 100× tighter solver tolerances: the model's scatter, not the
    solver's. Means of two cycles then move the root by several percent from run to run, and
    neither the sign of ``g`` nor a secant of two runs can be trusted (at case 25 a secant
    slope came out 3× too steep). Hence the mean of the mapped roots, and a standard error of
    it, ``rail_pressure_scatter_Pa``, from the spread of the ``r_k`` (at least the within-run
    estimate; NaN where a point ended with fewer than two warm runs). A point is converged when
    the 95 % confidence half-width of that mean (Student t, one degree of freedom less than its
    warm runs) is within ``max(precision, rtol)·p`` — for a pump that repeats, after the first
    and two warm runs; at a scattering point only with enough runs, or never within
    ``max_iter`` (then "not converged", with the estimate and its error). (A root finder of
    optimistix would need ``∂g/∂p`` of the cycle model itself, forward mode through thousands of
    explicit steps per revolution, and ``g`` is noisy at the scale of its scatter. The loop is
    over root-finder steps, each a compiled batch solve, not a time loop.) A free-rail transient
    reaches the same pressure within 0.5 % plus twice that standard error (slow-lane test).

    Returns a :class:`StationaryResult` (``model="cycle"``): ``state`` holds the final cycle
    state of each point's last fixed-rail run (solver units), ``flows`` its cycle means (g/s) with
    the names of :data:`OUTPUT_FLOWS`, ``iterations`` the number of cycle runs of the point,
    ``residual_g_s`` the last run's ``|g|``. ``mv_options``: the mean-value surrogate's options
    (its leakage is always the physical one, the cycle model's). ``options``: the cycle model's
    :class:`~cyclerail.simulation.SolverOptions` (default :func:`cycle_stationary_solver`).
    """
    from cyclerail import cycle
    from cyclerail import simulation as sim

    P = getattr(params, "params", params)
    single = not ops.batch_shape
    bops = jax.tree.map(lambda a: jnp.asarray(a)[None], ops) if single else ops
    n = bops.batch_shape[0]
    from cyclerail.parameters import ParameterError

    if (revolutions - warmup_revolutions) % 2 or revolutions % 2 or not 0 <= warmup_revolutions < revolutions:
        raise ParameterError("revolutions and revolutions - warmup_revolutions must be even and warmup_revolutions "
                             "in [0, revolutions) (whole 720° cycles; the next run starts where this one ended), "
                             f"got {revolutions}, {warmup_revolutions}")
    if not isinstance(max_iter, int) or max_iter < 3:
        raise ParameterError(f"max_iter: an integer >= 3 (a converged point needs a first run and two warm ones), "
                             f"got {max_iter!r}")
    opts = cycle_stationary_solver() if options is None else options
    mvo = _mv_options(mv.MeanValueOptions() if mv_options is None else mv_options)
    mv_fn = _compiled_mv_map(mv._compile_key(mvo), StationaryOptions())
    nb = _bucket(n)
    pad = np.minimum(np.arange(nb), n - 1)
    pops = jax.tree.map(lambda a: jnp.asarray(a)[pad], bops)

    def mv_map(p, g, shift):  # mean-value side at rail pressures p (Pa), all points (padded batch)
        o = eqx.tree_at(lambda q: q.rail_pressure, pops, jnp.asarray(np.asarray(p)[pad]))
        out = mv_fn(P, o, jnp.asarray(np.asarray(g)[pad]), jnp.full((nb,), float(shift)))
        return [np.asarray(a)[:n] for a in out]

    p_guess = np.asarray(bops.rail_pressure, dtype=float).reshape(n)
    if mv_result is None:
        _, _, p_mv, ok = mv_map(p_guess, np.zeros(n), 0.0)
    else:
        p_mv = np.asarray(mv_result.rail_pressure_Pa, dtype=float).reshape(n)
        ok = np.isfinite(p_mv)
    lo_b, hi_b = P_CYCLE_MIN_BAR * BAR, P_CYCLE_MAX_BAR * BAR
    p = np.clip(np.where(ok & np.isfinite(p_mv), p_mv, p_guess), lo_b, hi_b)

    # per point: last run, pooled scatter, the mapped roots of every run
    g_last = np.full(n, np.nan)
    flows = None
    evals = np.zeros(n, dtype=int)
    ss, dof = np.zeros(n), np.zeros(n)  # within-run sum of squares of the per-cycle balances
    sum_r, sum_r2, n_runs = np.zeros(n), np.zeros(n), np.zeros(n)  # the warm runs' mapped roots
    scatter_p = np.full(n, np.nan)
    p_eval = p.copy()  # the pressure of the point's last run
    active = np.ones(n, dtype=bool)
    reason = np.array([""] * n, dtype=object)
    speed = np.asarray(bops.speed).reshape(n)
    import scipy.stats

    # only the CPU queue (one point per task) runs any number of points with one compiled program;
    # elsewhere every run takes all points (the converged ones padded in), one shape
    pad_all = sim.default_batch_mode() != "map" or sim.default_workers() == 1
    y_start = jax.tree.map(np.array, jax.vmap(lambda o: cycle.initial_state(P, o, True))(bops))  # numpy, per point
    for k in range(max_iter):
        idx = np.where(active)[0]
        if idx.size == 0:
            break
        idx = idx[np.argsort(speed[idx], kind="stable")]  # similar points side by side in the threads
        run_idx = np.concatenate([idx, np.full(n - idx.size, idx[-1])]) if pad_all else idx
        o = jax.tree.map(lambda a: jnp.asarray(a)[run_idx], bops)
        o = eqx.tree_at(lambda q: q.rail_pressure, o, jnp.asarray(p[run_idx]))
        r = sim.simulate_batch(params, o, revolutions=revolutions, warmup_revolutions=warmup_revolutions if k == 0 else 0,
                               save_step_deg=save_step_deg, fixed_rail=True, options=opts, on_failure="status",
                               initial_state=jax.tree.map(lambda a: a[run_idx], y_start))
        g, m = _cycle_rail_balance(r)
        g, m = g[:idx.size], {kk: np.asarray(v)[:idx.size] for kk, v in m.items()}
        gc = _per_cycle_balance(r)[:idx.size]
        last = jax.tree.map(lambda a: np.asarray(a)[:idx.size, -1], r.state)
        for full, new in zip(jax.tree.leaves(y_start), jax.tree.leaves(last)):
            full[idx] = new  # the next run of the point starts here (and it is the reported state)
        fl = cycle_output_flows(m)
        if flows is None:
            flows = {kk: np.full(n, np.nan) for kk in fl}
            flow_sum = {kk: np.zeros(n) for kk in fl}
        evals[idx] += 1
        g_last[idx] = g
        if gc.shape[1] > 1:
            ss[idx] += ((gc - gc.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
            dof[idx] += gc.shape[1] - 1
        pi = p[idx]
        bad = ~np.isfinite(g)
        # this run's mapped root: where the mean-value balance, shifted by g − g_mv, is zero
        _, dg_mv, p_sm, ok = (a[idx] for a in mv_map(p, np.nan_to_num(g_last), 1.0))
        slope_ok = np.isfinite(dg_mv) & (dg_mv < 0)
        r_k = np.where(ok & np.isfinite(p_sm), p_sm, np.where(
            slope_ok, pi - g / np.where(slope_ok, dg_mv, -1.0), pi * np.where(g > 0, 1.05, 0.95)))
        r_k = np.clip(r_k, pi / 1.5, 1.5 * pi)
        if k > 0:  # the pool: the warm runs (the first run's root is only the first step)
            rr = np.where(bad, pi, r_k)
            sum_r[idx] += rr
            sum_r2[idx] += rr**2
            n_runs[idx] += 1
            for kk, v in fl.items():
                flow_sum[kk][idx] += v
        nr = n_runs[idx]
        for kk, v in fl.items():  # the flows: means over the pooled runs (the first run's until then)
            flows[kk][idx] = np.where(nr > 0, flow_sum[kk][idx] / np.maximum(nr, 1), v)
        p_hat = np.where(nr > 0, sum_r[idx] / np.maximum(nr, 1), r_k)
        p_hat = np.clip(p_hat, pi / 1.5, 1.5 * pi).clip(lo_b, hi_b)
        # standard error of p_hat: the spread of the runs' roots (it holds every kind of scatter,
        # also a slow one that the cycles of one run share), at least the within-run estimate
        var_between = np.maximum(sum_r2[idx] - sum_r[idx] ** 2 / np.maximum(nr, 1), 0.0) / np.maximum(nr - 1, 1)
        sigma = np.sqrt(ss[idx] / np.maximum(dof[idx], 1))
        within = sigma / np.sqrt(gc.shape[1]) / np.abs(np.where(slope_ok, dg_mv, np.nan))
        se_p = np.where(nr >= 2, np.sqrt(np.maximum(var_between, np.nan_to_num(within) ** 2) / np.maximum(nr, 1)),
                        np.nan)
        scatter_p[idx] = se_p
        # converged: the 95 % confidence half-width of the mean (Student t, nr − 1 degrees of
        # freedom) within precision·p, or below rtol·p. (A test of the step |p_hat − p| against
        # se_p would always pass: the sample variance that includes the newest root bounds it.)
        half = scipy.stats.t.ppf(0.975, np.maximum(nr - 1, 1)) * np.nan_to_num(se_p, nan=np.inf)
        close = (nr >= 2) & (half <= np.maximum(precision, rtol) * p_hat)
        at_edge = ((pi >= hi_b * (1 - 1e-9)) & (g > 0)) | ((pi <= lo_b * (1 + 1e-9)) & (g < 0))
        done_now = bad | close | at_edge
        why = np.array([st if st.startswith("failed") else "failed: non-finite cycle means"
                        for st in r.status[:idx.size]], dtype=object)  # a failed solve: diffrax's result
        reason[idx] = np.where(bad, why,
                               np.where(at_edge, "edge", np.where(close, "converged", "")))
        active[idx] = ~done_now
        p_eval[idx] = pi
        p[idx] = np.where(done_now, pi, p_hat)
        if progress is not None:
            progress(int((~active).sum()) if k < max_iter - 1 else n, n)
    # reported: the mean of the warm runs' roots (the last run's pressure where there is none)
    p_final = np.where(n_runs > 0, np.clip(sum_r / np.maximum(n_runs, 1), lo_b, hi_b), p_eval)
    status = []
    for i in range(n):
        if reason[i] == "converged" or reason[i].startswith("failed"):
            status.append(reason[i])
        elif reason[i] == "edge":
            status.append(f"no stationary point in [{P_CYCLE_MIN_BAR:.0f}, {P_CYCLE_MAX_BAR:.0f}] bar: rail balance "
                          f"{g_last[i]:.3g} g/s at {p_eval[i] / BAR:.0f} bar")
        else:
            status.append(f"not converged: rail balance {g_last[i]:.3g} g/s at {p_eval[i] / BAR:.0f} bar after "
                          f"{evals[i]} cycle runs (estimate {p_final[i] / BAR:.0f} ± {scatter_p[i] / BAR:.2g} bar)")
    p_final, flows = _nan_without_estimate("cycle", status, p_final, flows)
    res = dict(state=jax.tree.map(jnp.asarray, y_start), rail_pressure_Pa=jnp.asarray(p_final),
               flows={kk: jnp.asarray(v) for kk, v in flows.items()},
               converged=jnp.asarray(np.array([s_ == "converged" for s_ in status])),
               iterations=jnp.asarray(evals), residual_g_s=jnp.asarray(np.abs(g_last)),
               rail_pressure_scatter_Pa=jnp.asarray(scatter_p))
    if single:
        res = jax.tree.map(lambda a: a[0], res)
    return StationaryResult(status=status, model="cycle", **res)
