"""Fuzzing the model files: meshes (OBJ, PLY, OFF), skeletons (TGF) and weights (DMAT).

A small closed bar (194 vertices) with a two-bone skeleton and weights is
written to a temporary folder, one file is mutated (truncations, garbage,
wrong counts, out-of-range indices, NaN and huge coordinates, open,
non-manifold, disconnected and degenerate meshes, bad skeletons and weights),
and ``primo rig`` (or ``primo info`` on a scene naming the files) runs on it
in a subprocess. Every case must end as one stderr line naming the file, exit
status 2, or as a run with finite outputs. Deterministic: every random byte
comes from a seeded generator. ``PRIMO_FUZZ=all`` runs all cases.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest

from fuzz import Case, check, classify, cli, select
from meshes import capsule_bar

V0, F0 = capsule_bar(length=4.0, radius=0.5, n_around=12, n_along=16)
C0 = np.array([[0.2, 0.0, 0.0], [2.0, 0.0, 0.0], [3.8, 0.0, 0.0]])
BE0 = np.array([[0, 1], [1, 2]])
_w = np.clip((V0[:, 0] - 1.0) / 2.0, 0.0, 1.0)
W0 = np.stack([1.0 - _w, _w], axis=1)


# ------------------------------------------------------------------ writers


def obj_bytes(V, F) -> bytes:
    lines = ["# a bar"] + ["v %.17g %.17g %.17g" % tuple(v) for v in V] + ["f %d %d %d" % tuple(f) for f in F + 1]
    return ("\n".join(lines) + "\n").encode()


def off_bytes(V, F, nv=None, nf=None) -> bytes:
    lines = ["OFF", f"{len(V) if nv is None else nv} {len(F) if nf is None else nf} 0"]
    lines += ["%.17g %.17g %.17g" % tuple(v) for v in V] + ["3 %d %d %d" % tuple(f) for f in F]
    return ("\n".join(lines) + "\n").encode()


def ply_ascii_bytes(V, F, nv=None, nf=None) -> bytes:
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(V) if nv is None else nv}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {len(F) if nf is None else nf}\n"
            "property list uchar int vertex_indices\nend_header\n")
    body = "".join("%.9g %.9g %.9g\n" % tuple(v) for v in V) + "".join("3 %d %d %d\n" % tuple(f) for f in F)
    return (head + body).encode()


def ply_binary_bytes(V, F, nv=None, nf=None) -> bytes:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V) if nv is None else nv}\n"
            "property double x\nproperty double y\nproperty double z\n"
            f"element face {len(F) if nf is None else nf}\nproperty list uchar int vertex_indices\nend_header\n")
    body = np.ascontiguousarray(V, "<f8").tobytes() + b"".join(struct.pack("<B3i", 3, *map(int, f)) for f in F)
    return head.encode() + body


WRITERS = {"obj": (obj_bytes, ".obj"), "off": (off_bytes, ".off"), "ply-ascii": (ply_ascii_bytes, ".ply"),
           "ply-binary": (ply_binary_bytes, ".ply")}


def tgf_bytes(C, BE) -> bytes:
    lines = [f"{i + 1} %.17g %.17g %.17g" % tuple(c) for i, c in enumerate(C)] + ["#"]
    lines += [f"{a + 1} {b + 1} 1 0 0" for a, b in BE] + ["#"]
    return ("\n".join(lines) + "\n").encode()


def dmat_ascii(W) -> bytes:
    W = np.atleast_2d(W)
    rows, cols = W.shape
    return (f"{cols} {rows}\n" + "".join(f"{x!r}\n" for x in W.T.ravel().tolist())).encode()


def dmat_binary(W) -> bytes:
    rows, cols = W.shape
    return b"0 0\n" + f"{cols} {rows}\n".encode() + np.asarray(W.T, "<f8").tobytes()


def rand_bytes(seed: int, n: int) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def flip(data: bytes, seed: int, k: int = 5) -> bytes:
    rng = np.random.default_rng(seed)
    b = bytearray(data)
    for i in rng.integers(len(b) // 4, len(b), k):
        b[i] = int(rng.integers(0, 256))
    return bytes(b)


# ------------------------------------------------------------------ the cases


def _cases() -> list[Case]:
    cases: list[Case] = []

    def add(cid, *, fast=False, expect=None, **data):
        data.setdefault("route", "rig")
        cases.append(Case(cid, fast=fast, expect=expect, data=data))

    # Meshes, in every format.
    for fmt, (write, _) in WRITERS.items():
        good = write(V0, F0)
        text = fmt != "ply-binary"
        add(f"{fmt}-valid", fast=fmt == "obj", expect="run", fmt=fmt, mesh=good)
        for frac in (0.1, 0.5, 0.9):
            add(f"{fmt}-truncated-{frac}", expect="error", fmt=fmt, mesh=good[: int(frac * len(good))])
        add(f"{fmt}-truncated-1-byte", expect=None if text else "error", fmt=fmt, mesh=good[:-1])
        add(f"{fmt}-truncated-7-bytes", expect="error", fmt=fmt, mesh=good[:-7])
        for n, seed in ((0, 1), (1, 2), (257, 3), (10_000, 4)):
            add(f"{fmt}-random-{n}-bytes", expect="error", fmt=fmt, mesh=rand_bytes(seed, n),
                fast=(fmt == "obj" and n == 10_000))
        add(f"{fmt}-garbage-appended", expect="error", fmt=fmt, mesh=good + rand_bytes(5, 100))
        for seed in (6, 7, 8):
            add(f"{fmt}-bytes-flipped-{seed}", fmt=fmt, mesh=flip(good, seed))
        add(f"{fmt}-nul-inside", expect="error", fmt=fmt,
            mesh=good[: len(good) // 2] + b"\0" * 9 + good[len(good) // 2 + 9:])
        for label, scale in (("1e150", 1e150), ("1e-150", 1e-150), ("1e12", 1e12)):
            add(f"{fmt}-scaled-{label}", expect="error", fmt=fmt, mesh=write(V0 * scale, F0), skeleton=tgf_bytes(C0 * scale, BE0),
                fast=(fmt == "ply-binary" and label == "1e150"))
        add(f"{fmt}-scaled-1e4", expect="run", fmt=fmt, mesh=write(V0 * 1e4, F0), skeleton=tgf_bytes(C0 * 1e4, BE0))
        for label, val in (("nan", np.nan), ("inf", np.inf)):
            V = V0.copy()
            V[7, 1] = val
            add(f"{fmt}-{label}-coordinate", expect="error", fmt=fmt, mesh=write(V, F0))
        for label, bad in (("index-nv", len(V0)), ("index-negative", -5), ("index-2^31", 2**31 - 1)):
            F = F0.copy()
            F[3, 1] = bad
            add(f"{fmt}-{label}", expect="error", fmt=fmt, mesh=write(V0, F))
        if fmt != "obj":
            for label, nv, nf in (("vertex+50", len(V0) + 50, None), ("vertex-10", len(V0) - 10, None),
                                  ("vertex-1e10", 10**10, None), ("vertex-0", 0, None), ("vertex--1", -1, None),
                                  ("face+1", None, len(F0) + 1), ("face-1", None, len(F0) - 1),
                                  ("face-1e12", None, 10**12)):
                add(f"{fmt}-count-{label}", expect="error", fmt=fmt, mesh=write(V0, F0, nv=nv, nf=nf),
                    fast=(fmt == "ply-ascii" and label in ("vertex+50", "vertex-1e10")))

    # Topology and geometry (OBJ).
    def topo(cid, V, F, expect="error", fast=False, **kw):
        add(f"obj-{cid}", expect=expect, fmt="obj", mesh=obj_bytes(V, F), fast=fast, **kw)

    topo("open", V0, F0[:-1])
    topo("single-triangle", V0[:3], np.array([[0, 1, 2]]))
    Vf = np.vstack([V0, [[2.0, 3.0, 0.0]]])
    e = F0[0, :2]
    topo("non-manifold-edge", Vf, np.vstack([F0, [[e[0], e[1], len(V0)], [e[1], e[0], len(V0)]]]))
    Vd = np.vstack([V0, V0 + [0.0, 3.0, 0.0]])
    Fd = np.vstack([F0, F0 + len(V0)])
    topo("disconnected-no-bone", Vd, Fd, fast=True)
    two = tgf_bytes(np.vstack([C0, C0 + [0, 3, 0]]), np.array([[0, 1], [1, 2], [3, 4], [4, 5]]))
    topo("disconnected-bones-in-both", Vd, Fd, expect="run", skeleton=two)
    # Through a scene: the cage of two separate bars is two pieces.
    topo("disconnected-scene", Vd, Fd, skeleton=two, route="scene")
    # Built-in bone names imply parents (left_arm -> torso) that here contradict the joints.
    add("scene-bone-names-cycle", expect="error", fmt="obj", mesh=obj_bytes(V0, F0), route="scene",
        model_extra='bone_names = ["left_arm", "torso"]')
    Fo = F0.copy()
    Fo[5] = Fo[5, ::-1]
    topo("inconsistent-orientation", V0, Fo)
    topo("inside-out", V0, F0[:, ::-1], expect="run")
    Vg = V0.copy()
    Vg[F0[10, 1]] = Vg[F0[10, 0]]
    topo("degenerate-collapsed-vertex", Vg, F0)
    Fz = F0.copy()
    Fz[10, 2] = Fz[10, 1]
    topo("degenerate-repeated-index", V0, Fz)
    topo("unreferenced-vertex", np.vstack([V0, [[9.0, 9.0, 9.0]]]), F0)
    topo("duplicate-vertex", np.vstack([V0, V0[:1]]), F0)
    add("obj-quads", expect="error", fmt="obj", mesh=b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    add("obj-only-vertices", expect="error", fmt="obj", mesh=b"v 0 0 0\nv 1 0 0\nv 1 1 0\n")
    add("obj-index-zero", expect="error", fmt="obj", mesh=obj_bytes(V0, F0) + b"f 0 1 2\n")
    add("obj-negative-relative", expect="error", fmt="obj", mesh=obj_bytes(V0, F0) + b"f -1000 -1 -2\n")
    add("obj-slashes", expect="run", fmt="obj",
        mesh=b"\n".join(l if not l.startswith(b"f ") else b"f " + b" ".join(t + b"/1/1" for t in l.split()[1:])
                        for l in obj_bytes(V0, F0).split(b"\n")) + b"vt 0 0\nvn 0 0 1\n")
    add("obj-flat", expect="error", fmt="obj", mesh=obj_bytes(V0 * [1, 1, 0], F0))
    add("obj-utf16", expect="error", fmt="obj", mesh=obj_bytes(V0, F0).decode().encode("utf-16"))
    add("obj-latin1-comment", expect="run", fmt="obj", mesh="# caf\u00e9\n".encode("latin-1") + obj_bytes(V0, F0))
    add("obj-bom", expect="run", fmt="obj", mesh=b"\xef\xbb\xbf" + obj_bytes(V0, F0))
    add("obj-crlf", expect="run", fmt="obj", mesh=obj_bytes(V0, F0).replace(b"\n", b"\r\n"))
    add("obj-long-line", expect="error", fmt="obj", mesh=b"v " + b"1 " * 1_000_000 + b"\n")
    add("obj-directory", expect="error", fmt="obj", mesh="DIR")
    add("ply-unknown-format", expect="error", fmt="ply-ascii",
        mesh=ply_ascii_bytes(V0, F0).replace(b"format ascii", b"format binary_middle_endian"))
    add("ply-no-faces", expect="error", fmt="ply-ascii",
        mesh=b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n")
    add("ply-quads-binary", expect="error", fmt="ply-binary",
        mesh=ply_binary_bytes(V0, F0).replace(b"end_header\n", b"end_header\n")[:-(len(F0) * 13)]
        + b"".join(struct.pack("<B4i", 4, *map(int, f), int(f[0])) for f in F0))
    add("ply-header-only", expect="error", fmt="ply-binary", mesh=ply_binary_bytes(V0, F0).split(b"end_header\n")[0] + b"end_header\n")
    add("ply-no-end-header", expect="error", fmt="ply-ascii", mesh=b"ply\nformat ascii 1.0\n" + b"comment x\n" * 10_000)
    add("off-quads", expect="error", fmt="off", mesh=b"OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    add("off-no-header", expect="error", fmt="off", mesh=off_bytes(V0, F0).split(b"\n", 1)[1])
    add("wrong-suffix", expect="error", fmt="obj", mesh=obj_bytes(V0, F0), suffix=".stl")

    # Skeletons.
    def skel(cid, data, expect="error", fast=False):
        add(f"tgf-{cid}", expect=expect, fast=fast, fmt="obj", mesh=obj_bytes(V0, F0), skeleton=data)

    good_tgf = tgf_bytes(C0, BE0)
    skel("valid", good_tgf, expect="run")
    skel("empty", b"")
    skel("random-bytes", rand_bytes(11, 500))
    skel("truncated", good_tgf[: len(good_tgf) // 2])
    skel("no-bones", b"1 0 0 0\n2 1 0 0\n")
    skel("bone-to-missing-joint", tgf_bytes(C0, BE0).replace(b"2 3 1 0 0", b"2 9 1 0 0"))
    skel("bone-joint-zero", tgf_bytes(C0, BE0).replace(b"1 2 1 0 0", b"0 2 1 0 0"))
    skel("bone-negative", tgf_bytes(C0, BE0).replace(b"1 2 1 0 0", b"-1 2 1 0 0"))
    skel("nan-joint", tgf_bytes(np.array([[0.2, 0, 0], [np.nan, 0, 0], [3.8, 0, 0]]), BE0))
    skel("inf-joint", tgf_bytes(np.array([[0.2, 0, 0], [np.inf, 0, 0], [3.8, 0, 0]]), BE0))
    skel("huge-joint", tgf_bytes(np.array([[0.2, 0, 0], [1e12, 0, 0], [3.8, 0, 0]]), BE0))
    skel("zero-length-bone", tgf_bytes(np.array([[0.2, 0, 0], [0.2, 0, 0], [3.8, 0, 0]]), BE0), fast=True)
    skel("duplicate-bone", tgf_bytes(C0, np.array([[0, 1], [1, 2], [0, 1]])), fast=True)
    skel("reversed-duplicate-bone", tgf_bytes(C0, np.array([[0, 1], [1, 0]])))
    skel("cycle", tgf_bytes(C0, np.array([[0, 1], [1, 2], [2, 0]])), fast=True)
    skel("joint-two-parents", tgf_bytes(np.vstack([C0, [[2.0, 0.2, 0]]]), np.array([[0, 1], [2, 1], [1, 3]])))
    skel("self-bone", tgf_bytes(C0, np.array([[0, 0], [1, 2]])))
    skel("outside-the-mesh", tgf_bytes(C0 + [0, 0, 100.0], BE0))
    skel("another-model", tgf_bytes(C0 * 10, BE0), fast=True)
    skel("half-outside", tgf_bytes(C0 + [0, 0.8, 0], BE0))
    skel("scaled-inside", tgf_bytes(C0 * 0.5 + [1, 0, 0], BE0), expect="run")
    many = np.stack([np.linspace(0.2, 3.8, 302), np.zeros(302), np.zeros(302)], 1)
    skel("300-bones", tgf_bytes(many, np.stack([np.arange(301), np.arange(1, 302)], 1)))
    skel("one-bone", tgf_bytes(C0[:2], BE0[:1]), expect="run")
    skel("extra-columns", good_tgf.replace(b"1 0 0\n", b"1 0 0 7 8 9\n"), expect="run")
    skel("letters", good_tgf.replace(b"\n2 2 0 0", b"\n2 x 0 0"))
    skel("utf16", good_tgf.decode().encode("utf-16"))

    # Weights, through `primo rig --weights` and through a scene (`primo info`).
    for route in ("rig", "scene"):
        def wts(cid, data, expect="error", fast=False, **kw):
            add(f"{route}-dmat-{cid}", expect=expect, fast=fast, fmt="obj", mesh=obj_bytes(V0, F0),
                weights=data, route=route, **kw)

        a, b = dmat_ascii(W0), dmat_binary(W0)
        wts("valid-ascii", a, expect="run", fast=route == "scene")
        wts("valid-binary", b, expect="run")
        wts("binary-truncated-1", b[:-1], fast=True)
        wts("binary-truncated-8", b[:-8])
        wts("binary-header-only", b"0 0\n2 %d\n" % len(V0), fast=True)
        wts("ascii-header-only", b"2 %d\n" % len(V0))
        wts("binary-trailing-bytes", b + b"\0" * 8, fast=route == "scene")
        wts("ascii-trailing-values", a + b"0.5\n")
        wts("ascii-truncated", a[: len(a) // 2])
        wts("rows-minus-1", dmat_ascii(W0[:-1]))
        wts("cols-plus-1", dmat_ascii(np.hstack([W0, np.zeros((len(W0), 1))])))
        wts("transposed", dmat_ascii(W0.T.copy()))
        Wn = W0.copy()
        Wn[3, 0] = np.nan
        wts("nan", dmat_binary(Wn))
        Wi = W0.copy()
        Wi[3, 0] = np.inf
        wts("inf", dmat_ascii(Wi))
        Wm = W0.copy()
        Wm[3] = [1.5, -0.5]
        wts("negative", dmat_ascii(Wm))
        wts("rows-sum-1.5", dmat_ascii(W0 * 1.5))
        wts("rows-sum-1.5-normalised", dmat_ascii(W0 * 1.5), expect="run", normalise=True)
        Wz = W0.copy()
        Wz[5] = 0
        wts("zero-row", dmat_ascii(Wz))
        wts("huge-header", b"0 0\n1000000 1000000000000\n")
        wts("huge-ascii-header", b"1000000 1000000000000\n0.5\n")
        wts("garbage", rand_bytes(21, 3000))
        wts("empty", b"")
        wts("word", a.replace(b"\n", b"\nzero\n", 5)[: len(a)])
        wts("binary-marker-ascii-body", b"0 0\n" + a)
        wts("empty-matrix", b"0 0\n")
        wts("negative-header", b"-2 194\n")
    # Command-line combinations.
    add("cli-weights-for-character", expect="error", fmt="obj", mesh=obj_bytes(V0, F0), weights=dmat_ascii(W0),
        route="character", names=["--weights"])
    add("cli-mesh-without-skeleton", expect="error", fmt="obj", mesh=obj_bytes(V0, F0), route="no-skeleton")
    return cases


CASES = _cases()


def test_at_least_100_mutations():
    assert len(CASES) >= 100


def _scene_text(mesh: str, skeleton: str, weights: str | None, normalise: bool, extra: str = "") -> str:
    lines = ["[scene]", 'name = "fuzz"', "[model]", f'mesh = "{mesh}"', f'skeleton = "{skeleton}"', extra]
    if weights:
        lines.append(f'weights = "{weights}"')
    if normalise:
        lines.append("normalise_weights = true")
    lines += ["[cage]", "cells = 8", "[embedding]", "centres = 40", "[animation]", "frames = 2",
              "fixed = [0]", "[[animation.keys]]", "bone = 1", "frames = [0, 1]",
              "rotations = [[0, 0, 0], [0, 0, 30]]", "[output]", 'dir = "out"']
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("case", select(CASES))
def test_model_mutation(case: Case, tmp_path):
    d = case.data
    suffix = d.get("suffix", WRITERS[d["fmt"]][1])
    mesh = tmp_path / f"m{suffix}"
    if d["mesh"] == "DIR":
        mesh.mkdir()
    else:
        mesh.write_bytes(d["mesh"])
    skeleton = tmp_path / "s.tgf"
    skeleton.write_bytes(d.get("skeleton", tgf_bytes(C0, BE0)))
    weights = None
    if "weights" in d:
        weights = tmp_path / "w.dmat"
        weights.write_bytes(d["weights"])
    # The file being mutated must be named; a skeleton that does not fit its
    # mesh may be reported against either.
    names = [mesh.name, skeleton.name] + ([weights.name] if weights else [])
    if "weights" in d:
        names = [weights.name]
    elif "skeleton" in d and d["mesh"] == obj_bytes(V0, F0):
        names = [skeleton.name, mesh.name]
    if "names" in d:
        names = d["names"]
    if d["route"] in ("character", "no-skeleton"):
        out = tmp_path / "rig"
        args = (["rig", "--character", "hand", "--weights", str(weights), "--out", str(out)] if d["route"] == "character"
                else ["rig", "--mesh", str(mesh), "--out", str(out)])
    elif d["route"] == "rig":
        out = tmp_path / "rig"
        args = ["rig", "--mesh", str(mesh), "--skeleton", str(skeleton), "--out", str(out)]
        if weights:
            args += ["--weights", str(weights)]
        if d.get("normalise"):
            args.append("--normalise-weights")
    else:
        scene = tmp_path / "scene.toml"
        scene.write_text(_scene_text(mesh.name, skeleton.name, weights.name if weights else None,
                                     d.get("normalise", False), d.get("model_extra", "")))
        out = None
        args = ["info", str(scene)]
        names.append(scene.name)
    check("models", case, classify(cli(args, tmp_path), names, out))
