"""Where things live: the shared test models (``../shared/data`` beside the repository),
the bundled scenes, and the default results folder.

The shared files may not be committed; code that needs them asks
:func:`shared_data_dir` and skips, saying why, when it returns ``None``.
Installed from a wheel, primo has no repository: the scenes ship as the package
``primo.scenes`` and results default to ``./primo-out`` (never into site-packages).
"""
from __future__ import annotations

import os
from pathlib import Path

_REPO = Path(__file__).resolve().parents[1]

__all__ = ["shared_data_dir", "shared_file", "checkout_root", "scenes_dir", "results_root"]


def checkout_root() -> Path | None:
    """The repository folder when primo runs from a checkout (editable install, ``PYTHONPATH``), else ``None``."""
    return _REPO if (_REPO / "pyproject.toml").is_file() and (_REPO / "scenes").is_dir() else None


def scenes_dir() -> Path:
    """The bundled scenes: ``primo/scenes`` in an installed wheel, the repository's ``scenes/`` in a checkout."""
    packaged = Path(__file__).resolve().parent / "scenes"
    return packaged if packaged.is_dir() else _REPO / "scenes"


def results_root() -> Path:
    """Default parent of output folders: ``<repo>/results`` in a checkout, else ``./primo-out``."""
    root = checkout_root()
    return root / "results" if root is not None else Path.cwd() / "primo-out"


def shared_data_dir() -> Path | None:
    """Return the shared data folder, or ``None`` when it is absent.

    ``$PRIMO_SHARED_DATA`` overrides the default ``<repo>/../shared/data``.
    """
    env = os.environ.get("PRIMO_SHARED_DATA")
    path = Path(env) if env else _REPO.parent / "shared" / "data"
    return path if path.is_dir() else None


def shared_file(relative: str) -> Path | None:
    """Return ``shared_data_dir() / relative`` if that file exists, else ``None``."""
    root = shared_data_dir()
    if root is None:
        return None
    path = root / relative
    return path if path.is_file() else None
