"""Helpers shared by the figure reproductions: scenes with a built-in fallback, solving, close-ups, pictures."""
from __future__ import annotations

import copy
import dataclasses
import functools
import os
import platform
import time
import tomllib
from pathlib import Path

import numpy as np

from embedding.domains import MIN_CENTRES
from embedding.sampling import poisson_disk_quota_centres
from embedding.surface import crop_faces
from primo.cage import TrilinearEmbedding, point_cells, rigid_transform_points
from primo.data import scenes_dir
from primo.deformers import rbf_embedding
from primo.errors import InputError
from primo.pipeline import frames, pipeline_precompute
from primo.run import frame_threads
from primo.scene import Scene, load_scene
from primo.threads import thread_limit

SCENES = scenes_dir()


def say(msg: str) -> None:
    print(f"  {msg}", flush=True)


def _missing_files(raw: dict, base: Path) -> list[str]:
    out = []
    for sec, keys in (("model", ("mesh", "skeleton", "weights")), ("animation", ("file",))):
        for k in keys:
            v = raw.get(sec, {}).get(k)
            if v is not None and not (base / v).is_file():
                out.append(str((base / v).resolve()))
    return out


def load_reproduction_scene(name: str, fallback: dict | None, overrides: dict | None = None):
    """Load ``scenes/NAME.toml``; when its data files are absent, replace its sections by ``fallback``.

    ``fallback`` maps section names to whole tables (e.g. ``{"model": {...},
    "animation": {...}}``): the sections of a built-in model that need no file.

    Returns
    -------
    scene : primo.scene.Scene
    note : str or None
        Why the fallback was used (``None`` when the scene's own data was there).
    """
    path = SCENES / f"{name}.toml"
    if not path.is_file():
        raise InputError(f"{path}: no such scene file")
    raw = tomllib.loads(path.read_text())
    missing = _missing_files(raw, path.parent)
    if not missing:
        return load_scene(path, overrides), None
    if fallback is None:
        raise InputError(f"{path}: data file {missing[0]} is absent and there is no built-in fallback")
    raw = copy.deepcopy(raw)
    raw.update(copy.deepcopy(fallback))
    note = f"shared data absent ({Path(missing[0]).name}): built-in model used instead"
    scene = Scene.from_dict(raw, base_dir=path.parent, overrides=overrides, name=str(path))
    return dataclasses.replace(scene, path=path), note


def precompute_reproduction(title: str, name: str, fallback: dict | None):
    """A reproduction's start: print ``title``, :func:`load_reproduction_scene` ``name``, say why its fallback
    was used, and precompute its pipeline (with progress).

    Returns
    -------
    scene : primo.scene.Scene
    pipe : primo.pipeline.Pipeline
    note : str or None
        As from :func:`load_reproduction_scene`.
    """
    print(title, flush=True)
    scene, note = load_reproduction_scene(name, fallback)
    if note:
        say(note)
    return scene, pipeline_precompute(scene, progress=True), note


def one_blas_thread(run):
    """Decorate a reproduction's ``run(out_dir)`` to run with one thread per BLAS/OpenMP pool (:mod:`primo.threads`).

    For the timing studies: their figures then measure the method, not how many of the shared machine's cores
    the linear algebra happened to get.
    """
    @functools.wraps(run)
    def one_thread_run(out_dir):
        with thread_limit(1):
            return run(out_dir)

    return one_thread_run


def solve_frames(pipe, which=None, *, label: str = "frames"):
    """Run the pipeline's frames in order (warm-started, :func:`primo.pipeline.frames`); return the FrameResults."""
    from tqdm import tqdm  # 90 ms of imports, for the progress bar only

    which = list(range(pipe.n_frames) if which is None else which)
    out = []
    bar = tqdm(total=len(which), desc=f"  {label}", unit="frame", leave=False, mininterval=5.0)
    # The scene's thread limit (one BLAS/MKL thread by default), as in `primo run`.
    with frame_threads(pipe.scene):
        for r in frames(pipe, which):
            out.append(r)
            bar.update()
            bar.set_postfix_str(f"primo {r.primo_ms:.0f} ms, {r.iterations} it")
    bar.close()
    return out


def centre_displacements(pipe, result) -> np.ndarray:
    """Displacements of the pipeline's RBF centres under a solved frame's cell motions."""
    return pipe.deformer.centre_positions(result.R, result.t) - pipe.centres.C


def embedding_variant(pipe, centres=None, **changes):
    """The scene's embedding with some ``[embedding]`` keys changed (on ``centres``, default the pipeline's); its ms."""
    e = dataclasses.replace(pipe.scene.embedding, **changes)
    t = time.perf_counter()
    emb = rbf_embedding(pipe.model, pipe.centres if centres is None else centres, e)
    return emb, (time.perf_counter() - t) * 1e3


def quota_centres(pipe, result):
    """Per-domain quota centres on the pipeline's model, and their displacements under a solved frame."""
    e = pipe.scene.embedding
    least = MIN_CENTRES if e.min_centres is None else e.min_centres
    c = poisson_disk_quota_centres(pipe.model.V, pipe.model.F, pipe.model.W, e.centres, minimum=least, seed=e.seed)
    U = rigid_transform_points(pipe.cage, result.R, result.t, c.C, point_cells(pipe.cage, c.C)) - c.C
    return c, U


def trilinear(pipe):
    return TrilinearEmbedding(pipe.cage, pipe.model.V)


def closeup(V, F, centre, radius):
    """The faces whose three corners lie within ``radius`` of ``centre``: (vertex ids, faces re-indexed into them)."""
    V = np.asarray(V)
    near = np.linalg.norm(V - np.asarray(centre), axis=1) <= radius
    Fs, ids = crop_faces(F, near)
    if not len(Fs):
        raise InputError("close-up: no face near the given centre")
    return ids, Fs


def displacement_colors(d: np.ndarray, vmax: float, grey_mask=None, cmap: str = "magma_r") -> np.ndarray:
    """RGB per vertex: displacement ``d`` through ``cmap`` over [0, vmax]; ``grey_mask`` vertices light grey."""
    from matplotlib import colormaps  # heavy: only for the pictures

    c = colormaps[cmap](np.clip(np.asarray(d) / vmax, 0, 1) * 0.85)[:, :3]
    if grey_mask is not None:
        c[np.asarray(grey_mask, dtype=bool)] = (0.78, 0.78, 0.76)
    return c


def machine() -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores shared with other work "
            f"(1-minute load {load:.1f} at the end of the run), Python {platform.python_version()}")
