"""cyclerail: crank-angle-resolved, differentiable simulator of a diesel common-rail system.

Importing cyclerail switches JAX to float64 (pressures of 1e8 Pa in cm³ volumes need it).
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
