"""Running a scene: frames, meshes, timings, a summary and pictures, written atomically."""
from __future__ import annotations

import csv
import io
import json
import platform
import time
from pathlib import Path

import numpy as np

from primo.export import Exporter
from primo.linalg import available_backends
from primo.output import (atomic_dir, atomic_write_json, atomic_write_text, check_output_dir, portable_path,
                          strict_json)
from primo.pipeline import FrameResult, Pipeline, frames, pipeline_precompute
from primo.scene import Scene
from primo.threads import thread_limit

TIMING_COLUMNS = ["frame", "primo_ms", "embed_ms", "pose_ms", "solve_ms", "centres_ms", "interpolate_ms",
                  "smooth_ms", "iterations", "energy", "stop_reason", "converged"]


def write_mesh(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    """Write a triangle mesh as PLY (binary) or OBJ, keeping the vertex order."""
    if path.suffix == ".ply":
        header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\n"
                  "property double x\nproperty double y\nproperty double z\n"
                  f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
        faces = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", 3)])
        faces["n"] = 3
        faces["i"] = F
        with open(path, "wb") as fh:
            fh.write(header)
            fh.write(np.ascontiguousarray(V, dtype="<f8").tobytes())
            fh.write(faces.tobytes())
    else:
        buf = io.StringIO()
        np.savetxt(buf, V, fmt="v %.9g %.9g %.9g")
        np.savetxt(buf, F + 1, fmt="f %d %d %d")
        path.write_text(buf.getvalue())


def stats(x) -> dict:
    x = np.asarray(x, dtype=np.float64)
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "mean": float(x.mean()),
            "max": float(x.max())}


def frame_threads(scene: Scene):
    """BLAS/MKL thread limit for the frame loop (``[scene] threads``; 0 leaves the libraries' default).

    See :mod:`primo.threads`.
    """
    return thread_limit(scene.threads)


def picture_frames(n_frames: int, wanted: list[int] | None) -> list[int]:
    if wanted:
        return sorted({f for f in wanted if 0 <= f < n_frames})
    return sorted({n_frames // 2, n_frames - 1} - {-1})


def timing_row(r: FrameResult) -> list:
    """A frame's row of ``timings.csv`` (:data:`TIMING_COLUMNS`)."""
    s = r.stages_ms
    return [r.frame, r.primo_ms, r.embed_ms, s["pose"], s["solve"], s["centres"], s.get("interpolate", 0.0),
            s.get("smooth", 0.0), r.iterations, r.energy, r.stop_reason, bool(r.converged)]


def convergence_facts(rows: list) -> dict:
    """``converged`` (every frame), the unconverged frames and the worst one (highest final energy)."""
    bad = [r for r in rows if not r[11]]
    worst = max(bad, key=lambda r: (not np.isfinite(r[9]), r[9])) if bad else None
    return {
        "converged": not bad,
        "unconverged_frames": [int(r[0]) for r in bad],
        "worst_unconverged": None if worst is None else
        {"frame": int(worst[0]), "energy": float(worst[9]), "stop_reason": str(worst[10]),
         "iterations": int(worst[8])},
    }


def convergence_line(summary: dict) -> str:
    """The console's last word on convergence."""
    n, bad = summary["frames"], summary["unconverged_frames"]
    if not bad:
        return f"all {n} frames converged"
    w = summary["worst_unconverged"]
    return (f"{len(bad)} of {n} frames did not converge; worst: frame {w['frame']} "
            f"(energy {w['energy']:.6g}, stopped by {w['stop_reason']} after {w['iterations']} iterations)")


def run_scene(scene: Scene, *, progress: bool = True, force: bool = False, identity: dict | None = None) -> dict:
    """Run every frame of ``scene`` and write its outputs into ``scene.output.dir``.

    The output folder is checked before any set-up work (see
    :func:`primo.output.check_output_dir`; ``force`` lets a folder primo did not
    write be replaced). Outputs are written into a temporary folder that
    replaces the output folder only when the run has finished, so an
    interrupted run never leaves a folder that looks complete.

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    from tqdm import tqdm  # 90 ms of imports, for the progress bar only: not paid by primo info

    out = check_output_dir(scene.output.dir, force=force)
    t_setup = time.perf_counter()
    if progress:
        print(f"primo: setting up {scene.name}", flush=True)
    pipe = pipeline_precompute(scene, progress=progress)
    setup_s = time.perf_counter() - t_setup
    n = pipe.n_frames
    m = pipe.model
    kind = scene.output.meshes
    shots = picture_frames(n, scene.output.pictures)
    rows, kept = [], {}
    with atomic_dir(out, force=force, identity=identity) as tmp:
        if kind != "none":
            (tmp / "meshes").mkdir()
        exporter = make_exporter(tmp, pipe)
        bar = tqdm(total=n, desc="frames", unit="frame", disable=not progress, leave=True)
        with frame_threads(scene):
            for r in frames(pipe):
                bar.update()
                bar.set_postfix_str(f"primo {r.primo_ms:.0f} ms, embed {r.embed_ms:.1f} ms, {r.iterations} it")
                if kind != "none":
                    write_mesh(tmp / "meshes" / f"frame_{r.frame:04d}.{kind}", r.V, m.F)
                if r.frame in shots:
                    kept[r.frame] = r
                if exporter is not None:
                    exporter.add(r.frame, r.V)
                rows.append(timing_row(r))
        bar.close()
        if exporter is not None:
            exporter.close()
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(TIMING_COLUMNS)
        for row in rows:
            w.writerow([row[0]] + [f"{x:.4f}" for x in row[1:8]] + [row[8], f"{row[9]:.6e}", row[10],
                                                                   int(row[11])])
        atomic_write_text(tmp / "timings.csv", buf.getvalue())
        A = np.array([r[1:10] for r in rows], dtype=np.float64)
        summary = {
            "scene": portable_path(scene.path),
            "name": scene.name,
            "model": m.name,
            "vertices": m.n_vertices,
            "triangles": int(len(m.F)),
            "bones": m.n_bones,
            "cells": int(pipe.cage.n_cells),
            "cell_size": float(pipe.cage.h),
            "handle_cells": int(pipe.n_hard_cells),
            "solver_backend": str(pipe.solver.backend),
            "method": scene.embedding.method,
            "centres": 0 if pipe.centres is None else len(pipe.centres),
            "domains": domain_facts(pipe),
            "frames": n,
            "setup_ms": {k: round(v, 2) for k, v in pipe.setup_ms.items()},
            "setup_seconds": round(setup_s, 3),
            "primo_ms": stats(A[:, 0]),
            "embed_ms": stats(A[:, 1]),
            "stages_ms": {k: stats(A[:, i]) for i, k in enumerate(["pose", "solve", "centres", "interpolate", "smooth"], start=2)},
            "iterations": {"total": int(A[:, 7].sum()), "median": float(np.median(A[:, 7])), "max": int(A[:, 7].max())},
            "final_energies": [float(x) for x in A[:, 8]],
            "stop_reasons": sorted({r[10] for r in rows}),
            **convergence_facts(rows),
            "machine": {"python": platform.python_version(), "platform": platform.platform(),
                        "processor": platform.processor() or platform.machine()},
        }
        render_outputs(tmp, pipe, kept, A)
        atomic_write_json(tmp / "summary.json", summary)
    return summary


def domain_facts(pipe: Pipeline) -> dict:
    emb = pipe.embedding
    part = getattr(emb, "partition", None)
    if part is None:
        return {"count": 1 if pipe.centres is not None else 0, "merges": []}
    return {"count": int(part.n_domains), "merges": [str(mg) for mg in emb.merges]}


def vertex_domains(pipe: Pipeline) -> np.ndarray:
    part = getattr(pipe.embedding, "partition", None)
    labels = getattr(part, "vertex_domain", None) if part is not None else None
    return np.asarray(labels) if labels is not None else pipe.model.W.argmax(axis=1)


def make_exporter(tmp: Path, pipe: Pipeline):
    """The :class:`primo.export.Exporter` for ``[output] export`` (None when it is empty)."""
    o = pipe.scene.output
    if not o.export:
        return None
    return Exporter(tmp, list(o.export), pipe.model.V, pipe.model.F, pipe.n_frames, labels=vertex_domains(pipe),
                    name=pipe.scene.name, fps=o.fps, picture={"views": list(o.views), "up": o.up, "front": o.front})


def posed_skeleton(pipe: Pipeline, f: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``f``'s bones as ``(C, BE)``: each bone's rest segment moved by its pose."""
    m = pipe.model
    seg = m.C[m.BE]  # (b, 2, 3)
    P = np.einsum("bij,bkj->bki", pipe.pose_R[f], seg) + pipe.pose_t[f][:, None, :]
    return P.reshape(-1, 3), np.arange(2 * len(m.BE)).reshape(-1, 2)


def render_outputs(tmp: Path, pipe: Pipeline, kept: dict, A: np.ndarray) -> None:
    """``frames.png`` (rest and chosen frames, coloured by domain, rest pose as a ghost) and ``timings.png``.

    ``[output]`` views, up, front choose the views; overlays adds the cage,
    the skeleton or the RBF centres to the frames.
    """
    from primo.render import cage_lines, render_meshes_grid, render_timings, view_title  # matplotlib: heavy

    o = pipe.scene.output
    views, up, front, overlays = list(o.views), o.up, o.front, set(o.overlays)
    m = pipe.model
    labels = vertex_domains(pipe)
    pts = None if pipe.centres is None else pipe.centres.C
    rest_kw = {"vertex_labels": labels, "points": pts}
    if "cage" in overlays:
        rest_kw["lines"] = cage_lines(pipe.cage)
    if "skeleton" in overlays:
        rest_kw["skeleton"] = (m.C, m.BE)
    items = [(m.V, m.F, rest_kw, "rest, with RBF centres")]
    for f, r in sorted(kept.items()):
        kw = {"vertex_labels": labels, "ghost": m.V}
        if "cage" in overlays and r.R is not None:
            kw["lines"] = cage_lines(pipe.cage, r.R, r.t)
        if "skeleton" in overlays:
            kw["skeleton"] = posed_skeleton(pipe, f)
        if "centres" in overlays and pts is not None:
            kw["points"] = None if pipe.centre_cells is None else _moved_centres(pipe, r)
        items.append((r.V, m.F, kw, f"frame {f}"))
    words = " and ".join(view_title(v, up, front) for v in views)
    render_meshes_grid(tmp / "frames.png", items, views=views, up=up, front=front, point_size=3.0,
                       cell_size=(360, 440), title=f"{pipe.scene.name}: coloured by domain, rest pose in grey ({words})")

    render_timings(tmp / "timings.png", {"PriMO solve": A[:, 0], "embedding + smoothing": A[:, 1]},
                   title=f"{pipe.scene.name}: per-frame time of each stage "
                         f"(median {np.median(A[:, 0]):.1f} ms and {np.median(A[:, 1]):.2f} ms)")


def _moved_centres(pipe: Pipeline, r) -> np.ndarray:
    return pipe.deformer.centre_positions(r.R, r.t)


def bench_scene(scene: Scene, *, repeats: int = 3, progress: bool = True) -> dict:
    """Time every frame of ``scene`` ``repeats`` times (warm start reset each pass); medians per stage."""
    from tqdm import tqdm  # 90 ms of imports, for the progress bar only: not paid by primo info

    pipe = pipeline_precompute(scene, progress=progress)
    n = pipe.n_frames
    runs = []
    with frame_threads(scene):
        for rep in range(repeats):
            pipe.reset()
            for r in tqdm(frames(pipe), total=n, desc=f"pass {rep + 1}/{repeats}", unit="frame", disable=not progress):
                runs.append([r.primo_ms, r.embed_ms, r.stages_ms["solve"], r.stages_ms.get("interpolate", 0.0),
                             r.stages_ms.get("smooth", 0.0), r.iterations])
    A = np.asarray(runs)
    return {
        "scene": portable_path(scene.path), "frames": n, "repeats": repeats, "cells": int(pipe.cage.n_cells),
        "vertices": pipe.model.n_vertices, "centres": 0 if pipe.centres is None else len(pipe.centres),
        "solver_backend": str(pipe.solver.backend), "setup_ms": pipe.setup_ms,
        "primo_ms": stats(A[:, 0]), "embed_ms": stats(A[:, 1]), "solve_ms": stats(A[:, 2]),
        "interpolate_ms": stats(A[:, 3]), "smooth_ms": stats(A[:, 4]),
        "iterations_per_frame": float(np.median(A[:, 5])),
        "ms_per_iteration": float(np.median(A[:, 2] / np.maximum(A[:, 5], 1))),
    }


def describe(pipe: Pipeline) -> dict:
    """What ``primo info`` prints: what the scene builds, without solving (``pipe.solver`` may be None)."""
    m = pipe.model
    if pipe.solver is not None:
        backend = str(pipe.solver.backend)
    else:  # the back-end a run would use, without paying for its factorisation
        avail, backend = available_backends(), pipe.scene.cage.backend
        backend = avail[0] if backend == "auto" else backend if backend in avail else f"{backend} (not installed here)"
    counts = np.bincount(pipe.handle_bone, minlength=m.n_bones)
    return {
        "model": m.name, "vertices": m.n_vertices, "triangles": int(len(m.F)), "bones": m.n_bones,
        "cells": int(pipe.cage.n_cells), "cell_size": float(pipe.cage.h), "coupled_faces": int(pipe.cage.n_faces),
        "cage_split": {k: pipe.cage.report.get(k) for k in ("cells_before_split", "split_voxels", "pieces_in_split_voxels",
                                                              "sliver_voxels_dropped", "merged_pieces", "sub", "glued")},
        "handle_cells": {m.bone_names[b]: int(c) for b, c in enumerate(counts) if c},
        "handles": [] if pipe.regions is None else [
            {"name": h.name, "vertices": int(len(h.vertices)), "cells": int(len(h.cells)), "fixed": bool(h.fixed),
             "weight": "hard" if h.weight is None else h.weight} for h in pipe.regions.handles],
        "free_cells": int(pipe.cage.n_cells - pipe.n_hard_cells),
        "solver_backend": backend,
        "method": pipe.scene.embedding.method,
        "centres": 0 if pipe.centres is None else len(pipe.centres),
        "domains": domain_facts(pipe),
        "sigmas": [round(float(s), 6) for s in getattr(pipe.embedding, "sigmas", [])],
        "frames": pipe.n_frames,
        "setup_ms": {k: round(v, 1) for k, v in pipe.setup_ms.items()},
    }


def format_info(info: dict) -> str:
    return json.dumps(strict_json(info), indent=2, allow_nan=False)
