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
    writes ``closed_loop.csv``, ``metrics.csv``, ``closed_loop.png`` and prints the metrics table.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

__all__ = ["add_linearize_parser", "add_closed_loop_parser", "cmd_linearize", "cmd_closed_loop"]


def _common(p) -> None:
    p.add_argument("--params", default="xpi_default",
                   help="parameter set name or TOML file (default: the uncalibrated reference set xpi_default, "
                        "the paper's system, on which the default point has a stationary point: 910.7 bar "
                        "with the HPV off)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="parameter override, e.g. structure.hpv_enabled=true")
    p.add_argument("--speed-rpm", type=float, default=800.0, help="default %(default)s")
    p.add_argument("--imv-current-A", type=float, default=1.55,
                   help="IMV current at the point (feedforward command; default %(default)s)")
    p.add_argument("--injection-time-ms", type=float, default=3.0, help="default %(default)s")
    p.add_argument("--hpv-voltage-V", type=float, default=0.0, help="default %(default)s")
    p.add_argument("--fuel-temperature-C", type=float, default=40.0, help="default %(default)s")
    p.add_argument("--rail-pressure-bar", type=float, default=None,
                   help="initial guess of the stationary rail pressure (default 500)")
    p.add_argument("--imv-actuator", choices=("current", "spool", "voltage"), default="current",
                   help="IMV command: current into the IMV curve, current through the spool (paper 4-5), or "
                        "voltage through coil and spool (paper 3-5)")
    p.add_argument("--pump-lag-ms", type=float, default=None, help="paper (8) pump dynamics, tau in ms")


def add_linearize_parser(sub) -> None:
    p = sub.add_parser("linearize", help="tangent linearization of the mean-value model at a stationary point")
    _common(p)
    p.add_argument("--op", default=None, help="the point as one string 'speed_rpm=800,imv_current_A=1,"
                   "injection_time_ms=1,hpv_voltage_V=1' (overrides the single options)")
    p.add_argument("--inputs", default=None, help="comma-separated: imv, hpv, injection_time, speed (default: imv, "
                   "and hpv where the set has structure.hpv_enabled)")
    p.add_argument("--target-bar", type=float, default=None, help="trim the point to this stationary rail pressure")
    p.add_argument("--trim-input", choices=("hpv", "imv"), default=None,
                   help="command adjusted by --target-bar (default: hpv where the set has the HPV, else imv)")
    p.add_argument("--out", default="cyclerail-linearize", help="output directory")
    p.set_defaults(func=cmd_linearize)


def add_closed_loop_parser(sub) -> None:
    p = sub.add_parser("closed-loop", help="rail-pressure control scenario on the mean-value model (PI(D), paper modes)")
    _common(p)
    p.add_argument("--mode", choices=("imv", "hpv", "both", "open"), default="imv")
    p.add_argument("--scenario", default=None,
                   help="events 'p0:0:BAR,step:T:BAR,ramp:T:BAR:BAR_PER_S,et:T:MS,rpm:T:RPM,end:T'")
    p.add_argument("--scenario-csv", default=None, help="scenario table (time_s, rail_pressure_setpoint_bar, ...)")
    for a in ("imv", "hpv"):
        p.add_argument(f"--{a}-kp", type=float, default=None, help=f"{a.upper()} proportional gain (unit/bar)")
        p.add_argument(f"--{a}-ki", type=float, default=None, help=f"{a.upper()} integral gain (unit/(bar s))")
        p.add_argument(f"--{a}-kd", type=float, default=None, help=f"{a.upper()} derivative gain (unit s/bar)")
    p.add_argument("--design-lambda-s", type=float, default=None,
                   help="design the PI gains by lambda tuning on the linearization at the start point")
    p.add_argument("--save-dt-s", type=float, default=2e-3)
    p.add_argument("--out", default="cyclerail-closed-loop")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=cmd_closed_loop)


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
    return operating.operating_point(**kw)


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
        o = dataclasses.replace(o, pump_lag_s=a.pump_lag_ms * 1e-3)
    return control.ControlOptions(imv_actuator=a.imv_actuator, mv=o)


def cmd_linearize(a) -> int:
    import numpy as np

    from cyclerail import linearize as L

    ps = _load(a)
    op = _op(a, a.op)
    opts = _opts(a, ps)
    out = Path(a.out)
    hpv = bool(ps.params.structure.hpv_enabled)
    inputs = (("imv", "hpv") if hpv else ("imv",)) if a.inputs is None else tuple(
        s.strip() for s in a.inputs.split(",") if s.strip())
    if "hpv" in inputs and not hpv:  # before the stationary solve
        from cyclerail.parameters import ParameterError

        raise ParameterError("--inputs hpv: the set has no HPV; add --set structure.hpv_enabled=true")
    if a.target_bar is not None:
        a.trim_input = a.trim_input or ("hpv" if hpv else "imv")
        op, st = L.trim(ps, op, a.target_bar, input=a.trim_input, opts=opts)
        print(f"trimmed {a.trim_input} to {float(op.hpv_voltage if a.trim_input == 'hpv' else op.imv_current):.6g} "
              f"for {a.target_bar:g} bar")
    else:
        st = L.stationary_point(ps, op, opts)
    lin = L.linearize(ps, op, stationary=st, inputs=inputs, opts=opts)
    paths = lin.save(out)
    print(f"stationary point of {lin.point} (that rail pressure: the solver's initial guess): rail "
          f"{lin.y0['p_rail_bar']:.2f} bar, pump flow {lin.y0['pump_flow_g_s']:.3f} g/s")
    print(f"states: {', '.join(f'{n} ({u})' for n, u in zip(lin.state_names, lin.state_units))}")
    print("poles (1/s): " + ", ".join(f"{z.real:.5g}{z.imag:+.4g}j" for z in lin.poles))
    w = np.logspace(-1, 4, 400)
    for i, u in zip(lin.input_names, lin.input_units):
        print(f"DC gain rail pressure / {i}: {lin.dc_gain(i):.5g} bar/{u}; pump flow / {i}: "
              f"{lin.dc_gain(i, 'pump_flow_g_s'):.5g} g/s/{u}")
        paths.append(L.plot_bode([lin], out / f"bode_{i}.png", inp=i, w=w,
                                 title=f"{L.INPUTS[i]} → rail pressure, {lin.point}"))
    for p in paths:
        print(f"wrote {p}")
    return 0


def _checked_span(a, scen) -> float:
    """The scenario's span (s), with ``--save-dt-s`` checked against it."""
    from cyclerail.parameters import ParameterError

    span = float(scen.time[-1] - scen.time[0])
    if not (1e-4 <= a.save_dt_s <= span):
        raise ParameterError(f"--save-dt-s: in [1e-4, {span:g}] s (the scenario's span), got {a.save_dt_s!r}")
    return span


def cmd_closed_loop(a) -> int:
    from cyclerail import control
    from cyclerail import linearize as L
    from cyclerail.parameters import ParameterError

    ps = _load(a)
    opts = _opts(a, ps)
    imv_col = "imv_voltage_V" if opts.imv_actuator == "voltage" else "imv_current_A"
    imv_cmd = a.imv_current_A * (float(ps.params.imv.resistance) if opts.imv_actuator == "voltage" else 1.0)
    op = _op(a)
    ctrl = control.default_controller(a.mode, opts.imv_actuator)
    if a.mode in ("hpv", "both"):  # the checks that need no stationary point come before it (~25 s to compile)
        control._need_hpv(ps.params, f"--mode {a.mode}")
    idle = [f"--{n}-{k}" for n in ("imv", "hpv") if a.mode not in (n, "both") for k in ("kp", "ki", "kd")
            if getattr(a, f"{n}_{k}") is not None]
    if idle:
        raise ParameterError(f"{', '.join(idle)}: gains of a controller that --mode {a.mode} does not run "
                             f"(modes: imv, hpv, both; open runs none)")

    def spec_scenario(spec):
        return control.scenario_from_spec(spec, speed_rpm=a.speed_rpm, imv_cmd=imv_cmd,
                                          injection_time_ms=a.injection_time_ms, hpv_voltage_V=a.hpv_voltage_V,
                                          fuel_temperature_C=a.fuel_temperature_C, imv_column=imv_col)

    scen = control.read_scenario_csv(a.scenario_csv) if a.scenario_csv else (
        spec_scenario(a.scenario) if a.scenario else None)
    if scen is not None:
        span = _checked_span(a, scen)
    st = L.stationary_point(ps, op, opts)
    if scen is None:
        p_st = float(st.rail_pressure_bar)
        scen = spec_scenario(f"p0:0:{p_st:.6g},step:0.2:{1.1 * p_st:.6g},end:2")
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
            g = L.design_pi(lin, name, a.design_lambda_s)
            ctrl = control.eqx.tree_at(lambda c: (getattr(c, name).kp_per_bar, getattr(c, name).ki_per_bar_s), ctrl,
                                       (control.jnp.asarray(g["kp_per_bar"]), control.jnp.asarray(g["ki_per_bar_s"])))
            print(f"designed {name}: kp {g['kp_per_bar']:.4g}, ki {g['ki_per_bar_s']:.4g} (DC gain "
                  f"{g['dc_gain_bar_per_unit']:.4g} bar/unit, tau {g['time_constant_s']:.4g} s)")
    for name in ("imv", "hpv"):
        for k, f in (("kp", "kp_per_bar"), ("ki", "ki_per_bar_s"), ("kd", "kd_s_per_bar")):
            v = getattr(a, f"{name}_{k}")
            if v is not None:
                ctrl = control.eqx.tree_at(lambda c: getattr(getattr(c, name), f), ctrl, control.jnp.asarray(v))
    plant0 = control.plant_state_from_stationary(ps, st.state, imv_cmd, opts)
    res = control.simulate_closed_loop(ps, ctrl, scen, plant0, opts=opts,
                                       n_save=int(round(span / a.save_dt_s)) + 1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [res.to_csv(out / "closed_loop.csv")]
    mpath = out / "metrics.csv"
    with open(mpath, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(res.metrics[0]) if res.metrics else ["t_start_s"])
        w.writeheader()
        w.writerows(res.metrics)
    paths.append(mpath)
    from cyclerail.simulation import strict_json

    (out / "summary.json").write_text(strict_json({"mode": res.mode, "cost_bar2_s": res.cost_bar2_s,
                                                   "steps": res.steps, "metrics": res.metrics,
                                                   "parameters": ps.name, **res.meta}))
    paths.append(out / "summary.json")
    if not a.no_plots:
        paths.append(control.plot_closed_loop(res, out, title=f"mode {a.mode}, {a.speed_rpm:g} rpm, start at the "
                                                               f"stationary {float(st.rail_pressure_bar):.1f} bar"))
    print(control.metrics_table(res.metrics))
    print(f"cost ∫e² dt = {res.cost_bar2_s:.4g} bar²·s, {res.steps} solver steps")
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    from cyclerail.cli import main

    sys.exit(main())
