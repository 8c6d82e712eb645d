"""What holds the explicit solver's step size: eigen-analysis of the cycle model along a trajectory.

    python -m benchmarks.stiffness [--point RPM,IMV_A|IMV_%,ET_MS,RAIL_BAR] [--revolutions 1] [--every-deg 10]

Runs the cycle model (``cyclerail.simulation`` production settings: FastTsit5, PID rtol = atol
= 1e-6, fixed rail) for ``--revolutions`` from ``cycle.initial_state`` and records every step
(``SaveAt(steps=True)``). Every ``--every-deg`` crank degrees it prints

* the median step size ``h`` of the 100 steps around that angle,
* the eigenvalue of largest modulus ``λ`` of the Jacobian of the flat right-hand side
  (``jax.jacfwd``) at that step, and ``h·|λ|``,
* the three states with the largest components of its eigenvector.

``h·|λ|`` ≈ 3.5 is the edge of Tsit5's stability region on the negative real axis: where the
column sits there the step is set by stability, not by accuracy, and a tighter or looser
tolerance would not change it. Default point: the first training row (500 rpm, 1.61 A,
0.108 ms, 2200 bar), one of the slowest points of the 41-point benchmark batch.

Measured 2026-12-12 (2-core development CPU; ``--point 500,1.61,0.108,2200``; 277 k steps for one
revolution, 0.12 s): during intake h|λ| = 3.3–3.6 at 34 of 36 sampled angles, λ real,
−(1–22)·10⁶ 1/s, eigenvector (chamber_q, p_lp2, icv_v): the chamber and the HPP gallery
equalising through a wide-open ICV at a pressure difference of ~0.005 bar (laminar flow-number
regime of (2.14)–(2.15): the ICV conductance is large), i.e. the two volumes' liquid
compressibility against the valve conductance, ``G β (1/(ρ V_chamber) + 1/(ρ V_gallery))``.
The ICV of this throttled point chatters on its seat (the plunger floats above the cam; the
gallery pressure oscillates between 1 and 2 bar with every bounce), so the valve is often
wide open with a small pressure difference. The OCV/contact modes (|λ| ≈ 7.5·10⁵, complex)
limit the discharge phase at h|λ| ≈ 1.5–2.5.
"""

from __future__ import annotations

import argparse

import cyclerail  # noqa: F401  (first: sets up JAX for the package)

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np


def trajectory(params, op, revolutions: float, opts):
    """Every step of the production solve: (t, flat states), numpy; fixed rail."""
    import diffrax

    from cyclerail import cycle
    from cyclerail import simulation as sim

    y0t = cycle.initial_state(params, op, True)
    y0, unravel = jax.flatten_util.ravel_pytree(y0t)
    args = (params, op, True, unravel, cycle.precompute(params, op))
    n_rev = max(2, int(np.ceil(revolutions)))

    @jax.jit
    def run():
        t1 = revolutions * 2 * jnp.pi / op.speed
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(sim._flat_field), opts.make_solver(), t0=0.0, t1=t1, dt0=opts.dt0, y0=y0, args=args,
            saveat=diffrax.SaveAt(steps=True), stepsize_controller=opts.make_controller(sim._edges(params, op, n_rev)),
            max_steps=int(opts.max_steps_per_revolution * n_rev), throw=False)
        return sol.ts, sol.ys, sol.result._value

    ts, ys, code = run()
    ts, ys = np.asarray(ts), np.asarray(ys)
    ok = np.isfinite(ts)
    return ts[ok], ys[ok], int(code), y0t, args


def state_names(y0t) -> dict:
    from cyclerail import cycle

    out = {}
    for k, v in cycle.flat_state_index(y0t).items():
        if isinstance(v, dict):
            continue
        for j, i in enumerate(np.ravel(v)):
            out[int(i)] = f"{k}[{j}]" if np.size(v) > 1 else k
    return out


def main(argv=None):
    import cyclerail as cr
    from cyclerail import simulation as sim

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--point", default="500,1.61,0.108,2200",
                    help="speed rpm, IMV current A (or area %%, e.g. 50%%), ET ms, rail bar")
    ap.add_argument("--revolutions", type=float, default=1.0)
    ap.add_argument("--every-deg", type=float, default=10.0)
    a = ap.parse_args(argv)
    f_rpm, f_imv, f_et, f_bar = a.point.split(",")
    rpm = float(f_rpm)
    imv = dict(imv_area_percent=float(f_imv[:-1])) if f_imv.endswith("%") else dict(imv_current_A=float(f_imv))
    params = cr.load_params("xpi_default").params
    op = cr.operating_point(speed_rpm=rpm, injection_time_ms=float(f_et), rail_pressure_bar=float(f_bar), **imv)
    opts = sim.SolverOptions()
    ts, ys, code, y0t, args = trajectory(params, op, a.revolutions, opts)
    names = state_names(y0t)
    jac = jax.jit(jax.jacfwd(lambda t, y: sim._flat_field(t, y, args), argnums=1))
    deg = np.degrees(ts * float(op.speed))
    h = np.diff(ts, prepend=0.0)
    print(f"{op.describe()}, fixed rail; {len(ts)} steps for {a.revolutions:g} revolution(s) "
          f"({a.revolutions * 60 / rpm * 1e3:.1f} ms), result code {code}")
    print(f"{'deg':>5s} {'h (ns)':>8s} {'|lam| (1/s)':>11s} {'Re lam':>10s} {'h|lam|':>6s}  dominant states")
    for target in np.arange(0.0, 360.0 * a.revolutions, a.every_deg):
        i = int(np.searchsorted(deg, target))
        if i >= len(ts):
            break
        hm = float(np.median(h[max(i - 50, 1):min(i + 50, len(ts))]))
        w, v = np.linalg.eig(np.asarray(jac(ts[i], ys[i])))
        k = int(np.argmax(np.abs(w)))
        top = [names.get(int(j), str(j)) for j in np.argsort(-np.abs(v[:, k]))[:3]]
        print(f"{target:5.0f} {hm * 1e9:8.1f} {abs(w[k]):11.3e} {w[k].real:10.3e} {hm * abs(w[k]):6.2f}  {', '.join(top)}")


if __name__ == "__main__":
    main()
