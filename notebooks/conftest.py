"""Notebooks run on reduced sizes in the default suite (also when only ``notebooks/`` is collected).

Full sizes: ``CYCLERAIL_NB_SMALL=0`` or the slow lane (``pytest -m slow tests/test_notebooks_full.py``).
"""

import os

os.environ.setdefault("CYCLERAIL_NB_SMALL", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
