"""Pictures of triangle meshes, no display or GPU needed.

Each view is an orthographic projection onto the view plane with flat Lambert
shading from a headlight (the light sits at the camera). Two backends draw the
same layout: ``"raster"`` (the default; :mod:`primo.raster`: a z-buffer filled
by a compiled loop at twice the resolution and box-filtered down, Pillow for
lines, dots and text) and ``"matplotlib"`` (Agg: faces sorted by depth and
painted back to front as one :class:`~matplotlib.collections.PolyCollection`;
the fallback, and the wireframe look ``edges=True``). Back faces are culled by
default, which for closed, outward-oriented surfaces also removes almost all
painter's artefacts.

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
* :func:`render_timings` -- per-frame times on a log axis (raster only).

The writers write the PNG atomically (temporary name in the same folder, then
``os.replace``) and return its :class:`~pathlib.Path`.  Output is
deterministic: same input, same bytes.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import scipy.sparse as sp
from PIL import Image, ImageDraw

from embedding._validate import as_mesh
from primo.cage import cell_corners
from primo.output import atomic_write_bytes
from primo.raster import fill_triangles, text, to_png

# matplotlib (0.4 s to import) is loaded only by the "matplotlib" backend and by colormaps other than
# the domain palette: the default "raster" backend (primo.raster: numba + Pillow) needs neither.

__all__ = ["render_mesh", "render_meshes_grid", "render_frame_image", "render_timings", "label_colors", "view_basis",
           "view_title", "cage_lines", "VIEW_NAMES", "BACKENDS"]

BASE_COLOR = np.array([0.80, 0.78, 0.74])
AMBIENT = 0.25
DIFFUSE = 0.75
_DPI = 100
#: "raster": primo.raster's z-buffer (fast, the default); "matplotlib": Agg's painter (the fallback)
BACKENDS = ("raster", "matplotlib")
_SS = 2  # the raster backend's supersampling per axis (anti-aliasing)
_GHOST = (0.89, 0.87, 0.84)  # the rest pose's warm grey: unlike any tab20 domain colour
# tab20, as matplotlib defines it (kept here so that the palette needs no matplotlib)
_TAB20 = np.array([
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44), (152, 223, 138),
    (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213), (140, 86, 75), (196, 156, 148),
    (227, 119, 194), (247, 182, 210), (127, 127, 127), (199, 199, 199), (188, 189, 34), (219, 219, 141),
    (23, 190, 207), (158, 218, 229)]) / 255.0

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
    tab = _TAB20
    pal = np.concatenate([tab[0::2], tab[1::2]])
    if n <= len(pal):
        return pal[:n]
    k = np.arange(n - len(pal))
    hue = np.mod(0.11 + k * 0.6180339887498949, 1.0)
    sat = np.array([0.75, 0.55, 0.9])[k % 3]
    val = np.array([0.85, 0.65, 0.95])[(k // 3) % 3]
    extra = _hsv_to_rgb(hue, sat, val)
    return np.concatenate([pal, extra])


def _hsv_to_rgb(h, s, v) -> np.ndarray:
    """(n, 3) RGB of hue, saturation, value arrays in [0, 1] (matplotlib.colors.hsv_to_rgb's formula)."""
    i = np.floor(h * 6.0).astype(int) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = np.stack([np.stack(x, axis=1) for x in
                      ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))])
    return table[i, np.arange(len(h))]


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
    from matplotlib import colormaps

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
        from matplotlib import colormaps

        return (V, F, ident, colormaps[cmap](t)[:, :3]), (lo, hi)
    base = BASE_COLOR if color is None else np.asarray(_to_rgb(color))
    return (V, F, ident, np.broadcast_to(base, (F.shape[0], 3))), None


def _to_rgb(color) -> tuple[float, float, float]:
    """RGB in [0, 1] of a colour: an (r, g, b[, a]) tuple, '#rrggbb' or a name matplotlib knows."""
    if isinstance(color, str) and color.startswith("#") and len(color) in (7, 9):
        return tuple(int(color[i:i + 2], 16) / 255.0 for i in (1, 3, 5))
    if not isinstance(color, str):
        c = np.asarray(color, dtype=np.float64).ravel()
        if c.size in (3, 4) and np.all((c >= 0) & (c <= 1)):
            return tuple(float(x) for x in c[:3])
    import matplotlib.colors

    return matplotlib.colors.to_rgb(color)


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
    from matplotlib.collections import LineCollection, PolyCollection

    r, s, w = view_basis(view, up, front)
    Vx, Fx, parent, base = paint
    if ghost is not None:  # the rest pose, faint, behind everything else
        Gorder, _ = _visible_faces(ghost, F, w, cull)
        G2 = np.stack([ghost @ r, ghost @ s], axis=1)
        # Opaque and pale, edges in the face colour: a translucent ghost shows its triangle seams.
        gc = _GHOST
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


# --------------------------------------------------------------------------- the raster backend
def _pt(pt: float, ss: int) -> float:
    """Points (1/72 inch) in pixels of a canvas supersampled ``ss`` times, at the pictures' DPI."""
    return pt * _DPI / 72.0 * ss


def _rgba255(c, alpha: float = 1.0) -> tuple[int, int, int, int]:
    r, g, b = _to_rgb(c)
    return (int(round(255 * r)), int(round(255 * g)), int(round(255 * b)), int(round(255 * alpha)))


class _RasterFigure:
    """The raster backend's picture: a white canvas ``ss`` times supersampled, panels drawn into it.

    Panels are placed by figure fractions (x0, y0, width, height) from the bottom left, as
    matplotlib's axes are, so that both backends share one layout.
    """

    def __init__(self, w: int, h: int, ss: int = _SS):
        self.w, self.h, self.ss = w, h, ss
        self.img = Image.new("RGB", (w * ss, h * ss), "white")
        self.draw = ImageDraw.Draw(self.img)

    def rect_px(self, rect) -> tuple[int, int, int, int]:
        """``(x0, y0, width, height)`` in canvas pixels (y down) of a figure-fraction rectangle."""
        fx, fy, fw, fh = rect
        W, H = self.w * self.ss, self.h * self.ss
        x0, y0 = int(round(fx * W)), int(round((1 - fy - fh) * H))
        return x0, y0, max(int(round((fx + fw) * W)) - x0, 1), max(int(round((1 - fy) * H)) - y0, 1)

    def label(self, rect, s: str, fontsize: float = 9) -> None:
        x0, y0, pw, _ = self.rect_px(rect)
        text(self.draw, (x0 + pw / 2, y0 - _pt(6, self.ss)), s, _pt(fontsize, self.ss))

    def suptitle(self, s: str, y: float, fontsize: float = 11) -> None:
        text(self.draw, (self.w * self.ss / 2, (1 - y) * self.h * self.ss), s, _pt(fontsize, self.ss), anchor="mt")

    def final(self):
        return self.img.reduce(self.ss) if self.ss > 1 else self.img


def _raster_view(fig: _RasterFigure, rect, V, F, paint, view, up, front, cull, points, point_colors, point_size,
                 skeleton, label, extent=None, ghost=None, lines=None, frame_points=None) -> None:
    """One panel drawn like :func:`_draw_view`, by z-buffer: the ghost, the painted surface, the overlays."""


    ss = fig.ss
    r, s, w = view_basis(view, up, front)
    Vx, Fx, parent, base = paint
    X0, Y0, pw, ph = fig.rect_px(rect)
    P2 = np.stack([Vx @ r, Vx @ s], axis=1)
    G2 = None if ghost is None else np.stack([ghost @ r, ghost @ s], axis=1)
    if frame_points is not None:
        allp = np.stack([frame_points @ r, frame_points @ s], axis=1)
    else:
        allp = P2[: len(V)] if G2 is None else np.concatenate([P2[: len(V)], G2])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    ctr = (lo + hi) / 2
    ex, ey = ((hi - lo) / 2 if extent is None else extent) * 1.04 + 1e-12
    aspect = pw / ph
    hx = max(ex, ey * aspect)  # fill the panel, keep 1:1 scale
    hy = hx / aspect
    k = pw / (2 * hx)  # pixels per model unit

    def px(Q):
        return np.stack([(Q[..., 0] - (ctr[0] - hx)) * k, ((ctr[1] + hy) - Q[..., 1]) * k], axis=-1)

    img = np.full((ph, pw, 3), 255, np.uint8)
    if ghost is not None:  # the rest pose, behind: its own depth buffer, so the surface always covers it
        Gorder, _ = _visible_faces(ghost, F, w, cull)
        zbuf = np.full((ph, pw), -np.inf, np.float32)
        fill_triangles(px(G2)[F[Gorder]], (ghost @ w)[F[Gorder]],
                       np.broadcast_to(np.asarray(_rgba255(_GHOST)[:3], np.uint8), (len(Gorder), 3)), zbuf, img)
    order, cosang = _visible_faces(V, F, w, cull)
    seen = np.zeros(len(F), bool)
    seen[order] = True
    sub = np.flatnonzero(seen[parent])
    shade = AMBIENT + DIFFUSE * np.abs(cosang[parent[sub]])
    fc = np.clip(np.asarray(base)[sub] * shade[:, None], 0, 1)
    zbuf = np.full((ph, pw), -np.inf, np.float32)
    fill_triangles(px(P2)[Fx[sub]], (Vx @ w)[Fx[sub]], (fc * 255 + 0.5).astype(np.uint8), zbuf, img)
    pim = Image.fromarray(img, "RGB")

    if lines is not None and len(lines):  # translucent: drawn on a layer, then composited
        layer = Image.new("RGBA", (pw, ph), (0, 0, 0, 0))
        d = ImageDraw.Draw(layer)
        col, wd = _rgba255((0.1, 0.3, 0.75), 0.35), max(int(round(_pt(0.5, ss))), 1)
        for a, b in px(np.stack([lines @ r, lines @ s], axis=-1)).tolist():
            d.line([tuple(a), tuple(b)], fill=col, width=wd)
        pim = Image.alpha_composite(pim.convert("RGBA"), layer).convert("RGB")
    d = ImageDraw.Draw(pim)

    def dots(Q, diameter_px, fill, outline, width):
        rad = diameter_px / 2
        fills = [fill] * len(Q) if not isinstance(fill, list) else fill
        for (x, y), f in zip(Q.tolist(), fills):
            d.ellipse((x - rad, y - rad, x + rad, y + rad), fill=f, outline=outline, width=width)

    if skeleton is not None:
        C, BE = skeleton
        C2 = px(np.stack([C @ r, C @ s], axis=1))
        for wd, col in ((3.2, (0, 0, 0)), (1.8, (255, 212, 0))):
            for a, b in BE.tolist():
                d.line([tuple(C2[a]), tuple(C2[b])], fill=col, width=max(int(round(_pt(wd, ss))), 1))
        dots(C2, _pt(4.0, ss), (214, 39, 40), (0, 0, 0), max(int(round(_pt(0.6, ss))), 1))
    if points is not None and len(points):
        Q2 = px(np.stack([points @ r, points @ s], axis=1))
        if point_colors is None or isinstance(point_colors, str) or np.ndim(point_colors) == 1:
            fill = _rgba255("#e41a1c" if point_colors is None else point_colors)[:3]
        else:
            pc = np.asarray(point_colors, dtype=np.float64)[:, :3]
            pc = pc / 255.0 if pc.max() > 1 else pc
            fill = [tuple(int(round(255 * x)) for x in c) for c in pc]
        dots(Q2, _pt(np.sqrt(point_size), ss), fill, (0, 0, 0), max(int(round(_pt(0.3, ss))), 1))
    fig.img.paste(pim, (X0, Y0))
    if label:
        fig.label(rect, label)


def _new_figure(w: int, h: int, backend: str | None, edges: bool = False):
    """A figure of the chosen backend (``None``: raster; the wireframe look needs matplotlib's painter)."""
    backend = "raster" if backend is None else backend
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "matplotlib" or edges:
        return _figure(w, h)
    return _RasterFigure(w, h)


def _panel(fig, rect, V, F, paint, view, up, front, cull, points, point_colors, point_size, skeleton, edges,
           label, extent=None, ghost=None, lines=None, frame_points=None) -> None:
    if isinstance(fig, _RasterFigure):
        _raster_view(fig, rect, V, F, paint, view, up, front, cull, points, point_colors, point_size, skeleton,
                     label, extent, ghost, lines, frame_points)
    else:
        _draw_view(fig.add_axes(rect), V, F, paint, view, up, front, cull, points, point_colors, point_size,
                   skeleton, edges, label, extent, ghost, lines, frame_points)


def _suptitle(fig, title: str, y: float) -> None:
    if isinstance(fig, _RasterFigure):
        fig.suptitle(title, y)
    else:
        fig.suptitle(title, fontsize=11, y=y)


def _write(fig, path) -> Path:
    if not isinstance(fig, _RasterFigure):
        return _save(fig, path)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(path, to_png(fig.final()))


def _pixels(fig) -> np.ndarray:
    if isinstance(fig, _RasterFigure):
        return np.asarray(fig.final().convert("RGB")).copy()
    canvas = fig.canvas
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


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
    from matplotlib.backends.backend_agg import FigureCanvasAgg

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
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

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
    backend: str | None = None,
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
    edges : draw thin dark triangle edges (wireframe look; drawn by matplotlib).
    backend : one of :data:`BACKENDS` (default ``"raster"``).
    """
    w, h = _check_size(size)
    views = _views_of(views)
    V, F, paint, lim, points, skeleton, ghost, lines = _prepare(
        V, F, vertex_labels, vertex_colors, scalars, points, point_colors, skeleton, cmap, clim, color, ghost, lines)
    fig = _new_figure(w, h, backend, edges)
    _draw_row(fig, V, F, paint, points, point_colors, point_size, skeleton, ghost, lines, views, up, front, cull,
              edges, title, view_titles)
    return _write(fig, path)


def _draw_row(fig, V, F, paint, points, point_colors, point_size, skeleton, ghost, lines, views, up, front, cull,
              edges, title, view_titles, frame_points=None):
    top = 0.93 if title else 0.98
    if view_titles:
        top -= 0.04
    n = len(views)
    ext = _common_extent(V, views, up, front, ghost) if frame_points is None else \
        _common_extent(frame_points, views, up, front)
    for k, view in enumerate(views):
        vt = view_title(view, up, front) if view_titles else None
        _panel(fig, (k / n + 0.005, 0.01, 1 / n - 0.01, top - 0.01), V, F, paint, view, up, front, cull, points,
               point_colors, point_size, skeleton, edges, vt, ext, ghost, lines, frame_points)
    if title:
        _suptitle(fig, title, 0.99)


def render_frame_image(V, F, *, labels=None, ghost=None, lines=None, skeleton=None, views: Sequence = ("front",),
                       up=(0, 1, 0), front=(0, 0, -1), size: tuple[int, int] = (480, 400),
                       title: str | None = None, frame_points=None, backend: str | None = None) -> np.ndarray:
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
    fig = _new_figure(w, h, backend)
    _draw_row(fig, V, F, paint, None, None, 0, skeleton, ghost, lines, views, up, front, True, False, title, True,
              frame_points)
    return _pixels(fig)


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
    backend: str | None = None,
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
    fig = _new_figure(w, h, backend, edges)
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
            vt = view_title(view, up, front)
            label = t if nv == 1 else (f"{t} ({vt})" if t else vt)
            _panel(fig, (x0 + 0.003, y0 + 0.005, cw - 0.006, ch * 0.9), V, F, paint, view, up, front, cull, points,
                   kw.get("point_colors"), point_size, skeleton, edges, label, ext, ghost, lines)
    if title:
        _suptitle(fig, title, 1 - 4 / h)
    return _write(fig, path)


def _nice_step(span: float, target: int = 8) -> float:
    """A 1, 2 or 5 times a power of ten that cuts ``span`` into about ``target`` pieces."""
    raw = max(span, 1e-12) / target
    p = 10.0 ** np.floor(np.log10(raw))
    return float(p * min((1, 2, 5, 10), key=lambda m: abs(m * p - raw)))


def render_timings(path, series: dict, *, title: str = "", xlabel: str = "frame", ylabel: str = "ms",
                   size: tuple[int, int] = (800, 400)) -> Path:
    """A line plot of per-frame times on a log axis (the raster backend's: no matplotlib).

    Parameters
    ----------
    path : output PNG (written atomically)
    series : ``{label: (n,) values}``; values <= 0 or not finite are left out of their line
    """


    w, h = _check_size(size)
    ss = _SS
    img = Image.new("RGB", (w * ss, h * ss), "white")
    d = ImageDraw.Draw(img)
    fs = _pt(10, ss)
    L, R, T, B = 70 * ss, 16 * ss, 34 * ss, 46 * ss
    x0, x1, y0, y1 = L, w * ss - R, T, h * ss - B  # the axes box, y down
    ys = [np.asarray(v, dtype=np.float64) for v in series.values()]
    n = max((len(y) for y in ys), default=1)
    pos = np.concatenate([y[np.isfinite(y) & (y > 0)] for y in ys] + [np.array([1.0])])
    lo, hi = np.floor(np.log10(pos.min())), np.ceil(np.log10(pos.max()))
    hi = max(hi, lo + 1)
    xmax = max(n - 1, 1)

    def X(f):
        return x0 + (x1 - x0) * np.asarray(f, dtype=np.float64) / xmax

    def Y(v):
        return y1 - (y1 - y0) * (np.log10(v) - lo) / (hi - lo)

    grid, minor = (217, 217, 217), (238, 238, 238)
    for e in range(int(lo), int(hi)):
        for m in range(2, 10):
            d.line([(x0, Y(m * 10.0 ** e)), (x1, Y(m * 10.0 ** e))], fill=minor, width=ss)
    for e in range(int(lo), int(hi) + 1):
        y = Y(10.0 ** e)
        d.line([(x0, y), (x1, y)], fill=grid, width=ss)
        lab = f"{10.0 ** e:g}"
        text(d, (x0 - 6 * ss, y), lab, fs, anchor="rm")
    step = max(_nice_step(xmax), 1.0)
    for f in np.arange(0, xmax + 0.5 * step, step):
        d.line([(X(f), y0), (X(f), y1)], fill=grid, width=ss)
        text(d, (X(f), y1 + 6 * ss), f"{f:g}", fs, anchor="mt")
    colours = [tuple(int(round(255 * c)) for c in _TAB20[2 * i % 20]) for i in range(len(series))]
    for (label, y), col in zip(series.items(), colours):
        y = np.asarray(y, dtype=np.float64)
        ok = np.isfinite(y) & (y > 0)
        run = []  # a line per run of drawable values
        for f in range(len(y)):
            if ok[f]:
                run.append((float(X(f)), float(Y(y[f]))))
            if (not ok[f] or f == len(y) - 1) and run:
                d.line(run, fill=col, width=int(1.5 * _pt(1, ss)), joint="curve") if len(run) > 1 else None
                run = []
    d.rectangle((x0, y0, x1, y1), outline=(0, 0, 0), width=ss)
    # legend, top right inside the axes
    lx, ly = x1 - 230 * ss, y0 + 10 * ss
    d.rectangle((lx, ly, x1 - 10 * ss, ly + (8 + 20 * len(series)) * ss), fill=(255, 255, 255), outline=(204, 204, 204),
                width=ss)
    for i, (label, col) in enumerate(zip(series, colours)):
        yy = ly + (14 + 20 * i) * ss
        d.line([(lx + 8 * ss, yy), (lx + 36 * ss, yy)], fill=col, width=int(1.5 * _pt(1, ss)))
        text(d, (lx + 44 * ss, yy), str(label), fs, anchor="lm")
    text(d, ((x0 + x1) / 2, h * ss - 8 * ss), xlabel, fs, anchor="md")
    text(d, ((x0 + x1) / 2, T - 10 * ss), title, _pt(11, ss), anchor="md")
    # the y label, turned
    lab = Image.new("RGB", (int(fs * 0.8 * max(len(ylabel), 1)) + 4 * ss, int(fs * 1.4)), "white")
    text(ImageDraw.Draw(lab), (lab.width / 2, lab.height / 2), ylabel, fs, anchor="mm")
    lab = lab.rotate(90, expand=True)
    img.paste(lab, (4 * ss, int((y0 + y1) / 2 - lab.height / 2)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(path, to_png(img.reduce(ss)))
