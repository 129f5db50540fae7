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
  PriMO solve's ms, iterations and energy (shared by all rows); the sigma
  rule, the widths, the largest estimated condition number and the number of
  domains of each embedding.

Beside the paper's three methods the table has variants of the multi-domain
embedding on the same centre displacements: the sigma rules (the spacing rule
with factor 1, the scenes' old default, and the paper's mean pairwise
distance), the three smoothing modes, per-domain quota sampling and a wider
band with more iterations; and the geodesic RBF with exact instead of heat
geodesics. ``sigma.csv`` shows the sigma rules on the Table 1 model's bend
(:func:`primo.reproduce.table1.lbs_centre_frames`) as well, ``domains.csv``
plain against quota sampling on the hand and on a 32-bone chain.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from embedding.baselines import centre_geodesics, single_rbf_precompute
from embedding.domains import MIN_CENTRES, seam_band
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import barycentric_interpolate, poisson_disk_centres, poisson_disk_quota_centres
from embedding.surface import surface_precompute
from primo.errors import InputError
from primo.models.characters import capsule_model
from primo.models.paper import table1_model
from primo.output import atomic_dir, atomic_write_text
from primo.pose import descendants
from primo.reproduce.common import (centre_displacements, closeup, displacement_colors, embedding_variant, machine,
                                    precompute_reproduction, quota_centres, say, solve_frames)
from primo.reproduce.measures import (frame_stats, interplay, markdown_table, seam_measure, static_vertices,
                                      volume_change, write_table)
from primo.reproduce.table1 import bend_pose, lbs_centre_frames
from primo.skinning import lbs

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
#: (row, label, [embedding] changes): variants on the same centre displacements. "quota" resamples the centres.
VARIANTS = (
    ("geodesic_exact", "geodesic RBF, exact geodesics", {"method": "geodesic", "geodesics": "exact"}),
    ("geodesic_sigma_x2", "geodesic RBF, sigma 2 x spacing", {"method": "geodesic", "sigma_factor": 2.0}),
    ("multi_sigma_x1", "multi, sigma 1 x spacing", {"sigma_factor": 1.0}),
    ("multi_sigma_paper", "multi, paper's sigma", {"sigma": "paper"}),
    ("single_sigma_paper", "single, paper's sigma", {"method": "single", "sigma": "paper"}),
    ("multi_positions", "multi, smoothing positions (paper)", {"smoothing": "positions"}),
    ("multi_rest_corrected", "multi, rest-corrected", {"smoothing": "rest-corrected"}),
    ("multi_band4_20it", "multi, band 4, 20 it", {"band": 4, "smoothing_iterations": 20}),
    ("multi_quota", "multi, quota sampling", {"sampling": "quota"}),
    ("multi_quota_band4_20it", "multi, quota, band 4, 20 it", {"sampling": "quota", "band": 4, "smoothing_iterations": 20}),
)
COLUMNS = ["method", "interplay_max", "interplay_mean", "interplay_max_pct", "interplay_mean_pct",
           "other_fingers_max", "contact_seam_max_deg", "contact_seam_p99_deg", "contact_seam_mean_deg",
           "unsmoothed_p99_deg", "volume_change_pct", "sigma_rule", "sigma_min", "sigma_max", "cond_max", "domains",
           "setup_ms", "deform_ms", "primo_ms", "iterations", "energy", "note"]


SIGMA_COLUMNS = ["model", "method", "sigma_rule", "sigma_min", "sigma_max", "cond_max", "domains", "seam_p99_deg",
                 "unsmoothed_p99_deg", "interplay_max_pct", "note"]
DOMAIN_COLUMNS = ["model", "bones", "centres", "sampling", "min_centres", "domains", "merges", "smallest_domain",
                  "bent_bone_merged", "seam_p99_deg", "interplay_max_pct", "cond_max", "first_merge"]


def _unclamped(pipe):
    """The scene's multi-domain embedding smoothed with raw cotangent weights; how many band weights the clamp raises."""
    m, c, e = pipe.model, pipe.centres, pipe.scene.embedding
    raw = surface_precompute(m.V, m.F, clamp=None)
    t = time.perf_counter()
    kw = {} if e.sigma_factor is None else {"sigma_factor": e.sigma_factor}
    emb = multi_domain_rbf_precompute(m.V, m.F, m.W, c.C, c.fid, c.B, surface=raw, band=e.band,
                                      smoothing_iterations=e.smoothing_iterations, smooth=e.smoothing, **kw)
    setup = (time.perf_counter() - t) * 1e3
    band = emb.partition.band_mask
    idx = np.flatnonzero(band)
    W = raw.cot[idx][:, idx]
    return emb, setup, f"{int((W.data < 1e-3).sum())} of {W.nnz}"


def geodesic_difference(pipe) -> dict:
    """Heat against exact geodesics from the pipeline's centres to every vertex: relative differences and times."""
    c, V = pipe.centres, pipe.model.V
    t0 = time.perf_counter()
    _, H = centre_geodesics(V, pipe.model.F, c.fid, c.B, geodesics="heat", progress=True)
    t1 = time.perf_counter()
    _, X = centre_geodesics(V, pipe.model.F, c.fid, c.B, geodesics="exact", progress=True)
    t2 = time.perf_counter()
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    far = X > 0.05 * diag  # relative error is meaningless at the source
    rel = np.abs(H[far] - X[far]) / X[far]
    return {"heat_s": t1 - t0, "exact_s": t2 - t1, "median_rel": float(np.median(rel)),
            "p95_rel": float(np.percentile(rel, 95)), "max_rel": float(rel.max()),
            "mean_abs_pct_diag": float(100 * np.abs(H - X).mean() / diag), "pairs": int(far.sum())}


def _bend_measures(V, F, W, c, emb):
    """Seam p99 and interplay of the Table 1 bend (one extremity bone, 60 degrees, LBS of the centres)."""
    bone, _, _ = bend_pose(V, F, W)
    U = lbs_centre_frames(V, F, W, c.C, c.fid, c.B, 1)[0]
    r = emb.deform(U)
    others = [b for b in range(W.shape[1]) if b != bone]
    band = seam_band(F, W, 3, between=([bone], others))
    still = W[:, bone] < 1e-3
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    return {"seam_p99_deg": seam_measure(V, r.V, F, band)["p99_deg"],
            "unsmoothed_p99_deg": seam_measure(V, V + r.D, F, band)["p99_deg"],
            "interplay_max_pct": 100 * interplay(V, r.V, still)["max"] / diag}


def table1_sigma_rows(n: int = 350) -> list[dict]:
    """The sigma rules on the Table 1 model (its bend, ``n`` centres): widths, conditioning, seam, interplay."""
    try:
        model = table1_model()
    except InputError as ex:
        return [{"model": "table1", "note": f"skipped: {ex}"}]
    V, F, W = model.V, model.F, model.W
    c = poisson_disk_centres(V, F, n, seed=0)
    rows = []
    for label, kw in (("spacing x1", {"sigma_factor": 1.0}), ("spacing x2 (default)", {}), ("paper", {"sigma": "paper"})):
        for method in ("multi", "single"):
            row = {"model": f"{model.name}, {n} centres", "method": method, "sigma_rule": label}
            try:
                if method == "multi":
                    emb = multi_domain_rbf_precompute(V, F, W, c.C, c.fid, c.B, min_centres=5, **kw)
                else:
                    emb = single_rbf_precompute(V, c.C, **kw)
            except ValueError as ex:
                row["note"] = "refused: " + str(ex).split(";")[0]
                rows.append(row)
                continue
            row.update({"sigma_min": float(emb.sigmas.min()), "sigma_max": float(emb.sigmas.max()),
                        "cond_max": float(emb.conds.max()), "domains": len(emb.sigmas), **_bend_measures(V, F, W, c, emb)})
            rows.append(row)
    return rows


def small_domain_rows(hand) -> list[dict]:
    """Plain against per-domain quota sampling: domains kept, merges, seam and interplay of a bend."""
    Vc, Fc, Wc = capsule_model(60, n_bones=32)
    cases = [(hand.name, hand.V, hand.F, hand.W, list(hand.bone_names), 300),
             ("32-bone chain (synthetic capsule)", Vc, Fc, Wc, [f"seg{k}" for k in range(32)], 330)]
    rows = []
    for name, V, F, W, names, n in cases:
        for sampling in ("poisson", "quota"):
            if sampling == "quota":
                c = poisson_disk_quota_centres(V, F, W, n, minimum=MIN_CENTRES, seed=0)
            else:
                c = poisson_disk_centres(V, F, n, seed=0)
            emb = multi_domain_rbf_precompute(V, F, W, c.C, c.fid, c.B, centre_bone=c.bone,
                                              bone_names=names if len(names) == W.shape[1] else None)
            p = emb.partition

            bent = bend_pose(V, F, W)[0]
            rows.append({"bent_bone_merged": any(len(b) > 1 and bent in b for b in p.domain_bones),"model": name, "bones": int(W.shape[1]), "centres": n, "sampling": sampling,
                         "min_centres": MIN_CENTRES, "domains": p.n_domains, "merges": len(p.merges),
                         "smallest_domain": int(p.centres_per_domain.min()), "cond_max": float(emb.conds.max()),
                         "first_merge": str(p.merges[0]) if p.merges else "",
                         **{k: v for k, v in _bend_measures(V, F, W, c, emb).items() if k != "unsmoothed_p99_deg"}})
    return rows


def _ancestors(parents, bones):
    out = set()
    for b in bones:
        p = parents[b]
        while p >= 0:
            out.add(int(p))
            p = parents[p]
    return out - set(bones)


def run(out_dir: Path) -> dict:
    from primo.render import render_meshes_grid

    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    scene, pipe, note = precompute_reproduction("fig2: finger interplay (single Euclidean / single geodesic / "
                                                "multi-domain RBF)", "fig2", FALLBACK)
    m = pipe.model
    keyed = pipe.keyed_bones.tolist()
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
    band = seam_band(m.F, m.W, 3, between=(moving, [b for b in range(m.n_bones) if b not in moving]))
    # centres that the skeleton keeps still: how much interplay the cage itself brings

    Wc = barycentric_interpolate(m.W, m.F, pipe.centres.fid, pipe.centres.B)
    cstat = Wc[:, moving].sum(1) < 1e-3
    centre_drag = float(np.linalg.norm(U[cstat], axis=1).max()) if cstat.any() else 0.0

    R, t = pipe.pose_R[-1], pipe.pose_t[-1]
    surfaces = [("lbs", "LBS (skeleton reference)", lbs(m.V, m.W, R, t), None, None, None, None)]
    quota = None
    for meth, label, changes in [(mm, ll, {"method": mm}) for mm, ll in METHODS] + list(VARIANTS):
        if changes == {"method": scene.embedding.method}:
            emb, setup, Uv = pipe.embedding, pipe.setup_ms["embedding"], U
        else:
            say(f"embedding {meth}: precompute")
            try:
                if changes.get("sampling") == "quota":
                    quota = quota or quota_centres(pipe, last)
                    emb, setup = embedding_variant(pipe, centres=quota[0], **changes)
                    Uv = quota[1]
                else:
                    emb, setup = embedding_variant(pipe, **changes)
                    Uv = U
            except ValueError as ex:  # e.g. a sigma whose system the condition guard refuses
                say(f"  {meth}: refused: {ex}")
                surfaces.append((meth, label, None, None, None, None, str(ex).split(";")[0]))
                continue
        emb.deform(Uv)  # warm-up
        t0 = time.perf_counter()
        r = emb.deform(Uv)
        surfaces.append((meth, label, r.V, setup, (time.perf_counter() - t0) * 1e3, (emb, r), None))
    # the raw (partly negative) cotangent weights instead of the clamped ones, all else the scene's
    emb, setup, clamped = _unclamped(pipe)
    r = emb.deform(U)
    surfaces.append(("multi_unclamped", "multi, raw cotangents", r.V, setup, None, (emb, r),
                     f"{clamped} band weights below the clamp (1e-3)"))

    rows = []
    for meth, label, V, setup, dms, er, note_ in surfaces:
        if V is None:
            rows.append({"method": meth, "note": note_})
            continue
        ip = interplay(m.V, V, static, scale=diag)
        sm = seam_measure(m.V, V, m.F, band)
        row = {
            "method": meth, "interplay_max": ip["max"], "interplay_mean": ip["mean"],
            "interplay_max_pct": 100 * ip["max_rel"], "interplay_mean_pct": 100 * ip["mean_rel"],
            "other_fingers_max": interplay(m.V, V, others)["max"] if others.any() else None,
            "contact_seam_max_deg": sm["max_deg"], "contact_seam_p99_deg": sm["p99_deg"],
            "contact_seam_mean_deg": sm["mean_deg"], "volume_change_pct": 100 * volume_change(m.V, V, m.F),
            "setup_ms": setup, "deform_ms": dms,
            "primo_ms": None if meth == "lbs" else fs["primo_ms"],
            "iterations": None if meth == "lbs" else fs["iterations_max"],
            "energy": None if meth == "lbs" else fs["energy_last"], "note": note_,
        }
        if er is not None:
            emb, res = er
            row.update({"unsmoothed_p99_deg": seam_measure(m.V, m.V + res.D, m.F, band)["p99_deg"],
                        "sigma_rule": emb.sigma_rule.split(" between")[0].replace("sigma = ", ""),
                        "sigma_min": float(np.min(emb.sigmas)), "sigma_max": float(np.max(emb.sigmas)),
                        "cond_max": float(np.max(emb.conds)),
                        "domains": emb.partition.n_domains if emb.partition is not None else 1})
        rows.append(row)
        say(f"{meth:22s} interplay max {ip['max']:.4g} ({100 * ip['max_rel']:.2f} % of diag), "
            f"contact seam p99 {sm['p99_deg']:.1f} deg")
    geo = geodesic_difference(pipe)
    say(f"heat vs exact geodesics: median {100 * geo['median_rel']:.2f} %, p95 {100 * geo['p95_rel']:.2f} %, "
        f"{geo['heat_s']:.1f} s against {geo['exact_s']:.1f} s")
    say("sigma rules on the Table 1 model")
    sigma_rows = table1_sigma_rows()
    say("small domains: plain and quota sampling on the hand and a 32-bone chain")
    domain_rows = small_domain_rows(m)
    surfaces = [x for x in surfaces if x[2] is not None]

    with atomic_dir(out_dir) as tmp:
        table = write_table(tmp, rows, COLUMNS)
        vmax = 0.02 * diag
        moving_v = ~static
        items = []
        for meth, label, V, *_ in surfaces[:4]:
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
        shown = ("lbs", "single", "geodesic", "multi", "multi_band4_20it", "multi_quota_band4_20it")
        for meth, label, V, *_ in [x for x in surfaces if x[0] in shown]:
            col = np.where(band[ids][ids2][:, None], [0.62, 0.75, 0.90], [0.80, 0.78, 0.74])
            close.append((V[ids][ids2], Fs2, {"vertex_colors": col}, label))
        render_meshes_grid(tmp / "fig2_contact.png", close, views=[(1.0, 0.0, 0.25), (-1.0, 0.0, 0.25)], ncols=2,
                           front=front, cell_size=(300, 320), cull=False,
                           title="fig2: the bent finger and its metacarpal; measured seam band tinted")
        sigma_table = write_table(tmp, sigma_rows, SIGMA_COLUMNS, name="sigma")
        domain_table = write_table(tmp, domain_rows, DOMAIN_COLUMNS, name="domains")
        r = {row["method"]: row for row in rows}
        md = _readme(scene, m, note, table, r, centre_drag, diag, len(pipe.centres), pipe, fs,
                     time.perf_counter() - t_start, geo=geo, sigma_table=sigma_table, domain_table=domain_table)
        atomic_write_text(tmp / "README.md", md)
    print(f"fig2: done in {time.perf_counter() - t_start:.1f} s -> {out_dir}", flush=True)
    return {"rows": rows}


MAIN = ["method", "interplay_max", "interplay_mean", "other_fingers_max", "contact_seam_max_deg", "contact_seam_p99_deg",
        "contact_seam_mean_deg", "unsmoothed_p99_deg", "volume_change_pct", "setup_ms", "deform_ms"]
DETAIL = ["method", "sigma_rule", "sigma_min", "sigma_max", "cond_max", "domains", "note"]


def _readme(scene, m, note, table, r, centre_drag, diag, n_centres, pipe, fs, seconds, *, geo, sigma_table,
            domain_table) -> str:
    rows = list(r.values())

    def v(row, col="contact_seam_p99_deg", fmt=".1f"):
        x = r.get(row, {}).get(col)
        return "refused" if x is None else format(x, fmt)

    s, g, mu = r["single"], r["geodesic"], r["multi"]
    ge = r.get("geodesic_exact", {})
    fix = r["multi_quota_band4_20it"]
    wide = r["multi_band4_20it"]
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
            "dragged vertices are mostly fingertips and the wrist, far from the bent finger in either metric: a single "
            "system has one global linear term (B x + b) that the bent finger tilts, and at the extremities, beyond the "
            "last centres, the residue shows whatever the distance. Per-domain systems have their own linear term, so a "
            "still domain stays still")
    return f"""# Figure 2: finger interplay

`primo reproduce fig2` (scene `scenes/fig2.toml`, {seconds:.0f} s on {machine()}).

Model: {m.name}, {m.n_vertices} vertices, {len(m.F)} triangles, {m.n_bones} bones{' — ' + note if note else ''}.
The middle finger bends 60 degrees toward the palm at the knuckle over {pipe.n_frames} frames; every
other bone is fixed. Cage: {pipe.cage.n_cells} cells ({scene.cage.cells} along the longest axis), PriMO
{fs['primo_ms']:.0f} ms a frame, at most {fs['iterations_max']} solver iterations. {n_centres} Poisson-disk
centres; every embedding gets the same centre displacements (the quota rows: their own centres, moved by
the same cage) and, unless the row says otherwise, the scene's seam smoothing
({scene.embedding.smoothing_iterations} cotangent iterations of the {scene.embedding.smoothing}, band {scene.embedding.band},
the paper's numbers). LBS of the same skeleton pose is the reference for what should move.

{markdown_table(rows, MAIN)}
{markdown_table(rows, DETAIL)}
All columns in `measures.csv`. Units: model units (bounding-box diagonal {diag:.3g}); `_pct` in % of the
diagonal; angles in degrees. "interplay" is over the vertices the skeleton keeps still (weights on the
bent finger's bones < 1e-3); `other_fingers_max` leaves out the finger's own metacarpal and the wrist.
`unsmoothed_p99_deg` is the seam measure before the seam smoothing. The cage itself moves the still
centres by at most {centre_drag:.3g}, so interplay above that comes from the embedding.

![fig2](fig2.png)

Colour: displacement of the still vertices (dark = dragged); the bent finger's vertices are grey.

![contact](fig2_contact.png)

## Against the paper

- Interplay: {verdict_interplay}.
- Smoothness at the contact region, with the paper's smoothing (5 iterations, 2-ring band): the
  multi-domain embedding is the least smooth at the knuckle (p99 {mu['contact_seam_p99_deg']:.1f} deg against
  {g['contact_seam_p99_deg']:.1f} for the geodesic RBF and {s['contact_seam_p99_deg']:.1f} for the Euclidean one), which
  disagrees with the paper. With a 4-ring band, 20 iterations and quota sampling it becomes
  {fix['contact_seam_p99_deg']:.1f} deg (interplay max {fix['interplay_max']:.3g}), as smooth as the geodesic RBF or smoother, as the
  paper says.

## Why the knuckle seam creased, and what changed

- Not sigma: the spacing rule with factor 1 or 2 and the paper's rule give the same crease
  (p99 {v('multi_sigma_x1')}, {v('multi')}, {v('multi_sigma_paper')} deg):
  it is there before any smoothing (`unsmoothed_p99_deg` about {mu['unsmoothed_p99_deg']:.0f} deg, faces folding over).
- Not the cotangent clamping: with the raw weights (row `multi_unclamped`, {r['multi_unclamped']['note']})
  the p99 is {v('multi_unclamped')} deg.
- The seam's centre spacing: the finger's and the metacarpal's systems are fitted to their own
  centres only, the nearest of which lie about half a spacing from the seam; across the seam the
  two fields differ by about the finger's radius times the bend, more than an edge length. With
  {n_centres} centres plain sampling leaves {r['multi']['domains']} domains of {m.n_bones} bones (small ones merged, so
  the knuckle's domains have few centres). Quota sampling gives every bone's domain at least
  `min_centres` centres: p99 {v('multi_quota')} deg with the paper's smoothing.
- Band width and iterations: Jacobi iterations spread a jump by about one ring per iteration pair,
  and the paper's 5 iterations in a 2-ring band cannot spread a jump of several edge lengths. A
  4-ring band with 20 iterations gives {wide['contact_seam_p99_deg']:.1f} deg (plain sampling) and
  {fix['contact_seam_p99_deg']:.1f} (quota), at {wide['deform_ms']:.2f} and {fix['deform_ms']:.2f} ms a frame against
  {mu['deform_ms']:.2f}. This is a setting, not a defect; the scene keeps the paper's numbers and these rows show the cost.
- Smoothing modes: positions (the paper's formula) {v('multi_positions')} deg and volume
  {v('multi_positions', 'volume_change_pct', '+.2f')} % (it also flattens the rest shape in the band); rest-corrected
  {v('multi_rest_corrected')} deg; displacements (default) {v('multi')} deg.
- Defects found and fixed on the way: the displacement smoothing's affine reference was fitted
  to all centres, so a moving finger moved the seams of the still fingers (now per-domain fits
  blended over the stencil: see `embedding/smoothing.py` and the locality test); the single and
  geodesic baselines' smoothing used that global fit too (now the same local fits).

## Sigma rules

The paper's rule ("sigma is the average distance between RBF centers", read as the mean pairwise
distance within the domain) against the spacing rule with factor 1 (the scenes' old default) and 2
(the one default now, `embedding.sigma.SIGMA_FACTOR`). On the hand (rows `multi_sigma_*`, `single_sigma_paper`
above) and on the Table 1 model (its 60-degree bend of one extremity bone, 350 centres, domains of at
least 5 centres as in Table 1, `sigma.csv`):

{sigma_table}
The geodesic baseline keeps its own default factor, 1 (`embedding.sigma.GEODESIC_SIGMA_FACTOR`): a
Gaussian of geodesic distance is not positive definite, and at factor 2 (row `geodesic_sigma_x2`)
its interplay max is {v('geodesic_sigma_x2', 'interplay_max', '.3g')} and its knuckle p99 {v('geodesic_sigma_x2')} deg, against
{v('geodesic', 'interplay_max', '.3g')} and {v('geodesic')} at factor 1.

`refused` rows: the condition guard (estimated 1-norm condition number above 1e12) rejects the system;
the paper's width over all centres of a single RBF is the model's own size.

## Heat against exact geodesics (the geodesic baseline)

Heat geodesics (libigl `heat_geodesics_*`, the default) took {geo['heat_s']:.1f} s for the {n_centres} centres,
exact geodesics (pygeodesic) {geo['exact_s']:.1f} s. From every centre to every vertex (pairs farther than 5 % of the
diagonal: {geo['pairs']}), heat differs from exact by {100 * geo['median_rel']:.2f} % (median), {100 * geo['p95_rel']:.2f} % (95th
percentile), {100 * geo['max_rel']:.1f} % at most; mean absolute difference {geo['mean_abs_pct_diag']:.3f} % of the diagonal.
On the figure's measures: interplay max {g['interplay_max']:.4g} (heat) against {ge.get('interplay_max', float('nan')):.4g} (exact),
contact seam p99 {g['contact_seam_p99_deg']:.1f} against {ge.get('contact_seam_p99_deg', float('nan')):.1f} deg; set-up
{g['setup_ms'] / 1e3:.1f} s against {ge.get('setup_ms', float('nan')) / 1e3:.1f} s.

## Small domains: merging and per-domain quotas

`domains.csv`: plain Poisson-disk sampling merges the domains that get fewer than `min_centres` (10)
centres; `sampling = "quota"` gives every domain its minimum first and the rest by area. Measured on
this hand and on a synthetic 32-bone chain, each with the Table 1 bend of its extremity bone:

{domain_table}
Where plain sampling merged the bent bone into its neighbour (`bent_bone_merged`), the seam measured
lies inside one system, so its p99 says how smooth one RBF is there, not how the seam was blended;
with quotas that seam is a domain seam, smoothed with the paper's 5 iterations. Quotas keep every
bone's own motion (interplay) where merging lets a merged neighbour follow.

- The paper's figure is a picture only (no numbers, no model size); its hand, weights and rotation
  are unknown, so only the qualitative contrast can be compared.
"""
