"""Multi-domain RBF surface embedding: sampling, domains, RBF, seam smoothing, baselines.

This package knows nothing of the PriMO solver; it maps centre displacements to surface vertices.
The public names below are importable from ``embedding`` directly; each loads its module on first use.
"""
from __future__ import annotations

import importlib

#: public name -> module that defines it
_EXPORTS: dict[str, str] = {
    # centres on the surface
    "SurfaceSamples": "embedding.sampling", "poisson_disk_centres": "embedding.sampling",
    "poisson_disk_quota_centres": "embedding.sampling", "barycentric_interpolate": "embedding.sampling",
    # the multi-domain embedding and its result
    "multi_domain_rbf_precompute": "embedding.rbf", "RBFEmbedding": "embedding.rbf",
    "EmbeddingResult": "embedding.rbf",
    # domains and seams
    "DomainPartition": "embedding.domains", "Merge": "embedding.domains", "partition_domains": "embedding.domains",
    "dominant_bone": "embedding.domains", "MIN_CENTRES": "embedding.domains",
    # kernel width
    "SIGMA_FACTOR": "embedding.sigma", "SIGMA_RULES": "embedding.sigma", "loo_sigma": "embedding.sigma",
    # seam smoothing
    "SeamSmoothing": "embedding.smoothing", "seam_smoothing_precompute": "embedding.smoothing",
    "laplacian_smooth": "embedding.smoothing",
    # mesh data shared between precomputes
    "Surface": "embedding.surface", "surface_precompute": "embedding.surface",
    # baselines
    "single_rbf_precompute": "embedding.baselines", "geodesic_rbf_precompute": "embedding.baselines",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'embedding' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # next time, no __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
