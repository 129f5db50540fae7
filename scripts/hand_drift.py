"""Drift of the built-in hand's other fingers when the middle finger bends 60 degrees and only the palm is fixed (issue 11).

    python scripts/hand_drift.py [--cells 24]

The scene is ``scenes/hand_finger.toml`` (the bones drive the cage by
:func:`primo.handles.bone_handle_cells`), solved at its last frame. For each other finger: the largest move of
its vertices (those nearest to its bones) as a fraction of the bounding-box diagonal, by the PriMO cells
themselves (each vertex carried rigidly by its cell) and by the surface of the trilinear cage and of the
multi-domain RBF embedding; and the same over the finger proper (more than a cell past the knuckles),
leaving out the web the finger shares with the middle finger.
"""
import argparse
from pathlib import Path

import numpy as np

from primo.cage import rigid_transform_points
from primo.models.characters import nearest_bone
from primo.pipeline import pipeline_precompute
from primo.scene import load_scene

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "hand_finger.toml"

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--cells", type=int, default=24)
args = ap.parse_args()
for method in ("trilinear", "multi"):
    pipe = pipeline_precompute(load_scene(SCENE, {"cage.cells": args.cells, "embedding.method": method}))
    m, c = pipe.model, pipe.cage
    r = pipe.frame(pipe.n_frames - 1)
    names = m.bone_names
    diag = np.linalg.norm(np.ptp(m.V, axis=0))
    vb = nearest_bone(m.V, m.C, m.BE)
    rigid = rigid_transform_points(c, r.R, r.t, m.V, c.vertex_cells)
    knuckle_y = m.C[m.BE[names.index("middle_1"), 0], 1]
    print(f"{method}: {len(pipe.handle_cells)} handle cells, converged {r.converged} in {r.iterations} iterations")
    for finger in ("index", "ring", "pinky", "thumb", "middle"):
        sel = np.isin(vb, [names.index(f"{finger}_{i}") for i in (1, 2, 3)])
        cells = np.linalg.norm(rigid[sel] - m.V[sel], axis=1).max() / diag
        surf = np.linalg.norm(r.V[sel] - m.V[sel], axis=1) / diag
        proper = surf[m.V[sel, 1] > knuckle_y + c.h].max()
        print(f"  {finger:7s} cells {cells:.2e}  surface {surf.max():.4f}  finger proper {proper:.4f}  (of the diagonal)")
