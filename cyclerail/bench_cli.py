"""``cyclerail bench``: the benchmark suite of the repository's ``benchmarks/`` folder.

``benchmarks/`` is not part of the installed package (it times the package; it is not used by
it): the command finds it next to the ``cyclerail/`` source folder (an editable install or a
clone) or in the current directory, and runs :func:`benchmarks.suite.run_from_args` — the same
as ``python -m benchmarks`` from the repository root, with the same options.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path


def _candidates() -> list[Path]:
    here = Path(__file__).resolve().parent.parent
    return [here, Path.cwd()]


def locate_suite():
    """Import ``benchmarks.suite`` from the repository; ``None, reason`` when it is not there."""
    for root in _candidates():
        if (root / "benchmarks" / "suite.py").is_file():
            if str(root) not in sys.path:
                sys.path.insert(0, str(root))
            mod = importlib.import_module("benchmarks.suite")
            if Path(mod.__file__).resolve().parent.parent != root.resolve():
                return None, (f"a different 'benchmarks' package ({mod.__file__}) shadows the repository's "
                              f"{root / 'benchmarks'}")
            return mod, None
    where = " or ".join(str(r / "benchmarks") for r in _candidates())
    return None, (f"the benchmark suite was not found ({where}): it ships with the source repository; "
                  "run `cyclerail bench` from a clone or an editable install (pip install -e .)")


def add_bench_parser(sub) -> None:
    desc = ("Benchmark suite: cycle model vs mean-value model vs scipy solve_ivp on the same equations, "
            "stationary solves, a calibration step, compile times; JSON + markdown table with the machine "
            "description and the thesis' Table 3.1 reference rows (= python -m benchmarks).")
    b = sub.add_parser("bench", help="speed benchmarks (cycle vs mean-value vs scipy), JSON + markdown table",
                       description=desc)
    suite, why = locate_suite()
    if suite is None:
        b.description = f"{desc} Not available here: {why}."
        b.add_argument("args", nargs=argparse.REMAINDER, help="the suite's options (python -m benchmarks --help)")
        b.set_defaults(func=lambda a: _missing(why))
        return
    suite.add_arguments(b)
    b.set_defaults(func=suite.run_from_args)


def _missing(why: str) -> int:
    print(f"error: {why}", file=sys.stderr)
    return 2
