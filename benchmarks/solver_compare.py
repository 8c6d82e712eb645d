"""diffrax.Tsit5 vs cyclerail.solver.FastTsit5 on the cycle model: µs per step, s per simulated s.

    python -m benchmarks.solver_compare [--revolutions 2] [--repeats 3]
    python -m benchmarks.solver_compare --training-cases 1,8,15,25,41 --revolutions 4

The second form compares FastTsit5 with the cycle stationary solve's Ros34PW2 at training points
(function ``training_cases``). Measured 2026-12-13 (session 10, one process, other core idle)::

    case   rpm     A solver                 steps  us/step  wall s  delivered     inlet rail bal.
       1   500 1.610 FastTsit5 1e-6        326718     48.4   15.81     0.8217    2.1142    0.4909
       1   500 1.610 Ros34PW2 1e-4 J/4      79203    128.9   10.21     0.8139    2.1194    0.4820
       8   700 1.450 FastTsit5 1e-6       1452877     47.9   69.64     6.0937    7.4914   -0.4000
       8   700 1.450 Ros34PW2 1e-4 J/4     140343    125.7   17.64     6.0920    7.4740   -0.4011
      15  1200 1.450 FastTsit5 1e-6        742834     46.0   34.13     7.6135    8.4620    1.0967
      15  1200 1.450 Ros34PW2 1e-4 J/4      79611    116.7    9.29     7.6734    8.5072    1.1589
      25  1900 1.450 FastTsit5 1e-6        183340     46.4    8.50     7.9724    9.2511   -0.3398
      25  1900 1.450 Ros34PW2 1e-4 J/4      37329    110.9    4.14     8.3828    9.3469    0.0802
      41  2300 0.850 FastTsit5 1e-6         67519     48.3    3.26    54.4078   56.0634    1.9075
      41  2300 0.850 Ros34PW2 1e-4 J/4      25063    116.8    2.93    54.4033   56.0524    1.9060

(taken through ``simulation._compiled`` directly, before the function went through
``cr.simulate``: the same compiled program).

Case: 1500 rpm, 50 % IMV area, rail fixed at 1500 bar (``fixed_rail=True``), 2 revolutions from
``cycle.initial_state``; the flat 39-state right-hand side as in ``cyclerail.simulation``; PID
controller rtol = atol = 1e-6 (solver units), pcoeff = icoeff = 0.3, dt0 = 1e-7 (the
``SolverOptions`` defaults), ``SaveAt(ts=<361 points>, fn=<cumulative masses>)``, ``throw=False``.
Every solver is compiled once, then timed ``--repeats`` times interleaved with the others; the
best time is reported (the development machine is shared, so the minimum is the stable figure).

Rows:

* ``diffrax.Tsit5``: the reference;
* ``diffrax.Tsit5 y0(1+2^-52)``: the reference again with the initial state moved by one ulp.
  This row is the noise floor of any comparison: the model's step sequence is chaotic under
  last-bit changes (valve contacts, the controller at the stability boundary), so two correct
  implementations that round differently take different (same-sized) step sequences and agree
  only to the integration error, not to rounding;
* ``FastTsit5``: the same tableau, stages unrolled (``cyclerail/solver.py``);
* with ``--variants``: ``FastTsit5(unroll=False)`` (stage loop, shorter compile) and
  ``FastTsit5(isolate_stages=False)`` (no ``lax.cond`` around the stages: shows what the
  ``SaveAt(ts)`` buffers cost a straight-line step on XLA:CPU).

Columns: accepted/rejected steps, µs per step (accepted + rejected), wall seconds per simulated
second, compile seconds, the delivered mass ``Σ_k cum.ocv_k(t1)`` (g, all plungers, over the run)
and its relative deviation from the reference.

Measured 2026-12-12, 2-core development CPU shared with two other jobs (load ≈ 4), jax 0.10.2,
diffrax 0.7.2, ``taskset -c 1 python -m benchmarks.solver_compare --variants``::

    solver                             acc/rej  us/step s per sim s compile s    delivered g rel. dev.
    diffrax.Tsit5                  55180/4094      73.7        54.6       6.3    4.820030772   0.0e+00
    diffrax.Tsit5 y0(1+2^-52)      55229/3874      74.1        54.7       nan    4.820031370   1.2e-07
    FastTsit5                      55336/3865      20.5        15.2      14.5    4.820031882   2.3e-07
    FastTsit5(unroll=False)        55264/3585      21.5        15.8       8.8    4.820031766   2.1e-07
    FastTsit5(isolate_stages=F)    55336/3865      60.1        44.5      15.8    4.820031882   2.3e-07

Unpinned on the same machine: diffrax.Tsit5 108.9, FastTsit5 30.3 µs/step (3.6×). The "compile s"
column is the first call minus the best call (compilation plus tracing).

``--driver``: the same point through the production driver (``cyclerail.simulation``, what
``cr.simulate`` runs: 0.5° grid, every trace, ``step_ts``), per ``SolverOptions`` variant, with
trace / lower / XLA-compile seconds. 2026-12-12, ``taskset -c 1 python -m benchmarks.solver_compare
--driver`` while the other core ran tests, after the driver saves states only (traces evaluated
after the loop)::

    variant                            steps  us/step s per sim s  trace s  lower s   XLA s
    FastTsit5, stage loop (default)    59244     28.3        20.9     0.91     0.34    8.60
    FastTsit5, unrolled stages         59315     31.9        23.7     2.16     0.42   11.95
    diffrax.Tsit5                      59114     85.4        63.1     0.84     0.41    7.49

(before that change, with every trace saved inside the loop: 30.8 / 35.7 / 85.4 µs per step,
1.95 / 3.26 / 1.79 s to trace). After the ramp smoothing and hoisting (README "Numerics"),
same command, 2026-12-12, the other core running a calibration::

    variant                            steps  us/step s per sim s  trace s  lower s   XLA s
    FastTsit5, stage loop (default)    59260     21.3        15.8     1.85     0.36   10.63
      same, hoist=False                59170     22.7        16.8     0.99     0.31   11.74
    FastTsit5, unrolled stages         59260     19.5        14.5     1.92     0.52   16.49
    diffrax.Tsit5                      59389     68.2        50.6     1.15     0.39   10.00
 In this driver the stage loop is the faster variant in both
compile and step, unlike the bare loop above: ``SolverOptions.unroll_stages=False`` is the default.
"""

from __future__ import annotations

import argparse
import time

import cyclerail  # noqa: F401  (first: package-level jax configuration)
import diffrax
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from cyclerail import cycle, operating, parameters
from cyclerail.solver import FastTsit5, Ros34PW2


def build(revolutions: int):
    P = parameters.load("xpi_default").params
    op = operating.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    y0_tree = cycle.initial_state(P, op, True)
    y0, unravel = jax.flatten_util.ravel_pytree(y0_tree)
    C = cycle.precompute(P, op)
    t1 = revolutions * 2 * np.pi / float(op.speed)

    def f(t, y, args):
        return jax.flatten_util.ravel_pytree(cycle.vector_field(t, unravel(y), (P, op, True, C)))[0]

    def delivered(t, y, args):
        return jnp.sum(unravel(y)["cum"]["ocv"])

    def make(solver, tol=1e-6):
        @jax.jit
        def run(y0):
            sol = diffrax.diffeqsolve(
                diffrax.ODETerm(f), solver, 0.0, t1, 1e-7, y0,
                stepsize_controller=diffrax.PIDController(rtol=tol, atol=tol, pcoeff=0.3, icoeff=0.3),
                saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, t1, 361), fn=delivered),
                max_steps=200_000 * revolutions, throw=False,
            )
            return sol.ys, sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"], sol.result._value

        return run

    make.jacobian = cycle.stiff_jacobian(y0_tree)
    return y0, t1, make


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--revolutions", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--variants", action="store_true",
                    help="also FastTsit5(unroll=False) and FastTsit5(isolate_stages=False)")
    ap.add_argument("--rosenbrock", action="store_true",
                    help="also Ros34PW2 with cycle.stiff_jacobian (J every 1 and 4 steps) at rtol=atol=1e-4")
    ap.add_argument("--driver", action="store_true",
                    help="instead: the production driver (cyclerail.simulation, as cr.simulate: crank-angle "
                         "grid of 0.5 deg, every trace saved) with SolverOptions(unroll_stages=False / True) "
                         "and solver='tsit5'; trace, lower and XLA-compile seconds separately")
    ap.add_argument("--training-cases", default=None, metavar="N,N,...",
                    help="instead: FastTsit5 (1e-6) against Ros34PW2 (1e-4, J every 4 steps) through the production "
                         "driver at these cases of the training table (xpi_calibrated_cycle, rail held at the "
                         "measured pressure; --revolutions, means over all but the first 2)")
    a = ap.parse_args(argv)
    if a.training_cases:
        return training_cases([int(c) for c in a.training_cases.split(",")], a.revolutions)
    if a.driver:
        return driver(a.revolutions, a.repeats)

    y0, t1, make = build(a.revolutions)
    y0_ulp = y0 * (1 + 2.0**-52)
    cases = [
        ("diffrax.Tsit5", make(diffrax.Tsit5()), y0),
        ("diffrax.Tsit5 y0(1+2^-52)", None, y0_ulp),  # same compiled function
        ("FastTsit5", make(FastTsit5()), y0),
    ]
    cases[1] = (cases[1][0], cases[0][1], y0_ulp)
    if a.variants:
        cases += [("FastTsit5(unroll=False)", make(FastTsit5(unroll=False)), y0),
                  ("FastTsit5(isolate_stages=F)", make(FastTsit5(isolate_stages=False)), y0)]

    if a.rosenbrock:
        cases += [("Ros34PW2 1e-4 J/step", make(Ros34PW2(jacobian=make.jacobian), 1e-4), y0),
                  ("Ros34PW2 1e-4 J/4 steps", make(Ros34PW2(jacobian=make.jacobian, jacobian_every=4), 1e-4), y0)]
    compile_s, out = {}, {}
    for name, fn, y in cases:
        t = time.perf_counter()
        r = jax.block_until_ready(fn(y))
        compile_s[name] = time.perf_counter() - t  # includes the first run
        out[name] = r
    best = dict(zip([c[0] for c in cases], _interleaved_best([lambda fn=fn, y=y: fn(y) for _, fn, y in cases],
                                                             a.repeats)[0]))

    ref = float(out["diffrax.Tsit5"][0][-1])
    _table_head(f"cycle model, 1500 rpm, fixed rail 1500 bar, {a.revolutions} rev = {t1 * 1e3:.1f} ms simulated; "
                f"PID rtol=atol=1e-6; {jax.devices()[0].platform}, best of {a.repeats}",
                f"{'solver':29s} {'acc/rej':>12s} {'us/step':>8s} {'s per sim s':>11s} {'compile s':>9s} "
                f"{'delivered g':>14s} {'rel. dev.':>9s} result")
    for name, _, _ in cases:
        ys, acc, rej, res = out[name]
        n = int(acc) + int(rej)
        m = float(ys[-1])
        first = compile_s[name] - best[name] if name != "diffrax.Tsit5 y0(1+2^-52)" else float("nan")
        print(f"{name:29s} {int(acc):>6d}/{int(rej):<5d} {best[name] / n * 1e6:8.1f} {best[name] / t1:11.1f} "
              f"{first:9.1f} {m:14.9f} {abs(m - ref) / abs(ref):9.1e} {int(res)}")
    print(f"speed-up FastTsit5 vs diffrax.Tsit5 (wall per simulated s): "
          f"{best['diffrax.Tsit5'] / best['FastTsit5']:.2f}x")


def _table_head(title: str, header: str) -> None:
    """Print a result table's title, column header and rule (the three tables of this module)."""
    print(title)
    print(header)
    print("-" * len(header))


def _interleaved_best(calls, repeats: int):
    """Best wall time of each (already compiled) call over ``repeats`` rounds, the calls
    interleaved within a round (a shared machine's load then hits them alike); and each call's
    last output."""
    best, outs = [np.inf] * len(calls), [None] * len(calls)
    for _ in range(repeats):
        for i, call in enumerate(calls):
            t = time.perf_counter()
            outs[i] = jax.block_until_ready(call())
            best[i] = min(best[i], time.perf_counter() - t)
    return best, outs


def driver(revolutions: int, repeats: int):
    """The production driver (``simulation._compiled``, what ``cr.simulate`` calls) per solver setting."""
    from cyclerail import simulation as sim

    P = parameters.load("xpi_default").params
    op = operating.operating_point(speed_rpm=1500, imv_area_percent=50, rail_pressure_bar=1500)
    n_save = revolutions * 720 + 1
    t1 = revolutions * 2 * np.pi / float(op.speed)
    variants = [("FastTsit5, stage loop (default)", sim.SolverOptions()),
                ("  same, hoist=False", sim.SolverOptions(hoist=False)),
                ("FastTsit5, unrolled stages", sim.SolverOptions(unroll_stages=True)),
                ("diffrax.Tsit5", sim.SolverOptions(solver="tsit5"))]
    rows, fns = [], []
    for name, opts in variants:
        f = sim._compiled(revolutions, n_save, True, opts)
        t = time.perf_counter()
        traced = f.trace(P, op)
        t_a = time.perf_counter()
        lowered = traced.lower()
        t_b = time.perf_counter()
        compiled = lowered.compile()
        t_c = time.perf_counter()
        fns.append(compiled)
        rows.append(dict(name=name, trace=t_a - t, lower=t_b - t_a, compile=t_c - t_b))
    best, outs = _interleaved_best([lambda fn=fn: fn(P, op) for fn in fns], repeats)
    for r, b, out in zip(rows, best, outs):
        r["best"] = b
        r["steps"] = int(out[2]) + int(out[3])
        r["delivered"] = float(jnp.sum(out[0]["cum"]["ocv"][-1]))
    _table_head(f"production driver, 1500 rpm, fixed rail 1500 bar, {revolutions} rev, {n_save} saved points; "
                f"best of {repeats}",
                f"{'variant':32s} {'steps':>7s} {'us/step':>8s} {'s per sim s':>11s} {'trace s':>8s} {'lower s':>8s} "
                f"{'XLA s':>7s} {'delivered g':>13s}")
    for r in rows:
        print(f"{r['name']:32s} {r['steps']:7d} {r['best'] / r['steps'] * 1e6:8.1f} {r['best'] / t1:11.1f} "
              f"{r['trace']:8.2f} {r['lower']:8.2f} {r['compile']:7.2f} {r['delivered']:13.9f}")


def training_cases(cases, revolutions: int):
    """FastTsit5 (the ``simulate`` default) against :func:`cyclerail.stationary.cycle_stationary_solver`
    (Ros34PW2) through ``cr.simulate`` at training points (fixed rail at the measured pressure,
    ``xpi_calibrated_cycle``, 2 warm-up revolutions): steps, µs per step, wall seconds of one call
    after the compiling one, and the cycle means (delivered, inlet, rail balance as the
    stationary solve takes it, g/s), which the two solvers must give alike within the point's
    cycle-to-cycle scatter."""
    import cyclerail as cr
    from cyclerail import simulation as sim
    from cyclerail import stationary as st

    if revolutions < 4 or revolutions % 2:
        raise SystemExit("--training-cases needs an even --revolutions >= 4 (2 warm-up + whole 720° cycles)")
    ps = cr.load_params("xpi_calibrated_cycle")
    ops, rows = operating.read_points_csv(operating.TRAINING_POINTS_CSV)
    names = [r["case"] for r in rows]
    ros = st.cycle_stationary_solver()
    variants = [(f"FastTsit5 {sim.SolverOptions().rtol:g}", sim.SolverOptions()),
                (f"Ros34PW2 {ros.rtol:g} J/{ros.jacobian_every}", ros)]
    _table_head(f"cr.simulate, fixed rail at the measured pressure, {revolutions} revolutions, means over the last "
                f"{revolutions - 2}; xpi_calibrated_cycle",
                f"{'case':>4s} {'rpm':>5s} {'A':>5s} {'solver':18s} {'steps':>9s} {'us/step':>8s} {'wall s':>7s} "
                f"{'delivered':>10s} {'inlet':>9s} {'rail bal.':>9s}")
    for c in cases:
        i = names.index(str(c))
        op = jax.tree.map(lambda x: x[i], ops)
        for name, o in variants:
            kw = dict(revolutions=revolutions, warmup_revolutions=2, fixed_rail=True, save_step_deg=2.0, options=o)
            cr.simulate(ps, op, **kw)
            t = time.perf_counter()
            res = cr.simulate(ps, op, **kw)
            wall = time.perf_counter() - t
            bal, m = st._cycle_rail_balance(res)
            n = int(res.stats["accepted_steps"]) + int(res.stats["rejected_steps"])
            print(f"{c:>4d} {rows[i]['engine_speed_rpm']:>5s} {rows[i]['imv_current_A']:>5s} {name:18s} {n:9d} "
                  f"{wall / n * 1e6:8.1f} {wall:7.2f} {m['hpp_delivered']:10.4f} {m['hpp_inlet']:9.4f} "
                  f"{float(bal):9.4f}", flush=True)


if __name__ == "__main__":
    main()
