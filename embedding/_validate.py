"""Input checks shared by the public functions; each raises a one-line ValueError naming the argument.

One style for every message: the argument (``V``, ``F``, or ``mesh.obj: vertices`` when a file
is named), then what is wrong with it and what was given. :func:`as_mesh` is the one mesh
validator; ``primo`` (cage, pictures, model files) uses it too, since ``embedding`` cannot import ``primo``.
"""
from __future__ import annotations

import numpy as np


def as_points(X, name: str, dim: int = 3) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != dim:
        raise ValueError(f"{name} must have shape (k, {dim}), got {X.shape}")
    if X.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.isfinite(X).all():
        bad = int(np.flatnonzero(~np.isfinite(X).all(axis=1))[0])
        raise ValueError(f"{name} contains NaN or infinite values (first: row {bad})")
    return np.ascontiguousarray(X)


def as_faces(F, n_vertices: int, name: str = "F") -> np.ndarray:
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"{name} must have shape (f, 3), got {F.shape}")
    if F.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"{name} must be an integer array, got dtype {F.dtype}")
    if F.min() < 0 or F.max() >= n_vertices:
        raise ValueError(f"{name} indices must lie in 0..{n_vertices - 1}, got {int(F.min())}..{int(F.max())}")
    return np.ascontiguousarray(F, dtype=np.int64)


def as_mesh(V, F, *, name: str | None = None, min_vertices: int = 1,
            min_faces: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh checked: finite (m, 3) float64 vertices and (f, 3) int64 triangles indexing them.

    Parameters
    ----------
    V : (m, 3) array_like
    F : (f, 3) array_like of int
    name : str, optional
        The mesh's name in messages (e.g. its file): ``"{name}: vertices ..."``; default ``V`` and ``F``.
    min_vertices, min_faces : int
        Least sizes the caller needs.

    Returns
    -------
    V : (m, 3) float64, C-contiguous
    F : (f, 3) int64, C-contiguous
    """
    vname, fname = ("V", "F") if name is None else (f"{name}: vertices", f"{name}: faces")
    V, F = np.asarray(V), np.asarray(F)
    if V.size == 0 or F.size == 0:
        nv, nf = (len(X) if X.ndim else X.size for X in (V, F))
        raise ValueError(f"{'V, F' if name is None else name + ': mesh'} is empty ({nv} vertices, {nf} triangles)")
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"{fname} must have shape (f, 3) (a triangle mesh), got {F.shape}")
    V = as_points(V, vname)
    F = as_faces(F, V.shape[0], fname)
    if V.shape[0] < min_vertices:
        raise ValueError(f"{vname} must have at least {min_vertices} rows, got {V.shape[0]}")
    if F.shape[0] < min_faces:
        raise ValueError(f"{fname} must have at least {min_faces} rows, got {F.shape[0]}")
    return V, F


def as_weights(W, n_vertices: int, name: str = "W") -> np.ndarray:
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2 or W.shape[0] != n_vertices:
        raise ValueError(f"{name} must have shape ({n_vertices}, b), got {W.shape}")
    if W.shape[1] == 0:
        raise ValueError(f"{name} has no columns (no bones)")
    if not np.isfinite(W).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    # row maxima by a loop over the (few) columns: W.max(axis=1) on a narrow array is ~15x slower
    wmax = W[:, 0].copy()
    for j in range(1, W.shape[1]):
        np.maximum(wmax, W[:, j], out=wmax)
    if (wmax <= 0).any():
        bad = int(np.flatnonzero(wmax <= 0)[0])
        raise ValueError(f"{name} row {bad} has no positive weight, so vertex {bad} has no dominant bone")
    return W


def as_displacements(U, n: int, name: str = "U") -> np.ndarray:
    U = np.asarray(U, dtype=np.float64)
    if U.shape != (n, 3):
        raise ValueError(f"{name} must have shape ({n}, 3), one row per centre, got {U.shape}")
    return as_points(U, name)


def as_surface_points(fid, B, n_faces: int, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    fid = np.asarray(fid)
    B = np.asarray(B, dtype=np.float64)
    if fid.ndim != 1 or not np.issubdtype(fid.dtype, np.integer):
        raise ValueError(f"fid must be a 1-D integer array, got shape {fid.shape} dtype {fid.dtype}")
    if n is not None and fid.shape[0] != n:
        raise ValueError(f"fid must have one entry per centre ({n}), got {fid.shape[0]}")
    if B.shape != (fid.shape[0], 3):
        raise ValueError(f"B must have shape ({fid.shape[0]}, 3), got {B.shape}")
    if fid.size and (fid.min() < 0 or fid.max() >= n_faces):
        bad = int(np.flatnonzero((fid < 0) | (fid >= n_faces))[0])
        raise ValueError(f"centre {bad} names triangle {int(fid[bad])}, outside 0..{n_faces - 1}: it is not on the surface")
    if not np.isfinite(B).all() or (B < -1e-9).any() or (np.abs(B.sum(axis=1) - 1) > 1e-6).any():
        raise ValueError("B must hold barycentric coordinates: finite, non-negative, rows summing to 1")
    return fid.astype(np.int64), B


def as_domain_inputs(V, F, W, C, fid, B) -> tuple[np.ndarray, ...]:
    """The inputs of a domain partition checked: a mesh, its weights, and centres on it.

    Parameters
    ----------
    V : (m, 3), F : (f, 3), W : (m, b), C : (n, 3), fid : (n,), B : (n, 3)

    Returns
    -------
    V, F, W, C, fid, B
        As from :func:`as_mesh`, :func:`as_weights`, :func:`as_points` and :func:`as_surface_points`.
    """
    V, F = as_mesh(V, F)
    W = as_weights(W, V.shape[0])
    C = as_points(C, "C")
    fid, B = as_surface_points(fid, B, F.shape[0], C.shape[0])
    return V, F, W, C, fid, B
