"""Pictures of triangle meshes with plain matplotlib (Agg), no GPU needed.

Each view is an orthographic projection onto the view plane; faces are sorted
by depth and drawn back to front (painter's algorithm) as one
:class:`~matplotlib.collections.PolyCollection`, with flat Lambert shading from
a headlight (the light sits at the camera).  Back faces are culled by default,
which for closed, outward-oriented surfaces removes almost all painter's
artefacts.  ~50k triangles render in about a second per view.

Two entry points:

* :func:`render_mesh` -- one mesh, one or several views side by side.
* :func:`render_meshes_grid` -- several meshes (items) in a grid, for
  side-by-side comparisons.

Both write the PNG atomically (temporary name in the same folder, then
``os.replace``) and return its :class:`~pathlib.Path`.  Output is
deterministic: same input, same bytes.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

import matplotlib

matplotlib.use("Agg", force=False)
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib import colormaps  # noqa: E402

__all__ = ["render_mesh", "render_meshes_grid", "label_colors", "view_basis", "VIEW_NAMES"]

BASE_COLOR = np.array([0.80, 0.78, 0.74])
AMBIENT = 0.25
DIFFUSE = 0.75
_DPI = 100

VIEW_NAMES = ("front", "back", "left", "right", "side", "top", "bottom", "three_quarter", "iso")


# --------------------------------------------------------------------------- views
def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise ValueError(f"direction {v!r} must be a finite non-zero 3-vector")
    return v / n


def view_basis(view, up=(0, 1, 0), front=(0, 0, -1)):
    """Return ``(right, screen_up, toward_camera)`` unit vectors for a view.

    ``view`` is a name or a 3-vector pointing from the model to the camera.
    ``front`` is the direction the model faces (the camera of the ``"front"``
    view sits on that side), ``up`` its vertical.  Names: ``front``, ``back``,
    ``left`` / ``right`` (camera on the model's own left / right side),
    ``side`` (= ``right``), ``top``, ``bottom``, ``three_quarter`` / ``iso``
    (front-right from slightly above).
    """
    u = _unit(up)
    f = np.asarray(front, dtype=np.float64).reshape(3)
    f = _unit(f - np.dot(f, u) * u)
    model_right = np.cross(f, u)  # the model's own right-hand side
    if isinstance(view, str):
        name = view.lower()
        table = {
            "front": f,
            "back": -f,
            "right": model_right,
            "side": model_right,
            "left": -model_right,
            "top": u,
            "bottom": -u,
            "three_quarter": f + 0.8 * model_right + 0.35 * u,
            "iso": f + model_right + 0.7 * u,
        }
        if name not in table:
            raise ValueError(f"unknown view {view!r}; use one of {VIEW_NAMES} or a 3-vector")
        w = _unit(table[name])
    else:
        w = _unit(view)
    ref = u if abs(np.dot(w, u)) < 0.99 else -f * np.sign(np.dot(w, u))
    # camera looks along -w; screen right = (-w) x up
    r = np.cross(-w, ref)
    r = _unit(r)
    s = np.cross(w, r)
    return r, s, w


# --------------------------------------------------------------------------- colours
def label_colors(labels, cmap: str = "tab20") -> np.ndarray:
    """RGB (n, 3) colours of integer labels from a qualitative palette (cycled)."""
    labels = np.asarray(labels)
    pal = np.asarray(colormaps[cmap].colors if hasattr(colormaps[cmap], "colors")
                     else colormaps[cmap](np.linspace(0, 1, 20)))[:, :3]
    # tab20 interleaves dark/light pairs; take dark ones first for contrast
    if cmap == "tab20":
        pal = np.concatenate([pal[0::2], pal[1::2]])
    return pal[np.mod(labels.astype(np.int64), len(pal))]


def _face_mode(lab_f: np.ndarray) -> np.ndarray:
    """Per face, the label shared by at least two corners, else corner 0's."""
    a, b, c = lab_f[:, 0], lab_f[:, 1], lab_f[:, 2]
    out = a.copy()
    bc = (b == c) & (a != b)
    out[bc] = b[bc]
    return out


# --------------------------------------------------------------------------- validation
def _check_mesh(V, F):
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] == 0:
        raise ValueError(f"V must have shape (m, 3) with m > 0, got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise ValueError("V contains non-finite coordinates")
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] == 0:
        raise ValueError(f"F must have shape (f, 3) with f > 0, got {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        if not np.all(np.mod(F, 1) == 0):
            raise ValueError("F must hold integer vertex indices")
        F = F.astype(np.int64)
    F = F.astype(np.int64, copy=False)
    lo, hi = int(F.min()), int(F.max())
    if lo < 0 or hi >= V.shape[0]:
        raise ValueError(f"F indices must lie in [0, {V.shape[0] - 1}], got range [{lo}, {hi}]")
    return V, F


def _per_vertex(name, arr, m, ncols=None):
    arr = np.asarray(arr)
    if arr.shape[0] != m:
        raise ValueError(f"{name} must have one entry per vertex ({m}), got {arr.shape[0]}")
    if ncols is not None and (arr.ndim != 2 or arr.shape[1] not in ncols):
        raise ValueError(f"{name} must have shape (m, {'|'.join(map(str, ncols))}), got {arr.shape}")
    if ncols is None and arr.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional (m,), got {arr.shape}")
    return arr


def _face_base_colors(V, F, vertex_labels, vertex_colors, scalars, cmap, clim, color):
    m = V.shape[0]
    given = [x is not None for x in (vertex_labels, vertex_colors, scalars)]
    if sum(given) > 1:
        raise ValueError("give at most one of vertex_labels, vertex_colors, scalars")
    if vertex_labels is not None:
        lab = _per_vertex("vertex_labels", vertex_labels, m)
        if not np.issubdtype(lab.dtype, np.integer):
            if not np.all(np.mod(lab, 1) == 0):
                raise ValueError("vertex_labels must be integers")
            lab = lab.astype(np.int64)
        return label_colors(_face_mode(lab[F])), None
    if vertex_colors is not None:
        col = _per_vertex("vertex_colors", vertex_colors, m, ncols=(3, 4)).astype(np.float64)
        col = col[:, :3]
        if col.max() > 1.0:
            col = col / 255.0
        return np.clip(col[F].mean(axis=1), 0, 1), None
    if scalars is not None:
        s = _per_vertex("scalars", scalars, m).astype(np.float64)
        sf = s[F].mean(axis=1)
        lo, hi = (np.nanmin(s), np.nanmax(s)) if clim is None else clim
        if not hi > lo:
            hi = lo + 1.0
        t = np.clip((sf - lo) / (hi - lo), 0, 1)
        return colormaps[cmap](t)[:, :3], (lo, hi)
    base = BASE_COLOR if color is None else np.asarray(matplotlib.colors.to_rgb(color))
    return np.broadcast_to(base, (F.shape[0], 3)), None


# --------------------------------------------------------------------------- drawing
def _common_extent(V, views, up, front):
    """Largest half-extents over the views, so all views of a mesh share one scale."""
    e = np.zeros(2)
    for view in views:
        r, s, _ = view_basis(view, up, front)
        P2 = np.stack([V @ r, V @ s], axis=1)
        e = np.maximum(e, (P2.max(0) - P2.min(0)) / 2)
    return e


def _draw_view(ax, V, F, base, view, up, front, cull, points, point_colors, point_size,
               skeleton, edges, label, extent=None):
    r, s, w = view_basis(view, up, front)
    P2 = np.stack([V @ r, V @ s], axis=1)
    depth = V @ w  # larger = nearer the camera
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(n, axis=1)
    ok = nn > 0
    cosang = np.zeros(len(F))
    cosang[ok] = (n[ok] @ w) / nn[ok]
    keep = ok & (cosang > 0) if cull else ok
    if not np.any(keep):  # e.g. inward-oriented mesh: fall back to two-sided
        keep = ok
    idx = np.nonzero(keep)[0]
    fd = depth[F[idx]].mean(axis=1)
    order = idx[np.argsort(fd, kind="stable")]  # far first
    shade = AMBIENT + DIFFUSE * np.abs(cosang[order])
    fc = np.clip(np.asarray(base)[order] * shade[:, None], 0, 1)
    polys = P2[F[order]]
    lw = 0.25 if edges else 0.3
    ec = (0.1, 0.1, 0.1, 0.6) if edges else fc
    pc = PolyCollection(polys, facecolors=fc, edgecolors=ec, linewidths=lw, antialiaseds=False)
    ax.add_collection(pc, autolim=False)  # limits are set below: no extents pass over every triangle

    if skeleton is not None:
        C, BE = skeleton
        C2 = np.stack([C @ r, C @ s], axis=1)
        if len(BE):
            segs = C2[BE]
            ax.add_collection(LineCollection(segs, colors="k", linewidths=3.2, zorder=3))
            ax.add_collection(LineCollection(segs, colors="#ffd400", linewidths=1.8, zorder=4))
        ax.scatter(C2[:, 0], C2[:, 1], s=16, c="#d62728", edgecolors="k", linewidths=0.6, zorder=5)
    if points is not None and len(points):
        Q2 = np.stack([points @ r, points @ s], axis=1)
        pcol = "#e41a1c" if point_colors is None else point_colors
        ax.scatter(Q2[:, 0], Q2[:, 1], s=point_size, c=pcol, edgecolors="k", linewidths=0.3, zorder=6)
    lo = P2.min(axis=0)
    hi = P2.max(axis=0)
    ctr = (lo + hi) / 2
    ex, ey = ((hi - lo) / 2 if extent is None else extent) * 1.04 + 1e-12
    bbox = ax.get_position()
    fig = ax.figure
    aspect = (bbox.width * fig.get_figwidth()) / max(bbox.height * fig.get_figheight(), 1e-9)
    hx = max(ex, ey * aspect)  # fill the panel, keep 1:1 scale
    hy = hx / aspect
    ax.set_xlim(ctr[0] - hx, ctr[0] + hx)
    ax.set_ylim(ctr[1] - hy, ctr[1] + hy)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_axis_off()
    if label:
        ax.set_title(label, fontsize=9)


def _check_overlays(points, point_colors, skeleton):
    if points is not None:
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must have shape (k, 3), got {points.shape}")
        if point_colors is not None and not isinstance(point_colors, str):
            pc = np.asarray(point_colors)
            if pc.ndim >= 1 and pc.shape[0] != points.shape[0] and pc.ndim != 1 or (
                    pc.ndim == 1 and pc.shape[0] not in (3, 4, points.shape[0])):
                raise ValueError("point_colors must be one colour or one per point")
    if skeleton is not None:
        try:
            C, BE = skeleton
        except (TypeError, ValueError):
            raise ValueError("skeleton must be a pair (C, BE)") from None
        C = np.asarray(C, dtype=np.float64).reshape(-1, 3)
        BE = np.asarray(BE, dtype=np.int64).reshape(-1, 2)
        if len(BE) and (BE.min() < 0 or BE.max() >= len(C)):
            raise ValueError(f"skeleton BE indices must lie in [0, {len(C) - 1}]")
        skeleton = (C, BE)
    return points, skeleton


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fd, tmp = tempfile.mkstemp(prefix="." + path.stem + ".", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=_DPI, format="png", metadata={"Software": None})
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _check_size(size):
    try:
        w, h = (int(size[0]), int(size[1]))
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"size must be (width, height) in pixels, got {size!r}") from None
    if w < 16 or h < 16 or w > 10000 or h > 10000:
        raise ValueError(f"size must be between 16 and 10000 px per side, got {size!r}")
    return w, h


def _prepare(V, F, vertex_labels=None, vertex_colors=None, scalars=None, points=None,
             point_colors=None, skeleton=None, cmap="viridis", clim=None, color=None):
    V, F = _check_mesh(V, F)
    base, lim = _face_base_colors(V, F, vertex_labels, vertex_colors, scalars, cmap, clim, color)
    points, skeleton = _check_overlays(points, point_colors, skeleton)
    return V, F, base, lim, points, skeleton


# --------------------------------------------------------------------------- public
def render_mesh(
    path,
    V,
    F,
    *,
    vertex_labels=None,
    vertex_colors=None,
    scalars=None,
    cmap: str = "viridis",
    clim: tuple[float, float] | None = None,
    color=None,
    points=None,
    point_colors=None,
    point_size: float = 14.0,
    skeleton=None,
    views: Sequence = ("front",),
    up=(0, 1, 0),
    front=(0, 0, -1),
    cull: bool = True,
    edges: bool = False,
    title: str | None = None,
    view_titles: bool = True,
    size: tuple[int, int] = (800, 600),
) -> Path:
    """Render a triangle mesh to a PNG of exactly ``size`` = (width, height) pixels.

    Parameters
    ----------
    path : output PNG (parent folders are created; written atomically).
    V, F : (m, 3) vertices, (f, 3) integer triangles (outward orientation is
        assumed for culling; an inside-out mesh falls back to two-sided).
    vertex_labels : (m,) ints, e.g. domains -- tab20 qualitative colours.
    vertex_colors : (m, 3|4) RGB(A) in [0, 1] (or 0-255).
    scalars : (m,) floats mapped through ``cmap`` over ``clim`` (default min..max).
    color : base colour when none of the three above is given.
    points : (k, 3) points drawn on top (e.g. RBF centres); ``point_colors``
        one colour or one per point.
    skeleton : ``(C, BE)`` joints (j, 3) and bones (b, 2), drawn on top.
    views : names (see :func:`view_basis`) or 3-vectors toward the camera,
        drawn side by side.
    up, front : the model's up and facing directions.
    cull : drop back faces (right for closed outward meshes).
    edges : draw thin dark triangle edges (wireframe look).
    """
    w, h = _check_size(size)
    views = [views] if isinstance(views, str) else list(views)
    if not views:
        raise ValueError("views must name at least one view")
    V, F, base, lim, points, skeleton = _prepare(V, F, vertex_labels, vertex_colors, scalars,
                                                 points, point_colors, skeleton, cmap, clim, color)
    fig = Figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI, facecolor="white")
    top = 0.93 if title else 0.98
    if view_titles:
        top -= 0.04
    n = len(views)
    ext = _common_extent(V, views, up, front)
    for k, view in enumerate(views):
        ax = fig.add_axes((k / n + 0.005, 0.01, 1 / n - 0.01, top - 0.01))
        vt = (view if isinstance(view, str) else "view %s" % np.round(view, 2)) if view_titles else None
        _draw_view(ax, V, F, base, view, up, front, cull, points, point_colors, point_size,
                   skeleton, edges, vt, ext)
    if title:
        fig.suptitle(title, fontsize=11, y=0.99)
    return _save(fig, path)


def _normalise_item(item) -> tuple[np.ndarray, np.ndarray, dict, str | None]:
    """Accept (V, F), (V, F, kwargs), (V, F, title), (V, F, kwargs, title) or a Model."""
    if hasattr(item, "V") and hasattr(item, "F"):
        kw = {}
        if getattr(item, "C", None) is not None and getattr(item, "BE", None) is not None:
            kw["skeleton"] = (item.C, item.BE)
        return item.V, item.F, kw, getattr(item, "name", None)
    if not isinstance(item, (tuple, list)) or len(item) < 2 or len(item) > 4:
        raise ValueError("each item must be a Model or (V, F[, kwargs][, title])")
    V, F, *rest = item
    kw, title = {}, None
    for x in rest:
        if isinstance(x, dict):
            kw = dict(x)
        elif isinstance(x, str) or x is None:
            title = x
        else:
            raise ValueError(f"item extras must be a kwargs dict or a title string, got {type(x)}")
    title = kw.pop("title", title)
    return V, F, kw, title


_ITEM_KEYS = {"vertex_labels", "vertex_colors", "scalars", "points", "point_colors", "skeleton",
              "cmap", "clim", "color"}


def render_meshes_grid(
    path,
    items: Iterable[Any],
    *,
    views: Sequence = ("front",),
    ncols: int | None = None,
    up=(0, 1, 0),
    front=(0, 0, -1),
    cull: bool = True,
    edges: bool = False,
    point_size: float = 10.0,
    title: str | None = None,
    cell_size: tuple[int, int] = (300, 380),
    size: tuple[int, int] | None = None,
) -> Path:
    """Render several meshes in a grid; each item gets ``len(views)`` adjacent panels.

    ``items``: a list of Models or ``(V, F[, kwargs][, title])`` where kwargs
    may hold ``vertex_labels``, ``vertex_colors``, ``scalars``, ``points``,
    ``point_colors``, ``skeleton``, ``cmap``, ``clim``, ``color``, ``title``.
    ``size`` is the whole picture in pixels (default: ``cell_size`` per panel).
    """
    items = [_normalise_item(it) for it in items]
    if not items:
        raise ValueError("items is empty")
    views = [views] if isinstance(views, str) else list(views)
    nv = len(views)
    if nv == 0:
        raise ValueError("views must name at least one view")
    ncols = ncols or min(len(items), max(1, 6 // nv))
    nrows = -(-len(items) // ncols)
    if size is None:
        size = (cell_size[0] * ncols * nv, cell_size[1] * nrows + (30 if title else 0))
    w, h = _check_size(size)
    prepared = []
    for V, F, kw, t in items:
        bad = set(kw) - _ITEM_KEYS
        if bad:
            raise ValueError(f"unknown item options {sorted(bad)}")
        prepared.append((_prepare(V, F, **kw), kw, t))
    fig = Figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI, facecolor="white")
    top = 1.0 - (30 / h if title else 0.0)
    cw = 1.0 / (ncols * nv)
    ch = top / nrows
    for i, ((V, F, base, lim, points, skeleton), kw, t) in enumerate(prepared):
        rr, cc = divmod(i, ncols)
        ext = _common_extent(V, views, up, front)
        for k, view in enumerate(views):
            x0 = (cc * nv + k) * cw
            y0 = top - (rr + 1) * ch
            ax = fig.add_axes((x0 + 0.003, y0 + 0.005, cw - 0.006, ch * 0.9))
            label = t if nv == 1 else (f"{t} ({view})" if t else str(view))
            _draw_view(ax, V, F, base, view, up, front, cull, points, kw.get("point_colors"),
                       point_size, skeleton, edges, label, ext)
    if title:
        fig.suptitle(title, fontsize=11, y=1 - 4 / h)
    return _save(fig, path)
