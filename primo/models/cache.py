"""An on-disk cache of built models, so that a built-in character is built once per code version
(and of other arrays as costly to recompute, e.g. the RBF centres a scene samples on its surface).

An entry is one file ``<cache folder>/models/<key>.npz`` (``cages/`` for cages) whose first line is the SHA-256
of the rest (an uncompressed ``.npz`` of the model's arrays and a JSON
record). The key hashes the model's parameters, the source of the code that
builds it (every ``primo/models/*.py`` and ``primo/data.py``), the versions
of the libraries whose output it depends on, and the contents of any input
file. Entries are written atomically (temporary file, then rename); an entry
that does not match its checksum or does not parse is rebuilt, never used.

The folder is ``$PRIMO_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/primo``,
else ``~/.cache/primo``; ``PRIMO_CACHE=0`` turns the cache off.
"""
from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import re
import stat
import sys
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from primo.models.model import Model
from primo.output import atomic_write_bytes

_PRIMO = Path(__file__).resolve().parents[1]
#: Libraries whose results end up in a built model (marching cubes, remeshing
#: and decimation, bone heat's Laplacian and ray casts).
_LIBRARIES = ("numpy", "scipy", "scikit-image", "pymeshlab", "libigl", "open3d")
_FORMAT = 1
_ARRAYS = ("V", "F", "C", "BE", "W")
#: Entries kept in the folder; the least recently used beyond this are deleted
#: when a new one is written (every edit of the model code makes new keys).
MAX_ENTRIES = 32


def cache_dir() -> Path | None:
    """The cache folder (not created here), or ``None`` when ``PRIMO_CACHE=0`` or there is no home folder."""
    if os.environ.get("PRIMO_CACHE", "1").strip().lower() in ("0", "off", "no", "false"):
        return None
    env = os.environ.get("PRIMO_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg and Path(xdg).is_absolute():  # the XDG spec: a relative path is ignored
        return Path(xdg) / "primo"
    try:
        return Path.home() / ".cache" / "primo"
    except (RuntimeError, KeyError):  # no home folder to be found: no cache rather than a failure
        return None


@functools.lru_cache(maxsize=None)
def code_version(extra: tuple[str, ...] = ()) -> str:
    """SHA-256 of the model-building source files (and the ``extra`` ones, paths relative to the
    repository's root) and the versions of the libraries they call."""
    h = hashlib.sha256(f"format {_FORMAT}\n".encode())
    for p in sorted((_PRIMO / "models").glob("*.py")) + [_PRIMO / "data.py"] + [_PRIMO.parent / e for e in extra]:
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    for lib in _LIBRARIES:
        try:
            v = version(lib)
        except PackageNotFoundError:
            v = "absent"
        h.update(f"{lib}={v}\n".encode())
    h.update(sys.version.split()[0].encode())
    return h.hexdigest()


def file_digest(path: Path | None) -> str:
    """SHA-256 of a file's contents (``"absent"`` for ``None``), for keys of models read from files."""
    if path is None:
        return "absent"
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def array_digest(*arrays: np.ndarray) -> str:
    """SHA-256 of arrays' dtypes, shapes and bytes, for keys of results computed from them."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())
    return h.hexdigest()


def entry_key(kind: str, params: dict, extra: tuple[str, ...] = ()) -> str:
    """The file name stem of the entry for ``kind`` built with ``params`` by today's code."""
    text = json.dumps({"kind": kind, "params": params, "code": code_version(extra)}, sort_keys=True)
    return f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:32]}"


def _encode_arrays(arrays: dict, record: dict) -> bytes:
    buf = io.BytesIO()
    record = dict(record, arrays=sorted(arrays))
    np.savez(buf, record=np.frombuffer(json.dumps(record).encode(), dtype=np.uint8), **arrays)
    body = buf.getvalue()
    return hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def _decode_arrays(data: bytes, key: str) -> tuple[dict, dict]:
    """The arrays and record in an entry's bytes; ``ValueError`` for anything not exactly as written."""
    digest, sep, body = data.partition(b"\n")
    if not sep or hashlib.sha256(body).hexdigest().encode() != digest:
        raise ValueError("checksum mismatch")
    with np.load(io.BytesIO(body), allow_pickle=False) as z:
        record = json.loads(bytes(z["record"]).decode())
        if record.get("key") != key:
            raise ValueError("entry written for another key")
        arrays = {k: z[k] for k in record["arrays"]}
    return arrays, record


def _encode(model: Model, key: str) -> bytes:
    arrays = {k: np.asarray(getattr(model, k)) for k in _ARRAYS if getattr(model, k) is not None}
    return _encode_arrays(arrays, {"key": key, "name": model.name, "bone_names": list(model.bone_names)})


def _decode(data: bytes, key: str) -> Model:
    """The model in an entry's bytes; ``ValueError`` for anything not exactly as written."""
    arrays, record = _decode_arrays(data, key)
    if set(arrays) - set(_ARRAYS) or "V" not in arrays or "F" not in arrays:
        raise ValueError("unexpected arrays")
    _check_shapes(arrays)
    return Model(**{k: arrays.get(k) for k in _ARRAYS}, bone_names=list(record["bone_names"]),
                 name=str(record["name"]))


def _check_shapes(a: dict) -> None:
    """Refuse arrays that cannot be one model (a checksum only says the bytes are the ones written)."""
    V, F = a["V"], a["F"]
    if V.dtype != np.float64 or V.ndim != 2 or V.shape[1] != 3 or F.dtype != np.int64 or F.ndim != 2 or F.shape[1] != 3:
        raise ValueError("V or F of the wrong type or shape")
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise ValueError("F indexes vertices that do not exist")
    C, BE, W = a.get("C"), a.get("BE"), a.get("W")
    if C is not None and (C.ndim != 2 or C.shape[1] != 3):
        raise ValueError("C of the wrong shape")
    if BE is not None and (BE.ndim != 2 or BE.shape[1] != 2 or C is None or BE.min(initial=0) < 0
                           or BE.max(initial=-1) >= len(C)):
        raise ValueError("BE of the wrong shape or naming joints that do not exist")
    if W is not None and (W.ndim != 2 or W.shape[0] != len(V) or BE is None or W.shape[1] != len(BE)):
        raise ValueError("W of the wrong shape")


def cached_model(kind: str, params: dict, build: Callable[[], Model]) -> Model:
    """``build()``'s model, read from the disk cache when an intact entry exists, else built and stored.

    Parameters
    ----------
    kind : a short name for the file name (e.g. ``"armadillo"``)
    params : JSON-serialisable parameters that, with the code version, decide the result
    build : makes the model when the cache has no intact entry

    Returns
    -------
    Model
        A fresh, writable model either way. A cache folder that cannot be
        written only costs the rebuild, with a warning on standard error.
    """
    return _cached(kind, params, (), build, _encode, _decode)


def cached_arrays(kind: str, params: dict, sources: tuple[str, ...], build: Callable[[], dict],
                  check: Callable[[dict], None], folder: str = "models") -> dict:
    """``build()``'s arrays (a dict of name to ndarray), from the disk cache when an intact entry exists.

    As :func:`cached_model`, for results that are not models (e.g. sampled RBF centres): ``sources``
    are the source files (relative to the repository's root) whose code decides the result besides the
    model code, and ``check(arrays)`` raises ``ValueError`` for arrays that cannot be the result (an
    entry that fails it is rebuilt). ``folder`` is the subfolder of the cache folder that holds the
    entries (each subfolder keeps its own :data:`MAX_ENTRIES`: many cheap entries, such as every
    scene's cage, do not push out the models that take seconds to build).
    """
    def decode(data, key):
        arrays, _ = _decode_arrays(data, key)
        check(arrays)
        return {k: np.array(v) for k, v in arrays.items()}

    return _cached(kind, params, tuple(sources), build, lambda a, key: _encode_arrays(a, {"key": key}), decode,
                   folder)


def _cached(kind, params, sources, build, encode, decode, sub="models"):
    root = cache_dir()
    if root is None:
        return build()
    folder = root / sub
    key = entry_key(kind, params, sources)
    path = folder / f"{key}.npz"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        data = None
    except OSError as exc:
        print(f"primo: cannot read cache entry {path} ({exc}); rebuilding", file=sys.stderr)
        data = None
    if data is not None:
        try:
            value = decode(data, key)
        except Exception as exc:  # noqa: BLE001 -- whatever is wrong with an entry, it is rebuilt, not trusted
            print(f"primo: cache entry {path} is damaged ({exc}); rebuilding it", file=sys.stderr)
        else:
            try:
                os.utime(path)  # recently used: pruned last
            except OSError:
                pass
            return value
    value = build()
    try:
        atomic_write_bytes(path, encode(value, key))
    except OSError as exc:
        print(f"primo: cannot write the model cache in {folder} ({exc}); set PRIMO_CACHE_DIR or PRIMO_CACHE=0",
              file=sys.stderr)
    else:
        prune(folder)
    return value


def _entry_identity(p: Path) -> tuple[int, int] | None:
    """``(device, inode)`` of ``p`` if it is a regular file (not a link, FIFO or device; never followed or
    blocked on) that starts as every entry does: the SHA-256 of the rest in hex, then a newline; else None."""
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or re.fullmatch(rb"[0-9a-f]{64}\n", os.pread(fd, 65, 0)) is None:
            return None
        return st.st_dev, st.st_ino
    except OSError:
        return None
    finally:
        os.close(fd)


def prune(folder: Path, keep: int | None = None) -> list[Path]:
    """Delete all but the ``keep`` (default :data:`MAX_ENTRIES`) most recently used entries of ``folder``.

    Only regular files named like entries (``<kind>-<32 hex digits>.npz``) that
    begin with an entry's checksum line are touched; returns the deleted paths.
    """
    keep = MAX_ENTRIES if keep is None else int(keep)
    pattern = re.compile(r"^[a-z0-9_-]+-[0-9a-f]{32}\.npz$")
    entries = []
    try:
        names = list(folder.iterdir())
    except OSError:
        return []
    for p in names:
        if pattern.match(p.name):
            try:
                st = p.lstat()
            except OSError:
                continue
            ident = _entry_identity(p) if stat.S_ISREG(st.st_mode) else None
            if ident == (st.st_dev, st.st_ino):  # an entry primo wrote: not a link, a folder, a device
                entries.append((st.st_mtime_ns, p, ident))  # or someone's file of that name
    gone = []
    for _, p, ident in sorted(entries, reverse=True)[keep:]:
        try:
            st = p.lstat()
            if (st.st_dev, st.st_ino) != ident:  # replaced since it was checked: not the entry any more
                continue
            p.unlink()
            gone.append(p)
        except OSError:
            pass
    return gone
