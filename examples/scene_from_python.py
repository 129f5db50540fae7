"""Run a scene from Python: build it from a dict (or load a bundled one with overrides),
precompute the pipeline once, then solve its frames with the one frames generator.

The scene is validated exactly as a scene file is: a wrong key or value raises
primo.InputError naming it. A scene's sections are frozen dataclasses whose field
defaults are primo's defaults; the model may be a file, a built-in character or a
Model in memory (here a bar you generate, with a two-bone skeleton).
"""
import dataclasses

import numpy as np

from primo import InputError, Model, Scene, frames, load_scene, pipeline_precompute
from primo.models.characters import uv_sphere

scene = Scene.from_dict({
    "model": {"character": "armadillo", "vertices": 1500},
    "cage": {"cells": 12},
    "embedding": {"centres": 120},
    "animation": {
        "frames": 3,
        "fixed": ["torso"],
        "keys": [{"bone": "right_upper_arm", "frames": [0, 2], "rotations": [[0, 0, 0], [0, 0, 40]]}],
    },
})
print(f"solver: {scene.cage.solver}, at most {scene.cage.max_iterations} iterations, tolerance {scene.cage.tolerance:g}")
pipe = pipeline_precompute(scene)                      # model, cage, handles, solver, centres, embedding
for r in frames(pipe):                                 # each warm-started from the one before
    moved = np.linalg.norm(r.V - pipe.model.V, axis=1).max()
    print(f"frame {r.frame}: {r.iterations} iterations ({r.stop_reason}), "
          f"{r.primo_ms:.0f} ms solve, {r.embed_ms:.1f} ms embedding, largest move {moved:.3f}")
    assert r.converged and np.isfinite(r.V).all()

# a model in memory: a closed bar along x, bones (-3, 0) and (0, 3); bone heat gives its weights
V, F = uv_sphere(16)
bar = Model(V=V * [3.0, 0.6, 0.6], F=F, C=np.array([[-3.0, 0, 0], [0, 0, 0], [3.0, 0, 0]]),
            BE=np.array([[0, 1], [1, 2]]), bone_names=["left", "right"], name="bar")
bend = Scene.from_dict({"model": bar, "cage": {"cells": 14}, "embedding": {"centres": 80},
                        "animation": {"fixed": ["left"],
                                      "keys": [{"bone": "right", "frames": [0, 2], "rotations": [[0, 0, 0], [0, 0, 30]]}]}})
last = list(frames(pipeline_precompute(bend)))[-1]
tip = np.argmax(V[:, 0])
print(f"bar: the tip rose to y = {last.V[tip, 1]:.3f} in frame {last.frame} ({last.iterations} iterations)")
assert last.converged and abs(last.V[tip, 1] - 3 * np.sin(np.radians(30))) < 0.02  # turned about the joint

# a bundled scene, with the overrides the command line's --set would give; a change is a new scene
default = load_scene("default", {"animation.frames": 2, "cage.cells": 12})
finer = dataclasses.replace(default, cage=dataclasses.replace(default.cage, cells=16))
print(f"bundled scene {default.name!r}: {default.animation.frames} frames, writes to {default.output.dir}; "
      f"{default.cage.cells} -> {finer.cage.cells} cells")

try:
    Scene.from_dict({"cage": {"cels": 12}})
except InputError as e:
    print(f"rejected: {e}")                            # <dict>: [cage] cels: unknown key (did you mean 'cells'?)
