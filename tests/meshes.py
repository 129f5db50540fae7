"""Small closed test meshes built in code (no data files)."""
from __future__ import annotations

import os
import textwrap
from pathlib import Path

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


#: the checkout's root, and the environment for subprocesses: this checkout's primo first on the path
ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}

#: a two-bone bar bent 30 degrees over two frames (a second or two to run); ``{output}`` ends [output]
BAR_SCENE = """
[scene]
name = "bar"
[model]
mesh = "bar.obj"
joints = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
bones = [[0, 1], [1, 2]]
bone_names = ["upper", "lower"]
[cage]
cells = 8
[embedding]
centres = 30
[animation]
frames = 2
fixed = ["upper"]
[[animation.keys]]
bone = "lower"
frames = [0, 1]
rotations = [[0, 0, 0], [0, 0, 30]]
[output]
dir = "out"
{output}
"""


def write_bar_scene(folder: Path, text: str | None = None, *, output: str = 'meshes = "ply"\npictures = [1]') -> Path:
    """Write ``bar.obj`` (a capsule bar of length 4) and ``bar.toml`` (``text``, or :data:`BAR_SCENE`) into ``folder``."""
    from primo.run import write_mesh

    V, F = capsule_bar(4.0, 0.5, 12, 24)
    write_mesh(folder / "bar.obj", V, F)
    p = folder / "bar.toml"
    p.write_text(textwrap.dedent(text if text is not None else BAR_SCENE.format(output=output)))
    return p
