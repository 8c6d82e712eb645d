"""Rail-pressure control on the mean-value model: actuators, PI(D) controllers, closed loop (paper 1, 2).

The paper's purpose is rail-pressure control: "two independent PID controllers, each one driving
one actuator, for one unique output", in three modes — IMV only, HPV only, both (paper section 1;
the MISO mode "often leads to unsteady closed-loop behaviors"). This module builds that loop as
*one* ODE, so a closed-loop run is a single jit-compiled, vmap-able, differentiable diffrax solve:

``state = {"plant": mean-value states (+ IMV actuator states), "ctrl": controller states, "cost": ∫e²}``

Plant (composition, nothing re-written)
    :func:`cyclerail.meanvalue.vector_field` at an operating point made per time ``t`` from the
    scenario (speed, injection time, fuel temperature) and the actuator outputs (IMV current,
    HPV voltage). The cumulative-flow states of the mean-value model are dropped (they do not feed
    back). With ``structure.hpv_enabled`` the HPV coil current is a mean-value state (paper (12)).

IMV actuator (:class:`ControlOptions` ``imv_actuator``)
    * ``"current"`` (default, as the thesis data): the command is the coil current (A) and enters
      the thesis IMV curve (effective area vs current, thesis Fig. 2.3) directly.
    * ``"spool"``: command = current; the spool of paper (4)–(5) ``m ẍ + ν ẋ + K x = K_e i``
      (:func:`cyclerail.kernels.imv.spool_acceleration`) sits between the current and the area.
    * ``"voltage"``: command = coil voltage (V); the coil of paper (3)
      (:func:`cyclerail.kernels.imv.coil_current_rate`) feeds the spool of (4)–(5).

    How the spool drives the area: the mean-value model's area is the *measured* static curve
    ``A(i)`` (thesis 2.5.3), not the paper's port geometry (6)–(7) (no port data are published).
    The spool position is therefore mapped back to the *equivalent static current*
    ``i_eq = K x / K_e`` (the current that holds the spool at ``x`` in steady state, paper (5) at
    s = 0) and the area is ``A(i_eq)``: the static behaviour is exactly the curve's, the dynamics
    are the paper's second-order spool (and first-order coil). States (solver units): ``imv_i``
    (A, voltage mode), ``imv_x`` (mm), ``imv_v`` (m/s).

Controllers (:class:`PID`, :class:`Controller`)
    On the error ``e = r − p_rail`` (bar)::

        u_lin = u_ff + σ·(kp·e − kd·ẏ_f) + I          (ẏ_f: filtered derivative of the measurement)
        u     = sat(u_lin)  in [u_min, u_max]          (C¹ clamp, exact outside a band of 1e-3·span)
        dI/dt = σ·ki·e + kaw·(u − u_lin)               (back-calculation anti-windup)
        dz/dt = (p_rail − z)/tf,  ẏ_f = (p_rail − z)/tf

    ``σ`` is the actuator's direction: −1 for the IMV (more current closes the normally-open
    valve: less pump flow, lower pressure), +1 for the HPV (more voltage pushes the ball on its
    seat: less discharge, higher pressure). ``u_ff`` is the scenario's feedforward command
    (typically the stationary command at the start point). Derivative on the measurement
    (no setpoint kick). Gains are pytree leaves: differentiable (:func:`tune_pi`).

Scenario (:class:`Scenario`, :func:`read_scenario_csv`, :func:`scenario_from_spec`)
    Piecewise-linear rows over time of the setpoint and the operating conditions (steps are
    steep ramps between two rows, as in :mod:`cyclerail.inputs`). Mode ``"open"`` runs the plant
    on the feedforward commands alone — the open-loop experiments of :mod:`cyclerail.identification`.

Metrics (:func:`step_metrics`): per setpoint change, settling time into the ±1 % band (the
paper's tolerance), overshoot, steady-state error, RMS and max tracking error.

Solver: :class:`cyclerail.meanvalue.Rodas3` (the mean-value model's stiff solver; the closed-loop
states are added to its Jacobian) with the scenario row times as ``step_ts``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from cyclerail import meanvalue as mv
from cyclerail.cycle import BAR, MM
from cyclerail.kernels import imv as kimv
from cyclerail.kernels import smooth
from cyclerail.operating import OperatingPoint
from cyclerail.parameters import ParameterError
from cyclerail.simulation import write_columns_csv

__all__ = [
    "ControlOptions", "PID", "Controller", "Scenario", "ClosedLoopResult", "MODES", "SIGN",
    "plant_state_from_stationary", "plant_rhs", "initial_state", "closed_loop_field", "simulate_closed_loop",
    "solve_closed_loop", "scenario_from_rows", "scenario_from_spec", "read_scenario_csv", "constant_scenario",
    "step_metrics", "metrics_table", "tune_pi", "default_controller", "plot_closed_loop", "SCENARIO_COLUMNS",
    "trace_names", "imv_unit",
    "plant_of",
]

MODES = ("open", "imv", "hpv", "both")
SIGN = {"imv": -1.0, "hpv": 1.0}  # actuator direction on the rail pressure (see module docstring)
IMV_ACTUATORS = ("current", "spool", "voltage")
TOLERANCE = 0.01  # paper section 1: rail pressure within 1 %


@dataclass(frozen=True)
class ControlOptions:
    """Static settings of a closed-loop / open-loop plant run (changing them recompiles).

    - ``imv_actuator``: ``"current"`` | ``"spool"`` | ``"voltage"`` (module docstring)
    - ``mv``: :class:`cyclerail.meanvalue.MeanValueOptions` of the plant (leakage, pump lag, …);
      ``None`` (default): the parameter set's own, :func:`cyclerail.meanvalue.default_options`
      (the leakage law the set was calibrated with: (2.42) for ``xpi_calibrated_linear``, with
      its fitted coefficients; the physical law (2.33)–(2.41) for every other set). Resolved by
      :func:`plant_of` at every entry point
    - ``rtol``, ``atol`` (solver units: bar, A, mm, …), ``dt0`` (s), ``max_steps``
    - ``adjoint``: ``"forward"`` (diffrax ``ForwardMode``: ``jax.jacfwd`` through the solve, the
      cheap choice for a few gains) or ``"reverse"`` (``RecursiveCheckpointAdjoint``)
    - ``cost_start_s``: the tracking cost ``∫ e² dt`` (bar²·s) is accumulated from this time on
    """

    imv_actuator: str = "current"
    mv: mv.MeanValueOptions | None = None
    rtol: float = 1e-6
    atol: float = 1e-6
    dt0: float = 1e-4
    max_steps: int = 200_000
    adjoint: str = "forward"
    cost_start_s: float = 0.0

    def __post_init__(self):
        if self.imv_actuator not in IMV_ACTUATORS:
            raise ParameterError(f"imv_actuator: one of {IMV_ACTUATORS}, got {self.imv_actuator!r}")
        if self.adjoint not in ("forward", "reverse"):
            raise ParameterError(f"adjoint: 'forward' or 'reverse', got {self.adjoint!r}")
        if not (0.0 < self.rtol < 1e-1 and 0.0 < self.atol < 1e-1):
            raise ParameterError(f"rtol, atol: in (0, 0.1), got {self.rtol!r}, {self.atol!r}")


class PID(eqx.Module):
    """One PI(D) controller on the rail-pressure error (bar); output in the actuator's unit
    (A for the IMV current, V for a voltage). All fields are differentiable leaves.

    - ``kp_per_bar``, ``ki_per_bar_s``, ``kd_s_per_bar``: gains (actuator unit per bar, per bar·s,
      times s per bar)
    - ``tf_s``: derivative filter time constant (s)
    - ``kaw_per_s``: back-calculation anti-windup gain (1/s; 0 = no anti-windup)
    - ``u_min``, ``u_max``: actuator limits (actuator unit)
    """

    kp_per_bar: jax.Array
    ki_per_bar_s: jax.Array
    kd_s_per_bar: jax.Array
    tf_s: jax.Array
    kaw_per_s: jax.Array
    u_min: jax.Array
    u_max: jax.Array

    def __init__(self, kp_per_bar=0.0, ki_per_bar_s=0.0, kd_s_per_bar=0.0, tf_s=2e-3, kaw_per_s=50.0, u_min=0.0,
                 u_max=1.0):
        f = lambda v: jnp.asarray(v, dtype=jnp.float64)  # noqa: E731
        self.kp_per_bar, self.ki_per_bar_s, self.kd_s_per_bar = f(kp_per_bar), f(ki_per_bar_s), f(kd_s_per_bar)
        self.tf_s, self.kaw_per_s, self.u_min, self.u_max = f(tf_s), f(kaw_per_s), f(u_min), f(u_max)

    def check(self, name: str) -> None:
        """Validate concrete values (raises :class:`ParameterError` naming the field)."""
        vals = {k: float(getattr(self, k)) for k in ("kp_per_bar", "ki_per_bar_s", "kd_s_per_bar", "tf_s",
                                                     "kaw_per_s", "u_min", "u_max")}
        for k, v in vals.items():
            if not math.isfinite(v):
                raise ParameterError(f"{name}.{k}: must be finite, got {v!r}")
        for k in ("kp_per_bar", "ki_per_bar_s", "kd_s_per_bar", "kaw_per_s"):
            if vals[k] < 0:
                raise ParameterError(f"{name}.{k}: must be >= 0 (the direction is fixed by the actuator), got {vals[k]:g}")
        if not (1e-5 <= vals["tf_s"] <= 10.0):
            raise ParameterError(f"{name}.tf_s: in [1e-5, 10] s, got {vals['tf_s']:g}")
        if not vals["u_min"] < vals["u_max"]:
            raise ParameterError(f"{name}: u_min < u_max needed, got {vals['u_min']:g}, {vals['u_max']:g}")


class Controller(eqx.Module):
    """The paper's controller structure: one :class:`PID` per actuator and a mode
    (``"open"``, ``"imv"``, ``"hpv"``, ``"both"``). The mode is held as two 0/1 array leaves
    ``on_imv``, ``on_hpv`` (one compiled program serves every mode)."""

    imv: PID
    hpv: PID
    on_imv: jax.Array
    on_hpv: jax.Array

    def __init__(self, imv: PID, hpv: PID, mode: str = "imv"):
        if mode not in MODES:
            raise ParameterError(f"controller mode: one of {MODES}, got {mode!r}")
        self.imv, self.hpv = imv, hpv
        self.on_imv = jnp.asarray(float(mode in ("imv", "both")))
        self.on_hpv = jnp.asarray(float(mode in ("hpv", "both")))

    @property
    def mode(self) -> str:
        a, b = float(self.on_imv) > 0.5, float(self.on_hpv) > 0.5
        return {(False, False): "open", (True, False): "imv", (False, True): "hpv", (True, True): "both"}[(a, b)]

    def with_mode(self, mode: str) -> "Controller":
        return Controller(self.imv, self.hpv, mode)


def default_controller(mode: str = "imv", imv_actuator: str = "current") -> Controller:
    """Starting gains: the lambda-tuned PI (:func:`cyclerail.linearize.design_pi`, λ = 0.1 s) of
    ``xpi_default`` at 800 rpm — IMV (1.55 A, 3 ms, 911 bar, HPV shut): 1.6e-4 A/bar,
    8.3e-4 A/(bar·s); HPV (IMV 1.0 A, 1 ms, 1 V, 393 bar; λ = 0.05 s; DC gain 159 bar/V, τ 5.6 ms):
    7e-4 V/bar, 0.126 V/(bar·s).
    The plant gain changes by orders of magnitude over the envelope (the IMV curve is steep near
    closing), so design per point for real use. Limits: IMV current 0–2.2 A (the IMV curve's
    range) or voltage 0–9 V (×R = 4 Ω on the gains); HPV 0–24 V."""
    imv_hi, scale = (2.2, 1.0) if imv_actuator != "voltage" else (9.0, 4.0)
    return Controller(imv=PID(1.6e-4 * scale, 8.3e-4 * scale, 0.0, u_min=0.0, u_max=imv_hi),
                      hpv=PID(*_HPV_DEFAULT, 0.0, u_min=0.0, u_max=24.0), mode=mode)


_HPV_DEFAULT = (7e-4, 0.126)  # (kp V/bar, ki V/(bar s)), see default_controller


# --------------------------------------------------------------------------------------------
# scenarios
# --------------------------------------------------------------------------------------------
class Scenario(eqx.Module):
    """Piecewise-linear scenario rows (SI; each leaf (n,) or batched (B, n)).

    ``time`` (s), ``setpoint`` (Pa), ``speed`` (rad/s), ``injection_time`` (s),
    ``fuel_temperature`` (K), ``imv_cmd`` (feedforward IMV command: A, or V with the voltage
    actuator; ``imv_command`` says which), ``hpv_cmd`` (feedforward HPV voltage, V); ``t_end``:
    end of the run (s).
    """

    time: jax.Array
    setpoint: jax.Array
    speed: jax.Array
    injection_time: jax.Array
    fuel_temperature: jax.Array
    imv_cmd: jax.Array
    hpv_cmd: jax.Array
    t_end: jax.Array = None  # end of the run (s); default the last row (padding rows lie beyond it)
    imv_command: str = eqx.field(static=True, default="current")  # "current" (A) or "voltage" (V)

    def __post_init__(self):
        if self.t_end is None:
            self.t_end = self.time[..., -1]

    CHANNELS = ("setpoint", "speed", "injection_time", "fuel_temperature", "imv_cmd", "hpv_cmd")

    @property
    def n_rows(self) -> int:
        return int(jnp.shape(self.time)[-1])

    def at(self, t) -> dict:
        return {k: jnp.interp(t, self.time, getattr(self, k)) for k in self.CHANNELS}

    def padded(self, n_rows: int) -> "Scenario":
        """Rows appended 1 s apart after the last, repeating it (never reached by a run)."""
        k = n_rows - self.n_rows
        if k <= 0:
            return self
        extra = self.time[..., -1:] + jnp.arange(1, k + 1, dtype=jnp.float64)
        rep = lambda v: jnp.concatenate([v, jnp.repeat(v[..., -1:], k, axis=-1)], axis=-1)  # noqa: E731
        return Scenario(time=jnp.concatenate([self.time, extra], axis=-1), t_end=self.t_end,
                        imv_command=self.imv_command,
                        **{c: rep(getattr(self, c)) for c in self.CHANNELS})


# CSV column -> (Scenario field, factor, offset, lo, hi) in file units
SCENARIO_COLUMNS = {
    "rail_pressure_setpoint_bar": ("setpoint", BAR, 0.0, 1.0, 3000.0),
    "engine_speed_rpm": ("speed", 2 * math.pi / 60, 0.0, 100.0, 4000.0),
    "injection_time_ms": ("injection_time", 1e-3, 0.0, 0.0, 20.0),
    "fuel_temperature_C": ("fuel_temperature", 1.0, 273.15, -20.0, 120.0),
    "imv_current_A": ("imv_cmd", 1.0, 0.0, 0.0, 3.0),
    "imv_voltage_V": ("imv_cmd", 1.0, 0.0, 0.0, 48.0),
    "hpv_voltage_V": ("hpv_cmd", 1.0, 0.0, 0.0, 48.0),
}
_DEFAULTS = {"fuel_temperature_C": 40.0, "hpv_voltage_V": 0.0, "injection_time_ms": 0.0}
SCENARIO_REQUIRED = ("time_s", "rail_pressure_setpoint_bar", "engine_speed_rpm")  # + imv_current_A or imv_voltage_V


def _check_columns(cols: set, where: str) -> None:
    """Every column a scenario reads: an unknown one (a misspelt optional column would otherwise
    be left out, its default used) is an error naming it, its close matches and the accepted names."""
    import difflib

    accepted = ["time_s", *SCENARIO_COLUMNS]
    unknown = [c for c in sorted(cols, key=str) if c not in accepted]
    if unknown:
        hints = []
        for c in unknown:
            near = difflib.get_close_matches(str(c), accepted, n=1, cutoff=0.5) or [
                a for a in accepted if len(str(c)) >= 3 and str(c).casefold() in a.casefold()][:1]
            hints.append(f"{c!r} (did you mean {near[0]}?)" if near else repr(c))
        raise ParameterError(f"{where}: unknown column(s) {', '.join(hints)}; a scenario's columns are "
                             f"{', '.join(accepted)}")


def scenario_from_rows(rows: list[dict], where: str = "scenario", defaults: dict | None = None) -> Scenario:
    """Validated :class:`Scenario` from rows of file-unit values (keys of :data:`SCENARIO_COLUMNS`
    plus ``time_s``; any other key is an error). Needed: ``time_s``, ``rail_pressure_setpoint_bar``,
    ``engine_speed_rpm``, one of ``imv_current_A`` / ``imv_voltage_V``; optional with defaults
    ``injection_time_ms`` (0), ``fuel_temperature_C`` (40), ``hpv_voltage_V`` (0) — ``defaults``
    replaces these (``cyclerail closed-loop`` passes its ``--injection-time-ms``,
    ``--fuel-temperature-C``, ``--hpv-voltage-V``). Errors name the row and the column."""
    fill = dict(_DEFAULTS)
    for k, v in (defaults or {}).items():
        if k not in _DEFAULTS:
            raise ParameterError(f"scenario defaults: keys among {sorted(_DEFAULTS)}, got {k!r}")
        fill[k] = v
    if len(rows) < 2:
        raise ParameterError(f"{where}: needs at least 2 rows, has {len(rows)}")
    cols = set(rows[0])
    _check_columns(cols, where)
    for need in SCENARIO_REQUIRED:
        if need not in cols:
            raise ParameterError(f"{where}: needs a column {need}; has {sorted(cols)}")
    imv = [c for c in ("imv_current_A", "imv_voltage_V") if c in cols]
    if len(imv) != 1:
        raise ParameterError(f"{where}: needs exactly one of the columns imv_current_A, imv_voltage_V (feedforward "
                             f"IMV command); has {sorted(cols)}")
    data = {k: [] for k in ("time",) + Scenario.CHANNELS}
    for n, row in enumerate(rows, start=2):
        try:
            t = float(row["time_s"])
        except (TypeError, ValueError):
            raise ParameterError(f"{where}:{n}: column time_s: must be a number, got {row['time_s']!r}") from None
        data["time"].append(t)
        for col in ["rail_pressure_setpoint_bar", "engine_speed_rpm", imv[0], "injection_time_ms", "fuel_temperature_C",
                    "hpv_voltage_V"]:
            raw = row.get(col)
            raw = fill[col] if raw in (None, "") and col in fill else raw
            try:
                v = float(raw)
            except (TypeError, ValueError):
                raise ParameterError(f"{where}:{n}: column {col}: must be a number, got {raw!r}") from None
            field, fac, off, lo, hi = SCENARIO_COLUMNS[col]
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ParameterError(f"{where}:{n}: column {col}: {v:g} is outside the allowed range [{lo:g}, {hi:g}]")
            data[field].append(v * fac + off)
    t = np.asarray(data["time"])
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) if np.any(np.diff(t) <= 0) else 0
        raise ParameterError(f"{where}:{i + 3}: column time_s: times must be finite and strictly increasing")
    return Scenario(**{k: jnp.asarray(np.asarray(v, dtype=float)) for k, v in data.items()},
                    imv_command="voltage" if imv[0] == "imv_voltage_V" else "current")


def read_scenario_csv(path: str | Path, defaults: dict | None = None) -> Scenario:
    """Read a scenario CSV (columns and ``defaults``: :func:`scenario_from_rows`)."""
    from cyclerail.operating import read_csv_table

    path = Path(path)
    # (rows with a trailing comma under a header without one are accepted: a spreadsheet's export)
    _, rows, _ = read_csv_table(path, "scenario", empty_extra_fields_ok=True)
    return scenario_from_rows(rows, where=str(path), defaults=defaults)


def constant_scenario(duration_s: float, setpoint_bar: float, speed_rpm: float, imv_cmd: float,
                      injection_time_ms: float = 0.0, hpv_voltage_V: float = 0.0, fuel_temperature_C: float = 40.0,
                      imv_column: str = "imv_current_A") -> Scenario:
    """A two-row scenario holding everything constant for ``duration_s``."""
    row = {"rail_pressure_setpoint_bar": setpoint_bar, "engine_speed_rpm": speed_rpm, imv_column: imv_cmd,
           "injection_time_ms": injection_time_ms, "hpv_voltage_V": hpv_voltage_V,
           "fuel_temperature_C": fuel_temperature_C}
    return scenario_from_rows([{"time_s": 0.0, **row}, {"time_s": float(duration_s), **row}])


def scenario_from_spec(spec: str, *, speed_rpm: float, imv_cmd: float, injection_time_ms: float = 0.0,
                       hpv_voltage_V: float = 0.0, fuel_temperature_C: float = 40.0, step_ramp_s: float = 1e-3,
                       imv_column: str = "imv_current_A") -> Scenario:
    """Scenario from a compact CLI string of comma-separated events ``KIND:TIME_s:VALUE[:RATE]``:

    - ``p0:0:650`` initial setpoint (bar) — required, first
    - ``step:0.5:900`` setpoint step to 900 bar at 0.5 s (a ramp of ``step_ramp_s``)
    - ``ramp:1.0:1600:3000`` setpoint ramp from 1.0 s to 1600 bar at 3000 bar/s
    - ``et:1.5:2.0`` injection-time step to 2.0 ms at 1.5 s (thesis Figs 3.9–3.11)
    - ``rpm:2.0:1200`` speed step; ``end:3.0`` end of the run (required, last)

    All other channels are held at the given constants between events.
    """
    events = [e.strip() for e in spec.split(",") if e.strip()]
    if not events or not events[0].startswith("p0:") or not events[-1].startswith("end:"):
        raise ParameterError(f"scenario spec: must start with p0:0:BAR and end with end:TIME_s, got {spec!r}")
    cur = {"rail_pressure_setpoint_bar": None, "engine_speed_rpm": speed_rpm, imv_column: imv_cmd,
           "injection_time_ms": injection_time_ms, "hpv_voltage_V": hpv_voltage_V,
           "fuel_temperature_C": fuel_temperature_C}
    key = {"step": "rail_pressure_setpoint_bar", "ramp": "rail_pressure_setpoint_bar", "et": "injection_time_ms",
           "rpm": "engine_speed_rpm"}
    rows: list[dict] = []
    for ev in events:
        parts = ev.split(":")
        try:
            nums = [float(x) for x in parts[1:]]
        except ValueError:
            raise ParameterError(f"scenario spec: bad numbers in event {ev!r}") from None
        kind = parts[0]
        if kind == "p0" and len(nums) == 2:
            cur["rail_pressure_setpoint_bar"] = nums[1]
            rows.append({"time_s": nums[0], **cur})
        elif kind in ("step", "et", "rpm") and len(nums) == 2:
            t, v = nums
            rows.append({"time_s": t, **cur})
            cur[key[kind]] = v
            rows.append({"time_s": t + step_ramp_s, **cur})
        elif kind == "ramp" and len(nums) == 3:
            t, v, rate = nums
            if not (0 < rate <= 1e6):
                raise ParameterError(f"scenario spec: ramp rate in (0, 1e6] bar/s, got {rate:g} in {ev!r}")
            dur = abs(v - cur["rail_pressure_setpoint_bar"]) / rate
            rows.append({"time_s": t, **cur})
            cur["rail_pressure_setpoint_bar"] = v
            rows.append({"time_s": t + max(dur, step_ramp_s), **cur})
        elif kind == "end" and len(nums) == 1:
            rows.append({"time_s": nums[0], **cur})
        else:
            raise ParameterError(f"scenario spec: unknown or malformed event {ev!r} (KIND:TIME_s:VALUE[:RATE], kinds "
                                 "p0, step, ramp, et, rpm, end)")
    return scenario_from_rows(rows, where="scenario spec")


# --------------------------------------------------------------------------------------------
# plant
# --------------------------------------------------------------------------------------------
class _FixedInputs(eqx.Module):
    """Duck-typed input schedule for :func:`meanvalue.evaluate`: ``.at(t)`` returns one point."""

    op: OperatingPoint

    def at(self, t):
        return self.op


def plant_of(params, opts: ControlOptions) -> tuple:
    """``(P, leakage, opts)`` of a control plant, resolved once at an entry point.

    ``P``: the SI pytree (``params.params`` for a ParameterSet); ``leakage``: the (2.42)
    coefficients the set carries (:func:`cyclerail.meanvalue.linear_leakage_of`: a calibrated
    set's ``NAME.leakage.json``, else the representative defaults); ``opts`` with ``mv``
    filled in where it is ``None`` (:func:`cyclerail.meanvalue.default_options`). Given the bare
    SI pytree, the law is the physical one and the coefficients the defaults: pass the
    ParameterSet to keep a calibrated set's leakage law. Raises :class:`ParameterError` where
    ``opts.imv_actuator`` needs IMV parameters the set does not have (:func:`_check_imv_actuator`),
    so every entry point checks them before it solves anything.
    """
    P = getattr(params, "params", params)
    _check_imv_actuator(P, opts.imv_actuator)  # (before any solve: a spool without damping, ...)
    lin = mv.linear_leakage_of(params)
    if opts.mv is None:
        opts = dataclasses.replace(opts, mv=mv.default_options(params))
    elif hasattr(params, "params") and opts.mv.leakage != mv.preferred_leakage(params):  # a ParameterSet
        import warnings

        warnings.warn(f"ControlOptions(mv=...) runs the {opts.mv.leakage} leakage law on a set calibrated with the "
                      f"{mv.preferred_leakage(params)} one ({getattr(params, 'name', '')}); start from "
                      "cyclerail.meanvalue.default_options(params) to keep it", stacklevel=3)
    return P, lin, opts


def _mv_options(opts: ControlOptions) -> mv.MeanValueOptions:
    return mv.MeanValueOptions() if opts.mv is None else opts.mv


def _need_hpv(params, what: str) -> None:
    if not params.structure.hpv_enabled:
        raise ParameterError(f"{what} needs the HPV: set structure.hpv_enabled = true in the parameter set "
                             "(e.g. ps.replace({'structure.hpv_enabled': True}))")


def _imv_effective_current(params, plant: dict, u_imv, actuator: str):
    """IMV current seen by the IMV curve: the command, or the spool's equivalent static current."""
    if actuator == "current":
        return u_imv
    im = params.imv
    return im.spool_spring_rate * plant["imv_x"] * MM / im.force_constant


def plant_rhs(t, plant: dict, u_imv, u_hpv, cond: dict, params, opts: ControlOptions,
              leakage: mv.LinearLeakage | None = None) -> dict:
    """``d plant/dt`` (solver units/s) of the mean-value plant with the IMV actuator.

    ``params``: the SI pytree; ``leakage``: the (2.42) coefficients where ``opts.mv.leakage`` is
    ``"linear"`` (default: the representative ones); ``opts.mv`` ``None`` means the defaults of
    :class:`cyclerail.meanvalue.MeanValueOptions` here (the entry points resolve the set's own
    with :func:`plant_of`).

    ``plant``: mean-value states (no ``cum``) and, for the spool/voltage actuators, ``imv_i``
    (A), ``imv_x`` (mm), ``imv_v`` (m/s). ``u_imv``: IMV command (A or V), ``u_hpv``: HPV voltage
    (V), ``cond``: scenario channels at ``t`` (``speed``, ``injection_time``,
    ``fuel_temperature``; SI). Composes :func:`cyclerail.meanvalue.vector_field` (paper (1),
    thesis model) with paper (3)–(5) for the IMV.
    """
    P = params
    act = opts.imv_actuator
    i_eff = _imv_effective_current(P, plant, u_imv, act)
    z = jnp.zeros(())
    op = OperatingPoint(speed=cond["speed"], imv_current=i_eff, imv_area_fraction=z, imv_by_area=z,
                        injection_time=cond["injection_time"], fuel_temperature=cond["fuel_temperature"],
                        rail_pressure=plant["p_rail"] * BAR, hpv_voltage=u_hpv)
    y = {k: v for k, v in plant.items() if not k.startswith("imv_")}
    lin = mv.LinearLeakage() if leakage is None else leakage
    d = mv.vector_field(t, y, (P, _FixedInputs(op), lin, 0.0, _mv_options(opts)))
    d.pop("cum")
    if act != "current":
        im = P.imv
        i_coil = plant["imv_i"] if act == "voltage" else u_imv
        force = kimv.magnetic_force(i_coil, im.force_constant)  # paper (4)
        acc = kimv.spool_acceleration(plant["imv_x"] * MM, plant["imv_v"], force, im.spool_spring_rate,
                                      im.spool_damping, im.spool_mass)  # paper (5)
        d["imv_x"] = plant["imv_v"] / MM
        d["imv_v"] = acc
        if act == "voltage":
            d["imv_i"] = kimv.coil_current_rate(plant["imv_i"], u_imv, im.resistance, im.inductance)  # paper (3)
    return d


def plant_state_from_stationary(params, stationary_state: dict, u_imv, opts: ControlOptions) -> dict:
    """Plant state (solver units) at a stationary point: the mean-value states of
    :func:`cyclerail.stationary.mean_value_stationary` (``.state``, ``cum`` dropped) plus the IMV
    actuator at rest for the command ``u_imv`` (coil ``V/R``, spool ``K_e i/K``)."""
    params, _, opts = plant_of(params, opts)
    y = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in stationary_state.items() if k != "cum"}
    if opts.mv.pump_lag_s is not None and "pump_flow" not in y:
        raise ParameterError("stationary state has no pump_flow: solve it with the same MeanValueOptions (pump_lag_s)")
    if opts.mv.pump_lag_s is None:
        y.pop("pump_flow", None)
    act = opts.imv_actuator
    if act != "current":
        im = params.imv
        i0 = jnp.asarray(u_imv, dtype=jnp.float64) / im.resistance if act == "voltage" else jnp.asarray(u_imv)
        if act == "voltage":
            y["imv_i"] = i0
        y["imv_x"] = im.force_constant * i0 / im.spool_spring_rate / MM
        y["imv_v"] = jnp.zeros(())
    return y


# --------------------------------------------------------------------------------------------
# closed loop
# --------------------------------------------------------------------------------------------
def _clamp(u, lo, hi):
    """C¹ clamp to [lo, hi], exact outside bands of 1e-3·(hi − lo) (kernels.smooth.positive_part)."""
    w = 1e-3 * (hi - lo)
    return lo + smooth.positive_part(u - lo, w) - smooth.positive_part(u - hi, w)


def _pid_output(pid: PID, sign, e_bar, ydot_bar_s, integ, u_ff):
    u_lin = u_ff + sign * (pid.kp_per_bar * e_bar - pid.kd_s_per_bar * ydot_bar_s) + integ
    u = _clamp(u_lin, pid.u_min, pid.u_max)
    dI = sign * pid.ki_per_bar_s * e_bar + pid.kaw_per_s * (u - u_lin)
    return u, u_lin, dI


def _commands(t, y, ctrl: Controller, scen: Scenario):
    """Applied commands, unsaturated commands and controller state rates at ``t``."""
    s = scen.at(t)
    p = y["plant"]["p_rail"]
    r = s["setpoint"] / BAR
    e = r - p
    out = {"e": e, "r": r, "cond": s}
    dctrl = {}
    for name in ("imv", "hpv"):
        pid = getattr(ctrl, name)
        c = y["ctrl"][name]
        ydot = (p - c["z"]) / pid.tf_s
        on = getattr(ctrl, f"on_{name}")
        u_c, u_lin_c, dI_c = _pid_output(pid, SIGN[name], e, ydot, c["I"], s[f"{name}_cmd"])
        ff = s[f"{name}_cmd"]
        u, u_lin, dI = (on * u_c + (1.0 - on) * ff, on * u_lin_c + (1.0 - on) * ff, on * dI_c)
        out[f"u_{name}"], out[f"u_{name}_lin"] = u, u_lin
        dctrl[name] = {"I": dI, "z": ydot}
    out["dctrl"] = dctrl
    return out


def closed_loop_field(t, y: dict, args) -> dict:
    """``dy/dt`` of the closed loop. ``args = (params, ctrl, scen, opts[, leakage])`` (SI pytree;
    ``leakage`` as :func:`plant_rhs`)."""
    params, ctrl, scen, opts = args[:4]
    c = _commands(t, y, ctrl, scen)
    dp = plant_rhs(t, y["plant"], c["u_imv"], c["u_hpv"], c["cond"], params, opts, args[4] if len(args) > 4 else None)
    on = (t >= opts.cost_start_s).astype(jnp.float64)
    return {"plant": dp, "ctrl": c["dctrl"], "cost": on * c["e"] ** 2}


def initial_state(params, plant0: dict, ctrl: Controller) -> dict:
    """Closed-loop start: the plant state ``plant0`` (:func:`plant_state_from_stationary`),
    integrators at 0 (bumpless: the commands start at the scenario's feedforward values),
    derivative filters at the rail pressure, cost 0."""
    p = jnp.asarray(plant0["p_rail"])
    z = jnp.zeros(())
    return {"plant": dict(plant0), "ctrl": {n: {"I": z, "z": p} for n in ("imv", "hpv")}, "cost": z}


def imv_unit(imv_actuator: str) -> str:
    """Unit of the IMV command: ``"V"`` with the voltage actuator, else ``"A"``."""
    return "V" if imv_actuator == "voltage" else "A"


def trace_names(imv_actuator: str = "current") -> dict:
    """Names (with units) of the actuator traces of a closed-loop run (:class:`ClosedLoopResult`
    ``traces``, ``closed_loop.csv``): ``{"u_imv", "u_imv_unsat", "u_hpv", "u_hpv_unsat",
    "integ_imv", "integ_hpv", "cost"}`` -> e.g. ``imv_command_A`` (the applied command),
    ``imv_command_unsat_A`` (before the actuator limits), ``imv_integrator_A`` (the integral
    term, in the command's unit), ``hpv_command_V``, ``cost_bar2_s`` (∫e² dt so far)."""
    ui = imv_unit(imv_actuator)
    return {"u_imv": f"imv_command_{ui}", "u_imv_unsat": f"imv_command_unsat_{ui}", "u_hpv": "hpv_command_V",
            "u_hpv_unsat": "hpv_command_unsat_V", "integ_imv": f"imv_integrator_{ui}", "integ_hpv": "hpv_integrator_V",
            "cost": "cost_bar2_s"}


def _save(t, y, args):
    params, ctrl, scen, opts = args[:4]
    c = _commands(t, y, ctrl, scen)
    plant = y["plant"]
    n = trace_names(opts.imv_actuator)
    out = {"p_rail_bar": plant["p_rail"], "setpoint_bar": c["r"], n["u_imv"]: c["u_imv"], n["u_hpv"]: c["u_hpv"],
           n["u_imv_unsat"]: c["u_imv_lin"], n["u_hpv_unsat"]: c["u_hpv_lin"], n["cost"]: y["cost"],
           "imv_current_A": _imv_effective_current(params, plant, c["u_imv"], opts.imv_actuator),
           "engine_speed_rpm": c["cond"]["speed"] * 60 / (2 * math.pi), "injection_time_ms": 1e3 * c["cond"]["injection_time"],
           n["integ_imv"]: y["ctrl"]["imv"]["I"], n["integ_hpv"]: y["ctrl"]["hpv"]["I"]}
    return out


def solve_closed_loop(params, ctrl: Controller, scen: Scenario, plant0: dict, leakage: mv.LinearLeakage | None = None,
                      *, n_save: int, opts: ControlOptions = ControlOptions(), t1=None):
    """Differentiable core: ``(saved, result_code, n_steps)``; ``saved`` on ``n_save`` uniform
    times over [scen.time[0], t1] (default ``scen.t_end``, the last row before any padding). jit/vmap/grad-able in ``params``
    (SI pytree), ``ctrl`` (gains), ``scen``, ``plant0`` and ``leakage`` (as :func:`plant_rhs`);
    ``n_save`` and ``opts`` are static (``opts.mv`` resolved, :func:`plant_of`)."""
    t0 = scen.time[0]
    t1 = scen.t_end if t1 is None else t1
    ts = t0 + jnp.linspace(0.0, 1.0, n_save) * (t1 - t0)
    y0tree = initial_state(params, plant0, ctrl)
    y0, unravel = jax.flatten_util.ravel_pytree(y0tree)
    args = (params, ctrl, scen, opts, mv.LinearLeakage() if leakage is None else leakage)

    def f(t, yf, a):
        return jax.flatten_util.ravel_pytree(closed_loop_field(t, unravel(yf), a))[0]

    ctrl_ = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=opts.rtol, atol=opts.atol, pcoeff=0.3,
                                                                 icoeff=0.4), step_ts=scen.time)
    adjoint = diffrax.ForwardMode() if opts.adjoint == "forward" else diffrax.RecursiveCheckpointAdjoint()
    # the stacked Rosenbrock step (isolate=False): the closed loop reads its whole scenario table in
    # every stage, which would keep the small-buffer branch in XLA's graph mode anyway (measured on
    # the mean-value drive cycle before ``localize``: slower); not re-measured for the closed loop
    sol = diffrax.diffeqsolve(diffrax.ODETerm(f), mv.Rodas3(dynamic=mv._dynamic_indices(y0tree, skip="cost"),
                                                                    isolate=False), t0=t0, t1=t1,
                              dt0=opts.dt0, y0=y0, args=args, saveat=diffrax.SaveAt(ts=ts), stepsize_controller=ctrl_,
                              max_steps=opts.max_steps, throw=False, adjoint=adjoint)
    saved = jax.vmap(lambda t, yf: _save(t, unravel(yf), args))(ts, sol.ys)
    saved["time_s"] = ts
    return saved, sol.result._value, sol.stats["num_accepted_steps"]


@functools.lru_cache(maxsize=16)
def _compiled(n_save: int, opts: ControlOptions, batched: bool):
    f = functools.partial(solve_closed_loop, n_save=n_save, opts=opts)
    if batched:
        f = jax.vmap(f, in_axes=(None, 0, 0, 0, None))
    return jax.jit(f)


def _bucket(n: int) -> int:
    return max(8, 1 << (max(n, 2) - 1).bit_length())


@dataclass
class ClosedLoopResult:
    """Traces of a closed-loop (or open-loop) run: ``traces[name]`` (numpy, one per saved time;
    names with units: ``p_rail_bar``, ``setpoint_bar``, the actuator traces of :func:`trace_names`
    such as ``imv_command_A``, ``hpv_command_V``, ``cost_bar2_s``), ``time_s``; ``metrics``
    (:func:`step_metrics`); ``cost_bar2_s`` = ∫e² dt; ``steps``."""

    time_s: np.ndarray
    traces: dict
    metrics: list
    cost_bar2_s: float
    steps: int
    mode: str
    meta: dict = dataclasses.field(default_factory=dict)

    def to_csv(self, path) -> Path:
        return write_columns_csv(path, {"time_s": self.time_s, **self.traces})


def _check_imv_actuator(params, imv_actuator: str, what: str | None = None) -> None:
    """The IMV parameters the ``"spool"`` / ``"voltage"`` actuator needs > 0 (the spool of paper
    (4)–(5); with ``"voltage"`` the coil of (3) too): some of them, e.g. ``imv.spool_damping``,
    may be 0 in a parameter set (the default current actuator does not use them). Needs only the
    parameters: the CLI runs it before any solve. ``what``: how the caller names the actuator
    choice in the message (default ``imv_actuator='spool'``; the CLI: ``--imv-actuator spool``).
    Raises :class:`ParameterError` naming the parameter's key, its allowed range and unit (the
    file's)."""
    from cyclerail.parameters.schema import section_fields
    from cyclerail.units import from_si

    if imv_actuator == "current":
        return
    what = what or f"imv_actuator={imv_actuator!r}"
    need = ("spool_mass", "spool_spring_rate", "spool_damping", "force_constant")
    if imv_actuator == "voltage":
        need += ("resistance", "inductance")
    fields = {f.name: f for f in section_fields("imv")}
    for k in need:
        f = fields[k]
        v = float(from_si(float(getattr(params.imv, k)), f.unit))
        if not (v > 0 and math.isfinite(v)):
            raise ParameterError(f"imv.{f.key}: must be in (0, {f.hi:g}] {f.unit} with {what}, got {v:g}")


def _check_controller(params, ctrl: Controller, opts: ControlOptions) -> None:
    """Everything :func:`simulate_closed_loop` checks that needs no scenario: the HPV where the
    mode runs its controller, the controllers' fields (the IMV actuator's parameters:
    :func:`plant_of`, which every entry point calls first, and the CLI's option check)."""
    if ctrl.mode in ("hpv", "both"):
        _need_hpv(params, f"controller mode {ctrl.mode!r}")
    for name in ("imv", "hpv"):
        getattr(ctrl, name).check(f"controller.{name}")


def _check_inputs(params, ctrl: Controller, scen: Scenario, opts: ControlOptions):
    if (opts.imv_actuator == "voltage") != (scen.imv_command == "voltage"):
        raise ParameterError(f"scenario IMV command is a {scen.imv_command} (column "
                             f"{'imv_voltage_V' if scen.imv_command == 'voltage' else 'imv_current_A'}) but "
                             f"imv_actuator={opts.imv_actuator!r} needs "
                             f"{'imv_voltage_V' if opts.imv_actuator == 'voltage' else 'imv_current_A'}")
    _check_controller(params, ctrl, opts)


def simulate_closed_loop(params, ctrl: Controller, scen: Scenario, plant0: dict, *,
                         opts: ControlOptions = ControlOptions(), n_save: int = 1001,
                         pad_rows: int | None = None) -> ClosedLoopResult:
    """Run a scenario in closed loop (or open loop, ``ctrl.mode == "open"``) from ``plant0``.

    ``plant0``: :func:`plant_state_from_stationary` (typically at the scenario's first row with
    the feedforward commands). ``pad_rows``: pad the scenario to this many rows (default the next
    power of two >= 8): runs with the same ``n_save`` and padded row count share one compilation.
    Returns :class:`ClosedLoopResult` with the metrics of every
    setpoint change. Raises :class:`cyclerail.meanvalue.SimulationError` on a failed solve.
    """
    p, lin, opts = plant_of(params, opts)
    _check_inputs(p, ctrl, scen, opts)
    fn = _compiled(int(n_save), opts, False)
    n_pad = _bucket(scen.n_rows) if pad_rows is None else int(pad_rows)
    if n_pad < scen.n_rows:
        raise ParameterError(f"pad_rows: >= the scenario's {scen.n_rows} rows, got {n_pad}")
    saved, code, steps = fn(p, ctrl, scen.padded(n_pad), plant0, lin)
    saved = jax.tree.map(np.asarray, saved)
    if int(code) != 0 or not np.all(np.isfinite(saved["p_rail_bar"])):
        raise mv.SimulationError(f"closed-loop solve failed (diffrax result {int(code)}, "
                                 f"finite: {bool(np.all(np.isfinite(saved['p_rail_bar'])))})")
    t = saved.pop("time_s")
    traces = saved
    res = ClosedLoopResult(time_s=t, traces=traces, metrics=[], cost_bar2_s=float(traces["cost_bar2_s"][-1]),
                           steps=int(steps), mode=ctrl.mode, meta={"imv_actuator": opts.imv_actuator,
                                                                   **mv.leakage_record(opts.mv, lin)})
    res.metrics = step_metrics(t, traces["p_rail_bar"], traces["setpoint_bar"], np.asarray(scen.time),
                               np.asarray(scen.setpoint) / BAR)
    return res


# --------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------
def step_metrics(t, y, r, row_t, row_r, tolerance: float = TOLERANCE) -> list[dict]:
    """Per setpoint segment: the setpoint changes between scenario rows (a step = a short ramp);
    each segment runs from the start of a change to the start of the next (or the end).

    Returns dicts with ``t_start_s``, ``t_end_change_s`` (the end of the setpoint change: the
    start for a step, the end of the ramp for a ramp), ``from_bar``, ``to_bar``,
    ``settling_time_s`` (from ``t_end_change_s`` until ``|e| ≤ tolerance·r`` for good; NaN if never),
    ``overshoot_percent`` (beyond the target, in % of the change), ``steady_state_error_percent``
    (mean |e|/r over the last 10 % of the segment), ``rms_error_bar``, ``max_abs_error_bar``,
    ``within_tolerance`` (steady-state error ≤ tolerance).
    """
    t, y, r = (np.asarray(a, dtype=float) for a in (t, y, r))
    row_t, row_r = np.asarray(row_t, dtype=float), np.asarray(row_r, dtype=float)
    n = min(len(row_t), int(np.searchsorted(row_t, t[-1], side="right")))
    row_t, row_r = row_t[:n], row_r[:n]
    changes = [i for i in range(n - 1) if abs(row_r[i + 1] - row_r[i]) > 1e-9]
    # merge consecutive changing rows into one change
    segs, i = [], 0
    while i < len(changes):
        j = changes[i]
        while i + 1 < len(changes) and changes[i + 1] == changes[i] + 1:
            i += 1
        segs.append((j, changes[i] + 1))
        i += 1
    starts = [(row_t[0], row_r[0], row_r[0], row_t[0])] + [(row_t[a], row_r[a], row_r[b], row_t[b]) for a, b in segs]
    out = []
    for k, (ts, r_from, r_to, t_end_change) in enumerate(starts):
        te = starts[k + 1][0] if k + 1 < len(starts) else t[-1]
        m = (t >= ts) & (t <= te)
        if m.sum() < 3:
            continue
        e = r[m] - y[m]
        tt, y_seg, r_seg = t[m], y[m], r[m]
        outside = np.abs(y_seg - r_seg) > tolerance * np.abs(r_seg)
        after = tt >= t_end_change
        settle = float("nan")
        if after.any():
            idx = np.where(after & outside)[0]
            if idx.size == 0:
                settle = 0.0
            elif idx[-1] < len(tt) - 1:
                settle = float(tt[idx[-1] + 1] - t_end_change)
        d = r_to - r_from
        over = float(max(0.0, np.max((y_seg - r_to) * np.sign(d))) / abs(d) * 100) if abs(d) > 0 else 0.0
        tail = tt >= tt[0] + 0.9 * (tt[-1] - tt[0])
        sse = float(np.mean(np.abs(y_seg[tail] - r_seg[tail]) / np.abs(r_seg[tail])) * 100)
        out.append({"t_start_s": float(ts), "t_end_change_s": float(t_end_change), "from_bar": float(r_from),
                    "to_bar": float(r_to),
                    "settling_time_s": settle, "overshoot_percent": over, "steady_state_error_percent": sse,
                    "rms_error_bar": float(np.sqrt(np.mean(e**2))), "max_abs_error_bar": float(np.max(np.abs(e))),
                    "within_tolerance": bool(sse <= 100 * tolerance)})
    return out


def _settle_cell(v) -> str:
    return f"{v:.3f}" if math.isfinite(v) else "not settled"


def metrics_table(metrics: list[dict]) -> str:
    """Plain-text table of :func:`step_metrics`."""
    head = (f"{'t0 (s)':>7} {'t1 (s)':>7} {'from':>7} {'to':>7} {'settle after t1 (s)':>19} {'overshoot %':>11} "
            f"{'ss err %':>8} {'rms e (bar)':>11} {'max |e|':>8}  ≤1 %")
    lines = [head]
    for m in metrics:
        lines.append(f"{m['t_start_s']:7.3f} {m['t_end_change_s']:7.3f} {m['from_bar']:7.1f} {m['to_bar']:7.1f} "
                     f"{_settle_cell(m['settling_time_s']):>19} "
                     f"{m['overshoot_percent']:11.2f} {m['steady_state_error_percent']:8.3f} "
                     f"{m['rms_error_bar']:11.2f} {m['max_abs_error_bar']:8.1f}  {'yes' if m['within_tolerance'] else 'NO'}")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# gradient-based tuning
# --------------------------------------------------------------------------------------------
def tune_pi(params, ctrl: Controller, scen: Scenario, plant0: dict, *, actuator: str = "imv", steps: int = 20,
            learning_rate: float = 0.1, opts: ControlOptions = ControlOptions(), n_save: int = 3,
            pad_rows: int | None = None, callback=None):
    """Tune ``kp`` and ``ki`` of one actuator's PID by gradient descent (optax Adam) on the
    tracking cost ``J = ∫ e² dt`` (bar²·s) of the scenario, from ``opts.cost_start_s`` on.

    The gains are optimized in log space (``log kp``, ``log ki``: positive, scale-free steps of
    ``learning_rate``). Gradients by forward-mode differentiation through the closed-loop solve
    (``jax.value_and_grad`` needs ``opts.adjoint == "reverse"``; with ``"forward"`` — default —
    ``jax.jacfwd`` is used, 2 tangents). Returns ``(tuned Controller, history)`` with the cost and
    gains per iteration.
    """
    import optax

    if actuator not in ("imv", "hpv"):
        raise ParameterError(f"actuator: 'imv' or 'hpv', got {actuator!r}")
    p, lin, opts = plant_of(params, opts)
    _check_inputs(p, ctrl, scen, opts)
    scen_p = scen.padded(_bucket(scen.n_rows) if pad_rows is None else int(pad_rows))
    vg_ = _value_and_grad(actuator, n_save, opts)

    def vg(th, c):
        return vg_(th, c, p, scen_p, plant0, lin)
    pid = getattr(ctrl, actuator)
    theta = jnp.log(jnp.stack([pid.kp_per_bar, pid.ki_per_bar_s]))
    opt = optax.adam(learning_rate)
    state = opt.init(theta)
    hist = []
    for k in range(steps):
        J, g = vg(theta, ctrl)
        hist.append({"iteration": k, "cost_bar2_s": float(J), "kp_per_bar": float(jnp.exp(theta[0])),
                     "ki_per_bar_s": float(jnp.exp(theta[1])), "grad": np.asarray(g).tolist()})
        if callback is not None:
            callback(hist[-1])
        if not np.all(np.isfinite(np.asarray(g))):
            raise mv.SimulationError(f"tune_pi: non-finite gradient at iteration {k}: {np.asarray(g)}")
        upd, state = opt.update(g, state)
        theta = optax.apply_updates(theta, upd)
    return _with_gains(ctrl, actuator, theta), hist


def _with_gains(ctrl: Controller, actuator: str, theta) -> Controller:
    kp, ki = jnp.exp(theta[0]), jnp.exp(theta[1])
    ctrl = eqx.tree_at(lambda c: getattr(c, actuator).kp_per_bar, ctrl, kp)
    return eqx.tree_at(lambda c: getattr(c, actuator).ki_per_bar_s, ctrl, ki)


@functools.lru_cache(maxsize=8)
def _value_and_grad(actuator: str, n_save: int, opts: ControlOptions):
    loss = tuning_loss(actuator, n_save, opts)
    if opts.adjoint == "forward":
        return jax.jit(lambda th, c, a, b, d, e: (loss(th, c, a, b, d, e), jax.jacfwd(loss)(th, c, a, b, d, e)))
    return jax.jit(jax.value_and_grad(loss))


@functools.lru_cache(maxsize=8)
def tuning_loss(actuator: str, n_save: int, opts: ControlOptions):
    """``loss(theta, ctrl, params, scen, plant0[, leakage])``: the cost ∫e² dt (bar²·s) at the end
    of the scenario with ``(kp, ki) = exp(theta)`` of ``actuator`` (arguments as
    :func:`solve_closed_loop`). For :func:`tune_pi` and tests."""

    def loss(theta, ctrl, params, scen, plant0, leakage=None):
        c = _with_gains(ctrl, actuator, theta)
        saved, _, _ = solve_closed_loop(params, c, scen, plant0, leakage, n_save=n_save, opts=opts)
        return saved["cost_bar2_s"][-1]

    return loss


# --------------------------------------------------------------------------------------------
# plots
# --------------------------------------------------------------------------------------------
def plot_closed_loop(res: ClosedLoopResult, out_dir, name: str = "closed_loop.png", title: str = "") -> Path:
    """Rail pressure vs setpoint with the ±1 % band, the actuator commands and the inputs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t, tr = res.time_s, res.traces
    fig, axs = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    axs[0].plot(t, tr["setpoint_bar"], "k--", lw=1, label="setpoint")
    axs[0].fill_between(t, 0.99 * tr["setpoint_bar"], 1.01 * tr["setpoint_bar"], color="0.85", label="±1 %")
    axs[0].plot(t, tr["p_rail_bar"], lw=1.3, label="rail pressure")
    axs[0].set_ylabel("pressure (bar)")
    axs[0].legend(fontsize=8)
    axs[0].set_title(title or f"closed loop, mode {res.mode} (mean-value plant)", fontsize=9)
    unit = imv_unit(res.meta.get("imv_actuator", "current"))
    n = trace_names(res.meta.get("imv_actuator", "current"))
    axs[1].plot(t, tr[n["u_imv"]], lw=1, label=f"IMV command ({unit})")
    axs[1].plot(t, tr[n["u_imv_unsat"]], lw=0.8, ls=":", label="IMV unsaturated")
    axs[1].set_ylabel(f"IMV ({unit})")
    ax2 = axs[1].twinx()
    ax2.plot(t, tr[n["u_hpv"]], lw=1, color="C2", label="HPV voltage (V)")
    ax2.set_ylabel("HPV (V)")
    h1, l1 = axs[1].get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    axs[1].legend(h1 + h2, l1 + l2, fontsize=8)
    axs[2].plot(t, tr["engine_speed_rpm"] / 1000, lw=1, label="speed (krpm)")
    axs[2].plot(t, tr["injection_time_ms"], lw=1, label="injection time (ms)")
    axs[2].legend(fontsize=8)
    axs[2].set_xlabel("time (s)")
    for a in axs:
        a.grid(alpha=0.3)
    fig.tight_layout()
    path = out / name
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
