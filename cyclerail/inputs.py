"""Time-varying inputs: what the engine does to the fuel system over a long run (thesis 1.5, 2.6).

The thesis built its mean-value model for "cycles of tens of minutes". A run of either model can
take its inputs from a CSV table with the columns

==========================  ========  =============================================================
column                      unit      meaning
==========================  ========  =============================================================
``time_s``                  s         row time, strictly increasing (the run spans first … last row)
``engine_speed_rpm``        rpm       engine (= pump) speed (alias ``speed_rpm``)
``imv_current_A``           A         IMV current — or ``imv_area_percent`` (% of the max area)
``injection_time_ms``       ms        energising time of one injection
``fuel_temperature_C``      °C        optional; default 40 °C (or the reader's argument)
``rail_pressure_bar``       bar       optional; the fixed-rail boundary value / initial rail pressure
``hpv_voltage_V``           V         optional; HPV coil voltage (only with ``structure.hpv_enabled``)
==========================  ========  =============================================================

validated at the edge (:func:`read_inputs_csv`: every error names the file, the line and the
column, and gives the allowed range of :data:`cyclerail.operating.FIELDS`), converted to SI once,
and held in an :class:`InputSchedule` — a pytree of (n,) float64 arrays. ``schedule.at(t)`` returns
the :class:`~cyclerail.operating.OperatingPoint` at time ``t`` by *linear* interpolation between the
rows (``jnp.interp``, held constant outside the table), so the right-hand side of a model is C⁰
in t with kinks at the row times: pass ``schedule.time`` as ``step_ts`` to the step-size
controller (the mean-value driver does) and the steps land on them. Steps of the input are
written as two rows a short time apart (a steep ramp), which keeps the right-hand side
continuous.

Batches of schedules with the same number of rows (leading axis on every leaf) are ``vmap``-able.

:func:`drive_cycle_20min_rows` generates the synthetic 20-minute drive-like input shipped as
``cyclerail/data/drive_cycle_20min.csv`` (:func:`write_drive_cycle_csv` rewrites it; a test checks
the shipped file equals the generator's output).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cyclerail.operating import FIELDS, OperatingPoint
from cyclerail.parameters import ParameterError

__all__ = [
    "InputSchedule", "constant_schedule", "schedule_from_points", "read_inputs_csv", "stack_schedules",
    "drive_cycle_20min_rows", "write_drive_cycle_csv", "DRIVE_CYCLE_20MIN", "INPUT_COLUMNS",
]

DRIVE_CYCLE_20MIN = Path(__file__).parent / "data" / "drive_cycle_20min.csv"

# CSV column -> (OperatingPoint field / FIELDS key, factor to SI, offset to SI)
INPUT_COLUMNS: dict[str, tuple[str, float, float]] = {
    "engine_speed_rpm": ("speed", 2 * math.pi / 60, 0.0),
    "speed_rpm": ("speed", 2 * math.pi / 60, 0.0),
    "imv_current_A": ("imv_current", 1.0, 0.0),
    "imv_area_percent": ("imv_area", 0.01, 0.0),
    "injection_time_ms": ("injection_time", 1e-3, 0.0),
    "fuel_temperature_C": ("fuel_temperature", 1.0, 273.15),
    "rail_pressure_bar": ("rail_pressure", 1e5, 0.0),
    "hpv_voltage_V": ("hpv_voltage", 1.0, 0.0),
}

MAX_ROWS = 200_000


class InputSchedule(eqx.Module):
    """Piecewise-linear operating inputs over time (SI; every leaf (n,) or, batched, (B, n)).

    - ``time`` [s] row times, strictly increasing
    - ``speed`` [rad/s], ``imv_current`` [A], ``imv_area_fraction`` [-], ``injection_time`` [s],
      ``fuel_temperature`` [K], ``rail_pressure`` [Pa], ``hpv_voltage`` [V] at the rows
    - ``imv_by_area`` [0 or 1] scalar (per schedule): the IMV is commanded by area, not current
    """

    time: jax.Array
    speed: jax.Array
    imv_current: jax.Array
    imv_area_fraction: jax.Array
    injection_time: jax.Array
    fuel_temperature: jax.Array
    rail_pressure: jax.Array
    hpv_voltage: jax.Array
    imv_by_area: jax.Array

    @property
    def n_rows(self) -> int:
        return int(jnp.shape(self.time)[-1])

    @property
    def batch_shape(self) -> tuple:
        return tuple(jnp.shape(self.time)[:-1])

    @property
    def t0(self):
        return self.time[..., 0]

    @property
    def t1(self):
        return self.time[..., -1]

    def at(self, t) -> OperatingPoint:
        """The operating point at time ``t`` (s): linear interpolation between rows (thesis: none;
        a modelling choice), constant beyond the first/last row. Scalar ``t``, unbatched schedule
        (``vmap`` for batches)."""
        f = lambda v: jnp.interp(t, self.time, v)  # noqa: E731
        return OperatingPoint(
            speed=f(self.speed), imv_current=f(self.imv_current), imv_area_fraction=f(self.imv_area_fraction),
            imv_by_area=jnp.asarray(self.imv_by_area, dtype=jnp.float64), injection_time=f(self.injection_time),
            fuel_temperature=f(self.fuel_temperature), rail_pressure=f(self.rail_pressure),
            hpv_voltage=f(self.hpv_voltage),
        )

    def segment(self, t) -> "InputSchedule":
        """The two rows around time ``t`` (scalar ``t``, unbatched schedule; clamped to the first
        and last pair): :meth:`at` of the segment equals :meth:`at` of the whole schedule for
        every time between those two rows. A solver whose steps end at the row times
        (``step_ts``) evaluates its stages on the segment of the step's midpoint, so the step
        touches two rows, not the whole table (the mean-value model's :class:`Rodas3`)."""
        i = jnp.clip(jnp.searchsorted(self.time, t, side="right") - 1, 0, self.n_rows - 2)
        take = lambda v: jax.lax.dynamic_slice_in_dim(v, i, 2)  # noqa: E731
        return InputSchedule(time=take(self.time), imv_by_area=self.imv_by_area,
                             **{k: take(getattr(self, k)) for k in _CHANNELS})

    def first(self) -> OperatingPoint:
        """The operating point of the first row."""
        return self.at(self.time[0])

    def describe(self, i: int | None = None) -> str:
        s = self if i is None else jax.tree.map(lambda a: a[i], self)
        t = np.asarray(s.time)
        rpm = np.asarray(s.speed) * 60 / (2 * math.pi)
        return (f"time-varying inputs: {t.size} rows, {t[0]:.4g} … {t[-1]:.6g} s, "
                f"speed {rpm.min():.5g}–{rpm.max():.5g} rpm")

    def cut(self, t_start: float, t_end: float) -> "InputSchedule":
        """The part of the schedule in [t_start, t_end] (s), re-timed to start at 0 (unbatched).

        Rows inside the window are kept and the interpolated values at both ends added, so the
        cut reproduces the same inputs (e.g. the 2-minute cut for the cycle model).
        """
        t = np.asarray(self.time)
        if not (t[0] <= t_start < t_end <= t[-1]):
            raise ParameterError(f"cut: need {t[0]:g} <= t_start < t_end <= {t[-1]:g} s")
        inner = t[(t > t_start) & (t < t_end)]
        tt = np.concatenate([[t_start], inner, [t_end]])
        vals = {k: np.interp(tt, t, np.asarray(getattr(self, k))) for k in _CHANNELS}
        return InputSchedule(time=jnp.asarray(tt - t_start), imv_by_area=self.imv_by_area,
                             **{k: jnp.asarray(v) for k, v in vals.items()})


_CHANNELS = ("speed", "imv_current", "imv_area_fraction", "injection_time", "fuel_temperature", "rail_pressure",
             "hpv_voltage")


def _host_or_traced(tree, dtype=None):
    """``(tree, np)`` with numpy leaves when every leaf is concrete (a driver's call: built on the
    host, no JAX dispatch per leaf), else ``(tree, jnp)`` with JAX arrays (traced under jit/grad)."""
    try:
        return jax.tree.map(lambda a: np.asarray(a, dtype=dtype), tree), np
    except jax.errors.TracerArrayConversionError:
        return jax.tree.map(lambda a: jnp.asarray(a, dtype=dtype), tree), jnp


def constant_schedule(op: OperatingPoint, duration_s, t0: float = 0.0) -> InputSchedule:
    """A two-row schedule holding ``op`` constant over ``[t0, t0 + duration_s]`` (batched ``op`` →
    batched schedule). Concrete inputs give numpy leaves (built on the host: no JAX dispatch per
    channel, ~2 ms of a 0.5-s mean-value call before), traced ones JAX arrays."""
    (op, dur, t0), xp = _host_or_traced((op, duration_s, t0))
    dur, t0 = xp.asarray(dur, dtype=np.float64), xp.asarray(t0, dtype=np.float64)
    bshape = np.shape(op.speed)
    dur = xp.broadcast_to(dur, bshape)
    two = lambda v: xp.stack([v, v], axis=-1)  # noqa: E731
    time = xp.stack([xp.broadcast_to(t0, bshape), t0 + dur], axis=-1)
    return InputSchedule(time=time, imv_by_area=op.imv_by_area, **{k: two(getattr(op, k)) for k in _CHANNELS})


def schedule_from_points(times_s, ops: OperatingPoint) -> InputSchedule:
    """Schedule through the batched operating points ``ops`` (leading axis = rows) at ``times_s``."""
    t = np.asarray(times_s, dtype=float)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise ParameterError("schedule_from_points: times_s must be finite, strictly increasing, >= 2 rows")
    by_area = np.asarray(ops.imv_by_area)
    if by_area.min() != by_area.max():
        raise ParameterError("schedule_from_points: all rows must command the IMV the same way (current or area)")
    return InputSchedule(time=jnp.asarray(t), imv_by_area=jnp.asarray(float(by_area.reshape(-1)[0])),
                         **{k: jnp.asarray(getattr(ops, k), dtype=jnp.float64) for k in _CHANNELS})


def stack_schedules(scheds: list[InputSchedule]) -> InputSchedule:
    """Batch schedules with the same number of rows (leading axis)."""
    n = {s.n_rows for s in scheds}
    if len(n) != 1:
        raise ParameterError(f"stack_schedules: all schedules need the same number of rows, got {sorted(n)}")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *scheds)


def _num(path, line, col, text):
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ParameterError(f"{path}:{line}: column {col}: must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise ParameterError(f"{path}:{line}: column {col}: must be finite, got {text!r}")
    return v


def check_hpv_inputs(params, sched: "InputSchedule", what: str = "inputs") -> None:
    """An HPV voltage in the inputs needs a set with the HPV: without one it would be ignored."""
    P = getattr(params, "params", params)
    if not bool(P.structure.hpv_enabled) and bool(np.any(np.asarray(sched.hpv_voltage) != 0.0)):
        raise ParameterError(f"{what}: hpv_voltage_V is set (up to {float(np.max(np.asarray(sched.hpv_voltage))):g} V) "
                             "but the parameter set has no HPV (structure.hpv_enabled = false), so it would be "
                             "ignored: drop the column or enable the HPV (--set structure.hpv_enabled=true)")


def read_inputs_csv(path: str | Path, fuel_temperature_C: float | None = None,
                    rail_pressure_bar: float | None = None, hpv_voltage_V: float = 0.0) -> InputSchedule:
    """Read and validate a time-varying input table (columns: module docstring).

    ``fuel_temperature_C`` (default 40 °C, the thesis's reference), ``rail_pressure_bar`` and
    ``hpv_voltage_V`` fill the optional columns when they are absent. ``rail_pressure_bar`` given
    here also *overrides* a column (the initial rail pressure of a free-rail run); a
    ``fuel_temperature_C`` given for a file that has that column is an error (which of the two
    would hold is not obvious). Rows are lines 2… of the file; errors name the line and column.
    Raises :class:`~cyclerail.parameters.ParameterError`.
    """
    from cyclerail.operating import read_csv_table

    path = Path(path)
    # (the checks every table shares: byte-order mark, duplicate columns, field counts, nameless columns)
    header, rows, line_of = read_csv_table(path, "inputs")
    if len(rows) < 2:
        raise ParameterError(f"{path}: needs at least 2 rows, has {len(rows)}")
    if len(rows) > MAX_ROWS:
        raise ParameterError(f"{path}: at most {MAX_ROWS} rows, has {len(rows)}")
    cset = set(header) - {""}
    unknown = sorted(c for c in cset if c not in INPUT_COLUMNS and c != "time_s")
    if unknown:  # a misspelled optional column would otherwise be left out, its default used
        raise ParameterError(f"{path}: unknown column(s) {', '.join(repr(c) for c in unknown)}; the columns of an "
                             f"inputs file are time_s, {', '.join(INPUT_COLUMNS)}")

    def need(options, what):
        have = [c for c in options if c in cset]
        if not have:
            raise ParameterError(f"{path}: needs a column {' or '.join(options)} ({what}); has {sorted(cset)}")
        if len(have) > 1:
            raise ParameterError(f"{path}: give only one of the columns {', '.join(have)}")
        return have[0]

    need(["time_s"], "row time")
    speed_col = need(["engine_speed_rpm", "speed_rpm"], "engine speed")
    imv_col = need(["imv_current_A", "imv_area_percent"], "IMV command")
    need(["injection_time_ms"], "energising time")
    used = ["time_s", speed_col, imv_col, "injection_time_ms"] + [
        c for c in ("fuel_temperature_C", "rail_pressure_bar", "hpv_voltage_V") if c in cset]
    if fuel_temperature_C is not None and "fuel_temperature_C" in cset:
        raise ParameterError(f"{path}: has a fuel_temperature_C column, and a fuel temperature of "
                             f"{fuel_temperature_C:g} °C was given as well: give one (the column sets it over time)")
    defaults = {"fuel_temperature_C": 40.0 if fuel_temperature_C is None else fuel_temperature_C, "rail_pressure_bar": 1000.0 if rail_pressure_bar is None
                else rail_pressure_bar, "hpv_voltage_V": hpv_voltage_V}
    data: dict[str, list[float]] = {k: [] for k in ("time",) + _CHANNELS}
    for line, row in zip(line_of, rows):
        vals = {}
        for col in used:
            text = row.get(col)
            if text is None or str(text).strip() == "":
                raise ParameterError(f"{path}:{line}: column {col}: missing value")
            vals[col] = _num(path, line, col, text)
        if rail_pressure_bar is not None:
            vals["rail_pressure_bar"] = rail_pressure_bar
        for col, v in defaults.items():
            vals.setdefault(col, v)
        data["time"].append(vals["time_s"])
        for col, v in vals.items():
            if col == "time_s":
                continue
            field, fac, off = INPUT_COLUMNS[col]
            unit, lo, hi, _, doc = FIELDS[field]
            if not (lo <= v <= hi):
                raise ParameterError(f"{path}:{line}: column {col}: {v:g} is outside the allowed range "
                                     f"[{lo:g}, {hi:g}] {unit} ({doc})")
            key = "imv_area_fraction" if field == "imv_area" else field
            data[key].append(v * fac + off)
        if imv_col == "imv_current_A":
            data["imv_area_fraction"].append(0.0)
        else:
            data["imv_current"].append(0.0)
    t = np.asarray(data["time"])
    if t[0] < 0:
        raise ParameterError(f"{path}:2: column time_s: must be >= 0, got {t[0]:g}")
    bad = np.where(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0])
        raise ParameterError(f"{path}:{i + 3}: column time_s: {t[i + 1]:g} s is not after the previous row's "
                             f"{t[i]:g} s (times must increase strictly)")
    by_area = 1.0 if imv_col == "imv_area_percent" else 0.0
    return InputSchedule(time=jnp.asarray(t), imv_by_area=jnp.asarray(by_area),
                         **{k: jnp.asarray(np.asarray(data[k], dtype=float)) for k in _CHANNELS})


# --------------------------------------------------------------------------------------------
# the synthetic 20-minute drive-like cycle
# --------------------------------------------------------------------------------------------
# (speed rpm -> [(IMV current A, injection time ms), ...]): the measured stationary points at
# 1500 bar rail pressure (thesis App. C, shared/data/stationary_points_train.csv), ordered by load.
# One rail level on purpose: the real system held each of these combinations at 1500 bar, so a
# blend of them asks an open-loop model for ~1500 bar throughout (no swings between the 1000 and
# 2200 bar rows of the table).
_ANCHORS = {
    500: [(1.450, 1.923), (1.250, 4.976)],
    700: [(1.450, 1.759), (1.250, 4.660), (1.150, 5.718)],
    1200: [(1.610, 0.410), (1.450, 1.046), (1.350, 2.064), (1.250, 2.956), (1.150, 4.166), (0.950, 6.053)],
    1900: [(1.670, 0.351), (1.550, 0.532), (1.450, 0.852), (1.350, 1.215), (1.050, 3.456), (0.950, 4.318),
           (0.850, 5.283)],
    2300: [(1.670, 0.217), (1.550, 0.523), (1.450, 0.766), (1.350, 1.019), (1.150, 2.094), (1.050, 2.789),
           (0.850, 4.308)],
}
_SPEEDS = np.array(sorted(_ANCHORS))


def _anchor(speed_rpm: float, load: float) -> tuple[float, float]:
    """(IMV current, injection time) at a speed and a load in [0, 1]: bilinear in the anchor table.

    ``load`` runs along each speed's measured combinations (0 = the lightest, 1 = the heaviest);
    between the anchor speeds the two neighbours are blended linearly.
    """
    def at(speed):
        tab = np.array(_ANCHORS[speed])
        u = np.linspace(0.0, 1.0, len(tab))
        return np.interp(load, u, tab[:, 0]), np.interp(load, u, tab[:, 1])

    s = float(np.clip(speed_rpm, _SPEEDS[0], _SPEEDS[-1]))
    j = int(np.clip(np.searchsorted(_SPEEDS, s) - 1, 0, len(_SPEEDS) - 2))
    s0, s1 = _SPEEDS[j], _SPEEDS[j + 1]
    w = (s - s0) / (s1 - s0)
    (i0, e0), (i1, e1) = at(s0), at(s1)
    return (1 - w) * i0 + w * i1, (1 - w) * e0 + w * e1


def drive_cycle_20min_rows(duration_s: float = 1200.0, seed: int = 4, fuel_temperature_C: float = 40.0) -> list[dict]:
    """Rows of a synthetic drive-like input: idle, accelerations through gears, cruising, motorway,
    overrun (fuel cut to a minimum injection, IMV nearly closed), steps and ramps.

    Deterministic (``numpy.random.default_rng(seed)``). Every row lies inside the measured envelope
    (500–2300 rpm, 0.85–1.67 A, 0.2–6.1 ms); each (speed, current, injection time) is a blend of
    the measured combinations at 1500 bar (``_ANCHORS``), so a model calibrated to those points is
    asked for ~1500 bar throughout (open loop: the rail is not regulated). Run it with a
    calibrated set: the mean-value model with ``xpi_calibrated`` holds 403–1767 bar (median
    1408 bar, saved every second); with the uncalibrated ``xpi_default`` the pump over-delivers at these currents and
    the rail reaches the MDV trigger (3100 bar) at t = 0.19 s (measured 2026-12-13). Segments: holds of 4–40 s, ramps of 1–12 s, and steps (0.2 s ramps). Returns a
    list of dicts with the CSV columns (values rounded for the file).
    """
    rng = np.random.default_rng(seed)
    rows = []
    t = 0.0

    def add(t_, rpm, load):
        cur, et = _anchor(rpm, load)
        rows.append({"time_s": round(t_, 3), "engine_speed_rpm": round(float(rpm), 1), "imv_current_A": round(float(cur), 4),
                     "injection_time_ms": round(float(et), 4), "fuel_temperature_C": fuel_temperature_C})

    rpm, load = 500.0, 0.35
    add(t, rpm, load)
    t += 30.0  # initial idle: the open-loop rail pressure settles
    add(t, rpm, load)
    kinds = ["accelerate", "cruise", "step", "overrun", "motorway", "idle"]
    probs = np.array([0.26, 0.22, 0.16, 0.14, 0.12, 0.10])
    while t < duration_s - 1e-9:
        kind = rng.choice(kinds, p=probs)
        if kind == "accelerate":  # through gears: ramps up under load, quick shifts down in speed
            for _ in range(int(rng.integers(2, 4))):
                r_to = float(rng.uniform(max(rpm, 1300), 2300))
                ramp = float(rng.uniform(3, 10))
                l_acc = float(rng.uniform(0.6, 1.0))
                t += 0.2
                add(t, rpm, l_acc)
                t += ramp
                rpm = r_to
                add(t, rpm, l_acc)
                t += 0.4  # gear shift: fuel cut, speed drops
                rpm = float(rng.uniform(900, min(rpm, 1500)))
                add(t, rpm, 0.05)
                load = l_acc
        elif kind == "cruise":
            rpm_new = float(rng.uniform(1100, 1900))
            load = float(rng.uniform(0.3, 0.6))
            t += float(rng.uniform(2, 6))
            rpm = rpm_new
            add(t, rpm, load)
            t += float(rng.uniform(15, 40))
            add(t, rpm, load + float(rng.uniform(-0.05, 0.05)))
        elif kind == "step":  # load step at constant speed
            load_new = float(np.clip(load + rng.choice([-1, 1]) * rng.uniform(0.3, 0.6), 0.0, 1.0))
            t += 0.2
            load = load_new
            add(t, rpm, load)
            t += float(rng.uniform(4, 15))
            add(t, rpm, load)
        elif kind == "overrun":  # coasting down with minimum injection
            t += 0.3
            add(t, rpm, 0.0)
            t += float(rng.uniform(4, 10))
            rpm = float(rng.uniform(700, max(750, rpm - 300)))
            add(t, rpm, 0.0)
            load = 0.0
        elif kind == "motorway":
            t += float(rng.uniform(6, 12))
            rpm = float(rng.uniform(1900, 2300))
            load = float(rng.uniform(0.5, 0.8))
            add(t, rpm, load)
            t += float(rng.uniform(20, 40))
            add(t, rpm, load)
        else:  # idle
            t += float(rng.uniform(3, 6))
            rpm, load = 500.0, float(rng.uniform(0.25, 0.45))
            add(t, rpm, load)
            t += float(rng.uniform(8, 25))
            add(t, rpm, load)
    # close exactly at duration_s: cut the last segment there
    times = np.array([r["time_s"] for r in rows])
    keep = [r for r in rows if r["time_s"] < duration_s]
    last = dict(keep[-1])
    if times[-1] > duration_s:
        i = int(np.searchsorted(times, duration_s))
        a, b = rows[i - 1], rows[i]
        w = (duration_s - a["time_s"]) / (b["time_s"] - a["time_s"])
        last = {k: (round(a[k] + w * (b[k] - a[k]), 4) if k != "time_s" else duration_s) for k in a}
    else:
        last["time_s"] = duration_s
    keep.append(last)
    return keep


def write_drive_cycle_csv(path: str | Path = DRIVE_CYCLE_20MIN, **kw) -> Path:
    """Write :func:`drive_cycle_20min_rows` (``**kw`` passed on) as CSV; returns the path."""
    rows = drive_cycle_20min_rows(**kw)
    path = Path(path)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if k != "time_s" else f"{v:.3f}") for k, v in r.items()})
    return path
