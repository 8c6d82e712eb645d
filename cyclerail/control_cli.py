"""CLI of the control-oriented tools: ``cyclerail linearize`` and ``cyclerail closed-loop``.

``cyclerail linearize --speed-rpm 800 --imv-current-A 1.0 --injection-time-ms 1 --hpv-voltage-V 1 \\
  --set structure.hpv_enabled=true --inputs imv,hpv --out lin/``
    stationary point (optionally trimmed to ``--target-bar`` by ``--trim-input``), tangent
    linearization (A, B, C, D → ``linear_model.json`` / ``.npz``), poles and DC gains printed,
    Bode diagram per input (``bode_<input>.png``).

``cyclerail closed-loop --mode imv --scenario "p0:0:900,step:0.3:1000,end:2" --speed-rpm 800 \\
  --imv-current-A 1.55 --injection-time-ms 3 --hpv-voltage-V 24 --set structure.hpv_enabled=true --out cl/``
    closed-loop run of a scenario (``--scenario`` spec or ``--scenario-csv`` file, see
    :mod:`cyclerail.control`), starting at the stationary point of the first row's conditions;
    writes ``closed_loop.csv`` (every column with its unit), ``metrics.csv``, ``summary.json``
    (gains used, scenario, versions), ``closed_loop.png`` and prints the metrics table.

Both check their options before any solve or compile (errors name the option as typed, exit 2).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

__all__ = ["add_linearize_parser", "add_closed_loop_parser", "cmd_linearize", "cmd_closed_loop"]


# the point options' defaults (also what --scenario-csv compares against: an option changed from
# its default that the file's columns override is an error, not silently unused)
POINT_DEFAULTS = {"speed_rpm": 800.0, "imv_current_A": 1.55, "injection_time_ms": 3.0, "hpv_voltage_V": 0.0,
                  "fuel_temperature_C": 40.0}
# cyclerail.control.default_controller's gains (kp per bar, ki per bar s, kd s per bar), for the help
# texts without importing JAX (tests/test_control.py checks they agree); IMV in A, x4 in V with the
# voltage actuator; HPV in V
DEFAULT_GAINS = {"imv": (1.6e-4, 8.3e-4, 0.0), "hpv": (7e-4, 0.126, 0.0)}
IMV_VOLTAGE_GAIN_SCALE = 4.0
SCENARIO_CSV_HELP = (
    "scenario table (CSV), piecewise linear over its rows: required columns time_s, rail_pressure_setpoint_bar, "
    "engine_speed_rpm and one of imv_current_A / imv_voltage_V (the feedforward IMV command; imv_voltage_V with "
    "--imv-actuator voltage); optional injection_time_ms, hpv_voltage_V, fuel_temperature_C, which take "
    "--injection-time-ms, --hpv-voltage-V, --fuel-temperature-C where the file has no such column (an option "
    "changed from its default next to a column that sets it is an error); any other column is an error. The run "
    "starts at the stationary point of the first row's conditions (--speed-rpm and --imv-current-A, whose "
    "columns are required, must stay at their defaults: giving them with --scenario-csv is an error)")


def _common(p) -> None:
    d = POINT_DEFAULTS
    p.add_argument("--params", default="xpi_default",
                   help="parameter set name or TOML file (default: the uncalibrated reference set xpi_default, "
                        "the paper's system, on which the default point has a stationary point: 823.0 bar "
                        "with the HPV off, mean-value model)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="parameter override, repeatable, e.g. structure.hpv_enabled=true")
    p.add_argument("--speed-rpm", type=float, default=d["speed_rpm"],
                   help="engine speed at the point, rpm (default %(default)s)")
    p.add_argument("--imv-current-A", type=float, default=d["imv_current_A"],
                   help="IMV current at the point, A (feedforward command; with --imv-actuator voltage the voltage "
                        "is this current times imv.resistance; default %(default)s)")
    p.add_argument("--injection-time-ms", type=float, default=d["injection_time_ms"],
                   help="injection time at the point, ms (default %(default)s)")
    p.add_argument("--hpv-voltage-V", type=float, default=d["hpv_voltage_V"],
                   help="HPV coil voltage at the point, V (feedforward command; used where the set has "
                        "structure.hpv_enabled; default %(default)s)")
    p.add_argument("--fuel-temperature-C", type=float, default=d["fuel_temperature_C"],
                   help="fuel temperature, deg C (default %(default)s)")
    p.add_argument("--rail-pressure-bar", type=float, default=None,
                   help="initial guess of the stationary rail pressure, bar (default 500)")
    p.add_argument("--imv-actuator", choices=("current", "spool", "voltage"), default="current",
                   help="IMV command: current into the IMV curve, current through the spool (paper 4-5), or "
                        "voltage through coil and spool (paper 3-5); spool and voltage need the spool parameters "
                        "(imv.spool_*, imv.force_constant; with voltage also imv.resistance, imv.inductance) > 0 "
                        "(default %(default)s)")
    lo, hi = 1e-5 * 1e3, 10.0 * 1e3  # cyclerail.meanvalue.PUMP_LAG_RANGE_S in ms (checked by _opts)
    p.add_argument("--pump-lag-ms", type=float, default=None,
                   help=f"paper (8) pump dynamics, tau in ms, in [{lo:g}, {hi:g}] (default: none, the delivered "
                        "flow follows at once)")


def add_linearize_parser(sub) -> None:
    p = sub.add_parser("linearize", help="tangent linearization of the mean-value model at a stationary point")
    _common(p)
    p.add_argument("--op", default=None, help="the point as one string 'speed_rpm=800,imv_current_A=1,"
                   "injection_time_ms=1,hpv_voltage_V=1' (keys: those and fuel_temperature_C, rail_pressure_bar; "
                   "a key given overrides its single option)")
    p.add_argument("--inputs", default=None, help="comma-separated: imv (A, V with --imv-actuator voltage), hpv (V), "
                   "injection_time (ms), speed (rpm) (default: imv, and hpv where the set has structure.hpv_enabled)")
    p.add_argument("--target-bar", type=float, default=None,
                   help="trim the point to this stationary rail pressure, bar, in (2, 3000) and below "
                        "mdv.trigger_pressure where the set has the MDV")
    p.add_argument("--trim-input", choices=("hpv", "imv"), default=None,
                   help="command adjusted by --target-bar (only with it; default: hpv where the set has the HPV, "
                        "else imv)")
    p.add_argument("--out", default="cyclerail-linearize",
                   help="output directory, created if missing (default %(default)s): linear_model.json, "
                        "linear_model.npz, bode_<input>.png")
    p.set_defaults(func=cmd_linearize)


_PER = {"kp": "/bar", "ki": "/(bar s)", "kd": " s/bar"}  # gain units after the actuator's unit


def _gain_help(a: str, k: str) -> str:
    what = {"kp": "proportional", "ki": "integral", "kd": "derivative"}[k]
    per = _PER[k]
    v = DEFAULT_GAINS[a][("kp", "ki", "kd").index(k)]
    designed = ", or designed by --design-lambda-s" if k != "kd" else " (--design-lambda-s designs PI gains)"
    if a == "imv":
        return (f"IMV {what} gain, A{per} (V{per} with --imv-actuator voltage), >= 0; default {v:g} A{per} "
                f"({v * IMV_VOLTAGE_GAIN_SCALE:g} V{per}){designed}")
    return f"HPV {what} gain, V{per}, >= 0; default {v:g} V{per}{designed}"


def add_closed_loop_parser(sub) -> None:
    p = sub.add_parser("closed-loop", help="rail-pressure control scenario on the mean-value model (PI(D), paper modes)")
    _common(p)
    p.add_argument("--mode", choices=("imv", "hpv", "both", "open"), default="imv",
                   help="controllers run: IMV, HPV, both, or none (open loop on the feedforward commands); hpv "
                        "and both need structure.hpv_enabled (default %(default)s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scenario", default=None,
                   help="events 'p0:0:BAR,step:T:BAR,ramp:T:BAR:BAR_PER_S,et:T:MS,rpm:T:RPM,end:T' (T in s: the "
                        "initial setpoint, setpoint steps and ramps, injection-time and speed steps, the end) "
                        "around the point options (default: a +10 %% step at 0.2 s from the stationary point, end "
                        "at 2 s)")
    g.add_argument("--scenario-csv", default=None, metavar="FILE", help=SCENARIO_CSV_HELP)
    for a in ("imv", "hpv"):
        for k in ("kp", "ki", "kd"):
            p.add_argument(f"--{a}-{k}", type=float, default=None, help=_gain_help(a, k))
    p.add_argument("--design-lambda-s", type=float, default=None,
                   help="design the PI gains of the controllers --mode runs by lambda tuning on the linearization "
                        "at the start point, closed-loop time constant in s (> 0); gain options given as well "
                        "override the designed ones")
    p.add_argument("--save-dt-s", type=float, default=2e-3,
                   help="time step of the saved traces in closed_loop.csv, s, in [1e-4, the scenario's span] "
                        "(default %(default)s)")
    p.add_argument("--out", default="cyclerail-closed-loop",
                   help="output directory, created if missing (default %(default)s): closed_loop.csv (traces), "
                        "metrics.csv (per setpoint change; an empty settling_time_s: not settled), summary.json, "
                        "closed_loop.png")
    p.add_argument("--no-plots", action="store_true", help="skip closed_loop.png")
    p.set_defaults(func=cmd_closed_loop)


def _error(msg: str):
    from cyclerail.parameters import ParameterError

    return ParameterError(msg)


def _make_out(out: Path) -> Path:
    """The output directory (checked before any computation by :func:`cyclerail.cli.check_out_dir`),
    created when the results are written."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _error(f"--out {out}: cannot create the directory: {exc.strerror}") from None
    return out


def _record(a) -> dict:
    """What the summaries record of the run besides the results: the parameter overrides and
    the package versions (as ``cyclerail simulate``'s record)."""
    from cyclerail.cli import _parse_sets
    from cyclerail.simulate_cli import _versions

    return {"overrides": _parse_sets(a.set), "versions": _versions()}


def _load(a):
    from cyclerail.cli import _load_params

    return _load_params(a.params, a.set)


def _op(a, from_string: str | None = None):
    from cyclerail import operating

    kw = dict(speed_rpm=a.speed_rpm, imv_current_A=a.imv_current_A, injection_time_ms=a.injection_time_ms,
              hpv_voltage_V=a.hpv_voltage_V, fuel_temperature_C=a.fuel_temperature_C,
              rail_pressure_bar=a.rail_pressure_bar if a.rail_pressure_bar is not None else 500.0)
    if from_string:
        from cyclerail.parameters import ParameterError

        for item in from_string.split(","):
            if "=" not in item:
                raise ParameterError(f"--op: expected key=value items, got {item!r}")
            k, v = (s.strip() for s in item.split("=", 1))
            if k not in kw:
                raise ParameterError(f"--op: unknown key {k!r}; allowed {sorted(kw)}")
            try:
                kw[k] = float(v)
            except ValueError:
                raise ParameterError(f"--op: {k}: a number, got {v!r} (items are separated by commas, "
                                     "e.g. speed_rpm=800,imv_current_A=1.5)") from None
        try:
            return operating.operating_point(**kw)
        except ParameterError as exc:  # the keys as written in --op
            raise ParameterError(f"--op: {exc}") from None
    return operating.operating_point(**kw, as_options=True)  # errors name --speed-rpm, ... as typed


def _opts(a, ps):
    """Control options of the CLI: the set's own leakage law (:func:`cyclerail.control.plant_of`),
    with ``--pump-lag-ms``."""
    import dataclasses

    from cyclerail import control
    from cyclerail import meanvalue as mv

    from cyclerail.cli import _parse_sets

    o = mv.default_options(ps)
    note = mv.unused_leakage_overrides(_parse_sets(a.set), o.leakage, "a set calibrated with it: --params xpi_calibrated")
    if note:
        print(note, file=sys.stderr)
    if a.pump_lag_ms is not None:
        lo, hi = (1e3 * v for v in mv.PUMP_LAG_RANGE_S)
        if not lo <= a.pump_lag_ms <= hi:
            raise _error(f"--pump-lag-ms: in [{lo:g}, {hi:g}] ms (the pump lag tau of paper (8)), got {a.pump_lag_ms:g}")
        o = dataclasses.replace(o, pump_lag_s=a.pump_lag_ms * 1e-3)
    # the spool / coil parameters of --imv-actuator spool|voltage (some may be 0 in a set): before any solve
    control._check_imv_actuator(ps.params, a.imv_actuator, f"--imv-actuator {a.imv_actuator}")
    return control.ControlOptions(imv_actuator=a.imv_actuator, mv=o)


def _linearize_inputs(a, hpv: bool) -> tuple:
    """``--inputs`` (and ``--trim-input``) checked: names, repeats, the HPV (before any solve)."""
    import difflib

    from cyclerail.linearize import INPUTS

    if a.inputs is None:
        inputs = ("imv", "hpv") if hpv else ("imv",)
    else:
        inputs = tuple(s.strip() for s in a.inputs.split(",") if s.strip())
        if not inputs:
            raise _error(f"--inputs: comma-separated names among {', '.join(INPUTS)}, got {a.inputs!r}")
        for k in inputs:
            if k not in INPUTS:
                near = difflib.get_close_matches(k, list(INPUTS), n=1, cutoff=0.5)
                raise _error(f"--inputs: unknown input {k!r}{f' (did you mean {near[0]}?)' if near else ''}; "
                             f"the inputs are {', '.join(INPUTS)}")
        dup = sorted({k for k in inputs if inputs.count(k) > 1})
        if dup:
            raise _error(f"--inputs: {', '.join(dup)} given more than once")
    if "hpv" in inputs and not hpv:
        raise _error("--inputs hpv: the set has no HPV; add --set structure.hpv_enabled=true")
    if a.trim_input is not None and a.target_bar is None:
        raise _error("--trim-input: only with --target-bar (the command it adjusts to reach that pressure)")
    if a.trim_input == "hpv" and not hpv:
        raise _error("--trim-input hpv: the set has no HPV; add --set structure.hpv_enabled=true")
    return inputs


def cmd_linearize(a) -> int:
    import numpy as np

    from cyclerail import linearize as L

    ps = _load(a)
    hpv = bool(ps.params.structure.hpv_enabled)
    inputs = _linearize_inputs(a, hpv)  # options first: no solve or compile before them
    op = _op(a, a.op)
    opts = _opts(a, ps)
    from cyclerail.cli import check_out_dir

    out = check_out_dir(a.out)
    if a.target_bar is not None:
        a.trim_input = a.trim_input or ("hpv" if hpv else "imv")
        op, st = L.trim(ps, op, a.target_bar, input=a.trim_input, opts=opts)
        trimmed = (f"HPV voltage to {float(op.hpv_voltage):.6g} V" if a.trim_input == "hpv"
                   else f"IMV current to {float(op.imv_current):.6g} A")
        print(f"trimmed the {trimmed} for {a.target_bar:g} bar")
    else:
        st = L.stationary_point(ps, op, opts)
    lin = L.linearize(ps, op, stationary=st, inputs=inputs, opts=opts)
    lin.meta.update(_record(a))
    paths = lin.save(_make_out(out))
    print(f"stationary point: {lin.point}; pump flow {lin.y0['pump_flow_g_s']:.3f} g/s")
    print(f"states: {', '.join(f'{n} ({u})' for n, u in zip(lin.state_names, lin.state_units))}")
    print("poles (1/s): " + ", ".join(f"{z.real:.5g}{z.imag:+.4g}j" for z in lin.poles))
    w = np.logspace(-1, 4, 400)
    for i, u in zip(lin.input_names, lin.input_units):
        print(f"DC gain rail pressure / {i}: {lin.dc_gain(i):.5g} {L._ratio_unit('bar', u)}; pump flow / {i}: "
              f"{lin.dc_gain(i, 'pump_flow_g_s'):.5g} {L._ratio_unit('g/s', u)}")
        paths.append(L.plot_bode([lin], out / f"bode_{i}.png", inp=i, w=w,
                                 title=f"{L.INPUTS[i]} → rail pressure, {lin.point}"))
    for p in paths:
        print(f"wrote {p}")
    return 0


DEFAULT_SCENARIO_SPAN_S = 2.0  # the default scenario: +10 % at 0.2 s, end at 2 s


def _check_save_dt(a, span: float) -> None:
    if not (1e-4 <= a.save_dt_s <= span):
        raise _error(f"--save-dt-s: in [1e-4, {span:g}] s (the scenario's span), got {a.save_dt_s!r}")


def _checked_span(a, scen) -> float:
    """The scenario's span (s), with ``--save-dt-s`` checked against it."""
    span = float(scen.time[-1] - scen.time[0])
    _check_save_dt(a, span)
    return span


def _check_closed_loop_options(a) -> None:
    """The options of `closed-loop` that need nothing else (before any solve or compile)."""
    import math

    for n in ("imv", "hpv"):
        for k in ("kp", "ki", "kd"):
            v = getattr(a, f"{n}_{k}")
            if v is not None and not (math.isfinite(v) and v >= 0):
                per = _PER[k]
                unit = f"V{per}" if n == "hpv" else f"A{per}, V{per} with --imv-actuator voltage"
                raise _error(f"--{n}-{k}: a finite gain >= 0 ({unit}; the sign is the actuator's direction), "
                             f"got {v:g}")
    lam = a.design_lambda_s
    if lam is not None:
        if not (math.isfinite(lam) and lam > 0):
            raise _error(f"--design-lambda-s: a closed-loop time constant > 0 s, got {lam:g}")
        if a.mode == "open":
            raise _error("--design-lambda-s: designs the gains of the controllers --mode runs; --mode open runs none")
    if a.scenario is None and a.scenario_csv is None:
        _check_save_dt(a, DEFAULT_SCENARIO_SPAN_S)


def _csv_scenario(a, ps, opts, imv_col: str):
    """``--scenario-csv``: the scenario (missing optional columns from the options), its record,
    and the start point (the first row's conditions)."""
    import csv as _csv
    import math

    from cyclerail import control, operating

    fill = {"injection_time_ms": a.injection_time_ms, "hpv_voltage_V": a.hpv_voltage_V,
            "fuel_temperature_C": a.fuel_temperature_C}
    scen = control.read_scenario_csv(a.scenario_csv, defaults=fill)
    with open(a.scenario_csv, newline="") as fh:
        cols = {(c or "").strip() for c in next(_csv.reader(fh), [])} - {""}
    opt = {"speed_rpm": "engine_speed_rpm", "imv_current_A": imv_col, "injection_time_ms": "injection_time_ms",
           "hpv_voltage_V": "hpv_voltage_V", "fuel_temperature_C": "fuel_temperature_C"}
    clash = [f"--{k.replace('_', '-')}" for k, c in opt.items() if c in cols and getattr(a, k) != POINT_DEFAULTS[k]]
    if clash:
        raise _error(f"{', '.join(clash)}: not used with --scenario-csv {a.scenario_csv}, whose columns set "
                     f"{'them' if len(clash) > 1 else 'it'} (the run starts at the first row's conditions)")
    want = "voltage" if opts.imv_actuator == "voltage" else "current"
    if scen.imv_command != want:
        have = "imv_voltage_V" if scen.imv_command == "voltage" else "imv_current_A"
        raise _error(f"--scenario-csv {a.scenario_csv}: its IMV column is {have}, but --imv-actuator "
                     f"{opts.imv_actuator} needs {imv_col}")
    R = float(ps.params.imv.resistance) if want == "voltage" else 1.0
    imv_cmd = float(scen.imv_cmd[0])
    op = operating.operating_point(
        speed_rpm=float(scen.speed[0]) * 60 / (2 * math.pi), imv_current_A=imv_cmd / R,
        injection_time_ms=1e3 * float(scen.injection_time[0]), hpv_voltage_V=float(scen.hpv_cmd[0]),
        fuel_temperature_C=float(scen.fuel_temperature[0]) - 273.15,
        rail_pressure_bar=a.rail_pressure_bar if a.rail_pressure_bar is not None else 500.0,
        where=f"{a.scenario_csv}, first row: ")
    record = {"csv": str(a.scenario_csv), "columns_from_options": {c: v for c, v in fill.items() if c not in cols}}
    return scen, record, op, imv_cmd


def _metrics_cell(v):
    """metrics.csv cell: a non-finite number (a settling time never reached) is an empty cell."""
    import math

    return "" if isinstance(v, float) and not math.isfinite(v) else v


def _gains_record(ctrl, mode: str, imv_actuator: str, sources: dict) -> dict:
    """The gains and limits of the controllers ``mode`` runs, in the actuator's unit."""
    from cyclerail.control import imv_unit

    out = {}
    for n in ("imv", "hpv"):
        if mode not in (n, "both"):
            continue
        pid = getattr(ctrl, n)
        u = "V" if n == "hpv" else imv_unit(imv_actuator)
        out[n] = {f"kp_{u}_per_bar": float(pid.kp_per_bar), f"ki_{u}_per_bar_s": float(pid.ki_per_bar_s),
                  f"kd_{u}_s_per_bar": float(pid.kd_s_per_bar), "derivative_filter_s": float(pid.tf_s),
                  "anti_windup_per_s": float(pid.kaw_per_s), f"u_min_{u}": float(pid.u_min),
                  f"u_max_{u}": float(pid.u_max), "gains_from": dict(sources[n])}
    return out


def cmd_closed_loop(a) -> int:
    from cyclerail import control
    from cyclerail import linearize as L
    from cyclerail.parameters import ParameterError

    ps = _load(a)
    _check_closed_loop_options(a)
    opts = _opts(a, ps)
    imv_col = "imv_voltage_V" if opts.imv_actuator == "voltage" else "imv_current_A"
    imv_cmd = a.imv_current_A * (float(ps.params.imv.resistance) if opts.imv_actuator == "voltage" else 1.0)
    op = _op(a)
    ctrl = control.default_controller(a.mode, opts.imv_actuator)
    sources = {n: {k: "default" for k in ("kp", "ki", "kd")} for n in ("imv", "hpv")}
    if a.mode in ("hpv", "both") and not ps.params.structure.hpv_enabled:  # before the stationary point (~25 s)
        raise _error(f"--mode {a.mode} needs the HPV: the set has none; add --set structure.hpv_enabled=true")
    idle = [f"--{n}-{k}" for n in ("imv", "hpv") if a.mode not in (n, "both") for k in ("kp", "ki", "kd")
            if getattr(a, f"{n}_{k}") is not None]
    if idle:
        raise _error(f"{', '.join(idle)}: gains of a controller that --mode {a.mode} does not run "
                     f"(modes: imv, hpv, both; open runs none)")

    def spec_scenario(spec):
        return control.scenario_from_spec(spec, speed_rpm=a.speed_rpm, imv_cmd=imv_cmd,
                                          injection_time_ms=a.injection_time_ms, hpv_voltage_V=a.hpv_voltage_V,
                                          fuel_temperature_C=a.fuel_temperature_C, imv_column=imv_col)

    scen = None
    if a.scenario_csv:
        scen, scen_record, op, imv_cmd = _csv_scenario(a, ps, opts, imv_col)
    elif a.scenario:
        scen, scen_record = spec_scenario(a.scenario), {"spec": a.scenario}
    if scen is not None:
        span = _checked_span(a, scen)
    for name in ("imv", "hpv"):  # the gain options (checked >= 0 above); designed gains come later
        for k, f in (("kp", "kp_per_bar"), ("ki", "ki_per_bar_s"), ("kd", "kd_s_per_bar")):
            v = getattr(a, f"{name}_{k}")
            if v is not None:
                ctrl = control.eqx.tree_at(lambda c: getattr(getattr(c, name), f), ctrl, control.jnp.asarray(v))
                sources[name][k] = f"--{name}-{k}"
    if scen is not None:  # the controller's checks (and, with a scenario, its own: _check_inputs has both)
        control._check_inputs(ps.params, ctrl, scen, opts)
    else:  # (the default scenario is made after the stationary point)
        control._check_controller(ps.params, ctrl, opts)
    from cyclerail.cli import check_out_dir

    out = check_out_dir(a.out)
    st = L.stationary_point(ps, op, opts)
    if scen is None:
        p_st = float(st.rail_pressure_bar)
        spec = f"p0:0:{p_st:.6g},step:0.2:{1.1 * p_st:.6g},end:{DEFAULT_SCENARIO_SPAN_S:g}"
        scen, scen_record = spec_scenario(spec), {"spec": spec, "default": True}
        span = _checked_span(a, scen)
    r0 = float(scen.setpoint[0]) / 1e5
    if abs(r0 / float(st.rail_pressure_bar) - 1) > control.TOLERANCE:
        print(f"note: the scenario's first setpoint ({r0:.1f} bar) is not the plant's start, the stationary point "
              f"at the feedforward commands ({float(st.rail_pressure_bar):.1f} bar): the run starts with a "
              f"{r0 - float(st.rail_pressure_bar):+.1f} bar step, which the first metrics row covers", file=sys.stderr)
    if a.design_lambda_s is not None:
        lin = L.linearize(ps, op, stationary=st, inputs=("imv", "hpv") if ps.params.structure.hpv_enabled
                          else ("imv",), opts=opts)
        for name in [n for n in ("imv", "hpv") if a.mode in (n, "both")]:
            if getattr(a, f"{name}_kp") is not None and getattr(a, f"{name}_ki") is not None:
                continue  # both gains given: nothing to design
            try:
                g = L.design_pi(lin, name, a.design_lambda_s)
            except ParameterError as exc:  # e.g. a DC gain of the wrong sign (or 0) at the start point
                raise _error(f"--design-lambda-s: no {name} gains designed at the start point ({exc}); give "
                             f"--{name}-kp and --{name}-ki instead") from None
            for k, f in (("kp", "kp_per_bar"), ("ki", "ki_per_bar_s")):
                if getattr(a, f"{name}_{k}") is None:  # a gain option overrides the designed gain
                    ctrl = control.eqx.tree_at(lambda c: getattr(getattr(c, name), f), ctrl,
                                               control.jnp.asarray(g[f]))
                    sources[name][k] = f"designed, --design-lambda-s {a.design_lambda_s:g}"
            u = lin.input_units[lin.input_names.index(name)]
            print(f"designed {name}: kp {g['kp_per_bar']:.4g} {u}/bar, ki {g['ki_per_bar_s']:.4g} {u}/(bar s) "
                  f"(DC gain {g['dc_gain_bar_per_unit']:.4g} bar/{u}, tau {g['time_constant_s']:.4g} s)")
    plant0 = control.plant_state_from_stationary(ps, st.state, imv_cmd, opts)
    res = control.simulate_closed_loop(ps, ctrl, scen, plant0, opts=opts,
                                       n_save=int(round(span / a.save_dt_s)) + 1)
    out = _make_out(out)
    paths = [res.to_csv(out / "closed_loop.csv")]
    mpath = out / "metrics.csv"
    with open(mpath, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(res.metrics[0]) if res.metrics else ["t_start_s"])
        w.writeheader()
        w.writerows([{k: _metrics_cell(v) for k, v in m.items()} for m in res.metrics])
    paths.append(mpath)
    from cyclerail.simulation import strict_json

    import dataclasses

    start = dataclasses.replace(op, rail_pressure=control.jnp.asarray(float(st.rail_pressure_bar) * 1e5))
    (out / "summary.json").write_text(strict_json({
        "mode": res.mode, "cost_bar2_s": res.cost_bar2_s, "steps": res.steps, "metrics": res.metrics,
        "parameters": ps.name, **_record(a), "scenario": scen_record, "start_point": start.describe(),
        "controller": _gains_record(ctrl, res.mode, opts.imv_actuator, sources), **res.meta}))
    paths.append(out / "summary.json")
    if not a.no_plots:
        paths.append(control.plot_closed_loop(res, out, title=f"mode {a.mode}, {start.describe()}"))
    print(control.metrics_table(res.metrics))
    print(f"cost ∫e² dt = {res.cost_bar2_s:.4g} bar²·s, {res.steps} solver steps")
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    from cyclerail.cli import main

    sys.exit(main())
