"""Multi-domain Gaussian + linear RBF embedding: precompute once, deform per frame.

Per domain d, with centres ``c_k`` (k in d) and displacements ``u_k``,

    u_d(x) = sum_k a_k exp(-|x - c_k|^2 / sigma_d^2) + B x + b,

``u_d(c_k) = u_k`` and ``sum_k a_k = 0``, ``sum_k a_k c_k = 0``: a dense
(n_d + 4)-square system, LU-factored once. Only the right-hand side changes
between frames, so the vertex displacements are a fixed linear map of the
centre displacements; per domain

    M_d = [Phi(V_d, C_d)  P(V_d)] inv(A_d)[:, :n_d]          (m_d, n_d)

(the domain's cardinal functions at its vertices). The seam smoothing is
affine in the same displacements, so the precompute folds the kernel values,
the solve and the smoothing's iterations into one operator, and a frame is one
compiled pass ``X = X0 + T U`` over all domains (:mod:`embedding.fused`).

The displacements before smoothing, ``D = M U``, are for whoever asks
(:meth:`RBFEmbedding.displacements`, ``EmbeddingResult.D``): the block-diagonal
:class:`BlockOperator`, folded on first use: gather the centre displacements
by domain, one matmul per block into one output array, gather the vertices back
into mesh order. Its blocks are stored transposed in one contiguous buffer, so
that each product is (3, n_d) by (n_d, m_d), the long dimension last, which
BLAS does faster than m_d rows by three columns. With the smoothing's own
iterations after it, it is the unfused reference of a frame
(:meth:`RBFEmbedding.deform_reference`).

A block of :data:`LU_SOLVE_MIN` centres or more (the single-RBF baselines) is
not folded: folding costs O(m n^2) at init (for one RBF of 350 centres on
5,103 vertices, about as much as the rest of its init) for a per-frame
product no smaller than evaluating the kernel values, so such a block keeps
its LU factors and its kernel values, and a frame solves, then evaluates (in
the fused operator, its columns are its coefficients).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ._validate import as_displacements, as_domain_inputs, as_points
from .domains import MIN_CENTRES, DomainPartition, Merge, _partition
from .fused import FusedOperator, fused_operator
from .kernels import (
    COND_MAX, Factored, PolyFrame, factor_system, gaussian, squared_distances, vertex_values,
)
from .sigma import SIGMA_FACTOR, SIGMA_RULES, LooSigma, describe_rule, loo_sigma, sigma_from_sq_distances
from .smoothing import (DEFAULT_BAND, DEFAULT_SMOOTHING_ITERATIONS, MODES as SMOOTH_MODES, SeamSmoothing,
                        seam_smoothing_precompute)
from .surface import Surface, surface_precompute


@dataclass
class EmbeddingResult:
    """One deformed frame.

    Attributes
    ----------
    V : (m, 3) float64
        Deformed vertex positions.
    D : (m, 3) float64
        Vertex displacements before smoothing: computed on first access (by the per-domain operator,
        :meth:`RBFEmbedding.displacements`), not by the frame, which does not need them.
    runtime_ms : float
        Wall time of the whole per-frame step (validation, then the fused operator).
    stages_ms : dict
        ``interpolate``: the fused operator, interpolation with the seam smoothing folded in
        (:mod:`embedding.fused`), in ms; ``smooth``: 0.0, there is no separate smoothing pass any more
        (the key is kept so that every consumer's columns stay the same).
    """

    V: np.ndarray
    runtime_ms: float
    stages_ms: dict[str, float]
    _displacements: Callable[[], np.ndarray] | None = field(default=None, repr=False)
    _D: np.ndarray | None = field(default=None, repr=False)

    @property
    def D(self) -> np.ndarray:
        if self._D is None:
            if self._displacements is None:
                raise ValueError("this result was made without its displacements")
            self._D = self._displacements()
        return self._D


#: From this many centres on, a block solves with its LU factors every frame
#: (one LAPACK getrs, three right-hand sides) instead of being folded into the
#: operator: folding costs inv(A) (O(n^3)) and an m x (n + 4) x n product at
#: init, for a per-frame product no smaller than evaluating the kernel values.
LU_SOLVE_MIN = 128


@dataclass
class BlockOperator:
    """The per-frame map from centre displacements to vertex displacements, all domains in one operator.

    ``D = M U`` with ``M`` block-diagonal up to a permutation of its rows
    (vertices) and columns (centres): block d maps domain d's centres to its
    vertices. Folded blocks hold ``M_d^T`` (n_d, m_d), views into one
    contiguous buffer; unfolded ones (see :data:`LU_SOLVE_MIN`) their LU
    factors and kernel values ``K_d`` (m_d, n_d + 4), as given (not copied:
    for one RBF of 350 centres that is 14 MB).

    Attributes
    ----------
    n, m : int
        Centres (columns) and vertices (rows).
    centres, vertices : list of slices
        Block d's columns in the domain-sorted centre order, its rows in the domain-sorted vertex order.
    MT : list of (n_d, m_d) arrays or None
        Transposed folded blocks (None: unfolded).
    K : list of (m_d, n_d + 4) arrays or None
        Kernel and polynomial values of the unfolded blocks.
    factors : list of Factored
    """

    n: int
    m: int
    centres: list[slice]
    vertices: list[slice]
    MT: list[np.ndarray | None]
    K: list[np.ndarray | None]
    factors: list[Factored]
    _gather: np.ndarray = field(repr=False)   # (3 n,) flat index into U giving U[corder].T
    _scatter: np.ndarray = field(repr=False)  # (3 m,) flat index into the sorted D.T giving D in mesh order

    @classmethod
    def build(cls, blocks: list[tuple[slice, slice, np.ndarray, np.ndarray | None, Factored]],
              corder: np.ndarray, vinv: np.ndarray) -> "BlockOperator":
        """Fold every block's kernel values ``K`` (m_d, n_d + 4) and ``G = inv(A_d)[:, :n_d]`` into ``M_d = K G``.

        Parameters
        ----------
        blocks : per domain ``(centre slice, vertex slice, K, G or None, factors)``; ``G`` None keeps the block unfolded
        corder : (n,) int, the centres sorted by domain
        vinv : (m,) int, the domain-sorted row of every vertex
        """
        n, m = corder.shape[0], vinv.shape[0]
        buf = np.empty(sum(K.shape[0] * G.shape[1] for _, _, K, G, _ in blocks if G is not None))
        MT, Ks, at = [], [], 0
        for _, _, K, G, _ in blocks:
            if G is None:
                MT.append(None)
                Ks.append(K)
                continue
            md, nd = K.shape[0], G.shape[1]
            view = buf[at : at + md * nd].reshape(nd, md)
            np.matmul(G.T, K.T, out=view)  # M_d^T = G^T K^T, written in place
            at += md * nd
            MT.append(view)
            Ks.append(None)
        k3 = np.arange(3)
        gather = (3 * corder[None, :] + k3[:, None]).ravel()  # U[corder].T[k, j] = U.flat[3 corder[j] + k]
        scatter = (k3[None, :] * m + vinv[:, None]).ravel()   # D[i, k] = DT.flat[k m + vinv[i]]
        return cls(n, m, [b[0] for b in blocks], [b[1] for b in blocks], MT, Ks, [b[4] for b in blocks],
                   gather, scatter)

    def apply(self, U: np.ndarray) -> np.ndarray:
        """Vertex displacements (m, 3), C-contiguous, in mesh order, for checked centre displacements ``U`` (n, 3)."""
        # flat takes: a fancy row index of an (m, 3) array costs four times as much
        UT = np.take(np.ascontiguousarray(U).ravel(), self._gather).reshape(3, self.n)
        DT = np.empty((3, self.m))
        for cs, vs, MT, K, fac in zip(self.centres, self.vertices, self.MT, self.K, self.factors):
            if MT is not None:
                np.matmul(UT[:, cs], MT, out=DT[:, vs])
            else:
                rhs = np.zeros((fac.n + 4, 3), order="F")
                rhs[: fac.n] = UT[:, cs].T
                DT[:, vs] = (K @ fac.solve(rhs)).T
        return np.take(DT.ravel(), self._scatter).reshape(self.m, 3)


def coefficient_map(fac: Factored) -> np.ndarray | None:
    """``inv(A)[:, :n]`` for a small system, ``None`` from :data:`LU_SOLVE_MIN` centres on."""
    return fac.inverse_columns() if fac.n < LU_SOLVE_MIN else None


@dataclass
class RBFEmbedding:
    """Precomputed RBF embedding of a surface; call :meth:`deform` per frame.

    Built by :func:`multi_domain_rbf_precompute` or the baselines in
    :mod:`embedding.baselines`; all share this per-frame interface.

    Attributes
    ----------
    method : str
        ``multi``, ``single`` or ``geodesic``.
    V : (m, 3) rest positions
    C : (n, 3) centres
    sigmas : (n_domains,) Gaussian width per domain
    conds : (n_domains,) estimated 1-norm condition number per domain system
    sigma_rule : str
        How the sigmas were chosen.
    init_ms : float
        Wall time of the precompute.
    init_stages_ms : dict
    partition : DomainPartition or None
    smoothing : SeamSmoothing or None
    loo : list of LooSigma or None
        Per-domain leave-one-out choice, when used.
    """

    method: str
    V: np.ndarray
    C: np.ndarray
    sigmas: np.ndarray
    conds: np.ndarray
    sigma_rule: str
    init_ms: float
    init_stages_ms: dict[str, float]
    partition: DomainPartition | None
    smoothing: SeamSmoothing | None
    loo: list[LooSigma] | None
    _fused: FusedOperator = field(repr=False)  # the per-frame map U -> X
    _blocks: list = field(repr=False)          # BlockOperator.build's blocks, for the displacements on request
    _corder: np.ndarray = field(repr=False)   # centres sorted by domain
    _cslices: list[slice] = field(repr=False)  # each domain's rows of the domain-sorted centres
    _vinv: np.ndarray = field(repr=False)     # domain-sorted vertex row of each vertex
    _factors: list[Factored] = field(repr=False)
    _frames: list[PolyFrame] = field(repr=False)
    _block_operator: BlockOperator | None = field(default=None, repr=False)

    @property
    def _operator(self) -> BlockOperator:
        """The per-domain operator ``D = M U`` (displacements before smoothing), folded on first use."""
        if self._block_operator is None:
            self._block_operator = BlockOperator.build(self._blocks, self._corder, self._vinv)
        return self._block_operator

    @property
    def merges(self) -> list[Merge]:
        """Domains merged for having too few centres (empty for the single-RBF baselines)."""
        return [] if self.partition is None else list(self.partition.merges)

    @property
    def n_centres(self) -> int:
        return int(self.C.shape[0])

    def displacements(self, U: np.ndarray) -> np.ndarray:
        """Vertex displacements (m, 3) before smoothing, for centre displacements ``U`` (n, 3)."""
        U = as_displacements(U, self.n_centres)
        return self._interpolate(U)

    def _interpolate(self, U: np.ndarray) -> np.ndarray:
        return self._operator.apply(U)

    def deform(self, U: np.ndarray) -> EmbeddingResult:
        """Deformed surface for centre displacements ``U``: one pass of the fused operator ``X = X0 + T U``.

        Parameters
        ----------
        U : (n, 3) float array
            Displacement (deformed minus rest position) of every centre, in the
            order of ``C``.

        Returns
        -------
        EmbeddingResult
            ``.D`` (before smoothing) is computed only if asked for.
        """
        t0 = time.perf_counter()
        U = np.ascontiguousarray(as_displacements(U, self.n_centres))
        X = self._fused.apply(U)
        t1 = time.perf_counter()
        Uk = U.copy()  # the caller may reuse its array; D is for these displacements
        return EmbeddingResult(
            V=X,
            runtime_ms=(t1 - t0) * 1e3,
            stages_ms={"interpolate": (t1 - t0) * 1e3, "smooth": 0.0},
            _displacements=lambda: self._interpolate(Uk),
        )

    def deform_reference(self, U: np.ndarray) -> np.ndarray:
        """The same surface as :meth:`deform`, computed unfused: the per-domain operator, then the smoothing's iterations."""
        U = as_displacements(U, self.n_centres)
        D = self._interpolate(U)
        return self.V + D if self.smoothing is None else self.smoothing.apply(self.V, D, U)

    def evaluate(self, U: np.ndarray, X: np.ndarray, domain: int = 0) -> np.ndarray:
        """Evaluate domain ``domain``'s interpolant of ``U`` at arbitrary points (Euclidean methods only).

        Parameters
        ----------
        U : (n, 3) centre displacements
        X : (p, 3) points

        Returns
        -------
        (p, 3) float array
        """
        if self.method == "geodesic":
            raise ValueError("the geodesic RBF is defined on the surface's vertices only; use deform()")
        U = as_displacements(U, self.n_centres)
        X = as_points(X, "X")
        if not 0 <= domain < len(self._factors):
            raise ValueError(f"domain must be in 0..{len(self._factors) - 1}, got {domain}")
        idx = self._corder[self._cslices[domain]]
        Cd = self.C[idx]
        rhs = np.zeros((idx.size + 4, 3))
        rhs[: idx.size] = U[idx]
        coef = self._factors[domain].solve(rhs)
        K = gaussian(squared_distances(X, Cd), self.sigmas[domain])
        return K @ coef[: idx.size] + self._frames[domain].P(X) @ coef[idx.size :]


def _assemble(
    method: str,
    V: np.ndarray,
    C: np.ndarray,
    vdom: np.ndarray,
    cdom: np.ndarray,
    systems: list[tuple[np.ndarray, np.ndarray, float, Factored, PolyFrame, np.ndarray]],
    *,
    orders: tuple[np.ndarray, np.ndarray] | None = None,
    **kw,
) -> RBFEmbedding:
    """Sort vertices and centres by domain and pack the per-domain factors and vertex values into blocks.

    ``systems[d]`` is ``(centre indices, vertex indices, sigma, factors, frame, K[, G])``
    with ``K`` the domain's (m_d, n_d + 4) kernel and polynomial values at its vertices
    and ``G = inv(A_d)[:, :n_d]`` or None (:func:`coefficient_map` of the factors when not given).
    ``orders``: the stable argsorts of ``cdom`` and ``vdom``, when the caller has them.
    """
    nd = len(systems)
    if nd == 1:  # one domain: no sorting
        corder = np.arange(C.shape[0])
        vinv = vorder = np.arange(V.shape[0])
        cstart = np.array([0, C.shape[0]])
        vstart = np.array([0, V.shape[0]])
    else:
        if orders is None:
            orders = (np.argsort(cdom, kind="stable"), np.argsort(vdom, kind="stable"))
        corder, vorder = orders
        vinv = np.empty_like(vorder)
        vinv[vorder] = np.arange(vorder.size)
        cstart = np.searchsorted(cdom[corder], np.arange(nd + 1))
        vstart = np.searchsorted(vdom[vorder], np.arange(nd + 1))
    blocks = [
        (slice(cstart[d], cstart[d + 1]), slice(vstart[d], vstart[d + 1]), s[5],
         s[6] if len(s) > 6 else coefficient_map(s[3]), s[3])
        for d, s in enumerate(systems)
    ]
    fused = fused_operator(V, [(corder[cs], vorder[vs], K, G, fac) for cs, vs, K, G, fac in blocks], kw.get("smoothing"))
    return RBFEmbedding(
        method=method,
        V=V,
        C=C,
        sigmas=np.array([s[2] for s in systems]),
        conds=np.array([s[3].cond for s in systems]),
        _fused=fused,
        _blocks=blocks,
        _corder=corder,
        _vinv=vinv,
        _factors=[s[3] for s in systems],
        _frames=[s[4] for s in systems],
        _cslices=[slice(cstart[d], cstart[d + 1]) for d in range(nd)],
        **kw,
    )


def normals_at(V: np.ndarray, F: np.ndarray, fid: np.ndarray) -> np.ndarray:
    """Unit normals of triangles ``fid``, (n, 3): default data for the leave-one-out sigma."""
    T = V[F[fid]]
    N = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


def multi_domain_rbf_precompute(
    V: np.ndarray,
    F: np.ndarray,
    W: np.ndarray,
    C: np.ndarray,
    fid: np.ndarray,
    B: np.ndarray,
    *,
    sigma: float | str | np.ndarray | None = None,
    sigma_factor: float = SIGMA_FACTOR,
    loo_data: np.ndarray | None = None,
    min_centres: int = MIN_CENTRES,
    band: int = DEFAULT_BAND,
    smoothing_iterations: int = DEFAULT_SMOOTHING_ITERATIONS,
    smooth: str | None = "displacements",
    cond_max: float = COND_MAX,
    centre_bone: np.ndarray | None = None,
    surface: Surface | None = None,
    bone_names: list[str] | None = None,
) -> RBFEmbedding:
    """Everything the multi-domain embedding reuses between frames.

    Parameters
    ----------
    V : (m, 3) float array
        Rest vertex positions.
    F : (f, 3) int array
        Triangles.
    W : (m, b) float array
        Skinning weights; each vertex goes to the bone of its largest weight.
    C : (n, 3) float array
        Centres on the rest surface (e.g. :func:`embedding.sampling.poisson_disk_centres`).
    fid : (n,) int array
        Triangle of every centre.
    B : (n, 3) float array
        Barycentric coordinates of every centre.
    sigma : None, "spacing", "paper", float, (n_domains,) array or "loo"
        ``None`` or ``"spacing"``: ``sigma_factor`` times each domain's mean nearest-neighbour
        centre spacing; ``"paper"``: each domain's mean pairwise centre distance
        (:mod:`embedding.sigma`). A number or array
        fixes it. ``"loo"``: minimise each domain's leave-one-out error of
        interpolating ``loo_data`` (default: the surface normals at the centres)
        with nlopt.
    sigma_factor : float
    loo_data : (n, k) float array, optional
    min_centres : int
        Domains with fewer centres are merged into a neighbour (see :mod:`embedding.domains`).
    band : int
        Seam band width, in one-rings around the seam vertices.
    smoothing_iterations : int
        Laplacian iterations per frame on the band.
    smooth : {"displacements", "rest-corrected", "positions", None}
        What the band smoothing acts on (see :mod:`embedding.smoothing`); ``None`` turns it off.
    cond_max : float
        Largest accepted estimated condition number of a domain system.
    centre_bone : (n,) int array, optional
        Bone of every centre, overriding the interpolated-weight rule.
    surface : Surface, optional
        :func:`embedding.surface.surface_precompute` of ``(V, F)``: mesh-only
        data (edges, adjacency, cotangent weights) shared by every precompute
        on this surface. Computed here (stage ``surface``) when not given.
    bone_names : list of str, optional
        One name per weight column, to name bones in merge messages and reports.

    Returns
    -------
    RBFEmbedding
        With ``.deform(U)``, ``.init_ms``, ``.sigmas``, ``.conds``, ``.merges``, ``.partition``.

    Raises
    ------
    ValueError
        On malformed input, impossible domains, or a domain system whose
        estimated condition number exceeds ``cond_max`` (the message names the
        domain, its sigma and the estimate).
    """
    t0 = time.perf_counter()
    V, F, W, C, fid, B = as_domain_inputs(V, F, W, C, fid, B)
    n = C.shape[0]
    if smooth is not None and smooth not in SMOOTH_MODES:
        raise ValueError(f"smooth must be one of {SMOOTH_MODES} or None, got {smooth!r}")

    ts = time.perf_counter()
    if surface is None:
        surface = surface_precompute(V, F)
    elif not surface.matches(V, F):
        raise ValueError("surface was computed for another mesh than (V, F)")
    t_surface = time.perf_counter() - ts
    part = _partition(V, F, W, C, fid, B, min_centres=min_centres, rings=band, centre_bone=centre_bone, surface=surface,
                      bone_names=bone_names)
    nd = part.n_domains
    t1 = time.perf_counter()

    # domain members by one stable sort instead of a flatnonzero per domain
    corder = np.argsort(part.centre_domain, kind="stable")
    # by domain, and within a domain the vertices outside the seam band first: their kernel values are
    # then one block that the fused operator folds in place
    vorder = np.lexsort((part.band_mask, part.vertex_domain))
    cidx = np.split(corder, np.cumsum(part.centres_per_domain)[:-1])
    vidx = np.split(vorder, np.cumsum(part.vertices_per_domain)[:-1])
    Cds = [C[c] for c in cidx]
    frames = [PolyFrame.of(Cd) for Cd in Cds]
    # centred coordinates keep distances and the expansion's rounding at the domain's own scale
    Cc = [Cd - f.shift for Cd, f in zip(Cds, frames)]
    D2 = [squared_distances(c, c) for c in Cc]  # reused by the sigma rule and the system
    loo: list[LooSigma] | None = None
    if sigma is None or (isinstance(sigma, str) and sigma in SIGMA_RULES):
        sigmas = np.array([sigma_from_sq_distances(R2, sigma or "spacing", sigma_factor) for R2 in D2])
        rule = describe_rule(sigma or "spacing", sigma_factor)
    elif isinstance(sigma, str):
        if sigma != "loo":
            raise ValueError(f"sigma must be None, a number, an array, 'loo' or one of {SIGMA_RULES}, got {sigma!r}")
        Y = normals_at(V, F, fid) if loo_data is None else np.asarray(loo_data, dtype=float).reshape(n, -1)
        if Y.shape[0] != n or not np.isfinite(Y).all():
            raise ValueError(f"loo_data must be finite with one row per centre ({n}), got shape {Y.shape}")
        loo = [loo_sigma(C[c], Y[c], factor0=sigma_factor, cond_max=cond_max) for c in cidx]
        sigmas = np.array([r.sigma for r in loo])
        rule = "sigma per domain minimising the leave-one-out error (Rippa) with nlopt LN_BOBYQA"
    else:
        sigmas = np.broadcast_to(np.asarray(sigma, dtype=float), (nd,)).copy()
        if not (np.isfinite(sigmas).all() and (sigmas > 0).all()):
            raise ValueError(f"sigma must be positive and finite, got {sigma}")
        rule = "sigma given"
    t2 = time.perf_counter()

    systems = []
    for d in range(nd):
        nc, frame, s = Cds[d].shape[0], frames[d], sigmas[d]
        A = np.zeros((nc + 4, nc + 4), order="F")  # LAPACK's order: factored in place
        A[:nc, :nc] = gaussian(D2[d], s)
        A[:nc, nc:] = frame.P(Cds[d])
        A[nc:, :nc] = A[:nc, nc:].T
        fac = factor_system(
            A, nc, cond_max=cond_max, overwrite=True,
            label=f"domain {d} (bones {list(part.domain_bones[d])}, {nc} centres, sigma={s:.4g})",
        )
        K = vertex_values(V[vidx[d]] - frame.shift, Cc[d], s, frame.scale)
        systems.append((cidx[d], vidx[d], s, fac, frame, K, coefficient_map(fac)))
    t3 = time.perf_counter()

    smoother = None
    if smooth is not None and smoothing_iterations > 0:
        smoother = seam_smoothing_precompute(
            V, F, part.band_mask, iterations=smoothing_iterations, mode=smooth, C=C, surface=surface,
            vertex_groups=part.vertex_domain, centre_groups=part.centre_domain,
        )
    t4 = time.perf_counter()
    emb = _assemble(
        "multi", V, C, part.vertex_domain, part.centre_domain, systems, orders=(corder, vorder),
        sigma_rule=rule, init_ms=0.0, init_stages_ms={},
        partition=part, smoothing=smoother, loo=loo,
    )
    t5 = time.perf_counter()
    emb.init_stages_ms = {
        "surface": t_surface * 1e3,
        "domains": (t1 - t0 - t_surface) * 1e3,
        "sigma": (t2 - t1) * 1e3,
        "systems": (t3 - t2) * 1e3,
        "smoothing": (t4 - t3) * 1e3,
        "assemble": (t5 - t4) * 1e3,
    }
    emb.init_ms = (t5 - t0) * 1e3
    return emb
