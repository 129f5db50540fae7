"""Benchmark of the volumetric PriMO solve: the Armadillo raising an arm.

Scene: the Armadillo (``armadillo_5k.obj`` from the shared data, else the
built-in :func:`primo.models.characters.armadillo_like`), voxelised with ``n``
cells along its longest axis; the cells in the bottom 8 % of its height are
fixed (the feet); the cells beyond ``x > 0.55 max x`` above 30 % of the height
(the right arm beyond the shoulder) are a handle rotated about the z axis
through a shoulder point, by 90 degrees over 60 frames. Every frame is solved
from the last (warm start extrapolated from the last two) to the solver's
stopping rule; every frame is then re-solved from its fast result by exact Newton
with direct factorisations to a relative decrease of 1e-12 (the reference, each end
point certified a local minimum), and the energies are compared.

Entry point: :func:`bench_main` (``argv`` as for a command line); it writes
``bench.csv``, ``bench.md`` and ``scaling.png`` to ``results/primo_bench``.
"""
from __future__ import annotations

import argparse
import io
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cage import Cage, point_cells, voxelize
from .constraints import rigid_handle_motion
from .data import results_root, shared_file
from .energy import rodrigues
from .errors import InputError
from .linalg import available_backends, mkl_library
from .models.characters import armadillo_like
from .models.load import load_model
from .output import check_files_into, write_into
from .scene import ModelSpec
from .solver import TWO_LEVEL_MIN_CELLS, PrimoSolver, extrapolate
from .threads import thread_limit

RESULTS = results_root() / "primo_bench"


@dataclass
class ArmAnimation:
    """The benchmark's constraints: a cage, its handle cells (feet, then arm) and their motion per frame."""

    cage: Cage
    handles: np.ndarray
    frames: list  # (handle_R, handle_t) per frame
    n_feet: int
    n_arm: int


def load_armadillo() -> tuple[np.ndarray, np.ndarray, str]:
    """(V, F, source): the shared 5k Armadillo, else the built-in Armadillo-like character."""
    path = shared_file("armadillo_5k.obj")
    if path is not None:
        m = load_model(ModelSpec(mesh=path))  # the one model loader (a mesh alone: no skeleton, no weights)
        return m.V, m.F, str(path.name)
    m = armadillo_like()
    return np.asarray(m.V, float), np.asarray(m.F, np.int64), "armadillo_like (built-in)"


def arm_scene(V: np.ndarray, F: np.ndarray, cells_per_axis: int, n_frames: int = 60, angle_deg: float = 90.0,
              feet_frac: float = 0.08, arm_frac: float = 0.55) -> ArmAnimation:
    """The arm-raise scene (module doc) on a cage of ``cells_per_axis`` cells along the longest axis."""
    cage = voxelize(V, F, cells_per_axis=cells_per_axis)
    lo, hi = V.min(axis=0), V.max(axis=0)
    x, y = cage.centres[:, 0], cage.centres[:, 1]
    feet = np.flatnonzero(y < lo[1] + feet_frac * (hi[1] - lo[1]))
    arm = np.flatnonzero((x > arm_frac * hi[0]) & (y > lo[1] + 0.3 * (hi[1] - lo[1])))
    arm = np.setdiff1d(arm, feet)
    if len(feet) == 0 or len(arm) == 0:
        raise InputError(f"--cells/--scaling: {cells_per_axis} cells select no feet or no arm cells; use more cells")
    shoulder = np.array([arm_frac * hi[0], cage.centres[arm, 1].mean(), cage.centres[arm, 2].mean()])
    frames = []
    for f in range(1, n_frames + 1):
        Ra = rodrigues(np.array([0.0, 0.0, np.deg2rad(angle_deg) * f / n_frames]))
        _, ta = rigid_handle_motion(cage, arm, Ra, pivot=shoulder)
        Rh = np.concatenate([np.tile(np.eye(3), (len(feet), 1, 1)), np.tile(Ra, (len(arm), 1, 1))])
        th = np.concatenate([np.zeros((len(feet), 3)), ta])
        frames.append((Rh, th))
    return ArmAnimation(cage, np.concatenate([feet, arm]), frames, len(feet), len(arm))


def run_animation(scene: ArmAnimation, solver: PrimoSolver, rel_tol: float = 1e-5, predict: bool = True,
                  max_iter: int = 100) -> dict:
    """Solve every frame from the last; per-frame times (s), iterations, CG steps, energies."""
    prev = prev2 = None
    out = {k: [] for k in ("time", "cpu", "iters", "inner", "energy", "assembly", "solve", "line_search", "stop")}
    states = []
    for Rh, th in scene.frames:
        t0, c0 = time.perf_counter(), time.process_time()
        init = None if prev is None else (extrapolate(prev, prev2) if predict else prev)
        r = solver.solve(Rh, th, init=init, rel_tol=rel_tol, max_iter=max_iter)
        out["time"].append(time.perf_counter() - t0)
        out["cpu"].append(time.process_time() - c0)  # CPU seconds: less sensitive than wall time to a shared machine
        out["iters"].append(r.iterations)
        out["inner"].append(r.inner_iterations)
        out["energy"].append(r.energy)
        out["assembly"].append(r.time_assembly)
        out["solve"].append(r.time_solve)
        out["line_search"].append(r.time_line_search)
        out["stop"].append(r.stop_reason)
        states.append(r)
        prev2, prev = prev, r
    res = {k: np.array(v) for k, v in out.items()}
    res["states"] = states
    return res


def arap_animation(V: np.ndarray, F: np.ndarray, scene: ArmAnimation, iterations: int = 10) -> dict:
    """libigl's ARAP on the surface ``(V, F)`` with the scene's handles: the peer a user would pick.

    The surface vertices in handle cells are constrained to their cell's prescribed rigid motion every
    frame; each frame runs ``iterations`` local-global iterations (``igl.arap_solve``) warm-started from
    the previous frame's result. Precomputation (``igl.arap_precomputation``) is done once, outside the
    per-frame times, as PriMO's is.

    Returns
    -------
    dict
        ``time`` (frames,) seconds per frame, ``precompute_s``, ``n_handle_vertices``, ``U`` the last frame.
    """
    import igl  # libigl: only for this peer

    cells = point_cells(scene.cage, V)
    slot = np.full(scene.cage.n_cells, -1, np.int64)
    slot[scene.handles] = np.arange(len(scene.handles))
    b = np.flatnonzero(slot[cells] >= 0)  # unique by construction (arap_precomputation needs that)
    hb = slot[cells[b]]
    cb = scene.cage.centres[cells[b]]
    data = igl.ARAPData()
    data.max_iter = int(iterations)
    V = np.ascontiguousarray(V, np.float64)
    t0 = time.perf_counter()
    igl.arap_precomputation(V, np.ascontiguousarray(F, np.int64), 3, b.astype(np.int32), data)
    pre = time.perf_counter() - t0
    U = V.copy()
    times = []
    for Rh, th in scene.frames:
        bc = np.einsum("pij,pj->pi", Rh[hb], V[b] - cb) + cb + th[hb]
        t0 = time.perf_counter()
        U = igl.arap_solve(bc, data, U)
        times.append(time.perf_counter() - t0)
    return {"time": np.array(times), "precompute_s": pre, "n_handle_vertices": len(b), "U": U}


def reference_energies(scene: ArmAnimation, fast: list, rel_tol: float = 1e-12, progress=None) -> dict:
    """Every frame re-solved to a relative decrease of ``rel_tol`` from the fast solve's result.

    Exact Newton (Gauss-Newton plus geometric stiffness, fresh direct factorisation every iteration,
    Levenberg-Marquardt shift where the Hessian is indefinite): quadratic convergence, so a 1e-12 solve
    costs a few factorisations. Each end point is then certified a strict local minimum (Cholesky of
    the exact Hessian succeeds). Warm-starting from the fast result measures how far the fast solve
    stopped from the minimum it was converging to; a chain of references could instead follow another
    branch past a snap, which says nothing about the stopping rule.

    Returns energies, iterations, seconds and local-minimum flags per frame.
    """
    s = PrimoSolver(scene.cage, scene.handles, linear="direct", hessian="newton")
    out = {"energy": [], "iters": [], "time": [], "minimum": [], "stop": []}
    for (Rh, th), r0 in zip(scene.frames, fast):
        t0 = time.perf_counter()
        r = s.solve(Rh, th, init=r0, rel_tol=rel_tol, grad_tol=1e-13, max_iter=200)
        out["time"].append(time.perf_counter() - t0)
        out["energy"].append(r.energy)
        out["iters"].append(r.iterations)
        out["stop"].append(r.stop_reason)
        out["minimum"].append(s.is_local_minimum(r))
        if progress is not None:
            progress.update(1)
    return {k: np.array(v) for k, v in out.items()}


def _median_runs(scene, make, repeats, rel_tol, progress=None):
    runs = []
    for _ in range(repeats):
        s = make()
        runs.append(run_animation(scene, s, rel_tol))
        if progress is not None:
            progress.update(1)
    return _summary(runs, s)


def _summary(runs, s):
    """The statistics of repeated runs of one scene (per-frame medians over the runs); ``s`` the last run's
    solver."""
    t = np.median(np.stack([r["time"] for r in runs]), axis=0)  # per-frame median over repeats
    c = np.median(np.stack([r["cpu"] for r in runs]), axis=0)
    r0 = runs[-1]
    return {"ms_frame": 1e3 * float(np.median(t)), "cpu_ms_frame": 1e3 * float(np.median(c)),
            "cpu_ms_frame_mean": 1e3 * float(np.mean(c)), "load": _load1(), "ms_frame_p90": 1e3 * float(np.percentile(t, 90)),
            "iters": float(np.median(r0["iters"])), "iters_max": int(r0["iters"].max()),
            "inner": float(np.median(r0["inner"])),
            "ms_iter": 1e3 * float(np.sum(t) / max(1, r0["iters"].sum())),
            "ms_assembly": 1e3 * float(np.median(r0["assembly"])), "ms_solve": 1e3 * float(np.median(r0["solve"])),
            "iters_p90": float(np.percentile(r0["iters"], 90)), "iters_mean": float(np.mean(r0["iters"])),
            "cg_per_iter": float(r0["inner"].sum() / max(1, r0["iters"].sum())),
            "ms_frame_mean": 1e3 * float(np.mean(t)), "refreshes": int(s.prec_stats["refreshes"]),
            "ms_frame_max": 1e3 * float(np.max(t)),
            "precompute_s": s.time_precompute, "energy": r0["energy"], "stops": set(r0["stop"].tolist()),
            "states": r0["states"],
            "backend": s.backend, "linear": s.linear, "precond": s.precond}


def _load1() -> str:
    """The 1-minute load average (``/proc/loadavg``), or "n/a": written beside every absolute time."""
    try:
        with open("/proc/loadavg") as fh:
            return fh.read().split()[0]
    except OSError:
        return "n/a"


#: the files the benchmark writes into its folder (it keeps whatever else is there)
BENCH_FILES = ("bench.csv", "bench.md", "scaling.png")


def bench_main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see ``--help``. Returns 0 when every checked frame agrees with the reference."""
    p = argparse.ArgumentParser(prog="primo bench", description="PriMO solver benchmark (Armadillo arm raise)")
    p.add_argument("--cells", type=int, nargs="+", default=[24, 32, 40],
                   help="cells along the longest axis for the detailed table (default 24 32 40)")
    p.add_argument("--scaling", type=int, nargs="*", default=[16, 20, 24, 28, 32, 40, 48, 56, 60],
                   help="cells along the axis for the scaling plot (default 16..60: ~650 to ~20,000 cells)")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--angle", type=float, default=90.0, help="arm rotation over the animation, degrees")
    p.add_argument("--repeats", type=int, default=3, help="runs per configuration; per-frame medians")
    p.add_argument("--rel-tol", type=float, default=1e-5, help="stopping rule: relative energy decrease")
    p.add_argument("--backends", nargs="*", default=None,
                   help="linear/back-end pairs to compare at the first --cells value, e.g. pcg/pardiso direct/splu "
                        "pcg/pardiso/gauss-newton (a third field gauss-newton runs the paper's Gauss-Newton "
                        "instead of Newton; default: every installed back-end, pcg and direct, and "
                        "Gauss-Newton on the first)")
    p.add_argument("--no-reference", action="store_true", help="skip the 1e-12 reference solves")
    p.add_argument("--no-arap", action="store_true", help="skip libigl's ARAP beside every size")
    p.add_argument("--scaling-repeats", type=int, default=2,
                   help="runs per scaling size, the sizes in turn round after round (per-frame medians over "
                        "them, as for --repeats)")
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--linear", default="pcg", help="linear step of the chosen configuration")
    p.add_argument("--backend", default="auto", help="back-end of the chosen configuration")
    a = p.parse_args(argv)
    if len(a.scaling) < 2:
        p.error("--scaling: give at least two sizes (the scaling fit needs them)")
    command = "python -m primo.bench" + ("" if argv is None else "".join(f" {x}" for x in argv)) \
        if argv is not None or len(sys.argv) <= 1 else "python -m primo.bench " + " ".join(sys.argv[1:])
    T_start = time.perf_counter()
    os.environ.setdefault("IGL_NUM_THREADS", "1")  # libigl's own thread pool, read on first use
    try:  # threadpoolctl limits only the libraries loaded when it is called: load MKL first
        mkl_library()
    except ImportError:
        pass
    from tqdm import tqdm  # 90 ms of imports, for the progress bar only

    with thread_limit(1):
        return _bench(a, command, T_start, tqdm)


def _arap_median(V, F, scene, repeats):
    return _arap_summary([arap_animation(V, F, scene)["time"] for _ in range(repeats)])


def _arap_summary(ts):
    t = np.median(np.stack(ts), axis=0)  # per-frame median over the runs
    return {"ms_frame": 1e3 * float(np.median(t)), "ms_frame_mean": 1e3 * float(np.mean(t))}


def _bench(a, command, T_start, tqdm) -> int:
    V, F, source = load_armadillo()
    a.out = check_files_into(a.out, BENCH_FILES)  # before minutes of solves
    rows, lines, ok = [], [], True
    pairs = a.backends if a.backends is not None else \
        [f"{lin}/{be}" for lin in ("pcg", "direct") for be in available_backends()] + \
        [f"pcg/{available_backends()[0]}/gauss-newton"]

    # 1. back-end comparison at the first size
    base = arm_scene(V, F, a.cells[0], a.frames, a.angle)
    cmp = {}
    with tqdm(total=len(pairs) * a.repeats, desc=f"back-ends at {a.cells[0]} cells/axis", file=sys.stderr) as bar:
        for pair in pairs:
            # linear/back-end[/gauss-newton]: the third field compares the paper's Gauss-Newton with Newton
            lin, be, *hess = pair.split("/")
            gn = hess == ["gauss-newton"]
            cmp[pair] = _median_runs(base, lambda: PrimoSolver(base.cage, base.handles, linear=lin, backend=be,
                                                               hessian="gn" if gn else "newton"),
                                     a.repeats, a.rel_tol, bar)
            if gn:
                cmp[pair]["linear"] = f"{lin} (gauss-newton)"
    # 2. the chosen configuration at every detailed size, with the reference
    detail, scenes_ = {}, {}
    for n in a.cells:
        sc = scenes_[n] = base if n == a.cells[0] else arm_scene(V, F, n, a.frames, a.angle)
        with tqdm(total=a.repeats + (0 if a.no_reference else a.frames), desc=f"{n} cells/axis",
                  file=sys.stderr) as bar:
            res = _median_runs(sc, lambda: PrimoSolver(sc.cage, sc.handles, linear=a.linear, backend=a.backend),
                               a.repeats, a.rel_tol, bar)
            if not a.no_reference:
                ref = reference_energies(sc, res["states"], progress=bar)
                Eref = ref["energy"]
                err = (res["energy"] - Eref) / Eref
                res["max_rel_err"] = float(np.abs(err).max())
                res["ref"] = ref
                ok &= bool(np.abs(err).max() <= 1e-4)
            else:
                res["max_rel_err"] = float("nan")
        res["n_cells"] = sc.cage.n_cells
        if not a.no_arap:
            res["arap"] = _arap_median(V, F, sc, a.repeats)
        detail[n] = res
    # 3. scaling: the sizes' runs interleaved (round k in turn forwards and backwards over the sizes), so that
    # the host's drift over the minutes of the benchmark reaches every size alike and the fit's ratios
    # between sizes stay a measurement of the solver
    scenes = {n: scenes_[n] for n in a.scaling if n in scenes_}
    for n in a.scaling:
        if n not in scenes:
            scenes[n] = arm_scene(V, F, n, a.frames, a.angle)
    # (ARAP beside each run, so that the ratio column compares runs made next to each other)
    runs = {n: [] for n in a.scaling}
    arap_runs = {n: [] for n in a.scaling}
    last = {}
    with tqdm(total=len(a.scaling) * a.scaling_repeats, desc="scaling", file=sys.stderr) as bar:
        for k in range(a.scaling_repeats):
            for n in (a.scaling if k % 2 == 0 else a.scaling[::-1]):
                sc = scenes[n]
                last[n] = PrimoSolver(sc.cage, sc.handles, linear=a.linear, backend=a.backend)
                runs[n].append(run_animation(sc, last[n], a.rel_tol))
                if not a.no_arap:
                    arap_runs[n].append(arap_animation(V, F, sc)["time"])
                bar.update(1)
    scaling = {}
    for n in a.scaling:
        scaling[n] = _summary(runs[n], last[n])
        scaling[n]["n_cells"] = scenes[n].cage.n_cells
        if not a.no_arap:
            scaling[n]["arap"] = _arap_summary(arap_runs[n])

    # outputs
    hdr = ["table", "cells_per_axis", "n_cells", "linear", "backend", "ms_frame_median", "ms_frame_p90",
           "ms_frame_max", "iters_median", "iters_p90", "iters_max", "cg_median", "ms_iter", "ms_assembly_median",
           "ms_solve_median", "precompute_s", "max_rel_energy_err", "ref_iters_median", "ref_iters_max",
           "ref_certified_minima", "ref_s_frame_median", "arap_ms_frame_median", "cg_per_iter",
           "cpu_ms_frame_median", "load_1min", "preconditioner", "prec_factorisations"]

    def row(tab, n, r):
        ref = r.get("ref")
        rr = [f"{np.median(ref['iters']):g}", int(ref["iters"].max()), f"{int(ref['minimum'].sum())}/{len(ref['minimum'])}",
              f"{np.median(ref['time']):.3f}"] if ref is not None else ["", "", "", ""]
        return [tab, n, r.get("n_cells", base.cage.n_cells), r["linear"], r["backend"], f"{r['ms_frame']:.2f}",
                f"{r['ms_frame_p90']:.2f}", f"{r['ms_frame_max']:.2f}", f"{r['iters']:g}", f"{r['iters_p90']:g}",
                r["iters_max"], f"{r['inner']:g}", f"{r['ms_iter']:.2f}", f"{r['ms_assembly']:.2f}",
                f"{r['ms_solve']:.2f}", f"{r['precompute_s']:.3f}", f"{r.get('max_rel_err', float('nan')):.2e}"] + rr + \
            [f"{r['arap']['ms_frame']:.2f}" if "arap" in r else "", f"{r['cg_per_iter']:.2f}",
             f"{r['cpu_ms_frame']:.2f}", r["load"], r["precond"], r["refreshes"]]

    for pair, r in cmp.items():
        rows.append(row("backends", a.cells[0], r))
    for n, r in detail.items():
        rows.append(row("detail", n, r))
    for n, r in scaling.items():
        rows.append(row("scaling", n, r))
    write_into(a.out, "bench.csv", ("\n".join(",".join(str(x) for x in r) for r in [hdr] + rows) + "\n").encode())

    # power-law fits on the log-log scaling data: cost ~ cells^k
    ns = np.array([scaling[n]["n_cells"] for n in scaling], float)
    ms_f = np.array([scaling[n]["ms_frame"] for n in scaling])
    cpu_f = np.array([scaling[n]["cpu_ms_frame"] for n in scaling])
    ms_i = np.array([scaling[n]["ms_iter"] for n in scaling])
    its = np.array([scaling[n]["iters_mean"] for n in scaling])
    big = ns >= 2000  # above the size where fixed per-call overheads dominate

    def slope(x, y, m=None):
        m = np.ones(len(x), bool) if m is None else m
        return float(np.polyfit(np.log(x[m]), np.log(y[m]), 1)[0]) if m.sum() >= 2 else float("nan")

    k_frame, k_iter, k_its = slope(ns, ms_f), slope(ns, ms_i), slope(ns, its)
    k_frame_big, k_iter_big = slope(ns, ms_f, big), slope(ns, ms_i, big)
    k_cpu_big = slope(ns, cpu_f, big)
    total_min = (time.perf_counter() - T_start) / 60

    b0 = detail[a.cells[0]]
    load = " ".join(open("/proc/loadavg").read().split()[:3]) if os.path.exists("/proc/loadavg") else "n/a"

    def arap(r, key="ms_frame"):
        return f"{r['arap'][key]:.1f}" if "arap" in r else "-"

    def ratio(r):
        return f"{r['ms_frame'] / r['arap']['ms_frame']:.2f}" if "arap" in r else "-"

    lines += ["# PriMO solver benchmark", "",
              f"Command: `{command}` ({total_min:.1f} min wall-clock, this run). Load average at the end "
              f"(1, 5, 15 min): {load}.", "",
              f"Model: {source} ({len(V)} vertices). Feet fixed (bottom 8 % of height), right arm "
              f"(x > 0.55 max x) rotated {a.angle:g} degrees about z through the shoulder over {a.frames} frames; "
              f"each frame warm-started from the last two, stopping at a relative energy decrease of {a.rel_tol:g}. "
              f"Median over {a.repeats} runs of the per-frame time ({a.scaling_repeats} for the scaling table, "
              "whose sizes run in turn, round after round); "
              f"one BLAS thread. Machine: {os.cpu_count()} cores, shared with other jobs (absolute times are noisy; "
              "the ratios against ARAP are measured in the same process). The paper: 1.64 s per frame.", "",
              "Solver: Newton on the exact Hessian (Gauss-Newton matrix plus the geometric stiffness of the "
              "rotation chart), inexact PCG steps (forcing term min(0.3, sqrt(|g|/|g0|)); the stopping test's "
              "Newton decrement estimated as b.x + r.z, CG stopping once it meets the target) on the Newton matrix "
              "kept as each coupled pair's 15 parameters (`primo.linalg.PairMatrix`), preconditioned, below "
              f"{TWO_LEVEL_MIN_CELLS:,} free cells (`refresh`), by a "
              "single-precision factorisation rotated into each cell's frame, refactorised at the current state "
              "(Gauss-Newton plus the definite part of the geometric stiffness) once the CG steps lost to a stale "
              "factor reach the cost of a factorisation (factorisations counted: these; switched to the "
              "two-level cycle once it keeps going stale), and from there on "
              "(`twolevel`) by a two-grid cycle over the voxel hierarchy (block Jacobi on the current model, a "
              "coarse correction over rigid 2x2x2 aggregates whose Galerkin matrix is factorised once a frame: "
              "factorisations counted: these); where the Hessian is indefinite (the arm about to snap to "
              "a lower branch) the step follows the negative curvature CG met and the line search also tries "
              "longer steps. The energy never increases.", "",
              "ARAP: libigl's `arap_precomputation`/`arap_solve` on the surface mesh, the surface vertices in the "
              "handle cells constrained to their cell's motion, 10 local-global iterations a frame, warm-started "
              "from the previous frame; precomputation outside the per-frame times.", "",
              f"## Back-ends at {a.cells[0]} cells along the axis ({base.cage.n_cells} cells, "
              f"{6 * (base.cage.n_cells - len(base.handles))} unknowns)", "",
              "| linear / back-end | ms/frame (median) | p90 | Newton iters/frame | CG steps/frame | ms/iter | precompute s |",
              "|---|---|---|---|---|---|---|"]
    for pair, r in cmp.items():
        lines.append(f"| {pair} | {r['ms_frame']:.1f} | {r['ms_frame_p90']:.1f} | {r['iters']:g} | {r['inner']:g} | "
                     f"{r['ms_iter']:.1f} | {r['precompute_s']:.2f} |")
    lines += ["", f"## Chosen: {a.linear}/{b0['backend']}, beside ARAP", "",
              "| cells/axis | cells | ms/frame median | mean | p90 | max | CPU ms/frame median | load (1 min) | "
              "ARAP ms/frame median | PriMO / ARAP | "
              "iters/frame median, p90, max | CG steps per Newton iter | preconditioner, factorisations | ms/iter | "
              "max rel. energy error vs 1e-12 reference | reference iters/frame (median, max) | certified minima |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, r in detail.items():
        ref = r.get("ref")
        rs = (f"{np.median(ref['iters']):g}, {ref['iters'].max()} | {int(ref['minimum'].sum())}/{len(ref['minimum'])}"
              if ref is not None else "- | -")
        lines.append(f"| {n} | {r['n_cells']} | {r['ms_frame']:.1f} | {r['ms_frame_mean']:.1f} | {r['ms_frame_p90']:.1f} | "
                     f"{r['ms_frame_max']:.0f} | {r['cpu_ms_frame']:.1f} | {r['load']} | {arap(r)} | {ratio(r)} | "
                     f"{r['iters']:g}, {r['iters_p90']:g}, {r['iters_max']} | {r['cg_per_iter']:.2f} | "
                     f"{r['precond']}, {r['refreshes']} | {r['ms_iter']:.1f} | {r['max_rel_err']:.1e} | {rs} |")
    errs_ok = all(r.get("max_rel_err", np.inf) <= 1e-4 for r in detail.values())
    lines += ["", f"Every frame within 1e-4 of the reference at every size: {'yes' if errs_ok else 'NO'}.", "",
              "Reference: every frame re-solved from the fast result by exact Newton with a fresh direct "
              "factorisation per iteration (Levenberg-Marquardt shift where indefinite) to a relative decrease of "
              "1e-12 or a scaled gradient of 1e-13; each end point certified a strict local minimum by a successful "
              "Cholesky factorisation of the exact Hessian. Error = (E_fast - E_ref) / E_ref.", "",
              "## Scaling", "", "| cells/axis | cells | ms/frame (median) | p90 | CPU ms/frame | load (1 min) | "
              "iters/frame (mean, max) | "
              "CG steps per Newton iter | preconditioner, factorisations | ms/iter | ARAP ms/frame | PriMO / ARAP |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, r in scaling.items():
        lines.append(f"| {n} | {r['n_cells']} | {r['ms_frame']:.1f} | {r['ms_frame_p90']:.1f} | "
                     f"{r['cpu_ms_frame']:.1f} | {r['load']} | {r['iters_mean']:.2f}, {r['iters_max']} | {r['cg_per_iter']:.2f} | {r['precond']}, {r['refreshes']} | "
                     f"{r['ms_iter']:.1f} | {arap(r)} | {ratio(r)} |")
    lines += ["", f"Power-law fits (least squares on log-log, all sizes {int(ns.min())}-{int(ns.max())} cells): "
              f"time/frame ~ cells^{k_frame:.2f}, time/iteration ~ cells^{k_iter:.2f}, iterations/frame ~ "
              f"cells^{k_its:.2f}; from 2,000 cells up: time/frame ~ cells^{k_frame_big:.2f}, "
              f"time/iteration ~ cells^{k_iter_big:.2f}; CPU time/frame ~ cells^{k_cpu_big:.2f}.", "", "![scaling](scaling.png)", ""]
    write_into(a.out, "bench.md", "\n".join(lines).encode())

    import matplotlib  # heavy: only for the figure

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.loglog(ns, ms_f, "o-", label=f"ms/frame (median), ~cells^{k_frame:.2f}")
    ax.loglog(ns, ms_i, "s--", label=f"ms/iteration, ~cells^{k_iter:.2f}")
    ax.loglog(ns, ms_f[0] * (ns / ns[0]), ":", color="gray", lw=1, label="linear reference")
    ax.axhline(50, color="r", ls="--", lw=1, label="50 ms bar")
    ax.axhline(1640, color="k", ls=":", lw=1, label="paper, 1.64 s")
    ax.set_xlabel("cells")
    ax.set_ylabel("ms")
    ax.set_title("PriMO solve, Armadillo arm raise (60 frames)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    write_into(a.out, "scaling.png", buf.getvalue())
    print("\n".join(lines))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(bench_main())
