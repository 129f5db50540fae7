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
Write ``S`` for the band's ``iterations`` Jacobi steps (a linear map whose rows
sum to 1; vertices outside the band are fixed) and ``delta = S V - V`` for what
it does to the rest surface (on a curved surface the one-ring average of ``x``
is not ``x``: it lies off the surface by the mean-curvature normal, so
``delta != 0``). Three modes:

``"positions"`` (the paper's formula (2)): ``X = S (V + D)``. The rest pose is
not kept: at ``D = 0`` the band moves by ``delta`` (the surface's own detail
near the seams is flattened) and a rigid motion of the whole character dents it.

``"rest-corrected"``: ``X = S (V + D) - delta = V + S D``: the paper's
smoothing with the smoothing of the rest pose added back. The rest pose is
exact and an unmoved seam stays put; a rotation ``R`` leaves an error
``(R - I) delta`` (the dent turns with the surface).

``"displacements"`` (the default): ``X = V + S D - A_i delta_i``, where
``A_i`` is a local linear part of the motion at band vertex ``i``: the
least-squares affine fits of each domain's centre displacements, blended by
``beta_{i,d} = (S chi_d)_i``, the share of vertex ``i``'s smoothing stencil that
lies in domain ``d`` (``chi_d`` the domain's indicator). If every centre's
displacement is one affine field ``L x + b`` (any affine motion), every domain's
fit is that field with linear part ``A = L``, the interpolated ``D`` is too,
``S D = D + L delta`` and the result is exactly ``V + D``. If the domains that
vertex ``i``'s stencil reaches did not move, their fits and ``D`` on the stencil
are 0 and the vertex does not move: moving one domain moves no seam between
other domains. With one group (no domain labels) ``A`` is the fit over all
centres, which equals smoothing ``D - (A x + b)`` and adding ``A x + b`` back.
"""
from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import scipy.sparse as sp

from ._validate import as_mesh, as_points
from .kernels import PolyFrame
from .surface import Surface, cotangent_weights, normalise_rows

#: The seam smoothing's defaults, the paper's: 5 cotangent iterations in a band of 2 one-rings around the seams.
DEFAULT_SMOOTHING_ITERATIONS = 5
DEFAULT_BAND = 2

MODES = ("positions", "rest-corrected", "displacements")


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
    band_vertices : (nb,) int64
        Vertices updated.
    support : (ns,) int64
        ``band_vertices`` followed by the one-ring vertices outside it that the band reads.
    S : (nb, ns) CSR
        One Jacobi step on the band in support order: rows are the normalised weights.
    iterations : int
    mode : str
        One of :data:`MODES`.
    delta : (nb, 3) float64 or None
        ``S V - V`` on the band: what the smoothing does to the rest surface
        (``None`` in ``positions`` mode).
    """

    band_vertices: np.ndarray
    support: np.ndarray
    S: sp.csr_matrix
    iterations: int
    mode: str
    delta: np.ndarray | None = None
    _G: np.ndarray | None = None   # (3 g, n): centre displacements -> each group's linear part (rows 1..3 of its fit)
    _M: np.ndarray | None = None   # (nb, 3 g): beta_{i,g} delta_i / scale_g, so that M @ (G @ U) is sum_g beta A_g delta
    _beta: np.ndarray | None = None    # (nb, g): share of every band vertex's stencil in every group
    _cgroups: np.ndarray | None = None  # (n,): group of every centre

    def iterate(self, Xs: np.ndarray) -> np.ndarray:
        """Run the iterations on values at the support (ns, k), in place; returns ``Xs``."""
        nb = self.band_vertices.shape[0]
        for _ in range(self.iterations):
            Xs[:nb] = self.S @ Xs
        return Xs

    def rest_band(self, V: np.ndarray) -> np.ndarray | None:
        """The band's positions (nb, 3) for ``D = 0`` when they are not ``V``'s: ``positions`` mode only, else None.

        With it, every mode is affine in ``D`` and ``U``: ``X[band] = X0[band] + (S^k D)[band] - M G U``
        (:mod:`embedding.fused` folds that into one operator).
        """
        if self.mode != "positions" or self.band_vertices.size == 0 or self.iterations == 0:
            return None
        return self.iterate(V[self.support].copy())[: self.band_vertices.size]

    def apply(self, V: np.ndarray, D: np.ndarray, U: np.ndarray | None = None) -> np.ndarray:
        """Deformed positions ``V + D`` smoothed on the band (the reference the fused operator is tested against).

        Parameters
        ----------
        V : (m, 3) rest positions
        D : (m, 3) vertex displacements (not modified)
        U : (n, 3) centre displacements; needed in ``displacements`` mode for the local linear parts

        Returns
        -------
        (m, 3) float array
        """
        nb = self.band_vertices.shape[0]
        X = V + D
        if nb == 0 or self.iterations == 0:
            return X
        if self.mode == "positions":
            X[self.band_vertices] = self.iterate(X[self.support])[:nb]
            return X
        SD = self.iterate(D[self.support])[:nb]
        if self.mode == "displacements":
            if U is None or self._G is None:
                raise ValueError("displacement smoothing needs the centre displacements U and centres at precompute")
            SD -= self._M @ (self._G @ U)
        X[self.band_vertices] = V[self.band_vertices] + SD
        return X


def _group_fits(C: np.ndarray, groups: np.ndarray, ng: int) -> tuple[np.ndarray, np.ndarray]:
    """Per group, the map from centre values to the linear part of their least-squares affine fit.

    Returns ``G`` (3 ng, n), zero outside each group's columns, with rows ``3 g .. 3 g + 2``
    the coefficients of ``(x - shift_g) / scale_g`` in group g's fit, and the scales (ng,).
    """
    n = C.shape[0]
    G = np.zeros((3 * ng, n))
    scale = np.ones(ng)
    for g in range(ng):
        k = np.flatnonzero(groups == g)
        if k.size < 4:
            raise ValueError(f"group {g} has {k.size} centres: a local affine fit needs at least 4")
        frame = PolyFrame.of(C[k])
        P = frame.P(C[k])
        if np.linalg.matrix_rank(P) < 4:
            raise ValueError(f"group {g}'s centres are not affinely independent: no local affine fit")
        G[3 * g : 3 * g + 3, k] = np.linalg.pinv(P)[1:]
        scale[g] = frame.scale
    return G, scale


def seam_smoothing_precompute(
    V: np.ndarray,
    F: np.ndarray,
    band_vertices: np.ndarray,
    *,
    iterations: int = 5,
    mode: str = "displacements",
    C: np.ndarray | None = None,
    vertex_groups: np.ndarray | None = None,
    centre_groups: np.ndarray | None = None,
    clamp: float | None = 1e-3,
    weights: sp.csr_matrix | None = None,
    surface: Surface | None = None,
) -> SeamSmoothing:
    """Build the band-restricted smoothing operator.

    Parameters
    ----------
    V : (m, 3) float array
        Rest positions (the weights are those of the rest surface, fixed over frames).
    F : (f, 3) int array
    band_vertices : (m,) bool array or (nb,) int array
        Vertices to smooth (a mask or their indices).
    iterations : int
        Laplacian iterations per frame (the paper: 3 to 5).
    mode : {"positions", "rest-corrected", "displacements"}
        See the module docstring.
    C : (n, 3) float array, optional
        Centres; required for ``mode="displacements"`` (the local affine fits).
    vertex_groups : (m,) int array, optional
        Domain of every vertex, ``0 .. g - 1``: the local linear parts of
        ``displacements`` mode are fitted per domain and blended by the share of
        each band vertex's stencil in each domain. Default: one group (one fit
        over all centres; not local).
    centre_groups : (n,) int array, optional
        Domain of every centre (given together with ``vertex_groups``); every
        group needs 4 affinely independent centres.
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
    V, F = as_mesh(V, F)
    m = V.shape[0]
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ValueError(f"iterations must be a non-negative integer, got {iterations}")
    band_vertices = np.asarray(band_vertices)
    if band_vertices.dtype == bool:
        if band_vertices.shape != (m,):
            raise ValueError(f"band mask must have shape ({m},), got {band_vertices.shape}")
        band_idx = np.flatnonzero(band_vertices)
    else:
        band_idx = np.unique(band_vertices.astype(np.int64))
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
    sm = SeamSmoothing(band_vertices=band_idx, support=support, S=S, iterations=int(iterations), mode=mode)
    if mode == "positions":
        return sm
    sm.delta = sm.iterate(V[support].copy())[: band_idx.size] - V[band_idx]
    if mode == "displacements":
        if C is None:
            raise ValueError("mode='displacements' needs the centres C for its local affine fits")
        C = as_points(C, "C")
        if (vertex_groups is None) != (centre_groups is None):
            raise ValueError("give vertex_groups and centre_groups together")
        if vertex_groups is None:
            vg, cg = np.zeros(m, dtype=np.int64), np.zeros(C.shape[0], dtype=np.int64)
        else:
            vg, cg = np.asarray(vertex_groups), np.asarray(centre_groups)
            if vg.shape != (m,) or cg.shape != (C.shape[0],):
                raise ValueError(f"vertex_groups must have shape ({m},) and centre_groups ({C.shape[0]},), "
                                 f"got {vg.shape} and {cg.shape}")
            if not (np.issubdtype(vg.dtype, np.integer) and np.issubdtype(cg.dtype, np.integer)) or vg.min() < 0 or cg.min() < 0:
                raise ValueError("vertex_groups and centre_groups must be non-negative integers")
        ng = int(max(vg.max(), cg.max())) + 1
        G, scale = _group_fits(C, cg, ng)
        # beta: the smoothing applied to each group's indicator (rows sum to 1: a partition of unity on the band)
        chi = np.zeros((support.size, ng))
        chi[np.arange(support.size), vg[support]] = 1.0
        beta = sm.iterate(chi)[: band_idx.size]
        sm._G = G
        sm._beta = beta
        sm._cgroups = cg.astype(np.int64)
        sm._M = (beta[:, :, None] * (sm.delta[:, None, :] / scale[None, :, None])).reshape(band_idx.size, 3 * ng)
    return sm


def laplacian_smooth(
    V: np.ndarray, F: np.ndarray, X: np.ndarray, band_vertices: np.ndarray, *, iterations: int = 5,
    clamp: float | None = 1e-3
) -> np.ndarray:
    """Smooth per-vertex values ``X`` (m, k) on ``band_vertices`` (mask or indices) with cotangent weights of the rest surface ``V``; one-off use."""
    sm = seam_smoothing_precompute(V, F, band_vertices, iterations=iterations, mode="positions", clamp=clamp)
    X = np.array(X, dtype=float, copy=True)
    if sm.band_vertices.size:
        X[sm.band_vertices] = sm.iterate(X[sm.support])[: sm.band_vertices.size]
    return X
