"""Run a scene from Python: build it from a dict (or load a bundled one with overrides),
precompute the pipeline once, then solve its frames one by one.

The scene is validated exactly as a scene file is: a wrong key or value raises
primo.InputError naming it.
"""
import numpy as np

from primo import InputError, load_scene, pipeline_precompute, scene_from_dict

scene = scene_from_dict({
    "model": {"character": "armadillo", "vertices": 1500},
    "cage": {"cells": 12},
    "embedding": {"centres": 120},
    "animation": {
        "frames": 3,
        "fixed": ["torso"],
        "keys": [{"bone": "right_upper_arm", "frames": [0, 2], "rotations": [[0, 0, 0], [0, 0, 40]]}],
    },
})
pipe = pipeline_precompute(scene)                      # model, cage, solver, centres, embedding
for f in range(pipe.n_frames):
    r = pipe.frame(f)                                  # warm-started from the previous frame
    moved = np.linalg.norm(r.V - pipe.model.V, axis=1).max()
    print(f"frame {f}: {r.iterations} iterations ({r.stop_reason}), "
          f"{r.primo_ms:.0f} ms solve, {r.embed_ms:.1f} ms embedding, largest move {moved:.3f}")
    assert r.converged and np.isfinite(r.V).all()

# a bundled scene, with the overrides the command line's --set would give
default = load_scene("default", {"animation.frames": 2, "cage.cells": 12})
print(f"bundled scene {default.name!r}: {default.animation['frames']} frames, writes to {default.output['dir']}")

try:
    scene_from_dict({"cage": {"cels": 12}})
except InputError as e:
    print(f"rejected: {e}")                            # <dict>: [cage] cels: unknown key (did you mean 'cells'?)
