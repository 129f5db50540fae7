"""Poisson-disk RBF centres on a triangle surface, each tied to the triangle it lies on."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import as_faces, as_points


@dataclass(frozen=True)
class SurfaceSamples:
    """Points on a triangle surface with the triangle and barycentric coordinates of each.

    Attributes
    ----------
    C : (n, 3) float64
        Sample positions; ``C[k] == B[k] @ V[F[fid[k]]]`` to rounding.
    fid : (n,) int64
        Triangle each sample lies on.
    B : (n, 3) float64
        Barycentric coordinates in that triangle (non-negative, rows sum to 1).
    """

    C: np.ndarray
    fid: np.ndarray
    B: np.ndarray

    def __len__(self) -> int:
        return int(self.C.shape[0])


def barycentric_interpolate(X: np.ndarray, F: np.ndarray, fid: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Interpolate per-vertex values at surface points.

    Parameters
    ----------
    X : (m, k) array
        Per-vertex values (positions, weights, ...).
    F : (f, 3) int array
    fid : (n,) int array
    B : (n, 3) float array

    Returns
    -------
    (n, k) array
    """
    X = np.asarray(X)
    tri = np.asarray(F)[np.asarray(fid)]
    return np.einsum("nj,njk->nk", np.asarray(B, dtype=float), X[tri])


def max_poisson_samples(V: np.ndarray, F: np.ndarray) -> int:
    """The most centres :func:`poisson_disk_centres` accepts on this mesh: its vertex count.

    Denser centres than vertices cannot be told apart by the surface they deform
    (the disk radius falls below the mesh's own edge length), and their kernel
    systems become numerically singular long before that.
    """
    return int(np.asarray(V).shape[0])


def poisson_disk_centres(
    V: np.ndarray,
    F: np.ndarray,
    n: int,
    *,
    seed: int = 0,
    init_factor: float = 5.0,
) -> SurfaceSamples:
    """Exactly ``n`` Poisson-disk samples on the surface ``(V, F)``.

    Uses open3d's sample elimination (Yuksel 2015), which always returns exactly
    ``n`` points, then projects each point back onto the mesh to recover the
    triangle it lies on; positions are rebuilt in double precision from the
    barycentric coordinates so that ``C`` lies exactly on the surface.

    Parameters
    ----------
    V : (m, 3) float array
        Vertex positions.
    F : (f, 3) int array
        Triangles.
    n : int
        Number of samples, ``1 <= n <= max_poisson_samples(V, F)``.
    seed : int
        Seed of open3d's generator; the same seed gives identical samples.
    init_factor : float
        Size of the uniform candidate set relative to ``n`` (open3d's default 5).

    Returns
    -------
    SurfaceSamples
        ``C`` (n, 3), ``fid`` (n,), ``B`` (n, 3).
    """
    import open3d as o3d  # imported here: the wheel loads system libraries at import

    V = as_points(V, "V")
    F = as_faces(F, V.shape[0], "F")
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool):
        raise ValueError(f"n must be an integer, got {type(n).__name__}")
    n = int(n)
    limit = max_poisson_samples(V, F)
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    if n > limit:
        raise ValueError(
            f"asked for {n} Poisson-disk centres but this surface of {limit} vertices holds at most {limit}"
        )
    if not init_factor >= 1.0:
        raise ValueError(f"init_factor must be >= 1, got {init_factor}")

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32)))
    o3d.utility.random.seed(int(seed))
    pcd = mesh.sample_points_poisson_disk(number_of_points=n, init_factor=float(init_factor))
    P = np.asarray(pcd.points, dtype=np.float64)
    if P.shape[0] != n:  # open3d promises n; guard in case a version does not
        raise ValueError(f"open3d returned {P.shape[0]} Poisson-disk samples instead of {n}")

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(V.astype(np.float32), F.astype(np.uint32))
    hit = scene.compute_closest_points(P.astype(np.float32))
    fid = hit["primitive_ids"].numpy().astype(np.int64)
    uv = hit["primitive_uvs"].numpy().astype(np.float64)
    # open3d's uv weight the triangle's second and third corners
    B = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
    B = np.clip(B, 0.0, None)
    B /= B.sum(axis=1, keepdims=True)
    C = barycentric_interpolate(V, F, fid, B)
    return SurfaceSamples(C=C, fid=fid, B=B)
