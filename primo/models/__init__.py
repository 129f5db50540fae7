"""Built-in characters, model input (OBJ/PLY/OFF, TGF, DMAT) and automatic skinning weights.

The names below load their module on first use: ``primo --help`` and the model catalogue
import this package without building characters (which needs scipy and scikit-image).
"""
from __future__ import annotations

import importlib

from .model import Model

#: public name -> module that defines it
_EXPORTS: dict[str, str] = {"armadillo_like": "primo.models.characters", "hand_like": "primo.models.characters",
                            "bone_parents": "primo.models.characters"}

__all__ = ["Model", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'primo.models' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # next time, no __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
