"""Built-in characters, model input (OBJ/PLY/OFF, TGF, DMAT) and automatic skinning weights.

The package itself loads only :class:`Model`: the characters (``primo.models.characters``)
need scipy and scikit-image, which ``primo --help`` and the model catalogue do not.
"""
from .model import Model

__all__ = ["Model"]
