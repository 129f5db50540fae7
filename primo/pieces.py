"""Connected pieces of a closed surface's interior inside each voxel of a grid.

A voxel that two fingers pass through holds two pieces of solid; the cage
gives each its own cell (Nesme et al. 2009 duplicate cells per material
component). The pieces are found on a sub-voxel grid of ``sub`` samples per
cell edge: a sample is inside when an odd number of surface crossings lie
below it on its vertical column, and two inside samples of one voxel are
joined when they are axis neighbours. Two bodies whose distance exceeds the
sample spacing ``h / sub`` can never be joined this way (two axis-neighbour
samples are ``h / sub`` apart, so they cannot lie in bodies that far apart), so
a gap is resolved exactly when it is wider than ``h / sub``.

Column crossings use exact-sign edge functions evaluated in one canonical
order per edge, with ties broken by a fixed symbolic perturbation of the
column, so a column through an edge or a vertex of the mesh is counted
consistently by the triangles that share it and the parity is right on every
closed mesh.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class VoxelPieces:
    """Pieces of solid in a set of voxels.

    Attributes
    ----------
    voxels : (k,) int64
        Flat grid index of every sampled voxel, sorted.
    count : (k,) int64
        Number of pieces in each voxel (0 when no sample is inside).
    labels : (k, s, s, s) int32 or None
        Only for voxels with at least two pieces (``split`` of them, in ``voxels`` order):
        piece index (0..count-1) of every inside sample, -1 outside.
    nearest : (k, s, s, s) int32 or None
        Like ``labels`` but every sample holds the piece of its nearest inside sample.
    split : (q,) int64
        Positions in ``voxels`` of the voxels with at least two pieces.
    sizes, centroids : list of arrays
        Per split voxel, samples and centroid (in sample units within the voxel) of every piece.
    layers : (k, 3, 2, s, s) bool
        Inside samples of every voxel's boundary layers: axis, (lower, upper) side.
    """

    voxels: np.ndarray
    count: np.ndarray
    split: np.ndarray
    labels: np.ndarray
    nearest: np.ndarray
    sizes: list
    centroids: list
    layers: np.ndarray


def _canonical_edge(P, Q):
    """Endpoints of 2-D edges in lexicographic (x, then y) order, (e, 2) each."""
    swap = (P[:, 0] > Q[:, 0]) | ((P[:, 0] == Q[:, 0]) & (P[:, 1] > Q[:, 1]))
    lo = np.where(swap[:, None], Q, P)
    hi = np.where(swap[:, None], P, Q)
    return lo, hi


def _edge_fn(lo, hi, p):
    return (hi[:, 0] - lo[:, 0]) * (p[:, 1] - lo[:, 1]) - (hi[:, 1] - lo[:, 1]) * (p[:, 0] - lo[:, 0])


def column_crossings(V: np.ndarray, F: np.ndarray, x0: float, y0: float, d: float, nx: int, ny: int,
                     chunk: int = 500_000) -> tuple[np.ndarray, np.ndarray]:
    """Where the vertical columns ``x = x0 + (i + 1/2) d, y = y0 + (j + 1/2) d`` cross the surface.

    Parameters
    ----------
    V : (m, 3) float
    F : (f, 3) int
        Closed triangle surface.
    x0, y0, d : float
        Column grid origin and spacing.
    nx, ny : int
        Columns along x and y.

    Returns
    -------
    col : (c,) int64
        Flat column index ``i * ny + j`` of every crossing.
    z : (c,) float64
        Height of the crossing.
    """
    T = V[F]
    xy = T[:, :, :2]
    # the two canonical lower-left/upper-right endpoints and the opposite vertex of each edge
    edges = [(1, 2, 0), (2, 0, 1), (0, 1, 2)]
    lo_hi = [_canonical_edge(xy[:, a], xy[:, b]) for a, b, _ in edges]
    opp = [_edge_fn(lo, hi, xy[:, c]) for (lo, hi), (_, _, c) in zip(lo_hi, edges)]
    keep = (opp[0] != 0) & (opp[1] != 0) & (opp[2] != 0)  # vertical triangles: no column crosses them
    i_lo = np.clip(np.ceil((xy[:, :, 0].min(1) - x0) / d - 0.5), 0, nx).astype(np.int64)
    i_hi = np.clip(np.floor((xy[:, :, 0].max(1) - x0) / d - 0.5), -1, nx - 1).astype(np.int64)
    j_lo = np.clip(np.ceil((xy[:, :, 1].min(1) - y0) / d - 0.5), 0, ny).astype(np.int64)
    j_hi = np.clip(np.floor((xy[:, :, 1].max(1) - y0) / d - 0.5), -1, ny - 1).astype(np.int64)
    ex = np.maximum(i_hi - i_lo + 1, 0)
    ey = np.maximum(j_hi - j_lo + 1, 0)
    counts = np.where(keep, ex * ey, 0)
    tri_all = np.repeat(np.arange(len(F)), counts)
    start = np.concatenate([[0], np.cumsum(counts)])
    local_all = np.arange(start[-1]) - np.repeat(start[:-1], counts)
    cols, zs = [], []
    for s in range(0, len(tri_all), chunk):
        t = tri_all[s:s + chunk]
        loc = local_all[s:s + chunk]
        i = i_lo[t] + loc // ey[t]
        j = j_lo[t] + loc % ey[t]
        p = np.stack([x0 + (i + 0.5) * d, y0 + (j + 0.5) * d], axis=1)
        inside = np.ones(len(t), bool)
        lam = []
        for (lo, hi), o in zip(lo_hi, opp):
            e = _edge_fn(lo[t], hi[t], p)
            so = np.sign(o[t])
            # e == 0: the column is taken as displaced to the edge's + side (x - eps^2, y + eps)
            inside &= (e * so > 0) | ((e == 0) & (so > 0))
            lam.append(e * so)
        t, i, j = t[inside], i[inside], j[inside]
        lam = np.stack([x[inside] for x in lam], axis=1)  # barycentric weights (unnormalised) of vertices 0,1,2
        z = (lam * T[t, :, 2]).sum(1) / lam.sum(1)
        cols.append(i * ny + j)
        zs.append(z)
    if not cols:
        return np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(cols), np.concatenate(zs)


def voxel_pieces(V: np.ndarray, F: np.ndarray, origin: np.ndarray, h: float, shape: np.ndarray,
                 voxels: np.ndarray, sub: int, budget: int = 4_000_000) -> VoxelPieces:
    """Connected pieces of the solid inside each of ``voxels``, on ``sub``^3 samples per voxel.

    Parameters
    ----------
    V, F : closed surface
    origin, h, shape : the voxel grid
    voxels : (k,) int
        Flat indices of the voxels to sample (sorted).
    sub : int
        Samples per voxel edge.
    budget : int
        Samples processed at once (memory bound).
    """
    from scipy import ndimage  # 50 ms of imports that a run whose cage is cached does not pay

    s = int(sub)
    d = h / s
    nx, ny = int(shape[0]) * s, int(shape[1]) * s
    col, z = column_crossings(V, F, origin[0], origin[1], d, nx, ny)
    nz = int(shape[2]) * s
    # a crossing at height z flips the inside/outside state of every sample above it: from sample k0 on
    k0 = np.clip(np.ceil((z - origin[2]) / d - 0.5), 0, nz).astype(np.int64)
    key = np.sort(col * (nz + 1) + k0)
    ijk = np.stack(np.unravel_index(voxels, tuple(shape)), axis=1)
    slot_of = np.full(int(np.prod(shape)), -1, np.int64)
    slot_of[voxels] = np.arange(len(voxels))
    # the voxel holding each crossing's first flipped sample (crossings above every sample flip nothing)
    up = k0 < nz
    cx, cy = col[up] // ny, col[up] % ny
    cs = slot_of[np.ravel_multi_index((cx // s, cy // s, k0[up] // s), tuple(shape))]
    cloc = ((cx % s) * s + cy % s) * s + k0[up] % s
    cloc, cs = cloc[cs >= 0], cs[cs >= 0]
    a = np.arange(s)
    A, B = np.meshgrid(a, a, indexing="ij")
    A, B = A.ravel(), B.ravel()
    struct = np.zeros((3, 3, 3, 3), bool)
    struct[1] = ndimage.generate_binary_structure(3, 1)  # 6-neighbours inside one voxel, never across voxels
    count = np.zeros(len(voxels), np.int64)
    layers = np.zeros((len(voxels), 3, 2, s, s), bool)
    split_pos, labels, nearest, sizes, cents = [], [], [], [], []
    A3, B3, C3 = np.meshgrid(a, a, a, indexing="ij")
    per = max(1, budget // s ** 3)
    for c0 in range(0, len(voxels), per):
        v = ijk[c0:c0 + per]
        k = len(v)
        # flips below the voxel's lowest sample, per sub-column: one search per column, not per sample
        qc = ((v[:, 0, None] * s + A) * ny + v[:, 1, None] * s + B) * (nz + 1)
        below = np.searchsorted(key, qc + (v[:, 2, None] * s)) - np.searchsorted(key, qc)
        mine = (cs >= c0) & (cs < c0 + k)
        flips = np.bincount((cs[mine] - c0) * s ** 3 + cloc[mine], minlength=k * s ** 3).astype(np.uint8)
        flips = flips.reshape(k, s, s, s)
        flips[..., 0] += (below.reshape(k, s, s) & 1).astype(np.uint8)
        occ = (np.cumsum(flips, axis=3, dtype=np.uint8) & 1).astype(bool)  # mod 256 keeps the parity
        lab, _ = ndimage.label(occ, structure=struct)
        flat = lab.reshape(k, -1)
        mx = flat.max(axis=1)
        mn = np.where(flat > 0, flat, np.iinfo(np.int32).max).min(axis=1)
        cnt = np.where(mx > 0, mx - mn + 1, 0)  # labels of one voxel are consecutive (scan order)
        count[c0:c0 + k] = cnt
        for a in range(3):
            layers[c0:c0 + k, a, 0] = np.take(occ, 0, axis=a + 1)
            layers[c0:c0 + k, a, 1] = np.take(occ, s - 1, axis=a + 1)
        for q in np.flatnonzero(cnt >= 2):
            L = lab[q].astype(np.int32) - int(mn[q])
            L[lab[q] == 0] = -1
            _, idx = ndimage.distance_transform_edt(L < 0, return_indices=True)
            split_pos.append(c0 + q)
            labels.append(L)
            nearest.append(L[tuple(idx)])
            m = L.ravel() >= 0
            lq = L.ravel()[m]
            sz = np.bincount(lq, minlength=int(cnt[q]))
            sizes.append(sz)
            cents.append(np.stack([np.bincount(lq, weights=X.ravel()[m], minlength=int(cnt[q])) for X in
                                   (A3, B3, C3)], 1) / sz[:, None])
    split = np.asarray(split_pos, np.int64)
    empty = np.zeros((0, s, s, s), np.int32)
    return VoxelPieces(voxels=np.asarray(voxels, np.int64), count=count, split=split,
                       labels=np.stack(labels) if labels else empty, nearest=np.stack(nearest) if nearest else empty,
                       sizes=sizes, centroids=cents, layers=layers)
