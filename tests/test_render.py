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


def test_large_mesh_is_fast(tmp_path):
    import time

    import igl  # noqa: F401
    from skimage.measure import marching_cubes

    x = np.linspace(-1, 1, 80)
    X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
    Vg, Fg, _, _ = marching_cubes(X**2 + Y**2 + Z**2 - 0.8, 0.0)
    assert len(Fg) > 40000
    t = time.perf_counter()
    render_mesh(tmp_path / "big.png", Vg, Fg.astype(np.int64), views=("front", "side"), size=(600, 300))
    assert time.perf_counter() - t < 6.0
