"""Test-session set-up shared by every module.

The repository root and tests/ go on ``sys.path`` once, here, before any test module is imported: the root
for ``bench`` (not an installed package), tests/ for ``helpers`` (what several modules share). Test modules
never import each other.
"""

from __future__ import annotations

import sys
from pathlib import Path

_TESTS = Path(__file__).resolve().parent
for _p in (str(_TESTS), str(_TESTS.parent)):
    if _p not in sys.path:
        sys.path.insert(0, _p)
