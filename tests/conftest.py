"""Puts this folder on ``sys.path`` so that ``sweep_fakes`` imports in the tests and in spawn workers.

Spawned processes (process pool, Dask nanny workers) start with the parent's ``sys.path``, so the
fake episode functions pickle by reference and import there as well.
"""

import sys
from pathlib import Path

TESTS = str(Path(__file__).resolve().parent)
if TESTS not in sys.path:
    sys.path.insert(0, TESTS)
