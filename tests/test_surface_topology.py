"""Mesh topology of embedding.surface, the one mesh validator, and the one thread limit, against plain formulas."""
import numpy as np
import pytest
from threadpoolctl import threadpool_info

from embedding._validate import as_mesh
from embedding.surface import (check_closed, crop_faces, edge_use_counts, half_edges, signed_volume, unique_edges,
                               vertex_components)
from primo.models.characters import uv_sphere
from primo.threads import thread_limit


def _two_tetrahedra():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return np.vstack([V, V + 5]), np.vstack([F, F + 4])


def test_edges_counts_and_components_match_a_dictionary_count():
    V, F = _two_tetrahedra()
    he = half_edges(F)
    assert he.shape == (3 * len(F), 2) and np.array_equal(he[: len(F)], F[:, :2])
    uses = {}
    for a, b in he.tolist():
        uses.setdefault((min(a, b), max(a, b)), []).append(1 if a < b else -1)
    E, count, balance = edge_use_counts(F, len(V))
    assert [tuple(e) for e in E.tolist()] == sorted(uses)
    assert count.tolist() == [len(uses[k]) for k in sorted(uses)]
    assert balance.tolist() == [sum(uses[k]) for k in sorted(uses)] == [0] * len(uses)  # consistently oriented
    assert np.array_equal(unique_edges(F), E)
    n, lab = vertex_components(F, len(V))
    assert n == 2 and len(set(lab[:4])) == 1 and len(set(lab[4:])) == 1 and lab[0] != lab[4]
    check_closed(F)
    with pytest.raises(ValueError, match=r"^F must be a closed, edge-manifold surface: 3 edges"):
        check_closed(F[1:])


def test_crop_faces_keeps_whole_triangles_and_reindexes():
    V, F = uv_sphere(6)
    keep = V[:, 2] > 0.2
    Fs, ids = crop_faces(F, keep)
    inside = [f for f in F.tolist() if all(keep[f])]
    assert np.array_equal(ids[Fs], np.array(inside)) and np.array_equal(ids, np.unique(inside))
    assert keep[ids].all()


def test_signed_volume_of_a_sphere_and_its_flip():
    V, F = uv_sphere(40)
    v = signed_volume(V, F)
    assert 0.97 * 4 / 3 * np.pi < v < 4 / 3 * np.pi  # an inscribed polyhedron, outward
    assert signed_volume(V, F[:, ::-1]) == pytest.approx(-v)


@pytest.mark.parametrize("V, F, message", [
    (np.zeros((0, 3)), [[0, 1, 2]], r"^m\.obj: mesh is empty \(0 vertices, 1 triangles\)$"),
    (np.zeros((4, 3)), [[0, 1, 2, 3]], r"^m\.obj: faces must have shape \(f, 3\) \(a triangle mesh\), got \(1, 4\)$"),
    (np.zeros((4, 2)), [[0, 1, 2]], r"^m\.obj: vertices must have shape \(k, 3\), got \(4, 2\)$"),
    ([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]], [[0, 1, 2]], r"^m\.obj: vertices contains NaN or infinite values \(first: row 2\)$"),
    (np.zeros((3, 3)), [[0.0, 1.0, 2.0]], r"^m\.obj: faces must be an integer array, got dtype float64$"),
    (np.zeros((3, 3)), [[0, 1, 3]], r"^m\.obj: faces indices must lie in 0\.\.2, got 0\.\.3$"),
])
def test_one_validator_one_style(V, F, message):
    with pytest.raises(ValueError, match=message):
        as_mesh(V, F, name="m.obj")
    with pytest.raises(ValueError, match=r"^(V|F|V, F) "):  # unnamed: the arrays by their names
        as_mesh(V, F)


def test_as_mesh_returns_contiguous_float64_and_int64():
    V, F = as_mesh(np.zeros((3, 3), np.float32)[:, ::1], np.array([[0, 1, 2]], np.int32), min_vertices=3)
    assert V.dtype == np.float64 and F.dtype == np.int64 and V.flags.c_contiguous and F.flags.c_contiguous
    with pytest.raises(ValueError, match=r"^V must have at least 4 rows, got 3$"):
        as_mesh(V, F, min_vertices=4)


def test_thread_limit_means_every_pool_to_n():
    before = {p["filepath"]: p["num_threads"] for p in threadpool_info()}
    assert before  # numpy's BLAS at least
    with thread_limit(1):
        assert all(p["num_threads"] == 1 for p in threadpool_info())
    assert {p["filepath"]: p["num_threads"] for p in threadpool_info()} == before
    with thread_limit(0):  # 0: the libraries' default, untouched
        assert {p["filepath"]: p["num_threads"] for p in threadpool_info()} == before
