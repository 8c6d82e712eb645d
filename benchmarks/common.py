"""Shared pieces of the benchmark suite: thesis reference figures, machine description, timing.

Timing rule (every case): the first call compiles and runs; then ``repeats`` further calls are
timed, each ending in ``jax.block_until_ready`` on the outputs, and the *median* is the figure.
``compile_s`` = first call − median (tracing + XLA compilation + the first run's extra cost).
Absolute seconds are recorded but never asserted: the machines are shared and noisy, so the suite
reports ratios measured side by side in one process.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from pathlib import Path

# Thesis Table 3.1 "Simulation speed for the two models" (section 3.5): mean value "<2" s/s,
# tested cycle 0.5 s, average simulation time 0.888 s; cycle ">2000" s/s, 0.08 s, 193 s.
THESIS = {
    "cycle": {"label": "thesis Table 3.1, cycle model (Simulink)", "printed": "> 2000",
              "tested_cycle_s": 0.08, "average_wall_s": 193.0},
    "mean-value": {"label": "thesis Table 3.1, mean-value model (Simulink)", "printed": "< 2",
                   "tested_cycle_s": 0.5, "average_wall_s": 0.888},
}
for _v in THESIS.values():
    _v["wall_per_sim_s"] = _v["average_wall_s"] / _v["tested_cycle_s"]  # 2412.5 and 1.776
THESIS_CYCLE_S_PER_S = THESIS["cycle"]["wall_per_sim_s"]
THESIS_MEAN_VALUE_S_PER_S = THESIS["mean-value"]["wall_per_sim_s"]

# where the shared test-cell data live (repository layout: ../shared next to the project)
REPO = Path(__file__).resolve().parents[1]
# (the package ships a copy of the training table, cyclerail.operating.TRAINING_POINTS_CSV; set
# CYCLERAIL_SHARED_DATA to read another folder's)
if "CYCLERAIL_SHARED_DATA" in os.environ:
    TRAIN_CSV = Path(os.environ["CYCLERAIL_SHARED_DATA"]) / "stationary_points_train.csv"
else:
    from cyclerail.operating import TRAINING_POINTS_CSV as TRAIN_CSV  # noqa: F401  (re-exported: benchmarks.cycle_speed)


def machine() -> dict:
    """CPU model, cores, devices, library versions, date and load (the machine is shared)."""
    import diffrax
    import jax
    import jaxlib
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        load = None
    vers = {}
    for mod in ("equinox", "optimistix", "lineax", "optax", "numpy"):
        try:
            vers[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover
            vers[mod] = None
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "backend": jax.default_backend(), "devices": jax.local_device_count(), "workers": _workers(),
            "python": sys.version.split()[0], "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "diffrax": diffrax.__version__, "scipy": scipy.__version__, **vers,
            "date": time.strftime("%Y-%m-%d %H:%M:%S %z"), "load_average_1_5_15min": load}


def _workers() -> int:
    from cyclerail.simulation import default_workers

    return default_workers()


def block(x):
    """``jax.block_until_ready`` on any output (numpy results pass through)."""
    import jax

    return jax.block_until_ready(x)


def measure(fn, repeats: int) -> dict:
    """First call (compile + run), then the median of ``repeats`` timed calls.

    Returns ``{"first_s", "wall_s" (median), "times_s", "repeats", "compile_s", "out"}`` where
    ``out`` is the last call's (blocked) output.
    """
    t = time.perf_counter()
    out = block(fn())
    first = time.perf_counter() - t
    times = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        out = block(fn())
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    return {"first_s": first, "wall_s": med, "times_s": times, "repeats": len(times),
            "compile_s": max(first - med, 0.0), "out": out}


def measure_compiled(jitted, args: tuple, repeats: int) -> dict:
    """Ahead-of-time: ``compile_s`` = ``jitted.lower(*args).compile()`` (tracing + XLA), then the
    median of ``repeats`` timed calls of the compiled executable (no untimed extra run: for the
    expensive batch cases). Same keys as :func:`measure`."""
    t = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - t
    times, out = [], None
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        out = block(compiled(*args))
        times.append(time.perf_counter() - t)
    med = statistics.median(times)
    return {"first_s": compile_s + times[0], "wall_s": med, "times_s": times, "repeats": len(times),
            "compile_s": compile_s, "out": out}


class Progress:
    """Progress lines on stderr: ``[bench  12.3 s] (3/9) message``."""

    def __init__(self, total: int, enabled: bool = True, stream=None):
        self.total, self.done, self.enabled = total, 0, enabled
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()

    def heartbeat(self, label: str, every_s: float = 30.0):
        """Context manager: a 'still running' line every ``every_s`` during one long compiled call."""
        import contextlib
        import threading

        @contextlib.contextmanager
        def cm():
            stop = threading.Event()
            t0 = time.perf_counter()

            def beat():
                while not stop.wait(every_s):
                    self(f"    ... {label}: still running, {time.perf_counter() - t0:.0f} s")

            th = threading.Thread(target=beat, daemon=True)
            if self.enabled:
                th.start()
            try:
                yield
            finally:
                stop.set()

        return cm()

    def __call__(self, msg: str, advance: bool = False):
        if advance:
            self.done += 1
        if self.enabled:
            print(f"[bench {time.perf_counter() - self.t0:7.1f} s] ({self.done}/{self.total}) {msg}",
                  file=self.stream, flush=True)


def row(case_id: str, group: int, label: str, **kw) -> dict:
    """One table row; ``status`` is ``"ok"``, ``"not available: ..."``, ``"failed: ..."`` or
    ``"invalid: ..."`` (measured, but not the run the case means: a drive cycle whose MDV tripped)."""
    r = {"id": case_id, "group": group, "case": label, "status": "ok"}
    r.update(kw)
    return r


def unavailable(case_id: str, group: int, label: str, reason: str) -> dict:
    return row(case_id, group, label, status=f"not available: {reason}")


def failed(case_id: str, group: int, label: str, exc: BaseException) -> dict:
    msg = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
    return row(case_id, group, label, status=f"failed: {msg}")
