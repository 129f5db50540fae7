"""Automatic skinning weights: bone heat (Baran and Popovic 2007, "Pinocchio").

Each bone's weight is the equilibrium of heat diffusing over the surface,

    (-L + M H) w_b = M H p_b,

where L is the cotangent Laplacian, M the lumped (Voronoi) mass matrix, H a
diagonal heat-transfer coefficient ``c / d_i^2`` with ``d_i`` the distance from
vertex i to its nearest *visible* bone, and ``p_b(i) = 1`` when bone b is that
nearest bone. Visibility (the segment from the vertex to the bone does not
leave the solid) is what keeps a finger's weights off its neighbour across a
gap: the neighbour's bone is hidden behind the neighbour's own skin.

Why bone heat: it needs only the closed surface (bounded biharmonic weights
need a tetrahedral mesh, which the Python bindings of libigl cannot build
without TetGen), it costs one sparse factorisation and one solve per bone
(well under a second at 5,000 vertices), and the intrinsic-Delaunay cotangent
Laplacian makes the system an M-matrix, so the weights obey the maximum
principle: non-negative, at most 1, and summing to 1 without clamping.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from embedding._open3d import open3d_core
from embedding.surface import vertex_components
from primo.errors import InputError

#: The heat-transfer constant c of bone heat (:func:`bone_heat_weights`; ``[model] heat``).
DEFAULT_HEAT = 4.0


@dataclass
class WeightsReport:
    """Diagnostics of :func:`bone_heat_weights`."""

    seconds: float
    hidden_vertices: int  # vertices that see no bone at all (heat only by diffusion)
    min_weight: float
    max_row_error: float


def point_segment_distances(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances from points to segments, every pair.

    Parameters
    ----------
    P : (m, 3) points
    A, B : (b, 3) segment end points

    Returns
    -------
    D : (m, b) distances
    Q : (m, b, 3) closest points on the segments
    """
    AB = B - A  # (b, 3)
    len2 = np.maximum((AB * AB).sum(axis=1), 1e-300)
    t = np.clip(((P[:, None, :] - A[None]) * AB[None]).sum(axis=2) / len2, 0.0, 1.0)
    Q = A[None] + t[..., None] * AB[None]
    D = np.linalg.norm(P[:, None, :] - Q, axis=2)
    return D, Q


def bone_visibility(V: np.ndarray, F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Whether the segment from each vertex to each bone point stays inside the surface.

    Parameters
    ----------
    V : (m, 3), F : (f, 3)
        The closed surface.
    Q : (m, b, 3)
        For every vertex, its closest point on every bone.

    Returns
    -------
    visible : (m, b) bool
    """
    o3d = open3d_core()  # its compiled core only: the full import pulls dash and plotly

    m, b, _ = Q.shape
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    diag = float(np.linalg.norm(np.ptp(V, axis=0)))
    eps = 1e-5 * diag
    O = np.repeat(V[:, None, :], b, axis=1).reshape(-1, 3)
    Dvec = Q.reshape(-1, 3) - O
    length = np.linalg.norm(Dvec, axis=1)
    direction = Dvec / np.maximum(length, 1e-300)[:, None]
    # Start just off the surface so the vertex's own triangles do not count.
    rays = np.concatenate([O + eps * direction, direction], axis=1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    visible = t_hit >= (length - 2 * eps)
    return visible.reshape(m, b)


def bone_heat_weights(
    V: np.ndarray,
    F: np.ndarray,
    C: np.ndarray,
    BE: np.ndarray,
    *,
    heat: float = DEFAULT_HEAT,
    tie: float = 1.0001,
    return_report: bool = False,
) -> np.ndarray | tuple[np.ndarray, WeightsReport]:
    """Skinning weights by bone heat diffusion.

    Parameters
    ----------
    V : (m, 3) float
        Vertices of a closed surface.
    F : (f, 3) int
        Triangles.
    C : (j, 3) float
        Joint positions.
    BE : (b, 2) int
        Bones as (parent, child) joint indices; weight columns follow this order.
    heat : float
        The heat-transfer constant c of ``H = c / d^2``. Pinocchio uses 1; 4
        came closest (mean L1 per vertex) to the shipped weights of the arm,
        the elephant and the hand, and makes weights near 1 inside a bone's region.
    tie : float
        Bones within ``tie`` times the nearest visible distance share the
        vertex's heat equally, so that a vertex at a joint is not split
        arbitrarily.
    return_report : bool
        Also return a :class:`WeightsReport`.

    Returns
    -------
    W : (m, b) float64
        Non-negative, rows summing to 1.
    """
    import igl  # libigl: heavy, loaded on first use

    t0 = time.perf_counter()
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    C = np.asarray(C, dtype=np.float64)
    BE = np.asarray(BE, dtype=np.int64)
    if BE.ndim != 2 or BE.shape[1] != 2 or len(BE) == 0:
        raise InputError(f"bone_heat_weights: BE must have shape (b, 2), got {BE.shape}")
    if BE.min() < 0 or BE.max() >= len(C):
        raise InputError(f"bone_heat_weights: BE refers to joints outside 0..{len(C) - 1}")
    if heat <= 0 or not np.isfinite(heat):
        raise InputError(f"bone_heat_weights: heat must be positive, got {heat}")
    b = len(BE)

    D, Q = point_segment_distances(V, C[BE[:, 0]], C[BE[:, 1]])
    visible = bone_visibility(V, F, Q)
    Dv = np.where(visible, D, np.inf)
    dmin = Dv.min(axis=1)
    hidden = ~np.isfinite(dmin)
    nearest = (Dv <= tie * dmin[:, None]) & ~hidden[:, None]
    P = nearest / np.maximum(nearest.sum(axis=1, keepdims=True), 1)
    H = np.where(hidden, 0.0, heat / np.maximum(dmin, 1e-12) ** 2)
    # A surface component on which no vertex sees a bone gets no heat at all:
    # its block of the system is the bare Laplacian, singular, and its
    # weights would come out NaN. Say which component instead.
    n_comp, label = vertex_components(F, len(V))
    reached = np.bincount(label, weights=~hidden, minlength=n_comp) > 0
    if not reached.all():
        k = int(np.flatnonzero(~reached)[0])
        members = np.flatnonzero(label == k)
        lo, hi = V[members].min(axis=0), V[members].max(axis=0)
        raise InputError(
            f"surface component {k + 1} of {n_comp} ({len(members)} vertices, first vertex {int(members[0])}, "
            f"spanning ({lo[0]:.4g}, {lo[1]:.4g}, {lo[2]:.4g})-({hi[0]:.4g}, {hi[1]:.4g}, {hi[2]:.4g})) is reached "
            f"by no bone: put a bone inside it or remove it"
        )

    L, _, _ = igl.intrinsic_delaunay_cotmatrix(V, F)
    M = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)
    MH = M.diagonal() * H
    A = (-L + sp.diags(MH)).tocsc()
    solve = spla.factorized(A)
    RHS = MH[:, None] * P
    W = np.column_stack([solve(RHS[:, k]) for k in range(b)])
    # The maximum principle bounds W to [0, 1] up to round-off; remove the
    # round-off so downstream checks see exact non-negativity and unit rows.
    W = np.clip(W, 0.0, None)
    W /= W.sum(axis=1, keepdims=True)
    if not np.isfinite(W).all():
        bad = int(np.flatnonzero(~np.isfinite(W).all(axis=1))[0])
        raise InputError(f"bone heat gave no weights at vertex {bad} (a singular heat system: degenerate or "
                         f"badly scaled triangles?)")
    if not return_report:
        return W
    report = WeightsReport(
        seconds=time.perf_counter() - t0,
        hidden_vertices=int(hidden.sum()),
        min_weight=float(W.min()),
        max_row_error=float(np.abs(W.sum(axis=1) - 1).max()),
    )
    return W, report


def dominant_bone_agreement(W: np.ndarray, W_ref: np.ndarray, *, mass: np.ndarray | None = None) -> float:
    """Fraction of vertices whose largest weight is on the same bone in ``W`` and ``W_ref``.

    Parameters
    ----------
    W, W_ref : (m, b)
        Two weight matrices over the same vertices and bones.
    mass : (m,), optional
        Per-vertex area, for an area-weighted fraction.
    """
    W = np.asarray(W)
    W_ref = np.asarray(W_ref)
    if W.shape != W_ref.shape:
        raise InputError(f"dominant_bone_agreement: shapes differ, {W.shape} and {W_ref.shape}")
    same = np.argmax(W, axis=1) == np.argmax(W_ref, axis=1)
    if mass is None:
        return float(same.mean())
    mass = np.asarray(mass, dtype=np.float64)
    return float((same * mass).sum() / mass.sum())
