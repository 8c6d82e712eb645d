"""``cyclerail simulate``: one operating point or a table of points, CSV/JSON/PNG outputs."""

from __future__ import annotations

import contextlib
import csv
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_POINT = dict(speed_rpm=1500.0, imv_area_percent=50.0, rail_pressure_bar=1500.0)
CYCLE_RUN = dict(revolutions=4, warmup_revolutions=2, save_step_deg=0.5)  # defaults of a cycle-model point / table


def add_simulate_parser(sub) -> None:
    s = sub.add_parser(
        "simulate",
        help="simulate the cycle model or the mean-value model (one point, --points FILE.csv or --inputs FILE.csv)",
        description=(
            "Simulate the cycle model (or the mean-value model, --model mean-value): one point, a table "
            "(--points) or time-varying inputs (--inputs). Without arguments: 1500 rpm, 50 % IMV area, rail fixed at "
            "1500 bar (the conditions of thesis Figs 2.5 and 3.2-3.5) on the shipped calibrated parameter "
            "set of the model."
        ),
    )
    s.add_argument("--model", choices=("cycle", "mean-value"), default="cycle",
                   help="cycle model (crank-angle resolved, default) or mean-value model")
    s.add_argument("--params", default=None,
                   help="parameter set name or TOML file (default: the model's shipped calibration, "
                        "cyclerail.parameters.DEFAULT_SETS: xpi_calibrated_cycle for the cycle model, "
                        "xpi_calibrated_linear for the mean-value model; xpi_default is the uncalibrated "
                        "reference set)")
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="parameter override, e.g. rail.volume_cm3=40")
    s.add_argument("--speed-rpm", type=float)
    g = s.add_mutually_exclusive_group()
    g.add_argument("--imv-area-percent", type=float, help="IMV effective area in %% of its maximum")
    g.add_argument("--imv-current-A", type=float, help="IMV current (uses the IMV curve)")
    s.add_argument("--injection-time-ms", type=float, default=None, help="energising time (default 0: no injection)")
    s.add_argument("--rail-pressure-bar", type=float,
                   help="fixed rail pressure (or initial, with --free-rail); default 1500 for one point; overrides "
                        "a --points table's column (a table without one: 1000) and an --inputs file's first row")
    s.add_argument("--fuel-temperature-C", type=float, default=None,
                   help="fuel temperature (default 40; with --inputs: for a file without that column)")
    s.add_argument("--free-rail", action="store_true", help="rail pressure is a state (default: fixed boundary)")
    s.add_argument("--points", help="CSV table of operating points (shared/data column names)")
    s.add_argument("--revolutions", type=int, default=None, help=f"cycle-model run length (default {CYCLE_RUN['revolutions']})")
    s.add_argument("--warmup-revolutions", type=int, default=None,
                   help=f"skipped by the cycle means (default {CYCLE_RUN['warmup_revolutions']})")
    s.add_argument("--save-step-deg", type=float, default=None,
                   help=f"crank-angle grid of the saved traces (default {CYCLE_RUN['save_step_deg']})")
    s.add_argument("--rtol", type=float, default=None, help="solver relative tolerance (default 1e-6)")
    s.add_argument("--out", default="cyclerail-out", help="output directory (default %(default)s)")
    s.add_argument("--no-plots", action="store_true")
    from cyclerail.meanvalue import add_mean_value_args

    add_mean_value_args(s)  # --inputs, --duration-s, --save-dt-s (both models), --leakage, --pump-lag-ms, --start
    s.set_defaults(func=cmd_simulate)


def point_from_args(a):
    """The operating point of ``cyclerail simulate`` arguments (defaults: :data:`DEFAULT_POINT`)."""
    from cyclerail import operating

    kw = dict(DEFAULT_POINT)
    if a.speed_rpm is not None:
        kw["speed_rpm"] = a.speed_rpm
    if a.imv_current_A is not None:
        kw.pop("imv_area_percent")
        kw["imv_current_A"] = a.imv_current_A
    elif a.imv_area_percent is not None:
        kw["imv_area_percent"] = a.imv_area_percent
    if a.rail_pressure_bar is not None:
        kw["rail_pressure_bar"] = a.rail_pressure_bar
    kw["injection_time_ms"] = 0.0 if a.injection_time_ms is None else a.injection_time_ms
    kw["fuel_temperature_C"] = fuel_temperature_default(a)
    return operating.operating_point(**kw, as_options=True)


def fuel_temperature_default(a) -> float:
    """``--fuel-temperature-C``, else 40 °C (the thesis's reference temperature)."""
    return 40.0 if a.fuel_temperature_C is None else a.fuel_temperature_C


def check_option_combinations(a) -> None:
    """Reject ``cyclerail simulate`` options that the chosen run would ignore (before any compile):
    mean-value-only options with the cycle model, per-point options with a table or an inputs
    file (their columns set them; only ``--rail-pressure-bar`` overrides a table's column, and
    ``--fuel-temperature-C`` fills in an inputs file without that column: with one that has it,
    an error). An inputs file is read and validated here, before any output is written."""
    from cyclerail.parameters import ParameterError

    given = lambda *names: [n for n in names if getattr(a, n, None) is not None]  # noqa: E731 (0 counts as given)
    flag = lambda n: "--" + n.replace("_", "-")  # noqa: E731
    if a.points and a.inputs:
        raise ParameterError("--points and --inputs: give one (a table of held points, or one time-varying run)")
    if a.duration_s is not None and not (1e-3 <= a.duration_s <= 1e5):
        raise ParameterError(f"--duration-s: in [0.001, 100000] s, got {a.duration_s!r}")
    if a.save_dt_s is not None and not (a.save_dt_s > 0):
        raise ParameterError(f"--save-dt-s: a positive spacing in s, got {a.save_dt_s!r}")
    from cyclerail.meanvalue import PUMP_LAG_RANGE_S
    from cyclerail.operating import FIELDS

    if getattr(a, "fuel_temperature_C", None) is not None:  # (an inputs file would name it as its column)
        from cyclerail.operating import _check

        _check("fuel_temperature", a.fuel_temperature_C, as_options=True)
    _, lo, hi, _, _ = FIELDS["rail_pressure"]
    if a.rail_pressure_bar is not None and not (lo <= a.rail_pressure_bar <= hi):
        raise ParameterError(f"--rail-pressure-bar: in [{lo:g}, {hi:g}] bar, got {a.rail_pressure_bar!r}")
    lo, hi = PUMP_LAG_RANGE_S  # checked in s as MeanValueOptions will, named in the option's ms
    if a.model == "mean-value" and a.pump_lag_ms is not None and not (lo <= a.pump_lag_ms * 1e-3 <= hi):
        raise ParameterError(f"--pump-lag-ms: in [{lo * 1e3:g}, {hi * 1e3:g}] ms, got {a.pump_lag_ms!r}")
    if a.rtol is not None:
        from cyclerail.simulation import check_tolerances

        check_tolerances(a.rtol, a.rtol)
    if a.model == "cycle":
        bad = given("leakage", "pump_lag_ms", "duration_s", "start")
        if bad:
            raise ParameterError(f"{', '.join(map(flag, bad))}: mean-value model only (--model mean-value)"
                                 + ("; the cycle model's run length is --revolutions, or the inputs file's time span"
                                    if "duration_s" in bad else ""))
        if a.save_dt_s is not None and not a.inputs:
            raise ParameterError("--save-dt-s: the cycle model saves on a crank-angle grid (--save-step-deg); "
                                 "--save-dt-s applies to --inputs runs and to the mean-value model")
    if a.points:
        bad = given("speed_rpm", "imv_current_A", "imv_area_percent", "injection_time_ms", "fuel_temperature_C")
        if bad:
            raise ParameterError(f"{', '.join(map(flag, bad))} with --points: the table's columns set each point "
                                 f"(add a column for a value all rows share); only --rail-pressure-bar overrides "
                                 f"the table")
    if a.inputs:
        bad = given("speed_rpm", "imv_current_A", "imv_area_percent", "injection_time_ms", "duration_s")
        if bad:
            raise ParameterError(f"{', '.join(map(flag, bad))} with --inputs: the inputs file sets them over time")
    if a.model == "mean-value" or a.inputs:
        bad = given(*CYCLE_RUN)
        if bad:
            raise ParameterError(f"{', '.join(map(flag, bad))}: cycle-model points and tables only (a "
                                 f"{'time-varying run' if a.inputs else 'mean-value run'} is set by "
                                 f"{'the inputs file and --save-dt-s' if a.inputs else '--duration-s and --save-dt-s'})")
    for k, v in CYCLE_RUN.items():
        if getattr(a, k, None) is None:
            setattr(a, k, v)
    if a.model == "cycle" and not a.inputs:  # before the run's "simulating ..." line
        from cyclerail.simulation import _validate_run

        _validate_run(a.revolutions, a.warmup_revolutions, a.save_step_deg)
    if a.inputs:
        from cyclerail.inputs import read_inputs_csv

        # the file's errors before any output; the run takes this schedule (read once)
        a.inputs_schedule = read_inputs_csv(a.inputs, fuel_temperature_C=a.fuel_temperature_C)


def table_row(row: dict, rail_pressure_bar: float | None) -> dict:
    """A ``--points`` row for ``summary.csv``: its columns as read, except a ``rail_pressure_bar``
    that ``--rail-pressure-bar`` overrode, which shows the value the point ran with."""
    row = dict(row)
    if rail_pressure_bar is not None and "rail_pressure_bar" in row:
        row["rail_pressure_bar"] = f"{rail_pressure_bar:g}"
    return row


def points_summary_rows(res, rows: list[dict], ops, rail_pressure_bar: float | None,
                        imv_source: str | None = None) -> list[dict]:
    """The ``summary.csv`` rows of a ``--points`` run (either model): each input row
    (:func:`table_row`), the point's summary numbers and its ``status``
    (:func:`cyclerail.simulation.point_status`); a number that does not exist (a failed point's, or
    ``mdv_trip_time_s`` where the MDV did not trip) is an empty cell. Prints a warning for every
    row whose solve failed or whose MDV tripped. An input column named like an output column (a
    summary.csv read back as the table) is kept as ``input_<name>``, not overwritten."""
    from cyclerail.meanvalue import mdv_warning

    by_area = np.asarray(ops.imv_by_area) > 0.5
    fixed = np.broadcast_to(np.asarray(res.fixed_rail, dtype=bool), (len(rows),))
    out = []
    kept: dict[str, str] = {}  # input column -> the name it is kept under (the same in every row)
    for i, row in enumerate(rows):
        row = table_row(row, rail_pressure_bar)
        st = res.status[i]
        numbers = res.point(i).summary_row()
        kept = {k: _free_name(k, row, numbers) for k in row if k in numbers or k == "status"}
        row = {kept.get(k, k): v for k, v in row.items()}
        row.update({k: (f"{v:.6g}" if np.isfinite(v) else "") for k, v in numbers.items()})
        row["status"] = st
        trip = float(res.summary["mdv_trip_time_s"][i])
        if st.startswith("failed"):
            print(f"  WARNING: row {i + 1} ({res.points[i]}): {st}", flush=True)
        elif np.isfinite(trip):
            print("  " + mdv_warning(res.params_name, trip, bool(by_area[i]), where=f"row {i + 1}: ",
                                     fixed_rail=bool(fixed[i]), imv_source=imv_source), flush=True)
        out.append(row)
    if kept:
        print(f"  note: input column(s) {', '.join(kept)} are named like output columns; kept as "
              f"{', '.join(kept.values())}", flush=True)
    return out


def _free_name(k: str, row: dict, numbers: dict) -> str:
    """``input_<k>`` (``input_input_<k>``, … where that is taken too): the name an input column that
    clashes with an output column is kept under."""
    name = f"input_{k}"
    while name in row or name in numbers:
        name = f"input_{name}"
    return name


def raise_if_points_failed(res) -> None:
    """After a ``--points`` run has written its outputs: exit status 3 (a solver failure) if any
    point's solve failed, naming the rows."""
    if res.failed:
        from cyclerail.simulation import SimulationError

        raise SimulationError(f"{len(res.failed)} of {len(res.points)} points failed (their rows in summary.csv "
                              f"have status 'failed: ...' and no numbers); the other rows are written: "
                              + "; ".join(f"row {i + 1} ({res.points[i]}): {res.status[i]}" for i in res.failed))


def _versions() -> dict:
    import diffrax
    import equinox
    import jax

    from cyclerail import __version__

    return {"cyclerail": __version__, "jax": jax.__version__, "diffrax": diffrax.__version__,
            "equinox": equinox.__version__, "python": sys.version.split()[0], "platform": platform.platform()}


def _enable_compilation_cache() -> None:
    """JAX's persistent compilation cache in ``~/.cache/cyclerail/jax`` (or where
    ``JAX_COMPILATION_CACHE_DIR`` points), so that a second ``cyclerail simulate`` of the same
    program loads it instead of compiling it again (see :func:`cacheable_checks`)."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR") is not None:
        return  # jax reads it (and JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS) itself
    cache = Path.home() / ".cache" / "cyclerail" / "jax"
    cache.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@contextlib.contextmanager
def cacheable_checks():
    """While tracing inside this block, equinox's runtime checks run in its ``"nan"`` mode, so the
    programs have no host callbacks and JAX's persistent cache stores them (it refuses programs
    with host callbacks). Restored on exit; a no-op when ``EQX_ON_ERROR`` is set.

    The checks concerned are diffrax's at the start of every solve (``dt0`` against the span,
    ``SaveAt(ts)`` increasing and inside it): host callbacks whenever the span is traced (it
    depends on the speed). The drivers construct those inputs valid, and every solve runs with
    ``throw=False`` and checks its result code, so a failure is still reported — as the solve's
    non-finite result rather than diffrax's message. Measured 2026-12-12 (2-core Xeon,
    ``python -m benchmarks --cases compile``): the one-point program loads in ~1 s instead of
    compiling in ~9 s.
    """
    eqx_errors = None
    if "EQX_ON_ERROR" not in os.environ:
        try:
            import equinox._errors as eqx_errors  # the module-level default that error_if reads
        except ImportError:  # pragma: no cover - another equinox layout: the cache just misses
            pass
    old = getattr(eqx_errors, "EQX_ON_ERROR", None)
    if old == "raise":
        eqx_errors.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        if old == "raise":
            eqx_errors.EQX_ON_ERROR = old


def cmd_simulate(a) -> int:
    """``cyclerail simulate``: with JAX's persistent compilation cache (see :func:`cacheable_checks`)."""
    _enable_compilation_cache()
    with cacheable_checks():
        return _simulate(a)


def _simulate(a) -> int:
    from cyclerail import operating, parameters, runtime
    from cyclerail.cli import _parse_sets
    from cyclerail.meanvalue import imv_curve_source
    from cyclerail.simulation import SolverOptions, simulate, simulate_batch

    # one sequential mean-value run: XLA's CPU client with a one-thread pool, before the first
    # computation (cyclerail.runtime: ~1.4x faster long runs; batches keep the default)
    # (before the option check: it reads an --inputs file into JAX arrays, creating the client)
    serial = a.model == "mean-value" and not a.points and runtime.serial_cpu_runtime()
    check_option_combinations(a)
    ps = parameters.load(a.params or parameters.default_set_name(a.model), overrides=_parse_sets(a.set) or None)
    if a.inputs:  # before any output: a column the run would ignore
        from cyclerail.inputs import check_hpv_inputs

        check_hpv_inputs(ps, a.inputs_schedule, str(a.inputs))
    from cyclerail.cli import check_out_dir

    out = check_out_dir(a.out)
    out.mkdir(parents=True, exist_ok=True)
    opts = SolverOptions() if a.rtol is None else SolverOptions(rtol=a.rtol, atol=a.rtol)
    fixed = not a.free_rail
    record = {"parameters": ps.name, "overrides": _parse_sets(a.set), "versions": _versions(),
              "fixed_rail": fixed, "revolutions": a.revolutions, "warmup_revolutions": a.warmup_revolutions,
              "solver": opts.__dict__, "xla_cpu_pool": "one thread" if serial else "default"}
    if a.inputs:  # what the file does not hold: enough to repeat the run
        record.update(inputs=str(a.inputs), initial_rail_pressure_bar=a.rail_pressure_bar,
                      fuel_temperature_C=a.fuel_temperature_C)  # None: the file's column (else 40 C)
        if a.rail_pressure_bar is None:  # the run starts at the file's first row (or the default 1000 bar)
            record["initial_rail_pressure_bar"] = float(np.asarray(a.inputs_schedule.rail_pressure)[0]) / 1e5
    t0 = time.perf_counter()
    if a.model == "mean-value":
        from cyclerail import meanvalue as mv

        res, paths, mv_record = mv.run_mean_value(a, ps, out)
        record.update(mv_record)
        record.pop("solver", None)
        record.pop("revolutions", None)
        record.pop("warmup_revolutions", None)
        paths.append(mv.write_summary_json(res, out / "summary.json", {"run": record}))
        for p in paths:
            print(f"wrote {p}")
        print(f"done in {time.perf_counter() - t0:.1f} s (including compilation)")
        if a.points:
            raise_if_points_failed(res)
        return 0
    if a.inputs:
        from cyclerail.cycle_inputs import simulate_cycle_inputs

        sched = a.inputs_schedule
        print(f"cycle model, {sched.describe()} (free rail) ...", flush=True)
        res = simulate_cycle_inputs(ps, sched, options=opts, save_dt_s=a.save_dt_s,
                                    rail_pressure_bar=a.rail_pressure_bar,
                                    progress=lambda d, tot: print(f"  {d:.2f}/{tot:.2f} s simulated", flush=True))
        record["fixed_rail"] = False
        for k in ("revolutions", "warmup_revolutions"):  # (a point's run length: not used by an --inputs run)
            record.pop(k, None)
        paths = [res.to_csv(out / "traces.csv")]
        if not a.no_plots:
            paths += res.plot(out)
        m = res.means
        print("mean flows over the run (g/s): " + ", ".join(
            f"{k} {m[k]:.3f}" for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "injected", "pilot")))
        stored = m["hpp_inlet"] - m["hpp_delivered"] - m["hpp_leakage"]
        if abs(stored) > 0.005 * max(abs(m["hpp_inlet"]), 1e-9):
            print(f"  (means over the whole run, from its start: no warm-up revolutions; inlet - delivered - "
                  f"leakage = {stored:+.3f} g/s is the fuel the pumping chambers gained (+) or gave up (-) from "
                  f"their initial state, not a mass error)")
        print(f"rail pressure mean/min/max {res.summary['mean_p_rail_bar']:.1f}/{res.summary['min_p_rail_bar']:.1f}/"
              f"{res.summary['max_p_rail_bar']:.1f} bar")
        from cyclerail.meanvalue import print_mdv_warning

        print_mdv_warning(res, by_area=float(np.asarray(sched.imv_by_area)) > 0.5, imv_source=imv_curve_source(ps))
    elif a.points:
        ops, rows = operating.read_points_csv(a.points, rail_pressure_bar=a.rail_pressure_bar)
        n = ops.batch_shape[0]
        print(f"simulating {n} operating points from {a.points} ({'fixed' if fixed else 'free'} rail, "
              f"{a.revolutions} revolutions each) ...", flush=True)
        res = simulate_batch(ps, ops, revolutions=a.revolutions, warmup_revolutions=a.warmup_revolutions,
                             save_step_deg=a.save_step_deg, fixed_rail=fixed, options=opts, on_failure="status",
                             progress=lambda done, total: print(f"  {done}/{total} points", flush=True))
        summary_rows = points_summary_rows(res, rows, ops, a.rail_pressure_bar, imv_curve_source(ps))
        _write_rows(out / "summary.csv", summary_rows)
        _write_batch_traces(out / "traces.csv", res)
        paths = [out / "summary.csv", out / "traces.csv"]
        if not a.no_plots:
            from cyclerail.plots import plot_batch_summary

            paths.append(plot_batch_summary([res.point(i).summary_row() for i in range(n)], out))
    else:
        op = point_from_args(a)
        print(f"simulating {op.describe()} ({'fixed' if fixed else 'free'} rail, {a.revolutions} revolutions) ...",
              flush=True)
        res = simulate(ps, op, revolutions=a.revolutions, warmup_revolutions=a.warmup_revolutions,
                       save_step_deg=a.save_step_deg, fixed_rail=fixed, options=opts)
        paths = [res.to_csv(out / "traces.csv")]
        if not a.no_plots:
            paths += res.plot(out)
        _print_summary(res, by_area=float(op.imv_by_area) > 0.5, imv_source=imv_curve_source(ps))
    wall = time.perf_counter() - t0
    record["wall_time_s"] = wall
    js = out / "summary.json"
    d = res.to_json()
    d["run"] = record
    from cyclerail.simulation import strict_json

    js.write_text(strict_json(d))
    paths.append(js)
    for p in paths:
        print(f"wrote {p}")
    print(f"done in {wall:.1f} s (including compilation)")
    if a.points:
        raise_if_points_failed(res)
    return 0


def _print_summary(res, by_area: bool, imv_source: str | None = None) -> None:
    m, s = res.means, res.summary
    n = int(round(float(np.asarray(res.crank_angle_deg)[-1]) / 360.0))
    print(f"cycle means over revolutions {res.warmup_revolutions + 1}..{n}, after {res.warmup_revolutions} of "
          f"warm-up (g/s):")
    for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "imv", "air_bleed", "venturi", "injected", "pilot",
              "total_flow", "total_return"):
        print(f"  {k:<16} {m[k]:10.4f}")
    if res.fixed_rail:
        print(f"  (into the fixed rail: total_flow - total_return - injected) "
              f"{m['total_flow'] - m['total_return'] - m['injected']:.4f}")
    print(f"  peak chamber pressure {np.max(s['peak_chamber_pressure_bar']):.1f} bar, "
          f"cavitation share {np.max(s['cavitation_share']):.3f}, "
          f"mean pressure before/after IMV {s['mean_p_lp1_bar']:.2f}/{s['mean_p_lp2_bar']:.2f} bar")
    if not res.fixed_rail:
        print(f"  rail pressure mean {s['mean_p_rail_bar']:.1f} bar over those revolutions, final "
              f"{s['final_p_rail_bar']:.1f} bar")
    from cyclerail.meanvalue import print_mdv_warning

    print_mdv_warning(res, by_area, imv_source)


def _write_rows(path: Path, rows: list[dict]) -> None:
    cols = list(rows[0])
    for r in rows[1:]:
        cols += [c for c in r if c not in cols]
    nan = lambda v: isinstance(v, float) and v != v  # noqa: E731  (NaN: an empty cell, as in traces.csv)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows([{k: "" if nan(v) else v for k, v in r.items()} for r in rows])


def _write_batch_traces(path: Path, res) -> None:
    from cyclerail.simulation import csv_cells

    n = len(res.points)
    with open(path, "w", newline="") as fh:
        w = None
        for i in range(n):
            cols = res.point(i).trace_columns()
            if w is None:
                w = csv.writer(fh)
                w.writerow(["point"] + list(cols))
            data = np.column_stack([np.asarray(c, dtype=float) for c in cols.values()])
            w.writerows([[i + 1] + row for row in csv_cells(data)])
