"""Measures shared by the figure reproductions, and their tables.

Every measure compares a deformed surface ``V`` with the rest surface ``V0``
(same triangles ``F``):

* :func:`volume_change` -- relative change of the enclosed volume (the
  candy-wrapper of a twist and the collapse of a bend lose volume).
* :func:`seam_measure` -- the change of every edge's signed dihedral angle
  against the rest surface, over the edges of a region (a seam band): its
  largest value is the crease, or the jump in the normal, across the seam.
  A rigid motion, a uniform scaling or a per-axis stretch of a box change no
  dihedral angle; a crease changes a few edges by a lot.
* :func:`interplay` -- how far vertices that should not move were dragged
  (the largest and mean displacement), absolute and relative to a length.
* :func:`static_vertices` -- the vertices that the skeleton leaves in place
  (their weights on the moving bones sum to less than ``tol``).
* :func:`frame_stats` -- PriMO energy, iterations and the time of each stage
  of a list of :class:`~primo.pipeline.FrameResult`.

:func:`write_table` writes rows as ``measures.csv`` and returns the same table
as Markdown.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from embedding.surface import half_edges, signed_volume
from primo.errors import InputError
from primo.output import atomic_write_text

__all__ = ["volume", "volume_change", "edge_dihedrals", "seam_measure", "interplay", "static_vertices",
           "frame_stats", "write_table", "markdown_table"]


def _check_pair(V0, V, F):
    V0 = np.asarray(V0, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V0.shape != V.shape or V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"measures: rest and deformed vertices must both be (m, 3), got {V0.shape} and {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= len(V))):
        raise InputError("measures: triangles must be (f, 3) indices into the vertices")
    return V0, V, F


def volume(V: np.ndarray, F: np.ndarray) -> float:
    """Signed volume enclosed by a closed, outward-oriented triangle surface."""
    return signed_volume(np.asarray(V, dtype=np.float64), F)


def volume_change(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Relative volume change ``vol(V) / vol(V0) - 1`` (0 = volume kept, -0.1 = 10 % lost)."""
    V0, V, F = _check_pair(V0, V, F)
    v0 = volume(V0, F)
    if abs(v0) < 1e-300:
        raise InputError("measures: the rest surface encloses no volume")
    return volume(V, F) / v0 - 1.0


def _edge_faces(F: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interior edges (e, 2) as (a, b) of their first face, and the two faces of each."""
    he = half_edges(F)
    hf = np.tile(np.arange(len(F)), 3)
    key = he[:, 0] * m + he[:, 1]
    twin = he[:, 1] * m + he[:, 0]
    order = np.argsort(key)
    pos = np.searchsorted(key[order], twin)
    pos = np.minimum(pos, len(key) - 1)
    found = key[order][pos] == twin
    first = found & (he[:, 0] < he[:, 1])
    idx = np.flatnonzero(first)
    return he[idx], hf[idx], hf[order[pos[idx]]]


def edge_dihedrals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed dihedral angle (radians) at every edge shared by two triangles.

    The angle is that between the two face normals, positive where the surface
    is convex; 0 on a flat region.

    Returns
    -------
    E : (e, 2) int, theta : (e,) float
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    E, f1, f2 = _edge_faces(F, len(V))
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    n1, n2 = N[f1], N[f2]
    e = V[E[:, 1]] - V[E[:, 0]]
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    theta = np.arctan2(np.einsum("ij,ij->i", np.cross(n1, n2), e), np.einsum("ij,ij->i", n1, n2))
    return E, theta


def seam_measure(V0: np.ndarray, V: np.ndarray, F: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Change of the dihedral angles against the rest surface over a region.

    Parameters
    ----------
    V0, V : (m, 3) rest and deformed vertices; F : (f, 3) triangles
    mask : (m,) bool, optional
        The region (e.g. a seam band): edges with both ends in it count. All
        edges when omitted.

    Returns
    -------
    dict
        ``max_deg``, ``p99_deg``, ``mean_deg`` of ``|theta - theta0|`` in
        degrees, and ``edges`` (how many edges were measured).
    """
    V0, V, F = _check_pair(V0, V, F)
    E, t0 = edge_dihedrals(V0, F)
    _, t1 = edge_dihedrals(V, F)
    d = np.abs(np.angle(np.exp(1j * (t1 - t0))))  # wrapped to [0, pi]
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (len(V),):
            raise InputError(f"measures: mask must have one entry per vertex ({len(V)}), got {mask.shape}")
        d = d[mask[E[:, 0]] & mask[E[:, 1]]]
    if d.size == 0:
        raise InputError("measures: the region holds no edge")
    d = np.rad2deg(d)
    return {"max_deg": float(d.max()), "p99_deg": float(np.percentile(d, 99)), "mean_deg": float(d.mean()),
            "edges": int(d.size)}


def interplay(V0: np.ndarray, V: np.ndarray, mask: np.ndarray, scale: float | None = None) -> dict:
    """Displacement of the vertices that should not move.

    Returns
    -------
    dict
        ``max``, ``mean`` (model units), and with ``scale`` also ``max_rel`` and
        ``mean_rel`` (fractions of ``scale``, e.g. the bounding-box diagonal),
        ``vertices`` (how many were measured).
    """
    V0 = np.asarray(V0, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if V0.shape != V.shape or mask.shape != (len(V),):
        raise InputError("measures: interplay needs rest and deformed (m, 3) and an (m,) mask")
    if not mask.any():
        raise InputError("measures: interplay mask selects no vertex")
    d = np.linalg.norm(V[mask] - V0[mask], axis=1)
    out = {"max": float(d.max()), "mean": float(d.mean()), "vertices": int(mask.sum())}
    if scale is not None:
        out["max_rel"] = out["max"] / scale
        out["mean_rel"] = out["mean"] / scale
    return out


def static_vertices(W: np.ndarray, moving: list[int] | np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Vertices whose skinning weights on the ``moving`` bones sum below ``tol`` (the skeleton keeps them still)."""
    W = np.asarray(W, dtype=np.float64)
    moving = np.asarray(list(moving), dtype=np.int64)
    if moving.size and (moving.min() < 0 or moving.max() >= W.shape[1]):
        raise InputError(f"measures: moving bones must lie in 0..{W.shape[1] - 1}")
    return W[:, moving].sum(axis=1) < tol if moving.size else np.ones(len(W), dtype=bool)


def frame_stats(results) -> dict:
    """Mean time of each stage (ms), mean and largest iteration count, last energy, over frames."""
    results = list(results)
    if not results:
        raise InputError("measures: no frames")
    keys = sorted({k for r in results for k in r.stages_ms})
    out = {
        "primo_ms": float(np.mean([r.primo_ms for r in results])),
        "embed_ms": float(np.mean([r.embed_ms for r in results])),
        "iterations_mean": float(np.mean([r.iterations for r in results])),
        "iterations_max": int(max(r.iterations for r in results)),
        "energy_last": float(results[-1].energy),
    }
    for k in keys:
        out[f"{k}_ms"] = float(np.mean([r.stages_ms.get(k, 0.0) for r in results]))
    return out


def _fmt(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if x == 0:
            return "0"
        if not np.isfinite(x):
            return str(x)
        a = abs(x)
        if a >= 1000:
            return f"{x:.0f}"
        if a >= 1:
            return f"{x:.3g}" if a < 100 else f"{x:.1f}"
        return f"{x:.3g}" if a >= 1e-3 else f"{x:.2e}"
    return str(x)


def markdown_table(rows: list[dict], columns: list[str]) -> str:
    """Rows (dicts) as a Markdown table over ``columns``; missing values are blank."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[c]) if c in r and r[c] is not None else "" for c in columns) + " |")
    return "\n".join(lines) + "\n"


def write_table(out_dir: str | Path, rows: list[dict], columns: list[str], name: str = "measures") -> str:
    """Write ``rows`` to ``out_dir/NAME.csv`` (full precision) and return the Markdown table."""
    if not rows:
        raise InputError("measures: no rows to write")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow(["" if r.get(c) is None else (f"{r[c]:.6g}" if isinstance(r[c], float) else r[c]) for c in columns])
    atomic_write_text(Path(out_dir) / f"{name}.csv", buf.getvalue())
    return markdown_table(rows, columns)
