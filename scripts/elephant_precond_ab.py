"""Elephant animation: the refreshed preconditioner against the rest-state one, interleaved in one process (issue 12)."""
import time, sys, numpy as np
from threadpoolctl import threadpool_limits
from primo.scene import load_scene
from primo.pipeline import pipeline_precompute
n = int(sys.argv[1]) if len(sys.argv) > 1 else 40
scene = load_scene("scenes/elephant.toml", {"animation.frames": n})
pipe = pipeline_precompute(scene)
N = min(n, pipe.n_frames)
def run(mode):
    pipe.reset(); s = pipe.solver; s.precond = mode; s._Rref = None
    if hasattr(s, "_cg_waste"): s._cg_waste = 0
    ts, its = [], []
    with threadpool_limits(1):
        for f in range(N):
            t = time.perf_counter(); r = pipe.frame(f); ts.append(time.perf_counter() - t); its.append(r.iterations)
    return np.array(ts) * 1e3, np.array(its)
res = {}
for mode in ["rest", "refresh", "rest", "refresh"]:
    ts, its = run(mode)
    res.setdefault(mode, []).append(ts)
    print(mode, f"mean {ts.mean():.0f} median {np.median(ts):.0f} p95 {np.percentile(ts,95):.0f} ms, iters {its.mean():.2f}", open('/proc/loadavg').read().split()[:3], flush=True)
