"""Scene files (TOML): one file describes an experiment.

Everything is validated before any work starts. A problem is one
:class:`~primo.errors.InputError` naming the file and the key, e.g.
``scenes/x.toml: [embedding] centers: unknown key (did you mean 'centres'?)``.
Paths resolve relative to the scene file.

A validated scene is a frozen :class:`Scene` of frozen sections
(:class:`ModelSpec`, :class:`CageSpec`, :class:`EmbeddingSpec`,
:class:`AnimationSpec` with its :class:`KeySpec`, :class:`DragSpec` and
:class:`HandleSpec` tables, :class:`OutputSpec`). Their field defaults are the
one source of defaults: validation checks the given values only, then the
dataclasses are built from them (lists become tuples). Build one from a file
(:func:`load_scene`) or a dict (:meth:`Scene.from_dict`); change one with
:func:`dataclasses.replace`. ``Scene.model`` may also be an in-memory
:class:`primo.models.model.Model` (V, F and optional C, BE, W).

The schema (every key optional unless marked)::

    [scene]      name, seed, threads (BLAS/MKL threads during frames; 0 = library default)
    [model]      character | mesh, vertices, skeleton, weights, weight_rows,
                 joints, bones, bone_names, normalise_weights, heat
    [cage]       cells | cell_size, solver, backend, tolerance, max_iterations,
                 handle_radius
    [embedding]  method, centres, seed, sigma, sigma_factor, loo_sigma,
                 min_centres, sampling, geodesics,
                 smoothing_iterations, band, smoothing, domains
    [animation]  frames, file, file_start, file_step, rotation_mode,
                 follow_children, fixed, [[animation.keys]], [[animation.drag]],
                 [[animation.handles]] (regions moved with no skeleton: primo.handles)
    [output]     dir, meshes, pictures, export, fps, views, up, front, overlays
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from embedding.domains import MIN_CENTRES
from embedding.smoothing import DEFAULT_BAND, DEFAULT_SMOOTHING_ITERATIONS
from primo.data import checkout_root, scenes_dir
from primo.errors import InputError
from primo.export import DEFAULT_FPS, parse_formats
from primo.handles import DEFAULT_HANDLE_RADIUS, check_handle_specs
from primo.limits import (MAX_BAND, MAX_CELLS, MAX_CENTRES, MAX_COORDINATE, MAX_DEGREES, MAX_FRAMES,
                          MAX_ITERATIONS, MAX_LIST, MAX_NAME, MAX_SCENE_BYTES, MAX_SEED,
                          MAX_SMOOTHING_ITERATIONS)
from primo.linalg import BACKENDS
from primo.models.catalogue import CHARACTERS
from primo.models.model import Model
from primo.models.weights import DEFAULT_HEAT
from primo.solver import DEFAULT_MAX_ITER, DEFAULT_REL_TOL

__all__ = ["Scene", "ModelSpec", "CageSpec", "EmbeddingSpec", "AnimationSpec", "KeySpec", "DragSpec", "HandleSpec",
           "OutputSpec", "load_scene", "scene_from_dict", "parse_override", "bundled_scenes", "resolve_scene_path",
           "SCHEMA", "METHODS", "SOLVERS"]

METHODS = ("multi", "single", "geodesic", "trilinear")
SOLVERS = ("newton", "gauss-newton", "lbfgs")  # exact Newton (default), the paper's Gauss-Newton, nlopt L-BFGS

ROTATION_MODES = "axis-angle, or euler- and three axes: xyz, zyx, ... (extrinsic) or XYZ, ZYX, ... (intrinsic)"


# A key's kind (field metadata): "int", "float", "bool", "str", "path", "outpath",
# "choice:a|b", "point", "points" (list of [x,y,z]), "pairs" (list of [i,j]),
# "list:str", "list:int", "bone", "bones" (list of names or indices), "tables:NAME".
def _key(kind: str, default: Any = None):
    return field(default=default, metadata={"kind": kind})


def _required(kind: str):
    return field(metadata={"kind": kind, "required": True})


@dataclass(frozen=True, kw_only=True)
class ModelSpec:
    """``[model]``: a built-in character, or a mesh file with a skeleton (file or inline) and weights."""

    character: str | None = _key("choice:" + "|".join(CHARACTERS))
    mesh: Path | None = _key("path")
    vertices: int | None = _key("int")             # a built-in character's resampling
    skeleton: Path | None = _key("path")           # a TGF file
    weights: Path | None = _key("path")            # a DMAT file
    weight_rows: int | None = _key("int")
    joints: tuple | None = _key("points")          # inline skeleton: (j, 3) ...
    bones: tuple | None = _key("pairs")            # ... and (b, 2) joint pairs
    bone_names: tuple | None = _key("list:str")
    normalise_weights: bool = _key("bool", False)
    heat: float = _key("float", DEFAULT_HEAT)      # bone-heat weights when no file gives them


@dataclass(frozen=True, kw_only=True)
class CageSpec:
    """``[cage]``: the voxel cage and the PriMO solve."""

    cells: int = _key("int", 24)                   # cells along the model's longest axis
    cell_size: float | None = _key("float")        # instead of cells
    solver: str = _key("choice:" + "|".join(SOLVERS), "newton")
    backend: str = _key("str", "auto")
    tolerance: float = _key("float", DEFAULT_REL_TOL)
    max_iterations: int = _key("int", DEFAULT_MAX_ITER)
    handle_radius: float = _key("float", DEFAULT_HANDLE_RADIUS)  # cell sizes (primo.handles.bone_handle_cells)


@dataclass(frozen=True, kw_only=True)
class EmbeddingSpec:
    """``[embedding]``: the surface transfer (:mod:`primo.deformers`)."""

    method: str = _key("choice:" + "|".join(METHODS), "multi")
    centres: int = _key("int", 300)
    seed: int | None = _key("int")                 # None in a file: the scene's seed
    sigma: str = _key("choice:spacing|paper|loo", "spacing")
    sigma_factor: float | None = _key("float")     # None: the method's own (embedding.sigma.SIGMA_FACTOR, GEODESIC_...)
    loo_sigma: bool = _key("bool", False)          # the older spelling of sigma = "loo"
    min_centres: int = _key("int", MIN_CENTRES)
    sampling: str = _key("choice:poisson|quota", "poisson")
    geodesics: str = _key("choice:heat|exact", "heat")
    smoothing_iterations: int = _key("int", DEFAULT_SMOOTHING_ITERATIONS)
    band: int = _key("int", DEFAULT_BAND)
    smoothing: str = _key("choice:positions|rest-corrected|displacements", "displacements")
    domains: str = _key("choice:auto|one|handles", "auto")  # without skinning weights (primo.handles)


@dataclass(frozen=True, kw_only=True)
class KeySpec:
    """``[[animation.keys]]``: a bone's local rotations (degrees) at key frames."""

    bone: int | str = _required("bone")
    frames: tuple = _required("list:int")
    rotations: tuple = _required("points")
    mode: str | None = _key("str")                 # None: [animation] rotation_mode
    translations: tuple | None = _key("points")    # root bones only: where the root joint moves (offsets)


@dataclass(frozen=True, kw_only=True)
class DragSpec:
    """``[[animation.drag]]``: a rest point (or vertex) pulled softly to targets or offsets."""

    point: tuple | None = _key("point")
    vertex: int | None = _key("int")
    frames: tuple = _required("list:int")
    targets: tuple | None = _key("points")
    offsets: tuple | None = _key("points")
    jump: bool = _key("bool", False)
    weight: float = _key("float", 1.0)


@dataclass(frozen=True, kw_only=True)
class HandleSpec:
    """``[[animation.handles]]``: a region moved with no skeleton (:mod:`primo.handles`)."""

    name: str | None = _key("str")                 # None in a file: handle1, handle2, ...
    vertices: tuple | None = _key("list:int")
    centre: tuple | None = _key("point")
    radius: float | None = _key("float")
    box: tuple | None = _key("points")
    group: Path | None = _key("path")
    group_id: int | None = _key("int")
    fixed: bool = _key("bool", False)
    frames: tuple | None = _key("list:int")
    targets: tuple | None = _key("points")
    offsets: tuple | None = _key("points")
    rotations: tuple | None = _key("points")
    rotation_mode: str = _key("str", "axis-angle")
    pivot: tuple | None = _key("point")
    weight: float | None = _key("float")           # None: a hard handle
    jump: bool = _key("bool", False)


@dataclass(frozen=True, kw_only=True)
class AnimationSpec:
    """``[animation]``: what moves, frame by frame."""

    frames: int | None = _key("int")               # None in a file: one past the last key
    file: Path | None = _key("path")               # a libigl animation (DMAT)
    file_start: int = _key("int", 0)
    file_step: int = _key("int", 1)
    rotation_mode: str = _key("str", "axis-angle")
    follow_children: bool = _key("bool", True)
    fixed: tuple = _key("bones", ())
    keys: tuple[KeySpec, ...] = _key("tables:keys", ())
    drag: tuple[DragSpec, ...] = _key("tables:drag", ())
    handles: tuple[HandleSpec, ...] = _key("tables:handles", ())


@dataclass(frozen=True, kw_only=True)
class OutputSpec:
    """``[output]``: meshes, pictures and exports of a run."""

    dir: Path | None = _key("outpath")             # not resolved: a link stays a link (primo.output decides)
    meshes: str = _key("choice:ply|obj|none", "ply")
    pictures: tuple | None = _key("list:int")
    export: tuple = _key("list:str", ())           # pc2, gltf, obj, gif, mp4 (primo.export)
    fps: float = _key("float", DEFAULT_FPS)
    views: tuple = _key("list:str", ("front", "side"))
    up: tuple = _key("point", (0.0, 1.0, 0.0))
    front: tuple = _key("point", (0.0, 0.0, -1.0))
    overlays: tuple = _key("list:str", ())         # cage, skeleton, centres


@dataclass(frozen=True, kw_only=True, eq=False)
class Scene:
    """A validated scene: its sections, paths made absolute.

    ``path`` is the scene file (for a dict, ``base_dir/scene.toml``, which need not
    exist); ``source`` is how messages name the scene (the file, or ``<dict>``);
    ``name``, ``seed`` and ``threads`` are the ``[scene]`` table.
    """

    path: Path
    source: str = ""
    name: str = _key("str", "scene")
    seed: int = _key("int", 0)
    threads: int = _key("int", 1)
    model: ModelSpec | Model = field(default_factory=ModelSpec)
    cage: CageSpec = field(default_factory=CageSpec)
    embedding: EmbeddingSpec = field(default_factory=EmbeddingSpec)
    animation: AnimationSpec = field(default_factory=AnimationSpec)
    output: OutputSpec = field(default_factory=OutputSpec)

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, base_dir: str | os.PathLike | None = None,
                  overrides: dict[str, Any] | None = None, name: str = "<dict>") -> Scene:
        """Validate a scene given as a dictionary, as :func:`load_scene` validates a file.

        Parameters
        ----------
        d : dict
            The parsed TOML: ``{"model": {"character": "armadillo"}, "cage": {...}, ...}``.
            Not modified. ``d["model"]`` may instead be a :class:`~primo.models.model.Model`
            (V, F and optional C, BE, W): then no file is read for the model.
        base_dir : path-like, optional
            Folder that relative paths resolve against (default: the current folder).
        overrides : dict, optional
            ``{"section.key": value}`` applied on top, as for :func:`load_scene`.
        name : str
            How error messages name the source.
        """
        if not isinstance(d, dict):
            raise InputError(f"{name}: a scene must be a dict of sections, got {type(d).__name__}")
        base = Path(os.path.abspath(base_dir if base_dir is not None else os.getcwd()))
        raw = _plain(d, name, ())  # a copy (overrides edit it) in TOML's own types
        return _validate(raw, overrides, name, base / "scene.toml", "scene")

    def __eq__(self, other) -> bool:
        # an in-memory model holds arrays: compare it by identity, every other field by value
        if not isinstance(other, Scene):
            return NotImplemented
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if not (a is b if isinstance(a, Model) else a == b):
                return False
        return True

    __hash__ = None


def _plain(x: Any, name: str, where: tuple, inside: frozenset = frozenset()) -> Any:
    """``x`` in the types a TOML file gives: numpy scalars and arrays and tuples from Python callers become
    Python numbers and lists (a copy); a key that is not a string, or a table that contains itself, is
    bad input. A :class:`Model` stays as it is."""
    at = lambda: "".join(f"[{w}]" for w in where) or "the scene"  # noqa: E731
    if isinstance(x, (dict, list, tuple)):
        if id(x) in inside:
            raise InputError(f"{name}: {at()}: a table or list that contains itself")
        inside = inside | {id(x)}
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str):
                raise InputError(f"{name}: {at()}: keys must be strings, got {k!r}")
            out[k] = _plain(v, name, where + (k,), inside)
        return out
    if isinstance(x, (list, tuple)):
        return [_plain(v, name, where, inside) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


SECTIONS = {"model": ModelSpec, "cage": CageSpec, "embedding": EmbeddingSpec, "animation": AnimationSpec,
            "output": OutputSpec}
TABLES = {"keys": KeySpec, "drag": DragSpec, "handles": HandleSpec}


def _kinds(cls) -> dict[str, tuple[str, Any]]:
    """``{key: (kind, default)}`` of a section's fields (``"required"`` for a required key)."""
    out = {}
    for f in dataclasses.fields(cls):
        if "kind" not in f.metadata:
            continue
        if f.metadata.get("required"):
            default = "required"
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = f.default
        out[f.name] = (f.metadata["kind"], default)
    return out


#: ``{section: {key: (kind, default)}}``, read from the dataclasses (for tools that walk the keys).
SCHEMA: dict[str, dict[str, tuple[str, Any]]] = {"scene": _kinds(Scene), **{s: _kinds(c) for s, c in SECTIONS.items()}}
SUBTABLES: dict[str, dict[str, tuple[str, Any]]] = {t: _kinds(c) for t, c in TABLES.items()}
def _suggest(key: str, valid) -> str:
    close = difflib.get_close_matches(key, list(valid), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else f" (valid keys: {', '.join(valid)})"


def _where(section: str, key: str, index: int | None = None, sub: str | None = None) -> str:
    if index is None:
        return f"[{section}] {key}"
    return f"[[{section}.{key}]] #{index + 1} {sub}"


def _show(value: Any, limit: int = 60) -> str:
    """A value as the message shows it: its repr, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _name(key: str) -> str:
    """A key or section name as a message shows it: bare when plain, else quoted and cut."""
    return key if re.fullmatch(r"[A-Za-z0-9_-]{1,60}", key) else _show(key)


def _convert(kind: str, value: Any, where: str, base: Path):
    def fail(expect: str):
        raise InputError(f"{where}: must be {expect}, got {_show(value)}")

    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            fail("an integer")
        return value
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail("a number")
        if value != value or value in (float("inf"), float("-inf")):
            fail("a finite number")
        return float(value)
    if kind == "bool":
        if not isinstance(value, bool):
            fail("true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            fail("a string")
        return value
    if kind in ("path", "outpath"):
        if not isinstance(value, str) or not value.strip():
            fail("a path (a non-empty string)")
        if "\0" in value or len(value) > 4096:
            fail("a path (no NUL characters, at most 4096 characters)")
        p = Path(os.path.expanduser(value))
        p = p if p.is_absolute() else base / p
        try:
            return p.resolve() if kind == "path" else Path(os.path.abspath(p))
        except (OSError, RuntimeError) as exc:  # a symlink loop, a name too long
            raise InputError(f"{where}: cannot resolve {value[:80]!r} ({exc})") from None
    if kind.startswith("choice:"):
        options = kind[7:].split("|")
        if value not in options:
            close = difflib.get_close_matches(str(value), options, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise InputError(f"{where}: must be one of {', '.join(options)}, got {_show(value)}{hint}")
        return value
    if kind == "point":
        if (not isinstance(value, list) or len(value) != 3
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
            fail("a point [x, y, z]")
        if not all(math.isfinite(x) for x in value):
            fail("a point [x, y, z] of finite numbers")
        if any(abs(x) > MAX_COORDINATE for x in value):
            fail(f"a point [x, y, z] within +-{MAX_COORDINATE:g}")
        return [float(x) for x in value]
    if kind == "points":
        if not isinstance(value, list) or not value:
            fail("a non-empty list of [x, y, z]")
        if len(value) > MAX_LIST:
            fail(f"a list of at most {MAX_LIST} points")
        return [_convert("point", v, where, base) for v in value]
    if kind == "pairs":
        if (not isinstance(value, list) or not value
                or not all(isinstance(v, list) and len(v) == 2 and all(isinstance(i, int) and not isinstance(i, bool) for i in v) for v in value)):
            fail("a non-empty list of [parent, child] joint indices")
        return value
    if kind == "list:str":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            fail("a list of strings")
        return value
    if kind == "list:int":
        if not isinstance(value, list) or not value or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            fail("a non-empty list of integers")
        if len(value) > MAX_LIST:
            fail(f"a list of at most {MAX_LIST} integers")
        return value
    if kind == "bone":
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            fail("a bone name or index")
        return value
    if kind == "bones":
        if not isinstance(value, list) or not all(isinstance(v, (int, str)) and not isinstance(v, bool) for v in value):
            fail("a list of bone names or indices")
        return value
    raise AssertionError(kind)  # pragma: no cover


def _section(raw: dict, section: str, name: str, base: Path) -> dict:
    """The keys ``raw`` gives, type-checked and converted (paths resolved); nothing filled in."""
    spec = SCHEMA[section]
    if not isinstance(raw, dict):
        raise InputError(f"{name}: [{section}] must be a table")
    for key in raw:
        if key not in spec:
            raise InputError(f"{name}: [{section}] {_name(key)}: unknown key{_suggest(key, spec)}")
    out = {}
    for key, (kind, _) in spec.items():
        if key not in raw:
            continue
        value = raw[key]
        if kind.startswith("tables:"):
            sub = SUBTABLES[kind[7:]]
            if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
                raise InputError(f"{name}: [[{section}.{key}]] must be an array of tables")
            items = []
            for i, item in enumerate(value):
                for k in item:
                    if k not in sub:
                        raise InputError(f"{name}: {_where(section, key, i, _name(k))}: unknown key{_suggest(k, sub)}")
                conv = {}
                for k, (kk, d) in sub.items():
                    if k in item:
                        conv[k] = _convert(kk, item[k], f"{name}: {_where(section, key, i, k)}", base)
                    elif d == "required":
                        raise InputError(f"{name}: {_where(section, key, i, k)}: missing")
                items.append(conv)
            out[key] = items
        else:
            out[key] = _convert(kind, value, f"{name}: [{section}] {key}", base)
    return out


def _freeze(value: Any) -> Any:
    """Lists as tuples, all the way down (a frozen section holds no mutable list)."""
    return tuple(_freeze(v) for v in value) if isinstance(value, list) else value


def _build(cls, given: dict):
    return cls(**{k: _freeze(v) for k, v in given.items()})


def _rotation_mode_ok(mode: str) -> bool:
    """``axis-angle`` or scipy's Euler sequences: three of x, y, z, all lower case or all upper case."""
    return mode == "axis-angle" or bool(re.fullmatch(r"euler-([xyz]{3}|[XYZ]{3})", mode)) and (
        mode[6] != mode[7] and mode[7] != mode[8])


def _frames_of(a: AnimationSpec) -> int | None:
    """``[animation] frames``, or one past the last key, drag and handle frame when it is not given."""
    if a.frames is not None or a.file is not None:
        return a.frames
    last = [max(k.frames) for k in a.keys] + [max(d.frames) for d in a.drag]
    last += [max(h.frames) for h in a.handles if h.frames]
    return (max(last) + 1) if last else 1
def _check(s: Scene, name: str, given: set[str]) -> None:
    """Check the meaning of a built scene's values (their types are checked); nothing is changed.

    ``given`` holds the ``section.key`` names the source gave (some keys may only go
    with others). Derived values (frames, the embedding's seed, the output folder)
    are checked here as :func:`_derive` will set them.
    """
    def bad(where: str, msg: str):
        raise InputError(f"{name}: {where}: {msg}")

    def within(section: str, key: str, lo, hi, value=None, why: str = ""):
        v = (getattr(s, key) if section == "scene" else getattr(getattr(s, section), key)) if value is None else value
        if v is not None and not lo <= v <= hi:
            bad(f"[{section}] {key}", f"must lie in {lo}..{hi}, got {v if abs(v) < 1e15 else f'{v:.3g}'}{why}")

    nm = s.name
    if not nm or len(nm) > MAX_NAME or not nm.isprintable() or "/" in nm or "\\" in nm or nm in (".", ".."):
        bad("[scene] name", f"must be 1 to {MAX_NAME} printable characters without '/' (it titles the pictures "
                            f"and names the default output folder), got {nm[:40]!r}{'...' if len(nm) > 40 else ''}")
    within("scene", "seed", 0, MAX_SEED)
    within("scene", "threads", 0, 256, why=" (0: the libraries' default)")

    m = s.model
    a = s.animation
    if isinstance(m, Model):
        if m.BE is None and (a.keys or a.fixed or a.file):
            bad("[model]", "bone keys, fixed bones and animation files need a skeleton (the model's C and BE); "
                           "a model moved by [[animation.handles]] needs none")
    else:
        _check_model(m, a, bad, within, given)
    _check_rest(s, name, given, bad, within)


def _check_model(m: ModelSpec, a: AnimationSpec, bad, within, given: set[str]) -> None:
    if (m.character is None) == (m.mesh is None) and m.joints is None:
        bad("[model]", "give exactly one of character or mesh")
    if m.character is not None and m.mesh is not None:
        bad("[model]", "give exactly one of character or mesh, not both")
    if m.mesh is not None and m.skeleton is None and m.joints is None and (a.keys or a.fixed or a.file):
        bad("[model] skeleton", "bone keys, fixed bones and animation files need a skeleton (a TGF file, or joints "
                                "and bones inline); a mesh moved by [[animation.handles]] needs none")
    if m.character is not None:
        for key in ("weights", "skeleton", "joints", "bones", "weight_rows", "heat", "normalise_weights"):
            if f"model.{key}" in given:
                bad(f"[model] {key}", f"a built-in character ({m.character!r}) has its own skeleton and weights; "
                                      f"{key} applies to a mesh file (give mesh = ... instead of character)")
    if m.character == "table1" and m.vertices is not None:
        bad("[model] vertices", "the table1 model has 5,103 vertices by definition; remove vertices")
    if m.mesh is not None and m.vertices is not None:
        bad("[model] vertices", "only built-in characters are resampled; a mesh file keeps its own vertices")
    if m.character is None and m.mesh is None:
        bad("[model] mesh", "inline joints and bones need a mesh = ... file")
    if m.mesh is not None and m.skeleton is None and m.joints is None:
        for key in ("weights", "bone_names"):
            if getattr(m, key) is not None:
                bad(f"[model] {key}", "needs a skeleton (a TGF file, or joints and bones inline)")
    if (m.joints is None) != (m.bones is None):
        bad("[model] joints", "joints and bones go together")
    if m.skeleton is not None and m.joints is not None:
        bad("[model] joints", "give a skeleton file or inline joints, not both")
    if m.weights is None:
        for key in ("weight_rows", "normalise_weights"):
            if f"model.{key}" in given:
                bad(f"[model] {key}", "applies to a weights file, and none is given")
    elif "model.heat" in given:
        bad("[model] heat", "sets the bone-heat weights, but the weights are read from a file")
    for key in ("mesh", "skeleton", "weights"):
        p = getattr(m, key)
        if p is not None and not Path(p).is_file():
            what = "not a regular file" if Path(p).exists() else "no such file"
            bad(f"[model] {key}", f"{what} {p}")
    if m.vertices is not None and not 500 <= m.vertices <= 100_000:
        bad("[model] vertices", f"must lie in 500..100000, got {m.vertices}")
    within("model", "weight_rows", 1, 10_000_000)
    if not 0 < m.heat <= 1000:
        bad("[model] heat", f"must lie in (0, 1000], got {m.heat:g}")


def _check_rest(s: Scene, name: str, given: set[str], bad, within) -> None:
    c = s.cage
    within("cage", "cells", 2, MAX_CELLS, why=" (cells along the model's longest axis)")
    if c.cell_size is not None and not 0 < c.cell_size <= MAX_COORDINATE:
        bad("[cage] cell_size", f"must be positive (and at most {MAX_COORDINATE:g}), got {c.cell_size:g}")
    if "cage.cells" in given and "cage.cell_size" in given:
        bad("[cage] cell_size", "give cells or cell_size, not both")
    if c.backend != "auto" and c.backend not in BACKENDS:
        bad("[cage] backend", f"must be auto or one of {', '.join(BACKENDS)}, got {c.backend[:40]!r}")
    if not 1e-16 <= c.tolerance <= 1:
        bad("[cage] tolerance", f"must lie in 1e-16..1, got {c.tolerance:g}")
    within("cage", "max_iterations", 1, MAX_ITERATIONS)
    if not 0 < c.handle_radius <= 10:
        bad("[cage] handle_radius", f"must lie in (0, 10] cell sizes, got {c.handle_radius:g}")

    e = s.embedding
    within("embedding", "centres", 4, MAX_CENTRES)
    if e.sigma_factor is not None and not 0.05 <= e.sigma_factor <= 10:
        bad("[embedding] sigma_factor", f"must lie in 0.05..10 (times the centres' spacing), got {e.sigma_factor:g}")
    if e.loo_sigma:  # the older spelling of sigma = "loo"
        if e.sigma not in ("spacing", "loo"):
            bad("[embedding] loo_sigma", f"contradicts sigma = {e.sigma!r}")
    if e.min_centres is not None and not 4 <= e.min_centres <= MAX_CENTRES:
        bad("[embedding] min_centres", f"must lie in 4..{MAX_CENTRES} (a linear polynomial needs 4 centres), "
                                       f"got {e.min_centres}")
    within("embedding", "smoothing_iterations", 0, MAX_SMOOTHING_ITERATIONS)
    within("embedding", "band", 0, MAX_BAND, why=" (one-rings around the seams)")
    within("embedding", "seed", 0, MAX_SEED)

    a = s.animation
    if a.file is not None and not Path(a.file).is_file():
        bad("[animation] file", f"{'not a regular file' if Path(a.file).exists() else 'no such file'} {a.file}")
    if a.file is not None and a.keys:
        bad("[animation] file", "give an animation file or keys, not both")
    if a.file is None:
        for key in ("file_start", "file_step"):
            if f"animation.{key}" in given:
                bad(f"[animation] {key}", "applies to an animation file, and none is given")
    if not _rotation_mode_ok(a.rotation_mode):
        bad("[animation] rotation_mode", f"must be {ROTATION_MODES}, got {a.rotation_mode[:40]!r}")
    within("animation", "frames", 1, MAX_FRAMES, _frames_of(a))
    within("animation", "file_start", 0, 10_000_000)
    within("animation", "file_step", 1, 10_000_000)
    if not (a.keys or a.fixed or a.drag or a.file or a.handles):
        bad("[animation]", "no constraints: give keys, fixed bones, drags, handles or an animation file")
    if len(a.fixed) > MAX_LIST:
        bad("[animation] fixed", f"at most {MAX_LIST} bones")

    def key_frames(where: str, frames: tuple[int, ...]):
        frames = list(frames)
        if min(frames) < 0 or max(frames) >= MAX_FRAMES:
            bad(where, f"key frames must lie in 0..{MAX_FRAMES - 1}, got {frames[:8]}")
        if any(b <= a_ for a_, b in zip(frames, frames[1:])):
            bad(where, f"key frames must be strictly increasing, got {frames[:8]}")

    for i, k in enumerate(a.keys):
        where = _where("animation", "keys", i, "frames")
        if len(k.frames) != len(k.rotations):
            bad(where, f"{len(k.frames)} frames but {len(k.rotations)} rotations")
        key_frames(where, k.frames)
        worst = max(abs(x) for r in k.rotations for x in r)
        if worst > MAX_DEGREES:
            bad(_where("animation", "keys", i, "rotations"), f"angles must lie within +-{MAX_DEGREES:g} degrees, got {worst:g}")
        if k.mode is not None and not _rotation_mode_ok(k.mode):
            bad(_where("animation", "keys", i, "mode"), f"must be {ROTATION_MODES}, got {k.mode[:40]!r}")
        if k.translations is not None and len(k.translations) != len(k.frames):
            bad(_where("animation", "keys", i, "translations"),
                f"{len(k.frames)} frames but {len(k.translations)} translations")
    for i, d in enumerate(a.drag):
        where = _where("animation", "drag", i, "point")
        if (d.point is None) == (d.vertex is None):
            bad(where, "give exactly one of point or vertex")
        if d.vertex is not None and d.vertex < 0:
            bad(_where("animation", "drag", i, "vertex"), f"must be a vertex index (0 or more), got {d.vertex}")
        if (d.targets is None) == (d.offsets is None):
            bad(_where("animation", "drag", i, "targets"), "give targets (absolute positions) or offsets (from the "
                                                          "rest point), exactly one")
        key = "targets" if d.targets is not None else "offsets"
        if len(d.frames) != len(getattr(d, key)):
            bad(_where("animation", "drag", i, key), f"{len(d.frames)} frames but {len(getattr(d, key))} {key}")
        key_frames(_where("animation", "drag", i, "frames"), d.frames)
        if d.jump and d.targets is None:
            bad(_where("animation", "drag", i, "jump"), "only goes with targets")
        if not 0 < d.weight <= 1e12:
            bad(_where("animation", "drag", i, "weight"), f"must lie in (0, 1e12], got {d.weight:g}")
    check_handle_specs(a.handles, name)

    o = s.output
    if o.pictures is not None and (min(o.pictures) < 0 or max(o.pictures) >= MAX_FRAMES):
        bad("[output] pictures", f"frames must lie in 0..{MAX_FRAMES - 1}, got {list(o.pictures[:8])}")
    _check_output_pictures(o, bad)


def _check_output_pictures(o: OutputSpec, bad) -> None:
    """[output] export, views, up/front, overlays, fps (the names live in primo.export / primo.render)."""
    try:
        parse_formats(o.export, "[output] export")
    except InputError as exc:
        bad("[output] export", str(exc).split(": ", 1)[-1])
    if o.views != ("front", "side"):
        from primo.render import VIEW_NAMES  # imports matplotlib (heavy): only for views other than the default

        for v in o.views:
            if v not in VIEW_NAMES:
                bad("[output] views", f"unknown view {v!r} (choose from {', '.join(VIEW_NAMES)})")
    if not o.views:
        bad("[output] views", "name at least one view")
    for k in ("up", "front"):
        if not np.linalg.norm(getattr(o, k)) > 0:
            bad(f"[output] {k}", "must be a non-zero direction")
    if np.linalg.norm(np.cross(o.up, o.front)) < 1e-6 * np.linalg.norm(o.up) * np.linalg.norm(o.front):
        bad("[output] front", "must not be parallel to up")
    for v in o.overlays:
        if v not in ("cage", "skeleton", "centres"):
            bad("[output] overlays", f"unknown overlay {v!r} (choose from cage, skeleton, centres)")
    if not 0 < o.fps <= 1000:
        bad("[output] fps", f"must lie in (0, 1000], got {o.fps}")


def _derive(s: Scene) -> Scene:
    """The values a checked scene leaves to others: frames from the keys, the embedding's seed from the
    scene's, ``sigma = "loo"`` from ``loo_sigma``, handle names, the export formats' spelling, the output folder."""
    e, a, o = s.embedding, s.animation, s.output
    e = dataclasses.replace(e, seed=s.seed if e.seed is None else e.seed, sigma="loo" if e.loo_sigma else e.sigma)
    handles = tuple(dataclasses.replace(h, name=f"handle{i + 1}") if h.name is None else h
                    for i, h in enumerate(a.handles))
    a = dataclasses.replace(a, frames=_frames_of(a), handles=handles)
    o = dataclasses.replace(o, export=tuple(parse_formats(o.export, "[output] export")),
                            dir=Path.cwd() / "out" / s.name if o.dir is None else o.dir)
    o = dataclasses.replace(o, dir=_out_of_package(o.dir, s.name))
    return dataclasses.replace(s, embedding=e, animation=a, output=o)


def load_scene(path: str | os.PathLike, overrides: dict[str, Any] | None = None) -> Scene:
    """Read and validate a scene file.

    Parameters
    ----------
    path : path-like
        The TOML file, or the name of a bundled scene (``"default"``, see :func:`bundled_scenes`).
    overrides : dict, optional
        ``{"section.key": value}`` applied on top of the file (the command
        line's ``--set``, ``--frames``, ``--out``), validated like the file.
    """
    path = resolve_scene_path(path)
    name = str(path)
    if not path.exists():
        hint = f" (bundled scenes: {', '.join(bundled_scenes())})" if not path.suffix and len(path.parts) == 1 else ""
        raise InputError(f"{name}: no such scene file{hint}")
    if not path.is_file():
        raise InputError(f"{name}: not a regular file (a scene is a TOML file)")
    try:
        size = path.stat().st_size
        if size > MAX_SCENE_BYTES:
            raise InputError(f"{name}: {size} bytes is too large for a scene file (at most {MAX_SCENE_BYTES})")
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{name}: cannot read the scene file ({exc.strerror or exc})") from None
    try:
        text = data.decode("utf-8-sig")  # tolerate a byte-order mark
    except UnicodeDecodeError as exc:
        raise InputError(f"{name}: not a UTF-8 text file (byte {exc.start})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{name}: not valid TOML ({' '.join(str(exc).split())})") from None
    except RecursionError:
        raise InputError(f"{name}: not valid TOML (nested too deeply)") from None
    return _validate(raw, overrides, name, path.resolve(), path.stem)


def scene_from_dict(d: dict[str, Any], base_dir: str | os.PathLike | None = None,
                    overrides: dict[str, Any] | None = None, *, name: str = "<dict>") -> Scene:
    """:meth:`Scene.from_dict` (the older spelling, ``base_dir`` positional)."""
    return Scene.from_dict(d, base_dir=base_dir, overrides=overrides, name=name)


def _validate(raw: dict, overrides: dict[str, Any] | None, name: str, path: Path, default_name: str) -> Scene:
    """Apply ``overrides`` to ``raw`` (modified), check it and build the :class:`Scene`.

    ``path`` is the scene file (may not exist); ``default_name`` the ``[scene] name`` when none is given.
    """
    for dotted, value in (overrides or {}).items():
        if "." not in dotted:
            raise InputError(f"--set {_show(dotted)}: expected section.key=value (e.g. cage.cells=16)")
        sec, key = dotted.split(".", 1)
        raw.setdefault(sec, {})
        if not isinstance(raw[sec], dict):
            what = "an in-memory model" if isinstance(raw[sec], Model) else "not a table"
            raise InputError(f"--set {_show(dotted)}: [{_name(sec)}] in {name} is {what}")
        raw[sec][key] = value
    for sec in raw:
        if sec not in SCHEMA:
            raise InputError(f"{name}: [{_name(sec)}]: unknown section{_suggest(sec, SCHEMA)}")
    model = raw.get("model", {})
    in_memory = isinstance(model, Model)
    if in_memory:
        raw = {k: v for k, v in raw.items() if k != "model"}
    given = {f"{sec}.{key}" for sec, table in raw.items() if isinstance(table, dict) for key in table}
    base = path.parent
    conv = {sec: _section(raw.get(sec, {}), sec, name, base) for sec in SCHEMA if not (in_memory and sec == "model")}
    anim = dict(conv["animation"])
    for key, cls in TABLES.items():
        if key in anim:
            anim[key] = tuple(_build(cls, item) for item in anim[key])
    sections = {sec: _build(cls, conv[sec]) for sec, cls in SECTIONS.items() if sec not in ("model", "animation")}
    s = Scene(path=path, source=name, **{"name": default_name[:MAX_NAME] or "scene", **conv["scene"]},
              model=model if in_memory else _build(ModelSpec, conv["model"]),
              animation=_build(AnimationSpec, anim), **sections)
    _check(s, name, given)
    return _derive(s)


def _out_of_package(out: Path, name: str) -> Path:
    """An output folder inside the installed package (a bundled scene's relative ``dir``) moves to ``./primo-out/NAME``.

    Never write into site-packages: there the scene's ``../results/NAME`` would land
    beside the code. In a checkout the scenes' folder is outside the package, so this never fires.
    """
    pkg = Path(os.path.abspath(Path(__file__).parent))
    guard = pkg if checkout_root() is not None else pkg.parent  # installed: all of site-packages
    if Path(os.path.abspath(out)) == guard or guard in Path(os.path.abspath(out)).parents:
        return Path.cwd() / "primo-out" / name
    return out


def bundled_scenes() -> list[str]:
    """Names of the scenes shipped with primo (``default``, ``fig4``, ...)."""
    return sorted(p.stem for p in scenes_dir().glob("*.toml"))


def resolve_scene_path(arg: str | os.PathLike) -> Path:
    """``arg`` as a scene file: an existing path, else the name of a bundled scene (``"default"``).

    A path that exists always wins, so a file called ``default`` in the current
    folder is read rather than the bundled scene. An unknown name is returned
    unchanged and :func:`load_scene` reports it.
    """
    p = Path(arg)
    if p.exists() or p.suffix or len(p.parts) != 1:
        return p
    bundled = scenes_dir() / f"{p.name}.toml"
    return bundled if bundled.is_file() else p


def parse_override(text: str) -> tuple[str, Any]:
    """``"embedding.centres=200"`` -> ``("embedding.centres", 200)``; values are TOML."""
    if "=" not in text:
        raise InputError(f"--set {_show(text)}: expected section.key=value")
    key, value = text.split("=", 1)
    key = key.strip()
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()  # a bare word is a string
    return key, parsed
