"""The voxel cage: cells of a regular grid covering a closed surface.

A cell is kept when its closed cube intersects a triangle of the surface or
when its centre lies inside the surface, so every surface point lies in a kept
cell and the cage is solid. Two kept cells sharing a face are coupled.

Memory bound: the dense lookup grid (``int32``) and the inside test cover the
whole bounding grid, so the grid may hold at most ``max_grid_cells`` cells
(default 4,000,000: 16 MB of lookup, a few seconds of voxelisation).

Cell motions use the convention ``T_i(x) = R_i (x - c_i) + c_i + t_i`` with
``c_i`` the rest centre of cell ``i``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

DEFAULT_MAX_GRID_CELLS = 4_000_000

# corner k of a cell sits at offset (k>>2 & 1, k>>1 & 1, k & 1) cells from its minimum corner
CORNERS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], dtype=np.int64)


@dataclass
class Cage:
    """Kept cells of a regular grid and their face adjacency.

    Attributes
    ----------
    h : float
        Cell edge length.
    origin : (3,) float64
        Minimum corner of grid cell (0, 0, 0).
    shape : (3,) int64
        Grid cells along x, y, z.
    ijk : (n, 3) int64
        Grid index of every kept cell.
    centers : (n, 3) float64
        Rest centre of every kept cell.
    faces : (m, 2) int64
        Coupled cell pairs (i, j); cell j is cell i's neighbour in the +axis direction.
    face_axis : (m,) int64
        Axis (0, 1, 2) normal to the shared face.
    grid : (shape) int32
        Cell index of every grid cell, -1 where none is kept.
    """

    h: float
    origin: np.ndarray
    shape: np.ndarray
    ijk: np.ndarray
    centers: np.ndarray
    faces: np.ndarray
    face_axis: np.ndarray
    grid: np.ndarray = field(repr=False)

    @property
    def n_cells(self) -> int:
        return int(self.ijk.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])


# ----------------------------------------------------------------------------- validation

def _check_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] < 4:
        raise ValueError(f"V: expected (m, 3) vertex positions with m >= 4, got shape {V.shape}")
    if not np.all(np.isfinite(V)):
        raise ValueError("V: contains NaN or infinite coordinates")
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] < 4 or not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"F: expected (f, 3) integer triangles with f >= 4, got shape {F.shape} dtype {F.dtype}")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= V.shape[0]:
        raise ValueError(f"F: vertex index out of range [0, {V.shape[0]})")
    return V, F


def check_closed(F: np.ndarray) -> None:
    """Raise ``ValueError`` unless every edge of ``F`` is used by exactly two triangles.

    Parameters
    ----------
    F : (f, 3) int
        Triangles.
    """
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, inv, counts = np.unique(E[:, 0] * (int(F.max()) + 1) + E[:, 1], return_inverse=True, return_counts=True)
    bad = np.flatnonzero(counts != 2)
    if bad.size:
        k = int(np.flatnonzero(inv == bad[0])[0])
        raise ValueError(
            f"F: mesh is not closed and edge-manifold: {bad.size} edges are not shared by exactly two "
            f"triangles (e.g. edge {tuple(int(v) for v in E[k])} used {int(counts[bad[0]])} times)")


# ----------------------------------------------------------------------------- voxelisation

def _tri_box_overlap(T: np.ndarray, C: np.ndarray, e: float) -> np.ndarray:
    """Separating-axis test of triangles ``T`` (p, 3, 3) against cubes at ``C`` (p, 3), half size ``e``."""
    v = T - C[:, None, :]
    f = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]], axis=1)  # (p,3,3) edges
    ok = np.ones(len(T), dtype=bool)
    # box face normals
    ok &= (v.min(axis=1) <= e).all(axis=1) & (v.max(axis=1) >= -e).all(axis=1)
    # triangle plane
    n = np.cross(f[:, 0], f[:, 1])
    ok &= np.abs(np.einsum("pi,pi->p", n, v[:, 0])) <= e * np.abs(n).sum(axis=1)
    # the nine edge x axis cross products
    for a in range(3):
        ea = np.zeros(3)
        ea[a] = 1.0
        for j in range(3):
            ax = np.cross(ea, f[:, j])  # (p,3)
            p = np.einsum("pi,pki->pk", ax, v)
            r = e * np.abs(ax).sum(axis=1)
            ok &= (p.min(axis=1) <= r) & (p.max(axis=1) >= -r)
    return ok


def _surface_cells(V, F, origin, h, shape, chunk=400_000):
    """Flat grid indices of every cell whose closed cube meets a triangle."""
    T = V[F]  # (f,3,3)
    eps = 1e-9 * h
    lo = np.floor((T.min(axis=1) - origin - eps) / h).astype(np.int64)
    hi = np.floor((T.max(axis=1) - origin + eps) / h).astype(np.int64)
    lo = np.clip(lo, 0, shape - 1)
    hi = np.clip(hi, 0, shape - 1)
    ext = hi - lo + 1
    counts = ext.prod(axis=1)
    out = []
    tri_all = np.repeat(np.arange(len(F)), counts)
    start = np.concatenate([[0], np.cumsum(counts)])
    local_all = np.arange(start[-1]) - np.repeat(start[:-1], counts)
    for s in range(0, len(tri_all), chunk):
        tri = tri_all[s:s + chunk]
        local = local_all[s:s + chunk]
        ex = ext[tri]
        off = np.stack([local // (ex[:, 1] * ex[:, 2]), (local // ex[:, 2]) % ex[:, 1], local % ex[:, 2]], axis=1)
        ijk = lo[tri] + off
        centre = origin + (ijk + 0.5) * h
        keep = _tri_box_overlap(T[tri], centre, 0.5 * h + eps)
        ijk = ijk[keep]
        out.append(np.ravel_multi_index(ijk.T, shape))
    return np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)


def _inside(V, F, P):
    from embedding._open3d import open3d_core

    o3d = open3d_core()  # its compiled core only: the full import pulls dash and plotly

    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(V.astype(np.float32))
    mesh.triangle.indices = o3d.core.Tensor(F.astype(np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    # three rays per point with a majority vote makes the parity test robust to grazing hits
    occ = scene.compute_occupancy(o3d.core.Tensor(P.astype(np.float32)), nsamples=3).numpy()
    return occ > 0.5


def voxelize(V: np.ndarray, F: np.ndarray, h: float | None = None, n_cells: int | None = None, *,
             max_grid_cells: int = DEFAULT_MAX_GRID_CELLS, disconnected: str = "error") -> Cage:
    """Voxelise a closed triangle mesh into a face-connected cage of cubic cells.

    Parameters
    ----------
    V : (m, 3) float
        Vertex positions.
    F : (f, 3) int
        Triangles of a closed, edge-manifold surface.
    h : float, optional
        Cell edge length. Give exactly one of ``h`` and ``n_cells``.
    n_cells : int, optional
        Cells along the longest axis of the bounding box (``h = extent / n_cells``).
    max_grid_cells : int
        Memory bound on the bounding grid; a larger grid is an error.
    disconnected : {"error", "largest", "keep"}
        What to do with cells not face-connected to the largest group: raise
        (saying where), drop them, or keep them (each group then needs its own constraint).

    Returns
    -------
    Cage
    """
    V, F = _check_mesh(V, F)
    check_closed(F)
    if (h is None) == (n_cells is None):
        raise ValueError("h, n_cells: give exactly one of the cell size h and the cell count n_cells")
    if disconnected not in ("error", "largest", "keep"):
        raise ValueError(f"disconnected: expected 'error', 'largest' or 'keep', got {disconnected!r}")
    bmin, bmax = V.min(axis=0), V.max(axis=0)
    extent = bmax - bmin
    if n_cells is not None:
        if int(n_cells) != n_cells or n_cells < 1:
            raise ValueError(f"n_cells: expected a positive integer, got {n_cells!r}")
        h = float(extent.max()) / int(n_cells)
    h = float(h)
    if not np.isfinite(h) or h <= 0:
        raise ValueError(f"h: expected a positive finite cell size, got {h!r}")
    shape = np.maximum(1, np.ceil(extent / h - 1e-9)).astype(np.int64)
    total = float(np.prod(shape.astype(np.float64)))
    if total > max_grid_cells:
        raise ValueError(f"h: cell size {h:.4g} gives a grid of {total:.3g} cells, above the memory bound "
                         f"max_grid_cells={max_grid_cells}; use a larger cell size")
    origin = bmin.copy()
    surf = _surface_cells(V, F, origin, h, shape)
    all_ijk = np.indices(tuple(shape)).reshape(3, -1).T
    inside = np.flatnonzero(_inside(V, F, origin + (all_ijk + 0.5) * h))
    flat = np.union1d(surf, inside)
    if flat.size < 2:
        raise ValueError(f"h: cell size {h:.4g} gives {flat.size} cell(s); the cage needs at least two")
    cage = _build(origin, h, shape, flat)
    ncomp, labels = connected_components(_adjacency(cage), directed=False)
    if ncomp > 1:
        sizes = np.bincount(labels)
        big = int(np.argmax(sizes))
        if disconnected == "error":
            stray = int(np.flatnonzero(labels != big)[0])
            c = cage.centers[stray]
            raise ValueError(
                f"V, F: cage has {ncomp} face-connected groups; cell {stray} at centre "
                f"({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) is not face-connected to the largest "
                f"(pass disconnected='largest' or 'keep')")
        if disconnected == "largest":
            cage = _build(origin, h, shape, flat[labels == big])
            if cage.n_cells < 2:
                raise ValueError(f"h: cell size {h:.4g} leaves fewer than two connected cells")
    return cage


def _build(origin, h, shape, flat) -> Cage:
    flat = np.sort(flat)
    ijk = np.stack(np.unravel_index(flat, tuple(shape)), axis=1).astype(np.int64)
    grid = np.full(tuple(shape), -1, dtype=np.int32)
    grid.reshape(-1)[flat] = np.arange(flat.size, dtype=np.int32)
    centers = origin + (ijk + 0.5) * h
    pairs, axes = [], []
    for a in range(3):  # three axes, not a per-cell loop
        nb = ijk.copy()
        nb[:, a] += 1
        ok = nb[:, a] < shape[a]
        j = np.full(len(ijk), -1, dtype=np.int64)
        j[ok] = grid[tuple(nb[ok].T)]
        ok = j >= 0
        pairs.append(np.stack([np.flatnonzero(ok), j[ok]], axis=1))
        axes.append(np.full(ok.sum(), a, dtype=np.int64))
    faces = np.concatenate(pairs).astype(np.int64)
    return Cage(h=h, origin=np.asarray(origin, float), shape=np.asarray(shape, np.int64), ijk=ijk,
                centers=centers, faces=faces, face_axis=np.concatenate(axes), grid=grid)


def _adjacency(cage: Cage) -> sp.csr_matrix:
    n, f = cage.n_cells, cage.faces
    return sp.csr_matrix((np.ones(len(f)), (f[:, 0], f[:, 1])), shape=(n, n))


def box_cage(shape: tuple[int, int, int], h: float = 1.0, origin=(0.0, 0.0, 0.0), mask: np.ndarray | None = None) -> Cage:
    """A cage of grid cells directly (no mesh): all cells of ``shape``, or those where ``mask`` is true.

    Parameters
    ----------
    shape : (3,) int
        Grid cells along x, y, z.
    h : float
        Cell edge length.
    origin : (3,) float
        Minimum corner.
    mask : bool array of ``shape``, optional
        Which grid cells to keep.
    """
    shape = np.asarray(shape, np.int64)
    if shape.shape != (3,) or (shape < 1).any():
        raise ValueError(f"shape: expected three positive cell counts, got {shape}")
    if mask is None:
        mask = np.ones(tuple(shape), bool)
    flat = np.flatnonzero(np.asarray(mask, bool).reshape(-1))
    if flat.size < 2:
        raise ValueError("mask: the cage needs at least two cells")
    return _build(np.asarray(origin, float), float(h), shape, flat)


# ----------------------------------------------------------------------------- point lookup

def point_cells(cage: Cage, P: np.ndarray, outside: str = "raise", tol: float = 1e-7) -> np.ndarray:
    """Cell index of every point.

    Points on a shared face go to one of the cells; points up to ``tol * h``
    outside a kept cell's cube (rounding) are given that cell.

    Parameters
    ----------
    cage : Cage
    P : (p, 3) float
        Query points.
    outside : {"raise", "minus_one"}
        Points in no kept cell: raise ``ValueError``, or return -1 for them.
    tol : float
        Tolerance, in cell sizes, for points on the surface of the cage.

    Returns
    -------
    (p,) int64
    """
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"P: expected (p, 3) points, got shape {P.shape}")
    if outside not in ("raise", "minus_one"):
        raise ValueError(f"outside: expected 'raise' or 'minus_one', got {outside!r}")
    u = (P - cage.origin) / cage.h
    cell = _lookup(cage, np.floor(u).astype(np.int64))
    miss = np.flatnonzero(cell < 0)
    if miss.size:
        # a point on a cube's boundary may have rounded into the empty neighbour: try the nearby cells
        um = u[miss]
        for off in np.indices((3, 3, 3)).reshape(3, -1).T - 1:
            if not off.any():
                continue
            cand = np.floor(um + off * tol).astype(np.int64)
            c = _lookup(cage, cand)
            take = (cell[miss] < 0) & (c >= 0)
            cell[miss[take]] = c[take]
    bad = np.flatnonzero(cell < 0)
    if bad.size and outside == "raise":
        p = P[bad[0]]
        raise ValueError(f"P: {bad.size} point(s) lie in no cage cell, e.g. point {bad[0]} at "
                         f"({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g})")
    return cell


def _lookup(cage: Cage, ijk: np.ndarray) -> np.ndarray:
    ok = ((ijk >= 0) & (ijk < cage.shape)).all(axis=1)
    out = np.full(len(ijk), -1, dtype=np.int64)
    out[ok] = cage.grid[tuple(ijk[ok].T)]
    return out


def cells_in_box(cage: Cage, lo=None, hi=None) -> np.ndarray:
    """Indices of cells whose centre lies in the axis-aligned box ``[lo, hi]`` (None: unbounded)."""
    lo = np.full(3, -np.inf) if lo is None else np.asarray(lo, float)
    hi = np.full(3, np.inf) if hi is None else np.asarray(hi, float)
    return np.flatnonzero(((cage.centers >= lo) & (cage.centers <= hi)).all(axis=1))


# ----------------------------------------------------------------------------- moving points

def rigid_transform_points(cage: Cage, R: np.ndarray, t: np.ndarray, P: np.ndarray,
                           cells: np.ndarray | None = None) -> np.ndarray:
    """Move points by the rigid motion of the cell they lie in.

    Parameters
    ----------
    cage : Cage
    R : (n, 3, 3) float
        Cell rotations.
    t : (n, 3) float
        Cell translations (of the centres).
    P : (p, 3) float
        Rest points.
    cells : (p,) int, optional
        Cell of every point (from :func:`point_cells`); looked up when omitted.

    Returns
    -------
    (p, 3) float64
    """
    P = np.asarray(P, dtype=np.float64)
    if cells is None:
        cells = point_cells(cage, P)
    c = cage.centers[cells]
    return np.einsum("pij,pj->pi", R[cells], P - c) + c + t[cells]


def cell_corners(cage: Cage, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Deformed corners of every cell, (n, 8, 3), corner order :data:`CORNERS`."""
    a = (CORNERS - 0.5) * cage.h  # rest corner offsets from the centre
    return np.einsum("nij,kj->nki", R, a) + (cage.centers + t)[:, None, :]


class TrilinearEmbedding:
    """Trilinear cage: points follow the grid nodes, each node the mean of its cells' corners.

    Parameters
    ----------
    cage : Cage
    P : (p, 3) float
        Rest points inside the cage.
    """

    def __init__(self, cage: Cage, P: np.ndarray):
        P = np.asarray(P, dtype=np.float64)
        self.cage = cage
        self.cells = point_cells(cage, P)
        n = cage.n_cells
        node_ijk = (cage.ijk[:, None, :] + CORNERS[None]).reshape(-1, 3)
        key = np.ravel_multi_index(node_ijk.T, tuple(cage.shape + 1))
        self.node_keys, cell_node = np.unique(key, return_inverse=True)
        self.cell_nodes = cell_node.reshape(n, 8)  # (n,8) node of every cell corner
        n_nodes = len(self.node_keys)
        count = np.bincount(cell_node, minlength=n_nodes).astype(np.float64)
        # averaging operator: node <- mean of the cell corners that coincide at rest
        self.A = sp.csr_matrix((1.0 / count[cell_node], (cell_node, np.arange(8 * n))), shape=(n_nodes, 8 * n))
        u = np.clip((P - cage.origin) / cage.h - cage.ijk[self.cells], 0.0, 1.0)
        w = np.ones((len(P), 8))
        for k in range(8):  # the eight trilinear basis functions
            for a in range(3):
                w[:, k] *= u[:, a] if CORNERS[k, a] else 1.0 - u[:, a]
        rows = np.repeat(np.arange(len(P)), 8)
        self.W = sp.csr_matrix((w.ravel(), (rows, self.cell_nodes[self.cells].ravel())), shape=(len(P), n_nodes))
        self.WA = (self.W @ self.A).tocsr()

    def nodes(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Deformed grid nodes, (nodes, 3)."""
        return self.A @ cell_corners(self.cage, R, t).reshape(-1, 3)

    def __call__(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Deformed points, (p, 3)."""
        return self.WA @ cell_corners(self.cage, R, t).reshape(-1, 3)

    def corner_jacobian_dets(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Determinant of the trilinear map's Jacobian at every cell's eight corners, (n, 8), in h^3 units.

        All positive means no trilinear cell is inverted.
        """
        X = self.nodes(R, t)[self.cell_nodes]  # (n,8,3)
        idx = {tuple(c): k for k, c in enumerate(CORNERS)}
        dets = np.empty((self.cage.n_cells, 8))
        for k, c in enumerate(CORNERS):  # eight corners: the three edges leaving each one
            cols = []
            for a in range(3):
                o = c.copy()
                o[a] = 1 - o[a]
                sgn = 1.0 if c[a] == 0 else -1.0
                cols.append(sgn * (X[:, idx[tuple(o)]] - X[:, k]))
            dets[:, k] = np.linalg.det(np.stack(cols, axis=-1))
        return dets / self.cage.h ** 3


def grid_surface(mask: np.ndarray, h: float = 1.0, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle surface bounding a set of grid cells (synthetic test shapes: boxes, bars, L-shapes).

    Parameters
    ----------
    mask : (a, b, c) bool
        Solid cells.
    h : float
        Cell edge length.
    origin : (3,) float
        Minimum corner of cell (0, 0, 0).

    Returns
    -------
    V : (m, 3) float64
    F : (f, 3) int64
        Outward-facing triangles; closed and edge-manifold when no two solid cells touch along an edge only.
    """
    mask = np.asarray(mask, bool)
    if mask.ndim != 3 or not mask.any():
        raise ValueError("mask: expected a 3-D boolean array with at least one solid cell")
    P = np.pad(mask, 1)
    quads = []
    for a in range(3):  # boundary faces normal to each axis, both orientations
        u, v = (a + 1) % 3, (a + 2) % 3
        diff = P[tuple(slice(1, None) if k == a else slice(None) for k in range(3))].astype(np.int8) - \
            P[tuple(slice(None, -1) if k == a else slice(None) for k in range(3))].astype(np.int8)
        for sgn in (-1, 1):  # -1: solid below the face (normal +a); +1: solid above (normal -a)
            idx = np.argwhere(diff == sgn) - 1  # cell index of the face's lower corner, offset by padding
            idx[:, u] += 1
            idx[:, v] += 1
            idx[:, a] += 1
            c = np.zeros((len(idx), 4, 3), np.int64)
            eu, ev = np.eye(3, dtype=np.int64)[u], np.eye(3, dtype=np.int64)[v]
            base = idx.copy()
            base[:, u] -= 1
            base[:, v] -= 1
            corners = [base, base + eu, base + eu + ev, base + ev]
            if sgn == 1:
                corners = corners[::-1]
            c[:] = np.stack(corners, axis=1)
            quads.append(c)
    Q = np.concatenate(quads)  # (q,4,3) grid nodes, counter-clockwise seen from outside
    nodes, inv = np.unique(Q.reshape(-1, 3), axis=0, return_inverse=True)
    Qi = inv.reshape(-1, 4)
    F = np.concatenate([Qi[:, [0, 1, 2]], Qi[:, [0, 2, 3]]]).astype(np.int64)
    V = np.asarray(origin, float) + nodes * float(h)
    return V, F
