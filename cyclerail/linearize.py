"""Tangent linearization of the mean-value plant at a stationary point (paper section 4).

The paper validates "the tangent linearized model of the previous non-linear model" in the
frequency domain. Here the linearization is exact: the Jacobians of the plant right-hand side
:func:`cyclerail.control.plant_rhs` (the mean-value model of :mod:`cyclerail.meanvalue` plus the
IMV actuator of paper (3)–(5) when selected) with respect to its states and inputs, by forward-mode
autodiff (``jax.jacfwd``), at a stationary point of
:func:`cyclerail.stationary.mean_value_stationary`:

``ẋ = A δx + B δu``, ``δy = C δx + D δu``

- states ``x``: the plant states in solver units (bar, A, mm, m/s, g/s) without the MDV latch
  (held armed at 0: below the trigger pressure its rate and every derivative of it are 0, so it
  would only add a pole at 0 that no input reaches) and without the cumulative flows;
- inputs ``u`` (choice, ``inputs=``): ``"imv"`` — the IMV command (coil current in A with the
  ``"current"``/``"spool"`` actuators, coil voltage in V with ``"voltage"``); ``"hpv"`` — the
  HPV coil voltage (V, needs ``structure.hpv_enabled``); ``"injection_time"`` (ms) — the
  disturbance of the injection demand; ``"speed"`` (rpm);
- outputs ``y``: rail pressure (bar) and the HPP delivered flow (g/s, paper (8)'s ``Q_pmp``).

Transfer functions ``G(jω) = C (jωI − A)⁻¹ B + D`` are evaluated by a complex linear solve per
frequency (numerically safe for this stiff system — eigenvalues from ~1 to ~1e6 1/s — where the
polynomial form of ``scipy.signal.ss2tf`` loses the slow poles; :meth:`LinearModel.zpk` is
offered for inspection). Poles are the eigenvalues of ``A``. :meth:`LinearModel.to_scipy` gives a
``scipy.signal.StateSpace`` for simulation (``lsim``/``step``) and design.

:func:`trim` finds the command that puts the stationary rail pressure at a target (e.g. the
paper's 250 and 650 bar at 800 rpm) by Brent's method (``scipy.optimize.brentq``) over the
stationary solve.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from cyclerail import control
from cyclerail import meanvalue as mv
from cyclerail.cycle import BAR, GRAM
from cyclerail.operating import OperatingPoint
from cyclerail.parameters import ParameterError

__all__ = ["LinearModel", "linearize", "trim", "stationary_point", "INPUTS", "OUTPUTS", "design_pi", "plot_bode"]

INPUTS = {"imv": "IMV command", "hpv": "HPV voltage (V)", "injection_time": "injection time (ms)",
          "speed": "engine speed (rpm)"}
OUTPUTS = ("p_rail_bar", "pump_flow_g_s")
_OUTPUT_UNITS = {"p_rail_bar": "bar", "pump_flow_g_s": "g/s"}


def _input_unit(name: str, opts: control.ControlOptions) -> str:
    if name == "imv":
        return control.imv_unit(opts.imv_actuator)
    return {"hpv": "V", "injection_time": "ms", "speed": "rpm"}[name]


@dataclass
class LinearModel:
    """``ẋ = A x + B u``, ``y = C x + D u`` (deviations from the stationary point).

    Units: states in solver units (``state_names``/``state_units``), inputs in ``input_units``,
    outputs ``p_rail_bar`` (bar) and ``pump_flow_g_s`` (g/s), time in s.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: list
    state_units: list
    input_names: list
    input_units: list
    output_names: list
    x0: dict
    u0: dict
    y0: dict
    point: str
    meta: dict = field(default_factory=dict)

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of A (1/s), sorted by |Re| ascending (slowest first)."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.argsort(np.abs(ev.real))]

    def _io(self, inp, out):
        i = self.input_names.index(inp) if isinstance(inp, str) else int(inp)
        o = self.output_names.index(out) if isinstance(out, str) else int(out)
        return i, o

    def freqresp(self, w, inp="hpv", out="p_rail_bar") -> np.ndarray:
        """Complex ``G(jω)`` at angular frequencies ``w`` (rad/s) from input ``inp`` to output
        ``out``: a linear solve ``(jωI − A) X = B`` per frequency."""
        i, o = self._io(inp, out)
        w = np.atleast_1d(np.asarray(w, dtype=float))
        n = self.A.shape[0]
        M = 1j * w[:, None, None] * np.eye(n)[None] - self.A[None]
        X = np.linalg.solve(M, np.broadcast_to(self.B[:, i], (w.size, n))[..., None])[..., 0]
        return X @ self.C[o] + self.D[o, i]

    def dc_gain(self, inp="hpv", out="p_rail_bar") -> float:
        """Static gain ``−C A⁻¹ B + D`` (output unit per input unit)."""
        i, o = self._io(inp, out)
        return float(-self.C[o] @ np.linalg.solve(self.A, self.B[:, i]) + self.D[o, i])

    def bode(self, w, inp="hpv", out="p_rail_bar"):
        """(magnitude in dB, phase in degrees, unwrapped) at ``w`` (rad/s)."""
        g = self.freqresp(w, inp, out)
        return 20 * np.log10(np.abs(g)), np.degrees(np.unwrap(np.angle(g)))

    def to_scipy(self, inp=None, out=None):
        """``scipy.signal.StateSpace`` (all inputs/outputs, or one input/output pair)."""
        from scipy import signal

        B, C, D = self.B, self.C, self.D
        if inp is not None or out is not None:
            i, o = self._io(inp or self.input_names[0], out or self.output_names[0])
            B, C, D = B[:, [i]], C[[o]], D[[o]][:, [i]]
        return signal.StateSpace(self.A, B, C, D)

    def zpk(self, inp="hpv", out="p_rail_bar"):
        """(zeros, poles, gain) by ``scipy.signal.ss2zpk`` — for inspection only: it goes through the
        polynomial form, inaccurate for the fast LP poles of this stiff system (use
        :attr:`poles` and :meth:`freqresp` for numbers)."""
        from scipy import signal

        i, o = self._io(inp, out)
        return signal.ss2zpk(self.A, self.B[:, [i]], self.C[[o]], self.D[[o]][:, [i]], input=0)

    def response(self, t, u, inp="hpv", out="p_rail_bar") -> np.ndarray:
        """Linear output deviation for the input deviation ``u(t)`` (sampled at ``t``, linear in
        between): ``scipy.signal.lsim``."""
        from scipy import signal

        _, y, _ = signal.lsim(self.to_scipy(inp, out), U=np.asarray(u, dtype=float), T=np.asarray(t, dtype=float),
                              interp=True)
        return np.asarray(y)

    def dominant_time_constant(self) -> float:
        """1/|Re λ| of the slowest pole (s)."""
        return float(1.0 / abs(self.poles[0].real))

    @property
    def max_rate_at_point(self) -> float:
        """Largest |ẋ| at the point over the states (``meta["rates_at_point"]``, each in its
        solver unit per s): a check that the point is stationary."""
        return float(max(abs(v) for v in self.meta["rates_at_point"].values()))

    def to_dict(self) -> dict:
        """The JSON record: the attributes, with the units in the keys of ``x0``
        (``p_rail_bar``, …), ``u0`` (``imv_A``, ``hpv_V``, …), ``y0`` (the output names) and
        ``dc_gain`` (:func:`_dc_gain_key`: ``p_rail_bar_per_imv_A``, ``pump_flow_g_s_per_hpv_V``, …;
        the same numbers as :meth:`dc_gain`)."""
        f = lambda a: np.asarray(a, dtype=float).tolist()  # noqa: E731
        poles = self.poles
        x_units = dict(zip(self.state_names, self.state_units))
        u_units = dict(zip(self.input_names, self.input_units))
        return {"A": f(self.A), "B": f(self.B), "C": f(self.C), "D": f(self.D), "state_names": self.state_names,
                "state_units": self.state_units, "input_names": self.input_names, "input_units": self.input_units,
                "output_names": self.output_names, "poles_real_per_s": f(poles.real), "poles_imag_per_s": f(poles.imag),
                "dc_gain": {_dc_gain_key(i, u, o): self.dc_gain(i, o) for i, u in u_units.items()
                            for o in self.output_names},
                "x0": {_with_unit(k, x_units.get(k, "-")): float(v) for k, v in self.x0.items()},
                "u0": {_with_unit(k, u_units.get(k, "-")): float(v) for k, v in self.u0.items()},
                "y0": {k: float(v) for k, v in self.y0.items()}, "point": self.point, **self.meta}

    def save(self, out_dir) -> list[Path]:
        """Write ``linear_model.json`` (matrices, names, units, poles, DC gains) and
        ``linear_model.npz`` (A, B, C, D). Returns the paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        pj = out / "linear_model.json"
        pj.write_text(json.dumps(self.to_dict(), indent=2))
        pn = out / "linear_model.npz"
        np.savez(pn, A=self.A, B=self.B, C=self.C, D=self.D, state_names=np.array(self.state_names),
                 input_names=np.array(self.input_names), output_names=np.array(self.output_names))
        return [pj, pn]


def _with_unit(name: str, unit: str) -> str:
    """``p_rail``, ``bar`` -> ``p_rail_bar``; ``pump_flow``, ``g/s`` -> ``pump_flow_g_s`` (``-``: no suffix)."""
    return name if unit == "-" else f"{name}_{unit.replace('/', '_')}"


def _ratio_unit(num: str, den: str) -> str:
    """``bar``, ``A`` -> ``bar/A``; ``g/s``, ``A`` -> ``(g/s)/A``."""
    return f"({num})/{den}" if "/" in num else f"{num}/{den}"


def _dc_gain_key(inp: str, unit: str, out: str) -> str:
    """Key of a DC gain in ``linear_model.json``: the output with its unit (an :data:`OUTPUTS`
    name), ``_per_``, the input with its unit: ``p_rail_bar_per_imv_A`` (bar per A of IMV
    current), ``p_rail_bar_per_imv_V`` (the voltage actuator), ``pump_flow_g_s_per_hpv_V``
    ((g/s) per V), ``p_rail_bar_per_injection_time_ms``, ``p_rail_bar_per_speed_rpm``."""
    return f"{out}_per_{_with_unit(inp, unit)}"


# --------------------------------------------------------------------------------------------
def stationary_point(params, op: OperatingPoint, opts: control.ControlOptions = control.ControlOptions(), *,
                     y0: dict | None = None, transient_s: float = 4.0):
    """Stationary point of the mean-value model at ``op``:
    :func:`cyclerail.stationary.mean_value_stationary` (warm-started from ``y0`` if given).

    Fallback where that root find does not converge (e.g. with the HPV open, where its default
    guess is far off): a mean-value transient of ``transient_s`` seconds
    (:func:`cyclerail.meanvalue.simulate_mean_value`, rail starting at ``op.rail_pressure``),
    whose final state warm-starts the root find again. Raises :class:`ParameterError` if
    neither converges (the message carries the solver's status).

    ``params``: a ParameterSet (its leakage law and (2.42) coefficients, :func:`cyclerail.control.plant_of`)
    or the SI pytree.
    """
    from cyclerail.stationary import mean_value_stationary

    P, lin, opts = control.plant_of(params, opts)  # (checks the IMV actuator's parameters)
    st = mean_value_stationary(params, op, opts=opts.mv, y0=y0, linear_leakage=lin)
    if bool(np.asarray(st.converged)):
        return st
    first = st.status[0]
    o = dataclasses.replace(opts.mv, pump_lag_s=None)
    res = mv.simulate_mean_value(params, op, transient_s, options=o, linear_leakage=lin, n_save=2)
    yf = {k: np.asarray(v)[-1] for k, v in res.state.items()}
    st = mean_value_stationary(params, op, opts=opts.mv, y0=yf, linear_leakage=lin)
    if not bool(np.asarray(st.converged)):
        raise ParameterError(f"no stationary point at {op.describe()}: {first}; after a {transient_s:g} s transient: "
                             f"{st.status[0]}")
    return st


def _u0(params, op: OperatingPoint, opts: control.ControlOptions) -> dict:
    P = getattr(params, "params", params)
    if float(op.imv_by_area) > 0.5:
        raise ParameterError("linearize: give the IMV by current (imv_current_A), not by area: the IMV input is its "
                             "command, a current (or the coil voltage with imv_actuator='voltage'), and an area "
                             "has no current")
    i = op.imv_current
    return {"imv": float(i * P.imv.resistance) if opts.imv_actuator == "voltage" else float(i),
            "hpv": float(op.hpv_voltage), "injection_time": float(op.injection_time) * 1e3,
            "speed": float(op.speed) * 60 / (2 * math.pi)}


@functools.lru_cache(maxsize=16)
def _jacobians(opts: control.ControlOptions, names: tuple, inputs: tuple):
    """Jitted ``(x, u, plant_fixed, params, cond) -> (A, B, C, D, y0)``."""

    def pieces(x, u, fixed, params, cond, lin):
        plant = dict(fixed)
        plant.update({k: x[j] for j, k in enumerate(names)})
        ud = dict(zip(inputs, [u[j] for j in range(len(inputs))]))
        c = dict(cond)
        c["injection_time"] = cond["injection_time"] + 1e-3 * ud.get("injection_time", 0.0)
        c["speed"] = cond["speed"] + 2 * math.pi / 60 * ud.get("speed", 0.0)
        u_imv = cond["u_imv"] + ud.get("imv", 0.0)
        u_hpv = cond["u_hpv"] + ud.get("hpv", 0.0)
        d = control.plant_rhs(0.0, plant, u_imv, u_hpv, c, params, opts, lin)
        dx = jnp.stack([d[k] for k in names])
        # outputs: rail pressure (bar), HPP delivered flow (g/s)
        i_eff = control._imv_effective_current(params, plant, u_imv, opts.imv_actuator)
        z = jnp.zeros(())
        op = OperatingPoint(speed=c["speed"], imv_current=i_eff, imv_area_fraction=z, imv_by_area=z,
                            injection_time=c["injection_time"], fuel_temperature=c["fuel_temperature"],
                            rail_pressure=plant["p_rail"] * BAR, hpv_voltage=u_hpv)
        ymv = {k: v for k, v in plant.items() if not k.startswith("imv_")}
        e = mv.evaluate(0.0, ymv, params, control._FixedInputs(op), 0.0, opts.mv, lin)
        y = jnp.stack([plant["p_rail"], e["m_ocv"] / GRAM])
        return dx, y

    def jac(x, u, fixed, params, cond, lin):
        (A, B) = jax.jacfwd(lambda xx, uu: pieces(xx, uu, fixed, params, cond, lin)[0], argnums=(0, 1))(x, u)
        (C, D) = jax.jacfwd(lambda xx, uu: pieces(xx, uu, fixed, params, cond, lin)[1], argnums=(0, 1))(x, u)
        dx0, y0 = pieces(x, u, fixed, params, cond, lin)
        return A, B, C, D, dx0, y0

    return jax.jit(jac)


_UNITS = {"p_lp1": "bar", "p_lp2": "bar", "p_line": "bar", "p_rail": "bar", "hpv_i": "A", "hpv_x": "mm",
          "hpv_v": "m/s", "pump_flow": "g/s", "imv_i": "A", "imv_x": "mm", "imv_v": "m/s"}


def linearize(params, op: OperatingPoint | None = None, *, stationary=None, inputs=("imv", "hpv"),
              opts: control.ControlOptions = control.ControlOptions()) -> LinearModel:
    """Tangent linearization of the mean-value plant at a stationary point (module docstring).

    Args:
        params: ParameterSet or SI pytree. A ParameterSet brings its leakage law and (2.42)
            coefficients (:func:`cyclerail.control.plant_of`; the SI pytree alone: the physical
            law). ``"hpv"`` among the inputs needs ``structure.hpv_enabled``.
        op: operating point (IMV by current; ``hpv_voltage`` the HPV command). Its stationary
            point is solved with :func:`cyclerail.stationary.mean_value_stationary` unless
            ``stationary`` (a ``StationaryResult`` at ``op``) is given.
        inputs: any of :data:`INPUTS`.
        opts: :class:`cyclerail.control.ControlOptions` (IMV actuator, mean-value options).
    Returns:
        :class:`LinearModel`; ``point`` describes the point with its stationary rail pressure;
        ``meta["rates_at_point"]``: ẋ at the point per state (solver unit per s, e.g.
        ``p_rail_bar_per_s``; :attr:`LinearModel.max_rate_at_point` the largest: a check that
        it is stationary); ``meta["parameters"]``: the set's name where ``params`` is a ParameterSet.
    """
    P, lin, opts = control.plant_of(params, opts)
    inputs = tuple(inputs)
    for k in inputs:
        if k not in INPUTS:
            raise ParameterError(f"linearize inputs: each one of {sorted(INPUTS)}, got {k!r}")
    if "hpv" in inputs:
        control._need_hpv(P, "linearize input 'hpv'")
    if op is None:
        raise ParameterError("linearize: give the operating point op")
    st = stationary_point(params, op, opts) if stationary is None else stationary
    u0 = _u0(P, op, opts)
    plant = control.plant_state_from_stationary(P, st.state, u0["imv"], opts)
    names = tuple(k for k in plant if k != "mdv_latch")
    fixed = {k: v for k, v in plant.items() if k not in names}
    x = jnp.stack([jnp.asarray(plant[k], dtype=jnp.float64) for k in names])
    u = jnp.zeros((len(inputs),))
    cond = {"speed": op.speed, "injection_time": op.injection_time, "fuel_temperature": op.fuel_temperature,
            "u_imv": jnp.asarray(u0["imv"]), "u_hpv": jnp.asarray(u0["hpv"])}
    A, B, C, D, dx0, y0 = (np.asarray(a) for a in _jacobians(opts, names, inputs)(x, u, fixed, P, cond, lin))
    at = dataclasses.replace(op, rail_pressure=jnp.asarray(float(plant["p_rail"]) * BAR))  # the stationary pressure
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise mv.SimulationError(f"linearize: non-finite Jacobian at {op.describe()}")
    return LinearModel(A=A, B=B, C=C, D=D, state_names=list(names), state_units=[_UNITS.get(k, "-") for k in names],
                       input_names=list(inputs), input_units=[_input_unit(k, opts) for k in inputs],
                       output_names=list(OUTPUTS), x0={k: float(plant[k]) for k in names},
                       u0={k: u0[k] for k in inputs}, y0=dict(zip(OUTPUTS, map(float, y0))),
                       point=at.describe(),
                       meta={**({"parameters": params.name} if hasattr(params, "params") else {}),  # a ParameterSet
                             "rates_at_point": {f"{_with_unit(k, _UNITS.get(k, '-'))}_per_s": float(r)
                                                for k, r in zip(names, dx0)},
                             "imv_actuator": opts.imv_actuator,
                             "mean_value_options": dict(dataclasses.asdict(opts.mv)),
                             **mv.leakage_record(opts.mv, lin)})


def trim(params, op: OperatingPoint, target_bar: float, *, input: str = "hpv", bracket=None,
         opts: control.ControlOptions = control.ControlOptions(), xtol: float = 1e-6):
    """Command that puts the stationary rail pressure at ``target_bar``.

    ``input``: ``"hpv"`` (HPV voltage, V; bracket default (0, 24)) or ``"imv"`` (IMV current, A;
    default (0, 2.2)). Brent's method (``scipy.optimize.brentq``) on
    ``p_stationary(u) − target`` (each evaluation one compiled stationary solve). Returns
    ``(op_trimmed, StationaryResult)``. Raises :class:`ParameterError` when the target is not
    inside the pressures reachable over the bracket.
    """
    from scipy.optimize import brentq

    P, lin, opts = control.plant_of(params, opts)
    if input == "hpv":
        control._need_hpv(P, "trim input 'hpv'")
    elif input != "imv":
        raise ParameterError(f"trim input: 'hpv' or 'imv', got {input!r}")
    trig = float(np.asarray(P.mdv.trigger_pressure)) / BAR if bool(P.structure.mdv_enabled) else math.inf
    t_arr = np.asarray(target_bar)
    if (isinstance(target_bar, bool) or t_arr.ndim != 0 or not np.issubdtype(t_arr.dtype, np.number)
            or not 2.0 < float(t_arr) < min(trig, 3000.0)):
        raise ParameterError(f"trim target_bar (CLI --target-bar): a number in (2, {min(trig, 3000.0):.0f}) bar (below "
                             f"mdv.trigger_pressure, where the MDV would trip), got {target_bar!r}")
    target_bar = float(t_arr)
    lo, hi = bracket if bracket is not None else ((0.0, 24.0) if input == "hpv" else (0.0, 2.2))
    field_ = "hpv_voltage" if input == "hpv" else "imv_current"
    o0 = dataclasses.replace(op, rail_pressure=jnp.asarray(target_bar * BAR))
    known = []  # converged points (u, StationaryResult): warm starts for the next (continuation in u)

    @functools.cache  # once per command: brentq evaluates the bracket's ends again
    def solve(u):
        """The stationary point at command ``u``: converged, or "mdv tripped" (its pressure above
        the trigger still brackets the target); raises where there is none."""
        from cyclerail.stationary import mean_value_stationary

        o = dataclasses.replace(o0, **{field_: jnp.asarray(float(u))})
        near = min(known, key=lambda k: abs(k[0] - u))[1].state if known else None
        st = mean_value_stationary(params, o, opts=opts.mv, y0=near, linear_leakage=lin)
        if not bool(np.asarray(st.converged)) and not st.status[0].startswith("mdv tripped"):
            st = stationary_point(params, o, opts, y0=near)
        if bool(np.asarray(st.converged)):
            known.append((float(u), st))
        return o, st

    grid = np.linspace(lo, hi, 9)
    vals = []
    for u in grid:
        try:
            vals.append(float(solve(u)[1].rail_pressure_bar) - target_bar)
        except ParameterError:
            vals.append(float("nan"))
    for k in range(len(grid) - 1):
        a, b = vals[k], vals[k + 1]
        if np.isfinite(a) and np.isfinite(b) and a * b <= 0:
            u = brentq(lambda v: float(solve(v)[1].rail_pressure_bar) - target_bar, grid[k], grid[k + 1], xtol=xtol)
            return solve(u)
    reach = [v + target_bar for v in vals if np.isfinite(v)]
    rng = f"[{min(reach):.0f}, {max(reach):.0f}] bar" if reach else "none (no stationary point converged)"
    raise ParameterError(f"trim: target {target_bar:g} bar is not reachable with {input} in [{lo:g}, {hi:g}] at "
                         f"{op.describe()}; stationary pressures over the bracket: {rng}")


def design_pi(lin: LinearModel, inp: str = "imv", closed_loop_time_constant_s: float = 0.1) -> dict:
    """PI gains by lambda (IMC) tuning on the first-order approximation of ``G(s)`` from ``inp``
    to rail pressure: ``G ≈ K/(τs + 1)`` with ``K`` the DC gain and ``τ`` the dominant time
    constant; ``kp = τ/(|K| λ)``, ``ki = 1/(|K| λ)`` (per bar, actuator unit). The direction
    (sign of K) is the actuator's, :data:`cyclerail.control.SIGN`; raises if they disagree."""
    K = lin.dc_gain(inp, "p_rail_bar")
    tau = lin.dominant_time_constant()
    lam = float(closed_loop_time_constant_s)
    if not lam > 0:
        raise ParameterError(f"closed_loop_time_constant_s: > 0, got {lam!r}")
    if np.sign(K) != control.SIGN[inp]:
        unit = lin.input_units[lin.input_names.index(inp)]
        raise ParameterError(f"design_pi: DC gain {K:g} bar/{unit} from {inp} has the wrong sign for that actuator "
                             f"(a larger command should {'raise' if control.SIGN[inp] > 0 else 'lower'} the rail pressure)")
    return {"kp_per_bar": tau / (abs(K) * lam), "ki_per_bar_s": 1.0 / (abs(K) * lam), "dc_gain_bar_per_unit": K,
            "time_constant_s": tau, "lambda_s": lam}


def plot_bode(models: list, path, inp="hpv", out="p_rail_bar", w=None, labels=None, title="",
              estimates: list | None = None) -> Path:
    """Bode diagram (magnitude dB, phase deg vs rad/s) of one or more :class:`LinearModel`;
    ``estimates``: optional list of dicts ``{"w", "mag_db", "phase_deg", "coherence", "label"}``
    drawn dotted with the coherence in a third panel (paper Figs 9–11)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = np.logspace(-1, 4, 400) if w is None else np.asarray(w)
    n = 3 if estimates else 2
    fig, axs = plt.subplots(n, 1, figsize=(8, 2.6 * n + 0.6), sharex=True)
    for k, m in enumerate(models):
        mag, ph = m.bode(w, inp, out)
        lab = labels[k] if labels else m.point
        axs[0].semilogx(w, mag, lw=1.4, label=f"linearized: {lab}")
        axs[1].semilogx(w, ph, lw=1.4)
    for est in estimates or []:
        axs[0].semilogx(est["w"], est["mag_db"], ":", lw=1.4, label=f"spectral estimate: {est.get('label', '')}")
        axs[1].semilogx(est["w"], est["phase_deg"], ":", lw=1.4)
        axs[2].semilogx(est["w"], est["coherence"], ":", lw=1.4)
    unit = models[0].input_units[models[0].input_names.index(inp)] if models else ""
    axs[0].set_ylabel(f"|G| (dB, {_ratio_unit(_OUTPUT_UNITS.get(out, str(out)), unit)})")
    axs[0].set_title(title or f"{INPUTS.get(inp, inp)} → {out}", fontsize=9)
    axs[0].legend(fontsize=7)
    axs[1].set_ylabel("phase (deg)")
    if estimates:
        axs[2].set_ylabel("coherence (18)")
        axs[2].set_ylim(0, 1.05)
    axs[-1].set_xlabel("ω (rad/s)")
    for a in axs:
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
