"""Built-in characters, model input (OBJ/PLY/OFF, TGF, DMAT) and automatic skinning weights."""
from .model import Model
from .characters import armadillo_like, bone_parents, hand_like

__all__ = ["Model", "armadillo_like", "hand_like", "bone_parents"]
