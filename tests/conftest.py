"""Test configuration: float64 physics, strict dtype promotion, the `slow` lane."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import cyclerail  # noqa: E402,F401  (import also enables x64 for the package itself)
