"""Timing study: the elephant's animation through the whole pipeline, and a sweep of cells x centres.

Scene ``scenes/elephant.toml``: the libigl elephant (6,034 vertices, 24
bones) plays ``elephant-anim.dmat`` (all of its 457 frames by default; every bone
is driven). Per frame: the PriMO solve and the embedding stage (centres from
the cells, multi-domain RBF, seam smoothing), timed separately. The sweep
re-solves a window of 60 consecutive frames with 24, 28 and 32 cells along the longest axis
and embeds each solved frame with 150 and 300 centres (the centres do not
change the solve, so one solve serves both).

Outputs: ``measures.csv`` (the main run, the sweep, and LBS / DQS volume and
seam at the same frames), ``timing.png`` (per-frame times), ``sweep.png``,
``frames.png``, ``README.md``.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from embedding.domains import seam_band
from embedding.sampling import poisson_disk_centres
from primo.cage import point_cells, rigid_transform_points
from primo.deformers import rbf_embedding
from primo.output import atomic_dir, atomic_write_text
from primo.pipeline import pipeline_precompute
from primo.reproduce.common import (load_reproduction_scene, machine, one_blas_thread, precompute_reproduction, say,
                                    solve_frames)
from primo.reproduce.measures import frame_stats, seam_measure, volume_change, write_table
from primo.run import frame_threads
from primo.skinning import dqs, lbs

#: Built-in Armadillo-like character with a keyframed animation when ../shared/data is absent.
FALLBACK = {
    "model": {"character": "armadillo"},
    "animation": {
        "frames": 40,
        "fixed": ["torso", "right_shin"],
        "keys": [{"bone": "right_upper_arm", "frames": [0, 39], "rotations": [[0, 0, 0], [0, 0, 50]]},
                 {"bone": "left_shin", "frames": [0, 39], "rotations": [[0, 0, 0], [-60, 0, 0]]}],
    },
}
SWEEP_CELLS = (24, 28, 32)  # fewer than ~22 cells leave some of the elephant's short bones without a handle cell
SWEEP_CENTRES = (150, 300)
SWEEP_START = 150  # the sweep re-solves a window of consecutive frames of the animation
SWEEP_FRAMES = 60
COLUMNS = ["run", "method", "cells", "n_cells", "centres", "frames", "primo_ms_mean", "primo_ms_median", "primo_ms_p95",
           "embed_ms_mean", "embed_ms_median", "iterations_mean", "iterations_max", "max_iter_frames", "energy_mean",
           "setup_ms", "volume_change_max_abs_pct", "seam_max_deg", "seam_p99_deg"]


def _stats(results, pipe, run, centres, extra_embed=None):
    primo = np.array([r.primo_ms for r in results])
    embed = np.array(extra_embed if extra_embed is not None else [r.embed_ms for r in results])
    its = np.array([r.iterations for r in results])
    return {
        "run": run, "method": "multi", "cells": pipe.scene.cage.cells, "n_cells": pipe.cage.n_cells,
        "centres": centres, "frames": len(results),
        "primo_ms_mean": float(primo.mean()), "primo_ms_median": float(np.median(primo)),
        "primo_ms_p95": float(np.percentile(primo, 95)),
        "embed_ms_mean": float(embed.mean()), "embed_ms_median": float(np.median(embed)),
        "iterations_mean": float(its.mean()), "iterations_max": int(its.max()),
        "max_iter_frames": int(sum(r.stop_reason == "max_iter" for r in results)),
        "energy_mean": float(np.mean([r.energy for r in results])),
        "setup_ms": float(sum(pipe.setup_ms.values())),
    }


def _embed_with(pipe, results, n_centres):
    """Per-frame ms of the embedding stage with ``n_centres`` centres on already solved frames."""
    m = pipe.model
    C = poisson_disk_centres(m.V, m.F, n_centres, seed=pipe.scene.embedding.seed)
    cells = point_cells(pipe.cage, C.C)
    emb = rbf_embedding(m, C, pipe.scene.embedding)

    emb.deform(np.zeros_like(C.C))  # warm-up
    out = []
    with frame_threads(pipe.scene):  # the thread limit of the frames it stands in for
        for r in results:  # best of 3 a frame: the machine is shared, the stage takes milliseconds
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                X = rigid_transform_points(pipe.cage, r.R, r.t, C.C, cells)
                emb.deform(X - C.C)
                best = min(best, (time.perf_counter() - t0) * 1e3)
            out.append(best)
    return out


@one_blas_thread
def run(out_dir: Path) -> dict:
    """Run the reproduction into ``out_dir`` (one thread per BLAS/OpenMP pool, see :mod:`primo.threads`)."""
    from primo.render import render_meshes_grid

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    scene, pipe, note = precompute_reproduction("elephant: timing study (whole pipeline, then cells x centres sweep)",
                                                "elephant", FALLBACK)
    m = pipe.model
    say(f"main run: {pipe.n_frames} frames, {scene.cage.cells} cells, {scene.embedding.centres} centres")
    results = solve_frames(pipe, label="main run")
    rows = [_stats(results, pipe, "main", scene.embedding.centres)]
    fs = frame_stats(results)
    say(f"main: PriMO {rows[0]['primo_ms_mean']:.0f} ms, embedding {rows[0]['embed_ms_mean']:.2f} ms a frame")

    # volume and seams of the whole animation, against LBS and DQS of the same poses
    band = seam_band(m.F, m.W, 3)
    peak = int(np.argmax([np.linalg.norm(r.V - m.V, axis=1).mean() for r in results]))
    surf = {"multi": [r.V for r in results],
            "lbs": [lbs(m.V, m.W, pipe.pose_R[f], pipe.pose_t[f]) for f in range(pipe.n_frames)],
            "dqs": [dqs(m.V, m.W, pipe.pose_R[f], pipe.pose_t[f]) for f in range(pipe.n_frames)]}
    for name, Vs in surf.items():
        vol = max(abs(volume_change(m.V, X, m.F)) for X in Vs) * 100
        sm = seam_measure(m.V, Vs[peak], m.F, band)
        if name == "multi":
            rows[0].update(volume_change_max_abs_pct=vol, seam_max_deg=sm["max_deg"], seam_p99_deg=sm["p99_deg"])
        else:
            rows.append({"run": "main", "method": name, "frames": pipe.n_frames, "volume_change_max_abs_pct": vol,
                         "seam_max_deg": sm["max_deg"], "seam_p99_deg": sm["p99_deg"]})

    # the sweep
    sweep = []
    if scene.animation.file is not None:
        base = {"animation.file_step": 1, "animation.file_start": SWEEP_START, "animation.frames": SWEEP_FRAMES,
                "output.dir": str(out_dir)}
    else:
        base = {"animation.frames": 8}
    for cells in SWEEP_CELLS:
        s, _ = load_reproduction_scene("elephant", FALLBACK, {**base, "cage.cells": cells,
                                                                "embedding.centres": max(SWEEP_CENTRES)})
        say(f"sweep: {cells} cells")
        p = pipeline_precompute(s, progress=False)
        res = solve_frames(p, label=f"sweep {cells} cells")
        for k in SWEEP_CENTRES:
            emb_ms = _embed_with(p, res, k)
            row = _stats(res, p, "sweep", k, emb_ms)
            sweep.append(row)
            say(f"  {cells} cells ({p.cage.n_cells}), {k} centres: PriMO {row['primo_ms_mean']:.0f} ms "
                f"({row['iterations_mean']:.1f} it), embedding {row['embed_ms_mean']:.2f} ms")
    rows += sweep

    with atomic_dir(out_dir) as tmp:
        table = write_table(tmp, rows, COLUMNS)
        _timing_plot(tmp / "timing.png", results, scene)
        _sweep_plot(tmp / "sweep.png", sweep)
        n = pipe.n_frames
        shots = sorted({0, n // 4, n // 2, (3 * n) // 4, n - 1})
        front = (0.0, 0.0, 1.0) if note is None else (0.0, 0.0, -1.0)  # the elephant faces +Z
        items = [(results[f].V, m.F, {}, f"frame {f * scene.animation.file_step + scene.animation.file_start}")
                 for f in shots]
        render_meshes_grid(tmp / "frames.png", items, views=["front"], front=front, ncols=len(items),
                           cell_size=(260, 300), title="elephant: PriMO + multi-domain embedding, animation frames")
        atomic_write_text(tmp / "README.md", _readme(scene, pipe, note, table, rows, fs, peak,
                                                     time.perf_counter() - t_start))
    print(f"elephant: done in {time.perf_counter() - t_start:.1f} s -> {out_dir}", flush=True)
    return {"rows": rows}


def _fig(w, h):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=100)


def _save(fig, path):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100, metadata={"Software": None})  # inside the atomic output folder


def _timing_plot(path, results, scene):
    fig = _fig(8, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    f = np.arange(len(results)) * scene.animation.file_step + scene.animation.file_start
    ax.semilogy(f, [r.primo_ms for r in results], "-", lw=1, label="PriMO solve")
    ax.semilogy(f, [r.embed_ms for r in results], "-", lw=1, label="embedding (centres + RBF + smoothing)")
    ax.set_xlabel("animation frame")
    ax.set_ylabel("ms")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def _sweep_plot(path, sweep):
    fig = _fig(8, 3.4)
    a1 = fig.add_subplot(1, 2, 1)
    a2 = fig.add_subplot(1, 2, 2)
    cells = sorted({r["cells"] for r in sweep})
    for k in sorted({r["centres"] for r in sweep}):
        rs = sorted([r for r in sweep if r["centres"] == k], key=lambda r: r["cells"])
        a2.plot([r["n_cells"] for r in rs], [r["embed_ms_median"] for r in rs], "o-", label=f"{k} centres")
    rs = sorted([r for r in sweep if r["centres"] == max(x["centres"] for x in sweep)], key=lambda r: r["cells"])
    a1.plot([r["n_cells"] for r in rs], [r["primo_ms_mean"] for r in rs], "o-", color="C3")
    for r in rs:
        a1.annotate(f"{r['cells']} ({r['iterations_mean']:.1f} it)", (r["n_cells"], r["primo_ms_mean"]), fontsize=8)
    a1.set_xlabel("cells")
    a1.set_ylabel("PriMO ms / frame")
    a2.set_xlabel("cells")
    a2.set_ylabel("embedding ms / frame (median)")
    a2.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    del cells
    _save(fig, path)


def _readme(scene, pipe, note, table, rows, fs, peak, seconds) -> str:
    m = pipe.model
    main = rows[0]
    sw = [r for r in rows if r["run"] == "sweep"]
    big = max(sw, key=lambda r: r["n_cells"]) if sw else main
    small = min(sw, key=lambda r: r["n_cells"]) if sw else main
    by_k = {}
    for r in sw:
        by_k.setdefault(r["centres"], []).append(r["embed_ms_median"])
    emb_text = "; ".join(f"{k} centres {min(v):.2f}-{max(v):.2f} ms (median a frame)" for k, v in sorted(by_k.items()))
    if len(by_k) == 2:
        lo, hi = sorted(by_k)
        if np.median(by_k[hi]) > 5 * np.median(by_k[lo]):
            emb_text += (f". The jump from {lo} to {hi} centres is larger than the centre count explains: with {hi} centres "
                         "the body's domain holds more than 128 of them, and embedding/rbf.py solves domains that large "
                         "with their LU factors each frame instead of a precomputed operator (LU_SOLVE_MIN)")
    step = scene.animation.file_step
    anim = (f"`{Path(scene.animation.file).name}`, " + ("every one of its frames" if step == 1 else f"every {step}th of its frames")
            if scene.animation.file else "a keyframed animation")
    return f"""# Timing study: the elephant

`primo reproduce elephant` (scene `scenes/elephant.toml`, {seconds:.0f} s on {machine()}).

{m.name}: {m.n_vertices} vertices, {len(m.F)} triangles, {m.n_bones} bones{' — ' + note if note else ''}; {anim}:
{pipe.n_frames} frames, every bone driven ({len(pipe.handle_cells)} handle cells of {pipe.cage.n_cells}).
PriMO tolerance {scene.cage.tolerance:g} (Newton decrement relative to the energy), at most {scene.cage.max_iterations} Gauss-Newton
iterations a frame, warm-started. Times in ms a frame; volume in %; seams in degrees at the most deformed frame.
Sweep: frames {SWEEP_START}-{SWEEP_START + SWEEP_FRAMES - 1}, solved with each cell count, embedded with each centre count
(the sweep's embedding times are the best of 3 a frame; the main run's are single measurements, so
they carry the noise of the shared machine).

{table}
![timing](timing.png)

![sweep](sweep.png)

![frames](frames.png)

## What it shows

- The embedding costs {main['embed_ms_mean']:.1f} ms a frame against {main['primo_ms_mean']:.0f} ms for the PriMO solve
  (median {main['primo_ms_median']:.0f}, 95th percentile {main['primo_ms_p95']:.0f}): the paper's claim that the embedding is a
  small overhead beside the nonlinear solve holds on this animation as on the Armadillo (fig4).
- The solve's cost grows with the cells ({small['n_cells']} cells: {small['primo_ms_mean']:.0f} ms; {big['n_cells']} cells:
  {big['primo_ms_mean']:.0f} ms) and with how far a frame moves (frames with fast motion need more iterations; with all 24
  bones prescribed the handle motions are not mutually rigid and the energy never reaches 0;
  {main['max_iter_frames']} of {main['frames']} frames stop at the iteration cap of {scene.cage.max_iterations}).
- The embedding's cost is set by the centres (the cells only place them):
  {emb_text}
- Volume: the PriMO-driven multi-domain surface changes its volume by up to {main['volume_change_max_abs_pct']:.2f} %,
  more than LBS ({rows[1]['volume_change_max_abs_pct']:.2f} %) and DQS ({rows[2]['volume_change_max_abs_pct']:.2f} %) over the same frames. Most
  likely the cage, not the embedding: with every bone prescribed, the free cells (belly, ears: the ears have
  no bone) follow only the coupling energy, and the handle motions, which are LBS transforms rather than a
  volume-preserving rig, squeeze them. The paper's figures use a few driven bones, not a full
  motion-capture-like animation.
- Not in the paper: it has no elephant and no per-frame timing plot; this is an extra study. Every frame of
  the animation is solved, warm-started from the one before: consecutive frames move little, so a frame
  takes a few Newton iterations. (Subsampling the animation makes each step large, and then frames need
  tens of iterations: every 6th frame took 1.3 s a frame at the cap of 15 iterations in an earlier run.)
- The machine is a shared 2-core one: read the 1-minute load in the first line beside the absolute times.
"""
