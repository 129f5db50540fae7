"""Constraints of a cage solve: handle cells with prescribed rigid motions, soft point targets.

Validation happens here, at the door, with one-line ``ValueError`` messages
that name the argument.
"""
from __future__ import annotations

import numpy as np

from .cage import Cage


def check_cells(cage: Cage, cells, name: str = "handle_cells", allow_empty: bool = False) -> np.ndarray:
    """Validated unique cell indices, (k,) int64."""
    cells = np.asarray(cells)
    if cells.size == 0:
        if allow_empty:
            return np.zeros(0, np.int64)
        raise ValueError(f"{name}: names no cell")
    if not np.issubdtype(cells.dtype, np.integer) or cells.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D integer array of cell indices, got dtype {cells.dtype} "
                         f"shape {cells.shape}")
    if cells.min() < 0 or cells.max() >= cage.n_cells:
        bad = cells[(cells < 0) | (cells >= cage.n_cells)][0]
        raise ValueError(f"{name}: cell index {int(bad)} out of range [0, {cage.n_cells})")
    if len(np.unique(cells)) != len(cells):
        raise ValueError(f"{name}: lists a cell more than once")
    return cells.astype(np.int64)


def check_rotations(R, k: int, name: str = "handle_R", tol: float = 1e-6) -> np.ndarray:
    """Validated rotations (k, 3, 3): finite, R^T R = I and det R = 1 to ``tol``. A single (3, 3) is broadcast."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (3, 3):
        R = np.broadcast_to(R, (k, 3, 3))
    if R.shape != (k, 3, 3):
        raise ValueError(f"{name}: expected shape ({k}, 3, 3) or (3, 3), got {R.shape}")
    if not np.isfinite(R).all():
        raise ValueError(f"{name}: contains NaN or infinite entries")
    err = np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max(axis=(1, 2)) if k else np.zeros(0)
    det = np.linalg.det(R) if k else np.zeros(0)
    bad = np.flatnonzero((err > tol) | (np.abs(det - 1.0) > tol))
    if bad.size:
        b = int(bad[0])
        raise ValueError(f"{name}: matrix {b} is not a rotation (|R^T R - I| = {err[b]:.2g}, det = {det[b]:.6g})")
    return np.ascontiguousarray(R)


def check_vectors(x, k: int, name: str) -> np.ndarray:
    """Validated finite (k, 3) vectors; a single (3,) is broadcast."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape == (3,):
        x = np.broadcast_to(x, (k, 3))
    if x.shape != (k, 3):
        raise ValueError(f"{name}: expected shape ({k}, 3) or (3,), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN or infinite entries")
    return np.ascontiguousarray(x)


def rigid_handle_motion(cage: Cage, cells, R=None, t=None, pivot=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell ``(R_i, t_i)`` for moving ``cells`` together by ``x -> R (x - pivot) + pivot + t``.

    Parameters
    ----------
    cage : Cage
    cells : (k,) int
        Handle cells.
    R : (3, 3) float, optional
        Rotation (identity when omitted).
    t : (3,) float, optional
        Translation (zero when omitted).
    pivot : (3,) float, optional
        Fixed point of the rotation (origin when omitted).

    Returns
    -------
    R : (k, 3, 3) float64
    t : (k, 3) float64
        In the cell convention ``T_i(x) = R_i (x - c_i) + c_i + t_i``.
    """
    cells = check_cells(cage, cells)
    k = len(cells)
    R = np.eye(3) if R is None else check_rotations(R, 1, "R")[0]
    t = np.zeros(3) if t is None else check_vectors(t, 1, "t")[0]
    pivot = np.zeros(3) if pivot is None else check_vectors(pivot, 1, "pivot")[0]
    Rk = np.repeat(R[None], k, axis=0)
    return Rk, cell_translations(cage.centres[cells], Rk, t, pivot)


def cell_translations(c: np.ndarray, R: np.ndarray, t: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """The translations ``t_i`` of cells moved by ``x -> R_i (x - p_i) + p_i + t_i'``, in the cell convention.

    The one formula of a rigid handle motion (no checks: for callers that hold checked arrays, e.g.
    once per frame for every bone's cells at once).

    Parameters
    ----------
    c : (k, 3) cell centres
    R : (k, 3, 3) rotation of each cell
    t : (k, 3) or (3,) translation;  pivot : (k, 3) or (3,) fixed point of the rotation

    Returns
    -------
    (k, 3) float64: ``R_i (c_i - p_i) + p_i + t - c_i``
    """
    return np.einsum("kij,kj->ki", R, c - pivot) + pivot + t - c
