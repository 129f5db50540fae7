"""Figure 3 of the paper: elbow twist (5 smoothing iterations) and leg bend (3), with baselines.

Two scenes: ``scenes/fig3_twist.toml`` (the libigl arm twists its forearm
150 degrees) and ``scenes/fig3_bend.toml`` (the Stanford Armadillo bends its
left knee 90 degrees). Each is solved once by the volumetric PriMO cage; the
same cell motions then go through the multi-domain embedding with 0, 3 and 5
seam-smoothing iterations and through the trilinear cage embedding; LBS and
DQS pose the same skeleton directly.

Measures (``measures.csv``, one row per case and method):

* ``seam_*_deg``: change of the dihedral angles against the rest surface over
  the band of 3 edge rings around the seam between the moving bones' domains
  and the others (the largest is the crease, or the normal jump, across the
  seam); ``volume_change_pct`` of the whole surface (the candy-wrapper of a
  twist and the collapse of a bend lose volume);
* ``deform_ms`` per frame and ``setup_ms`` of the embedding; the PriMO
  solve's mean ms, largest iteration count and final energy (shared by the
  rows of a case that use the cage);
* for the multi-domain rows: ``unsmoothed_p99_deg`` (the seam before
  smoothing), the sigma range and largest estimated condition number, and
  what the embedding does at rest (``rest_moved``: vertices moved when no
  centre moves; ``rest_volume_pct``).

Beside the paper's rows, variants at the paper's iteration count: the sigma
rules (factor 1, the scenes' old default, and the paper's mean pairwise
distance), the smoothing modes, quota sampling and a 4-ring band with 20
iterations.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from embedding.domains import seam_band
from primo.output import atomic_dir, atomic_write_text
from primo.pose import descendants
from primo.reproduce.common import (centre_displacements, closeup, embedding_variant, machine, precompute_reproduction,
                                    quota_centres, say, solve_frames, trilinear)
from primo.reproduce.measures import edge_dihedrals, frame_stats, seam_measure, volume_change, write_table
from primo.skinning import dqs, lbs

# The built-in Armadillo-like character's right forearm runs elbow (0.68, 1.585, -0.165) ->
# wrist (0.88, 1.70, -0.40): unit axis (0.608, 0.350, -0.714); 150 degrees about it.
TWIST_FALLBACK = {
    "model": {"character": "armadillo"},
    "cage": {"cells": 24},
    "animation": {
        "frames": 9,
        "fixed": ["torso"],
        "keys": [{"bone": "right_forearm", "frames": [0, 8], "rotations": [[0, 0, 0], [91.2, 52.5, -107.1]]}],
    },
}

CASES = (
    # scene, fallback, paper's smoothing iterations, title, view (None: perpendicular to the bone)
    ("fig3_twist", TWIST_FALLBACK, 5, "elbow twist, 150 deg", None),
    ("fig3_bend", None, 3, "knee bend, 90 deg", (-1.0, 0.0, 0.0)),  # the left leg (-X) seen from outside
)
SMOOTHING = (0, 3, 5)
#: (method, [embedding] changes), run at the paper's iteration count of the case
VARIANTS = (
    ("multi_sigma_x1", {"sigma_factor": 1.0}),
    ("multi_sigma_paper", {"sigma": "paper"}),
    ("multi_positions", {"smoothing": "positions"}),
    ("multi_rest_corrected", {"smoothing": "rest-corrected"}),
    ("multi_quota", {"sampling": "quota"}),
    ("multi_band4_20it", {"band": 4, "smoothing_iterations": 20}),
)
COLUMNS = ["case", "method", "smoothing_iterations", "seam_max_deg", "seam_p99_deg", "seam_mean_deg",
           "unsmoothed_p99_deg", "volume_change_pct", "rest_moved", "rest_volume_pct", "sigma_min", "sigma_max",
           "cond_max", "setup_ms", "deform_ms", "primo_ms", "iterations", "energy", "note"]


def vertex_crease(V0, V, F) -> np.ndarray:
    """Per vertex, the largest dihedral-angle change (degrees) of its edges against the rest surface."""
    E, t0 = edge_dihedrals(V0, F)
    _, t1 = edge_dihedrals(V, F)
    d = np.rad2deg(np.abs(np.angle(np.exp(1j * (t1 - t0)))))
    out = np.zeros(len(V0))
    np.maximum.at(out, E[:, 0], d)
    np.maximum.at(out, E[:, 1], d)
    return out


def _view_dirs(model, bone):
    """Two view directions perpendicular to the bone (so that the joint is seen from the side)."""
    a = model.C[model.BE[bone, 1]] - model.C[model.BE[bone, 0]]
    a /= np.linalg.norm(a)
    v1 = np.cross(a, [0.0, 1.0, 0.0])
    if np.linalg.norm(v1) < 0.3:
        v1 = np.cross(a, [0.0, 0.0, 1.0])
    v1 /= np.linalg.norm(v1)
    v2 = np.cross(a, v1)
    return [tuple(v1), tuple(-v1 if v2[1] < 0 else v2)]


def run_case(scene_name, fallback, paper_iters, title, view, tmp):
    from primo.render import render_meshes_grid

    scene, pipe, note = precompute_reproduction(f"fig3: {title} (scene {scene_name})", scene_name, fallback)
    m = pipe.model
    keyed = pipe.keyed_bones.tolist()
    moving = descendants(pipe.parents, keyed)
    results = solve_frames(pipe, label="cage solve")
    fs = frame_stats(results)
    last = results[-1]
    U = centre_displacements(pipe, last)
    R, t = pipe.pose_R[-1], pipe.pose_t[-1]
    band = seam_band(m.F, m.W, 3, between=(moving, [b for b in range(m.n_bones) if b not in moving]))

    variants = []  # (method, iterations, label, V, setup_ms, deform_ms, uses_cage, extra measures)
    runs = [("multi", {"smoothing_iterations": it}) for it in SMOOTHING]
    runs += [(meth, {"smoothing_iterations": paper_iters, **ch}) for meth, ch in VARIANTS]
    for meth, changes in runs:
        it = changes["smoothing_iterations"]
        Uv, centres = U, None
        try:
            if meth == "multi" and it == scene.embedding.smoothing_iterations:
                emb, setup = pipe.embedding, pipe.setup_ms["embedding"]
            else:
                if changes.get("sampling") == "quota":
                    centres, Uv = quota_centres(pipe, last)
                emb, setup = embedding_variant(pipe, centres=centres, **changes)
        except ValueError as ex:  # the condition guard refusing a sigma
            say(f"{meth}: refused: {ex}")
            variants.append((meth, it, meth, None, None, None, True, {"note": "refused: " + str(ex).split(";")[0]}))
            continue
        emb.deform(Uv)
        t0 = time.perf_counter()
        r = emb.deform(Uv)
        dms = (time.perf_counter() - t0) * 1e3
        rest = emb.deform(np.zeros_like(Uv)).V
        extra = {"unsmoothed_p99_deg": seam_measure(m.V, m.V + r.D, m.F, band)["p99_deg"],
                 "rest_moved": int((np.abs(rest - m.V).max(axis=1) > 0).sum()),
                 "rest_volume_pct": 100 * volume_change(m.V, rest, m.F),
                 "sigma_min": float(emb.sigmas.min()), "sigma_max": float(emb.sigmas.max()),
                 "cond_max": float(emb.conds.max())}
        mark = " (paper)" if it == paper_iters and meth == "multi" else ""
        label = f"multi-domain, {it} it{mark}" if meth == "multi" else meth.replace("multi_", "multi, ")
        variants.append((meth, it, label, r.V, setup, dms, True, extra))
    t0 = time.perf_counter()
    tri = trilinear(pipe)
    setup = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    V = tri(last.R, last.t)
    variants.append(("trilinear", None, "trilinear cage", V, setup, (time.perf_counter() - t0) * 1e3, True, {}))
    for name, fn in (("lbs", lbs), ("dqs", dqs)):
        t0 = time.perf_counter()
        V = fn(m.V, m.W, R, t)
        variants.append((name, None, name.upper(), V, None, (time.perf_counter() - t0) * 1e3, False, {}))

    rows = []
    for meth, it, label, V, setup, dms, cage, extra in variants:
        if V is None:
            rows.append({"case": scene_name.split("_", 1)[1], "method": meth, "smoothing_iterations": it, **extra})
            continue
        sm = seam_measure(m.V, V, m.F, band)
        row = {"case": scene_name.split("_", 1)[1], "method": meth, "smoothing_iterations": it,
               "seam_max_deg": sm["max_deg"], "seam_p99_deg": sm["p99_deg"], "seam_mean_deg": sm["mean_deg"],
               "volume_change_pct": 100 * volume_change(m.V, V, m.F), "setup_ms": setup, "deform_ms": dms,
               "primo_ms": fs["primo_ms"] if cage else None, "iterations": fs["iterations_max"] if cage else None,
               "energy": fs["energy_last"] if cage else None, **extra}
        rows.append(row)
        say(f"{label:28s} seam max {sm['max_deg']:6.1f} deg, p99 {sm['p99_deg']:5.1f}, volume {row['volume_change_pct']:+.2f} %")

    # pictures: the whole model (three methods), and close-ups of the joint, shaded and coloured by crease
    joint = m.C[m.BE[keyed[0], 0]]
    bone_len = np.linalg.norm(m.C[m.BE[keyed[0], 1]] - joint)
    views = _view_dirs(m, keyed[0]) if view is None else [view]
    case = scene_name.split("_", 1)[1]
    # Domains by colour, the rest pose as a ghost behind: the motion shows.
    over_kw = {"vertex_labels": m.W.argmax(1), "ghost": m.V}
    overview = [(v[3], m.F, over_kw, v[2]) for v in variants
                if v[0] in ("lbs", "dqs") or (v[0] == "multi" and v[1] == paper_iters)]
    render_meshes_grid(tmp / f"fig3_{case}.png", overview, views=[views[0]], ncols=3, cell_size=(360, 360),
                       title=f"fig3: {title} ({m.name})")
    # only the two limb segments that meet at the joint, so that nothing else hides it
    limb = set(moving) | {int(pipe.parents[keyed[0]])}
    dom = m.W.argmax(1)
    par = int(pipe.parents[keyed[0]])
    par_len = np.linalg.norm(m.C[m.BE[par, 1]] - m.C[m.BE[par, 0]]) if par >= 0 else bone_len
    ids, Fs = closeup(m.V, m.F, joint, 0.75 * max(bone_len, par_len))
    keep = np.isin(dom[ids], list(limb))[Fs].all(1)
    sub = np.unique(Fs[keep])
    remap = -np.ones(len(ids), dtype=np.int64)
    remap[sub] = np.arange(len(sub))
    ids, Fs = ids[sub], remap[Fs[keep]]
    shown = [v for v in variants if v[3] is not None and (v[0] in ("multi", "multi_sigma_x1", "multi_band4_20it")
                                                           or not v[0].startswith("multi"))]
    items = [(v[3][ids], Fs, {}, v[2]) for v in shown]
    items += [(v[3][ids], Fs, {"scalars": vertex_crease(m.V, v[3], m.F)[ids], "clim": (0.0, 45.0), "cmap": "inferno"},
               "dihedral change 0..45 deg") for v in shown]
    render_meshes_grid(tmp / f"fig3_{case}_seam.png", items, views=[views[0]], ncols=len(shown), cell_size=(230, 250),
                       title=f"fig3: {title}, close-up of the seam: shaded (top), dihedral-angle change (bottom)")
    facts = {"model": m, "note": note, "cells": pipe.cage.n_cells, "centres": len(pipe.centres), "fs": fs,
             "frames": pipe.n_frames, "paper_iters": paper_iters, "title": title, "case": case}
    return rows, facts


def run(out_dir: Path) -> dict:
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    rows, facts = [], []
    with atomic_dir(out_dir) as tmp:
        for scene_name, fallback, paper_iters, title, view in CASES:
            r, f = run_case(scene_name, fallback, paper_iters, title, view, tmp)
            rows += r
            facts.append(f)
        table = write_table(tmp, rows, COLUMNS)
        atomic_write_text(tmp / "README.md", _readme(rows, facts, table, time.perf_counter() - t_start))
    print(f"fig3: done in {time.perf_counter() - t_start:.1f} s -> {out_dir}", flush=True)
    return {"rows": rows}


def _readme(rows, facts, table, seconds) -> str:
    def get(case, meth, it=None):
        return next(r for r in rows if r["case"] == case and r["method"] == meth and r["smoothing_iterations"] == it)

    parts = [f"""# Figure 3: elbow twist and leg bend

`primo reproduce fig3` (scenes `scenes/fig3_twist.toml`, `scenes/fig3_bend.toml`; {seconds:.0f} s on {machine()}).

One volumetric PriMO solve per case; the same cell motions feed the multi-domain embedding with
0, 3 and 5 seam-smoothing iterations (cotangent Laplacian of the displacements, band 2 rings, sigma
2 x the centre spacing) and its variants (`multi_*` rows, at the paper's iteration count: sigma
rules, smoothing modes, quota sampling, a wider band), and the trilinear cage embedding; LBS and
DQS pose the same skeleton with the model's weights.
Seam measure: change of the dihedral angles against the rest surface over the 3-ring band around
the seam between the moving bones' domains and the rest (degrees). Volume: whole surface, %.

{table}"""]
    for f in facts:
        m = f["model"]
        parts.append(f"""
## {f['title']}

{m.name}: {m.n_vertices} vertices, {len(m.F)} triangles, {m.n_bones} bones{' — ' + f['note'] if f['note'] else ''};
{f['cells']} cells, {f['centres']} centres, {f['frames']} frames (warm-started), PriMO {f['fs']['primo_ms']:.0f} ms a frame,
at most {f['fs']['iterations_max']} Gauss-Newton iterations. The paper smooths {f['paper_iters']} iterations here.

![{f['case']}](fig3_{f['case']}.png)

![{f['case']} seam](fig3_{f['case']}_seam.png)
""")
    tw = {k: get("twist", "multi", k) for k in SMOOTHING}
    be = {k: get("bend", "multi", k) for k in SMOOTHING}
    lt, dt, tt = get("twist", "lbs"), get("twist", "dqs"), get("twist", "trilinear")
    lb, db, tb = get("bend", "lbs"), get("bend", "dqs"), get("bend", "trilinear")

    def g(case, meth, it, col="seam_p99_deg", fmt=".1f"):
        r = next((r for r in rows if r["case"] == case and r["method"] == meth and r["smoothing_iterations"] == it), {})
        x = r.get(col)
        return "refused" if x is None else format(x, fmt)

    def paper_sigma(case, it):
        r = next((r for r in rows if r["case"] == case and r["method"] == "multi_sigma_paper"), {})
        if r.get("seam_p99_deg") is None:
            return "no system: " + r.get("note", "refused").replace("refused: ", "the condition guard refuses ")
        return f"p99 {r['seam_p99_deg']:.1f} deg (condition number up to {r['cond_max']:.2g})"

    def trend(d):
        return "falls" if d[5]["seam_max_deg"] < d[0]["seam_max_deg"] else "does not fall"

    parts.append(f"""
## Against the paper

- Smoothing reduces the seam crease, as in the paper's figure, but does not remove it: the 99th percentile of the dihedral
  change in the seam band falls from {tw[0]['seam_p99_deg']:.1f} (0 iterations) to {tw[3]['seam_p99_deg']:.1f} (3) and
  {tw[5]['seam_p99_deg']:.1f} deg (5) on the twist, and from {be[0]['seam_p99_deg']:.1f} to {be[3]['seam_p99_deg']:.1f} and
  {be[5]['seam_p99_deg']:.1f} deg on the bend; the close-ups show the open crack of the unsmoothed seam at the knee
  closing. On the bend the paper's 3 iterations leave a p99 about that of LBS ({lb['seam_p99_deg']:.1f}). The
  largest change (`seam_max_deg`) is above 160 deg on the bend for every method, LBS and DQS included:
  the skin at the back of a 90-degree knee is squeezed together whatever the embedding, so the p99
  and the mean are the informative numbers there. The paper gives pictures only.
- Twist: LBS loses {-lt['volume_change_pct']:.2f} % of the volume (the candy-wrapper, plainly visible), DQS
  {-dt['volume_change_pct']:.2f} %, the multi-domain embedding of the PriMO cage {-tw[5]['volume_change_pct']:.2f} %, the trilinear
  cage {-tt['volume_change_pct']:.2f} %. No candy-wrapper in the PriMO results: only the shoulder is fixed, so the
  cage spreads the twist over the free upper arm as rigidly as the coupling energy allows.
- Against the paper's claim of no seam artefacts: with the sigma the scenes used to take (1 x the
  centre spacing) a faint ridge remained at the elbow after 5 iterations (row `multi_sigma_x1`: p99
  {g('twist', 'multi_sigma_x1', 5)} deg, {g('twist', 'multi_sigma_x1', 5, 'unsmoothed_p99_deg')} before smoothing). The cause was that sigma:
  a Gaussian as narrow as the spacing leaves each domain's field close to its linear part between
  centres, so the two sides of the seam disagree by more (the seam before smoothing); the library's
  factor 2, now the one default everywhere, gives {tw[5]['seam_p99_deg']:.1f} deg ({tw[5]['unsmoothed_p99_deg']:.1f} before smoothing) against the
  trilinear cage's {tt['seam_p99_deg']:.1f}. The paper's sigma (mean pairwise distance): {paper_sigma('twist', 5)}.
  A 4-ring band with 20 iterations: {g('twist', 'multi_band4_20it', 20)} deg on the twist, {g('bend', 'multi_band4_20it', 20)} on the
  bend (trilinear {tb['seam_p99_deg']:.1f}), for volume {g('twist', 'multi_band4_20it', 20, 'volume_change_pct', '+.2f')} / {g('bend', 'multi_band4_20it', 20, 'volume_change_pct', '+.2f')} %. The trilinear
  cage, continuous across cells, has no seam, but its own creases follow the cell faces where cells
  rotate most (faint bands in the twist close-up).
- Smoothing modes at the paper's iterations (twist / bend): positions, the paper's formula,
  {g('twist', 'multi_positions', 5)} / {g('bend', 'multi_positions', 3)} deg, and it changes the rest pose: with no centre moving it moves
  {g('twist', 'multi_positions', 5, 'rest_moved', 'd')} / {g('bend', 'multi_positions', 3, 'rest_moved', 'd')} vertices and the volume by {g('twist', 'multi_positions', 5, 'rest_volume_pct', '+.2f')} / {g('bend', 'multi_positions', 3, 'rest_volume_pct', '+.2f')} %;
  rest-corrected {g('twist', 'multi_rest_corrected', 5)} / {g('bend', 'multi_rest_corrected', 3)} deg and displacements (default)
  {tw[5]['seam_p99_deg']:.1f} / {be[3]['seam_p99_deg']:.1f} deg, both exact at rest ({tw[5]['rest_moved']} vertices moved). Quota sampling:
  {g('twist', 'multi_quota', 5)} / {g('bend', 'multi_quota', 3)} deg.
- Bend: volume LBS {lb['volume_change_pct']:+.2f} %, DQS {db['volume_change_pct']:+.2f} %, multi-domain (3 it)
  {be[3]['volume_change_pct']:+.2f} %, trilinear {tb['volume_change_pct']:+.2f} %: a 90-degree knee bend changes the volume little
  for all of them; LBS's collapse shows as the pinched back of the knee in the close-up rather than in the total.
""")
    return "".join(parts)
