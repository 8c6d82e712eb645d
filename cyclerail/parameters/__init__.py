"""Parameter sets: TOML files with units in the key names, loaded once into an SI pytree.

>>> ps = load()                              # the shipped default: the cycle model's calibration
>>> ps = default_params("mean-value")        # the mean-value model's calibration
>>> ps = load("xpi_default")                 # built-in set by name (or a path to a .toml file)
>>> ps.params.rail.volume                    # SI: m^3, a float64 jax array (differentiable leaf)
>>> ps2 = ps.replace({"rail.volume_cm3": 40})   # new validated set, source recorded as override
>>> print(ps.show())                          # every value with unit and provenance

File format: sections as in :data:`cyclerail.parameters.schema.SCHEMA`; each value is a plain
number/list/string or an inline table ``{ value = ..., source = "..." }``. Only ``tomllib`` is used
(no eval, no pickle). A user file may list only some keys and name a base set with a top-level
``base = "xpi_default"``; missing keys then come from the base set.

Built-in sets: ``xpi_default`` is the *reference* set, every value from the thesis, the paper or
a datasheet, nothing fitted. The shipped *defaults* (:data:`DEFAULT_SETS`) are the calibrations
of the two models to the training data (issue 5; ``cyclerail calibrate``): they start from
``xpi_default`` and replace the fitted values, each with its provenance. The two models need
different sets (README, "Calibrating the cycle model"), so the default depends on the model.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import operator
import tomllib
import types
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from cyclerail.parameters.schema import SCHEMA, Field, Static, all_keys
from cyclerail.units import UNITS, to_si

__all__ = ["ParameterError", "ParameterSet", "Params", "load", "default_params", "default_set_name", "builtin_names",
           "DEFAULT_SETS", "REFERENCE_SET", "SCHEMA"]

#: The reference set: thesis, paper and datasheet values, uncalibrated (the base of every calibration).
REFERENCE_SET = "xpi_default"
#: The shipped default set of each model: its calibration to ``stationary_points_train.csv``.
#: ``xpi_calibrated_linear`` was fitted with the thesis's linear HPP leakage (2.42) and carries its
#: coefficients (``xpi_calibrated_linear.leakage.json``); the mean-value commands then use that law
#: (:func:`cyclerail.meanvalue.preferred_leakage`). ``xpi_calibrated_cycle`` has the physical
#: leakage (2.33)-(2.41), as every cycle-model run.
DEFAULT_SETS = types.MappingProxyType({"cycle": "xpi_calibrated_cycle", "mean-value": "xpi_calibrated_linear"})  # read-only


class ParameterError(ValueError):
    """Invalid parameter file or value; the message names the field and the allowed range."""


def _camel(name: str) -> str:
    return "".join(p.capitalize() for p in name.split("_")) + "Params"


def _make_section_class(section: str, fields: tuple) -> type:
    ann, ns = {}, {}
    lines = [f"SI parameters of section ``[{section}]`` (generated from the schema).", ""]
    for f in fields:
        if isinstance(f, Static):
            ann[f.name] = f.kind
            ns[f.name] = eqx.field(static=True)
            lines.append(f"- ``{f.name}`` (static): {f.doc}")
        else:
            ann[f.name] = jax.Array
            si = UNITS[f.unit][2]
            lines.append(f"- ``{f.name}`` [{si}] (file key ``{f.key}``): {f.doc}")
    ns["__annotations__"] = ann
    ns["__doc__"] = "\n".join(lines)
    ns["__module__"] = __name__
    return type(_camel(section), (eqx.Module,), ns)


SECTION_CLASSES: dict[str, type] = {s: _make_section_class(s, f) for s, f in SCHEMA.items()}
globals().update({cls.__name__: cls for cls in SECTION_CLASSES.values()})


def _make_params_class() -> type:
    ann = {s: SECTION_CLASSES[s] for s in SCHEMA}
    ann["fluid"] = object  # cyclerail.fluid.Fluid (imported lazily to keep import order simple)
    doc = (
        "The SI parameter pytree of the whole system: one sub-module per schema section plus the\n"
        "fluid model. Array leaves are differentiable and vmappable; ``structure`` is static."
    )
    return type("Params", (eqx.Module,), {"__annotations__": ann, "__doc__": doc, "__module__": __name__})


Params = _make_params_class()


def builtin_names() -> list[str]:
    return sorted(p.stem for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


def _builtin_path(name: str) -> Path:
    p = resources.files(__name__) / f"{name}.toml"
    if not p.is_file():
        close = difflib.get_close_matches(name, builtin_names(), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ParameterError(
            f"unknown parameter set '{name}'{hint}; built-in sets: {', '.join(builtin_names())}, "
            "or give a path to a .toml file"
        )
    return Path(str(p))


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ParameterError(f"cannot read parameter file {path}: {exc.strerror}") from None


def _split_value(v, where: str):
    if isinstance(v, dict):
        extra = set(v) - {"value", "source"}
        if "value" not in v or extra:
            raise ParameterError(
                f"{where}: an inline table must be {{ value = ..., source = \"...\" }}"
                + (f", got keys {sorted(v)}" if v else "")
            )
        return v["value"], str(v.get("source", ""))
    return v, ""


def _suggest(key: str, valid) -> str:
    close = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _problems(errors: list[str]) -> ParameterError:
    """One error for every problem found (a file is checked whole, not up to its first mistake)."""
    if len(errors) == 1:
        return ParameterError(errors[0])
    return ParameterError(f"{len(errors)} problems:\n  " + "\n  ".join(errors))


def _flatten_file(doc: dict, origin: str) -> tuple[dict, dict, list]:
    """TOML document -> ({'sec.key': value}, {'sec.key': source}, problems): unknown sections and
    keys are problems (messages), collected rather than raised one at a time."""
    values, sources, errors = {}, {}, []
    valid = set(all_keys())
    for sec, body in doc.items():
        if sec == "base":
            continue
        if not isinstance(body, dict):  # a top-level key = value: only 'base' is allowed there
            errors.append(f"{origin}: unknown top-level key '{sec}' (only 'base' may stand outside a "
                          f"[section]; a parameter goes in its section, e.g. [rail] volume_cm3 = 40)")
            continue
        if sec not in SCHEMA:
            errors.append(f"{origin}: unknown section [{sec}]{_suggest(sec, SCHEMA)}")
            continue
        for key, raw in body.items():
            full = f"{sec}.{key}"
            if full not in valid:
                errors.append(f"{origin}: unknown key '{full}'{_suggest(full, valid)}")
                continue
            try:
                values[full], sources[full] = _split_value(raw, f"{origin}: {full}")
            except ParameterError as exc:
                errors.append(str(exc))
    return values, sources, errors


def _check_number(full: str, f: Field, v):
    unit = "(dimensionless)" if f.unit == "1" else f.unit

    def bad(msg):
        raise ParameterError(f"{full}: {msg}; allowed range [{f.lo:g}, {f.hi:g}] {unit}")

    items = v if f.shape == "table" else [v]
    if f.shape == "table":
        if not isinstance(v, list) or len(v) < 2:
            raise ParameterError(f"{full}: must be a list of at least 2 numbers ({f.unit})")
    elif isinstance(v, (list, dict, str, bool)):
        raise ParameterError(f"{full}: must be a number in {f.unit}, got {v!r}")
    for x in items:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ParameterError(f"{full}: must be numeric, got {x!r}")
        if not math.isfinite(x):
            bad(f"value {x} is not finite")
        if not (f.lo <= x <= f.hi):
            bad(f"value {x:g} is out of range")


def _check_static(full: str, f: Static, v):
    if f.kind is tuple:
        if not isinstance(v, (list, tuple)) or not all(isinstance(i, int) and not isinstance(i, bool) for i in v):
            raise ParameterError(f"{full}: must be a list of integers")
        return tuple(v)
    if f.kind is bool:
        if not isinstance(v, bool):
            raise ParameterError(f"{full}: must be true or false")
        return v
    if f.kind is int:
        if isinstance(v, bool) or not isinstance(v, int) or not (f.lo <= v <= f.hi):
            raise ParameterError(f"{full}: must be an integer in [{f.lo}, {f.hi}], got {v!r}")
        return v
    if not isinstance(v, str):
        raise ParameterError(f"{full}: must be a string")
    if f.choices and v not in f.choices:
        raise ParameterError(f"{full}: '{v}' is not one of {', '.join(f.choices)}{_suggest(v, f.choices)}")
    return v


def _cross_checks(v: dict) -> list[str]:
    """Relations between fields (each message names the fields involved), all of them: a relation
    is checked when every field it involves passed its own check (is in ``v``)."""
    errors = []

    def need(keys, cond, msg):
        if all(k in v for k in keys) and not cond():
            errors.append(msg() if callable(msg) else msg)

    need(("structure.n_cylinders", "structure.firing_order"),
         lambda: sorted(v["structure.firing_order"]) == list(range(1, v["structure.n_cylinders"] + 1)),
         lambda: f"structure.firing_order: must be a permutation of 1..{v['structure.n_cylinders']} (n_cylinders), "
                 f"got {list(v['structure.firing_order'])}")
    need(("structure.n_cylinders", "structure.active_cylinders"),
         lambda: (len(v["structure.active_cylinders"]) >= 1
                  and len(set(v["structure.active_cylinders"])) == len(v["structure.active_cylinders"])
                  and all(1 <= c <= v["structure.n_cylinders"] for c in v["structure.active_cylinders"])),
         lambda: f"structure.active_cylinders: distinct cylinder numbers in 1..{v['structure.n_cylinders']}, "
                 f"got {list(v['structure.active_cylinders'])}")
    cur, area = "imv.table_current_A", "imv.table_effective_area_mm2"
    need((cur, area), lambda: len(v[cur]) == len(v[area]),
         "imv.table_current_A and imv.table_effective_area_mm2 must have equal length")
    need((cur,), lambda: all(b > a for a, b in zip(v[cur], v[cur][1:])), "imv.table_current_A: must be strictly increasing")
    need((area,), lambda: all(b <= a for a, b in zip(v[area], v[area][1:])),
         "imv.table_effective_area_mm2: must be non-increasing in current (normally open IMV)")
    need((area, "imv.max_effective_area_mm2"), lambda: max(v[area]) <= v["imv.max_effective_area_mm2"] + 1e-12,
         "imv.table_effective_area_mm2: must not exceed imv.max_effective_area_mm2")
    ang, lift = "hpp.cam_table_angle_deg", "hpp.cam_table_lift_mm"
    need((ang, lift), lambda: len(v[ang]) == len(v[lift]),
         "hpp.cam_table_angle_deg and hpp.cam_table_lift_mm must have equal length")
    need((ang,), lambda: all(b > a for a, b in zip(v[ang], v[ang][1:])), "hpp.cam_table_angle_deg: must be strictly increasing")
    for a, rel, b in (("icv.rod_diameter_mm", "<", "icv.bore_diameter_mm"),
                      ("ocv.cone_diameter_mm", ">", "ocv.bore_diameter_mm"),
                      ("ocv.poppet_diameter_mm", ">=", "ocv.cone_diameter_mm"),
                      ("leakage.length_max_mm", ">=", "leakage.length_min_mm"),
                      ("mdv.limp_home_pressure_bar", "<", "mdv.trigger_pressure_bar")):
        ok = {"<": operator.lt, ">": operator.gt, ">=": operator.ge}[rel]
        need((a, b), lambda a=a, b=b, ok=ok: ok(v[a], v[b]), f"{a} must be {rel} {b}")
    need(("leakage.barrel_outer_radius_mm", "hpp.plunger_diameter_mm"),
         lambda: v["leakage.barrel_outer_radius_mm"] > v["hpp.plunger_diameter_mm"] / 2,
         "leakage.barrel_outer_radius_mm must exceed the plunger radius (hpp.plunger_diameter_mm / 2)")
    return errors


def _build_params(values: dict):
    from cyclerail.fluid import load_fluid  # lazy: fluid module is optional at import time

    sections = {}
    for sec, fields in SCHEMA.items():
        kw = {}
        for f in fields:
            val = values[f"{sec}.{f.key}"]
            if isinstance(f, Static):
                kw[f.name] = val
            else:
                kw[f.name] = jnp.asarray(to_si(val, f.unit), dtype=jnp.float64)
        sections[sec] = SECTION_CLASSES[sec](**kw)
    fluid, _ = load_fluid(values["structure.fluid"])
    return Params(fluid=fluid, **sections)


@dataclass(frozen=True)
class ParameterSet:
    """A validated parameter set: file-unit values, their provenance, and the SI pytree."""

    name: str
    values: dict  # 'section.key' -> value in file units (as written in TOML)
    sources: dict  # 'section.key' -> provenance string
    params: object = field(repr=False)  # Params pytree (SI)
    # coefficients of the mean-value model's linear HPP leakage fit, thesis (2.42), in file units
    # (``a1_g_s_per_A, a2_g_s_per_rpm, a3_g_s_per_bar, a4_g_s`` and their ``source``), read from the
    # sidecar ``NAME.leakage.json`` a calibration with the linear leakage writes next to its TOML
    # (:func:`leakage_sidecar`); None for a set without one. Not hardware parameters: the physical
    # leakage (2.33)-(2.41) needs none (see :class:`cyclerail.meanvalue.LinearLeakage`).
    linear_leakage: dict | None = field(default=None, repr=False)

    @functools.cached_property
    def strong_params(self):
        """``params`` with every floating leaf a strong float64 array
        (:func:`cyclerail.simulation.strong_float64`), computed once per set: the drivers take this
        instead of flattening the ~120 leaves again on every call (~1 ms of a 15-ms mean-value
        run). A set is immutable; an edited one (``dataclasses.replace``, :meth:`replace`) is a new
        object with its own."""
        from cyclerail.simulation import strong_float64

        return strong_float64(self.params)

    @classmethod
    def from_values(cls, name: str, values: dict, sources: dict, problems: list | None = None) -> "ParameterSet":
        """A validated set; every problem (``problems`` found before, missing keys, range and type
        errors) is reported in one :class:`ParameterError`, then the relations between values."""
        checked, errors, missing = {}, list(problems or []), []
        for sec, fields in SCHEMA.items():
            for f in fields:
                full = f"{sec}.{f.key}"
                if full not in values:
                    missing.append(f"'{full}' ({f.doc})")
                    errors.append(f"{name}: missing key {missing[-1]}")
                    continue
                v = values[full]
                try:
                    if isinstance(f, Static):
                        checked[full] = _check_static(full, f, v)
                    else:
                        _check_number(full, f, v)
                        checked[full] = list(v) if f.shape == "table" else v
                except ParameterError as exc:
                    errors.append(f"{name}: {exc}")
        if len(missing) > 10:  # a file of a few edits without its base set: one line, with the fix
            lines = {f"{name}: missing key {m}" for m in missing}
            errors = [e for e in errors if e not in lines] + [
                f"{name}: {len(missing)} keys missing (the first: {missing[0]}); a file that sets only some values "
                f"names the set it edits on its first line, e.g. base = \"xpi_default\""]
        errors += _cross_checks(checked)
        if errors:
            raise _problems(errors)
        return cls(name=name, values=checked, sources=dict(sources), params=_build_params(checked))

    def replace(self, overrides: dict | None = None, source: str = "override", **kw) -> "ParameterSet":
        """New set with ``{'section.key_unit': value}`` overrides (file units), re-validated. Its
        name is this one's with " (edited)" (results and records then do not name an unmodified
        set; :attr:`sources` says which keys and how)."""
        overrides = dict(overrides or {}, **kw)
        valid = set(all_keys())
        values, sources = dict(self.values), dict(self.sources)
        for k, v in overrides.items():
            if k not in valid:
                raise ParameterError(f"unknown key '{k}'{_suggest(k, valid)}")
            if isinstance(values[k], tuple) and isinstance(v, (list, tuple)):
                v = list(v)
            values[k], sources[k] = v, source
        name = self.name if not overrides or self.name.endswith(EDITED) else self.name + EDITED
        out = ParameterSet.from_values(name, values, sources)
        return dataclasses.replace(out, linear_leakage=self.linear_leakage)

    def show(self) -> str:
        """Every value with its unit and provenance, section by section."""
        out = [f"# parameter set: {self.name}"]
        for sec, fields in SCHEMA.items():
            out.append(f"[{sec}]")
            for f in fields:
                full = f"{sec}.{f.key}"
                v = self.values[full]
                if isinstance(v, tuple):
                    v = list(v)
                unit = "" if isinstance(f, Static) or f.unit == "1" else f" {f.unit}"
                src = self.sources.get(full) or "(no source recorded)"
                out.append(f"  {f.key:<42} = {v!s}{unit}")
                out.append(f"  {'':<42}   <- {src}")
        return "\n".join(out)

    def save(self, path) -> Path:
        """Write the set as a TOML file that :func:`load` reads back identically, and its (2.42)
        linear-leakage coefficients, if it has them, as the sidecar ``NAME.leakage.json`` next to
        it (:func:`leakage_sidecar`; a stale sidecar of a set without them is removed). Without the
        sidecar a set like ``xpi_calibrated_linear`` would load back with the physical leakage."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_toml())
        side = leakage_sidecar(path)
        if self.linear_leakage is None:
            side.unlink(missing_ok=True)
        else:
            side.write_text(json.dumps({"model": "linear fit, thesis (2.42): leak [g/s] = a1*I [A] + a2*N [rpm] + "
                                                 "a3*p_line [bar] + a4", **self.linear_leakage}, indent=2) + "\n")
        return path

    def to_toml(self) -> str:
        """Serialize (file units, with sources) so that :func:`load` reads it back identically.
        The (2.42) coefficients of :attr:`linear_leakage` are not TOML keys: :meth:`save` writes
        them as the sidecar file that :func:`load` attaches."""
        def fmt(v):
            if isinstance(v, bool):
                return "true" if v else "false"
            if isinstance(v, str):
                return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
            if isinstance(v, (list, tuple)):
                return "[" + ", ".join(fmt(x) for x in v) + "]"
            return repr(float(v)) if isinstance(v, float) else str(v)

        out = [f"# cyclerail parameter set '{self.name}'"]
        if self.linear_leakage is not None:
            out.append("# its linear HPP leakage coefficients (2.42) are in the sidecar NAME.leakage.json "
                       "(ParameterSet.save writes both files)")
        for sec, fields in SCHEMA.items():
            out.append(f"\n[{sec}]")
            for f in fields:
                full = f"{sec}.{f.key}"
                out.append(f"{f.key} = {{ value = {fmt(self.values[full])}, source = {fmt(self.sources.get(full, ''))} }}")
        return "\n".join(out) + "\n"


EDITED = " (edited)"  # the name suffix of a set changed by ParameterSet.replace


LINEAR_LEAKAGE_KEYS = ("a1_g_s_per_A", "a2_g_s_per_rpm", "a3_g_s_per_bar", "a4_g_s")


def leakage_sidecar(toml_path) -> Path:
    """Path of the thesis (2.42) leakage coefficients next to a parameter TOML: ``NAME.leakage.json``."""
    p = Path(toml_path)
    return p.with_name(p.stem + ".leakage.json")


def read_linear_leakage(toml_path) -> dict | None:
    """The (2.42) coefficients (file units, with ``source``) of the sidecar of ``toml_path``, or None."""
    side = leakage_sidecar(toml_path)
    if not side.is_file():
        return None
    try:
        d = json.loads(side.read_text())
        out = {k: float(d[k]) for k in LINEAR_LEAKAGE_KEYS}
    except (ValueError, KeyError, TypeError) as e:
        raise ParameterError(f"{side}: needs the numbers {', '.join(LINEAR_LEAKAGE_KEYS)} ({e})") from None
    bad = [k for k, v in out.items() if not math.isfinite(v)]
    if bad:
        raise ParameterError(f"{side}: {', '.join(bad)} must be finite numbers")
    out["source"] = str(d.get("source", side.name))
    return out


def default_set_name(model: str = "cycle") -> str:
    """Name of the shipped default set of ``model`` (``"cycle"`` or ``"mean-value"``): :data:`DEFAULT_SETS`."""
    try:
        return DEFAULT_SETS[model]
    except KeyError:
        raise ParameterError(f"model must be one of {', '.join(DEFAULT_SETS)}, got {model!r}") from None


def default_params(model: str = "cycle", overrides: dict | None = None) -> ParameterSet:
    """The shipped default set of ``model``, the one its commands use without ``--params``.

    For the mean-value model it is ``xpi_calibrated_linear``, fitted with the leakage law (2.42):
    ``simulate_mean_value(_batch)`` given no options run it with that law
    (:func:`cyclerail.meanvalue.default_options`), as ``cyclerail simulate --model mean-value`` and
    ``cyclerail stationary`` do; lower-level functions that take ``MeanValueOptions`` need
    ``leakage=cyclerail.meanvalue.preferred_leakage(ps)``."""
    return load(default_set_name(model), overrides)


def load(name_or_path: str | Path | None = None, overrides: dict | None = None) -> ParameterSet:
    """Load a built-in set by name or a TOML file by path; optional ``{'sec.key': value}`` overrides.

    Without a name: the shipped default of the cycle model (``default_set_name("cycle")``,
    ``xpi_calibrated_cycle``); ``load("xpi_default")`` is the uncalibrated reference set.

    A sidecar ``NAME.leakage.json`` next to the TOML (written by a calibration with the linear
    leakage (2.42)) is attached as :attr:`ParameterSet.linear_leakage`; a set without one inherits
    its ``base`` set's."""
    return _load(name_or_path, overrides, ())


def _load(name_or_path, overrides, chain: tuple) -> ParameterSet:
    """:func:`load`; ``chain``: the files and sets that named this one as their ``base`` (a cycle is an error)."""
    if name_or_path is None:
        name_or_path = default_set_name("cycle")
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ParameterError(f"parameter file not found: {p}")
        path, name = p, str(p)
    else:
        path, name = _builtin_path(str(name_or_path)), str(name_or_path)
    key = str(path.resolve())
    if key in chain:
        raise ParameterError(f"{name}: 'base' makes a cycle: {' -> '.join(chain)} -> {key}")
    doc = _read_toml(path)
    values, sources, problems = _flatten_file(doc, name)
    base = doc.get("base")
    if base is not None:
        if not isinstance(base, str):
            raise ParameterError(f"{name}: 'base' must be the name of a built-in set or a path")
        bp = Path(base)
        if not bp.is_absolute() and (path.parent / bp).suffix == ".toml" and (path.parent / bp).exists():
            base = str(path.parent / bp)
        bp = Path(base)
        if bp.suffix == ".toml" and not bp.is_file():
            raise ParameterError(f"{name}: base: parameter file not found: {base} (a relative path is taken from "
                                 f"the file's folder, {path.parent}, then from the working directory)")
        if not bp.suffix and not bp.exists():  # a built-in name: say which file asked for an unknown one
            try:
                _builtin_path(base)
            except ParameterError as exc:
                raise ParameterError(f"{name}: base: {exc}") from None
        b = _load(base, None, (*chain, key))
        inherited_leakage = b.linear_leakage
        merged_v, merged_s = dict(b.values), dict(b.sources)
        merged_v.update(values)
        merged_s.update({k: (s or f"{name}") for k, s in sources.items()})
        values, sources = merged_v, merged_s
    else:
        inherited_leakage = None
        sources = {k: (s or f"{name}") for k, s in sources.items()}
    own = read_linear_leakage(path)
    try:
        ps = ParameterSet.from_values(name, values, sources, problems)
    except ParameterError as exc:  # a range or relation error: say which file it came from
        raise ParameterError(str(exc) if str(exc).startswith(name) else f"{name}: {exc}") from None
    ps = dataclasses.replace(ps, linear_leakage=own if own is not None else inherited_leakage)
    return ps.replace(overrides) if overrides else ps
