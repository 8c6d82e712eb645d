"""Cycle-model speed: wall seconds per simulated second, batch throughput, compile times.

    python -m benchmarks.cycle_speed [--quick] [--json FILE]

Every figure is measured in this one run, side by side, and reported also as a ratio to the
thesis' Table 3.1 (cycle model > 2000 s/s, mean-value < 2 s/s). Absolute seconds are printed for
the record but nothing asserts them (the machines are shared and noisy).

Cases
1. one operating point, 1500 rpm, 50 % IMV area, rail fixed at 1500 bar (thesis Figs 2.5, 3.2-3.5);
2. the 41-point batch: the 31 training rows of shared/data/stationary_points_train.csv (rail fixed
   at the measured pressure) plus 10 synthetic rows inside the same envelope, with the points
   vectorized (``vmap``) or mapped (``lax.map``), on one device and sharded over the host's
   devices (``XLA_FLAGS=--xla_force_host_platform_device_count``);
3. compile time of the one-point solve in a fresh process with an empty persistent compilation
   cache (cold) and again with the cache filled (warm).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cyclerail  # noqa: F401  (first: asks XLA for one host device per core before jax loads)

THESIS_CYCLE_S_PER_S = 2000.0  # thesis Table 3.1: "> 2000"
THESIS_MEAN_VALUE_S_PER_S = 2.0  # thesis Table 3.1: "< 2"

SYNTHETIC = [  # speed rpm, IMV current A, injection ms, rail bar: inside the App. C envelope
    (600, 1.5, 0.8, 1600), (800, 1.3, 3.0, 1500), (1000, 1.2, 2.5, 1400), (1100, 1.6, 0.3, 2000),
    (1400, 1.0, 4.0, 1300), (1600, 1.4, 1.2, 1500), (1800, 1.1, 3.5, 1500), (2000, 0.9, 5.0, 1500),
    (2100, 1.5, 0.6, 1800), (2200, 1.2, 2.0, 1500),
]

_COMPILE_SNIPPET = r"""
import time, sys
t0 = time.perf_counter()
import jax
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
import cyclerail as cr
ps = cr.load_params()
op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
t1 = time.perf_counter()
cr.simulate(ps, op, revolutions=2, warmup_revolutions=0, fixed_rail=True)
t2 = time.perf_counter()
cr.simulate(ps, op, revolutions=2, warmup_revolutions=0, fixed_rail=True)
t3 = time.perf_counter()
print((t2 - t1) - (t3 - t2))
"""


def machine() -> dict:
    import diffrax
    import jax

    cpu = platform.processor() or ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "jax": jax.__version__, "diffrax": diffrax.__version__,
            "devices": jax.local_device_count(), "python": sys.version.split()[0],
            "date": time.strftime("%Y-%m-%d")}


def _timed(fn, repeats: int) -> float:
    best = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best.append(time.perf_counter() - t)
    best.sort()
    return best[len(best) // 2]


def batch_points():
    import csv

    import cyclerail as cr

    rows = []
    data = Path(__file__).resolve().parents[2] / "shared" / "data" / "stationary_points_train.csv"
    if data.exists():
        for r in csv.DictReader(open(data)):
            rows.append((float(r["engine_speed_rpm"]), float(r["imv_current_A"]), float(r["injection_time_ms"]),
                         float(r["rail_pressure_bar"])))
    rows += SYNTHETIC
    pts = [cr.operating_point(speed_rpm=s, imv_current_A=i, injection_time_ms=e, rail_pressure_bar=p)
           for s, i, e, p in rows]
    return cr.stack(pts), rows


def run(quick: bool = False) -> dict:
    import jax
    import numpy as np

    import cyclerail as cr
    from cyclerail import simulation as sim

    ps = cr.load_params()
    revs = 2 if quick else 4
    rep = 1 if quick else 3
    out = {"machine": machine(), "quick": quick, "cases": []}

    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    f = lambda: cr.simulate(ps, op, revolutions=revs, warmup_revolutions=0, fixed_rail=True, save_step_deg=1.0)  # noqa: E731
    t = time.perf_counter()
    res = f()
    first = time.perf_counter() - t
    wall = _timed(f, rep)
    sim_s = float(res.time_s[-1])
    steps = int(res.stats["accepted_steps"]) + int(res.stats["rejected_steps"])
    out["cases"].append({"case": "cycle model, 1 point (1500 rpm, 50 % IMV, 1500 bar)", "wall_s": wall,
                         "simulated_s": sim_s, "wall_per_sim_s": wall / sim_s, "steps": steps,
                         "us_per_step": 1e6 * wall / steps, "first_call_s": first,
                         "vs_thesis_cycle": THESIS_CYCLE_S_PER_S / (wall / sim_s)})

    ops, rows = batch_points()
    if quick:
        ops = jax.tree.map(lambda a: a[:4], ops)
        rows = rows[:4]
    n = len(rows)
    brevs = 2
    for mode, n_dev in [(m, d) for m in ("map", "vmap") for d in sorted({1, jax.local_device_count()})]:
        def fb():
            fn = sim._compiled_batch(brevs, int(brevs * 360 / 2.0) + 1, True, cr.SolverOptions(), n_dev, mode)
            r = fn(ps.params, ops)
            jax.block_until_ready(r)
            return r
        fb()  # compile
        wall_b = _timed(fb, 1)
        r = fb()
        sim_total = float(np.sum(brevs * 2 * np.pi / np.asarray(ops.speed)))
        out["cases"].append({"case": f"cycle model, {n}-point batch, {mode}, {n_dev} device(s)", "wall_s": wall_b,
                             "simulated_s": sim_total, "wall_per_sim_s": wall_b / sim_total,
                             "steps_max": int(np.max(r[2])), "steps_mean": float(np.mean(r[2]))})

    if not quick:
        with tempfile.TemporaryDirectory() as cache:
            times = []
            for _ in range(2):
                p = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET, cache], capture_output=True, text=True)
                times.append(float(p.stdout.strip().splitlines()[-1]) if p.returncode == 0 else float("nan"))
        out["cases"].append({"case": "compile, cold (empty persistent cache)", "wall_s": times[0]})
        out["cases"].append({"case": "compile, warm persistent cache", "wall_s": times[1]})
    return out


def table(result: dict) -> str:
    m = result["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores, {m['devices']} host device(s), jax {m['jax']}, "
             f"diffrax {m['diffrax']}, {m['date']}", "",
             "| case | wall s | simulated s | wall s per simulated s | × faster than thesis cycle model |",
             "|---|---|---|---|---|"]
    for c in result["cases"]:
        wps = c.get("wall_per_sim_s")
        lines.append(f"| {c['case']} | {c['wall_s']:.3g} | {c.get('simulated_s', float('nan')):.3g} | "
                     f"{wps if wps is None else f'{wps:.3g}'} | "
                     f"{'' if wps is None else f'{THESIS_CYCLE_S_PER_S / wps:.0f}'} |")
    lines.append(f"| thesis Table 3.1, cycle model (Simulink) | | | > {THESIS_CYCLE_S_PER_S:g} | 1 |")
    lines.append(f"| thesis Table 3.1, mean-value model | | | < {THESIS_MEAN_VALUE_S_PER_S:g} | |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a few seconds: small batch, one repeat, no compile cases")
    ap.add_argument("--json", help="write the results here")
    a = ap.parse_args(argv)
    res = run(quick=a.quick)
    print(table(res))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
