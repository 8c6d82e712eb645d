"""Operating points: what the engine does to the fuel system (speed, IMV command, injection, fuel T).

Users give operating points in file units (``speed_rpm``, ``imv_current_A`` or
``imv_area_percent``, ``injection_time_ms``, ``fuel_temperature_C``, ``rail_pressure_bar``); they
are validated and converted to SI once, here, into :class:`OperatingPoint`, a pytree whose leaves
are float64 arrays, so a table of points is one batched pytree (``vmap`` over the leading axis).

CSV tables use the column names of ``shared/data/stationary_points_train.csv``
(``engine_speed_rpm``, ``imv_current_A``, ``injection_time_ms``, ``rail_pressure_bar``, optional
``fuel_temperature_C``) or of ``comparison_points_appendix_d.csv`` (``imv_area_percent``); other
columns pass through untouched.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cyclerail.parameters import ParameterError

# a copy of ../shared/data/stationary_points_train.csv (thesis App. C, the 31 measured training
# points), shipped with the package so that calibration, its tests and the notebooks work in any
# clone (tests/test_operating_and_cli.py checks it equals the shared file where that is present)
TRAINING_POINTS_CSV = Path(__file__).parent / "data" / "stationary_points_train.csv"

# name: (file unit, lo, hi, default, description)
FIELDS: dict[str, tuple] = {
    "speed": ("rpm", 100.0, 4000.0, None, "engine (and pump) speed"),
    "imv_current": ("A", 0.0, 3.0, 0.0, "IMV solenoid current (thesis IMV curve)"),
    "imv_area": ("percent", 0.0, 100.0, None, "IMV effective area in % of its maximum (thesis App. D)"),
    "injection_time": ("ms", 0.0, 20.0, 0.0, "energising time of one injection"),
    "fuel_temperature": ("C", -20.0, 120.0, 40.0, "fuel temperature at the pump inlet"),
    "rail_pressure": ("bar", 1.0, 3000.0, 1000.0, "initial rail pressure (or the fixed rail pressure)"),
    "hpv_voltage": ("V", 0.0, 48.0, 0.0, "HPV coil voltage (only with structure.hpv_enabled)"),
}

CSV_ALIASES = {
    "engine_speed_rpm": "speed_rpm",
    "speed_rpm": "speed_rpm",
    "imv_current_A": "imv_current_A",
    "imv_area_percent": "imv_area_percent",
    "injection_time_ms": "injection_time_ms",
    "fuel_temperature_C": "fuel_temperature_C",
    "rail_pressure_bar": "rail_pressure_bar",
    "hpv_voltage_V": "hpv_voltage_V",
}


class OperatingPoint(eqx.Module):
    """One operating point (or a batch: every leaf gets a leading axis), SI units.

    - ``speed`` [rad/s] crank speed (the HPP runs at crank speed)
    - ``imv_current`` [A]; ``imv_area_fraction`` [-]; ``imv_by_area`` [0 or 1]: 1 → the IMV
      effective area is ``imv_area_fraction × imv.max_effective_area``, 0 → from the IMV curve
    - ``injection_time`` [s] energising time per injection
    - ``fuel_temperature`` [K]
    - ``rail_pressure`` [Pa] initial (free rail) or boundary value (fixed-rail mode)
    - ``hpv_voltage`` [V]
    """

    speed: jax.Array
    imv_current: jax.Array
    imv_area_fraction: jax.Array
    imv_by_area: jax.Array
    injection_time: jax.Array
    fuel_temperature: jax.Array
    rail_pressure: jax.Array
    hpv_voltage: jax.Array

    @property
    def batch_shape(self) -> tuple:
        return tuple(jnp.shape(self.speed))

    def __getitem__(self, idx) -> "OperatingPoint":
        """Point ``i`` (``ops[i]``) or a sub-batch (``ops[:3]``, ``ops[[0, 4]]``) of a batch."""
        if not self.batch_shape:
            raise TypeError("a single operating point cannot be indexed (cr.stack([...]) makes a batch)")
        n = self.batch_shape[0]
        if isinstance(idx, (list, tuple)) or hasattr(idx, "shape"):  # an index array: checked (JAX would clamp)
            arr = np.asarray(idx)
            if arr.dtype != bool and arr.size and (arr.min() < -n or arr.max() >= n):
                raise IndexError(f"operating point index {arr.tolist()} out of range for a batch of {n}")
            idx = jnp.asarray(arr)
        return jax.tree.map(lambda a: a[idx], self)

    def describe(self, i: int | None = None) -> str:
        """Human-readable description (file units) of the point, or of point ``i`` of a batch."""
        g = (lambda a: float(a)) if i is None else (lambda a: float(a[i]))
        imv = (f"IMV area {100 * g(self.imv_area_fraction):.4g} %" if g(self.imv_by_area) > 0.5
               else f"IMV current {g(self.imv_current):.4g} A")
        return (f"speed {g(self.speed) * 60 / (2 * math.pi):.5g} rpm, {imv}, "
                f"injection time {1e3 * g(self.injection_time):.4g} ms, "
                f"fuel {g(self.fuel_temperature) - 273.15:.4g} C, rail {g(self.rail_pressure) / 1e5:.5g} bar")


def option_name(key: str) -> str:
    """The command-line option of an operating-point field: ``speed_rpm`` -> ``--speed-rpm``."""
    return "--" + key.replace("_", "-")


def _check(name: str, value, where: str = "", as_options: bool = False) -> float:
    unit, lo, hi, _, doc = FIELDS[name]
    key = f"{name}_{unit}"
    key = option_name(key) if as_options else key
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{where}{key}: must be a number, got {value!r}") from None
    if not math.isfinite(v) or not (lo <= v <= hi):
        raise ParameterError(f"{where}{key}: {v:g} is outside the allowed range [{lo:g}, {hi:g}] {unit} ({doc})")
    return v


def operating_point(speed_rpm, imv_current_A=None, imv_area_percent=None, injection_time_ms=0.0,
                    fuel_temperature_C=40.0, rail_pressure_bar=1000.0, hpv_voltage_V=0.0,
                    where: str = "", as_options: bool = False) -> OperatingPoint:
    """Validated :class:`OperatingPoint` from file units. Give the IMV by current *or* by area %.

    ``where`` prefixes every error (a file and line); ``as_options``: errors name the fields as
    the command-line options that set them (``--speed-rpm: ...``, :func:`option_name`)."""
    if imv_current_A is None and imv_area_percent is None:
        raise ParameterError(f"{where}give the IMV command: imv_current_A or imv_area_percent")
    if imv_current_A is not None and imv_area_percent is not None:
        raise ParameterError(f"{where}give imv_current_A or imv_area_percent, not both")
    by_area = imv_area_percent is not None
    vals = dict(
        speed=_check("speed", speed_rpm, where, as_options) * 2 * math.pi / 60,
        imv_current=_check("imv_current", 0.0 if by_area else imv_current_A, where, as_options),
        imv_area_fraction=(_check("imv_area", imv_area_percent, where, as_options) / 100 if by_area else 0.0),
        imv_by_area=1.0 if by_area else 0.0,
        injection_time=_check("injection_time", injection_time_ms, where, as_options) * 1e-3,
        fuel_temperature=_check("fuel_temperature", fuel_temperature_C, where, as_options) + 273.15,
        rail_pressure=_check("rail_pressure", rail_pressure_bar, where, as_options) * 1e5,
        hpv_voltage=_check("hpv_voltage", hpv_voltage_V, where, as_options),
    )
    return OperatingPoint(**{k: jnp.asarray(v, dtype=jnp.float64) for k, v in vals.items()})


def stack(points: list[OperatingPoint]) -> OperatingPoint:
    """Batch a list of points into one pytree with a leading axis."""
    if not points:
        raise ParameterError("no operating points given")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *points)


def unstack(batch: OperatingPoint, i: int) -> OperatingPoint:
    return jax.tree.map(lambda a: a[i], batch)


def _file_default(col: str) -> float | None:
    """The value an input column takes where a table leaves it out (:func:`operating_point`'s
    default, file units), or None for the inputs every table must give (the speed, the IMV
    command)."""
    import inspect

    d = inspect.signature(operating_point).parameters[CSV_ALIASES[col]].default
    return float(d) if isinstance(d, (int, float)) else None


def _note_near_misses(path, cols, supplied=(), required=()) -> dict:
    """Warn about a column that looks like a misspelt input: other columns pass through unused, so
    without this the input it was meant for silently takes its default. A column is taken for
    input ``a`` (name ``stem_unit``) when it is ``a`` in another case (``Fuel_Temperature_C``), ``a``
    without its unit (``injection_time``), ``a``'s stem cut short with the same unit
    (``fuel_temp_C``), ``a``'s stem with another unit (``hpv_voltage_mV``), or ``a`` with one
    letter missing, added or replaced (``rail_presure_bar``; ``difflib``'s edit script). Not when the file has
    the input (for speed and IMV: either of its columns), nor for inputs in ``supplied`` (given by
    the caller, e.g. ``--rail-pressure-bar``). Other names (``oil_temperature_C``,
    ``rail_pressure_set_bar``, ``injection_timing_ms``) are ordinary pass-through columns."""
    import difflib
    import warnings

    # the input each column fills; the two IMV commands count as one input, as the two speed names do
    group = {k: "imv_current_A" if v == "imv_area_percent" else v for k, v in CSV_ALIASES.items()}
    given = {group[k] for k in cols & set(CSV_ALIASES)} | {group[k] for k in supplied}

    def looks_like(c, a):
        stem_a, unit_a = a.rsplit("_", 1)
        stem_c, _, unit_c = c.rpartition("_")
        return (c.casefold() == a.casefold() or c == stem_a
                or (unit_c == unit_a and len(stem_c) >= 4 and stem_a.startswith(stem_c))
                or (stem_c == stem_a and unit_c != unit_a)
                or one_letter_typo(c.casefold(), a.casefold()))

    def one_letter_typo(c, a):
        # a single letter missing, added or replaced (rail_presure_bar, injection_tme_ms), from
        # difflib's edit script; a digit or a longer insertion (rail_pressure_1_bar,
        # fuel_temperature_in_C, injection_timing_ms) is a column of its own
        ops = [o for o in difflib.SequenceMatcher(None, c, a, autojunk=False).get_opcodes() if o[0] != "equal"]
        if len(ops) != 1:
            return False
        _, i1, i2, j1, j2 = ops[0]
        changed = c[i1:i2] + a[j1:j2]
        return max(i2 - i1, j2 - j1) == 1 and changed.isalpha()

    misses = {}  # input -> the column that looks like it (returned: a required input's error names it)
    for c in sorted(cols - set(CSV_ALIASES)):
        near = [a for a in CSV_ALIASES if group[a] not in given and looks_like(c, a)]
        if near:
            misses.setdefault(near[0], c)
            if near[0] in required:  # no default to take: the caller's error names the column
                continue
            d = _file_default(near[0])
            value = "" if d is None else f", {d:g} {near[0].rsplit('_', 1)[1]}"
            warnings.warn(f"{path}: column {c!r} is not an input column (did you mean {near[0]}?): it is passed "
                          f"through unused, and {near[0]} takes its default{value}", UserWarning, stacklevel=3)
    return misses


def read_csv_table(path, what: str, empty_extra_fields_ok: bool = False) -> tuple[list[str], list[dict], list[int]]:
    """A CSV table as ``(header, rows, line_of)``: the stripped column names, one ``{name: stripped
    cell}`` per row (nameless columns left out) and each row's file line, after the checks every
    table of the package shares. A byte-order mark (a file saved by Excel) is not part of the first
    name; blank lines are skipped. Errors (ParameterError, naming ``path`` and the line): the file
    cannot be read or is not UTF-8 (``what`` names the table), no rows, a column name twice, a row
    with more or fewer fields than the header (more: allowed where every extra field is empty and
    ``empty_extra_fields_ok``, a spreadsheet's trailing comma), values in a column without a name
    (checked first: it names the cause where a header field is missing)."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            table = [(reader.line_num, r) for r in reader if r]  # (blank lines skipped, as csv.DictReader)
    except OSError as exc:
        raise ParameterError(f"cannot read {what} {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ParameterError(f"cannot read {what} {path}: not a UTF-8 text file ({exc.reason})") from None
    if len(table) < 2:
        raise ParameterError(f"{path}: no rows")
    header = [h.strip() for h in table[0][1]]
    dup = sorted({h for h in header if h and header.count(h) > 1})
    if dup:
        raise ParameterError(f"{path}: column(s) {', '.join(repr(h) for h in dup)} appear more than once")
    blank = [k for k, h in enumerate(header) if not h]  # a trailing comma: accepted if its column is empty
    if any(k < len(r) and r[k].strip() for _, r in table[1:] for k in blank):
        raise ParameterError(f"{path}: a column without a name holds values (a header field is missing)")
    for n, r in table[1:]:
        extra = r[len(header):]
        if len(r) < len(header) or (extra and not (empty_extra_fields_ok and not any(v.strip() for v in extra))):
            # a missing or an extra field shifts nothing silently
            raise ParameterError(f"{path}:{n}: {len(r)} fields, the header has {len(header)}")
    rows = [{h: v.strip() for h, v in zip(header, r) if h} for _, r in table[1:]]
    return header, rows, [n for n, _ in table[1:]]


def read_points_csv(path: str | Path, rail_pressure_bar: float | None = None,
                    required: tuple[str, ...] = (), may_be_empty: tuple[str, ...] = ()) -> tuple[OperatingPoint, list[dict]]:
    """Read an operating-point table. Returns the batch and the raw rows (for pass-through).

    Columns (:data:`CSV_ALIASES`): a speed and an IMV command are always needed; the others take
    their defaults where the column is missing (injection time 0 ms, 40 °C, …), except the columns
    named in ``required`` (e.g. ``("injection_time_ms",)`` for stationary
    points, whose rail balance depends on it): those must be present. An input column that is
    there must be filled in every row (an empty cell is an error naming its line and column),
    except in a table with both IMV columns (``imv_current_A`` and ``imv_area_percent``), where
    each row fills exactly one of them, and in the columns named in ``may_be_empty``, whose empty
    cells take the default (the stationary solve's ``rail_pressure_bar``: a measured pressure,
    which a row never measured does not have; there it is only Newton's start)."""
    path = Path(path)
    header, rows, line_of = read_csv_table(path, "operating points")
    cols = set(rows[0])
    if not ({"engine_speed_rpm", "speed_rpm"} & cols):
        raise ParameterError(f"{path}: needs a column engine_speed_rpm (or speed_rpm); has {sorted(cols)}")
    if {"engine_speed_rpm", "speed_rpm"} <= cols:
        raise ParameterError(f"{path}: has both engine_speed_rpm and speed_rpm: keep one (they are the same input)")
    if not ({"imv_current_A", "imv_area_percent"} & cols):
        raise ParameterError(f"{path}: needs a column imv_current_A or imv_area_percent; has {sorted(cols)}")
    misses = _note_near_misses(path, cols, supplied=() if rail_pressure_bar is None else ("rail_pressure_bar",),
                               required=required)
    for col in required:
        if col not in cols:
            hint = f" (is the column {misses[col]!r} meant to be it?)" if col in misses else ""
            raise ParameterError(f"{path}: needs a column {col}{hint}; has {sorted(cols)}")
    for n, row in zip(line_of, rows):
        for col in required:
            if row[col] in (None, "") or not row[col].strip():
                raise ParameterError(f"{path}:{n}: {col} is empty (a number is needed in every row)")
        both_imv = {"imv_current_A", "imv_area_percent"} <= cols  # (each row: one of them, checked below)
        for col in CSV_ALIASES:  # an input column, once there, is filled in every row: a blank cell
            # would otherwise take the default silently (or, for the speed, have no value at all)
            if (col in row and not row[col] and col not in may_be_empty
                    and not (col == "rail_pressure_bar" and rail_pressure_bar is not None)  # (given by the caller)
                    and not (both_imv and col in ("imv_current_A", "imv_area_percent"))):
                optional = col not in required and _file_default(col) is not None
                raise ParameterError(f"{path}:{n}: {col} is empty (fill it in every row"
                                     + (", or leave the column out to take its default)" if optional else
                                        ": a required column)"))
    pts = []
    for n, row in zip(line_of, rows):
        kw = {}
        for col, arg in CSV_ALIASES.items():
            if col in row and row[col] not in (None, ""):
                kw[arg] = row[col]
        if rail_pressure_bar is not None:
            kw["rail_pressure_bar"] = rail_pressure_bar
        where = f"{path}:{n}: "
        try:
            pts.append(operating_point(where=where, **kw))
        except ParameterError as exc:  # name the file's column, not the argument it fills
            msg = str(exc)
            if "engine_speed_rpm" in row:
                msg = msg.replace(f"{where}speed_rpm:", f"{where}engine_speed_rpm:")
            raise ParameterError(msg) from None
    return stack(pts), rows
