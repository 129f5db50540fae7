"""Figure 4 of the paper: volumetric PriMO + multi-domain embedding on the Armadillo, timed per stage.

Scene ``scenes/fig4.toml``: the 5,406-vertex Stanford Armadillo (full
11-bone skeleton, bone-heat weights), 300 centres, a 30-frame animation. Each
frame is solved once by PriMO (warm-started); the solved cells drive the
multi-domain embedding (the pipeline's own) and the trilinear cage
embedding; LBS and DQS pose the same skeleton. The paper reports 1.64 s a frame
for the volumetric solve and 0.07 s for the embedding.

Measures (``measures.csv``, one row per method): time per frame of each stage
(mean and median), PriMO iterations and energy, the volume change at the
most deformed frame and the largest over the animation, and the seam measure
(dihedral-angle change against rest) over the 3-ring band around every
domain seam at the most deformed frame.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from embedding.domains import seam_band
from primo.output import atomic_dir, atomic_write_text
from primo.reproduce.common import machine, one_blas_thread, precompute_reproduction, say, trilinear
from primo.reproduce.measures import frame_stats, seam_measure, volume_change, write_table
from primo.skinning import dqs, lbs

PAPER_PRIMO_MS = 1640.0
PAPER_EMBED_MS = 70.0
COLUMNS = ["method", "primo_ms_mean", "primo_ms_median", "embed_ms_mean", "embed_ms_median", "iterations_mean",
           "iterations_max", "energy_peak", "volume_change_peak_pct", "volume_change_max_abs_pct", "seam_max_deg",
           "seam_p99_deg", "seam_mean_deg", "paper_primo_ms", "paper_embed_ms"]


@one_blas_thread
def run(out_dir: Path) -> dict:
    """Run the reproduction into ``out_dir`` (one thread per BLAS/OpenMP pool, see :mod:`primo.threads`)."""
    from tqdm import tqdm

    from primo.render import render_meshes_grid

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    scene, pipe, note = precompute_reproduction("fig4: Armadillo, volumetric PriMO + multi-domain embedding", "fig4", None)
    m = pipe.model
    if m.n_vertices != 5406:
        note = f"shared Armadillo absent: built-in {m.name} ({m.n_vertices} vertices) used instead"
        say(note)
    tri = trilinear(pipe)
    n = pipe.n_frames
    V = {k: [] for k in ("multi", "trilinear", "lbs", "dqs")}
    ms = {k: [] for k in V}
    results = []
    pipe.frame(0)  # warm-up (first-call costs), then restart from rest
    pipe.reset()
    bar = tqdm(range(n), desc="  frames", unit="frame", mininterval=1.0)
    for f in bar:
        r = pipe.frame(f)
        if not np.isfinite(r.V).all():
            raise FloatingPointError(f"frame {f}: NaN in the deformed surface")
        results.append(r)
        V["multi"].append(r.V)
        ms["multi"].append(r.embed_ms)
        t0 = time.perf_counter()
        V["trilinear"].append(tri(r.R, r.t))
        ms["trilinear"].append((time.perf_counter() - t0) * 1e3)
        for name, fn in (("lbs", lbs), ("dqs", dqs)):
            t0 = time.perf_counter()
            V[name].append(fn(m.V, m.W, pipe.pose_R[f], pipe.pose_t[f]))
            ms[name].append((time.perf_counter() - t0) * 1e3)
        bar.set_postfix_str(f"primo {r.primo_ms:.0f} ms, embed {r.embed_ms:.1f} ms, {r.iterations} it")
    bar.close()
    fs = frame_stats(results)
    primo = np.array([r.primo_ms for r in results])
    # the most deformed frame: largest mean displacement of the multi-domain surface
    peak = int(np.argmax([np.linalg.norm(X - m.V, axis=1).mean() for X in V["multi"]]))
    band = seam_band(m.F, m.W, 3)
    rows = []
    for name in ("multi", "trilinear", "lbs", "dqs"):
        vol = np.array([volume_change(m.V, X, m.F) for X in V[name]]) * 100
        sm = seam_measure(m.V, V[name][peak], m.F, band)
        cage = name in ("multi", "trilinear")
        rows.append({
            "method": name,
            "primo_ms_mean": float(primo.mean()) if cage else None,
            "primo_ms_median": float(np.median(primo)) if cage else None,
            "embed_ms_mean": float(np.mean(ms[name])), "embed_ms_median": float(np.median(ms[name])),
            "iterations_mean": fs["iterations_mean"] if cage else None,
            "iterations_max": fs["iterations_max"] if cage else None,
            "energy_peak": float(results[peak].energy) if cage else None,
            "volume_change_peak_pct": float(vol[peak]), "volume_change_max_abs_pct": float(np.abs(vol).max()),
            "seam_max_deg": sm["max_deg"], "seam_p99_deg": sm["p99_deg"], "seam_mean_deg": sm["mean_deg"],
            "paper_primo_ms": PAPER_PRIMO_MS if name == "multi" else None,
            "paper_embed_ms": PAPER_EMBED_MS if name == "multi" else None,
        })
        say(f"{name:9s} embed {rows[-1]['embed_ms_mean']:.2f} ms, volume at peak {vol[peak]:+.2f} %, "
            f"seam max {sm['max_deg']:.1f} deg")

    shots = [f for f in (scene.output.pictures or [0, n // 2, n - 1]) if 0 <= f < n]
    with atomic_dir(out_dir) as tmp:
        table = write_table(tmp, rows, COLUMNS)
        items = [(V["multi"][f], m.F, {}, f"frame {f}") for f in shots]
        render_meshes_grid(tmp / "fig4_frames.png", items, views=["front"], ncols=len(items), cell_size=(300, 360),
                           title="fig4: PriMO + multi-domain embedding, frames of the animation")
        items = [(V[k][peak], m.F, {}, lab) for k, lab in
                 (("multi", "multi-domain"), ("trilinear", "trilinear cage"), ("lbs", "LBS"), ("dqs", "DQS"))]
        render_meshes_grid(tmp / "fig4_methods.png", items, views=["front", "left"], ncols=2, cell_size=(300, 340),
                           title=f"fig4: frame {peak} (most deformed), four embeddings of the same pose")
        _timing_plot(tmp / "fig4_timing.png", results)
        atomic_write_text(tmp / "README.md", _readme(scene, pipe, note, table, rows, fs, peak, shots,
                                                     time.perf_counter() - t_start))
    print(f"fig4: done in {time.perf_counter() - t_start:.1f} s -> {out_dir}", flush=True)
    return {"rows": rows}


def _timing_plot(path, results):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    f = np.arange(len(results))
    fig = Figure(figsize=(7.5, 3.6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    ax.semilogy(f, [r.primo_ms for r in results], "o-", ms=3, label="PriMO solve (ours)")
    ax.semilogy(f, [r.embed_ms for r in results], "s-", ms=3, label="embedding (ours)")
    ax.axhline(PAPER_PRIMO_MS, color="C0", ls="--", lw=1, label="paper: PriMO 1.64 s")
    ax.axhline(PAPER_EMBED_MS, color="C1", ls="--", lw=1, label="paper: embedding 0.07 s")
    ax.set_xlabel("frame")
    ax.set_ylabel("ms per frame")
    ax.legend(fontsize=8, ncol=2, loc="center right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=100, metadata={"Software": None})  # inside the atomic output folder


def _readme(scene, pipe, note, table, rows, fs, peak, shots, seconds) -> str:
    m = pipe.model
    r = {row["method"]: row for row in rows}
    mu = r["multi"]
    return f"""# Figure 4: volumetric PriMO with the multi-domain embedding on the Armadillo

`primo reproduce fig4` (scene `scenes/fig4.toml`, {seconds:.0f} s on {machine()}).

{m.name}: {m.n_vertices} vertices, {len(m.F)} triangles, {m.n_bones} bones{' — ' + note if note else ''}.
Cage {pipe.cage.n_cells} cells ({scene.cage.cells} along the longest axis, {len(pipe.handle_cells)} handle cells),
solver back-end {pipe.solver.backend}; {len(pipe.centres)} centres; {pipe.n_frames} frames, warm-started.
Times are per frame, in ms; volume in % of the rest volume; seam in degrees at frame {peak} (the most deformed).

{table}
![frames](fig4_frames.png)

![methods](fig4_methods.png)

![timing](fig4_timing.png)

## Against the paper

- Embedding: {mu['embed_ms_mean']:.2f} ms a frame against the paper's 70 ms — it agrees that the embedding is a
  negligible part of a frame. The paper does not say what it precomputes; ours keeps everything that
  does not change between frames (per-domain vertex-by-centre operators, the smoothing matrix), so a
  frame is a few small matrix products, and numpy's BLAS runs on one thread here.
- Volumetric solve: {mu['primo_ms_mean']:.0f} ms a frame (median {mu['primo_ms_median']:.0f}) against the paper's 1,640 ms, with
  {fs['iterations_mean']:.1f} Gauss-Newton iterations on average. The paper gives neither its cell count nor its
  solver; ours is a sparse direct solve (6x6 blocks, fixed pattern) of {pipe.cage.n_cells} cells, warm-started from
  the previous frame with small per-frame steps, so the ratio is not a like-for-like comparison. The paper's
  point, that the embedding costs little beside the nonlinear solve, holds: ratio
  {mu['primo_ms_mean'] / mu['embed_ms_mean']:.0f} here, {1640 / 70:.0f} in the paper.
- Baselines at the same pose: LBS volume {r['lbs']['volume_change_peak_pct']:+.2f} %, DQS {r['dqs']['volume_change_peak_pct']:+.2f} %,
  multi-domain {mu['volume_change_peak_pct']:+.2f} %, trilinear {r['trilinear']['volume_change_peak_pct']:+.2f} %. The PriMO-driven surfaces differ
  from the skinned ones by design: only the driven bones' cells are prescribed, the rest of the body
  (free cells) deforms as rigidly as the coupling energy allows.
"""
