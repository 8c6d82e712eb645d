"""Calibration of the cycle model by space mapping on the mean-value model (issue 5).

    cyclerail calibrate --data ../shared/data/stationary_points_train.csv --model cycle --out fit.toml

The cycle model costs 15–60 s of wall time per simulated second and point on this CPU (README
"Speed"); a gradient step through it over the 31 training points would cost minutes, and its
free-rail stationary solve ~80 s per point. The mean-value model shares every kernel and
parameter with it and solves a stationary point in ~0.1 s with exact implicit gradients, but it
differs from it where the IMV limits the inlet (README "Cycle model vs mean-value model": the
cycle model takes 7–13 % less inlet flow there). *Space mapping* (Bandler et al., IEEE Trans.
MTT 42 (1994) 2536; Koziel, Bandler & Madsen, IEEE Trans. MTT 54 (2006) 2166) calibrates the
expensive *fine* model (cycle) through a cheap *coarse* one (mean-value) corrected per point so
that it reproduces the fine model where the fine model was last evaluated:

1. *fine evaluation* at parameters θ_k: the cycle model with the rail held at each point's
   measured pressure (fixed-rail batch, ``warmup_revolutions`` into its periodic state, cycle
   means over the rest): rail net inflow ``r_i`` and the measured flows — one batch run;
2. *parameter extraction* (the input map): per point, the IMV area factor ``s_i`` at which the
   mean-value model at θ_k, rail held at the same pressure, has the same rail balance ``r_i``
   (:func:`cyclerail.fitting.consistency.required_imv_area` with ``target_g_s``). The IMV area is
   where the two models differ (the inlet flow), so it is the natural input to map;
3. *surrogate optimization*: the mean-value calibration (:func:`cyclerail.fitting.calibrate.calibrate`,
   output error: free-rail stationary solve, implicit gradients, Adam) of the surrogate whose
   point ``i`` sees ``s_i`` × the fitted curve's area (:func:`cyclerail.fitting.calibrate.scaled_imv_op`),
   warm-started at θ_k, gives θ_{k+1}.

The factors ``s_i`` are a device of the search, not parameters of the result: the written set has
one IMV curve and the same parameter meanings at every point, as the issue demands. Because
the factors are re-extracted at every θ_k, a fixed point θ* of the iteration is where the
corrected surrogate and the cycle model agree (to the extent that ``s_i`` does not depend on the
rail pressure near the measured one), and θ* minimises the surrogate's loss there.

What the fine model is judged by: its *equation error* at the measured pressures — the rail
pressure its balance ``r_i`` implies to first order
(:func:`cyclerail.fitting.calibrate.implied_rail_pressure`, the mean-value calibration's phase 1)
and its flows, in the calibration's loss (:data:`cyclerail.fitting.calibrate.SIGMA`). The result
is the evaluated θ_k with the lowest fine loss (the iteration is not monotone). A free-rail
check of the result with the cycle model's own stationary solver is optional (``verify``; ~80 s
per point).

Fine evaluations dominate the cost: ``iterations + 1`` cycle batches of the 31 points
(``revolutions`` each). The HPP leakage is the physical law (2.33)–(2.41) in both models (the
cycle model has no linear law).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cyclerail.cycle import BAR
from cyclerail.fitting import calibrate as C

__all__ = ["fixed_rail_outputs", "equation_error", "calibrate_cycle", "SpaceMappingResult"]

# per-point IMV factors outside this range are not trusted (the extraction did not find a
# mean-value area that reproduces the fine balance): such a point keeps factor 1
SCALE_RANGE = (0.5, 2.0)


def _held_ops(data):
    """The measured points with the rail held at the measured pressure (Pa)."""
    import equinox as eqx

    return eqx.tree_at(lambda o: o.rail_pressure, data.ops, jnp.asarray(data.targets["rail_pressure_bar"]) * BAR)


def fixed_rail_outputs(ps, data, *, model: str = "cycle", revolutions: int = 4, warmup_revolutions: int = 2,
                       options=None, progress=None) -> dict:
    """One evaluation of a model at the measured points with the rail held at the measured
    pressure: ``balance_g_s`` (rail net inflow, (n,)), ``flows`` (g/s, the names of
    :func:`cyclerail.stationary.flows_from_evaluation`), ``ok`` (finite), ``wall_s``.

    ``model="cycle"``: one fixed-rail batch of the cycle model (:func:`cyclerail.simulation.simulate_batch`,
    ``options`` a :class:`~cyclerail.simulation.SolverOptions`), means over the revolutions after
    ``warmup_revolutions``. ``model="mean-value"``: the mean-value model's fixed-rail stationary
    state (``options`` a :class:`~cyclerail.meanvalue.MeanValueOptions`; a stand-in fine model
    for tests, e.g. with ``icv_chamber="cambox"``).
    """
    from cyclerail import stationary as st

    t0 = time.perf_counter()
    ops = _held_ops(data)
    if model == "cycle":
        from cyclerail import simulation as sim

        res = sim.simulate_batch(ps, ops, revolutions=revolutions, warmup_revolutions=warmup_revolutions,
                                 save_step_deg=2.0, fixed_rail=True, on_failure="status",  # a failed point: not ok
                                 options=sim.SolverOptions() if options is None else options, progress=progress)
        bal, m = st._cycle_rail_balance(res)
        fl = {k: np.asarray(v, dtype=float) for k, v in st.cycle_output_flows(m).items()}
    elif model == "mean-value":
        from cyclerail import meanvalue as mv
        from cyclerail.fitting import consistency

        o = mv.MeanValueOptions(leakage="physical") if options is None else options
        if o.leakage != "physical":
            from cyclerail.parameters import ParameterError

            raise ParameterError("fixed_rail_outputs: the mean-value stand-in takes the physical leakage")
        bal, fl = consistency._mv_balance_fn(st._mv_options(mv._compile_key(o)), False)(ps.params, ops, None)
        fl = {k: np.asarray(v, dtype=float) for k, v in fl.items()}
    else:
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"model: 'cycle' or 'mean-value', got {model!r}")
    bal = np.asarray(bal, dtype=float)
    ok = np.isfinite(bal) & np.all([np.isfinite(fl[k]) for k in C.FLOW_TARGETS], axis=0)
    return dict(balance_g_s=bal, flows=fl, ok=ok, wall_s=time.perf_counter() - t0)


def equation_error(data, out: dict) -> dict:
    """The fine model's fit at the measured points from :func:`fixed_rail_outputs`: predictions
    (file units; the rail pressure the balance implies, :func:`~cyclerail.fitting.calibrate.implied_rail_pressure`),
    ``per_point`` squared scaled errors summed over the targets, ``loss`` (their mean over the
    points that solved, as :func:`cyclerail.fitting.calibrate.make_loss`), ``errors``
    (:func:`~cyclerail.fitting.calibrate.errors_table`)."""
    fl = out["flows"]
    pred = {"rail_pressure_bar": C.implied_rail_pressure(np.asarray(data.targets["rail_pressure_bar"]),
                                                         out["balance_g_s"], fl)}
    for k in C.FLOW_TARGETS:
        pred[k] = np.asarray(fl[k], dtype=float)
    per = sum(((pred[k] - data.targets[k]) / data.sigma[k]) ** 2 for k in C.TARGETS)
    ok = out["ok"] & np.isfinite(per)
    loss = float(np.sum(np.where(ok, per, 0.0)) / max(int(ok.sum()), 1))
    pred["status"] = ["converged" if o else "failed: non-finite fixed-rail cycle means" for o in ok]
    return dict(pred=pred, per_point=per, ok=ok, loss=loss, n_failed=int((~ok).sum()), errors=C.errors_table(pred, data))


@dataclass
class SpaceMappingResult:
    """Result of :func:`calibrate_cycle`. ``calibration`` is a
    :class:`~cyclerail.fitting.calibrate.CalibrationResult` for the chosen θ (``model="cycle"``,
    ``final_loss`` = the fine model's equation-error loss there) — what
    :func:`~cyclerail.fitting.calibrate.write_toml` writes; ``iterations``: one dict per fine
    evaluation (``fine_loss``, ``surrogate_loss`` of the fit that followed, the extracted
    ``imv_scale``, wall times); ``best``: index of the chosen evaluation (0 = the base set);
    ``fine``: :func:`equation_error` at the chosen θ; ``imv_scale``: the factors extracted there
    (ones where no extraction followed the evaluation, as for the last one)."""

    calibration: C.CalibrationResult
    iterations: list
    best: int
    fine: dict
    imv_scale: np.ndarray
    wall_s: float
    verify: dict | None = None


def _extract(ps, data, out, cal, progress):
    """Per-point IMV area factors at which the mean-value model reproduces the fine balance."""
    from cyclerail.fitting import consistency

    r = consistency.required_imv_area(ps, data, model="mean-value", opts=cal.options, target_g_s=out["balance_g_s"],
                                      max_iter=12, tol_g_s=1e-4)
    s = r["area_percent"] / r["curve_percent"]
    good = r["converged"] & out["ok"] & (s >= SCALE_RANGE[0]) & (s <= SCALE_RANGE[1])
    if progress and (~good).any():
        bad = [data.rows[i].get("case", i + 1) for i in np.flatnonzero(~good)]
        print(f"  extraction: no mean-value IMV area reproduces the cycle balance at case(s) {bad}; they keep their "
              f"previous factor (1 at the start)", file=sys.stderr)
    return np.where(good, s, 1.0), good


def _save(ck: Path, state: dict):
    ck.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(ck) + ".sm.json.tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, Path(str(ck) + ".sm.json"))  # a run killed while writing keeps the previous state


def calibrate_cycle(data, base=None, *, iterations: int = 3, steps: int = 150, lr: float = 0.02,
                    revolutions: int = 4, warmup_revolutions: int = 2, fine_model: str = "cycle", fine_options=None,
                    cal: C.Calibration | None = None, checkpoint: str | Path | None = None, resume: bool = False,
                    progress: bool = True, verify: bool = False, fast_compile: bool = False,
                    theta_start: dict | None = None) -> SpaceMappingResult:
    """Calibrate the cycle model to ``data`` by space mapping (module docstring).

    Args:
        data: :class:`~cyclerail.fitting.calibrate.CalibrationData`.
        base: start (and base) set, physical leakage (default ``xpi_calibrated``: the mean-value
            model's physical-leakage calibration).
        iterations: fine evaluations followed by a surrogate fit (one more fine evaluation
            judges the last fit).
        steps, lr: Adam steps and learning rate of each surrogate fit (output-error phase).
        revolutions, warmup_revolutions: of each fixed-rail cycle batch.
        fine_model, fine_options: the fine model (:func:`fixed_rail_outputs`; ``"mean-value"``
            with other options is a cheap stand-in for tests).
        cal: the :class:`~cyclerail.fitting.calibrate.Calibration` of the surrogate (default:
            around ``base``, physical leakage).
        checkpoint: path prefix; after every fine evaluation and every surrogate fit the state
            goes to ``PREFIX.sm.json``, and ``resume=True`` continues from it.
        verify: also solve the chosen set's free-rail stationary points with the cycle model
            (:func:`cyclerail.stationary.cycle_stationary`, slow).
        fast_compile: XLA level 0 for the surrogate's loss (short runs, tests).
        theta_start: start here instead of at ``cal.theta0()`` (the base set's values).
    """
    from cyclerail.parameters import load

    base = load("xpi_calibrated") if base is None else base
    cal = C.Calibration(base, leakage="physical") if cal is None else cal
    if cal.leakage != "physical":
        from cyclerail.parameters import ParameterError

        raise ParameterError("calibrate_cycle: the cycle model has the physical HPP leakage only; leakage='physical'")
    t0 = time.perf_counter()
    theta = cal.theta0() if theta_start is None else jax.tree.map(jnp.asarray, theta_start)
    its: list = []
    thetas: list = []
    ck = None if checkpoint is None else Path(checkpoint)
    pending: dict = {}  # the fine evaluation of the current iteration (kept in the checkpoint)
    # what a resumed run must share with the checkpoint (more iterations may be asked for)
    run = {"steps": int(steps), "lr": float(lr), "revolutions": int(revolutions),
           "warmup_revolutions": int(warmup_revolutions), "fine_model": fine_model, "fine_options": repr(fine_options),
           "base": cal.base_set.name, "fit_keys": list(cal.fit_keys), "points": int(data.n),
           "inputs_sha256": C.digest(data.ops, data.targets, data.sigma, theta, cal.base)}
    if resume and ck is not None and not Path(str(ck) + ".sm.json").exists():
        print(f"  no checkpoint {ck}.sm.json to resume from: starting the space mapping", file=sys.stderr)
    if resume and ck is not None and Path(str(ck) + ".sm.json").exists():
        st_ = json.loads(Path(str(ck) + ".sm.json").read_text())
        C.check_resume(f"{ck}.sm.json", st_.get("run"), run)
        pending = st_.get("pending") or {}
        its = st_["iterations"]
        thetas = [{k: jnp.asarray(np.asarray(v, dtype=np.float64)) for k, v in th.items()} for th in st_["thetas"]]
        if len(its) == len(thetas):
            # the last record has no surrogate fit after it (a finished run, or a fit that failed):
            # take it again from its fine evaluation (kept as "pending": no new fine batch)
            its.pop()
        theta = thetas[-1]
        if progress:
            print(f"  resuming the space mapping after {len(its)} fine evaluation(s) ({ck}.sm.json)")
    else:
        thetas = [theta]

    def fine_eval(k, theta_k):
        ps_k = cal.parameter_set(theta_k)
        if progress:
            print(f"space mapping {k + 1}/{iterations + 1}: fine ({fine_model}) evaluation at the measured rail "
                  f"pressures ...", flush=True)
        prog = None
        if progress and fine_model == "cycle":
            prog = lambda d, n: print(f"\r  {d}/{n} points", end="", flush=True)  # noqa: E731
        out = fixed_rail_outputs(ps_k, data, model=fine_model, revolutions=revolutions,
                                 warmup_revolutions=warmup_revolutions, options=fine_options, progress=prog)
        ee = equation_error(data, out)
        if progress:
            er = ee["errors"]["rail_pressure_bar"]
            print(f"\n  fine loss {ee['loss']:.5g} ({ee['n_failed']} failed); implied rail pressure max / median "
                  f"error {er['max_abs_percent']:.1f} / {er['median_abs_percent']:.1f} % over {er['n_solved']} of "
                  f"{data.n} points  ({out['wall_s']:.0f} s)",
                  flush=True)
        return ps_k, out, ee

    def snapshot():
        if ck is not None:
            _save(ck, {"iterations": its, "thetas": [{k: np.asarray(v).tolist() for k, v in th.items()} for th in thetas],
                       "pending": pending, "run": run})

    k = len(its)
    fines = {}
    while k <= iterations:
        theta_k = thetas[k]
        if pending.get("evaluation") == k:  # resumed after the fine evaluation of this iteration
            ps_k = cal.parameter_set(theta_k)
            out = dict(balance_g_s=np.asarray(pending["balance_g_s"], dtype=float), wall_s=pending["wall_s"],
                       flows={n: np.asarray(v, dtype=float) for n, v in pending["flows"].items()},
                       ok=np.asarray(pending["ok"], dtype=bool))
            ee = equation_error(data, out)
        else:
            ps_k, out, ee = fine_eval(k, theta_k)
            pending = dict(evaluation=k, balance_g_s=out["balance_g_s"].tolist(), wall_s=out["wall_s"],
                           flows={n: np.asarray(v).tolist() for n, v in out["flows"].items()}, ok=out["ok"].tolist())
            snapshot()
        fines[k] = (out, ee)
        rec = dict(evaluation=k, fine_loss=ee["loss"], fine_failed=ee["n_failed"], fine_wall_s=out["wall_s"],
                   balance_g_s=np.nan_to_num(out["balance_g_s"], nan=1e9).tolist())
        if k == iterations:  # the last evaluation only judges the last fit
            its.append(rec)
            snapshot()
            break
        s, good = _extract(ps_k, data, out, cal, progress)
        # where the extraction failed, the point keeps the factor it had (1 at the start)
        s_prev = np.asarray(its[-1]["imv_scale"]) if its and "imv_scale" in its[-1] else np.ones(data.n)
        s = np.where(good, s, s_prev)
        # the surrogate fit takes the points whose held-rail surrogate solves at θ_k (a root find that
        # fails there would stop the implicit gradient of the whole batch)
        held = dataclasses.replace(data, ops=C.scaled_imv_op(ps_k.params, data.ops, jnp.asarray(s)))
        use = fixed_rail_outputs(ps_k, held, model="mean-value", options=cal.options)["ok"]
        rec.update(imv_scale=s.tolist(), extracted=good.tolist(), fitted=use.tolist())
        if progress:
            left = "" if use.all() else "; left out (no held-rail surrogate solve): case(s) " + \
                str([data.rows[i].get("case", i + 1) for i in np.flatnonzero(~use)])
            print(f"  IMV factors of the surrogate: {np.min(s):.3f} ... {np.max(s):.3f} (median {np.median(s):.3f}); "
                  f"surrogate fit, {steps} steps{left}", flush=True)
        idx = np.flatnonzero(use)
        if idx.size == 0:
            print(f"\n  warning: space mapping {k + 1}: the surrogate solves at no point; stopping with the "
                  f"{k + 1} evaluated parameter set(s)", file=sys.stderr)
            its.append(rec)
            snapshot()
            break
        try:
            res = C.calibrate(data if use.all() else data.subset(idx), base, steps=(0, steps), lr=lr, cal=cal,
                              theta_start=theta_k, imv_scale=s[idx], progress=progress, fast_compile=fast_compile,
                              keep_best=True)
        except RuntimeError as exc:  # the surrogate cannot be solved at θ_k: stop with what was evaluated
            print(f"\n  warning: space mapping {k + 1}: the surrogate fit failed ({exc}); stopping with the "
                  f"{k + 1} evaluated parameter set(s)", file=sys.stderr)
            its.append(rec)
            snapshot()
            break
        rec.update(surrogate_loss=res.final_loss, surrogate_wall_s=res.wall_s, surrogate_stopped_early=res.stopped_early)
        its.append(rec)
        thetas.append(res.theta)
        pending = {}
        snapshot()
        k += 1
    losses = np.array([r["fine_loss"] if r["fine_failed"] < data.n else np.inf for r in its])
    # fewest failed points first, then the lowest loss
    order = sorted(range(len(its)), key=lambda i: (its[i]["fine_failed"], losses[i]))
    best = order[0]
    if best not in fines:  # (resumed run: re-evaluate the chosen parameters)
        _, out_b, ee_b = fine_eval(best, thetas[best])
        fines[best] = (out_b, ee_b)
    out_b, ee_b = fines[best]
    ps = cal.parameter_set(thetas[best], source="calibrated")
    s_best = np.asarray(its[best].get("imv_scale", np.ones(data.n)))
    hist = [[i, 0, float(r["fine_loss"]), float(r["fine_failed"])] for i, r in enumerate(its)]
    cres = C.CalibrationResult(thetas[best], ps, hist, float(ee_b["loss"]), (0, steps * iterations),
                               time.perf_counter() - t0, data.n, data.path, model="cycle", leakage="physical",
                               imv_smoothness=cal.imv_smoothness, scalar_prior=cal.scalar_prior,
                               base=cal.base_name, fit_keys=cal.fit_keys)
    ver = None
    if verify:
        from cyclerail import stationary as st

        if progress:
            print("verification: free-rail stationary points of the cycle model ...", flush=True)
        r = st.cycle_stationary(ps, data.ops, progress=(lambda d, n: print(f"\r  {d}/{n}", end="", flush=True))
                                if progress else None)
        pred = {"rail_pressure_bar": np.asarray(r.rail_pressure_Pa) / BAR,
                **{kk: np.asarray(r.flows[kk]) for kk in C.FLOW_TARGETS}, "status": list(r.status)}
        ver = dict(pred=pred, errors=C.errors_table(pred, data))
        if progress:
            print()
    return SpaceMappingResult(cres, its, best, ee_b, s_best, time.perf_counter() - t0, ver)
