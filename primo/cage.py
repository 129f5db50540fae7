"""The voxel cage: cells of a regular grid covering a closed surface.

A voxel is kept when its closed cube intersects a triangle of the surface or
when its centre lies inside the surface, so every surface point lies in a kept
voxel and the cage is solid. Two kept voxels sharing a face are coupled.

Topology: a voxel that holds several connected pieces of the solid (two
fingers, a leg and a tail) is split into one cell per piece (Nesme et al.
2009), found on sub-voxel samples (:mod:`primo.pieces`); cells are then
coupled across a face only where their pieces meet through it, and surface
points go to the piece beneath them. When no voxel splits, the cage is the
one-cell-per-voxel cage, bit for bit.

Memory bound: the dense lookup grid (``int32``) and the inside test cover the
whole bounding grid, so the grid may hold at most ``max_grid_cells`` cells
(default 4,000,000: 16 MB of lookup, a few seconds of voxelisation).

Cell motions use the convention ``T_i(x) = R_i (x - c_i) + c_i + t_i`` with
``c_i`` the rest centre of cell ``i``.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from embedding._validate import as_mesh
from embedding.surface import check_closed, half_edges

from .pieces import column_crossings, voxel_pieces

DEFAULT_MAX_GRID_CELLS = 4_000_000
#: Sub-voxel samples per cell edge for finding the pieces of solid in a voxel: gaps wider
#: than h / DEFAULT_SUB separate (results/cage/README.md has the measurements behind 12).
DEFAULT_SUB = 12


class CageWarning(UserWarning):
    """The cage cannot represent part of the model (parts it glues together), said with where."""

# corner k of a cell sits at offset (k>>2 & 1, k>>1 & 1, k & 1) cells from its minimum corner
CORNERS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], dtype=np.int64)


@dataclass
class SplitVoxels:
    """The voxels of a cage that hold several pieces of solid, and their sub-voxel labels.

    Attributes
    ----------
    sub : int
        Samples per cell edge (sample spacing ``h / sub``).
    voxels : (q,) int64
        Flat grid index of every split voxel, sorted.
    first : (q,) int64
        Cell index of each split voxel's first piece (its pieces are consecutive cells).
    count : (q,) int64
        Pieces per split voxel.
    nearest : (q, sub, sub, sub) int32
        Piece (0..count-1) of the inside sample nearest to every sample.
    dropped : (d,) int64
        Flat grid index of every voxel the surface touches but no sample of which is inside
        (a sliver of solid) and that has no cell: its points go to a neighbouring voxel's cell.
    """

    sub: int
    voxels: np.ndarray
    first: np.ndarray
    count: np.ndarray
    nearest: np.ndarray = field(repr=False)
    dropped: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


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
    centres : (n, 3) float64
        Rest centre of every kept cell.
    faces : (m, 2) int64
        Coupled cell pairs (i, j); cell j is cell i's neighbour in the +axis direction.
    face_axis : (m,) int64
        Axis (0, 1, 2) normal to the shared face.
    grid : (shape) int32
        Cell index of every grid cell, -1 where none is kept; for a split voxel its first cell.
    pieces : SplitVoxels or None
        The voxels split into several cells (one per connected piece of solid) and the
        sub-voxel labels that say which cell a point belongs to; None when no voxel is split.
    piece_centres : (n, 3) float64 or None
        Centroid of every cell's piece (split cages only; see :attr:`anchors`).
    vertex_cells : (m,) int64 or None
        Cell of every vertex of the mesh the cage was built from (each surface patch of a
        voxel goes to the piece beneath it).
    report : dict
        What the splitting did: voxels split, pieces, cells before, and warnings.

    A split voxel's cells are consecutive, share the voxel's ``ijk`` and centre (the
    motions and the face integrals are those of the whole cube), and are coupled
    across a face only to the cells whose pieces continue through that face.
    """

    h: float
    origin: np.ndarray
    shape: np.ndarray
    ijk: np.ndarray
    centres: np.ndarray
    faces: np.ndarray
    face_axis: np.ndarray
    grid: np.ndarray = field(repr=False)
    pieces: SplitVoxels | None = field(default=None, repr=False)
    piece_centres: np.ndarray | None = field(default=None, repr=False)
    vertex_cells: np.ndarray | None = field(default=None, repr=False)
    report: dict = field(default_factory=dict, repr=False)

    @property
    def n_cells(self) -> int:
        """Cells the cage keeps (a split voxel counts one per piece)."""
        return int(self.ijk.shape[0])

    @property
    def anchors(self) -> np.ndarray:
        """(n, 3) centroid of every cell's piece of solid; the cube centre for a cell that is a whole voxel."""
        return self.centres if self.piece_centres is None else self.piece_centres

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])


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


def _centres_inside(V: np.ndarray, F: np.ndarray, origin: np.ndarray, h: float, shape: np.ndarray) -> np.ndarray:
    """Whether each grid cell's centre is inside the closed surface, flat in C order: (prod(shape),) bool.

    Exact parity along the vertical column through each centre
    (:func:`primo.pieces.column_crossings`: a column through a mesh vertex or
    edge is counted once, by a fixed symbolic perturbation)."""
    nx, ny, nz = (int(x) for x in shape)
    col, z = column_crossings(V, F, float(origin[0]), float(origin[1]), h, nx, ny)
    # a crossing at height z flips the parity of every centre above it
    k = np.clip(np.ceil((z - origin[2]) / h - 0.5), 0, nz).astype(np.int64)
    flips = np.bincount(col * (nz + 1) + k, minlength=nx * ny * (nz + 1)).reshape(nx * ny, nz + 1)
    return ((np.cumsum(flips[:, :nz], axis=1) & 1) == 1).reshape(-1)


def voxelize(V: np.ndarray, F: np.ndarray, h: float | None = None, cells_per_axis: int | None = None, *,
             max_grid_cells: int = DEFAULT_MAX_GRID_CELLS, disconnected: str = "error", split: bool = True,
             sub: int = DEFAULT_SUB) -> Cage:
    """Voxelise a closed triangle mesh into a face-connected cage of cubic cells.

    Parameters
    ----------
    V : (m, 3) float
        Vertex positions.
    F : (f, 3) int
        Triangles of a closed, edge-manifold surface.
    h : float, optional
        Cell edge length. Give exactly one of ``h`` and ``cells_per_axis``.
    cells_per_axis : int, optional
        Cells along the longest axis of the bounding box (``h = extent / cells_per_axis``);
        the cage keeps fewer (:attr:`Cage.n_cells`).
    max_grid_cells : int
        Memory bound on the bounding grid; a larger grid is an error.
    disconnected : {"error", "largest", "keep"}
        What to do with cells not face-connected to the largest group: raise
        (saying where), drop them, or keep them (each group then needs its own constraint).
    split : bool
        Give a voxel one cell per connected piece of solid inside it (parts that the
        surface keeps apart are not glued by a shared cell); False keeps one cell per voxel.
    sub : int
        Sub-voxel samples per cell edge used to find the pieces: gaps wider than ``h / sub``
        are resolved. Parts the cage still glues together are reported (:class:`CageWarning`
        and ``report["glued"]``).

    Returns
    -------
    Cage
    """
    V, F = as_mesh(V, F, min_vertices=4, min_faces=4)
    check_closed(F)
    if (h is None) == (cells_per_axis is None):
        raise ValueError("h, cells_per_axis: give exactly one of the cell size h and the cells along the longest "
                         "axis cells_per_axis")
    if disconnected not in ("error", "largest", "keep"):
        raise ValueError(f"disconnected: expected 'error', 'largest' or 'keep', got {disconnected!r}")
    if isinstance(sub, bool) or int(sub) != sub or not 2 <= sub <= 64:
        raise ValueError(f"sub: expected an integer number of samples per cell edge in [2, 64], got {sub!r}")
    bmin, bmax = V.min(axis=0), V.max(axis=0)
    extent = bmax - bmin
    if cells_per_axis is not None:
        if int(cells_per_axis) != cells_per_axis or cells_per_axis < 1:
            raise ValueError(f"cells_per_axis: expected a positive integer, got {cells_per_axis!r}")
        h = float(extent.max()) / int(cells_per_axis)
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
    inside = np.flatnonzero(_centres_inside(V, F, origin, h, shape))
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
            c = cage.centres[stray]
            raise ValueError(
                f"V, F: cage has {ncomp} face-connected groups; cell {stray} at centre "
                f"({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) is not face-connected to the largest "
                f"(pass disconnected='largest' or 'keep')")
        if disconnected == "largest":
            cage = _build(origin, h, shape, flat[labels == big])
            if cage.n_cells < 2:
                raise ValueError(f"h: cell size {h:.4g} leaves fewer than two connected cells")
    cage.report = {"cells_before_split": cage.n_cells, "split_voxels": 0, "pieces_in_split_voxels": 0,
                   "sub": int(sub) if split else 0, "merged_pieces": 0, "glued": []}
    cage.vertex_cells = _bind_vertices(cage, V, F)
    glued = _find_glued(cage, V, F)
    if split:
        keep_flat = np.ravel_multi_index(cage.ijk.T, tuple(shape))
        vp = voxel_pieces(V, F, origin, h, shape, np.intersect1d(surf, keep_flat), int(sub))
        # split where a voxel holds two pieces, or where one cell per voxel glues parts together
        # (a sliver of one part in its neighbour's voxel, coupled through the shared face)
        if len(vp.split) or glued:
            cage = _split_cage(cage, vp, int(sub))
            if cage.pieces is not None:
                cage.vertex_cells = _bind_vertices(cage, V, F)
                glued = _find_glued(cage, V, F)
    _warn_glued(cage, glued)
    return cage


def _build(origin, h, shape, flat) -> Cage:
    flat = np.sort(flat)
    ijk = np.stack(np.unravel_index(flat, tuple(shape)), axis=1).astype(np.int64)
    grid = np.full(tuple(shape), -1, dtype=np.int32)
    grid.reshape(-1)[flat] = np.arange(flat.size, dtype=np.int32)
    centres = origin + (ijk + 0.5) * h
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
                centres=centres, faces=faces, face_axis=np.concatenate(axes), grid=grid)


def _adjacency(cage: Cage) -> sp.csr_matrix:
    n, f = cage.n_cells, cage.faces
    return sp.csr_matrix((np.ones(len(f)), (f[:, 0], f[:, 1])), shape=(n, n))


# ----------------------------------------------------------------------------- splitting voxels into pieces

def _split_cage(c0: Cage, vp, sub: int) -> Cage:
    """The cage ``c0`` with every voxel of ``vp`` that holds several pieces split into one cell per piece.

    Faces between sampled voxels are coupled where inside samples meet across them. A sampled
    voxel with no inside sample (its solid is a sliver thinner than the samples) gets no cell
    when a neighbouring voxel has one: its surface points go to the nearest piece next door.
    A piece with no face connection to the rest of its group (its link is thinner than the
    samples can follow) is merged back into the largest connected piece of its voxel; a whole
    voxel cut off that way is coupled to its neighbours as in an unsplit cage.
    """
    shape = c0.shape
    n0 = c0.n_cells
    vflat = np.ravel_multi_index(c0.ijk.T, tuple(shape))  # sorted: c0's cells are in flat order
    pos = np.full(n0, -1, np.int64)  # sample slot of every c0 cell (-1: interior, not sampled)
    pos[np.searchsorted(vflat, vp.voxels)] = np.arange(len(vp.voxels))
    empty = np.zeros(n0, bool)
    empty[pos >= 0] = vp.count[pos[pos >= 0]] == 0
    # an empty voxel with no non-empty voxel among its 26 neighbours keeps its cell (a feature thinner
    # than the samples everywhere around it)
    solid = np.zeros(tuple(shape), bool)
    solid.reshape(-1)[vflat[~empty]] = True
    near_solid = ndimage_dilate(solid)
    restore = empty & ~near_solid.reshape(-1)[vflat]
    drop = empty & ~restore
    split_cells = np.searchsorted(vflat, vp.voxels[vp.split])
    labels = [vp.labels[k].copy() for k in range(len(vp.split))]
    nearest = [vp.nearest[k].copy() for k in range(len(vp.split))]
    sizes = [vp.sizes[k].astype(np.float64) for k in range(len(vp.split))]
    cents = [vp.centroids[k] for k in range(len(vp.split))]
    _, old_group = connected_components(_adjacency(c0), directed=False)
    merged, merged_at = 0, []
    rescue = restore.copy()
    while True:
        npc = np.where(drop, 0, 1).astype(np.int64)
        npc[split_cells] = [len(z) for z in sizes]
        cage = _assemble(c0, vflat, npc, split_cells, labels, nearest, cents, sub, vp.layers, pos, rescue)
        _, grp = connected_components(_adjacency(cage), directed=False)
        voxel_of = np.repeat(np.arange(n0), npc)
        og = old_group[voxel_of]
        # within each group of the unsplit cage, the new group with most cells is the main one
        pairs, freq = np.unique(np.stack([og, grp], 1), axis=0, return_counts=True)
        main = np.full(old_group.max() + 1, -1, np.int64)
        top = np.zeros(old_group.max() + 1, np.int64)
        for (g_old, g_new), f in zip(pairs, freq):
            if f > top[g_old]:
                main[g_old], top[g_old] = g_new, f
        stray = grp != main[og]
        if not stray.any():
            break
        lone = np.unique(voxel_of[stray & (npc[voxel_of] == 1)])
        lone = lone[~rescue[lone]]
        changed = len(lone) > 0
        rescue[lone] = True
        for k, v in enumerate(split_cells):
            c = int(cage.grid.reshape(-1)[vflat[v]])
            cnt = len(sizes[k])
            bad = np.flatnonzero(stray[c:c + cnt])
            if not len(bad):
                continue
            good = np.setdiff1d(np.arange(cnt), bad)
            into = good[np.argmax(sizes[k][good])] if len(good) else 0
            remap = np.arange(cnt)
            remap[bad] = into
            keep = np.unique(remap)
            renum = np.searchsorted(keep, remap)
            L = labels[k]
            labels[k] = np.where(L >= 0, renum[np.maximum(L, 0)], -1).astype(np.int32)
            nearest[k] = renum[nearest[k]].astype(np.int32)
            w = np.bincount(renum, weights=sizes[k], minlength=len(keep))
            cents[k] = np.stack([np.bincount(renum, weights=sizes[k] * cents[k][:, a], minlength=len(keep))
                                 for a in range(3)], 1) / w[:, None]
            sizes[k] = w
            merged += len(bad) - (0 if len(good) else 1)
            merged_at.append(tuple(round(float(x), 4) for x in c0.centres[v]))
            changed = True
        still = [k for k in range(len(split_cells)) if len(sizes[k]) >= 2]
        split_cells = split_cells[still]
        labels, nearest, sizes, cents = ([z[k] for k in still] for z in (labels, nearest, sizes, cents))
        if not changed:
            break
    cnt = np.array([len(z) for z in sizes], np.int64)
    first = cage.grid.reshape(-1)[vflat[split_cells]].astype(np.int64)
    near = np.stack(nearest).astype(np.int32) if nearest else np.zeros((0, sub, sub, sub), np.int32)
    cage.pieces = SplitVoxels(sub=sub, voxels=vflat[split_cells], first=first, count=cnt, nearest=near,
                              dropped=vflat[drop])
    cage.report = {**c0.report, "split_voxels": int(len(split_cells)), "pieces_in_split_voxels": int(cnt.sum()),
                   "merged_pieces": int(merged), "sliver_voxels_dropped": int(drop.sum())}
    _warn_merged(merged_at, c0.h)
    return cage


def _warn_merged(where: list, h: float, limit: int = 5) -> None:
    if not where:
        return
    at = "; ".join(f"voxel at ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g})" for p in where[:limit])
    warnings.warn(CageWarning(
        f"cage: {len(where)} voxel(s) hold a piece whose link to the rest is thinner than the sub-voxel samples; "
        f"it is merged with its voxel's main piece (moves with it): {at}{' ...' if len(where) > limit else ''}; "
        f"use smaller cells or a larger sub"), stacklevel=4)


def ndimage_dilate(mask: np.ndarray) -> np.ndarray:
    """Grid cells with a true cell among their 26 neighbours or themselves."""
    from scipy import ndimage  # 50 ms of imports that a run whose cage is cached does not pay

    return ndimage.binary_dilation(mask, structure=np.ones((3, 3, 3), bool))


def _assemble(c0: Cage, vflat, npc, split_cells, labels, nearest, cents, sub, layers, pos, rescue) -> Cage:
    """Cells, centres and coupled faces of ``c0`` with ``npc`` cells per voxel (0: dropped).

    ``split_cells`` (c0 cells) carry piece labels ``labels``; other sampled voxels their boundary
    ``layers``; interior voxels and those in ``rescue`` couple over the whole face, a rescued voxel
    to the piece of a split neighbour nearest most of the face (``nearest``).
    """
    shape, h = c0.shape, c0.h
    n0 = c0.n_cells
    first = np.concatenate([[0], np.cumsum(npc)[:-1]])
    ijk = np.repeat(c0.ijk, npc, axis=0)
    centres = np.repeat(c0.centres, npc, axis=0)
    pc = centres.copy()
    for k, v in enumerate(split_cells):
        pc[first[v]:first[v] + len(cents[k])] = c0.origin + (c0.ijk[v] * sub + cents[k] + 0.5) * (h / sub)
    grid = np.full(tuple(shape), -1, dtype=np.int32)
    kept = npc > 0
    grid.reshape(-1)[vflat[kept]] = first[kept].astype(np.int32)
    slot = np.full(n0, -1, np.int64)
    slot[split_cells] = np.arange(len(split_cells))
    fi, fj, ax = c0.faces[:, 0], c0.faces[:, 1], c0.face_axis
    live = kept[fi] & kept[fj]
    plain = live & (slot[fi] < 0) & (slot[fj] < 0)
    # two whole voxels: coupled when inside samples meet across the face (or either covers it)
    f = np.flatnonzero(plain)
    cover = lambda c, side: np.where(((pos[c] < 0) | rescue[c])[:, None, None], True,  # noqa: E731
                                     layers[np.maximum(pos[c], 0), ax[f], side])
    meet = (cover(fi[f], 1) & cover(fj[f], 0)).any(axis=(1, 2))
    pairs = [np.stack([first[fi[f[meet]]], first[fj[f[meet]]]], 1)]
    axes = [ax[f[meet]]]
    for f in np.flatnonzero(live & ~plain):
        a = ax[f]
        save = rescue[fi[f]] or rescue[fj[f]]
        sides = []
        for c, side, layer in ((fi[f], 1, sub - 1), (fj[f], 0, 0)):
            if slot[c] >= 0:
                L = np.take((nearest if save else labels)[slot[c]], layer, axis=a).astype(np.int64)
                if save:  # only the piece nearest most of the face
                    L = np.full_like(L, np.bincount(L.ravel()).argmax())
                sides.append(np.where(L >= 0, L + first[c], -1))
            elif pos[c] < 0 or rescue[c]:
                sides.append(np.full((sub, sub), first[c], np.int64))
            else:
                sides.append(np.where(layers[pos[c], a, side], first[c], -1))
        ok = (sides[0] >= 0) & (sides[1] >= 0)
        if ok.any():
            p = np.unique(np.stack([sides[0][ok], sides[1][ok]], 1), axis=0)
            pairs.append(p)
            axes.append(np.full(len(p), a, np.int64))
    faces = np.concatenate(pairs).astype(np.int64)
    face_axis = np.concatenate(axes).astype(np.int64)
    order = np.lexsort((faces[:, 1], faces[:, 0], face_axis))
    return Cage(h=h, origin=c0.origin, shape=shape, ijk=ijk, centres=centres, faces=faces[order],
                face_axis=face_axis[order], grid=grid, piece_centres=pc, report=dict(c0.report))


def _bind_vertices(cage: Cage, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Cell of every vertex; in a split cage that of the solid just beneath it, by surface patches.

    A vertex votes for the cell holding the point one sample spacing inside the surface (so a
    sliver of a finger poking into a neighbour's voxel goes with its own finger); every
    connected patch of surface inside one voxel takes the cell most of its vertices vote for.
    """
    cells = point_cells(cage, V, outside="minus_one")  # -1: a part dropped with disconnected="largest"
    if cage.pieces is None:
        return cells
    N = _vertex_normals(V, F)
    under = point_cells(cage, V - (cage.h / cage.pieces.sub) * N, outside="minus_one")
    own = cells >= 0
    cells = np.where(own & (under >= 0), under, cells)
    voxel = np.ravel_multi_index(np.floor((V - cage.origin) / cage.h).astype(np.int64).clip(0, cage.shape - 1).T,
                                 tuple(cage.shape))
    in_split = own
    E = half_edges(F)
    E = E[in_split[E[:, 0]] & (voxel[E[:, 0]] == voxel[E[:, 1]])]
    n = len(V)
    _, patch = connected_components(sp.csr_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)),
                                    directed=False)
    idx = np.flatnonzero(in_split)
    pc, inv = np.unique(np.stack([patch[idx], cells[idx]], 1), axis=0, return_inverse=True)
    votes = np.bincount(inv.ravel(), minlength=len(pc))
    # the winning cell of every patch: most votes, ties to the lower cell index
    order = np.lexsort((pc[:, 1], -votes, pc[:, 0]))
    first_of_patch = order[np.r_[True, pc[order[1:], 0] != pc[order[:-1], 0]]]
    win = dict(zip(pc[first_of_patch, 0].tolist(), pc[first_of_patch, 1].tolist()))
    out = cells.copy()
    out[idx] = [win[p] for p in patch[idx].tolist()]
    return out


def _vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, (m, 3)."""
    Fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.zeros_like(V)
    for k in range(3):
        np.add.at(N, F[:, k], Fn)
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


def _find_glued(cage: Cage, V: np.ndarray, F: np.ndarray) -> list:
    """Cells that hold two surface sheets facing each other across a gap, not joined nearby on the surface.

    Such a cell moves both sides of the gap rigidly together: the parts are glued.
    Returns ``[(cell, (x, y, z)), ...]``, a point in the gap for each.
    """
    vc = cage.vertex_cells
    N = _vertex_normals(V, F)
    # vertices b inside the ball of radius h/2 touching the surface at a from outside: in front of a
    hits = cKDTree(V).query_ball_point(V + 0.5 * cage.h * N, 0.5 * cage.h, return_sorted=False)
    k = np.fromiter((len(x) for x in hits), np.int64, len(V))
    if not k.sum():
        return []
    a = np.repeat(np.arange(len(V)), k)
    b = np.fromiter((j for x in hits for j in x), np.int64, int(k.sum()))
    d = V[b] - V[a]
    dist = np.linalg.norm(d, axis=1)
    face = (vc[a] == vc[b]) & (vc[a] >= 0) & (np.einsum("ij,ij->i", N[a], N[b]) < -0.5) & \
        (np.einsum("ij,ij->i", N[a], d) > 0.5 * dist) & (np.einsum("ij,ij->i", N[b], -d) > 0.5 * dist)
    a, b = a[face], b[face]
    if not len(a):
        return []
    # joined nearby: both in one connected piece of the surface within the cell's 3x3x3 block of voxels
    vox = np.floor((V - cage.origin) / cage.h).astype(np.int64)
    E = half_edges(F)
    glued = []
    for c in np.unique(vc[a]):
        sel = vc[a] == c
        near = np.flatnonzero((np.abs(vox - cage.ijk[c]) <= 1).all(axis=1))
        loc = np.full(len(V), -1, np.int64)
        loc[near] = np.arange(len(near))
        e = E[(loc[E[:, 0]] >= 0) & (loc[E[:, 1]] >= 0)]
        _, comp = connected_components(sp.csr_matrix((np.ones(len(e)), (loc[e[:, 0]], loc[e[:, 1]])),
                                                     shape=(len(near), len(near))), directed=False)
        apart = comp[loc[a[sel]]] != comp[loc[b[sel]]]
        if apart.any():
            k = np.flatnonzero(sel)[np.argmax(apart)]
            glued.append((int(c), tuple(round(float(x), 4) for x in 0.5 * (V[a[k]] + V[b[k]]))))
    return glued


def _warn_glued(cage: Cage, glued: list, limit: int = 5) -> None:
    """Record ``glued`` in ``cage.report`` and say it once as a :class:`CageWarning`."""
    cage.report["glued"] = glued
    if glued:
        sub = cage.report.get("sub") or 0
        how = f"pieces found on samples {cage.h / sub:.3g} apart" if sub else "one cell per voxel"
        where = "; ".join(f"cell {c} at ({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g})" for c, p in glued[:limit])
        warnings.warn(CageWarning(
            f"cage: {len(glued)} cell(s) hold two parts of the surface that face each other across a gap the "
            f"cage cannot resolve at cell size {cage.h:.4g} ({how}); those parts move together: "
            f"{where}{' ...' if len(glued) > limit else ''}; use smaller cells{'' if sub else ' or split=True'}"),
            stacklevel=3)


# ----------------------------------------------------------------------------- storing a cage

def cage_arrays(cage: Cage) -> dict[str, np.ndarray]:
    """The arrays that make up ``cage``, by name (e.g. to store it); :func:`cage_from_arrays` rebuilds it.

    ``report`` is stored as the bytes of its JSON text (``uint8``).
    """
    a = {"h": np.array(float(cage.h)), "origin": np.asarray(cage.origin, np.float64),
         "shape": np.asarray(cage.shape, np.int64), "ijk": cage.ijk, "centres": cage.centres, "faces": cage.faces,
         "face_axis": cage.face_axis, "grid": cage.grid,
         "report": np.frombuffer(json.dumps(cage.report).encode(), np.uint8)}
    if cage.pieces is not None:
        p = cage.pieces
        a.update(pieces_sub=np.array(int(p.sub)), pieces_voxels=p.voxels, pieces_first=p.first,
                 pieces_count=p.count, pieces_nearest=p.nearest, pieces_dropped=p.dropped)
    if cage.piece_centres is not None:
        a["piece_centres"] = cage.piece_centres
    if cage.vertex_cells is not None:
        a["vertex_cells"] = cage.vertex_cells
    return a


def cage_from_arrays(a: dict[str, np.ndarray]) -> Cage:
    """The cage that :func:`cage_arrays` gave ``a`` for.

    Raises
    ------
    ValueError
        ``a`` cannot be a cage's arrays: names, types or shapes that do not fit together.
    """
    need = {"h", "origin", "shape", "ijk", "centres", "faces", "face_axis", "grid", "report"}
    piece_keys = {"pieces_sub", "pieces_voxels", "pieces_first", "pieces_count", "pieces_nearest", "pieces_dropped"}
    names = set(a)
    if not need <= names or names - need - piece_keys - {"piece_centres", "vertex_cells"} or \
            (names & piece_keys and not piece_keys <= names):
        raise ValueError(f"not the arrays of a cage: {sorted(names)}")

    def typed(name, dtype, shape):
        x = a[name]
        if x.dtype != dtype or x.ndim != len(shape) or any(s is not None and d != s for d, s in zip(x.shape, shape)):
            raise ValueError(f"{name}: {x.dtype} {x.shape}, expected {np.dtype(dtype)} {shape}")
        return x

    h = float(typed("h", np.float64, ()))
    shape = typed("shape", np.int64, (3,))
    ijk = typed("ijk", np.int64, (None, 3))
    n = len(ijk)
    faces = typed("faces", np.int64, (None, 2))
    grid = typed("grid", np.int32, tuple(int(s) for s in shape))
    if not (np.isfinite(h) and h > 0) or (shape < 1).any() or (faces.size and (faces.min() < 0 or faces.max() >= n)) \
            or grid.min(initial=-1) < -1 or grid.max(initial=-1) >= n or ((ijk < 0) | (ijk >= shape)).any():
        raise ValueError("cell indices or sizes out of range")
    pieces = None
    if "pieces_sub" in a:
        sub = int(typed("pieces_sub", np.int64, ()))
        voxels = typed("pieces_voxels", np.int64, (None,))
        pieces = SplitVoxels(sub=sub, voxels=voxels, first=typed("pieces_first", np.int64, (len(voxels),)),
                             count=typed("pieces_count", np.int64, (len(voxels),)),
                             nearest=typed("pieces_nearest", np.int32, (len(voxels), sub, sub, sub)),
                             dropped=typed("pieces_dropped", np.int64, (None,)))
    report = json.loads(bytes(typed("report", np.uint8, (None,))).decode())
    if not isinstance(report, dict):
        raise ValueError("report: not a JSON object")
    report["glued"] = [(int(c), tuple(float(x) for x in p)) for c, p in report.get("glued", [])]
    return Cage(h=h, origin=typed("origin", np.float64, (3,)), shape=shape, ijk=ijk,
                centres=typed("centres", np.float64, (n, 3)), faces=faces,
                face_axis=typed("face_axis", np.int64, (len(faces),)), grid=grid, pieces=pieces,
                piece_centres=typed("piece_centres", np.float64, (n, 3)) if "piece_centres" in a else None,
                vertex_cells=typed("vertex_cells", np.int64, (None,)) if "vertex_cells" in a else None,
                report=report)


# ----------------------------------------------------------------------------- point lookup

def point_cells(cage: Cage, P: np.ndarray, outside: str = "raise", tol: float = 1e-7) -> np.ndarray:
    """Cell index of every point.

    Points on a shared face go to one of the cells; points up to ``tol * h``
    outside a kept cell's cube (rounding) are given that cell. In a split voxel a
    point goes to the piece of the sub-voxel sample nearest to it; a point of a dropped
    sliver voxel to the nearest neighbouring voxel's cell. Surface points are better
    bound with :func:`surface_point_cells`.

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
    if cage.pieces is not None and len(cage.pieces.dropped) and (cell < 0).any():
        _from_dropped(cage, u, cell)
    bad = np.flatnonzero(cell < 0)
    if bad.size and outside == "raise":
        p = P[bad[0]]
        raise ValueError(f"P: {bad.size} point(s) lie in no cage cell, e.g. point {bad[0]} at "
                         f"({p[0]:.4g}, {p[1]:.4g}, {p[2]:.4g})")
    if cage.pieces is not None:
        _pick_pieces(cage, u, cell)
    return cell


def _from_dropped(cage: Cage, u: np.ndarray, cell: np.ndarray) -> None:
    """Give points in a dropped sliver voxel, in place, the cell of the nearest kept neighbouring voxel."""
    miss = np.flatnonzero(cell < 0)
    v = np.floor(u[miss]).astype(np.int64)
    inb = ((v >= 0) & (v < cage.shape)).all(axis=1)
    miss, v = miss[inb], v[inb]
    flat = np.ravel_multi_index(v.T, tuple(cage.shape))
    d = cage.pieces.dropped
    k = np.minimum(np.searchsorted(d, flat), len(d) - 1)
    miss, v = miss[d[k] == flat], v[d[k] == flat]
    best = np.full(len(miss), np.inf)
    for off in np.indices((3, 3, 3)).reshape(3, -1).T - 1:
        if not off.any():
            continue
        c = _lookup(cage, v + off)
        lo = (v + off).astype(np.float64)
        gap = np.maximum(0.0, np.maximum(lo - u[miss], u[miss] - lo - 1.0))
        dist = np.where(c >= 0, np.linalg.norm(gap, axis=1), np.inf)
        take = dist < best
        best[take] = dist[take]
        cell[miss[take]] = c[take]


def _pick_pieces(cage: Cage, u: np.ndarray, cell: np.ndarray) -> None:
    """Replace, in place, the first cell of a split voxel by the piece each point belongs to."""
    sv = cage.pieces
    if not len(sv.voxels):
        return
    ok = np.flatnonzero(cell >= 0)
    vox = np.ravel_multi_index(cage.ijk[cell[ok]].T, tuple(cage.shape))
    k = np.searchsorted(sv.voxels, vox)
    hit = (k < len(sv.voxels)) & (sv.voxels[np.minimum(k, len(sv.voxels) - 1)] == vox)
    idx, k = ok[hit], k[hit]
    s = sv.sub
    loc = np.clip(np.floor((u[idx] - cage.ijk[cell[idx]]) * s).astype(np.int64), 0, s - 1)
    cell[idx] = sv.first[k] + sv.nearest[k, loc[:, 0], loc[:, 1], loc[:, 2]]


def surface_point_cells(cage: Cage, P: np.ndarray, F: np.ndarray, fid: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Cell of points on the surface the cage was built from: that of the nearest corner of their triangle.

    In a split cage this follows :attr:`Cage.vertex_cells` (a point goes with the piece beneath its
    part of the surface); otherwise it is :func:`point_cells`.

    Parameters
    ----------
    cage : Cage
    P : (p, 3) float
        Points on the surface.
    F : (f, 3) int
        The surface's triangles.
    fid : (p,) int
        Triangle of every point.
    B : (p, 3) float
        Barycentric coordinates of every point in its triangle.

    Returns
    -------
    (p,) int64
    """
    if cage.pieces is None or cage.vertex_cells is None:
        return point_cells(cage, P)
    corner = np.asarray(F)[np.asarray(fid), np.argmax(np.asarray(B), axis=1)]
    cells = cage.vertex_cells[corner]
    if (cells < 0).any():
        raise ValueError(f"P: {int((cells < 0).sum())} point(s) lie on a part of the surface that has no cage cell")
    return cells


def _lookup(cage: Cage, ijk: np.ndarray) -> np.ndarray:
    ok = ((ijk >= 0) & (ijk < cage.shape)).all(axis=1)
    out = np.full(len(ijk), -1, dtype=np.int64)
    out[ok] = cage.grid[tuple(ijk[ok].T)]
    return out


def cells_in_box(cage: Cage, lo=None, hi=None) -> np.ndarray:
    """Indices of cells whose centre lies in the axis-aligned box ``[lo, hi]`` (None: unbounded)."""
    lo = np.full(3, -np.inf) if lo is None else np.asarray(lo, float)
    hi = np.full(3, np.inf) if hi is None else np.asarray(hi, float)
    return np.flatnonzero(((cage.centres >= lo) & (cage.centres <= hi)).all(axis=1))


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
    c = cage.centres[cells]
    return np.einsum("pij,pj->pi", R[cells], P - c) + c + t[cells]


def cell_corners(cage: Cage, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Deformed corners of every cell, (n, 8, 3), corner order :data:`CORNERS`."""
    a = (CORNERS - 0.5) * cage.h  # rest corner offsets from the centre
    return np.einsum("nij,kj->nki", R, a) + (cage.centres + t)[:, None, :]


def _corner_nodes(cage: Cage) -> tuple[np.ndarray, np.ndarray]:
    """Grid-node key of every node and node of every cell corner, (nodes,) and (8 n,)."""
    n = cage.n_cells
    node_ijk = (cage.ijk[:, None, :] + CORNERS[None]).reshape(-1, 3)
    key = np.ravel_multi_index(node_ijk.T, tuple(cage.shape + 1))
    if cage.pieces is None:
        return np.unique(key, return_inverse=True)
    ea, eb = [], []
    fi, fj, ax = cage.faces[:, 0], cage.faces[:, 1], cage.face_axis
    for k in range(8):  # corner k of the lower cell on its +axis side is corner k - bit of the upper cell
        for a in range(3):
            bit = 1 << (2 - a)
            if not k & bit:
                continue
            m = ax == a
            ea.append(fi[m] * 8 + k)
            eb.append(fj[m] * 8 + (k - bit))
    ea, eb = np.concatenate(ea), np.concatenate(eb)
    _, comp = connected_components(sp.csr_matrix((np.ones(len(ea)), (ea, eb)), shape=(8 * n, 8 * n)),
                                   directed=False)
    # nodes numbered by grid key, then by their first corner: an unsplit cage's order
    first = np.full(comp.max() + 1, 8 * n, np.int64)
    np.minimum.at(first, comp, np.arange(8 * n))
    rank = np.lexsort((first, key[first]))
    renum = np.empty_like(rank)
    renum[rank] = np.arange(len(rank))
    return key[first][rank], renum[comp]


class TrilinearEmbedding:
    """Trilinear cage: points follow the grid nodes, each node the mean of its cells' corners.

    In a split cage two cell corners at one grid point are one node only when their cells
    are joined through a chain of coupled faces around that point, so the pieces of one
    voxel, and cells whose face is not coupled, never share a node.

    Parameters
    ----------
    cage : Cage
    P : (p, 3) float
        Rest points inside the cage.
    cells : (p,) int, optional
        Cell of every point (e.g. :attr:`Cage.vertex_cells` for the mesh's own vertices);
        looked up with :func:`point_cells` when omitted.
    """

    def __init__(self, cage: Cage, P: np.ndarray, cells: np.ndarray | None = None):
        P = np.asarray(P, dtype=np.float64)
        self.cage = cage
        self.cells = point_cells(cage, P) if cells is None else np.asarray(cells, np.int64)
        if self.cells.shape != (len(P),):
            raise ValueError(f"cells: expected {len(P)} cell indices, got shape {self.cells.shape}")
        n = cage.n_cells
        self.node_keys, cell_node = _corner_nodes(cage)
        self.cell_nodes = cell_node.reshape(n, 8)  # (n,8) node of every cell corner
        n_nodes = len(self.node_keys)
        count = np.bincount(cell_node, minlength=n_nodes).astype(np.float64)
        # averaging operator: node <- mean of the cell corners that coincide at rest
        self.A = sp.csr_matrix((1.0 / count[cell_node], (cell_node, np.arange(8 * n))), shape=(n_nodes, 8 * n))
        u = (P - cage.origin) / cage.h - cage.ijk[self.cells]
        # a point of a dropped sliver voxel lies just outside its cell: extrapolate (exact for affine motions)
        u = np.clip(u, 0.0, 1.0) if cage.pieces is None else np.clip(u, -1.0, 2.0)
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
