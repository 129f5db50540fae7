"""Cotangent Laplacian smoothing restricted to a seam band, precomputed as one sparse operator.

Each iteration is formula (2) of the paper, applied to all band vertices at once
(Jacobi): ``x_i <- sum_j w_ij x_j / sum_j w_ij`` over the one-ring, ``w_ij`` the
cotangent weight. Vertices outside the band keep their values and act as the
boundary condition.

Obtuse triangles
----------------
``w_ij = (cot a + cot b) / 2`` is negative when the two angles opposite an edge
sum to more than pi. A negative weight makes the update leave the convex hull
of the one-ring, so repeated iterations can overshoot and fold the surface. We
clamp every weight to at least ``clamp`` (1e-3; cotangent weights are
dimensionless and about 0.5-1 on well-shaped triangles): the
update stays a convex combination (a discrete maximum principle, stable for
any number of iterations), well-shaped regions are untouched, and the edge is
kept so no vertex loses a neighbour.

What is smoothed
----------------
``mode="positions"`` smooths the deformed positions, as the paper does; it also
flattens the surface's own detail in the band. ``mode="displacements"`` smooths
the displacement field instead, relative to the frame's least-squares affine
fit of the centre displacements (``D - (A x + b)`` is smoothed, then ``A x + b``
added back). Plain smoothing of an affine field is not exact on a curved
surface (the one-ring average of ``x`` is not ``x``: it lies off the surface
by the mean-curvature normal), so without the affine reference a rigid motion
of the whole character would dent it at the seams; with it, any affine motion
is reproduced exactly and the rest surface's detail is carried along.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from ._validate import as_faces, as_points
from .kernels import PolyFrame

if TYPE_CHECKING:
    from .surface import Surface

MODES = ("positions", "displacements")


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
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    # half-cotangents per triangle, column k for the edge opposite corner k
    H = igl.cotmatrix_entries(V, F)
    i = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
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


def band_rows(rows: sp.csr_matrix, band_idx: np.ndarray, inband: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
    """The band's rows of a row-normalised weight matrix, with columns renumbered to the band's support.

    Plain index arithmetic on the CSR arrays (no COO round trip, no ``np.unique``).

    Parameters
    ----------
    rows : (m, m) CSR
    band_idx : (nb,) int64, sorted
    inband : (m,) bool, true exactly at ``band_idx``

    Returns
    -------
    support : (ns,) int64
        ``band_idx`` followed by the vertices outside the band that its rows read.
    S : (nb, ns) CSR
    """
    m = rows.shape[0]
    start = rows.indptr[band_idx]
    count = rows.indptr[band_idx + 1] - start
    indptr = np.zeros(band_idx.size + 1, dtype=np.int64)
    np.cumsum(count, out=indptr[1:])
    pos = np.arange(indptr[-1]) + np.repeat(start - indptr[:-1], count)
    cols = rows.indices[pos]
    read = np.zeros(m, dtype=bool)
    read[cols] = True
    read &= ~inband
    outside = np.flatnonzero(read)
    support = np.concatenate([band_idx, outside])
    col = np.empty(m, dtype=np.int64)
    col[support] = np.arange(support.size)
    # int32 indices (what scipy would downcast to anyway) skip a conversion in the constructor
    itype = np.int32 if max(support.size, indptr[-1]) < 2**31 else np.int64
    S = sp.csr_matrix((rows.data[pos], col[cols].astype(itype), indptr.astype(itype)), shape=(band_idx.size, support.size))
    return support, S


@dataclass
class SeamSmoothing:
    """Precomputed band smoothing; :meth:`apply` runs the iterations.

    Attributes
    ----------
    band : (nb,) int64
        Vertices updated.
    support : (ns,) int64
        ``band`` followed by the one-ring vertices outside it that the band reads.
    S : (nb, ns) CSR
        One Jacobi step on the band in support order: rows are the normalised weights.
    iterations : int
    mode : str
    """

    band: np.ndarray
    support: np.ndarray
    S: sp.csr_matrix
    iterations: int
    mode: str
    _Pv: np.ndarray | None = None  # (ns, 4) polynomial basis at support vertices
    _G: np.ndarray | None = None   # (4, n) least-squares affine fit of centre values

    def iterate(self, Xs: np.ndarray) -> np.ndarray:
        """Run the iterations on values at the support (ns, k), in place; returns ``Xs``."""
        nb = self.band.shape[0]
        for _ in range(self.iterations):
            Xs[:nb] = self.S @ Xs
        return Xs

    def apply(self, V: np.ndarray, D: np.ndarray, U: np.ndarray | None = None) -> np.ndarray:
        """Deformed positions ``V + D`` smoothed on the band.

        Parameters
        ----------
        V : (m, 3) rest positions
        D : (m, 3) vertex displacements (not modified)
        U : (n, 3) centre displacements; needed in ``displacements`` mode for the affine fit

        Returns
        -------
        (m, 3) float array
        """
        nb = self.band.shape[0]
        if nb == 0 or self.iterations == 0:
            return V + D
        if self.mode == "positions":
            X = V + D
            X[self.band] = self.iterate(X[self.support])[:nb]
            return X
        if U is None or self._G is None:
            raise ValueError("displacement smoothing needs the centre displacements U and centres at precompute")
        aff = self._G @ U
        ref = self._Pv @ aff
        R = self.iterate(D[self.support] - ref)
        X = V + D
        X[self.band] = V[self.band] + R[:nb] + ref[:nb]
        return X


def seam_smoothing_precompute(
    V: np.ndarray,
    F: np.ndarray,
    band: np.ndarray,
    *,
    iterations: int = 5,
    mode: str = "displacements",
    C: np.ndarray | None = None,
    clamp: float | None = 1e-3,
    weights: sp.csr_matrix | None = None,
    surface: "Surface | None" = None,
) -> SeamSmoothing:
    """Build the band-restricted smoothing operator.

    Parameters
    ----------
    V : (m, 3) float array
        Rest positions (the weights are those of the rest surface, fixed over frames).
    F : (f, 3) int array
    band : (m,) bool array or (nb,) int array
        Vertices to smooth.
    iterations : int
        Laplacian iterations per frame (the paper: 3 to 5).
    mode : {"positions", "displacements"}
    C : (n, 3) float array, optional
        Centres; required for ``mode="displacements"`` (the affine reference).
    clamp : float or None
        See :func:`cotangent_weights`.
    weights : (m, m) CSR, optional
        Edge weights of the whole surface computed beforehand (``clamp`` is then ignored).
    surface : embedding.surface.Surface, optional
        Mesh-only analysis of ``(V, F)`` (:func:`embedding.surface.surface_precompute`):
        its row-normalised cotangent weights are used and only the band's rows
        are picked here (``weights`` and ``clamp`` are then ignored). This is the
        fast path of the multi-domain precompute.

    Returns
    -------
    SeamSmoothing
    """
    V = as_points(V, "V")
    m = V.shape[0]
    F = as_faces(F, m)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ValueError(f"iterations must be a non-negative integer, got {iterations}")
    band = np.asarray(band)
    if band.dtype == bool:
        if band.shape != (m,):
            raise ValueError(f"band mask must have shape ({m},), got {band.shape}")
        band_idx = np.flatnonzero(band)
    else:
        band_idx = np.unique(band.astype(np.int64))
        if band_idx.size and (band_idx[0] < 0 or band_idx[-1] >= m):
            raise ValueError(f"band indexes vertices outside 0..{m - 1}")
    # only faces touching the band carry weights the band rows need
    inband = np.zeros(m, dtype=bool)
    inband[band_idx] = True
    if surface is not None:
        if surface.V.shape[0] != m:
            raise ValueError(f"surface has {surface.V.shape[0]} vertices, V has {m}")
        rows, deg = surface.cot_rows, surface.degree
    else:
        if weights is not None:
            if weights.shape != (m, m):
                raise ValueError(f"weights must have shape ({m}, {m}), got {weights.shape}")
            Wt = weights
        else:
            Fb = F[inband[F].any(axis=1)]
            Wt = sp.csr_matrix((m, m)) if Fb.shape[0] == 0 else cotangent_weights(V, Fb, clamp=clamp)
        rows, deg = normalise_rows(Wt)
    bdeg = deg[band_idx]
    if band_idx.size and not (bdeg > 0).all():
        bad = int(band_idx[np.flatnonzero(~(bdeg > 0))[0]])
        raise ValueError(f"band vertex {bad} has no positive-weight neighbour; pass clamp to keep weights positive")
    support, S = band_rows(rows, band_idx, inband)
    sm = SeamSmoothing(band=band_idx, support=support, S=S, iterations=int(iterations), mode=mode)
    if mode == "displacements":
        if C is None:
            raise ValueError("mode='displacements' needs the centres C for its affine reference")
        C = as_points(C, "C")
        frame = PolyFrame.of(C)
        sm._G = np.linalg.pinv(frame.P(C))
        sm._Pv = frame.P(V[support])
    return sm


def laplacian_smooth(
    V: np.ndarray, F: np.ndarray, X: np.ndarray, band: np.ndarray, *, iterations: int = 5, clamp: float | None = 1e-3
) -> np.ndarray:
    """Smooth per-vertex values ``X`` (m, k) on ``band`` with cotangent weights of the rest surface ``V``; one-off use."""
    sm = seam_smoothing_precompute(V, F, band, iterations=iterations, mode="positions", clamp=clamp)
    X = np.array(X, dtype=float, copy=True)
    if sm.band.size:
        X[sm.band] = sm.iterate(X[sm.support])[: sm.band.size]
    return X
