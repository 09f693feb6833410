"""Load a script of tools/ as a module, for the tests of benchmarks and diagnostics."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def load_tool(name: str) -> ModuleType:
    """``tools/<name>.py`` imported as module ``name`` (once per process: the first load is
    kept in ``sys.modules``, so a dataclass or enum it defines is one class for every test)."""
    if name in sys.modules:
        return sys.modules[name]
    path = ROOT / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"tools/{name}.py: expected a Python script, found none at {path}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
