"""Built-in characters: topology, exact sizes, skeletons, determinism."""
import igl
import numpy as np
import pytest

from primo.models import Model
from primo.models.characters import armadillo_like, bone_parents, hand_like
from meshes import topology_report


def _check_closed_genus0(m: Model):
    assert m.V.dtype == np.float64 and m.V.shape[1] == 3
    assert m.F.dtype == np.int64 and m.F.shape[1] == 3
    r = topology_report(m.V, m.F)
    assert r["closed"], "every edge must be in exactly two triangles"
    assert r["edge_manifold"] and r["vertex_manifold"]
    assert r["oriented"], "consistent orientation: each directed edge once"
    assert r["components"] == 1
    assert r["euler"] == 2, "genus 0"
    assert r["unreferenced"] == 0
    assert r["volume"] > 0, "outward orientation"
    assert r["min_area"] > 1e-3 * r["mean_area"], "degenerate triangle"
    assert len(m.F) == 2 * len(m.V) - 4


def _check_skeleton(m: Model):
    C, BE = m.C, m.BE
    assert C.dtype == np.float64 and BE.dtype == np.int64
    assert BE.min() >= 0 and BE.max() < len(C)
    assert len(m.bone_names) == len(BE) == len(set(m.bone_names))
    assert np.all(BE[:, 0] != BE[:, 1])
    # joints and points along every bone lie inside the surface
    t = np.linspace(0.0, 1.0, 11)
    P = (C[BE[:, 0]][:, None] * (1 - t[None, :, None]) + C[BE[:, 1]][:, None] * t[None, :, None]).reshape(-1, 3)
    w = igl.winding_number(m.V, m.F, np.vstack([C, P]))
    assert np.all(w > 0.5), "joint or bone outside the mesh"


@pytest.fixture(scope="module")
def arm_full():
    return armadillo_like(bones="full")


@pytest.fixture(scope="module")
def hand():
    return hand_like()


def test_armadillo_default(arm_full):
    _check_closed_genus0(arm_full)
    _check_skeleton(arm_full)
    assert 4000 <= arm_full.n_vertices <= 6000
    assert arm_full.bone_names == [
        "torso", "head", "left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm",
        "left_thigh", "left_shin", "right_thigh", "right_shin", "tail"]
    # upright, facing -Z: taller than wide, head (snout) in front
    ext = arm_full.V.max(0) - arm_full.V.min(0)
    assert ext[1] > ext[0] > ext[2]
    assert abs(arm_full.V[:, 1].min()) < 0.05  # feet on y = 0


def test_armadillo_paper_variant(arm_full):
    p = armadillo_like(bones="paper")
    assert p.n_bones == 6
    assert p.bone_names == ["torso", "head", "left_arm", "right_arm", "left_leg", "right_leg"]
    _check_skeleton(p)
    np.testing.assert_array_equal(p.V, arm_full.V)  # same surface, other skeleton
    np.testing.assert_array_equal(p.F, arm_full.F)
    par = bone_parents(p)
    assert par[0] == -1 and np.all(par[1:] == 0)


@pytest.mark.parametrize("n", [5103, 5406])
def test_armadillo_paper_sizes(n):
    m = armadillo_like(n, bones="paper")
    assert m.n_vertices == n and len(m.F) == 2 * n - 4
    _check_closed_genus0(m)
    _check_skeleton(m)


def test_hand(hand):
    _check_closed_genus0(hand)
    _check_skeleton(hand)
    assert hand.n_bones == 16
    assert hand.bone_names[0] == "palm"
    for f in ("thumb", "index", "middle", "ring", "pinky"):
        assert [f"{f}_{i}" for i in (1, 2, 3)] == [n for n in hand.bone_names if n.startswith(f)]
    par = bone_parents(hand)
    names = hand.bone_names
    assert par[names.index("index_1")] == names.index("palm")
    assert par[names.index("index_3")] == names.index("index_2")
    # fingers along +Y, palm facing +Z: thin in Z
    ext = hand.V.max(0) - hand.V.min(0)
    assert ext[1] > ext[0] > ext[2]


def test_hand_fingers_do_not_touch(hand):
    # a point midway between neighbouring fingertips' middle phalanges is outside
    C, BE, names = hand.C, hand.BE, hand.bone_names
    mids = []
    for f in ("index", "middle", "ring", "pinky"):
        a, b = BE[names.index(f"{f}_2")]
        mids.append((C[a] + C[b]) / 2)
    mids = np.array(mids)
    between = (mids[:-1] + mids[1:]) / 2
    assert np.all(igl.winding_number(hand.V, hand.F, between) < 0.5)


def test_exact_count_hand():
    m = hand_like(3000)
    assert m.n_vertices == 3000 and len(m.F) == 5996
    _check_closed_genus0(m)


def test_determinism_and_copies(arm_full):
    b = armadillo_like(bones="full")
    np.testing.assert_array_equal(b.V, arm_full.V)
    np.testing.assert_array_equal(b.F, arm_full.F)
    b.V[0] += 1.0  # callers get copies: the cache is not affected
    c = armadillo_like(bones="full")
    np.testing.assert_array_equal(c.V, arm_full.V)


def test_determinism_fresh_build():
    from primo.models import characters as ch

    a = ch._surface.__wrapped__("hand", 2000)
    b = ch._surface.__wrapped__("hand", 2000)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_bad_arguments():
    with pytest.raises(ValueError):
        armadillo_like(bones="nope")
    with pytest.raises(ValueError):
        armadillo_like(10)
    with pytest.raises(TypeError):
        hand_like(5000.5)
