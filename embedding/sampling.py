"""Poisson-disk RBF centres on a triangle surface, each tied to the triangle it lies on; per-domain quotas."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._open3d import open3d_core
from ._validate import as_mesh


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
    bone: np.ndarray | None = None  # (n,) int64: the bone (domain) each was sampled for, by quota sampling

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
    o3d = open3d_core()  # its compiled core only: the full import pulls dash and plotly

    V, F = as_mesh(V, F)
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


def domain_quotas(area: np.ndarray, capacity: np.ndarray, n: int, minimum: int) -> np.ndarray:
    """Centres per domain: ``minimum`` each (or all its ``capacity``), the rest in proportion to area.

    Largest-remainder rounding; a domain never gets more than its ``capacity``.

    Parameters
    ----------
    area : (d,) float array
        Surface area of each domain.
    capacity : (d,) int array
        Most centres each domain can hold (its vertex count).
    n : int
        Total, ``minimum * d <= n <= capacity.sum()`` (fewer domains' worth is an error).
    minimum : int

    Returns
    -------
    (d,) int64, summing to ``n``
    """
    area = np.asarray(area, dtype=float)
    cap = np.asarray(capacity, dtype=np.int64)
    d = area.size
    floor = np.minimum(cap, minimum)
    if floor.sum() > n:
        raise ValueError(
            f"{n} centres cannot give each of {d} domains {minimum}: ask for at least {int(floor.sum())} centres "
            f"or a smaller minimum"
        )
    if n > cap.sum():
        raise ValueError(f"asked for {n} centres but the domains hold at most {int(cap.sum())}")
    q = floor.copy()
    while (rest := n - int(q.sum())) > 0:  # a round or two: area shares of the rest, clipped at capacity
        room = cap - q
        w = np.where(room > 0, area, 0.0)
        if not w.sum() > 0:
            w = (room > 0).astype(float)
        share = rest * w / w.sum()
        add = np.minimum(np.floor(share).astype(np.int64), room)
        frac = np.where(room - add > 0, share - np.floor(share), -np.inf)
        for k in np.argsort(-frac, kind="stable")[: rest - int(add.sum())]:
            if np.isfinite(frac[k]):
                add[k] += 1
        q += add
    return q


def face_domains(W: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The bone of each triangle: the largest weight at its centroid, among bones that dominate a vertex (f,)."""
    W = np.asarray(W, dtype=float)
    owned = np.bincount(W.argmax(axis=1), minlength=W.shape[1]) > 0
    Wf = W[np.asarray(F)].mean(axis=1)
    Wf[:, ~owned] = -np.inf
    return Wf.argmax(axis=1).astype(np.int64)


def poisson_disk_quota_centres(
    V: np.ndarray,
    F: np.ndarray,
    W: np.ndarray,
    n: int,
    *,
    minimum: int = 10,
    seed: int = 0,
    init_factor: float = 5.0,
) -> SurfaceSamples:
    """``n`` centres, Poisson-disk within each domain, every domain getting at least ``minimum``.

    The surface is split into domains by the bone of each triangle
    (:func:`face_domains`, which agrees with the dominant bone of the vertices
    away from seams); each domain gets :func:`domain_quotas` centres (the
    ``minimum``, then the rest in proportion to its area) and
    :func:`poisson_disk_centres` places them on the domain's own triangles. The
    disk property holds within a domain, not across a seam (centres of two
    domains never share a system). A domain with fewer vertices than
    ``minimum`` gets as many centres as it has vertices.

    Parameters
    ----------
    V : (m, 3), F : (f, 3)
    W : (m, b) float array
        Skinning weights.
    n : int
    minimum : int
        Least centres per domain (the partition's ``min_centres``).
    seed : int

    Returns
    -------
    SurfaceSamples
        With ``bone`` (n,): the bone each centre was sampled for; pass it as the
        partition's ``centre_bone`` so that every domain keeps its quota.
    """
    V, F = as_mesh(V, F)
    W = np.asarray(W, dtype=float)
    if W.ndim != 2 or W.shape[0] != V.shape[0]:
        raise ValueError(f"W must have one row per vertex ({V.shape[0]}), got shape {W.shape}")
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not isinstance(minimum, (int, np.integer)) or minimum < 1:
        raise ValueError(f"minimum must be a positive integer, got {minimum!r}")
    fb = face_domains(W, F)
    bones = np.unique(fb)
    T = V[F]
    farea = 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)
    subs, area, cap = [], [], []
    for b in bones:
        faces = np.flatnonzero(fb == b)
        used = np.unique(F[faces])
        remap = np.full(V.shape[0], -1, dtype=np.int64)
        remap[used] = np.arange(used.size)
        subs.append((faces, used, remap[F[faces]]))
        area.append(farea[faces].sum())
        cap.append(used.size)
    q = domain_quotas(np.array(area), np.array(cap), int(n), int(minimum))
    C, fid, B, bone = [], [], [], []
    for b, (faces, used, Fs), k in zip(bones, subs, q):
        if k == 0:
            continue
        s = poisson_disk_centres(V[used], Fs, int(k), seed=seed, init_factor=init_factor)
        fid.append(faces[s.fid])
        B.append(s.B)
        bone.append(np.full(int(k), b, dtype=np.int64))
    fid, B = np.concatenate(fid), np.concatenate(B)
    C = barycentric_interpolate(V, F, fid, B)
    return SurfaceSamples(C=C, fid=fid, B=B, bone=np.concatenate(bone))
