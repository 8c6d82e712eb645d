"""The mean-value model of the XPI system (thesis 2.6 "mean value model" parts, 2.7).

A second assembly of the *same* kernels and the *same* parameter schema as the cycle model
(:mod:`cyclerail.cycle`; every parameter set runs in both, and each model's shipped default is its
own calibration, :data:`cyclerail.parameters.DEFAULT_SETS`): the pump is described by its time-averaged flows instead of plungers and
valves, so the model has no crank-angle dynamics and can simulate tens of minutes (the thesis'
reason for it).

What is shared, literally
-------------------------
The low-pressure system (LPP, suction filter, relief valve, air bleed, IMV, venturi) is the cycle
model's own function :func:`cyclerail.cycle.low_pressure_flows`; the fuel line → rail orifice,
the MDV and the HPV coil/ball (:func:`system_flows`) call the same kernels with the same
arguments and smoothing widths as :func:`cyclerail.cycle.evaluate`, and the constants
(:func:`_constants`) are computed as in :func:`cyclerail.cycle.precompute`;
``tests/test_meanvalue.py`` checks every one of these flows and constants against
``cycle.evaluate`` / ``cycle.precompute`` at random states, so the two models cannot drift apart.
Line and rail use the p,T-dependent fluid, the LP volumes the constant-property law, as there.

The pump, time-averaged (this module)
-------------------------------------
* OCV opening pressure, thesis (2.29), at ``q = 1`` with the spring force at ``ocv.lift_set``
  (the thesis: "the pressure differential required to maintain the valve lift at the minimum
  lift where the full pressure force is applied"): chamber pressure at the end of discharge
  ``p_hp = p_line + p_open``; ``rho_hp`` on the chamber's isentrope from the fuel temperature
  (as the cycle model's chamber fluid, thesis (2.4)).
* Geometric flow, thesis (2.31)–(2.32), with the decompression of the dead volume ``V_c``.
* ICV limit (thesis 2.6.1/2.6.3): the ICV at full lift (``icv.lift_max``) with the flow-number
  Cd (2.14)–(2.16), a strict one-way valve into a starved chamber; scaled by ``n_plungers/2``
  (thesis: each plunger has its own ICV and the intake takes about half the pumping cycle).
  Same kernel (:func:`cyclerail.kernels.icv.mass_flow`) as the cycle model; one-way by feeding
  it ``p_ch + positive_part(p_gallery − p_ch)``. The chamber pressure ``p_ch``
  (:func:`intake_chamber_pressure`) is the vapor pressure by default (the thesis's choked ICV);
  ``MeanValueOptions(icv_chamber="cambox")`` holds it at the cam-box pressure, where a starved
  floating plunger lifts off the cam rather than let its chamber fall further (as the cycle
  model shows; closer to it at IMV-limited points).
* Inlet flow = smooth min(geometric, ICV) (:func:`cyclerail.kernels.smooth.smooth_min`, width
  ``MeanValueOptions.inlet_min_width`` × the geometric flow, so gradients pass the switch).
* Leakage (:class:`MeanValueOptions` ``leakage``):

  - ``"physical"`` (the default of ``MeanValueOptions``, and of runs given no options for every
    set without (2.42) coefficients, :func:`default_options`): the cycle-average of the physical
    plunger leakage (2.33)–(2.41),
    :func:`cyclerail.kernels.leakage.plunger_leakage` with the cycle model's arguments, over a
    representative pumping cycle built from the mean-value state (:func:`mean_plunger_leakage`):
    harmonic plunger motion; decompression of the dead-volume mass ``rho_hp·V_c`` from ``p_hp``
    to the intake pressure, intake, compression of the trapped mass (intake mass per stroke from
    the inlet flow, so an incompletely filled, cavitating chamber compresses later), discharge at
    ``p_hp``. The pressure on the ramps follows the fluid's isentrope (2.1)+(2.4). No fit.
  - ``"linear"``: the thesis' fit (2.42) ``a1·I_IMV + a2·N + a3·p_outlet + a4`` with the
    coefficients of :class:`LinearLeakage` (defaults: a least-squares fit to the physical
    average of ``xpi_default`` over the measured envelope, "to be fitted" to data with
    :func:`fit_linear_leakage`).

  The result records which (``res.meta["leakage_model"]``).
* Delivered (OCV) flow = inlet − leakage (thesis 2.6.2), at least 0 (the OCV is one-way: where a
  leakage law asks for more than the inlet, the leakage is the inlet; :data:`DELIVERY_WIDTH`),
  optionally through paper (8) first-order
  pump dynamics ``G(s) = 1/(1 + τ s)`` (``MeanValueOptions.pump_lag_s``; state ``pump_flow``).
* Injectors: time-averaged, thesis (2.43) × the closed-form masses per injection of
  :mod:`cyclerail.kernels.injector` (exactly the time integrals of the cycle model's injector at
  constant rail pressure), pilot and static leakage, with the cycle model's ET gate.

State (dict pytree, solver units as in the cycle model: bar, g, A, mm, m/s):
``p_lp1, p_lp2, p_line, p_rail`` (bar), ``mdv_latch`` (-), with ``structure.hpv_enabled``:
``hpv_i`` (A) and, for ``hpv_ball="dynamic"``, ``hpv_x, hpv_v`` (mm, m/s); with a pump lag:
``pump_flow`` (g/s); ``cum`` (g): cumulative mass of every flow path.

Numerics (measured on the 2-core development CPU): the MV ODE is small (≈ 20 states) and stiff —
the LP volumes behind the choked ICV and the relief valve, and the line behind the orifice, have
eigenvalues of 1e3–1e6 1/s against input time scales of seconds — so an explicit solver is
stability-bound (Tsit5: ~20 000 steps per simulated second). The default solver is
:class:`Rodas3` (L-stable Rosenbrock, one finite-difference Jacobian and one inverse of its
dynamic block per step, the right-hand side traced once per step), with a PID controller and the input row times as
``step_ts``: 8–12 steps per simulated second on the 20-minute drive cycle at rtol 1e-6; compile
~6 s, the 20-minute run ~3 s (session 4; since session 12 each step runs in XLA:CPU's sequential
mode, see :class:`Rodas3`: 0.8–1.6 s in a one-thread XLA pool, machine-dependent). diffrax's
Kvaerno5 (ESDIRK + Newton, same right-hand side) needed ~30 s to compile and did not finish the
20-minute run in 14 minutes.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ClassVar

import diffrax
import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from cyclerail import cycle
from cyclerail.cycle import BAR, GRAM, MM
from cyclerail.inputs import _CHANNELS as _SCHEDULE_CHANNELS
from cyclerail.inputs import InputSchedule, _host_or_traced, check_hpv_inputs, constant_schedule, read_inputs_csv
from cyclerail.kernels import contact, hpv, icv, imv, injector, leakage, mdv, ocv, orifice, smooth
from cyclerail.operating import OperatingPoint
from cyclerail.simulation import _as_params, mdv_trip, write_columns_csv

__all__ = [
    "MeanValueOptions", "LinearLeakage", "linear_leakage_of", "preferred_leakage", "default_options", "MeanValueResult", "simulate_mean_value", "simulate_mean_value_batch", "solve",
    "Rodas3", "system_flows",
    "hpp_mean_flows", "mean_plunger_leakage", "geometric_flow", "icv_limit_flow", "intake_chamber_pressure", "ocv_opening_pressure",
    "evaluate", "vector_field", "initial_state", "stored_masses", "fit_linear_leakage",
    "add_mean_value_args", "run_mean_value", "plot_mean_value",
]

ICV_ONE_WAY_WIDTH_PA = 1e3  # positive-part width of the one-way ICV pressure difference (0.01 bar)
P_HP_MARGIN_PA = 1e5  # p_hp is kept >= intake pressure + 1 bar (start-up with an empty line)

CUM_KEYS = ("lpp", "relief", "air_bleed", "imv", "venturi", "icv", "leak", "ocv", "orifice", "injected", "pilot",
            "static_leak", "mdv", "hpv")
# mean flows reported (g/s): same names as the cycle model's CycleResult.means
MEANS = {
    "hpp_inlet": "icv", "hpp_delivered": "ocv", "hpp_leakage": "leak", "imv": "imv", "lpp": "lpp",
    "relief": "relief", "air_bleed": "air_bleed", "venturi": "venturi", "orifice": "orifice",
    "injected": "injected", "pilot": "pilot", "static_leakage": "static_leak", "mdv": "mdv", "hpv": "hpv",
}
# traces: name -> (key in evaluate, SI -> display factor, unit)
TRACES = {
    "p_lp1": ("p_lp1", 1 / BAR, "bar"), "p_lp2": ("p_lp2", 1 / BAR, "bar"), "p_line": ("p_line", 1 / BAR, "bar"),
    "p_rail": ("p_rail", 1 / BAR, "bar"), "p_hp": ("p_hp", 1 / BAR, "bar"),
    "m_hpp_inlet": ("m_icv", 1 / GRAM, "g/s"), "m_geometric": ("m_geometric", 1 / GRAM, "g/s"),
    "m_icv_limit": ("m_icv_limit", 1 / GRAM, "g/s"), "m_hpp_leakage": ("m_leak", 1 / GRAM, "g/s"),
    "m_hpp_delivered": ("m_ocv", 1 / GRAM, "g/s"), "m_imv": ("m_imv", 1 / GRAM, "g/s"),
    "m_orifice": ("m_orifice", 1 / GRAM, "g/s"), "m_injected": ("m_injected", 1 / GRAM, "g/s"),
    "m_pilot": ("m_pilot", 1 / GRAM, "g/s"), "m_static_leakage": ("m_static_leak", 1 / GRAM, "g/s"),
    "m_mdv": ("m_mdv", 1 / GRAM, "g/s"), "m_hpv": ("m_hpv", 1 / GRAM, "g/s"),
    "geometric_share": ("geometric_share", 1.0, "-"),
    "engine_speed": ("speed_rpm", 1.0, "rpm"), "imv_current": ("imv_current", 1.0, "A"),
    "imv_area": ("imv_area", 1e6, "mm2"), "injection_time": ("injection_time", 1e3, "ms"),
    "fuel_temperature": ("fuel_temperature", 1.0, "C"), "mdv_latch": ("mdv_latch", 1.0, "-"),
}  # (fuel_temperature: K in the model, shown in °C as the inputs give it: _build subtracts 273.15)

# Gauss-Legendre nodes on [-1, 1] for the pieces of the leakage trace (static numpy constants)
_GL = {n: np.polynomial.legendre.leggauss(n) for n in (4, 6, 8, 12, 16, 24, 32)}


class SimulationError(RuntimeError):
    """The mean-value ODE solve failed; the message names the point and diffrax's result."""


PUMP_LAG_RANGE_S = (1e-5, 10.0)  # allowed τ of the pump lag (MeanValueOptions.pump_lag_s, --pump-lag-ms)


@dataclass(frozen=True)
class MeanValueOptions:
    """Static settings of the mean-value model (changing them recompiles).

    - ``leakage``: ``"physical"`` (cycle-average of (2.33)–(2.41), default) or ``"linear"`` ((2.42))
    - ``pump_lag_s``: None (default: delivered = inlet − leakage instantaneously) or τ (s) of
      paper (8) ``G(s) = 1/(1 + τ s)`` on the delivered flow
    - ``hpv_ball``: with ``structure.hpv_enabled``: ``"static"`` (default: the ball at its static
      equilibrium lift, :func:`kernels.hpv.static_mass_flow`, coil current a state) or
      ``"dynamic"`` (the cycle model's ball states; stiff contact, slower)
    - ``inlet_min_width``: width of the smooth min(geometric, ICV) as a fraction of the geometric
      flow (default 2e-3: the min is low by ≤ 0.14 % at the switch, exact away from it)
    - ``icv_chamber``: chamber pressure behind a starved pump's ICV: ``"vapor"`` (default, the
      thesis's choked ICV) or ``"cambox"`` (the floating plungers stop at the cam-box pressure;
      closer to the cycle model, see :func:`intake_chamber_pressure`)
    - ``quad_points``, ``ramp_quad_points``: Gauss points per flat piece (3 pieces) and per ramp
      (2 pieces) of the leakage trace (:func:`mean_plunger_leakage`). The flat pieces carry the
      quadrature error, because the sealing-length kink (2.34) falls inside them; the ramps do not
      need 8 points. Measured against 32 points per piece (2026-12-12, 3000 states: 500–3000 rpm,
      300–2200 bar, intake 0.03–6 bar, fill 5–100 %, leakages above 0.01 g/s), as relative
      error, median / worst:

      | points (flat, ramp) | error | leakage cost per evaluation (2026-12-12) |
      |---|---|---|
      | 8, 8 | 1.1e-4 / 8.3e-3 | 4.3 µs |
      | **8, 4 (default)** | 1.8e-4 / 8.3e-3 | 3.5 µs |
      | 4, 4 | 6.4e-4 / 4.8e-2 | 2.6 µs |

      Before the flat pieces' fluid properties were evaluated once per pressure, 8/8 cost 5.1 µs.
      Session 12 (2026-12-13, slower minutes of the machine: compare within the session only):
      every node quantity one elementwise expression over all nodes (no gathers; one
      concatenation of ramp and flat nodes), the density law only on the ramp nodes, and the
      eccentricity factor's cube root by Newton steps (:func:`kernels.leakage._cbrt_1_to_2p5`);
      the same values to 3e-15. (8, 4) in a plain loop, old and new tree in turn
      (``python -m benchmarks.ab_trees``): 7.9 / 7.7 → 5.7 / 4.7 µs. In one later process
      8/8 : 8/4 : 4/4 = 7.2–7.7 : 5.5 : 3.7–4.1 µs.
    - ``solver``: ``"rodas3"`` (default, :class:`Rodas3`), ``"kvaerno5"``, ``"kvaerno4"``,
      ``"kvaerno3"``, or explicit ``"tsit5"`` (stability-bound on this stiff system: for
      comparison only)
    - ``rtol``, ``atol`` (solver units bar, g), ``dt0`` (s), ``max_steps``
    - ``one_way_ocv``: True (default): delivered = max(inlet − leakage, 0), the OCV being one-way
      (:data:`DELIVERY_WIDTH`); False: inlet − leakage unbounded, the smooth residual the
      stationary solver iterates on (:mod:`cyclerail.stationary` accepts a root only where it
      delivers: a Newton path across the clamp, whose slope is 0 there, would stall)
    - ``checkpoints``: reverse-mode only — diffrax ``RecursiveCheckpointAdjoint(checkpoints)``;
      None (default) = recursive checkpointing with memory ~log(max_steps); ``= max_steps`` stores
      every step (no recomputation: ~15 % less compile time, memory ∝ max_steps; for short runs)
    """

    leakage: str = "physical"
    pump_lag_s: float | None = None
    hpv_ball: str = "static"
    inlet_min_width: float = 2e-3
    icv_chamber: str = "vapor"
    quad_points: int = 8
    ramp_quad_points: int = 4
    solver: str = "rodas3"
    rtol: float = 1e-6
    atol: float = 1e-6
    pcoeff: float = 0.3
    icoeff: float = 0.4
    dt0: float = 1e-4
    max_steps: int = 500_000
    one_way_ocv: bool = True
    checkpoints: int | None = None

    def __post_init__(self):
        from cyclerail.parameters import ParameterError

        if self.leakage not in ("physical", "linear"):
            raise ParameterError(f"leakage: 'physical' or 'linear', got {self.leakage!r}")
        if self.icv_chamber not in ("cambox", "vapor"):
            raise ParameterError(f"icv_chamber: 'cambox' or 'vapor', got {self.icv_chamber!r}")
        if self.hpv_ball not in ("static", "dynamic"):
            raise ParameterError(f"hpv_ball: 'static' or 'dynamic', got {self.hpv_ball!r}")
        for k in ("quad_points", "ramp_quad_points"):
            if getattr(self, k) not in _GL:
                raise ParameterError(f"{k}: one of {sorted(_GL)}, got {getattr(self, k)!r}")
        lo, hi = PUMP_LAG_RANGE_S
        if self.pump_lag_s is not None and not (lo <= self.pump_lag_s <= hi):
            raise ParameterError(f"pump_lag_s: None or in [{lo:g}, {hi:g}] s, got {self.pump_lag_s!r}")
        if self.solver not in _SOLVERS:
            raise ParameterError(f"solver: one of {sorted(_SOLVERS)}, got {self.solver!r}")
        from cyclerail.simulation import check_tolerances

        check_tolerances(self.rtol, self.atol)

    def make_solver(self, dynamic: tuple = (), localize=None):
        if self.solver == "rodas3":
            return Rodas3(dynamic=tuple(dynamic), localize=localize)
        return _SOLVERS[self.solver]()


class Rodas3(diffrax.AbstractAdaptiveSolver):
    """Rodas3: 4-stage, order-3, L-stable, stiffly accurate Rosenbrock method with an order-2
    embedded error estimate (Sandu et al. 1997, the KPP coefficient set), for small stiff ODEs.

    Why (measured): the mean-value ODE is small (≈ 20 states) and stiff, so the cost is per step,
    not per state; a Rosenbrock step is one Jacobian (forward differences, only over the ``dynamic``
    state indices: the cumulative-flow states do not feed back, their Jacobian columns are exactly
    0), one inverse of the dynamic block of ``I/(hγ) − J`` (an LU with ``isolate=False``) and three
    right-hand sides — no Newton iterations, nothing to fail to converge, and far less to compile than diffrax's ESDIRK +
    root-finder stack (see the module docstring). Non-autonomous terms are included (``∂f/∂t``
    by a forward difference), so the order holds on input ramps. Dense output: cubic Hermite
    from ``f(t0, y0)``, ``f(t1, y1)``.

    Stage equations (KPP form): ``(I/(hγ) − J) K_i = f(t + α_i h, y + Σ_j a_ij K_j) +
    Σ_j (c_ij/h) K_j + γ_i h f_t``; ``y1 = y + Σ m_i K_i``, error ``= Σ e_i K_i`` (= K_4).
    Works on a flat (1-D) state. Checked by its convergence order in the tests.

    **XLA:CPU's sequential mode** (session 12, 2026-12-13; the mechanism is cause 1 of
    :mod:`cyclerail.solver`). The step runs as a conditional branch (predicate: the step size is
    finite) that touches only small buffers: every phase value (``f0``, the ``∂f/∂t`` point, each
    Jacobian column, each stage) is its own ``(n,)`` vector in the carry of one loop over the
    phases, and the ``nd × nd`` block of ``I/(hγ) − J`` is inverted (``nd`` = 5 by default:
    25 numbers). ``localize`` shrinks what the branch reads: the mean-value driver passes the input
    schedule's two rows around the step's midpoint (:meth:`InputSchedule.segment`; the steps end at
    the row times), not the whole table. The first version (``isolate=False``, kept for
    measurements) stacked the phases into ``(nb, n)`` and ``(4, n)`` buffers of 600–1100 bytes,
    which put the whole step into XLA's dependency-graph mode. Measured side by side, alternating
    processes on a slow minute of the 2-core development machine (``xpi_default``): one point held
    0.5 s (101 + 7 steps) 43.9 → 21.0 ms for the jit-compiled solve; the 20-minute drive cycle
    in a one-thread XLA pool 2.59–2.64 → 1.50–1.90 s (physical leakage) and 1.58 → 0.82 s
    (linear leakage); a 41-point ``vmap`` batch 0.60 → 0.54 s (there the buffers are
    ``(batch, n)`` anyway). The steps agree to rounding (same step counts within 0.3 %).
    """

    dynamic: tuple = ()  # indices of the states the right-hand side depends on (empty: all)
    bound: float = 1e6  # |dynamic states| are clipped to this inside the stages (solver units)
    isolate: bool = True  # the step in a conditional branch with small buffers (False: the stacked scan)
    # ``localize(args, t0, t1) -> args`` for the step [t0, t1]: the arguments its stages need (the
    # mean-value driver: the input schedule's two rows around the step's midpoint,
    # InputSchedule.segment), so the branch touches no large buffer. Only valid where the step-size
    # controller ends steps at the rows (``step_ts`` = the row times); None: args as given
    localize: Callable | None = None
    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation

    gamma: ClassVar[float] = 0.5
    a: ClassVar[tuple] = ((), (0.0,), (2.0, 0.0), (2.0, 0.0, 1.0))
    c: ClassVar[tuple] = ((), (4.0,), (1.0, -1.0), (1.0, -1.0, -8.0 / 3.0))
    alpha: ClassVar[tuple] = (0.0, 0.0, 1.0, 1.0)
    gammas: ClassVar[tuple] = (0.5, 1.5, 0.0, 0.0)
    m: ClassVar[tuple] = (2.0, 0.0, 1.0, 1.0)
    e: ClassVar[tuple] = (0.0, 0.0, 0.0, 1.0)
    new_f: ClassVar[tuple] = (True, False, True, True)  # stage 2 reuses f0 (a_21 = 0, alpha_2 = 0)

    def order(self, terms):
        return 3

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        h = t1 - t0
        n = y0.shape[0]
        nan = jnp.full((n,), jnp.nan, y0.dtype)
        if not self.isolate:
            y1, y_err, f0, f1 = self._step_scan(terms, t0, t1, y0, args)
            return y1, y_err, dict(y0=y0, y1=y1, k0=h * f0, k1=h * f1), None, diffrax.RESULTS.successful
        # the whole step as a conditional branch: XLA:CPU gives a branch its own thunk sequence, and
        # with every buffer in it <= 512 bytes that sequence runs in the cheap sequential mode
        # (cyclerail/solver.py, cause 1) instead of the dependency-graph mode of the integration
        # loop, whose body carries the SaveAt buffers
        if self.localize is not None:
            args = self.localize(args, t0, t1)
        y1, y_err, f0, f1 = jax.lax.cond(jnp.isfinite(h), lambda _: self._step_small(terms, t0, t1, y0, args),
                                         lambda _: (nan, nan, nan, nan), None)
        dense_info = dict(y0=y0, y1=y1, k0=h * f0, k1=h * f1)
        return y1, y_err, dense_info, None, diffrax.RESULTS.successful

    def _step_small(self, terms, t0, t1, y0, args):
        """One step with small buffers only: every stage, Jacobian column and right-hand side is
        its own ``(n,)`` vector in the carry of one loop over the phases (no ``(stages, n)``
        stack), the Jacobian's dynamic block is inverted (``nd × nd``), and the right-hand side is
        traced once (the phases of :meth:`_step_scan`)."""
        h = t1 - t0
        f = jax.checkpoint(lambda t, y: terms.vf(t, y, args))
        n, dtype = y0.shape[0], y0.dtype
        idx = np.arange(n) if not self.dynamic else np.asarray(self.dynamic)
        nd = idx.size
        nb = nd + 2
        eps = jnp.sqrt(jnp.finfo(dtype).eps)
        dt_ = jnp.minimum(eps * jnp.maximum(jnp.abs(t0), 1.0), 0.5 * h)
        dt_ = (t0 + dt_) - t0
        yd0 = y0[idx]
        dy = eps * jnp.maximum(jnp.abs(yd0), 1.0)
        dy = (yd0 + dy) - yd0
        hg = h * self.gamma
        a_rows = jnp.array([list(self.a[2]) + [0.0, 0.0], list(self.a[3]) + [0.0], list(self.m)], dtype=dtype)
        c_rows = jnp.array([list(self.c[2]) + [0.0, 0.0], list(self.c[3]) + [0.0], [0.0] * 4], dtype=dtype)
        g_rows = jnp.array([self.gammas[2], self.gammas[3], 0.0], dtype=dtype)
        eye_d = jnp.eye(nd, dtype=dtype)

        def solve(winv, cols, r):
            # (I/(hγ) − J) k = r with J = cols in the dynamic columns, 0 elsewhere: the nd × nd
            # block first, then every row from it (k = hγ (r + J k), no n × n factorization)
            kd = winv @ r[idx]
            jk = cols[0] * kd[0]
            for i in range(1, nd):
                jk = jk + cols[i] * kd[i]
            return (hg * (r + jk)).at[idx].set(kd)

        def combine(w, ks):
            out = y0 + w[0] * ks[0]
            for i in range(1, 4):
                out = out + w[i] * ks[i]
            return out

        def phase(k, carry):
            f0, f_t, cols, ks, winv, f1 = carry
            j = jnp.clip(k - nb, 0, 2)
            is_fd = k < nb
            t_k = jnp.where(is_fd, jnp.where(k == 1, t0 + dt_, t0), t1)
            y_fd = y0.at[idx].add(jnp.where(jnp.arange(nd) == k - 2, dy, 0.0))
            y_k = jnp.where(is_fd, y_fd, combine(a_rows[j], ks))
            # keep the rhs inside a box of finite states (see _step_scan)
            y_k = y_k.at[idx].set(jnp.clip(y_k[idx], -self.bound, self.bound))
            f_k = f(t_k, y_k)
            f0 = jnp.where(k == 0, f_k, f0)
            f_t = jnp.where(k == 1, f_k, f_t)
            cols = tuple(jnp.where(k == 2 + i, f_k, c) for i, c in enumerate(cols))

            def factor(_):
                ft_ = (f_t - f0) / dt_
                jc = tuple((c - f0) / dy[i] for i, c in enumerate(cols))  # the nonzero columns of J
                jdd = jnp.stack([c[idx] for c in jc], axis=1)
                winv_ = jnp.linalg.inv(eye_d / hg - jdd)
                k0 = solve(winv_, jc, f0 + (self.gammas[0] * h) * ft_)
                k1 = solve(winv_, jc, f0 + (self.c[1][0] / h) * k0 + (self.gammas[1] * h) * ft_)
                return ft_, jc, (k0, k1, ks[2], ks[3]), winv_

            f_t, cols, ks, winv = jax.lax.cond(k == nb - 1, factor, lambda _: (f_t, cols, ks, winv), None)
            r = f_k + (c_rows[j, 0] * ks[0] + c_rows[j, 1] * ks[1] + c_rows[j, 2] * ks[2]) / h + (g_rows[j] * h) * f_t
            k_new = solve(winv, cols, r)
            write = (~is_fd) & (j < 2)
            ks = (ks[0], ks[1], jnp.where(write & (j == 0), k_new, ks[2]), jnp.where(write & (j == 1), k_new, ks[3]))
            f1 = jnp.where(k == nb + 2, f_k, f1)
            return f0, f_t, cols, ks, winv, f1

        z = jnp.zeros((n,), dtype=dtype)
        # (identity inverse before the factorization phase: the masked early solves stay finite, so
        # no NaN reaches the gradient through the `where`s)
        carry0 = (z, z, (z,) * nd, (z,) * 4, eye_d, z)
        f0, _, _, ks, _, f1 = jax.lax.fori_loop(0, nb + 3, phase, carry0)
        y1 = combine(self.m, ks)
        return y1, ks[3], f0, f1  # error estimate Σ e_i K_i = K_4

    def _step_scan(self, terms, t0, t1, y0, args):
        """The step as first written (``isolate=False``): stacked ``(nb, n)`` and ``(4, n)`` buffers
        in a scan, LU of the dynamic block; kept for measurements."""
        h = t1 - t0
        f = jax.checkpoint(lambda t, y: terms.vf(t, y, args))
        n, dtype = y0.shape[0], y0.dtype
        idx = jnp.arange(n) if not self.dynamic else jnp.asarray(self.dynamic)
        nd = idx.shape[0]
        nb = nd + 2
        # forward-difference steps for df/dt and the Jacobian columns df/dy[idx] (exactly 0
        # columns elsewhere: the rhs does not depend on the other states)
        eps = jnp.sqrt(jnp.finfo(dtype).eps)
        dt_ = jnp.minimum(eps * jnp.maximum(jnp.abs(t0), 1.0), 0.5 * h)
        dt_ = (t0 + dt_) - t0
        dy = eps * jnp.maximum(jnp.abs(y0[idx]), 1.0)
        dy = (y0[idx] + dy) - y0[idx]
        fd_t = jnp.concatenate([jnp.stack([t0, t0 + dt_]), jnp.full((nd,), t0)])
        fd_y = jnp.tile(y0[None, :], (nb, 1)).at[jnp.arange(2, nb), idx].add(dy)
        # one right-hand-side evaluation per phase of a scan (the rhs is traced ONCE per step):
        # phases 0 … nb-1 the forward-difference points (f0, t-step, y-steps), then the LU of
        # I/(hγ) − J and the stages 1, 2 (which reuse f0: a_2j = 0, alpha_2 = 0); phases nb, nb+1:
        # stages 3, 4 (alpha = 1: at t1); phase nb+2: f(t1, y1) for the dense output.
        a_rows = jnp.array([list(self.a[2]) + [0.0, 0.0], list(self.a[3]) + [0.0], list(self.m)], dtype=dtype)
        c_rows = jnp.array([list(self.c[2]) + [0.0, 0.0], list(self.c[3]) + [0.0], [0.0] * 4], dtype=dtype)
        g_rows = jnp.array([self.gammas[2], self.gammas[3], 0.0], dtype=dtype)
        eye_d = jnp.eye(nd, dtype=dtype)
        hg = h * self.gamma

        def solve(lu_, piv_, jc_, r):
            # (I/(hγ) − J) k = r with J = jc_ in the dynamic columns, 0 elsewhere: the nd × nd
            # block first, then every row from it (k = hγ (r + J k), no n × n factorization)
            kd = jax.scipy.linalg.lu_solve((lu_, piv_), r[idx])
            return (hg * (r + jc_ @ kd)).at[idx].set(kd)  # (the dynamic rows as solved, no cancellation)

        def phase(carry, k):
            fbuf, ks, f_t, lu, piv, jc, f1 = carry
            j = jnp.clip(k - nb, 0, 2)
            is_fd = k < nb
            t_k = jnp.where(is_fd, fd_t[jnp.minimum(k, nb - 1)], t1)
            y_k = jnp.where(is_fd, fd_y[jnp.minimum(k, nb - 1)], y0 + a_rows[j] @ ks)
            # keep the rhs inside a box of finite states: a far too long trial step (e.g. over the
            # unstable, self-holding MDV latch, h·γ·λ ≈ 1) can put stage states anywhere; the step
            # is rejected by its error estimate anyway, and the box keeps inf/NaN out of its
            # (discarded) values, which would otherwise poison reverse-mode gradients (0·inf).
            y_k = y_k.at[idx].set(jnp.clip(y_k[idx], -self.bound, self.bound))
            f_k = f(t_k, y_k)
            fbuf = jnp.where(((jnp.arange(nb) == k) & is_fd)[:, None], f_k[None, :], fbuf)

            def factor(_):
                f0_ = fbuf[0]
                ft_ = (fbuf[1] - f0_) / dt_
                jc_ = ((fbuf[2:] - f0_[None, :]) / dy[:, None]).T  # (n, nd): the nonzero columns of J
                lu_, piv_ = jax.scipy.linalg.lu_factor(eye_d / hg - jc_[idx, :])
                k0 = solve(lu_, piv_, jc_, f0_ + (self.gammas[0] * h) * ft_)
                k1 = solve(lu_, piv_, jc_, f0_ + (self.c[1][0] / h) * k0 + (self.gammas[1] * h) * ft_)
                return jnp.stack([k0, k1, ks[2], ks[3]]), ft_, lu_, piv_, jc_

            ks, f_t, lu, piv, jc = jax.lax.cond(k == nb - 1, factor, lambda _: (ks, f_t, lu, piv, jc), None)
            k_new = solve(lu, piv, jc, f_k + (c_rows[j] @ ks) / h + (g_rows[j] * h) * f_t)
            write = (~is_fd) & (j < 2)
            ks = jnp.where(((jnp.arange(4) == j + 2) & write)[:, None], k_new[None, :], ks)
            f1 = jnp.where(k == nb + 2, f_k, f1)
            return (fbuf, ks, f_t, lu, piv, jc, f1), None

        z = jnp.zeros((n,), dtype=dtype)
        # (identity LU before the factorization phase: the masked early solves stay finite, so no
        # NaN reaches the gradient through the `where`s)
        carry0 = (jnp.zeros((nb, n), dtype=dtype), jnp.zeros((4, n), dtype=dtype), z, eye_d,
                  jnp.arange(nd, dtype=jnp.int32), jnp.zeros((n, nd), dtype=dtype), z)
        (fbuf, ks, _, _, _, _, f1), _ = jax.lax.scan(phase, carry0, jnp.arange(nb + 3))
        f0 = fbuf[0]
        y1 = y0 + jnp.asarray(self.m, dtype=dtype) @ ks
        y_err = jnp.asarray(self.e, dtype=dtype) @ ks
        return y1, y_err, f0, f1


_SOLVERS = {"rodas3": Rodas3, "kvaerno5": diffrax.Kvaerno5, "kvaerno4": diffrax.Kvaerno4,
            "kvaerno3": diffrax.Kvaerno3, "tsit5": diffrax.Tsit5}


class LinearLeakage(eqx.Module):
    """Coefficients of the thesis' linear HPP leakage fit (2.42), in file units.

    ``ṁ_leak [g/s] = a1·I_IMV [A] + a2·N [rpm] + a3·p_outlet [bar] + a4`` (p_outlet = fuel line
    pressure, the HPP outlet). The thesis fitted them to its App. C data but does not publish
    them. Defaults: "to be fitted" — representative values from a least-squares fit of (2.42) to
    the physical cycle-average leakage (:func:`mean_plunger_leakage`) of ``xpi_default`` at 45
    steady points over the measured envelope ({500, 900, 1300, 1700, 2300} rpm × {0.85, 1.25,
    1.67} A × {1000, 1600, 2200} bar, fixed rail, :func:`fit_linear_leakage`); the fit leaves a
    relative RMS error of 31 % against the physical average (the thesis reports ≈ 20 % against its
    data). Refitted 2026-12-21 with the Reynolds-mean gap viscosity (``kernels.leakage.gap_viscosity``),
    which raised the physical leakage at high pressure; before: −1.012, −3.602e-4, 9.356e-4, 1.110
    (25 %). A pytree: differentiable, fittable.

    Why not in the parameter schema: they are a property of the thesis' regression, not of the
    hardware — the physical default needs none — and belong with the data they are fitted to.
    """

    # (numpy float64 scalars: strong float64 leaves without a JAX dispatch per run)
    a1_g_s_per_A: jax.Array = eqx.field(default_factory=lambda: np.asarray(-1.778))
    a2_g_s_per_rpm: jax.Array = eqx.field(default_factory=lambda: np.asarray(-5.821e-4))
    a3_g_s_per_bar: jax.Array = eqx.field(default_factory=lambda: np.asarray(2.010e-3))
    a4_g_s: jax.Array = eqx.field(default_factory=lambda: np.asarray(1.223))

    def flow(self, current_A, speed_rpm, p_outlet_Pa):
        """Leakage (kg/s) from IMV current (A), speed (rpm), HPP outlet pressure (Pa): thesis (2.42)."""
        g = (self.a1_g_s_per_A * current_A + self.a2_g_s_per_rpm * speed_rpm
             + self.a3_g_s_per_bar * p_outlet_Pa / BAR + self.a4_g_s)
        return g * GRAM

    def as_dict(self) -> dict:
        from cyclerail.parameters import LINEAR_LEAKAGE_KEYS

        return {k: float(getattr(self, k)) for k in LINEAR_LEAKAGE_KEYS}

    @classmethod
    def from_dict(cls, d: dict) -> "LinearLeakage":
        """From file-unit coefficients (the keys of :meth:`as_dict`, e.g. a ``NAME.leakage.json``)."""
        from cyclerail.parameters import LINEAR_LEAKAGE_KEYS

        return cls(*[np.asarray(float(d[k])) for k in LINEAR_LEAKAGE_KEYS])


def linear_leakage_of(params, given: LinearLeakage | None = None) -> LinearLeakage:
    """The (2.42) coefficients a run uses: ``given``; else those of the parameter set
    (:attr:`cyclerail.parameters.ParameterSet.linear_leakage`, from its calibration's
    ``NAME.leakage.json``); else the representative :class:`LinearLeakage` defaults."""
    from cyclerail.simulation import strong_float64  # (one compiled program for Python-float and array coefficients)

    if given is not None:
        return strong_float64(given)
    d = getattr(params, "linear_leakage", None)
    return LinearLeakage.from_dict(d) if d else LinearLeakage()


def preferred_leakage(params) -> str:
    """The leakage model a parameter set was calibrated with: ``"linear"`` (2.42) when it carries
    the coefficients (``xpi_calibrated_linear``), else ``"physical"`` (2.33)-(2.41)."""
    return "linear" if getattr(params, "linear_leakage", None) else "physical"


def default_options(params) -> MeanValueOptions:
    """:class:`MeanValueOptions` of a run given no options: the defaults, with the leakage law
    ``params`` was calibrated with (:func:`preferred_leakage`), so that the shipped mean-value set
    ``xpi_calibrated_linear`` runs the law (2.42) it was fitted with and every other set the
    physical cycle-average (issue 4's default)."""
    return MeanValueOptions(leakage=preferred_leakage(params))


# --------------------------------------------------------------------------------------------
# the pump, time-averaged
# --------------------------------------------------------------------------------------------
def ocv_opening_pressure(params):
    """OCV opening pressure (Pa): thesis (2.29) at q = 1, spring force at ``ocv.lift_set``.

    ``p_open = 8 F_spring/(π (D_cone² + D_poppet²))`` with ``F_spring = preload + k·lift_set``
    (the thesis: the Δp that holds the valve at the minimum lift where the full pressure force
    acts, i.e. ``q(lift_set) ≈ 1`` of (2.28)).
    """
    oc = params.ocv
    return ocv.opening_pressure(oc.preload + oc.spring_rate * oc.lift_set, oc.cone_diameter, oc.poppet_diameter, 1.0)


def _swept_volume(params):
    """Swept volume of one plunger ``V_d = stroke·R²·π`` (m³): thesis (2.32)."""
    return params.hpp.stroke * (0.5 * params.hpp.plunger_diameter) ** 2 * jnp.pi


def geometric_flow(params, speed, rho_lp, rho_hp):
    """Geometric HPP inlet flow (kg/s): thesis (2.31)–(2.32).

    ``ṁ = N V_d ρ_lp n_r n_cyl/60 · (1 − (ρ_hp V_c/ρ_lp − V_c)/V_d)`` with N the pump speed (rpm;
    the pump runs at crank speed), ``n_r = structure.lobes_per_plunger`` strokes per revolution,
    ``n_cyl = structure.n_plungers``, ``V_c = hpp.dead_volume``. The bracket removes the part of
    the intake stroke that only decompresses the mass ``ρ_hp V_c`` left in the dead volume.

    Args: ``speed`` (rad/s), ``rho_lp`` (inlet density, kg/m³), ``rho_hp`` (chamber density at
    the end of discharge, kg/m³). Returns kg/s.
    """
    S = params.structure
    n_rpm = speed * 60.0 / (2.0 * jnp.pi)
    v_d, v_c = _swept_volume(params), params.hpp.dead_volume
    return n_rpm * v_d * rho_lp * S.lobes_per_plunger * S.n_plungers / 60.0 * (1.0 - (rho_hp * v_c / rho_lp - v_c) / v_d)


def intake_chamber_pressure(params, p_vapor, opts: "MeanValueOptions | None" = None):
    """Chamber pressure behind the ICV of a starved (ICV-limited) pump during intake (Pa).

    ``MeanValueOptions.icv_chamber = "vapor"`` (default): the thesis's mean-value ICV (2.6.3),
    choked against the vapor pressure. ``"cambox"``: ``max(p_vapor, p_cambox)``. The plungers
    float (thesis 2.6: "the only force pushing the plungers down is the pressure force"), so a
    chamber below the cam-box pressure pushes its plunger up off the cam and stops growing
    instead of cavitating: a starved chamber fills at about the cam-box pressure.

    Measured (2026-12-12, ``xpi_default``, App. D points, rail fixed at 1500 bar): at the
    IMV-limited cases 2-5 and 9 the cycle model's gallery sits at 1.1-1.6 bar and its plungers
    lift off the cam during intake. The choked law pulls the mean-value gallery to 0.08 bar, and
    the mean-value inlet is 8-12 % above the cycle model's. With ``"cambox"`` the gallery is at
    1.08-1.27 bar and the difference is +0.4 to +4.2 % (case 6, 3000 rpm: +2.1 % becomes -5.0 %;
    the cycle model's gallery there is 0.37 bar). It is not the default because the shipped
    calibrations were fitted with the thesis's law, and a refit with ``"cambox"`` (``cyclerail
    calibrate --leakage linear --icv-chamber cambox``) stopped at step 110 of the equation-error
    phase: every backtracked step, down to 1/2048 of the Adam step, ended in a root find that
    failed (non-finite linear solve).
    """
    if opts is None or opts.icv_chamber == "vapor":
        return p_vapor
    return jnp.maximum(p_vapor, params.environment.cambox_pressure)


def icv_limit_flow(params, p_gallery, p_vapor, rho_lp, mu_lp, p_chamber=None):
    """ICV-limited HPP inlet flow (kg/s): thesis 2.6.1 and 2.6.3 (mean-value ICV).

    The ICV at full lift with the flow-number Cd (2.14)–(2.16), strictly one-way, from the gallery
    into a chamber at ``p_chamber`` (default the vapor pressure: the thesis's choked ICV; the
    model passes :func:`intake_chamber_pressure`), times ``n_plungers/2``. The one-way valve is
    :func:`kernels.icv.mass_flow` evaluated at ``p_chamber + positive_part(p_gallery −
    p_chamber)``: exactly 0 for ``p_gallery ≤ p_chamber``, C¹, exact above 0.01 bar.

    Args: gallery (after-IMV) pressure, vapor pressure and chamber pressure (Pa), inlet density
    (kg/m³) and viscosity (Pa·s). Returns kg/s, ≥ 0.
    """
    ic, S = params.icv, params.structure
    p_ch = p_vapor if p_chamber is None else p_chamber
    p_up = p_ch + smooth.positive_part(p_gallery - p_ch, ICV_ONE_WAY_WIDTH_PA)
    one = icv.mass_flow(ic.lift_max, p_up, p_ch, rho_lp, mu_lp, ic.bore_diameter, ic.rod_diameter, ic.cd_max,
                        ic.lambda_crit)
    return 0.5 * S.n_plungers * one


@functools.lru_cache(maxsize=16)
def _leakage_nodes(ramp_points: int, quad_points: int):
    """Static node layout of :func:`mean_plunger_leakage`: piece index (0, 1 the ramps, 2, 3, 4 the
    flat pieces), Gauss–Legendre abscissae on [-1, 1] and weights of every node."""
    (xr, wr), (xf, wf) = _GL[ramp_points], _GL[quad_points]
    piece = np.repeat(np.arange(5), [ramp_points, ramp_points, quad_points, quad_points, quad_points])
    return piece, np.concatenate([xr, xr, xf, xf, xf]), np.concatenate([wr, wr, wf, wf, wf])


def mean_plunger_leakage(params, speed, T0, p_hp, p_in, m_stroke, rho_lp, mu_lp, quad_points: int = 8,
                         return_trace: bool = False, ramp_points: int = 4):
    """Cycle-average plunger leakage of the whole pump (kg/s): thesis (2.33)–(2.41) averaged.

    The physical leakage kernel :func:`kernels.leakage.plunger_leakage`, with the cycle model's
    arguments (gap density/viscosity = mean of chamber and inlet values, chamber temperature on
    the isentrope (2.4), plunger velocity towards BDC as ``v_down``), averaged over one lobe period
    of a representative pumping cycle (cam phase φ, TDC at φ = 0, harmonic plunger motion
    ``x = h/2 (1 + cos φ)`` — used also when ``cam_law = "table"``):

    1. decompression, φ ∈ [0, φ_dec]: the dead-volume mass ``ρ_hp V_c`` expands from ``p_hp`` to
       ``p_in`` (reached when ``V = V_c ρ_hp/ρ_in``);
    2. intake at ``p_in``, φ ∈ [φ_dec, π];
    3. compression of the trapped mass ``m_b = ρ_hp V_c + m_stroke``: at ``p_in`` while it does
       not fill the chamber (``V > m_b/ρ_in``, an incompletely filled, cavitating chamber), then up
       the isentrope to ``p_hp`` (at ``V = m_b/ρ_hp``);
    4. discharge at ``p_hp`` to TDC.

    On the ramps the pressure solves ``ρ(p) = m/V`` on the fluid's isentrope, approximated by the
    quadratic ``p(ρ)`` through the ends and the mid-pressure point (explicit, no root finder in the
    right-hand side; within ~0.3 % of the exact inverse in pressure, tested).
    Each flat piece (2, 3 and 5) is integrated by ``quad_points``-point Gauss–Legendre in φ, each
    ramp (1 and 4) by ``ramp_points``. The piece ends move with the state,
    so the quadrature follows the kinks. On a flat piece the pressure is constant, so its density
    is that of ``p_in`` or ``p_hp``, not evaluated per node. Mass is not reduced by the leakage
    itself (second order). Plungers are identical: the result is ``n_plungers ×`` one plunger.

    Args:
        speed: pump (crank) speed (rad/s).
        T0: fuel temperature at the pump inlet (K).
        p_hp: chamber pressure during discharge (Pa) (``p_line + p_open``).
        p_in: chamber pressure during intake (Pa).
        m_stroke: mass taken in per stroke of one plunger (kg).
        rho_lp, mu_lp: inlet (LP) density (kg/m³) and viscosity (Pa·s).
        quad_points: Gauss points per flat piece (static); ramp_points: per ramp (static).
        return_trace: also return (φ, p, leakage) at the nodes (diagnostics, tests).
    Returns:
        kg/s (whole pump), or (kg/s, dict) with ``return_trace``.
    """
    P, S, fl, hp, lk = params, params.structure, params.fluid, params.hpp, params.leakage
    env = P.environment
    h = hp.stroke
    a_pl = 0.25 * jnp.pi * hp.plunger_diameter**2
    v_c, v_d = hp.dead_volume, a_pl * hp.stroke
    omega_lobe = speed * S.lobes_per_plunger
    p_hp = smooth.smooth_max(p_hp, p_in + P_HP_MARGIN_PA, 0.1 * P_HP_MARGIN_PA)
    rho_in = fl.compressed_density(p_in, T0)
    rho_hp = fl.compressed_density(p_hp, T0)
    m_c = rho_hp * v_c
    m_b = m_c + jnp.maximum(m_stroke, 0.0)

    def u_of_volume(v):  # cos φ for a chamber volume v
        x = h - (v - v_c) / a_pl
        return jnp.clip(2.0 * x / h - 1.0, -1.0 + 1e-12, 1.0 - 1e-12)

    phi_dec = jnp.arccos(u_of_volume(m_c / rho_in))
    v_fill = jnp.minimum(m_b / rho_in, v_c + v_d)
    v_open = jnp.clip(m_b / rho_hp, v_c, v_fill)
    phi_fill = 2.0 * jnp.pi - jnp.arccos(u_of_volume(v_fill))
    phi_open = 2.0 * jnp.pi - jnp.arccos(u_of_volume(v_open))

    # isentrope p(ρ) on the ramps: quadratic through (ρ_in, p_in), (ρ_mid, p_mid), (ρ_hp, p_hp)
    p_mid = 0.5 * (p_in + p_hp)
    rho_mid = fl.compressed_density(p_mid, T0)

    def ramp_pressure(rho):
        r = jnp.clip(rho, rho_in, rho_hp)
        l0 = (r - rho_mid) * (r - rho_hp) / ((rho_in - rho_mid) * (rho_in - rho_hp))
        l1 = (r - rho_in) * (r - rho_hp) / ((rho_mid - rho_in) * (rho_mid - rho_hp))
        l2 = (r - rho_in) * (r - rho_mid) / ((rho_hp - rho_in) * (rho_hp - rho_mid))
        return l0 * p_in + l1 * p_mid + l2 * p_hp

    # Gauss nodes, piece-major: the two ramps (pieces 1, 4) with ``ramp_points`` nodes each, then
    # the three flat pieces (2, 3, 5) with ``quad_points`` each. The node quantities are
    # elementwise expressions over all nodes (the piece of a node is a constant mask), so XLA
    # fuses the quadrature into a few kernels: no gathers, one concatenation of ramp and flat nodes.
    piece, gx, gw = _leakage_nodes(ramp_points, quad_points)

    def by_piece(*vals):  # the value of each node's piece
        out = vals[-1]
        for k in range(len(vals) - 2, -1, -1):
            out = jnp.where(piece == k, vals[k], out)
        return out

    lo = by_piece(0.0, phi_fill, phi_dec, jnp.pi, phi_open)
    half = 0.5 * (by_piece(phi_dec, phi_open, jnp.pi, phi_fill, 2.0 * jnp.pi) - lo)
    phi = lo + half * (gx + 1.0)
    w = half * gw
    x = 0.5 * h * (1.0 + jnp.cos(phi))
    # pressure and density: on the ramps from the trapped mass, on the flat pieces those of p_in
    # (pieces 2, 3) and p_hp (5), whose densities are known (the density law is the costly part)
    nr2 = 2 * ramp_points
    p_r = ramp_pressure(jnp.where(piece[:nr2] == 0, m_c, m_b) / (v_c + a_pl * (h - x[:nr2])))
    flat_hp = piece[nr2:] == 4
    pc = jnp.concatenate([p_r, jnp.where(flat_hp, p_hp, p_in)])
    rho_c = jnp.concatenate([fl.compressed_density(p_r, T0), jnp.where(flat_hp, rho_hp, rho_in)])
    T_c = T0 + fl.temperature_rise(pc)
    mu_c = fl.viscosity(pc, T_c)
    v_up = -0.5 * h * jnp.sin(phi) * omega_lobe
    m = leakage.plunger_leakage(
        pc, env.cambox_pressure, -v_up, x, 0.5 * (rho_c + rho_lp), leakage.gap_viscosity(mu_c, mu_lp), hp.plunger_diameter,
        lk.clearance, T_c - lk.reference_temperature, lk.length_min, lk.length_max, lk.barrel_outer_radius,
        lk.barrel_youngs_modulus, lk.barrel_poisson_ratio, lk.plunger_youngs_modulus, lk.plunger_poisson_ratio,
        lk.barrel_expansion, lk.plunger_expansion)
    mean = S.n_plungers * jnp.sum(w * m) / (2.0 * jnp.pi)
    if return_trace:
        return mean, dict(phi=phi, p=pc, leak=m, weight=w, x=x, v_up=v_up)
    return mean


DELIVERY_WIDTH = 1e-5  # kg/s (0.01 g/s): the mean delivered flow is max(inlet − leakage, 0), C¹ below this


def hpp_mean_flows(params, op: OperatingPoint, p_lp2, p_line, c: dict, opts: "MeanValueOptions",
                   lin: LinearLeakage | None = None, linear=None) -> dict:
    """Time-averaged HPP flows (kg/s) and pressures (Pa) at gallery pressure ``p_lp2`` and line
    pressure ``p_line``: thesis (2.29), (2.31)–(2.32), ICV limit, leakage (see module docstring).

    ``c`` = :func:`cyclerail.cycle.precompute` ``(params, op)``; ``linear``: None (use
    ``opts.leakage``), a bool, or a traced 0/1 switch for the linear fit (2.42). Returns a dict with ``p_open,
    p_hp, rho_hp, m_geometric, m_icv_limit, m_icv`` (inlet), ``geometric_share`` (0…1: 1 where
    the geometric flow limits), ``p_intake, m_leak, m_target`` (delivered = inlet − leakage, at
    least 0: where the leakage law exceeds the inlet, ``m_leak`` is the inlet).
    """
    P, fl = params, params.fluid
    T0 = op.fuel_temperature
    rho_lp, mu_lp, pv = c["rho_lp"], c["mu_lp"], c["p_vapor"]
    p_open = ocv_opening_pressure(P)
    p_hp = p_line + p_open
    rho_hp = fl.compressed_density(p_hp, T0)
    m_geo = geometric_flow(P, op.speed, rho_lp, rho_hp)
    p_ch = intake_chamber_pressure(P, pv, opts)
    m_lim = icv_limit_flow(P, p_lp2, pv, rho_lp, mu_lp, p_ch)
    width = opts.inlet_min_width * jnp.maximum(m_geo, 1e-6)
    m_in = smooth.smooth_min(m_geo, m_lim, width)
    share = jax.nn.sigmoid((m_lim - m_geo) / width)  # d m_in / d m_geo
    p_in = p_ch + share * (p_lp2 - p_ch)
    if linear is None:
        linear = opts.leakage == "linear"
    lin = LinearLeakage() if lin is None else lin
    strokes = op.speed / (2.0 * jnp.pi) * P.structure.lobes_per_plunger * P.structure.n_plungers
    physical = lambda: mean_plunger_leakage(P, op.speed, T0, p_hp, p_in, m_in / strokes, rho_lp, mu_lp,  # noqa: E731
                                            opts.quad_points, ramp_points=opts.ramp_quad_points)
    linear_fit = lambda: lin.flow(op.imv_current, op.speed * 60.0 / (2.0 * jnp.pi), p_line)  # noqa: E731
    if isinstance(linear, bool):
        m_leak = linear_fit() if linear else physical()
    else:  # traced switch (one compilation serves both options); a branch, so a single run with
        # the linear fit does not pay for the quadrature (under vmap with a batched switch: both)
        m_leak = jax.lax.cond(jnp.asarray(linear) > 0.5, linear_fit, physical)
    # The OCV is a one-way valve (2.29): where the leakage law asks for more than the inlet brings
    # (a nearly closed IMV at a high line pressure; the fit (2.42) is not bounded by the inlet, and
    # the cycle-average (2.33)-(2.41) is taken over a full chamber), the pump delivers nothing and
    # leaks what comes in; it draws no fuel back from the line. Exact wherever it delivers more
    # than DELIVERY_WIDTH.
    m_del = smooth.positive_part(m_in - m_leak, DELIVERY_WIDTH) if opts.one_way_ocv else m_in - m_leak
    return dict(p_open=p_open, p_hp=p_hp, rho_hp=rho_hp, m_geometric=m_geo, m_icv_limit=m_lim, m_icv=m_in,
                geometric_share=share, p_intake=p_in, m_leak=m_in - m_del, m_target=m_del)


# --------------------------------------------------------------------------------------------
# the system
# --------------------------------------------------------------------------------------------
def _constants(params, op: OperatingPoint) -> dict:
    """The subset of :func:`cyclerail.cycle.precompute` the mean-value model needs, computed the same way.

    (Not the whole ``precompute``: its chamber and cam constants would only be traced and dropped,
    and the mean-value right-hand side is compiled inside an implicit solver where trace size is
    compile time.) ``tests/test_meanvalue.py`` checks these against ``cycle.precompute``.
    """
    P, fl = params, params.fluid
    T0 = op.fuel_temperature
    p_tank = P.environment.tank_pressure
    return dict(
        rho_lp=fl.density(p_tank, T0), mu_lp=fl.viscosity(p_tank, T0), beta_lp=fl.bulk_modulus(p_tank, T0),
        p_vapor=fl.vapor_pressure(T0), a_imv=cycle.imv_effective_area(P, op),
        a_orifice=0.25 * jnp.pi * P.orifice.diameter**2,
        injection_gate=smooth.smoothstep01(op.injection_time / cycle.ET_GATE_S),
    )


def system_flows(params, op: OperatingPoint, c: dict, p_lp1, p_lp2, p_line, p_rail, mdv_latch, hpv_i, hpv_x, hpv_v,
                 hpv_ball: str = "dynamic") -> dict:
    """LP system, line → rail orifice, MDV and HPV flows (SI): the cycle model's assembly
    (:func:`cyclerail.cycle.evaluate`, same kernels, same arguments, same smoothing widths), for
    pressures (Pa) that are states of the mean-value model.

    Kept identical to ``cycle.evaluate`` line by line (a test compares every flow at random
    states); the assembler may move this block into ``cycle.py`` and call it from both models.
    ``hpv_ball="static"`` replaces the ball dynamics by :func:`kernels.hpv.static_mass_flow`.
    """
    P, S, fl = params, params.structure, params.fluid
    env = P.environment
    T0 = op.fuel_temperature
    omega = op.speed
    p_tank = env.tank_pressure
    rho_lp = c["rho_lp"]
    rho_line, beta_line = fl.density(p_line, T0), fl.bulk_modulus(p_line, T0)
    rho_rail, beta_rail = fl.density(p_rail, T0), fl.bulk_modulus(p_rail, T0)

    # ---- low-pressure system (thesis 2.5): the cycle model's own function
    lpf = cycle.low_pressure_flows(P, c, omega, p_lp1, p_lp2)
    m_lpp, m_relief, m_air, m_imv, m_vent = (lpf[k] for k in ("m_lpp", "m_relief", "m_air_bleed", "m_imv",
                                                             "m_venturi"))
    p_lpp_in = lpf["p_lpp_in"]

    # ---- fuel line -> rail orifice
    fwd_r = p_line >= p_rail
    m_orifice = orifice.mass_flow(P.orifice.cd, c["a_orifice"], jnp.where(fwd_r, rho_line, rho_rail), p_line, p_rail,
                                  dp_width=cycle.HP_DP_WIDTH_PA)

    # ---- MDV (thesis 1.1.1)
    if S.mdv_enabled:
        md = P.mdv
        dlatch = mdv.latch_rate(mdv_latch, p_rail, md.trigger_pressure, cycle.MDV_LATCH_RATE, cycle.MDV_TRIGGER_WIDTH_PA)
        m_mdv = mdv.dump_flow(mdv_latch, p_rail, p_tank, md.limp_home_pressure, md.max_area, md.regulation_band,
                              md.cd, rho_rail)
    else:
        dlatch, m_mdv = jnp.zeros(()), jnp.zeros(())

    # ---- HPV (paper (9)-(14)), optional
    z = jnp.zeros(())
    if S.hpv_enabled:
        hv = P.hpv
        di_h = imv.coil_current_rate(hpv_i, op.hpv_voltage, hv.resistance, hv.inductance)
        if hpv_ball == "static":
            m_hpv = hpv.static_mass_flow(p_rail, p_tank, hpv_i, rho_rail, hv.spring_rate, hv.preload,
                                         hv.force_constant, hv.active_area, hv.cq, hv.seat_semi_angle, hv.ball_diameter)
            a_h = v_h = z
        else:
            k_s = hv.seat_contact_stiffness
            v_h = hpv_v
            a_h = hpv.ball_acceleration(hpv_x, hpv_v, p_rail, p_tank, hpv_i, hv.mass, hv.spring_rate, hv.preload,
                                        hv.friction, hv.force_constant, hv.active_area, hv.cq, hv.seat_semi_angle,
                                        hv.ball_diameter, k_s, hv.seat_contact_penetration,
                                        seat_damping=0.7 * contact.critical_damping(k_s, hv.mass))
            m_hpv = hpv.mass_flow(hpv_x, p_rail, p_tank, rho_rail, hv.cq, hv.seat_semi_angle, hv.ball_diameter)
    else:
        di_h = a_h = v_h = m_hpv = z
    return dict(p_lp1=p_lp1, p_lp2=p_lp2, p_line=p_line, p_rail=p_rail, p_lpp_in=p_lpp_in, rho_lp=rho_lp,
                rho_line=rho_line, beta_line=beta_line, rho_rail=rho_rail, beta_rail=beta_rail, m_lpp=m_lpp,
                m_relief=m_relief, m_air_bleed=m_air, m_imv=m_imv, m_venturi=m_vent, m_orifice=m_orifice,
                m_mdv=m_mdv, m_hpv=m_hpv, imv_area=c["a_imv"], dlatch=dlatch, di_hpv=di_h, a_hpv=a_h, v_hpv=v_h)


def evaluate(t, y, params, sched: InputSchedule, fixed_rail, opts: MeanValueOptions,
             lin: LinearLeakage | None = None, linear=None) -> dict:
    """All physical quantities (SI) of the mean-value model at time ``t`` and state ``y``.

    ``fixed_rail``: bool or a traced 0/1 switch (rail pressure = ``op.rail_pressure``);
    ``linear``: leakage switch, see :func:`hpp_mean_flows`.
    """
    P, S = params, params.structure
    op = sched.at(t)
    c = _constants(P, op)
    f = jnp.zeros(())
    p_rail = jnp.where(jnp.asarray(fixed_rail) > 0.5, op.rail_pressure, y["p_rail"] * BAR)
    e = system_flows(P, op, c, y["p_lp1"] * BAR, y["p_lp2"] * BAR, y["p_line"] * BAR, p_rail, y["mdv_latch"],
                     y.get("hpv_i", f), y.get("hpv_x", f) * MM, y.get("hpv_v", f), opts.hpv_ball)
    p_lp2, p_line = e["p_lp2"], e["p_line"]
    hp = hpp_mean_flows(P, op, p_lp2, p_line, c, opts, lin, linear)
    m_ocv = y["pump_flow"] * GRAM if opts.pump_lag_s is not None else hp["m_target"]

    inj, env = P.injector, P.environment
    n_act = len(S.active_cylinders)
    rpm = op.speed * 60.0 / (2.0 * jnp.pi)
    fl_inj = injector.mean_injector_flows(
        rpm, n_act, op.injection_time, p_rail, env.cylinder_pressure, env.tank_pressure, e["rho_rail"],
        inj.nozzle_effective_area, inj.delay_open, inj.delay_close, inj.ramp_open, inj.ramp_close,
        inj.pilot_effective_area, inj.pilot_close_delay, inj.pilot_ramp, inj.static_leakage_coefficient)
    gate = c["injection_gate"]
    out = dict(e)
    out.update(hp)
    out.update(m_ocv=m_ocv, m_injected=gate * fl_inj.injected, m_pilot=gate * fl_inj.pilot,
               m_static_leak=fl_inj.leakage, beta_lp=c["beta_lp"], p_vapor=c["p_vapor"],
               speed_rpm=rpm, imv_current=op.imv_current, injection_time=op.injection_time,
               fuel_temperature=op.fuel_temperature, mdv_latch=y["mdv_latch"])
    return out


def vector_field(t, y, args):
    """``dy/dt`` (solver units per second).

    ``args = (params, sched, lin, fixed_rail, opts[, linear])``; ``fixed_rail`` and ``linear`` may be
    traced 0/1 switches.
    """
    params, sched, lin, fixed_rail, opts = args[:5]
    linear = args[5] if len(args) > 5 else None
    P, S = params, params.structure
    e = evaluate(t, y, params, sched, fixed_rail, opts, lin, linear)
    k_lp = e["beta_lp"] / e["rho_lp"]
    m_lp1 = e["m_lpp"] - e["m_relief"] - e["m_air_bleed"] - e["m_imv"]
    m_lp2 = e["m_imv"] - e["m_venturi"] - e["m_icv"]
    m_line = e["m_ocv"] - e["m_orifice"]
    m_rail = e["m_orifice"] - e["m_injected"] - e["m_pilot"] - e["m_static_leak"] - e["m_mdv"] - e["m_hpv"]
    d = dict(
        p_lp1=k_lp / P.lp_volumes.before_imv_volume * m_lp1 / BAR,
        p_lp2=k_lp / P.lp_volumes.after_imv_volume * m_lp2 / BAR,
        p_line=e["beta_line"] / (e["rho_line"] * P.line.volume) * m_line / BAR,
        p_rail=(1.0 - jnp.asarray(fixed_rail, dtype=jnp.float64))
        * e["beta_rail"] / (e["rho_rail"] * cycle.rail_volume(P)) * m_rail / BAR,
        mdv_latch=e["dlatch"] if S.mdv_enabled else jnp.zeros(()),
    )
    if S.hpv_enabled:
        d["hpv_i"] = e["di_hpv"]
        if opts.hpv_ball == "dynamic":
            d["hpv_x"] = e["v_hpv"] / MM
            d["hpv_v"] = e["a_hpv"]
    if opts.pump_lag_s is not None:
        d["pump_flow"] = imv.pump_flow_filter_rate(y["pump_flow"], e["m_target"] / GRAM, opts.pump_lag_s)
    d["cum"] = {k: e[f"m_{k}"] / GRAM for k in CUM_KEYS}
    return d


def initial_state(params, sched: InputSchedule, fixed_rail, opts: MeanValueOptions,
                  lin: LinearLeakage | None = None, rail_pressure=None, linear=None, start=None) -> dict:
    """Start of a run (solver units): LP1 at the relief valve's cracking pressure, LP2 half-way to
    tank (as the cycle model), line and rail at ``rail_pressure`` (Pa; default the first row's
    ``rail_pressure``), MDV armed, HPV coil at rest, pump lag state at its equilibrium.

    ``start``: None (that "cold" start) or a dict ``use`` (0/1, traced), ``p_lp1``, ``p_lp2``,
    ``p_line``, ``hpv_i``, ``hpv_x`` (solver units): where ``use`` is 1, LP1, LP2, the line and
    (with an HPV) its coil current and ball lift start at those values (the settled start,
    :func:`settled_start`); the pump lag state then starts at its equilibrium there."""
    P, S = params, params.structure
    p_tank = P.environment.tank_pressure
    p_lp1 = p_tank + P.relief.preload / P.relief.inlet_area
    p_lp2 = 0.5 * (p_lp1 + p_tank)
    p0 = sched.rail_pressure[0] if rail_pressure is None else jnp.asarray(rail_pressure, dtype=jnp.float64)
    f = jnp.zeros(())
    y = dict(p_lp1=p_lp1 / BAR, p_lp2=p_lp2 / BAR, p_line=p0 / BAR, p_rail=p0 / BAR, mdv_latch=f)
    if S.hpv_enabled:
        y["hpv_i"] = f
        if opts.hpv_ball == "dynamic":
            y["hpv_x"] = f
            y["hpv_v"] = f
    if start is not None:  # the settled start (the HPV at rest: coil at V/R, ball at its lift)
        use = start["use"] > 0.5
        for k in ("p_lp1", "p_lp2", "p_line", "hpv_i", "hpv_x"):
            if k in y:
                y[k] = jnp.where(use, start[k], y[k])
    if opts.pump_lag_s is not None:
        y["pump_flow"] = f
        opts0 = MeanValueOptions(**{**opts.__dict__, "pump_lag_s": None})
        y["pump_flow"] = evaluate(sched.time[0], y, P, sched, fixed_rail, opts0, lin, linear)["m_target"] / GRAM
    y["cum"] = {k: f for k in CUM_KEYS}
    return y


def stored_masses(y, params, sched: InputSchedule, opts: MeanValueOptions, t=None) -> dict:
    """Fluid mass (kg) in each volume for state ``y`` (mass balance): LP volumes by the cycle model's
    linear constant-property law, line and rail ``ρ(p, T)·V``, and with a pump lag the mass stored
    by the lag, ``τ·(pump_flow − pump_flow(0))`` relative to its start (caller subtracts)."""
    P = params
    t = sched.time[0] if t is None else t
    op = sched.at(t)
    c = _constants(P, op)
    p_tank = P.environment.tank_pressure
    lp = lambda p, v: c["rho_lp"] * v * (1.0 + (p - p_tank) / c["beta_lp"])  # noqa: E731
    T0 = op.fuel_temperature
    out = dict(lp1=lp(y["p_lp1"] * BAR, P.lp_volumes.before_imv_volume),
               lp2=lp(y["p_lp2"] * BAR, P.lp_volumes.after_imv_volume),
               line=P.fluid.density(y["p_line"] * BAR, T0) * P.line.volume,
               rail=P.fluid.density(y["p_rail"] * BAR, T0) * cycle.rail_volume(P))
    if opts.pump_lag_s is not None:
        out["pump"] = opts.pump_lag_s * y["pump_flow"] * GRAM
    return out


# --------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------
def _flat_field(t, yflat, args):
    params, sched, lin, sw, opts, unravel = args
    d = vector_field(t, unravel(yflat), (params, sched, lin, sw["fixed_rail"], opts, sw["linear"]))
    return jax.flatten_util.ravel_pytree(d)[0]


def _segment_args(args, t0, t1):
    """:class:`Rodas3`'s ``localize`` for :func:`_flat_field`: the schedule's two rows around the
    step's midpoint. The driver's steps end at the row times (``step_ts``), so the step lies in one
    segment; the midpoint also picks it when diffrax starts a step one ulp before a row time."""
    params, sched, *rest = args
    return (params, sched.segment(0.5 * (t0 + t1)), *rest)


def _save_fn(t, yflat, args):
    params, sched, lin, sw, opts, unravel = args
    y = unravel(yflat)
    e = evaluate(t, y, params, sched, sw["fixed_rail"], opts, lin, sw["linear"])
    out = {name: e[key] for name, (key, _, _) in TRACES.items()}
    out["cum"] = y["cum"]
    out["state"] = {k: v for k, v in y.items() if k != "cum"}
    return out


def _dynamic_indices(ytree, skip: str = "cum") -> tuple:
    """Positions (in the raveled state) of the states the right-hand side depends on: all but the
    top-level entry ``skip`` (the cumulative flows ``cum``; the closed loop's ``cost``)."""
    out, pos = [], 0
    for path, leaf in jax.tree_util.tree_flatten_with_path(ytree)[0]:
        size = int(np.prod(np.shape(leaf)))
        if getattr(path[0], "key", None) != skip:
            out.extend(range(pos, pos + size))
        pos += size
    return tuple(out)


def _solve_one(params, sched, lin, rail0, sw, *, n_save: int, opts: MeanValueOptions):
    """One solve. ``sched`` may be padded with rows after ``sw["t1"]`` (the end of the run);
    ``sw``: dynamic switches ``fixed_rail``, ``linear`` (0/1) and the end time ``t1``."""
    t0, t1 = sched.time[0], sw["t1"]
    ts = (t0 + jnp.linspace(0.0, 1.0, n_save) * (t1 - t0)).at[-1].set(t1)  # (t0 + (t1 − t0) may round past t1)
    y0tree = initial_state(params, sched, sw["fixed_rail"], opts, lin, rail0, sw["linear"], sw.get("start"))
    y0, unravel = jax.flatten_util.ravel_pytree(y0tree)
    ctrl = diffrax.PIDController(rtol=opts.rtol, atol=opts.atol, pcoeff=opts.pcoeff, icoeff=opts.icoeff)
    ctrl = diffrax.ClipStepSizeController(ctrl, step_ts=sched.time)
    args = (params, sched, lin, sw, opts, unravel)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_flat_field), opts.make_solver(_dynamic_indices(y0tree), _segment_args), t0=t0, t1=t1, dt0=opts.dt0, y0=y0,
        args=args, saveat=(diffrax.SaveAt(t0=True, t1=True) if n_save == 2 else diffrax.SaveAt(ts=ts)),
        stepsize_controller=ctrl, max_steps=opts.max_steps, throw=False,
        adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=opts.checkpoints),
    )
    # traces from the saved states: one vmapped evaluation outside the integration loop (traced once)
    ys = jax.vmap(lambda t, y: _save_fn(t, y, args))(ts, sol.ys)
    return ys, sol.result._value, sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"]


def _compile_key(opts: MeanValueOptions) -> MeanValueOptions:
    """Options that change the compiled program (the leakage choice is a traced switch)."""
    return dataclasses.replace(opts, leakage="physical")


START_MODES = ("cold", "settled")


_START_KEYS = ("use", "p_lp1", "p_lp2", "p_line", "hpv_i", "hpv_x")


def settled_start(params, sched: InputSchedule, rail0, opts: MeanValueOptions, lin: LinearLeakage, linear,
                  fixed_rail=0.0):
    """The settled start of a run (traced, one point): LP1, LP2 and the line at their stationary
    state at the schedule's first row with the rail held — at the schedule's rail pressure where
    ``fixed_rail`` is 1 (the pressure the run holds), else at the run's initial ``rail0`` (Pa). It
    is the rail-held Newton solve of :func:`cyclerail.stationary.mean_value_stationary_core`
    (``fixed_rail=1``: the mean-value mass balances of LP1, LP2 and the line at d/dt = 0, thesis
    2.6–2.7), with the HPV (where the set has one) at rest: coil current V/R (paper (12)) and the
    dynamic ball at its solved lift. Returns the ``start`` dict of :func:`initial_state`: ``use`` = 1
    where Newton converged to a finite state whose net flows are within
    :data:`cyclerail.stationary.RESIDUAL_TOL_G_S`, else 0 (that point starts cold). A held
    operating point then has no start-up transient of the low-pressure side: the cold start
    spends ~95 % of a held point's steps there (~100 of ~108 steps at the benchmark point, nearly
    all in the first 2 ms). Differentiable in ``params`` (implicit adjoint), e.g. through
    :func:`solve`."""
    from cyclerail import stationary

    p_hold = jnp.where(jnp.asarray(fixed_rail) > 0.5, sched.rail_pressure[0], jnp.asarray(rail0, dtype=jnp.float64))
    op = eqx.tree_at(lambda o: o.rail_pressure, sched.at(sched.time[0]), p_hold)
    x, _, code, _, resid = stationary.mean_value_stationary_core(params, op, opts=opts, lin=lin, linear=linear,
                                                                 fixed_rail=1.0)
    y = stationary._full_state(x, params, op, opts)
    ok = (code == 0) & (resid <= stationary.RESIDUAL_TOL_G_S)
    for k in ("p_lp1", "p_lp2", "p_line"):
        ok = ok & jnp.isfinite(x[k])
    z = lambda v: jnp.where(ok, v, 0.0)  # noqa: E731  (no NaN into the run's where)
    zero = jnp.zeros(())
    return dict(use=jnp.where(ok, 1.0, 0.0), p_lp1=z(x["p_lp1"]), p_lp2=z(x["p_lp2"]), p_line=z(x["p_line"]),
                hpv_i=z(y.get("hpv_i", zero)), hpv_x=z(y.get("hpv_x", zero)))


def _cold_start(batch=None) -> dict:
    shape = () if batch is None else (batch,)
    return {k: np.zeros(shape) for k in _START_KEYS}


def _settle_key(opts: MeanValueOptions) -> MeanValueOptions:
    """The options the settle solve depends on (the physics ones): solver settings, the pump lag
    (unit DC gain) and the leakage choice (a traced switch) do not recompile it."""
    return MeanValueOptions(hpv_ball=opts.hpv_ball, inlet_min_width=opts.inlet_min_width,
                            icv_chamber=opts.icv_chamber, quad_points=opts.quad_points,
                            ramp_quad_points=opts.ramp_quad_points)


@functools.lru_cache(maxsize=8)
def _settle_compiled(opts: MeanValueOptions, batched: bool, mode: str = "map", workers: int = 1):
    """The settle solve, jitted; a batch by ``lax.map`` (``mode="map"``, in ``workers`` parts from
    one thread each) or one ``vmap``. Measured on the 41 benchmark points (2026-12-21, one
    process, ms per call): ``xpi_calibrated_linear`` (linear leakage) map 5.8, vmap 10.2, map in
    2 threads 3.6; ``xpi_default`` (physical leakage) map 26.7, vmap 11.1, map in 2 threads 13.6.
    Under ``lax.map`` the leakage switch stays a branch, so the linear law skips the quadrature of
    the physical one, and the small buffers run in XLA:CPU's sequential mode; under ``vmap`` the
    quadrature runs for the whole batch at once (see :func:`batch_mode_for`). Session 17 measured
    the 31 training points: map 7.3 against vmap 11.4 ms per call, 4.4 against 7.5 s to trace."""
    f = lambda p, s, r, lin, linear, fixed: settled_start(p, s, r, opts, lin, linear, fixed)  # noqa: E731
    if not batched:
        return jax.jit(f)
    if mode == "vmap":
        return jax.jit(jax.vmap(f, in_axes=(None, 0, 0, None, 0, 0)))
    g = jax.jit(lambda p, s, r, lin, linear, fixed: jax.lax.map(
        lambda a: f(p, a[0], a[1], lin, a[2], a[3]), (s, r, linear, fixed)))
    if workers == 1:
        return g
    from cyclerail.simulation import _Threaded

    t = _Threaded(lambda sh, b: g(sh[0], b[0], b[1], sh[1], b[2], b[3]), workers)
    return lambda p, s, r, lin, linear, fixed: t((p, lin), (s, r, linear, fixed))


def batch_mode_for(leakage_laws) -> str:
    """The default batch mode of the mean-value batch on CPU: ``"map"`` where every point runs the
    linear leakage law (2.42), else ``"vmap"``; ``"vmap"`` on accelerators. Why (41 benchmark
    points, 0.5 s each, rail held, 2026-12-21, one process, ms per call of the run alone, settled
    start): ``xpi_calibrated_linear`` map 18–19, vmap 22–26 with one thread, map 10–12 against
    vmap 19–25 with two; cold start, two threads, map 176 against vmap 238 (the whole public
    call, the two modes in turn, medians of 15: settled 21.1 against 33.9 ms, cold 175 against
    214 ms). ``xpi_default``
    (physical leakage): map 35–38, vmap 12–19 with one thread; map 22–23 against vmap 14–15 with
    two. The physical law's quadrature is dear in the sequential mode of a ``lax.map`` point and
    cheap per point in a ``vmap`` batch; the linear law under ``lax.map`` skips it (a branch)."""
    from cyclerail.simulation import default_batch_mode

    if default_batch_mode() != "map":
        return "vmap"
    return "map" if all(k == "linear" for k in leakage_laws) else "vmap"


def _check_start(start) -> None:
    if start not in START_MODES:
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"start: one of {START_MODES} (cold: LP1 at the relief cracking pressure, LP2 "
                             f"half-way, line at the rail; settled: LP1, LP2 and line at their rail-held "
                             f"equilibrium), got {start!r}")


def _start_switch(start, params, sched, rail0, opts, lin, sw, batch=None, mode="map", workers=1):
    """``sw["start"]`` for the run and the per-point record (``res.meta["start"]``). ``sched``: the
    padded schedule the run gets (one settle program per row bucket, as the run); ``mode``,
    ``workers``: of a batch's settle solve (:func:`_settle_compiled`)."""
    if start == "cold":
        sw["start"] = _cold_start(batch)
        return ["cold"] * (1 if batch is None else batch)
    settle = _settle_compiled(_settle_key(opts), batch is not None, mode, workers if mode == "map" else 1)
    st = settle(params, sched, rail0, lin, sw["linear"], sw["fixed_rail"])
    st = jax.tree.map(np.asarray, st)
    sw["start"] = st
    return ["settled" if u > 0.5 else "cold (no rail-held equilibrium of LP1, LP2 and the line found)"
            for u in np.atleast_1d(st["use"])]


@functools.lru_cache(maxsize=32)
def _compiled(n_save: int, opts: MeanValueOptions, batched: bool, mode: str = "vmap"):
    """The solve, jitted; ``batched``: over the leading axis of schedule, ``rail0`` and switches,
    by ``vmap`` or, ``mode="map"``, one point after the other (``lax.map``)."""
    f = functools.partial(_solve_one, n_save=n_save, opts=opts)
    if batched and mode == "vmap":
        f = jax.vmap(f, in_axes=(None, 0, None, 0, 0))
    elif batched:
        one = f

        def f(p, sched, lin, rail0, sw):
            return jax.lax.map(lambda a: one(p, a[0], lin, a[1], a[2]), (sched, rail0, sw))
    return jax.jit(f)


@functools.lru_cache(maxsize=8)
def _threaded(n_save: int, opts: MeanValueOptions, workers: int, mode: str = "vmap"):
    """The batched solve run in ``workers`` parts from one thread each (``simulation._Threaded``)."""
    from cyclerail.simulation import _Threaded

    f = _compiled(n_save, opts, True, mode)
    return _Threaded(lambda shared, b: f(shared[0], b[0], shared[1], b[1], b[2]), workers)


def _bucket_rows(n: int) -> int:
    """Padded row count (compilations are shared between schedules of the same bucket)."""
    return max(8, 1 << (max(n, 2) - 1).bit_length())


def _pad(sched: InputSchedule, n_rows: int) -> InputSchedule:
    """Append rows 1 s apart after the last one, repeating its values (never reached by the run)."""
    k = n_rows - sched.n_rows
    if k <= 0:
        return sched
    # (on the host when the schedule is concrete, a driver's call; traced under ``solve``'s jit/grad)
    rows, xp = _host_or_traced({f: getattr(sched, f) for f in ("time",) + _SCHEDULE_CHANNELS}, np.float64)
    last = rows["time"][..., -1:]
    extra = last + xp.arange(1, k + 1, dtype=np.float64)
    rep = lambda v: xp.concatenate([v, xp.repeat(v[..., -1:], k, axis=-1)], axis=-1)  # noqa: E731
    return InputSchedule(time=xp.concatenate([rows["time"], extra], axis=-1), imv_by_area=sched.imv_by_area,
                         **{f: rep(rows[f]) for f in _SCHEDULE_CHANNELS})


def _switches(sched, fixed_rail, linear, batch=None):
    """Dynamic switches: ``fixed_rail`` and ``linear`` are bools or (per point) sequences of bools."""
    f = lambda v: np.asarray(v, dtype=np.float64)  # noqa: E731  (host arrays: no dispatch)
    sw = dict(fixed_rail=f(fixed_rail), linear=f(linear), t1=sched.time[..., -1])
    if batch is not None:
        sw["fixed_rail"] = np.broadcast_to(sw["fixed_rail"], (batch,))
        sw["linear"] = np.broadcast_to(sw["linear"], (batch,))
    return sw


_LEAKAGE_RECORD = {"physical": "physical: cycle-average of the plunger leakage, thesis (2.33)-(2.41)",
                   "linear": "linear fit, thesis (2.42)"}


def leakage_record(opts: MeanValueOptions, lin: LinearLeakage | None = None) -> dict:
    """The leakage law of a run for its record: ``leakage_model`` and, for (2.42), the
    coefficients ``linear_leakage`` (file units)."""
    out = {"leakage_model": _LEAKAGE_RECORD[opts.leakage]}
    if opts.leakage == "linear":
        out["linear_leakage"] = (lin or LinearLeakage()).as_dict()
    return out


@dataclass
class MeanValueResult:
    """Traces over time, time-mean flows and summary of one mean-value run (or a batch: leading axis).

    - ``time_s`` (N,) or (B, N); ``traces[name]`` in display units ``units[name]``
    - ``means[name]``: mean flows (g/s) over ``[averaging_start_s, end]`` — the same keys as the
      cycle model's ``CycleResult.means`` (``hpp_inlet``, ``hpp_delivered``, ``hpp_leakage``, …)
    - ``final[name]``: the flows at the last time (g/s) — the steady-state values of a settled run
    - ``summary``: scalars (mean/final pressures, share of time the geometric flow limits, …)
    - ``cum`` (kg): cumulative mass through every path; ``state``: saved states (solver units)
    - ``meta``: ``leakage_model`` and its coefficients, options, inputs description
    """

    time_s: np.ndarray
    traces: dict
    units: dict
    means: dict
    final: dict
    summary: dict
    cum: dict
    state: dict
    stats: dict
    points: list[str]
    params_name: str
    fixed_rail: bool | list
    averaging_start_s: float | np.ndarray
    meta: dict = field(default_factory=dict)
    model: str = "mean-value"
    status: list = field(default_factory=list)  # per point: cyclerail.simulation.point_status

    @property
    def failed(self) -> list[int]:
        """Indices of the points whose solve failed (a batch run with ``on_failure="status"``)."""
        return [i for i, s in enumerate(self.status) if s.startswith("failed")]

    def __repr__(self) -> str:  # a summary, not kilobytes of arrays in a notebook cell
        from cyclerail.simulation import result_repr

        span = np.asarray(self.time_s)[..., -1] - np.asarray(self.time_s)[..., 0]
        lm = self.meta.get("leakage_model", "")
        laws = sorted({(str(v).split() or [""])[0].strip(":,") for v in (lm if isinstance(lm, list) else [lm])})
        return result_repr(self, f"{float(np.max(span)):g} s, {'/'.join(laws)} leakage")

    @property
    def batched(self) -> bool:
        return np.ndim(self.time_s) == 2

    def point(self, i: int) -> "MeanValueResult":
        """Point ``i`` of a batched result."""
        if not self.batched:
            raise IndexError("not a batched result")
        sel = lambda d: {k: (sel(v) if isinstance(v, dict) else np.asarray(v)[i]) for k, v in d.items()}  # noqa: E731
        return MeanValueResult(self.time_s[i], sel(self.traces), self.units, sel(self.means), sel(self.final),
                               sel(self.summary), sel(self.cum), sel(self.state), sel(self.stats), [self.points[i]],
                               self.params_name,
                               self.fixed_rail[i] if isinstance(self.fixed_rail, list) else self.fixed_rail,
                               float(np.asarray(self.averaging_start_s)[i]),
                               {k: (v[i] if isinstance(v, list) else v) for k, v in self.meta.items()},
                               status=[self.status[i]] if self.status else [])

    def summary_row(self) -> dict:
        """Flat dict of the summary and means (one point)."""
        row = {f"mean_{k}_g_s": float(v) for k, v in self.means.items()}
        row.update({f"final_{k}_g_s": float(v) for k, v in self.final.items()})
        row.update({k: float(v) for k, v in self.summary.items()})
        return row

    def trace_columns(self) -> dict:
        cols = {"time_s": self.time_s}
        for k, v in self.traces.items():  # a dimensionless trace ("-") has no unit suffix
            cols[k if self.units[k] == "-" else f"{k}_{self.units[k].replace('/', '_')}"] = v
        return cols

    def to_csv(self, path: str | Path) -> Path:
        """Write the traces of a single point as CSV (one row per saved time)."""
        if self.batched:
            raise ValueError("to_csv writes one point: use res.point(i).to_csv(...)")
        cols = self.trace_columns()
        return write_columns_csv(path, cols)

    def to_dataframe(self):
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover
            raise ImportError("to_dataframe needs pandas (pip install pandas); use to_csv otherwise") from exc
        if self.batched:
            raise ValueError("to_dataframe takes one point: use res.point(i).to_dataframe()")
        return pd.DataFrame(self.trace_columns())

    def to_json(self) -> dict:
        if self.batched:
            return {"model": self.model, "points": self.points, "params": self.params_name,
                    "fixed_rail": self.fixed_rail, "status": self.status,
                    "averaging_start_s": np.asarray(self.averaging_start_s, dtype=float).tolist(),
                    "summary": [self.point(i).summary_row() for i in range(len(self.points))],
                    "stats": {k: np.asarray(v).tolist() for k, v in self.stats.items()}, **self.meta}
        return {"model": self.model, "points": self.points, "params": self.params_name, "fixed_rail": self.fixed_rail,
                "status": self.status, "averaging_start_s": float(self.averaging_start_s), "summary": self.summary_row(),
                "stats": {k: np.asarray(v).tolist() for k, v in self.stats.items()}, **self.meta}

    def plot(self, out_dir: str | Path) -> list[Path]:
        return plot_mean_value(self, out_dir)


def _summarize(ys, time_s, i0, fixed_rail):
    """Means over ``[time_s[i0], end]``, final flows and summary scalars of one run (``time_s``
    (N,), ``i0`` an int: floats) or of a batch at once (``time_s`` (B, N), ``i0`` (B,): arrays)."""
    t = np.asarray(time_s, dtype=float)
    i0 = np.asarray(i0)
    at = lambda a, i: np.take_along_axis(np.asarray(a), np.asarray(i)[..., None], axis=-1)[..., 0]  # noqa: E731
    out = (lambda v: float(v)) if t.ndim == 1 else (lambda v: np.asarray(v, dtype=float))  # noqa: E731
    dt = t[..., -1] - at(t, i0)
    cum = ys["cum"]
    means, final = {}, {}
    with np.errstate(invalid="ignore", divide="ignore"):
        for name, key in MEANS.items():
            c = np.asarray(cum[key])
            means[name] = np.where(dt > 0, (c[..., -1] - at(c, i0)) / np.where(dt > 0, dt, 1.0), np.nan)
    tr = {k: np.asarray(v) for k, v in ys.items() if k not in ("cum", "state")}
    fin_keys = {"hpp_inlet": "m_hpp_inlet", "hpp_delivered": "m_hpp_delivered", "hpp_leakage": "m_hpp_leakage",
                "imv": "m_imv", "orifice": "m_orifice", "injected": "m_injected", "pilot": "m_pilot",
                "static_leakage": "m_static_leakage", "mdv": "m_mdv", "hpv": "m_hpv", "geometric": "m_geometric",
                "icv_limit": "m_icv_limit"}
    for name, key in fin_keys.items():
        final[name] = out(tr[key][..., -1] / GRAM)
    means["total_flow"] = means["imv"] + means["air_bleed"]
    means["total_return"] = (means["pilot"] + means["static_leakage"] + means["hpp_leakage"] + means["air_bleed"]
                             + means["venturi"] + means["mdv"] + means["hpv"])
    means = {k: out(v) for k, v in means.items()}
    window = np.arange(t.shape[-1]) >= i0[..., None]  # the averaging window [i0, end]
    w = (np.gradient(t, axis=-1) if t.shape[-1] > 1 else np.ones_like(t)) * window
    wm = lambda a: out(np.sum(np.where(window, a, 0.0) * w, axis=-1) / np.sum(w, axis=-1))  # noqa: E731
    summary = {
        "mean_p_lp1_bar": wm(tr["p_lp1"] / BAR), "mean_p_lp2_bar": wm(tr["p_lp2"] / BAR),
        "mean_p_line_bar": wm(tr["p_line"] / BAR), "mean_p_rail_bar": wm(tr["p_rail"] / BAR),
        "final_p_lp1_bar": out(tr["p_lp1"][..., -1] / BAR), "final_p_lp2_bar": out(tr["p_lp2"][..., -1] / BAR),
        "final_p_line_bar": out(tr["p_line"][..., -1] / BAR), "final_p_rail_bar": out(tr["p_rail"][..., -1] / BAR),
        "min_p_rail_bar": out(np.min(np.where(window, tr["p_rail"], np.inf), axis=-1) / BAR),
        "max_p_rail_bar": out(np.max(np.where(window, tr["p_rail"], -np.inf), axis=-1) / BAR),
        "geometric_limit_share": wm(tr["geometric_share"] > 0.5),
        "final_p_hp_bar": out(tr["p_hp"][..., -1] / BAR),
        **mdv_trip(tr["mdv_latch"], t),
    }
    return means, final, summary


def _failures(codes, ys) -> list:
    from cyclerail.simulation import failure_messages

    codes = np.atleast_1d(np.asarray(codes))
    return failure_messages(codes, np.isfinite(np.asarray(ys["p_rail"]).reshape(codes.size, -1)).all(axis=1),
                            "mean-value")


def _build(ys, codes, nacc, nrej, sched, name, fixed_rail, opts, lin, points, batched, avg_start, failures=None):
    from cyclerail.simulation import nan_where_failed, point_status

    failures = failures or [None] * len(points)
    failed = np.array([f is not None for f in failures])
    ys = nan_where_failed(jax.tree.map(np.asarray, ys), failed)  # a failed point reports no numbers, only its status
    t0, t1 = np.asarray(sched.time[..., 0]), np.asarray(sched.time[..., -1])
    n_save = np.shape(ys["p_rail"])[-1]
    time_s = t0[..., None] + np.linspace(0.0, 1.0, n_save) * (t1 - t0)[..., None]
    traces = {k: np.asarray(ys[k]) * TRACES[k][1] for k in TRACES}
    traces["fuel_temperature"] = traces["fuel_temperature"] - 273.15  # K -> °C, the unit of the inputs
    # an IMV commanded by area has no current (its schedule channel holds an unused 0): NaN, not 0 A
    by_area = np.asarray(sched.imv_by_area, dtype=float) > 0.5
    cur = traces["imv_current"]
    traces["imv_current"] = np.where(by_area.reshape(by_area.shape + (1,) * (cur.ndim - by_area.ndim)), np.nan, cur)
    units = {k: TRACES[k][2] for k in TRACES}
    if batched:  # all points at once (one point at a time cost ~0.17 ms each on the host)
        a0 = t0 + 0.5 * (t1 - t0) if avg_start is None else np.broadcast_to(float(avg_start), t0.shape)
        i0 = np.clip(np.sum(time_s < (a0 - 1e-12)[:, None], axis=-1), 0, n_save - 2)  # searchsorted per row
        with np.errstate(invalid="ignore"):  # a failed point's NaN arrays
            means, final, summary = _summarize(ys, time_s, i0, fixed_rail)
        means, final, summary = (nan_where_failed(d, failed) for d in (means, final, summary))
        avg = np.take_along_axis(time_s, i0[:, None], axis=-1)[:, 0]
    else:
        a0 = float(t0 + 0.5 * (t1 - t0) if avg_start is None else avg_start)
        i0 = int(np.clip(np.searchsorted(time_s, a0 - 1e-12), 0, n_save - 2))
        means, final, summary = _summarize(ys, time_s, i0, fixed_rail)
        avg = float(time_s[i0])
    meta = {**leakage_record(opts, lin), "options": {k: v for k, v in opts.__dict__.items()}}
    return MeanValueResult(
        time_s=time_s, traces=traces, units=units, means=means, final=final, summary=summary,
        cum={k: np.asarray(v) * GRAM for k, v in ys["cum"].items()}, state=ys["state"],
        stats={"accepted_steps": np.asarray(nacc), "rejected_steps": np.asarray(nrej)}, points=points,
        params_name=name, fixed_rail=fixed_rail, averaging_start_s=avg, meta=meta,
        status=[point_status(f, float(t)) for f, t in zip(failures, np.atleast_1d(summary["mdv_trip_time_s"]))],
    )


def _check_options(options) -> None:
    if options is not None and not isinstance(options, MeanValueOptions):
        from cyclerail.parameters import ParameterError

        hint = (f" (for the leakage law: options=MeanValueOptions(leakage={options!r}))"
                if options in ("linear", "physical") else "")
        raise ParameterError(f"options: a MeanValueOptions or None, got {type(options).__name__} {options!r}{hint}")


def _as_schedule(inputs, duration_s):
    from cyclerail.parameters import ParameterError

    if isinstance(inputs, InputSchedule):
        return inputs
    if isinstance(inputs, (str, Path)):
        return read_inputs_csv(inputs)
    if isinstance(inputs, OperatingPoint):
        if duration_s is None:
            raise ParameterError("duration_s is needed for a constant operating point")
        if isinstance(duration_s, (str, bytes)) or not np.issubdtype(np.asarray(duration_s).dtype, np.number):
            raise ParameterError(f"duration_s: a number of seconds, got {duration_s!r}")
        if not (0.0 < float(np.max(duration_s)) <= 1e5):
            raise ParameterError(f"duration_s: in (0, 1e5] s, got {duration_s!r}")
        return constant_schedule(inputs, duration_s)
    raise TypeError(f"inputs: an OperatingPoint, an InputSchedule or a CSV path, got {type(inputs).__name__}")


def _n_save(sched, n_save, save_dt_s):
    if n_save is not None:
        return int(n_save)
    span = float(np.max(np.asarray(sched.time[..., -1] - sched.time[..., 0])))
    if save_dt_s is not None and not (math.isfinite(save_dt_s) and 0.0 < save_dt_s <= max(span, 1e-9)):
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"save_dt_s: in (0, {span:g}] s (the run's span), got {save_dt_s!r}")
    dt = save_dt_s if save_dt_s is not None else max(span / 2000.0, 1e-3)
    return int(min(max(round(span / dt) + 1, 11), 200_001))


def simulate_mean_value(params, inputs, duration_s: float | None = None, *, fixed_rail: bool = False,
                        options: MeanValueOptions | None = None, linear_leakage: LinearLeakage | None = None,
                        rail_pressure_bar: float | None = None, n_save: int | None = None,
                        save_dt_s: float | None = None, averaging_start_s: float | None = None,
                        start: str = "cold") -> MeanValueResult:
    """Run the mean-value model for one operating point or one time-varying input.

    Args:
        params: ParameterSet (or its SI pytree).
        inputs: an :class:`~cyclerail.operating.OperatingPoint` (held for ``duration_s``), an
            :class:`~cyclerail.inputs.InputSchedule`, or the path of an inputs CSV.
        duration_s: run length (s) for a constant operating point.
        fixed_rail: rail pressure is the boundary value ``op.rail_pressure`` (as the cycle model).
        options: :class:`MeanValueOptions` (static). Default (None): ``MeanValueOptions()`` with the
            leakage law the set was calibrated with, :func:`preferred_leakage` (``"linear"`` for
            ``xpi_calibrated_linear``, the mean-value model's shipped default; ``"physical"``, the
            cycle-average of (2.33)–(2.41), for every set without (2.42) coefficients).
        linear_leakage: (2.42) coefficients (default: the set's, else the representative ones).
        rail_pressure_bar: initial line/rail pressure (bar); default the first row's rail pressure.
        n_save / save_dt_s: saved time grid (default ≤ 2001 points over the run).
        averaging_start_s: start of the window of ``means`` (default: the second half of a
            constant-point run, the whole run for time-varying inputs).
        start: ``"cold"`` (default; :func:`initial_state`) or ``"settled"``: LP1, LP2 and the line
            start at their equilibrium with the rail held (at the pressure a fixed rail holds, else
            at the initial rail pressure): :func:`settled_start`, a separately compiled Newton
            solve, ~10–15 s to compile once per process and schedule-row bucket. A point without
            such an equilibrium starts cold; ``res.meta["start"]`` says which start each point had.
            A held point then skips the low-pressure start-up transient (~95 % of its steps).
    Returns:
        :class:`MeanValueResult`. Raises :class:`SimulationError` if the solve fails.
    """
    _check_options(options)
    _check_start(start)
    options = default_options(params) if options is None else options
    p, name = _as_params(params)
    sched = _as_schedule(inputs, duration_s)
    if not isinstance(inputs, OperatingPoint):
        check_hpv_inputs(p, sched)
    if averaging_start_s is None and not isinstance(inputs, OperatingPoint):
        averaging_start_s = float(sched.time[0])  # time-varying inputs: mean over the whole run
    ns = _n_save(sched, n_save, save_dt_s)
    rail0 = None if rail_pressure_bar is None else np.float64(rail_pressure_bar * BAR)  # strong type: no recompile
    fn = _compiled(ns, _compile_key(options), False)
    lin = linear_leakage_of(params, linear_leakage)
    sw = _switches(sched, bool(fixed_rail), options.leakage == "linear")
    rail0 = rail0 if rail0 is not None else sched.rail_pressure[0]
    padded = _pad(sched, _bucket_rows(sched.n_rows))
    started = _start_switch(start, p, padded, rail0, options, lin, sw)
    ys, code, nacc, nrej = fn(p, padded, lin, rail0, sw)
    points = [sched.describe() if sched.n_rows > 2 or isinstance(inputs, (str, Path)) else _describe_ops(sched)[0]]
    from cyclerail.simulation import raise_failures

    raise_failures("mean-value", points, _failures(code, ys), SimulationError)
    res = _build(ys, code, nacc, nrej, sched, name, bool(fixed_rail), options, lin, points, False, averaging_start_s)
    res.meta["inputs"] = points[0]
    res.meta["start"] = started[0]
    return res


def solve(params, sched: InputSchedule, *, n_save: int, fixed_rail: bool = False, leakage: str | None = None,
          rail_pressure=None, options: MeanValueOptions | None = None,
          linear_leakage: LinearLeakage | None = None, start: str = "cold"):
    """Differentiable core of one run: ``(saved, result_code)`` — jit/grad/vmap-able in ``params``,
    ``sched`` and ``linear_leakage`` (``n_save``, the switches and ``options`` are static Python values).

    ``params``: the SI pytree (``ps.params``, what ``jax.grad``/``jit``/``vmap`` trace) or a
    ParameterSet (not a pytree: close over it, do not pass it as a traced argument). A
    ParameterSet brings the leakage law it was calibrated with and its (2.42) coefficients, as
    the drivers do (``options=None``: :func:`default_options`; ``linear_leakage=None``: the set's
    own). The SI pytree carries neither: ``options=None`` is then the physical law. The linear law
    (``leakage="linear"`` or ``options.leakage``) needs coefficients — given, or the set's own —
    and is an error without them, not a run on the representative placeholders of
    :class:`LinearLeakage` (pass ``linear_leakage=LinearLeakage()`` to mean those). Before
    2026-12-21 only the SI pytree was taken, so the shipped ``xpi_calibrated_linear`` ran the
    physical law here unless told otherwise (1014 instead of 2052 bar at 1000 rpm, 1.3 A, 2 ms,
    with the sets of that day), and ``leakage="linear"`` alone ran the placeholders.

    ``saved`` has every trace of :data:`TRACES` in SI on the ``n_save``-point time grid, ``cum``
    (g) and ``state`` (solver units). ``rail_pressure``: initial line/rail pressure (Pa; default
    the first row's). ``start``: as :func:`simulate_mean_value` (``"settled"``: the rail-held
    Newton solve of :func:`settled_start` runs inside the traced function, differentiable).
    Example, on the shipped mean-value set ``ps``: ``opts, lin = mv.default_options(ps),
    mv.linear_leakage_of(ps)``, then ``jax.grad(lambda P: solve(P, s, n_save=2, options=opts,
    linear_leakage=lin)[0]["p_rail"][-1])(ps.params)``.
    """
    _check_start(start)
    if hasattr(params, "params"):  # a ParameterSet: its law and coefficients, as the drivers
        options = default_options(params) if options is None else options
        if linear_leakage is None and getattr(params, "linear_leakage", None):
            linear_leakage = linear_leakage_of(params)
        params = params.params
    options = MeanValueOptions() if options is None else options
    if (leakage or options.leakage) == "linear" and linear_leakage is None:
        from cyclerail.parameters import ParameterError

        raise ParameterError("meanvalue.solve: the linear leakage law (2.42) needs its coefficients: "
                             "linear_leakage=mv.linear_leakage_of(ps), or a ParameterSet that has them "
                             "(LinearLeakage() for the representative placeholders)")
    lin = LinearLeakage() if linear_leakage is None else linear_leakage
    sw = _switches(sched, bool(fixed_rail), (leakage or options.leakage) == "linear")
    sw["linear"] = (leakage or options.leakage) == "linear"  # static here: only the chosen leakage is traced
    rail0 = sched.rail_pressure[0] if rail_pressure is None else jnp.asarray(rail_pressure, dtype=jnp.float64)
    if start == "settled":
        sw["start"] = settled_start(params, sched, rail0, _settle_key(options), lin, sw["linear"], sw["fixed_rail"])
    ys, code, _, _ = _solve_one(params, _pad(sched, _bucket_rows(sched.n_rows)), lin, rail0, sw, n_save=n_save,
                                opts=_compile_key(options))
    return ys, code


def _describe_ops(sched) -> list[str]:
    """Description of every point of a constant schedule, single or batched: its first row, on the
    host (one host copy, one batched OperatingPoint: ~0.3 ms per point less than one per point)."""
    s = jax.tree.map(np.asarray, sched)
    if not sched.batch_shape:
        s = jax.tree.map(lambda a: a[None], s)
    op = OperatingPoint(imv_by_area=s.imv_by_area, **{k: getattr(s, k)[:, 0] for k in _SCHEDULE_CHANNELS})
    span = s.time[:, -1] - s.time[:, 0]
    return [op.describe(i) + f", {float(span[i]):g} s" for i in range(span.shape[0])]


def simulate_mean_value_batch(params, inputs, duration_s: float | None = None, *, fixed_rail=False,
                              options: MeanValueOptions | None = None,
                              linear_leakage: LinearLeakage | None = None, rail_pressure_bar=None,
                              n_save: int | None = None, save_dt_s: float | None = None,
                              averaging_start_s: float | None = None, leakage=None,
                              workers: int | None = None, on_failure: str = "raise",
                              start: str = "cold", batch_mode: str | None = None) -> MeanValueResult:
    """A batch of runs in one jit-compiled solve (leading axis of ``inputs``; ``batch_mode``).

    On CPU the batch is dealt into ``workers`` parts (default
    :func:`cyclerail.simulation.default_workers`: one per core), each run from its own thread
    (:class:`cyclerail.simulation._Threaded`; 41 points × 0.5 s, core solve: 1.67× on 2 cores,
    2026-12-12).

    ``inputs``: a batched OperatingPoint (``operating.stack`` / ``read_points_csv``; each held for
    ``duration_s``) or a batched InputSchedule (``inputs.stack_schedules``: same number of rows).
    ``rail_pressure_bar``: None, a scalar or one value per point. ``fixed_rail`` (bool) and
    ``leakage`` (None = ``options.leakage``, ``"physical"``/``"linear"``) may also be given per
    point: they are traced switches, one compilation per batch mode serves every mix (the default
    mode changes with the mix of laws, :func:`batch_mode_for`: a new compilation). Other arguments as
    :func:`simulate_mean_value` (``options=None``: :func:`default_options`). ``on_failure``: as
    :func:`cyclerail.simulation.simulate_batch` (``"raise"``, or ``"status"``: failed points NaN,
    ``res.status[i]`` says why). ``start``: as :func:`simulate_mean_value` (the settled start is
    one compiled Newton solve of all points before the run, in the batch's mode).

    ``batch_mode``: ``"vmap"`` vectorizes the points (what pays on a GPU); ``"map"`` runs them one
    after the other inside the compiled program (``lax.map``): each point keeps its own step
    sequence, a per-point switch such as the leakage law stays a branch (under ``vmap`` both laws
    are evaluated), and the step's buffers stay small enough for XLA:CPU's sequential mode, so the
    threads of ``workers`` run side by side instead of sharing XLA's pool. Default (None,
    :func:`batch_mode_for`): on CPU ``"map"`` where every point runs the linear leakage law,
    ``"vmap"`` where any runs the physical one (its quadrature is cheaper per point in a ``vmap``
    batch); ``"vmap"`` on accelerators. The settled start's solve takes the same mode. Recorded
    in ``res.meta["batch_mode"]``.
    """
    from cyclerail.simulation import check_batch_mode, check_on_failure, raise_failures

    check_on_failure(on_failure)
    _check_options(options)
    _check_start(start)
    if batch_mode is not None:
        check_batch_mode(batch_mode)
    options = default_options(params) if options is None else options
    p, name = _as_params(params)
    sched = _as_schedule(inputs, duration_s)
    if not sched.batch_shape:
        raise ValueError("simulate_mean_value_batch needs batched inputs (leading axis)")
    nb = sched.batch_shape[0]
    ns = _n_save(sched, n_save, save_dt_s)
    rail0 = (sched.rail_pressure[:, 0] if rail_pressure_bar is None
             else jnp.broadcast_to(jnp.asarray(rail_pressure_bar, dtype=jnp.float64) * BAR, (nb,)))
    lin = linear_leakage_of(params, linear_leakage)
    from cyclerail.parameters import ParameterError

    leak = [options.leakage] * nb if leakage is None else ([leakage] * nb if isinstance(leakage, str) else list(leakage))
    fixed = [bool(fixed_rail)] * nb if np.ndim(fixed_rail) == 0 else [bool(v) for v in fixed_rail]
    if len(leak) != nb or len(fixed) != nb or any(k not in _LEAKAGE_RECORD for k in leak):
        raise ParameterError(f"leakage / fixed_rail: one value per point ({nb}); leakage in {sorted(_LEAKAGE_RECORD)}")
    sw = _switches(sched, fixed, [k == "linear" for k in leak], batch=nb)
    padded = _pad(sched, _bucket_rows(sched.n_rows))
    from cyclerail.simulation import resolve_workers

    workers = resolve_workers(workers, nb)
    mode = batch_mode or batch_mode_for(leak)
    fn = _compiled(ns, _compile_key(options), True, mode)
    started = _start_switch(start, p, padded, rail0, options, lin, sw, batch=nb, mode=mode, workers=workers)
    batched = (padded, rail0, sw)
    if workers == 1:
        ys, code, nacc, nrej = fn(p, batched[0], lin, batched[1], batched[2])
    else:
        ys, code, nacc, nrej = _threaded(ns, _compile_key(options), workers, mode)((p, lin), batched)
    points = _describe_ops(sched) if sched.n_rows == 2 else [sched.describe(i) for i in range(nb)]
    failures = _failures(code, ys)
    if on_failure == "raise":
        raise_failures("mean-value", points, failures, SimulationError)
    res = _build(ys, code, nacc, nrej, sched, name, fixed if np.ndim(fixed_rail) else bool(fixed_rail), options, lin,
                 points, True, averaging_start_s, failures)
    res.meta["leakage_model"] = [_LEAKAGE_RECORD[k] for k in leak]
    res.meta["start"] = started
    res.meta["batch_mode"] = mode
    if "linear" in leak:
        res.meta["linear_leakage"] = lin.as_dict()
    return res


# --------------------------------------------------------------------------------------------
# the linear leakage fit (2.42)
# --------------------------------------------------------------------------------------------
def fit_linear_leakage(params, ops: OperatingPoint, target_g_s=None, duration_s: float = 1.0,
                       options: MeanValueOptions = MeanValueOptions()) -> tuple[LinearLeakage, dict]:
    """Least-squares fit of the thesis' linear leakage (2.42) (``jnp.linalg.lstsq``).

    ``target_g_s`` (one value per point of the batched ``ops``): measured HPP leakage. If None, the
    target is the mean-value model's physical leakage at the fixed-rail steady state of each point
    (which is how the defaults of :class:`LinearLeakage` were made). Regressors: IMV current (A),
    speed (rpm), HPP outlet (= line) pressure (bar; at the steady state), 1. Returns the
    coefficients and a dict with the residuals (g/s) and the relative RMS error.
    """
    res = simulate_mean_value_batch(params, ops, duration_s, fixed_rail=True,
                                    options=MeanValueOptions(**{**options.__dict__, "leakage": "physical",
                                                                 "one_way_ocv": False}))  # the law itself
    p_out = np.asarray(res.summary["final_p_line_bar"])
    cur = np.asarray(ops.imv_current)
    rpm = np.asarray(ops.speed) * 60 / (2 * math.pi)
    y = np.asarray(res.final["hpp_leakage"]) if target_g_s is None else np.asarray(target_g_s, dtype=float)
    A = jnp.stack([jnp.asarray(cur), jnp.asarray(rpm), jnp.asarray(p_out), jnp.ones_like(jnp.asarray(rpm))], axis=1)
    coef = np.asarray(jnp.linalg.lstsq(A, jnp.asarray(y))[0])
    fit = LinearLeakage(*[np.asarray(float(c)) for c in coef])
    resid = np.asarray(A @ jnp.asarray(coef)) - y
    return fit, {"residual_g_s": resid, "rel_rms": float(np.sqrt(np.mean(resid**2)) / np.sqrt(np.mean(y**2)))}


# --------------------------------------------------------------------------------------------
# plots
# --------------------------------------------------------------------------------------------
def plot_mean_value(res: MeanValueResult, out_dir: str | Path) -> list[Path]:
    """PNGs of one run: pressures, HPP flows (with the geometric and ICV limits), rail outflows,
    inputs over time. Returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if res.batched:
        raise ValueError("plot one point: res.point(i).plot(...)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t, tr = np.asarray(res.time_s), res.traces
    title = res.points[0] if res.points else ""
    paths = []

    def save(fig, fname):
        fig.tight_layout()
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
        paths.append(out / fname)

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    a1.plot(t, tr["p_lp1"], lw=1, label="before IMV (LP1)")
    a1.plot(t, tr["p_lp2"], lw=1, label="after IMV (HPP inlet)")
    a1.set_ylabel("pressure (bar)")
    a1.legend(fontsize=8)
    a1.set_title(f"Mean-value model: pressures (thesis Fig. 3.1, paper Fig. 5)\n{title}", fontsize=9)
    a2.plot(t, tr["p_line"], lw=1, label="fuel line")
    a2.plot(t, tr["p_rail"], lw=1, label="rail")
    a2.set_ylabel("pressure (bar)")
    a2.set_xlabel("time (s)")
    a2.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    save(fig, "mv_pressures.png")

    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(t, tr["m_geometric"], lw=1, ls="--", label="geometric limit (2.31)")
    ax.plot(t, tr["m_icv_limit"], lw=1, ls=":", label="ICV limit (choked)")
    ax.plot(t, tr["m_hpp_inlet"], lw=1.4, label="HPP inlet")
    ax.plot(t, tr["m_hpp_delivered"], lw=1, label="HPP delivered")
    ax.plot(t, tr["m_hpp_leakage"], lw=1, label=f"leakage ({res.meta.get('leakage_model', '')[:8]})")
    lim = np.nanmax(np.concatenate([tr["m_hpp_inlet"], tr["m_geometric"]]))
    ax.set_ylim(bottom=min(0.0, np.nanmin(tr["m_hpp_leakage"])), top=1.3 * lim if np.isfinite(lim) and lim > 0 else None)
    ax.set_ylabel("mass flow (g/s)")
    ax.set_xlabel("time (s)")
    ax.set_title(f"HPP mean flows (thesis Fig. 3.6)\n{title}", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, "mv_hpp_flows.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, tr["m_orifice"], lw=1, label="into rail (orifice)")
    ax.plot(t, tr["m_injected"], lw=1, label="injected")
    ax.plot(t, tr["m_pilot"], lw=1, label="pilot")
    ax.plot(t, tr["m_static_leakage"] + tr["m_mdv"] + tr["m_hpv"], lw=1, label="static leak + MDV + HPV")
    ax.set_ylabel("mass flow (g/s)")
    ax.set_xlabel("time (s)")
    ax.set_title(f"Rail flows (thesis (2.43))\n{title}", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, "mv_rail_flows.png")

    fig, axs = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    axs[0].plot(t, tr["engine_speed"], lw=1)
    axs[0].set_ylabel("speed (rpm)")
    axs[0].set_title(f"Inputs\n{title}", fontsize=9)
    axs[1].plot(t, tr["imv_current"], lw=1, label="IMV current (A)")
    axs[1].plot(t, tr["imv_area"], lw=1, label="IMV Cd·A (mm²)")
    axs[1].legend(fontsize=8)
    axs[2].plot(t, tr["injection_time"], lw=1)
    axs[2].set_ylabel("energising time (ms)")
    axs[2].set_xlabel("time (s)")
    for a in axs:
        a.grid(alpha=0.3)
    save(fig, "mv_inputs.png")
    return paths


# --------------------------------------------------------------------------------------------
# CLI hooks (cyclerail simulate --model mean-value ...)
# --------------------------------------------------------------------------------------------
def add_mean_value_args(parser) -> None:
    """Add the mean-value options to the ``cyclerail simulate`` parser (``--model`` is the caller's)."""
    g = parser.add_argument_group("time-varying inputs (both models) and mean-value options (--model mean-value)")
    g.add_argument("--inputs", help="CSV of time-varying inputs (time_s, engine_speed_rpm, imv_current_A, "
                   "injection_time_ms[, fuel_temperature_C]); the rail is then free")
    g.add_argument("--duration-s", type=float, default=None,
                   help="run length for a constant point / --points (default 2 s fixed rail, 20 s free rail)")
    g.add_argument("--leakage", choices=("physical", "linear"), default=None,
                   help="HPP leakage: cycle-average of the physical plunger leakage or the linear fit (2.42); "
                        "default: the one the parameter set was calibrated with (linear when it carries "
                        "(2.42) coefficients, NAME.leakage.json), else physical")
    g.add_argument("--save-dt-s", type=float, default=None,
                   help="spacing of the saved time grid (mean-value model, and cycle-model --inputs runs)")
    g.add_argument("--pump-lag-ms", type=float, default=None, help="paper (8) first-order pump dynamics, tau in ms")
    g.add_argument("--start", choices=START_MODES, default=None,
                   help="initial state: cold (default; LP1 at the relief cracking pressure, LP2 half-way, line at "
                        "the rail) or settled (LP1, LP2 and line at their equilibrium with the rail held at the "
                        "fixed-rail pressure or, free rail, at the initial one: no low-pressure start-up "
                        "transient; a separate Newton solve, ~10-15 s more compile on the first run)")


def run_mean_value(a, ps, out: Path) -> tuple[MeanValueResult, list[Path], dict]:
    """Run ``cyclerail simulate --model mean-value`` from parsed args ``a`` (the caller's parser with
    :func:`add_mean_value_args`); writes ``summary.csv`` (batches), ``traces.csv`` and PNGs into
    ``out``. Returns (result, written paths, run record for summary.json). Prints a summary.

    Uses the caller's arguments ``speed_rpm, imv_area_percent, imv_current_A, injection_time_ms,
    rail_pressure_bar, fuel_temperature_C, free_rail, points, rtol, no_plots`` and, with
    ``inputs``, the schedule ``inputs_schedule`` that ``simulate_cli.check_option_combinations`` read.
    """
    import time as _time

    from cyclerail import operating

    opts = MeanValueOptions(leakage=a.leakage or preferred_leakage(ps),
                            pump_lag_s=None if a.pump_lag_ms is None else a.pump_lag_ms * 1e-3,
                            **({} if getattr(a, "rtol", None) is None else {"rtol": a.rtol, "atol": a.rtol}))
    start = getattr(a, "start", None) or "cold"
    from cyclerail.cli import _parse_sets

    note = unused_leakage_overrides(_parse_sets(a.set), opts.leakage)
    if note:
        print(note, file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    t_start = _time.perf_counter()
    if a.inputs:
        sched = a.inputs_schedule  # read and validated by simulate_cli.check_option_combinations
        fixed = False
        print(f"mean-value model, {sched.describe()} (free rail) ...", flush=True)
        res = simulate_mean_value(ps, sched, options=opts, rail_pressure_bar=a.rail_pressure_bar,
                                  save_dt_s=a.save_dt_s, averaging_start_s=float(sched.time[0]), start=start)
        paths.append(res.to_csv(out / "traces.csv"))
        if not a.no_plots:
            paths += res.plot(out)
        _print(res, imv_curve_source(ps))
    elif a.points:
        fixed = not a.free_rail
        ops, rows = operating.read_points_csv(a.points, rail_pressure_bar=a.rail_pressure_bar)
        dur = a.duration_s or (2.0 if fixed else 20.0)
        n = ops.batch_shape[0]
        print(f"mean-value model, {n} points from {a.points} ({'fixed' if fixed else 'free'} rail, {dur:g} s each) ...",
              flush=True)
        res = simulate_mean_value_batch(ps, ops, dur, fixed_rail=fixed, options=opts, save_dt_s=a.save_dt_s,
                                        on_failure="status", start=start)
        from cyclerail.simulate_cli import _write_batch_traces, _write_rows, points_summary_rows

        cold = [i + 1 for i, k in enumerate(res.meta["start"]) if start == "settled" and k != "settled"]
        if cold:
            print(f"settled start: no rail-held equilibrium of LP1, LP2 and the line at row(s) "
                  f"{', '.join(map(str, cold))}; they started cold")
        _write_rows(out / "summary.csv", points_summary_rows(res, rows, ops, a.rail_pressure_bar,
                                                                imv_curve_source(ps)))
        _write_batch_traces(out / "traces.csv", res)
        paths += [out / "summary.csv", out / "traces.csv"]
    else:
        from cyclerail.simulate_cli import point_from_args

        fixed = not a.free_rail
        op = point_from_args(a)
        dur = a.duration_s or (2.0 if fixed else 20.0)
        print(f"mean-value model, {op.describe()} ({'fixed' if fixed else 'free'} rail, {dur:g} s) ...", flush=True)
        res = simulate_mean_value(ps, op, dur, fixed_rail=fixed, options=opts, save_dt_s=a.save_dt_s, start=start)
        paths.append(res.to_csv(out / "traces.csv"))
        if not a.no_plots:
            paths += res.plot(out)
        _print(res, imv_curve_source(ps))
    wall = _time.perf_counter() - t_start
    record = {"model": "mean-value", "fixed_rail": fixed, "leakage_model": res.meta["leakage_model"],
              "options": opts.__dict__, "start": res.meta["start"], "wall_time_s": wall}
    return res, paths, record


def _print(res: MeanValueResult, imv_source: str | None = None) -> None:
    m, s = res.means, res.summary
    if res.meta.get("start", "cold") != "cold":
        print(f"start: {res.meta['start']}")
    print(f"mean flows from t = {float(res.averaging_start_s):g} s to the end (g/s), leakage: {res.meta['leakage_model']}")
    for k in ("hpp_inlet", "hpp_delivered", "hpp_leakage", "imv", "air_bleed", "venturi", "injected", "pilot",
              "total_flow", "total_return"):
        print(f"  {k:<16} {m[k]:10.4f}")
    if res.fixed_rail is True:
        print(f"  (into the fixed rail: total_flow - total_return - injected) "
              f"{m['total_flow'] - m['total_return'] - m['injected']:.4f}")
    print(f"  rail pressure mean/min/max over the same window {s['mean_p_rail_bar']:.1f}/{s['min_p_rail_bar']:.1f}/{s['max_p_rail_bar']:.1f} bar, "
          f"before/after IMV {s['mean_p_lp1_bar']:.2f}/{s['mean_p_lp2_bar']:.2f} bar, "
          f"geometric limit {100 * s['geometric_limit_share']:.0f} % of the time")
    print_mdv_warning(res, _by_area(res), imv_source)


def unused_leakage_overrides(overrides: dict | None, leakage: str,
                             how: str = "--leakage physical, or a set calibrated with it such as xpi_calibrated"
                             ) -> str | None:
    """A note for ``--set leakage.*`` overrides under the linear law (2.42), which reads none of the
    plunger-gap parameters of (2.33)-(2.41): the edit would change nothing."""
    keys = sorted(k for k in (overrides or {}) if k.startswith("leakage."))
    if leakage != "linear" or not keys:
        return None
    return (f"note: {', '.join(keys)} change(s) nothing here: the HPP leakage is the linear fit (2.42) the set was "
            f"calibrated with, which does not read the plunger-gap parameters; they act under the physical law ({how})")


def print_mdv_warning(res, by_area: bool, imv_source: str | None = None) -> None:
    """Print :func:`mdv_warning` for a single run (either model) whose MDV tripped (with the rail
    held, the fixed-rail wording, as the rows of a table)."""
    if res.summary["mdv_tripped"]:
        print("  " + mdv_warning(res.params_name, float(res.summary["mdv_trip_time_s"]), by_area,
                                 fixed_rail=getattr(res, "fixed_rail", False) is True, imv_source=imv_source))


def _by_area(res: MeanValueResult) -> bool:
    """Whether a single point's IMV was commanded by area (its IMV-current trace is NaN, :func:`_build`)."""
    return bool(np.all(np.isnan(np.asarray(res.traces["imv_current"]))))


IMV_CURVE_KEY = "imv.table_effective_area_mm2"
FIRST_GUESS_WORDS = ("to be calibrated", "first guess", "uncalibrated")  # in an IMV curve's source: not fitted


def imv_curve_source(ps) -> str | None:
    """Where a parameter set's IMV curve comes from (its ``imv.table_effective_area_mm2`` source),
    or None for a bare parameter pytree (no provenance)."""
    return getattr(ps, "sources", {}).get(IMV_CURVE_KEY)


def mdv_warning(params_name: str, trip_time_s: float, by_area: bool, where: str = "", fixed_rail: bool = False,
                imv_source: str | None = None) -> str:
    """The CLI's warning for a run whose MDV tripped (``where``: e.g. "row 3: "); with the rail held
    (``fixed_rail``) only a rail pressure above the trigger trips it.

    ``imv_source``: the provenance of the set's IMV curve (:func:`imv_curve_source`). A run
    commanded by IMV current whose curve's source says that it is a first guess (it contains
    "to be calibrated", "first guess" or "uncalibrated", as the reference set's does, and so any
    set copied from it) gets the advice to use a calibrated curve, with the source quoted. A
    curve from anywhere else (a calibration, a bench measurement, an override) gets no advice.
    Without a source (a bare pytree), the advice goes by the set's name (the reference set
    only)."""
    from cyclerail.parameters import DEFAULT_SETS, REFERENCE_SET

    if fixed_rail:
        return (f"WARNING: {where}the MDV tripped at t = {trip_time_s:.3g} s: the fixed rail pressure is above its "
                f"trigger (mdv.trigger_pressure_bar)")

    msg = (f"WARNING: {where}the MDV tripped at t = {trip_time_s:.3g} s (the rail reached the MDV's trigger "
           f"pressure, mdv.trigger_pressure_bar): the rail is in limp-home mode from then on. In open loop the "
           f"pump delivered more than the rail lost at these inputs")
    if by_area:
        return msg + " (the IMV area commanded is too large for the rail's outflow)"
    shipped = f"the shipped {', '.join(sorted(set(DEFAULT_SETS.values())))} or xpi_calibrated"
    if imv_source is not None:
        if not any(w in imv_source.lower() for w in FIRST_GUESS_WORDS):
            return msg
        return msg + (f"; this set's IMV curve ({IMV_CURVE_KEY}) is a first guess (its source: "
                      f"{imv_source!r}): inputs given as IMV currents need a calibrated curve, e.g. {shipped}, "
                      f"or one fitted by cyclerail calibrate")
    if params_name.removesuffix(" (edited)") == REFERENCE_SET:
        return msg + (f"; inputs given as IMV currents need a set whose IMV curve is calibrated, e.g. {shipped}, "
                      f"not the uncalibrated reference set {REFERENCE_SET}")
    return msg


def write_summary_json(res: MeanValueResult, path: Path, extra: dict | None = None) -> Path:
    from cyclerail.simulation import strict_json

    d = res.to_json()
    if extra:
        d.update(extra)
    path.write_text(strict_json(d))
    return path
