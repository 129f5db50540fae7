"""The per-frame pipeline: pose -> PriMO solve -> surface transfer (centres, embedding, seam smoothing).

:func:`pipeline_precompute` composes the stages once -- the model
(:func:`primo.models.load.load_model`), the cage, the handle cells of the
driving bones and regions (:mod:`primo.handles`), the solver's factorisation
and the surface transfer (:mod:`primo.deformers`) -- and :func:`frames` runs
them, frame after frame, warm-started; :meth:`Pipeline.frame` is one frame.
Both stages are timed separately, every frame.

Driving bones are the keyed ones (with their descendants when
``follow_children``), the fixed ones, and every bone of an animation file;
a handle cell gets its bone's rigid motion (:func:`primo.handles.bone_handle_cells`),
all other cells are free and found by the PriMO solve. Region handles
(``[[animation.handles]]``) add their hard cells after the bones' and their
soft points after the drags'; they need no skeleton.
"""
from __future__ import annotations

import json
import re
import time
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from primo.animation import bone_poses, driving_bones
from primo.cage import Cage, CageWarning, cage_arrays, cage_from_arrays, voxelize
from primo.deformers import RBFDeformer, TrilinearDeformer, deformer_precompute
from primo.errors import InputError
from primo.handles import (Drags, HandleSet, bone_handle_cells, bone_handle_motion, domain_weights, drags_precompute,
                           handles_precompute, soft_point_weights)
from primo.limits import MAX_CELLS
from primo.linalg import available_backends
from primo.models.cache import array_digest, cached_arrays
from primo.models.characters import bone_parents
from primo.models.load import load_model
from primo.models.model import Model
from primo.pose import topological_order
from primo.scene import Scene
from primo.solver import PrimoSolver, extrapolate

__all__ = ["FrameResult", "Pipeline", "pipeline_precompute", "frames"]


@dataclass
class FrameResult:
    """One solved frame.

    Attributes
    ----------
    frame : int
    V : (m, 3) deformed surface
    primo_ms : float
        The volumetric solve (handle motions in, cell motions out).
    embed_ms : float
        The surface transfer: centres from the cage, the embedding and the seam smoothing.
    stages_ms : dict
        Finer timings: ``pose``, ``solve``, ``centres``, ``interpolate``, ``smooth``.
    iterations : int
    energy : float
    stop_reason : str
        See :data:`primo.solver.STOP_REASONS`.
    R, t : (n, 3, 3), (n, 3)
        The cells' motions.
    converged : bool
        The solve met a first-order criterion (:attr:`primo.solver.PrimoResult.converged`).
    """

    V: np.ndarray
    primo_ms: float
    embed_ms: float
    stages_ms: dict
    iterations: int
    energy: float
    stop_reason: str
    R: np.ndarray = field(repr=False, default=None)
    t: np.ndarray = field(repr=False, default=None)
    converged: bool = False
    frame: int = -1


@dataclass
class Pipeline:
    """Everything a frame reuses; see :func:`pipeline_precompute`.

    Attributes
    ----------
    driving_bones, keyed_bones, fixed_bones : (d,) int64
        The bones that drive the cage; those keyed and those held fixed by the scene.
    handle_cells, handle_bone : (k,) int64
        The driving bones' cells and the bone of each (:func:`primo.handles.bone_handle_cells`).
    pose_R, pose_t : (frames, b, 3, 3), (frames, b, 3)
        Every bone's world transform per frame (the editor rewrites them).
    drags : primo.handles.Drags or None
        ``[[animation.drag]]``; ``drags.targets`` (frames, s, 3) per frame (the editor rewrites them).
    regions : primo.handles.HandleSet or None
        ``[[animation.handles]]``.
    deformer : RBFDeformer or TrilinearDeformer
        The surface transfer (:mod:`primo.deformers`).
    """

    scene: Scene
    model: Model
    parents: np.ndarray
    cage: Cage
    driving_bones: np.ndarray
    keyed_bones: np.ndarray
    fixed_bones: np.ndarray
    handle_cells: np.ndarray
    handle_bone: np.ndarray
    solver: PrimoSolver | None
    pose_R: np.ndarray
    pose_t: np.ndarray
    drags: Drags | None
    regions: HandleSet | None
    deformer: RBFDeformer | TrilinearDeformer
    setup_ms: dict
    _state: object = field(default=None, repr=False)
    _history: list = field(default_factory=list, repr=False)  # [(frame, PrimoResult)], the last two solves

    @property
    def centres(self):
        """The RBF centres (:class:`embedding.sampling.SurfaceSamples`), None for the trilinear cage."""
        return self.deformer.centres

    @property
    def centre_cells(self) -> np.ndarray | None:
        return self.deformer.centre_cells

    @property
    def embedding(self):
        """The deformer's embedding: :class:`embedding.rbf.RBFEmbedding` or :class:`primo.cage.TrilinearEmbedding`."""
        return self.deformer.embedding

    @property
    def soft_targets(self) -> np.ndarray | None:
        """The drags' targets (frames, s, 3), None without drags."""
        return None if self.drags is None else self.drags.targets

    @property
    def n_hard_cells(self) -> int:
        """Cells with a prescribed motion: the driving bones' and the hard handles'."""
        return len(self.handle_cells) + (0 if self.regions is None else len(self.regions.hard_cells))

    @property
    def n_frames(self) -> int:
        return int(self.pose_R.shape[0])

    def reset(self) -> None:
        """Forget the warm start, so that the next frame starts from the rest state."""
        self._state = None
        self._history = []

    @property
    def state(self):
        """The last solve (:class:`primo.solver.PrimoResult`): the next frame's warm start; None before any."""
        return self._state

    def start_from(self, state) -> None:
        """Start the next solve from ``state`` (a :class:`primo.solver.PrimoResult`, e.g. one extrapolated by
        :func:`primo.solver.extrapolate`) instead of the last solve (an editor's mid-drag warm start)."""
        self._state = state

    def frame(self, f: int) -> FrameResult:
        """Solve frame ``f`` warm-started from the previous call (extrapolated from the last two when
        they were frames ``f - 2`` and ``f - 1``: constant angular and linear velocity per cell)."""
        c = self.scene.cage
        t0 = time.perf_counter()
        hR, ht = bone_handle_motion(self.cage, self.handle_cells, self.handle_bone, self.pose_R[f], self.pose_t[f])
        soft = None if self.drags is None else self.drags.targets[f]
        if self.regions is not None:  # region handles come after the bones' cells and the drags
            rR, rt, ry = self.regions.frame(f)
            hR, ht = np.concatenate([hR, rR]), np.concatenate([ht, rt])
            soft = ry if soft is None else np.concatenate([soft, ry])
        t1 = time.perf_counter()
        h = self._history
        init = self._state
        if len(h) == 2 and h[0][0] == f - 2 and h[1][0] == f - 1 and init is h[1][1]:
            init = extrapolate(h[1][1], h[0][1])
        res = self.solver.solve(hR, ht, soft, init, method="lbfgs" if c.solver == "lbfgs" else "gn",
                                rel_tol=c.tolerance, max_iter=c.max_iterations)
        t2 = time.perf_counter()
        self._state = res
        self._history = (h + [(f, res)])[-2:]
        out = self.deformer.deform(res.R, res.t)
        t3 = time.perf_counter()
        stages = {"pose": (t1 - t0) * 1e3, "solve": (t2 - t1) * 1e3, **out.stages_ms}
        return FrameResult(V=out.V, primo_ms=(t2 - t0) * 1e3, embed_ms=(t3 - t2) * 1e3, stages_ms=stages,
                           iterations=int(res.iterations), energy=float(res.energy),
                           stop_reason=str(res.stop_reason), R=res.R, t=res.t,
                           converged=bool(res.converged), frame=int(f))


def frames(pipe: Pipeline, which: Iterable[int] | None = None) -> Iterator[FrameResult]:
    """Solve frames ``which`` (default: all, in order), each warm-started from the one before.

    Raises
    ------
    FloatingPointError
        A frame's surface has NaN or infinite coordinates.
    """
    for f in range(pipe.n_frames) if which is None else which:
        r = pipe.frame(f)
        if not np.isfinite(r.V).all():
            raise FloatingPointError(f"frame {f}: the deformed surface has NaN or infinite coordinates")
        yield r


def pipeline_precompute(scene: Scene, *, progress: bool = False, solver: bool = True) -> Pipeline:
    """Build everything the frames of ``scene`` reuse.

    Parameters
    ----------
    scene : Scene
        A validated scene (:func:`primo.scene.load_scene`, :meth:`primo.scene.Scene.from_dict`);
        its model may be in memory (:class:`primo.models.model.Model`).
    progress : bool
        Print one line per set-up step.
    solver : bool
        Build the solver (its factorisation). ``False`` (``primo info``)
        leaves ``Pipeline.solver`` None: such a pipeline describes, it cannot run frames.
    """
    say = (lambda msg: print(f"  {msg}", flush=True)) if progress else (lambda msg: None)
    where = f"{scene.source or scene.path}: "
    ms = {}
    t = time.perf_counter()
    model = load_model(scene.model, where=f"{where}[model]")
    ms["model"] = (time.perf_counter() - t) * 1e3
    say(f"model {model.name}: {model.n_vertices} vertices, {model.n_bones} bones ({ms['model']:.0f} ms)")
    parents = bone_parents(model) if model.n_bones else np.zeros(0, np.int64)
    try:
        topological_order(parents)
    except InputError as exc:
        # Joints alone make a tree (checked on reading); built-in bone names
        # add parents of their own (left_arm -> torso), which may close a loop.
        raise InputError(f"{where}[model] bone_names: {exc}; these names imply parents "
                         f"(e.g. left_arm -> torso) that contradict the skeleton's joints") from None
    driving, keyed, fixed = driving_bones(scene.animation, model, parents, where)

    c = scene.cage
    t = time.perf_counter()
    cage = _build_cage(scene, model)
    ms["cage"] = (time.perf_counter() - t) * 1e3
    rep = cage.report
    say(f"cage: {cage.n_cells} cells of size {cage.h:.4g}, {cage.n_faces} coupled faces, {rep.get('split_voxels', 0)} "
        f"voxels split into {rep.get('pieces_in_split_voxels', 0)} pieces ({ms['cage']:.0f} ms)")
    # Handle cells: which cells each driving bone holds (a split voxel's piece sits at its centroid).
    handle_cells, handle_bone = bone_handle_cells(
        cage.anchors, cage.h, model.C, model.BE, parents, driving, fixed, c.handle_radius,
        model.bone_names, f"{where}[cage] cells", vertex_cells=cage.vertex_cells,
        vertex_bones=None if model.W is None else model.W.argmax(axis=1))

    a = scene.animation
    pose_R, pose_t = bone_poses(scene.animation, model, parents, keyed, where)
    n_frames = pose_R.shape[0]
    drags = drags_precompute(a.drag, model.V, cage, n_frames, where[:-2])
    regions = None
    if a.handles:
        regions = handles_precompute(a.handles, model.V, cage, n_frames, where[:-2], taken=handle_cells)
        say("handles: " + ", ".join(f"{h.name} ({len(h.cells)} cells, {'hard' if h.weight is None else f'weight {h.weight:g}'})"
                                    for h in regions.handles))
    # Soft points: the drags', then the soft handles'; each drag and each soft handle is a group whose
    # weight does not depend on its size or the others'.
    nd = 0 if drags is None else len(drags.points)
    soft_points, soft_weight, soft_cells = (None, 1.0, None) if drags is None else (drags.points, drags.weights, drags.cells)
    if regions is not None and len(regions.soft_points):
        w = np.r_[np.broadcast_to(soft_weight, (nd,)), regions.soft_weights]
        soft_weight = soft_point_weights(w, np.r_[np.zeros(nd, np.int64), 1 + regions.soft_groups])
        soft_points = regions.soft_points if drags is None else np.concatenate([soft_points, regions.soft_points])
        soft_cells = regions.soft_cells if drags is None else np.concatenate([soft_cells, regions.soft_cells])
    elif drags is not None:
        soft_weight = soft_point_weights(soft_weight, np.zeros(nd, np.int64))
    hard = handle_cells if regions is None else np.concatenate([handle_cells, regions.hard_cells])
    if model.W is None:  # no skinning weights: the embedding's domains come from the handles
        model.W, why = domain_weights(scene.embedding.domains, model.V, cage, regions)
        say(f"domains: {model.W.shape[1]} ({why})")
    if solver:
        if c.backend != "auto" and c.backend not in available_backends():
            raise InputError(f"{where}[cage] backend: {c.backend!r} is not installed here "
                             f"(available: {', '.join(available_backends())})")
        t = time.perf_counter()
        solver = PrimoSolver(cage, hard, soft_points, soft_weight, backend=c.backend, soft_cells=soft_cells,
                             hessian="gn" if c.solver == "gauss-newton" else "newton")
        ms["solver"] = (time.perf_counter() - t) * 1e3
        say(f"solver: {len(hard)} handle cells on {len(driving)} bones and {0 if regions is None else len(regions.handles)} "
            f"handles, {cage.n_cells - len(hard)} free, back-end {solver.backend} ({ms['solver']:.0f} ms)")
    else:
        solver = None

    e = scene.embedding
    t = time.perf_counter()
    deformer = deformer_precompute(model, cage, e, where=where)
    ms["embedding"] = (time.perf_counter() - t) * 1e3
    say(f"embedding {e.method}: {0 if deformer.centres is None else len(deformer.centres)} centres "
        f"({ms['embedding']:.0f} ms)")
    return Pipeline(scene=scene, model=model, parents=parents, cage=cage, driving_bones=driving, keyed_bones=keyed,
                    fixed_bones=fixed, handle_cells=handle_cells, handle_bone=handle_bone, solver=solver,
                    pose_R=pose_R, pose_t=pose_t, drags=drags, regions=regions, deformer=deformer, setup_ms=ms)


def _build_cage(scene: Scene, model: Model) -> Cage:
    """The voxel cage the scene's ``[cage]`` table asks for; errors speak of cells and cell_size."""
    c = scene.cage
    extent = float(np.ptp(model.V, axis=0).max())
    if c.cell_size:
        key, value = "cell_size", f"{c.cell_size:g}"
        n = extent / c.cell_size
        if not 2 <= n <= MAX_CELLS:
            raise InputError(f"{scene.source or scene.path}: [cage] cell_size: {value} gives {n:.3g} cells along the model's "
                             f"longest axis ({extent:.4g} long); choose it for 2..{MAX_CELLS} cells "
                             f"({extent / MAX_CELLS:.4g}..{extent / 2:.4g})")
    else:
        key, value = "cells", str(c.cells)
    try:
        return _cached_cage(model.V, model.F, **({"h": c.cell_size} if c.cell_size else {"cells_per_axis": c.cells}))
    except ValueError as exc:
        # The cage's own messages name its arguments (h, cells_per_axis, V, F) and
        # options a scene does not have; keep the reason only.
        reason = re.sub(r"\s*\((pass|use) [^)]*\)", "", str(exc).split("\n")[0])
        reason = re.sub(r"^(h|cells_per_axis|V, F|V|F): ", "", reason)
        advice = ("the cage must be one connected piece: if the mesh is in several parts, join them; "
                  "else use smaller cells" if "connected" in reason else "try other cells or cell_size")
        raise InputError(f"{scene.source or scene.path}: [cage] {key} = {value}: cannot build the cage ({reason}); {advice}") from None


def _cached_cage(V: np.ndarray, F: np.ndarray, **size) -> Cage:
    """``voxelize(V, F, **size)``, read from the disk cache when this mesh's cage was built before by
    today's code (the cage is a fifth of the default scene's set-up); its warnings are said either way."""
    def build() -> dict:
        said = []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            cage = voxelize(V, F, **size)
        for w in caught:
            if issubclass(w.category, CageWarning):
                said.append(str(w.message))
            else:  # not the cage's to store: said now, as it came
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return {**cage_arrays(cage), "warnings": np.frombuffer(json.dumps(said).encode(), np.uint8)}

    def check(a: dict) -> None:
        cage_from_arrays({k: v for k, v in a.items() if k != "warnings"})
        if "warnings" not in a or a["warnings"].dtype != np.uint8:
            raise ValueError("warnings missing")

    params = {"mesh": array_digest(V, F), **{k: float(v) for k, v in size.items()}}
    a = cached_arrays("cage", params, ("primo/cage.py", "primo/pieces.py", "embedding/surface.py",
                                      "embedding/_validate.py"), build, check, folder="cages")
    for msg in json.loads(bytes(a.pop("warnings")).decode()):
        warnings.warn(CageWarning(msg), stacklevel=4)
    return cage_from_arrays(a)
