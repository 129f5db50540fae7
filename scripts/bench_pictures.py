"""Cost of the default scene's pictures (frames.png): raster backend against matplotlib's, same process.

Each repeat renders the picture `primo run` makes (rest and three frames, front and side, domains with
smooth borders, the rest pose as a ghost, RBF centres on the rest) with each backend in turn
(interleaved), one BLAS thread; medians of wall and CPU time, the load beside them. The first call
of each backend (numba's cache load, matplotlib's import) is timed apart.

    PYTHONPATH=. python scripts/bench_pictures.py [--repeats 5] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, help="write bench.json and one picture per backend here")
    args = ap.parse_args(argv)
    import tempfile

    from primo.pipeline import pipeline_precompute
    from primo.render import render_meshes_grid
    from primo.run import vertex_domains
    from primo.scene import load_scene

    load0 = open("/proc/loadavg").read().split()[:3]
    with threadpool_limits(1):
        pipe = pipeline_precompute(load_scene(ROOT / "scenes" / "default.toml"))
        m, labels = pipe.model, vertex_domains(pipe)
        kept = {f: pipe.frame(f) for f in range(max(pipe.scene.output.pictures) + 1)}
        items = [(m.V, m.F, {"vertex_labels": labels, "points": pipe.centres.C}, "rest, with RBF centres")]
        items += [(kept[f].V, m.F, {"vertex_labels": labels, "ghost": m.V}, f"frame {f}")
                  for f in pipe.scene.output.pictures]
        out = args.out or Path(tempfile.mkdtemp())
        out.mkdir(parents=True, exist_ok=True)
        times = {b: {"wall": [], "cpu": []} for b in ("raster", "matplotlib")}
        first = {}
        for k in range(args.repeats + 1):
            for b in times:
                t, c = time.perf_counter(), time.process_time()
                render_meshes_grid(out / f"frames_{b}.png", items, views=["front", "side"], point_size=3.0,
                                   cell_size=(360, 440), title="default: coloured by domain, rest pose in grey",
                                   backend=b)
                w, cp = (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3
                if k == 0:
                    first[b] = {"wall_ms": round(w, 1), "cpu_ms": round(cp, 1)}
                else:
                    times[b]["wall"].append(w)
                    times[b]["cpu"].append(cp)
    load1 = open("/proc/loadavg").read().split()[:3]
    res = {"vertices": m.n_vertices, "panels": 2 * len(items), "repeats": args.repeats, "first_call": first,
           "median_wall_ms": {b: round(float(np.median(v["wall"])), 1) for b, v in times.items()},
           "median_cpu_ms": {b: round(float(np.median(v["cpu"])), 1) for b, v in times.items()},
           "png_bytes": {b: (out / f"frames_{b}.png").stat().st_size for b in times},
           "loadavg_before": load0, "loadavg_after": load1}
    res["ratio_raster_to_matplotlib_cpu"] = round(res["median_cpu_ms"]["raster"] / res["median_cpu_ms"]["matplotlib"], 3)
    print(json.dumps(res, indent=2))
    if args.out:
        (out / "bench.json").write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
