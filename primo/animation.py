"""The animation: which bones drive the cage, and every bone's world transform per frame.

From a validated ``[animation]`` section (:class:`primo.scene.AnimationSpec`) and a
rigged model: :func:`driving_bones` (keyed, with their descendants when
``follow_children``; fixed; all of an animation file's) and :func:`bone_poses`
(key frames slerped and chained by forward kinematics, root bones translated by
:func:`root_offsets`, or a libigl animation file).
Drags and region handles, the other per-frame targets, are in :mod:`primo.handles`.
"""
from __future__ import annotations

import difflib

import numpy as np

from primo.errors import InputError
from primo.models.io import read_dmat
from primo.models.model import Model
from primo.pose import (BoneKeys, descendants, forward_kinematics, local_rotations, read_libigl_animation,
                        rotations_from_degrees)
from primo.scene import AnimationSpec

__all__ = ["bone_index", "driving_bones", "bone_poses", "root_offsets"]


def bone_index(model: Model, bone, where: str) -> int:
    """Resolve a bone given by name or index, with a helpful error."""
    if isinstance(bone, int):
        if not 0 <= bone < model.n_bones:
            raise InputError(f"{where}: bone index {bone} out of range (the model has {model.n_bones} bones)")
        return bone
    if bone in model.bone_names:
        return model.bone_names.index(bone)
    close = difflib.get_close_matches(bone, model.bone_names, n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else f" (bones: {', '.join(model.bone_names)})"
    raise InputError(f"{where}: no bone named {bone!r}{hint}")


def driving_bones(a: AnimationSpec, model: Model, parents: np.ndarray, where: str = "") -> tuple[np.ndarray, np.ndarray,
                                                                                                 np.ndarray]:
    """The driving, keyed and fixed bones (each (d,) int64) of ``[animation]``; messages start with ``where``.

    Parameters
    ----------
    a : AnimationSpec
    model : Model
        With a skeleton (``bone_names`` name its bones).
    parents : (b,) int
        Each bone's parent bone (-1 for a root).
    """
    keyed = [bone_index(model, k.bone, f"{where}[[animation.keys]] #{i + 1} bone")
             for i, k in enumerate(a.keys)]
    fixed = [bone_index(model, x, f"{where}[animation] fixed") for x in a.fixed]
    if a.file is not None:
        driving = list(range(model.n_bones))
    else:
        driving = descendants(parents, keyed) if a.follow_children else sorted(set(keyed))
        driving = sorted(set(driving) | set(fixed))
    seen: dict[int, int] = {}
    for i, bone in enumerate(keyed):
        if bone in seen:
            raise InputError(f"{where}[[animation.keys]] #{i + 1} bone: {model.bone_names[bone]!r} is already "
                             f"keyed by #{seen[bone] + 1}; give all its key frames in one table")
        seen[bone] = i
    both = set(keyed) & set(fixed)
    if both:
        raise InputError(f"{where}[animation] fixed: bone {model.bone_names[min(both)]!r} is also keyed")
    as_array = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    return as_array(driving), as_array(keyed), as_array(fixed)


def bone_poses(a: AnimationSpec, model: Model, parents: np.ndarray, keyed: np.ndarray,
               where: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Every bone's world transform per frame: R (frames, b, 3, 3), t (frames, b, 3), ``x -> R x + t``.

    ``keyed`` are the bones of ``a.keys`` (from :func:`driving_bones`).
    """
    if not model.n_bones:
        return np.zeros((a.frames, 0, 3, 3)), np.zeros((a.frames, 0, 3))
    if a.file is not None:
        R, t = read_libigl_animation(read_dmat(a.file), model.n_bones, name=str(a.file))
        sel = np.arange(a.file_start, R.shape[0], a.file_step)
        if a.frames is not None:
            sel = sel[: a.frames]
        if len(sel) == 0:
            raise InputError(f"{where}[animation] file_start: {a.file_start} is past the file's {R.shape[0]} frames")
        return R[sel], t[sel]
    keys = []
    for k, bone in zip(a.keys, keyed):
        rot = rotations_from_degrees(np.asarray(k.rotations), k.mode or a.rotation_mode)
        keys.append(BoneKeys(bone=int(bone), frames=np.asarray(k.frames), rotations=rot.as_quat()))
    R_local = local_rotations(keys, model.n_bones, a.frames)
    R, t = forward_kinematics(model.C, model.BE, parents, R_local)
    tracks = {}
    for i, (k, bone) in enumerate(zip(a.keys, keyed)):
        if k.translations is not None:
            if parents[bone] >= 0:
                raise InputError(f"{where}[[animation.keys]] #{i + 1} translations: only a root bone moves "
                                 f"(bone {model.bone_names[bone]!r} has parent {model.bone_names[parents[bone]]!r})")
            tracks[int(bone)] = (k.frames, np.asarray(k.translations, dtype=np.float64))
    return R, t + root_offsets(parents, a.frames, tracks)


def root_offsets(parents: np.ndarray, n_frames: int, tracks: dict) -> np.ndarray:
    """Per-frame translation (n_frames, b, 3) of every bone from root bones' translation keys.

    ``tracks`` maps a root bone to ``(frames, translations (k, 3))``: linear between keys, held
    before the first and after the last; a root's translation moves its whole subtree.
    """
    U = np.zeros((n_frames, len(parents), 3))
    f = np.arange(n_frames, dtype=np.float64)
    for bone, (fr, T) in tracks.items():
        fr = np.asarray(fr, dtype=np.float64)
        u = np.stack([np.interp(np.clip(f, fr[0], fr[-1]), fr, T[:, c]) for c in range(3)], axis=1)
        U[:, descendants(parents, [bone])] += u[:, None, :]
    return U
