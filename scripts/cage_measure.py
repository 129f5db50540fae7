"""Measurements behind results/cage/README.md: the topology-aware cage against one cell per voxel.

    PYTHONPATH=. python scripts/cage_measure.py [--out results/cage] [--repeats 3]

Writes measurements.json and limbs.png. Timings are medians over repeats with one BLAS thread.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import primo.cage as pc
from primo.cage import CageWarning, TrilinearEmbedding, rigid_transform_points
from primo.energy import rodrigues
from primo.solver import PrimoSolver

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"

HAND_SCENE = """
[model]
character = "hand"
[cage]
cells = 24
[embedding]
method = "{method}"
[animation]
frames = 4
fixed = ["palm"]
[[animation.keys]]
bone = "middle_1"
frames = [0, 3]
rotations = [[0, 0, 0], [60, 0, 0]]
[output]
meshes = "none"
"""


def voxelize(V, F, split, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CageWarning)
        return pc.voxelize(V, F, split=split, **k)


def median_time(f, repeats):
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), out


def solve(c, fixed, drive, R, pivot):
    hc = np.concatenate([fixed, drive])
    hR = np.concatenate([np.tile(np.eye(3), (len(fixed), 1, 1)), np.tile(R, (len(drive), 1, 1))])
    cc = c.centres[drive]
    ht = np.concatenate([np.zeros((len(fixed), 3)), (cc - pivot) @ R.T + pivot - cc])
    return PrimoSolver(c, hc).solve(hR, ht)


def moved(c, res, V):
    """Vertex displacements under the cage's own motion (each vertex with its cell) and trilinear."""
    return {"rigid": np.linalg.norm(rigid_transform_points(c, res.R, res.t, V, c.vertex_cells) - V, axis=1),
            "trilinear": np.linalg.norm(TrilinearEmbedding(c, V, cells=c.vertex_cells)(res.R, res.t) - V, axis=1)}


# ----------------------------------------------------------------------------- models

def comb(n_limbs=4, r=0.1, gap_in_widths=1 / 20, length=1.5, n_vertices=8000):
    """A torso with parallel limbs ``gap_in_widths`` of a limb width apart (each limb blends with the torso only)."""
    from primo.models import _implicit as im

    gap = 2 * r * gap_in_widths
    ys = (np.arange(n_limbs) - (n_limbs - 1) / 2) * (2 * r + gap)
    torso = im.Ellipsoid((-0.25, 0.0, 0.0), (0.35, abs(ys).max() + r + 0.05, 0.16))
    limbs = [im.RoundCone((-0.1, float(y), 0.0), (length, float(y), 0.0), r, r * 0.9) for y in ys]
    V, F = im.polygonize(im.Fan(torso, limbs, [0.03] * n_limbs), gap / 2.5)
    V, F = im.largest_component(V, F)
    V, F = im.to_vertex_count(V, F, n_vertices)
    return V, F, ys


def u_tube(gap):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_cage_split import u_tube as make

    return make(radius=0.12, gap=gap)


# ----------------------------------------------------------------------------- experiments

def limbs_comb(V, F, ys, split):
    c = voxelize(V, F, split, cells_per_axis=24)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    lab = np.argmin(np.abs(V[:, 1:2] - ys[None]), axis=1)
    lab[V[:, 0] < 0.3] = -1
    al = np.argmin(np.abs(c.anchors[:, 1:2] - ys[None]), axis=1)
    x = c.anchors[:, 0]
    res = solve(c, np.flatnonzero(x < 0.2), np.flatnonzero((x > 0.5) & np.isin(al, [0, 2])),
                rodrigues(np.array([0.0, -np.pi / 2, 0.0])), np.array([0.5, 0.0, 0.0]))
    out = {"cells": c.n_cells, "split_voxels": c.report["split_voxels"], "glued_cells": len(c.report["glued"]),
           "stop": res.stop_reason}
    W = {}
    for how, mv in moved(c, res, V).items():
        out[f"held_max_drift_{how}"] = float(mv[np.isin(lab, [1, 3])].max() / diag)
        W[how] = mv
    return out, c, res


def limbs_u(gap, split):
    V, F = u_tube(gap)
    c = voxelize(V, F, split, cells_per_axis=24)
    x, y = c.anchors[:, 0], c.anchors[:, 1]
    drive = np.flatnonzero((x > 0.5) & (y > 0))
    res = solve(c, np.flatnonzero(x < 0.3), drive, rodrigues(np.array([0.0, 0.0, np.pi / 2])),
                np.array([0.5, y[drive].mean(), 0.0]))
    held = (V[:, 1] < 0) & (V[:, 0] > 0.3)
    out = {"gap_in_cells": round(gap / c.h, 3), "cells": c.n_cells, "split_voxels": c.report["split_voxels"],
           "stop": res.stop_reason}
    for how, mv in moved(c, res, V).items():
        out[f"held_max_move_over_length_{how}"] = float(mv[held].max() / 2.0)
    return out


def hand_cage(split, web_cells):
    from primo.models.characters import hand_like, nearest_bone
    from primo.models.weights import point_segment_distances

    m = hand_like()
    names = m.bone_names
    diag = float(np.linalg.norm(m.V.max(0) - m.V.min(0)))
    knuckle = m.C[m.BE[names.index("middle_1"), 0]]
    vb = nearest_bone(m.V, m.C, m.BE)
    c = voxelize(m.V, m.F, split, cells_per_axis=24)
    D, _ = point_segment_distances(c.anchors, m.C[m.BE[:, 0]], m.C[m.BE[:, 1]])
    y = c.anchors[:, 1]
    web = knuckle[1] + web_cells * c.h
    drive = np.flatnonzero((y >= web) & np.isin(D.argmin(1), [names.index(f"middle_{i}") for i in (1, 2, 3)]))
    res = solve(c, np.flatnonzero(y < web), drive, rodrigues(np.array([np.pi / 3, 0.0, 0.0])), knuckle)
    out = {"cells": c.n_cells, "stop": res.stop_reason}
    for how, mv in moved(c, res, m.V).items():
        for f in ("index", "ring"):
            out[f"{f}_max_drift_{how}"] = float(mv[np.isin(vb, [names.index(f"{f}_{i}") for i in (1, 2, 3)])].max() / diag)
    return out


def hand_scene(method, split):
    """The built-in hand through the whole pipeline (handles from the rig: cells nearest a bone within one cell)."""
    from primo.models.characters import nearest_bone
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene

    orig = pc.voxelize

    def patched(*a, **k):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CageWarning)
            return orig(*a, split=split, **k)

    pc.voxelize = patched
    try:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "hand.toml"
            p.write_text(HAND_SCENE.format(method=method))
            t = time.perf_counter()
            pipe = pipeline_precompute(load_scene(p))
            setup = time.perf_counter() - t
            r = pipe.frame(pipe.n_frames - 1)
    finally:
        pc.voxelize = orig
    m = pipe.model
    nb = nearest_bone(m.V, m.C, m.BE)
    diag = float(np.linalg.norm(m.V.max(0) - m.V.min(0)))
    mv = np.linalg.norm(r.V - m.V, axis=1) / diag
    out = {"cells": pipe.cage.n_cells, "setup_s": round(setup, 3), "cage_ms": round(pipe.setup_ms["cage"], 1)}
    for f in ("index", "ring", "pinky", "thumb"):
        out[f"{f}_max_drift"] = float(mv[np.isin(nb, [m.bone_names.index(f"{f}_{i}") for i in (1, 2, 3)])].max())
    return out


def counts(models, sizes, repeats):
    rows = []
    for name, (V, F) in models.items():
        for n in sizes:
            t0, c0 = median_time(lambda: voxelize(V, F, False, cells_per_axis=n), repeats)
            t1, c1 = median_time(lambda: voxelize(V, F, True, cells_per_axis=n), repeats)
            r = c1.report
            rows.append({"model": name, "vertices": len(V), "cells_along": n, "cells_before": c0.n_cells,
                         "cells_after": c1.n_cells, "split_voxels": r["split_voxels"],
                         "pieces_in_split_voxels": r["pieces_in_split_voxels"],
                         "sliver_voxels_dropped": r.get("sliver_voxels_dropped", 0),
                         "merged_pieces": r["merged_pieces"],
                         "glued_before": len(c0.report["glued"]), "glued_after": len(r["glued"]),
                         "voxelize_s_before": round(t0, 3), "voxelize_s_after": round(t1, 3)})
            print(rows[-1], flush=True)
    return rows


def picture(path, V, F, cages):
    from primo.render import render_meshes_grid

    items = [(V, F, {}, "rest")]
    for title, (c, res) in cages.items():
        W = TrilinearEmbedding(c, V, cells=c.vertex_cells)(res.R, res.t)
        items.append((W, F, {}, title))
    render_meshes_grid(path, items, views=((0.35, -1.0, 0.8),), ncols=3, up=(0, 0, 1), front=(0, -1, 0),
                       cell_size=(440, 400),
                       title="limbs 1/20 of a width apart, 24 cells: two limbs curled, the two between held at the root")


def main(argv=None):
    from threadpoolctl import threadpool_limits

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/cage")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"loadavg_start": open("/proc/loadavg").read().split()[:3]}
    with threadpool_limits(1):
        from primo.models.characters import armadillo_like, hand_like
        from primo.models.io import read_mesh
        from primo.models.paper import builtin_armadillo

        Vc, Fc, ys = comb()
        res["comb"] = {}
        cages = {}
        for split in (False, True):
            r, c, s = limbs_comb(Vc, Fc, ys, split)
            res["comb"]["split" if split else "one_cell_per_voxel"] = r
            cages["one cell per voxel" if not split else "topology-aware"] = (c, s)
            print("comb", split, r, flush=True)
        try:
            picture(out / "limbs.png", Vc, Fc, cages)
        except Exception as e:  # a picture is a bonus; say why it is missing
            print(f"picture skipped: {e}")
        res["u_tube"] = {f"{g:g}_widths": {("split" if s else "one_cell_per_voxel"): limbs_u(0.24 * g, s)
                                            for s in (False, True)} for g in (1 / 10, 1 / 20)}
        print(res["u_tube"], flush=True)
        res["hand_cage"] = {f"web_{w:g}_cells": {("split" if s else "one_cell_per_voxel"): hand_cage(s, w)
                                                 for s in (False, True)} for w in (1.0, 2.0)}
        print(res["hand_cage"], flush=True)
        res["hand_scene"] = {f"{m}_{'split' if s else 'one_cell_per_voxel'}": hand_scene(m, s)
                             for m in ("trilinear", "multi") for s in (False, True)}
        print(res["hand_scene"], flush=True)
        models = {"hand_like": (hand_like().V, hand_like().F), "armadillo_like": (armadillo_like().V, armadillo_like().F),
                  "builtin_armadillo": (builtin_armadillo().V, builtin_armadillo().F), "comb_1/20": (Vc, Fc)}
        res["counts"] = counts(models, [24], a.repeats)
        stanford = {}
        for f in ("armadillo_5k.obj", "armadillo.obj"):
            if (DATA / f).exists():
                stanford[f] = read_mesh(DATA / f)
        res["counts"] += counts(stanford, [16, 24, 32, 40], a.repeats)
    res["loadavg_end"] = open("/proc/loadavg").read().split()[:3]
    (out / "measurements.json").write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    sys.exit(main())
