"""Reading and checking models: meshes (OBJ, PLY, OFF), skeletons (TGF), weights (DMAT).

Every reader validates what it read and raises :class:`primo.errors.InputError`
with a one-line message that names the file and what is wrong. The checks are
also public (``check_mesh``, ``check_skeleton``, ``check_weights``) so that
arrays built in memory get the same scrutiny as files.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import scipy.sparse as sp

from primo.errors import InputError
from primo.models.model import Model

MESH_SUFFIXES = (".obj", ".ply", ".off")
Defects = Literal["refuse", "clean"]


@dataclass
class MeshReport:
    """What :func:`check_mesh` found and, with ``defects="clean"``, removed."""

    n_vertices_in: int
    n_faces_in: int
    unreferenced: int = 0
    duplicate_vertices: int = 0
    degenerate_faces: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def cleaned(self) -> bool:
        return bool(self.unreferenced or self.duplicate_vertices or self.degenerate_faces)


# --------------------------------------------------------------------------- meshes


def _polygon_degree(path: Path) -> int:
    """Largest face degree declared in an OBJ or OFF file (0 when unknown).

    open3d triangulates polygons silently on load; a user who hands us a quad
    mesh should hear about it instead, so the text formats are scanned first.
    """
    suffix = path.suffix.lower()
    worst = 0
    try:
        if suffix == ".obj":
            with open(path, "r", errors="replace") as fh:
                for line in fh:
                    if line.startswith("f ") or line.startswith("f\t"):
                        worst = max(worst, len(line.split()) - 1)
        elif suffix == ".off":
            with open(path, "r", errors="replace") as fh:
                tokens = _off_tokens(fh)
                header = next(tokens)
                if not header.upper().endswith("OFF"):
                    return 0
                nv, nf = int(next(tokens)), int(next(tokens))
                next(tokens)
                for _ in range(3 * nv):
                    next(tokens)
                for _ in range(nf):
                    k = int(next(tokens))
                    worst = max(worst, k)
                    for _ in range(k):
                        next(tokens)
    except (StopIteration, ValueError):
        return worst
    return worst


def _off_tokens(fh):
    for line in fh:
        line = line.split("#", 1)[0]
        # Colours may follow a face's indices on the same line; the degree
        # scan only needs the leading count, so per-line parsing is enough.
        yield from line.split()


def read_mesh(
    path: str | os.PathLike,
    *,
    defects: Defects = "refuse",
    require_closed: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh from an OBJ, PLY or OFF file and check it.

    Parameters
    ----------
    path : path-like
        The mesh file.
    defects : {"refuse", "clean"}
        What to do with unreferenced vertices, duplicate vertices and
        degenerate triangles: refuse the file (default) or remove them.
    require_closed : bool
        Refuse meshes that are not closed 2-manifolds (the voxel cage needs an
        inside).

    Returns
    -------
    V : (m, 3) float64
    F : (f, 3) int64

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(
            f"{path}: unknown mesh format {path.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}"
        )
    degree = _polygon_degree(path)
    if degree > 3:
        raise InputError(f"{path}: not a triangle mesh (has faces with {degree} vertices)")
    import igl

    # libigl keeps the file's vertex order; open3d's OBJ reader renumbers
    # vertices, which would silently detach weight rows from their vertices.
    try:
        V, F = igl.read_triangle_mesh(str(path))
    except Exception as exc:  # libigl reports unreadable files as RuntimeError
        raise InputError(f"{path}: cannot read mesh ({exc})") from None
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3) if np.size(V) else np.zeros((0, 3))
    F = np.asarray(F, dtype=np.int64)
    if F.size == 0:
        F = F.reshape(0, 3)
    V, F, _ = check_mesh(V, F, name=str(path), defects=defects, require_closed=require_closed)
    return V, F


def check_mesh(
    V: np.ndarray,
    F: np.ndarray,
    *,
    name: str = "mesh",
    defects: Defects = "refuse",
    require_closed: bool = True,
) -> tuple[np.ndarray, np.ndarray, MeshReport]:
    """Validate a triangle mesh; optionally clean its defects.

    Parameters
    ----------
    V : (m, 3) array_like
    F : (f, 3) array_like of int
    name : str
        What to call the mesh in messages (usually its file).
    defects : {"refuse", "clean"}
        Unreferenced vertices, duplicate vertices and degenerate triangles are
        refused, or removed and reported.
    require_closed : bool
        Require a closed, edge- and vertex-manifold, consistently oriented surface.

    Returns
    -------
    V : (m', 3) float64
    F : (f', 3) int64
    report : MeshReport
    """
    if defects not in ("refuse", "clean"):
        raise InputError(f"{name}: defects must be 'refuse' or 'clean', not {defects!r}")
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"{name}: vertices must have shape (m, 3), got {V.shape}")
    if F.size == 0 or V.size == 0:
        raise InputError(f"{name}: empty mesh ({len(V)} vertices, {len(F)} triangles)")
    if F.ndim != 2 or F.shape[1] != 3:
        raise InputError(f"{name}: not a triangle mesh (faces have shape {F.shape})")
    if not np.issubdtype(F.dtype, np.integer):
        raise InputError(f"{name}: face indices must be integers, got {F.dtype}")
    F = F.astype(np.int64)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise InputError(
            f"{name}: {int(bad.sum())} vertices have NaN or infinite coordinates (first: vertex {int(np.flatnonzero(bad)[0])})"
        )
    if F.min() < 0 or F.max() >= len(V):
        raise InputError(
            f"{name}: face indices out of range [0, {len(V)}) (min {int(F.min())}, max {int(F.max())})"
        )
    report = MeshReport(n_vertices_in=len(V), n_faces_in=len(F))

    # Degenerate triangles: a repeated index or zero area.
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    scale = max(float(np.ptp(V, axis=0).max()), 1e-300)
    degenerate = repeated | (area2 <= 1e-14 * scale * scale)
    # Duplicate vertices: identical coordinates.
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    n_dup = len(V) - len(first)
    referenced = np.zeros(len(V), dtype=bool)
    referenced[F.ravel()] = True
    n_unref = int((~referenced).sum())

    problems = []
    if n_unref:
        problems.append(f"{n_unref} unreferenced vertices (first: vertex {int(np.flatnonzero(~referenced)[0])})")
    if n_dup:
        problems.append(f"{n_dup} duplicate vertices")
    if degenerate.any():
        problems.append(f"{int(degenerate.sum())} degenerate triangles (first: triangle {int(np.flatnonzero(degenerate)[0])})")
    if problems and defects == "refuse":
        raise InputError(f"{name}: {'; '.join(problems)} (pass defects='clean' to remove them)")
    if problems:
        # Merge duplicates onto their first copy, drop degenerate faces, then
        # drop whatever is no longer referenced.
        if n_dup:
            keep_of_class = first[inverse]  # each vertex -> index of its first copy
            F = keep_of_class[F]
            report.duplicate_vertices = n_dup
        rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
        area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        dead = rep | (area2 <= 1e-14 * scale * scale)
        report.degenerate_faces = int(dead.sum())
        F = F[~dead]
        if len(F) == 0:
            raise InputError(f"{name}: empty mesh after removing degenerate triangles")
        used = np.zeros(len(V), dtype=bool)
        used[F.ravel()] = True
        report.unreferenced = int((~used).sum()) - report.duplicate_vertices
        remap = np.cumsum(used) - 1
        V = V[used]
        F = remap[F]
        report.notes = problems
    if require_closed:
        _check_closed_manifold(V, F, name)
        if signed_volume(V, F) < 0:
            # Consistently oriented but inside out: every later stage (inside
            # tests, culling, normals) assumes outward normals.
            F = F[:, ::-1]
            report.notes.append("inside out: triangles flipped to face outward")
    return np.ascontiguousarray(V), np.ascontiguousarray(F), report


def signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Volume enclosed by a closed triangle surface; negative when it faces inward."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def edge_use_counts(F: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges of a triangle list, how often each is used, and its orientation balance.

    Returns
    -------
    E : (e, 2) int64
        Unique undirected edges, smaller index first.
    count : (e,) int64
        Number of triangles using each edge (2 on a closed manifold).
    balance : (e,) int64
        Uses as (i, j) minus uses as (j, i) with i < j (0 when consistently oriented).
    """
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    lo = directed.min(axis=1)
    hi = directed.max(axis=1)
    key = lo * n_vertices + hi
    uniq, inv, count = np.unique(key, return_inverse=True, return_counts=True)
    sign = np.where(directed[:, 0] < directed[:, 1], 1, -1)
    balance = np.bincount(inv.reshape(-1), weights=sign, minlength=len(uniq)).astype(np.int64)
    E = np.stack([uniq // n_vertices, uniq % n_vertices], axis=1)
    return E, count, balance


def _check_closed_manifold(V: np.ndarray, F: np.ndarray, name: str) -> None:
    E, count, balance = edge_use_counts(F, len(V))
    if (count == 1).any():
        n = int((count == 1).sum())
        e = E[np.flatnonzero(count == 1)[0]]
        raise InputError(f"{name}: not closed ({n} boundary edges, first between vertices {e[0]} and {e[1]})")
    if (count > 2).any():
        n = int((count > 2).sum())
        e = E[np.flatnonzero(count > 2)[0]]
        raise InputError(f"{name}: not manifold ({n} edges shared by more than two triangles, first {e[0]}-{e[1]})")
    if (balance != 0).any():
        n = int((balance != 0).sum())
        raise InputError(f"{name}: inconsistently oriented triangles ({n} edges used twice in the same direction)")
    # Vertex manifoldness: the triangles around each vertex form one fan.
    # On a closed edge-manifold mesh that holds iff, per vertex, the count of
    # incident triangles equals the size of the fan reachable by walking across
    # shared edges; libigl checks exactly that.
    import igl

    ok = igl.is_vertex_manifold(F)
    ok = np.asarray(ok[0] if isinstance(ok, tuple) else ok).reshape(-1)
    if ok.size and not ok.all():
        bad = np.flatnonzero(~ok.astype(bool))
        raise InputError(f"{name}: not manifold at {len(bad)} vertices (first: vertex {int(bad[0])})")


def connected_components(F: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Number of vertex-connected components and each vertex's component label."""
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n_vertices, n_vertices))
    return sp.csgraph.connected_components(A, directed=False)


# --------------------------------------------------------------------------- skeletons


def read_tgf(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a skeleton in libigl's TGF format.

    One line per joint (``index x y z ...``), a line ``#``, then one line per
    bone (``parent child ...``, 1-based joint indices); the bone order in the
    file is the weight column order. libigl's Python bindings no longer
    expose ``readTGF``, hence this reader.

    Returns
    -------
    C : (j, 3) float64
        Joint positions.
    BE : (b, 2) int64
        Bones as 0-based (parent, child) joint indices.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    joints, bones = [], []
    section = 0
    with open(path, "r", errors="replace") as fh:
        for lineno, raw in enumerate(fh, start=1):
            line = raw.strip()
            if not line:
                continue
            if line.startswith("#"):
                section += 1
                continue
            tokens = line.split()
            try:
                if section == 0:
                    if len(tokens) < 4:
                        raise ValueError
                    joints.append([float(t) for t in tokens[1:4]])
                elif section == 1:
                    if len(tokens) < 2:
                        raise ValueError
                    bones.append((int(tokens[0]), int(tokens[1]), lineno))
            except ValueError:
                raise InputError(f"{path}:{lineno}: cannot read {'joint' if section == 0 else 'bone'} line {line[:40]!r}") from None
    if not joints:
        raise InputError(f"{path}: no joints")
    if not bones:
        raise InputError(f"{path}: no bones (expected a '#' line, then 'parent child' lines)")
    C = np.asarray(joints, dtype=np.float64)
    for a, b, lineno in bones:
        for j in (a, b):
            if not 1 <= j <= len(C):
                raise InputError(f"{path}:{lineno}: bone refers to joint {j}, which does not exist (joints are 1..{len(C)})")
    BE = np.asarray([(a - 1, b - 1) for a, b, _ in bones], dtype=np.int64)
    check_skeleton(C, BE, name=str(path))
    return C, BE


def check_skeleton(C: np.ndarray, BE: np.ndarray, *, name: str = "skeleton") -> None:
    """Validate joints ``C`` (j, 3) and bones ``BE`` (b, 2) of 0-based joint indices."""
    C = np.asarray(C)
    BE = np.asarray(BE)
    if C.ndim != 2 or C.shape[1] != 3 or len(C) == 0:
        raise InputError(f"{name}: joints must have shape (j, 3), got {C.shape}")
    if not np.isfinite(C).all():
        raise InputError(f"{name}: joint positions contain NaN or infinity")
    if BE.ndim != 2 or BE.shape[1] != 2 or len(BE) == 0:
        raise InputError(f"{name}: bones must have shape (b, 2), got {BE.shape}")
    if BE.min() < 0 or BE.max() >= len(C):
        k = int(np.flatnonzero((BE < 0).any(1) | (BE >= len(C)).any(1))[0])
        raise InputError(f"{name}: bone {k} refers to joint {tuple(int(x) for x in BE[k])}, which does not exist ({len(C)} joints)")
    same = BE[:, 0] == BE[:, 1]
    if same.any():
        raise InputError(f"{name}: bone {int(np.flatnonzero(same)[0])} joins a joint to itself")


# --------------------------------------------------------------------------- weights


def read_dmat(path: str | os.PathLike) -> np.ndarray:
    """Read a libigl DMAT matrix (ASCII or binary) as a float64 array (rows, cols)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    with open(path, "rb") as fh:
        head = fh.readline().split()
    try:
        cols, rows = int(head[0]), int(head[1])
    except (IndexError, ValueError):
        raise InputError(f"{path}: not a DMAT file (first line must be 'cols rows')") from None
    import igl

    try:
        M = np.asarray(igl.readDMAT(str(path)), dtype=np.float64)
    except Exception as exc:  # libigl raises bare RuntimeErrors on bad files
        raise InputError(f"{path}: cannot read DMAT ({exc})") from None
    if M.size == 0 and not (cols == 0 and rows == 0):
        raise InputError(f"{path}: cannot read DMAT (truncated or malformed)")
    if M.ndim == 1:
        M = M.reshape(-1, 1)
    return M


def check_weights(
    W: np.ndarray,
    n_vertices: int,
    n_bones: int | None = None,
    *,
    name: str = "weights",
    negative_tol: float = 1e-6,
    sum_tol: float = 1e-6,
    normalise: bool = False,
) -> np.ndarray:
    """Validate skinning weights and return them as float64 (m, b).

    Parameters
    ----------
    W : (m, b) array_like
        One row per vertex, one column per bone.
    n_vertices : int
        The mesh's vertex count m.
    n_bones : int, optional
        The skeleton's bone count b.
    negative_tol : float
        Weights down to ``-negative_tol`` are solver noise and are clamped to 0;
        anything more negative is refused.
    sum_tol : float
        Largest accepted ``|sum(row) - 1|``.
    normalise : bool
        Rescale rows to sum to 1 instead of refusing them.
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2:
        raise InputError(f"{name}: weights must be a matrix, got shape {W.shape}")
    if W.shape[0] != n_vertices:
        hint = " (transposed?)" if W.shape[1] == n_vertices else ""
        raise InputError(f"{name}: {W.shape[0]} rows for a mesh of {n_vertices} vertices{hint}")
    if n_bones is not None and W.shape[1] != n_bones:
        raise InputError(f"{name}: {W.shape[1]} columns for a skeleton of {n_bones} bones")
    if not np.isfinite(W).all():
        raise InputError(f"{name}: NaN or infinite weights (first at row {int(np.flatnonzero(~np.isfinite(W).all(1))[0])})")
    low = W.min(axis=1)
    if (low < -negative_tol).any():
        r = int(np.argmin(low))
        raise InputError(f"{name}: negative weight {low[r]:.3g} at row {r} (tolerance {negative_tol:g})")
    W = np.maximum(W, 0.0)
    s = W.sum(axis=1)
    if (s <= 0).any():
        raise InputError(f"{name}: row {int(np.flatnonzero(s <= 0)[0])} has no weight on any bone")
    off = np.abs(s - 1.0)
    if normalise:
        W = W / s[:, None]
    elif (off > sum_tol).any():
        r = int(np.argmax(off))
        raise InputError(f"{name}: row {r} sums to {s[r]:.6g}, not 1 (tolerance {sum_tol:g}; pass normalise=True)")
    return W


def read_model(
    mesh: str | os.PathLike,
    skeleton: str | os.PathLike | None = None,
    weights: str | os.PathLike | None = None,
    *,
    defects: Defects = "refuse",
    normalise_weights: bool = False,
    weight_rows: slice | None = None,
) -> Model:
    """Read a mesh with an optional TGF skeleton and DMAT weights into a :class:`Model`.

    ``weight_rows`` selects rows of the weight file, for files that also carry
    interior (tetrahedral) vertices after the surface ones.
    """
    V, F = read_mesh(mesh, defects=defects)
    model = Model(V=V, F=F, name=Path(mesh).stem)
    if skeleton is not None:
        model.C, model.BE = read_tgf(skeleton)
        model.bone_names = [f"bone{k}" for k in range(len(model.BE))]
    if weights is not None:
        if defects == "clean":
            # Cleaning renumbers vertices; weight rows would no longer match.
            raise InputError(f"{weights}: weights cannot be matched to a cleaned mesh; fix {mesh} instead")
        W = read_dmat(weights)
        if weight_rows is not None:
            W = W[weight_rows]
        model.W = check_weights(
            W, len(V), model.n_bones if skeleton is not None else None,
            name=str(weights), normalise=normalise_weights,
        )
    return model
