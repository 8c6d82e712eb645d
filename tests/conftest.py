"""Test configuration: float64 physics, the `slow` lane (see pyproject); the package's default of one
host device (the several-device path runs in a subprocess, tests/test_cycle_batch.py).

JAX's strict dtype promotion (``jax_numpy_dtype_promotion='strict'``) is *not* enabled: it fights
the libraries — interpax's spline evaluation (used by the IMV curve and the tabulated cam law)
raises ``TypePromotionError: Input dtypes ('float64', 'int64')`` inside ``interpax/_spline.py``
under it (checked with jax 0.10.2, interpax 0.3.16).
"""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("CYCLERAIL_NB_SMALL", "1")  # notebooks run on reduced sizes in the suite

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import cyclerail  # noqa: E402,F401  (import also enables x64 for the package itself)

# create the CPU client now, with XLA's default thread pool: importing cyclerail runs no JAX
# computation, and a test that called `cyclerail simulate --model mean-value` in-process first
# would otherwise give its whole pytest worker a one-thread pool (cyclerail.runtime)
jax.devices()
