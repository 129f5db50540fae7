"""Reading and checking models: meshes (OBJ, PLY, OFF), skeletons (TGF), weights (DMAT).

Every reader validates what it read and raises :class:`primo.errors.InputError`
with a one-line message that names the file and what is wrong. The checks are
also public (``check_mesh``, ``check_skeleton``, ``check_weights``) so that
arrays built in memory get the same scrutiny as files.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from embedding._validate import as_mesh
from embedding.surface import edge_use_counts, signed_volume
from primo.errors import InputError
from primo.limits import (MAX_BONES, MAX_COORDINATE, MAX_DMAT_ENTRIES, MAX_FILE_BYTES, MAX_VERTICES, MIN_EXTENT,
                          MIN_RELATIVE_EXTENT)
from primo.models.model import Model

MESH_SUFFIXES = (".obj", ".ply", ".off")
Defects = Literal["refuse", "clean"]


@dataclass
class MeshReport:
    """What :func:`check_mesh` found and, with ``defects="clean"``, removed."""

    n_vertices_in: int
    n_faces_in: int
    unreferenced: int = 0
    duplicate_vertices: int = 0
    degenerate_faces: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def cleaned(self) -> bool:
        return bool(self.unreferenced or self.duplicate_vertices or self.degenerate_faces)


# --------------------------------------------------------------------------- files


@contextlib.contextmanager
def compiled_stderr():
    """Capture what compiled libraries write to file descriptor 2 while the block runs.

    libigl and open3d print their own diagnostics straight to the C stderr,
    without a newline, in front of primo's one-line error (or echo a binary
    file's bytes). Inside this block they go to a temporary file instead; the
    yielded list receives the captured text (stripped, at most 300
    characters, non-printable bytes dropped) when the block ends.
    """
    captured: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable fd 2 (e.g. closed): nothing to capture
        yield captured
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            raw = tmp.read(4096).decode("utf-8", "replace")
            text = " ".join("".join(ch for ch in raw if ch.isprintable() or ch in " \t\n").split())
            captured.append(text[:300])


def _check_file(path: Path, what: str) -> int:
    """Refuse a missing, unreadable, non-regular or oversized file; return its size."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a regular file")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise InputError(f"{path}: {size / 1024**2:.0f} MB is too large for a {what} (at most {MAX_FILE_BYTES / 1024**2:.0f} MB)")
    if not os.access(path, os.R_OK):
        raise InputError(f"{path}: permission denied")
    return size


def _read_bytes(path: Path, what: str) -> bytes:
    _check_file(path, what)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None


def _read_text(path: Path, what: str) -> str:
    """The file as text (UTF-8, else Latin-1: only ASCII tokens matter); NUL bytes mean binary data."""
    data = _read_bytes(path, what)
    nul = data.find(b"\0")
    if nul >= 0:
        raise InputError(f"{path}: not a text {what} (binary data at byte {nul})")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")  # e.g. an accented comment from an old exporter


# --------------------------------------------------------------------------- meshes


def _at(path: Path, where: str) -> str:
    """``file:line:`` for ``where = "line N"``, else ``file: where:``."""
    return f"{path}:{where[5:]}:" if where.startswith("line ") else f"{path}: {where}:"


def _float(tok: str, path: Path, where: str) -> float:
    try:
        return float(tok)
    except ValueError:
        raise InputError(f"{_at(path, where)} {tok[:30]!r} is not a number") from None


def _int(tok: str, path: Path, where: str) -> int:
    try:
        return int(tok)
    except ValueError:
        raise InputError(f"{_at(path, where)} {tok[:30]!r} is not an integer") from None


def _read_obj_fast(lines: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """The common OBJ (``v x y z`` and ``f i j k`` lines, nothing odd) parsed by numpy; None otherwise."""
    v = [ln[2:] for ln in lines if ln.startswith("v ")]
    f = [ln[2:] for ln in lines if ln.startswith("f ")]
    for ln in lines:
        if ln.startswith(("v ", "f ")):
            continue
        head = ln.split(maxsplit=1)[0] if ln.strip() else ""
        if head and not head.startswith("#") and not (head.isascii() and head.isidentifier()):
            return None
    try:
        V = np.array(" ".join(v).split(), dtype=np.float64)
        ftext = " ".join(f)
        if "/" in ftext or "-" in ftext:
            return None
        F = np.array(ftext.split(), dtype=np.int64)
    except ValueError:
        return None
    if V.size != 3 * len(v) or F.size != 3 * len(f) or (F == 0).any():
        return None
    return V.reshape(-1, 3), F.reshape(-1, 3) - 1


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    text = _read_text(path, "OBJ file")
    fast = _read_obj_fast(text.splitlines())
    if fast is not None:
        return fast
    # The careful reader: one line at a time, saying which line is wrong.
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        head = tokens[0]
        if head == "v":
            if len(tokens) < 4:
                raise InputError(f"{path}:{lineno}: vertex line needs x y z, got {line.strip()[:40]!r}")
            verts.append([_float(t, path, f"line {lineno}") for t in tokens[1:4]])
        elif head == "f":
            if len(tokens) < 4:
                raise InputError(f"{path}:{lineno}: face line needs three vertices, got {line.strip()[:40]!r}")
            if len(tokens) > 4:
                raise InputError(f"{path}:{lineno}: not a triangle mesh (a face with {len(tokens) - 1} vertices)")
            idx = []
            for t in tokens[1:]:
                i = _int(t.split("/", 1)[0], path, f"line {lineno}")
                if i == 0:
                    raise InputError(f"{path}:{lineno}: vertex index 0 (OBJ indices start at 1)")
                # Negative indices count back from the last vertex read so far.
                idx.append(i - 1 if i > 0 else len(verts) + i)
            faces.append(idx)
        elif head.isascii() and head.isidentifier():
            continue  # vn, vt, g, o, s, usemtl, mtllib, l, ...: nothing a surface needs
        else:
            raise InputError(f"{path}:{lineno}: not an OBJ statement: {line.strip()[:40]!r}")
    return _arrays(verts, faces)


def _arrays(verts, faces) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    return V, F


def _read_off(path: Path) -> tuple[np.ndarray, np.ndarray]:
    text = _read_text(path, "OFF file")
    lines = [(n, ln.split("#", 1)[0].split()) for n, ln in enumerate(text.splitlines(), start=1)]
    lines = [(n, t) for n, t in lines if t]
    if not lines or not lines[0][1][0].upper().endswith("OFF"):
        raise InputError(f"{path}: not an OFF file (the first line must be 'OFF')")
    header = lines[0][1]
    if header[0].upper() not in ("OFF", "COFF", "NOFF", "CNOFF"):
        raise InputError(f"{path}: unsupported OFF variant {header[0][:20]!r}")
    rest = lines[1:]
    counts = header[1:]
    if not counts:
        if not rest:
            raise InputError(f"{path}: no vertex and face counts after 'OFF'")
        counts = rest[0][1]
        rest = rest[1:]
    if len(counts) < 2:
        raise InputError(f"{path}: the counts line must be 'vertices faces edges'")
    nv, nf = (_int(t, path, "counts line") for t in counts[:2])
    if nv < 0 or nf < 0:
        raise InputError(f"{path}: negative counts ({nv} vertices, {nf} faces)")
    if nv + nf > len(rest):
        raise InputError(f"{path}: the header says {nv} vertices and {nf} faces but the file has "
                         f"only {len(rest)} data lines (truncated?)")
    if nv + nf < len(rest):
        n, _ = rest[nv + nf]
        raise InputError(f"{path}:{n}: {len(rest) - nv - nf} lines after the {nv} vertices and {nf} faces "
                         f"the header announces (wrong counts?)")
    verts = []
    for n, t in rest[:nv]:
        if len(t) < 3:
            raise InputError(f"{path}:{n}: vertex line needs x y z")
        verts.append([_float(x, path, f"line {n}") for x in t[:3]])
    faces = []
    for n, t in rest[nv:]:
        k = _int(t[0], path, f"line {n}")
        if k != 3:
            raise InputError(f"{path}:{n}: not a triangle mesh (a face with {k} vertices)")
        if len(t) < 4:
            raise InputError(f"{path}:{n}: face line needs 3 vertex indices")
        faces.append([_int(x, path, f"line {n}") for x in t[1:4]])
    return _arrays(verts, faces)


_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """An ASCII or binary PLY with a vertex element (x, y, z) and triangle faces.

    Every count in the header is checked against the file before any array is
    allocated: a header that promises more (or fewer) elements than the file
    holds is an error, as are trailing bytes.
    """
    data = _read_bytes(path, "PLY file")
    end = data.find(b"end_header", 0, 1 << 16)
    if not data.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header in the first 64 KB)")
    nl = data.find(b"\n", end)
    body_at = len(data) if nl < 0 else nl + 1
    try:
        header = data[:end].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path}: PLY header is not ASCII text") from None
    fmt = None
    elements: list[dict] = []
    for n, line in enumerate(header[1:], start=2):
        t = line.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        if t[0] == "format" and len(t) >= 2:
            fmt = t[1]
        elif t[0] == "element" and len(t) == 3:
            count = _int(t[2], path, f"header line {n}")
            if count < 0:
                raise InputError(f"{path}: header line {n}: negative element count {count}")
            elements.append({"name": t[1], "count": count, "props": []})
        elif t[0] == "property" and elements and len(t) == 3 and t[1] in _PLY_TYPES:
            elements[-1]["props"].append((t[2], _PLY_TYPES[t[1]], None))
        elif (t[0] == "property" and elements and len(t) == 5 and t[1] == "list"
              and t[2] in _PLY_TYPES and t[3] in _PLY_TYPES):
            elements[-1]["props"].append((t[4], _PLY_TYPES[t[3]], _PLY_TYPES[t[2]]))
        else:
            raise InputError(f"{path}: header line {n}: cannot read {line.strip()[:40]!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unknown PLY format {fmt!r} (ascii, binary_little_endian or binary_big_endian)")
    names = [e["name"] for e in elements]
    if "vertex" not in names or "face" not in names:
        raise InputError(f"{path}: a PLY mesh needs 'vertex' and 'face' elements, found {', '.join(names) or 'none'}")
    vert = elements[names.index("vertex")]
    pn = [p[0] for p in vert["props"]]
    if not {"x", "y", "z"} <= set(pn) or any(vert["props"][pn.index(c)][2] for c in "xyz"):
        raise InputError(f"{path}: the vertex element has no x, y, z properties")
    face = elements[names.index("face")]
    lists = [p for p in face["props"] if p[2] is not None and p[0] in ("vertex_indices", "vertex_index")]
    if not lists:
        raise InputError(f"{path}: the face element has no vertex_indices list")
    body = data[body_at:]
    if fmt == "ascii":
        return _read_ply_ascii(path, body, elements)
    return _read_ply_binary(path, body, elements, "<" if fmt == "binary_little_endian" else ">")


def _read_ply_ascii(path: Path, body: bytes, elements: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    try:
        lines = [ln.split() for ln in body.decode("ascii").splitlines()]
    except UnicodeDecodeError:
        raise InputError(f"{path}: ASCII PLY holds non-ASCII bytes") from None
    lines = [t for t in lines if t]
    total = sum(e["count"] for e in elements)
    if total != len(lines):
        detail = ", ".join(f"{e['count']} {e['name']}" for e in elements)
        raise InputError(f"{path}: the header announces {detail} ({total} lines) but the file has "
                         f"{len(lines)} data lines ({'truncated?' if total > len(lines) else 'wrong counts?'})")
    V = F = None
    at = 0
    for e in elements:
        rows = lines[at: at + e["count"]]
        if e["name"] == "vertex":
            cols = [p[0] for p in e["props"]]
            if any(p[2] is not None for p in e["props"]):
                raise InputError(f"{path}: list properties on vertices are not supported")
            ix = [cols.index(c) for c in "xyz"]
            bad = next((k for k, r in enumerate(rows) if len(r) != len(cols)), None)
            if bad is not None:
                raise InputError(f"{path}: vertex {bad} has {len(rows[bad])} values, the header declares {len(cols)}")
            try:
                V = np.asarray([[float(r[i]) for i in ix] for r in rows], dtype=np.float64).reshape(-1, 3)
            except ValueError:
                raise InputError(f"{path}: a vertex coordinate is not a number") from None
        elif e["name"] == "face":
            if [p[2] is not None for p in e["props"]] != [True]:
                raise InputError(f"{path}: faces with properties other than one index list are not supported")
            faces = []
            for k, r in enumerate(rows):
                try:
                    cnt = int(r[0])
                    idx = [int(x) for x in r[1:]]
                except ValueError:
                    raise InputError(f"{path}: face {k}: indices are not integers") from None
                if cnt != 3:
                    raise InputError(f"{path}: not a triangle mesh (face {k} has {cnt} vertices)")
                if len(idx) != 3:
                    raise InputError(f"{path}: face {k} announces 3 indices but has {len(idx)}")
                faces.append(idx)
            F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        at += e["count"]
    return V, F


def _read_ply_binary(path: Path, body: bytes, elements: list[dict], order: str) -> tuple[np.ndarray, np.ndarray]:
    V = F = None
    at = 0
    for e in elements:
        props = e["props"]
        if e["name"] == "face":
            if len(props) != 1 or props[0][2] is None:
                raise InputError(f"{path}: faces with properties other than one index list are not supported")
            # Triangles only: every record is (count=3, i, j, k).
            dt = np.dtype([("n", order + props[0][2]), ("i", order + props[0][1], 3)])
        else:
            if any(p[2] is not None for p in props):
                raise InputError(f"{path}: list properties on element {e['name']!r} are not supported")
            dt = np.dtype([(f"p{k}", order + p[1]) for k, p in enumerate(props)])
        need = dt.itemsize * e["count"]
        if at + need > len(body):
            raise InputError(f"{path}: the header announces {e['count']} {e['name']} elements "
                             f"({need} bytes) but only {max(len(body) - at, 0)} bytes remain (truncated or wrong count)")
        rec = np.frombuffer(body, dtype=dt, count=e["count"], offset=at)
        if e["name"] == "face":
            bad = np.flatnonzero(rec["n"] != 3)
            if bad.size:
                raise InputError(f"{path}: not a triangle mesh (face {int(bad[0])} has {int(rec['n'][bad[0]])} vertices)")
            F = rec["i"].astype(np.int64)
        elif e["name"] == "vertex":
            cols = [p[0] for p in props]
            V = np.stack([rec[f"p{cols.index(c)}"].astype(np.float64) for c in "xyz"], axis=1)
        at += need
    if at != len(body):
        raise InputError(f"{path}: {len(body) - at} bytes after the elements the header announces (wrong counts?)")
    return V, F


_READERS = {".obj": _read_obj, ".off": _read_off, ".ply": _read_ply}


def read_mesh(
    path: str | os.PathLike,
    *,
    defects: Defects = "refuse",
    require_closed: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh from an OBJ, PLY or OFF file and check it.

    The readers are primo's own (no compiled code sees the file): they keep
    the file's vertex order, refuse polygons instead of triangulating them,
    and check every count a header announces against what the file holds.

    Parameters
    ----------
    path : path-like
        The mesh file.
    defects : {"refuse", "clean"}
        What to do with unreferenced vertices, duplicate vertices and
        degenerate triangles: refuse the file (default) or remove them.
    require_closed : bool
        Refuse meshes that are not closed 2-manifolds (the voxel cage needs an
        inside).

    Returns
    -------
    V : (m, 3) float64
    F : (f, 3) int64

    Raises
    ------
    InputError
        Naming the file and what is wrong with it.
    """
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(
            f"{path}: unknown mesh format {path.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}"
        )
    V, F = _READERS[path.suffix.lower()](path)
    V, F, _ = check_mesh(V, F, name=str(path), defects=defects, require_closed=require_closed)
    return V, F


def check_mesh(
    V: np.ndarray,
    F: np.ndarray,
    *,
    name: str = "mesh",
    defects: Defects = "refuse",
    require_closed: bool = True,
) -> tuple[np.ndarray, np.ndarray, MeshReport]:
    """Validate a triangle mesh; optionally clean its defects.

    Parameters
    ----------
    V : (m, 3) array_like
    F : (f, 3) array_like of int
    name : str
        What to call the mesh in messages (usually its file).
    defects : {"refuse", "clean"}
        Unreferenced vertices, duplicate vertices and degenerate triangles are
        refused, or removed and reported.
    require_closed : bool
        Require a closed, edge- and vertex-manifold, consistently oriented surface.

    Returns
    -------
    V : (m', 3) float64
    F : (f', 3) int64
    report : MeshReport
    """
    if defects not in ("refuse", "clean"):
        raise InputError(f"{name}: defects must be 'refuse' or 'clean', not {defects!r}")
    V, F = np.asarray(V), np.asarray(F)
    nv, nf = (X.shape[0] if X.ndim else 0 for X in (V, F))
    if nv > MAX_VERTICES or nf > 2 * MAX_VERTICES + 4:  # before any pass over the arrays
        raise InputError(f"{name}: {nv} vertices and {nf} triangles; primo handles at most {MAX_VERTICES} "
                         f"vertices (decimate the mesh)")
    try:
        V, F = as_mesh(V, F, name=name)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    big = np.abs(V).max(axis=1) > MAX_COORDINATE
    if big.any():
        k = int(np.flatnonzero(big)[0])
        raise InputError(
            f"{name}: {int(big.sum())} vertices have coordinates beyond +-{MAX_COORDINATE:g} (first: vertex {k}, "
            f"{np.abs(V[k]).max():.3g}); rescale the model"
        )
    size = float(np.abs(V).max())
    extent = float(np.linalg.norm(np.ptp(V, axis=0)))
    if extent < MIN_EXTENT or extent <= MIN_RELATIVE_EXTENT * size:
        raise InputError(f"{name}: the vertices span only {extent:.3g} (at coordinates up to {size:.3g}); "
                         f"a model must span at least {MIN_EXTENT:g} and a billionth of its coordinates; rescale it")
    report = MeshReport(n_vertices_in=len(V), n_faces_in=len(F))

    # Degenerate triangles: a repeated index or zero area.
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    scale = max(float(np.ptp(V, axis=0).max()), 1e-300)
    degenerate = repeated | (area2 <= 1e-14 * scale * scale)
    # Duplicate vertices: identical coordinates.
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    n_dup = len(V) - len(first)
    referenced = np.zeros(len(V), dtype=bool)
    referenced[F.ravel()] = True
    n_unref = int((~referenced).sum())

    problems = []
    if n_unref:
        problems.append(f"{n_unref} unreferenced vertices (first: vertex {int(np.flatnonzero(~referenced)[0])})")
    if n_dup:
        problems.append(f"{n_dup} duplicate vertices")
    if degenerate.any():
        problems.append(f"{int(degenerate.sum())} degenerate triangles (first: triangle {int(np.flatnonzero(degenerate)[0])})")
    if problems and defects == "refuse":
        raise InputError(f"{name}: {'; '.join(problems)}; repair the mesh (e.g. merge vertices, remove "
                         f"degenerate and unused elements in MeshLab)")
    if problems:
        # Merge duplicates onto their first copy, drop degenerate faces, then
        # drop whatever is no longer referenced.
        if n_dup:
            keep_of_class = first[inverse]  # each vertex -> index of its first copy
            F = keep_of_class[F]
            report.duplicate_vertices = n_dup
        rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
        area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        dead = rep | (area2 <= 1e-14 * scale * scale)
        report.degenerate_faces = int(dead.sum())
        F = F[~dead]
        if len(F) == 0:
            raise InputError(f"{name}: empty mesh after removing degenerate triangles")
        used = np.zeros(len(V), dtype=bool)
        used[F.ravel()] = True
        report.unreferenced = int((~used).sum()) - report.duplicate_vertices
        remap = np.cumsum(used) - 1
        V = V[used]
        F = remap[F]
        report.notes = problems
    if require_closed:
        _check_closed_manifold(V, F, name)
        if signed_volume(V, F) < 0:
            # Consistently oriented but inside out: every later stage (inside
            # tests, culling, normals) assumes outward normals.
            F = F[:, ::-1]
            report.notes.append("inside out: triangles flipped to face outward")
    return np.ascontiguousarray(V), np.ascontiguousarray(F), report


def _check_closed_manifold(V: np.ndarray, F: np.ndarray, name: str) -> None:
    E, count, balance = edge_use_counts(F, len(V))
    if (count == 1).any():
        n = int((count == 1).sum())
        e = E[np.flatnonzero(count == 1)[0]]
        raise InputError(f"{name}: not closed ({n} boundary edges, first between vertices {e[0]} and {e[1]})")
    if (count > 2).any():
        n = int((count > 2).sum())
        e = E[np.flatnonzero(count > 2)[0]]
        raise InputError(f"{name}: not manifold ({n} edges shared by more than two triangles, first {e[0]}-{e[1]})")
    if (balance != 0).any():
        n = int((balance != 0).sum())
        raise InputError(f"{name}: inconsistently oriented triangles ({n} edges used twice in the same direction)")
    # Vertex manifoldness: the triangles around each vertex form one fan.
    # On a closed edge-manifold mesh that holds iff, per vertex, the count of
    # incident triangles equals the size of the fan reachable by walking across
    # shared edges; libigl checks exactly that.
    import igl  # libigl: heavy, loaded on first use

    with compiled_stderr():
        ok = igl.is_vertex_manifold(F)
    ok = np.asarray(ok[0] if isinstance(ok, tuple) else ok).reshape(-1)
    if ok.size and not ok.all():
        bad = np.flatnonzero(~ok.astype(bool))
        raise InputError(f"{name}: not manifold at {len(bad)} vertices (first: vertex {int(bad[0])})")


# --------------------------------------------------------------------------- skeletons


def read_tgf(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a skeleton in libigl's TGF format.

    One line per joint (``index x y z ...``), a line ``#``, then one line per
    bone (``parent child ...``, 1-based joint indices); the bone order in the
    file is the weight column order. libigl's Python bindings no longer
    expose ``readTGF``, hence this reader.

    Returns
    -------
    C : (j, 3) float64
        Joint positions.
    BE : (b, 2) int64
        Bones as 0-based (parent, child) joint indices.
    """
    path = Path(path)
    text = _read_text(path, "TGF skeleton")
    joints, bones = [], []
    section = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            section += 1
            continue
        tokens = line.split()
        try:
            if section == 0:
                if len(tokens) < 4:
                    raise ValueError
                joints.append([float(t) for t in tokens[1:4]])
            elif section == 1:
                if len(tokens) < 2:
                    raise ValueError
                bones.append((int(tokens[0]), int(tokens[1]), lineno))
        except ValueError:
            raise InputError(f"{path}:{lineno}: cannot read {'joint' if section == 0 else 'bone'} line {line[:40]!r}") from None
        if len(joints) > MAX_BONES + 1 or len(bones) > MAX_BONES:
            raise InputError(f"{path}:{lineno}: more than {MAX_BONES} bones; primo's skeletons are limited to {MAX_BONES}")
    if not joints:
        raise InputError(f"{path}: no joints")
    if not bones:
        raise InputError(f"{path}: no bones (expected a '#' line, then 'parent child' lines)")
    C = np.asarray(joints, dtype=np.float64)
    for a, b, lineno in bones:
        for j in (a, b):
            if not 1 <= j <= len(C):
                raise InputError(f"{path}:{lineno}: bone refers to joint {j}, which does not exist (joints are 1..{len(C)})")
    BE = np.asarray([(a - 1, b - 1) for a, b, _ in bones], dtype=np.int64)
    check_skeleton(C, BE, name=str(path))
    return C, BE


def check_skeleton(C: np.ndarray, BE: np.ndarray, *, name: str = "skeleton") -> None:
    """Validate joints ``C`` (j, 3) and bones ``BE`` (b, 2) of 0-based joint indices.

    A skeleton is a forest of bones: every bone has length, no two bones join
    the same joints, no joint is the child of two bones, and following parents
    never returns to where it started. Messages name bones as ``bone k``
    (0-based, the weight column) with their joints 1-based as in TGF files.
    """
    C = np.asarray(C)
    BE = np.asarray(BE)
    if C.ndim != 2 or C.shape[1] != 3 or len(C) == 0:
        raise InputError(f"{name}: joints must have shape (j, 3), got {C.shape}")
    if not np.issubdtype(C.dtype, np.number) or not np.isfinite(C).all():
        raise InputError(f"{name}: joint positions contain NaN or infinity")
    C = C.astype(np.float64)
    if np.abs(C).max() > MAX_COORDINATE:
        raise InputError(f"{name}: joint coordinates beyond +-{MAX_COORDINATE:g}")
    if BE.ndim != 2 or BE.shape[1] != 2 or len(BE) == 0:
        raise InputError(f"{name}: bones must have shape (b, 2), got {BE.shape}")
    if len(BE) > MAX_BONES:
        raise InputError(f"{name}: {len(BE)} bones; primo's skeletons are limited to {MAX_BONES}")
    if BE.min() < 0 or BE.max() >= len(C):
        k = int(np.flatnonzero((BE < 0).any(1) | (BE >= len(C)).any(1))[0])
        raise InputError(f"{name}: bone {k} refers to joint {tuple(int(x) for x in BE[k])}, which does not exist ({len(C)} joints)")
    same = BE[:, 0] == BE[:, 1]
    if same.any():
        raise InputError(f"{name}: bone {int(np.flatnonzero(same)[0])} joins a joint to itself")
    length = np.linalg.norm(C[BE[:, 1]] - C[BE[:, 0]], axis=1)
    extent = max(float(np.linalg.norm(np.ptp(C, axis=0))), float(np.abs(C).max()) * 1e-9, 1e-300)
    short = length <= 1e-9 * extent
    if short.any():
        k = int(np.flatnonzero(short)[0])
        raise InputError(f"{name}: bone {k} has zero length (joints {BE[k, 0] + 1} and {BE[k, 1] + 1} "
                         f"are at the same place)")
    key = np.sort(BE, axis=1)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        pair = key[first[np.flatnonzero(counts > 1)[0]]]
        dup = np.flatnonzero((key == pair).all(axis=1))
        raise InputError(f"{name}: bones {int(dup[0])} and {int(dup[1])} both join joints {pair[0] + 1} and {pair[1] + 1}")
    children = np.bincount(BE[:, 1], minlength=len(C))
    if (children > 1).any():
        j = int(np.flatnonzero(children > 1)[0])
        two = np.flatnonzero(BE[:, 1] == j)[:2]
        raise InputError(f"{name}: joint {j + 1} is the child of bones {int(two[0])} and {int(two[1])}; "
                         f"a skeleton must be a tree (each joint has at most one parent)")
    # One parent per joint: a cycle is a walk up the parents that never ends.
    parent = -np.ones(len(C), dtype=np.int64)
    parent[BE[:, 1]] = BE[:, 0]
    j = parent.copy()
    for _ in range(len(C)):
        j = np.where(j >= 0, parent[np.maximum(j, 0)], -1)
    cyc = np.flatnonzero(j >= 0)
    if cyc.size:
        joint = int(j[cyc[0]])  # after len(C) steps up, the walk is on the cycle itself
        k = int(np.flatnonzero(BE[:, 1] == joint)[0])
        raise InputError(f"{name}: the bones form a cycle (through bone {k}, joints {BE[k, 0] + 1}-{BE[k, 1] + 1}); "
                         f"a skeleton must be a tree")


# --------------------------------------------------------------------------- weights


def read_dmat(path: str | os.PathLike) -> np.ndarray:
    """Read a libigl DMAT matrix (ASCII or binary) as a float64 array (rows, cols).

    The one DMAT reader of every route (weights, animations). ASCII files are
    ``cols rows`` then the values column by column; binary ones are a line
    ``0 0``, a line ``cols rows`` and the float64 values. The file must hold
    exactly what its header announces: a truncated file, a header alone or
    trailing bytes are refused.
    """
    path = Path(path)
    data = _read_bytes(path, "DMAT file")
    cols, rows, rest = _dmat_header(data, path, "not a DMAT file (the first line must be 'cols rows')")
    if cols == 0 and rows == 0 and rest.strip():
        cols, rows, body = _dmat_header(rest, path, "binary DMAT: the second line must be 'cols rows'")
        _dmat_size(path, cols, rows)
        if len(body) != 8 * cols * rows:
            raise InputError(f"{path}: binary DMAT of {rows} x {cols} needs {8 * cols * rows} bytes of values, "
                             f"the file holds {len(body)} ({'truncated' if len(body) < 8 * cols * rows else 'trailing bytes'})")
        M = np.frombuffer(body, dtype="<f8").astype(np.float64)
    else:
        _dmat_size(path, cols, rows)
        if 2 * cols * rows > len(rest) + 1:
            raise InputError(f"{path}: DMAT header announces {rows} x {cols} values but the file holds "
                             f"only {len(rest)} bytes after it (truncated?)")
        tokens = rest.split()
        if len(tokens) != cols * rows:
            raise InputError(f"{path}: DMAT header announces {rows} x {cols} = {cols * rows} values, the file holds "
                             f"{len(tokens)} ({'truncated?' if len(tokens) < cols * rows else 'trailing values'})")
        try:
            M = np.array(tokens, dtype=np.float64)
        except ValueError:
            bad = next(t for t in tokens if not _is_float(t))
            raise InputError(f"{path}: DMAT value {bad[:30].decode('latin-1')!r} is not a number") from None
    return M.reshape(cols, rows).T.copy()


def _dmat_header(data: bytes, path: Path, problem: str) -> tuple[int, int, bytes]:
    """The ``cols rows`` line at the start of ``data``, and the bytes after it; else ``path: problem``."""
    nl = data.find(b"\n")
    tokens = (data if nl < 0 else data[:nl]).split()
    if len(tokens) != 2 or not all(t.isdigit() for t in tokens):
        raise InputError(f"{path}: {problem}")
    return int(tokens[0]), int(tokens[1]), b"" if nl < 0 else data[nl + 1:]


def _dmat_size(path: Path, cols: int, rows: int) -> None:
    if cols * rows > MAX_DMAT_ENTRIES:
        raise InputError(f"{path}: DMAT header announces {rows} x {cols} values, more than the "
                         f"{MAX_DMAT_ENTRIES:.0e} primo reads")


def _is_float(t: bytes) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def check_weights(
    W: np.ndarray,
    n_vertices: int,
    n_bones: int | None = None,
    *,
    name: str = "weights",
    negative_tol: float = 1e-6,
    sum_tol: float = 1e-6,
    normalise: bool = False,
) -> np.ndarray:
    """Validate skinning weights and return them as float64 (m, b).

    Parameters
    ----------
    W : (m, b) array_like
        One row per vertex, one column per bone.
    n_vertices : int
        The mesh's vertex count m.
    n_bones : int, optional
        The skeleton's bone count b.
    negative_tol : float
        Weights down to ``-negative_tol`` are solver noise and are clamped to 0;
        anything more negative is refused.
    sum_tol : float
        Largest accepted ``|sum(row) - 1|``.
    normalise : bool
        Rescale rows to sum to 1 instead of refusing them.
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2:
        raise InputError(f"{name}: weights must be a matrix, got shape {W.shape}")
    if W.shape[0] != n_vertices:
        hint = " (transposed?)" if W.shape[1] == n_vertices else ""
        raise InputError(f"{name}: {W.shape[0]} rows for a mesh of {n_vertices} vertices{hint}")
    if n_bones is not None and W.shape[1] != n_bones:
        raise InputError(f"{name}: {W.shape[1]} columns for a skeleton of {n_bones} bones")
    if not np.isfinite(W).all():
        raise InputError(f"{name}: NaN or infinite weights (first at row {int(np.flatnonzero(~np.isfinite(W).all(1))[0])})")
    low = W.min(axis=1)
    if (low < -negative_tol).any():
        r = int(np.argmin(low))
        raise InputError(f"{name}: negative weight {low[r]:.3g} at row {r} (tolerance {negative_tol:g})")
    W = np.maximum(W, 0.0)
    s = W.sum(axis=1)
    if (s <= 0).any():
        raise InputError(f"{name}: row {int(np.flatnonzero(s <= 0)[0])} has no weight on any bone")
    off = np.abs(s - 1.0)
    if normalise:
        W = W / s[:, None]
    elif (off > sum_tol).any():
        r = int(np.argmax(off))
        raise InputError(f"{name}: row {r} sums to {s[r]:.6g}, not 1 (tolerance {sum_tol:g}); fix the file, or rescale "
                         f"the rows with --normalise-weights (a scene: [model] normalise_weights = true)")
    return W


def read_model(
    mesh: str | os.PathLike,
    skeleton: str | os.PathLike | None = None,
    weights: str | os.PathLike | None = None,
    *,
    defects: Defects = "refuse",
    normalise_weights: bool = False,
    weight_rows: slice | None = None,
) -> Model:
    """Read a mesh with an optional TGF skeleton and DMAT weights into a :class:`Model`.

    ``weight_rows`` selects rows of the weight file, for files that also carry
    interior (tetrahedral) vertices after the surface ones.
    """
    V, F = read_mesh(mesh, defects=defects)
    model = Model(V=V, F=F, name=Path(mesh).stem, source=str(mesh))
    if skeleton is not None:
        model.C, model.BE = read_tgf(skeleton)
        model.bone_names = [f"bone{k}" for k in range(len(model.BE))]
    if weights is not None:
        if defects == "clean":
            # Cleaning renumbers vertices; weight rows would no longer match.
            raise InputError(f"{weights}: weights cannot be matched to a cleaned mesh; fix {mesh} instead")
        W = read_dmat(weights)
        if weight_rows is not None:
            W = W[weight_rows]
        model.W = check_weights(
            W, len(V), model.n_bones if skeleton is not None else None,
            name=str(weights), normalise=normalise_weights,
        )
    return model
