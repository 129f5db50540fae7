"""Synthetic skinned surfaces for tests and benchmarks (no data files needed)."""
from __future__ import annotations

import numpy as np


def uv_sphere(resolution: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Closed UV sphere of radius 1: ``2 r (r - 1) + 2`` vertices, ``4 r (r - 1)`` triangles, outward normals.

    Parameters
    ----------
    resolution : int, >= 3
        Rings between the poles and segments around are ``resolution`` and ``2 resolution``.

    Returns
    -------
    V : (m, 3) float64, F : (f, 3) int64
    """
    r = int(resolution)
    if r < 3:
        raise ValueError(f"resolution must be >= 3, got {resolution}")
    theta = np.pi * np.arange(1, r) / r                  # polar angles of the rings
    phi = 2 * np.pi * np.arange(2 * r) / (2 * r)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (r - 1, 2 * r))], axis=-1).reshape(-1, 3)
    V = np.vstack([[0, 0, 1.0], ring, [0, 0, -1.0]])
    s = 2 * r
    north, south = 0, V.shape[0] - 1
    idx = 1 + np.arange((r - 1) * s).reshape(r - 1, s)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.column_stack([np.full(s, north), idx[0], nxt[0]])]
    a, b, c, d = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
    faces += [np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)]
    faces += [np.column_stack([idx[-1], np.full(s, south), nxt[-1]])]
    return V, np.vstack(faces).astype(np.int64)


def capsule_model(
    resolution: int = 20, n_bones: int = 6, length: float = 4.0, blend: float = 0.35
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sphere stretched along z into a limb-like capsule, with ``n_bones`` bones in a chain along it.

    Weights are Gaussians of the distance along z to each bone's centre,
    normalised to sum to 1, so that every bone dominates one slab.

    Returns
    -------
    V : (m, 3) float64, F : (f, 3) int64, W : (m, n_bones) float64
    """
    V, F = uv_sphere(resolution)
    V = V * np.array([1.0, 0.8, length / 2])
    z = V[:, 2]
    centres = (np.arange(n_bones) + 0.5) / n_bones * length - length / 2
    W = np.exp(-(((z[:, None] - centres[None]) / (blend * length / n_bones)) ** 2))
    W /= W.sum(axis=1, keepdims=True)
    return V, F, W
