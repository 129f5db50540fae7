"""Figure 2 of the paper: the interplay between fingers, single Euclidean RBF vs geodesic RBF vs multi-domain.

Scene ``scenes/fig2.toml``: the libigl hand bends its middle finger toward
the palm; every other bone is fixed. One PriMO cage solve drives the RBF
centres; the same centre displacements go through each embedding (all with
the same seam smoothing), and through linear blend skinning of the same
skeleton pose as the reference of what "should" move.

Measures (``measures.csv``):

* ``interplay_*``: displacement of the vertices that the skeleton keeps still
  (weights on the moving bones < 1e-3): largest and mean, in model units and in
  % of the bounding-box diagonal. ``other_fingers_max``: the same over those
  of them that do not belong to the bent finger's own metacarpal or the wrist
  (i.e. the other fingers and the thumb).
* ``contact_seam_*``: change of the dihedral angles against the rest surface
  in the band of 3 edge rings around the seams of the bent finger's domains
  (knuckle and finger joints): the crease / lack of smoothness there.
* ``volume_change_pct``; ``setup_ms`` and ``deform_ms`` of the embedding; the
  PriMO solve's ms, iterations and energy (shared by all rows).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from primo.output import atomic_dir, atomic_write_text
from primo.reproduce.common import (centre_displacements, closeup, displacement_colors, embedding_variant,
                                    load_reproduction_scene, machine, say, solve_frames)
from primo.reproduce.measures import (frame_stats, interplay, seam_band, seam_measure, static_vertices,
                                      volume_change, write_table)

#: Built-in hand (16 bones, no files) when ../shared/data is absent.
FALLBACK = {
    "model": {"character": "hand"},
    "cage": {"cells": 32, "handle_radius": 1.0},
    "animation": {
        "frames": 6,
        "fixed": ["palm", "thumb_1", "thumb_2", "thumb_3", "index_1", "index_2", "index_3",
                  "ring_1", "ring_2", "ring_3", "pinky_1", "pinky_2", "pinky_3"],
        "keys": [{"bone": "middle_1", "frames": [0, 5], "rotations": [[0, 0, 0], [60, 0, 0]]}],
    },
}

METHODS = (("single", "single Euclidean RBF"), ("geodesic", "single geodesic RBF"), ("multi", "multi-domain RBF"))
COLUMNS = ["method", "interplay_max", "interplay_mean", "interplay_max_pct", "interplay_mean_pct",
           "other_fingers_max", "contact_seam_max_deg", "contact_seam_p99_deg", "contact_seam_mean_deg",
           "volume_change_pct", "setup_ms", "deform_ms", "primo_ms", "iterations", "energy"]


def _ancestors(parents, bones):
    out = set()
    for b in bones:
        p = parents[b]
        while p >= 0:
            out.add(int(p))
            p = parents[p]
    return out - set(bones)


def run(out_dir: Path) -> dict:
    from primo.pipeline import bone_index, pipeline_precompute
    from primo.pose import descendants
    from primo.render import render_meshes_grid
    from primo.skinning import lbs

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    print("fig2: finger interplay (single Euclidean / single geodesic / multi-domain RBF)", flush=True)
    scene, note = load_reproduction_scene("fig2", FALLBACK)
    if note:
        say(note)
    pipe = pipeline_precompute(scene, progress=True)
    m = pipe.model
    keyed = [bone_index(m, k["bone"], "fig2") for k in scene.animation["keys"]]
    moving = descendants(pipe.parents, keyed)
    results = solve_frames(pipe, label="cage solve")
    last = results[-1]
    U = centre_displacements(pipe, last)
    fs = frame_stats(results)

    diag = float(np.linalg.norm(m.V.max(0) - m.V.min(0)))
    static = static_vertices(m.W, moving)
    own = _ancestors(pipe.parents, moving)
    dom = m.W.argmax(1)
    others = static & ~np.isin(dom, list(own))
    band = seam_band(m.F, m.W, moving, [b for b in range(m.n_bones) if b not in moving], rings=3)
    # centres that the skeleton keeps still: how much interplay the cage itself brings
    from embedding.sampling import barycentric_interpolate

    Wc = barycentric_interpolate(m.W, m.F, pipe.centres.fid, pipe.centres.B)
    cstat = Wc[:, moving].sum(1) < 1e-3
    centre_drag = float(np.linalg.norm(U[cstat], axis=1).max()) if cstat.any() else 0.0

    R, t = pipe.pose_R[-1], pipe.pose_t[-1]
    surfaces = [("lbs", "LBS (skeleton reference)", lbs(m.V, m.W, R, t), None, None)]
    for meth, label in METHODS:
        if meth == scene.embedding["method"]:
            emb, setup = pipe.embedding, pipe.setup_ms["embedding"]
        else:
            say(f"embedding {meth}: precompute")
            emb, setup = embedding_variant(pipe, method=meth)
        emb.deform(U)  # warm-up
        t0 = time.perf_counter()
        V = emb.deform(U).V
        surfaces.append((meth, label, V, setup, (time.perf_counter() - t0) * 1e3))
    # the multi-domain embedding with more smoothing: does the knuckle crease go?
    say("embedding multi, 10 smoothing iterations in a 4-ring band: precompute")
    emb, setup = embedding_variant(pipe, method="multi", smoothing_iterations=10, band=4)
    emb.deform(U)
    t0 = time.perf_counter()
    V = emb.deform(U).V
    surfaces.append(("multi_10it_band4", "multi-domain, 10 it, band 4", V, setup, (time.perf_counter() - t0) * 1e3))

    rows = []
    for meth, label, V, setup, dms in surfaces:
        ip = interplay(m.V, V, static, scale=diag)
        sm = seam_measure(m.V, V, m.F, band)
        rows.append({
            "method": meth, "interplay_max": ip["max"], "interplay_mean": ip["mean"],
            "interplay_max_pct": 100 * ip["max_rel"], "interplay_mean_pct": 100 * ip["mean_rel"],
            "other_fingers_max": interplay(m.V, V, others)["max"] if others.any() else None,
            "contact_seam_max_deg": sm["max_deg"], "contact_seam_p99_deg": sm["p99_deg"],
            "contact_seam_mean_deg": sm["mean_deg"], "volume_change_pct": 100 * volume_change(m.V, V, m.F),
            "setup_ms": setup, "deform_ms": dms,
            "primo_ms": None if meth == "lbs" else fs["primo_ms"],
            "iterations": None if meth == "lbs" else fs["iterations_max"],
            "energy": None if meth == "lbs" else fs["energy_last"],
        })
        say(f"{meth:9s} interplay max {ip['max']:.4g} ({100 * ip['max_rel']:.2f} % of diag), "
            f"contact seam max {sm['max_deg']:.1f} deg")

    with atomic_dir(out_dir) as tmp:
        table = write_table(tmp, rows, COLUMNS)
        vmax = 0.02 * diag
        moving_v = ~static
        items = []
        for meth, label, V, _, _ in surfaces[:4]:
            d = np.linalg.norm(V - m.V, axis=1)
            items.append((V, m.F, {"vertex_colors": displacement_colors(d, vmax, grey_mask=moving_v)}, label))
        front = (0.0, 0.0, 1.0)  # the palm faces +Z
        render_meshes_grid(tmp / "fig2.png", items, views=[(0.0, 0.0, 1.0), (1.0, 0.0, 0.25)], ncols=2,
                           front=front, cell_size=(330, 400),
                           title=f"fig2: middle finger bent 60 deg; colour = displacement of still vertices (0..{vmax:.3g})")
        # close-up of the knuckle (contact region)
        # only the bent finger and its metacarpal, so that the other fingers do not hide the knuckle
        j = m.C[m.BE[keyed[0], 0]]
        radius = 0.2 * diag
        ids, Fs = closeup(m.V, m.F, j, radius)
        keep = np.isin(dom[ids], list(moving) + list(own & set(dom[band].tolist())))[Fs].all(1)
        ids2 = np.unique(Fs[keep])
        remap = -np.ones(len(ids), dtype=np.int64)
        remap[ids2] = np.arange(len(ids2))
        Fs2 = remap[Fs[keep]]
        close = []
        for meth, label, V, _, _ in surfaces:
            col = np.where(band[ids][ids2][:, None], [0.62, 0.75, 0.90], [0.80, 0.78, 0.74])
            close.append((V[ids][ids2], Fs2, {"vertex_colors": col}, label))
        render_meshes_grid(tmp / "fig2_contact.png", close, views=[(1.0, 0.0, 0.25), (-1.0, 0.0, 0.25)], ncols=2,
                           front=front, cell_size=(300, 320), cull=False,
                           title="fig2: the bent finger and its metacarpal; measured seam band tinted")
        r = {row["method"]: row for row in rows}
        md = _readme(scene, m, note, table, r, centre_drag, diag, len(pipe.centres), pipe, fs,
                     time.perf_counter() - t_start)
        atomic_write_text(tmp / "README.md", md)
    print(f"fig2: done in {time.perf_counter() - t_start:.1f} s -> {out_dir}", flush=True)
    return {"rows": rows}


def _readme(scene, m, note, table, r, centre_drag, diag, n_centres, pipe, fs, seconds) -> str:
    s, g, mu = r["single"], r["geodesic"], r["multi"]
    if s["other_fingers_max"] > 3 * max(g["other_fingers_max"], mu["other_fingers_max"]):
        verdict_interplay = (
            "agrees with the paper: the single Euclidean RBF drags the other fingers "
            f"(largest {s['other_fingers_max']:.3g}, {s['interplay_max_pct']:.2f} % of the diagonal), "
            f"the geodesic RBF ({g['other_fingers_max']:.3g}) and the multi-domain RBF ({mu['other_fingers_max']:.3g}) barely do")
    else:
        verdict_interplay = (
            f"partly agrees. The multi-domain RBF drags the still vertices least (largest {mu['interplay_max']:.3g}, "
            f"mean {mu['interplay_mean']:.2g}) against the single Euclidean RBF ({s['interplay_max']:.3g}, mean "
            f"{s['interplay_mean']:.2g}), as in the paper. But the single geodesic RBF drags them about as much as the "
            f"Euclidean one ({g['interplay_max']:.3g}, mean {g['interplay_mean']:.2g}), which the paper does not show. The "
            "picture says why: the dragged vertices are mostly fingertips and the wrist, far from the bent finger in "
            "either metric. A single system has one global linear term (B x + b); the bent finger's large "
            "displacements tilt it, the Gaussians cancel it only at the centres, and at the extremities, between "
            "and beyond the last centres, the residue shows whatever the distance. Per-domain systems have their "
            "own linear term, so a still domain stays still. The paper's hand, centres and sigma are unknown; a "
            "denser sampling at the tips, or a geodesic RBF without the global linear term, would behave differently")
    if mu["contact_seam_p99_deg"] < g["contact_seam_p99_deg"]:
        smooth_text = (
            f"agrees with the paper: in the knuckle band the multi-domain embedding changes the dihedral angles less "
            f"(p99 {mu['contact_seam_p99_deg']:.1f} deg, max {mu['contact_seam_max_deg']:.1f}) than the geodesic RBF "
            f"(p99 {g['contact_seam_p99_deg']:.1f}, max {g['contact_seam_max_deg']:.1f}).")
    else:
        smooth_text = (
            f"disagrees with the paper. In the knuckle band the multi-domain embedding is the least smooth "
            f"(dihedral change p99 {mu['contact_seam_p99_deg']:.1f} deg, max {mu['contact_seam_max_deg']:.1f}) against the "
            f"geodesic RBF (p99 {g['contact_seam_p99_deg']:.1f}, max {g['contact_seam_max_deg']:.1f}) and the Euclidean one "
            f"(p99 {s['contact_seam_p99_deg']:.1f}); LBS, {r['lbs']['contact_seam_p99_deg']:.1f}, has the skeleton's own crease. "
            "The knuckle is a domain seam: the finger's and the palm's RBFs are fitted separately, each is "
            "nearly rigid, and the 60-degree bend between them is left to the seam smoothing, which with "
            f"{scene.embedding['smoothing_iterations']} iterations in a {scene.embedding['band']}-ring band cannot spread it "
            "smoothly; a single RBF spans the seam with one smooth field. The interplay and the contact "
            "smoothness trade against each other here. With 10 iterations in a 4-ring band (row "
            f"`multi_10it_band4`) the multi-domain p99 becomes {r['multi_10it_band4']['contact_seam_p99_deg']:.1f} deg "
            f"and its interplay max {r['multi_10it_band4']['interplay_max']:.3g}.")
    return f"""# Figure 2: finger interplay

`primo reproduce fig2` (scene `scenes/fig2.toml`, {seconds:.0f} s on {machine()}).

Model: {m.name}, {m.n_vertices} vertices, {len(m.F)} triangles, {m.n_bones} bones{' — ' + note if note else ''}.
The middle finger bends 60 degrees toward the palm at the knuckle over {pipe.n_frames} frames; every
other bone is fixed. Cage: {pipe.cage.n_cells} cells ({scene.cage['cells']} along the longest axis), PriMO
{fs['primo_ms']:.0f} ms a frame, at most {fs['iterations_max']} Gauss-Newton iterations. {n_centres} Poisson-disk
centres; every embedding gets the same centre displacements and the same seam smoothing
({scene.embedding['smoothing_iterations']} cotangent iterations of the {scene.embedding['smoothing']}, band {scene.embedding['band']}).
LBS of the same skeleton pose is the reference for what should move.

{table}
Units: model units (bounding-box diagonal {diag:.3g}); `_pct` in % of the diagonal; angles in degrees.
"interplay" is over the vertices the skeleton keeps still (weights on the bent finger's bones
< 1e-3); `other_fingers_max` leaves out the finger's own metacarpal and the wrist. The cage itself
moves the still centres by at most {centre_drag:.3g}, so interplay above that comes from the embedding.

![fig2](fig2.png)

Colour: displacement of the still vertices (dark = dragged); the bent finger's vertices are grey.

![contact](fig2_contact.png)

## Against the paper

- Interplay: {verdict_interplay}.
- Smoothness at the contact regions: {smooth_text}
- The paper's figure is a picture only (no numbers, no model size); its hand, weights and rotation
  are unknown, so only the qualitative contrast can be compared.
"""
