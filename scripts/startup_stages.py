"""Wall time of ``primo run SCENE`` split into exclusive stages, in one fresh process.

    python scripts/startup_stages.py scenes/default.toml --out /tmp/out [--repeat 2]

Each stage's time excludes the stages nested in it; ``imports`` is all time
spent importing modules, wherever the import happens. The process is run
``--repeat`` times (the first run may fill the character cache); one JSON line
per run: wall and CPU seconds per stage, the process's CPU time (user + system,
about what the wall time would be on an idle core: BLAS runs one thread in the
frames), and the load average beside it.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

_CHILD = r"""
import json, sys, time
T0 = time.perf_counter()
import importlib._bootstrap as _ib

acc = {}  # name -> [wall, cpu], exclusive of nested stages
stack = []  # [name, wall start, cpu start, nested wall, nested cpu]


def _enter(name):
    stack.append([name, time.perf_counter(), time.process_time(), 0.0, 0.0])


def _leave():
    name, t0, c0, cw, cc = stack.pop()
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    a = acc.setdefault(name, [0.0, 0.0])
    a[0] += dt - cw
    a[1] += dc - cc
    if stack:
        stack[-1][3] += dt
        stack[-1][4] += dc


_orig_find_and_load = _ib._find_and_load


def _find_and_load(name, import_):
    if stack and stack[-1][0] == "imports":
        return _orig_find_and_load(name, import_)
    _enter("imports")
    try:
        return _orig_find_and_load(name, import_)
    finally:
        _leave()


_ib._find_and_load = _find_and_load


def wrap(obj, attr, name):
    f = getattr(obj, attr)

    def g(*a, **k):
        _enter(name)
        try:
            return f(*a, **k)
        finally:
            _leave()

    setattr(obj, attr, g)


_enter("other")
import primo.cage, primo.deformers, primo.pipeline, primo.run, primo.output, primo.solver, primo.cli  # noqa: E401
import embedding.sampling

wrap(primo.pipeline, "load_model", "model")
wrap(primo.pipeline, "voxelize", "cage")
wrap(primo.solver.PrimoSolver, "__init__", "solver")
import embedding._open3d
wrap(embedding._open3d, "open3d_core", "imports")  # loads a compiled module outside the import system
wrap(primo.pipeline, "deformer_precompute", "embedding")
wrap(primo.run, "pipeline_precompute", "precompute_other")
wrap(primo.pipeline.Pipeline, "frame", "frames")
wrap(primo.run, "write_mesh", "writing")
for fn in ("atomic_write_text", "atomic_write_json"):
    if hasattr(primo.run, fn):
        wrap(primo.run, fn, "writing")
wrap(primo.run, "render_outputs", "pictures")
rc = primo.cli.main(sys.argv[1:])
_leave()
total = time.perf_counter() - T0
print("STAGES " + json.dumps({"in_process_s": round(total, 3), "cpu_s": round(time.process_time(), 3),
                              "wall": {k: round(v[0], 3) for k, v in sorted(acc.items())},
                              "cpu": {k: round(v[1], 3) for k, v in sorted(acc.items())}}))
sys.exit(rc)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--out", required=True)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    for k in range(args.repeat):
        t = time.perf_counter()
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        p = subprocess.run([sys.executable, "-c", _CHILD, "run", args.scene, "--out", args.out, "--quiet"],
                           capture_output=True, text=True, env=os.environ.copy())
        wall = time.perf_counter() - t
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        if p.returncode != 0:
            sys.stderr.write(p.stdout + p.stderr)
            return p.returncode
        line = next(s for s in p.stdout.splitlines() if s.startswith("STAGES "))
        rec = {"run": k + 1, "wall_s": round(wall, 3), "process_cpu_s": round(cpu, 3), **json.loads(line[7:]),
               "loadavg": open("/proc/loadavg").read().split()[:3]}
        print(json.dumps(rec), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
