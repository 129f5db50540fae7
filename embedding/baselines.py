"""The paper's baselines behind the same interface: one RBF over all centres, Euclidean or geodesic.

Both return an :class:`embedding.rbf.RBFEmbedding` (``.deform(U)``, ``.init_ms``,
``.sigmas``, ``.conds``) with a single block. The geodesic RBF replaces
``|x - c|`` in the Gaussian by the surface geodesic distance and keeps the
linear polynomial in Euclidean coordinates, so that it still reproduces affine
motions exactly. The distances come from the heat method (Crane et al. 2013,
libigl's ``heat_geodesics_*``: one factorisation, then two sparse solves per
centre) by default, or exactly (Surazhsky et al. 2005, the paper's choice, one
window propagation per centre, a hundred times slower). A Gaussian of geodesic distance is
not guaranteed positive definite, so its system goes through the same
condition guard.
"""
from __future__ import annotations

import time

import numpy as np

from ._validate import as_faces, as_mesh, as_points, as_surface_points
from .kernels import COND_MAX, PolyFrame, augmented_system, factor_system, gaussian, squared_distances, vertex_values
from .rbf import RBFEmbedding, _assemble
from .sigma import GEODESIC_SIGMA_FACTOR, SIGMA_FACTOR, SIGMA_RULES, describe_rule, sigma_from_sq_distances, sigma_rule
from .smoothing import DEFAULT_SMOOTHING_ITERATIONS, seam_smoothing_precompute


def _smoother(V, F, C, band_mask, iterations, smooth, groups=None):
    if band_mask is None or smooth is None or iterations == 0:
        return None
    if F is None:
        raise ValueError("smoothing on a band needs the faces F")
    vg, cg = (None, None) if groups is None else groups
    return seam_smoothing_precompute(V, F, band_mask, iterations=iterations, mode=smooth, C=C, vertex_groups=vg, centre_groups=cg)


def _one_block_embedding(method, V, F, C, block, rule, t0, stages_ms, *, band_mask, iterations, smooth,
                         groups) -> RBFEmbedding:
    """A baseline's RBFEmbedding: one block over all centres and vertices, and its seam smoother.

    ``block`` is ``(sigma, factors, frame, K)`` as in :func:`embedding.rbf._assemble`; ``stages_ms``
    the set-up stages timed since ``t0``, to which ``smoothing`` and ``assemble`` are added.
    """
    t1 = time.perf_counter()
    smoother = _smoother(V, F, C, band_mask, iterations, smooth, groups)
    t2 = time.perf_counter()
    m, n = V.shape[0], C.shape[0]
    emb = _assemble(
        method, V, C, np.zeros(m, dtype=np.int64), np.zeros(n, dtype=np.int64), [(np.arange(n), np.arange(m), *block)],
        sigma_rule=rule, init_ms=0.0, init_stages_ms={}, partition=None, smoothing=smoother, loo=None,
    )
    t3 = time.perf_counter()
    emb.init_stages_ms = {**stages_ms, "smoothing": (t2 - t1) * 1e3, "assemble": (t3 - t2) * 1e3}
    emb.init_ms = (t3 - t0) * 1e3
    return emb


def _one_sigma(sigma, sigma_factor: float, by_rule, over: str) -> tuple[float, str]:
    """The one kernel width of a baseline and how it was chosen: by a rule (``by_rule(name)``) or given."""
    if sigma is None or (isinstance(sigma, str) and sigma in SIGMA_RULES):
        return by_rule(sigma or "spacing"), describe_rule(sigma or "spacing", sigma_factor, over)
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be positive and finite, got {sigma}")
    return float(sigma), "sigma given"


def single_rbf_precompute(
    V: np.ndarray,
    C: np.ndarray,
    *,
    sigma: float | str | None = None,
    sigma_factor: float = SIGMA_FACTOR,
    cond_max: float = COND_MAX,
    F: np.ndarray | None = None,
    band_mask: np.ndarray | None = None,
    smoothing_iterations: int = DEFAULT_SMOOTHING_ITERATIONS,
    smooth: str | None = "displacements",
    groups: tuple[np.ndarray, np.ndarray] | None = None,
) -> RBFEmbedding:
    """One Gaussian + linear RBF over all centres, Euclidean distance.

    Parameters
    ----------
    V : (m, 3) float array
        Points to deform (rest vertices).
    C : (n, 3) float array
        Centres.
    sigma : float, "spacing" or "paper", optional
        Default (or ``"spacing"``) ``sigma_factor`` times the mean nearest-neighbour
        distance of ``C``; ``"paper"``: the mean pairwise distance of ``C``.
    F : (f, 3) int array, optional
        Needed only with ``band_mask``.
    band_mask : (m,) bool array, optional
        Vertices to smooth after interpolation (none by default, as in the paper).
    groups : ((m,) int array, (n,) int array), optional
        Domain of every vertex and centre (e.g. a :class:`~embedding.domains.DomainPartition`'s
        ``vertex_domain`` and ``centre_domain``) for the local linear parts of
        ``smooth="displacements"`` (:mod:`embedding.smoothing`); without them one
        affine fit over all centres is used, which is not local.

    Returns
    -------
    RBFEmbedding
    """
    t0 = time.perf_counter()
    V = as_points(V, "V")
    C = as_points(C, "C")
    if F is not None:
        F = as_faces(F, V.shape[0])
    if C.shape[0] < 4:
        raise ValueError(f"a linear polynomial needs at least 4 centres, got {C.shape[0]}")
    s, rule = _one_sigma(sigma, sigma_factor, lambda r: sigma_rule(C, sigma_factor, r), "all centres")
    frame = PolyFrame.of(C)
    A = augmented_system(gaussian(squared_distances(C, C), s), frame.P(C))
    fac = factor_system(A, C.shape[0], cond_max=cond_max, label=f"single RBF ({C.shape[0]} centres, sigma={s:.4g})")
    K = vertex_values(V - frame.shift, C - frame.shift, s, frame.scale)
    t1 = time.perf_counter()
    return _one_block_embedding("single", V, F, C, (s, fac, frame, K), rule, t0, {"systems": (t1 - t0) * 1e3},
                                band_mask=band_mask, iterations=smoothing_iterations, smooth=smooth, groups=groups)


def insert_surface_points(
    V: np.ndarray, F: np.ndarray, fid: np.ndarray, B: np.ndarray, *, nudge: float = 1e-7
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert surface points as mesh vertices by splitting the triangles they lie in.

    The refined mesh describes the same surface, so exact geodesics on it are
    exact geodesics on the original. Points on an edge would leave a
    zero-area triangle; their barycentric coordinates are pulled ``nudge``
    towards the triangle's centroid first.

    Parameters
    ----------
    V : (m, 3), F : (f, 3), fid : (n,), B : (n, 3)

    Returns
    -------
    V2 : (m + n, 3) float array
        ``V`` followed by the points.
    F2 : (f + 2n, 3) int array
    index : (n,) int array
        Vertex of ``V2`` for every point (``m .. m + n - 1``).
    """
    B = (np.asarray(B, dtype=float) + nudge) / (1.0 + 3.0 * nudge)
    m = V.shape[0]
    P = np.einsum("nj,njk->nk", B, V[F[fid]])
    V2 = np.vstack([V, P])
    keep = np.ones(F.shape[0], dtype=bool)
    keep[np.unique(fid)] = False
    new_faces = []
    order = np.argsort(fid, kind="stable")
    bounds = np.flatnonzero(np.r_[True, np.diff(fid[order]) != 0, True])
    for s, e in zip(bounds[:-1], bounds[1:]):  # init only: a loop over the split triangles
        tris = [tuple(F[fid[order[s]]])]
        for k in order[s:e]:
            p, x = m + int(k), P[k]
            for t, (a, b, c) in enumerate(tris):
                lam = _barycentric(x, V2[a], V2[b], V2[c])
                if lam.min() >= -1e-12:
                    tris[t : t + 1] = [(a, b, p), (b, c, p), (c, a, p)]
                    break
            else:  # rounding put it outside every piece: split the nearest
                t = int(np.argmax([_barycentric(x, V2[a], V2[b], V2[c]).min() for a, b, c in tris]))
                a, b, c = tris[t]
                tris[t : t + 1] = [(a, b, p), (b, c, p), (c, a, p)]
        new_faces += tris
    F2 = np.vstack([F[keep], np.asarray(new_faces, dtype=np.int64).reshape(-1, 3)])
    return V2, F2, m + np.arange(P.shape[0])


def _barycentric(x, a, b, c):
    v0, v1, v2 = b - a, c - a, x - a
    d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
    d20, d21 = v2 @ v0, v2 @ v1
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.array([1.0 - v - w, v, w])


GEODESICS = ("heat", "exact")


def _progress(total: int, progress, desc: str):
    """A tqdm bar when ``progress`` is true (lazily imported), else a no-op with the same ``update``."""
    if progress:
        from tqdm import tqdm  # only for a progress bar someone asked for

        return tqdm(total=total, desc=desc, unit="centre", leave=False, mininterval=2.0)

    class _Quiet:
        def update(self, k=1):
            pass

        def close(self):
            pass

    return _Quiet()


def centre_geodesics(
    V: np.ndarray, F: np.ndarray, fid: np.ndarray, B: np.ndarray, *, geodesics: str = "heat",
    backend: str = "pygeodesic", progress: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic distances from every centre to every centre and every vertex.

    The centres are inserted into the mesh as vertices (:func:`insert_surface_points`)
    and each is a source in turn.

    Parameters
    ----------
    V : (m, 3), F : (f, 3), fid : (n,), B : (n, 3)
    geodesics : {"heat", "exact"}
        ``heat``: libigl's heat method (approximate: a few per cent here, smooth
        across the mesh's edges); ``exact``: exact polyhedral geodesics.
    backend : {"pygeodesic", "igl"}
        Exact geodesics only: pygeodesic was several times faster than ``igl.exact_geodesic`` here.
    progress : bool
        Show a progress bar (tqdm, on stderr) over the centres.

    Returns
    -------
    Dcc : (n, n) float array, symmetrised
    Dvc : (m, n) float array
    """
    if geodesics not in GEODESICS:
        raise ValueError(f"geodesics must be one of {GEODESICS}, got {geodesics!r}")
    V2, F2, idx = insert_surface_points(V, F, fid, B)
    m, n = V.shape[0], idx.size
    G = np.empty((n, V2.shape[0]))
    bar = _progress(n, progress, f"{geodesics} geodesics")
    try:
        if geodesics == "heat":
            import igl  # heavy and optional (libigl): geodesic baselines only

            data = igl.HeatGeodesicsData()
            igl.heat_geodesics_precompute(V2, F2.astype(np.int64), data)
            for k in range(n):  # two sparse back-substitutions per source
                G[k] = igl.heat_geodesics_solve(data, np.array([idx[k]], dtype=np.int64))
                bar.update()
        elif backend == "pygeodesic":
            from pygeodesic import geodesic  # heavy and optional: exact geodesics only

            alg = geodesic.PyGeodesicAlgorithmExact(V2, F2.astype(np.int32))
            for k in range(n):  # one propagation per source: init only
                G[k] = alg.geodesicDistances(np.array([idx[k]], dtype=np.int32), None)[0]
                bar.update()
        elif backend == "igl":
            import igl  # heavy and optional (libigl)

            VT = np.arange(V2.shape[0], dtype=np.int64)
            for k in range(n):
                G[k] = igl.exact_geodesic(V2, F2, VS=np.array([idx[k]], dtype=np.int64), VT=VT)
                bar.update()
        else:
            raise ValueError(f"backend must be 'pygeodesic' or 'igl', got {backend!r}")
    finally:
        bar.close()
    if not np.isfinite(G).all():
        raise ValueError("some vertices are unreachable from a centre: geodesics need a connected surface")
    Dcc = G[:, idx]
    return 0.5 * (Dcc + Dcc.T), G[:, :m].T.copy()


def geodesic_rbf_precompute(
    V: np.ndarray,
    F: np.ndarray,
    C: np.ndarray,
    fid: np.ndarray,
    B: np.ndarray,
    *,
    sigma: float | str | None = None,
    sigma_factor: float = GEODESIC_SIGMA_FACTOR,
    cond_max: float = COND_MAX,
    geodesics: str = "heat",
    backend: str = "pygeodesic",
    progress: bool = False,
    band_mask: np.ndarray | None = None,
    smoothing_iterations: int = DEFAULT_SMOOTHING_ITERATIONS,
    smooth: str | None = "displacements",
    groups: tuple[np.ndarray, np.ndarray] | None = None,
) -> RBFEmbedding:
    """One Gaussian RBF over all centres with geodesic distances, plus a Euclidean linear part.

    Parameters
    ----------
    V : (m, 3), F : (f, 3)
    C : (n, 3) centres, on the surface at ``(fid, B)``
    fid : (n,), B : (n, 3)
    sigma : float, "spacing" or "paper", optional
        Default (or ``"spacing"``) ``sigma_factor`` (default
        :data:`~embedding.sigma.GEODESIC_SIGMA_FACTOR`) times the mean geodesic
        nearest-neighbour distance of the centres; ``"paper"``: their mean pairwise geodesic distance.
    geodesics : {"heat", "exact"}
        See :func:`centre_geodesics`.
    backend : {"pygeodesic", "igl"}
        Exact geodesics' implementation.
    progress : bool
        Progress bar over the centres while the distances are computed.
    band_mask : (m,) bool array, optional
        Vertices to smooth after interpolation.
    groups : ((m,) int array, (n,) int array), optional
        As in :func:`single_rbf_precompute`.

    Returns
    -------
    RBFEmbedding
    """
    t0 = time.perf_counter()
    V, F = as_mesh(V, F)
    C = as_points(C, "C")
    fid, B = as_surface_points(fid, B, F.shape[0], C.shape[0])
    n = C.shape[0]
    if n < 4:
        raise ValueError(f"a linear polynomial needs at least 4 centres, got {n}")
    Dcc, Dvc = centre_geodesics(V, F, fid, B, geodesics=geodesics, backend=backend, progress=progress)
    t1 = time.perf_counter()
    s, rule = _one_sigma(sigma, sigma_factor, lambda r: sigma_from_sq_distances(Dcc**2, r, sigma_factor),
                         f"the centres ({geodesics} geodesic distance)")
    frame = PolyFrame.of(C)
    A = augmented_system(gaussian(Dcc**2, s), frame.P(C))
    fac = factor_system(A, n, cond_max=cond_max, label=f"geodesic RBF ({n} centres, sigma={s:.4g})")
    K = np.hstack([gaussian(Dvc**2, s), frame.P(V)])
    t2 = time.perf_counter()
    return _one_block_embedding("geodesic", V, F, C, (s, fac, frame, K), rule, t0,
                                {"geodesics": (t1 - t0) * 1e3, "systems": (t2 - t1) * 1e3},
                                band_mask=band_mask, iterations=smoothing_iterations, smooth=smooth, groups=groups)
