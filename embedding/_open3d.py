"""open3d's compiled core without its visualisation stack.

``import open3d`` also imports ``open3d.visualization``, which pulls in dash,
plotly, pydantic and flask: 0.2-0.5 s of a run that only ray-casts and
samples. :func:`open3d_core` loads the compiled module ``open3d.pybind``
alone, registered under its own name, so that a later full ``import open3d``
reuses it (loading the extension twice would register its types twice). It
has the same ``geometry``, ``utility``, ``core`` and ``t`` attributes as the
package. Anything unexpected falls back to the full import.
"""
from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path
from types import ModuleType


def open3d_core() -> ModuleType:
    """The ``open3d`` package if already imported, else its compiled core ``open3d.pybind``."""
    if "open3d" in sys.modules:
        return sys.modules["open3d"]
    if "open3d.pybind" in sys.modules:
        return sys.modules["open3d.pybind"]
    try:
        spec = importlib.util.find_spec("open3d")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("open3d is not installed: pip install open3d")
    folder = Path(next(iter(spec.submodule_search_locations)))
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / f"pybind{suffix}"
        if path.is_file():
            break
    else:  # a layout we do not know: the full import (heavy: dash, plotly) is slower but works
        import open3d

        return open3d
    core_spec = importlib.util.spec_from_file_location("open3d.pybind", path)
    module = importlib.util.module_from_spec(core_spec)
    sys.modules["open3d.pybind"] = module
    try:
        core_spec.loader.exec_module(module)
    except BaseException:
        del sys.modules["open3d.pybind"]
        raise
    return module
