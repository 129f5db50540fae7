"""Drift of the built-in hand's other fingers when the middle finger bends 60 degrees and only the palm is fixed (issue 11)."""
import numpy as np
from primo.scene import scene_from_dict
from primo.pipeline import pipeline_precompute
d = {"scene": {"name": "hand-drift"}, "model": {"character": "hand"}, "cage": {"cells": 24},
     "embedding": {"method": "trilinear"},
     "animation": {"frames": 2, "fixed": ["palm"],
                   "keys": [{"bone": "middle_1", "frames": [0, 1], "rotations": [[0, 0, 0], [60, 0, 0]]}]},
     "output": {"meshes": "none"}}
sc = scene_from_dict(d, base_dir=".")
pipe = pipeline_precompute(sc)
m = pipe.model
r = pipe.frame(1)
dom = m.W.argmax(1)
names = m.bone_names
diag = np.linalg.norm(m.V.max(0) - m.V.min(0))
for fing in ["index", "ring", "thumb", "pinky"]:
    ids = [i for i, n in enumerate(names) if n.startswith(fing)]
    sel = np.isin(dom, ids)
    print(fing, f"max drift {np.linalg.norm(r.V[sel] - m.V[sel], axis=1).max() / diag:.4f} of diagonal", r.converged)
