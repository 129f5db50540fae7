"""Voxel cage: coverage of the surface, adjacency, lookup, point motion, bad input."""
import numpy as np
import pytest

from embedding.surface import check_closed
from meshes import box_cage, grid_surface
from primo.cage import TrilinearEmbedding, cells_in_box, point_cells, rigid_transform_points, voxelize
from primo.energy import rodrigues


def l_shape():
    m = np.zeros((4, 3, 2), bool)
    m[:, 0, :] = True
    m[0, :, :] = True
    return grid_surface(m, 1.0, origin=(0.1, -0.3, 0.2))


def surface_samples(V, F, k=20, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.random((len(F), k, 2))
    flip = u.sum(-1) > 1
    u[flip] = 1 - u[flip]
    T = V[F]
    return (T[:, None, 0] + u[..., :1] * (T[:, None, 1] - T[:, None, 0]) + u[..., 1:] * (T[:, None, 2] - T[:, None, 0])).reshape(-1, 3)


def test_box_voxelisation_counts_and_faces():
    V, F = grid_surface(np.ones((4, 2, 1), bool), 1.0)
    c = voxelize(V, F, h=0.5)
    assert c.n_cells == 8 * 4 * 2
    assert c.n_faces == 7 * 4 * 2 + 8 * 3 * 2 + 8 * 4 * 1
    # every face joins neighbours one cell apart along its axis
    d = c.ijk[c.faces[:, 1]] - c.ijk[c.faces[:, 0]]
    assert np.array_equal(d, np.eye(3, dtype=int)[c.face_axis])
    assert np.allclose(np.linalg.norm(c.centres[c.faces[:, 1]] - c.centres[c.faces[:, 0]], axis=1), c.h)


@pytest.mark.parametrize("h", [0.37, 0.7, 1.3])
def test_every_surface_point_lies_in_a_kept_cell(h):
    V, F = l_shape()
    c = voxelize(V, F, h=h)
    P = np.concatenate([V, surface_samples(V, F)])
    cells = point_cells(c, P)
    lo = c.origin + c.ijk[cells] * c.h
    assert ((P >= lo - 1e-9) & (P <= lo + c.h + 1e-9)).all()


def test_cell_count_by_cells_per_axis_and_inside_cells_kept():
    V, F = l_shape()
    c = voxelize(V, F, cells_per_axis=12)
    assert np.isclose(c.h, 4.0 / 12)
    # a point deep inside the solid part lies in a kept cell, one outside the L's notch does not
    assert point_cells(c, np.array([[0.6, 0.2, 1.2]]))[0] >= 0
    assert point_cells(c, np.array([[3.0, 2.5, 1.2]]), outside="minus_one")[0] == -1


def test_point_lookup_outside_raises():
    V, F = l_shape()
    c = voxelize(V, F, h=0.5)
    with pytest.raises(ValueError, match="P:.*no cage cell"):
        point_cells(c, np.array([[100.0, 0, 0]]))


def test_open_mesh_is_an_error():
    V, F = l_shape()
    with pytest.raises(ValueError, match="F must be a closed, edge-manifold surface"):
        voxelize(V, F[1:], h=0.5)
    with pytest.raises(ValueError, match=r"edges are not shared by exactly two triangles \(e\.g\. edge \(\d+, \d+\) used 1 times\)"):
        check_closed(F[:-3])


def test_cell_size_too_large_and_too_small():
    V, F = grid_surface(np.ones((1, 1, 1), bool), 1.0)
    with pytest.raises(ValueError, match="h: .*at least two"):
        voxelize(V, F, h=5.0)
    with pytest.raises(ValueError, match="h: .*memory bound"):
        voxelize(V, F, h=1e-3)
    with pytest.raises(ValueError, match="h, cells_per_axis"):
        voxelize(V, F)


def test_disconnected_cells_error_says_where_and_option_keeps_largest():
    m = np.zeros((7, 2, 2), bool)
    m[:3] = True  # the gap of three cells: touching keeps one beside each block, the middle stays empty
    m[6:] = True
    V, F = grid_surface(m, 1.0)
    with pytest.raises(ValueError, match=r"cell \d+ at centre \(5\.5"):
        voxelize(V, F, h=1.0)
    c = voxelize(V, F, h=1.0, disconnected="largest")
    assert c.n_cells == 16
    assert voxelize(V, F, h=1.0, disconnected="keep").n_cells == 24


def test_rigid_and_trilinear_point_motion():
    V, F = l_shape()
    c = voxelize(V, F, h=0.5)
    n = c.n_cells
    P = surface_samples(V, F, 3)
    I = np.tile(np.eye(3), (n, 1, 1))
    emb = TrilinearEmbedding(c, P)
    assert np.allclose(emb(I, np.zeros((n, 3))), P, atol=1e-12)
    # one global rigid motion: both embeddings reproduce it exactly
    Rg = rodrigues(np.array([0.3, -0.5, 0.9]))
    tg = np.array([1.0, 2.0, -3.0])
    t = c.centres @ Rg.T + tg - c.centres
    R = np.tile(Rg, (n, 1, 1))
    want = P @ Rg.T + tg
    assert np.allclose(rigid_transform_points(c, R, t, P), want, atol=1e-12)
    assert np.allclose(emb(R, t), want, atol=1e-12)
    assert (emb.corner_jacobian_dets(R, t) > 0.999).all()


def test_box_cage_and_region_selection():
    c = box_cage((3, 2, 2), h=2.0)
    assert c.n_cells == 12 and c.n_faces == 2 * 2 * 2 + 3 * 1 * 2 + 3 * 2 * 1
    assert len(cells_in_box(c, hi=(2.0, 10, 10))) == 4


@pytest.mark.parametrize("name,cells", [("armadillo", 24), ("hand", 40)])
def test_cell_centres_inside_agree_with_open3d_ray_casting(name, cells):
    """The cage's exact column parity against an independent test: Open3D's ray-cast occupancy."""
    from meshes import open3d_inside
    from primo.cage import _centres_inside
    from primo.models.catalogue import character_model

    m = character_model(name, None)
    h = float(np.ptp(m.V, 0).max()) / cells
    shape = np.maximum(1, np.ceil(np.ptp(m.V, 0) / h - 1e-9)).astype(np.int64)
    P = m.V.min(0) + (np.indices(tuple(shape)).reshape(3, -1).T + 0.5) * h
    ref = open3d_inside(m.V, m.F, P)
    got = _centres_inside(m.V, m.F, m.V.min(0), h, shape)
    assert got.sum() > 50 and (got == ref).all()
