"""Measures of the reproductions on cases with known answers."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from primo.errors import InputError
from primo.pipeline import FrameResult
from embedding.domains import seam_band
from primo.reproduce.measures import (edge_dihedrals, frame_stats, interplay, markdown_table,
                                      seam_measure, static_vertices, volume, volume_change, write_table)


def _cube():
    V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    if volume(V, F) < 0:
        F = F[:, ::-1]
    return V, F


def _sphere(n=16):
    from primo.models.characters import uv_sphere

    return uv_sphere(n)


def test_cube_volume_and_dihedrals():
    V, F = _cube()
    assert volume(V, F) == pytest.approx(1.0)
    E, th = edge_dihedrals(V, F)
    assert len(E) == 18  # 12 cube edges + 6 face diagonals
    deg = np.sort(np.abs(np.rad2deg(th)))
    np.testing.assert_allclose(deg[:6], 0, atol=1e-9)
    np.testing.assert_allclose(deg[6:], 90, atol=1e-9)
    assert (th[np.abs(th) > 1] > 0).all()  # convex edges are positive


def test_volume_change_scaling_and_rigid():
    V, F = _sphere()
    assert volume_change(V, 2 * V, F) == pytest.approx(7.0)
    Rm = Rotation.from_rotvec([0.4, 1.0, -0.3]).as_matrix()
    assert volume_change(V, V @ Rm.T + 3.0, F) == pytest.approx(0.0, abs=1e-12)


def test_seam_measure_zero_for_rigid_scale_and_box_stretch():
    V, F = _sphere()
    Rm = Rotation.from_rotvec([0.4, 1.0, -0.3]).as_matrix()
    assert seam_measure(V, 1.7 * V @ Rm.T + 2.0, F)["max_deg"] < 1e-6
    C, G = _cube()
    assert seam_measure(C, C * [2.0, 1.0, 0.5], G)["max_deg"] < 1e-9


def test_seam_measure_finds_a_fold():
    # fold a cube's top face diagonal: lift one top corner; only edges touching it change
    V, F = _cube()
    W = V.copy()
    W[7] += [0, 0, 0.5]
    s = seam_measure(V, W, F)
    assert s["max_deg"] > 10
    far = np.zeros(8, dtype=bool)
    far[[0, 2, 4]] = True  # edges (0,2) and (0,4): none of their faces touches the corner
    assert seam_measure(V, W, F, far)["max_deg"] < 1e-9


def test_seam_measure_known_hinge_angle():
    # a tetrahedron: move the apex; the dihedral change at each edge equals the analytic one
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    W = V.copy()
    W[3] = [0, 0, 2.0]
    # edge (0,1): between z=0 base and the x-z plane face -> both 90 degrees, unchanged
    # edge (1,2): between the base and the slanted face: normal (1,1,1)/sqrt3 -> (2,2,1)/3
    E, t0 = edge_dihedrals(V, F)
    _, t1 = edge_dihedrals(W, F)
    i = [k for k, e in enumerate(E) if set(e) == {1, 2}][0]
    expect = np.arccos(1 / np.sqrt(3)) - np.arccos(1 / 3)
    assert abs(abs(t1[i] - t0[i]) - abs(expect)) < 1e-12
    j = [k for k, e in enumerate(E) if set(e) == {0, 1}][0]
    assert abs(t1[j] - t0[j]) < 1e-12


def test_interplay_and_static_vertices():
    rng = np.random.default_rng(0)
    V0 = rng.normal(size=(100, 3))
    W = np.zeros((100, 3))
    W[:50, 0] = 1
    W[50:, 1] = 0.5
    W[50:, 2] = 0.5
    W[50:60] = [0.9995, 0.0005, 0]  # nearly static
    static = static_vertices(W, [1, 2])
    assert static[:60].all() and not static[60:].any()
    V = V0.copy()
    V[60:] += [3.0, 4.0, 0.0]
    V[:50] += [0.0, 0.0, 0.1]
    r = interplay(V0, V, static, scale=10.0)
    assert r["max"] == pytest.approx(0.1)
    assert r["mean"] == pytest.approx(0.1 * 50 / 60)
    assert r["max_rel"] == pytest.approx(0.01)
    with pytest.raises(InputError):
        interplay(V0, V, np.zeros(100, dtype=bool))


def test_seam_band_between_two_domains():
    V, F = _sphere(20)
    W = np.zeros((len(V), 2))
    W[V[:, 2] >= 0, 0] = 1
    W[V[:, 2] < 0, 1] = 1
    band0 = seam_band(F, W, 0, between=([0], [1]))
    assert band0.any() and np.abs(V[band0, 2]).max() < 0.3
    assert seam_band(F, W, 2, between=([0], [1])).sum() > band0.sum()
    with pytest.raises(ValueError, match="share no seam"):
        seam_band(F, np.ones((len(V), 2)) * [1, 0], 1, between=([0], [1]))


def test_frame_stats_and_tables(tmp_path):
    rs = [FrameResult(V=np.zeros((1, 3)), primo_ms=10.0 * k, embed_ms=1.0, stages_ms={"solve": 9.0 * k, "smooth": 0.5},
                      iterations=k, energy=1.0 / k, stop_reason="x") for k in (1, 2, 3)]
    s = frame_stats(rs)
    assert s["primo_ms"] == 20 and s["iterations_max"] == 3 and s["solve_ms"] == 18 and s["energy_last"] == pytest.approx(1 / 3)
    rows = [{"method": "multi", "v": 0.123456789, "n": 3}, {"method": "lbs", "v": -12345.0}]
    md = write_table(tmp_path, rows, ["method", "v", "n"])
    csv = (tmp_path / "measures.csv").read_text().splitlines()
    assert csv[0] == "method,v,n" and csv[1] == "multi,0.123457,3" and csv[2] == "lbs,-12345,"
    assert md.splitlines()[2] == "| multi | 0.123 | 3 |"
    assert markdown_table(rows, ["method"]).count("\n") == 4
