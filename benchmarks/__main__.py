"""``python -m benchmarks [--quick] [--out DIR] [--cases ...]``: the benchmark suite (benchmarks/suite.py)."""

import sys

from benchmarks.suite import main

sys.exit(main())
