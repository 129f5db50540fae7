"""Skeleton poses: keyframed bone rotations, forward kinematics, libigl animation files.

A pose is one rigid transform per bone, ``x' = R_b x + t_b`` in world
coordinates, given as ``R`` (b, 3, 3) and ``t`` (b, 3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from primo.errors import InputError


@dataclass
class BoneKeys:
    """Keyframed local rotations of one bone about its parent (root) joint.

    Attributes
    ----------
    bone : int
        Bone index.
    frames : (k,) int
        Key frames, strictly increasing.
    rotations : (k, 4) float
        Unit quaternions (x, y, z, w) at the key frames, in world axes.
    """

    bone: int
    frames: np.ndarray
    rotations: np.ndarray


def rotations_from_degrees(values: np.ndarray, mode: str) -> Rotation:
    """Rotations from ``(k, 3)`` degrees: ``"axis-angle"`` (rotation vector) or ``"euler-xyz"``."""
    values = np.asarray(values, dtype=np.float64).reshape(-1, 3)
    if mode == "axis-angle":
        return Rotation.from_rotvec(np.deg2rad(values))
    if mode.startswith("euler-") and len(mode) == 9:
        return Rotation.from_euler(mode[6:], values, degrees=True)
    raise InputError(f"rotation mode must be 'axis-angle' or 'euler-xyz' (any axis order), not {mode!r}")


def local_rotations(keys: list[BoneKeys], n_bones: int, n_frames: int) -> np.ndarray:
    """Interpolate keyed local rotations to every frame.

    Before the first key a bone holds the first key, after the last the last;
    between keys rotations are slerped. Bones without keys stay at identity.

    Returns
    -------
    R_local : (n_frames, n_bones, 3, 3)
    """
    R = np.tile(np.eye(3), (n_frames, n_bones, 1, 1))
    frames = np.arange(n_frames)
    for k in keys:
        rot = Rotation.from_quat(k.rotations)
        if len(k.frames) == 1:
            R[:, k.bone] = rot.as_matrix()[0]
            continue
        slerp = Slerp(k.frames.astype(np.float64), rot)
        f = np.clip(frames, k.frames[0], k.frames[-1]).astype(np.float64)
        R[:, k.bone] = slerp(f).as_matrix()
    return R


def forward_kinematics(
    C: np.ndarray, BE: np.ndarray, P: np.ndarray, R_local: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World transforms of every bone from local rotations about their root joints.

    Parameters
    ----------
    C : (j, 3) joints at rest
    BE : (b, 2) bones (parent joint, child joint)
    P : (b,) parent bone of each bone, -1 for roots
    R_local : (..., b, 3, 3) local rotations (world axes, about each bone's root joint)

    Returns
    -------
    R : (..., b, 3, 3), t : (..., b, 3)
        ``x' = R[b] x + t[b]``.
    """
    b = len(BE)
    order = topological_order(P)
    R = np.empty_like(R_local)
    t = np.zeros(R_local.shape[:-1])
    pivot = C[BE[:, 0]]
    for i in order:
        # Rotate about the rest root joint, then follow the parent.
        Rl = R_local[..., i, :, :]
        tl = pivot[i] - Rl @ pivot[i]
        if P[i] < 0:
            R[..., i, :, :] = Rl
            t[..., i, :] = tl
        else:
            Rp, tp = R[..., P[i], :, :], t[..., P[i], :]
            R[..., i, :, :] = Rp @ Rl
            t[..., i, :] = (Rp @ tl[..., None])[..., 0] + tp
    assert len(order) == b
    return R, t


def topological_order(P: np.ndarray) -> list[int]:
    """Bones ordered so that every parent comes before its children."""
    P = np.asarray(P, dtype=np.int64)
    b = len(P)
    if ((P < -1) | (P >= b)).any():
        raise InputError(f"bone parents must lie in -1..{b - 1}")
    order, placed = [], np.zeros(b, dtype=bool)
    while len(order) < b:
        ready = [i for i in range(b) if not placed[i] and (P[i] < 0 or placed[P[i]])]
        if not ready:
            loop = [i for i in range(b) if not placed[i]]
            raise InputError(f"bone parents form a cycle (among bones {', '.join(map(str, loop[:8]))})")
        for i in ready:
            placed[i] = True
        order += ready
    return order


def bone_parents_from_joints(BE: np.ndarray) -> np.ndarray:
    """Parent bone per bone: the bone whose child joint is this bone's root joint (-1 if none)."""
    BE = np.asarray(BE)
    P = -np.ones(len(BE), dtype=np.int64)
    for i, (a, _) in enumerate(BE):
        hit = np.flatnonzero(BE[:, 1] == a)
        if len(hit):
            P[i] = int(hit[0])
    return P


def descendants(P: np.ndarray, bones: list[int]) -> list[int]:
    """``bones`` and every bone below them in the hierarchy ``P``."""
    out = set(int(b) for b in bones)
    changed = True
    while changed:
        changed = False
        for i, p in enumerate(P):
            if p in out and i not in out:
                out.add(i)
                changed = True
    return sorted(out)


def read_libigl_animation(M: np.ndarray, n_bones: int, *, name: str = "animation") -> tuple[np.ndarray, np.ndarray]:
    """Per-frame bone transforms from a libigl animation matrix (as in the elephant's DMAT).

    Each column is one frame: a ``4 b x 3`` matrix stacked column-major whose
    rows ``4e .. 4e+3`` are bone e's ``[R^T; t^T]`` (libigl's ``M * T``
    convention: ``v' = [v 1] @ block``).

    Returns
    -------
    R : (frames, b, 3, 3), t : (frames, b, 3)
    """
    M = np.asarray(M, dtype=np.float64)
    if M.ndim != 2 or M.shape[0] != 12 * n_bones:
        raise InputError(f"{name}: {M.shape[0]} rows, expected 12 x {n_bones} bones = {12 * n_bones}")
    if not np.isfinite(M).all():
        raise InputError(f"{name}: NaN or infinite entries")
    frames = M.shape[1]
    T = M.T.reshape(frames, 3, 4 * n_bones).transpose(0, 2, 1).reshape(frames, n_bones, 4, 3)
    R = np.swapaxes(T[:, :, :3, :], 2, 3)
    t = T[:, :, 3, :]
    err = np.abs(R @ np.swapaxes(R, 2, 3) - np.eye(3)).max()
    if err > 1e-6:
        raise InputError(f"{name}: bone rotations are not orthonormal (error {err:.2g})")
    return R, t
