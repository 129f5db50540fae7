"""Automatic skinning weights, measured: time on the Armadillo, agreement with shipped weights.

Writes ``weights.csv`` and ``weights.md`` (time of bone heat on the 5,406-vertex
Stanford Armadillo and the built-in characters, medians over repeats; the
dominant-bone agreement and mean L1 distance to the shipped weights of the arm,
the elephant and the hand, for Pinocchio's heat constant 1 and our 4; how much
weight spills across the gaps between the hand's fingers) and pictures:
``hand.png`` (shipped BBW domains beside ours) and ``armadillo.png``.
"""
from __future__ import annotations

import csv
import io
import os
import platform
import time

import numpy as np

from primo.data import shared_file
from primo.models.characters import bone_parents, hand_like
from primo.models.io import read_model
from primo.models.model import Model
from primo.models.paper import builtin_armadillo, paper_armadillo
from primo.models.weights import bone_heat_weights, dominant_bone_agreement
from primo.output import atomic_dir, atomic_write_text
from primo.pose import bone_parents_from_joints

SHIPPED = {
    "arm": ("libigl-tutorial-data/arm.obj", "libigl-tutorial-data/arm.tgf", "libigl-tutorial-data/arm-weights.dmat"),
    "elephant": ("libigl-tutorial-data/elephant.obj", "libigl-tutorial-data/elephant.tgf",
                 "libigl-tutorial-data/elephant-weights.dmat"),
    "hand": ("derived/hand_surface.obj", "libigl-tutorial-data/hand.tgf", "derived/hand_surface-bbw-weights.dmat"),
}
HEATS = (1.0, 4.0)


def timed_weights(model: Model, repeats: int = 5) -> tuple[np.ndarray, float]:
    """Bone-heat weights of ``model`` and the median wall time (s) over ``repeats`` runs."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        W = bone_heat_weights(model.V, model.F, model.C, model.BE)
        times.append(time.perf_counter() - t0)
    return W, float(np.median(times))


def finger_spill(model: Model, W: np.ndarray, W_ref: np.ndarray | None = None, *,
                 parents: np.ndarray | None = None, skip_root: bool = True) -> tuple[float, float]:
    """Weight that lands on other fingers' bones, over the vertices a finger bone dominates.

    Fingers are the chains of bones hanging off the bone with the most
    children (the palm). With ``skip_root`` a chain's first bone is left out:
    in libigl's hand it is the metacarpal, inside the palm, where neighbouring
    fingers rightly share weight. Dominance is read from ``W_ref`` (the shipped
    weights) when given, else from ``W``.

    Returns the largest and the mean spilled weight.
    """
    P = bone_parents_from_joints(model.BE) if parents is None else np.asarray(parents)
    children = {b: [c for c in range(len(P)) if P[c] == b] for b in range(len(P))}
    hub = max(children, key=lambda b: len(children[b]))
    finger_of = -np.ones(len(P), dtype=np.int64)
    for k, root in enumerate(children[hub]):
        stack = [(root, 0)]
        while stack:
            b, depth = stack.pop()
            if depth > 0 or not skip_root:
                finger_of[b] = k
            stack += [(c, depth + 1) for c in children[b]]
    dom = (W if W_ref is None else W_ref).argmax(1)
    f = finger_of[dom]
    on_finger = f >= 0
    other = (finger_of[None, :] >= 0) & (finger_of[None, :] != f[:, None])
    spill = (W * other).sum(1)[on_finger]
    return float(spill.max()), float(spill.mean())


def run(out_dir: str | os.PathLike = "results/weights", repeats: int = 5) -> dict:
    """Measure automatic weights and write ``weights.csv``, ``weights.md`` and pictures into ``out_dir``."""
    from primo.render import render_meshes_grid

    rows, notes = [], []
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")

    # Timing: the Stanford Armadillo at the paper's size, and the built-ins.
    arma = paper_armadillo(None, bones="full")
    source = "Stanford Armadillo (../shared/data)" if shared_file("armadillo_5k.obj") else "built-in stand-in"
    W_arma, s_arma = timed_weights(arma, repeats)
    rows.append({"model": arma.name, "vertices": arma.n_vertices, "bones": arma.n_bones, "seconds": s_arma,
                 "heat": 4.0, "agreement": "", "l1": "", "spill_max": "", "spill_mean": ""})

    builtin_hand = None
    for m in (builtin_armadillo(None, bones="full"), hand_like()):
        m.W = None
        W, s = timed_weights(m, repeats)
        row = {"model": m.name, "vertices": m.n_vertices, "bones": m.n_bones, "seconds": s, "heat": 4.0,
               "agreement": "", "l1": "", "spill_max": "", "spill_mean": ""}
        if m.name.startswith("hand"):
            # The built-in hand's fingers nearly touch: the real locality test.
            row["spill_max"], row["spill_mean"] = finger_spill(m, W, parents=bone_parents(m), skip_root=False)
            builtin_hand = (m, W)
        rows.append(row)

    # Agreement with shipped weights.
    hand_pair = None
    for name, files in SHIPPED.items():
        paths = [shared_file(p) for p in files]
        if any(p is None for p in paths):
            notes.append(f"{name}: ../shared/data is absent, no shipped weights to compare with")
            continue
        m = read_model(*paths)
        for heat in HEATS:
            t0 = time.perf_counter()
            W = bone_heat_weights(m.V, m.F, m.C, m.BE, heat=heat)
            s = time.perf_counter() - t0
            row = {"model": name, "vertices": m.n_vertices, "bones": m.n_bones, "seconds": s, "heat": heat,
                   "agreement": dominant_bone_agreement(W, m.W), "l1": float(np.abs(W - m.W).sum(1).mean()),
                   "spill_max": "", "spill_mean": ""}
            if name == "hand":
                row["spill_max"], row["spill_mean"] = finger_spill(m, W)
                if heat == 4.0:
                    hand_pair = (m, W)
            rows.append(row)

    with atomic_dir(out_dir) as tmp:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
        atomic_write_text(tmp / "weights.csv", buf.getvalue())
        pics = []
        if hand_pair is not None:
            m, W = hand_pair
            ship = m.W.argmax(1)
            ours = W.argmax(1)
            render_meshes_grid(tmp / "hand.png", [
                (m.V, m.F, {"vertex_labels": ship}, "shipped BBW weights (dominant bone)"),
                (m.V, m.F, {"vertex_labels": ours}, "bone heat, c = 4 (dominant bone)"),
                (m.V, m.F, {"scalars": np.abs(W - m.W).sum(1), "clim": (0, 2)}, "L1 difference per vertex (0..2)"),
            ], views=("front",), up=(0, 1, 0), front=(0, 0, 1), cell_size=(360, 520))
            pics.append("![hand](hand.png)")
        if builtin_hand is not None:
            m, W = builtin_hand
            render_meshes_grid(tmp / "hand_like.png", [
                (m.V, m.F, {"vertex_labels": W.argmax(1), "skeleton": (m.C, m.BE)}, "built-in hand: dominant bone"),
                (m.V, m.F, {"scalars": W[:, m.bone_names.index("middle_2")], "clim": (0, 1)}, "weight of middle_2"),
            ], views=("front",), up=(0, 1, 0), front=(0, 0, 1), cell_size=(420, 560))
            pics.append("![built-in hand](hand_like.png)")
        render_meshes_grid(tmp / "armadillo.png", [
            (arma.V, arma.F, {"vertex_labels": W_arma.argmax(1), "skeleton": (arma.C, arma.BE)}, arma.name),
        ], views=("front", "side", "back"), cell_size=(360, 420))
        pics.append("![armadillo](armadillo.png)")
        atomic_write_text(tmp / "weights.md", _markdown(rows, notes, pics, source, load, repeats))
    return {"rows": rows, "notes": notes}


def _markdown(rows, notes, pics, source, load, repeats) -> str:
    timing = [r for r in rows if r["agreement"] == ""]
    agree = [r for r in rows if r["agreement"] != ""]
    out = [
        "# Automatic skinning weights: bone heat",
        "",
        "Bone heat (Baran and Popovic 2007): `(-L + M H) w_b = M H p_b` on the intrinsic-Delaunay cotangent",
        "Laplacian, `H = c / d^2` with d the distance to the nearest bone visible from the vertex (ray cast).",
        "Produced by `primo reproduce weights`.",
        "",
        f"## Time (median of {repeats} runs; load average {load:.2f} on {os.cpu_count()} cores, {platform.processor() or platform.machine()})",
        "",
        "| model | vertices | bones | seconds |",
        "|---|---|---|---|",
    ]
    out += [f"| {r['model']} | {r['vertices']} | {r['bones']} | {r['seconds']:.3f} |" for r in timing]
    hand = [r for r in timing if r["spill_max"] != ""]
    if hand:
        out += ["", f"Locality on the built-in hand, whose fingers are a tenth of a finger width apart: over the "
                    f"vertices a finger bone dominates, the weight on other fingers' bones is at most "
                    f"{hand[0]['spill_max']:.2g} (mean {hand[0]['spill_mean']:.2g})."]
    out += ["", f"The first row is the {source}, rigged with the hand-placed 11-bone skeleton of `primo.models.paper`.", ""]
    out += [
        "## Agreement with the shipped weights",
        "",
        "Dominant-bone agreement (share of vertices whose largest weight is on the same bone) and the mean",
        "L1 distance per vertex (0: identical, 2: disjoint). `c = 1` is Pinocchio's constant; `c = 4`, our",
        "default, came closest over the three models. Finger spill: the weight our weights put on the phalanges",
        "of *other* fingers, over the vertices that a phalanx dominates in the shipped weights (the",
        "metacarpals lie inside the palm, where neighbouring fingers rightly share weight).",
        "",
        "| model | vertices | bones | c | agreement | mean L1 | finger spill max / mean | seconds |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in agree:
        spill = f"{r['spill_max']:.3g} / {r['spill_mean']:.2g}" if r["spill_max"] != "" else ""
        out.append(f"| {r['model']} | {r['vertices']} | {r['bones']} | {r['heat']:g} | {100 * r['agreement']:.1f}% | "
                   f"{r['l1']:.3f} | {spill} | {r['seconds']:.3f} |")
    out += [""] + [f"- {n}" for n in notes] + [""] + pics + [""]
    return "\n".join(out)
