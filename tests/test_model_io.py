"""Readers and checks of primo.models.io: every listed bad input gives a clear error."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from primo.data import shared_file
from primo.errors import InputError
from primo.models import io


def tetrahedron():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


def write_obj(path, V, F, extra=""):
    with open(path, "w") as fh:
        for v in V:
            fh.write("v %r %r %r\n" % tuple(map(float, v)))
        fh.write(extra)
        for f in F:
            fh.write("f " + " ".join(str(int(i) + 1) for i in f) + "\n")
    return path


def write_off(path, V, F):
    with open(path, "w") as fh:
        fh.write(f"OFF\n{len(V)} {len(F)} 0\n")
        for v in V:
            fh.write("%r %r %r\n" % tuple(map(float, v)))
        for f in F:
            fh.write(f"{len(f)} " + " ".join(str(int(i)) for i in f) + "\n")
    return path


def write_ply(path, V, F):
    with open(path, "wb") as fh:
        fh.write(
            f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {len(F)}\n"
            "property list uchar int vertex_indices\nend_header\n".encode()
        )
        for v in V:
            fh.write(struct.pack("<3f", *v))
        for f in F:
            fh.write(struct.pack("<B3i", 3, *f))
    return path


@pytest.mark.parametrize("writer,suffix", [(write_obj, ".obj"), (write_off, ".off"), (write_ply, ".ply")])
def test_read_formats_keep_vertex_order(tmp_path, writer, suffix):
    V, F = tetrahedron()
    rng = np.random.default_rng(0)
    perm = rng.permutation(4)
    V = V[perm]
    F = np.argsort(perm)[F]
    Vr, Fr = io.read_mesh(writer(tmp_path / f"m{suffix}", V, F))
    np.testing.assert_allclose(Vr, V, atol=1e-6)
    np.testing.assert_array_equal(Fr, F)


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        io.read_mesh(tmp_path / "nope.obj")
    (tmp_path / "m.stl").write_text("solid x\nendsolid x\n")
    with pytest.raises(InputError, match="unknown mesh format"):
        io.read_mesh(tmp_path / "m.stl")


def test_quads_are_not_a_triangle_mesh(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    path = tmp_path / "quad.obj"
    path.write_text("".join("v %g %g %g\n" % tuple(v) for v in V) + "f 1 2 3 4\n")
    with pytest.raises(InputError, match=r"quad\.obj(:\d+)?: not a triangle mesh"):
        io.read_mesh(path)
    off = tmp_path / "quad.off"
    off.write_text("OFF\n4 1 0\n" + "".join("%g %g %g\n" % tuple(v) for v in V) + "4 0 1 2 3\n")
    with pytest.raises(InputError, match="not a triangle mesh"):
        io.read_mesh(off)


def test_empty_mesh(tmp_path):
    path = tmp_path / "empty.obj"
    path.write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(InputError, match=r"empty\.obj: mesh is empty \(2 vertices, 0 triangles\)"):
        io.read_mesh(path)


def test_nan_coordinates():
    V, F = tetrahedron()
    V[2, 1] = np.nan
    with pytest.raises(InputError, match=r"^t\.obj: vertices contains NaN or infinite values \(first: row 2\)$"):
        io.check_mesh(V, F, name="t.obj")
    V[2, 1] = np.inf
    with pytest.raises(InputError, match="NaN or infinite"):
        io.check_mesh(V, F)


def test_index_out_of_range():
    V, F = tetrahedron()
    F[0, 0] = 7
    with pytest.raises(InputError, match=r"^mesh: faces indices must lie in 0\.\.3, got 0\.\.7$"):
        io.check_mesh(V, F)


def test_unreferenced_vertices_refused_or_cleaned():
    V, F = tetrahedron()
    V2 = np.vstack([V[:2], [[5.0, 5, 5]], V[2:]])
    F2 = np.where(F >= 2, F + 1, F)
    with pytest.raises(InputError, match="1 unreferenced vertices.*vertex 2.*repair the mesh"):
        io.check_mesh(V2, F2, name="u.obj")
    Vc, Fc, report = io.check_mesh(V2, F2, defects="clean")
    assert report.unreferenced == 1 and report.cleaned
    np.testing.assert_array_equal(Vc, V)
    np.testing.assert_array_equal(Fc, F)


def test_duplicate_vertices_refused_or_merged():
    V, F = tetrahedron()
    V2 = np.vstack([V, V[3:4]])  # vertex 4 is a copy of vertex 3
    F2 = F.copy()
    F2[3] = [1, 2, 4]
    with pytest.raises(InputError, match="1 duplicate vertices"):
        io.check_mesh(V2, F2)
    Vc, Fc, report = io.check_mesh(V2, F2, defects="clean")
    assert report.duplicate_vertices == 1
    assert len(Vc) == 4 and len(Fc) == 4


def test_open_mesh_refused_unless_allowed():
    V, F = tetrahedron()
    with pytest.raises(InputError, match=r"open\.obj: not closed \(3 boundary edges"):
        io.check_mesh(V, F[:3], name="open.obj")
    Vo, Fo, _ = io.check_mesh(V, F[:3], require_closed=False)
    assert len(Fo) == 3


def test_non_manifold_edge():
    V, F = tetrahedron()
    V2 = np.vstack([V, [[1.0, 1.0, 1.0]]])
    # A fin: a second pair of triangles on edge (1, 2) makes it used four times.
    F2 = np.vstack([F, [[1, 2, 4], [2, 1, 4]]])
    with pytest.raises(InputError, match="not manifold"):
        io.check_mesh(V2, F2)


def test_inconsistent_orientation():
    V, F = tetrahedron()
    F = F.copy()
    F[0] = F[0, ::-1]
    with pytest.raises(InputError, match="inconsistently oriented"):
        io.check_mesh(V, F)


def test_non_manifold_vertex():
    # Two tetrahedra sharing one vertex only: every edge is used twice, but the
    # shared vertex has two separate fans.
    V, F = tetrahedron()
    V2 = np.vstack([V, V[1:] * -1.0])
    F2 = np.vstack([F, np.where(F == 0, 0, F + 3)[:, ::-1]])
    with pytest.raises(InputError, match="not manifold at 1 vertices.*vertex 0"):
        io.check_mesh(V2, F2)


# ------------------------------------------------------------------ TGF


def test_read_tgf(tmp_path):
    path = tmp_path / "s.tgf"
    path.write_text("1 0 0 0\n2 0 1 0\n3 0 2 0 extra\n#\n1 2\n2 3 1 0 0\n#\n")
    C, BE = io.read_tgf(path)
    np.testing.assert_allclose(C, [[0, 0, 0], [0, 1, 0], [0, 2, 0]])
    np.testing.assert_array_equal(BE, [[0, 1], [1, 2]])


def test_tgf_bone_to_missing_joint(tmp_path):
    path = tmp_path / "bad.tgf"
    path.write_text("1 0 0 0\n2 1 0 0\n#\n1 2\n2 5\n#\n")
    with pytest.raises(InputError, match=r"bad\.tgf:5: bone refers to joint 5, which does not exist"):
        io.read_tgf(path)


def test_tgf_without_bones_or_garbage(tmp_path):
    path = tmp_path / "nob.tgf"
    path.write_text("1 0 0 0\n2 1 0 0\n")
    with pytest.raises(InputError, match="no bones"):
        io.read_tgf(path)
    path.write_text("1 0 zero 0\n#\n1 2\n")
    with pytest.raises(InputError, match=r"nob\.tgf:1: cannot read joint"):
        io.read_tgf(path)


def test_skeleton_self_bone():
    with pytest.raises(InputError, match="joins a joint to itself"):
        io.check_skeleton(np.zeros((2, 3)), np.array([[1, 1]]))


# ------------------------------------------------------------------ DMAT and weights


def write_dmat_ascii(path, M):
    rows, cols = M.shape
    with open(path, "w") as fh:
        fh.write(f"{cols} {rows}\n")
        for v in M.T.ravel():
            fh.write(f"{float(v)!r}\n")
    return path


def write_dmat_binary(path, M):
    rows, cols = M.shape
    with open(path, "wb") as fh:
        fh.write(b"0 0\n")
        fh.write(f"{cols} {rows}\n".encode())
        fh.write(np.asarray(M.T, dtype="<f8").tobytes())
    return path


@pytest.mark.parametrize("writer", [write_dmat_ascii, write_dmat_binary])
def test_read_dmat_both_kinds(tmp_path, writer):
    M = np.random.default_rng(1).random((7, 3))
    R = io.read_dmat(writer(tmp_path / "w.dmat", M))
    np.testing.assert_allclose(R, M, rtol=1e-15)


def test_dmat_garbage(tmp_path):
    path = tmp_path / "w.dmat"
    path.write_text("hello\n")
    with pytest.raises(InputError, match=r"w\.dmat: not a DMAT file"):
        io.read_dmat(path)


def test_weight_checks():
    W = np.full((4, 2), 0.5)
    assert io.check_weights(W, 4, 2).shape == (4, 2)
    with pytest.raises(InputError, match="3 rows for a mesh of 4 vertices"):
        io.check_weights(W[:3], 4, 2, name="w.dmat")
    with pytest.raises(InputError, match=r"4 rows for a mesh of 2 vertices \(transposed\?\)"):
        io.check_weights(np.full((4, 2), 0.5), 2)
    with pytest.raises(InputError, match="2 columns for a skeleton of 3 bones"):
        io.check_weights(W, 4, 3)
    Wn = W.copy()
    Wn[1] = [1.2, -0.2]
    with pytest.raises(InputError, match="negative weight -0.2 at row 1"):
        io.check_weights(Wn, 4, 2)
    Wt = W.copy()
    Wt[1] = [0.5 - 1e-9, 0.5 + 1e-9]
    Wt[2] = [1.0 + 1e-9, -1e-9]  # solver noise: clamped, accepted
    out = io.check_weights(Wt, 4, 2)
    assert out.min() >= 0
    Ws = W * 1.5
    with pytest.raises(InputError, match="row 0 sums to 1.5, not 1"):
        io.check_weights(Ws, 4, 2)
    np.testing.assert_allclose(io.check_weights(Ws, 4, 2, normalise=True).sum(1), 1)
    Wz = W.copy()
    Wz[3] = 0
    with pytest.raises(InputError, match="row 3 has no weight"):
        io.check_weights(Wz, 4, 2, normalise=True)
    Wnan = W.copy()
    Wnan[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        io.check_weights(Wnan, 4, 2)


def test_read_model_weights_must_fit(tmp_path):
    V, F = tetrahedron()
    mesh = write_obj(tmp_path / "t.obj", V, F)
    tgf = tmp_path / "t.tgf"
    tgf.write_text("1 0.2 0.2 0.2\n2 0.3 0.3 0.3\n#\n1 2\n")
    good = write_dmat_ascii(tmp_path / "good.dmat", np.ones((4, 1)))
    m = io.read_model(mesh, tgf, good)
    assert m.W.shape == (4, 1) and m.n_bones == 1
    bad = write_dmat_ascii(tmp_path / "bad.dmat", np.ones((4, 2)) / 2)
    with pytest.raises(InputError, match=r"bad\.dmat: 2 columns for a skeleton of 1 bones"):
        io.read_model(mesh, tgf, bad)


# ------------------------------------------------------------------ shared data


def test_shared_models_read_and_keep_weight_rows():
    arm = shared_file("libigl-tutorial-data/arm.obj")
    if arm is None:
        pytest.skip("../shared/data is absent: the shipped arm cannot be read")
    d = arm.parent
    m = io.read_model(arm, d / "arm.tgf", d / "arm-weights.dmat")
    assert m.V.shape == (8311, 3) and m.W.shape == (8311, 4)
    # Weight rows follow the file's vertex order: the shoulder bone dominates
    # near the shoulder end (-X), the last bone near the hand (+X).
    lo, hi = np.argmin(m.V[:, 0]), np.argmax(m.V[:, 0])
    assert np.argmax(m.W[lo]) == 0 and np.argmax(m.W[hi]) == 3
    e = io.read_model(d / "elephant.obj", d / "elephant.tgf", d / "elephant-weights.dmat")
    assert e.W.shape == (6034, 24)


def test_inside_out_mesh_is_flipped_and_reported():
    V, F = tetrahedron()
    Vc, Fc, report = io.check_mesh(V, F[:, ::-1])
    assert io.signed_volume(Vc, Fc) > 0
    assert any("inside out" in n for n in report.notes)


# ------------------------------------------------------------------ hostile files (issue 9)


def write_ply_ascii(path, V, F, nv=None, nf=None):
    with open(path, "w") as fh:
        fh.write(f"ply\nformat ascii 1.0\nelement vertex {len(V) if nv is None else nv}\nproperty float x\n"
                 f"property float y\nproperty float z\nelement face {len(F) if nf is None else nf}\n"
                 "property list uchar int vertex_indices\nend_header\n")
        fh.writelines("%r %r %r\n" % tuple(map(float, v)) for v in V)
        fh.writelines("3 %d %d %d\n" % tuple(map(int, f)) for f in F)
    return path


@pytest.mark.parametrize("nv,why", [(4 + 50, "truncated"), (3, "wrong counts"), (10**10, "truncated")])
def test_ply_header_counts_are_checked_against_the_file(tmp_path, nv, why):
    """Once a double free inside libigl's reader (header 272, file 222) and a hang (10^10)."""
    V, F = tetrahedron()
    path = write_ply_ascii(tmp_path / "c.ply", V, F, nv=nv)
    with pytest.raises(InputError, match=rf"c\.ply: the header announces {nv} vertex.*{why}"):
        io.read_mesh(path)


def test_binary_ply_truncated_or_trailing(tmp_path):
    V, F = tetrahedron()
    data = write_ply(tmp_path / "b.ply", V, F).read_bytes()
    (tmp_path / "b.ply").write_bytes(data[:-1])
    with pytest.raises(InputError, match=r"b\.ply: the header announces 4 face elements \(52 bytes\) but only 51"):
        io.read_mesh(tmp_path / "b.ply")
    (tmp_path / "b.ply").write_bytes(data + b"\0\0")
    with pytest.raises(InputError, match=r"b\.ply: 2 bytes after the elements"):
        io.read_mesh(tmp_path / "b.ply")


def test_obj_and_off_reader_errors(tmp_path):
    V, F = tetrahedron()
    p = tmp_path / "g.obj"
    p.write_bytes(bytes(range(256)))
    with pytest.raises(InputError, match=r"g\.obj: not a text OBJ file \(binary data at byte 0\)"):
        io.read_mesh(p)
    p.write_text("v 0 0 0\nv 1 0 x\n")
    with pytest.raises(InputError, match=r"g\.obj:2: 'x' is not a number"):
        io.read_mesh(p)
    off = write_off(tmp_path / "o.off", V, F)
    off.write_text(off.read_text().replace("4 4 0", "40 4 0"))
    with pytest.raises(InputError, match=r"o\.off: the header says 40 vertices and 4 faces but the file has only 8"):
        io.read_mesh(off)


def test_readers_agree_with_libigl_on_the_shipped_meshes():
    """An independent implementation: libigl's readers, on every shipped OBJ and OFF."""
    import igl

    names = ["armadillo_5k.obj", "libigl-tutorial-data/arm.obj", "libigl-tutorial-data/elephant.obj",
             "libigl-tutorial-data/decimated-knight.off", "derived/hand_surface.obj"]
    paths = [shared_file(n) for n in names]
    if any(p is None for p in paths):
        pytest.skip("../shared/data is absent: no shipped meshes to compare")
    for p in paths:
        V, F = io._READERS[p.suffix](p)
        Vi, Fi = igl.read_triangle_mesh(str(p))
        np.testing.assert_array_equal(V, Vi)
        np.testing.assert_array_equal(F, Fi)


@pytest.mark.parametrize("scale,match", [(1e150, r"beyond \+-1e\+09"), (1e-150, "span only")])
def test_coordinate_magnitudes_are_bounded(scale, match):
    """A mesh scaled by 1e150 once segfaulted inside igl.fast_winding_number."""
    V, F = tetrahedron()
    with pytest.raises(InputError, match=match):
        io.check_mesh(V * scale, F, name="s.obj")


@pytest.mark.parametrize("C,BE,match", [
    ([[0, 0, 0], [0, 0, 0], [1, 0, 0]], [[0, 1], [1, 2]], "bone 0 has zero length"),
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1], [1, 2], [0, 1]], "bones 0 and 2 both join joints 1 and 2"),
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1], [1, 2], [2, 0]], "the bones form a cycle"),
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], [[0, 1], [2, 3], [3, 1]], "joint 2 is the child of bones 0 and 2"),
])
def test_skeleton_must_be_a_tree_of_real_bones(C, BE, match):
    with pytest.raises(InputError, match=match):
        io.check_skeleton(np.array(C, float), np.array(BE))


def test_dmat_size_is_exact_on_every_route(tmp_path):
    M = np.random.default_rng(2).random((5, 2))
    b = write_dmat_binary(tmp_path / "b.dmat", M).read_bytes()
    cases = {
        "truncated.dmat": (b[:-3], "needs 80 bytes of values, the file holds 77 \\(truncated\\)"),
        "header.dmat": (b"0 0\n2 5\n", "the file holds 0 \\(truncated\\)"),
        "trailing.dmat": (b + b"\0", "the file holds 81 \\(trailing bytes\\)"),
        "ascii-header.dmat": (b"2 5\n", "announces 5 x 2 values but the file holds only 0 bytes"),
        "ascii-trailing.dmat": (write_dmat_ascii(tmp_path / "a.dmat", M).read_bytes() + b"1\n",
                                "5 x 2 = 10 values, the file holds 11 \\(trailing values\\)"),
    }
    for name, (data, match) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError, match=rf"{name}: .*{match}"):
            io.read_dmat(tmp_path / name)


def test_compiled_stderr_is_captured():
    import os

    with io.compiled_stderr() as captured:
        os.write(2, b"ReadPLY error: glued\x00\xff")
    assert captured[0].startswith("ReadPLY error: glued") and "\x00" not in captured[0]


# ------------------------------------------------------------------ rigging checks


def test_rig_refuses_a_component_no_bone_reaches():
    """Bone heat once wrote NaN weights (exit 0) for such a component."""
    from meshes import capsule_bar

    from primo.models.model import Model
    from primo.models.rig import rigged

    V, F = capsule_bar(n_around=8, n_along=10)
    V2, F2 = np.vstack([V, V + [0.0, 3.0, 0.0]]), np.vstack([F, F + len(V)])
    C = np.array([[0.2, 0, 0], [2.0, 0, 0], [3.8, 0, 0]])
    BE = np.array([[0, 1], [1, 2]])
    m = Model(V=V2, F=F2, C=C, BE=BE, name="two", source="two.obj")
    with pytest.raises(InputError, match=r"two\.obj: surface component 2 of 2 \(82 vertices, first vertex 82.*reached by no bone"):
        rigged(m)
    # A bone in each component: weights everywhere, finite, rows summing to 1.
    C4 = np.vstack([C, C + [0, 3, 0]])
    m = rigged(Model(V=V2, F=F2, C=C4, BE=np.array([[0, 1], [1, 2], [3, 4], [4, 5]]), source="two.obj"))
    assert np.isfinite(m.W).all()
    np.testing.assert_allclose(m.W.sum(1), 1)


def test_skeleton_fit_passes_shipped_pairs_and_refuses_a_foreign_skeleton():
    from primo.models.model import Model
    from primo.models.rig import check_skeleton_fits

    d = shared_file("libigl-tutorial-data/elephant.tgf")
    arm5k = shared_file("armadillo_5k.obj")
    hand = shared_file("derived/hand_surface.obj")
    if d is None or arm5k is None or hand is None:
        pytest.skip("../shared/data is absent: no shipped rigs to check")
    d = d.parent
    for mesh, tgf in [(d / "elephant.obj", d / "elephant.tgf"), (d / "arm.obj", d / "arm.tgf"), (hand, d / "hand.tgf")]:
        V, F = io.read_mesh(mesh)
        C, BE = io.read_tgf(tgf)
        # The elephant has two of its 25 joints just outside its skin: still a fit.
        assert check_skeleton_fits(Model(V=V, F=F, C=C, BE=BE, source=str(mesh))) > 0.95
    V, F = io.read_mesh(arm5k)
    C, BE = io.read_tgf(d / "elephant.tgf")
    with pytest.raises(InputError, match=r"armadillo_5k\.obj: the skeleton does not fit this mesh: 71% .*14\.6% of the model's size outside"):
        check_skeleton_fits(Model(V=V, F=F, C=C, BE=BE, source=str(arm5k)))
