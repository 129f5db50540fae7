"""A small software rasteriser for :mod:`primo.render`: z-buffered triangles, lines, dots and text.

Triangles are filled by a compiled loop (numba, cached on disk) into a depth
buffer at ``ss`` times the picture's resolution and box-filtered down, which
anti-aliases every edge; lines, dots and text are drawn with Pillow on the same
supersampled canvas. No display, no GPU and no matplotlib (whose Agg painter
spends most of a picture converting every triangle to a path).

Coordinates are pixels of the supersampled canvas, x to the right, y down.
Same input, same bytes.
"""
from __future__ import annotations

import importlib.util
import os
import struct
import zlib
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

try:  # compiled triangle fill; numba is a dependency, the numpy fallback keeps a broken install usable
    import numba

    _njit = numba.njit(cache=True, nogil=True, boundscheck=False)
except ImportError:  # pragma: no cover
    numba = None
    _njit = None


def _fill_triangles_py(xy, z, col, zbuf, img):
    """Reference fill (numpy per triangle): same rule as the compiled one, used without numba."""
    H, W = zbuf.shape
    for i in range(len(xy)):
        (x0, y0), (x1, y1), (x2, y2) = xy[i]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0:
            continue
        lo_x, hi_x = max(int(np.floor(min(x0, x1, x2))), 0), min(int(np.ceil(max(x0, x1, x2))), W - 1)
        lo_y, hi_y = max(int(np.floor(min(y0, y1, y2))), 0), min(int(np.ceil(max(y0, y1, y2))), H - 1)
        if lo_x > hi_x or lo_y > hi_y:
            continue
        px, py = np.meshgrid(np.arange(lo_x, hi_x + 1) + 0.5, np.arange(lo_y, hi_y + 1) + 0.5)
        inv = 1.0 / area
        b0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) * inv
        b1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) * inv
        b2 = 1.0 - b0 - b1
        inside = (b0 >= 0) & (b1 >= 0) & (b2 >= 0)
        zz = b0 * z[i, 0] + b1 * z[i, 1] + b2 * z[i, 2]
        sub = zbuf[lo_y:hi_y + 1, lo_x:hi_x + 1]
        win = inside & (zz > sub)
        sub[win] = zz[win]
        img[lo_y:hi_y + 1, lo_x:hi_x + 1][win] = col[i]


if _njit is not None:
    @_njit
    def _fill_triangles(xy, z, col, zbuf, img):  # pragma: no cover - compiled
        H, W = zbuf.shape
        for i in range(xy.shape[0]):
            x0, y0, x1, y1, x2, y2 = xy[i, 0, 0], xy[i, 0, 1], xy[i, 1, 0], xy[i, 1, 1], xy[i, 2, 0], xy[i, 2, 1]
            area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
            if area == 0.0:
                continue
            inv = 1.0 / area
            lo_x = max(int(np.floor(min(x0, min(x1, x2)))), 0)
            hi_x = min(int(np.ceil(max(x0, max(x1, x2)))), W - 1)
            lo_y = max(int(np.floor(min(y0, min(y1, y2)))), 0)
            hi_y = min(int(np.ceil(max(y0, max(y1, y2)))), H - 1)
            for py in range(lo_y, hi_y + 1):
                cy = py + 0.5
                for px in range(lo_x, hi_x + 1):
                    cx = px + 0.5
                    b0 = ((x1 - cx) * (y2 - cy) - (x2 - cx) * (y1 - cy)) * inv
                    if b0 < 0.0:
                        continue
                    b1 = ((x2 - cx) * (y0 - cy) - (x0 - cx) * (y2 - cy)) * inv
                    if b1 < 0.0:
                        continue
                    b2 = 1.0 - b0 - b1
                    if b2 < 0.0:
                        continue
                    zz = b0 * z[i, 0] + b1 * z[i, 1] + b2 * z[i, 2]
                    if zz > zbuf[py, px]:
                        zbuf[py, px] = zz
                        img[py, px, 0] = col[i, 0]
                        img[py, px, 1] = col[i, 1]
                        img[py, px, 2] = col[i, 2]
else:  # pragma: no cover
    _fill_triangles = _fill_triangles_py


def fill_triangles(xy: np.ndarray, z: np.ndarray, col: np.ndarray, zbuf: np.ndarray, img: np.ndarray) -> None:
    """Fill triangles into ``img`` where they are nearer than ``zbuf`` (larger ``z`` is nearer).

    Parameters
    ----------
    xy : (k, 3, 2) float64 corner positions in pixels (pixel ``(i, j)`` is sampled at its centre ``(j + .5, i + .5)``)
    z : (k, 3) float64 corner depths
    col : (k, 3) uint8 colours
    zbuf : (H, W) float32 depth buffer, updated in place (start at ``-inf``)
    img : (H, W, 3) uint8 picture, updated in place
    """
    _fill_triangles(np.ascontiguousarray(xy, np.float64), np.ascontiguousarray(z, np.float64),
                    np.ascontiguousarray(col, np.uint8), zbuf, img)


# --------------------------------------------------------------------------- text
@lru_cache(maxsize=None)
def _font_path() -> str | None:
    """DejaVu Sans, as matplotlib ships it (found without importing matplotlib), else None."""
    spec = importlib.util.find_spec("matplotlib")
    for loc in (spec.submodule_search_locations or []) if spec else []:
        p = os.path.join(loc, "mpl-data", "fonts", "ttf", "DejaVuSans.ttf")
        if os.path.isfile(p):
            return p
    return None


@lru_cache(maxsize=None)
def font(px: int) -> ImageFont.ImageFont:
    """A sans-serif font ``px`` pixels high."""
    path = _font_path()
    if path is not None:
        return ImageFont.truetype(path, px)
    return ImageFont.load_default(px)


def text(draw: ImageDraw.ImageDraw, xy, s: str, px: int, fill=(0, 0, 0), anchor: str = "ms") -> None:
    """Draw ``s`` at ``xy`` (Pillow anchor, default middle-baseline)."""
    draw.text(xy, s, font=font(max(int(round(px)), 1)), fill=fill, anchor=anchor)


def to_png(img) -> bytes:
    """PNG bytes of an RGB picture (a Pillow image or an (h, w, 3) uint8 array); no metadata.

    Written directly with zlib, every row unfiltered: pictures that are mostly flat background
    compress about as well as with Pillow's adaptive filters (5 % larger) in a third of the time.
    Same pixels, same bytes.
    """
    a = np.ascontiguousarray(np.asarray(img.convert("RGB") if isinstance(img, Image.Image) else img, dtype=np.uint8))
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"an RGB picture must have shape (h, w, 3), got {a.shape}")
    h, w, _ = a.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), a.reshape(h, -1)], axis=1)  # filter byte 0 per row

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 3)) + chunk(b"IEND", b""))
