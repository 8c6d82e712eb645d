"""Run the cycle model: diffrax integration, crank-angle traces, cycle means, error checking.

>>> import cyclerail as cr
>>> ps = cr.load_params()                                   # shipped default: xpi_calibrated_cycle
>>> op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
>>> res = cr.simulate(ps, op, revolutions=6, fixed_rail=True)
>>> res.means["hpp_inlet"], res.summary["peak_chamber_pressure_bar"]

``simulate_batch`` takes a batched :class:`~cyclerail.operating.OperatingPoint` (``operating.stack``
or ``operating.read_points_csv``) and runs all points in one ``vmap``-ed, jit-compiled call (one
compilation for any number of points; on CPU spread over the cores, one thread per core,
``simulation._Threaded``).

Numerics (measured, see ``benchmarks/`` and the README): explicit Tsit5 with a PI step-size
controller; the injector command edges are passed to the controller as ``step_ts`` so the steps
land on the kinks of the rate shape instead of being found by rejection.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import diffrax
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from cyclerail import cycle, hoist
from cyclerail.cycle import BAR, GRAM, MM
from cyclerail.kernels import injector

__all__ = ["SolverOptions", "SimulationError", "CycleResult", "simulate", "simulate_batch"]


class SimulationError(RuntimeError):
    """The ODE solver failed; the message names the operating point and diffrax's result."""


TOLERANCE_RANGE = (1e-13, 0.1)  # rtol and atol (solver units) an adaptive solve is meaningful in


def check_tolerances(rtol, atol) -> None:
    """Raise :class:`~cyclerail.parameters.ParameterError` unless both tolerances lie in
    :data:`TOLERANCE_RANGE` (before any compile: 0 or 1e-20 would only end in max_steps_reached)."""
    from cyclerail.parameters import ParameterError

    lo, hi = TOLERANCE_RANGE
    for name, v in (("rtol", rtol), ("atol", atol)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
            raise ParameterError(f"{name}: solver tolerance in [{lo:g}, {hi:g}], got {v!r}")


@dataclass(frozen=True)
class SolverOptions:
    """Static solver settings (changing them recompiles).

    Defaults chosen by measurement (README "Numerics"): the Tsit5 tableau without diffrax's stage
    buffer (:class:`cyclerail.solver.FastTsit5`, ~3.6× faster per step than ``diffrax.Tsit5`` on
    this model, same steps up to rounding; ``solver="tsit5"`` selects diffrax's own) with its
    stages in a loop (``unroll_stages=False``: the right-hand side is traced once instead of 7
    times; in this driver, measured 2026-12-12 with ``python -m benchmarks.solver_compare
    --driver``, it traced and compiled in ~30 % less time and stepped ~10 % faster than the
    unrolled ones; after the cheaper right-hand side of session 5 the unrolled stages step 8 %
    faster, 19.5 against 21.3 µs, but compile 6 s longer, so the loop stays), PI controller,
    rtol 1e-6 on states in solver units (mm, m/s, bar, g), atol 1e-6 of those units. ``hoist=True``: the right-hand side's parameter-only part is evaluated
    once per solve (:mod:`cyclerail.hoist`; 22.7 → 21.3 µs per step, same command, 2026-12-12).
    """

    rtol: float = 1e-6
    atol: float = 1e-6
    pcoeff: float = 0.3
    icoeff: float = 0.3
    dt0: float = 1e-7
    max_steps_per_revolution: int = 600_000  # starved points at 500-700 rpm need > 200 000 (benchmark run)
    solver: str = "fast_tsit5"
    fixed_step: float | None = None  # seconds; constant steps instead of the adaptive controller
    jacobian_every: int = 4  # "ros34pw2" only: re-linearise every this many accepted steps
    unroll_stages: bool = False  # "fast_tsit5"/"fast_dopri5": stages unrolled in Python (longer compile)
    hoist: bool = True  # parameter-only part of the RHS evaluated once per solve (cyclerail.hoist)

    def __post_init__(self):
        check_tolerances(self.rtol, self.atol)

    def make_controller(self, step_ts):
        if self.fixed_step is not None:
            return diffrax.ConstantStepSize()
        ctrl = diffrax.PIDController(rtol=self.rtol, atol=self.atol, pcoeff=self.pcoeff, icoeff=self.icoeff)
        return diffrax.ClipStepSizeController(ctrl, step_ts=step_ts)

    def make_solver(self, jacobian=None):
        """The diffrax solver; ``jacobian`` (a ``solver.BlockJacobian``) is used by "ros34pw2"."""
        from cyclerail import solver as fast

        if self.solver == "ros34pw2":
            if jacobian is None:
                raise ValueError("SolverOptions(solver='ros34pw2') needs the Jacobian structure "
                                 "(cycle.stiff_jacobian)")
            return fast.Ros34PW2(jacobian=jacobian, jacobian_every=self.jacobian_every)
        table = {"tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5, "dopri8": diffrax.Dopri8,
                 "fast_tsit5": fast.FastTsit5, "fast_dopri5": fast.FastDopri5}
        if self.solver not in table:
            raise ValueError(f"SolverOptions.solver: one of {sorted(table) + ['ros34pw2']}, got {self.solver!r}")
        if self.solver.startswith("fast_"):
            return table[self.solver](unroll=self.unroll_stages)
        return table[self.solver]()


# Traces saved on the crank-angle grid: name -> (key in cycle.evaluate, SI->display factor, unit)
TRACES = {
    "p_chamber": ("p_chamber", 1 / BAR, "bar"),
    "p_lp1": ("p_lp1", 1 / BAR, "bar"),
    "p_lp2": ("p_lp2", 1 / BAR, "bar"),
    "p_line": ("p_line", 1 / BAR, "bar"),
    "p_rail": ("p_rail", 1 / BAR, "bar"),
    "x_cam": ("x_cam", 1 / MM, "mm"),
    "x_plunger": ("x_plunger", 1 / MM, "mm"),
    "f_cam": ("f_cam", 1.0, "N"),
    "x_icv": ("x_icv", 1 / MM, "mm"),
    "x_ocv": ("x_ocv", 1 / MM, "mm"),
    "m_icv": ("m_icv", 1 / GRAM, "g/s"),
    "m_ocv": ("m_ocv", 1 / GRAM, "g/s"),
    "m_leak": ("m_leak", 1 / GRAM, "g/s"),
    "m_imv": ("m_imv", 1 / GRAM, "g/s"),
    "m_orifice": ("m_orifice", 1 / GRAM, "g/s"),
    "m_injected": ("m_injected", 1 / GRAM, "g/s"),
    "m_pilot": ("m_pilot", 1 / GRAM, "g/s"),
    "m_hpv": ("m_hpv", 1 / GRAM, "g/s"),
    "m_static_leakage": ("m_static_leak", 1 / GRAM, "g/s"),
    "m_mdv": ("m_mdv", 1 / GRAM, "g/s"),
    "m_air_bleed": ("m_air_bleed", 1 / GRAM, "g/s"),
    "m_venturi": ("m_venturi", 1 / GRAM, "g/s"),
    "q_chamber": ("q_chamber", 1 / BAR, "bar"),
}

# Cycle-mean flows reported (g/s): name -> cumulative-state key(s) (summed over plungers)
MEANS = {
    "hpp_inlet": "icv", "hpp_delivered": "ocv", "hpp_leakage": "leak", "imv": "imv",
    "lpp": "lpp", "relief": "relief", "air_bleed": "air_bleed", "venturi": "venturi",
    "orifice": "orifice", "injected": "injected", "pilot": "pilot", "static_leakage": "static_leak",
    "mdv": "mdv", "hpv": "hpv",
}


def csv_cells(data) -> list:
    """Rows of a 2-D float array for ``csv.writer``, a NaN (a value that does not exist: the IMV
    current of a run commanded by area, the first interval of an interval mean) as an empty cell,
    as spreadsheets, ``pandas.read_csv`` and ``numpy.genfromtxt`` read a missing value."""
    data = np.asarray(data, dtype=float)
    cells = data.astype(object)
    cells[np.isnan(data)] = ""
    return cells.tolist()


def write_columns_csv(path, cols: dict) -> Path:
    """Write named, equally long columns as CSV (header = the names; NaN as an empty cell,
    :func:`csv_cells`); shared by every result's ``to_csv``."""
    path = Path(path)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols))
        w.writerows(csv_cells(np.column_stack([np.asarray(c, dtype=float) for c in cols.values()])))
    return path


def _save_fn(t, yflat, args):
    params, op, fixed_rail, unravel, c = args
    y = unravel(yflat)
    e = cycle.evaluate(t, y, params, op, fixed_rail, c)
    out = {name: e[key] for name, (key, _, _) in TRACES.items()}
    out["cum"] = y["cum"]
    out["state"] = y
    return out


def _flat_field(t, yflat, args):
    params, op, fixed_rail, unravel, c = args
    d = cycle.vector_field(t, unravel(yflat), (params, op, fixed_rail, c))
    return jax.flatten_util.ravel_pytree(d)[0]


def _edges(params, op, revolutions: int):
    """Kink times of every injector command in [0, t1] (for ``step_ts``)."""
    S, inj = params.structure, params.injector
    omega = op.speed
    soi = jnp.asarray(cycle.injector_tdc_angles(S)) - inj.start_of_injection
    k = jnp.arange(-1, revolutions // 2 + 2)
    t_soe = ((soi[:, None] + 4 * jnp.pi * k[None, :]) / omega).reshape(-1)
    et = op.injection_time
    e1 = jnp.stack(injector.command_edges(t_soe, et, inj.delay_open, inj.delay_close, inj.ramp_open,
                                          inj.ramp_close), axis=-1)
    e2 = jnp.stack(injector.pilot_edges(t_soe, et, inj.pilot_close_delay, inj.pilot_ramp), axis=-1)
    ts = jnp.concatenate([e1.reshape(-1), e2.reshape(-1)])
    t1 = revolutions * 2 * jnp.pi / omega
    inside = (ts > 0) & (ts < t1)
    return jnp.where(inside, ts, t1)


def _warm_state(params, op, y, fixed_rail: bool) -> dict:
    """A run's start from a given state ``y`` (solver units, e.g. the last column of a previous
    result's ``state``): its ``cum`` integrals restarted at zero and, with the rail held, the rail
    at ``op.rail_pressure`` and the line moved by the same step (the orifice drop kept)."""
    y = {**y, "cum": jax.tree.map(jnp.zeros_like, y["cum"])}
    if fixed_rail:
        p_new = op.rail_pressure / BAR
        y["p_line"] = y["p_line"] + (p_new - y["p_rail"])
        y["p_rail"] = p_new + 0.0 * y["p_rail"]
    return y


def _solve_one(params, op, *, revolutions: int, n_save: int, fixed_rail: bool, opts: SolverOptions,
               warm: bool = False):
    if warm:  # op is (operating point, start state): see _warm_state
        op, y_start = op
        y0_tree = _warm_state(params, op, y_start, fixed_rail)
    else:
        y0_tree = cycle.initial_state(params, op, fixed_rail)
    omega = op.speed
    t1 = revolutions * 2 * jnp.pi / omega
    ts = jnp.linspace(0.0, 1.0, n_save) * t1
    y0, unravel = jax.flatten_util.ravel_pytree(y0_tree)
    ctrl = opts.make_controller(_edges(params, op, revolutions))
    c = cycle.precompute(params, op)
    args = (params, op, fixed_rail, unravel, c)
    rhs, fargs = _flat_field, args
    if opts.hoist:  # the parameter-only part of the RHS once, before the loop (cyclerail.hoist)
        rhs, fargs = hoist.split_field(lambda t, y, a: _flat_field(t, y, (a[0], a[1], fixed_rail, unravel, a[2])),
                                       (params, op, c), jnp.zeros((), y0.dtype), y0)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), opts.make_solver(cycle.stiff_jacobian(y0_tree)), t0=0.0, t1=t1,
        dt0=opts.dt0 if opts.fixed_step is None else opts.fixed_step, y0=y0,
        args=fargs, saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=ctrl, max_steps=opts.max_steps_per_revolution * revolutions, throw=False,
    )
    # The traces from the saved states, in one vmapped evaluation after the integration loop: the
    # loop then carries one (n_save, n) buffer instead of one per trace and traces the model once
    # less (measured 2026-12-12, `python -m benchmarks.solver_compare --driver`, 2 revolutions:
    # 28.3 instead of 30.8 µs per step, 9.9 instead of 12.9 s to trace and compile).
    ys = jax.vmap(lambda t, y: _save_fn(t, y, args))(ts, sol.ys)
    return ys, sol.result._value, sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"]


@functools.lru_cache(maxsize=32)
def _compiled(revolutions: int, n_save: int, fixed_rail: bool, opts: SolverOptions, warm: bool = False):
    f = functools.partial(_solve_one, revolutions=revolutions, n_save=n_save, fixed_rail=fixed_rail, opts=opts,
                          warm=warm)
    return jax.jit(f)


@dataclass
class CycleResult:
    """Crank-angle traces, cycle means and summary of one point (or a batch: leading axis).

    - ``crank_angle_deg`` (N,), ``time_s`` (N,) or (B, N)
    - ``traces[name]`` arrays in display units (``units[name]``), per-plunger traces with a
      trailing plunger axis
    - ``means[name]`` cycle-mean flows over the averaging window (g/s)
    - ``summary`` scalars (peak chamber pressure, valve open angles, cavitation share, pressures)
    """

    crank_angle_deg: np.ndarray
    time_s: np.ndarray
    traces: dict
    units: dict
    means: dict
    summary: dict
    cum: dict
    state: dict
    stats: dict
    points: list[str]
    params_name: str
    fixed_rail: bool
    warmup_revolutions: int
    meta: dict = field(default_factory=dict)
    status: list = field(default_factory=list)  # per point: :func:`point_status`

    @property
    def batched(self) -> bool:
        return self.time_s.ndim == 2

    @property
    def failed(self) -> list[int]:
        """Indices of the points whose solve failed (a batch run with ``on_failure="status"``)."""
        return [i for i, s in enumerate(self.status) if s.startswith("failed")]

    def __repr__(self) -> str:  # a summary, not kilobytes of arrays in a notebook cell
        return result_repr(self, f"{self.crank_angle_deg[-1] / 360:g} revolutions, "
                                 f"{'fixed' if self.fixed_rail else 'free'} rail")

    def point(self, i: int) -> "CycleResult":
        """Point ``i`` of a batched result."""
        if not self.batched:
            raise IndexError("not a batched result")
        sel = lambda d: {k: (sel(v) if isinstance(v, dict) else np.asarray(v)[i]) for k, v in d.items()}  # noqa: E731
        return CycleResult(self.crank_angle_deg, self.time_s[i], sel(self.traces), self.units, sel(self.means),
                           sel(self.summary), sel(self.cum), sel(self.state), sel(self.stats), [self.points[i]],
                           self.params_name, self.fixed_rail, self.warmup_revolutions, dict(self.meta),
                           [self.status[i]] if self.status else [])

    def summary_row(self) -> dict:
        """Flat dict of the summary and means (one point)."""
        row = {f"mean_{k}_g_s": float(v) for k, v in self.means.items()}
        for k, v in self.summary.items():
            v = np.asarray(v)
            if v.ndim == 0:
                row[k] = float(v)
            else:
                for j, vj in enumerate(v.reshape(-1)):
                    row[f"{k}_{j + 1}"] = float(vj)
        return row

    def trace_columns(self) -> dict:
        """Traces as flat columns ``name_unit`` (per-plunger traces get a ``_k`` suffix)."""
        cols = {"crank_angle_deg": self.crank_angle_deg, "time_s": self.time_s}
        for k, v in self.traces.items():
            u = self.units[k].replace("/", "_")
            v = np.asarray(v)
            if v.ndim == 1:
                cols[f"{k}_{u}"] = v
            else:
                for j in range(v.shape[-1]):
                    cols[f"{k}_{j + 1}_{u}"] = v[:, j]
        return cols

    def _one(self, what: str) -> None:
        if self.batched:
            raise ValueError(f"{what} takes one point: res.point(i).{what}(...) for point i of this batch of "
                             f"{len(self.points)} (the CLI's --points writes every point to one traces.csv)")

    def to_csv(self, path: str | Path) -> Path:
        """Write the traces of a single point as CSV."""
        self._one("to_csv")
        cols = self.trace_columns()
        return write_columns_csv(path, cols)

    def to_dataframe(self):
        """Traces as a pandas DataFrame (pandas is optional; install it to use this)."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover
            raise ImportError("to_dataframe needs pandas (pip install pandas); use to_csv otherwise") from exc
        self._one("to_dataframe")
        return pd.DataFrame(self.trace_columns())

    def to_json(self) -> dict:
        summary = ([self.point(i).summary_row() for i in range(len(self.points))] if self.batched
                   else self.summary_row())
        return {"model": "cycle", "points": self.points, "params": self.params_name, "fixed_rail": self.fixed_rail,
                "warmup_revolutions": self.warmup_revolutions, "status": self.status, "summary": summary,
                "stats": {k: np.asarray(v).tolist() for k, v in self.stats.items()}, **self.meta}

    def plot(self, out_dir: str | Path) -> list[Path]:
        self._one("plot")
        from cyclerail.plots import plot_cycle

        return plot_cycle(self, out_dir)


def result_repr(res, what: str) -> str:
    """Short ``repr`` of a result: its kind, points, set, status and what it holds."""
    n = len(res.points)
    pts = res.points[0] if n == 1 else f"{n} points"
    st = res.status[0] if n == 1 and res.status else (f"{n - len(res.failed)} of {n} converged" if res.status else "")
    return (f"{type(res).__name__}({pts}; {what}; params {res.params_name!r}; {st}; "
            f"traces {', '.join(res.traces)}; means {', '.join(res.means)})")


def _summarize(ys: dict, theta_deg: np.ndarray, i0: int, p_vapor_bar, revs_avg: int, omega) -> tuple[dict, dict]:
    """Cycle means (g/s) and summary from saved arrays of one point (numpy). The MDV's trip (its
    latch past one half, thesis 1.1.1) is looked for over the whole run, warm-up included."""
    dt = revs_avg * 2 * math.pi / omega
    cum = ys["cum"]
    means = {}
    for name, key in MEANS.items():
        c = np.asarray(cum[key])
        d = (c[-1] - c[i0])
        means[name] = float(np.sum(d) / dt)
    means["total_flow"] = means["imv"] + means["air_bleed"]
    means["total_return"] = (means["pilot"] + means["static_leakage"] + means["hpp_leakage"]
                             + means["air_bleed"] + means["venturi"] + means["mdv"] + means["hpv"])
    sl = slice(i0, None)
    pc = np.asarray(ys["p_chamber"])[sl] / BAR
    xi = np.asarray(ys["x_icv"])[sl]
    xo = np.asarray(ys["x_ocv"])[sl]
    q = np.asarray(ys["q_chamber"])[sl] / BAR
    dth = theta_deg[1] - theta_deg[0]
    n_rev = revs_avg
    summary = {
        "peak_chamber_pressure_bar": pc.max(axis=0),
        "icv_open_deg_per_rev": (xi > 0.05 * xi.max(axis=0, initial=1e-30)).sum(axis=0) * dth / n_rev,
        "ocv_open_deg_per_rev": (xo > 0.05 * xo.max(axis=0, initial=1e-30)).sum(axis=0) * dth / n_rev,
        "icv_max_lift_mm": xi.max(axis=0) / MM,
        "ocv_max_lift_mm": xo.max(axis=0) / MM,
        "cavitation_share": (q < float(p_vapor_bar)).mean(axis=0),
        "mean_p_lp1_bar": float(np.mean(np.asarray(ys["p_lp1"])[sl]) / BAR),
        "mean_p_lp2_bar": float(np.mean(np.asarray(ys["p_lp2"])[sl]) / BAR),
        "mean_p_line_bar": float(np.mean(np.asarray(ys["p_line"])[sl]) / BAR),
        "mean_p_rail_bar": float(np.mean(np.asarray(ys["p_rail"])[sl]) / BAR),
        "final_p_rail_bar": float(np.asarray(ys["p_rail"])[-1] / BAR),
    }
    summary.update(mdv_trip(ys["state"]["mdv_latch"], np.asarray(theta_deg) * math.pi / 180 / omega))
    return means, summary


def mdv_trip(latch, time_s) -> dict:
    """``mdv_tripped`` (0/1) and ``mdv_trip_time_s`` (the first saved time with the MDV latch past
    one half, thesis 1.1.1; NaN if it never got there) of a run's saved latch trace: floats for
    one run (``(N,)`` traces), ``(B,)`` arrays for a batch's ``(B, N)`` traces."""
    on = np.asarray(latch) > 0.5
    t = np.broadcast_to(np.asarray(time_s, dtype=float), on.shape)
    tripped = on.any(axis=-1)
    when = np.where(tripped, np.take_along_axis(t, np.argmax(on, axis=-1)[..., None], axis=-1)[..., 0], math.nan)
    if on.ndim == 1:
        return {"mdv_tripped": float(tripped), "mdv_trip_time_s": float(when)}
    return {"mdv_tripped": tripped.astype(float), "mdv_trip_time_s": when}


_RESULT_NAMES = {int(item._value): name for name, item in diffrax.RESULTS._name_to_item.items()}


_STEP_LIMIT = {"cycle": "SolverOptions.max_steps_per_revolution",
               "mean-value": "MeanValueOptions.max_steps"}  # the option behind max_steps_reached


def result_message(code: int, model: str = "cycle") -> str:
    """diffrax result code -> 'name: message' (for max_steps_reached, the ``model``'s option that
    raises the limit)."""
    code = int(code)
    name = _RESULT_NAMES.get(code, code)
    hint = (f" (cyclerail: {_STEP_LIMIT[model]})" if name == "max_steps_reached" else "")
    return f"{name}: {diffrax.RESULTS._index_to_message[code]}{hint}"


ON_FAILURE = ("raise", "status")  # what a batch does with a point whose solve failed


def failure_messages(result_codes, finite, model: str = "cycle") -> list:
    """Per point: ``None``, or why its solve failed (diffrax's result code, or non-finite values in
    a solution diffrax accepted). ``finite``: per point, whether its solution is finite."""
    codes = np.atleast_1d(np.asarray(result_codes))
    finite = np.atleast_1d(np.asarray(finite, dtype=bool))
    return [f"diffrax result {result_message(c, model)}" if int(c) != 0
            else (None if finite[i] else "non-finite values in the solution") for i, c in enumerate(codes)]


def raise_failures(what: str, points, failures, error=None) -> None:
    """Raise ``error`` (default :class:`SimulationError`) naming every failed point."""
    bad = [f"point {i} ({points[i]}): {m}" for i, m in enumerate(failures) if m]
    if bad:
        raise (error or SimulationError)(f"{what} solve failed:\n  " + "\n  ".join(bad))


def check_on_failure(on_failure: str) -> None:
    if on_failure not in ON_FAILURE:
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"on_failure: one of {ON_FAILURE}, got {on_failure!r}")


def point_status(failure, mdv_trip_time_s: float) -> str:
    """The per-point status of a run: ``"failed: <why>"``, ``"converged; MDV tripped at t = … s"``
    (the rail reached the MDV trigger: limp-home from then on) or ``"converged"``."""
    if failure:
        return f"failed: {failure}"
    if math.isfinite(mdv_trip_time_s):
        return f"converged; MDV tripped at t = {mdv_trip_time_s:.3g} s"
    return "converged"


def nan_where_failed(d: dict, failed: np.ndarray) -> dict:
    """``d`` (nested dicts of per-point arrays, leading axis = points) with the failed points' floating
    values NaN: a failed point reports no numbers, only its status."""
    if not failed.any():
        return d

    def one(a):
        a = np.asarray(a)
        if not np.issubdtype(a.dtype, np.floating):
            return a
        a = a.copy()
        a[failed] = np.nan
        return a
    return {k: (nan_where_failed(v, failed) if isinstance(v, dict) else one(v)) for k, v in d.items()}


def _failures(result_codes, ys) -> list:
    codes = np.atleast_1d(np.asarray(result_codes))
    p = np.asarray(ys["p_chamber"]).reshape(codes.size, -1)
    return failure_messages(codes, np.isfinite(p).all(axis=1))


def strong_float64(tree):
    """``tree`` with every floating leaf a strongly typed float64 array (other leaves unchanged).

    A Python float put into a parameter or operating-point pytree (``eqx.tree_at(…, P, 0.5)``)
    is a *weakly* typed leaf, and JAX compiles a program again for a call that differs from an
    earlier one only in that (measured: a 13-s recompilation of the mean-value batch in a
    finite-difference test). The drivers pass their inputs through this, so a sweep over
    edited parameter sets reuses one compilation."""
    def one(a):
        if isinstance(a, jax.Array) and a.dtype == jnp.float64 and not a.weak_type:
            return a  # already strong (most leaves of a loaded set): no new array, no dispatch
        if isinstance(a, (float, np.floating)) or (hasattr(a, "dtype") and jnp.issubdtype(a.dtype, jnp.floating)):
            return jnp.asarray(a, dtype=jnp.float64)
        return a
    return jax.tree.map(one, tree)


def _as_params(params_or_set):
    """``(SI pytree with strong float64 leaves, name)``; a :class:`ParameterSet` gives its
    :attr:`~cyclerail.parameters.ParameterSet.strong_params`, converted once per set."""
    from cyclerail.parameters import ParameterError, ParameterSet, Params

    if not isinstance(params_or_set, (ParameterSet, Params)):
        raise ParameterError(f"params: a ParameterSet (cr.load_params(name or TOML path)) or its SI pytree "
                             f"(.params), got {type(params_or_set).__name__} {_short(params_or_set)}")
    name = getattr(params_or_set, "name", "custom")
    strong = getattr(params_or_set, "strong_params", None)
    return (strong_float64(params_or_set) if strong is None else strong), name


def _short(v) -> str:
    r = " ".join(repr(v).split())
    return r if len(r) <= 60 else r[:57] + "..."


def _as_op(op, batched: bool, what: str = "op"):
    """``op`` checked to be an :class:`~cyclerail.operating.OperatingPoint`, a single point or a
    batch (one leading axis) as the caller needs, before anything is traced."""
    from cyclerail.operating import OperatingPoint
    from cyclerail.parameters import ParameterError

    if not isinstance(op, OperatingPoint):
        raise ParameterError(f"{what}: an OperatingPoint (cr.operating_point(speed_rpm=..., ...)"
                             f"{', batched by cr.stack([...]) or cr.read_points_csv(path)' if batched else ''}), "
                             f"got {type(op).__name__} {_short(op)}")
    shape = op.batch_shape
    if batched and len(shape) != 1:
        raise ParameterError(f"{what}: a batch of operating points with one leading axis (cr.stack([op1, op2, ...])), "
                             f"got {'a single point' if not shape else f'batch shape {shape}'}")
    if not batched and shape:
        raise ParameterError(f"{what}: a single operating point, got a batch of shape {shape}: use simulate_batch, "
                             f"or op[i] for one of its points")
    return op


def _display(name, v):
    return np.asarray(v) * TRACES[name][1]


def _build(params, name, op, ys, codes, nacc, nrej, revolutions, warmup, save_step_deg, fixed_rail, batched, points,
           failures=None):
    n_save = int(round(revolutions * 360 / save_step_deg)) + 1
    theta = np.linspace(0.0, revolutions * 360.0, n_save)
    i0 = int(round(warmup * 360 / save_step_deg))
    ys = jax.tree.map(np.asarray, ys)
    omega = np.asarray(op.speed)
    pv = np.asarray(jax.vmap(params.fluid.vapor_pressure)(jnp.atleast_1d(op.fuel_temperature))) / BAR
    failures = failures or [None] * len(points)
    failed = np.array([f is not None for f in failures])
    ys = nan_where_failed(ys, failed)  # a failed point reports no numbers, only its status
    traces = {k: _display(k, ys[k]) for k in TRACES}
    units = {k: TRACES[k][2] for k in TRACES}
    revs_avg = revolutions - warmup
    if batched:
        with np.errstate(invalid="ignore"):  # a failed point's NaN arrays
            per = [_summarize(jax.tree.map(lambda a: a[i], ys), theta, i0, pv[i], revs_avg, float(omega[i]))
                   for i in range(len(points))]
        means = nan_where_failed({k: np.array([m[k] for m, _ in per]) for k in per[0][0]}, failed)
        summary = nan_where_failed({k: np.stack([np.asarray(s[k]) for _, s in per]) for k in per[0][1]}, failed)
        time_s = theta[None, :] * (math.pi / 180) / omega[:, None]
        status = [point_status(f, float(t)) for f, t in zip(failures, summary["mdv_trip_time_s"])]
    else:
        means, summary = _summarize(ys, theta, i0, pv[0], revs_avg, float(omega))
        time_s = theta * (math.pi / 180) / float(omega)
        status = [point_status(failures[0], summary["mdv_trip_time_s"])]
    return CycleResult(
        crank_angle_deg=theta, time_s=time_s, traces=traces, units=units, means=means, summary=summary,
        cum={k: np.asarray(v) / 1e3 for k, v in ys["cum"].items()},  # kg
        state=ys["state"], stats={"accepted_steps": np.asarray(nacc), "rejected_steps": np.asarray(nrej)},
        points=points, params_name=name, fixed_rail=fixed_rail, warmup_revolutions=warmup, status=status,
    )


def _listing(values) -> str:
    """``0, 2, 4`` or ``0, 2, …, 1998`` (a long list cut), ``none`` for an empty one."""
    if not values:
        return "none"
    return ", ".join(map(str, values)) if len(values) <= 4 else f"{values[0]}, {values[1]}, …, {values[-1]}"


def _validate_run(revolutions, warmup, save_step_deg):
    from cyclerail.parameters import ParameterError

    if not isinstance(revolutions, int) or revolutions < 2 or revolutions > 2000:
        raise ParameterError(f"revolutions: an integer in [2, 2000] (cycle means need a whole 720° injection cycle), "
                             f"got {revolutions!r}")
    allowed = [w for w in range(revolutions - 1) if (revolutions - w) % 2 == 0]  # (whole 720° cycles left)
    if not isinstance(warmup, int) or not 0 <= warmup < revolutions:
        raise ParameterError(f"warmup_revolutions (CLI --warmup-revolutions, default 2): an integer in "
                             f"[0, revolutions - 2] with revolutions - warmup_revolutions even, for revolutions = "
                             f"{revolutions}: {_listing(allowed)}; got {warmup!r}")
    if (revolutions - warmup) % 2:
        raise ParameterError(f"revolutions - warmup_revolutions must be even: cycle means need whole 720° "
                             f"injection cycles (for revolutions = {revolutions}, warmup_revolutions "
                             f"{_listing(allowed)}), got {revolutions} - {warmup}")
    if not (0.01 <= save_step_deg <= 30.0) or abs(360 / save_step_deg - round(360 / save_step_deg)) > 1e-9:
        raise ParameterError(f"save_step_deg: in [0.01, 30] and dividing 360, got {save_step_deg!r}")


def _check_initial_state(params, op, y, batch: int | None) -> dict:
    """``initial_state`` of a run: a state dict like :func:`cyclerail.cycle.initial_state`'s
    (solver units), with a leading axis of the batch size for a batch."""
    from cyclerail.parameters import ParameterError

    ref = cycle.initial_state(params, op if batch is None else jax.tree.map(lambda a: a[0], op), False)
    if not isinstance(y, dict) or set(y) != set(ref):
        raise ParameterError("initial_state: a cycle-model state dict with the keys "
                             f"{sorted(ref)} (e.g. a previous result's state at its last column), "
                             f"got {sorted(y) if isinstance(y, dict) else type(y).__name__}")
    out = jax.tree.map(lambda a: jnp.asarray(a, dtype=jnp.float64), y)
    for path, leaf, r in zip(jax.tree_util.tree_leaves_with_path(out), jax.tree.leaves(out), jax.tree.leaves(ref)):
        want = np.shape(r) if batch is None else (batch,) + np.shape(r)
        if leaf.shape != want:
            raise ParameterError(f"initial_state{jax.tree_util.keystr(path[0])}: shape {want} expected, "
                                 f"got {leaf.shape}")
        if not bool(jnp.all(jnp.isfinite(leaf))):
            raise ParameterError(f"initial_state{jax.tree_util.keystr(path[0])}: non-finite values")
    return out


def simulate(params, op, revolutions: int = 6, warmup_revolutions: int = 2, save_step_deg: float = 0.5,
             fixed_rail: bool = False, options: SolverOptions = SolverOptions(),
             initial_state: dict | None = None) -> CycleResult:
    """Simulate one operating point for ``revolutions`` crank revolutions (cycle model).

    ``initial_state``: start from this state (solver units, e.g. ``res.state`` at its last column
    after an even number of revolutions, so that cam and injector phases match crank angle 0)
    instead of :func:`cyclerail.cycle.initial_state`; its ``cum`` integrals restart at zero, and
    with ``fixed_rail`` the rail is set to ``op.rail_pressure`` and the line moved with it.
    """
    _validate_run(revolutions, warmup_revolutions, save_step_deg)
    p, name = _as_params(params)
    op = strong_float64(_as_op(op, batched=False))
    n_save = int(round(revolutions * 360 / save_step_deg)) + 1
    warm = initial_state is not None
    fn = _compiled(revolutions, n_save, bool(fixed_rail), options, warm)
    ys, code, nacc, nrej = fn(p, (op, _check_initial_state(p, op, initial_state, None)) if warm else op)
    points = [op.describe()]
    raise_failures("cycle-model", points, _failures(code, ys))
    return _build(p, name, op, ys, code, nacc, nrej, revolutions, warmup_revolutions, save_step_deg,
                  fixed_rail, False, points)


def _sharded(fn, n_dev: int):
    """Shard a vmapped per-point function over the host's devices (batch axis)."""
    from jax.sharding import Mesh, PartitionSpec as PS

    mesh = Mesh(np.array(jax.local_devices()[:n_dev]), ("points",))
    return jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=(PS(), PS("points")), out_specs=PS("points"),
                                 check_vma=False))


def default_batch_mode() -> str:
    """``"map"`` on CPU (measured faster: no lockstep, small unbatched buffers), ``"vmap"`` elsewhere."""
    return "map" if jax.default_backend() == "cpu" else "vmap"


BATCH_MODES = ("vmap", "map")


def check_batch_mode(mode) -> str:
    """``mode`` if it is one of :data:`BATCH_MODES`, else a ParameterError (before any compile)."""
    if mode not in BATCH_MODES:
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"batch_mode: one of {BATCH_MODES} (vmap: vectorized points, what pays on a GPU; "
                             f"map: one point after the other, the default on CPU), got {mode!r}")
    return mode


def default_workers() -> int:
    """Threads a batch is spread over: on CPU one per core this process may run on
    (``os.sched_getaffinity``, so ``taskset`` is respected), at most 8; ``CYCLERAIL_WORKERS``
    overrides; 1 on an accelerator (a GPU takes the whole batch in one ``vmap``) and in a process
    whose CPU client has a one-thread pool (:func:`cyclerail.runtime.serial_cpu_runtime`: XLA runs
    one program at a time there, so threads would only take turns)."""
    env = os.environ.get("CYCLERAIL_WORKERS")
    if env:
        from cyclerail.parameters import ParameterError

        if not env.isdigit() or not 1 <= int(env) <= 64:
            raise ParameterError(f"CYCLERAIL_WORKERS: an integer in [1, 64], got {env!r}")
        return int(env)
    from cyclerail import runtime

    if jax.default_backend() != "cpu" or runtime.is_serial():
        return 1
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover (not Linux)
        n = os.cpu_count() or 1
    return max(1, min(n, 8))


def resolve_workers(workers, n_points: int, n_dev: int = 1) -> int:
    """Thread count of a batch of ``n_points``: ``workers`` (checked) or the default (one per core,
    :func:`default_workers`, at least one per host device on CPU), at most one per point."""
    if workers is None:
        workers = max(default_workers(), n_dev if jax.default_backend() == "cpu" else 1)
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"workers: an integer >= 1, got {workers!r}")
    return min(workers, n_points)


class _Threaded:
    """A batch function run in parts from ``n_workers`` threads; part ``i`` runs on host device
    ``i mod n_devices``. Two ways to cut the batch:

    - ``task_size=None``: ``n_workers`` equal parts, the batch padded with its last point to a
      multiple of ``n_workers`` (one compiled shape per batch size) and dealt round-robin (a
      table sorted by speed would otherwise put all the slow low-speed points into one part).
      For vmapped programs, whose cost per point falls with the points per call (mean-value).
    - ``task_size=k``: parts of ``k`` points (the last one padded) in a queue that the threads
      take from as they get free: one compiled shape for every batch size, and the load balances
      itself. For the cycle model (``k = 1``), whose points cost from 2 to 30 s for the same
      4 revolutions (measured 2026-12-13, training table, ``xpi_calibrated_cycle``: 700 rpm case
      8 took 1.36 million steps, 1900 rpm case 30 74 000). Equal halves left one core idle: a
      31-point stationary solve ran at 101 % CPU for 13 min.

    Why threads, and why on ONE device by default (measured 2026-12-12, 2-core Xeon): JAX releases
    the GIL while a compiled program runs, so two threads calling the same executable run on both
    cores. 4 points × 2 revolutions, ``lax.map``: two halves one after the other 4.35 s, from two
    threads on one device 2.29 s (1.90×), as fast as one thread per host device was (2.42 s;
    ``shard_map`` over two devices 3.45 s). One device compiles once per setting (one executable
    per device before). And a process with several host devices runs graph-mode programs slower:
    the mean-value right-hand side in a loop costs 6.6 µs with 1, 11.1 µs with 2 and 15.0 µs with
    4 host devices, for the identical optimized HLO; the 20-minute mean-value drive cycle takes
    1.32 s on 1 and 2.35 s on 2 devices. So ``cyclerail`` no longer asks XLA for several host
    devices (``CYCLERAIL_HOST_DEVICES=N`` still does; the parts are then spread over them).
    """

    def __init__(self, g, n_workers: int, n_dev: int = 1, task_size: int | None = None):
        from concurrent.futures import ThreadPoolExecutor

        self.fn = g if hasattr(g, "lower") else jax.jit(g)  # a jitted g keeps its compilation cache
        self.n_workers = n_workers
        self.task_size = task_size
        self.devices = jax.local_devices()[:max(1, n_dev)]
        self.pool = ThreadPoolExecutor(max_workers=n_workers, thread_name_prefix="cyclerail-batch")

    def _parts(self, params, ops) -> list:
        devs = self.devices
        m = jax.tree.leaves(ops)[0].shape[0]
        if self.task_size is None:
            n = self.n_workers
            idx = np.minimum(np.arange(-(-m // n) * n), m - 1)  # padded with the last point
            parts = [(params, jax.tree.map(lambda a: a[idx[i::n]], ops)) for i in range(n)]
        else:
            k = self.task_size
            idx = np.minimum(np.arange(-(-m // k) * k), m - 1)
            parts = [(params, jax.tree.map(lambda a: a[idx[j:j + k]], ops)) for j in range(0, idx.size, k)]
        if len(devs) == 1:  # left uncommitted: the same compiled program as a call without threads
            return parts
        return [jax.device_put(a, devs[i % len(devs)]) for i, a in enumerate(parts)]

    def _run(self, fns, params, ops):
        parts = self._parts(params, ops)
        m = jax.tree.leaves(ops)[0].shape[0]
        futs = [self.pool.submit(lambda f=f, a=a: jax.block_until_ready(f(*a)))
                for f, a in zip(fns(len(parts)), parts)]
        outs = [f.result() for f in futs]

        def merge(*xs):  # undo the deal (round-robin or in order) and the padding
            xs = [np.asarray(x) for x in xs]
            if self.task_size is None:
                return np.stack(xs, axis=1).reshape((-1,) + xs[0].shape[1:])[:m]
            return np.concatenate(xs, axis=0)[:m]

        return jax.tree.map(merge, *outs)

    def __call__(self, params, ops):
        return self._run(lambda n: [self.fn] * n, params, ops)

    def lower(self, params, ops):
        """Ahead-of-time, as ``jax.jit(...).lower(...).compile()``: one executable per device used."""
        parts = self._parts(params, ops)  # part d (d < number of devices) is the one on device d
        lowered = {d: self.fn.lower(*parts[d]) for d in range(min(len(self.devices), len(parts)))}
        owner = self

        class _Lowered:
            def compile(self):
                exes = {d: low.compile() for d, low in lowered.items()}
                return lambda p, o: owner._run(lambda n: [exes[i % len(exes)] for i in range(n)], p, o)

        return _Lowered()


@functools.lru_cache(maxsize=32)
def _compiled_batch(revolutions: int, n_save: int, fixed_rail: bool, opts: SolverOptions, n_dev: int,
                    mode: str = "vmap", workers: int = 1, warm: bool = False):
    """The batch program: ``vmap`` or ``lax.map`` over the points; with ``workers > 1`` run in that
    many parts from one thread each (:class:`_Threaded`, parts spread over ``n_dev`` host
    devices); ``vmap`` on several devices without threads: ``shard_map`` (accelerators)."""
    f = functools.partial(_solve_one, revolutions=revolutions, n_save=n_save, fixed_rail=fixed_rail, opts=opts,
                          warm=warm)
    if mode == "vmap":
        g = jax.vmap(f, in_axes=(None, 0))
    elif mode == "map":
        def g(params, ops):
            return jax.lax.map(lambda op: f(params, op), ops)
    else:
        raise ValueError(f"batch mode must be 'vmap' or 'map', got {mode!r}")
    if workers > 1:
        # on one device the parts run the 1-thread program itself: one compilation serves both
        return _Threaded(_compiled_batch(revolutions, n_save, fixed_rail, opts, 1, mode, 1, warm) if n_dev == 1 else g,
                         workers, n_dev, task_size=1 if mode == "map" else None)
    if n_dev == 1:
        return jax.jit(g)
    return _sharded(g, n_dev)


def simulate_batch(params, ops, revolutions: int = 6, warmup_revolutions: int = 2, save_step_deg: float = 0.5,
                   fixed_rail: bool = False, options: SolverOptions = SolverOptions(),
                   chunk_size: int | None = None, progress=None, batch_mode: str | None = None,
                   workers: int | None = None, initial_state: dict | None = None,
                   on_failure: str = "raise") -> CycleResult:
    """Simulate a batch of operating points (leading axis of ``ops``) in vmapped, jit-compiled calls.

    The batch is cut into chunks of ``chunk_size`` points (default: all at once, or about ten
    chunks when a ``progress(done, total)`` callback is given); every chunk has the same padded
    size, so one compilation serves the whole table. On CPU each chunk is run by ``workers``
    threads (default :func:`default_workers`: one per core; :class:`_Threaded`: 1.90× on 2
    cores), in "map" mode one point per task from a queue (the load balances itself, and any
    batch size runs the same compiled one-point program); with several host devices
    (``CYCLERAIL_HOST_DEVICES=N``) the parts are spread over them. On an accelerator the default
    is one part; several accelerators take a ``vmap`` batch by ``shard_map``.

    ``batch_mode``: ``"vmap"`` vectorizes the points (what pays on a GPU); ``"map"`` runs them one
    after another inside the compiled program (``lax.map``), which on CPU is faster here (each
    point keeps its own step sequence, no lockstep, and the per-step buffers stay small enough for
    XLA:CPU's sequential executor) and is bitwise the single-point arithmetic. Default: "map" on
    CPU, "vmap" on accelerators.

    ``initial_state``: per-point start states (leading axis = points), as in :func:`simulate`.

    ``on_failure``: ``"raise"`` (default) raises :class:`SimulationError` naming every point whose
    solve failed; ``"status"`` returns the batch anyway, the failed points' numbers NaN and their
    ``res.status[i]`` ``"failed: <diffrax result>"`` (``res.failed`` lists them), so one failed point
    of a long table does not cost the others. Every point's status is in ``res.status``
    (:func:`point_status`: also whether the MDV tripped).
    """
    _validate_run(revolutions, warmup_revolutions, save_step_deg)
    check_on_failure(on_failure)
    mode = check_batch_mode(batch_mode or default_batch_mode())
    p, name = _as_params(params)
    ops = strong_float64(_as_op(ops, batched=True, what="ops"))
    n = ops.batch_shape[0]
    warm = initial_state is not None
    args = (ops, _check_initial_state(p, ops, initial_state, n)) if warm else ops
    n_dev = max(1, min(jax.local_device_count(), n))
    workers = resolve_workers(workers, n, n_dev)
    if chunk_size is None:
        chunk_size = n if progress is None else max(workers, -(-n // 10))
    step = max(workers, n_dev)
    chunk = -(-max(1, min(chunk_size, n)) // step) * step  # multiple of the worker (device) count
    n_save = int(round(revolutions * 360 / save_step_deg)) + 1
    fn = _compiled_batch(revolutions, n_save, bool(fixed_rail), options, n_dev, mode, workers, warm)
    parts = []
    queued = getattr(fn, "task_size", None) is not None  # one compiled shape whatever the chunk: no padding
    for start in range(0, n, chunk):
        idx = np.minimum(np.arange(start, min(start + chunk, n) if queued else start + chunk), n - 1)  # pad: last point
        sub = jax.tree.map(lambda a: a[idx], args)
        out = fn(p, sub)
        k = min(chunk, n - start)
        parts.append(jax.tree.map(lambda a: np.asarray(a)[:k], out))
        if progress is not None:
            progress(start + k, n)
    ys, code, nacc, nrej = jax.tree.map(lambda *xs: np.concatenate(xs), *parts)
    points = [ops.describe(i) for i in range(n)]
    failures = _failures(code, ys)
    if on_failure == "raise":
        raise_failures("cycle-model", points, failures)
    return _build(p, name, ops, ys, code, nacc, nrej, revolutions, warmup_revolutions, save_step_deg,
                  fixed_rail, True, points, failures)


def strict_json(d) -> str:
    """``json.dumps`` of a summary as strict JSON: NaN and ±inf (e.g. ``mdv_trip_time_s`` of a run
    whose MDV did not trip) become ``null``, numpy scalars plain numbers."""
    def clean(o):
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        if isinstance(o, np.ndarray):
            return clean(o.tolist())
        if isinstance(o, (float, np.floating)):
            return float(o) if math.isfinite(o) else None
        if isinstance(o, np.integer):
            return int(o)
        return o

    return json.dumps(clean(d), indent=2, default=float, allow_nan=False)


def write_summary_json(res: CycleResult, path: Path, extra: dict | None = None) -> Path:
    d = res.to_json()
    if extra:
        d.update(extra)
    path.write_text(strict_json(d))
    return path
