"""The per-frame pipeline: pose -> PriMO solve -> centres -> embedding -> seam smoothing.

:func:`pipeline_precompute` builds, once, everything that a frame reuses (the
model and its weights, the cage, the handle cells of every driving bone, the
solver's factorisation, the centres and the embedding's factors);
:meth:`Pipeline.frame` then only fills in numbers. Both stages are timed
separately, every frame.

How a bone drives the cage: :func:`primo.handles.bone_handle_cells` (a cell
belongs to its nearest bone; fixed bones hold all their cells, moving ones
those within ``handle_radius`` cell sizes). Driving bones are the keyed ones
(with their descendants when ``follow_children``), the fixed ones, and every
bone of an animation file. A handle cell gets its bone's rigid motion; all other cells
are free and found by the PriMO solve. Region handles (``[[animation.handles]]``,
:mod:`primo.handles`) add their hard cells after the bones' and their soft points
after the drags'; they need no skeleton.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from primo.errors import InputError
from primo.models.model import Model
from primo.scene import Scene


@dataclass
class FrameResult:
    """One solved frame.

    Attributes
    ----------
    V : (m, 3) deformed surface
    primo_ms : float
        The volumetric solve (handle motions in, cell motions out).
    embed_ms : float
        Centres from the cage, the embedding and the seam smoothing.
    stages_ms : dict
        Finer timings: ``pose``, ``solve``, ``centres``, ``interpolate``, ``smooth``.
    iterations : int
    energy : float
    stop_reason : str
        See :data:`primo.solver.STOP_REASONS`.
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


# ----------------------------------------------------------------------- the model


def load_scene_model(scene: Scene) -> Model:
    """The scene's model with skeleton and weights (bone heat when the scene gives none)."""
    from primo.models.rig import rigged

    m = scene.model
    if m["character"] is not None:
        from primo.models.catalogue import character_model

        model = character_model(m["character"], m["vertices"])
    else:
        from primo.models.io import check_skeleton, check_weights, read_dmat, read_mesh, read_tgf

        V, F = read_mesh(m["mesh"])
        model = Model(V=V, F=F, name=m["mesh"].stem, source=str(m["mesh"]))
        if m["skeleton"] is not None:
            model.C, model.BE = read_tgf(m["skeleton"])
        elif m["joints"] is None:  # handles only: no skeleton, no weights (primo.handles gives domains)
            return model
        else:
            model.C = np.asarray(m["joints"], dtype=np.float64)
            model.BE = np.asarray(m["bones"], dtype=np.int64)
            check_skeleton(model.C, model.BE, name=f"{scene.path}: [model] joints/bones")
        if m["weights"] is not None:
            W = read_dmat(m["weights"])
            if m["weight_rows"] is not None:
                W = W[: m["weight_rows"]]
            model.W = check_weights(W, len(V), len(model.BE), name=str(m["weights"]),
                                    normalise=m["normalise_weights"])
    if m["bone_names"] is not None:
        if len(m["bone_names"]) != model.n_bones:
            raise InputError(f"{scene.path}: [model] bone_names: {len(m['bone_names'])} names for {model.n_bones} bones")
        model.bone_names = list(m["bone_names"])
    if not model.bone_names:
        model.bone_names = [f"bone{k}" for k in range(model.n_bones)]
    return rigged(model, heat=m["heat"])


def bone_index(model: Model, bone, where: str) -> int:
    """Resolve a bone given by name or index, with a helpful error."""
    if isinstance(bone, int):
        if not 0 <= bone < model.n_bones:
            raise InputError(f"{where}: bone index {bone} out of range (the model has {model.n_bones} bones)")
        return bone
    if bone in model.bone_names:
        return model.bone_names.index(bone)
    import difflib

    close = difflib.get_close_matches(bone, model.bone_names, n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else f" (bones: {', '.join(model.bone_names)})"
    raise InputError(f"{where}: no bone named {bone!r}{hint}")


# ----------------------------------------------------------------------- the pipeline


@dataclass
class Pipeline:
    """Everything a frame reuses; see :func:`pipeline_precompute`."""

    scene: Scene
    model: Model
    parents: np.ndarray
    cage: object
    handle_cells: np.ndarray
    handle_bone: np.ndarray
    solver: object
    pose_R: np.ndarray  # (frames, b, 3, 3)
    pose_t: np.ndarray  # (frames, b, 3)
    soft_targets: np.ndarray | None  # (frames, s, 3)
    centres: object  # embedding.sampling.SurfaceSamples or None (trilinear)
    centre_cells: np.ndarray | None
    embedding: object
    setup_ms: dict
    regions: object = None  # primo.handles.HandleSet of [[animation.handles]], or None
    _state: object = field(default=None, repr=False)
    _history: list = field(default_factory=list, repr=False)  # [(frame, PrimoResult)], the last two solves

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

    def frame(self, f: int) -> FrameResult:
        """Solve frame ``f`` warm-started from the previous call (extrapolated from the last two when
        they were frames ``f - 2`` and ``f - 1``: constant angular and linear velocity per cell)."""
        from primo.cage import rigid_transform_points
        from primo.solver import extrapolate

        c = self.scene.cage
        t0 = time.perf_counter()
        Rb = self.pose_R[f][self.handle_bone]
        tb = self.pose_t[f][self.handle_bone]
        centres = self.cage.centres[self.handle_cells]
        hR = Rb
        ht = np.einsum("kij,kj->ki", Rb, centres) + tb - centres
        soft = None if self.soft_targets is None else self.soft_targets[f]
        if self.regions is not None:  # region handles come after the bones' cells and the drags
            rR, rt, ry = self.regions.frame(f)
            hR, ht = np.concatenate([hR, rR]), np.concatenate([ht, rt])
            soft = ry if soft is None else np.concatenate([soft, ry])
        t1 = time.perf_counter()
        h = self._history
        init = self._state
        if len(h) == 2 and h[0][0] == f - 2 and h[1][0] == f - 1 and init is h[1][1]:
            init = extrapolate(h[1][1], h[0][1])
        res = self.solver.solve(hR, ht, soft, init, method="lbfgs" if c["solver"] == "lbfgs" else "gn",
                                rel_tol=c["tolerance"], max_iter=c["max_iterations"])
        t2 = time.perf_counter()
        self._state = res
        self._history = (h + [(f, res)])[-2:]
        if self.centres is None:  # trilinear cage: vertices follow the grid directly
            V = self.embedding(res.R, res.t)
            t3 = t4 = time.perf_counter()
            stages_embed = {"centres": 0.0, "interpolate": (t4 - t2) * 1e3, "smooth": 0.0}
        else:
            X = rigid_transform_points(self.cage, res.R, res.t, self.centres.C, self.centre_cells)
            t3 = time.perf_counter()
            out = self.embedding.deform(X - self.centres.C)
            V = out.V
            t4 = time.perf_counter()
            stages_embed = {"centres": (t3 - t2) * 1e3, **out.stages_ms}
        stages = {"pose": (t1 - t0) * 1e3, "solve": (t2 - t1) * 1e3, **stages_embed}
        return FrameResult(V=V, primo_ms=(t2 - t0) * 1e3, embed_ms=(t4 - t2) * 1e3, stages_ms=stages,
                           iterations=int(res.iterations), energy=float(res.energy),
                           stop_reason=str(res.stop_reason), R=res.R, t=res.t,
                           converged=bool(res.converged))


def _driving_bones(scene: Scene, model: Model, parents: np.ndarray) -> tuple[np.ndarray, list[int], list[int]]:
    from primo.pose import descendants

    a = scene.animation
    b = model.n_bones
    keyed = [bone_index(model, k["bone"], f"{scene.path}: [[animation.keys]] #{i + 1} bone")
             for i, k in enumerate(a["keys"])]
    fixed = [bone_index(model, x, f"{scene.path}: [animation] fixed") for x in a["fixed"]]
    if a["file"] is not None:
        driving = list(range(b))
    else:
        driving = descendants(parents, keyed) if a["follow_children"] else sorted(set(keyed))
        driving = sorted(set(driving) | set(fixed))
    seen: dict[int, int] = {}
    for i, bone in enumerate(keyed):
        if bone in seen:
            raise InputError(f"{scene.path}: [[animation.keys]] #{i + 1} bone: {model.bone_names[bone]!r} is already "
                             f"keyed by #{seen[bone] + 1}; give all its key frames in one table")
        seen[bone] = i
    both = set(keyed) & set(fixed)
    if both:
        raise InputError(f"{scene.path}: [animation] fixed: bone {model.bone_names[min(both)]!r} is also keyed")
    return np.asarray(driving, dtype=np.int64), keyed, fixed


def _poses(scene: Scene, model: Model, parents: np.ndarray, keyed: list[int]) -> tuple[np.ndarray, np.ndarray]:
    from primo.pose import BoneKeys, forward_kinematics, local_rotations, read_libigl_animation, rotations_from_degrees

    a = scene.animation
    if a["file"] is not None:
        from primo.models.io import read_dmat

        R, t = read_libigl_animation(read_dmat(a["file"]), model.n_bones, name=str(a["file"]))
        sel = np.arange(a["file_start"], R.shape[0], a["file_step"])
        if a["frames"] is not None:
            sel = sel[: a["frames"]]
        if len(sel) == 0:
            raise InputError(f"{scene.path}: [animation] file_start: {a['file_start']} is past the file's {R.shape[0]} frames")
        return R[sel], t[sel]
    keys = []
    for k, bone in zip(a["keys"], keyed):
        rot = rotations_from_degrees(np.asarray(k["rotations"]), k["mode"] or a["rotation_mode"])
        keys.append(BoneKeys(bone=bone, frames=np.asarray(k["frames"]), rotations=rot.as_quat()))
    R_local = local_rotations(keys, model.n_bones, a["frames"])
    R, t = forward_kinematics(model.C, model.BE, parents, R_local)
    tracks = {}
    for i, (k, bone) in enumerate(zip(a["keys"], keyed)):
        if k["translations"] is not None:
            if parents[bone] >= 0:
                raise InputError(f"{scene.path}: [[animation.keys]] #{i + 1} translations: only a root bone moves "
                                 f"(bone {model.bone_names[bone]!r} has parent {model.bone_names[parents[bone]]!r})")
            tracks[bone] = (k["frames"], np.asarray(k["translations"], dtype=np.float64))
    return R, t + root_offsets(parents, a["frames"], tracks)


def root_offsets(parents: np.ndarray, n_frames: int, tracks: dict) -> np.ndarray:
    """Per-frame translation (n_frames, b, 3) of every bone from root bones' translation keys.

    ``tracks`` maps a root bone to ``(frames, translations (k, 3))``: linear between keys, held
    before the first and after the last; a root's translation moves its whole subtree.
    """
    from primo.pose import descendants

    U = np.zeros((n_frames, len(parents), 3))
    f = np.arange(n_frames, dtype=np.float64)
    for bone, (fr, T) in tracks.items():
        fr = np.asarray(fr, dtype=np.float64)
        u = np.stack([np.interp(np.clip(f, fr[0], fr[-1]), fr, T[:, c]) for c in range(3)], axis=1)
        U[:, descendants(parents, [bone])] += u[:, None, :]
    return U


def pipeline_precompute(scene: Scene, *, progress: bool = False, solver: bool = True) -> Pipeline:
    """Build everything the frames of ``scene`` reuse.

    Parameters
    ----------
    scene : Scene
        A validated scene (:func:`primo.scene.load_scene`).
    progress : bool
        Print one line per set-up step.
    solver : bool
        Build the solver (its factorisation). ``False`` (``primo info``)
        leaves ``Pipeline.solver`` None: such a pipeline describes, it cannot run frames.
    """
    from primo.cage import point_cells, surface_point_cells
    from primo.handles import bone_handle_cells, domain_weights, first_target_jump, handles_precompute, jump_message, soft_point_weights
    from primo.models.characters import bone_parents
    from primo.solver import PrimoSolver

    say = (lambda msg: print(f"  {msg}", flush=True)) if progress else (lambda msg: None)
    ms = {}
    t = time.perf_counter()
    model = load_scene_model(scene)
    ms["model"] = (time.perf_counter() - t) * 1e3
    say(f"model {model.name}: {model.n_vertices} vertices, {model.n_bones} bones ({ms['model']:.0f} ms)")
    parents = bone_parents(model) if model.n_bones else np.zeros(0, np.int64)
    try:
        from primo.pose import topological_order

        topological_order(parents)
    except InputError as exc:
        # Joints alone make a tree (checked on reading); built-in bone names
        # add parents of their own (left_arm -> torso), which may close a loop.
        raise InputError(f"{scene.path}: [model] bone_names: {exc}; these names imply parents "
                         f"(e.g. left_arm -> torso) that contradict the skeleton's joints") from None
    driving, keyed, fixed = _driving_bones(scene, model, parents)

    c = scene.cage
    t = time.perf_counter()
    cage = _build_cage(scene, model)
    ms["cage"] = (time.perf_counter() - t) * 1e3
    rep = cage.report
    say(f"cage: {cage.n_cells} cells of size {cage.h:.4g}, {cage.n_faces} coupled faces, {rep.get('split_voxels', 0)} "
        f"voxels split into {rep.get('pieces_in_split_voxels', 0)} pieces ({ms['cage']:.0f} ms)")

    # Handle cells: which cells each driving bone holds (a split voxel's piece sits at its centroid).
    handle_cells, handle_bone = bone_handle_cells(
        cage.anchors, cage.h, model.C, model.BE, parents, driving, fixed, c["handle_radius"],
        model.bone_names, f"{scene.path}: [cage] cells", vertex_cells=cage.vertex_cells,
        vertex_bones=None if model.W is None else model.W.argmax(axis=1))

    # Soft drags: a rest point (or vertex) pulled to targets interpolated between key frames.
    a = scene.animation
    if model.n_bones:
        pose_R, pose_t = _poses(scene, model, parents, keyed)
    else:
        pose_R, pose_t = np.zeros((a["frames"], 0, 3, 3)), np.zeros((a["frames"], 0, 3))
    n_frames = pose_R.shape[0]
    soft_points, soft_targets, soft_weight, soft_cells = None, None, 1.0, None
    if a["drag"]:
        soft_weight = np.array([d["weight"] for d in a["drag"]])
        diag = float(np.linalg.norm(model.V.max(axis=0) - model.V.min(axis=0)))
        pts, tgts = [], []
        for i, d in enumerate(a["drag"]):
            if d["vertex"] is not None:
                if not 0 <= d["vertex"] < model.n_vertices:
                    raise InputError(f"{scene.path}: [[animation.drag]] #{i + 1} vertex: {d['vertex']} out of range "
                                     f"(the model has {model.n_vertices} vertices)")
                p = model.V[d["vertex"]]
            else:
                p = np.asarray(d["point"])
            fr = np.asarray(d["frames"], dtype=np.float64)
            if d["targets"] is None:  # offsets from the rest point
                T = p + np.asarray(d["offsets"], dtype=np.float64)
            else:  # absolute positions: the first must be the rest point, or the scene says it jumps
                T = np.asarray(d["targets"], dtype=np.float64)
                jump = None if d["jump"] else first_target_jump(p, T[0], diag)
                if jump is not None:
                    raise InputError(jump_message(f"{scene.path}: [[animation.drag]] #{i + 1} targets",
                                                  d["frames"][0], T[0], p, jump))
            f = np.arange(n_frames, dtype=np.float64)
            tg = np.stack([np.interp(f, fr, T[:, k]) for k in range(3)], axis=1)
            pts.append(p)
            tgts.append(tg)
        soft_points = np.asarray(pts)
        # A drag point outside the cage is an error now, not mid-run.
        cells = point_cells(cage, soft_points, outside="minus_one")
        if (cells < 0).any():
            i = int(np.flatnonzero(cells < 0)[0])
            lo, hi = model.V.min(axis=0), model.V.max(axis=0)
            raise InputError(f"{scene.path}: [[animation.drag]] #{i + 1} point: "
                             f"({', '.join(f'{x:.4g}' for x in soft_points[i])}) lies in no cell of the cage, which "
                             f"fills the model (spanning ({', '.join(f'{x:.4g}' for x in lo)})-"
                             f"({', '.join(f'{x:.4g}' for x in hi)})); drag a point inside it, or a vertex")
        soft_cells = cells
        soft_targets = np.stack(tgts, axis=1)  # (frames, s, 3)

    regions = None
    if a["handles"]:
        regions = handles_precompute(a["handles"], model.V, cage, n_frames, str(scene.path), taken=handle_cells)
        say("handles: " + ", ".join(f"{h.name} ({len(h.cells)} cells, {'hard' if h.weight is None else f'weight {h.weight:g}'})"
                                    for h in regions.handles))
    if regions is not None and len(regions.soft_points):
        # each drag and each soft handle is a group whose weight does not depend on its size or the others'
        nd = 0 if soft_points is None else len(soft_points)
        w = np.r_[np.broadcast_to(soft_weight, (nd,)), regions.soft_weights]
        soft_weight = soft_point_weights(w, np.r_[np.zeros(nd, np.int64), 1 + regions.soft_groups])
        soft_points = regions.soft_points if soft_points is None else np.concatenate([soft_points, regions.soft_points])
        soft_cells = regions.soft_cells if nd == 0 else np.concatenate([soft_cells, regions.soft_cells])
    elif soft_points is not None:
        soft_weight = soft_point_weights(soft_weight, np.zeros(len(soft_points), np.int64))
    hard = handle_cells if regions is None else np.concatenate([handle_cells, regions.hard_cells])
    if model.W is None:  # no skinning weights: the embedding's domains come from the handles
        model.W, why = domain_weights(scene.embedding["domains"], model.V, cage, regions)
        say(f"domains: {model.W.shape[1]} ({why})")
    if solver:
        if c["backend"] != "auto":
            from primo.linalg import available_backends

            if c["backend"] not in available_backends():
                raise InputError(f"{scene.path}: [cage] backend: {c['backend']!r} is not installed here "
                                 f"(available: {', '.join(available_backends())})")
        t = time.perf_counter()
        solver = PrimoSolver(cage, hard, soft_points, soft_weight, backend=c["backend"], soft_cells=soft_cells,
                             hessian="gn" if c["solver"] == "gauss-newton" else "newton")
        ms["solver"] = (time.perf_counter() - t) * 1e3
        say(f"solver: {len(hard)} handle cells on {len(driving)} bones and {0 if regions is None else len(regions.handles)} "
            f"handles, {cage.n_cells - len(hard)} free, back-end {solver.backend} ({ms['solver']:.0f} ms)")
    else:
        solver = None

    e = scene.embedding
    t = time.perf_counter()
    centres = centre_cells = None
    if e["method"] == "trilinear":
        from primo.cage import TrilinearEmbedding

        emb = TrilinearEmbedding(cage, model.V, cells=cage.vertex_cells)
    else:
        from embedding.sampling import max_poisson_samples

        limit = max_poisson_samples(model.V, model.F)
        if e["centres"] > limit:
            raise InputError(f"{scene.path}: [embedding] centres: {e['centres']} centres on a surface of "
                             f"{model.n_vertices} vertices; at most {limit}")
        if e.get("sampling") == "quota":
            from embedding.domains import MIN_CENTRES
            from embedding.sampling import poisson_disk_quota_centres

            least = MIN_CENTRES if e.get("min_centres") is None else e["min_centres"]
            try:
                centres = poisson_disk_quota_centres(model.V, model.F, model.W, e["centres"], minimum=least,
                                                     seed=e["seed"])
            except ValueError as exc:  # the quotas cannot be met with this many centres
                raise InputError(f"{scene.path}: [embedding] sampling = \"quota\", centres = {e['centres']}, "
                                 f"min_centres = {least}: {str(exc).splitlines()[0]}") from None
        else:
            from embedding.sampling import poisson_disk_centres

            centres = poisson_disk_centres(model.V, model.F, e["centres"], seed=e["seed"])
        centre_cells = surface_point_cells(cage, centres.C, model.F, centres.fid, centres.B)
        try:
            emb = build_embedding(model, centres, e)
        except InputError:
            raise
        except ValueError as exc:
            # The embedding checks its systems (conditioning, affine rank of a
            # domain's centres): with valid arrays, what fails is the choice of
            # sigma and centres.
            factor = "default" if e.get("sigma_factor") is None else f"{e['sigma_factor']:g}"
            raise InputError(f"{scene.path}: [embedding] sigma = {e.get('sigma')!r}, sigma_factor = {factor}, "
                             f"centres = {e['centres']}: {str(exc).splitlines()[0]}") from None
    ms["embedding"] = (time.perf_counter() - t) * 1e3
    say(f"embedding {e['method']}: {0 if centres is None else len(centres)} centres ({ms['embedding']:.0f} ms)")
    return Pipeline(scene=scene, model=model, parents=parents, cage=cage, handle_cells=handle_cells,
                    handle_bone=handle_bone, solver=solver, pose_R=pose_R, pose_t=pose_t,
                    soft_targets=soft_targets, centres=centres, centre_cells=centre_cells, embedding=emb,
                    setup_ms=ms, regions=regions)


def _build_cage(scene: Scene, model: Model):
    """The voxel cage the scene's ``[cage]`` table asks for; errors speak of cells and cell_size."""
    import re

    from primo.cage import voxelize
    from primo.limits import MAX_CELLS

    c = scene.cage
    extent = float(np.ptp(model.V, axis=0).max())
    if c["cell_size"]:
        key, value = "cell_size", f"{c['cell_size']:g}"
        n = extent / c["cell_size"]
        if not 2 <= n <= MAX_CELLS:
            raise InputError(f"{scene.path}: [cage] cell_size: {value} gives {n:.3g} cells along the model's "
                             f"longest axis ({extent:.4g} long); choose it for 2..{MAX_CELLS} cells "
                             f"({extent / MAX_CELLS:.4g}..{extent / 2:.4g})")
    else:
        key, value = "cells", str(c["cells"])
    try:
        if c["cell_size"]:
            return voxelize(model.V, model.F, h=c["cell_size"])
        return voxelize(model.V, model.F, cells_per_axis=c["cells"])
    except ValueError as exc:
        # The cage's own messages name its arguments (h, cells_per_axis, V, F) and
        # options a scene does not have; keep the reason only.
        reason = re.sub(r"\s*\((pass|use) [^)]*\)", "", str(exc).split("\n")[0])
        reason = re.sub(r"^(h|cells_per_axis|V, F|V|F): ", "", reason)
        advice = ("the cage must be one connected piece: if the mesh is in several parts, join them; "
                  "else use smaller cells" if "connected" in reason else "try other cells or cell_size")
        raise InputError(f"{scene.path}: [cage] {key} = {value}: cannot build the cage ({reason}); {advice}") from None


def build_embedding(model: Model, centres, e: dict):
    """The embedding that a scene's ``[embedding]`` table asks for, on ``model``'s rest surface."""
    from embedding.rbf import multi_domain_rbf_precompute

    smooth = e["smoothing"] if e["smoothing_iterations"] > 0 else None
    # sigma rule and factor, least centres: the library's defaults unless the scene names them
    sigma = e.get("sigma", "spacing")
    if e.get("loo_sigma"):
        sigma = "loo"
    common = dict(smoothing_iterations=e["smoothing_iterations"], smooth=smooth)
    if e.get("sigma_factor") is not None:
        common["sigma_factor"] = e["sigma_factor"]
    if e["method"] == "multi":
        extra = {} if e.get("min_centres") is None else {"min_centres": e["min_centres"]}
        return multi_domain_rbf_precompute(model.V, model.F, model.W, centres.C, centres.fid, centres.B,
                                           sigma=sigma, band=e["band"], centre_bone=getattr(centres, "bone", None),
                                           bone_names=list(model.bone_names) if len(model.bone_names) == model.W.shape[1] else None,
                                           **extra, **common)
    if sigma == "loo":
        raise InputError("[embedding] sigma: 'loo' is for method = 'multi' only")
    # The single-RBF baselines have no domains; they smooth the same seam band
    # as the multi-domain method would, so that the comparison is like for like.
    from embedding.domains import seam_band

    band_mask = seam_band(model.F, model.W, e["band"])
    # the local linear parts of displacement smoothing, fitted per domain (merged as the multi-domain method would)
    from embedding.domains import partition_domains

    part = partition_domains(model.V, model.F, model.W, centres.C, centres.fid, centres.B, rings=0,
                             centre_bone=getattr(centres, "bone", None),
                             **({} if e.get("min_centres") is None else {"min_centres": e["min_centres"]}))
    common["groups"] = (part.vertex_domain, part.centre_domain)
    if e["method"] == "single":
        from embedding.baselines import single_rbf_precompute

        return single_rbf_precompute(model.V, centres.C, F=model.F, band_mask=band_mask, sigma=sigma, **common)
    from embedding.baselines import geodesic_rbf_precompute

    return geodesic_rbf_precompute(model.V, model.F, centres.C, centres.fid, centres.B, band_mask=band_mask, sigma=sigma,
                                   geodesics=e.get("geodesics", "heat"), progress=True, **common)
