"""Cycle model vs mean-value model at the thesis' comparison points (thesis App. D, Figs 3.1 and 3.6).

The thesis compared its Simulink cycle and mean-value models with GT-FUEL at 12 stationary points
(IMV area in % of the maximum, speed, rail fixed at 1500 bar; ``../shared/data/
comparison_points_appendix_d.csv``): HPP inlet flow within 1 % except near zero flow (case 7,
IMV closed), Fig. 3.6, and the pressure before the IMV, Fig. 3.1. Here the two models of *this*
package are compared the same way — two assemblies of the same kernels and parameter set, so a
difference is the time-averaging of the pump itself (cycle model: valve dynamics, plunger
lift-off, cavitation; mean-value model: the thesis's ideal one-way ICV at full lift, geometric
flow (2.31)–(2.32), (2.29) end-of-discharge pressure).

:func:`compare_models` runs both (the cycle model as one batched call in fixed-rail mode, means
over the revolutions after the warm-up; the mean-value model fixed-rail, means over the second
half of its run) and returns one row per case; :func:`write_comparison` writes the table (CSV,
JSON, markdown) and a bar plot per quantity. CLI: ``cyclerail compare --out DIR``.
"""

from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np

from cyclerail.operating import read_points_csv

__all__ = ["QUANTITIES", "compare_models", "write_comparison", "DEFAULT_POINTS"]

# a copy of ../shared/data/comparison_points_appendix_d.csv (thesis App. D), shipped with the package
DEFAULT_POINTS = Path(__file__).parent / "data" / "comparison_points_appendix_d.csv"

# quantity -> (cycle-model key, mean-value key, unit, label)
QUANTITIES = {
    "hpp_inlet": ("means", "hpp_inlet", "g/s", "HPP inlet flow (ICV)"),
    "hpp_delivered": ("means", "hpp_delivered", "g/s", "HPP delivered flow (OCV)"),
    "hpp_leakage": ("means", "hpp_leakage", "g/s", "plunger leakage"),
    "p_before_imv": ("summary", "mean_p_lp1_bar", "bar", "pressure before the IMV"),
    "p_hpp_gallery": ("summary", "mean_p_lp2_bar", "bar", "pressure in the HPP gallery (after the IMV)"),
}


def _get(res, where, key, i=None):
    d = getattr(res, where)
    v = np.asarray(d[key], dtype=float)
    return float(v if i is None else v[i])


def compare_models(params, points=None, *, revolutions: int = 6, warmup_revolutions: int = 2,
                   save_step_deg: float = 1.0, mv_duration_s: float = 1.0, cycle_options=None, mv_options=None, progress=None) -> list[dict]:
    """Both models at each point of a table (default: thesis App. D), rail fixed.

    Args:
        params: ParameterSet (or SI pytree).
        points: CSV path (columns as the shared data: ``imv_area_percent`` or ``imv_current_A``,
            ``engine_speed_rpm``, ``rail_pressure_bar``[, ``injection_time_ms``]) or
            ``(batched OperatingPoint, rows)``.
        revolutions / warmup_revolutions: cycle-model run per point (means over the rest).
        mv_duration_s: mean-value run per point (means over the second half).
    Returns:
        one dict per point: the input row, ``<q>_cycle``, ``<q>_mean_value`` and ``<q>_rel_diff``
        (mean-value minus cycle, relative to the cycle value) for every quantity of
        :data:`QUANTITIES`.
    """
    from cyclerail.meanvalue import MeanValueOptions, simulate_mean_value_batch
    from cyclerail.simulation import SolverOptions, simulate_batch

    if points is None or isinstance(points, (str, Path)):
        ops, rows = read_points_csv(points or DEFAULT_POINTS, required=("rail_pressure_bar",))  # (held rail)
    else:
        ops, rows = points
    cyc = simulate_batch(params, ops, revolutions=revolutions, warmup_revolutions=warmup_revolutions,
                         save_step_deg=save_step_deg, fixed_rail=True, options=cycle_options or SolverOptions(),
                         progress=progress)
    mv = simulate_mean_value_batch(params, ops, mv_duration_s, fixed_rail=True,
                                   options=mv_options or MeanValueOptions())
    out = []
    for i, row in enumerate(rows):
        r = dict(row)
        for q, (where, key, _, _) in QUANTITIES.items():
            mv_key = key
            a = _get(cyc, where, key, i)
            b = _get(mv, where, mv_key, i)
            r[f"{q}_cycle"] = a
            r[f"{q}_mean_value"] = b
            r[f"{q}_rel_diff"] = (b - a) / abs(a) if abs(a) > 1e-9 else math.nan
        r["cycle_cavitation_share"] = float(np.max(np.asarray(cyc.summary["cavitation_share"])[i]))
        r["mean_value_geometric_limit_share"] = float(np.asarray(mv.summary["geometric_limit_share"])[i])
        out.append(r)
    return out


def markdown_table(rows: list[dict]) -> str:
    by_current = bool(rows) and "imv_area_percent" not in rows[0] and "imv_current_A" in rows[0]
    head = ["case", "IMV A" if by_current else "IMV %", "rpm"]
    for q, (_, _, unit, _) in QUANTITIES.items():
        head += [f"{q} cycle ({unit})", f"{q} MV ({unit})", "Δ %"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r.get("case", "")), str(r.get("imv_area_percent", r.get("imv_current_A", ""))),
                 str(r.get("engine_speed_rpm", ""))]
        for q in QUANTITIES:
            d = r[f"{q}_rel_diff"]
            cells += [f"{r[f'{q}_cycle']:.3f}", f"{r[f'{q}_mean_value']:.3f}",
                      "—" if not np.isfinite(d) else f"{100 * d:+.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_INT = re.compile(r"[-+]?\d+")
_FLOAT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _number(v):
    """A CSV cell of the input table as the number it holds, for the JSON (``"9"`` → 9, ``"1.5e3"``
    → 1500.0); other text, and integers written with leading zeros (``"007"``: an identifier),
    ``nan`` or ``1_000``, as it is."""
    if not isinstance(v, str):
        return v
    t = v.strip()
    if re.fullmatch(r"[-+]?0\d+", t):
        return v
    if _INT.fullmatch(t):
        return int(t)
    if _FLOAT.fullmatch(t):
        return float(t)
    return v


def file_row(r: dict, numbers: bool = True) -> dict:
    """A row of :func:`compare_models` as the files write it: every result column with its unit
    (``hpp_inlet_cycle_g_s``, ``p_before_imv_mean_value_bar``), the relative difference in percent
    (``hpp_inlet_diff_percent``: mean-value minus cycle, over the cycle value; NaN where the cycle
    value is ~0); the input columns as numbers where they hold one (``numbers``, the JSON) or as
    read (the CSV: a pass-through column is written as it came)."""
    out = {}
    results = {f"{q}_{m}": (q, m) for q in QUANTITIES for m in ("cycle", "mean_value", "rel_diff")}
    for k, v in r.items():
        if k not in results:
            out[k] = _number(v) if numbers else v
            continue
        q, m = results[k]
        if m == "rel_diff":
            out[f"{q}_diff_percent"] = 100.0 * v
        else:
            out[f"{q}_{m}_{QUANTITIES[q][2].replace('/', '_')}"] = v
    return out


def write_comparison(rows: list[dict], out_dir, plots: bool = True, record: dict | None = None) -> list[Path]:
    """``comparison.csv``, ``comparison.json``, ``comparison.md`` and ``comparison.png`` (bars per
    case, both models, one panel per quantity — thesis Figs 3.6 and 3.1). The CSV and JSON carry
    the unit in every result column (:func:`file_row`); the JSON is ``{"record": record, "rows":
    [...]}``, ``record`` what the CLI ran (parameter set, run lengths, versions)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    frows = [file_row(r) for r in rows]
    cols = list(frows[0])
    p = out / "comparison.csv"
    with open(p, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        cell = lambda v: "" if isinstance(v, float) and v != v else (f"{v:.6g}" if isinstance(v, float) else v)  # noqa: E731
        w.writerows([{k: cell(v) for k, v in file_row(r, numbers=False).items()} for r in rows])
    paths.append(p)
    p = out / "comparison.json"
    from cyclerail.simulation import strict_json

    p.write_text(strict_json({"record": record or {}, "rows": frows}))  # (NaN differences -> null)
    paths.append(p)
    p = out / "comparison.md"
    p.write_text(markdown_table(rows) + "\n")
    paths.append(p)
    if plots:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = len(QUANTITIES)
        fig, axes = plt.subplots(n, 1, figsize=(10, 2.6 * n), sharex=True)
        x = np.arange(len(rows))
        labels = [str(r.get("case", i + 1)) for i, r in enumerate(rows)]
        for ax, (q, (_, _, unit, label)) in zip(axes, QUANTITIES.items()):
            a = [r[f"{q}_cycle"] for r in rows]
            b = [r[f"{q}_mean_value"] for r in rows]
            ax.bar(x - 0.2, a, 0.4, label="cycle model")
            ax.bar(x + 0.2, b, 0.4, label="mean-value model")
            ax.set_ylabel(unit)
            ax.set_title(label, fontsize=10)
        axes[0].legend(ncol=2, fontsize=8)
        axes[-1].set_xticks(x, labels)
        axes[-1].set_xlabel("case (thesis App. D)")
        fig.tight_layout()
        p = out / "comparison.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def add_compare_parser(sub) -> None:
    c = sub.add_parser("compare", help="cycle vs mean-value model at the thesis App. D points (Figs 3.1, 3.6)")
    c.add_argument("--points", default=None, help="points CSV (default: the thesis App. D table shipped "
                   f"with the package, {DEFAULT_POINTS.name})")
    c.add_argument("--params", default="xpi_default",
                   help="parameter set name or TOML file (default: the uncalibrated reference set xpi_default, "
                        "the thesis's values: App. D compares the two models on one set, and the shipped "
                        "calibrations differ per model)")
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="parameter override")
    c.add_argument("--revolutions", type=int, default=6,
                   help="cycle-model run length per point (default %(default)s)")
    c.add_argument("--warmup-revolutions", type=int, default=2,
                   help="revolutions the cycle means skip (default %(default)s; 0 puts the start-up "
                        "transient into the means)")
    c.add_argument("--out", default="cyclerail-compare", help="output directory (default %(default)s)")
    c.add_argument("--no-plots", action="store_true", help="skip comparison.png")
    c.set_defaults(func=cmd_compare)


def cmd_compare(a) -> int:
    from cyclerail import parameters
    from cyclerail.cli import _parse_sets

    from cyclerail.parameters import ParameterError
    from cyclerail.simulate_cli import _versions

    ps = parameters.load(a.params, overrides=_parse_sets(a.set) or None)
    pts = a.points or DEFAULT_POINTS
    if not Path(pts).exists():
        raise ParameterError(f"--points: no such file {pts}")  # exit status 2, as every input error
    from cyclerail.cli import check_out_dir

    check_out_dir(a.out)  # (before minutes of cycle-model runs)
    print(f"comparing the cycle and mean-value models at the points of {pts} ...", flush=True)
    rows = compare_models(ps, pts, revolutions=a.revolutions, warmup_revolutions=a.warmup_revolutions,
                          progress=lambda d, t: print(f"  cycle model {d}/{t} points", flush=True))
    print(markdown_table(rows))
    record = {"parameters": ps.name, "overrides": _parse_sets(a.set), "points": str(pts),
              "cycle_model": {"revolutions": a.revolutions, "warmup_revolutions": a.warmup_revolutions,
                              "rail": "fixed at each point's rail_pressure_bar"},
              "mean_value_model": {"duration_s": 1.0, "means": "over the second half", "leakage": "physical"},
              "versions": _versions()}
    for p in write_comparison(rows, a.out, plots=not a.no_plots, record=record):
        print(f"wrote {p}")
    return 0
