"""Implicit modelling toolkit for the built-in characters.

A shape is a tree of primitives (round cones, ellipsoids) combined with
polynomial smooth-min unions.  It is sampled on a regular grid (each primitive
only inside its own padded bounding box, so the cost scales with the surface,
not the grid), meshed with marching cubes and brought to an exact vertex count
with pymeshlab (isotropic remeshing, then quadric edge-collapse decimation with
topology preservation).  Everything is deterministic.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from embedding.surface import crop_faces, signed_volume, vertex_components

# Distances are clamped to this cap outside a primitive's padded box; it must
# exceed every blend radius plus a few grid cells.
_CAP = 0.15


# --------------------------------------------------------------------------- primitives
@dataclass(frozen=True)
class RoundCone:
    """Capsule with linearly varying radius from ``a`` (radius ``ra``) to ``b`` (``rb``)."""

    a: tuple
    b: tuple
    ra: float
    rb: float

    def bbox(self):
        a, b = np.asarray(self.a, float), np.asarray(self.b, float)
        r = max(self.ra, self.rb)
        return np.minimum(a, b) - r, np.maximum(a, b) + r

    def sdf(self, P):
        a = np.asarray(self.a, float)
        b = np.asarray(self.b, float)
        r1, r2 = float(self.ra), float(self.rb)
        ba = b - a
        l2 = float(ba @ ba)
        rr = r1 - r2
        a2 = l2 - rr * rr
        il2 = 1.0 / l2
        pa = P - a
        y = pa @ ba
        z = y - l2
        q = pa * l2 - y[..., None] * ba
        x2 = np.einsum("...i,...i->...", q, q)
        y2 = y * y * l2
        z2 = z * z * l2
        k = np.sign(rr) * rr * rr * x2
        d_mid = (np.sqrt(np.maximum(x2 * a2 * il2, 0.0)) + y * rr) * il2 - r1
        d_b = np.sqrt(x2 + z2) * il2 - r2
        d_a = np.sqrt(x2 + y2) * il2 - r1
        return np.where(np.sign(z) * a2 * z2 > k, d_b, np.where(np.sign(y) * a2 * y2 < k, d_a, d_mid))


def frame(main, hint=(0.0, 1.0, 0.0)):
    """Rotation whose columns are (main, second, third) axes; ``main`` normalised."""
    e0 = np.asarray(main, float)
    e0 = e0 / np.linalg.norm(e0)
    h = np.asarray(hint, float)
    if abs(e0 @ h / np.linalg.norm(h)) > 0.99:
        h = np.array([1.0, 0.0, 0.0]) if abs(e0[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = h - (h @ e0) * e0
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e0, e1)
    return tuple(map(tuple, np.stack([e0, e1, e2], axis=1)))


@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with centre ``c``, semi-axes ``r`` along the columns of ``R``."""

    c: tuple
    r: tuple
    R: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def bbox(self):
        c = np.asarray(self.c, float)
        R = np.asarray(self.R, float)
        ext = np.abs(R) @ np.asarray(self.r, float)
        return c - ext, c + ext

    def sdf(self, P):
        q = (P - np.asarray(self.c, float)) @ np.asarray(self.R, float)
        r = np.asarray(self.r, float)
        a = q / r
        k0 = np.sqrt(np.einsum("ij,ij->i", a, a))
        a /= r
        k1 = np.sqrt(np.einsum("ij,ij->i", a, a))
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


@dataclass
class Union:
    """Smooth union (polynomial smooth-min, blend radius ``k``) of children."""

    children: list
    k: float = 0.0
    sharp_pairs: list = field(default_factory=list)

    def bbox(self):
        boxes = [c.bbox() for c in self.children]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


@dataclass
class Fan:
    """``min_i smin(base, child_i, k_i)``: each child blends with a shared base,
    children never blend with each other (e.g. fingers on a palm).  The base is
    evaluated once."""

    base: object
    children: list
    ks: list

    def bbox(self):
        boxes = [c.bbox() for c in [self.base, *self.children]]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)


def smin(a, b, k):
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


@dataclass
class Grid:
    lo: np.ndarray
    h: float
    shape: tuple

    def axes(self):
        return [self.lo[i] + self.h * np.arange(self.shape[i]) for i in range(3)]



def field_at(node, P: np.ndarray) -> np.ndarray:
    """Field of ``node`` at points ``P`` (n, 3), clamped to ``_CAP``.

    A primitive is evaluated only at points inside its box padded by ``_CAP``
    (elsewhere it counts as ``_CAP``); a union's smooth-min is applied only
    there, which changes the field only where it exceeds ``_CAP - k``, far from
    the zero level set.
    """
    P = np.asarray(P, dtype=np.float64)
    out = np.full(len(P), _CAP, dtype=np.float64)
    m = _box_mask(node, P)
    if m.any():
        out[m] = _eval(node, P[m])
    return out


def _box_mask(node, Q):
    lo, hi = node.bbox()
    lo = lo - _CAP
    hi = hi + _CAP
    m = Q[:, 0] >= lo[0]
    for i in range(3):
        c = Q[:, i]
        if i:
            m &= c >= lo[i]
        m &= c <= hi[i]
    return m


def _eval(node, Q):
    if isinstance(node, Fan):
        base = np.full(len(Q), _CAP, dtype=np.float64)
        m = _box_mask(node.base, Q)
        if m.any():
            base[m] = _eval(node.base, Q[m])
        acc = base.copy()
        for ch, k in zip(node.children, node.ks):
            m = _box_mask(ch, Q)
            if not m.any():
                continue
            v = _eval(ch, Q[m])
            acc[m] = np.minimum(acc[m], smin(base[m], v, k))
        return np.minimum(acc, _CAP)
    if isinstance(node, Union):
        acc = np.full(len(Q), _CAP, dtype=np.float64)
        for ch in node.children:
            m = _box_mask(ch, Q)
            if not m.any():
                continue
            v = _eval(ch, Q[m])
            acc[m] = smin(acc[m], v, node.k)
        return np.minimum(acc, _CAP)
    return np.minimum(node.sdf(Q), _CAP)


def sample(node, grid: Grid, coarse: int = 4) -> np.ndarray:
    """Field of ``node`` on ``grid``, exact near the surface (narrow band).

    The field is first sampled every ``coarse`` cells; fine samples are
    evaluated only in coarse cells that may hold the surface (|f| within the
    cell diagonal at a corner), elsewhere they take the nearest coarse value
    (right sign, far from the level set).
    """
    ax = grid.axes()
    c = coarse
    cshape = tuple(-(-grid.shape[i] // c) + 1 for i in range(3))
    cax = [grid.lo[i] + grid.h * c * np.arange(cshape[i]) for i in range(3)]
    CP = np.stack(np.meshgrid(*cax, indexing="ij"), axis=-1).reshape(-1, 3)
    fc = field_at(node, CP).reshape(cshape)
    # coarse cells near the surface
    diag = 1.25 * grid.h * c * np.sqrt(3.0)
    near = np.abs(fc) < diag
    # a cell can hold the surface only if every corner is within the diagonal
    # of it (the field is ~1-Lipschitz); sign changes are kept regardless
    cs = tuple(n - 1 for n in cshape)
    cell = np.ones(cs, bool)
    pos = np.zeros(cs, bool)
    neg = np.zeros(cs, bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                sl = (slice(dx, dx + cs[0]), slice(dy, dy + cs[1]), slice(dz, dz + cs[2]))
                cell &= near[sl]
                pos |= fc[sl] > 0
                neg |= fc[sl] <= 0
    cell |= pos & neg
    # fine field: nearest coarse value, then exact values in the band
    ii = [np.minimum((np.arange(grid.shape[i]) + c // 2) // c, cshape[i] - 1) for i in range(3)]
    out = fc[np.ix_(ii[0], ii[1], ii[2])].copy()
    fine_mask = np.zeros(grid.shape, bool)
    ci = np.argwhere(cell)
    # expand each marked coarse cell to its (c+1)^3 fine samples
    offs = np.stack(np.meshgrid(*[np.arange(c + 1)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    fi = (ci[:, None, :] * c + offs[None]).reshape(-1, 3)
    fi = fi[np.all(fi < np.array(grid.shape), axis=1)]
    fine_mask[fi[:, 0], fi[:, 1], fi[:, 2]] = True
    w = np.argwhere(fine_mask)
    FP = np.stack([ax[0][w[:, 0]], ax[1][w[:, 1]], ax[2][w[:, 2]]], axis=1)
    out[w[:, 0], w[:, 1], w[:, 2]] = field_at(node, FP)
    return out


# --------------------------------------------------------------------------- meshing
def polygonize(node, h: float):
    """Marching cubes of ``node`` at grid spacing ``h``; returns (V, F) outward."""
    from skimage.measure import marching_cubes  # scikit-image: heavy, only when a character is built

    lo, hi = node.bbox()
    lo = np.floor((lo - 3 * h) / h) * h
    hi = hi + 3 * h
    shape = tuple(int(np.ceil((hi[i] - lo[i]) / h)) + 1 for i in range(3))
    grid = Grid(lo, h, shape)
    field_ = sample(node, grid)
    V, F, _, _ = marching_cubes(field_, level=0.0, spacing=(h, h, h), allow_degenerate=False)
    V = V + lo
    F = F.astype(np.int64)
    if signed_volume(V, F) < 0:
        F = F[:, ::-1].copy()
    return V.astype(np.float64), F


def largest_component(V, F):
    n, lab = vertex_components(F, len(V))
    if n == 1:
        return V, F
    counts = np.bincount(lab[F[:, 0]], minlength=n)
    Fk, used = crop_faces(F, lab == int(np.argmax(counts)))
    return V[used], Fk


def to_vertex_count(V, F, n_vertices: int, *, remesh_factor: float = 1.25, iterations: int = 5):
    """Isotropic remesh to about ``remesh_factor * n`` vertices, decimate to exactly n."""
    import pymeshlab as pml  # heavy (MeshLab), only when a character is built

    ms = pml.MeshSet()
    ms.add_mesh(pml.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_unreferenced_vertices()
    area = _area(V, F)
    # equilateral triangles of edge L: area per vertex ~ sqrt(3)/2 L^2
    target_v = max(int(n_vertices * remesh_factor), n_vertices + 8)
    L = float(np.sqrt(area / target_v / (np.sqrt(3) / 2)))
    # remeshing straight from the marching-cubes mesh is much faster than a
    # quadric pre-decimation and gives well-shaped triangles
    ms.meshing_isotropic_explicit_remeshing(iterations=iterations, targetlen=pml.PureValue(L),
                                            featuredeg=180.0, checksurfdist=False)
    target_f = 2 * n_vertices - 4
    for _ in range(4):
        cur = ms.current_mesh()
        if cur.vertex_number() == n_vertices and cur.face_number() == target_f:
            break
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=target_f, preservetopology=True, optimalplacement=True,
            planarquadric=True, qualitythr=0.5, preservenormal=True, autoclean=True)
    m = ms.current_mesh()
    V2 = np.asarray(m.vertex_matrix(), dtype=np.float64)
    F2 = np.asarray(m.face_matrix(), dtype=np.int64)
    # drop unreferenced vertices (if any), keep order
    used = np.zeros(len(V2), bool)
    used[F2.ravel()] = True
    if not used.all():
        remap = np.cumsum(used) - 1
        V2, F2 = V2[used], remap[F2]
    if signed_volume(V2, F2) < 0:
        F2 = F2[:, ::-1].copy()
    return np.ascontiguousarray(V2), np.ascontiguousarray(F2)


def _area(V, F):
    return float(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum() / 2)
