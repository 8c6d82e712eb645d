"""Case 3: mean-value model speed, side by side with the cycle model (issue 4's speed entry).

* one operating point — the cycle model's (1500 rpm, 50 % IMV, rail fixed at 1500 bar) — held for
  0.5 s, the cycle length the thesis timed its mean-value model on (Table 3.1), from
  ``meanvalue.initial_state``; ``cyclerail.meanvalue.simulate_mean_value`` as a user calls it
  (11 saved times: the figure is the solve, not the trace post-processing);
* the 41-point batch (:func:`benchmarks.cycle_speed.batch_points`, rail fixed at each row's
  pressure), 0.5 s each, ``simulate_mean_value_batch`` as a user calls it (one ``vmap``-ed part
  per core, each from its own thread, one device);
* full mode also: the differentiable core :func:`cyclerail.meanvalue.solve` ``vmap``-ed over the
  batch, jit-compiled, by one thread and by one thread per core (the batch dealt into one part per
  thread, ``simulation._Threaded``, composed here: the public batch function runs one ``vmap``),
  ``block_until_ready``; and the
  20-minute drive cycle shipped with the package (free rail, time-varying inputs: the model's
  purpose, where wall s per simulated s is not dominated by the start-up transient) with the
  shipped mean-value calibrations (:data:`DRIVE_CYCLE_PARAMS`: its IMV currents need a
  calibrated IMV curve; each row records the rail-pressure range of an untimed run saved every
  second, and a run whose MDV tripped is marked invalid), in this process and once more in a fresh process with a one-thread XLA
  pool (:func:`cyclerail.runtime.serial_cpu_runtime`, how ``cyclerail simulate --model
  mean-value`` runs one sequential run; row ``mv_drive_cycle_serial``, the drive-cycle goal row).

Note for reading the figures: nearly all steps of a held operating point go into the start-up
transient of the low-pressure volumes (LP1 starts at the relief valve's cracking pressure, LP2
half-way to tank): at the one-point case 96 + 7 steps in the first 2 ms, 101 + 7 in 0.5 s,
103 + 7 in 50 s (2026-12-13). The adaptive Rosenbrock steps then grow without bound, so wall s
per simulated s of a held point falls roughly as 1/duration; 0.5 s is the thesis' choice and
is kept for the ratio to Table 3.1. Full mode therefore also times the one point and the batch
with ``start="settled"`` (rows ``mv_single_settled``, ``mv_settled_batch``; their own goal rows):
LP1, LP2 and the line start at their rail-held equilibrium (``meanvalue.settled_start``, whose
Newton solve is inside the timed call), so the runs take 5 steps per point instead of ~100–150,
and each row checks the final delivered flow against the cold start's. The cold-start rows stay
the default's figures.
"""

from __future__ import annotations

import numpy as np

import cyclerail  # noqa: F401

from benchmarks.common import THESIS_MEAN_VALUE_S_PER_S, block, failed, measure, measure_compiled, row, unavailable

DURATION_S = 0.5  # thesis Table 3.1: the mean-value model was timed on 0.5 s cycles
N_SAVE = 11


def _steps(stats) -> tuple[int, int]:
    return int(np.sum(stats["accepted_steps"])), int(np.sum(stats["rejected_steps"]))


def _mv_row(cid, label, m, sim_s, acc, rej, **kw):
    return row(cid, 3, label, model="mean-value", simulated_s=sim_s, wall_per_sim_s=m["wall_s"] / sim_s,
               steps=acc + rej, accepted_steps=acc, rejected_steps=rej,
               us_per_step=1e6 * m["wall_s"] / max(acc + rej, 1),
               vs_thesis=THESIS_MEAN_VALUE_S_PER_S / (m["wall_s"] / sim_s), **kw, **m)


def case_single(ctx) -> list[dict]:
    import cyclerail as cr
    from benchmarks.cycle_speed import OP
    from cyclerail import meanvalue as mv

    label = f"mean-value model, 1 point (1500 rpm, 50 % IMV, rail fixed 1500 bar), {DURATION_S:g} s"
    try:
        op = cr.operating_point(**OP)
        m = measure(lambda: mv.simulate_mean_value(ctx.params, op, duration_s=DURATION_S, fixed_rail=True,
                                                   n_save=N_SAVE), ctx.repeats)
    except Exception as exc:
        return [failed("mv_single", 3, label, exc)]
    res = m.pop("out")
    ctx.shared["mv_single_wall_s"] = m["wall_s"]
    acc, rej = _steps(res.stats)
    out = [_mv_row("mv_single", label, m, DURATION_S, acc, rej, points=1,
                   delivered_g_s=float(res.means["hpp_delivered"]))]
    if not ctx.quick:
        out.append(_settled_single(ctx, op, float(res.final["hpp_delivered"])))
    return out


def _settled_single(ctx, op, cold_final_g_s) -> dict:
    """The same call with ``start="settled"`` (LP1, LP2 and line start at their rail-held
    equilibrium; the Newton solve of ``meanvalue.settled_start`` is inside the timed call, its
    compilation in ``compile_s``), with the final delivered flow checked against the cold start's."""
    from cyclerail import meanvalue as mv

    label = (f"mean-value model, 1 point (1500 rpm, 50 % IMV, rail fixed 1500 bar), {DURATION_S:g} s, "
             f"settled start (start='settled', settle solve included)")
    try:
        m = measure(lambda: mv.simulate_mean_value(ctx.params, op, duration_s=DURATION_S, fixed_rail=True,
                                                   n_save=N_SAVE, start="settled"), ctx.repeats)
    except Exception as exc:
        return failed("mv_single_settled", 3, label, exc)
    res = m.pop("out")
    acc, rej = _steps(res.stats)
    fin = float(res.final["hpp_delivered"])
    return _mv_row("mv_single_settled", label, m, DURATION_S, acc, rej, points=1, start=res.meta["start"],
                   final_delivered_g_s=fin, final_rel_dev_vs_cold=abs(fin / cold_final_g_s - 1.0))


def case_batch(ctx) -> list[dict]:
    import jax

    from benchmarks.cycle_speed import _pad, batch_points
    from cyclerail import meanvalue as mv
    from cyclerail.inputs import constant_schedule

    n = 4 if ctx.quick else None
    try:
        ops, rows = batch_points(n)
    except Exception as exc:
        return [unavailable("mv_batch", 3, "mean-value model, 41-point batch", str(exc))]
    npts = len(rows)
    sim_total = DURATION_S * npts
    out = []
    from cyclerail.simulation import default_workers

    w_user = min(default_workers(), npts)
    label = (f"mean-value model, {npts}-point batch, simulate_mean_value_batch ({w_user} thread(s)), "
             f"{DURATION_S:g} s each")
    ctx.progress(f"  {label}")
    res = None
    try:
        m = measure(lambda: mv.simulate_mean_value_batch(ctx.params, ops, duration_s=DURATION_S, fixed_rail=True,
                                                         n_save=N_SAVE), ctx.batch_repeats)
        res = m.pop("out")
        acc, rej = _steps(res.stats)
        out.append(_mv_row("mv_batch", label, m, sim_total, acc, rej, points=npts, workers=w_user,
                           batch_mode=res.meta["batch_mode"]))
    except Exception as exc:
        out.append(failed("mv_batch", 3, label, exc))
    if ctx.quick:
        return out
    label = (f"mean-value model, {npts}-point batch, simulate_mean_value_batch ({w_user} thread(s)), "
             f"{DURATION_S:g} s each, settled start (start='settled', the settle solve of all points included)")
    ctx.progress(f"  {label}")
    try:
        m = measure(lambda: mv.simulate_mean_value_batch(ctx.params, ops, duration_s=DURATION_S, fixed_rail=True,
                                                         n_save=N_SAVE, start="settled"), ctx.batch_repeats)
        res_s = m.pop("out")
        acc, rej = _steps(res_s.stats)
        dev = (np.abs(res_s.final["hpp_delivered"] / res.final["hpp_delivered"] - 1.0) if res is not None
               else np.array([np.nan]))  # (res: the cold batch's result, None if that row failed)
        # (id without the "mv_batch" prefix: not a candidate of the cold-start goal row mv_batch_best)
        out.append(_mv_row("mv_settled_batch", label, m, sim_total, acc, rej, points=npts, workers=w_user,
                           batch_mode=res_s.meta["batch_mode"], settled_points=sum(k == "settled" for k in res_s.meta["start"]),
                           final_max_rel_dev_vs_cold=float(np.nanmax(dev))))
    except Exception as exc:
        out.append(failed("mv_settled_batch", 3, label, exc))
    # the same with the shipped mean-value set, whose linear leakage (2.42) is the thesis's mean-value
    # model's law: its batch runs the points one after the other (meanvalue.batch_mode_for)
    import cyclerail as cr

    shipped = cr.default_params("mean-value")
    label = (f"mean-value model, {npts}-point batch, {DURATION_S:g} s each, settled start, the shipped set "
             f"{shipped.name} (linear leakage, thesis (2.42))")
    ctx.progress(f"  {label}")
    try:
        m = measure(lambda: mv.simulate_mean_value_batch(shipped, ops, duration_s=DURATION_S, fixed_rail=True,
                                                         n_save=N_SAVE, start="settled"), ctx.batch_repeats)
        res_l = m.pop("out")
        acc, rej = _steps(res_l.stats)
        out.append(_mv_row("mv_settled_batch_linear", label, m, sim_total, acc, rej, points=npts, workers=w_user,
                           batch_mode=res_l.meta["batch_mode"], params=shipped.name,
                           settled_points=sum(k == "settled" for k in res_l.meta["start"])))
    except Exception as exc:
        out.append(failed("mv_settled_batch_linear", 3, label, exc))

    # the differentiable core, vmapped, by one thread and by one thread per core (one device)
    from cyclerail import simulation as sim

    P = ctx.params.params

    def one(sched):
        ys, code = mv.solve(P, sched, n_save=2, fixed_rail=True)
        return ys["cum"]["ocv"][-1], code

    w_all = sim.default_workers()
    for w in sorted({1, w_all}):
        cid = f"mv_batch_core_{w}w"
        label = (f"mean-value model, {npts}-point batch, core meanvalue.solve (vmap, {w} thread(s)), "
                 f"{DURATION_S:g} s each")
        ctx.progress(f"  {label}")
        try:
            padded, m_pts = _pad(ops, w)
            sched = constant_schedule(padded, DURATION_S)
            g = jax.vmap(one)
            fn = jax.jit(g) if w == 1 else sim._Threaded(lambda _p, s: g(s), w)
            args = (sched,) if w == 1 else (P, sched)
            with ctx.progress.heartbeat(f"core, {w} thread(s)"):
                m = measure_compiled(fn, args, ctx.batch_repeats)
            _, code = m.pop("out")
            bad = int(np.sum(np.asarray(code)[:npts] != 0))
            out.append(row(cid, 3, label, model="mean-value", points=npts, padded_points=m_pts, workers=w,
                           batch_mode="vmap", simulated_s=sim_total, wall_per_sim_s=m["wall_s"] / sim_total,
                           vs_thesis=THESIS_MEAN_VALUE_S_PER_S / (m["wall_s"] / sim_total), failed_points=bad,
                           **({"status": f"failed: {bad} point(s) did not solve"} if bad else {}), **m))
        except Exception as exc:
            out.append(failed(cid, 3, label, exc))
    return out


# one sequential drive-cycle run in a fresh process whose XLA CPU client has a one-thread pool
# (cyclerail.runtime.serial_cpu_runtime), as `cyclerail simulate --model mean-value --inputs` runs it
_SERIAL_SNIPPET = r"""
import json, statistics, sys, time
import numpy as np
import cyclerail as cr
serial = cr.runtime.serial_cpu_runtime()
from cyclerail import meanvalue as mv
from cyclerail.inputs import DRIVE_CYCLE_20MIN
ps = cr.load_params(sys.argv[1])
run = lambda: mv.simulate_mean_value(ps, DRIVE_CYCLE_20MIN, n_save=int(sys.argv[3]))
t = time.perf_counter(); res = run(); first = time.perf_counter() - t
times = []
for _ in range(int(sys.argv[2])):
    t = time.perf_counter(); res = run(); times.append(time.perf_counter() - t)
print("SERIAL_JSON " + json.dumps(dict(serial=serial, first_s=first, times_s=times, wall_s=statistics.median(times),
      accepted=int(np.sum(res.stats["accepted_steps"])), rejected=int(np.sum(res.stats["rejected_steps"])),
      sim_s=float(res.time_s[-1] - res.time_s[0]))))
"""

# The drive cycle's rows are the measured (current, injection time) combinations at 1500 bar
# (cyclerail.inputs.drive_cycle_20min_rows), so only a set calibrated to those points runs it in
# normal operation: the shipped mean-value calibration of each leakage law. With the uncalibrated
# xpi_default the pump over-delivers at these currents, the rail reaches the MDV trigger (3100 bar)
# at t = 0.19 s and the remaining 20 minutes are the MDV's limp-home regulation at ~1000 bar, which
# is what the drive-cycle rows of runs A-G (before session 13, 2026-12-13) measured.
DRIVE_CYCLE_PARAMS = {"physical": "xpi_calibrated", "linear": "xpi_calibrated_linear"}


def _rail_record(res) -> dict:
    """Rail-pressure range of a drive-cycle result (an untimed run of the case saved every
    second; its summary window is the whole run) and, if the MDV tripped, the row's status; the
    trip time is the result's ``mdv_trip_time_s``, the first saved second with the MDV latch set
    (it holds once tripped)."""
    s = res.summary
    trip_s = float(s["mdv_trip_time_s"]) if s["mdv_tripped"] else None
    rec = dict(rail_min_bar=float(s["min_p_rail_bar"]), rail_median_bar=float(np.median(res.traces["p_rail"])),
               rail_max_bar=float(s["max_p_rail_bar"]), mdv_trip_s=trip_s)
    if trip_s is not None:
        rec["status"] = (f"invalid: the MDV tripped by t = {trip_s:.2f} s, so the run is the MDV's limp-home "
                         "regulation, not the drive cycle")
    return rec


def _drive_cycle_serial(ctx, rec: dict) -> dict:
    """The physical-leakage drive cycle in the one-thread pool; ``rec``: the :func:`_rail_record`
    of the same case from this process (same set, options and inputs: the pool changes the speed,
    not the run)."""
    import json
    import subprocess
    import sys

    name = DRIVE_CYCLE_PARAMS["physical"]
    label = (f"mean-value model, 20-minute drive cycle, {name}, physical leakage, fresh process with a one-thread "
             "XLA pool (cyclerail.runtime.serial_cpu_runtime, as the CLI runs one sequential run)")
    ctx.progress(f"  {label}")
    p = subprocess.run([sys.executable, "-c", _SERIAL_SNIPPET, name, str(ctx.repeats), str(N_SAVE)],
                       capture_output=True, text=True, timeout=1800)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("SERIAL_JSON ")]
    if p.returncode != 0 or not line:
        return row("mv_drive_cycle_serial", 3, label, status=f"failed: exit {p.returncode}: {p.stderr.strip()[-300:]}")
    d = json.loads(line[-1].split(" ", 1)[1])
    if not d["serial"]:
        return unavailable("mv_drive_cycle_serial", 3, label, "serial_cpu_runtime() made no change here "
                           "(one usable core, or not Linux)")
    m = {"first_s": d["first_s"], "wall_s": d["wall_s"], "times_s": d["times_s"], "repeats": len(d["times_s"]),
         "compile_s": max(d["first_s"] - d["wall_s"], 0.0)}
    return _mv_row("mv_drive_cycle_serial", label, m, d["sim_s"], d["accepted"], d["rejected"], points=1,
                   leakage="physical", params=name, xla_pool="one thread", **rec)


def case_drive_cycle(ctx) -> list[dict]:
    """The shipped 20-minute drive cycle, free rail, with each leakage law of the mean-value model
    and the shipped calibration of that law (:data:`DRIVE_CYCLE_PARAMS`, not the suite's
    ``--params``: the run must stay below the MDV trigger, and a row whose MDV trips is marked
    invalid): the physical cycle-average (default, a Gauss quadrature in every right-hand side)
    with ``xpi_calibrated`` and the thesis's linear fit (2.42) with ``xpi_calibrated_linear``; then
    the physical one again in a fresh process with a one-thread XLA pool (:mod:`cyclerail.runtime`:
    how the CLI runs a single sequential run; this process keeps the default pool for the
    batches). Each row records the rail-pressure range of the run (from an untimed run of the same
    case saved every second)."""
    import cyclerail as cr
    from cyclerail import meanvalue as mv
    from cyclerail.inputs import DRIVE_CYCLE_20MIN

    out, recs = [], {}
    for leak, cid in (("physical", "mv_drive_cycle"), ("linear", "mv_drive_cycle_linear")):
        name = DRIVE_CYCLE_PARAMS[leak]
        label = (f"mean-value model, 20-minute drive cycle (cyclerail/data/drive_cycle_20min.csv), free rail, "
                 f"{name}, {leak} leakage")
        opts = mv.MeanValueOptions(leakage=leak)
        try:
            ps = cr.load_params(name)
            m = measure(lambda: mv.simulate_mean_value(ps, DRIVE_CYCLE_20MIN, n_save=N_SAVE, options=opts),
                        ctx.repeats)
        except Exception as exc:
            out.append(failed(cid, 3, label, exc))
            continue
        res = m.pop("out")
        block(res.means)
        acc, rej = _steps(res.stats)
        sim_s = float(res.time_s[-1] - res.time_s[0])
        rec = recs[leak] = _rail_record(mv.simulate_mean_value(ps, DRIVE_CYCLE_20MIN, save_dt_s=1.0, options=opts))
        out.append(_mv_row(cid, label, m, sim_s, acc, rej, points=1, leakage=leak, params=name, **rec))
    out.append(_drive_cycle_serial(ctx, recs.get("physical", {})))
    return out
