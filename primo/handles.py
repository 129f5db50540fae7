"""Free handles: regions of a mesh moved by keyframes, with no skeleton.

A handle is a *region* -- vertex indices, a sphere, a box or a vertex-group
file -- and a *motion* per keyframe: the rigid map ``x -> R (x - p) + p + u``
with ``p`` the handle's pivot (its region's centre unless given). The scene
gives the translation either as absolute ``targets`` (where the pivot goes,
``u = target - p``) or as ``offsets`` (``u`` itself), and optionally
``rotations`` (degrees, as bone keys). Between keys translations are linear,
rotations slerped; before the first key and after the last the motion holds.
A *fixed* handle keeps its region at rest.

A hard handle (no ``weight``) prescribes the rigid motion of every cell its
region drives (:func:`primo.constraints.rigid_handle_motion`). A soft handle
pulls its region's points (its vertices; the centres of its cells when it
holds no vertex) towards their moved positions with its own weight ``w``: it
adds ``w * mean_q |T(q) - y_q|^2 / h^2`` to the coupling energy, whatever the
number of its points (see :func:`soft_point_weights`).

:func:`check_handle_specs` validates the scene tables (types are checked by
:mod:`primo.scene`); :func:`handles_precompute` binds them to a model and a
cage, and :meth:`HandleSet.frame` gives a frame's constraints.
:func:`region_domains` gives the embedding domains of a model without
skinning weights.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.transform import Slerp

from primo.cage import point_cells
from primo.constraints import cell_translations
from primo.errors import InputError
from primo.models.io import read_dmat
from primo.models.weights import point_segment_distances
from primo.pose import rotations_from_degrees

if TYPE_CHECKING:  # primo.scene imports this module
    from primo.scene import HandleSpec

REGION_KEYS = ("vertices", "centre", "box", "group")
#: A moving bone holds the cells that belong to it within this many cell sizes of its segment
#: (``[cage] handle_radius``; :func:`bone_handle_cells`).
DEFAULT_HANDLE_RADIUS = 1.0
#: An absolute first target farther than this fraction of the model's bounding-box diagonal from the
#: rest position is a jump at frame 0 (offsets written as targets); ``jump = true`` allows it.
JUMP_TOL = 1e-3
#: Largest soft weight: on a bar pulled by one soft handle the solve converged in 4 to 7 Newton
#: iterations up to 1e6 and not in 50 at 1e8 (the soft term swamps the coupling's curvature).
MAX_WEIGHT = 1e6


def _where(name: str, i: int, key: str, table: str = "handles") -> str:
    return f"{name}: [[animation.{table}]] #{i + 1} {key}"


def check_handle_specs(items: Sequence[HandleSpec], name: str) -> None:
    """Check the meaning of ``[[animation.handles]]`` tables (their types are already checked).

    Raises a one-line :class:`InputError` naming the file, the table and the key.
    """
    seen = set()
    for i, h in enumerate(items):
        def bad(key, msg):
            raise InputError(f"{_where(name, i, key)}: {msg}")

        given = [k for k in REGION_KEYS if getattr(h, k) is not None]
        if len(given) != 1:
            bad("region", "give exactly one of vertices, centre (with radius), box or group"
                + (f", got {' and '.join(given)}" if given else ""))
        if (h.centre is None) != (h.radius is None):
            bad("radius" if h.radius is None else "centre", "a sphere needs both centre and radius")
        if h.radius is not None and h.radius <= 0:
            bad("radius", f"must be positive, got {h.radius}")
        if h.box is not None:
            if len(h.box) != 2:
                bad("box", f"must be two corners [[xmin, ymin, zmin], [xmax, ymax, zmax]], got {len(h.box)} points")
            lo, hi = np.asarray(h.box)
            if not (lo < hi).all():
                bad("box", "the first corner must be below the second on every axis")
        if h.vertices is not None and min(h.vertices) < 0:
            bad("vertices", f"vertex indices must be 0 or more, got {min(h.vertices)}")
        if h.group is not None and not Path(h.group).is_file():
            bad("group", f"no such file {h.group}")
        if h.group_id is not None and h.group is None:
            bad("group_id", "only goes with group")
        if h.weight is not None and not 0 < h.weight <= MAX_WEIGHT:
            bad("weight", f"must lie in (0, {MAX_WEIGHT:g}] (leave it out for a hard handle), got {h.weight}")
        moves = [k for k in ("targets", "offsets", "rotations") if getattr(h, k) is not None]
        if h.fixed:
            if moves or h.frames is not None:
                bad("fixed", f"a fixed handle takes no frames, targets, offsets or rotations, got "
                             f"{', '.join(moves or ['frames'])}")
        else:
            if h.frames is None:
                bad("frames", "missing (or say fixed = true)")
            if not moves:
                bad("targets", "give targets (absolute), offsets or rotations (or say fixed = true)")
            if h.targets is not None and h.offsets is not None:
                bad("offsets", "give targets (absolute positions of the pivot) or offsets (from the rest "
                               "position), not both")
            fr = h.frames
            if min(fr) < 0 or any(b <= a for a, b in zip(fr, fr[1:])):
                bad("frames", "must be non-negative and strictly increasing")
            for k in moves:
                if len(getattr(h, k)) != len(fr):
                    bad(k, f"{len(fr)} frames but {len(getattr(h, k))} {k}")
        if h.jump and h.targets is None:
            bad("jump", "only goes with targets")
        try:
            rotations_from_degrees(np.zeros(3), h.rotation_mode)
        except InputError as exc:
            bad("rotation_mode", str(exc))
        label = f"handle{i + 1}" if h.name is None else h.name  # primo.scene names the unnamed so
        if label in seen:
            bad("name", f"{label!r} is used twice")
        seen.add(label)


def bone_handle_cells(anchors: np.ndarray, h: float, C: np.ndarray, BE: np.ndarray, parents: np.ndarray,
                      driving: np.ndarray, fixed, radius: float, bone_names: list[str], where: str,
                      vertex_cells: np.ndarray | None = None, vertex_bones: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The cells each driving bone holds, and which bone holds each.

    A cell belongs to the bone nearest to it (its anchor: the cell centre, or its
    piece's centroid in a split voxel), except that a bone with a parent never
    claims cells behind its root joint (whose closest point on the bone is the
    root, on the side away from the bone): a finger's base bone does not reach
    back into the palm, nor an arm into the chest, and those cells fall to the
    next nearest bone. A cell whose surface holds the vertices of two limbs
    (bones neither of which descends from the other: the web between two
    fingers, a crotch) belongs to their common ancestor (the palm, the pelvis),
    so that bending one limb does not carry its neighbour through the flesh
    they share (with none, to the nearest of their chains' roots: limbs fanning
    out of one joint). A *fixed* bone holds every cell that belongs to it, so
    that what the scene calls fixed does not move; any other driving bone holds
    the cells that belong to it within ``radius`` cell sizes of its segment,
    leaving the flesh near its joints free for the solve. A short bone with no
    cell in reach still holds its nearest cells (within half a cell of the
    closest), so that every driving bone holds something.

    Parameters
    ----------
    anchors : (n, 3) cell positions (:attr:`primo.cage.Cage.anchors`)
    h : float, the cell size
    C : (j, 3) joints;  BE : (b, 2) bones as joint index pairs (root, tip)
    parents : (b,) parent bone of each bone, -1 for a root
    driving : (d,) the bones with a prescribed motion (keyed, their followers, fixed)
    fixed : sequence of int, the driving bones held at rest
    radius : float, reach of a moving bone in cell sizes
    bone_names : list of str, for messages;  where : str, the scene key for messages
    vertex_cells : (m,) int, optional, the cell of each surface vertex (:attr:`primo.cage.Cage.vertex_cells`)
    vertex_bones : (m,) int, optional, the bone each vertex follows most (``W.argmax(axis=1)``)

    Returns
    -------
    cells : (k,) int, the handle cells, ascending
    bone : (k,) int, the bone holding each

    Examples
    --------
    >>> C = np.array([[0.0, 0, 0], [0, 1, 0], [0.5, 0.5, 0], [1.5, 0.5, 0]])
    >>> BE = np.array([[0, 1], [2, 3]])
    >>> A = np.array([[0.25, 0.5, 0], [1.0, 0.5, 0], [2.2, 0.5, 0]])
    >>> bone_handle_cells(A, 0.5, C, BE, np.array([-1, 0]), np.array([0, 1]), [0], 1.0, ["a", "b"], "x")
    (array([0, 1]), array([0, 1]))
    """
    n = len(anchors)
    if BE is None or len(BE) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    A, B = C[BE[:, 0]], C[BE[:, 1]]
    D, _ = point_segment_distances(anchors, A, B)
    AB = B - A
    along = ((anchors[:, None, :] - A[None]) * AB[None]).sum(axis=2)  # < 0: behind the root joint
    behind = (along < 0) & (np.asarray(parents) >= 0)[None, :]
    D = np.where(behind, np.inf, D)
    nearest = D.argmin(axis=1)
    d_near = D[np.arange(n), nearest]
    moving = np.setdiff1d(driving, np.asarray(list(fixed), dtype=np.int64))
    if vertex_cells is not None:
        for cell, bones in _shared_cells(vertex_cells, vertex_bones, n, parents):
            lca = _common_ancestor(bones, parents)
            if lca < 0:  # limbs of different trees (roots fanning from one joint): the nearest of their roots
                roots = np.unique([_chain(b, parents)[-1] for b in bones])
                lca = roots[D[cell, roots].argmin()]
            nearest[cell], d_near[cell] = lca, D[cell, lca]
    is_handle = np.isin(nearest, fixed) | ((d_near <= radius * h) & np.isin(nearest, moving))
    for b in moving:
        if is_handle[nearest == b].any():
            continue
        own = np.flatnonzero(nearest == b)
        if len(own) == 0:
            raise InputError(f"{where}: no cell is nearer to bone {bone_names[b]!r} than to any other bone; "
                             f"use smaller cells")
        d = D[own, b]
        is_handle[own[d <= d.min() + 0.5 * h]] = True
    cells = np.flatnonzero(is_handle)
    return cells, nearest[cells]


def _shared_cells(vertex_cells: np.ndarray, vertex_bones: np.ndarray, n_cells: int, parents: np.ndarray):
    """(cell, bones) for every cell whose vertices follow bones of two limbs (neither descends from the other)."""
    pairs = np.unique(np.stack([vertex_cells, vertex_bones], axis=1), axis=0)
    starts = np.flatnonzero(np.r_[True, pairs[1:, 0] != pairs[:-1, 0]])
    for cell, bones in zip(pairs[starts, 0], np.split(pairs[:, 1], starts[1:])):
        if len(bones) > 1 and any(_common_ancestor([a, b], parents) not in (a, b) for a in bones for b in bones):
            yield int(cell), bones


def _chain(b: int, parents: np.ndarray) -> list[int]:
    """``b`` and its ancestors, up to its root."""
    out = []
    while b >= 0:
        out.append(int(b))
        b = parents[b]
    return out


def _common_ancestor(bones, parents: np.ndarray) -> int:
    """The deepest bone that is an ancestor of (or equal to) every bone of ``bones``; -1 if none."""
    common = None
    for b in bones:
        c = _chain(b, parents)
        common = c if common is None else [x for x in common if x in set(c)]
    return common[0] if common else -1


def first_target_jump(rest: np.ndarray, first: np.ndarray, diagonal: float) -> float | None:
    """Distance by which a first absolute target leaves the rest position, None when within tolerance."""
    d = float(np.linalg.norm(np.asarray(first, float) - np.asarray(rest, float)))
    return d if d > JUMP_TOL * diagonal else None


def jump_message(where: str, frame: int, first, rest, d: float) -> str:
    first, rest = np.asarray(first, float), np.asarray(rest, float)
    fmt = lambda p: "[" + ", ".join(f"{x:.6g}" for x in p) + "]"  # noqa: E731
    return (f"{where}: the first target (frame {frame}) {fmt(first)} is {d:.4g} away from the rest position "
            f"{fmt(rest)}, so the region jumps at frame 0; targets are absolute positions: start at the rest "
            f"position, give offsets instead, or say jump = true")


# ----------------------------------------------------------------------------- regions


def read_vertex_group(path: Path, n_vertices: int, group_id: int | None, where: str) -> np.ndarray:
    """Vertex indices of a group file.

    A DMAT with one value per vertex (libigl's selection files): the rows equal to
    ``group_id``, or the nonzero rows of a 0/1 mask when no id is given. Any other
    file: whitespace-separated vertex indices.
    """
    path = Path(path)
    if path.suffix.lower() == ".dmat":
        M = read_dmat(path)
        if M.shape[1] != 1 or M.shape[0] != n_vertices:
            raise InputError(f"{where}: {path.name} has shape {M.shape[0]} x {M.shape[1]}, expected {n_vertices} x 1 "
                             f"(one value per vertex)")
        x = M[:, 0]
        if group_id is None:
            if not np.isin(x, (0.0, 1.0)).all():
                ids = sorted(set(np.unique(x).tolist()) - {-1.0})
                raise InputError(f"{where}: {path.name} holds ids {ids[:6]}; say which with group_id")
            return np.flatnonzero(x == 1.0)
        return np.flatnonzero(x == group_id)
    try:
        vals = np.array(path.read_text().split(), dtype=np.float64)
    except (ValueError, UnicodeDecodeError):
        raise InputError(f"{where}: {path.name} is neither a DMAT nor a list of vertex indices") from None
    if not (np.isfinite(vals).all() and (vals == np.round(vals)).all()):
        raise InputError(f"{where}: {path.name}: vertex indices must be integers")
    return _check_indices(vals.astype(np.int64), n_vertices, where)


def _check_indices(idx: np.ndarray, n_vertices: int, where: str) -> np.ndarray:
    idx = np.unique(np.asarray(idx, dtype=np.int64))
    if idx.size and (idx[0] < 0 or idx[-1] >= n_vertices):
        badv = idx[0] if idx[0] < 0 else idx[-1]
        raise InputError(f"{where}: vertex {badv} out of range (the model has {n_vertices} vertices)")
    return idx


def _cell_positions(cage) -> np.ndarray:
    # a cell that is one piece of a split voxel is placed at its piece's centroid
    return getattr(cage, "anchors", cage.centres)


def _vertex_cells(cage, V: np.ndarray, idx: np.ndarray) -> np.ndarray:
    bound = getattr(cage, "vertex_cells", None)
    if bound is None or len(bound) != len(V):
        return point_cells(cage, V[idx])
    cells = np.asarray(bound)[idx].copy()
    lost = cells < 0
    if lost.any():
        cells[lost] = point_cells(cage, V[idx[lost]])
    return cells


def region_select(spec: HandleSpec, V: np.ndarray, cage, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vertices and cells a handle's region holds, and its centre.

    Vertex regions (``vertices``, ``group``) drive the cells of their vertices. Sphere and box
    regions hold the vertices inside them and drive their cells plus every cell whose centre
    lies inside (so a box around a foot also holds the foot's interior).

    Returns
    -------
    vertices : (k,) int64, cells : (c,) int64, centre : (3,) float64
        The centre is the sphere's or box's centre, or the vertices' centroid.
    """
    X = _cell_positions(cage)
    inside_cells = np.zeros(0, np.int64)
    if spec.vertices is not None:
        vid = _check_indices(spec.vertices, len(V), f"{where} vertices")
    elif spec.group is not None:
        vid = read_vertex_group(spec.group, len(V), spec.group_id, f"{where} group")
    elif spec.centre is not None:
        c = np.asarray(spec.centre, float)
        r = spec.radius
        vid = np.flatnonzero(np.linalg.norm(V - c, axis=1) <= r)
        inside_cells = np.flatnonzero(np.linalg.norm(X - c, axis=1) <= r)
    else:
        lo, hi = np.asarray(spec.box, float)
        vid = np.flatnonzero(((V >= lo) & (V <= hi)).all(axis=1))
        inside_cells = np.flatnonzero(((X >= lo) & (X <= hi)).all(axis=1))
    key = next(k for k in REGION_KEYS if getattr(spec, k) is not None)
    if len(vid) == 0 and len(inside_cells) == 0:
        raise InputError(f"{where} {key}: the region holds no vertex and no cell of the model")
    cells = np.union1d(_vertex_cells(cage, V, vid), inside_cells).astype(np.int64)
    if spec.centre is not None:
        centre = np.asarray(spec.centre, float)
    elif spec.box is not None:
        centre = np.asarray(spec.box, float).mean(axis=0)
    else:
        centre = V[vid].mean(axis=0)
    return vid, cells, centre


# ----------------------------------------------------------------------------- motions


def keyframe_motion(spec: HandleSpec, pivot: np.ndarray, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame rigid motion of a handle about ``pivot``: ``x -> R (x - pivot) + pivot + u``.

    Returns
    -------
    R : (n_frames, 3, 3), u : (n_frames, 3)
    """
    R = np.tile(np.eye(3), (n_frames, 1, 1))
    u = np.zeros((n_frames, 3))
    if spec.fixed:
        return R, u
    fr = np.asarray(spec.frames, dtype=np.float64)
    f = np.clip(np.arange(n_frames, dtype=np.float64), fr[0], fr[-1])
    if spec.targets is not None or spec.offsets is not None:
        T = np.asarray(spec.targets if spec.targets is not None else spec.offsets, dtype=np.float64)
        if spec.targets is not None:
            T = T - pivot
        u = np.stack([np.interp(f, fr, T[:, k]) for k in range(3)], axis=1)
    if spec.rotations is not None:
        rot = rotations_from_degrees(np.asarray(spec.rotations), spec.rotation_mode)
        R = np.broadcast_to(rot.as_matrix()[0], (n_frames, 3, 3)).copy() if len(fr) == 1 else \
            Slerp(fr, rot)(f).as_matrix()
    return R, u


@dataclass
class Handle:
    """One handle bound to a model and a cage.

    Attributes
    ----------
    name : str
    vertices : (k,) int64
        The region's vertices.
    cells : (c,) int64
        The cells its region drives.
    pivot : (3,) float64
    R : (frames, 3, 3) float64
    u : (frames, 3) float64
        Motion ``x -> R (x - pivot) + pivot + u`` per frame.
    weight : float or None
        None for a hard handle.
    fixed : bool
    points : (s, 3) float64
        Soft handles: the rest points pulled (empty for hard ones).
    """

    name: str
    vertices: np.ndarray
    cells: np.ndarray
    pivot: np.ndarray
    R: np.ndarray
    u: np.ndarray
    weight: float | None
    fixed: bool
    points: np.ndarray

    def move(self, f: int, X: np.ndarray) -> np.ndarray:
        """Points ``X`` (k, 3) moved by frame ``f``'s motion."""
        return (X - self.pivot) @ self.R[f].T + self.pivot + self.u[f]


@dataclass
class HandleSet:
    """All handles of a scene: hard cells, soft points and their weights, per-frame constraints.

    Attributes
    ----------
    handles : list of Handle
    hard_cells : (k,) int64
        Cells of the hard handles, in handle order.
    soft_points : (s, 3) float64
        Points of the soft handles, in handle order.
    soft_weights : (s,) float64
        Each soft point's handle weight.
    soft_groups : (s,) int64
        Each soft point's handle index (for :func:`soft_point_weights`).
    soft_cells : (s,) int64
        Each soft point's cell (a vertex's own cell).
    """

    handles: list
    hard_cells: np.ndarray
    soft_points: np.ndarray
    soft_weights: np.ndarray
    soft_groups: np.ndarray
    soft_cells: np.ndarray
    cage: object

    def frame(self, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame ``f``: hard cells' rotations (k, 3, 3) and translations (k, 3), soft targets (s, 3)."""
        Rs, ts, ys = [np.zeros((0, 3, 3))], [np.zeros((0, 3))], [np.zeros((0, 3))]
        for h in self.handles:
            if h.weight is None:  # rigid_handle_motion's formula; the arrays were checked once, at precompute
                R = np.repeat(h.R[f][None], len(h.cells), axis=0)
                Rs.append(R)
                ts.append(cell_translations(self.cage.centres[h.cells], R, h.u[f], h.pivot))
            else:
                ys.append(h.move(f, h.points))
        return np.concatenate(Rs), np.concatenate(ts), np.concatenate(ys)


def handles_precompute(specs: Sequence[HandleSpec], V: np.ndarray, cage, n_frames: int, name: str,
                       taken: np.ndarray | None = None) -> HandleSet:
    """Bind validated handle tables to a model's rest vertices ``V`` (m, 3) and its cage.

    Checks what needs the model: vertex indices in range, a region that holds something, two
    hard handles (or a hard handle and a bone, ``taken``) that claim the same cell, and an
    absolute first target away from the rest position (unless ``jump = true``).
    """
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    owner = np.full(cage.n_cells, -1, np.int64)
    if taken is not None:
        owner[np.asarray(taken, np.int64)] = -2
    handles, soft_groups, soft_cells = [], [], []
    for i, s in enumerate(specs):
        where = _where(name, i, "").rstrip()
        vid, cells, centre = region_select(s, V, cage, where)
        pivot = np.asarray(s.pivot, float) if s.pivot is not None else centre
        if s.targets is not None and not s.jump:
            d = first_target_jump(pivot, s.targets[0], diag)
            if d is not None:
                raise InputError(jump_message(f"{where} targets", s.frames[0], s.targets[0], pivot, d))
        R, u = keyframe_motion(s, pivot, n_frames)
        if s.weight is None:
            clash = owner[cells]
            if (clash != -1).any():
                other = int(clash[clash != -1][0])
                who = "a driving bone's cells" if other == -2 else f"hard handle {handles[other].name!r}"
                raise InputError(f"{where} region: {int((clash != -1).sum())} of its cells also belong to {who}; "
                                 f"make the regions disjoint or one of them soft (weight = ...)")
            owner[cells] = i
            pts, pc = np.zeros((0, 3)), np.zeros(0, np.int64)
        else:
            pts = V[vid] if len(vid) else _cell_positions(cage)[cells]
            pc = _vertex_cells(cage, V, vid) if len(vid) else cells
            soft_groups += [i] * len(pts)
        soft_cells.append(pc)
        handles.append(Handle(name=s.name, vertices=vid, cells=cells, pivot=pivot, R=R, u=u,
                              weight=s.weight, fixed=s.fixed, points=pts))
    hard = [h.cells for h in handles if h.weight is None]
    soft = [h.points for h in handles if h.weight is not None]
    w = [np.full(len(h.points), h.weight) for h in handles if h.weight is not None]
    return HandleSet(handles=handles, hard_cells=np.concatenate(hard).astype(np.int64) if hard else np.zeros(0, np.int64),
                     soft_points=np.concatenate(soft) if soft else np.zeros((0, 3)),
                     soft_weights=np.concatenate(w) if w else np.zeros(0),
                     soft_groups=np.asarray(soft_groups, np.int64),
                     soft_cells=np.concatenate(soft_cells).astype(np.int64) if soft_cells else np.zeros(0, np.int64),
                     cage=cage)


def soft_point_weights(weights: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Per-point ``lambda_q`` for :class:`primo.energy.CouplingEnergy` from per-group weights.

    The energy's soft term is ``1 / (s h^2) sum_q lambda_q |r_q|^2`` over all ``s`` soft points;
    ``lambda_q = s w_g / n_g`` (``n_g`` points in q's group g) makes each group's term
    ``w_g * mean_{q in g} |r_q|^2 / h^2``, independent of the other groups and of its own size.

    Parameters
    ----------
    weights : (s,) float
        Each point's group weight ``w_g``.
    groups : (s,) int
        Each point's group.
    """
    weights = np.asarray(weights, dtype=np.float64)
    groups = np.asarray(groups)
    _, inv, counts = np.unique(groups, return_inverse=True, return_counts=True)
    return len(weights) * weights / counts[inv]


# ----------------------------------------------------------------------------- domains

DOMAIN_CHOICES = ("auto", "one", "handles")


def region_domains(cage, vertex_cells: np.ndarray, handles: list[Handle], n_vertices: int) -> np.ndarray:
    """Embedding domains of a model without skinning weights, from its handle regions.

    Every cell takes the handle whose region's cells are nearest through the cage (shortest
    paths along coupled faces, so parts that touch in space but not in the solid stay
    apart); every vertex takes its cell's handle.

    Returns
    -------
    (m, d) float64
        One-hot weights, one column per handle that keeps at least one vertex.
    """
    n = cage.n_cells
    i, j = cage.faces[:, 0], cage.faces[:, 1]
    A = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    seed_label = np.full(n, -1, np.int64)
    for k, h in enumerate(handles):
        seed_label[h.cells[seed_label[h.cells] < 0]] = k
    seeds = np.flatnonzero(seed_label >= 0)
    _, _, src = dijkstra(A, directed=False, indices=seeds, min_only=True, return_predecessors=True)
    cell_label = np.where(src >= 0, seed_label[np.maximum(src, 0)], 0)
    lab = cell_label[np.asarray(vertex_cells)]
    _, lab = np.unique(lab, return_inverse=True)
    W = np.zeros((n_vertices, int(lab.max()) + 1))
    W[np.arange(n_vertices), lab] = 1.0
    return W


def domain_weights(choice: str, V: np.ndarray, cage, regions: HandleSet | None) -> tuple[np.ndarray, str]:
    """One-hot weights (m, d) that give the embedding its domains when a model has no skinning weights.

    ``"one"``: a single domain. ``"handles"``: :func:`region_domains`, one domain per handle
    region (a single domain with fewer than two handles). ``"auto"`` is ``"handles"``: on the
    skeleton-free knight and Armadillo (results/handles, README) it kept the hard handles'
    vertices 1.2 and 1.4 times closer to their motion than one domain and the held vertices as
    still, with much smoother seams on the knight and about the same on the Armadillo.
    Returns the weights and a phrase saying which rule was used.
    """
    if choice not in DOMAIN_CHOICES:
        raise ValueError(f"domains: expected one of {DOMAIN_CHOICES}, got {choice!r}")
    if choice != "one" and regions is not None and len(regions.handles) > 1:
        W = region_domains(cage, _vertex_cells(cage, V, np.arange(len(V))), regions.handles, len(V))
        return W, "one per handle region, split through the cage"
    why = "as the scene asks" if choice == "one" else "fewer than two handles"
    return np.ones((len(V), 1)), f"one domain, {why}"


# ----------------------------------------------------------------------------- bones


def bone_handle_motion(cage, cells: np.ndarray, bones: np.ndarray, R: np.ndarray,
                       t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell motions of bone handle cells for one frame's bone transforms.

    Each bone moves its cells by ``x -> R_b x + t_b``: :func:`primo.constraints.rigid_handle_motion`
    with the origin as pivot, for all bones at once (:func:`primo.constraints.cell_translations`).

    Parameters
    ----------
    cage : Cage
    cells, bones : (k,) int
        From :func:`bone_handle_cells`.
    R : (b, 3, 3) float, t : (b, 3) float
        World transforms of every bone (:func:`primo.pose.forward_kinematics`).

    Returns
    -------
    R : (k, 3, 3) float64, t : (k, 3) float64
        In the cell convention ``T_i(x) = R_i (x - c_i) + c_i + t_i``, in the order of ``cells``.
    """
    hR = R[bones]
    return hR, cell_translations(cage.centres[cells], hR, t[bones], np.zeros(3))


# ----------------------------------------------------------------------------- drags


@dataclass
class Drags:
    """``[[animation.drag]]`` bound to a model and a cage: soft points and their targets per frame.

    Attributes
    ----------
    points : (s, 3) float64
        Rest points pulled.
    targets : (frames, s, 3) float64
        Where each is pulled, per frame (linear between key frames).
    weights : (s,) float64
        Each drag's weight.
    cells : (s,) int64
        The cell of each point.
    """

    points: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    cells: np.ndarray


def drags_precompute(specs: Sequence, V: np.ndarray, cage, n_frames: int, name: str) -> Drags | None:
    """Bind validated drag tables (:class:`primo.scene.DragSpec`) to rest vertices ``V`` (m, 3) and a cage.

    Checks what needs the model: vertex indices in range, an absolute first target at the
    rest point (unless ``jump = true``), a point inside the cage. None when there is no drag.
    """
    if not specs:
        return None
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    pts, tgts = [], []
    for i, d in enumerate(specs):
        if d.vertex is not None:
            if not 0 <= d.vertex < len(V):
                raise InputError(f"{_where(name, i, 'vertex', 'drag')}: {d.vertex} out of range "
                                 f"(the model has {len(V)} vertices)")
            p = V[d.vertex]
        else:
            p = np.asarray(d.point)
        fr = np.asarray(d.frames, dtype=np.float64)
        if d.targets is None:  # offsets from the rest point
            T = p + np.asarray(d.offsets, dtype=np.float64)
        else:  # absolute positions: the first must be the rest point, or the scene says it jumps
            T = np.asarray(d.targets, dtype=np.float64)
            jump = None if d.jump else first_target_jump(p, T[0], diag)
            if jump is not None:
                raise InputError(jump_message(_where(name, i, "targets", "drag"), d.frames[0], T[0], p, jump))
        f = np.arange(n_frames, dtype=np.float64)
        pts.append(p)
        tgts.append(np.stack([np.interp(f, fr, T[:, k]) for k in range(3)], axis=1))
    points = np.asarray(pts)
    cells = point_cells(cage, points, outside="minus_one")  # a drag point outside the cage is an error now, not mid-run
    if (cells < 0).any():
        i = int(np.flatnonzero(cells < 0)[0])
        lo, hi = V.min(axis=0), V.max(axis=0)
        raise InputError(f"{_where(name, i, 'point', 'drag')}: "
                         f"({', '.join(f'{x:.4g}' for x in points[i])}) lies in no cell of the cage, which "
                         f"fills the model (spanning ({', '.join(f'{x:.4g}' for x in lo)})-"
                         f"({', '.join(f'{x:.4g}' for x in hi)})); drag a point inside it, or a vertex")
    return Drags(points=points, targets=np.stack(tgts, axis=1), weights=np.array([d.weight for d in specs]),
                 cells=cells)
