"""``cyclerail stationary`` and ``cyclerail calibrate`` (issue 5).

    cyclerail stationary --points FILE.csv [--model mean-value|cycle] [--params FILE] --out results.csv
    cyclerail calibrate --data ../shared/data/stationary_points_train.csv --model mean-value --out FILE.toml
                        [--resume] [--steps N1 N2] [--cv-folds 5] [--report-dir DIR]

``stationary`` reads any CSV with the columns ``engine_speed_rpm``, ``imv_current_A`` (or
``imv_area_percent``), ``injection_time_ms`` and optional ``fuel_temperature_C`` /
``rail_pressure_bar`` (the latter only as the initial guess), keeps every column, and adds
``predicted_rail_pressure_bar``, ``predicted_total_injected_flow_g_s``,
``predicted_pilot_leakage_flow_g_s``, ``predicted_total_return_flow_g_s``,
``predicted_total_flow_g_s`` and ``status`` (the cycle model also ``predicted_rail_pressure_scatter_bar``:
the standard error from its cycle-to-cycle scatter). ``predicted_pilot_leakage_flow_g_s`` is what
the measured column is, the injectors' return-line flow: pilot (control) flow plus static injector
leakage (``stationary.injector_return``). Without ``--params`` the shipped calibrated set of
the chosen model is used (:data:`DEFAULT_PARAMS`).
"""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

from cyclerail.parameters import DEFAULT_SETS

# shipped calibrated parameter set per model (README: one set per model where the calibrations differ),
# the same for every command: cyclerail.parameters.DEFAULT_SETS. The mean-value set was calibrated with
# the thesis' linear HPP leakage (2.42), whose coefficients live in the sidecar NAME.leakage.json next to
# the TOML; the cycle model has the physical leakage only, and uses its own calibration
# (fitting/cycle_calibration.py: space mapping, started from the mean-value model's physical-leakage
# set xpi_calibrated).
DEFAULT_PARAMS = DEFAULT_SETS

# the cycle model's options of `cyclerail stationary` and their defaults (rejected with the mean-value model)
CYCLE_ONLY = {"revolutions": 4, "max_runs": 6, "precision_percent": 2.0, "solver": "ros34pw2"}

OUT_COLUMNS = ("predicted_rail_pressure_bar", "predicted_total_injected_flow_g_s", "predicted_pilot_leakage_flow_g_s",
               "predicted_total_return_flow_g_s", "predicted_total_flow_g_s", "status")


def has_estimate(model: str, status: str) -> bool:
    """:func:`cyclerail.stationary.has_estimate` (imported on use: the CLI's parser stays light)."""
    from cyclerail.stationary import has_estimate as rule

    return rule(model, status)


def _progress_line(done, total, t0, what="points"):
    sys.stdout.write(f"\r  {done}/{total} {what} done  ({time.perf_counter() - t0:.1f} s)")
    sys.stdout.flush()
    if done >= total:
        sys.stdout.write("\n")


def _load_params(name):
    from cyclerail.parameters import load

    return load(name)


def cmd_stationary(a) -> int:
    from cyclerail import stationary as st
    from cyclerail.operating import read_points_csv

    given = [k for k in CYCLE_ONLY if getattr(a, k) is not None]
    if a.model == "mean-value" and given:
        print(f"error: {', '.join('--' + k.replace('_', '-') for k in given)}: cycle model only (--model cycle); "
              "the mean-value model's stationary point is one Newton solve", file=sys.stderr)
        return 2
    for k, v in CYCLE_ONLY.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    from cyclerail.cli import check_out_file

    out = check_out_file(a.out)  # before any solve: a result that cannot be written is lost
    if a.model == "cycle" and (a.revolutions < 4 or a.revolutions % 2 or a.revolutions > 400):
        print(f"error: --revolutions: an even integer in [4, 400], got {a.revolutions}", file=sys.stderr)
        return 2
    if a.model == "cycle" and not 3 <= a.max_runs <= 50:
        print(f"error: --max-runs: an integer in [3, 50], got {a.max_runs}", file=sys.stderr)
        return 2
    if a.model == "cycle" and not 0.01 <= a.precision_percent <= 50:
        print(f"error: --precision-percent: in [0.01, 50], got {a.precision_percent}", file=sys.stderr)
        return 2
    from cyclerail.cli import _load_params as _load_with_sets, _parse_sets

    ps = _load_with_sets(a.params or DEFAULT_PARAMS[a.model], a.set)
    ops, rows = read_points_csv(a.points, required=("injection_time_ms",), may_be_empty=("rail_pressure_bar",))
    out_cols = OUT_COLUMNS
    if a.model == "cycle":  # the stationary pressure's standard error from the cycle-to-cycle scatter
        out_cols = OUT_COLUMNS[:1] + ("predicted_rail_pressure_scatter_bar",) + OUT_COLUMNS[1:]
    clash = [c for c in out_cols if c in rows[0]]
    if clash:
        print(f"error: {a.points}: has the column(s) {', '.join(clash)}, which the output adds; rename them "
              f"(an earlier stationary output given back as --points, e.g.)", file=sys.stderr)
        return 2
    n = len(rows)
    print(f"{a.model} stationary points: {n} rows from {a.points}, parameters {ps.name}", flush=True)
    t0 = time.perf_counter()
    prog = (lambda d, t: _progress_line(d, t, t0)) if not a.quiet else None
    if a.model == "mean-value":
        from cyclerail import meanvalue as mv

        # the leakage the set was calibrated with; (2.42) coefficients from its NAME.leakage.json
        opts = mv.MeanValueOptions(leakage=mv.preferred_leakage(ps))
        if ps.linear_leakage is not None:
            print(f"  HPP leakage: thesis (2.42) linear fit ({ps.linear_leakage['source']})", flush=True)
        note = mv.unused_leakage_overrides(_parse_sets(a.set), opts.leakage,
                                           "a set calibrated with it: --params xpi_calibrated")
        if note:
            print(note, file=sys.stderr)
        res = st.mean_value_stationary(ps, ops, opts=opts, progress=prog)
    else:
        from cyclerail import simulation as sim

        solver = st.cycle_stationary_solver() if a.solver == "ros34pw2" else sim.SolverOptions()
        print(f"  cycle-model solver: {solver.solver}, rtol = atol = {solver.rtol:g}", flush=True)
        res = st.cycle_stationary(ps, ops, revolutions=a.revolutions, max_iter=a.max_runs,
                                  precision=a.precision_percent / 100, progress=prog, options=solver)
    wall = time.perf_counter() - t0
    out_rows = []
    for i, row in enumerate(rows):
        r = dict(row)
        vals = res.row(i)
        keep = has_estimate(a.model, res.status[i])
        for k in out_cols:
            v = vals[k]
            r[k] = v if isinstance(v, str) else (f"{v:.6g}" if keep else "")
        out_rows.append(r)
    out.parent.mkdir(parents=True, exist_ok=True)
    cols = list(rows[0]) + list(out_cols)
    with open(out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(out_rows)
    n_ok = sum(s == "converged" for s in res.status)
    print(f"wrote {out}: {n_ok}/{n} converged, {wall:.1f} s")
    for i, s in enumerate(res.status):
        if s != "converged":
            print(f"  row {i + 1}: {s}")
    if any(s.startswith("failed: diffrax") for s in res.status):
        return 3  # a solver failure (as simulate's), the other rows written
    return 0 if n_ok == n else 1


def _check_calibrate_options(a) -> None:
    """The options of ``calibrate`` (numbers, the cycle model's options with the mean-value model,
    the output paths), checked before any data is read or program compiled."""
    from cyclerail.parameters import ParameterError

    bad = []
    if any(n < 0 for n in a.steps) or sum(a.steps) == 0:
        bad.append(f"--steps N_EQ N_OUT: integers >= 0, not both 0, got {a.steps[0]} {a.steps[1]}")
    if a.lr is not None and not a.lr > 0:
        bad.append(f"--lr: > 0, got {a.lr:g}")
    if a.checkpoint_every < 1:
        bad.append(f"--checkpoint-every: an integer >= 1, got {a.checkpoint_every}")
    if a.cv_folds is not None and (a.cv_folds < 0 or a.cv_folds == 1):
        bad.append(f"--cv-folds: 0 (none) or an integer >= 2, got {a.cv_folds}")
    for opt, v in (("--imv-smoothness", a.imv_smoothness), ("--scalar-prior", a.scalar_prior)):
        if v is not None and not v >= 0:
            bad.append(f"{opt}: >= 0, got {v:g}")
    given = [o for o, v in (("--sm-iterations", a.sm_iterations), ("--sm-steps", a.sm_steps),
                            ("--revolutions", a.revolutions), ("--verify", a.verify or None)) if v is not None]
    if a.model == "mean-value" and given:
        bad.append(f"{', '.join(given)}: cycle model only (--model cycle)")
    for k, v in CALIBRATE_CYCLE_DEFAULTS.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    if a.sm_iterations < 1 or a.sm_steps < 1:
        bad.append(f"--sm-iterations / --sm-steps: integers >= 1, got {a.sm_iterations} / {a.sm_steps}")
    if bad:
        raise ParameterError("calibrate: " + "; ".join(bad))
    from cyclerail.cli import check_out_dir, check_out_file

    out = check_out_file(a.out)  # before the fit: a result that cannot be written is lost
    check_out_dir(a.report_dir if a.report_dir else out.parent / (out.stem + "_report"), "--report-dir")
    if a.checkpoint:
        check_out_file(a.checkpoint + ".ckpt.json", "--checkpoint")


CALIBRATE_CYCLE_DEFAULTS = {"sm_iterations": 3, "sm_steps": 150, "revolutions": 4}  # (None: not given)


def cmd_calibrate(a) -> int:
    from cyclerail.fitting import calibrate as C

    _check_calibrate_options(a)
    if a.model == "cycle":
        return _calibrate_cycle(a)
    a.leakage = a.leakage or "linear"
    a.lr = 0.04 if a.lr is None else a.lr
    a.cv_folds = 5 if a.cv_folds is None else a.cv_folds
    base = _load_params(a.base or "xpi_default")
    C.base_reference(a.base or "xpi_default", Path(a.out))  # the written set must name its base: checked before the fit
    data = C.load_data(a.data)
    if a.cv_folds > data.n:
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"calibrate: --cv-folds: 0 (none) or an integer in [2, {data.n}] (the points of "
                             f"{a.data}), got {a.cv_folds}")
    smooth = C.IMV_SMOOTHNESS_DEFAULT if a.imv_smoothness is None else a.imv_smoothness
    cal = C.Calibration(base, leakage=a.leakage, icv_chamber=a.icv_chamber, imv_smoothness=smooth,
                        scalar_prior=a.scalar_prior)
    out = Path(a.out)
    report = Path(a.report_dir) if a.report_dir else out.parent / (out.stem + "_report")
    print(f"calibrating the {a.model} model on {data.n} points of {a.data} (base {base.name}), "
          f"steps {a.steps[0]} equation-error + {a.steps[1]} output-error, IMV smoothness prior weight "
          f"{cal.imv_smoothness:g}, scalar prior weight {cal.scalar_prior:g}", flush=True)
    ck = Path(a.checkpoint) if a.checkpoint else out.parent / out.stem
    try:
        res = C.calibrate(data, base, steps=tuple(a.steps), lr=a.lr, checkpoint=ck,
                          checkpoint_every=a.checkpoint_every, resume=a.resume, cal=cal)
    except KeyboardInterrupt:
        print(f"\ninterrupted: the fit's last checkpoint is {ck}.ckpt.json (written every {a.checkpoint_every} "
              f"steps); run the same command with --resume to continue from it", file=sys.stderr)
        return 130
    print(f"final loss {res.final_loss:.5g}" + (f" (data {res.final_loss - res.final_penalty:.5g} + priors "
          f"{res.final_penalty:.4g})" if res.final_penalty else "") + f" ({res.wall_s:.1f} s)")
    C.write_toml(res, out)
    print(f"wrote {out}")
    if res.linear_leakage is not None:
        print(f"wrote {C.leakage_sidecar(out)}")
    pred = C.predict(res.parameter_set, data, opts=cal.options, linear_leakage=res.linear_leakage)
    err = C.errors_table(pred, data)
    _print_table(data, pred, err, "training points (fitted)")
    cv = None
    if a.cv_folds and a.cv_folds > 1:
        print(f"{a.cv_folds}-fold cross-validation ...", flush=True)
        cv = C.cross_validate(data, base, k=a.cv_folds, steps=tuple(a.steps), lr=a.lr, cal=cal)
        cv_err = C.errors_table(cv["pred"], data)
        _print_table(data, cv["pred"], cv_err, f"{a.cv_folds}-fold cross-validation (held-out predictions)")
    paths = C.report_plots(data, pred, report, cv)
    from cyclerail.fitting import consistency

    import dataclasses

    fitted = dataclasses.replace(res.parameter_set, name=f"{out.name} (fitted)")  # not its base set's name
    paths.append(consistency.imv_area_plot(fitted, data, report))
    for p in paths:
        print(f"wrote {p}")
    summary = {k: (v["max_abs_percent"], v["median_abs_percent"]) for k, v in err.items()}
    ok = summary["rail_pressure_bar"][0] <= 5 and summary["rail_pressure_bar"][1] <= 2 and \
        summary["total_injected_flow_g_s"][0] <= 3 and err["rail_pressure_bar"]["n_solved"] == data.n
    print("goals (training): rail max <= 5 %, median <= 2 %, injected max <= 3 %: " + ("met" if ok else "NOT met"))
    ib = consistency.injector_law_bound(data)
    if ib["percent"] > 0:
        print(f"data bound (fitting/consistency.py): a speed-independent injector law, non-decreasing in injection "
              f"time and rail pressure (the mean-value model's, thesis (2.43)), misses the injected flow of case "
              f"{ib['cases'][0]} or {ib['cases'][1]} by >= {ib['percent']:.2f} %")
    if cv is not None:
        ce = cv_err["rail_pressure_bar"]
        cmax, solved = ce["max_abs_percent"], ce["n_solved"]
        print(f"goal (cross-validation): rail max <= 7 %: {'met' if cmax <= 7 and solved == data.n else 'NOT met'} "
              f"({cmax:.2f} % over the {solved} of {data.n} held-out points with a stationary point)")
    return 0


def _calibrate_cycle(a) -> int:
    """``cyclerail calibrate --model cycle``: space mapping on the mean-value model
    (:mod:`cyclerail.fitting.cycle_calibration`)."""
    from cyclerail.fitting import calibrate as C
    from cyclerail.fitting import cycle_calibration as CC

    if a.leakage == "linear":
        print("error: --leakage linear: the cycle model has the physical HPP leakage (2.33)-(2.41) only", file=sys.stderr)
        return 2
    if a.cv_folds and a.cv_folds > 1:
        print(f"error: --cv-folds {a.cv_folds} with --model cycle: a cross-validation repeats the whole calibration per "
              f"fold (k x ~15 min); run it on the mean-value model (--model mean-value --leakage physical)", file=sys.stderr)
        return 2
    if a.icv_chamber != "vapor":
        print("error: --icv-chamber with --model cycle: the cycle model has its own ICV dynamics; the option "
              "chooses the mean-value model's law", file=sys.stderr)
        return 2
    if a.revolutions < 3:
        print(f"error: --revolutions {a.revolutions}: at least 3 with --model cycle (2 warm-up revolutions, then the "
              f"cycle means)", file=sys.stderr)
        return 2
    base = _load_params(a.base or "xpi_calibrated")
    C.base_reference(a.base or "xpi_calibrated", Path(a.out))  # checked before the fit (see cmd_calibrate)
    data = C.load_data(a.data)
    smooth = C.IMV_SMOOTHNESS_DEFAULT if a.imv_smoothness is None else a.imv_smoothness
    cal = C.Calibration(base, leakage="physical", imv_smoothness=smooth, scalar_prior=a.scalar_prior)
    out = Path(a.out)
    report = Path(a.report_dir) if a.report_dir else out.parent / (out.stem + "_report")
    ck = Path(a.checkpoint) if a.checkpoint else out.parent / out.stem
    print(f"calibrating the cycle model on {data.n} points of {a.data} (base {base.name}) by space mapping on the "
          f"mean-value model: {a.sm_iterations} iteration(s) of a fixed-rail cycle batch ({a.revolutions} revolutions) "
          f"and a {a.sm_steps}-step surrogate fit", flush=True)
    res = CC.calibrate_cycle(data, base, iterations=a.sm_iterations, steps=a.sm_steps, lr=0.02 if a.lr is None else a.lr,
                             revolutions=a.revolutions, cal=cal, checkpoint=ck, resume=a.resume, verify=a.verify)
    losses = ", ".join(f"{r['fine_loss']:.4g}" for r in res.iterations)
    print(f"fine (cycle-model) loss per evaluation: {losses}; chosen: evaluation {res.best} "
          f"({res.wall_s:.0f} s in all)")
    C.write_toml(res.calibration, out,
                 extra_comment=(f"cycle model calibrated by space mapping on the mean-value model "
                                f"(fitting/cycle_calibration.py): {a.sm_iterations} iteration(s), {a.sm_steps} surrogate "
                                f"steps each, {a.revolutions} revolutions per fixed-rail batch; final loss = the cycle "
                                f"model's equation-error loss at the measured rail pressures\n"
                                f"fine loss per evaluation: {losses}; chosen evaluation {res.best}"))
    print(f"wrote {out}")
    pred, err = res.fine["pred"], res.fine["errors"]
    _print_table(data, pred, err, "training points, cycle model at the measured rail pressure (rail pressure: the "
                                  "pressure its balance implies to first order)")
    paths = C.report_plots(data, pred, report, None, title=" (cycle model, equation error)")
    if res.verify is not None:
        _print_table(data, res.verify["pred"], res.verify["errors"], "training points, cycle model, free-rail "
                                                                     "stationary solve")
        paths += C.report_plots(data, res.verify["pred"], report / "verify", None, title=" (cycle model, stationary)")
        err = res.verify["errors"]
    for p_ in paths:
        print(f"wrote {p_}")
    e = err["rail_pressure_bar"]
    ok = (e["max_abs_percent"] <= 5 and e["median_abs_percent"] <= 2 and err["total_injected_flow_g_s"]["max_abs_percent"] <= 3
          and e["n_solved"] == data.n)  # (the max and median cover the solved points only)
    print("goals (training): rail max <= 5 %, median <= 2 %, injected max <= 3 %: " + ("met" if ok else "NOT met"))
    return 0


def _print_table(data, pred, err, title):
    print(f"\n{title}: errors in % of the measured value")
    hdr = f"{'case':>5} {'rpm':>5} {'I/A':>5} {'ET/ms':>6} | {'p meas':>7} {'p pred':>7} {'err%':>6} | " \
          f"{'inj':>6} {'err%':>6} | {'pilot':>6} {'err%':>6} | {'return':>6} {'err%':>6} | {'total':>6} {'err%':>6}"
    print(hdr)
    for i, r in enumerate(data.rows):
        e = lambda k: err[k]["rel_percent"][i]  # noqa: E731
        print(f"{r.get('case', i + 1):>5} {r['engine_speed_rpm']:>5} {r['imv_current_A']:>5} {r['injection_time_ms']:>6} | "
              f"{data.targets['rail_pressure_bar'][i]:7.0f} {pred['rail_pressure_bar'][i]:7.0f} {e('rail_pressure_bar'):6.2f} | "
              f"{pred['total_injected_flow_g_s'][i]:6.2f} {e('total_injected_flow_g_s'):6.1f} | "
              f"{pred['pilot_leakage_flow_g_s'][i]:6.2f} {e('pilot_leakage_flow_g_s'):6.1f} | "
              f"{pred['total_return_flow_g_s'][i]:6.2f} {e('total_return_flow_g_s'):6.1f} | "
              f"{pred['total_flow_g_s'][i]:6.2f} {e('total_flow_g_s'):6.1f}")
    n_ok = err["rail_pressure_bar"]["n_solved"]
    over = "" if n_ok == len(data.rows) else f" (over the {n_ok} of {len(data.rows)} points with a stationary point)"
    print(f"  max |err| %{over}: " + ", ".join(f"{k} {v['max_abs_percent']:.2f}" for k, v in err.items()))
    print("  median |err| %: " + ", ".join(f"{k} {v['median_abs_percent']:.2f}" for k, v in err.items()))
    bad = [f"case {data.rows[i].get('case', i + 1)}: {s}" for i, s in enumerate(pred.get("status", [])) if s != "converged"]
    for b in bad:
        print("  " + b)


def add_stationary_parser(sub) -> None:
    p = sub.add_parser("stationary", help="stationary rail pressure and flows for a table of operating points",
                       epilog="exit status: 0 every row converged; 1 some rows have no stationary point (their "
                              "status column says why; the other rows are written); 2 bad input; 3 a solve failed")
    p.add_argument("--points", required=True, help="CSV: engine_speed_rpm, imv_current_A (or imv_area_percent), "
                   "injection_time_ms[, fuel_temperature_C, rail_pressure_bar as initial guess]; other columns pass through")
    p.add_argument("--model", choices=("mean-value", "cycle"), default="mean-value",
                   help="mean-value model (default: a Newton root find, seconds) or the cycle model (a root find "
                        "over fixed-rail cycle runs, minutes)")
    p.add_argument("--params", default=None, help="parameter set name or TOML (default: the model's shipped "
                   "calibration, " + ", ".join(f"{v} for the {k} model" for k, v in DEFAULT_PARAMS.items()) + ")")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="parameter override, e.g. rail.volume_cm3=40")
    p.add_argument("--out", required=True, help="output CSV")
    p.add_argument("--revolutions", type=int, default=None,
                   help="--model cycle: revolutions per fixed-rail run (even, >= 4; default 4 = two 720° cycles); "
                        "more cycles per run average the starved pump's cycle-to-cycle scatter down")
    p.add_argument("--max-runs", type=int, default=None,
                   help="--model cycle: fixed-rail runs per point at most (>= 3; default 6)")
    p.add_argument("--precision-percent", type=float, default=None,
                   help="--model cycle: converged when the 95 %% confidence half-width of the rail pressure "
                        "(cycle-to-cycle scatter) is within this percentage (default 2)")
    p.add_argument("--solver", choices=("ros34pw2", "fast_tsit5"), default=None,
                   help="--model cycle: the fixed-rail runs' ODE solver: the linearly implicit Ros34PW2 at 1e-4 "
                        "(default; 1.1-3.9x faster at the same cycle means) or the explicit FastTsit5 at 1e-6 "
                        "(the simulate default)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_stationary)


def add_calibrate_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="fit the unmeasured parameters to stationary test-cell points")
    p.add_argument("--data", required=True, help="measured table (columns of stationary_points_train.csv)")
    p.add_argument("--model", choices=("mean-value", "cycle"), default="mean-value",
                   help="the model to calibrate (default %(default)s; cycle: space mapping on the mean-value model)")
    p.add_argument("--out", required=True, help="parameter-set TOML to write (base = --base + fitted keys)")
    p.add_argument("--base", default=None, help="base parameter set (default xpi_default; with --model cycle "
                   "xpi_calibrated, the mean-value model's physical-leakage calibration, where the space mapping starts)")
    p.add_argument("--leakage", choices=("physical", "linear"), default=None,
                   help="HPP leakage of the mean-value model: the thesis' linear fit (2.42), fitted too (default; "
                        "coefficients written to OUT.leakage.json), or the physical (2.33)-(2.41) with the fitted "
                        "clearance (--model cycle: physical only)")
    p.add_argument("--steps", type=int, nargs=2, default=(200, 600), metavar=("N_EQ", "N_OUT"),
                   help="Adam steps of the equation-error and output-error phases (default 200 600; mean-value "
                        "model; with --model cycle see --sm-steps)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (on the unconstrained parameters; "
                   "default 0.04, with --model cycle 0.02 for the warm-started surrogate fits)")
    p.add_argument("--checkpoint-every", type=int, default=25, help="write a checkpoint every N steps (default %(default)s)")
    p.add_argument("--checkpoint", default=None, help="checkpoint path prefix (default: next to --out, "
                   "OUT.ckpt.eqx / OUT.ckpt.json)")
    p.add_argument("--resume", action="store_true", help="resume from the checkpoint (--checkpoint or next to --out)")
    p.add_argument("--icv-chamber", choices=("vapor", "cambox"), default="vapor",
                   help="mean-value ICV of a starved pump: choked at the vapor pressure (thesis, default) or "
                        "filling at the cam-box pressure (floating plungers), MeanValueOptions.icv_chamber")
    p.add_argument("--imv-smoothness", type=float, default=None, metavar="W",
                   help="weight of the IMV-curve smoothness prior (second differences of ln area over current, "
                        "fitting/calibrate.py; default 0: off)")
    p.add_argument("--scalar-prior", type=float, default=0.0, metavar="W",
                   help="weight of the prior pulling the fitted scalars toward the base set (factor 2 / quarter "
                        "of the bounds, 1 sigma; default 0: off)")
    p.add_argument("--cv-folds", type=int, default=None, help="k of the k-fold cross-validation (0: none; default 5, "
                   "with --model cycle 0)")
    p.add_argument("--sm-iterations", type=int, default=None, help="--model cycle: space-mapping iterations (each a "
                   "fixed-rail cycle batch and a surrogate fit; fitting/cycle_calibration.py; default 3)")
    p.add_argument("--sm-steps", type=int, default=None, help="--model cycle: Adam steps of each surrogate fit (default 150)")
    p.add_argument("--revolutions", type=int, default=None, help="--model cycle: revolutions of each fixed-rail cycle "
                   "batch (2 of them warm-up; default 4)")
    p.add_argument("--verify", action="store_true", help="--model cycle: also solve the result's free-rail stationary "
                   "points with the cycle model (~80 s per point on 2 cores)")
    p.add_argument("--report-dir", default=None, help="folder of the PNG report (default OUT_report/)")
    p.set_defaults(func=cmd_calibrate)
