"""Which embedding domains a model without skinning weights should get: one, or one per handle region.

Runs the skeleton-free scenes (scenes/knight.toml, scenes/armadillo_handles.toml) with
``[embedding] domains = "one"`` and ``"handles"`` and measures the last frame against the rest
surface: the crease at the handle domains' seams (the same band for both), the volume change,
how far the hard fixed regions' vertices moved (interplay) and how far the hard moving handles'
vertices are from their prescribed motion. Writes results/handles/measures.csv and .md.

    PYTHONPATH=. python scripts/handle_domains.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(scene_path: Path, choice: str) -> dict:
    from embedding.domains import seam_band
    from primo.handles import domain_weights
    from primo.pipeline import pipeline_precompute
    from primo.reproduce.measures import interplay, seam_measure, volume_change
    from primo.scene import load_scene

    scene = load_scene(scene_path, {"embedding.domains": choice})
    t = time.perf_counter()
    pipe = pipeline_precompute(scene)
    for f in range(pipe.n_frames):
        r = pipe.frame(f)
    secs = time.perf_counter() - t
    m = pipe.model
    V0, V, F = m.V, r.V, m.F
    diag = float(np.linalg.norm(V0.max(0) - V0.min(0)))
    # the seam band of the handle domains, measured for both choices
    Wh, _ = domain_weights("handles", V0, pipe.cage, pipe.regions)
    seam = seam_measure(V0, V, F, seam_band(F, Wh, 2))
    held = np.zeros(len(V0), bool)
    err = 0.0
    for h in pipe.regions.handles:
        if h.weight is None and h.fixed:
            held[h.vertices] = True
        elif h.weight is None:
            err = max(err, float(np.linalg.norm(V[h.vertices] - h.move(pipe.n_frames - 1, V0[h.vertices]), axis=1).max()))
    ip = interplay(V0, V, held, diag)
    return {"scene": scene.name, "domains": choice, "count": int(m.W.shape[1]),
            "seam_max_deg": seam["max_deg"], "seam_p99_deg": seam["p99_deg"],
            "volume_change_pct": 100 * volume_change(V0, V, F),
            "held_max_rel": ip["max_rel"], "handle_err_rel": err / diag, "seconds": secs}


def main() -> int:
    from primo.reproduce.measures import write_table

    rows = []
    for s in ("knight.toml", "armadillo_handles.toml"):
        for choice in ("one", "handles"):
            rows.append(measure(ROOT / "scenes" / s, choice))
            print(rows[-1], flush=True)
    out = ROOT / "results" / "handles"
    out.mkdir(parents=True, exist_ok=True)
    md = write_table(out, rows, ["scene", "domains", "count", "seam_max_deg", "seam_p99_deg", "volume_change_pct",
                                 "held_max_rel", "handle_err_rel", "seconds"])
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
