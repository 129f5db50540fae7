"""Elephant animation: the refreshed preconditioner against the rest-state one, interleaved in one process (issue 12).

Usage: ``python scripts/elephant_precond_ab.py [frames]`` (default 40; 457 is the whole animation). Prints, per
run, wall and CPU ms a frame (mean, median, p95), Newton iterations, CG steps and refactorisations a frame, and
the load average; one BLAS thread. Each run starts from the rest factor (refactorised, not only relabelled).
"""
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from primo.pipeline import pipeline_precompute
from primo.scene import load_scene

n = int(sys.argv[1]) if len(sys.argv) > 1 else 40
scene = load_scene("scenes/elephant.toml", {"animation.frames": n})
pipe = pipeline_precompute(scene)
N = min(n, pipe.n_frames)
s = pipe.solver
inner = [0]
_solve = s.solve


def counted(*a, **k):
    r = _solve(*a, **k)
    inner[0] += r.inner_iterations
    return r


s.solve = counted
rest = s._bsr(np.tile(np.eye(3), (pipe.cage.n_cells, 1, 1)), ridge=True)


def run(mode):
    pipe.reset()
    s.precond = mode
    s.fac.factor(rest)  # back to the rotated rest factor, whatever the last run left
    s._Rref, s._cg_waste, s.prec_stats = None, 0, {"refreshes": 0, "refresh_s": 0.0}
    inner[0] = 0
    ts, cpu, its = [], [], []
    with threadpool_limits(1):
        for f in range(N):
            t, c = time.perf_counter(), time.process_time()
            r = pipe.frame(f)
            ts.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            its.append(r.iterations)
    return np.array(ts) * 1e3, np.array(cpu) * 1e3, np.array(its)


with threadpool_limits(1):
    pipe.frame(0), pipe.frame(1), pipe.frame(2)  # compile (numba) outside the timed runs
for mode in ["rest", "refresh", "rest", "refresh"]:
    ts, cpu, its = run(mode)
    print(f"{mode:8s} wall mean {ts.mean():.1f} median {np.median(ts):.1f} p95 {np.percentile(ts, 95):.1f} ms | "
          f"CPU mean {cpu.mean():.1f} median {np.median(cpu):.1f} p95 {np.percentile(cpu, 95):.1f} ms | "
          f"iters {its.mean():.2f}, CG {inner[0] / N:.1f}, refactorisations {s.prec_stats['refreshes'] / N:.2f} a frame "
          f"| load {' '.join(open('/proc/loadavg').read().split()[:3])}", flush=True)
