"""Puts this checkout's root on sys.path, for the benchmarks that import `experiments`.

The experiment code runs from a clone and is not installed (the wheel is the library
alone), and `python benchmarks/X.py` puts only benchmarks/ on the path. Imported before
any `experiments` import: `import _repo  # noqa: F401`.
"""

import sys
from pathlib import Path

ROOT = str(Path(__file__).resolve().parent.parent)
if ROOT not in sys.path:
  sys.path.insert(0, ROOT)
