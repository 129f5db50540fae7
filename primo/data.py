"""Where the shared test models live (``../shared/data`` beside the repository).

The files there may not be committed; code that needs them asks
:func:`shared_data_dir` and skips, saying why, when it returns ``None``.
"""
from __future__ import annotations

import os
from pathlib import Path

_REPO = Path(__file__).resolve().parents[1]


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
