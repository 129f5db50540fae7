"""Small closed test meshes built in code (no data files)."""
from __future__ import annotations

import numpy as np


def capsule_bar(length=4.0, radius=0.5, n_around=24, n_along=64):
    """A closed tube along X with capped ends (a cylinder with two fans)."""
    x = np.linspace(0, length, n_along)
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    ring = np.stack([np.zeros_like(a), radius * np.cos(a), radius * np.sin(a)], 1)
    V = (ring[None] + x[:, None, None] * np.array([1.0, 0, 0])).reshape(-1, 3)
    V = np.vstack([V, [[-radius / 2, 0, 0], [length + radius / 2, 0, 0]]])
    F = []
    for i in range(n_along - 1):
        for j in range(n_around):
            p, q = i * n_around + j, i * n_around + (j + 1) % n_around
            F += [[p, q, p + n_around], [q, q + n_around, p + n_around]]
    s, e = len(V) - 2, len(V) - 1
    last = (n_along - 1) * n_around
    for j in range(n_around):
        F.append([s, (j + 1) % n_around, j])
        F.append([e, last + j, last + (j + 1) % n_around])
    return V, np.array(F)
