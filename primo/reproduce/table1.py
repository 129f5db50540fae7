"""Table 1 of the paper: init and per-frame time of single and multi-domain RBF embedding against sample count.

Writes ``table1.csv`` (``samples,method,init_ms,runtime_ms,total_ms``; methods
``single``, ``multi``, ``scipy``), ``table1.md`` (our numbers beside the
paper's, the machine, the settings, where the time goes) and ``table1.png``.

A frame is: centre displacements in, smoothed surface out. The displacements
come from a real deformation: one bone's region (the extremity farthest from
the model's centroid) bends progressively about its seam with the rest, up to
``max_angle``, and every centre moves by linear blend skinning of that rigid
motion with its barycentrically interpolated weights. ``runtime`` is the
median over the frames, ``init`` the median over ``init_repeats`` precomputes,
each timed by the embedding code itself. ``scipy`` fits
``RBFInterpolator(kernel='gaussian', epsilon=1/sigma, degree=1)`` on the
frame's centre displacements and evaluates it at every vertex, each frame.
All methods run with BLAS limited to one thread: these systems are small
enough that thread hand-offs cost more than they save on a shared 2-core box.
"""
from __future__ import annotations

import csv
import io
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as _np
import numpy as np
import scipy
from scipy.interpolate import RBFInterpolator

from embedding.baselines import single_rbf_precompute
from embedding.domains import dominant_bone, seam_vertices
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import barycentric_interpolate, poisson_disk_centres
from embedding.sigma import SIGMA_FACTOR
from embedding.surface import crop_faces, surface_precompute
from primo.models.catalogue import character_model
from primo.output import check_files_into, write_into
from primo.threads import thread_limit

SAMPLES = (50, 100, 150, 200, 250, 300, 350)

#: Least centres per domain for the table. The library default (10,
#: :data:`embedding.domains.MIN_CENTRES`) merges all six domains of the Table 1
#: model into one at 50 samples (8 or 9 centres each), and the paper's table has
#: six domains at every count; 5 keeps them (a linear part plus at least one
#: kernel degree of freedom), and the condition guard still applies.
TABLE_MIN_CENTRES = 5

#: The paper's Table 1 (ms), model of 5,103 vertices, 10,202 triangles, six domains.
PAPER = {
    "init": {"single": (1.02, 3.92, 13.63, 27.98, 52.34, 91.48, 144.99), "multi": (0.18, 0.43, 1.08, 1.90, 3.26, 5.53, 8.51)},
    "runtime": {"single": (19.54, 30.51, 44.94, 57.81, 72.56, 86.56, 103.09), "multi": (28.17, 42.52, 58.77, 74.11, 89.81, 105.73, 119.82)},
    "total": {"single": (20.56, 34.43, 58.57, 85.79, 124.90, 178.04, 248.08), "multi": (28.35, 42.95, 59.85, 76.01, 93.07, 111.26, 128.33)},
}


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def bend_pose(V: np.ndarray, F: np.ndarray, W: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """The bone to bend, its pivot and bending axis.

    The bone is the one whose weighted centroid is farthest from the model's
    centroid (an extremity); the pivot is the centroid of its domain's seam
    (where a joint would be, without needing the skeleton); the axis is
    perpendicular to the pivot-to-region direction.

    Returns
    -------
    bone : int, pivot : (3,), axis : (3,)
    """
    vb = dominant_bone(W)
    owned = np.flatnonzero(np.bincount(vb, minlength=W.shape[1]) > 0)
    cent = (W[:, owned].T @ V) / W[:, owned].sum(axis=0)[:, None]
    bone = int(owned[np.argmax(np.linalg.norm(cent - V.mean(axis=0), axis=1))])
    region = vb == bone
    seam = seam_vertices(F, vb) & region
    pivot = V[seam].mean(axis=0) if seam.any() else cent[list(owned).index(bone)]
    d = V[region].mean(axis=0) - pivot
    d = d / (np.linalg.norm(d) or 1.0)
    ref = np.eye(3)[np.argmin(np.abs(d))]
    return bone, pivot, np.cross(d, ref)


def lbs_centre_frames(
    V: np.ndarray, F: np.ndarray, W: np.ndarray, C: np.ndarray, fid: np.ndarray, B: np.ndarray,
    frames: int, *, max_angle: float = np.pi / 3,
) -> np.ndarray:
    """Centre displacements of a progressive bend, (frames, n, 3), by linear blend skinning.

    Frame t rotates the bone chosen by :func:`bend_pose` by ``max_angle * (t + 1) / frames``
    about its pivot; every other bone stays put. A centre moves by its
    interpolated weight of that bone times the bone's rigid motion.
    """
    bone, pivot, axis = bend_pose(V, F, W)
    wc = barycentric_interpolate(W, F, fid, B)[:, bone : bone + 1]
    out = np.empty((frames, C.shape[0], 3))
    for t in range(frames):  # a loop over frames, each vectorised over centres
        R = _rotation(axis, max_angle * (t + 1) / frames)
        out[t] = wc * ((C - pivot) @ R.T + pivot - C)
    return out


def _measure(V, F, W, n, *, surface, frames, seed, smoothing_iterations, band, sigma_factor, smooth, init_repeats,
             min_centres):
    load0 = os.getloadavg()[0]
    s = poisson_disk_centres(V, F, n, seed=seed)
    Us = lbs_centre_frames(V, F, W, s.C, s.fid, s.B, frames)
    kw = dict(sigma_factor=sigma_factor, band=band, smoothing_iterations=smoothing_iterations, smooth=smooth,
              min_centres=min_centres,
              surface=surface)
    # one untimed precompute each first (first-call costs: lazy imports, first-touch of buffers), then the repeats
    multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, **kw)
    single_rbf_precompute(V, s.C, sigma_factor=sigma_factor)
    multis, cpu = [], []
    for _ in range(init_repeats):
        c0 = time.process_time()
        multis.append(multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, **kw))
        cpu.append((time.process_time() - c0) * 1e3)
    singles = [single_rbf_precompute(V, s.C, sigma_factor=sigma_factor) for _ in range(init_repeats)]
    multi, single = multis[-1], singles[-1]
    multi.deform(Us[0]), single.deform(Us[0])  # warm caches before timing

    def frames_of(emb):
        """Every frame's (runtime, stages), and the last frame. A frame's result is dropped before the next,
        as in a frame loop: kept, each fresh (m, 3) output would add its first-touch page faults (about
        0.1 ms a frame on this machine) to the time of any method."""
        times, last = [], None
        for U in Us:
            last = emb.deform(U)
            times.append((last.runtime_ms, last.stages_ms))
        return times, last

    rm, last_m = frames_of(multi)
    # the memory-bound floor of a frame: reading the fused operator's bytes once
    T = multi._fused.T
    read = []
    for _ in Us:
        t0 = time.perf_counter()
        T.sum()
        read.append((time.perf_counter() - t0) * 1e3)
    # the unfused computation of the same frames (the per-domain operator, then the smoothing's iterations)
    multi.deform_reference(Us[0])
    unfused = []
    for U in Us:
        t0 = time.perf_counter()
        Xu = multi.deform_reference(U)
        unfused.append((time.perf_counter() - t0) * 1e3)
    fused_err = float(np.abs(last_m.V - Xu).max() / max(np.abs(Us[-1]).max(), 1e-300))
    rs, last_s = frames_of(single)
    eps = 1.0 / single.sigmas[0]  # same width as our single RBF
    RBFInterpolator(s.C, Us[0], kernel="gaussian", epsilon=eps, degree=1)(V)
    sc = []
    for U in Us:
        t0 = time.perf_counter()
        Vs = V + RBFInterpolator(s.C, U, kernel="gaussian", epsilon=eps, degree=1)(V)
        sc.append((time.perf_counter() - t0) * 1e3)
    agree = float(np.abs(Vs - last_s.V).max() / max(np.abs(Us[-1]).max(), 1e-300))
    med = lambda xs: float(np.median(xs))  # noqa: E731
    return {
        "multi": (med([e.init_ms for e in multis]), med([t for t, _ in rm])),
        "single": (med([e.init_ms for e in singles]), med([t for t, _ in rs])),
        "init_min": {"multi": min(e.init_ms for e in multis), "single": min(e.init_ms for e in singles)},
        "init_cpu": float(np.median(cpu)),
        "scipy": (0.0, med(sc)),
        "stages": {
            "fused": med([st["interpolate"] for _, st in rm]),
            "unfused": med(unfused),
            **{f"init:{k}": med([e.init_stages_ms[k] for e in multis]) for k in multi.init_stages_ms},
        },
        "max_disp": float(np.abs(Us).max()),
        "operator_mb": T.nbytes / 1e6,
        "operator_groups": multi._fused.n_groups,
        "operator_read_ms": med(read),
        "fused_vs_unfused": fused_err,
        "scipy_vs_single": agree,
        "report": multi.partition.report(),
        "sigmas": multi.sigmas.copy(),
        "conds": multi.conds.copy(),
        "band_vertices": int(multi.partition.band_mask.sum()),
        "n_domains": multi.partition.n_domains,
        "load": (load0, os.getloadavg()[0]),
    }


def edge_strain(V0: np.ndarray, V1: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Per-vertex largest relative length change ``|l1 / l0 - 1|`` over the incident edges ``E``."""
    l0 = np.linalg.norm(V0[E[:, 0]] - V0[E[:, 1]], axis=1)
    l1 = np.linalg.norm(V1[E[:, 0]] - V1[E[:, 1]], axis=1)
    r = np.abs(l1 / np.maximum(l0, 1e-300) - 1.0)
    out = np.zeros(V0.shape[0])
    np.maximum.at(out, E[:, 0], r)
    np.maximum.at(out, E[:, 1], r)
    return out


def smoothing_figure(
    path: str | os.PathLike, V: np.ndarray, F: np.ndarray, W: np.ndarray, *, n: int = 350, seed: int = 0,
    iterations: int = 5, band: int = 2, sigma_factor: float = SIGMA_FACTOR, max_angle: float = np.pi / 3,
    radius: float | None = None, views: tuple = ("right", "front"), min_centres: int = TABLE_MIN_CENTRES,
) -> dict:
    """One deformation (the last frame of the Table 1 bend) with and without seam smoothing, close up on the bent seam.

    Two rows of three panels, two views each: top, the per-vertex edge strain
    (largest ``|l / l_rest - 1|`` over the incident edges) after 0 iterations,
    ``iterations`` iterations on positions, and on displacements; bottom, the
    rest surface with the smoothing band marked, then how far each smoothing
    mode moved the surface away from the unsmoothed result. Returns the
    numbers quoted in table1.md.
    """
    from primo.render import render_meshes_grid

    s = poisson_disk_centres(V, F, n, seed=seed)
    U = lbs_centre_frames(V, F, W, s.C, s.fid, s.B, 1, max_angle=max_angle)[0]
    bone, pivot, axis = bend_pose(V, F, W)
    surface = surface_precompute(V, F)
    kw = dict(sigma_factor=sigma_factor, band=band, surface=surface, min_centres=min_centres)
    e0 = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth=None, **kw)
    ep = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth="positions", smoothing_iterations=iterations, **kw)
    ed = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth="displacements", smoothing_iterations=iterations, **kw)
    X0, Xp, Xd = e0.deform(U).V, ep.deform(U).V, ed.deform(U).V
    E = surface.E
    st = {k: edge_strain(V, X, E) for k, X in (("none", X0), ("positions", Xp), ("displacements", Xd))}
    moved = {"positions": np.linalg.norm(Xp - X0, axis=1), "displacements": np.linalg.norm(Xd - X0, axis=1)}
    # close-up: the bent bone's seam with the rest, within `radius` of the pivot
    vb = e0.partition.vertex_domain
    seam = e0.partition.seam
    bent_dom = int(np.bincount(vb[dominant_bone(W) == bone]).argmax())
    if radius is None:
        radius = 2.0 * float(np.linalg.norm(V[seam & (vb == bent_dom)] - pivot, axis=1).max())
    keep = np.linalg.norm(V - pivot, axis=1) <= radius
    Fc, idx = crop_faces(F, keep)
    local = np.zeros(V.shape[0], dtype=bool)
    local[idx] = True
    bandc = e0.partition.band_mask[idx].astype(float)
    slim = (0.0, float(max(np.percentile(st["none"][idx], 99.5), 1e-12)))
    mlim = (0.0, float(max(moved["positions"][idx].max(), moved["displacements"][idx].max(), 1e-12)))
    items = [
        (X0[idx], Fc, {"scalars": st["none"][idx], "clim": slim, "cmap": "magma"}, "0 it.: strain"),
        (Xp[idx], Fc, {"scalars": st["positions"][idx], "clim": slim, "cmap": "magma"}, f"{iterations} it. positions: strain"),
        (Xd[idx], Fc, {"scalars": st["displacements"][idx], "clim": slim, "cmap": "magma"}, f"{iterations} it. displ.: strain"),
        (V[idx], Fc, {"scalars": bandc, "clim": (0.0, 1.0), "cmap": "coolwarm"}, f"rest: band ({band} rings)"),
        (Xp[idx], Fc, {"scalars": moved["positions"][idx], "clim": mlim, "cmap": "viridis"}, "positions: moved"),
        (Xd[idx], Fc, {"scalars": moved["displacements"][idx], "clim": mlim, "cmap": "viridis"}, "displ.: moved"),
    ]
    render_meshes_grid(
        path, items, views=views, ncols=3, cell_size=(260, 300),
        title=f"{n} centres, bend {np.degrees(max_angle):.0f} deg: seam close-up, strain clim {slim[1]:.3f}, "
        f"moved clim {mlim[1]:.3g}",
    )
    inb = e0.partition.band_mask
    return {
        "strain_p99_band": {k: float(np.percentile(v[inb & local], 99)) for k, v in st.items()},
        "strain_max_band": {k: float(v[inb & local].max()) for k, v in st.items()},
        "moved_max": {k: float(v[local].max()) for k, v in moved.items()},
        "moved_unbent_seams": {k: float(v[inb & ~local].max()) for k, v in moved.items()},
        "radius": radius,
    }


#: the files Table 1 writes into its folder (it keeps whatever else is there)
TABLE1_FILES = ("table1.csv", "table1.md", "table1.png", "smoothing.png")


def table1(
    out_dir: str | os.PathLike,
    V: np.ndarray,
    F: np.ndarray,
    W: np.ndarray,
    *,
    samples: tuple[int, ...] = SAMPLES,
    frames: int = 50,
    seed: int = 0,
    smoothing_iterations: int = 5,
    band: int = 2,
    smooth: str = "positions",
    sigma_factor: float = SIGMA_FACTOR,
    init_repeats: int = 21,
    model_name: str = "model",
    figure: bool = True,
    min_centres: int = TABLE_MIN_CENTRES,
) -> list[dict]:
    """Measure Table 1 on a skinned surface and write table1.csv, table1.md, table1.png to ``out_dir``.

    Parameters
    ----------
    out_dir : path
    V : (m, 3) float array, F : (f, 3) int array, W : (m, b) float array
        The skinned surface.
    samples : tuple of int
        Centre counts (the paper: 50 to 350).
    frames : int
        Frames of the bend; runtime is the median over them (use >= 50 for the table).
    seed : int
        Poisson-disk seed.
    smoothing_iterations, band : int
        Seam smoothing: Laplacian iterations per frame and band width in rings.
    smooth : {"positions", "displacements"}
        The paper smooths positions.
    sigma_factor : float
        ``sigma = sigma_factor x`` mean nearest-neighbour centre spacing (per domain for multi).
    init_repeats : int
        Precomputes per method whose init times are medianed.
    model_name : str
        Names the model in the report.
    min_centres : int
        Domains with fewer centres are merged (see :data:`TABLE_MIN_CENTRES`).
    figure : bool
        Also write ``smoothing.png`` (:func:`smoothing_figure`, at the largest sample count).

    Returns
    -------
    list of dict
        The CSV rows.
    """
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    W = np.asarray(W, dtype=float)
    if frames < 1 or init_repeats < 1:
        raise ValueError(f"frames and init_repeats must be >= 1, got {frames} and {init_repeats}")
    out = check_files_into(out_dir, TABLE1_FILES if figure else TABLE1_FILES[:3])  # before the measurements
    results = {}
    with thread_limit(1):
        surface = surface_precompute(V, F)
        settings_surface_ms = surface.init_ms
        for n in samples:
            results[n] = _measure(
                V, F, W, n, surface=surface, frames=frames, seed=seed, smoothing_iterations=smoothing_iterations, band=band,
                sigma_factor=sigma_factor, smooth=smooth, init_repeats=init_repeats, min_centres=min_centres,
            )
    rows = []
    for n in samples:
        for method in ("single", "multi", "scipy"):
            i, r = results[n][method]
            rows.append({"samples": n, "method": method, "init_ms": round(i, 4), "runtime_ms": round(r, 4), "total_ms": round(i + r, 4)})

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["samples", "method", "init_ms", "runtime_ms", "total_ms"], lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    write_into(out, "table1.csv", buf.getvalue().encode())
    fig = None
    if figure:
        with tempfile.TemporaryDirectory() as tmp:  # rendered aside, then written into the folder like the rest
            fig = smoothing_figure(Path(tmp) / "smoothing.png", V, F, W, n=max(samples), seed=seed,
                                   iterations=smoothing_iterations or 5, band=band, sigma_factor=sigma_factor,
                                   min_centres=min_centres)
            write_into(out, "smoothing.png", (Path(tmp) / "smoothing.png").read_bytes())
    settings = dict(frames=frames, seed=seed, smoothing_iterations=smoothing_iterations, band=band, smooth=smooth,
                    sigma_factor=sigma_factor, init_repeats=init_repeats, surface_ms=settings_surface_ms, figure=fig,
                    min_centres=min_centres)
    write_into(out, "table1.md", _markdown(results, samples, V, F, W, model_name, settings).encode())
    write_into(out, "table1.png", _plot(results, samples))
    return rows


def _markdown(results, samples, V, F, W, model_name, settings) -> str:
    loads = [x for n in samples for x in results[n]["load"]]
    L = [f"# Table 1: embedding timings ({model_name})", ""]
    L += [
        f"Model: {len(V)} vertices, {len(F)} triangles, {W.shape[1]} weight columns "
        f"(the paper's: 5,103 vertices, 10,202 triangles, six domains).",
        "",
        "## Settings",
        "",
        f"- Frames: {settings['frames']} of a progressive bend (one extremity bone rotated about its seam up to 60 degrees, "
        "centres moved by linear blend skinning); runtime = median per frame, init = median of "
        f"{settings['init_repeats']} precomputes (after one untimed warm-up), each timed by the code with `time.perf_counter`.",
        f"- Domains: dominant bone; a domain with fewer than {settings['min_centres']} centres is merged into a neighbour "
        "(the library default is 10; the table keeps the paper's six domains down to 50 samples); domains per sample "
        "count in the stage table.",
        f"- Seam smoothing: {settings['smoothing_iterations']} cotangent Laplacian iterations on a band of "
        f"{settings['band']} rings around the seams, smoothing {settings['smooth']} (negative cotangents clamped to 1e-3).",
        f"- Sigma rule: sigma = {settings['sigma_factor']:g} x mean nearest-neighbour distance between the domain's centres "
        "(multi: per domain; single and scipy: over all centres). Poisson-disk seed "
        f"{settings['seed']}.",
        "- single: one Gaussian + linear RBF over all centres, precomputed like multi (no smoothing, as in the paper). "
        "scipy: `RBFInterpolator(kernel='gaussian', epsilon=1/sigma, degree=1)` fitted and evaluated every frame (init 0).",
        "- BLAS limited to one thread for every method (threadpoolctl).",
        "- The mesh-only analysis (edges, their lengths, adjacency, clamped cotangent weights and their row-normalised "
        "Jacobi rows; `embedding.surface.surface_precompute`) is done once per model, like loading it, "
        f"{settings['surface_ms']:.2f} ms, and shared by every multi-domain init; it is not in the init column (a "
        "precompute not given it computes it and counts it, stage `surface`). Everything that depends on the centres is (partition and merging, sigmas, LU, per-domain "
        "operators, band smoothing operator).",
        "",
        "## What init and runtime include",
        "",
        "- init (ours, multi): validation, domain partition and merging, seam band, sigmas, per domain the Gaussian "
        "system, its LU factors and condition estimate, inv(A)[:, :n] (centre values to coefficients), the kernel and "
        "polynomial values at the domain's vertices, the band's smoothing operator, and folding all of it into the "
        "per-frame operator; all of it depends on the "
        "centres. Not in init: Poisson-disk sampling (the paper's init excludes it too) and the mesh-only analysis above.",
        "- runtime (ours, multi): one pass of one affine operator, X = X0 + T U, interpolation and seam smoothing "
        "together (`embedding.fused`): a row outside the band is its domain's folded row M_d = K_d inv(A_d)[:, :n_d], a "
        "band row the smoothing's composed stencil applied to the folded rows it reaches (dense over the few domains "
        "across its seam), both made at init; rows are grouped by the centres they read, and a frame is one compiled "
        "loop over the groups. "
        "single (one system of n + 4 >= 128 unknowns) keeps only its LU factors and solves per frame instead: "
        "forming inv(A)[:, :n] would cost O(n^3) at init. single's init is mostly memory: filling a fresh "
        "5103 x (n + 4) kernel array (14 MB at 350 centres).",
        "- The paper's init most plausibly is building and factoring the per-domain interpolation systems only (its multi "
        "init grows like the sum of n_d^3 over domains, 8.5 ms at 350) and its runtime evaluates the RBFs at every vertex "
        "each frame (single runtime grows linearly with the centres, 19.5 to 103 ms). We evaluate the kernels at the "
        "vertices once, in init, so our init does more than the paper's and our runtime less: compare totals as well.",
        "",
        "## Machine",
        "",
        f"- {platform.platform()}, {platform.processor() or platform.machine()}, os.cpu_count() = {os.cpu_count()} "
        "(shared with other jobs: times are noisy)",
        f"- 1-minute load average during the run: {min(loads):.2f} to {max(loads):.2f} (per sample count in the "
        "stage table below); with more runnable jobs than cores, medians include time spent waiting for a core.",
        f"- Python {platform.python_version()}, numpy {_np.__version__}, scipy {scipy.__version__}",
        "",
        "## Ours beside the paper (ms)",
        "",
    ]
    paper_idx = {n: SAMPLES.index(n) for n in samples if n in SAMPLES}
    L.append("| samples | " + " | ".join(str(n) for n in samples) + " |")
    L.append("|---|" + "---|" * len(samples))

    def cell(kind, method, n):
        i, r = results[n][method]
        ours = {"init": i, "runtime": r, "total": i + r}[kind]
        p = PAPER.get(kind, {}).get(method)
        return f"{ours:.3f}" + (f" ({p[paper_idx[n]]:.2f})" if p is not None and n in paper_idx else "")

    for kind in ("init", "runtime", "total"):
        for method in ("single", "multi", "scipy"):
            if method == "scipy" and kind == "init":
                continue
            L.append(f"| {kind}, {method} | " + " | ".join(cell(kind, method, n) for n in samples) + " |")
    L += ["", "Paper's value in parentheses where the sample count is one of the paper's.", "",
          "## The paper's Table 1 (ms)", "",
          "| samples | " + " | ".join(str(n) for n in SAMPLES) + " |", "|---|" + "---|" * len(SAMPLES)]
    for kind in ("init", "runtime", "total"):
        for method in ("single", "multi"):
            L.append(f"| {kind}, {method} | " + " | ".join(f"{v:.2f}" for v in PAPER[kind][method]) + " |")
    L += ["", "## Speed ratios", "",
          "How many times faster we are (ratio > 1) or slower (< 1). Paper ratios compare different machines and "
          "languages (the paper: C++ of 2008-era hardware, ours: Python/NumPy now) and a different split of work "
          "between init and runtime (see above).", "",
          "| samples | scipy / multi runtime | scipy / single runtime | paper / ours, multi init | "
          "paper / ours, multi runtime | paper / ours, multi total | paper / ours, single total |",
          "|---|---|---|---|---|---|---|"]
    for n in samples:
        r = results[n]
        mi, mr = r["multi"]
        si, sr = r["single"]
        cells = [f"{r['scipy'][1] / max(mr, 1e-12):.1f}x", f"{r['scipy'][1] / max(sr, 1e-12):.1f}x"]
        if n in paper_idx:
            k = paper_idx[n]
            cells += [f"{PAPER['init']['multi'][k] / mi:.2f}x", f"{PAPER['runtime']['multi'][k] / mr:.0f}x",
                      f"{PAPER['total']['multi'][k] / (mi + mr):.1f}x", f"{PAPER['total']['single'][k] / (si + sr):.1f}x"]
        else:
            cells += ["-"] * 4
        L.append(f"| {n} | " + " | ".join(cells) + " |")
    L += ["", "## Where the multi-domain time goes (ms, medians)", ""]
    keys = list(results[samples[0]]["stages"])
    L.append("| samples | domains | " + " | ".join(keys) + " | init wall (min) | init CPU | scipy / multi runtime | load avg |")
    L.append("|---|" + "---|" * (len(keys) + 5))
    for n in samples:
        st = results[n]["stages"]
        ratio = results[n]["scipy"][1] / max(results[n]["multi"][1], 1e-12)
        la = results[n]["load"]
        L.append(f"| {n} | {results[n]['n_domains']} | " + " | ".join(f"{st[k]:.3f}" for k in keys)
                 + f" | {results[n]['multi'][0]:.2f} ({results[n]['init_min']['multi']:.2f}) | {results[n]['init_cpu']:.2f}"
                 + f" | {ratio:.1f}x | {la[0]:.1f}-{la[1]:.1f} |")
    last = samples[-1]
    res = results[last]
    L += [
        "",
        "`fused` is the per-frame operator (centre displacements to smoothed vertex positions, the frame's whole work "
        "after validation; the embedding reports it as stage `interpolate`, with `smooth` 0); `unfused` the same frame "
        "computed the way it was before the fusion, in the same run: the block-diagonal operator D = M U, then the band "
        "iterations; "
        "`init:*` are the precompute stages: `surface` the mesh-only analysis when not shared (0 here), `domains` "
        "validation + partition + merging + seam band, `sigma` centre distances and the sigma rule, `systems` per-domain "
        "Gaussian system, LU, condition estimate, inv(A)[:, :n] and the vertex kernel values, `smoothing` the band "
        "operator, `assemble` folding each domain's kernel values and inv(A)[:, :n] and the band's iterations into "
        "the fused operator. Stage medians need not add up to the init median: a pause for a core lands in "
        "one stage of one repeat. `init CPU` is the median process CPU time of a multi init (`time.process_time`): the "
        "init's own work, without the waits for a core that the wall time includes when the machine is loaded; about a "
        "third of it is first-touch page faults of the ~2.5 MB of vertex kernel values at 350 centres (a fresh 2.5 MB "
        "array costs ~1.1 ms to fill here, ~0.1 ms when reused).",
        "",
        f"## Speed bar at {last} centres",
        "",
        f"- multi runtime (the fused operator: interpolation and seam smoothing) {res['multi'][1]:.3f} ms a frame "
        f"(bar 0.3 ms), {res['scipy'][1] / max(res['multi'][1], 1e-12):.1f}x below scipy in the same run (bar 20x); "
        f"the unfused computation of the same frames {res['stages']['unfused']:.3f} ms; the operator is "
        f"{res['operator_mb']:.2f} MB in {res['operator_groups']} row groups, reading it once takes "
        f"{res['operator_read_ms']:.3f} ms; fused and unfused agree to {res['fused_vs_unfused']:.1e} (relative to the "
        "largest displacement).",
        f"- multi init {res['multi'][0]:.3f} ms median, "
        f"{res['init_min']['multi']:.3f} ms fastest of {settings['init_repeats']}, {res['init_cpu']:.3f} ms CPU time "
        "median (bar 10 ms, wall).",
        f"- largest centre displacement {res['max_disp']:.4g}; scipy and our single RBF agree to {res['scipy_vs_single']:.2e} "
        "(relative to the largest displacement).",
        f"- band: {res['band_vertices']} vertices; sigmas {np.array2string(res['sigmas'], precision=4)}; "
        f"estimated condition numbers {np.array2string(res['conds'], precision=2)}.",
        "",
        "```",
        res["report"],
        "```",
        "",
    ]
    fig = settings.get("figure")
    if fig:
        L += [
            "## Seam smoothing, one deformation",
            "",
            "![smoothing](smoothing.png)",
            "",
            f"`smoothing.png`: the last frame of the bend at {last} centres, close-up within {fig['radius']:.3g} of the "
            "bent bone's seam, two views per panel. Top: per-vertex edge strain (largest |l / l_rest - 1| over the incident "
            f"edges) with 0 and {settings['smoothing_iterations']} iterations, smoothing positions (the paper) and "
            "displacements. Bottom: the rest surface with the band, and how far each smoothing mode moved the surface.",
            "",
            "| | 0 iterations | positions | displacements |",
            "|---|---|---|---|",
            "| edge strain, 99th percentile in the band (close-up) | "
            + " | ".join(f"{fig['strain_p99_band'][k]:.3f}" for k in ("none", "positions", "displacements")) + " |",
            "| edge strain, max in the band (close-up) | "
            + " | ".join(f"{fig['strain_max_band'][k]:.3f}" for k in ("none", "positions", "displacements")) + " |",
            "| largest move by smoothing, close-up | - | "
            + " | ".join(f"{fig['moved_max'][k]:.3g}" for k in ("positions", "displacements")) + " |",
            "| largest move by smoothing, seams that did not bend | - | "
            + " | ".join(f"{fig['moved_unbent_seams'][k]:.3g}" for k in ("positions", "displacements")) + " |",
            "",
            "Both modes spread the seam's strain over the band. At seams whose sides did not move, smoothing positions "
            "still moves the surface (it flattens the rest shape's own detail there); smoothing displacements moves it "
            "less, but not zero: its affine reference is fitted to all centres and is not zero when one limb moves.",
            "",
        ]
    return "\n".join(L)


def _plot(results, samples) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    colour = {"single": "tab:blue", "multi": "tab:orange", "scipy": "tab:green"}
    for ax, idx, title, bar in ((axes[0], 0, "init", 10.0), (axes[1], 1, "runtime per frame", 1.0)):
        for method, marker in (("single", "o"), ("multi", "s"), ("scipy", "^")):
            if method == "scipy" and idx == 0:
                continue
            ax.plot(samples, [results[n][method][idx] for n in samples], marker + "-", color=colour[method],
                    label=f"{method} (ours)")
        for method, marker in (("single", "o"), ("multi", "s")):
            kind = "init" if idx == 0 else "runtime"
            pts = [(n, PAPER[kind][method][SAMPLES.index(n)]) for n in samples if n in SAMPLES]
            if pts:
                ax.plot(*zip(*pts), marker + "--", color=colour[method], alpha=0.45, mfc="none",
                        label=f"{method} (paper)")
        ax.axhline(bar, color="grey", ls=":", lw=1)
        ax.text(samples[0], bar * 1.08, f"bar for multi at 350: {bar:g} ms", fontsize=7, color="grey")
        ax.set_yscale("log")
        ax.set_xlabel("RBF centres")
        ax.set_ylabel("ms")
        ax.set_title(title)
        ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def run(out_dir: str | os.PathLike = "results/table1", **kw) -> list[dict]:
    """Table 1 on the paper's model (``primo.models.paper.table1_model()``), written to ``out_dir``."""
    model = character_model("table1")  # built once, then read from the model cache
    return table1(out_dir, model.V, model.F, model.W, model_name=model.name, **kw)
