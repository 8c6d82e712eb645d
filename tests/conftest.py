"""Test configuration: float64 physics, strict dtype promotion, the `slow` lane."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("CYCLERAIL_NB_SMALL", "1")  # notebooks run on reduced sizes in the suite
# two host devices, as the cyclerail command uses on this 2-core class of machine: exercises sharding
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import cyclerail  # noqa: E402,F401  (import also enables x64 for the package itself)
