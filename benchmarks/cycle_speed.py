"""Cycle-model speed cases of the suite: one point, the 41-point batch, cold/warm compile.

    python -m benchmarks.cycle_speed [--quick] [--out DIR]     (= python -m benchmarks --cases cycle cycle-batch compile)

1. one operating point, 1500 rpm, 50 % IMV area, rail fixed at 1500 bar (thesis Figs 2.5,
   3.2-3.5), 2 revolutions = 0.08 s, the cycle length the thesis timed (Table 3.1), from
   ``cycle.initial_state``; ``cyclerail.simulate`` as a user calls it (compiled program + host
   post-processing of the saved traces); wall s per simulated s, steps, µs per step;
2. the 41-point batch: the 31 training rows of ``shared/data/stationary_points_train.csv`` (rail
   fixed at the measured pressure) plus the 10 fixed synthetic rows :data:`SYNTHETIC` inside
   the same envelope, 2 revolutions each; the compiled batch program of
   ``cyclerail.simulate_batch`` (``simulation._compiled_batch``) with the points mapped
   (``lax.map``, the CPU default) or vectorized (``vmap``), by one thread and by one thread per
   core (``simulation.default_workers``; the points dealt round-robin into one part per thread,
   all on the one host device, ``simulation._Threaded``; "vmap", the accelerator mode, only with
   all threads: on CPU it is the slower mode, the table has the ratio), compiled ahead of time
   (``compile_s`` exact), then timed; the batch is padded to a multiple of the thread count by
   repeating the last point, as ``simulate_batch`` does, and the aggregate figure is wall s /
   (Σ simulated s of the 41 points) — the padding is paid, not counted; points whose solve fails
   (e.g. the step limit) are listed in the row (``unsolved``) and their time is counted (it was
   spent);
3. (group 7) compile time of the one-point solve in a fresh process with an empty persistent
   compilation cache (cold) and again with the cache filled (warm): first call minus second call,
   run as ``cyclerail simulate`` runs (``simulate_cli.cacheable_checks``: equinox's runtime checks
   in "nan" mode while tracing, without which JAX does not store the program).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

import cyclerail  # noqa: F401  (first: float64, and CYCLERAIL_HOST_DEVICES if set, before jax loads)

from benchmarks.common import THESIS_CYCLE_S_PER_S, TRAIN_CSV, failed, measure, measure_compiled, row, unavailable

OP = dict(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
REVOLUTIONS = 2  # 0.08 s at 1500 rpm: the thesis' tested cycle length (Table 3.1)
SAVE_STEP_DEG = 1.0

# speed rpm, IMV current A, injection time ms, rail bar: fixed rows inside the envelope of the 31
# training rows (500-2300 rpm, 0.85-1.67 A, 0.108-8.311 ms, 1000-2200 bar); tests check the envelope
QUICK_ROWS = (36, 37)  # --quick batch: the synthetic rows (1600, 1.4, 1.2, 1500) and (1800, 1.1, 3.5, 1500)

SYNTHETIC = [
    (600, 1.5, 0.8, 1600), (800, 1.3, 3.0, 1500), (1000, 1.2, 2.5, 1400), (1100, 1.6, 0.3, 2000),
    (1400, 1.0, 4.0, 1300), (1600, 1.4, 1.2, 1500), (1800, 1.1, 3.5, 1500), (2000, 0.9, 5.0, 1500),
    (2100, 1.5, 0.6, 1800), (2200, 1.2, 2.0, 1500),
]

_COMPILE_SNIPPET = r"""
import os, time, sys
os.environ["JAX_COMPILATION_CACHE_DIR"] = sys.argv[1]
import jax
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
import cyclerail as cr
from cyclerail.simulate_cli import cacheable_checks
ps = cr.load_params("xpi_default")
op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
kw = dict(revolutions=2, warmup_revolutions=0, fixed_rail=True, save_step_deg=1.0)
with cacheable_checks():  # as `cyclerail simulate` runs
    t1 = time.perf_counter()
    cr.simulate(ps, op, **kw)
    t2 = time.perf_counter()
    cr.simulate(ps, op, **kw)
    t3 = time.perf_counter()
print("COMPILE_S", (t2 - t1) - (t3 - t2), t2 - t1, t3 - t2)
"""


def batch_points(n: int | None = None):
    """The 41-point table: (batched OperatingPoint, list of (rpm, A, ms, bar)); first ``n`` rows."""
    import jax
    import jax.numpy as jnp

    import cyclerail as cr

    if not TRAIN_CSV.exists():
        raise FileNotFoundError(f"training table not found at {TRAIN_CSV} (set CYCLERAIL_SHARED_DATA)")
    ops31, rows31 = cr.read_points_csv(TRAIN_CSV)
    rows = [(float(r["engine_speed_rpm"]), float(r["imv_current_A"]), float(r["injection_time_ms"]),
             float(r["rail_pressure_bar"])) for r in rows31]
    syn = cr.stack([cr.operating_point(speed_rpm=s, imv_current_A=i, injection_time_ms=e, rail_pressure_bar=p)
                    for s, i, e, p in SYNTHETIC])
    ops = jax.tree.map(lambda a, b: jnp.concatenate([jnp.asarray(a), jnp.asarray(b)]), ops31, syn)
    rows = rows + [tuple(map(float, r)) for r in SYNTHETIC]
    if n is not None:
        ops = jax.tree.map(lambda a: a[:n], ops)
        rows = rows[:n]
    return ops, rows


def _pad(ops, multiple: int):
    import jax
    import numpy as np

    n = ops.batch_shape[0]
    m = -(-n // multiple) * multiple
    idx = np.minimum(np.arange(m), n - 1)
    return jax.tree.map(lambda a: a[idx], ops), m


def simulate_point(ctx, revolutions: int = REVOLUTIONS):
    import cyclerail as cr

    op = cr.operating_point(**OP)
    return lambda: cr.simulate(ctx.params, op, revolutions=revolutions, warmup_revolutions=0, fixed_rail=True,
                               save_step_deg=SAVE_STEP_DEG)


def case_single(ctx) -> list[dict]:
    """Case 1: one point; also stores the result in ``ctx.shared["cycle_result"]`` (scipy check)."""
    label = "cycle model, 1 point (1500 rpm, 50 % IMV, rail fixed 1500 bar), 2 rev"
    try:
        m = measure(simulate_point(ctx), ctx.repeats)
    except Exception as exc:  # the row says what broke; the suite goes on
        return [failed("cycle_single", 1, label, exc)]
    res = m.pop("out")
    ctx.shared["cycle_result"] = res
    ctx.shared["cycle_single_wall_s"] = m["wall_s"]
    sim_s = float(res.time_s[-1])
    acc, rej = int(res.stats["accepted_steps"]), int(res.stats["rejected_steps"])
    return [row("cycle_single", 1, label, model="cycle", points=1, simulated_s=sim_s,
                wall_per_sim_s=m["wall_s"] / sim_s, steps=acc + rej, accepted_steps=acc, rejected_steps=rej,
                steps_per_sim_s=(acc + rej) / sim_s, us_per_step=1e6 * m["wall_s"] / (acc + rej),
                delivered_g_s=float(res.means["hpp_delivered"]),
                vs_thesis=THESIS_CYCLE_S_PER_S / (m["wall_s"] / sim_s), **m)]


def case_batch(ctx) -> list[dict]:
    """Case 2: the 41-point batch (quick: 2 points, map, one thread per core)."""
    import jax
    import numpy as np

    import cyclerail as cr
    from cyclerail import simulation as sim

    try:
        ops, rows = batch_points()
        if ctx.quick:  # two mid-envelope synthetic rows (1600 and 1800 rpm)
            ops, rows = jax.tree.map(lambda a: a[np.array(QUICK_ROWS)], ops), [rows[i] for i in QUICK_ROWS]
    except Exception as exc:
        return [unavailable("cycle_batch", 2, "cycle model, 41-point batch", str(exc))]
    npts = len(rows)
    w_all = sim.default_workers()
    n_dev = jax.local_device_count()
    # vmap (the accelerator mode) only with all threads: on CPU it runs the points in lockstep, slower
    variants = [("map", w_all)] if ctx.quick else [("map", w) for w in sorted({1, w_all})] + [("vmap", w_all)]
    n_save = int(round(REVOLUTIONS * 360 / SAVE_STEP_DEG)) + 1
    sim_per_point = REVOLUTIONS * 2 * np.pi / np.asarray(ops.speed)
    sim_total = float(np.sum(sim_per_point))
    out = []
    for mode, w in variants:
        cid = f"cycle_batch_{mode}_{w}w"
        label = f"cycle model, {npts}-point batch, {mode}, {w} thread(s), 2 rev each"
        ctx.progress(f"  {label}")
        try:
            padded, m_pts = _pad(ops, max(w, n_dev))
            fn = sim._compiled_batch(REVOLUTIONS, n_save, True, cr.SolverOptions(), n_dev, mode, w)
            with ctx.progress.heartbeat(f"{mode}, {w} thread(s)"):
                m = measure_compiled(fn, (ctx.params.params, padded), ctx.batch_repeats)
            _, code, nacc, nrej = m.pop("out")
            code = np.asarray(code)[:npts]
            steps = (np.asarray(nacc) + np.asarray(nrej))[:npts]
            bad = [i for i in range(npts) if int(code[i]) != 0]
            out.append(row(cid, 2, label, model="cycle", points=npts, padded_points=m_pts, workers=w, devices=n_dev,
                           batch_mode=mode, simulated_s=sim_total, wall_per_sim_s=m["wall_s"] / sim_total,
                           steps=int(steps.sum()), steps_max=int(steps.max()), steps_mean=float(steps.mean()),
                           failed_points=len(bad), vs_thesis=THESIS_CYCLE_S_PER_S / (m["wall_s"] / sim_total),
                           unsolved=[{"index": i, "point": rows[i], "steps": int(steps[i]),
                                      "result": sim.result_message(int(code[i]))} for i in bad], **m))
        except Exception as exc:
            out.append(failed(cid, 2, label, exc))
    return out


def case_compile(ctx) -> list[dict]:
    """Case 7: cold and warm (persistent cache) compile of the one-point solve, fresh processes."""
    out = []
    env = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="cyclerail-jax-cache-") as cache:
        for cid, label in (("compile_cold", "compile, cycle model 1 point, cold (empty persistent cache)"),
                           ("compile_warm", "compile, cycle model 1 point, warm persistent cache")):
            ctx.progress(f"  {label} (fresh process)")
            with ctx.progress.heartbeat(cid):
                p = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET, cache], capture_output=True, text=True,
                                   env=env, timeout=1800)
            line = [ln for ln in p.stdout.splitlines() if ln.startswith("COMPILE_S")]
            if p.returncode != 0 or not line:
                out.append(row(cid, 7, label, status=f"failed: exit {p.returncode}: {p.stderr.strip()[-300:]}"))
                continue
            c, first, second = map(float, line[-1].split()[1:])
            out.append(row(cid, 7, label, model="cycle", compile_s=c, first_s=first, wall_s=second, repeats=1))
        try:
            out[-1]["cache_entries"] = len(os.listdir(cache))
        except OSError:  # pragma: no cover
            pass
    return out


def main(argv=None) -> int:
    from benchmarks.suite import main as suite_main

    return suite_main(["--cases", "cycle", "cycle-batch", "compile", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":
    sys.exit(main())
