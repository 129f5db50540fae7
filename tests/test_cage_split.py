"""Topology-aware cage: voxels split into one cell per piece of solid, so parts a fraction of a cell apart stay apart."""
import warnings

import numpy as np
import pytest

from meshes import capsule_bar, grid_surface
from primo.cage import (CageWarning, TrilinearEmbedding, point_cells, rigid_transform_points, surface_point_cells,
                        voxelize)
from primo.energy import CouplingEnergy, rodrigues
from primo.pieces import column_crossings
from primo.solver import PrimoSolver

# the coupling-energy checks of the existing suite, run again here on a split cage (fixture below)
from test_energy import (test_face_integral_matches_quadrature, test_gauss_newton_blocks_are_2_JtWJ,  # noqa: F401
                         test_gauss_newton_plus_geometric_stiffness_is_the_exact_hessian,
                         test_global_rigid_motion_has_zero_energy, test_gradient_matches_finite_differences)


def u_tube(length=2.0, radius=0.12, gap=0.012, n_around=24, n_along=80, n_bend=24):
    """Two parallel round arms along +X, ``gap`` apart, joined at x <= 0 by a half-torus bend; closed."""
    R = radius + gap / 2  # centre-line radius of the bend
    xs = np.linspace(length, 0.0, n_along, endpoint=False)
    path = [np.stack([xs, np.full_like(xs, R), 0 * xs], 1)]
    th = np.linspace(np.pi / 2, 3 * np.pi / 2, n_bend + 1)
    path.append(np.stack([R * np.cos(th), R * np.sin(th), 0 * th], 1))
    path.append(np.stack([xs[::-1][1:], np.full(n_along - 1, -R), np.zeros(n_along - 1)], 1))
    path = np.concatenate(path)
    T = np.gradient(path, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    Z = np.array([0.0, 0.0, 1.0])
    N = np.cross(Z, T)
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    V = (path[:, None] + radius * (np.cos(a)[None, :, None] * Z + np.sin(a)[None, :, None] * N[:, None])).reshape(-1, 3)
    m = len(path)
    V = np.vstack([V, path[0] + radius * 0.5 * T[0] * -1, path[-1] + radius * 0.5 * T[-1]])
    F = []
    for i in range(m - 1):
        for j in range(n_around):
            p, q = i * n_around + j, i * n_around + (j + 1) % n_around
            F += [[p, p + n_around, q], [q, p + n_around, q + n_around]]
    s, e = len(V) - 2, len(V) - 1
    last = (m - 1) * n_around
    for j in range(n_around):
        F.append([s, j, (j + 1) % n_around])
        F.append([e, last + (j + 1) % n_around, last + j])
    F = np.array(F)
    # orient outwards
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum()
    return V, (F if vol > 0 else F[:, ::-1])


def quiet_voxelize(*a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CageWarning)
        return voxelize(*a, **k)


def bend_one_arm(cage, V, length=2.0, root=0.3, bend_from=0.5):
    """Fix the bend and both roots, turn the +Y arm beyond ``bend_from`` by 90 degrees; cell motions."""
    x, y = cage.anchors[:, 0], cage.anchors[:, 1]
    fixed = np.flatnonzero(x < root)
    drive = np.flatnonzero((x > bend_from) & (y > 0))
    R = rodrigues(np.array([0.0, 0.0, np.pi / 2]))
    pivot = np.array([bend_from, y[drive].mean(), 0.0])
    hc = np.concatenate([fixed, drive])
    hR = np.concatenate([np.tile(np.eye(3), (len(fixed), 1, 1)), np.tile(R, (len(drive), 1, 1))])
    c = cage.centres[drive]
    ht = np.concatenate([np.zeros((len(fixed), 3)), (c - pivot) @ R.T + pivot - c])
    res = PrimoSolver(cage, hc).solve(hR, ht)
    assert res.converged
    return res


@pytest.mark.parametrize("gap_in_widths", [1 / 20])
def test_parallel_arms_a_fraction_of_a_cell_apart_stay_apart(gap_in_widths):
    r = 0.12
    V, F = u_tube(radius=r, gap=2 * r * gap_in_widths)
    c = quiet_voxelize(V, F, cells_per_axis=24)
    assert 2 * r * gap_in_widths < 0.3 * c.h  # the gap is a fraction of a cell
    assert c.pieces is not None and c.report["split_voxels"] > 10
    held = np.flatnonzero((V[:, 1] < 0) & (V[:, 0] > 0.3))
    res = bend_one_arm(c, V)
    rigid = rigid_transform_points(c, res.R, res.t, V, c.vertex_cells)
    tri = TrilinearEmbedding(c, V, cells=c.vertex_cells)(res.R, res.t)
    for W in (rigid, tri):
        assert np.linalg.norm(W[held] - V[held], axis=1).max() < 1e-3 * 2.0
        # the bent arm did bend: its tip swung by about its length
        tip = np.flatnonzero((V[:, 1] > 0) & (V[:, 0] > 1.9))
        assert np.linalg.norm(W[tip] - V[tip], axis=1).min() > 1.0
    # one cell per voxel glues the arms: the held one is dragged along (the test can fail)
    c0 = quiet_voxelize(V, F, cells_per_axis=24, split=False)
    res0 = bend_one_arm(c0, V)
    W0 = rigid_transform_points(c0, res0.R, res0.t, V, c0.vertex_cells)
    assert np.linalg.norm(W0[held] - V[held], axis=1).max() > 0.1 * 2.0


def test_glued_arms_are_reported_with_where():
    V, F = u_tube(gap=0.012)
    with pytest.warns(CageWarning, match=r"cell \d+ at \(-?\d"):
        c0 = voxelize(V, F, cells_per_axis=24, split=False)
    assert len(c0.report["glued"]) > 5
    # a gap below the sample spacing (h / 12) cannot be resolved either: said, not hidden
    Vt, Ft = u_tube(gap=1e-4)
    with pytest.warns(CageWarning, match="cannot resolve.*samples 0.00"):
        c = voxelize(Vt, Ft, cells_per_axis=24)
    assert c.report["glued"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", CageWarning)
        c = voxelize(V, F, cells_per_axis=24)
    assert c.report["glued"] == []


def test_no_arm_vertex_shares_a_cell_with_the_other_arm():
    V, F = u_tube(gap=0.012)
    c = quiet_voxelize(V, F, cells_per_axis=24)
    arm = np.where(V[:, 0] > 0.2, np.sign(V[:, 1]), 0)
    vc = c.vertex_cells
    assert not np.intersect1d(vc[arm > 0], vc[arm < 0]).size
    # two points one either side of the gap, inside one voxel, go to different cells
    P = np.array([[1.0, 0.006 + 0.03, 0.0], [1.0, -0.006 - 0.03, 0.0]])
    a, b = point_cells(c, P)
    assert (c.ijk[a] == c.ijk[b]).all() or a != b
    assert a != b
    # no coupled face joins the two arms
    side = np.sign(c.anchors[:, 1]) * (c.anchors[:, 0] > 0.3)
    f = c.faces
    assert not ((side[f[:, 0]] * side[f[:, 1]]) < 0).any()


def test_hand_middle_finger_bent_leaves_the_neighbouring_fingers_still():
    from primo.models.characters import hand_like, nearest_bone
    from primo.models.weights import point_segment_distances

    m = hand_like()
    names = m.bone_names
    diag = np.linalg.norm(m.V.max(0) - m.V.min(0))
    knuckle = m.C[m.BE[names.index("middle_1"), 0]]
    vb = nearest_bone(m.V, m.C, m.BE)
    finger = {f: np.isin(vb, [names.index(f"{f}_{i}") for i in (1, 2, 3)]) for f in ("index", "ring", "middle")}
    drift = {}
    for split in (True, False):
        c = quiet_voxelize(m.V, m.F, cells_per_axis=24, split=split)
        D, _ = point_segment_distances(c.anchors, m.C[m.BE[:, 0]], m.C[m.BE[:, 1]])
        y = c.anchors[:, 1]
        web = knuckle[1] + 2 * c.h  # the palm: everything below the webs between the fingers
        fixed = np.flatnonzero(y < web)
        drive = np.flatnonzero((y >= web) & np.isin(D.argmin(1), [names.index(f"middle_{i}") for i in (1, 2, 3)]))
        R = rodrigues(np.array([np.pi / 3, 0.0, 0.0]))
        hc = np.concatenate([fixed, drive])
        hR = np.concatenate([np.tile(np.eye(3), (len(fixed), 1, 1)), np.tile(R, (len(drive), 1, 1))])
        cc = c.centres[drive]
        ht = np.concatenate([np.zeros((len(fixed), 3)), (cc - knuckle) @ R.T + knuckle - cc])
        res = PrimoSolver(c, hc).solve(hR, ht)
        assert res.converged
        for how, W in (("rigid", rigid_transform_points(c, res.R, res.t, m.V, c.vertex_cells)),
                       ("trilinear", TrilinearEmbedding(c, m.V, cells=c.vertex_cells)(res.R, res.t))):
            mv = np.linalg.norm(W - m.V, axis=1) / diag
            drift[split, how] = max(mv[finger["index"]].max(), mv[finger["ring"]].max())
            assert mv[finger["middle"]].max() > 0.2  # the middle finger did bend
    assert drift[True, "rigid"] <= 0.005 and drift[True, "trilinear"] <= 0.005, drift
    assert drift[False, "rigid"] > 0.05  # one cell per voxel drags them along


@pytest.mark.parametrize("make", ["bar", "box", "sphere"])
def test_a_model_without_close_parts_gets_the_same_cage_bit_for_bit(make):
    if make == "bar":
        V, F = capsule_bar(4.0, 0.5, 24, 64)
    elif make == "box":
        V, F = grid_surface(np.ones((4, 2, 3), bool), 0.5, origin=(0.1, 0.2, -0.3))
    else:
        import trimesh

        s = trimesh.creation.icosphere(2)
        V, F = np.asarray(s.vertices), np.asarray(s.faces)
    for n in (8, 17):
        a = voxelize(V, F, cells_per_axis=n)
        b = voxelize(V, F, cells_per_axis=n, split=False)
        assert a.pieces is None and a.report["split_voxels"] == 0
        for k in ("ijk", "centres", "faces", "face_axis", "grid", "vertex_cells"):
            assert np.array_equal(getattr(a, k), getattr(b, k)), k
        assert a.anchors is a.centres
        ea, eb = TrilinearEmbedding(a, V), TrilinearEmbedding(b, V)
        assert np.array_equal(ea.WA.toarray(), eb.WA.toarray())


def small_split_cage():
    m = np.zeros((8, 3, 2), bool)
    m[:2] = True  # a base
    m[:, 0] = True  # two arms one cell apart
    m[:, 2] = True
    V, F = grid_surface(m, 1.0, origin=(0.0, 0.0, 0.0))
    return quiet_voxelize(V, F, h=2.5), V, F


@pytest.fixture
def cage():
    c, _, _ = small_split_cage()
    assert c.pieces is not None
    return c


def test_small_split_cage_pieces_and_rigid_exactness(cage):
    c, V, F = small_split_cage()
    assert c.n_cells > c.report["cells_before_split"]
    n = c.n_cells
    Rg = rodrigues(np.array([0.3, -0.5, 0.9]))
    tg = np.array([1.0, 2.0, -3.0])
    t = c.centres @ Rg.T + tg - c.centres
    R = np.tile(Rg, (n, 1, 1))
    emb = TrilinearEmbedding(c, V, cells=c.vertex_cells)
    assert np.allclose(emb(np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3))), V, atol=1e-12)
    assert np.allclose(emb(R, t), V @ Rg.T + tg, atol=1e-12)
    assert np.allclose(rigid_transform_points(c, R, t, V, c.vertex_cells), V @ Rg.T + tg, atol=1e-12)
    # the same rigid motion on a few handles moves every cell rigidly
    hc = np.array([0, n - 1])
    res = PrimoSolver(c, hc).solve(R[hc], t[hc])
    assert res.converged and np.allclose(res.R, R, atol=1e-7) and np.allclose(res.t, t, atol=1e-6)
    assert CouplingEnergy(c).value(R, t) < 1e-26


def test_trilinear_nodes_are_shared_only_between_joined_pieces():
    V, F = u_tube(gap=0.012)
    c = quiet_voxelize(V, F, cells_per_axis=24)
    emb = TrilinearEmbedding(c, V, cells=c.vertex_cells)
    arms = 0
    for k0, k in zip(c.pieces.first, c.pieces.count):
        if c.anchors[k0, 0] < 3 * c.h:  # near the bend the two pieces are joined through the next voxel
            continue
        nodes = [set(emb.cell_nodes[k0 + p].tolist()) for p in range(k)]
        assert all(not (nodes[p] & nodes[q]) for p in range(k) for q in range(p + 1, k))
        arms += 1
    assert arms > 10
    # and the two arms' cells share no node at all
    side = np.sign(c.anchors[:, 1]) * (c.anchors[:, 0] > 3 * c.h)
    assert not set(emb.cell_nodes[side > 0].ravel()) & set(emb.cell_nodes[side < 0].ravel())


def test_surface_points_follow_their_triangles_corner():
    V, F = u_tube(gap=0.012)
    c = quiet_voxelize(V, F, cells_per_axis=24)
    rng = np.random.default_rng(0)
    fid = rng.integers(0, len(F), 500)
    B = rng.dirichlet(np.ones(3), 500)
    P = np.einsum("pk,pkd->pd", B, V[F[fid]])
    cells = surface_point_cells(c, P, F, fid, B)
    assert np.array_equal(cells, c.vertex_cells[F[fid, B.argmax(1)]])
    c0 = quiet_voxelize(V, F, cells_per_axis=24, split=False)
    assert np.array_equal(surface_point_cells(c0, P, F, fid, B), point_cells(c0, P))


def test_column_parity_is_exact_through_vertices_and_edges():
    m = np.zeros((3, 3, 3), bool)
    m[0] = True
    m[:, 0] = True
    m[1, 1, 1] = True
    V, F = grid_surface(m, 1.0)
    # columns exactly at integer x, y run through vertices and along edges of the mesh
    col, z = column_crossings(V, F, -0.5, -0.5, 1.0, 4, 4)
    cnt = np.bincount(col, minlength=16)
    assert (cnt % 2 == 0).all()
    # the symbolic rule equals a column displaced by (-eps^2, +eps)
    for i in range(4):
        for j in range(4):
            c2, z2 = column_crossings(V, F, i - 0.5 - 1e-9, j - 0.5 + 1e-6, 1.0, 1, 1)
            assert len(z2) == cnt[i * 4 + j], (i, j)


def test_column_parity_agrees_with_ray_casting():
    pytest.importorskip("open3d")
    from meshes import open3d_inside

    V, F = u_tube(gap=0.012, n_along=30)
    d = 0.013
    lo = V.min(0)
    nx, ny = int(np.ceil((V[:, 0].max() - lo[0]) / d)), int(np.ceil((V[:, 1].max() - lo[1]) / d))
    col, z = column_crossings(V, F, lo[0], lo[1], d, nx, ny)
    rng = np.random.default_rng(1)
    i, j = rng.integers(0, nx, 4000), rng.integers(0, ny, 4000)
    zq = rng.uniform(V[:, 2].min(), V[:, 2].max(), 4000)
    mine = np.array([(np.sum((col == a * ny + b) & (z < q)) % 2) == 1 for a, b, q in zip(i, j, zq)])
    P = np.stack([lo[0] + (i + 0.5) * d, lo[1] + (j + 0.5) * d, zq], 1)
    assert (mine == open3d_inside(V, F, P)).mean() > 0.999


def test_bad_sub_is_a_clear_error():
    V, F = capsule_bar()
    for bad in (1, 0, 2.5, True, 100):
        with pytest.raises(ValueError, match="sub:"):
            voxelize(V, F, cells_per_axis=8, sub=bad)


def test_pipeline_results_unchanged_without_close_parts(tmp_path, monkeypatch):
    import primo.pipeline as pc
    from primo.pipeline import pipeline_precompute
    from primo.run import write_mesh
    from primo.scene import load_scene

    V, F = capsule_bar(4.0, 0.5, 16, 40)
    write_mesh(tmp_path / "bar.obj", V, F)
    (tmp_path / "s.toml").write_text("""
[model]
mesh = "bar.obj"
joints = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
bones = [[0, 1], [1, 2]]
[cage]
cells = 12
[embedding]
centres = 60
[animation]
frames = 3
fixed = [0]
[[animation.keys]]
bone = 1
frames = [0, 2]
rotations = [[0, 0, 0], [0, 0, 60]]
[output]
meshes = "none"
""")
    out, used = {}, []
    orig = pc.voxelize
    monkeypatch.setenv("PRIMO_CACHE", "0")  # both cages built here, not one read back for the other
    for split in (True, False):
        monkeypatch.setattr(pc, "voxelize", lambda *a, split=split, **k: used.append(split) or orig(*a, split=split, **k))
        pipe = pipeline_precompute(load_scene(tmp_path / "s.toml"))
        out[split] = (pipe.handle_cells, pipe.centre_cells, [pipe.frame(f).V for f in range(3)])
    assert used == [True, False]
    assert np.array_equal(out[True][0], out[False][0]) and np.array_equal(out[True][1], out[False][1])
    assert all(np.array_equal(a, b) for a, b in zip(out[True][2], out[False][2]))


def test_a_link_thinner_than_the_samples_is_merged_and_said():
    m = np.zeros((48, 16, 16), bool)  # cells of 0.5: two blocks 4 apart, joined by a 0.5 x 0.5 rod
    m[:20] = True
    m[28:] = True
    m[20:28, 7, 7] = True  # y, z in [3.5, 4]: between the samples (spacing 2, at 1, 3, 5, 7)
    V, F = grid_surface(m, 0.5)
    with pytest.warns(CageWarning, match=r"thinner than the sub-voxel samples.*voxel at \(12"):
        c = voxelize(V, F, h=8.0, sub=4)
    assert c.report["merged_pieces"] == 1 and c.n_cells == 3


def test_a_sliver_across_a_voxel_boundary_does_not_glue():
    # at 64 cells a voxel boundary runs 0.0002 inside one arm: no voxel holds two sampled pieces,
    # but one cell per voxel couples that sliver's voxel (the other arm's) to the arm itself
    V, F = u_tube(gap=0.012)
    c0 = quiet_voxelize(V, F, cells_per_axis=64, split=False)
    assert c0.report["glued"]
    c = quiet_voxelize(V, F, cells_per_axis=64)
    assert c.pieces is not None and c.report["glued"] == []
    # no coupled face and no cell joins the arms (so bending one cannot move the other)
    side = np.sign(c.anchors[:, 1]) * (c.anchors[:, 0] > 0.3)
    assert not ((side[c.faces[:, 0]] * side[c.faces[:, 1]]) < 0).any()
    arm = np.where(V[:, 0] > 0.3, np.sign(V[:, 1]), 0)
    assert not np.intersect1d(c.vertex_cells[arm > 0], c.vertex_cells[arm < 0]).size
    assert ((side[c.vertex_cells] == arm) | (arm == 0) | (side[c.vertex_cells] == 0)).all()


# ----------------------------------------------------------------------------- a cage stored and read back

def assert_same_cage(a, b):
    import dataclasses

    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "pieces":
            assert (x is None) == (y is None)
            if x is not None:
                assert_same_cage(x, y)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


@pytest.mark.parametrize("split", [True, False])
def test_a_cage_read_back_from_its_arrays_is_the_same_cage(split):
    from primo.cage import cage_arrays, cage_from_arrays

    V, F = u_tube(gap=0.012)
    c = quiet_voxelize(V, F, cells_per_axis=24, split=split)
    assert (c.pieces is not None) == split and (c.report["glued"] != []) == (not split)
    a = {k: np.array(v) for k, v in cage_arrays(c).items()}  # copies: nothing shared with c
    assert_same_cage(c, cage_from_arrays(a))
    bad = dict(a, faces=a["faces"].astype(np.int32))
    with pytest.raises(ValueError, match="faces: int32"):
        cage_from_arrays(bad)
    with pytest.raises(ValueError, match="out of range"):
        cage_from_arrays(dict(a, faces=a["faces"] + c.n_cells))
    with pytest.raises(ValueError, match="not the arrays of a cage"):
        cage_from_arrays({k: v for k, v in a.items() if k != "grid"})


def test_a_scene_cage_is_built_once_and_read_back_with_its_warnings(tmp_path, monkeypatch, capsys):
    from primo import pipeline

    monkeypatch.setenv("PRIMO_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("PRIMO_CACHE", raising=False)
    V, F = u_tube(gap=1e-4)  # a gap the samples cannot resolve: the cage says so
    with pytest.warns(CageWarning, match="cannot resolve") as said:
        first = pipeline._cached_cage(V, F, cells_per_axis=24)
    built = [str(w.message) for w in said if w.category is CageWarning]
    entries = list((tmp_path / "cache" / "cages").glob("cage-*.npz"))
    assert len(entries) == 1 and not list((tmp_path / "cache").glob("models/*"))
    calls = []
    monkeypatch.setattr(pipeline, "voxelize", lambda *a, **k: calls.append(k))
    with pytest.warns(CageWarning, match="cannot resolve") as said:
        second = pipeline._cached_cage(V, F, cells_per_axis=24)
    assert not calls  # read back, not rebuilt
    assert [str(w.message) for w in said if w.category is CageWarning] == built
    assert_same_cage(first, second)
    assert first.report["glued"] and isinstance(second.report["glued"][0][1], tuple)
    # another size is another entry; a damaged entry is rebuilt, never used
    monkeypatch.setattr(pipeline, "voxelize", voxelize)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CageWarning)
        pipeline._cached_cage(V, F, cells_per_axis=20)
        assert len(list((tmp_path / "cache" / "cages").glob("cage-*.npz"))) == 2
        data = bytearray(entries[0].read_bytes())
        data[-10] ^= 1
        entries[0].write_bytes(bytes(data))
        capsys.readouterr()
        third = pipeline._cached_cage(V, F, cells_per_axis=24)
    assert "is damaged" in capsys.readouterr().err
    assert_same_cage(first, third)
