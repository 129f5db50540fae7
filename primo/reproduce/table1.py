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
import time
from pathlib import Path

import numpy as np

from embedding.baselines import single_rbf_precompute
from embedding.domains import dominant_bone, seam_vertices
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import barycentric_interpolate, poisson_disk_centres
from embedding.sigma import SIGMA_FACTOR
from embedding.surface import surface_precompute

SAMPLES = (50, 100, 150, 200, 250, 300, 350)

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


def _blas_one_thread():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # timing still works, only noisier
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _measure(V, F, W, n, *, surface, frames, seed, smoothing_iterations, band, sigma_factor, smooth, init_repeats):
    from scipy.interpolate import RBFInterpolator

    s = poisson_disk_centres(V, F, n, seed=seed)
    Us = lbs_centre_frames(V, F, W, s.C, s.fid, s.B, frames)
    kw = dict(sigma_factor=sigma_factor, band=band, smoothing_iterations=smoothing_iterations, smooth=smooth,
              surface=surface)
    multis = [multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, **kw) for _ in range(init_repeats)]
    singles = [single_rbf_precompute(V, s.C, sigma_factor=sigma_factor) for _ in range(init_repeats)]
    multi, single = multis[-1], singles[-1]
    multi.deform(Us[0]), single.deform(Us[0])  # warm caches before timing
    rm = [multi.deform(U) for U in Us]
    rs = [single.deform(U) for U in Us]
    eps = 1.0 / single.sigmas[0]  # same width as our single RBF
    RBFInterpolator(s.C, Us[0], kernel="gaussian", epsilon=eps, degree=1)(V)
    sc = []
    for U in Us:
        t0 = time.perf_counter()
        Vs = V + RBFInterpolator(s.C, U, kernel="gaussian", epsilon=eps, degree=1)(V)
        sc.append((time.perf_counter() - t0) * 1e3)
    agree = float(np.abs(Vs - rs[-1].V).max() / max(np.abs(Us[-1]).max(), 1e-300))
    med = lambda xs: float(np.median(xs))  # noqa: E731
    return {
        "multi": (med([e.init_ms for e in multis]), med([r.runtime_ms for r in rm])),
        "single": (med([e.init_ms for e in singles]), med([r.runtime_ms for r in rs])),
        "init_min": {"multi": min(e.init_ms for e in multis), "single": min(e.init_ms for e in singles)},
        "scipy": (0.0, med(sc)),
        "stages": {
            "interpolate": med([r.stages_ms["interpolate"] for r in rm]),
            "smooth": med([r.stages_ms["smooth"] for r in rm]),
            **{f"init:{k}": med([e.init_stages_ms[k] for e in multis]) for k in multi.init_stages_ms},
        },
        "max_disp": float(np.abs(Us).max()),
        "scipy_vs_single": agree,
        "report": multi.partition.report(),
        "sigmas": multi.sigmas.copy(),
        "conds": multi.conds.copy(),
        "band_vertices": int(multi.partition.band.sum()),
    }


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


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
    init_repeats: int = 9,
    model_name: str = "model",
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
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    with _blas_one_thread():
        surface = surface_precompute(V, F)
        settings_surface_ms = surface.init_ms
        for n in samples:
            results[n] = _measure(
                V, F, W, n, surface=surface, frames=frames, seed=seed, smoothing_iterations=smoothing_iterations, band=band,
                sigma_factor=sigma_factor, smooth=smooth, init_repeats=init_repeats,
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
    _atomic_write(out / "table1.csv", buf.getvalue().encode())
    settings = dict(frames=frames, seed=seed, smoothing_iterations=smoothing_iterations, band=band, smooth=smooth,
                    sigma_factor=sigma_factor, init_repeats=init_repeats, surface_ms=settings_surface_ms)
    _atomic_write(out / "table1.md", _markdown(results, samples, V, F, W, model_name, settings).encode())
    _atomic_write(out / "table1.png", _plot(results, samples))
    return rows


def _markdown(results, samples, V, F, W, model_name, settings) -> str:
    import numpy as _np
    import scipy

    L = [f"# Table 1: embedding timings ({model_name})", ""]
    L += [
        f"Model: {len(V)} vertices, {len(F)} triangles, {W.shape[1]} weight columns "
        f"(the paper's: 5,103 vertices, 10,202 triangles, six domains).",
        "",
        "## Settings",
        "",
        f"- Frames: {settings['frames']} of a progressive bend (one extremity bone rotated about its seam up to 60 degrees, "
        "centres moved by linear blend skinning); runtime = median per frame, init = median of "
        f"{settings['init_repeats']} precomputes, each timed by the code with `time.perf_counter`.",
        f"- Seam smoothing: {settings['smoothing_iterations']} cotangent Laplacian iterations on a band of "
        f"{settings['band']} rings around the seams, smoothing {settings['smooth']} (negative cotangents clamped to 1e-3).",
        f"- Sigma rule: sigma = {settings['sigma_factor']:g} x mean nearest-neighbour distance between the domain's centres "
        "(multi: per domain; single and scipy: over all centres). Poisson-disk seed "
        f"{settings['seed']}.",
        "- single: one Gaussian + linear RBF over all centres, precomputed like multi (no smoothing, as in the paper). "
        "scipy: `RBFInterpolator(kernel='gaussian', epsilon=1/sigma, degree=1)` fitted and evaluated every frame (init 0).",
        "- BLAS limited to one thread for every method (threadpoolctl).",
        f"- The mesh-only analysis (edges, adjacency, clamped cotangent weights; `embedding.surface.surface_precompute`) "
        f"is done once per model, {settings['surface_ms']:.2f} ms, and shared by every multi-domain init; it is not in "
        "the init column. Everything that depends on the centres is (partition and merging, sigmas, LU, per-domain "
        "operators, band smoothing operator).",
        "",
        "## Machine",
        "",
        f"- {platform.platform()}, {platform.processor() or platform.machine()}, os.cpu_count() = {os.cpu_count()} "
        "(shared with other jobs: times are noisy)",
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
    L += ["", "## Where the multi-domain time goes (ms, medians)", ""]
    keys = list(results[samples[0]]["stages"])
    L.append("| samples | " + " | ".join(keys) + " | scipy / multi runtime |")
    L.append("|---|" + "---|" * (len(keys) + 1))
    for n in samples:
        st = results[n]["stages"]
        ratio = results[n]["scipy"][1] / max(results[n]["multi"][1], 1e-12)
        L.append(f"| {n} | " + " | ".join(f"{st[k]:.3f}" for k in keys) + f" | {ratio:.1f}x |")
    last = samples[-1]
    res = results[last]
    L += [
        "",
        "`interpolate` is the per-domain matmuls (centre displacements to vertex displacements), `smooth` the band iterations; "
        "`init:*` are the precompute stages (partition and merging, sigma, LU + per-domain operator, smoothing operator).",
        "",
        f"## Speed bar at {last} centres",
        "",
        f"- multi runtime {res['multi'][1]:.3f} ms (bar 1 ms), init {res['multi'][0]:.3f} ms median, "
        f"{res['init_min']['multi']:.3f} ms fastest of {settings['init_repeats']} (bar 10 ms), "
        f"{res['scipy'][1] / max(res['multi'][1], 1e-12):.1f}x faster than scipy (bar 20x).",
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
    return "\n".join(L)


def _plot(results, samples) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, idx, title in ((axes[0], 0, "init"), (axes[1], 1, "runtime per frame")):
        for method, style in (("single", "o-"), ("multi", "s-"), ("scipy", "^-")):
            if method == "scipy" and idx == 0:
                continue
            ax.plot(samples, [results[n][method][idx] for n in samples], style, label=f"{method} (ours)")
        for method, style in (("single", "o--"), ("multi", "s--")):
            kind = "init" if idx == 0 else "runtime"
            pts = [(n, PAPER[kind][method][SAMPLES.index(n)]) for n in samples if n in SAMPLES]
            if pts:
                ax.plot(*zip(*pts), style, alpha=0.5, label=f"{method} (paper)")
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
    from primo.models.paper import table1_model

    model = table1_model()
    return table1(out_dir, model.V, model.F, model.W, model_name=model.name, **kw)
