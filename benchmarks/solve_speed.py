"""Cases 5 and 6: stationary solves of the 41 points and one calibration step.

5. ``cyclerail.stationary.mean_value_stationary(params, ops)`` and
   ``cyclerail.stationary.cycle_stationary(params, ops)`` on the 41-point table
   (:func:`benchmarks.cycle_speed.batch_points`; the rows' rail pressures are initial guesses,
   the rail is free) with the sets ``cyclerail stationary`` uses by default
   (:data:`cyclerail.stationary_cli.DEFAULT_PARAMS`: ``xpi_calibrated_linear`` with its linear
   leakage, ``xpi_calibrated_cycle``), not the suite's ``--params``. With the uncalibrated
   ``xpi_default`` only 9 of the 41 points have a stationary point below 3000 bar, so the rows
   timed mostly solves that end in "no stationary point" (until session 13, 2026-12-13). Wall s
   for the table, s per point, converged count and the count without a stationary point. The cycle-model solve
   runs several batched multi-revolution simulations per point (minutes per point on a 2-core
   CPU); ``--cycle-stationary-points K`` takes the first K points of :data:`ORDER` instead
   (the row says how many). Timed once (first call = the figure; it includes compilation).
6. ``cyclerail.fitting.calibrate``: ``value_and_grad_fn(Calibration(params))`` evaluated at
   ``Calibration.theta0()`` on the 31 training points (``load_data``), once per phase (phase 1,
   equation error, ``fixed = 1``; phase 2, output error, ``fixed = 0``: the same compiled
   program, ``fixed`` is traced): the cost of one optimizer step (the optax update itself is
   negligible next to it); the row records the loss and whether every gradient leaf is finite.

Where a function is missing or raises ``NotImplementedError`` the row says "not available: ...";
nothing is estimated.
"""

from __future__ import annotations

import numpy as np

import cyclerail  # noqa: F401

from benchmarks.common import TRAIN_CSV, failed, measure, row, unavailable


def _import(modname: str, attr: str):
    import importlib

    try:
        mod = importlib.import_module(modname)
    except ImportError as exc:
        return None, f"module {modname} not importable ({exc})"
    fn = getattr(mod, attr, None)
    if fn is None:
        return None, f"{modname}.{attr} does not exist"
    return fn, None


# order in which --cycle-stationary-points takes points: the mid-envelope synthetic rows first
ORDER = (36, 37, 33, 34, 35, 38, 39, 40, 31, 32) + tuple(range(31))


def case_stationary(ctx) -> list[dict]:
    import jax

    from benchmarks.cycle_speed import batch_points

    try:
        ops, rows = batch_points(4 if ctx.quick else None)
    except Exception as exc:
        return [unavailable("stationary_mv", 5, "stationary solve, 41 points", str(exc))]
    import cyclerail as cr
    from cyclerail import meanvalue as mv
    from cyclerail.stationary_cli import DEFAULT_PARAMS

    out = []
    for cid, model, attr in (("stationary_mv", "mean-value", "mean_value_stationary"),
                             ("stationary_cycle", "cycle", "cycle_stationary")):
        ps = cr.load_params(DEFAULT_PARAMS[model])
        kw = {"opts": mv.MeanValueOptions(leakage=mv.preferred_leakage(ps))} if model == "mean-value" else {}
        pts, sub = ops, rows
        k = ctx.cycle_stationary_points if model == "cycle" else None
        if k is not None and k < len(rows):  # first k of the mid-envelope order (costly: minutes per point)
            order = [i for i in ORDER if i < len(rows)][:k]
            pts, sub = jax.tree.map(lambda a: a[np.array(order)], ops), [rows[i] for i in order]
        n = len(sub)
        label = f"stationary solve, {model} model, {n} points (free rail), {ps.name}, cyclerail.stationary.{attr}"
        ctx.progress(f"  {label}")
        fn, why = _import("cyclerail.stationary", attr)
        if fn is None:
            out.append(unavailable(cid, 5, label, why))
            continue
        try:
            with ctx.progress.heartbeat(attr):
                m = measure(lambda: fn(ps, pts, **kw), ctx.batch_repeats)
        except NotImplementedError as exc:
            out.append(unavailable(cid, 5, label, f"cyclerail.stationary.{attr} raises NotImplementedError {exc}".strip()))
            continue
        except Exception as exc:
            out.append(failed(cid, 5, label, exc))
            continue
        res = m.pop("out")
        conv = np.asarray(getattr(res, "converged", np.ones(n, bool)))
        none = sum(str(s_).startswith("no stationary point") for s_ in getattr(res, "status", []))
        out.append(row(cid, 5, label, model=model, points=n, wall_per_point_s=m["wall_s"] / n, params=ps.name,
                       converged=int(conv.sum()), no_stationary_point=int(none), point_rows=sub, **m))
    return out


def case_calibration(ctx) -> list[dict]:
    import jax
    import jax.numpy as jnp

    out = []
    label0 = "calibration step (value + gradient), mean-value stationary model, training points"
    try:
        from cyclerail.fitting import calibrate as cal_mod
    except ImportError as exc:
        return [unavailable("calibration_mv", 6, label0, f"cyclerail.fitting.calibrate not importable ({exc})")]
    missing = [a for a in ("load_data", "Calibration", "value_and_grad_fn") if not hasattr(cal_mod, a)]
    if missing:
        return [unavailable("calibration_mv", 6, label0, f"cyclerail.fitting.calibrate lacks {missing}")]
    if not TRAIN_CSV.exists():
        return [unavailable("calibration_mv", 6, label0, f"training table not found at {TRAIN_CSV}")]
    try:
        data = cal_mod.load_data(TRAIN_CSV)
        if ctx.quick:
            data = data.subset(np.arange(4))
        cal = cal_mod.Calibration(ctx.params)
        vg = cal_mod.value_and_grad_fn(cal)
        theta = cal.theta0()
        targets = {k: jnp.asarray(v) for k, v in data.targets.items()}
        sigma = {k: jnp.asarray(v) for k, v in data.sigma.items()}
        weights = jnp.ones((data.n,))
    except Exception as exc:
        return [failed("calibration_mv", 6, label0, exc)]
    # Phase 2 is posed where phase 1 has brought the parameters (a free-rail stationary point
    # exists at the measured points): at the shipped mean-value calibration. At the uncalibrated
    # default most points have none (rail > 5000 bar) and the implicit gradient's linear solve
    # refuses the diverged roots, which calibrate() handles by taking the equation error instead.
    phase2_set = "xpi_calibrated_linear"
    for cid, phase, fixed in (("calibration_mv_phase1", "phase 1 (equation error)", 1.0),
                              ("calibration_mv_phase2", f"phase 2 (output error, free-rail stationary, at {phase2_set}, "
                                                        "linear leakage)", 0.0)):
        label = f"calibration step (value + gradient), mean-value model, {data.n} training points, {phase}"
        ctx.progress(f"  {label}")
        try:
            if fixed == 0.0:
                from cyclerail.parameters import load as load_set

                cal = cal_mod.Calibration(load_set(phase2_set), leakage="linear")
                vg, theta = cal_mod.value_and_grad_fn(cal), cal.theta0()
            with ctx.progress.heartbeat(phase):
                m = measure(lambda: vg(theta, data.ops, targets, sigma, weights, jnp.asarray(fixed)), ctx.repeats)
            (val, aux), grad = m.pop("out")
            leaves = jax.tree.leaves(grad)
            finite = bool(all(np.all(np.isfinite(np.asarray(g))) for g in leaves)) and bool(np.isfinite(val))
            out.append(row(cid, 6, label, model="mean-value", points=data.n, loss=float(val),
                           n_failed_points=float(aux.get("n_failed", np.nan)) if isinstance(aux, dict) else None,
                           n_parameters=int(sum(np.size(g) for g in leaves)), gradient_finite=finite,
                           **({} if finite else {"status": "failed: non-finite loss or gradient"}), **m))
        except Exception as exc:
            out.append(failed(cid, 6, label, exc))
    out.append(case_calibration_cycle(ctx))
    return out


def case_calibration_cycle(ctx) -> dict:
    """One space-mapping iteration of the cycle-model calibration (fitting/cycle_calibration.py)
    on the training points, timed by part: the fine evaluation (fixed-rail cycle batch at the
    measured pressures, 4 revolutions, compile included: the first of a run pays it), the parameter
    extraction (mean-value secant, its compile included likewise) and one surrogate step
    (value + gradient with the IMV factors, median after the compile). Full mode only."""
    import time as _t

    import jax.numpy as jnp

    cid, label = "calibration_cycle", "calibration of the cycle model: one space-mapping iteration, training points"
    if ctx.quick:
        return unavailable(cid, 6, label, "full mode only (a cycle batch of the training points takes minutes)")
    try:
        from cyclerail.fitting import calibrate as C
        from cyclerail.fitting import cycle_calibration as CC
        from cyclerail.parameters import load as load_set

        data = C.load_data(TRAIN_CSV)
        base = load_set("xpi_calibrated")
        cal = C.Calibration(base, leakage="physical")
        theta = cal.theta0()
        ps = cal.parameter_set(theta)
        ctx.progress(f"  {label}: fine evaluation")
        with ctx.progress.heartbeat("fine"):
            fine = CC.fixed_rail_outputs(ps, data, model="cycle", revolutions=4, warmup_revolutions=2)
        t = _t.perf_counter()
        s, good = CC._extract(ps, data, fine, cal, progress=False)
        t_extract = _t.perf_counter() - t
        vg = C.value_and_grad_fn(cal)
        tg, sg = C._arrays(data)
        sj = jnp.asarray(s)
        with ctx.progress.heartbeat("surrogate step"):
            m = measure(lambda: vg(theta, data.ops, tg, sg, jnp.ones(data.n), jnp.zeros(data.n), imv_scale=sj),
                        ctx.repeats)
        (val, aux), _ = m.pop("out")
        ee = CC.equation_error(data, fine)
        steps = 150
        total = fine["wall_s"] + t_extract + steps * m["wall_s"]
        return row(cid, 6, label, model="cycle", points=data.n, fine_wall_s=fine["wall_s"],
                   extraction_wall_s=t_extract, surrogate_step_s=m["wall_s"], surrogate_compile_s=m["compile_s"],
                   iteration_wall_s=total, fine_loss=ee["loss"], surrogate_loss=float(val),
                   extracted=int(good.sum()), wall_s=total,
                   note=f"fine {fine['wall_s']:.0f} s + extraction {t_extract:.1f} s (both with their compile) + "
                        f"{steps} surrogate steps x {m['wall_s']:.3f} s = {total:.0f} s per iteration (surrogate "
                        f"compile {m['compile_s']:.0f} s once)")
    except Exception as exc:
        return failed(cid, 6, label, exc)
