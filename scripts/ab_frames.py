"""Frame-interleaved A/B of solver settings on a scene: two pipelines in one process, frame by frame.

    python scripts/ab_frames.py scenes/elephant.toml attr:cg_maxiter=50
    python scripts/ab_frames.py scenes/elephant.toml mod:primo.multigrid.SMOOTHER_DAMPING=0.8 [--set animation.frames=100]

Pipeline A is the scene as it is; pipeline B gets every SETTING: ``attr:NAME=VALUE`` sets an attribute of
B's solver (a constructor argument such as ``cg_maxiter``, ``cg_tol``, ``cg_budget``), ``mod:MODULE.NAME=VALUE``
sets a module constant while B solves (restored for A). Frame f is solved on both before frame f + 1,
their order swapped every frame, so that a shared host's drift reaches both alike: a whole pass after
another cannot tell 5 % apart when the host's speed moves by 30 % within minutes. One BLAS thread.
Prints the ratios B / A of the mean and p95 PriMO ms a frame, both sides' figures, Newton iterations
and the preconditioner's factorisations. An A/A run (no setting) shows the noise: on the elephant about
1 % of the mean and 3 % of the p95.
"""
from __future__ import annotations

import argparse
import importlib
import os

import numpy as np
from threadpoolctl import threadpool_limits

from primo.pipeline import pipeline_precompute
from primo.scene import load_scene, parse_override


def _value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"True": True, "False": False, "None": None}.get(text, text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("settings", nargs="*", help="attr:NAME=VALUE or mod:MODULE.NAME=VALUE, for pipeline B")
    ap.add_argument("--set", action="append", default=[], help="scene override for both, KEY=VALUE")
    a = ap.parse_args()
    scene = load_scene(a.scene, dict(parse_override(x) for x in a.set))
    A, B = pipeline_precompute(scene), pipeline_precompute(scene)
    patches = []
    for s in a.settings:
        kind, _, rest = s.partition(":")
        name, eq, text = rest.partition("=")
        if kind not in ("attr", "mod") or not eq:
            ap.error(f"{s!r}: expected attr:NAME=VALUE or mod:MODULE.NAME=VALUE")
        if kind == "attr":
            if not hasattr(B.solver, name):
                ap.error(f"{s!r}: the solver has no attribute {name!r}")
            setattr(B.solver, name, _value(text))
        else:
            module, _, attr = name.rpartition(".")
            m = importlib.import_module(module)
            if not hasattr(m, attr):
                ap.error(f"{s!r}: {module} has no {attr!r}")
            patches.append((m, attr, _value(text)))
    saved = [(m, attr, getattr(m, attr)) for m, attr, _ in patches]
    ms = {"A": [], "B": []}
    its = {"A": [], "B": []}
    with threadpool_limits(1):
        for p in (A, B):  # numba's kernels loaded before anything is timed, on both
            p.frame(0)
            p.reset()
        for f in range(A.n_frames):
            for side in ("AB" if f % 2 == 0 else "BA"):
                if side == "B":
                    for m, attr, v in patches:
                        setattr(m, attr, v)
                try:
                    r = (A if side == "A" else B).frame(f)
                finally:
                    if side == "B":
                        for m, attr, v in saved:
                            setattr(m, attr, v)
                ms[side].append(r.primo_ms)
                its[side].append(r.iterations)
    t = {k: np.asarray(v) for k, v in ms.items()}
    p95 = {k: float(np.percentile(v, 95)) for k, v in t.items()}
    print(f"{' '.join(a.settings) or 'A/A'}: B / A mean {t['B'].mean() / t['A'].mean():.3f}, p95 {p95['B'] / p95['A']:.3f} "
          f"(load {os.getloadavg()[0]:.2f})")
    for k, p in (("A", A), ("B", B)):
        print(f"  {k}: mean {t[k].mean():.1f} ms, median {np.median(t[k]):.1f}, p95 {p95[k]:.1f}; Newton iterations "
              f"{np.mean(its[k]):.2f} a frame (at most {max(its[k])}); factorisations {p.solver.prec_stats['refreshes']}")


if __name__ == "__main__":
    main()
