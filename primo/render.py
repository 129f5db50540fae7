"""Pictures of triangle meshes with plain matplotlib (Agg), no GPU needed.

Each view is an orthographic projection onto the view plane; faces are sorted
by depth and drawn back to front (painter's algorithm) as one
:class:`~matplotlib.collections.PolyCollection`, with flat Lambert shading from
a headlight (the light sits at the camera).  Back faces are culled by default,
which for closed, outward-oriented surfaces removes almost all painter's
artefacts.  ~50k triangles render in about a second per view.

Domains (``vertex_labels``) are painted per vertex with smooth borders: a
triangle whose corners lie in different domains is split along the lines
through its edge midpoints (and its centroid when all three differ), so a
border runs across faces instead of following their staircase.  Optional
overlays: a faint ghost of the rest pose behind the mesh, line segments
(e.g. the cage, :func:`cage_lines`), points (RBF centres) and a skeleton.

Entry points:

* :func:`render_mesh` -- one mesh, one or several views side by side.
* :func:`render_meshes_grid` -- several meshes (items) in a grid, for
  side-by-side comparisons (no empty panels: the last row is centred).
* :func:`render_frame_image` -- one frame as an RGB array (for GIF/MP4).

Both write the PNG atomically (temporary name in the same folder, then
``os.replace``) and return its :class:`~pathlib.Path`.  Output is
deterministic: same input, same bytes.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

import matplotlib

matplotlib.use("Agg", force=False)
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib import colormaps  # noqa: E402

from embedding._validate import as_mesh  # noqa: E402
from primo.output import atomic_write_bytes  # noqa: E402

__all__ = ["render_mesh", "render_meshes_grid", "render_frame_image", "label_colors", "view_basis", "view_title",
           "cage_lines", "VIEW_NAMES"]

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
def _palette(n: int) -> np.ndarray:
    """``n`` distinct RGB colours: tab20 (dark shades first), then golden-ratio hues.

    Past 20, hue steps by the golden ratio and lightness/saturation cycle over
    three levels, so no colour repeats for any ``n`` (checked in the tests).
    """
    tab = np.asarray(colormaps["tab20"].colors)[:, :3]
    pal = np.concatenate([tab[0::2], tab[1::2]])
    if n <= len(pal):
        return pal[:n]
    k = np.arange(n - len(pal))
    hue = np.mod(0.11 + k * 0.6180339887498949, 1.0)
    sat = np.array([0.75, 0.55, 0.9])[k % 3]
    val = np.array([0.85, 0.65, 0.95])[(k // 3) % 3]
    extra = matplotlib.colors.hsv_to_rgb(np.stack([hue, sat, val], axis=1))
    return np.concatenate([pal, extra])


def label_colors(labels, cmap: str = "tab20") -> np.ndarray:
    """RGB (n, 3) colours of non-negative integer labels, one distinct colour per label value.

    ``cmap="tab20"`` (the default) extends tab20 with golden-ratio hues, so
    labels >= 20 get new colours rather than repeats; another qualitative
    colormap name is cycled.
    """
    labels = np.asarray(labels).astype(np.int64)
    if labels.size and labels.min() < 0:
        raise ValueError(f"labels must be non-negative, got {labels.min()}")
    if cmap == "tab20":
        return _palette(int(labels.max()) + 1 if labels.size else 1)[labels]
    pal = np.asarray(colormaps[cmap].colors if hasattr(colormaps[cmap], "colors")
                     else colormaps[cmap](np.linspace(0, 1, 20)))[:, :3]
    return pal[np.mod(labels, len(pal))]


def split_label_borders(V: np.ndarray, F: np.ndarray, labels: np.ndarray, *, with_map: bool = False):
    """Split the faces that straddle a label border so that borders run smoothly across faces.

    A face with two labels is cut along the segment joining the midpoints of
    its two mixed edges (the 0.5 isoline of the odd corner's indicator); a face
    with three labels is cut into six triangles through its edge midpoints and
    centroid, each owned by its nearest corner.

    Returns
    -------
    Vx : (m + k, 3) the vertices plus the new midpoints / centroids
    Fx : (fx, 3) triangles (same orientation as their parent)
    parent : (fx,) parent face of every triangle
    lab : (fx,) label of every triangle
    S : (m + k, m) sparse, only with ``with_map``: ``Vx = S @ V`` for any pose ``V`` of the mesh
    """
    import scipy.sparse as sp

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    L = np.asarray(labels)[F]
    m = len(V)
    same01, same12, same20 = L[:, 0] == L[:, 1], L[:, 1] == L[:, 2], L[:, 2] == L[:, 0]
    uni = same01 & same12
    three = ~same01 & ~same12 & ~same20
    two = ~uni & ~three
    out_F, out_p, out_l, rows, cols = [F[uni]], [np.flatnonzero(uni)], [L[uni, 0]], [], []
    nxt = m

    def new_points(*corners):  # new vertices, each the mean of the given corner vertices
        nonlocal nxt
        idx = np.arange(nxt, nxt + len(corners[0]))
        nxt += len(idx)
        for c in corners:
            rows.append(idx)
            cols.append(c)
        return idx

    # Two labels: the odd corner c (the one whose label differs from both others).
    f2 = np.flatnonzero(two)
    if len(f2):
        Ft, Lt = F[f2], L[f2]
        c = np.where(same12[f2], 0, np.where(same20[f2], 1, 2))
        r = np.arange(len(f2))
        a, b, d = Ft[r, c], Ft[r, (c + 1) % 3], Ft[r, (c + 2) % 3]
        mab = new_points(a, b)
        mda = new_points(d, a)
        la, lb = Lt[r, c], Lt[r, (c + 1) % 3]
        out_F += [np.stack([a, mab, mda], 1), np.stack([mab, b, d], 1), np.stack([mab, d, mda], 1)]
        out_p += [f2, f2, f2]
        out_l += [la, lb, lb]
    f3 = np.flatnonzero(three)
    if len(f3):
        Ft, Lt = F[f3], L[f3]
        v0, v1, v2 = Ft[:, 0], Ft[:, 1], Ft[:, 2]
        m01, m12, m20 = new_points(v0, v1), new_points(v1, v2), new_points(v2, v0)
        g = new_points(v0, v1, v2)
        for v, mn, mp, lab in ((v0, m01, m20, Lt[:, 0]), (v1, m12, m01, Lt[:, 1]), (v2, m20, m12, Lt[:, 2])):
            out_F += [np.stack([v, mn, g], 1), np.stack([v, g, mp], 1)]
            out_p += [f3, f3]
            out_l += [lab, lab]
    R = np.concatenate([np.arange(m)] + rows)
    Cc = np.concatenate([np.arange(m)] + cols)
    count = np.bincount(R, minlength=nxt)
    S = sp.csr_matrix((1.0 / count[R], (R, Cc)), shape=(nxt, m))
    Vx = S @ V
    Vx[:m] = V  # exact copies of the original vertices
    parent = np.concatenate(out_p)
    order = np.argsort(parent, kind="stable")
    out = (Vx, np.concatenate(out_F)[order], parent[order], np.concatenate(out_l)[order])
    return out + (S,) if with_map else out


def cage_lines(cage, R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Edges (k, 2, 3) of the cage's outer faces, each cell moved by its rigid motion ``(R, t)``."""
    from primo.cage import cell_corners

    n = cage.n_cells
    R = np.broadcast_to(np.eye(3), (n, 3, 3)) if R is None else R
    t = np.zeros((n, 3)) if t is None else t
    X = cell_corners(cage, R, t)  # (n, 8, 3)
    quads = {(0, -1): [0, 1, 3, 2], (0, 1): [4, 5, 7, 6], (1, -1): [0, 1, 5, 4], (1, 1): [2, 3, 7, 6],
             (2, -1): [0, 2, 6, 4], (2, 1): [1, 3, 7, 5]}
    segs = []
    shape = np.asarray(cage.grid.shape)
    for (axis, sign), q in quads.items():
        nb = cage.ijk.copy()
        nb[:, axis] += sign
        inside = np.all((nb >= 0) & (nb < shape), axis=1)
        outer = np.ones(n, bool)
        outer[inside] = cage.grid[tuple(nb[inside].T)] < 0
        cells = np.flatnonzero(outer)
        for k in range(4):
            segs.append(np.stack([X[cells, q[k]], X[cells, q[(k + 1) % 4]]], axis=1))
    return np.concatenate(segs) if segs else np.empty((0, 2, 3))


# --------------------------------------------------------------------------- validation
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
    """Colour per painted triangle: ``(paint, clim)`` with ``paint = (Vx, Fx, parent, colours)``."""
    m = V.shape[0]
    given = [x is not None for x in (vertex_labels, vertex_colors, scalars)]
    if sum(given) > 1:
        raise ValueError("give at most one of vertex_labels, vertex_colors, scalars")
    ident = np.arange(len(F))
    if vertex_labels is not None:
        lab = _per_vertex("vertex_labels", vertex_labels, m)
        if not np.issubdtype(lab.dtype, np.integer):
            if not np.all(np.mod(lab, 1) == 0):
                raise ValueError("vertex_labels must be integers")
            lab = lab.astype(np.int64)
        if lab.min() < 0:
            raise ValueError(f"vertex_labels must be non-negative, got {lab.min()}")
        Vx, Fx, parent, fl = split_label_borders(V, F, lab)
        return (Vx, Fx, parent, _palette(int(lab.max()) + 1)[fl]), None
    if vertex_colors is not None:
        col = _per_vertex("vertex_colors", vertex_colors, m, ncols=(3, 4)).astype(np.float64)
        col = col[:, :3]
        if col.max() > 1.0:
            col = col / 255.0
        return (V, F, ident, np.clip(col[F].mean(axis=1), 0, 1)), None
    if scalars is not None:
        s = _per_vertex("scalars", scalars, m).astype(np.float64)
        sf = s[F].mean(axis=1)
        lo, hi = (np.nanmin(s), np.nanmax(s)) if clim is None else clim
        if not hi > lo:
            hi = lo + 1.0
        t = np.clip((sf - lo) / (hi - lo), 0, 1)
        return (V, F, ident, colormaps[cmap](t)[:, :3]), (lo, hi)
    base = BASE_COLOR if color is None else np.asarray(matplotlib.colors.to_rgb(color))
    return (V, F, ident, np.broadcast_to(base, (F.shape[0], 3))), None


# --------------------------------------------------------------------------- drawing
def _common_extent(V, views, up, front, ghost=None):
    """Largest half-extents over the views, so all views of a mesh share one scale."""
    e = np.zeros(2)
    for view in views:
        r, s, _ = view_basis(view, up, front)
        for X in (V,) if ghost is None else (V, ghost):
            P2 = np.stack([X @ r, X @ s], axis=1)
            e = np.maximum(e, (P2.max(0) - P2.min(0)) / 2)
    return e


def _visible_faces(V, F, w, cull):
    """Faces facing the camera, far first, with their |cos| to the view direction."""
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
    fd = (V @ w)[F[idx]].mean(axis=1)  # larger = nearer the camera
    order = idx[np.argsort(fd, kind="stable")]
    return order, cosang


def _draw_view(ax, V, F, paint, view, up, front, cull, points, point_colors, point_size,
               skeleton, edges, label, extent=None, ghost=None, lines=None, frame_points=None):
    r, s, w = view_basis(view, up, front)
    Vx, Fx, parent, base = paint
    if ghost is not None:  # the rest pose, faint, behind everything else
        Gorder, _ = _visible_faces(ghost, F, w, cull)
        G2 = np.stack([ghost @ r, ghost @ s], axis=1)
        # Opaque and pale, edges in the face colour: a translucent ghost shows its triangle seams.
        gc = (0.89, 0.87, 0.84)  # warm grey: unlike any tab20 domain colour
        ax.add_collection(PolyCollection(G2[F[Gorder]], facecolors=gc, edgecolors=gc, linewidths=0.3,
                                         antialiaseds=False, zorder=1), autolim=False)
    order, cosang = _visible_faces(V, F, w, cull)
    # Painted triangles of the visible faces, in their parents' depth order.
    rank = np.full(len(F), -1)
    rank[order] = np.arange(len(order))
    sub = np.flatnonzero(rank[parent] >= 0)
    sub = sub[np.argsort(rank[parent[sub]], kind="stable")]
    P2 = np.stack([Vx @ r, Vx @ s], axis=1)
    shade = AMBIENT + DIFFUSE * np.abs(cosang[parent[sub]])
    fc = np.clip(np.asarray(base)[sub] * shade[:, None], 0, 1)
    polys = P2[Fx[sub]]
    lw = 0.25 if edges else 0.3
    ec = (0.1, 0.1, 0.1, 0.6) if edges else fc
    pc = PolyCollection(polys, facecolors=fc, edgecolors=ec, linewidths=lw, antialiaseds=False, zorder=2)
    ax.add_collection(pc, autolim=False)  # limits are set below: no extents pass over every triangle
    P2 = P2[: len(V)]

    if lines is not None and len(lines):
        L2 = np.stack([lines @ r, lines @ s], axis=-1)
        ax.add_collection(LineCollection(L2, colors=[(0.1, 0.3, 0.75, 0.35)], linewidths=0.5, zorder=3),
                          autolim=False)
    if skeleton is not None:
        C, BE = skeleton
        C2 = np.stack([C @ r, C @ s], axis=1)
        if len(BE):
            segs = C2[BE]
            ax.add_collection(LineCollection(segs, colors="k", linewidths=3.2, zorder=4))
            ax.add_collection(LineCollection(segs, colors="#ffd400", linewidths=1.8, zorder=5))
        ax.scatter(C2[:, 0], C2[:, 1], s=16, c="#d62728", edgecolors="k", linewidths=0.6, zorder=6)
    if points is not None and len(points):
        Q2 = np.stack([points @ r, points @ s], axis=1)
        pcol = "#e41a1c" if point_colors is None else point_colors
        ax.scatter(Q2[:, 0], Q2[:, 1], s=point_size, c=pcol, edgecolors="k", linewidths=0.3, zorder=7)
    if frame_points is not None:  # a fixed framing (animation previews: no zooming between frames)
        allp = np.stack([frame_points @ r, frame_points @ s], axis=1)
    else:
        allp = P2 if ghost is None else np.concatenate([P2, np.stack([ghost @ r, ghost @ s], axis=1)])
    lo = allp.min(axis=0)
    hi = allp.max(axis=0)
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


def view_title(view, up=(0, 1, 0), front=(0, 0, -1)) -> str:
    """A view in words: ``"front"``, ``"front-right, from above"``, ...

    Names are returned as they are (``three_quarter`` -> ``three-quarter``);
    a vector is described by the model's own front/back, left/right and
    above/below components that are at least a third of its length.
    """
    if isinstance(view, str):
        return view.replace("_", "-")
    u = _unit(up)
    f = np.asarray(front, dtype=np.float64)
    f = _unit(f - np.dot(f, u) * u)
    right = np.cross(f, u)
    w = _unit(view)
    a, b, c = float(w @ f), float(w @ right), float(w @ u)
    horiz = []
    if abs(a) >= 1 / 3:
        horiz.append("front" if a > 0 else "back")
    if abs(b) >= 1 / 3:
        horiz.append("right" if b > 0 else "left")
    name = "-".join(horiz)
    if abs(c) >= 1 / 3:
        vert = "above" if c > 0 else "below"
        name = f"{name}, from {vert}" if name else ("top" if c > 0 else "bottom")
    return name or "front"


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
    buf = io.BytesIO()
    fig.savefig(buf, dpi=_DPI, format="png", metadata={"Software": None})
    return atomic_write_bytes(path, buf.getvalue())


def _check_size(size):
    try:
        w, h = (int(size[0]), int(size[1]))
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"size must be (width, height) in pixels, got {size!r}") from None
    if w < 16 or h < 16 or w > 10000 or h > 10000:
        raise ValueError(f"size must be between 16 and 10000 px per side, got {size!r}")
    return w, h


def _prepare(V, F, vertex_labels=None, vertex_colors=None, scalars=None, points=None,
             point_colors=None, skeleton=None, cmap="viridis", clim=None, color=None, ghost=None, lines=None):
    V, F = as_mesh(V, F)  # the one mesh validator (embedding._validate)
    paint, lim = _face_base_colors(V, F, vertex_labels, vertex_colors, scalars, cmap, clim, color)
    points, skeleton = _check_overlays(points, point_colors, skeleton)
    if ghost is not None:
        ghost = np.asarray(ghost, dtype=np.float64)
        if ghost.shape != V.shape or not np.isfinite(ghost).all():
            raise ValueError(f"ghost must be finite vertices of the same shape as V {V.shape}, got {ghost.shape}")
    if lines is not None:
        lines = np.asarray(lines, dtype=np.float64)
        if lines.ndim != 3 or lines.shape[1:] != (2, 3):
            raise ValueError(f"lines must have shape (k, 2, 3), got {lines.shape}")
    return V, F, paint, lim, points, skeleton, ghost, lines


def _figure(w, h):
    fig = Figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def _views_of(views):
    views = [views] if isinstance(views, str) else list(views)
    if not views:
        raise ValueError("views must name at least one view")
    return views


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
    ghost=None,
    lines=None,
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
    vertex_labels : (m,) non-negative ints, e.g. domains: one distinct colour
        per label, smooth borders (:func:`split_label_borders`).
    vertex_colors : (m, 3|4) RGB(A) in [0, 1] (or 0-255).
    scalars : (m,) floats mapped through ``cmap`` over ``clim`` (default min..max).
    color : base colour when none of the three above is given.
    points : (k, 3) points drawn on top (e.g. RBF centres); ``point_colors``
        one colour or one per point.
    skeleton : ``(C, BE)`` joints (j, 3) and bones (b, 2), drawn on top.
    ghost : (m, 3) another pose of the same mesh (e.g. the rest pose), drawn faintly behind.
    lines : (k, 2, 3) segments drawn thinly on top (e.g. :func:`cage_lines`).
    views : names (see :func:`view_basis`) or 3-vectors toward the camera,
        drawn side by side.
    up, front : the model's up and facing directions.
    cull : drop back faces (right for closed outward meshes).
    edges : draw thin dark triangle edges (wireframe look).
    """
    w, h = _check_size(size)
    views = _views_of(views)
    V, F, paint, lim, points, skeleton, ghost, lines = _prepare(
        V, F, vertex_labels, vertex_colors, scalars, points, point_colors, skeleton, cmap, clim, color, ghost, lines)
    fig = _figure(w, h)
    _draw_row(fig, V, F, paint, points, point_colors, point_size, skeleton, ghost, lines, views, up, front, cull,
              edges, title, view_titles)
    return _save(fig, path)


def _draw_row(fig, V, F, paint, points, point_colors, point_size, skeleton, ghost, lines, views, up, front, cull,
              edges, title, view_titles, frame_points=None):
    top = 0.93 if title else 0.98
    if view_titles:
        top -= 0.04
    n = len(views)
    ext = _common_extent(V, views, up, front, ghost) if frame_points is None else \
        _common_extent(frame_points, views, up, front)
    for k, view in enumerate(views):
        ax = fig.add_axes((k / n + 0.005, 0.01, 1 / n - 0.01, top - 0.01))
        vt = view_title(view, up, front) if view_titles else None
        _draw_view(ax, V, F, paint, view, up, front, cull, points, point_colors, point_size,
                   skeleton, edges, vt, ext, ghost, lines, frame_points)
    if title:
        fig.suptitle(title, fontsize=11, y=0.99)


def render_frame_image(V, F, *, labels=None, ghost=None, lines=None, skeleton=None, views: Sequence = ("front",),
                       up=(0, 1, 0), front=(0, 0, -1), size: tuple[int, int] = (480, 400),
                       title: str | None = None, frame_points=None) -> np.ndarray:
    """One frame as an RGB image (h, w, 3) uint8, drawn like :func:`render_mesh` (for GIF/MP4 previews).

    ``frame_points`` (k, 3): when given, every view is framed on these points' bounding box instead of
    the mesh's, so that consecutive frames share one framing.
    """
    w, h = _check_size(size)
    if frame_points is not None:
        frame_points = np.asarray(frame_points, dtype=np.float64).reshape(-1, 3)
    views = _views_of(views)
    V, F, paint, _, _, skeleton, ghost, lines = _prepare(V, F, vertex_labels=labels, skeleton=skeleton,
                                                         ghost=ghost, lines=lines)
    fig = _figure(w, h)
    _draw_row(fig, V, F, paint, None, None, 0, skeleton, ghost, lines, views, up, front, True, False, title, True,
              frame_points)
    canvas = fig.canvas
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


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
              "cmap", "clim", "color", "ghost", "lines"}


def grid_columns(n_items: int, n_views: int, max_panels: int = 6) -> int:
    """Items per row: the most that fit ``max_panels`` panels and divide ``n_items`` evenly, if any
    does with rows at least half full; else the most that fit (the last row is then centred)."""
    fit = max(1, max_panels // max(n_views, 1))
    if n_items <= fit:
        return n_items
    for c in range(fit, 0, -1):
        if n_items % c == 0 and 2 * c >= fit:
            return c
    return fit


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
    ``point_colors``, ``skeleton``, ``ghost``, ``lines``, ``cmap``, ``clim``,
    ``color``, ``title``. ``size`` is the whole picture in pixels (default:
    ``cell_size`` per panel). ``ncols`` defaults to :func:`grid_columns`; a
    last row with fewer items is centred, so no panel is left blank.
    """
    items = [_normalise_item(it) for it in items]
    if not items:
        raise ValueError("items is empty")
    views = _views_of(views)
    nv = len(views)
    ncols = min(ncols or grid_columns(len(items), nv), len(items))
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
    fig = _figure(w, h)
    top = 1.0 - (30 / h if title else 0.0)
    cw = 1.0 / (ncols * nv)
    ch = top / nrows
    for i, ((V, F, paint, lim, points, skeleton, ghost, lines), kw, t) in enumerate(prepared):
        rr, cc = divmod(i, ncols)
        in_row = min(ncols, len(items) - rr * ncols)
        shift = (ncols - in_row) * nv * cw / 2  # centre a short last row
        ext = _common_extent(V, views, up, front, ghost)
        for k, view in enumerate(views):
            x0 = (cc * nv + k) * cw + shift
            y0 = top - (rr + 1) * ch
            ax = fig.add_axes((x0 + 0.003, y0 + 0.005, cw - 0.006, ch * 0.9))
            vt = view_title(view, up, front)
            label = t if nv == 1 else (f"{t} ({vt})" if t else vt)
            _draw_view(ax, V, F, paint, view, up, front, cull, points, kw.get("point_colors"),
                       point_size, skeleton, edges, label, ext, ghost, lines)
    if title:
        fig.suptitle(title, fontsize=11, y=1 - 4 / h)
    return _save(fig, path)
