"""cyclerail benchmarks (run from the repository root: ``python -m benchmarks.<name>``).

Speed goals live here, reported as ratios measured side by side in one run — never in timed tests.
"""
