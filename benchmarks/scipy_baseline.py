"""Case 4: the same cycle-model equations integrated by ``scipy.integrate.solve_ivp``.

What a Python user would otherwise write, in its fastest honest form: the right-hand side is
cyclerail's own :func:`cyclerail.cycle.vector_field` on the flat 39-state vector (the raveled
``cycle.initial_state`` pytree, solver units mm, m/s, bar, g — exactly what ``cyclerail.simulate``
integrates), jit-compiled ahead of time (``jax.jit(...).lower(...).compile()``), and its
Jacobian ``jax.jacfwd`` likewise, handed to ``solve_ivp`` as ``fun`` and ``jac`` (LSODA: stiff
switching Adams/BDF; BDF: variable-order BDF). Same point (1500 rpm, 50 % IMV, rail fixed at
1500 bar), same start state, same tolerances (rtol = atol = ``SolverOptions().rtol/atol`` in the
same solver units). The injector command kinks are not passed (solve_ivp has no ``step_ts``;
at this point the rail is fixed and the kinks only shape the injected flow).

Answer check: the cycle-mean delivered (OCV) flow over ``[0, t1]`` — the cumulative delivered
mass ``Σ_k cum.ocv_k(t1) / t1`` — must agree with cyclerail's ``simulate`` within 0.1 %
(``ANSWER_RTOL``); the row records the deviation and fails otherwise.

The interval is the first 45° of crank angle in quick mode (0.005 s; delivery starts at ≈ 20°),
two revolutions (0.08 s, the whole of case 1) in full mode. The speed ratio is wall s per
simulated s of scipy over that of case 1 (two revolutions; in quick mode the intervals differ,
the ratio is marked approximate).
"""

from __future__ import annotations

import time

import cyclerail  # noqa: F401

from benchmarks.common import failed, row

ANSWER_RTOL = 1e-3  # cycle-mean delivered flow: scipy within 0.1 % of cyclerail


def build_rhs(params, op, fixed_rail: bool = True):
    """``(fun, jac, y0, unravel, compile_s)``: AOT-compiled flat right-hand side and Jacobian."""
    import jax
    import jax.flatten_util
    import numpy as np

    from cyclerail import cycle

    t = time.perf_counter()
    y0, unravel = jax.flatten_util.ravel_pytree(cycle.initial_state(params, op, fixed_rail))
    consts = cycle.precompute(params, op)

    def f(t, y):
        return jax.flatten_util.ravel_pytree(cycle.vector_field(t, unravel(y), (params, op, fixed_rail, consts)))[0]

    y0n = np.asarray(y0)
    fc = jax.jit(f).lower(0.0, y0n).compile()
    jc = jax.jit(jax.jacfwd(f, argnums=1)).lower(0.0, y0n).compile()
    compile_s = time.perf_counter() - t

    def fun(t, y):
        return np.asarray(fc(t, y))

    def jac(t, y):
        return np.asarray(jc(t, y))

    fun(0.0, y0n), jac(0.0, y0n)  # first dispatch outside the timing
    return fun, jac, y0n, unravel, compile_s


def _per_call_us(fn, y0, n: int = 200) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn(1e-4, y0)
    return 1e6 * (time.perf_counter() - t) / n


def case_scipy(ctx) -> list[dict]:
    import jax.numpy as jnp
    import numpy as np
    import scipy.integrate as si

    import cyclerail as cr
    from benchmarks.cycle_speed import OP, SAVE_STEP_DEG, simulate_point

    opts = cr.SolverOptions()
    deg = 45 if ctx.quick else 720
    op = cr.operating_point(**OP)
    t1 = deg * np.pi / 180 / float(op.speed)
    base = f"scipy solve_ivp {{}} on cycle.vector_field (jit RHS + jacfwd), 1 point, {deg}°"
    try:
        res = ctx.shared.get("cycle_result")
        if res is None:  # case 1 not selected: our reference run, timed the same way
            from benchmarks.common import measure

            m = measure(simulate_point(ctx), ctx.repeats)
            res = m["out"]
            ctx.shared["cycle_single_wall_s"] = m["wall_s"]
        ours_wall_per_sim = ctx.shared["cycle_single_wall_s"] / float(res.time_s[-1])
        i = int(round(deg / SAVE_STEP_DEG))
        ours_g = float(np.sum(res.cum["ocv"][i])) * 1e3  # kg -> g
        fun, jac, y0, unravel, compile_s = build_rhs(ctx.params.params, op, True)
        rhs_us, jac_us = _per_call_us(fun, y0), _per_call_us(jac, y0, 50)
    except Exception as exc:
        return [failed("scipy", 4, base.format("setup"), exc)]
    out = []
    for method in ("LSODA", "BDF"):
        cid = f"scipy_{method.lower()}"
        label = base.format(method)
        ctx.progress(f"  {label}")
        try:
            times, sol = [], None
            for _ in range(ctx.scipy_repeats):
                t = time.perf_counter()
                with ctx.progress.heartbeat(method):
                    sol = si.solve_ivp(fun, (0.0, t1), y0, method=method, jac=jac, rtol=opts.rtol, atol=opts.atol)
                times.append(time.perf_counter() - t)
            wall = float(np.median(times))
            if not sol.success:
                out.append(row(cid, 4, label, status=f"failed: solve_ivp: {sol.message}", wall_s=wall))
                continue
            scipy_g = float(jnp.sum(unravel(jnp.asarray(sol.y[:, -1]))["cum"]["ocv"]))
            dev = abs(scipy_g - ours_g) / abs(ours_g)
            ok = dev <= ANSWER_RTOL
            wps = wall / t1
            out.append(row(
                cid, 4, label, model="cycle (scipy)", points=1, simulated_s=t1, wall_s=wall, times_s=times,
                repeats=len(times), compile_s=compile_s, wall_per_sim_s=wps, steps=int(sol.t.size - 1),
                nfev=int(sol.nfev), njev=int(sol.njev), nlu=int(sol.nlu), rhs_call_us=rhs_us, jac_call_us=jac_us,
                delivered_mean_g_s=scipy_g / t1, ours_delivered_mean_g_s=ours_g / t1, answer_rel_dev=dev,
                answer_ok=ok, answer_rtol=ANSWER_RTOL, ours_wall_per_sim_s=ours_wall_per_sim,
                slowdown_vs_ours=wps / ours_wall_per_sim, ratio_same_interval=(deg == 720),
                **({} if ok else {"status": f"failed: answer check: delivered flow off by {100 * dev:.3g} % "
                                            f"(limit {100 * ANSWER_RTOL:g} %)"})))
        except Exception as exc:
            out.append(failed(cid, 4, label, exc))
    return out
