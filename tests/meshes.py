"""Small closed test meshes and cages built in code (no data files)."""
from __future__ import annotations

import os
import textwrap
from pathlib import Path

import igl
import numpy as np

from embedding.surface import edge_use_counts, half_edges, signed_volume, vertex_components
from primo.cage import Cage, _build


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
    return _build(np.asarray(origin, float), float(h), shape, flat)  # the cage's own builder: same faces, same order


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


def topology_report(V, F) -> dict:
    """Closedness, manifoldness, components, Euler characteristic, volume, min area."""
    F = np.asarray(F, dtype=np.int64)
    m = len(V)
    _, cnt, _ = edge_use_counts(F, m)
    ncomp, _ = vertex_components(F, m)
    # directed edges must be unique for consistent orientation
    _, dcnt = np.unique(half_edges(F), axis=0, return_counts=True)
    areas = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1) / 2
    vm = igl.is_vertex_manifold(F)
    vm = vm[0] if isinstance(vm, tuple) else vm
    return {
        "n_vertices": m,
        "n_faces": len(F),
        "closed": bool(np.all(cnt == 2)),
        "edge_manifold": bool(igl.is_edge_manifold(F)),
        "vertex_manifold": bool(np.all(vm)),
        "oriented": bool(np.all(dcnt == 1)),
        "components": int(ncomp),
        "euler": int(m - len(cnt) + len(F)),
        "volume": signed_volume(V, F),
        "min_area": float(areas.min()),
        "mean_area": float(areas.mean()),
        "unreferenced": int(m - len(np.unique(F))),
    }


def open3d_inside(V: np.ndarray, F: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Points inside a closed surface by Open3D's ray casting (three rays, majority vote): an independent reference."""
    from embedding._open3d import open3d_core

    o3d = open3d_core()
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(V.astype(np.float32))
    mesh.triangle.indices = o3d.core.Tensor(F.astype(np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    return scene.compute_occupancy(o3d.core.Tensor(P.astype(np.float32)), nsamples=3).numpy() > 0.5
