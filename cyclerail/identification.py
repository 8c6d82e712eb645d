"""Identification experiments on the nonlinear simulators, checked against the linearization
(paper section 4, equations (16)–(18), Figs 9–11).

The experiment: hold a stationary point, drive one actuator (HPV voltage or IMV current) with a
pseudo-random binary sequence (PRBS: a maximum-length sequence, ``scipy.signal.max_len_seq``)
around its stationary value, record the rail pressure, and estimate the frequency response
spectrally (the paper's "spectral estimation method" instead of a parametric fit):

- (16)–(17): ``|G(ω)|`` in dB from the auto spectra, ``10·log10(S_y/S_x)`` (S: power spectral
  densities, ``scipy.signal.welch``), and the complex H1 estimate ``S_xy/S_x``
  (``scipy.signal.csd``) for the phase;
- (18): the coherence ``Γ² = |S_yx|²/(S_y S_x)`` (``scipy.signal.coherence``): close to 1 where
  the output is explained linearly by the input, lower where nonlinearity, pump ripple (cycle
  model) or missing excitation (the PRBS spectrum has zeros at multiples of 1/T_bit) dominate.

Welch segments: one PRBS period each, the first period discarded (transient), a boxcar window
(default: the periodic PRBS then has no leakage, the estimate is exact for a linear system at its
periodic steady state) or any scipy window.

Simulators:

- mean-value model (:func:`identify_mean_value`): the plant of :mod:`cyclerail.control` in
  open loop (``Controller`` mode ``"open"``), started exactly at the stationary point of
  :func:`cyclerail.linearize.stationary_point`;
- cycle model (:func:`identify_cycle`): :func:`cyclerail.cycle_inputs.simulate_cycle_inputs`
  (time-varying inputs, rail free) with a lead-in at constant input until the pump is periodic
  and the rail settled; slow (~15 wall-s per simulated s), so short experiments only (slow lane).

:func:`paper_figures` reproduces the set-up of paper Figs 9–10 (HPV → rail pressure at 250 and
650 bar, 800 rpm) and Fig. 11 (IMV → pump flow / rail pressure).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from cyclerail import control, linearize
from cyclerail.operating import OperatingPoint
from cyclerail.parameters import ParameterError

__all__ = ["prbs", "prbs_rows", "spectral_estimate", "IdentificationResult", "identify_mean_value", "identify_cycle",
           "plot_identification", "paper_figures"]


def prbs(order: int, bit_time_s: float, amplitude: float, periods: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Maximum-length PRBS (``scipy.signal.max_len_seq``, 2^order − 1 bits per period), values
    ±``amplitude``. Returns (bit start times (s), bit values), ``periods`` periods."""
    from scipy.signal import max_len_seq

    if not (3 <= order <= 16):
        raise ParameterError(f"prbs order: in [3, 16], got {order!r}")
    if not (bit_time_s > 0 and amplitude > 0 and periods >= 1):
        raise ParameterError("prbs: bit_time_s > 0, amplitude > 0, periods >= 1 needed")
    seq = max_len_seq(order)[0].astype(float)
    vals = np.tile(amplitude * (2.0 * seq - 1.0), periods)
    return np.arange(vals.size) * bit_time_s, vals


def prbs_rows(bits_t: np.ndarray, bits_v: np.ndarray, t_end: float, ramp_s: float, lead_s: float = 0.0):
    """Piecewise-linear rows (time, value) of a PRBS: value 0 during ``lead_s``, then the bits,
    each change a ramp of ``ramp_s`` (so the model inputs stay continuous, as
    :mod:`cyclerail.inputs` requires); the bit values apply from ``lead_s + bits_t``."""
    t, v = [0.0], [0.0]
    cur = 0.0
    for tb, vb in zip(bits_t + lead_s, bits_v):
        if vb != cur:
            if tb > t[-1] + 1e-12:
                t.append(tb)
                v.append(cur)
            t.append(tb + ramp_s)
            v.append(vb)
            cur = vb
    t.append(max(t_end, t[-1] + ramp_s))
    v.append(cur)
    return np.asarray(t), np.asarray(v)


def spectral_estimate(x, y, fs: float, nperseg: int, window="boxcar", noverlap: int | None = 0) -> dict:
    """Frequency response estimate from input ``x`` to output ``y`` sampled at ``fs`` (Hz):
    paper (16)–(18) with ``scipy.signal.welch``, ``csd``, ``coherence`` (means removed).

    Returns ``w`` (rad/s, without DC), ``mag_db`` (17) ``= 10·log10(S_y/S_x)``, ``G`` (H1
    ``S_xy/S_x``, complex), ``phase_deg`` (of H1, unwrapped), ``coherence`` (18), ``Sxx``, ``Syy``.
    """
    from scipy import signal

    x = np.asarray(x, dtype=float) - np.mean(x)
    y = np.asarray(y, dtype=float) - np.mean(y)
    kw = dict(fs=fs, nperseg=nperseg, window=window, noverlap=noverlap, detrend="constant")
    f, sxx = signal.welch(x, **kw)
    _, syy = signal.welch(y, **kw)
    _, sxy = signal.csd(x, y, **kw)
    _, coh = signal.coherence(x, y, **kw)
    k = f > 0
    G = sxy[k] / sxx[k]
    with np.errstate(divide="ignore", invalid="ignore"):
        mag = 10.0 * np.log10(syy[k] / sxx[k])
    return {"w": 2 * np.pi * f[k], "mag_db": mag, "G": G, "phase_deg": np.degrees(np.unwrap(np.angle(G))),
            "coherence": coh[k], "Sxx": sxx[k], "Syy": syy[k]}


@dataclass
class IdentificationResult:
    """Spectral estimate of one experiment and the linearized model at the same point.

    ``estimate``: :func:`spectral_estimate` dict; ``linear``: :class:`cyclerail.linearize.LinearModel`;
    ``input``/``output``; ``time_s``, ``u``, ``y``: the recorded deviations (input unit, bar);
    ``model``: ``"mean-value"`` or ``"cycle"``.
    """

    estimate: dict
    linear: linearize.LinearModel
    input: str
    output: str
    time_s: np.ndarray
    u: np.ndarray
    y: np.ndarray
    model: str
    meta: dict = field(default_factory=dict)

    def linear_mag_db(self) -> np.ndarray:
        return self.linear.bode(self.estimate["w"], self.input, self.output)[0]

    def compare(self, coherence_min: float = 0.9, w_max: float | None = None) -> dict:
        """|estimate − linearization| in dB where the coherence exceeds ``coherence_min`` (and
        ω ≤ ``w_max``): max, median, and the number of frequencies used."""
        est = self.estimate
        m = est["coherence"] > coherence_min
        if w_max is not None:
            m &= est["w"] <= w_max
        d = np.abs(est["mag_db"][m] - self.linear_mag_db()[m])
        return {"n": int(m.sum()), "max_db": float(np.max(d)) if d.size else float("nan"),
                "median_db": float(np.median(d)) if d.size else float("nan"),
                "w_range": (float(est["w"][m].min()), float(est["w"][m].max())) if d.size else (np.nan, np.nan)}


def _check_input(inp: str):
    if inp not in ("imv", "hpv"):
        raise ParameterError(f"identification input: 'imv' or 'hpv', got {inp!r}")


def _inputs(P) -> tuple:
    """Linearization inputs (both actuators where the HPV exists: one compiled Jacobian serves all)."""
    return ("imv", "hpv") if P.structure.hpv_enabled else ("imv",)


def identify_mean_value(params, op: OperatingPoint, *, input: str = "hpv", amplitude: float | None = None,
                        order: int = 8, bit_time_s: float = 4e-3, periods: int = 3, dt_s: float = 1e-3,
                        ramp_s: float = 2e-4, opts: control.ControlOptions = control.ControlOptions(),
                        stationary=None, window="boxcar", n_save: int | None = None,
                        pad_rows: int | None = None, linear: linearize.LinearModel | None = None
                        ) -> IdentificationResult:
    """PRBS experiment on the nonlinear mean-value plant around the stationary point at ``op``.

    ``input``: ``"hpv"`` (voltage, V; default amplitude 0.02 V) or ``"imv"`` (the IMV command;
    default 0.005 A or 0.02 V). The first PRBS period is discarded; Welch segments of one period.
    ``n_save``: saved points of the run (default from ``dt_s``; give the same value to several
    runs to share one compilation; ``linear``: the linearization at the point, if already made, with ``pad_rows`` as :func:`cyclerail.control.simulate_closed_loop`). Returns :class:`IdentificationResult`.
    """
    P = getattr(params, "params", params)
    _check_input(input)
    if input == "hpv":
        control._need_hpv(P, "identification input 'hpv'")
    st = linearize.stationary_point(params, op, opts) if stationary is None else stationary
    lin = linear if linear is not None else linearize.linearize(params, op, stationary=st, inputs=_inputs(P), opts=opts)
    if amplitude is None:
        amplitude = 0.02 if (input == "hpv" or opts.imv_actuator == "voltage") else 0.005
    bt, bv = prbs(order, bit_time_s, amplitude, periods)
    period_s = (2**order - 1) * bit_time_s
    t_end = periods * period_s
    tr, vr = prbs_rows(bt, bv, t_end, ramp_s)
    u_imv0 = linearize._u0(P, op, opts)["imv"]
    u_hpv0 = float(op.hpv_voltage)
    rows = []
    for t, v in zip(tr, vr):
        rows.append({"time_s": float(t), "rail_pressure_setpoint_bar": float(st.rail_pressure_bar),
                     "engine_speed_rpm": float(op.speed) * 60 / (2 * math.pi),
                     ("imv_voltage_V" if opts.imv_actuator == "voltage" else "imv_current_A"):
                         u_imv0 + (v if input == "imv" else 0.0),
                     "injection_time_ms": 1e3 * float(op.injection_time),
                     "fuel_temperature_C": float(op.fuel_temperature) - 273.15,
                     "hpv_voltage_V": u_hpv0 + (v if input == "hpv" else 0.0)})
    scen = control.scenario_from_rows(rows, where="PRBS scenario")
    plant0 = control.plant_state_from_stationary(params, st.state, u_imv0, opts)
    ctrl = control.default_controller("open", opts.imv_actuator)
    ns = int(round(t_end / dt_s)) + 1 if n_save is None else int(n_save)
    res = control.simulate_closed_loop(params, ctrl, scen, plant0, opts=opts, n_save=ns, pad_rows=pad_rows)
    t = res.time_s
    fs = 1.0 / (t[1] - t[0])
    u = res.traces[control.trace_names(opts.imv_actuator)[f"u_{input}"]] - (u_hpv0 if input == "hpv" else u_imv0)
    y = res.traces["p_rail_bar"] - float(st.rail_pressure_bar)
    keep = t >= period_s - 1e-9
    nper = int(round(period_s * fs))
    est = spectral_estimate(u[keep], y[keep], fs, nperseg=nper, window=window)
    return IdentificationResult(estimate=est, linear=lin, input=input, output="p_rail_bar", time_s=t, u=u, y=y,
                                model="mean-value", meta={"point": op.describe(), "amplitude": amplitude,
                                                          "bit_time_s": bit_time_s, "order": order,
                                                          "periods": periods, "steps": res.steps})


def identify_cycle(params, op: OperatingPoint, *, input: str = "hpv", amplitude: float | None = None, order: int = 6,
                   bit_time_s: float = 8e-3, periods: int = 2, lead_s: float = 0.3, save_dt_s: float = 1e-3,
                   ramp_s: float = 2e-4, opts: control.ControlOptions = control.ControlOptions(), stationary=None,
                   window: str | None = None, segments_per_period: int = 1, options=None,
                   baseline: bool = True) -> IdentificationResult:
    """PRBS experiment on the cycle model (:func:`cyclerail.cycle_inputs.simulate_cycle_inputs`),
    compared with the mean-value linearization at the same point.

    The run starts at the mean-value stationary rail pressure, holds the inputs for ``lead_s``
    (pump periodic, rail settled), then applies ``periods`` PRBS periods, of which the first is
    discarded. ``input``: ``"hpv"`` (V) or ``"imv"`` (current, A; the cycle model takes currents
    only). Slow: ~15 wall-s per simulated second, twice with ``baseline``.

    The rail pressure carries the engine-order ripple of the pump and the injectors (harmonics of
    the 720° cycle; ~33 bar standard deviation at 800 rpm, against ~5 bar of PRBS response).
    ``baseline=True`` (default) runs the same schedule a second time without the PRBS and
    subtracts it: the model is deterministic, so the difference is the response to the PRBS
    alone (the ripple and any slow drift cancel), estimated with a boxcar window over whole PRBS
    periods. Measured (2026-12-12, HPV PRBS 0.05 V, order 6, 8 ms bits, 800 rpm, ~393 bar): within
    0.4 dB (median 0.07 dB) and a few degrees of the mean-value linearization at 12–300 rad/s.
    Without it (``baseline=False``, the paper's plain experiment, Hann window), the ripple leaks
    into the PRBS bins near the engine orders (+4 to +21 dB there, median 5 dB over 12–150
    rad/s). With ``periods=2`` one period is kept, a single Welch segment, whose coherence (18)
    is 1 by construction in either mode, so it cannot flag such bins: use more ``periods`` (or
    ``segments_per_period`` > 1) for a meaningful coherence. ``periods`` must be ≥ 2 (the
    first period is discarded).
    """
    from cyclerail import inputs as cin
    from cyclerail.cycle_inputs import simulate_cycle_inputs

    P = getattr(params, "params", params)
    _check_input(input)
    if not (isinstance(periods, int) and periods >= 2):
        raise ParameterError(f"identify_cycle: periods must be an integer >= 2 (the first is discarded), got {periods!r}")
    if input == "hpv":
        control._need_hpv(P, "identification input 'hpv'")
    if opts.imv_actuator != "current":
        raise ParameterError("identify_cycle: the cycle model takes the IMV current (imv_actuator='current')")
    st = linearize.stationary_point(params, op, opts) if stationary is None else stationary
    lin = linearize.linearize(params, op, stationary=st, inputs=_inputs(P), opts=opts)
    if amplitude is None:
        amplitude = 0.05 if input == "hpv" else 0.01
    bt, bv = prbs(order, bit_time_s, amplitude, periods)
    period_s = (2**order - 1) * bit_time_s
    t_end = lead_s + periods * period_s
    tr, vr = prbs_rows(bt, bv, t_end, ramp_s, lead_s=lead_s)
    n = tr.size
    f = lambda v: jnp.asarray(np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy())  # noqa: E731
    base_i, base_v = float(op.imv_current), float(op.hpv_voltage)
    sched = cin.InputSchedule(time=jnp.asarray(tr), speed=f(op.speed),
                              imv_current=f(base_i + (vr if input == "imv" else 0.0)),
                              imv_area_fraction=f(0.0), injection_time=f(op.injection_time),
                              fuel_temperature=f(op.fuel_temperature), rail_pressure=f(st.rail_pressure_Pa),
                              hpv_voltage=f(base_v + (vr if input == "hpv" else 0.0)), imv_by_area=jnp.asarray(0.0))
    kw = {} if options is None else {"options": options}
    res = simulate_cycle_inputs(P, sched, save_dt_s=save_dt_s, rail_pressure_bar=float(st.rail_pressure_bar), **kw)
    t = res.time_s
    u = np.interp(t, tr, vr)
    y = res.pressures["p_rail"] - float(st.rail_pressure_bar)
    if baseline:  # the same run without the PRBS (same rows: same compiled program), subtracted
        still = dataclasses.replace(sched, imv_current=f(base_i), hpv_voltage=f(base_v))
        res0 = simulate_cycle_inputs(P, still, save_dt_s=save_dt_s, rail_pressure_bar=float(st.rail_pressure_bar),
                                     **kw)
        y = y - (res0.pressures["p_rail"] - float(st.rail_pressure_bar))
    if window is None:
        window = "boxcar" if baseline else "hann"
    keep = (t >= lead_s + period_s - 1e-9) & (t < lead_s + periods * period_s - 1e-9)
    fs = 1.0 / np.median(np.diff(t))
    nper = int(round(period_s * fs)) // segments_per_period
    est = spectral_estimate(u[keep], y[keep], fs, nperseg=nper, window=window,
                            noverlap=None if window != "boxcar" else 0)
    return IdentificationResult(estimate=est, linear=lin, input=input, output="p_rail_bar", time_s=t, u=u, y=y,
                                model="cycle", meta={"point": op.describe(), "amplitude": amplitude,
                                                     "bit_time_s": bit_time_s, "order": order, "periods": periods,
                                                     "lead_s": lead_s, "stats": res.stats, "baseline": baseline})


def plot_identification(results: list[IdentificationResult], path, title: str = "", w_max: float | None = None) -> Path:
    """Paper Figs 9–11: spectral estimates (dotted) over the Bode diagram of the linearized
    models (solid), with the coherence (18). Only the frequencies the PRBS excites are drawn
    (input spectrum above 1e-3 of its maximum), up to ``w_max`` (rad/s) if given."""
    models, ests = [], []
    for r in results:
        models.append(r.linear)
        e = r.estimate
        # frequencies the PRBS excites (its spectrum has zeros at multiples of 1/T_bit)
        m = e["Sxx"] > 1e-3 * np.max(e["Sxx"])
        if w_max is not None:
            m &= e["w"] <= w_max
        ests.append({k: (v[m] if isinstance(v, np.ndarray) and v.shape == m.shape else v) for k, v in e.items()}
                    | {"label": f"{r.model} model, {r.linear.y0['p_rail_bar']:.0f} bar"})
    w = np.logspace(np.log10(max(0.5, min(e["w"][0] for e in ests) / 2)),
                    np.log10(max(e["w"][-1] for e in ests)), 300)
    labels = [f"{r.linear.y0['p_rail_bar']:.0f} bar" for r in results]
    # one curve per linearization (both models' experiments at a point share it)
    first = {lab: i for i, lab in reversed(list(enumerate(labels)))}
    keep = sorted(first.values())
    models, labels = [models[i] for i in keep], [labels[i] for i in keep]
    if w_max is not None:
        w = w[w <= w_max]
    return linearize.plot_bode(models, path, inp=results[0].input, out=results[0].output, w=w, labels=labels,
                               title=title, estimates=ests)


def paper_figures(params, out_dir, *, speed_rpm: float = 800.0, pressures_bar=(250.0, 650.0), imv_current_A: float = 1.0,
                  injection_time_ms: float = 1.0, opts: control.ControlOptions = control.ControlOptions(),
                  order: int = 8, periods: int = 3, cycle: bool = False) -> dict:
    """The paper's frequency-domain validation set-up on the mean-value model (and the cycle
    model with ``cycle=True``): HPV → rail pressure at ``pressures_bar`` and ``speed_rpm`` (Figs
    9–10; HPV voltage trimmed to each pressure at constant IMV current), IMV → rail pressure at
    the same speed (Fig. 11 analogue; HPV shut at 24 V, 3 ms injections, IMV current trimmed to
    the last pressure). Writes ``fig9_10_hpv.png``, ``fig11_imv.png`` and returns the results."""
    from cyclerail import operating

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = operating.operating_point(speed_rpm=speed_rpm, imv_current_A=imv_current_A,
                                     injection_time_ms=injection_time_ms, hpv_voltage_V=1.0,
                                     rail_pressure_bar=pressures_bar[0])
    hpv_res = []
    for p in pressures_bar:
        o, st = linearize.trim(params, base, p, input="hpv", opts=opts)
        hpv_res.append(identify_mean_value(params, o, input="hpv", stationary=st, opts=opts, order=order, periods=periods))
        if cycle:
            hpv_res.append(identify_cycle(params, o, input="hpv", stationary=st, opts=opts))
    paths = [plot_identification(hpv_res, out / "fig9_10_hpv.png", w_max=1000.0,
                                 title=f"HPV voltage → rail pressure, {speed_rpm:g} rpm (paper Figs 9–10)")]
    b2 = dataclasses.replace(base, hpv_voltage=jnp.asarray(24.0), injection_time=jnp.asarray(3e-3),
                             imv_current=jnp.asarray(1.55))
    o, st = linearize.trim(params, b2, pressures_bar[-1], input="imv", opts=opts, bracket=(1.4, 1.8))
    imv_res = [identify_mean_value(params, o, input="imv", stationary=st, opts=opts, order=order, periods=periods)]
    paths.append(plot_identification(imv_res, out / "fig11_imv.png", w_max=1000.0,
                                     title=f"IMV current → rail pressure, {speed_rpm:g} rpm (cf. paper Fig. 11)"))
    return {"hpv": hpv_res, "imv": imv_res, "paths": paths}

