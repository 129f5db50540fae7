"""Mesh topology and the per-surface analysis shared by every precompute on that surface.

Topology of a triangle list ``F`` (half-edges, edges and how often each is used,
vertex adjacency and components, crops), its signed volume and cotangent
weights: the one place the rest of ``embedding`` and ``primo`` take them from.

:class:`Surface` depends on the rest mesh only, not on the centres, so a
character computes it once, when the model is loaded, and passes it to each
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
from scipy.sparse.csgraph import connected_components

from ._validate import as_mesh


# ----------------------------------------------------------------------------- topology

def half_edges(F: np.ndarray) -> np.ndarray:
    """Directed edges of every triangle, (3 f, 2): all ``(F0, F1)``, then all ``(F1, F2)``, then all ``(F2, F0)``."""
    return np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])


def unique_edges(F: np.ndarray) -> np.ndarray:
    """Undirected edges of a triangle mesh, (e, 2) int64 with ``E[:, 0] < E[:, 1]``, sorted."""
    he = half_edges(np.asarray(F, dtype=np.int64))
    lo, hi = np.minimum(he[:, 0], he[:, 1]), np.maximum(he[:, 0], he[:, 1])
    # one int64 key per edge: np.unique(axis=0) sorts rows as void records, ~50x slower
    n = int(hi.max()) + 1 if hi.size else 1
    key = np.sort(lo * n + hi)  # sort + diff: np.unique's hashing is slower here
    key = key[np.r_[True, key[1:] != key[:-1]]]
    return np.column_stack([key // n, key % n])


def edge_use_counts(F: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges of a triangle list, how often each is used, and its orientation balance.

    Returns
    -------
    E : (e, 2) int64
        Unique undirected edges, smaller index first, sorted.
    count : (e,) int64
        Number of triangles using each edge (2 on a closed manifold).
    balance : (e,) int64
        Uses as (i, j) minus uses as (j, i) with i < j (0 when consistently oriented).
    """
    directed = half_edges(F)
    lo = directed.min(axis=1)
    hi = directed.max(axis=1)
    key = lo * n_vertices + hi
    uniq, inv, count = np.unique(key, return_inverse=True, return_counts=True)
    sign = np.where(directed[:, 0] < directed[:, 1], 1, -1)
    balance = np.bincount(inv.reshape(-1), weights=sign, minlength=len(uniq)).astype(np.int64)
    E = np.stack([uniq // n_vertices, uniq % n_vertices], axis=1)
    return E, count, balance


def check_closed(F: np.ndarray) -> None:
    """Raise ``ValueError`` unless every edge of ``F`` is used by exactly two triangles.

    Parameters
    ----------
    F : (f, 3) int
        Triangles.
    """
    E, counts, _ = edge_use_counts(F, int(F.max()) + 1)
    bad = np.flatnonzero(counts != 2)
    if bad.size:
        raise ValueError(
            f"F must be a closed, edge-manifold surface: {bad.size} edges are not shared by exactly two "
            f"triangles (e.g. edge {tuple(int(v) for v in E[bad[0]])} used {int(counts[bad[0]])} times)")


def adjacency(F: np.ndarray, m: int, E: np.ndarray | None = None) -> sp.csr_matrix:
    """Symmetric vertex adjacency of a triangle mesh, (m, m) bool CSR (``E``: its edges, if known)."""
    E = unique_edges(F) if E is None else E
    A = sp.coo_matrix((np.ones(2 * len(E), dtype=bool), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(m, m))
    return A.tocsr()


def vertex_components(F: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Number of vertex-connected components and each vertex's component label, (m,) int."""
    E = half_edges(F)
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n_vertices, n_vertices))
    return connected_components(A, directed=False)


def crop_faces(F: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The triangles whose three corners are all kept, re-indexed to the vertices they use.

    Parameters
    ----------
    F : (f, 3) int array
    keep : (m,) bool
        Vertices to keep.

    Returns
    -------
    F_sub : (f', 3) int64
        Kept triangles, indexing ``ids``.
    ids : (m',) int64
        Sorted original index of every vertex the kept triangles use.
    """
    Fk = F[keep[F].all(axis=1)]
    ids = np.unique(Fk)
    remap = np.full(keep.shape[0], -1, dtype=np.int64)
    remap[ids] = np.arange(ids.size)
    return remap[Fk], ids


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Volume enclosed by a closed triangle surface; negative when it faces inward."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


# ----------------------------------------------------------------------------- cotangent weights

def cotangent_weights(V: np.ndarray, F: np.ndarray, *, clamp: float | None = 1e-3) -> sp.csr_matrix:
    """Symmetric cotangent edge weights, clamped away from zero and negative values.

    Parameters
    ----------
    V : (m, 3) float array
    F : (f, 3) int array
    clamp : float or None
        Weights below ``clamp`` are raised to it (weights are dimensionless);
        ``None`` returns the raw (possibly negative) weights.

    Returns
    -------
    (m, m) CSR, zero diagonal, ``w_ij = (cot a_ij + cot b_ij) / 2``.
    """
    import igl  # libigl: heavy, loaded on first use

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    # half-cotangents per triangle, column k for the edge opposite corner k
    H = igl.cotmatrix_entries(V, F)
    i = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])  # edge opposite corner k: (F[k+1], F[k+2])
    j = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    h = np.nan_to_num(H.T.ravel(), nan=0.0, posinf=0.0, neginf=0.0)
    m = V.shape[0]
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    # summing both triangles' halves per undirected edge keeps an edge whose weight is exactly 0
    Wu = sp.csr_matrix((h, (lo, hi)), shape=(m, m))
    Wu.sum_duplicates()
    w = Wu.data
    if clamp is not None:
        # cotangents are dimensionless, so an absolute floor means the same on every mesh and
        # does not depend on which faces were passed
        Wu.data = np.maximum(w, clamp)
    Wt = (Wu + Wu.T).tocsr()
    return Wt


def normalise_rows(Wt: sp.csr_matrix) -> tuple[sp.csr_matrix, np.ndarray]:
    """Rows of a weight matrix divided by their sums, and the sums (rows summing to <= 0 are left as zeros).

    Returns
    -------
    rows : CSR with the sparsity of ``Wt``
    degree : (m,) float64
    """
    Wt = sp.csr_matrix(Wt)
    m = Wt.shape[0]
    row = np.repeat(np.arange(m), np.diff(Wt.indptr))
    deg = np.bincount(row, weights=Wt.data, minlength=m).astype(np.float64)
    inv = np.where(deg > 0, 1.0 / np.where(deg > 0, deg, 1.0), 0.0)
    rows = sp.csr_matrix((Wt.data * inv[row], Wt.indices.copy(), Wt.indptr.copy()), shape=Wt.shape)
    return rows, deg


# ----------------------------------------------------------------------------- per-surface analysis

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
        See :func:`cotangent_weights`.

    Returns
    -------
    Surface
    """
    t0 = time.perf_counter()
    V, F = as_mesh(V, F)
    E = unique_edges(F)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    A = adjacency(F, V.shape[0], E)
    cot = cotangent_weights(V, F, clamp=clamp)
    rows, deg = normalise_rows(cot)
    return Surface(V, F, E, length, A, cot, rows, deg, clamp, (time.perf_counter() - t0) * 1e3)
