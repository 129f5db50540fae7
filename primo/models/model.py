"""The rigged character that every stage takes: a surface, a skeleton, weights."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Model:
    """A closed triangle surface with its skeleton and skinning weights.

    Attributes
    ----------
    V : (m, 3) float64
        Rest vertex positions.
    F : (f, 3) int64
        Triangles, counter-clockwise seen from outside (outward normals).
    C : (j, 3) float64 or None
        Joint positions of the skeleton.
    BE : (b, 2) int64 or None
        Bones as (parent joint, child joint); bone order is the weight column order.
    W : (m, b) float64 or None
        Skinning weights; rows sum to 1.
    bone_names : list of str
        One name per bone (``bone0`` ... when the source gives none).
    name : str
        What the model is called in reports.
    source : str or None
        The mesh file it was read from, for messages (None when built in code).
    """

    V: np.ndarray
    F: np.ndarray
    C: np.ndarray | None = None
    BE: np.ndarray | None = None
    W: np.ndarray | None = None
    bone_names: list[str] = field(default_factory=list)
    name: str = "model"
    source: str | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.V.shape[0])

    @property
    def n_bones(self) -> int:
        return 0 if self.BE is None else int(self.BE.shape[0])
