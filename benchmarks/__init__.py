"""cyclerail benchmarks (run from the repository root): ``python -m benchmarks [--quick]`` or ``cyclerail bench``.

The suite (:mod:`benchmarks.suite`) measures, side by side in one run, the cycle model (one point,
the 41-point batch on one and on all host devices), the mean-value model, the same cycle-model
equations under scipy ``solve_ivp``, stationary solves, a calibration step and compile times,
and reports them as ratios and against the thesis' Table 3.1. Speed goals live here — never in
timed tests. ``python -m benchmarks.solver_compare`` compares solver implementations.
"""
