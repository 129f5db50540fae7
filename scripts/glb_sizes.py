"""Size of the .glb that `--export gltf` writes, against the frame count (issue 13: linear, not quadratic).

The mesh is the libigl elephant's (or any OBJ given); the frames are the rest pose plus a smooth
made-up motion (the size depends only on the vertex and frame counts, not on the motion). With
``--before FILE`` the same frames also go through another copy of primo/export.py (e.g. main's).

    PYTHONPATH=. python scripts/glb_sizes.py [--mesh M.obj] [--frames 24 457] [--before old_export.py]
"""
from __future__ import annotations

import argparse
import importlib.util
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", type=Path, default=ROOT.parent / "shared/data/libigl-tutorial-data/elephant.obj")
    ap.add_argument("--frames", type=int, nargs="+", default=[24, 457])
    ap.add_argument("--before", type=Path, help="another export.py whose write_glb to compare")
    args = ap.parse_args(argv)
    import trimesh

    from primo.export import read_glb_frames, write_glb

    tm = trimesh.load(args.mesh, process=False)
    V, F = np.asarray(tm.vertices, float), np.asarray(tm.faces, np.int64)
    writers = {"now": write_glb}
    if args.before:
        spec = importlib.util.spec_from_file_location("export_before", args.before)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        writers = {"before": mod.write_glb, **writers}
    print(f"{args.mesh.name}: {len(V)} vertices, {len(F)} triangles")
    print("| frames | " + " | ".join(f"{k} bytes" for k in writers) + " |")
    print("|---|" + "---|" * len(writers))
    with tempfile.TemporaryDirectory() as d:
        for n in args.frames:
            ph = np.linspace(0, 2 * np.pi, n)[:, None, None]
            frames = V[None] + 0.05 * np.ptp(V, axis=0).max() * np.sin(ph + V[None, :, :1])
            sizes = []
            for k, w in writers.items():
                p = w(Path(d) / f"{k}.glb", V, F, frames, colors=np.full((len(V), 3), 0.5))
                sizes.append(p.stat().st_size)
                if k == "now":
                    _, _, G = read_glb_frames(p)
                    assert np.abs(G - frames).max() < 1e-4 * np.ptp(V)
            print(f"| {n} | " + " | ".join(f"{s:,}" for s in sizes) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
