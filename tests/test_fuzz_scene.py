"""Fuzzing the scene file: mutations of the default scene, each run as ``primo info`` or ``primo run``.

Every mutation must end as one line on stderr naming the scene file (or the
file it points to), exit status 2, or as a run with finite outputs: never a
traceback, a crash, a hang or NaN. The mutations are a fixed list (types,
ranges, NaN and infinity, unknown names, TOML syntax, encodings, paths) and
deterministic. ``PRIMO_FUZZ=all`` runs all of them (see tests/fuzz.py).
"""
from __future__ import annotations

import copy
import json
import math
import os
import re
import tomllib

import pytest

from fuzz import ROOT, Case, check, classify, cli, select

BASE = tomllib.loads((ROOT / "scenes" / "default.toml").read_text())
# The default scene, made small: 500 vertices, 8 cells, 60 centres, 2 frames.
BASE["model"]["vertices"] = 500
BASE["cage"]["cells"] = 8
BASE["embedding"]["centres"] = 60
BASE["animation"]["frames"] = 2
for _k in BASE["animation"]["keys"]:
    _k["frames"] = [0, 1]
BASE["output"]["dir"] = "out"
BASE["output"]["pictures"] = [1]


# ------------------------------------------------------------------ a small TOML writer


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def dumps(doc: dict) -> str:
    out = [f"{_key(k)} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for sec, table in doc.items():
        if not isinstance(table, dict):
            continue
        out.append(f"\n[{_key(sec)}]")
        arrays = {}
        for k, v in table.items():
            if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                arrays[k] = v
            else:
                out.append(f"{_key(k)} = {_value(v)}")
        for k, items in arrays.items():
            for item in items:
                out.append(f"\n[[{_key(sec)}.{_key(k)}]]")
                out += [f"{_key(a)} = {_value(b)}" for a, b in item.items()]
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------ the mutations

# Keys whose effect needs a solve: their cases run `primo run --frames 2`.
RUN_KEYS = {"cage.solver", "cage.tolerance", "cage.max_iterations", "cage.backend", "output.meshes",
            "output.pictures", "scene.threads"}

WRONG_TYPES = {"str": "x", "bool": True, "list": [], "table": {"a": 1}, "float": 0.5, "int": 3}

VALUES = {
    "int": [-1, 0, 1_000_000_000, 2**63 - 1, 4294967296],
    "float": [math.nan, math.inf, -math.inf, 0.0, -1.0, 1e300, 1e-300],
    "bool": [1, "yes"],
    "str": ["", "x" * 10_000, "\u00e9\u00e8\U0001F600", "a/b", "nope"],
    "path": ["", "missing.obj", "/", ".", "/dev/null", "x" * 5000, "~/nope/none.obj"],
    "choice": ["nope", "", "MULTI", 3],
}


def _kinds():
    from primo.scene import SCHEMA, SUBTABLES

    for sec, spec in SCHEMA.items():
        for key, (kind, _) in spec.items():
            if not kind.startswith("tables:"):
                yield sec, key, kind
    yield from (("animation.keys", k, kind) for k, (kind, _) in SUBTABLES["keys"].items())
    yield from (("animation.drag", k, kind) for k, (kind, _) in SUBTABLES["drag"].items())


def _values_for(kind: str) -> list:
    if kind in ("int", "float", "bool", "str", "path"):
        vals = list(VALUES[kind])
    elif kind.startswith("choice:"):
        vals = list(VALUES["choice"])
    elif kind in ("point",):
        vals = [[math.nan, 0.0, 0.0], [1.0, 2.0], [1e300, 0.0, 0.0], [math.inf, 0, 0]]
    elif kind == "points":
        vals = [[], [[0, 0, math.nan]], [[1e12, 0, 0]], [[0, 0]], [[0, 0, 0]] * 20_000]
    elif kind == "pairs":
        vals = [[], [[0, 0]], [[0, 1, 2]], [[-1, 5]]]
    elif kind in ("list:int",):
        vals = [[], [-5], [10**12], [1.5], list(range(20_000))]
    elif kind in ("list:str",):
        vals = [[], [1], ["a"] * 300]
    elif kind == "bone":
        vals = [-1, 10**6, "nope", "", 2.5]
    elif kind == "bones":
        vals = [["nope"], [10**6], [-1], "torso"]
    else:
        vals = []
    wrong = [v for t, v in WRONG_TYPES.items() if t != kind and not (kind == "float" and t == "int")]
    return vals + wrong[:2]


def _set(doc: dict, sec: str, key: str, value) -> None:
    if sec.startswith("animation."):
        sub = sec.split(".")[1]
        if sub == "drag" and not doc["animation"].get("drag"):
            doc["animation"]["drag"] = [{"vertex": 10, "frames": [0, 1], "targets": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]}]
            # a target at the vertex's rest position is unknown here; a drag to the origin is still legal input
        doc["animation"][sub][0][key] = value
    else:
        doc.setdefault(sec, {})[key] = value


def _short(v) -> str:
    s = repr(v)
    return s if len(s) <= 24 else s[:16] + f"...{len(s)}"


def _missing_backend() -> str:
    """A linear back-end primo knows but this machine lacks (else one it has: then the case runs)."""
    from primo.linalg import BACKENDS, available_backends

    missing = [b for b in BACKENDS if b not in available_backends()]
    return missing[0] if missing else BACKENDS[0]


def _cases() -> list[Case]:
    cases: list[Case] = [Case("baseline-info", fast=True, expect="run", data={"doc": BASE})]
    cases.append(Case("baseline-run", fast=True, expect="run", data={"doc": BASE, "cmd": "run"}))
    for sec, key, kind in _kinds():
        for i, v in enumerate(_values_for(kind)):
            doc = copy.deepcopy(BASE)
            _set(doc, sec, key, v)
            cmd = "run" if f"{sec}.{key}" in RUN_KEYS else "info"
            cases.append(Case(f"{sec}.{key}={_short(v)}#{i}", data={"doc": doc, "cmd": cmd}))

    def edit(cid, fn, *, fast=False, expect=None, cmd="info"):
        doc = copy.deepcopy(BASE)
        fn(doc)
        cases.append(Case(cid, fast=fast, expect=expect, data={"doc": doc, "cmd": cmd}))

    # The cases of issue 9, each in the fast subset.
    edit("issue-nan-rotation", lambda d: d["animation"]["keys"][0].update(rotations=[[0, 0, 0], [0, math.nan, 50]]),
         fast=True, expect="error")
    edit("issue-cells-1e6", lambda d: d["cage"].update(cells=1_000_000), fast=True, expect="error")
    edit("issue-band-1e9", lambda d: d["embedding"].update(band=1_000_000_000), fast=True, expect="error")
    edit("issue-smoothing-1e9", lambda d: d["embedding"].update(smoothing_iterations=1_000_000_000), fast=True,
         expect="error")
    edit("issue-frames-1e9", lambda d: d["animation"].update(frames=1_000_000_000), fast=True, expect="error")
    edit("issue-name-1MB", lambda d: d["scene"].update(name="n" * 1_000_000), fast=True, expect="error")
    edit("issue-seed-2^32", lambda d: d["scene"].update(seed=4294967296), fast=True, expect="error")
    edit("issue-euler-abc", lambda d: d["animation"]["keys"][0].update(mode="euler-abc"), fast=True, expect="error")
    edit("issue-weights-for-character", lambda d: d["model"].update(weights="w.dmat"), fast=True, expect="error")
    edit("issue-drag-frames-reversed", lambda d: d["animation"].update(
        drag=[{"vertex": 10, "frames": [1, 0], "targets": [[0.0, 0, 0], [0.1, 0, 0]]}]), fast=True, expect="error")
    edit("issue-huge-frames-memory", lambda d: d["animation"].update(frames=2**62), expect="error")
    edit("issue-drag-outside-cage", lambda d: d["animation"].update(
        drag=[{"point": [100.0, 0, 0], "frames": [0, 1], "targets": [[100.0, 0, 0], [100.0, 1, 0]]}]),
         fast=True, expect="error")
    # Other legal-looking but wrong combinations.
    edit("keys-bone-twice", lambda d: d["animation"]["keys"].append(
        {"bone": "right_upper_arm", "frames": [0, 1], "rotations": [[0, 0, 0], [10, 0, 0]]}), expect="error")
    edit("cells-and-cell-size", lambda d: d["cage"].update(cell_size=0.1), expect="error")
    edit("cell-size-tiny", lambda d: (d["cage"].pop("cells"), d["cage"].update(cell_size=1e-9)), expect="error")
    edit("cell-size-huge", lambda d: (d["cage"].pop("cells"), d["cage"].update(cell_size=1e6)), expect="error")
    edit("cell-size-ok", lambda d: (d["cage"].pop("cells"), d["cage"].update(cell_size=0.4)), expect="run")
    edit("fixed-and-keyed", lambda d: d["animation"].update(fixed=["right_upper_arm"]), expect="error")
    edit("no-constraints", lambda d: d["animation"].update(fixed=[], keys=[]), expect="error")
    edit("skeleton-for-character", lambda d: d["model"].update(skeleton="s.tgf"), expect="error")
    edit("heat-for-character", lambda d: d["model"].update(heat=2.0), expect="error")
    edit("file-start-without-file", lambda d: d["animation"].update(file_start=3), expect="error")
    edit("mesh-and-character", lambda d: d["model"].update(mesh="m.obj"), expect="error")
    edit("no-model", lambda d: d.update(model={}), expect="error")
    edit("method-single", lambda d: d["embedding"].update(method="single"), expect="run")
    edit("method-trilinear", lambda d: d["embedding"].update(method="trilinear"), expect="run", cmd="run")
    edit("method-geodesic", lambda d: d["embedding"].update(method="geodesic"), expect="run")
    edit("backend-not-installed", lambda d: d["cage"].update(backend=_missing_backend()), cmd="run")
    edit("lbfgs-run", lambda d: d["cage"].update(solver="lbfgs"), expect="run", cmd="run")
    edit("drag-vertex-run", lambda d: d["animation"].update(
        drag=[{"vertex": 10, "frames": [0, 1], "targets": [[0.0, 0, 0], [0.0, 0, 0]]}]), cmd="run")
    edit("rotation-3600", lambda d: d["animation"]["keys"][0].update(rotations=[[0, 0, 0], [0, 0, 3600]]),
         cmd="run", expect="run")
    edit("rotation-1e300", lambda d: d["animation"]["keys"][0].update(rotations=[[0, 0, 0], [0, 0, 1e300]]),
         expect="error")
    edit("euler-XYZ-run", lambda d: d["animation"].update(rotation_mode="euler-XYZ"), cmd="run", expect="run")
    edit("euler-xYz", lambda d: d["animation"].update(rotation_mode="euler-xYz"), expect="error")
    edit("euler-xxy", lambda d: d["animation"].update(rotation_mode="euler-xxy"), expect="error")
    edit("unknown-section", lambda d: d.update(solver={"x": 1}), expect="error")
    edit("top-level-key", lambda d: d.update(frames=3), expect="error")
    edit("section-not-table", lambda d: d.update(cage=3), expect="error")
    edit("keys-not-tables", lambda d: d["animation"].update(keys=[1, 2]), expect="error")
    edit("keys-empty-table", lambda d: d["animation"].update(keys=[{}]), expect="error")
    edit("drag-point-and-vertex", lambda d: d["animation"].update(
        drag=[{"vertex": 1, "point": [0.0, 0, 0], "frames": [0], "targets": [[0.0, 0, 0]]}]), expect="error")
    edit("drag-vertex-out-of-range", lambda d: d["animation"].update(
        drag=[{"vertex": 10**9, "frames": [0], "targets": [[0.0, 0, 0]]}]), expect="error")
    edit("bone-names-wrong-count", lambda d: d["model"].update(bone_names=["a"]), expect="error")
    edit("key-frames-negative", lambda d: d["animation"]["keys"][0].update(frames=[-1, 1]), expect="error")
    edit("key-frames-10k", lambda d: d["animation"]["keys"][0].update(frames=[0, 10**7]), expect="error")
    edit("pictures-huge", lambda d: d["output"].update(pictures=[10**9]), expect="error")
    edit("vertices-10", lambda d: d["model"].update(vertices=10), expect="error")
    edit("centres-huge", lambda d: d["embedding"].update(centres=10**6), expect="error")
    # Legal extremes: each must run (or, for the cage, refuse in scene terms).
    edit("centres-4", lambda d: d["embedding"].update(centres=4))
    edit("band-0", lambda d: d["embedding"].update(band=0), expect="run")
    edit("band-100", lambda d: d["embedding"].update(band=100), expect="run")
    edit("smoothing-1000", lambda d: d["embedding"].update(smoothing_iterations=1000), expect="run", cmd="run")
    edit("sigma-factor-0.05", lambda d: d["embedding"].update(sigma_factor=0.05))
    edit("sigma-factor-10", lambda d: d["embedding"].update(sigma_factor=10.0))
    edit("handle-radius-10", lambda d: d["cage"].update(handle_radius=10.0), cmd="run")
    edit("cells-2", lambda d: d["cage"].update(cells=2))
    edit("max-iterations-1", lambda d: d["cage"].update(max_iterations=1), cmd="run", expect="run")
    edit("tolerance-1e-16", lambda d: d["cage"].update(tolerance=1e-16), cmd="run", expect="run")
    edit("frames-10000-keys", lambda d: d["animation"]["keys"][0].update(frames=[0, 9999]), expect="run")
    edit("centres-more-than-vertices", lambda d: d["embedding"].update(centres=5000), expect="error")

    # Text-level mutations: syntax and encodings.
    text = dumps(BASE)

    def raw(cid, data: bytes, *, fast=False, expect="error"):
        cases.append(Case(cid, fast=fast, expect=expect, data={"bytes": data}))

    raw("syntax-unclosed-table", b"[model\n" + text.encode(), fast=True)
    raw("syntax-duplicate-key", text.replace("[cage]\n", "[cage]\ncells = 3\n").encode())
    raw("syntax-duplicate-table", (text + "\n[cage]\ncells = 9\n").encode())
    raw("syntax-bad-value", text.replace("cells = 8", "cells = 8 9").encode())
    raw("syntax-unterminated-string", text.replace('"armadillo"', '"armadillo').encode())
    raw("syntax-deep-nesting", ("x = " + "[" * 5000 + "]" * 5000 + "\n").encode())
    raw("syntax-empty-file", b"")
    raw("syntax-only-comment", b"# nothing\n")
    raw("syntax-nul-bytes", text.encode().replace(b"[cage]", b"[ca\0ge]"))
    raw("encoding-utf16", text.encode("utf-16"))
    raw("encoding-latin1-comment", ("# caf\u00e9\n" + text).encode("latin-1"))
    raw("encoding-bom", b"\xef\xbb\xbf" + text.encode(), expect="run")
    raw("encoding-random-bytes", bytes(range(256)) * 8)
    raw("encoding-crlf", text.replace("\n", "\r\n").encode(), expect="run")
    raw("syntax-datetime", text.replace("cells = 8", "cells = 1979-05-27T07:32:00Z").encode())
    raw("syntax-huge-int", text.replace("cells = 8", "cells = 99999999999999999999999").encode())
    raw("syntax-hex-int", text.replace("cells = 8", "cells = 0x8").encode(), expect="run")
    raw("size-2MB", text.encode() + b"#" * (2 * 1024 * 1024) + b"\n")

    # Paths and files.
    for i, (cid, sub) in enumerate([
        ("path-mesh-directory", 'mesh = "."'), ("path-mesh-devnull", 'mesh = "/dev/null"'),
        ("path-mesh-missing", 'mesh = "none.obj"'), ("path-mesh-long", 'mesh = "' + "d/" * 3000 + 'm.obj"'),
        ("path-mesh-empty-file", 'mesh = "empty.obj"'), ("path-mesh-wrong-suffix", 'mesh = "scene.toml"'),
        ("path-mesh-nul", 'mesh = "a\\u0000b.obj"'), ("path-mesh-self-loop", 'mesh = "loop.obj"'),
    ]):
        doc_text = text.replace('character = "armadillo"\nvertices = 500', sub + '\nskeleton = "s.tgf"')
        cases.append(Case(cid, expect="error", data={"bytes": doc_text.encode(), "files": True}))
    cases.append(Case("path-scene-missing", fast=True, expect="error", data={"scene": "nope.toml"}))
    cases.append(Case("path-scene-directory", expect="error", data={"scene": "."}))
    cases.append(Case("path-scene-unreadable", expect="error", data={"doc": BASE, "chmod": 0}))
    cases.append(Case("override-bad-key", expect="error", data={"doc": BASE, "extra": ["--set", "cage.cels=3"]}))
    cases.append(Case("override-no-dot", expect="error", data={"doc": BASE, "extra": ["--set", "cells=3"]}))
    cases.append(Case("override-frames-0", expect="error", data={"doc": BASE, "extra": ["--frames", "0"]}))
    cases.append(Case("override-nan", expect="error", data={"doc": BASE, "extra": ["--set", "cage.tolerance=nan"]}))
    return cases


CASES = _cases()


def test_at_least_150_mutations():
    assert len(CASES) >= 150


@pytest.mark.parametrize("case", select(CASES))
def test_scene_mutation(case: Case, tmp_path):
    d = case.data
    names = ["scene.toml", "--set", "--frames"] + (["empty.obj", "loop.obj", "none.obj"] if "files" in d else [])
    (tmp_path / "empty.obj").write_bytes(b"")
    (tmp_path / "s.tgf").write_text("1 0 0 0\n2 1 0 0\n#\n1 2\n")
    os.symlink("loop.obj", tmp_path / "loop.obj")
    scene = tmp_path / d.get("scene", "scene.toml")
    if "bytes" in d:
        (tmp_path / "scene.toml").write_bytes(d["bytes"])
    elif "doc" in d:
        (tmp_path / "scene.toml").write_text(dumps(d["doc"]))
    if "chmod" in d:
        if os.geteuid() == 0:
            pytest.skip("running as root: an unreadable file is readable")
        scene.chmod(d["chmod"])
    names.append(scene.name)
    cmd = d.get("cmd", "info")
    args = [cmd, str(scene)] + d.get("extra", [])
    out = None
    if cmd == "run":
        out = tmp_path / "result"
        args += ["--out", str(out), "--frames", "2", "--quiet"]
    r = cli(args, tmp_path)
    check("scene", case, classify(r, names, out))
