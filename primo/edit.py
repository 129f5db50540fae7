"""``primo edit SCENE``: drag handles in the browser, PriMO and the embedding follow.

Two layers:

* :class:`EditSession` -- the editing state on top of a
  :class:`~primo.pipeline.Pipeline` (no server): keyframed local bone
  rotations and drag targets, re-posing, the warm-started solve of the
  current frame, and writing the edit back as a scene file.
* :class:`Editor` -- the viser page: the deformed surface coloured by domain
  (smooth borders), cage / RBF centres / skeleton toggles, one rotation
  gizmo per driven bone and one move gizmo per drag handle, a frame slider
  with play/pause, the timings of the last update and a "Save" button.

Gizmo updates from the page are coalesced: the callbacks only record the
latest state of each gizmo; one worker thread applies whatever is newest
and solves once, so rapid drags never queue up.
"""
from __future__ import annotations

import contextlib
import math
import os
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from primo.animation import bone_index, root_offsets
from primo.errors import InputError
from primo.handles import keyframe_motion
from primo.models.io import read_mesh, read_tgf
from primo.output import OutputError, atomic_write_text
from primo.pipeline import FrameResult, Pipeline, frames, pipeline_precompute
from primo.pose import BoneKeys, forward_kinematics, local_rotations, rotations_from_degrees
from primo.render import _palette, cage_lines, split_label_borders
from primo.run import frame_threads, posed_skeleton, vertex_domains
from primo.scene import SCHEMA, HandleSpec, Scene, load_scene, scene_from_dict
from primo.solver import extrapolate

UP_AXES = ("+x", "+y", "+z", "-x", "-y", "-z")


@dataclass
class UpdateStats:
    """What the last update cost, server side."""

    primo_ms: float
    embed_ms: float
    total_ms: float
    iterations: int
    stop_reason: str


class EditSession:
    """Editable state of a scene: keyframes in, the current frame's surface out.

    Parameters
    ----------
    scene : Scene
        A validated scene.
    raw : dict, optional
        The scene file's TOML tables (with any overrides), the base that
        :meth:`save` edits; read from ``scene.path`` when omitted.
    pipe : Pipeline, optional
        An already built pipeline of ``scene``.
    """

    def __init__(self, scene: Scene, raw: dict | None = None, pipe: Pipeline | None = None, *,
                 source: str | None = None):
        self.scene = scene
        self.source = source  # what Save's header says the scene came from (default: the scene file)
        self.raw = raw if raw is not None else tomllib.loads(Path(scene.path).read_text())
        self.pipe = pipe if pipe is not None else pipeline_precompute(scene)
        p, m, a = self.pipe, self.pipe.model, scene.animation
        self.n_frames = p.n_frames
        self.file_animation = a.file is not None
        driving, keyed, fixed = (p.driving_bones.tolist(), p.keyed_bones.tolist(), p.fixed_bones.tolist())
        # Keys: bone -> {frame: local rotation (3, 3)}, as the scene gives them.
        self.keys: dict[int, dict[int, np.ndarray]] = {}
        # Root bones also move: bone -> {frame: translation (3,) of the root joint}.
        self.tkeys: dict[int, dict[int, np.ndarray]] = {}
        for k, b in zip(a.keys, keyed):
            rot = rotations_from_degrees(np.asarray(k.rotations), k.mode or a.rotation_mode).as_matrix()
            self.keys.setdefault(b, {}).update({int(f): r for f, r in zip(k.frames, rot)})
            if k.translations is not None:
                self.tkeys[b] = {int(f): np.asarray(u, dtype=np.float64) for f, u in zip(k.frames, k.translations)}
        self.editable_bones = [] if self.file_animation else [int(b) for b in driving if b not in set(fixed)]
        self.movable_bones = [b for b in self.editable_bones if p.parents[b] < 0]  # roots: they also translate
        # absolute targets at the keys (a drag may give offsets): the pipeline's interpolation hits them exactly
        last = self.pipe.soft_targets.shape[0] - 1 if a.drag else 0
        self.drag_keys: list[dict[int, np.ndarray]] = [
            {int(f): self.pipe.soft_targets[min(int(f), last), i].copy() for f in d.frames} for i, d in enumerate(a.drag)]
        # Region handles ([[animation.handles]]): keys frame -> (R (3, 3), u (3,)) of the motion
        # x -> R (x - pivot) + pivot + u, as the scene gives them; the fixed ones have no gizmo.
        self.regions = list(p.regions.handles) if p.regions is not None else []
        self.handle_keys: list[dict[int, tuple[np.ndarray, np.ndarray]]] = []
        for h, spec in zip(self.regions, a.handles):
            fr = [] if spec.fixed or not spec.frames else [min(int(f), self.n_frames - 1) for f in spec.frames]
            self.handle_keys.append({f: (h.R[f].copy(), h.u[f].copy()) for f in fr})
        self.editable_handles = [i for i, h in enumerate(self.regions) if not h.fixed]
        self.frame = 0
        self.edited = False
        self.last: FrameResult | None = None
        self.last_stats: UpdateStats | None = None
        self._held = None
        # The last two solves of an ongoing drag (same frame, handles moved in between): the next
        # solve starts from their extrapolation, as the batch run does between frames.
        self._drag: list = []
        self.extrapolate_drags = True  # (False: every solve starts from the last one; for the benchmark's A/B)
        self._moved: set = set()  # what the edits since the last solve moved
        if not self.file_animation and m.n_bones:  # (a mesh moved by handles only has no bones)
            self._R_local = np.tile(np.eye(3), (self.n_frames, m.n_bones, 1, 1))
            self._repose()

    # ------------------------------------------------------------------ poses
    def _repose(self) -> None:
        """Local rotations of every frame from the keys, then world transforms (forward kinematics)."""
        m = self.pipe.model
        keys = [BoneKeys(bone=b, frames=np.array(sorted(k)), rotations=Rotation.from_matrix(
            np.stack([k[f] for f in sorted(k)])).as_quat()) for b, k in self.keys.items() if k]
        self._R_local = local_rotations(keys, m.n_bones, self.n_frames)
        R, t = forward_kinematics(m.C, m.BE, self.pipe.parents, self._R_local)
        self.pipe.pose_R[...] = R
        self.pipe.pose_t[...] = t + self._root_offsets()

    def _root_offsets(self) -> np.ndarray:
        tracks = {b: (sorted(k), np.stack([k[f] for f in sorted(k)])) for b, k in self.tkeys.items() if k}
        return root_offsets(self.pipe.parents, self.n_frames, tracks)

    def bone_pose(self, b: int, f: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World rotation (3, 3) of bone ``b`` at frame ``f`` and the posed position of its root joint."""
        f = self.frame if f is None else f
        R, t = self.pipe.pose_R[f, b].copy(), self.pipe.pose_t[f, b]
        return R, R @ self.pipe.model.C[self.pipe.model.BE[b, 0]] + t

    def set_bone_rotation(self, b: int, R_world: np.ndarray, position: np.ndarray | None = None) -> None:
        """Turn bone ``b`` to world rotation ``R_world`` at the current frame: a key of its local rotation.

        ``position``: where a root bone's root joint goes (a key of its translation); ignored for the
        other bones, whose joints follow their parents.
        """
        if b not in self.editable_bones:
            raise InputError(f"bone {self.pipe.model.bone_names[b]!r} is not editable "
                             f"(editable: {', '.join(self.pipe.model.bone_names[i] for i in self.editable_bones)})")
        par = self.pipe.parents[b]
        Rp = np.eye(3) if par < 0 else self.pipe.pose_R[self.frame, par]
        local = Rp.T @ np.asarray(R_world, dtype=np.float64)
        # Re-orthonormalise (a gizmo's quaternion arrives in float32).
        local = Rotation.from_matrix(local).as_matrix()
        k = self.keys.setdefault(b, {})
        if not k and self.frame != 0:
            k[0] = np.eye(3)  # a bone keyed for the first time starts at rest
        k[self.frame] = local
        if position is not None and b in self.movable_bones:
            u = np.asarray(position, dtype=np.float64).reshape(3) - self.pipe.model.C[self.pipe.model.BE[b, 0]]
            tk = self.tkeys.setdefault(b, {})
            if not tk and self.frame != 0 and np.abs(u).max() > 0:
                tk[0] = np.zeros(3)  # a root moved for the first time starts at rest
            if tk or np.abs(u).max() > 0:
                tk[self.frame] = u
        self.edited = True
        self._moved.add(("bone", b))
        self._repose()

    def set_drag_target(self, i: int, target: np.ndarray) -> None:
        """Move drag handle ``i``'s target at the current frame (a key of that drag)."""
        if not 0 <= i < len(self.drag_keys):
            raise InputError(f"drag handle {i} does not exist (the scene has {len(self.drag_keys)})")
        self.drag_keys[i][self.frame] = np.asarray(target, dtype=np.float64).reshape(3)
        fr = np.arange(self.n_frames, dtype=np.float64)
        kf = sorted(self.drag_keys[i])
        T = np.stack([self.drag_keys[i][f] for f in kf])
        self.pipe.soft_targets[:, i] = np.stack([np.interp(fr, kf, T[:, c]) for c in range(3)], axis=1)
        self.edited = True
        self._moved.add(("drag", i))

    def drag_target(self, i: int) -> np.ndarray:
        return self.pipe.soft_targets[self.frame, i]

    def handle_pose(self, i: int, f: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Rotation (3, 3) of region handle ``i`` at frame ``f`` and where its pivot is then."""
        f = self.frame if f is None else f
        h = self.regions[i]
        return h.R[f].copy(), h.pivot + h.u[f]

    def set_handle_pose(self, i: int, R: np.ndarray, position: np.ndarray) -> None:
        """Turn region handle ``i`` to rotation ``R`` and move its pivot to ``position`` at the current frame (a key)."""
        if i not in self.editable_handles:
            names = ", ".join(self.regions[k].name for k in self.editable_handles) or "none"
            raise InputError(f"handle {i} is not editable (editable: {names})")
        h = self.regions[i]
        k = self.handle_keys[i]
        if not k and self.frame != 0:
            k[0] = (np.eye(3), np.zeros(3))  # a handle keyed for the first time starts at rest
        R = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_matrix()  # a gizmo's float32 quaternion
        k[self.frame] = (R, np.asarray(position, dtype=np.float64).reshape(3) - h.pivot)
        h.R[...], h.u[...] = keyframe_motion(self._handle_spec(i), h.pivot, self.n_frames)
        self.edited = True
        self._moved.add(("handle", i))

    def _handle_spec(self, i: int) -> HandleSpec:
        """Handle ``i``'s keys as the motion keys of a ``[[animation.handles]]`` table."""
        k = self.handle_keys[i]
        fr = sorted(k)
        return HandleSpec(frames=tuple(fr), offsets=tuple(tuple(float(x) for x in k[f][1]) for f in fr),
                          rotations=tuple(tuple(float(x) for x in np.rad2deg(Rotation.from_matrix(k[f][0]).as_rotvec()))
                                          for f in fr))

    # ------------------------------------------------------------------ solving
    def solve(self, f: int | None = None) -> FrameResult:
        """Solve frame ``f`` (default: the current one), warm-started from the current state."""
        if f is not None:
            if not 0 <= f < self.n_frames:
                raise InputError(f"frame {f} out of range 0..{self.n_frames - 1}")
            self.frame = int(f)
        t0 = time.perf_counter()
        moved = (self.frame, frozenset(self._moved)) if self._moved else None
        self._moved = set()
        d = self._drag
        if moved is None or not d or d[-1][0] != moved or not self.extrapolate_drags:
            d.clear()  # a new drag, another frame or a plain re-solve: the pipeline's own warm start
        elif len(d) == 2:
            # Mid-drag, the handles keep moving the way they moved between the last two solves:
            # start from the extrapolation of those (about one Newton iteration fewer per update).
            # (the same handles moved at the same frame three times).
            self.pipe.start_from(extrapolate(d[1][1], d[0][1]))
        # Entering a thread limit costs milliseconds (threadpoolctl scans the loaded libraries):
        # the editor holds one for its lifetime instead (hold_thread_limit).
        with contextlib.nullcontext() if self._held is not None else frame_threads(self.scene):
            r = next(frames(self.pipe, [self.frame]))
        if moved is not None:
            d.append((moved, self.pipe.state))
            del d[:-2]
        self.last = r
        self.last_stats = UpdateStats(r.primo_ms, r.embed_ms, (time.perf_counter() - t0) * 1e3, r.iterations,
                                      r.stop_reason)
        return r

    def hold_thread_limit(self, hold: bool = True) -> None:
        """Keep ``[scene] threads`` as the BLAS thread limit until released (for many quick solves)."""
        if hold and self._held is None:
            self._held = frame_threads(self.scene)
            self._held.__enter__()
        elif not hold and self._held is not None:
            self._held.__exit__(None, None, None)
            self._held = None

    # ------------------------------------------------------------------ saving
    def scene_toml(self, path: Path) -> str:
        """The edited scene as TOML text, for a file at ``path`` (paths made relative to it)."""
        raw = {sec: dict(v) if isinstance(v, dict) else v for sec, v in self.raw.items()}
        sec_of = {sec: getattr(self.scene, sec) for sec in SCHEMA if sec != "scene"}
        here = Path(path).resolve().parent
        for sec, spec in SCHEMA.items():
            for key, (kind, _) in spec.items():
                if kind == "path" and key in raw.get(sec, {}) and getattr(sec_of[sec], key) is not None:
                    raw[sec][key] = os.path.relpath(getattr(sec_of[sec], key), here)
        out = Path(self.scene.output.dir)
        raw.setdefault("scene", {})["name"] = f"{self.scene.name}-edited"
        raw.setdefault("output", {})["dir"] = os.path.relpath(out.with_name(out.name + "-edited"), here)
        anim = raw.setdefault("animation", {})
        anim["frames"] = self.n_frames
        if not self.file_animation and self.pipe.model.n_bones:
            names = self.pipe.model.bone_names
            anim["keys"] = []
            U = self._root_offsets()
            for b, k in sorted(self.keys.items()):
                if not k:
                    continue
                tk = self.tkeys.get(b) or {}
                # A moved root keys both at the union of its frames, each track at its own interpolated
                # value there: slerp and linear tracks split at a point on them stay the same tracks.
                fr = sorted(set(k) | set(tk))
                rot = [k[f] if f in k else self._R_local[f, b] for f in fr]
                key = {"bone": names[b], "frames": fr, "mode": "axis-angle",
                       "rotations": [[float(x) for x in np.rad2deg(Rotation.from_matrix(r).as_rotvec())] for r in rot]}
                if tk:
                    key["translations"] = [[float(x) for x in U[f, b]] for f in fr]
                anim["keys"].append(key)
            if not anim["keys"]:
                anim.pop("keys")
        if self.drag_keys:
            drags = [dict(d) for d in anim.get("drag", [])]
            for d, k in zip(drags, self.drag_keys):
                d["frames"] = sorted(k)
                d["targets"] = [[float(x) for x in k[f]] for f in sorted(k)]  # absolute, as the editor moved them
                d.pop("offsets", None)
            anim["drag"] = drags
        if self.regions:
            tables = [dict(t) for t in anim.get("handles", [])]
            for t, spec, h, i in zip(tables, self.scene.animation.handles, self.regions, range(len(tables))):
                if spec.group is not None:  # a path inside a table: relative to the new file too
                    t["group"] = os.path.relpath(spec.group, here)
                if h.fixed or not self.handle_keys[i]:
                    continue
                keys = self._handle_spec(i)
                t.update({k: getattr(keys, k) for k in ("frames", "offsets", "rotations", "rotation_mode")})
                t.pop("targets", None)  # the keys are offsets now (no jump to check)
                t.pop("jump", None)
            anim["handles"] = tables
        source = self.source or os.path.relpath(self.scene.path, here)
        return SAVE_HEADER + " from " + source + "\n\n" + to_toml(raw)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the edited scene to ``path`` (atomically) and check that it loads."""
        path = check_save_path(path)
        atomic_write_text(path, self.scene_toml(path))
        load_scene(path)  # what was written must be a valid scene
        return path


SAVE_HEADER = "# Written by primo edit"


def check_save_path(path: str | os.PathLike) -> Path:
    """``path`` if "Save" may write there: absent, or a file an earlier Save wrote (never a user's file or a link)."""
    path = Path(path)
    if not os.path.lexists(path):
        return path
    if path.is_symlink() or not path.is_file():
        raise OutputError(f"{path}: is not a regular file; Save writes a scene file there and replaces nothing "
                          "else: give --save another path")
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            first = fh.readline()
    except OSError as exc:
        raise OutputError(f"{path}: cannot read the existing file ({exc.strerror or exc})") from None
    if not first.startswith(SAVE_HEADER):
        raise OutputError(f"{path}: exists and was not written by primo edit; move it or give --save another path")
    return path


# ---------------------------------------------------------------------- TOML
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"cannot write {v} to a scene")
        return repr(v)
    if isinstance(v, (str, Path)):
        s = str(v).replace("\\", "\\\\").replace('"', '\\"')
        return f'"{s}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(doc: dict) -> str:
    """Scene tables (scalars, arrays, arrays of tables one level down) as TOML text."""
    lines = []
    for sec, table in doc.items():
        if not isinstance(table, dict):
            raise TypeError(f"[{sec}] must be a table")
        plain = {k: v for k, v in table.items() if not (isinstance(v, list) and v and isinstance(v[0], dict))}
        lines.append(f"[{sec}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in plain.items()]
        lines.append("")
        for k, v in table.items():
            if k in plain:
                continue
            for item in v:
                lines.append(f"[[{sec}.{k}]]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]
                lines.append("")
    return "\n".join(lines)


def raw_scene(path: str | os.PathLike, overrides: dict | None = None) -> dict:
    """A scene file's tables with ``{"section.key": value}`` overrides applied (unvalidated)."""
    return raw_from(tomllib.loads(Path(path).read_text()), overrides)


def raw_from(raw: dict, overrides: dict | None = None) -> dict:
    """Scene tables with ``{"section.key": value}`` overrides applied (unvalidated; ``raw`` is changed)."""
    for dotted, value in (overrides or {}).items():
        sec, key = dotted.split(".", 1)
        raw.setdefault(sec, {})[key] = value
    return raw


# ---------------------------------------------------------------------- the page
def _rgb255(c) -> tuple[int, int, int]:
    return tuple(int(round(255 * x)) for x in np.clip(c, 0, 1)[:3])


class Editor:
    """The viser page of an :class:`EditSession` (see the module docstring).

    Parameters
    ----------
    session : EditSession
    host, port : where to listen (127.0.0.1 only by default; viser takes the next free port if taken)
    up : the scene's up axis, one of :data:`UP_AXES`
    save_path : where "Save" writes (default ``<scene>_edited.toml`` beside the scene)
    """

    def __init__(self, session: EditSession, *, host: str = "127.0.0.1", port: int = 8080, up: str = "+y",
                 save_path: str | os.PathLike | None = None, verbose: bool = False):
        import viser  # heavy (its web server and client): only when the page is served

        if up not in UP_AXES:
            raise InputError(f"--up: must be one of {', '.join(UP_AXES)}, got {up!r}")
        self.s = session
        p, m = session.pipe, session.pipe.model
        self.save_path = Path(save_path) if save_path else session.scene.path.with_name(
            session.scene.path.stem + "_edited.toml")
        check_save_path(self.save_path)  # a user's file there is refused now, not at the first Save
        self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
        self.server.scene.set_up_direction(up)
        self.url = f"http://{host}:{self.server.get_port()}"

        # Surface pieces by domain, with smooth borders: Vx = S @ V for any pose.
        labels = vertex_domains(p)
        _, Fx, _, fl, self._S = split_label_borders(m.V, m.F, labels, with_map=True)
        pal = _palette(int(labels.max()) + 1)
        self._pieces = []
        for d in np.unique(fl):
            Fd = Fx[fl == d]
            used, local = np.unique(Fd, return_inverse=True)
            self._pieces.append((int(d), used, local.reshape(-1, 3).astype(np.uint32), _rgb255(pal[d])))

        self._lock = threading.Lock()  # the pending control states (held only briefly)
        self._state_lock = threading.Lock()  # the session: solves and saves
        self._pending: dict[str, tuple] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._busy = False
        self.solves = 0  # how many solves the worker ran (coalescing shows as solves < gizmo events)
        self.events = 0
        session.hold_thread_limit()
        self._build_scene()
        self._build_gui()
        self._apply_result(session.solve(0))
        self._worker = threading.Thread(target=self._loop, name="primo-edit-solver", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ scene objects
    def _build_scene(self) -> None:
        p, m, sc = self.s.pipe, self.s.pipe.model, self.server.scene
        V = m.V
        Vx = self._S @ V
        self._mesh_handles = [sc.add_mesh_simple(f"/surface/domain_{d}", Vx[used], F, color=col, side="front")
                              for d, used, F, col in self._pieces]
        size = float(np.linalg.norm(V.max(0) - V.min(0)))
        self._size = size
        centre = (V.max(0) + V.min(0)) / 2
        # Camera in front of the model (it faces -Z), a little above, shifted so that the
        # model sits left of the control panel.
        shift = np.array([-0.22, 0.0, 0.0]) * size
        self.server.initial_camera.position = tuple(centre + shift + np.array([0.0, 0.1, -0.95]) * size)
        self.server.initial_camera.look_at = tuple(centre + shift)
        self._cage = sc.add_line_segments("/cage", cage_lines(p.cage).astype(np.float32), (40, 80, 190),
                                          thickness=1.0, thickness_units="screen", visible=False)
        pts = np.zeros((1, 3)) if p.centres is None else p.centres.C
        self._centres = sc.add_point_cloud("/centres", pts.astype(np.float32), colors=(220, 30, 30),
                                           point_size=0.006 * size, visible=False)
        self._skeleton = sc.add_line_segments("/skeleton", self._bone_segments(), (255, 200, 0),
                                              thickness=3.0, thickness_units="screen", visible=False)
        self._gizmos: dict[str, object] = {}
        gscale = 0.12 * size
        # viser clamps gizmo positions to +-1000 by default: a model's own surroundings instead
        limits = tuple((float(a - 10 * size), float(b + 10 * size)) for a, b in zip(V.min(0), V.max(0)))
        for b in self.s.editable_bones:
            R, pos = self.s.bone_pose(b)
            name = f"/bone/{m.bone_names[b]}"
            root = b in self.s.movable_bones  # a root bone also moves (arrows and planes); the others turn only
            g = sc.add_transform_controls(name, scale=gscale, disable_axes=not root, disable_sliders=True,
                                          translation_limits=limits, depth_test=False, wxyz=_wxyz(R), position=pos)
            g.on_update(self._on_gizmo(("bone", b)))
            self._gizmos[name] = g
        for i in range(len(self.s.drag_keys)):
            name = f"/drag/{i}"
            g = sc.add_transform_controls(name, scale=gscale, disable_rotations=True, depth_test=False,
                                          translation_limits=limits, position=self.s.drag_target(i))
            g.on_update(self._on_gizmo(("drag", i)))
            self._gizmos[name] = g
        for i in self.s.editable_handles:  # a region moves and turns about its pivot: arrows, planes and rings
            R, pos = self.s.handle_pose(i)
            name = f"/handle/{i}"
            g = sc.add_transform_controls(name, scale=gscale, disable_sliders=True, depth_test=False,
                                          translation_limits=limits, wxyz=_wxyz(R), position=pos)
            g.on_update(self._on_gizmo(("handle", i)))
            self._gizmos[name] = g
        # The regions' vertices as dots on the surface: orange where a gizmo moves them, grey where held.
        regs = [(h.vertices, (90, 90, 90) if h.fixed else (255, 140, 0)) for h in self.s.regions if len(h.vertices)]
        self._region_vid = np.concatenate([v for v, _ in regs]) if regs else np.zeros(0, np.int64)
        self._regions = None
        if regs:
            cols = np.concatenate([np.tile(np.array(c, np.uint8), (len(v), 1)) for v, c in regs])
            self._regions = sc.add_point_cloud("/regions", m.V[self._region_vid].astype(np.float32), colors=cols,
                                               point_size=0.004 * size)

    def _bone_segments(self) -> np.ndarray:
        if not self.s.pipe.model.n_bones:
            return np.zeros((1, 2, 3), np.float32)  # viser wants a segment; the toggle is disabled then
        C, BE = posed_skeleton(self.s.pipe, self.s.frame)
        return C[BE].astype(np.float32)

    def _build_gui(self) -> None:
        gui = self.server.gui
        s = self.s
        gui.add_markdown(f"**{s.scene.name}**: {s.pipe.model.n_vertices} vertices, {s.pipe.cage.n_cells} cells, "
                         f"{0 if s.pipe.centres is None else len(s.pipe.centres)} centres")
        self._status = gui.add_markdown("solving...")
        self._show_cage = gui.add_checkbox("cage", initial_value=False)
        self._show_centres = gui.add_checkbox("RBF centres", initial_value=False, disabled=s.pipe.centres is None)
        self._show_skeleton = gui.add_checkbox("skeleton", initial_value=False, disabled=not s.pipe.model.n_bones)
        self._show_gizmos = gui.add_checkbox("handles", initial_value=True)

        @self._show_cage.on_update
        def _(_e):
            self._cage.visible = self._show_cage.value
            self._push_overlays()

        @self._show_centres.on_update
        def _(_e):
            self._centres.visible = self._show_centres.value
            self._push_overlays()

        @self._show_skeleton.on_update
        def _(_e):
            # The bones are inside the surface: make it see-through while they are shown.
            self._skeleton.visible = self._show_skeleton.value
            for h in self._mesh_handles:
                h.opacity = 0.45 if self._show_skeleton.value else None
                h.side = "double" if self._show_skeleton.value else "front"  # front only hid the bones

        @self._show_gizmos.on_update
        def _(_e):
            for g in self._gizmos.values():
                g.visible = self._show_gizmos.value

        self._slider = None
        self._play = None
        if s.n_frames > 1:
            self._slider = gui.add_slider("frame", min=0, max=s.n_frames - 1, step=1, initial_value=0)
            self._play = gui.add_checkbox("play", initial_value=False)

            @self._slider.on_update
            def _(_e):
                self.request("frame", ("frame", int(self._slider.value)))

        self._save = gui.add_button("Save")
        self._saved = gui.add_markdown(f"saves to `{self.save_path}`")

        @self._save.on_click
        def _(_e):
            with self._state_lock:
                path = self.s.save(self.save_path)
            self._saved.content = f"saved `{path}`"

        if s.file_animation:
            gui.add_markdown("an animation file drives this scene: frames can be viewed, not edited")

    # ------------------------------------------------------------------ updates
    def _on_gizmo(self, what: tuple):
        def cb(event) -> None:
            g = event.target
            self.request(g.name, (what, np.array(g.wxyz, dtype=np.float64), np.array(g.position, dtype=np.float64)))
        return cb

    def request(self, key: str, state: tuple) -> None:
        """Record the latest state of one control; the worker applies the newest and solves once."""
        with self._lock:
            self._pending[key] = state
            self.events += 1
        self._wake.set()

    def move_handle(self, i: int, wxyz, position) -> None:
        """Script a gizmo move of region handle ``i``, as if dragged on the page."""
        self.request(f"/handle/{i}", (("handle", int(i)), np.asarray(wxyz, dtype=np.float64),
                                      np.asarray(position, dtype=np.float64)))

    def move_bone(self, bone, wxyz, position=None) -> None:
        """Script a gizmo rotation of ``bone`` (name or index), and a move of a root's joint to ``position``."""
        b = bone_index(self.s.pipe.model, bone, "move_bone")
        name = f"/bone/{self.s.pipe.model.bone_names[b]}"
        pos = self.s.bone_pose(b)[1] if position is None else np.asarray(position, dtype=np.float64)
        self.request(name, (("bone", b), np.asarray(wxyz, dtype=np.float64), pos))

    def idle(self, timeout: float = 30.0) -> bool:
        """Wait until every requested update is solved and shown."""
        t = time.time() + timeout
        while time.time() < t:
            with self._lock:
                if not self._pending and not self._busy:
                    return True
            time.sleep(0.01)
        return False

    def _take(self) -> dict:
        with self._lock:
            todo, self._pending = self._pending, {}
            self._busy = bool(todo)
        return todo

    def update(self, todo: dict) -> UpdateStats:
        """Apply recorded control states, solve the current frame once and push the result."""
        t0 = time.perf_counter()
        frame = None
        for key, st in todo.items():
            if st[0] == "frame":
                frame = st[1]
        with self._state_lock:
            if frame is not None and frame != self.s.frame:
                self.s.frame = frame
            for key, st in todo.items():
                if st[0] == "frame":
                    continue
                (kind, idx), wxyz, pos = st
                if kind == "bone":
                    self.s.set_bone_rotation(idx, Rotation.from_quat(wxyz, scalar_first=True).as_matrix(), pos)
                elif kind == "handle":
                    self.s.set_handle_pose(idx, Rotation.from_quat(wxyz, scalar_first=True).as_matrix(), pos)
                else:
                    self.s.set_drag_target(idx, pos)
            r = self.s.solve()
        self.solves += 1
        self._apply_result(r, moved=set(todo))
        st = self.s.last_stats
        st.total_ms = (time.perf_counter() - t0) * 1e3
        self._status.content = self._status_text(st)
        return st

    def _status_text(self, st: UpdateStats) -> str:
        return (f"frame {self.s.frame}: PriMO **{st.primo_ms:.1f} ms** ({st.iterations} Newton iterations, "
                f"{st.stop_reason}), embedding **{st.embed_ms:.2f} ms**, whole update {st.total_ms:.1f} ms")

    def _apply_result(self, r: FrameResult, moved: set | None = None) -> None:
        Vx = (self._S @ r.V).astype(np.float32)
        with self.server.atomic():
            for h, (_, used, _, _) in zip(self._mesh_handles, self._pieces):
                h.vertices = Vx[used]
            self._skeleton.points = self._bone_segments()
            self._push_overlays(r)
            for b in self.s.editable_bones:  # children follow their parents; the dragged one stays put
                name = f"/bone/{self.s.pipe.model.bone_names[b]}"
                if moved and name in moved:
                    continue
                R, pos = self.s.bone_pose(b)
                g = self._gizmos[name]
                g.wxyz, g.position = _wxyz(R), pos
            for i in range(len(self.s.drag_keys)):
                if not (moved and f"/drag/{i}" in moved):
                    self._gizmos[f"/drag/{i}"].position = self.s.drag_target(i)
            for i in self.s.editable_handles:
                if not (moved and f"/handle/{i}" in moved):
                    R, pos = self.s.handle_pose(i)
                    g = self._gizmos[f"/handle/{i}"]
                    g.wxyz, g.position = _wxyz(R), pos
            if self._regions is not None:
                self._regions.points = r.V[self._region_vid].astype(np.float32)
        if self.s.last_stats is not None:
            self._status.content = self._status_text(self.s.last_stats)

    def _push_overlays(self, r: FrameResult | None = None) -> None:
        r = r or self.s.last
        if r is None:
            return
        p = self.s.pipe
        if self._show_cage.value:
            self._cage.points = cage_lines(p.cage, r.R, r.t).astype(np.float32)
        if self._show_centres.value and p.centres is not None:
            from primo.run import _moved_centres

            self._centres.points = _moved_centres(p, r).astype(np.float32)

    def _loop(self) -> None:
        last_play = time.perf_counter()
        while not self._stop.is_set():
            playing = self._play is not None and self._play.value
            self._wake.wait(timeout=(1.0 / self.s.scene.output.fps) if playing else 0.2)
            self._wake.clear()
            todo = self._take()
            if playing and not todo and time.perf_counter() - last_play >= 1.0 / self.s.scene.output.fps:
                last_play = time.perf_counter()
                self._slider.value = (self.s.frame + 1) % self.s.n_frames  # its callback requests the frame
                continue
            if todo:
                try:
                    self.update(todo)
                finally:
                    with self._lock:
                        self._busy = False

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._worker.join(timeout=5)
        self.server.stop()
        self.s.hold_thread_limit(False)


def _wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    q = Rotation.from_matrix(R).as_quat(scalar_first=True)
    return tuple(float(x) for x in q)


REGION_SHAPES = ("sphere", "box", "vertices")


def parse_region(text: str, where: str = "--handle") -> dict:
    """A region from the command line as a ``[[animation.handles]]`` table's region keys.

    ``[NAME=]sphere:x,y,z,r``, ``[NAME=]box:x0,y0,z0,x1,y1,z1`` (two opposite corners) or
    ``[NAME=]vertices:i,j,k,...`` (vertex indices of the mesh).
    """
    name, _, rest = text.rpartition("=") if "=" in text.split(":", 1)[0] else ("", "", text)
    shape, sep, nums = rest.partition(":")
    shape = shape.strip().lower()
    if not sep or shape not in REGION_SHAPES:
        raise InputError(f"{where} {text!r}: expected sphere:x,y,z,r or box:x0,y0,z0,x1,y1,z1 or vertices:i,j,... "
                         "(optionally NAME= before it)")
    try:
        vals = [int(x) if shape == "vertices" else float(x) for x in nums.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"{where} {text!r}: {shape} takes comma-separated "
                         f"{'vertex indices' if shape == 'vertices' else 'numbers'}") from None
    need = {"sphere": 4, "box": 6}.get(shape)
    if (need and len(vals) != need) or not vals or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{where} {text!r}: {shape} takes {need or 'at least one'} finite value(s), got {len(vals)}")
    spec = {"name": name.strip()} if name.strip() else {}
    if shape == "sphere":
        if vals[3] <= 0:
            raise InputError(f"{where} {text!r}: the radius must be positive")
        spec.update(centre=vals[:3], radius=vals[3])
    elif shape == "box":
        lo, hi = np.minimum(vals[:3], vals[3:]), np.maximum(vals[:3], vals[3:])
        spec["box"] = [[float(x) for x in lo], [float(x) for x in hi]]
    else:
        spec["vertices"] = vals
    return spec


def mesh_scene(mesh: Path, skeleton: Path | None = None, handles: list[str] = (), fixed: list[str] = (),
               frames: int = 1) -> dict:
    """Scene tables for ``primo edit --mesh M [--skeleton S]``: a mesh edited with no scene file.

    With a skeleton (libigl .tgf; weights by bone heat) every root bone is keyed at rest, so that every
    bone drives its cells and gets a gizmo. Without one, each ``--handle`` region gets a gizmo that
    moves and turns it (a hard handle keyed at rest) and each ``--fixed`` region is held.
    """
    mesh = Path(os.path.abspath(mesh))
    anim: dict = {"frames": int(frames)}
    tables = [dict(parse_region(t), frames=[0], offsets=[[0.0, 0.0, 0.0]]) for t in handles]
    tables += [dict(parse_region(t, "--fixed"), fixed=True) for t in fixed]
    for k, t in enumerate(tables):
        t.setdefault("name", f"{'fixed' if t.get('fixed') else 'handle'}{k + 1}")
    model: dict = {"mesh": str(mesh)}
    if skeleton is not None:
        skeleton = Path(os.path.abspath(skeleton))
        model["skeleton"] = str(skeleton)
        C, BE = read_tgf(skeleton)
        child = {int(j): b for b, j in enumerate(BE[:, 1])}
        roots = [b for b in range(len(BE)) if int(BE[b, 0]) not in child]
        anim["keys"] = [{"bone": f"bone{b}", "frames": [0], "rotations": [[0.0, 0.0, 0.0]]} for b in roots]
    V, _ = read_mesh(mesh)
    if skeleton is None and not tables:
        lo, hi = V.min(axis=0), V.max(axis=0)
        c, r = (lo + hi) / 2, 0.15 * float(np.linalg.norm(hi - lo))
        raise InputError(f"--mesh {mesh.name}: without --skeleton give the handles to drag, e.g. --handle "
                         f"sphere:{c[0]:.3g},{hi[1]:.3g},{c[2]:.3g},{r:.3g} --fixed box:{lo[0]:.3g},{lo[1]:.3g},"
                         f"{lo[2]:.3g},{hi[0]:.3g},{lo[1] + 0.1 * (hi[1] - lo[1]):.3g},{hi[2]:.3g} (the mesh spans "
                         f"{', '.join(f'{a:.3g}..{b:.3g}' for a, b in zip(lo, hi))})")
    if tables:
        anim["handles"] = tables
    # the scene's default of 300 centres, or a third of a small mesh's vertices
    return {"scene": {"name": mesh.stem}, "model": model, "embedding": {"centres": int(min(300, max(8, len(V) // 3)))},
            "animation": anim, "output": {"dir": str(Path.cwd() / f"{mesh.stem}-primo")}}


def edit_main(scene_path: Path | None, overrides: dict, *, host: str, port: int, up: str, save: Path | None,
              progress: bool = True, mesh: Path | None = None, skeleton: Path | None = None,
              handles: list[str] = (), fixed: list[str] = ()) -> int:
    """``primo edit``: build the pipeline, start the page, serve until Ctrl-C."""
    try:
        import viser  # noqa: F401
    except ImportError:
        raise InputError("primo edit needs viser: pip install viser") from None
    if (scene_path is None) == (mesh is None):
        raise InputError("primo edit: give a scene file or --mesh M (not both)")
    if mesh is None and (skeleton is not None or handles or fixed):
        raise InputError("primo edit: --skeleton, --handle and --fixed go with --mesh (a scene file has its own)")
    if mesh is not None:
        frames = int(overrides.pop("animation.frames", 1))
        raw = mesh_scene(mesh, skeleton, list(handles), list(fixed), frames)
        raw = raw_from(raw, overrides)
        scene = scene_from_dict(raw, name=f"--mesh {mesh}")
        source = f"--mesh {os.path.abspath(mesh)}"
        save = save or Path.cwd() / f"{Path(mesh).stem}_edited.toml"
    else:
        scene = load_scene(scene_path, overrides)
        raw, source = raw_scene(scene_path, overrides), None
    if progress:
        print(f"primo: setting up {scene.name}", flush=True)
    session = EditSession(scene, raw, pipeline_precompute(scene, progress=progress), source=source)
    ed = Editor(session, host=host, port=port, up=up, save_path=save)
    print(f"primo edit: open {ed.url} in a browser (Ctrl-C to stop); Save writes {ed.save_path}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        ed.close()
    return 0
