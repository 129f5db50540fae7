"""The renderer (raster and matplotlib backends): sizes, overlays, grids, input checks."""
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


# ----------------------------------------------------------------------------- the raster backend
def _sphere():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def test_raster_fill_matches_the_numpy_reference_and_keeps_the_nearest():
    from primo.raster import _fill_triangles_py, fill_triangles

    rng = np.random.default_rng(3)
    k, H, W = 60, 48, 64
    xy = rng.uniform(-8, 72, (k, 3, 2))
    z = rng.uniform(0, 1, (k, 3))
    col = rng.integers(0, 256, (k, 3)).astype(np.uint8)
    out = []
    for fill in (fill_triangles, _fill_triangles_py):
        zb, img = np.full((H, W), -np.inf, np.float32), np.zeros((H, W, 3), np.uint8)
        fill(xy, z, col, zb, img)
        out.append((zb, img))
    (za, ia), (zr, ir) = out
    assert np.mean(np.any(ia != ir, axis=2)) < 2e-3  # identical up to a pixel centre on an edge
    assert np.isfinite(za).mean() > 0.3
    # Depth decides, not order: a near square drawn first stays on top of a far one drawn later.
    sq = np.array([[[2, 2], [30, 2], [30, 30]], [[2, 2], [30, 30], [2, 30]]], float)
    for near_first in (True, False):
        zs = np.array([[1.0] * 3] * 2 + [[0.0] * 3] * 2)
        xy2, cols = np.concatenate([sq, sq]), np.array([[255, 0, 0]] * 2 + [[0, 0, 255]] * 2, np.uint8)
        if not near_first:
            zs, xy2, cols = zs[::-1], xy2[::-1], cols[::-1]
        zb, img = np.full((32, 32), -np.inf, np.float32), np.zeros((32, 32, 3), np.uint8)
        fill_triangles(xy2, zs, cols, zb, img)
        assert (img[5:28, 5:28] == [255, 0, 0]).all()


def test_raster_and_matplotlib_backends_cover_the_same_pixels(tmp_path):
    V, F = _sphere()
    masks = []
    for b in ("raster", "matplotlib"):
        p = render_mesh(tmp_path / f"{b}.png", V, F, vertex_labels=(V[:, 0] > 0).astype(int), size=(160, 120),
                        view_titles=False, backend=b)
        img = imread(p)[..., :3]
        assert img.shape[:2] == (120, 160)
        masks.append(np.abs(img - 1.0).max(axis=2) > 0.05)  # not white: the model
    a, m = masks
    assert a.sum() > 0.1 * a.size
    assert np.logical_xor(a, m).sum() < 0.03 * (a | m).sum()  # same silhouette up to its anti-aliased rim
    # The domains are there: both colours of the two labels appear in the raster picture.
    img = imread(tmp_path / "raster.png")[..., :3]
    assert len(np.unique(np.round(img[a] * 8), axis=0)) > 4
    with pytest.raises(ValueError, match="backend"):
        render_mesh(tmp_path / "x.png", V, F, backend="vtk")


def test_raster_overlays_timings_and_determinism(tmp_path):
    from primo.render import render_timings

    V, F = _sphere()
    kw = dict(vertex_labels=np.arange(len(V)) % 3, ghost=V * 1.1, points=V[::10], lines=np.stack([V[:5], V[5:10]], 1),
              skeleton=(V[:3], np.array([[0, 1], [1, 2]])), views=("front", "three_quarter"), size=(300, 150),
              title="sphere")
    a = render_mesh(tmp_path / "a.png", V, F, **kw).read_bytes()
    assert render_mesh(tmp_path / "b.png", V, F, **kw).read_bytes() == a
    plain = imread(render_mesh(tmp_path / "c.png", V, F, vertex_labels=kw["vertex_labels"], views=kw["views"],
                               size=(300, 150), title="sphere"))
    assert np.abs(imread(tmp_path / "a.png") - plain).max() > 0.3  # the overlays and the ghost show
    t = render_timings(tmp_path / "t.png", {"solve": [3.0, 5.0, np.nan, 40.0], "embed": [0.2, 0.3, 0.25, 0.0]},
                       title="timings")
    img = imread(t)
    assert img.shape[:2] == (400, 800) and img[..., :3].std() > 0.05
    assert render_timings(tmp_path / "t2.png", {"solve": [3.0, 5.0, np.nan, 40.0], "embed": [0.2, 0.3, 0.25, 0.0]},
                          title="timings").read_bytes() == t.read_bytes()


def test_render_imports_no_matplotlib():
    import subprocess
    import sys

    import tempfile

    code = ("import sys, numpy as np; from primo.render import render_mesh; "
            "render_mesh(sys.argv[1], np.eye(3), np.array([[0, 1, 2]]), cull=False); "
            "print('matplotlib' in sys.modules)")

    with tempfile.TemporaryDirectory() as d:
        out = subprocess.run([sys.executable, "-c", code, d + "/t.png"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_png_writer_round_trips():
    import io

    from PIL import Image

    from primo.raster import to_png

    a = np.random.default_rng(0).integers(0, 256, (7, 13, 3)).astype(np.uint8)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(to_png(a)))), a)
    assert to_png(Image.fromarray(a)) == to_png(a)
    with pytest.raises(ValueError, match="RGB"):
        to_png(a[..., 0])
