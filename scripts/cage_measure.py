"""Measurements behind results/cage/README.md: the topology-aware cage against one cell per voxel.

python scripts/cage_measure.py [--quick]   (writes results/cage/measurements.json and hand.png)
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np

import primo.cage as pc

HAND_SCENE = """
[scene]
name = "hand_middle_60"
[model]
character = "hand"
[cage]
cells = {cells}
handle_radius = {radius}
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


def with_split(split: bool):
    """voxelize with splitting switched on or off, for the pipeline."""
    orig = pc.voxelize.__wrapped__ if hasattr(pc.voxelize, "__wrapped__") else pc.voxelize

    def vox(*a, **k):
        return orig(*a, split=split, **k)

    vox.__wrapped__ = orig
    pc.voxelize = vox


def hand_drift(cells: int, method: str, split: bool, radius: float = 1.0) -> dict:
    from primo.models.characters import nearest_bone
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene

    with_split(split)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "hand.toml"
        p.write_text(HAND_SCENE.format(cells=cells, method=method, radius=radius))
        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pipe = pipeline_precompute(load_scene(p))
        setup = time.perf_counter() - t
        V0 = pipe.model.V
        r = pipe.frame(pipe.n_frames - 1)
    m = pipe.model
    nb = nearest_bone(V0, m.C, m.BE)
    diag = float(np.linalg.norm(V0.max(0) - V0.min(0)))
    move = np.linalg.norm(r.V - V0, axis=1) / diag
    out = {"cells": pipe.cage.n_cells, "setup_s": round(setup, 3), "cage_ms": round(pipe.setup_ms["cage"], 1),
           "iterations": r.iterations, "stop": r.stop_reason}
    for f in ("index", "ring", "pinky", "thumb"):
        sel = np.isin(nb, [m.bone_names.index(f"{f}_{i}") for i in (1, 2, 3)])
        out[f"{f}_max_drift"] = float(move[sel].max())
    out["middle_tip_move"] = float(move[nb == m.bone_names.index("middle_3")].max())
    return out, pipe, r


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/cage")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"loadavg": open("/proc/loadavg").read().split()[:3]}
    res["hand"] = {}
    for radius in (1.0, 4.0):
        for method in ("trilinear", "multi"):
            for split in (False, True):
                r, pipe, fr = hand_drift(24, method, split, radius)
                res["hand"][f"{method}_{'split' if split else 'voxel'}_r{radius:g}"] = r
                print(radius, method, split, r, flush=True)
    json.dump(res, open(out / "measurements.json", "w"), indent=2)


if __name__ == "__main__":
    sys.exit(main())
