"""The benchmark suite: cycle model vs mean-value model vs scipy, measured side by side.

    python -m benchmarks [--quick] [--out DIR] [--cases NAME ...] [--repeats N]
    cyclerail bench      (the same options)

Writes ``DIR/bench.json`` (every figure, the machine, the goals) and ``DIR/bench.md`` (the
table), and prints the table. Cases (``--cases``; default: all in full mode, the ``QUICK`` set
with ``--quick``):

==================  ====  =========================================================================
name                case  what
==================  ====  =========================================================================
``cycle``           1     cycle model, one point, wall s per simulated s (benchmarks/cycle_speed.py)
``cycle-batch``     2     cycle model, 41-point batch, map/vmap × 1/all threads (cycle_speed.py)
``mean-value``      3     mean-value model, one point (meanvalue_speed.py)
``mean-value-batch`` 3    mean-value model, 41 points; full: core solve 1/all threads
``drive-cycle``     3     mean-value model, the shipped 20-minute drive cycle (full only)
``scipy``           4     the same cycle equations by scipy solve_ivp LSODA/BDF (scipy_baseline.py)
``stationary``      5     stationary solves of the 41 points (solve_speed.py)
``calibration``     6     one calibration step, value + gradient (solve_speed.py)
``compile``         7     cold / warm-persistent-cache compile in fresh processes (cycle_speed.py)
==================  ====  =========================================================================

``--quick`` (the default test suite runs it, ``tests/test_benchmarks.py``): one repeat, the
``QUICK`` cases (cycle model one point, mean-value one point, scipy over the first 45° of crank
angle); named with ``--cases``, the others run small: a 2-point cycle batch (map, all threads),
a 4-point mean-value batch, stationary solves of 4 points, a calibration step on 4 training
points, the compile case unchanged (two fresh processes).

One-point cases: first call (compile + run), then the median of ``--repeats`` timed calls ending
in ``jax.block_until_ready``; ``compile_s`` = first − median. Batch cases (minutes each): compiled
ahead of time (``compile_s`` exact), then one timed call (cycle and mean-value batches, scipy,
stationary and calibration are timed once after compilation/first call). Ratios are formed from figures of this
one run only; absolute seconds are printed but never asserted (shared, noisy machines).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cyclerail  # noqa: F401  (first: one XLA host device per core, float64)

from benchmarks import common
from benchmarks.common import THESIS, Progress

CASES = ("cycle", "cycle-batch", "mean-value", "mean-value-batch", "drive-cycle", "scipy", "stationary",
         "calibration", "compile")
QUICK = ("cycle", "mean-value", "scipy")  # the default test suite runs these (tests/test_benchmarks.py)

# goals of issues 3, 4 and 6: (key, text, row id(s), field, "<=" or ">=", limit)
GOALS = [
    ("cycle_single", "cycle model, 1 point: wall s per simulated s", "cycle_single", "wall_per_sim_s", "<=", 0.5),
    ("cycle_vs_lsoda", "cycle model vs scipy LSODA on the same equations: × faster", "scipy_lsoda",
     "slowdown_vs_ours", ">=", 20.0),
    ("cycle_batch", "cycle model, 41-point batch, all cores: wall s per op-point-s (best mode)", "cycle_batch_best",
     "wall_per_sim_s", "<=", 0.3),
    ("mean_value", "mean-value model, 1 point: wall s per simulated s", "mv_single", "wall_per_sim_s", "<=", 1e-3),
    ("mean_value_batch", "mean-value model, 41-point batch: wall s per op-point-s (best)", "mv_batch_best",
     "wall_per_sim_s", "<=", 1e-3),
    ("mean_value_settled", "mean-value model, 1 point, settled start (start='settled', settle solve included): "
     "wall s per simulated s", "mv_single_settled", "wall_per_sim_s", "<=", 1e-3),
    ("mean_value_batch_settled", "mean-value model, 41-point batch, settled start: wall s per op-point-s",
     "mv_settled_batch", "wall_per_sim_s", "<=", 1e-3),
    ("mean_value_batch_settled_linear", "mean-value model, 41-point batch, settled start, the shipped set "
     "(linear leakage (2.42), as the thesis's mean-value model): wall s per op-point-s", "mv_settled_batch_linear",
     "wall_per_sim_s", "<=", 1e-3),
    ("mean_value_drive", "mean-value model, 20-minute drive cycle, one sequential run (one-thread XLA pool, as the "
     "CLI): wall s per simulated s", "mv_drive_cycle_serial", "wall_per_sim_s", "<=", 1e-3),
    ("compile_cold", "cycle model compile, cold: s", "compile_cold", "compile_s", "<=", 30.0),
    ("compile_warm", "cycle model compile, warm persistent cache: s", "compile_warm", "compile_s", "<=", 3.0),
]


@dataclass
class Context:
    params: object
    quick: bool
    repeats: int
    batch_repeats: int
    scipy_repeats: int
    progress: Progress
    cycle_stationary_points: int | None = None
    shared: dict = field(default_factory=dict)
    params_arg: str = "xpi_default"  # the --params argument (name or TOML path), for fresh processes


def _runners():
    from benchmarks import cycle_speed, meanvalue_speed, scipy_baseline, solve_speed

    return {"cycle": cycle_speed.case_single, "cycle-batch": cycle_speed.case_batch,
            "mean-value": meanvalue_speed.case_single, "mean-value-batch": meanvalue_speed.case_batch,
            "drive-cycle": meanvalue_speed.case_drive_cycle, "scipy": scipy_baseline.case_scipy,
            "stationary": solve_speed.case_stationary, "calibration": solve_speed.case_calibration,
            "compile": cycle_speed.case_compile}


def run(quick: bool = False, cases=None, repeats: int | None = None, progress: bool = True,
        params: str = "xpi_default", cycle_stationary_points: int | None = None, out_dir=None) -> dict:
    """Run the selected cases (order of :data:`CASES`) and return the result dict (JSON-able)."""
    import cyclerail as cr

    chosen = list(QUICK if (cases is None and quick) else (cases or CASES))
    unknown = [c for c in chosen if c not in CASES]
    if unknown:
        raise ValueError(f"unknown case(s) {unknown}; choose from {list(CASES)}")
    chosen = [c for c in CASES if c in chosen]  # scipy after cycle: it reuses case 1's run
    rep = repeats if repeats is not None else (1 if quick else 3)
    ctx = Context(params=cr.load_params(params), quick=quick, repeats=rep,
                  batch_repeats=1, scipy_repeats=1,
                  progress=Progress(len(chosen), progress),
                  cycle_stationary_points=cycle_stationary_points if cycle_stationary_points or not quick else 2,
                  params_arg=str(params))
    t0 = time.perf_counter()
    result = {"suite": "cyclerail benchmarks", "quick": quick, "cases_run": chosen, "params": params,
              "repeats": rep, "machine": common.machine(), "rows": []}
    runners = _runners()
    for name in chosen:
        ctx.progress(f"{name} ...")
        try:
            rows = runners[name](ctx)
        except Exception as exc:  # a broken case is a row, never a crash of the suite
            rows = [common.failed(name, 0, name, exc)]
        for r in rows:
            ctx.progress(f"  -> {r['case']}: {_short(r)}")
        result["rows"].extend(rows)
        ctx.progress(f"{name} done", advance=True)
        if out_dir is not None:  # partial results survive an interrupted long run
            result["total_wall_s"] = time.perf_counter() - t0
            write(derive(dict(result, partial=True)), out_dir)
    result["total_wall_s"] = time.perf_counter() - t0
    result["machine"]["load_average_at_end"] = common.machine()["load_average_1_5_15min"]
    return derive(result)


def derive(result: dict) -> dict:
    """(Re)compute ratios, goal verdicts and notes from the rows (also for ``--report FILE``)."""
    n = _workers_of(result["machine"])
    for r in result["rows"]:  # batches: core-seconds per step (wall × threads / steps of all points)
        if r.get("status") == "ok" and r.get("batch_mode") and r.get("steps") and "us_per_step" not in r:
            r["us_per_step"] = 1e6 * r["wall_s"] * _workers_of(r) / r["steps"]
            r["us_per_step_is_per_core"] = True
    result["ratios"] = ratios(result["rows"], n)
    result["goals"] = goals(result["rows"], n)
    result["thesis"] = THESIS
    result["notes"] = notes(result)
    return _clean(result)


def _short(r: dict) -> str:
    if r["status"] != "ok":
        return r["status"]
    parts = [f"{r['wall_s']:.3g} s"] if "wall_s" in r else []
    if r.get("wall_per_sim_s") is not None:
        parts.append(f"{r['wall_per_sim_s']:.3g} s/s")
    if r.get("compile_s") is not None:
        parts.append(f"compile {r['compile_s']:.3g} s")
    return ", ".join(parts)


def _workers_of(r: dict) -> int:
    """Threads of a batch row or of the machine record (results before 2026-12-12 session 6
    spread batches over host devices and recorded ``devices`` only)."""
    return int(r.get("workers", r.get("devices", 1)))


def _n_workers(n=None) -> int:
    if n is not None:
        return int(n)
    from cyclerail.simulation import default_workers

    return default_workers()


def _by_id(rows, n=None) -> dict:
    """Rows with status ok by id, plus ``*_best``: the fastest batch variant with all threads."""
    n_all = _n_workers(n)
    out = {r["id"]: r for r in rows if r.get("status") == "ok"}
    for prefix, best in (("cycle_batch_", "cycle_batch_best"), ("mv_batch", "mv_batch_best")):
        cand = [r for k, r in out.items() if k.startswith(prefix) and _workers_of(r) == n_all
                and r.get("wall_per_sim_s") is not None]
        if cand:
            out[best] = min(cand, key=lambda r: r["wall_per_sim_s"])
    return out


def ratios(rows, n_workers=None) -> list[dict]:
    """Ratios ``a / b`` between figures of this run (and the thesis' fixed Table 3.1 values)."""
    n = _n_workers(n_workers)
    b = _by_id(rows, n)
    b["thesis_cycle"] = {"wall_per_sim_s": THESIS["cycle"]["wall_per_sim_s"]}
    b["thesis_mv"] = {"wall_per_sim_s": THESIS["mean-value"]["wall_per_sim_s"]}
    s = "wall_per_sim_s"
    spec = [
        ("thesis cycle model (2412 s/s) / cyclerail cycle model, 1 point", ("thesis_cycle", s), ("cycle_single", s)),
        ("thesis mean-value model (1.78 s/s) / cyclerail mean-value model, 1 point", ("thesis_mv", s),
         ("mv_single", s)),
        ("cycle model / mean-value model, 1 point (s/s)", ("cycle_single", s), ("mv_single", s)),
        ("scipy LSODA / cyclerail cycle model (s/s)", ("scipy_lsoda", s), ("cycle_single", s)),
        ("scipy BDF / cyclerail cycle model (s/s)", ("scipy_bdf", s), ("cycle_single", s)),
        ("cycle model 1 point / best batch, all threads (s per op-point-s)", ("cycle_single", s),
         ("cycle_batch_best", s)),
        ("mean-value model 1 point / best batch (s per op-point-s)", ("mv_single", s), ("mv_batch_best", s)),
        ("cycle model compile: cold / warm cache", ("compile_cold", "compile_s"), ("compile_warm", "compile_s")),
    ]
    if n > 1:
        spec += [
            (f"cycle batch map: 1 thread / {n} threads (wall)", ("cycle_batch_map_1w", "wall_s"),
             (f"cycle_batch_map_{n}w", "wall_s")),
            (f"mean-value batch core: 1 thread / {n} threads (wall)", ("mv_batch_core_1w", "wall_s"),
             (f"mv_batch_core_{n}w", "wall_s")),
        ]
    spec.append((f"cycle batch, {n} thread(s): vmap / map (wall)", (f"cycle_batch_vmap_{n}w", "wall_s"),
                 (f"cycle_batch_map_{n}w", "wall_s")))
    out = []
    for name, (ia, fa), (ib, fb) in spec:
        va, vb = b.get(ia, {}).get(fa), b.get(ib, {}).get(fb)
        if va is None or not vb:
            out.append({"ratio": name, "value": None, "status": "not available: a case was not run or failed"})
        else:
            approx = any(b.get(i, {}).get("ratio_same_interval") is False for i in (ia, ib))
            out.append({"ratio": name + (" [approximate: --quick, different intervals]" if approx else ""),
                        "value": va / vb, "numerator": ia, "denominator": ib, "status": "ok"})
    return out


def goals(rows, n_workers=None) -> list[dict]:
    b = _by_id(rows, n_workers)
    out = []
    for key, text, rid, fld, op, lim in GOALS:
        r = b.get(rid)
        v = None if r is None else r.get(fld)
        if r is not None and r.get("ratio_same_interval") is False:
            out.append({"goal": key, "text": text, "limit": f"{op} {lim:g}", "value": v, "met": None,
                        "row": r["id"], "status": "not measured: --quick integrates scipy over 45° only "
                                                  "(different interval from case 1)"})
            continue
        if v is None:
            raw = next((x for x in rows if x.get("id") == rid), None)  # (b holds the rows with status ok only)
            status = "not measured in this run" if raw is None else f"not measured: {raw.get('status')}"
            out.append({"goal": key, "text": text, "limit": f"{op} {lim:g}", "value": None, "met": None,
                        "status": status})
            continue
        met = v <= lim if op == "<=" else v >= lim
        out.append({"goal": key, "text": text, "limit": f"{op} {lim:g}", "value": v, "met": bool(met),
                    "row": r["id"], "status": "ok"})
    return out


def notes(result) -> list[str]:
    """What limits each missed goal, from the figures of this run (steps × cost per step)."""
    b = _by_id(result["rows"], _workers_of(result["machine"]))
    out = []
    g = {x["goal"]: x for x in result["goals"]}
    c = b.get("cycle_single")
    if c and g["cycle_single"]["met"] is False:
        need_steps = 0.5 / (c["us_per_step"] * 1e-6)
        need_us = 0.5 / c["steps_per_sim_s"] * 1e6
        out.append(
            f"cycle model, 1 point: {c['wall_per_sim_s']:.3g} s/s = {c['steps_per_sim_s']:.3g} steps per simulated s "
            f"({c['accepted_steps']} accepted + {c['rejected_steps']} rejected in {c['simulated_s']:.3g} s) × "
            f"{c['us_per_step']:.3g} µs per step (whole step: 6 stages of the 39-state right-hand side, "
            f"controller, saving). The goal of 0.5 s/s needs ≤ {need_steps:.3g} steps/s at this cost per step, "
            f"or ≤ {need_us:.3g} µs per step at this step count: the step count is set by stability "
            f"(stiff chamber/ICV and valve-contact modes, README 'Numerics'), not by accuracy.")
    s = b.get("scipy_lsoda")
    if s:
        calls = s["nfev"] * s["rhs_call_us"] + s["njev"] * s["jac_call_us"]
        out.append(
            f"scipy LSODA: {s['steps']} steps, {s['nfev']} right-hand sides at {s['rhs_call_us']:.3g} µs and "
            f"{s['njev']} Jacobians at {s['jac_call_us']:.3g} µs per call from Python ≈ {calls * 1e-6:.3g} s of "
            f"its {s['wall_s']:.3g} s; the rest is scipy's own per-step Python. Delivered flow within "
            f"{100 * s['answer_rel_dev']:.2g} % of cyclerail (check: ≤ {100 * s['answer_rtol']:g} %).")
    bb = b.get("cycle_batch_best")
    if bb and g["cycle_batch"]["met"] is False:
        single = c["wall_per_sim_s"] if c else None
        out.append(
            f"cycle batch: best {bb['wall_per_sim_s']:.3g} s per op-point-s ({bb['batch_mode']}, {_workers_of(bb)} "
            f"threads, {bb['points']} points, {bb['steps_mean']:.3g} steps per point on average)"
            + (f"; it needs {bb['steps'] / bb['simulated_s']:.3g} steps per simulated s against "
               f"{c['steps_per_sim_s']:.3g} for the 1500-rpm point alone ({single:.3g} s/s): low-speed points "
               f"with a nearly closed IMV (cavitating chambers) take far more steps, up to the step limit"
               if single else "") + ".")
    r1 = b.get("cycle_batch_map_1w")
    if bb and r1 and bb["id"] != r1["id"] and _workers_of(bb) > 1:
        out.append(f"threads: map by 1 thread {r1['wall_s']:.3g} s, by {_workers_of(bb)} threads {bb['wall_s']:.3g} s "
                   f"(× {r1['wall_s'] / bb['wall_s']:.2f}); the points are dealt round-robin into one part per "
                   f"thread, each part run by the same single-device program from its own thread "
                   f"(simulation._Threaded); on a shared machine each thread needs a free core.")
    for r in result["rows"]:
        if r.get("status") == "ok" and r.get("unsolved"):
            u = "; ".join(f"#{x['index']} {tuple(x['point'])} after {x['steps']} steps ({x['result'].split(':')[0]})"
                          for x in r["unsolved"])
            out.append(f"{r['case']}: {r['failed_points']} of {r['points']} points did not solve with the default "
                       f"SolverOptions (rpm, A, ms, bar): {u}; their time is counted in the figure. "
                       f"cyclerail.simulate_batch raises SimulationError on such a table "
                       f"(with on_failure='status' it returns the others and marks these).")
    m = b.get("mv_single")
    if m and g["mean_value"]["met"] is False:
        out.append(
            f"mean-value model, 1 point: {m['wall_per_sim_s']:.3g} s/s over {m['simulated_s']:g} s = {m['steps']} "
            f"Rosenbrock steps × {m['us_per_step']:.3g} µs (incl. the host-side result building of the public "
            f"function); the steps are spent on the start-up transient, a held point then takes ever longer steps, "
            f"so the figure scales ≈ 1/duration" + (
                f"; the 20-minute drive cycle runs at {b['mv_drive_cycle']['wall_per_sim_s']:.3g} s/s"
                if "mv_drive_cycle" in b else "") + (
                f" ({b['mv_drive_cycle_linear']['wall_per_sim_s']:.3g} s/s with the linear leakage (2.42): the "
                f"physical law's Gauss quadrature is about a third of the step)"
                if "mv_drive_cycle_linear" in b else "") + (
                f", and at {b['mv_drive_cycle_serial']['wall_per_sim_s']:.3g} s/s in a process with a one-thread "
                f"XLA pool (cyclerail.runtime)" if b.get("mv_drive_cycle_serial", {}).get("status") == "ok" else "")
            + ".")
    for rid, key in (("mv_single_settled", "mean_value_settled"), ("mv_settled_batch", "mean_value_batch_settled"),
                     ("mv_settled_batch_linear", "mean_value_batch_settled_linear")):
        m = b.get(rid)
        if m and g[key]["met"] is False:
            out.append(
                f"mean-value model, settled start, {m['points']} point(s): {m['wall_per_sim_s']:.3g} s per op-point-s = "
                f"{1e3 * m['wall_s']:.3g} ms per call for {m['steps']} Rosenbrock steps in all (the cold start's "
                f"start-up transient is gone), so the call is the settle solve (Newton), the run's "
                f"fixed cost (linearisation, saved traces) and the host work of the public function; the goal "
                f"allows {1e3 * 1e-3 * m['simulated_s']:.3g} ms.")
    w = b.get("compile_warm")
    if w and g["compile_warm"]["met"] is False:
        cold = b.get("compile_cold", {}).get("compile_s")
        out.append(f"warm compile {w['compile_s']:.3g} s" + (f" against {cold:.3g} s cold" if cold else "")
                   + f" ({w.get('cache_entries', '?')} entries in the persistent cache): either Python tracing and "
                   f"lowering (which JAX's cache does not skip; ~1.3 s on the development machine) dominate, or the "
                   f"cache missed: JAX stores no program with host callbacks, see "
                   f"cyclerail.simulate_cli.cacheable_checks.")
    load = result["machine"].get("load_average_1_5_15min")
    if load and result["machine"].get("cores") and load[0] > result["machine"]["cores"]:
        out.append(f"The machine was shared during the run (1-min load average {load[0]} on "
                   f"{result['machine']['cores']} cores at the start, {result['machine'].get('load_average_at_end')} "
                   f"at the end): absolute seconds are inflated, ratios of this one run are the figures to read.")
    return out


def _clean(x):
    """JSON-safe: numpy scalars -> Python, NaN/inf -> None."""
    import numpy as np

    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.generic,)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _fmt(v, digits=3):
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}".replace(",", " ")
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def table(result: dict) -> str:
    """The markdown report: machine, case table, thesis rows, ratios, goals, notes."""
    m = result["machine"]
    lines = [f"cyclerail benchmarks{' (quick)' if result['quick'] else ''}, {m['date']}", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, {m['devices']} host device(s) ({m['backend']}), "
             f"batches by {_workers_of(m)} thread(s), "
             f"Python {m['python']}, jax {m['jax']} (jaxlib {m['jaxlib']}), diffrax {m['diffrax']}, "
             f"scipy {m['scipy']}, equinox {m['equinox']}, optimistix {m['optimistix']}; "
             f"load average {m['load_average_1_5_15min']} at start, {m.get('load_average_at_end')} at end. "
             f"Parameter set {result['params']}; median of {result['repeats']} repeat(s) after a first "
             f"(compiling) call; total {result['total_wall_s']:.0f} s.", "",
             "| # | case | status | compile s | wall s | simulated s | wall s per simulated s | steps | µs per step (batch: core-µs) "
             "| × faster than thesis |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        st = r["status"] if r["status"] == "ok" else r["status"].replace("|", "/")
        if r.get("id", "").startswith("scipy") and r["status"] == "ok":
            st = f"ok; answer {100 * r['answer_rel_dev']:.2g} % off (≤ {100 * r['answer_rtol']:g} %)"
        if r.get("failed_points"):
            st = (f"ok; {r['failed_points']}/{r['points']} points unsolved ("
                  f"{r['unsolved'][0]['result'].split(':')[0] if r.get('unsolved') else 'see JSON'}), time counted")
        if r.get("converged") is not None:
            st = f"ok; {r['converged']}/{r['points']} converged"
        if r.get("iteration_wall_s") is not None and r["status"] == "ok":
            st = f"ok; fine loss {r['fine_loss']:.4g}; {r['note']}"
        if r.get("gradient_finite") is not None and r["status"] == "ok":
            st = f"ok; loss {r['loss']:.4g}, {r['n_parameters']} gradient entries finite"
        lines.append(
            f"| {r['group']} | {r['case']} | {st} | {_fmt(r.get('compile_s'))} | {_fmt(r.get('wall_s'))} | "
            f"{_fmt(r.get('simulated_s'))} | {_fmt(r.get('wall_per_sim_s'))} | {_fmt(r.get('steps'))} | "
            f"{_fmt(r.get('us_per_step'))} | {_fmt(r.get('vs_thesis'), 4)} |")
    for k in ("cycle", "mean-value"):
        t = THESIS[k]
        lines.append(f"| ref | {t['label']}: {t['average_wall_s']:g} s for a {t['tested_cycle_s']:g} s cycle | "
                     f"printed \"{t['printed']}\" s/s | | {t['average_wall_s']:g} | {t['tested_cycle_s']:g} | "
                     f"{t['wall_per_sim_s']:.4g} | | | 1 |")
    lines += ["", "Ratios (this run, side by side):", "", "| ratio | value |", "|---|---|"]
    for r in result["ratios"]:
        lines.append(f"| {r['ratio']} | {_fmt(r['value']) if r['status'] == 'ok' else r['status']} |")
    lines += ["", "Goals:", "", "| goal | limit | measured | met |", "|---|---|---|---|"]
    for g in result["goals"]:
        lines.append(f"| {g['text']} | {g['limit']} | {_fmt(g['value'])} | "
                     f"{_fmt(g['met']) if g['met'] is not None else g['status']} |")
    if result["notes"]:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in result["notes"]]
    return "\n".join(lines) + "\n"


def write(result: dict, out_dir) -> tuple[Path, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pj, pm = out / "bench.json", out / "bench.md"
    pj.write_text(json.dumps(result, indent=2, allow_nan=False))
    pm.write_text(table(result))
    return pj, pm


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--quick", action="store_true",
                    help="a few tens of seconds: small batches, one repeat, short scipy interval")
    ap.add_argument("--out", help="directory for bench.json and bench.md (default bench-out/)")
    ap.add_argument("--cases", nargs="+", metavar="NAME", choices=CASES,
                    help=f"cases to run (default: all; with --quick: {' '.join(QUICK)}); from: {' '.join(CASES)}")
    ap.add_argument("--repeats", type=int,
                    help="timed repeats of the one-point cases (default 3, --quick 1); batch, scipy and "
                         "stationary cases are timed once after compilation (they run for minutes)")
    ap.add_argument("--params", default="xpi_default", help="parameter set name or TOML file")
    ap.add_argument("--cycle-stationary-points", type=int, metavar="K",
                    help="cycle-model stationary case on K of the 41 points (default all 41; --quick 2): "
                         "it costs minutes per point on a 2-core CPU")
    ap.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    ap.add_argument("--report", metavar="BENCH_JSON",
                    help="run nothing: re-derive ratios/goals/notes of a saved bench.json, print the table "
                         "(and write it to --out)")


def run_from_args(a) -> int:
    if a.report:
        result = derive(json.loads(Path(a.report).read_text()))
        if a.out:
            write(result, a.out)
        print(table(result))
        return 0
    if a.repeats is not None and not 1 <= a.repeats <= 100:
        print(f"error: --repeats: an integer in [1, 100], got {a.repeats}", file=sys.stderr)
        return 2
    if a.cycle_stationary_points is not None and not 1 <= a.cycle_stationary_points <= 41:
        print(f"error: --cycle-stationary-points: an integer in [1, 41], got {a.cycle_stationary_points}",
              file=sys.stderr)
        return 2
    out = a.out or "bench-out"
    result = run(quick=a.quick, cases=a.cases, repeats=a.repeats, progress=not a.no_progress, params=a.params,
                 cycle_stationary_points=a.cycle_stationary_points, out_dir=out)
    pj, pm = write(result, out)
    print(table(result))
    print(f"wrote {pj} and {pm}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(ap)
    return run_from_args(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
