"""newton vs gauss-newton on a scene, same process, interleaved, one BLAS thread."""
import sys, time, json, numpy as np
from threadpoolctl import threadpool_limits
from primo.scene import load_scene
from primo.pipeline import pipeline_precompute
path = sys.argv[1]
pipe = pipeline_precompute(load_scene(path))
N = pipe.n_frames
def run(h):
    pipe.reset(); pipe.solver.hessian = h
    ts, its, conv, E = [], [], [], []
    with threadpool_limits(1):
        for f in range(N):
            t = time.perf_counter(); r = pipe.frame(f); ts.append(time.perf_counter() - t)
            its.append(r.iterations); conv.append(r.converged); E.append(r.energy)
    return np.array(ts) * 1e3, np.array(its), np.array(conv), np.array(E)
out = {}
for rep in range(2):
    for h in ("newton", "gn"):
        ts, its, conv, E = run(h)
        out.setdefault(h, []).append(dict(median_ms=float(np.median(ts)), mean_ms=float(ts.mean()), iters_mean=float(its.mean()),
                                          iters_max=int(its.max()), converged=int(conv.sum()), frames=N, final_energy_sum=float(E.sum())))
        print(h, out[h][-1], "load", open('/proc/loadavg').read().split()[:3], flush=True)
