"""cyclerail: crank-angle-resolved, differentiable simulator of a diesel common-rail system.

Importing cyclerail switches JAX to float64 (pressures of 1e8 Pa in cm³ volumes need it). Batches
of operating points use the cores by threads on one host device (``simulation._Threaded``,
``CYCLERAIL_WORKERS`` sets the number). ``CYCLERAIL_HOST_DEVICES=N`` (read only if JAX has not
been imported yet) asks XLA for N host devices instead; a batch is then spread over them. It is
not the default: graph-mode programs such as the mean-value model run up to 2× slower in a
process with several host devices (measured, see ``simulation._Threaded``). Importing runs no
JAX computation, so :func:`cyclerail.runtime.serial_cpu_runtime` (a one-thread XLA pool for long
sequential runs, ~1.4× faster mean-value drive cycles) can still be called after it.
"""

import os
import sys

if "jax" not in sys.modules and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    _n = os.environ.get("CYCLERAIL_HOST_DEVICES", "1")
    if _n != "1":
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={_n}").strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from cyclerail.operating import OperatingPoint, operating_point, read_points_csv, stack  # noqa: E402
from cyclerail.parameters import ParameterError, ParameterSet, default_params, load as load_params  # noqa: E402
from cyclerail.simulation import CycleResult, SimulationError, SolverOptions, simulate, simulate_batch  # noqa: E402
from cyclerail import runtime  # noqa: E402

__all__ = [
    "OperatingPoint", "operating_point", "read_points_csv", "stack", "ParameterError", "ParameterSet",
    "load_params", "default_params", "CycleResult", "SimulationError", "SolverOptions", "simulate", "simulate_batch", "runtime",
]
