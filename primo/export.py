"""Animations out of the tool: PC2 point caches, glTF 2.0 (.glb), OBJ sequences, GIF/MP4 previews.

Every format keeps the vertex order of the input mesh, so that a point cache
or a morph target lines up with the rest mesh in Blender or three.js.

* :func:`write_pc2` / :func:`read_pc2` -- Blender's Mesh Cache modifier format
  (header ``POINTCACHE2\\0``, version 1, points, start frame, sample rate,
  samples; then float32 points, frame after frame).
* :func:`write_glb` -- one binary glTF: the rest mesh (with domain colours)
  and one morph target per frame (position offsets from the rest), driven by
  a weight animation that shows frame ``k`` fully at time ``k / fps`` (its
  weights a sparse accessor: the file grows linearly with the frames).
* :class:`Exporter` -- the per-frame writer :func:`primo.run.run_scene` uses:
  ``add`` takes each solved frame, ``close`` finishes the files.
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from primo.errors import InputError

#: Frames per second of the animation files and previews (``[output] fps``).
DEFAULT_FPS = 24.0

FORMATS = ("pc2", "gltf", "obj", "gif", "mp4")
PC2_MAGIC = b"POINTCACHE2\0"
_PC2_HEADER = struct.Struct("<12siiffi")  # magic, version, points, start, sample rate, samples
PREVIEW_MAX_FRAMES = 240  # longer runs are subsampled evenly for the GIF/MP4 preview


def parse_formats(value, where: str = "--export") -> list[str]:
    """``"pc2,gltf"`` or ``["pc2", "gltf"]`` -> ``["pc2", "gltf"]``, each checked against :data:`FORMATS`."""
    items = value.split(",") if isinstance(value, str) else list(value)
    out = []
    for x in items:
        x = str(x).strip().lower()
        if x == "glb":
            x = "gltf"
        if not x:
            continue
        if x not in FORMATS:
            raise InputError(f"{where}: unknown export format {x!r} (choose from {', '.join(FORMATS)})")
        if x not in out:
            out.append(x)
    return out


# ----------------------------------------------------------------------------- PC2
def write_pc2(path: str | Path, frames: np.ndarray, start: float = 0.0, sample_rate: float = 1.0) -> Path:
    """Write ``frames`` (n, m, 3) as a PC2 point cache (float32, little-endian)."""
    P = np.asarray(frames, dtype="<f4")
    if P.ndim != 3 or P.shape[2] != 3:
        raise ValueError(f"frames must have shape (n, m, 3), got {P.shape}")
    path = Path(path)
    with open(path, "wb") as fh:
        fh.write(_PC2_HEADER.pack(PC2_MAGIC, 1, P.shape[1], float(start), float(sample_rate), P.shape[0]))
        fh.write(np.ascontiguousarray(P).tobytes())
    return path


def read_pc2(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read a PC2 file: the points (n, m, 3) float32 and the header fields."""
    raw = Path(path).read_bytes()
    if len(raw) < _PC2_HEADER.size:
        raise InputError(f"{path}: too short for a PC2 header")
    magic, version, m, start, rate, n = _PC2_HEADER.unpack_from(raw)
    if magic != PC2_MAGIC:
        raise InputError(f"{path}: not a PC2 file (magic {magic!r})")
    if m < 0 or n < 0 or len(raw) != _PC2_HEADER.size + 12 * m * n:
        raise InputError(f"{path}: {len(raw)} bytes do not hold {n} samples of {m} points")
    P = np.frombuffer(raw, dtype="<f4", offset=_PC2_HEADER.size).reshape(n, m, 3)
    return P, {"version": version, "points": m, "start": start, "sample_rate": rate, "samples": n}


# ----------------------------------------------------------------------------- glTF
def _pygltflib():
    try:
        import pygltflib
    except ImportError:
        raise InputError("--export gltf needs pygltflib: pip install pygltflib") from None
    return pygltflib


def write_glb(path: str | Path, V0: np.ndarray, F: np.ndarray, frames: np.ndarray, *, fps: float = DEFAULT_FPS,
              colors: np.ndarray | None = None, name: str = "primo") -> Path:
    """Write the rest mesh and one morph target per frame as a binary glTF 2.0 file.

    Parameters
    ----------
    V0 : (m, 3) rest vertices (the base mesh; vertex order kept)
    F : (f, 3) triangles
    frames : (n, m, 3) deformed vertices; target ``k`` holds ``frames[k] - V0``
    fps : frames per second of the weight animation (frame ``k`` at ``k / fps``)
    colors : (m, 3) optional vertex colours in [0, 1] (COLOR_0)
    """
    g = _pygltflib()
    V0 = np.asarray(V0, dtype=np.float32)
    F = np.asarray(F, dtype=np.uint32)
    m = V0.shape[0]
    if np.ndim(frames) != 3 or np.shape(frames)[1:] != (m, 3):
        raise ValueError(f"frames must have shape (n, {m}, 3), got {np.shape(frames)}")
    # Offsets from the stored (float32) base, so that base + offset rounds only once.
    D = (np.asarray(frames, dtype=np.float64) - V0.astype(np.float64)).astype(np.float32)
    n = D.shape[0]
    blob = bytearray()
    views, accessors = [], []

    def view(arr: np.ndarray, target: int | None) -> int:
        while len(blob) % 4:
            blob.append(0)
        data = np.ascontiguousarray(arr).tobytes()
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        return len(views) - 1

    def add(arr: np.ndarray, kind: str, comp: int, target: int | None, minmax: bool = False) -> int:
        acc = g.Accessor(bufferView=view(arr, target), componentType=comp, count=int(arr.shape[0]), type=kind)
        if minmax:
            flat = arr.reshape(arr.shape[0], -1)
            acc.min = [float(x) for x in flat.min(axis=0)]
            acc.max = [float(x) for x in flat.max(axis=0)]
        accessors.append(acc)
        return len(accessors) - 1

    pos = add(V0, g.VEC3, g.FLOAT, g.ARRAY_BUFFER, minmax=True)
    attrs = g.Attributes(POSITION=pos)
    if colors is not None:
        attrs.COLOR_0 = add(np.clip(np.asarray(colors, dtype=np.float32)[:, :3], 0, 1), g.VEC3, g.FLOAT,
                            g.ARRAY_BUFFER)
    idx = add(F.reshape(-1), g.SCALAR, g.UNSIGNED_INT, g.ELEMENT_ARRAY_BUFFER)
    targets = [{"POSITION": add(D[k], g.VEC3, g.FLOAT, g.ARRAY_BUFFER, minmax=True)} for k in range(n)]
    times = (np.arange(n, dtype=np.float32) / np.float32(fps))
    t_in = add(times, g.SCALAR, g.FLOAT, None, minmax=True)
    # The weights at key k are row k of the identity: n x n numbers, all but n of them zero. A sparse
    # accessor with no bufferView (zeros, glTF 2.0 section 3.6.2.3) holds only the n ones and where they
    # go, so that the file grows linearly with the frames (the dense rows were n^2 floats).
    sparse = g.Sparse(count=n, indices=g.AccessorSparseIndices(
        bufferView=view(np.arange(n, dtype=np.uint32) * np.uint32(n + 1), None), componentType=g.UNSIGNED_INT),
        values=g.AccessorSparseValues(bufferView=view(np.ones(n, dtype=np.float32), None)))
    # byteOffset must not be defined without a bufferView
    accessors.append(g.Accessor(componentType=g.FLOAT, count=n * n, type=g.SCALAR, sparse=sparse, byteOffset=None))
    t_out = len(accessors) - 1
    prim = g.Primitive(attributes=attrs, indices=idx, targets=targets, mode=g.TRIANGLES)
    mesh = g.Mesh(name=name, primitives=[prim], weights=[0.0] * n,
                  extras={"targetNames": [f"frame_{k:04d}" for k in range(n)]})
    anim = g.Animation(name="frames",
                       samplers=[g.AnimationSampler(input=t_in, output=t_out, interpolation="LINEAR")],
                       channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))])
    gltf = g.GLTF2(asset=g.Asset(generator="primo", version="2.0"), scene=0, scenes=[g.Scene(nodes=[0])],
                   nodes=[g.Node(mesh=0, name=name)], meshes=[mesh], accessors=accessors, bufferViews=views,
                   buffers=[g.Buffer(byteLength=len(blob))], animations=[anim])
    gltf.set_binary_blob(bytes(blob))
    path = Path(path)
    gltf.save_binary(str(path))
    return path


def read_glb_frames(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read back what :func:`write_glb` wrote: rest (m, 3), triangles (f, 3), frames (n, m, 3)."""
    g = _pygltflib()
    gltf = g.GLTF2().load_binary(str(path))
    blob = gltf.binary_blob()
    sizes = {g.VEC3: 3, g.SCALAR: 1}
    dtypes = {g.FLOAT: "<f4", g.UNSIGNED_INT: "<u4"}

    def get(i: int) -> np.ndarray:
        a = gltf.accessors[i]
        bv = gltf.bufferViews[a.bufferView]
        k = sizes[a.type]
        arr = np.frombuffer(blob, dtype=dtypes[a.componentType], count=a.count * k,
                            offset=bv.byteOffset + (a.byteOffset or 0))
        return arr.reshape(a.count, k) if k > 1 else arr

    prim = gltf.meshes[0].primitives[0]
    V0 = get(prim.attributes.POSITION)
    F = get(prim.indices).reshape(-1, 3)
    frames = np.stack([V0.astype(np.float64) + get(t["POSITION"]) for t in prim.targets]) if prim.targets \
        else np.empty((0,) + V0.shape)
    return V0, F, frames


# ----------------------------------------------------------------------------- the per-frame writer
class Exporter:
    """Writes a run's frames in the chosen formats into ``folder``.

    Parameters
    ----------
    folder : output folder (exists)
    formats : subset of :data:`FORMATS`
    V0, F : rest mesh
    n_frames : frames the run will add (the PC2 header and the preview need it)
    labels : (m,) domain of every vertex, for colours (glTF vertex colours, previews)
    name : base name of the files
    fps : frame rate of glTF / GIF / MP4
    picture : keyword arguments for :func:`primo.render.render_frame_image` (views, up, front, size)
    """

    def __init__(self, folder: Path, formats: list[str], V0: np.ndarray, F: np.ndarray, n_frames: int, *,
                 labels: np.ndarray | None = None, name: str = "animation", fps: float = DEFAULT_FPS,
                 picture: dict | None = None):
        self.folder = Path(folder)
        self.formats = parse_formats(formats)
        self.V0 = np.asarray(V0, dtype=np.float64)
        self.F = np.asarray(F)
        self.n = int(n_frames)
        self.labels = labels
        self.name = name
        self.fps = float(fps)
        self.picture = dict(picture or {})
        self.written: list[Path] = []
        self._count = 0
        self._D = np.empty((self.n, len(V0), 3), np.float32) if "gltf" in self.formats else None
        self._pc2 = None
        if "pc2" in self.formats:
            from primo.run import write_mesh

            write_mesh(self.folder / f"{name}_rest.obj", self.V0, self.F)  # the mesh the cache applies to
            self.written.append(self.folder / f"{name}_rest.obj")
            self._pc2 = open(self.folder / f"{name}.pc2", "wb")
            self._pc2.write(_PC2_HEADER.pack(PC2_MAGIC, 1, len(V0), 0.0, 1.0, self.n))
        if "obj" in self.formats:
            (self.folder / "obj").mkdir(exist_ok=True)
        previews = [f for f in ("gif", "mp4") if f in self.formats]
        step = max(1, -(-self.n // PREVIEW_MAX_FRAMES))
        self._shots = set(range(0, self.n, step)) if previews else set()
        self._images: list[np.ndarray] = []
        # One framing for the whole preview: the rest pose's box, grown by a third each way
        # (a limb may leave the rest box; the frames are not known in advance).
        lo, hi = self.V0.min(axis=0), self.V0.max(axis=0)
        c, e = (lo + hi) / 2, (hi - lo) / 2 * 1.33
        self._box = np.array([[c[0] + sx * e[0], c[1] + sy * e[1], c[2] + sz * e[2]]
                              for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])

    def add(self, f: int, V: np.ndarray) -> None:
        """Take frame ``f`` (frames arrive in order 0, 1, ...)."""
        if f != self._count:
            raise ValueError(f"frames must arrive in order: expected {self._count}, got {f}")
        self._count += 1
        if self._pc2 is not None:
            self._pc2.write(np.ascontiguousarray(V, dtype="<f4").tobytes())
        if self._D is not None:
            self._D[f] = V - self.V0
        if "obj" in self.formats:
            from primo.run import write_mesh

            write_mesh(self.folder / "obj" / f"frame_{f:04d}.obj", V, self.F)
        if f in self._shots:
            from primo.render import render_frame_image

            self._images.append(render_frame_image(V, self.F, labels=self.labels, ghost=self.V0,
                                                   title=f"frame {f}", frame_points=self._box, **self.picture))

    def close(self) -> list[Path]:
        """Finish every file; returns the paths written."""
        if self._count != self.n:
            raise ValueError(f"{self._count} frames added, {self.n} announced")
        if self._pc2 is not None:
            self._pc2.close()
            self.written.append(self.folder / f"{self.name}.pc2")
        if self._D is not None:
            from primo.render import label_colors

            colors = None if self.labels is None else label_colors(self.labels)
            p = self.folder / f"{self.name}.glb"
            write_glb(p, self.V0, self.F, self.V0[None] + self._D.astype(np.float64), fps=self.fps,
                      colors=colors, name=self.name)
            self.written.append(p)
        if "obj" in self.formats:
            self.written.append(self.folder / "obj")
        step = max(1, -(-self.n // PREVIEW_MAX_FRAMES))
        if "gif" in self.formats:
            import imageio.v3 as iio

            p = self.folder / "preview.gif"
            iio.imwrite(p, np.stack(self._images), duration=1000.0 * step / self.fps, loop=0)
            self.written.append(p)
        if "mp4" in self.formats:
            p = self.folder / "preview.mp4"
            write_mp4(p, self._images, fps=self.fps / step)
            self.written.append(p)
        return self.written


def write_mp4(path: Path, images: list[np.ndarray], fps: float) -> Path:
    """H.264 MP4 through imageio-ffmpeg (its wheel ships an ffmpeg binary)."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise InputError("--export mp4 needs imageio-ffmpeg: pip install imageio-ffmpeg") from None
    import imageio.v2 as iio2

    # H.264 with yuv420p wants even sizes.
    h, w = images[0].shape[:2]
    frames = [im[: h - h % 2, : w - w % 2] for im in images]
    with iio2.get_writer(str(path), fps=max(fps, 1.0), codec="libx264", pixelformat="yuv420p",
                         macro_block_size=1, ffmpeg_log_level="error") as wr:
        for im in frames:
            wr.append_data(im)
    return path
