"""Surface transfer: from the cage's cell motions to the deformed surface, one interface for every method.

A deformer is precomputed once on the rest surface and then called per frame
with the solve's cell motions::

    d = deformer_precompute(model, cage, EmbeddingSpec(method="multi"))
    out = d.deform(R, t)          # R (n, 3, 3), t (n, 3): PrimoResult.R, .t
    out.V                         # (m, 3) deformed surface

The RBF methods (multi-domain, single, geodesic; :mod:`embedding`) know
nothing of cages: :class:`RBFDeformer` is the cage-aware adaptor that moves
their centres with their cells and passes the displacements on. The
trilinear cage (:class:`primo.cage.TrilinearEmbedding`) moves the vertices
with the grid directly (:class:`TrilinearDeformer`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from embedding._validate import as_points, as_surface_points
from embedding.baselines import geodesic_rbf_precompute, single_rbf_precompute
from embedding.domains import partition_domains, seam_band
from embedding.rbf import RBFEmbedding, multi_domain_rbf_precompute
from embedding.sampling import SurfaceSamples, max_poisson_samples, poisson_disk_centres, poisson_disk_quota_centres
from primo.cage import Cage, TrilinearEmbedding, rigid_transform_points, surface_point_cells
from primo.errors import InputError
from primo.models.cache import array_digest, cached_arrays
from primo.models.model import Model
from primo.scene import EmbeddingSpec

__all__ = ["Deformed", "Deformer", "RBFDeformer", "TrilinearDeformer", "deformer_precompute", "rbf_centres",
           "rbf_embedding"]


@dataclass
class Deformed:
    """One frame's surface.

    Attributes
    ----------
    V : (m, 3) float64
    stages_ms : dict
        ``centres`` (moving the RBF centres with their cells), ``interpolate`` (the RBF methods: the fused
        operator, interpolation and seam smoothing in one pass, :mod:`embedding.fused`; the trilinear cage:
        its interpolation), ``smooth`` (0: no method smooths in a separate pass).
    """

    V: np.ndarray
    stages_ms: dict


class Deformer(Protocol):
    """What :class:`primo.pipeline.Pipeline` asks of a surface transfer."""

    centres: SurfaceSamples | None  # the RBF centres on the rest surface; None for the trilinear cage

    def deform(self, R: np.ndarray, t: np.ndarray) -> Deformed:
        """The surface for cell motions ``R`` (n, 3, 3), ``t`` (n, 3) (cell convention of :mod:`primo.cage`)."""
        ...


@dataclass
class RBFDeformer:
    """An :class:`embedding.rbf.RBFEmbedding` driven by a cage: each centre moves with its cell.

    Attributes
    ----------
    cage : Cage
    centres : SurfaceSamples
        The centres on the rest surface.
    centre_cells : (n,) int64
        The cell of every centre.
    embedding : RBFEmbedding
    """

    cage: Cage
    centres: SurfaceSamples
    centre_cells: np.ndarray
    embedding: RBFEmbedding

    def centre_positions(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The centres (n, 3) moved by their cells."""
        return rigid_transform_points(self.cage, R, t, self.centres.C, self.centre_cells)

    def deform(self, R: np.ndarray, t: np.ndarray) -> Deformed:
        t0 = time.perf_counter()
        X = self.centre_positions(R, t)
        t1 = time.perf_counter()
        out = self.embedding.deform(X - self.centres.C)
        return Deformed(V=out.V, stages_ms={"centres": (t1 - t0) * 1e3, **out.stages_ms})


@dataclass
class TrilinearDeformer:
    """The trilinear cage: vertices follow the grid nodes (:class:`primo.cage.TrilinearEmbedding`)."""

    embedding: TrilinearEmbedding
    centres: None = None
    centre_cells: None = None

    def deform(self, R: np.ndarray, t: np.ndarray) -> Deformed:
        t0 = time.perf_counter()
        V = self.embedding(R, t)
        return Deformed(V=V, stages_ms={"centres": 0.0, "interpolate": (time.perf_counter() - t0) * 1e3,
                                        "smooth": 0.0})


def deformer_precompute(model: Model, cage: Cage, spec: EmbeddingSpec, *, where: str = "") -> RBFDeformer | TrilinearDeformer:
    """The surface transfer ``spec`` asks for, on ``model``'s rest surface inside ``cage``.

    Parameters
    ----------
    model : Model
        V, F and, for the multi-domain method, W (its columns are the domains).
    cage : Cage
        Built from ``model.V, model.F``.
    spec : EmbeddingSpec
        ``[embedding]`` (method, centres, seed, sigma, ...).
    where : str
        How messages name the source (e.g. the scene file).
    """
    if spec.method == "trilinear":
        return TrilinearDeformer(TrilinearEmbedding(cage, model.V, cells=cage.vertex_cells))
    centres = rbf_centres(model, spec, where=where)
    cells = surface_point_cells(cage, centres.C, model.F, centres.fid, centres.B)
    try:
        emb = rbf_embedding(model, centres, spec)
    except InputError:
        raise
    except ValueError as exc:
        # The embedding checks its systems (conditioning, affine rank of a domain's centres): with
        # valid arrays, what fails is the choice of sigma and centres.
        factor = "default" if spec.sigma_factor is None else f"{spec.sigma_factor:g}"
        raise InputError(f"{where}[embedding] sigma = {spec.sigma!r}, sigma_factor = {factor}, "
                         f"centres = {spec.centres}: {str(exc).splitlines()[0]}") from None
    return RBFDeformer(cage=cage, centres=centres, centre_cells=cells, embedding=emb)


def rbf_centres(model: Model, spec: EmbeddingSpec, *, where: str = "") -> SurfaceSamples:
    """The RBF centres on the rest surface: Poisson-disk samples, or per-domain quotas (``sampling``)."""
    limit = max_poisson_samples(model.V, model.F)
    if spec.centres > limit:
        raise InputError(f"{where}[embedding] centres: {spec.centres} centres on a surface of "
                         f"{model.n_vertices} vertices; at most {limit}")
    quota = spec.sampling == "quota"

    def sample() -> dict:
        if quota:
            try:
                s = poisson_disk_quota_centres(model.V, model.F, model.W, spec.centres, minimum=spec.min_centres,
                                               seed=spec.seed)
            except ValueError as exc:  # the quotas cannot be met with this many centres
                raise InputError(f"{where}[embedding] sampling = \"quota\", centres = {spec.centres}, "
                                 f"min_centres = {spec.min_centres}: {str(exc).splitlines()[0]}") from None
        else:
            s = poisson_disk_centres(model.V, model.F, spec.centres, seed=spec.seed)
        return {"C": s.C, "fid": s.fid, "B": s.B}

    def check(a: dict) -> None:  # ValueError: an entry that cannot be these centres (it is resampled)
        if set(a) != {"C", "fid", "B"} or len(as_points(a["C"], "C")) != spec.centres:
            raise ValueError("centres of the wrong count or shape")
        as_surface_points(a["fid"], a["B"], len(model.F), spec.centres)

    # sampled once per mesh, count and seed: a second run needs no open3d (its import alone is ~0.6 s)
    params = {"mesh": array_digest(model.V, model.F), "centres": int(spec.centres), "seed": None if spec.seed is None else int(spec.seed),
              "sampling": spec.sampling,
              **({"weights": array_digest(model.W), "min_centres": int(spec.min_centres)} if quota else {})}
    a = cached_arrays("centres", params, ("embedding/sampling.py", "embedding/_open3d.py"), sample, check)
    return SurfaceSamples(C=a["C"], fid=a["fid"], B=a["B"])


def rbf_embedding(model: Model, centres: SurfaceSamples, spec: EmbeddingSpec) -> RBFEmbedding:
    """The RBF embedding (multi, single or geodesic) that ``spec`` asks for, on ``model``'s rest surface."""
    smooth = spec.smoothing if spec.smoothing_iterations > 0 else None
    sigma = "loo" if spec.loo_sigma else spec.sigma
    common = dict(smoothing_iterations=spec.smoothing_iterations, smooth=smooth)
    if spec.sigma_factor is not None:  # else the method's own default
        common["sigma_factor"] = spec.sigma_factor
    centre_bone = getattr(centres, "bone", None)
    if spec.method == "multi":
        names = list(model.bone_names) if len(model.bone_names) == model.W.shape[1] else None
        return multi_domain_rbf_precompute(model.V, model.F, model.W, centres.C, centres.fid, centres.B,
                                           sigma=sigma, band=spec.band, centre_bone=centre_bone, bone_names=names,
                                           min_centres=spec.min_centres, **common)
    if sigma == "loo":
        raise InputError("[embedding] sigma: 'loo' is for method = 'multi' only")
    # The single-RBF baselines have no domains; they smooth the same seam band as the multi-domain
    # method would, and fit the local linear parts of displacement smoothing per domain (merged as the
    # multi-domain method would), so that the comparison is like for like.
    band_mask = seam_band(model.F, model.W, spec.band)
    part = partition_domains(model.V, model.F, model.W, centres.C, centres.fid, centres.B, rings=0,
                             centre_bone=centre_bone, min_centres=spec.min_centres)
    common["groups"] = (part.vertex_domain, part.centre_domain)
    if spec.method == "single":
        return single_rbf_precompute(model.V, centres.C, F=model.F, band_mask=band_mask, sigma=sigma, **common)
    return geodesic_rbf_precompute(model.V, model.F, centres.C, centres.fid, centres.B, band_mask=band_mask, sigma=sigma,
                                   geodesics=spec.geodesics, progress=True, **common)
