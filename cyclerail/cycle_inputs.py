"""The cycle model driven by time-varying inputs (a drive-cycle CSV), rail free.

The mean-value model's reason to exist is long runs (thesis 1.5, 2.6); the cycle model runs the
same input files (:mod:`cyclerail.inputs`: ``time_s, engine_speed_rpm, imv_current_A,
injection_time_ms[, fuel_temperature_C]``), so the two can be compared on a transient.

How the time-varying inputs enter the *unchanged* cycle-model right-hand side
(:func:`cyclerail.cycle.vector_field`): the operating point at time ``t`` is
``schedule.at(t)`` (linear interpolation between the rows), the constants of
:func:`cyclerail.cycle.precompute` are recomputed from it, and the crank angle is the exact
integral of the piecewise-linear speed, ``θ(t) = ∫ ω dt`` (:func:`crank_angle`: a quadratic per
row interval) instead of ``ω t``. The cycle model's right-hand side depends on time only through
``θ = ω t`` (cam, plunger phases, injector timing), so it is evaluated at the *warped time*
``θ(t)/ω(t)``: its cam angle is then exactly ``θ(t)`` and its cam velocity ``dθ/dt · dlift/dθ``.
The injector's time since start of energising becomes ``(θ − θ_SOE)/ω(t)``: exact at constant
speed; with the speed changing by at most a few rpm during the ~ms of an injection (the shipped
drive cycle's steepest ramp is ~400 rpm/s) the energising-time error is below 1e-4 relative.

The run is integrated in equal chunks of simulated time (one compiled solve, carried state), so a
long run shows progress and keeps memory bounded; the states — including the cumulative mass of
every flow path — are saved every ``save_dt_s``, and the flows reported per saved interval are the
cumulative-mass differences divided by the interval (pumping pulsation averaged out).
Injector command edges are computed in advance from ``θ(t)`` and given to the step-size
controller (``step_ts``), as in the constant-point driver.
"""

from __future__ import annotations

import functools
import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import diffrax
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from cyclerail import cycle
from cyclerail.inputs import InputSchedule, check_hpv_inputs, read_inputs_csv
from cyclerail.kernels import injector
from cyclerail.parameters import ParameterError
from cyclerail.simulation import (MEANS, SimulationError, SolverOptions, _as_params, mdv_trip, result_message,
                                  strong_float64, write_columns_csv)

__all__ = ["simulate_cycle_inputs", "TransientResult", "crank_angle"]

# Flow channels reported per saved interval (g/s): the cycle means' names -> cumulative-state keys
FLOWS = MEANS
PRESSURES = ("p_lp1", "p_lp2", "p_line", "p_rail")


def crank_angle(sched: InputSchedule, t):
    """Crank angle (rad) since ``sched.time[0]``: the exact integral of the piecewise-linear speed.

    Inside row interval ``i``: ``Θ_i + ω_i τ + ½ (ω_{i+1} − ω_i)/(t_{i+1} − t_i) τ²`` with
    ``τ = t − t_i``; constant speed beyond the last row (as :meth:`InputSchedule.at`).
    """
    ts, w = sched.time, sched.speed
    seg = 0.5 * (w[1:] + w[:-1]) * (ts[1:] - ts[:-1])
    big = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg)])
    n = ts.shape[-1]
    i = jnp.clip(jnp.searchsorted(ts, t, side="right") - 1, 0, n - 2)
    tau = jnp.clip(t - ts[i], 0.0, ts[i + 1] - ts[i])
    slope = (w[i + 1] - w[i]) / (ts[i + 1] - ts[i])
    inside = big[i] + w[i] * tau + 0.5 * slope * tau**2
    before = w[0] * jnp.minimum(t - ts[0], 0.0)
    after = w[-1] * jnp.maximum(t - ts[-1], 0.0)
    return inside + before + after


def _field(t, yflat, args):
    params, sched, unravel = args
    op = sched.at(t)
    c = cycle.precompute(params, op)
    t_warp = crank_angle(sched, t) / op.speed
    d = cycle.vector_field(t_warp, unravel(yflat), (params, op, False, c))
    return jax.flatten_util.ravel_pytree(d)[0]


def _save(t, yflat, args):
    params, sched, unravel = args
    y = unravel(yflat)
    return {"p_lp1": y["p_lp1"], "p_lp2": y["p_lp2"], "p_line": y["p_line"], "p_rail": y["p_rail"],
            "mdv_latch": y["mdv_latch"], "cum": y["cum"]}


def _edge_times(params, sched: InputSchedule, n_max: int):
    """Injector command kink times over the whole schedule (``step_ts``), padded to ``n_max``."""
    S, inj = params.structure, params.injector
    soi = jnp.asarray(cycle.injector_tdc_angles(S)) - inj.start_of_injection
    t0, t1 = sched.time[0], sched.time[-1]
    # invert θ(t) on a fine grid (θ is monotone: speed > 0)
    grid = jnp.linspace(t0, t1, 20001)
    th = jax.vmap(lambda tt: crank_angle(sched, tt))(grid)
    n_ev = n_max // (8 * len(S.active_cylinders))
    k = jnp.arange(n_ev)
    ang = (soi[:, None] + 4 * jnp.pi * k[None, :]).reshape(-1)
    ang = jnp.where(ang < 0, ang + 4 * jnp.pi * n_ev, ang)
    t_soe = jnp.interp(ang, th, grid, right=jnp.inf)
    et = jax.vmap(lambda tt: sched.at(jnp.minimum(tt, t1)).injection_time)(t_soe)
    e1 = jnp.stack(injector.command_edges(t_soe, et, inj.delay_open, inj.delay_close, inj.ramp_open,
                                          inj.ramp_close), axis=-1)
    e2 = jnp.stack(injector.pilot_edges(t_soe, et, inj.pilot_close_delay, inj.pilot_ramp), axis=-1)
    ts = jnp.sort(jnp.concatenate([e1.reshape(-1), e2.reshape(-1)]))
    return jnp.where((ts > t0) & (ts < t1), ts, t1)


def _solve_chunk(params, sched, y0, ta, tb, step_ts, *, n_save: int, opts: SolverOptions, max_steps: int):
    # (saves a few pressures and the cumulative masses inside the loop, no trace evaluation;
    # the solver is SolverOptions' default, whose stage-loop choice was measured on the
    # constant-speed driver, not on this one)
    _, unravel = jax.flatten_util.ravel_pytree(cycle.initial_state(params, sched.first(), False))
    ts = (ta + jnp.linspace(0.0, 1.0, n_save) * (tb - ta)).at[-1].set(tb)  # (ta + (tb − ta) may round past tb)
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts, fn=_save), diffrax.SubSaveAt(t1=True)])
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_field), opts.make_solver(cycle.stiff_jacobian(unravel(y0))), t0=ta, t1=tb, dt0=opts.dt0, y0=y0,
        args=(params, sched, unravel), saveat=saveat,
        stepsize_controller=opts.make_controller(step_ts), max_steps=max_steps, throw=False,
    )
    saved, final = sol.ys
    return saved, final[-1], sol.result._value, sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"]


@functools.lru_cache(maxsize=8)
def _compiled(n_save: int, opts: SolverOptions, max_steps: int):
    return jax.jit(functools.partial(_solve_chunk, n_save=n_save, opts=opts, max_steps=max_steps))


@dataclass
class TransientResult:
    """A cycle-model run over time-varying inputs.

    - ``time_s`` (N,): saved times; ``pressures[name]`` (bar) at those times (``p_lp1`` before
      the IMV, ``p_lp2`` HPP gallery, ``p_line``, ``p_rail``)
    - ``flows[name]`` (N−1,) g/s: mean flow over each saved interval (cumulative-mass differences),
      names as ``CycleResult.means`` (``hpp_inlet``, ``hpp_delivered``, ``hpp_leakage``, ``injected`` …)
    - ``means[name]``: mean flows over the whole run (g/s); ``summary``: rail pressure statistics
      of the saved rows (mean by trapezoids, min, max, final): with the cycle model's
      injection-by-injection rail ripple a coarse save grid aliases them (README, "time-varying
      inputs"); the flows are exact interval means
    - ``stats``: accepted/rejected steps, wall time
    """

    time_s: np.ndarray
    pressures: dict
    flows: dict
    means: dict
    summary: dict
    stats: dict
    inputs: str
    params_name: str
    meta: dict = field(default_factory=dict)
    model: str = "cycle"
    final_state: dict | None = None  # state pytree at the end (solver units), e.g. to continue a run

    def trace_columns(self) -> dict:
        cols = {"time_s": self.time_s}
        cols.update({f"{k}_bar": v for k, v in self.pressures.items()})
        pad = lambda a: np.concatenate([[np.nan], a])  # noqa: E731  flows belong to the interval ending at t
        # (named as the mean-value model's traces of the same --inputs run: m_<flow>_g_s)
        cols.update({f"m_{k}_g_s": pad(v) for k, v in self.flows.items()})
        return cols

    def to_csv(self, path) -> Path:
        cols = self.trace_columns()
        return write_columns_csv(path, cols)

    def summary_row(self) -> dict:
        row = {f"mean_{k}_g_s": float(v) for k, v in self.means.items()}
        row.update({k: float(v) for k, v in self.summary.items()})
        return row

    @property
    def status(self) -> list[str]:
        """``[status]`` of the run, as the other results' (a failed solve raises instead)."""
        from cyclerail.simulation import point_status

        return [point_status(None, float(self.summary["mdv_trip_time_s"]))]

    def to_json(self) -> dict:
        return {"model": self.model, "inputs": self.inputs, "params": self.params_name, "status": self.status,
                "summary": self.summary_row(), "stats": self.stats, **self.meta}

    def plot(self, out_dir) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        t = self.time_s
        tm = 0.5 * (t[1:] + t[:-1])
        fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        ax[0].plot(t, self.pressures["p_rail"], label="rail")
        ax[0].set_ylabel("rail pressure (bar)")
        ax[1].plot(t, self.pressures["p_lp1"], label="before IMV")
        ax[1].plot(t, self.pressures["p_lp2"], label="HPP gallery")
        ax[1].set_ylabel("LP pressure (bar)")
        ax[1].legend()
        for k in ("hpp_inlet", "hpp_delivered", "injected", "hpp_leakage"):
            ax[2].plot(tm, self.flows[k], label=k)
        ax[2].set_ylabel(f"mean flow per {np.median(np.diff(t)) * 1e3:.3g} ms (g/s)")
        ax[2].set_xlabel("time (s)")
        ax[2].legend(ncol=2)
        ax[0].set_title(f"cycle model, {self.inputs}")
        fig.tight_layout()
        p = out / "transient.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        return [p]


def simulate_cycle_inputs(params, inputs, *, options: SolverOptions = SolverOptions(), save_dt_s: float | None = None,
                          chunk_s: float = 0.5, rail_pressure_bar: float | None = None,
                          progress=None) -> TransientResult:
    """Run the cycle model (rail free) over time-varying inputs.

    Args:
        params: ParameterSet (or its SI pytree).
        inputs: an :class:`~cyclerail.inputs.InputSchedule` or the path of an inputs CSV.
        options: :class:`~cyclerail.simulation.SolverOptions`.
        save_dt_s: spacing of the saved states (the flows are means over these intervals);
            default 0.05 s, or a hundredth of a shorter run (the summary's pressure mean, min and
            max are taken over the saved states); at most the run's span.
        chunk_s: simulated time per compiled solve (progress and memory granularity).
        rail_pressure_bar: initial line/rail pressure (default the schedule's first row).
        progress: ``callable(done_s, total_s)`` after each chunk (the CLI prints a line).
    """
    p, name = _as_params(params)
    sched = read_inputs_csv(inputs) if isinstance(inputs, (str, Path)) else inputs
    if not isinstance(sched, InputSchedule) or sched.batch_shape:
        raise TypeError("inputs: one (unbatched) InputSchedule or a CSV path")
    # strongly typed float64 leaves: a weakly typed one (a schedule built from Python floats)
    # would compile the chunk solve again for an otherwise identical call
    sched = strong_float64(sched)
    check_hpv_inputs(p, sched)
    t_a, t_b = float(sched.time[0]), float(sched.time[-1])
    span = t_b - t_a
    if save_dt_s is None:
        save_dt_s = max(1e-4, min(0.05, span / 100))
    if not (1e-4 <= save_dt_s <= min(10.0, span)):
        raise ParameterError(f"save_dt_s (CLI --save-dt-s): in [1e-4, {min(10.0, span):.6g}] s (at most the "
                             f"inputs' span of {span:.6g} s), got {save_dt_s!r}")
    n_chunks = max(1, math.ceil(span / chunk_s - 1e-9))
    per_chunk = max(1, round(span / n_chunks / save_dt_s))
    dt_save = span / (n_chunks * per_chunk)
    y0_tree = cycle.initial_state(p, sched.first(), False)
    if rail_pressure_bar is not None:
        if not (1.0 <= rail_pressure_bar <= 3500.0):
            raise ParameterError(f"rail_pressure_bar: in [1, 3500] bar, got {rail_pressure_bar!r}")
        y0_tree = {**y0_tree, "p_line": jnp.asarray(float(rail_pressure_bar)),
                   "p_rail": jnp.asarray(float(rail_pressure_bar))}
    y0, unravel = jax.flatten_util.ravel_pytree(y0_tree)

    rpm_max = float(np.max(np.asarray(sched.speed))) * 60 / (2 * math.pi)
    n_inj = len(p.structure.active_cylinders)
    events = math.ceil((rpm_max / 60 / 2) * (span + 1.0)) + 4
    events = 2 ** math.ceil(math.log2(events))  # bucketed: schedules of similar length share a program
    n_edges = 8 * n_inj * events
    step_ts = jax.jit(_edge_times, static_argnums=2)(p, sched, n_edges)
    chunk_len = span / n_chunks
    rev_s = 2 * math.pi / (float(np.min(np.asarray(sched.speed))))
    revs = 2 ** math.ceil(math.log2(max(1.0, chunk_len / rev_s + 1)))  # bucketed: fewer recompiles
    max_steps = int(options.max_steps_per_revolution * revs)
    fn = _compiled(per_chunk + 1, options, max_steps)

    times, saved, nacc, nrej = [], [], 0, 0
    w0 = _time.perf_counter()
    y = y0
    for k in range(n_chunks):
        ta, tb = t_a + k * chunk_len, t_a + (k + 1) * chunk_len
        ys, y_end, code, na, nr = fn(p, sched, y, jnp.asarray(ta, dtype=jnp.float64),
                                     jnp.asarray(tb, dtype=jnp.float64), step_ts)
        code = int(code)
        if code != 0:
            raise SimulationError(f"cycle model over {sched.describe()}: solve failed in [{ta:.4g}, {tb:.4g}] s — "
                                  f"diffrax result {result_message(code)}")
        ys = jax.tree.map(np.asarray, ys)
        if not np.all(np.isfinite(ys["p_rail"])):
            raise SimulationError(f"cycle model over {sched.describe()}: non-finite state in [{ta:.4g}, {tb:.4g}] s")
        y = y_end
        nacc += int(na)
        nrej += int(nr)
        sl = slice(0, -1) if k < n_chunks - 1 else slice(0, None)
        times.append(ta + np.linspace(0.0, 1.0, per_chunk + 1)[sl] * chunk_len)
        saved.append(jax.tree.map(lambda a: a[sl], ys))
        if progress is not None:
            progress(tb - t_a, span)
    wall = _time.perf_counter() - w0
    ys = jax.tree.map(lambda *a: np.concatenate(a), *saved)
    t = np.concatenate(times)
    res = _build(t, ys, sched, name, p, dict(accepted_steps=nacc, rejected_steps=nrej, wall_s=wall,
                                            save_dt_s=dt_save, chunks=n_chunks))
    res.final_state = jax.tree.map(np.asarray, unravel(y))
    return res


def _build(t, ys, sched, name, p, stats) -> TransientResult:
    pressures = {k: np.asarray(ys[k], dtype=float) for k in PRESSURES}
    dt = np.diff(t)
    flows = {}
    means = {}
    span = t[-1] - t[0]
    for nm, key in FLOWS.items():
        c = np.asarray(ys["cum"][key], dtype=float)
        c = c.sum(axis=-1) if c.ndim == 2 else c
        flows[nm] = np.diff(c) / dt
        means[nm] = float((c[-1] - c[0]) / span)
    for d in (flows, means):
        d["total_flow"] = d["imv"] + d["air_bleed"]
        d["total_return"] = (d["pilot"] + d["static_leakage"] + d["hpp_leakage"] + d["air_bleed"] + d["venturi"]
                             + d["mdv"] + d["hpv"])
    pr = pressures["p_rail"]
    summary = {"mean_p_rail_bar": float(np.sum(0.5 * (pr[1:] + pr[:-1]) * dt) / span),
               "min_p_rail_bar": float(pr.min()), "max_p_rail_bar": float(pr.max()),
               "final_p_rail_bar": float(pr[-1]),
               **mdv_trip(ys["mdv_latch"], t),
               "simulated_s": float(span), "wall_s_per_simulated_s": float(stats["wall_s"] / span)}
    return TransientResult(time_s=t, pressures=pressures, flows=flows, means=means, summary=summary, stats=stats,
                           inputs=sched.describe(), params_name=name)
