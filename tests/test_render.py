"""The matplotlib renderer: sizes, overlays, grids, input checks."""
import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
from matplotlib.image import imread  # noqa: E402

from primo.render import render_mesh, render_meshes_grid  # noqa: E402


def _octahedron():
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]], np.int64)
    return V, F


def test_render_size_and_content(tmp_path):
    V, F = _octahedron()
    p = render_mesh(tmp_path / "a" / "o.png", V, F, views=("front", "side", "top"), size=(420, 200),
                    vertex_labels=np.arange(6) % 3, points=V[:2], skeleton=(V[:2], np.array([[0, 1]])),
                    title="oct")
    assert p.exists() and p.stat().st_size > 0
    img = imread(p)
    assert img.shape[:2] == (200, 420)
    assert img[..., :3].std() > 0.01  # not blank
    assert not list((tmp_path / "a").glob(".*"))  # no temp file left behind


def test_render_deterministic(tmp_path):
    V, F = _octahedron()
    a = render_mesh(tmp_path / "a.png", V, F, scalars=V[:, 1], size=(100, 80))
    b = render_mesh(tmp_path / "b.png", V, F, scalars=V[:, 1], size=(100, 80))
    assert a.read_bytes() == b.read_bytes()


def test_grid(tmp_path):
    V, F = _octahedron()
    p = render_meshes_grid(tmp_path / "g.png", [(V, F), (V, F, "second"),
                                                (V, F, {"vertex_colors": np.abs(V)}, "third")],
                           views=("front", "iso"), size=(600, 240), title="grid")
    assert imread(p).shape[:2] == (240, 600)


def test_bad_input(tmp_path):
    V, F = _octahedron()
    with pytest.raises(ValueError, match="F indices"):
        render_mesh(tmp_path / "x.png", V, F + 10)
    with pytest.raises(ValueError, match="vertex_labels"):
        render_mesh(tmp_path / "x.png", V, F, vertex_labels=np.zeros(5, int))
    with pytest.raises(ValueError, match="V must"):
        render_mesh(tmp_path / "x.png", V[:, :2], F)
    with pytest.raises(ValueError, match="unknown view"):
        render_mesh(tmp_path / "x.png", V, F, views=("sideways",))
    with pytest.raises(ValueError, match="skeleton"):
        render_mesh(tmp_path / "x.png", V, F, skeleton=(V, np.array([[0, 9]])))
    assert not (tmp_path / "x.png").exists()


def test_large_mesh(tmp_path):
    from skimage.measure import marching_cubes

    x = np.linspace(-1, 1, 80)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    Vg, Fg, _, _ = marching_cubes(X**2 + Y**2 + Z**2 - 0.8, 0.0)
    assert len(Fg) > 40000
    lab = (Vg[:, 0] > 40).astype(int) + 2 * (Vg[:, 1] > 40)
    p = render_mesh(tmp_path / "big.png", Vg, Fg.astype(np.int64), views=("front", "side"), size=(600, 300),
                    vertex_labels=lab)
    assert imread(p).shape[:2] == (300, 600)


def _tri_areas(V, F):
    return 0.5 * np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def test_split_label_borders_exact():
    from primo.render import split_label_borders

    rng = np.random.default_rng(1)
    V = rng.normal(size=(40, 3))
    F = np.array([rng.choice(40, 3, replace=False) for _ in range(60)])
    lab = rng.integers(0, 3, size=40)
    Vx, Fx, parent, fl, S = split_label_borders(V, F, lab, with_map=True)
    assert np.array_equal(Vx[:40], V)
    assert np.allclose(S @ V, Vx, atol=1e-14)  # the map reproduces the split of any pose
    # The pieces tile every face: same vector area (so same orientation), piece by piece summed.
    A = _tri_areas(V, F)
    Ax = np.zeros_like(A)
    np.add.at(Ax, parent, _tri_areas(Vx, Fx))
    assert np.allclose(Ax, A, atol=1e-12)
    # Every piece of a face carries one of that face's corner labels, and each corner's piece contains it.
    L = lab[F]
    assert all(fl[k] in L[parent[k]] for k in range(len(Fx)))
    for k in range(len(Fx)):
        own = [c for c in F[parent[k]] if c in Fx[k]]
        assert all(lab[c] == fl[k] for c in own)
    # A single-label face is kept as it was.
    uni = (L[:, 0] == L[:, 1]) & (L[:, 1] == L[:, 2])
    assert np.bincount(parent, minlength=len(F))[uni].tolist() == [1] * int(uni.sum())
    # Two labels: 3 pieces; three labels: 6.
    three = (L[:, 0] != L[:, 1]) & (L[:, 1] != L[:, 2]) & (L[:, 2] != L[:, 0])
    counts = np.bincount(parent, minlength=len(F))
    assert set(counts[three]) <= {6} and set(counts[~uni & ~three]) <= {3}


def test_palette_never_repeats():
    from primo.render import label_colors

    C = label_colors(np.arange(300))
    assert len(np.unique(np.round(C, 6), axis=0)) == 300
    assert np.all((C >= 0) & (C <= 1))
    # the first 20 are tab20's, as before
    assert np.array_equal(label_colors(np.arange(3)), C[:3])
    with pytest.raises(ValueError, match="non-negative"):
        label_colors(np.array([-1, 0]))


def test_view_titles_in_words():
    from primo.render import view_title

    assert view_title("three_quarter") == "three-quarter"
    assert view_title((0, 0, -1)) == "front"  # the model faces -z by default
    assert view_title((0, 0, 1)) == "back"
    assert view_title((1, 0, -1)) in ("front-left", "front-right")
    assert view_title((-1, 0, -1)) != view_title((1, 0, -1))
    assert view_title((0, 1, 0)) == "top"
    assert view_title((0, 1, -1)) == "front, from above"
    assert view_title((1.0, 0.0, 0.25), front=(1, 0, 0)) == "front"


def test_grid_has_no_blank_panels(tmp_path):
    from primo.render import grid_columns

    assert grid_columns(4, 2) == 2 and grid_columns(3, 2) == 3 and grid_columns(6, 1) == 6
    assert grid_columns(8, 1) == 4 and grid_columns(7, 2) == 3
    V, F = _octahedron()
    # 5 items, 2 views, 3 per row: the second row's two items are centred.
    p = render_meshes_grid(tmp_path / "g.png", [(V, F)] * 5, views=("front", "side"), cell_size=(60, 60))
    img = imread(p)[..., :3]
    ink = (img < 0.95).any(axis=2)
    low = ink[img.shape[0] // 2:]
    cols = np.flatnonzero(low.any(axis=0))
    w = img.shape[1]
    assert abs((cols.min() + cols.max()) / 2 - w / 2) < 0.05 * w  # centred, not left-packed


def test_ghost_and_lines_show(tmp_path):
    from meshes import box_cage
    from primo.render import cage_lines

    V, F = _octahedron()
    a = imread(render_mesh(tmp_path / "a.png", V + [1.5, 0, 0], F, size=(200, 100)))
    b = imread(render_mesh(tmp_path / "b.png", V + [1.5, 0, 0], F, ghost=V, size=(200, 100)))
    assert np.abs(a - b).max() > 0.05  # the ghost adds pixels
    cage = box_cage((2, 1, 1))
    L = cage_lines(cage)
    assert L.shape == (10 * 4, 2, 3)  # 10 outer faces, 4 edges each
    assert np.allclose(np.sort(np.unique(L.reshape(-1, 3), axis=0)[:, 0]).min(), 0)
    c = imread(render_mesh(tmp_path / "c.png", V, F, lines=L, size=(200, 100)))
    assert c.shape[:2] == (100, 200)
    with pytest.raises(ValueError, match="ghost"):
        render_mesh(tmp_path / "x.png", V, F, ghost=V[:3])
    with pytest.raises(ValueError, match="lines"):
        render_mesh(tmp_path / "x.png", V, F, lines=np.zeros((3, 3)))


def test_frame_image():
    from primo.render import render_frame_image

    V, F = _octahedron()
    im = render_frame_image(V, F, labels=np.arange(6), ghost=V * 1.2, size=(120, 90), title="t")
    assert im.shape == (90, 120, 3) and im.dtype == np.uint8 and im.std() > 5
