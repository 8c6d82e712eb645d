"""Two source trees of cyclerail side by side: the same mean-value calls, alternating processes.

    git worktree add /tmp/old <REV>
    python -m benchmarks.ab_trees /tmp/old . [--cases single batch drive leak] [--rounds 2]

The machine is shared and its speed drifts from minute to minute, so a change is judged by runs
of the old and the new tree taken in turn, each in a fresh process: round 1 old, new; round 2
old, new; … Each process imports ``cyclerail`` (and ``cyclerail.kernels`` / ``cyclerail.fitting``)
from its tree, whatever the editable install points to. Cases (``xpi_default`` unless said):

* ``single``: ``simulate_mean_value`` at 1500 rpm, 50 % IMV, rail fixed at 1500 bar, 0.5 s,
  11 saved times; median of 9 calls after the first;
* ``batch``: ``simulate_mean_value_batch`` of the 41 benchmark points, 0.5 s each, with
  ``xpi_default`` (physical leakage) and ``xpi_calibrated_linear`` (the shipped mean-value set,
  linear leakage); median of 3;
* ``batch-settled``: the same with ``start="settled"`` (the benchmark's settled batch row); median
  of 9;
* ``drive``: the shipped 20-minute drive cycle, physical leakage with ``xpi_calibrated`` and
  linear leakage with ``xpi_calibrated_linear`` (session 12 ran ``xpi_default``, whose MDV trips
  at 0.19 s), in a process with a one-thread XLA pool (as the CLI); median of 3;
* ``leak``: one ``mean_plunger_leakage`` (8, 4) evaluation in a compiled loop of 20 000; best of 5;
* ``cycle``: the CYCLE model, ``cr.simulate`` at the benchmark point (1500 rpm, 50 % IMV, rail
  fixed at 1500 bar, 2 revolutions, the production solver); median of 3 calls after the first,
  with the steps and µs per step (the step count is the model's, the µs the right-hand side's),
  and the first call (its compile time: the first call less the median).

Used for README "Numerics", the mean-value step in XLA:CPU's sequential mode (session 12).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

CASES = ("leak", "single", "batch", "batch-settled", "drive", "cycle")

_CHILD = r'''
import importlib.util, sys, time
import numpy as np
root, mode = sys.argv[1], sys.argv[2]
sys.path.insert(0, root)


class _Map:  # cyclerail.kernels / cyclerail.fitting from this tree too (an editable install maps them elsewhere)
    def find_spec(self, name, path=None, target=None):
        if name in ("cyclerail.kernels", "cyclerail.fitting"):
            d = root + "/" + name.split(".")[1]
            return importlib.util.spec_from_file_location(name, d + "/__init__.py", submodule_search_locations=[d])
        return None


sys.meta_path.insert(0, _Map())
import cyclerail as cr
import cyclerail.kernels.leakage as _lk
assert cr.__file__.startswith(root) and _lk.__file__.startswith(root), (cr.__file__, _lk.__file__)
if mode == "drive":
    cr.runtime.serial_cpu_runtime()
from cyclerail import meanvalue as mv

ps = cr.load_params("xpi_default")


FIRST = {}


def med(f, n):
    t = time.perf_counter()
    f()
    FIRST["s"] = time.perf_counter() - t  # the first call: trace, compile and one run
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        r = f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), min(ts), r


if mode == "drive":
    # the shipped calibration of each leakage law (benchmarks.meanvalue_speed.DRIVE_CYCLE_PARAMS:
    # with xpi_default the drive cycle is the MDV's limp-home regulation after t = 0.19 s)
    for leak, name in (("physical", "xpi_calibrated"), ("linear", "xpi_calibrated_linear")):
        o, pd = mv.MeanValueOptions(leakage=leak), cr.load_params(name)
        m, mn, r = med(lambda: mv.simulate_mean_value(pd, cr.inputs.DRIVE_CYCLE_20MIN, options=o), 3)
        print(f"drive cycle, {name}, {leak} leakage: median {m:.3f} s (min {mn:.3f}) = {m / 1200:.3e} s/s, steps "
              f"{int(r.stats['accepted_steps'])}+{int(r.stats['rejected_steps'])}, final rail "
              f"{r.traces['p_rail'][-1]:.4f} bar")
elif mode == "single":
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    m, mn, r = med(lambda: mv.simulate_mean_value(ps, op, duration_s=0.5, fixed_rail=True, n_save=11), 9)
    print(f"one point 0.5 s: median {m * 1e3:.2f} ms (min {mn * 1e3:.2f}) = {m / 0.5:.4f} s/s, steps "
          f"{int(r.stats['accepted_steps'])}+{int(r.stats['rejected_steps'])}, delivered "
          f"{float(r.means['hpp_delivered']):.9f} g/s")
elif mode == "cycle":
    op = cr.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    m, mn, r = med(lambda: cr.simulate(ps, op, revolutions=2, warmup_revolutions=0, fixed_rail=True), 3)
    n = int(np.sum(r.stats["accepted_steps"]) + np.sum(r.stats["rejected_steps"]))
    print(f"cycle model, 2 revolutions: median {m:.3f} s (min {mn:.3f}), steps {n}, {1e6 * m / n:.2f} us per step, "
          f"delivered {float(r.means['hpp_delivered']):.6f} g/s; first call {FIRST['s']:.2f} s (compile "
          f"{FIRST['s'] - m:.2f} s)")
elif mode in ("batch", "batch-settled"):
    from benchmarks.cycle_speed import batch_points  # this tree's (its root is on sys.path)
    ops, _ = batch_points(None)
    start = "settled" if mode == "batch-settled" else "cold"
    for name in ("xpi_default", "xpi_calibrated_linear"):  # physical leakage; the shipped linear-leakage set
        pb = cr.load_params(name)
        m, mn, r = med(lambda: mv.simulate_mean_value_batch(pb, ops, 0.5, fixed_rail=True, n_save=11, start=start),
                       3 if start == "cold" else 9)
        print(f"41 points 0.5 s, {name}, {start} start: median {m * 1e3:.1f} ms (min {mn * 1e3:.1f}) = "
              f"{m / (41 * 0.5):.2e} s per op-point-s, delivered sum {np.sum(r.means['hpp_delivered']):.9f} g/s")
else:
    import jax
    import jax.numpy as jnp
    P, N = ps.params, 20000

    @jax.jit
    def loop(x, P):
        def body(i, x):
            return x + 1e-27 * mv.mean_plunger_leakage(P, 157.0, 313.15, 1.5e8 * x, 2e5, 1e-4, 830.0, 2e-3, 8,
                                                       ramp_points=4)
        return jax.lax.fori_loop(0, N, body, x)

    m, mn, r = med(lambda: jax.block_until_ready(loop(jnp.asarray(1.0), P)), 5)
    print(f"leakage quadrature (8, 4): {1e6 * mn / N:.2f} us per evaluation (best of 5 loops of {N})")
'''


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", type=Path, help="root of the first tree (e.g. a git worktree of the old revision)")
    ap.add_argument("new", type=Path, help="root of the second tree")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--rounds", type=int, default=2)
    a = ap.parse_args(argv)
    for case in a.cases:
        for k in range(a.rounds):
            for tag, root in (("old", a.old.resolve()), ("new", a.new.resolve())):
                p = subprocess.run([sys.executable, "-c", _CHILD, str(root), case], cwd=root, capture_output=True,
                                   text=True)
                lines = p.stdout.strip().splitlines() or [f"failed (exit {p.returncode}): {p.stderr.strip()[-400:]}"]
                for line in lines:
                    print(f"round {k + 1} {tag:3s} {line}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
