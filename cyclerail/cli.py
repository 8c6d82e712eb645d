"""The ``cyclerail`` command line.

Subcommands::

    cyclerail params list                                     the built-in parameter sets, what each is for
    cyclerail params show [NAME|FILE] [--set key=value ...]   print a parameter set with units and sources
    cyclerail params check FILE                               validate a parameter file
    cyclerail fluid [--out DIR]                               fluid properties over a p,T grid (+ PNG)
    cyclerail simulate ...                                    cycle or mean-value simulation (see --help)
    cyclerail compare [--out DIR]                             cycle vs mean-value model, thesis App. D points
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

from cyclerail import __version__
from cyclerail.compare import add_compare_parser
from cyclerail.simulate_cli import add_simulate_parser
from cyclerail.stationary_cli import add_calibrate_parser, add_stationary_parser
from cyclerail.bench_cli import add_bench_parser
from cyclerail.control_cli import add_closed_loop_parser, add_linearize_parser


def check_out_dir(path, option: str = "--out") -> Path:
    """An ``--out`` directory: an existing, writable directory or one that can be created; else a
    ParameterError naming the path (exit status 2), before any computation. Not created here."""
    import os

    from cyclerail.parameters import ParameterError

    out = Path(path)
    if out.exists():
        if not out.is_dir():
            raise ParameterError(f"{option} {path}: exists and is not a directory")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ParameterError(f"{option} {path}: the directory is not writable")
        return out
    return _check_creatable(out, option, path, "cannot create the directory")


def check_out_file(path, option: str = "--out") -> Path:
    """A file to write at the end of a run: not a directory, in a directory that exists or can be
    created and is writable; else a ParameterError naming ``option`` and the path (exit status 2),
    before any computation. Nothing is created here."""
    import os

    from cyclerail.parameters import ParameterError

    out = Path(path)
    if out.is_dir():
        raise ParameterError(f"{option} {path}: is a directory; give the path of the file to write")
    if out.exists() and not os.access(out, os.W_OK):
        raise ParameterError(f"{option} {path}: the file exists and is not writable")
    return _check_creatable(out, option, path, "cannot write there")


def _check_creatable(out: Path, option: str, path, cannot: str) -> Path:
    """``out``'s nearest existing folder is a writable directory (what ``out`` is created in)."""
    import os

    from cyclerail.parameters import ParameterError

    parent = next(q for q in out.absolute().parents if q.exists())
    if not parent.is_dir():
        raise ParameterError(f"{option} {path}: {cannot}, {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ParameterError(f"{option} {path}: {cannot}, {parent} is not writable")
    return out


def _parse_sets(items: list[str] | None) -> dict:
    """``--set section.key=value`` -> {key: value}; values parsed as TOML-like literals."""
    out = {}
    for item in items or []:
        if "=" not in item:
            from cyclerail.parameters import ParameterError

            raise ParameterError(f"--set expects section.key=value, got '{item}'")
        k, v = item.split("=", 1)
        v = v.strip()
        low = v.lower()
        if low in ("true", "false"):
            out[k.strip()] = low == "true"
            continue
        try:
            out[k.strip()] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k.strip()] = v
    return out


def _load_params(name: str, sets: list[str] | None):
    from cyclerail.parameters import load

    return load(name, overrides=_parse_sets(sets) or None)


def cmd_params_list(a) -> int:
    """The built-in sets: name, the model whose default it is (or the reference set), and the
    first line of its file's header comment."""
    from importlib import resources

    from cyclerail.parameters import DEFAULT_SETS, REFERENCE_SET, builtin_names

    role = {v: f"default of the {k} model" for k, v in DEFAULT_SETS.items()}
    role[REFERENCE_SET] = "the uncalibrated reference set"
    names = builtin_names()
    w = max(map(len, names))
    for name in names:
        text = (resources.files("cyclerail.parameters") / f"{name}.toml").read_text(encoding="utf-8")
        head = next((ln.lstrip("# ").strip() for ln in text.splitlines() if ln.startswith("#") and ln.strip("# ")),
                    "")
        head = head.removeprefix("cyclerail parameter set: ").removeprefix("cyclerail built-in parameter set ")
        print(f"{name:<{w}}  {role.get(name, ''):<32}  {head}")
    print("(cyclerail params show NAME prints a set with units and sources; --params NAME or a .toml file "
          "selects one in the other commands)")
    return 0


def cmd_params_show(a) -> int:
    ps = _load_params(a.name, a.set)
    print(ps.show())
    return 0


def cmd_params_check(a) -> int:
    ps = _load_params(a.file, a.set)
    n = len(ps.values)
    missing = [k for k, s in ps.sources.items() if not s]
    print(f"{a.file}: OK ({n} values, SI pytree built)")
    if missing:
        print(f"note: {len(missing)} values have no recorded source: {', '.join(missing[:5])}...")
    return 0


def cmd_fluid(a) -> int:
    from cyclerail.fluid import load_fluid
    from cyclerail.fluid_report import fluid_report, fluid_table

    from cyclerail.fluid import DATA_DIR
    from cyclerail.parameters import ParameterError

    try:
        fluid, _ = load_fluid(a.fluid)
    except FileNotFoundError:
        names = sorted(p.stem.removeprefix("fluid_") for p in DATA_DIR.glob("fluid_*.toml"))
        raise ParameterError(f"--fluid: no fluid data set {a.fluid!r} (built-in: {', '.join(names)}; "
                             f"or a path to a .toml file)") from None
    except ValueError as exc:
        raise ParameterError(f"--fluid: {exc}") from None
    pressures = [1.0, 250.0, 500.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0]
    temps = [20.0, 40.0, 60.0, 80.0, 100.0, 120.0]
    print(fluid_table(fluid, pressures, temps))
    if a.out:
        for p in fluid_report(fluid, Path(a.out)):
            print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="cyclerail",
        description="Crank-angle-resolved, differentiable simulator of a diesel common-rail system.",
    )
    ap.add_argument("--version", action="version", version=f"cyclerail {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("params", help="list, show or check parameter sets")
    p.set_defaults(func=lambda a: (p.print_help(sys.stderr), 2)[1])  # no ACTION: usage, exit status 2
    psub = p.add_subparsers(dest="params_command", metavar="ACTION")
    pl = psub.add_parser("list", help="the built-in parameter sets and what each is for")
    pl.set_defaults(func=cmd_params_list)
    ps = psub.add_parser("show", help="print a parameter set with units and provenance")
    ps.add_argument("name", nargs="?", default=None,
                    help="built-in set name or TOML file (default: the shipped default, xpi_calibrated_cycle; "
                         "xpi_default is the uncalibrated reference set)")
    ps.add_argument("--set", action="append", metavar="KEY=VALUE", help="override, e.g. rail.volume_cm3=40")
    ps.set_defaults(func=cmd_params_show)
    pc = psub.add_parser("check", help="validate a parameter file")
    pc.add_argument("file", help="parameter-set TOML file (or a built-in set name)")
    pc.add_argument("--set", action="append", metavar="KEY=VALUE", help="override, e.g. rail.volume_cm3=40 "
                    "(repeatable), validated with the file")
    pc.set_defaults(func=cmd_params_check)

    f = sub.add_parser("fluid", help="fluid properties over a pressure/temperature grid")
    f.add_argument("--fluid", default="iso4113", help="fluid data set name or TOML path")
    f.add_argument("--out", help="directory for fluid_properties.csv and .png")
    f.set_defaults(func=cmd_fluid)

    add_simulate_parser(sub)
    add_bench_parser(sub)
    add_linearize_parser(sub)
    add_closed_loop_parser(sub)
    add_compare_parser(sub)
    add_stationary_parser(sub)
    add_calibrate_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    from cyclerail.parameters import ParameterError

    ap = build_parser()
    a = ap.parse_args(argv)
    if not getattr(a, "func", None):
        ap.print_help()
        return 2
    from cyclerail.meanvalue import SimulationError as MeanValueSolveError
    from cyclerail.simulation import SimulationError

    import warnings

    try:
        with warnings.catch_warnings():  # (restores the process's warning display on the way out)
            # cyclerail's own warnings (a misspelt input column, a law that differs from a set's)
            # read as notes on stderr, without Python's file:line prefix; any other warning (NumPy,
            # JAX, ...) is shown as Python shows it
            shown = warnings.showwarning

            def show(message, category, filename, lineno, file=None, line=None):
                if issubclass(category, UserWarning) and Path(__file__).parent.name in Path(filename).parts:
                    print(f"note: {message}", file=sys.stderr)
                else:
                    shown(message, category, filename, lineno, file, line)

            warnings.showwarning = show
            return int(a.func(a) or 0)
    except ParameterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (SimulationError, MeanValueSolveError) as exc:  # a solver failure: the message names the point
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:  # Ctrl-C: no traceback (calibrate names its checkpoint itself)
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`cyclerail params show | head`): stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
