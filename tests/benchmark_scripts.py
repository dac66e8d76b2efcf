"""Load a script of ``benchmarks/`` (not a package) as a module, for the tests that call its functions.

Importable from any test (``from benchmark_scripts import load_script``): pytest puts ``tests/`` on
the path for its conftest. Not in a conftest itself: pytest loads several ``conftest`` modules
under one name, and an import of the name gets whichever came last.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).parents[1] / "benchmarks"


def load_script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # as an import would: dataclasses look their module up there
    spec.loader.exec_module(module)
    return module
