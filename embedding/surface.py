"""Per-surface analysis shared by every precompute on that surface: edges, adjacency, cotangent weights.

It depends on the rest mesh only, not on the centres, so a character computes it
once, when the model is loaded, and passes it to each
:func:`embedding.rbf.multi_domain_rbf_precompute` (e.g. when sweeping the number
of centres). That includes the row-normalised cotangent weights of every vertex
(the Jacobi step of formula (2) for any band), so the per-embedding smoothing
precompute only picks the band's rows. A precompute not given a ``Surface``
computes it and counts it in its init time (stage ``surface``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ._validate import as_faces, as_points
from .domains import adjacency, unique_edges
from .smoothing import cotangent_weights, normalise_rows


@dataclass(frozen=True)
class Surface:
    """Mesh-only data of a rest surface.

    Attributes
    ----------
    V : (m, 3) float64, F : (f, 3) int64
    E : (e, 2) int64
        Undirected edges, ``E[:, 0] < E[:, 1]``.
    edge_length : (e,) float64
    A : (m, m) bool CSR
        Vertex adjacency.
    cot : (m, m) float64 CSR
        Cotangent weights, clamped to at least ``clamp``.
    cot_rows : (m, m) float64 CSR
        ``cot`` with every row divided by its sum (rows of vertices without a
        positive-weight neighbour left zero): one Jacobi step of formula (2).
    degree : (m,) float64
        Row sums of ``cot``.
    clamp : float or None
    init_ms : float
    """

    V: np.ndarray
    F: np.ndarray
    E: np.ndarray
    edge_length: np.ndarray
    A: sp.csr_matrix
    cot: sp.csr_matrix
    cot_rows: sp.csr_matrix
    degree: np.ndarray
    clamp: float | None
    init_ms: float

    def matches(self, V: np.ndarray, F: np.ndarray) -> bool:
        """Whether this analysis was made for the mesh ``(V, F)``."""
        return (self.V is V or np.array_equal(self.V, V)) and (self.F is F or np.array_equal(self.F, F))


def surface_precompute(V: np.ndarray, F: np.ndarray, *, clamp: float | None = 1e-3) -> Surface:
    """Analyse a rest surface once: edges, their lengths, adjacency, clamped cotangent weights.

    Parameters
    ----------
    V : (m, 3) float array
    F : (f, 3) int array
    clamp : float or None
        See :func:`embedding.smoothing.cotangent_weights`.

    Returns
    -------
    Surface
    """
    t0 = time.perf_counter()
    V = as_points(V, "V")
    F = as_faces(F, V.shape[0])
    E = unique_edges(F)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    A = adjacency(F, V.shape[0], E)
    cot = cotangent_weights(V, F, clamp=clamp)
    rows, deg = normalise_rows(cot)
    return Surface(V, F, E, length, A, cot, rows, deg, clamp, (time.perf_counter() - t0) * 1e3)
