"""Gradient calibration of the stationary model against the measured test-cell points (issue 5).

    cyclerail calibrate --data ../shared/data/stationary_points_train.csv --model mean-value --out fit.toml

What is fitted (:data:`FIT_PARAMS`, :data:`IMV_GRID_A`) — the parameters the thesis could not
measure, each meaning the same thing at every operating point (no per-point factor):

- the IMV effective area versus current (thesis 2.5.3, Fig. 2.3): a table on the fixed current
  grid :data:`IMV_GRID_A` (every measured current is a node), parametrised monotone by
  :func:`cyclerail.kernels.imv.monotone_table_from_increments` (``table[k+1]/table[k] =
  exp(−softplus(raw_k))``: every real vector is a valid non-increasing, positive table); the
  value at 0 A is ``imv.max_effective_area`` (no data there, kept);
- injector: nozzle effective area and opening/closing delays (paper (15), thesis (2.43));
- pilot leakage law: pilot (control-valve) effective area and its close delay;
- injector static leakage coefficient; plunger radial clearance (thesis (2.33)–(2.41));
- low-pressure system: air-bleed and venturi diameters (thesis 2.5), relief-valve preload and
  spring rate (the LP pressure level before the IMV and its rise with the relief flow, thesis
  (2.9)), gear-pump displacement (2.7) (with the relief flow it sets how the LP pressure varies
  with speed).

Bounds by reparametrisation: a scalar ``θ = lo + (hi − lo)·sigmoid(u)`` (``"lin"``) or
``θ = exp(log lo + (log hi − log lo)·sigmoid(u))`` (``"log"``), the optimizer works on ``u``.

Loss: the mean over points of the squared, uncertainty-scaled errors of the rail pressure and of
the four measured flows (:data:`SIGMA`, stated measurement uncertainties), plus the priors below
(divided by the same number of points, so the sum is a negative log posterior per point). Two
phases:

1. *equation error* (rail held at the measured pressure, the mean-value stationary solve of LP1,
   LP2 and line only): the rail's net inflow ``r`` (g/s) is turned into the pressure error it
   implies to first order, ``δp = p·r/(½(ṁ_inj + ṁ_pilot) + ṁ_static + ṁ_leak)`` (the injector
   flows grow with √p, the leakages with p) — well defined for any parameters, so it brings a
   far-off start (the reference set xpi_default puts most points above 5000 bar) into range;
2. *output error*: the free-rail stationary solve (``cyclerail.stationary``), the predicted rail
   pressure against the measured one — what the goals are stated in. Gradients by implicit
   differentiation of the root (optimistix).

Priors (regularisers, no per-point factor):

- *IMV smoothness* (:func:`imv_smoothness_penalty`, weight ``imv_smoothness``, default
  :data:`IMV_SMOOTHNESS_DEFAULT`): the IMV table has one free node per measured current, and a
  node supported by 2–3 points can swing when they are few (cross-validation). A spool valve's
  port closes smoothly with the coil force, so ``ln A(I)`` has a slowly varying slope: the prior
  treats the slope ``s = d ln A/dI`` as a random walk in current (the cubic-smoothing-spline
  prior), so the slope change ``Δs_k`` at node ``k`` between the two adjacent intervals has the
  variance ``q·m_k``, ``m_k`` = half the sum of the two intervals (node spacing normalisation:
  0.06 A intervals are not allowed the same slope change as 0.25 A ones), and
  ``q = σ_s²/ΔI`` with :data:`IMV_SLOPE_SIGMA` = 2 /A the 1σ change of the slope across the
  measured current range ``ΔI`` = 0.85–1.67 A (the unregularised fit's slopes run from −1.9 to
  −3.2 /A over it, the base set's first guess from −1.9 to −7 /A).
  ``R = Σ Δs_k²/(q·m_k)`` (= ∫(d²ln A/dI²)² dI / q discretised); it is zero for a table linear
  in current in ``ln A``. Only nodes with measured currents on both sides count (0.95–1.61 A):
  outside the data the table keeps its base shape (the fully open end at 0 A and the closure
  towards 2.2 A are real features, not a smooth continuation). ``imv_smoothness`` multiplies
  ``R``: 1 is the prior as stated against the stated measurement uncertainties; the fit's χ²
  per point (~60 for 5 targets) shows the model error is ~3.5× those uncertainties, so weights
  of 10–100 put the prior on the footing of the residuals' actual spread (a tempered
  likelihood). Measured (linear leakage, 200 + 600 steps, 5-fold CV, 2026-12-12): weight 0
  (off) training rail max/median 12.8 %/6.2 %, CV 29/31 solved, median 9.8 %, max 33.7 %;
  weight 30: training 14.4 %/6.3 %, CV 31/31 solved, median 9.4 %, max 27.4 % (case 22; the
  CV max is set by the speed dependence the model lacks, not by the IMV curve).
- *scalars toward the base* (weight ``scalar_prior``, default 0, :func:`scalar_prior_penalty`):
  ``ln θ`` of a ``"log"`` parameter ~ N(ln θ_base, ln 2²) (the base values are representative
  estimates, within a factor 2), a ``"lin"`` one ~ N(θ_base, (¼ of its bound range)²); not the
  (2.42) leakage coefficients.

Optimizer: optax Adam (learning rate ``lr``, cosine decay per phase). A step after which a root
find diverges is retaken at half the size; when even 1/1000 of it fails in the equation-error
phase, the output-error phase starts from the last parameters that solved (a warning on
stderr); in the output-error phase the fit then stops at the last parameters with a solvable
loss (``stopped_early`` of the result, a warning on stderr). Checkpoints (``.ckpt.eqx`` + ``.ckpt.json`` next to the output)
every ``checkpoint_every`` steps; ``resume=True`` restarts from the last one. The written TOML has ``base = "xpi_default"`` and every fitted key with its
provenance (data file, date, model, final loss).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime
import hashlib
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from cyclerail import meanvalue as mv
from cyclerail import stationary as st
from cyclerail.cycle import BAR
from cyclerail.kernels import imv as imv_kernel
from cyclerail.kernels import smooth
from cyclerail.operating import read_points_csv
from cyclerail.parameters import leakage_sidecar  # NAME.leakage.json next to a TOML (re-exported)
from cyclerail.simulation import strong_float64
from cyclerail.units import UNITS

__all__ = ["FIT_PARAMS", "IMV_GRID_A", "SIGMA", "IMV_SMOOTHNESS_DEFAULT", "IMV_SLOPE_SIGMA", "imv_smoothness_penalty",
           "scalar_prior_penalty", "implied_rail_pressure", "scaled_imv_op", "Calibration", "CalibrationData", "load_data", "calibrate",
           "cross_validate", "predict", "errors_table", "write_toml", "report_plots"]

# currents of the fitted IMV table (A): every measured current is a node
IMV_GRID_A = (0.0, 0.6, 0.85, 0.95, 1.05, 1.15, 1.25, 1.35, 1.45, 1.55, 1.61, 1.67, 1.8, 2.2)

# IMV smoothness prior (module docstring): 1 sigma change of d ln A/dI (1/A) across the measured currents
IMV_SLOPE_SIGMA = 2.0
IMV_SMOOTHNESS_DEFAULT = 0.0  # weight of the prior (0: off); see the module docstring
# nodes whose curvature is penalised: a measured current on both sides (0.95 ... 1.61 A)
_MEASURED_A = (0.85, 1.67)


def imv_smoothness_penalty(imv_raw, grid=IMV_GRID_A, sigma=IMV_SLOPE_SIGMA, measured=_MEASURED_A):
    """The IMV smoothness prior ``R = Σ_k Δs_k²/(q·m_k)`` (module docstring) of the increments
    ``imv_raw`` of :func:`cyclerail.kernels.imv.monotone_table_from_increments` on ``grid`` (A):
    ``s_j = (ln a_{j+1} − ln a_j)/h_j`` the slope of ln area on interval ``j``, ``Δs_k = s_k −
    s_{k−1}``, ``m_k = (h_{k−1} + h_k)/2``, ``q = sigma²/(measured[1] − measured[0])``, summed over
    the interior nodes with both neighbours inside ``measured`` (``Δs²`` in 1/A², ``q·m`` in
    1/A³·A: dimensionless)."""
    g = np.asarray(grid, dtype=float)
    h = np.diff(g)
    lo, hi = measured
    tol = 1e-9
    nodes = [k for k in range(1, len(g) - 1) if g[k - 1] >= lo - tol and g[k + 1] <= hi + tol]
    if not nodes:
        return jnp.zeros(())
    q = sigma ** 2 / (hi - lo)
    dy = -smooth.softplus(jnp.asarray(imv_raw), 1.0)  # ln a_{j+1} - ln a_j, as imv.monotone_table_from_increments
    s = dy / jnp.asarray(h)
    k = np.asarray(nodes)
    ds = s[k] - s[k - 1]
    m = 0.5 * (h[k - 1] + h[k])
    return jnp.sum(ds ** 2 / (q * jnp.asarray(m)))


# fitted scalar parameters: key -> (lower, upper, "lin"|"log") in file units (inside the schema ranges,
# narrowed to the physically plausible band of shared/README.md where it gives one)
FIT_PARAMS: dict[str, tuple[float, float, str]] = {
    "injector.nozzle_effective_area_mm2": (0.10, 0.45, "log"),
    "injector.delay_open_ms": (0.0, 1.0, "lin"),
    "injector.delay_close_ms": (0.0, 1.0, "lin"),
    "injector.ramp_open_ms": (0.01, 1.0, "log"),
    "injector.ramp_close_ms": (0.01, 2.0, "log"),
    "injector.pilot_effective_area_mm2": (0.002, 0.08, "log"),
    "injector.pilot_close_delay_ms": (0.0, 2.0, "lin"),
    "injector.pilot_ramp_ms": (0.01, 2.0, "log"),
    "injector.static_leakage_coefficient_mg_per_s_per_bar": (1e-5, 0.01, "log"),
    "leakage.clearance_um": (0.5, 5.0, "log"),
    "air_bleed.diameter_mm": (0.3, 1.2, "log"),
    "venturi.diameter_mm": (0.05, 1.0, "log"),
    "relief.preload_N": (12.0, 50.0, "lin"),
    "relief.spring_rate_N_per_mm": (0.5, 100.0, "log"),
    "lpp.displacement_cm3_per_rev": (2.0, 12.0, "log"),
}

# stated measurement uncertainties (1 sigma): absolute + relative part.
# - rail pressure: set by the test-cell controller (1500/1900/2200 bar), sensor + control ~1 %;
# - injected flow and pilot leakage: beakers on scales over timed runs (thesis 2.5.3, App. C),
#   ~0.05 g/s resolution; pilot from the sixth beaker, hence its larger relative part;
# - total flow and total return: measured in a *separate* run (shared/README). Their difference
#   should equal the injected flow (total = IMV + air bleed, return = pilot + static + HPP leakage
#   + air bleed + venturi, and at a stationary point IMV = venturi + leakage + injected + pilot +
#   static); in the training file it differs from the injected flow of the other run by -55 ... +9 %
#   (median -11 %, the 27 points with > 1 g/s injected; e.g. case 41: 57.95 - 15.20 = 42.75 against
#   47.49 g/s), so these two are given 5 %.
SIGMA = {
    "rail_pressure_bar": (5.0, 0.01),
    "total_injected_flow_g_s": (0.05, 0.01),
    "pilot_leakage_flow_g_s": (0.03, 0.04),
    "total_return_flow_g_s": (0.2, 0.05),
    "total_flow_g_s": (0.2, 0.05),
}
TARGETS = tuple(SIGMA)
FLOW_TARGETS = TARGETS[1:]


def _si(key: str) -> float:
    unit = key.split(".", 1)[1]
    for u in sorted(UNITS, key=len, reverse=True):
        if unit.endswith("_" + u) or unit == u:
            return UNITS[u][0]
    return 1.0


def _getter(key: str):
    sec, k = key.split(".", 1)
    from cyclerail.parameters.schema import SCHEMA

    f = next(f for f in SCHEMA[sec] if f.key == k)
    return lambda P: getattr(getattr(P, sec), f.name)


@dataclass(frozen=True)
class CalibrationData:
    """Measured points: batched operating points (``rail_pressure`` = the measured one) and
    targets/uncertainties (file units), one row per point."""

    ops: object
    rows: list
    targets: dict  # name -> (n,) np.ndarray
    sigma: dict  # name -> (n,) np.ndarray
    path: str

    @property
    def n(self) -> int:
        return len(self.rows)

    def subset(self, idx) -> "CalibrationData":
        idx = np.asarray(idx)
        return CalibrationData(jax.tree.map(lambda a: a[idx], self.ops), [self.rows[i] for i in idx],
                               {k: v[idx] for k, v in self.targets.items()},
                               {k: v[idx] for k, v in self.sigma.items()}, self.path)


MAX_MEASURED_FLOW_G_S = 1000.0  # a sanity bound on measured flows (the training table: 0.01-58 g/s)


def load_data(path) -> CalibrationData:
    """Read a measured table (columns of ``stationary_points_train.csv``)."""
    ops, rows = read_points_csv(path, required=("injection_time_ms", "rail_pressure_bar"))  # (a target too)
    missing = [k for k in TARGETS if k not in rows[0]]
    if missing:
        from cyclerail.parameters import ParameterError

        raise ParameterError(f"{path}: calibration needs the measured columns {missing}")
    def measured(i, k):  # (a clear error for an empty or non-numeric target cell, not a ValueError)
        from cyclerail.parameters import ParameterError

        try:
            v = float(rows[i][k])
        except ValueError:
            raise ParameterError(f"{path}: row {i + 1}: {k} must be a measured number, got {rows[i][k]!r} "
                                 f"(calibration needs every target in every row)") from None
        if not np.isfinite(v):
            raise ParameterError(f"{path}: row {i + 1}: {k} must be finite, got {rows[i][k]!r}")
        if k.endswith("_g_s") and not 0.0 <= v <= MAX_MEASURED_FLOW_G_S:
            raise ParameterError(f"{path}: row {i + 1}: {k}: a measured flow in [0, {MAX_MEASURED_FLOW_G_S:g}] g/s, "
                                 f"got {rows[i][k]!r}")
        return v

    targets = {k: np.array([measured(i, k) for i in range(len(rows))]) for k in TARGETS}
    sigma = {k: SIGMA[k][0] + SIGMA[k][1] * np.abs(targets[k]) for k in TARGETS}
    return CalibrationData(ops, rows, targets, sigma, str(path))


class Calibration:
    """The fitted parametrisation around a base parameter set.

    ``theta`` (a dict of unconstrained arrays: one per :data:`FIT_PARAMS` key, ``imv_raw`` for the
    IMV table increments) ↔ SI parameter pytree (:meth:`params`) ↔ file-unit values
    (:meth:`values`).
    """

    def __init__(self, base, fit_keys=tuple(FIT_PARAMS), leakage: str = "physical", icv_chamber: str = "vapor",
                 imv_smoothness: float = IMV_SMOOTHNESS_DEFAULT, scalar_prior: float = 0.0):
        cur = list(base.values["imv.table_current_A"])
        area = list(base.values["imv.table_effective_area_mm2"])
        grid = list(IMV_GRID_A)
        a_max = float(base.values["imv.max_effective_area_mm2"])
        new_area = np.interp(grid, cur, area)
        new_area = np.minimum.accumulate(np.clip(new_area, 1e-3, a_max))
        new_area[0] = a_max
        self.base_set = base.replace({"imv.table_current_A": grid, "imv.table_effective_area_mm2": list(new_area)},
                                     source="calibration grid (fitting/calibrate.py IMV_GRID_A)")
        self.leakage = leakage
        self.icv_chamber = icv_chamber  # MeanValueOptions.icv_chamber of the fitted model
        self.fit_keys = tuple(k for k in fit_keys if not (leakage == "linear" and k == "leakage.clearance_um"))
        self.a_max_si = a_max * 1e-6
        self.base = self.base_set.params
        self._lin0 = getattr(base, "linear_leakage", None)
        self.base_name = base.name  # the set as given (write_toml's base), before the IMV grid edit
        # prior weights (module docstring); 0 leaves the term out of the loss. They do not enter
        # the compiled physics: copies made by with_priors share it (the token below)
        self._physics = object()
        self.imv_smoothness = float(imv_smoothness)
        self.scalar_prior = float(scalar_prior)
        if self.imv_smoothness < 0 or self.scalar_prior < 0:
            raise ValueError(f"imv_smoothness and scalar_prior: prior weights >= 0, got "
                             f"{self.imv_smoothness!r} and {self.scalar_prior!r}")

    def with_priors(self, imv_smoothness=None, scalar_prior=None) -> "Calibration":
        """A copy with other prior weights (``None``: keep)."""
        c = copy.copy(self)
        if imv_smoothness is not None:
            c.imv_smoothness = float(imv_smoothness)
        if scalar_prior is not None:
            c.scalar_prior = float(scalar_prior)
        return c

    def penalty(self, theta):
        """The weighted priors (module docstring), to be divided by the number of points."""
        out = jnp.zeros(())
        if self.imv_smoothness > 0:
            out = out + self.imv_smoothness * imv_smoothness_penalty(theta["imv_raw"])
        if self.scalar_prior > 0:
            out = out + self.scalar_prior * scalar_prior_penalty(self, theta)
        return out

    # ---- parametrisation
    def start_value(self, k: str) -> float:
        """The base set's value of ``k`` (file units), moved just inside its bounds: where
        :meth:`theta0` starts and the scalar prior is centred."""
        lo, hi, _ = FIT_PARAMS[k]
        return min(max(float(self.base_set.values[k]), lo + 1e-3 * (hi - lo)), hi - 1e-3 * (hi - lo))

    def theta0(self) -> dict:
        th = {}
        for k in self.fit_keys:
            lo, hi, kind = FIT_PARAMS[k]
            v = self.start_value(k)
            s = (math.log(v / lo) / math.log(hi / lo)) if kind == "log" else (v - lo) / (hi - lo)
            th[k] = jnp.asarray(np.float64(math.log(s / (1 - s))))
        area = np.asarray(self.base_set.values["imv.table_effective_area_mm2"], dtype=float)
        step = np.clip(-np.log(area[1:] / area[:-1]), 1e-3, 30.0)  # softplus(raw) = step
        th["imv_raw"] = jnp.asarray(np.log(np.expm1(step)).astype(np.float64))
        if self.leakage == "linear":
            # start from the base set's own (2.42) coefficients when it carries them (a fitted set)
            d = self._lin0 if self._lin0 is not None else mv.LinearLeakage().as_dict()
            th["lin"] = jnp.asarray(np.array([d["a1_g_s_per_A"], 1e3 * d["a2_g_s_per_rpm"], 1e3 * d["a3_g_s_per_bar"],
                                              d["a4_g_s"]], dtype=np.float64))
        return th

    def linear_leakage(self, theta):
        """Coefficients of the thesis' linear leakage (2.42) for ``theta`` (``leakage="linear"``)."""
        if self.leakage != "linear":
            return None
        u = theta["lin"]
        return mv.LinearLeakage(u[0], 1e-3 * u[1], 1e-3 * u[2], u[3])

    @property
    def options(self):
        return mv.MeanValueOptions(leakage=self.leakage, icv_chamber=self.icv_chamber)

    def scalar(self, k, u):
        lo, hi, kind = FIT_PARAMS[k]
        s = jax.nn.sigmoid(u)
        v = jnp.exp(math.log(lo) + (math.log(hi) - math.log(lo)) * s) if kind == "log" else lo + (hi - lo) * s
        return jnp.clip(v, lo, hi)  # (exp/log rounding at a saturated sigmoid)

    def params(self, theta):
        """SI parameter pytree for ``theta``."""
        P = self.base
        for k in self.fit_keys:
            P = eqx.tree_at(_getter(k), P, self.scalar(k, theta[k]) * _si(k))
        table = imv_kernel.monotone_table_from_increments(self.a_max_si, theta["imv_raw"])
        return eqx.tree_at(lambda q: q.imv.table_effective_area, P, table)

    def values(self, theta) -> dict:
        """Fitted values in file units (``{'section.key': value}``)."""
        out = {k: float(self.scalar(k, theta[k])) for k in self.fit_keys}
        table = np.asarray(imv_kernel.monotone_table_from_increments(self.a_max_si, theta["imv_raw"])) * 1e6
        out["imv.table_current_A"] = list(IMV_GRID_A)
        out["imv.table_effective_area_mm2"] = [float(f"{a:.6g}") for a in table]
        out["imv.table_effective_area_mm2"][0] = float(self.base_set.values["imv.max_effective_area_mm2"])
        return out

    def parameter_set(self, theta, source="calibrated"):
        """The fitted set (concrete ``theta``). It carries the fitted (2.42) coefficients of a
        linear-leakage fit and none after a physical one (not the base set's)."""
        vals = self.values(theta)
        lin = self.linear_leakage(theta)
        return dataclasses.replace(self.base_set.replace(vals, source=source),
                                   linear_leakage=None if lin is None else {**lin.as_dict(), "source": source})


def scalar_prior_penalty(cal: Calibration, theta):
    """``Σ ((z − z_base)/σ)²`` over the fitted scalars: ``z = ln θ``, ``σ = ln 2`` (``"log"``
    parameters); ``z = θ``, ``σ`` = ¼ of the bound range (``"lin"``). ``z_base``: the start
    value (the base set's, moved inside the bounds)."""
    out = jnp.zeros(())
    for k in cal.fit_keys:
        lo, hi, kind = FIT_PARAMS[k]
        v0 = cal.start_value(k)
        v = cal.scalar(k, theta[k])
        if kind == "log":
            out = out + ((jnp.log(v) - jnp.log(v0)) / math.log(2.0)) ** 2
        else:
            out = out + ((v - v0) / (0.25 * (hi - lo))) ** 2
    return out


# --------------------------------------------------------------------------------------------
# loss
# --------------------------------------------------------------------------------------------
def implied_rail_pressure(p_meas_bar, balance_g_s, fl: dict):
    """The rail pressure (bar) that a net rail inflow ``balance_g_s`` at the held pressure
    ``p_meas_bar`` implies to first order (module docstring, phase 1): ``p·(1 + r/s)`` with
    ``s = ½(ṁ_inj + ṁ_pilot) + ṁ_static + ṁ_leak`` (g/s; the injector flows grow with √p, the
    leakages with p). Arrays of numpy or jax; ``fl``: flows (g/s) by the names of
    :func:`cyclerail.stationary.flows_from_evaluation`."""
    sens = 0.5 * (fl["injected"] + fl["pilot"]) + fl["static_leakage"] + fl["hpp_leakage"] + 1e-3
    return p_meas_bar * (1.0 + balance_g_s / sens)


def scaled_imv_op(P, op, scale):
    """``op`` with its IMV commanded by area: ``scale`` × the area the curve of ``P`` gives at the
    point's current (:func:`cyclerail.cycle.imv_effective_area`, differentiable in the table). The
    per-point input map of the space-mapping calibration (:mod:`cyclerail.fitting.cycle_calibration`):
    not a parameter of the fitted set, which keeps one curve for all points. Works on one point or
    a batch (leading axis)."""
    from cyclerail import cycle

    area = cycle.imv_effective_area(P, op)
    frac = jnp.asarray(scale) * area / P.imv.max_effective_area
    return eqx.tree_at(lambda o: (o.imv_by_area, o.imv_area_fraction), op, (jnp.ones_like(frac), frac))


def _point_errors(P, op, tgt, sig, fixed, opts, lin, imv_scale):
    """Scaled errors of one point (dict name -> scalar) and diagnostics. ``imv_scale``: see
    :func:`scaled_imv_op` (1: the IMV as the point commands it)."""
    op = scaled_imv_op(P, op, imv_scale)
    x, e, code, steps, resid = st.mean_value_stationary_core(P, op, None, opts=opts, fixed_rail=fixed, lin=lin,
                                                             linear=lin is not None)
    fl = st.flows_from_evaluation(e)
    r_rail = st._balances(e)["p_rail"]  # g/s (fixed rail: the equation error; free rail: ~0)
    p_meas = op.rail_pressure / BAR
    p_free = e["p_rail"] / BAR
    p_pred = jnp.where(fixed > 0.5, implied_rail_pressure(p_meas, r_rail, fl), p_free)
    err = {"rail_pressure_bar": (p_pred - tgt["rail_pressure_bar"]) / sig["rail_pressure_bar"]}
    for k in FLOW_TARGETS:
        err[k] = (fl[k] - tgt[k]) / sig[k]
    ok = (code == 0) & (resid < 1e-4) & jnp.isfinite(p_pred)
    pred = {"rail_pressure_bar": p_pred, **{k: fl[k] for k in FLOW_TARGETS}}
    return err, ok, pred, steps


def make_loss(cal: Calibration, opts: mv.MeanValueOptions | None = None):
    """``loss(theta, ops, targets, sigma, weights, fixed, imv_scale=None) -> (loss, aux)``: the weighted mean over
    points of the sum of squared scaled errors, plus the priors of ``cal``
    (:meth:`Calibration.penalty` divided by the number of points, in ``aux["penalty"]``; left out
    when their weights are 0); points whose solve failed get weight 0 (counted in
    ``aux["n_failed"]``). ``fixed`` (traced 0/1, scalar or per point): equation error (phase 1) or
    output error (phase 2). In phase 2 a point whose free-rail solve failed at the previous step is
    taken with its equation error at the next one (so it keeps pulling the parameters back into
    the range where it has a stationary point). ``imv_scale`` (per point, optional): each point's
    IMV area is that factor times the curve's (:func:`scaled_imv_op`, space mapping; None: 1)."""
    data_loss = _data_loss(cal, opts)

    def loss(theta, ops, targets, sigma, weights, fixed, imv_scale=None):
        val, aux = data_loss(theta, ops, targets, sigma, weights, fixed, imv_scale)
        if _has_priors(cal):  # static: weight 0 is the data loss alone
            pen = cal.penalty(theta) / _n_points(weights)
            aux = {**aux, "penalty": pen}
            val = val + pen
        return val, aux

    return loss


def _has_priors(cal: Calibration) -> bool:
    return cal.imv_smoothness > 0 or cal.scalar_prior > 0


def _n_points(weights):
    return jnp.maximum(jnp.sum(weights), 1.0)


def _data_loss(cal: Calibration, opts: mv.MeanValueOptions | None = None):
    """The data part of :func:`make_loss` (no priors): what :func:`value_and_grad_fn` compiles."""
    o = st._mv_options(opts if opts is not None else cal.options)

    def loss(theta, ops, targets, sigma, weights, fixed, imv_scale=None):
        P = cal.params(theta)
        lin = cal.linear_leakage(theta)
        fx = jnp.broadcast_to(jnp.asarray(fixed, dtype=jnp.float64), weights.shape)
        c = jnp.broadcast_to(jnp.asarray(1.0 if imv_scale is None else imv_scale, dtype=jnp.float64), weights.shape)
        err, ok, pred, steps = jax.vmap(lambda op, t, s, f, c_: _point_errors(P, op, t, s, f, o, lin, c_))(
            ops, targets, sigma, fx, c)
        per = sum(jnp.where(ok, v, 0.0) ** 2 for v in err.values())
        w = weights * ok
        val = jnp.sum(w * per) / _n_points(weights)
        aux = dict(per_point=per, ok=ok, pred=pred, n_failed=jnp.sum(weights * (1 - ok)), steps=steps)
        return val, aux

    return loss


_VG_CACHE: dict = {}


def value_and_grad_fn(cal: Calibration, opts=None, fast_compile: bool = False):
    """The jit-compiled ``value_and_grad`` of :func:`make_loss` (one compilation per calibration
    setup and batch size; data, weights and the phase are traced arguments). ``fast_compile``:
    XLA optimization level 0 (:data:`cyclerail.stationary.FAST_COMPILE`): ~40 % less compile
    time, ~2–3× slower steps — for short runs (tests).

    The returned function takes ``imv_scale`` (per-point IMV area factors of the space-mapped
    surrogate, :func:`scaled_imv_op`) as an optional keyword; without it every factor is 1, so
    the plain and the space-mapped calibration share one compiled program.

    The priors (:meth:`Calibration.penalty`) are added outside that program, by a small compiled
    function of ``theta`` alone: a calibration and its copies with other prior weights
    (:meth:`Calibration.with_priors`, e.g. a sweep of the weights) share the compiled physics."""
    key = (cal._physics, opts, fast_compile)
    if key not in _VG_CACHE:
        jitted = jax.jit(jax.value_and_grad(_data_loss(cal, opts), has_aux=True),
                         compiler_options=st.FAST_COMPILE if fast_compile else None)

        def data_vg(theta, ops, targets, sigma, weights, fixed, imv_scale=None):
            # every float argument strongly typed float64: a weakly typed array (e.g. the
            # `jnp.where(…, 0.0, …)` of the failed-point mask) would compile the program again
            # (measured: a second 27-s compilation at the first output-error step)
            s = jnp.ones(jnp.shape(weights)) if imv_scale is None else imv_scale
            return jitted(*strong_float64((theta, ops, targets, sigma, weights, fixed)), imv_scale=strong_float64(s))

        _VG_CACHE[key] = data_vg
    data_vg = _VG_CACHE[key]
    if not _has_priors(cal):
        return data_vg
    pkey = (cal._physics, "priors", cal.imv_smoothness, cal.scalar_prior)
    if pkey not in _VG_CACHE:
        _VG_CACHE[pkey] = jax.jit(jax.value_and_grad(cal.penalty))
    pen_vg = _VG_CACHE[pkey]

    def vg(theta, ops, targets, sigma, weights, fixed, imv_scale=None):
        (val, aux), g = data_vg(theta, ops, targets, sigma, weights, fixed, imv_scale)
        n = _n_points(weights)
        pen, gp = pen_vg(theta)
        return (val + pen / n, {**aux, "penalty": pen / n}), jax.tree.map(lambda a, b: a + b / n, g, gp)

    return vg


def _arrays(data: CalibrationData):
    return ({k: jnp.asarray(v) for k, v in data.targets.items()}, {k: jnp.asarray(v) for k, v in data.sigma.items()})


# --------------------------------------------------------------------------------------------
# the optimization
# --------------------------------------------------------------------------------------------
@dataclass
class CalibrationResult:
    theta: dict
    parameter_set: object
    loss_history: list
    final_loss: float
    phase_steps: tuple
    wall_s: float
    n_points: int
    data_path: str
    model: str = "mean-value"
    linear_leakage: object = None  # mv.LinearLeakage when the (2.42) leakage was fitted
    leakage: str = "physical"
    final_penalty: float = 0.0  # the priors' part of final_loss (the data part: final_loss - final_penalty)
    imv_smoothness: float = 0.0
    scalar_prior: float = 0.0
    stopped_early: int | None = None  # steps taken when the fit stopped at the edge of solvability
    base: str | None = None  # name (built-in) or path of the base set the fit started from (write_toml's base)
    fit_keys: tuple | None = None  # the scalars this fit moved (Calibration.fit_keys; None: every FIT_PARAMS key)


def _progress(step, total, loss, phase, t0, extra=""):
    width = 30
    done = int(width * step / max(total, 1))
    bar = "#" * done + "." * (width - done)
    sys.stdout.write(f"\r  [{bar}] step {step}/{total} phase {phase} loss {loss:10.4g}  {time.perf_counter() - t0:6.1f} s{extra}")
    sys.stdout.flush()


@contextlib.contextmanager
def _quiet_callback_log():
    """JAX logs every exception raised in a host callback with its traceback before re-raising
    it (logger ``jax._src.callback``). In the fit a diverged root find raises there by design
    (equinox's checks, lineax's non-finite-input check) and the backtracking below handles it,
    so those tracebacks — dozens per backtracked step — are kept off the terminal; the exception
    itself still propagates."""
    log = logging.getLogger("jax._src.callback")
    old = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(old)


def _run_record(cal, data, tg, sg, w, steps, lr, opts, theta, imv_scale, theta_start) -> dict:
    """What a checkpoint must match for ``resume`` to continue the same fit: the settings, the
    parameter layout and a digest of the data, weights and start (JSON-able)."""
    return {"steps": [int(n) for n in steps], "lr": float(lr), "base": cal.base_set.name, "leakage": cal.leakage,
            "icv_chamber": cal.icv_chamber, "fit_keys": list(cal.fit_keys), "imv_smoothness": cal.imv_smoothness,
            "scalar_prior": cal.scalar_prior, "options": repr(opts), "points": int(data.n),
            "layout": {k: list(np.shape(v)) for k, v in sorted(theta.items())},
            "inputs_sha256": digest(data.ops, tg, sg, w, imv_scale, theta, cal.base)}  # theta: the start


def digest(*trees) -> str:
    """A short SHA-256 of the numbers in ``trees`` (their leaves as float64, in pytree order): the
    same inputs give the same digest in any process."""
    h = hashlib.sha256()
    for a in jax.tree.leaves(trees):
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return h.hexdigest()[:16]


def check_resume(path, was, now: dict) -> None:
    """Raise ParameterError unless the run record ``was`` of checkpoint ``path`` equals ``now``."""
    if was != now:
        from cyclerail.parameters import ParameterError

        diff = (["(a checkpoint written before runs were recorded)"] if was is None else
                [f"{k} {was.get(k)!r} there, {v!r} now" for k, v in now.items() if was.get(k) != v])
        raise ParameterError(f"--resume: the checkpoint {path} is of another fit: {'; '.join(diff)}. Run with the "
                             f"same settings, or without --resume (or another --checkpoint) to start this one")


def calibrate(data: CalibrationData, base=None, *, steps=(150, 250), lr=0.05, weights=None,
              checkpoint: str | Path | None = None, checkpoint_every: int = 25, resume: bool = False,
              progress: bool = True, opts=None, cal: Calibration | None = None, fast_compile: bool = False,
              stop_after: int | None = None, imv_smoothness: float | None = None,
              scalar_prior: float | None = None, theta_start: dict | None = None,
              imv_scale=None, keep_best: bool = False) -> CalibrationResult:
    """Fit :data:`FIT_PARAMS` and the IMV curve to ``data`` (mean-value stationary model).

    ``steps = (phase-1 steps, phase-2 steps)`` (see module docstring); ``weights``: per-point
    0/1 (cross-validation folds); ``checkpoint``: path prefix for checkpoints, ``resume``:
    restart from it; ``stop_after``: stop after this many steps of this call (an interrupted
    run, for tests of ``resume``); ``imv_smoothness``, ``scalar_prior``: prior weights (module
    docstring; ``None``: those of ``cal``, default :data:`IMV_SMOOTHNESS_DEFAULT` and 0);
    ``theta_start``: start here instead of at ``cal.theta0()`` (a warm start that keeps the
    compiled loss of ``cal``); ``imv_scale``: per-point IMV area factors of the space-mapped
    surrogate (:func:`make_loss`, :mod:`cyclerail.fitting.cycle_calibration`); ``keep_best``: end at
    the output-error step with the fewest failed free-rail solves and, among those, the lowest
    loss (steps that took a point's equation error do not count), not at the last step (for short
    warm-started fits whose loss jumps when a point's free-rail solve fails).
    """
    from cyclerail.parameters import load

    base = load("xpi_default") if base is None else base
    cal = Calibration(base) if cal is None else cal
    if imv_smoothness is not None or scalar_prior is not None:
        cal = cal.with_priors(imv_smoothness, scalar_prior)
    vg = value_and_grad_fn(cal, opts, fast_compile)
    tg, sg = _arrays(data)
    w = jnp.ones((data.n,)) if weights is None else jnp.asarray(weights, dtype=jnp.float64)
    total = int(sum(steps))
    theta = cal.theta0() if theta_start is None else jax.tree.map(jnp.asarray, theta_start)
    kw = {} if imv_scale is None else {"imv_scale": jnp.asarray(imv_scale, dtype=jnp.float64)}

    def schedule(n):
        return optax.cosine_decay_schedule(lr, max(n, 1), alpha=0.05)

    opts_ = [optax.adam(schedule(n)) for n in steps]
    state = opts_[0].init(theta)
    history, k0 = [], 0
    failed0 = np.zeros(data.n)
    ck = None if checkpoint is None else Path(checkpoint)
    run = _run_record(cal, data, tg, sg, w, steps, lr, opts, theta, imv_scale, theta_start)
    if resume and ck is not None and not Path(str(ck) + ".ckpt.json").exists():
        print(f"  no checkpoint {ck}.ckpt.json to resume from: starting at step 0", file=sys.stderr)
    if resume and ck is not None and Path(str(ck) + ".ckpt.json").exists():
        meta = json.loads(Path(str(ck) + ".ckpt.json").read_text())
        check_resume(f"{ck}.ckpt.json", meta.get("run"), run)
        k0 = int(meta["step"])
        ph = 0 if k0 < steps[0] else 1
        tmpl = (theta, opts_[ph].init(theta))
        theta, state = eqx.tree_deserialise_leaves(str(ck) + ".ckpt.eqx", tmpl)
        history = meta["history"]
        failed0 = np.asarray(meta.get("failed", np.zeros(data.n)), dtype=float)
        if progress:
            print(f"  resuming from step {k0} ({ck}.ckpt.*)")
    t0 = time.perf_counter()
    failed = jnp.asarray(failed0)
    end = total if stop_after is None else min(total, k0 + stop_after)
    scale, prev, used = 1.0, None, 1.0  # used: the step scale of the last update taken
    stopped_early = None
    best = None  # ((n_failed, loss), theta, step) of the best output-error step (keep_best)
    k = k0
    while k < end:
        ph = 0 if k < steps[0] else 1
        if k == steps[0] and (prev is None or prev[2] < k):
            state = opts_[1].init(theta)
        fixed = jnp.ones((data.n,)) if ph == 0 else failed
        try:
            try:
                with _quiet_callback_log():
                    (val, aux), g = jax.block_until_ready(vg(theta, data.ops, tg, sg, w, fixed, **kw))
            except Exception:  # noqa: BLE001 - lineax refuses a non-finite Jacobian at a diverged root
                if ph == 0:
                    raise
                # a free-rail solve ended on a non-finite state and the implicit-gradient linear
                # solve failed: take this step with every point's equation error (rail held)
                fixed = jnp.ones((data.n,))
                with _quiet_callback_log():
                    (val, aux), g = jax.block_until_ready(vg(theta, data.ops, tg, sg, w, fixed, **kw))
        except Exception as exc:  # noqa: BLE001
            # the last update led to parameters where a root find diverged: go back to the
            # previous parameters and take the step again at half the size (backtracking)
            if prev is not None and scale < 1e-3 and ph == 1:
                # output-error phase: even a tiny step fails (the parameters sit at the edge of the
                # region where every point's solve works): stop at the last evaluated parameters
                theta, state, k = prev
                history = [h for h in history if h[0] <= k]
                stopped_early = k + 1
                print(f"\n  warning: step {k + 2}: the stationary solve fails at every step size; stopping the fit "
                      f"after step {k + 1} of {total} (the last parameters with a solvable loss)", file=sys.stderr)
                break
            if prev is not None and scale < 1e-3 and ph == 0 and steps[1] > 0:
                # equation-error phase: only a warm start for the output-error phase; when even a
                # tiny step fails there, begin the output-error phase from the last parameters
                # that solved (its own solves and backtracking take over)
                theta, state, k_last = prev
                history = [h for h in history if h[0] <= k_last]
                print(f"\n  warning: step {k_last + 2}: the equation-error solve fails at every step size; "
                      f"starting the output-error phase from step {k_last + 1}'s parameters", file=sys.stderr)
                # (the loop head re-initialises the optimizer for phase 2; failed is all 0 after
                # phase-1 steps, which hold every rail)
                k, scale, prev = steps[0], 1.0, None
                continue
            if prev is None or scale < 1e-3:
                raise RuntimeError(f"calibration step {k + 1}: the stationary solve failed at the current "
                                   f"parameters and backtracking did not help ({type(exc).__name__})") from exc
            theta, state, k = prev
            scale = 0.5 * used  # half the step that failed (not of the scale restored after a success)
            if progress:
                print(f"\n  step {k + 1}: a root find diverged at the updated parameters; step size x{scale:g}")
            history = [h for h in history if h[0] < k]
            continue
        failed = jnp.where(fixed > 0.5, 0.0, 1.0 - aux["ok"])
        if keep_best and ph == 1 and float(jnp.sum(fixed)) == 0:
            key = (float(aux["n_failed"]), float(val))  # fewest failed free-rail solves, then the lowest loss
            if best is None or key < best[0]:
                best = (key, theta, k)
        prev = (theta, state, k)
        upd, state = opts_[ph].update(g, state, theta)
        theta = optax.apply_updates(theta, jax.tree.map(lambda u: scale * u, upd))
        used, scale = scale, min(1.0, 2.0 * scale)
        history.append([k, ph + 1, float(val), float(aux["n_failed"])])
        if progress:
            _progress(k + 1, total, float(val), ph + 1, t0, f", {int(aux['n_failed'])} failed" if aux["n_failed"] else "")
        if ck is not None and ((k + 1) % checkpoint_every == 0 or k + 1 == end):
            # both files through temporary names, the step count last: a run killed while writing
            # leaves the previous checkpoint whole (weights and step count of one step)
            ck.parent.mkdir(parents=True, exist_ok=True)
            eqx.tree_serialise_leaves(str(ck) + ".ckpt.eqx.tmp", (theta, state))
            Path(str(ck) + ".ckpt.json.tmp").write_text(json.dumps({"step": k + 1, "history": history,
                                                                    "failed": np.asarray(failed).tolist(), "run": run}))
            os.replace(str(ck) + ".ckpt.eqx.tmp", str(ck) + ".ckpt.eqx")
            os.replace(str(ck) + ".ckpt.json.tmp", str(ck) + ".ckpt.json")
        k += 1
    if keep_best and best is not None:
        theta = best[1]
        if progress:
            print(f"\n  ending at step {best[2] + 1}'s parameters (loss {best[0][1]:.4g}, {int(best[0][0])} failed; "
                  f"keep_best)", end="")
    try:
        with _quiet_callback_log():
            (val, aux), _ = jax.block_until_ready(vg(theta, data.ops, tg, sg, w, jnp.zeros((data.n,)), **kw))
        final = float(val)
        final_pen = float(aux.get("penalty", 0.0))
    except Exception:  # noqa: BLE001 (see above): report the last step's loss (keep_best: that step's)
        final = (best[0][1] if keep_best and best is not None else float(history[-1][2]) if history
                 else float("nan"))
        final_pen = float(cal.penalty(theta)) / max(float(jnp.sum(w)), 1.0)
    if progress:
        print()
    ps = cal.parameter_set(theta, source="calibrated")
    return CalibrationResult(theta, ps, history, final, tuple(steps), time.perf_counter() - t0, int(np.sum(np.asarray(w))),
                             data.path, linear_leakage=cal.linear_leakage(theta), leakage=cal.leakage,
                             final_penalty=final_pen, imv_smoothness=cal.imv_smoothness, scalar_prior=cal.scalar_prior,
                             stopped_early=stopped_early, base=cal.base_name, fit_keys=cal.fit_keys)


# --------------------------------------------------------------------------------------------
# predictions, errors, cross-validation
# --------------------------------------------------------------------------------------------
def predict(ps, data: CalibrationData, opts=None, linear_leakage=None) -> dict:
    """Free-rail stationary predictions (file units) at the points of ``data``, plus status.

    Default leakage: the linear fit (2.42) when ``linear_leakage`` is given or the set carries
    its coefficients (``ps.linear_leakage``), else the physical one."""
    if linear_leakage is not None or (opts is None and mv.preferred_leakage(ps) == "linear"):
        opts = dataclasses.replace(opts or mv.MeanValueOptions(), leakage="linear")
    res = st.mean_value_stationary(ps, data.ops, opts=opts, linear_leakage=linear_leakage)
    out = {"rail_pressure_bar": np.asarray(res.rail_pressure_Pa) / BAR}
    for k in FLOW_TARGETS:
        out[k] = np.asarray(res.flows[k])
    out["status"] = list(res.status)
    return out


def errors_table(pred: dict, data: CalibrationData) -> dict:
    """Relative errors (%) per point and their max/median per quantity."""
    out = {}
    for k in TARGETS:
        m = data.targets[k]
        rel = 100 * (pred[k] - m) / np.maximum(np.abs(m), 1e-9)
        ok = np.isfinite(rel)  # a point without a stationary point has NaN predictions (has_estimate)
        out[k] = dict(rel_percent=rel, abs=pred[k] - m, n_solved=int(ok.sum()),
                      max_abs_percent=float(np.max(np.abs(rel[ok]))) if ok.any() else float("nan"),
                      median_abs_percent=float(np.median(np.abs(rel[ok]))) if ok.any() else float("nan"))
    return out


def folds(n: int, k: int = 5, seed: int = 0) -> list[np.ndarray]:
    """Deterministic k-fold split of ``range(n)`` (shuffled with ``seed``)."""
    idx = np.random.default_rng(seed).permutation(n)
    return [np.sort(idx[i::k]) for i in range(k)]


def cross_validate(data: CalibrationData, base=None, *, k: int = 5, steps=(150, 250), lr=0.05, progress=True,
                   opts=None, cal=None, fast_compile: bool = False, imv_smoothness: float | None = None,
                   scalar_prior: float | None = None) -> dict:
    """k-fold cross-validation: fit on (k−1)/k of the points, predict the held-out fold (free-rail
    stationary solve with the fold's parameters; priors as in :func:`calibrate`). Returns the
    held-out predictions (file units, every point once, with the solver status) and the fold
    index of each point."""
    from cyclerail.parameters import load

    base = load("xpi_default") if base is None else base
    cal = Calibration(base) if cal is None else cal
    if imv_smoothness is not None or scalar_prior is not None:
        cal = cal.with_priors(imv_smoothness, scalar_prior)
    pred = {kk: np.full(data.n, np.nan) for kk in TARGETS}
    status = [""] * data.n
    fold_of = np.zeros(data.n, dtype=int)
    for f, test in enumerate(folds(data.n, k)):
        train = np.setdiff1d(np.arange(data.n), test)
        if progress:
            print(f"  fold {f + 1}/{k}: held out cases {[data.rows[i].get('case', i) for i in test]}")
        # the held-out points are not solved during the fit at all (not merely weighted 0): their
        # root finds may diverge at parameters fitted without them, and must not stop the fit
        r = calibrate(data.subset(train), base, steps=steps, lr=lr, progress=progress, opts=opts, cal=cal,
                      fast_compile=fast_compile)
        p = predict(r.parameter_set, data.subset(test), opts if opts is not None else cal.options, r.linear_leakage)
        for kk in TARGETS:
            pred[kk][test] = p[kk]
        for j, i in enumerate(test):
            status[i] = p["status"][j]
        fold_of[test] = f
    pred["status"] = status
    return dict(pred=pred, fold=fold_of)


# --------------------------------------------------------------------------------------------
# output: TOML with provenance, plots
# --------------------------------------------------------------------------------------------
def base_reference(base: str, out) -> str:
    """How a written set names its ``base``: a built-in set by its name; a parameter file by its
    path relative to the output's folder (the loader resolves it from there), absolute where no
    relative path exists. Anything else (an edited set held only in memory) cannot be referenced:
    an error, because the fitted keys alone on top of another set would not reproduce the fit."""
    import os

    from cyclerail.parameters import ParameterError, builtin_names

    base = str(base)
    if base in builtin_names():
        return base
    target = Path(base).resolve()
    if not target.is_file():
        raise ParameterError(f"write_toml: the fit's base set {base!r} is neither a built-in set nor a parameter "
                             f"file, so the written keys could not be put back on it; save the base first "
                             f"(ParameterSet.save) and calibrate from that file, or pass base_name=")
    if target == Path(out).resolve():
        raise ParameterError(f"the output {out} is the base set the fit starts from: it would name itself as its "
                             f"base (a cycle) and the base's values would be lost; write the fit to another file")
    if target.suffix != ".toml":  # the loader takes a relative base without .toml for a built-in name
        return target.as_posix()
    try:
        return Path(os.path.relpath(target, Path(out).resolve().parent)).as_posix()
    except ValueError:
        return target.as_posix()


def write_toml(res: CalibrationResult, path, cal: Calibration | None = None, base_name: str | None = None,
               extra_comment: str = "") -> Path:
    """Parameter-set TOML: ``base = ...`` plus every fitted key, each with its provenance.

    ``base_name``: the set the fitted keys go on top of; default the fit's own base (``res.base``,
    :func:`base_reference`), so the file reproduces the fit. Before 2026-12-21 the default was
    always ``xpi_default``, which silently dropped the values of any other ``--base``."""
    base_name = base_reference(res.base or "xpi_default", path) if base_name is None else base_name
    ps = res.parameter_set
    when = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    keys = list(FIT_PARAMS) + ["imv.table_current_A", "imv.table_effective_area_mm2"]
    how = ("fitting/cycle_calibration.py (cycle model, space mapping on the mean-value model)" if res.model == "cycle"
           else f"fitting/calibrate.py ({res.model} stationary model)")
    src = (f"calibrated by {how} to {Path(res.data_path).name} "
           f"({res.n_points} points), {when}, final loss {res.final_loss:.4g}")
    lines = [f"# cyclerail parameter set: calibrated {res.model} model, HPP leakage "
             + ("thesis (2.42) linear fit (coefficients in " + leakage_sidecar(path).name + ")"
                if res.linear_leakage is not None else "physical (2.33)-(2.41)"),
             f"# fitted to {res.data_path} ({Path(res.data_path).resolve()}) by cyclerail {_version()}",
             f"# date {when}; optimizer optax Adam, steps (equation-error, output-error) = {res.phase_steps}",
             f"# final loss (mean over points of the squared uncertainty-scaled errors) = {res.final_loss:.6g}"
             + (f" (incl. priors {res.final_penalty:.4g}: IMV smoothness weight {res.imv_smoothness:g}, "
                f"scalar prior weight {res.scalar_prior:g})" if res.imv_smoothness or res.scalar_prior else ""),
             "# uncertainties (1 sigma, abs + rel): " + ", ".join(f"{k} {a:g}+{100 * r:g}%" for k, (a, r) in SIGMA.items())]
    if extra_comment:
        lines += [f"# {ln}" for ln in extra_comment.splitlines()]
    lines += ["", f'base = "{base_name}"']
    by_sec: dict = {}
    for k in keys:
        sec, kk = k.split(".", 1)
        by_sec.setdefault(sec, []).append((kk, ps.values[k]))

    def fmt(v):
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        return repr(float(f"{float(v):.6g}"))

    fitted = set(FIT_PARAMS if res.fit_keys is None else res.fit_keys)
    for sec, items in by_sec.items():
        lines.append(f"\n[{sec}]")
        for kk, v in items:
            k = f"{sec}.{kk}"
            if k in FIT_PARAMS and k not in fitted:
                why = (": the linear leakage law (2.42) of this calibration does not read it (fitting/calibrate.py "
                       "leaves it out under --leakage linear)" if k == "leakage.clearance_um" and res.leakage == "linear"
                       else " by this calibration")
                s = "the base set's value, not fitted" + why
            elif kk.startswith("table_current"):
                s = "calibration grid: every measured current is a node (fitting/calibrate.py IMV_GRID_A)"
            else:
                s = src
            lines.append(f'{kk} = {{ value = {fmt(v)}, source = "{s}" }}')
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    side = leakage_sidecar(path)
    if res.linear_leakage is None:
        # a physical refit over an earlier linear one: the old coefficients would load with it
        side.unlink(missing_ok=True)
    else:
        side.write_text(json.dumps({"model": "linear fit, thesis (2.42): leak [g/s] = a1*I [A] + a2*N [rpm] + "
                                             "a3*p_line [bar] + a4", "source": src,
                                    **res.linear_leakage.as_dict()}, indent=2) + "\n")
    return path


def _version() -> str:
    from cyclerail import __version__

    return __version__


def read_leakage_sidecar(toml_path):
    """:class:`~cyclerail.meanvalue.LinearLeakage` from the sidecar of ``toml_path``, or None."""
    from cyclerail.parameters import read_linear_leakage

    d = read_linear_leakage(toml_path)
    return None if d is None else mv.LinearLeakage.from_dict(d)


def report_plots(data: CalibrationData, pred: dict, out_dir, cv: dict | None = None, title: str = "") -> list[Path]:
    """PNGs: measured vs predicted per case (like thesis Fig. 3.8), parity plot, CV parity."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cases = [r.get("case", str(i + 1)) for i, r in enumerate(data.rows)]
    x = np.arange(data.n)
    paths = []
    labels = {"rail_pressure_bar": "rail pressure (bar)", "total_injected_flow_g_s": "injected (g/s)",
              "pilot_leakage_flow_g_s": "pilot leakage (g/s)", "total_return_flow_g_s": "total return (g/s)",
              "total_flow_g_s": "total flow (g/s)"}
    fig, axs = plt.subplots(len(TARGETS), 1, figsize=(11, 12), sharex=True)
    for ax, k in zip(axs, TARGETS):
        ax.plot(x, data.targets[k], "o", ms=5, label="measured")
        ax.plot(x, pred[k], "x", ms=6, label="predicted (calibrated)")
        if cv is not None:
            ax.plot(x, cv["pred"][k], "+", ms=7, label="5-fold CV (held out)")
        ax.set_ylabel(labels[k], fontsize=8)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, ncol=3)
    axs[0].set_title(f"Measured vs predicted per case (cf. thesis Fig. 3.8){title}", fontsize=9)
    axs[-1].set_xticks(x)
    axs[-1].set_xticklabels(cases, fontsize=7)
    axs[-1].set_xlabel("case (stationary_points_train.csv)")
    fig.tight_layout()
    fig.savefig(out / "calibration_cases.png", dpi=110)
    plt.close(fig)
    paths.append(out / "calibration_cases.png")

    for name, src in (("calibration_parity.png", pred), ("calibration_cv_parity.png", cv["pred"] if cv else None)):
        if src is None:
            continue
        fig, axs = plt.subplots(1, len(TARGETS), figsize=(17, 3.8))
        for ax, k in zip(axs, TARGETS):
            m, p = data.targets[k], src[k]
            lo, hi = float(np.nanmin([m.min(), np.nanmin(p)])), float(np.nanmax([m.max(), np.nanmax(p)]))
            ax.plot([lo, hi], [lo, hi], "k-", lw=0.8)
            tol = 0.05 if k == "rail_pressure_bar" else 0.03
            ax.plot([lo, hi], [lo * (1 - tol), hi * (1 - tol)], "k:", lw=0.6)
            ax.plot([lo, hi], [lo * (1 + tol), hi * (1 + tol)], "k:", lw=0.6)
            ax.plot(m, p, "o", ms=4)
            ax.set_xlabel(f"measured {labels[k]}", fontsize=8)
            ax.set_ylabel("predicted", fontsize=8)
            ax.grid(alpha=0.3)
        fig.suptitle(("Parity, calibrated set on its training points" if src is pred else
                      "Parity, 5-fold cross-validation: every point predicted by a fit without it")
                     + f" (dotted: ±5 % / ±3 %){title}", fontsize=9)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        paths.append(out / name)
    return paths
