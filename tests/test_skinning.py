"""LBS and DQS: exact on rigid poses, DQS keeps volume on a 180-degree twist where LBS collapses."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from primo.errors import InputError
from embedding.surface import signed_volume
from primo.skinning import dqs, lbs


def _tube(n_len=40, n_around=24, length=4.0, radius=0.5):
    """A closed tube along X (capped), outward triangles."""
    x = np.linspace(0, length, n_len)
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    V = np.array([[xi, radius * np.cos(ai), radius * np.sin(ai)] for xi in x for ai in a])
    F = []
    for i in range(n_len - 1):
        for j in range(n_around):
            p, q = i * n_around + j, i * n_around + (j + 1) % n_around
            F += [[p, p + n_around, q], [q, p + n_around, q + n_around]]
    c0, c1 = len(V), len(V) + 1
    V = np.vstack([V, [[0, 0, 0], [length, 0, 0]]])
    for j in range(n_around):
        F += [[c0, j, (j + 1) % n_around]]
        o = (n_len - 1) * n_around
        F += [[c1, o + (j + 1) % n_around, o + j]]
    F = np.array(F)
    if signed_volume(V, F) < 0:
        F = F[:, ::-1]
    return V, F


def _two_bone_weights(V, length=4.0, blend=1.0):
    s = np.clip((V[:, 0] - (length / 2 - blend / 2)) / blend, 0, 1)
    return np.stack([1 - s, s], axis=1)


@pytest.mark.parametrize("skin", [lbs, dqs])
def test_rigid_pose_is_exact(skin):
    rng = np.random.default_rng(0)
    V = rng.normal(size=(200, 3))
    W = rng.random((200, 3))
    W /= W.sum(1, keepdims=True)
    Rm = Rotation.from_rotvec([0.3, -1.2, 2.0]).as_matrix()
    tv = np.array([1.0, -2.0, 0.5])
    R = np.tile(Rm, (3, 1, 1))
    t = np.tile(tv, (3, 1))
    np.testing.assert_allclose(skin(V, W, R, t), V @ Rm.T + tv, atol=1e-12)


@pytest.mark.parametrize("skin", [lbs, dqs])
def test_one_bone_per_vertex_follows_its_bone(skin):
    rng = np.random.default_rng(1)
    V = rng.normal(size=(50, 3))
    bone = rng.integers(0, 4, 50)
    W = np.eye(4)[bone]
    R = Rotation.random(4, random_state=2).as_matrix()
    t = rng.normal(size=(4, 3))
    expect = np.einsum("nij,nj->ni", R[bone], V) + t[bone]
    np.testing.assert_allclose(skin(V, W, R, t), expect, atol=1e-12)


def test_dqs_half_way_is_half_the_rotation():
    # weights 1/2, 1/2 between identity and a 120-degree turn about X: DQS gives the 60-degree turn
    V = np.array([[0.0, 1.0, 0.0]])
    W = np.array([[0.5, 0.5]])
    R = np.stack([np.eye(3), Rotation.from_rotvec([2 * np.pi / 3, 0, 0]).as_matrix()])
    t = np.zeros((2, 3))
    expect = Rotation.from_rotvec([np.pi / 3, 0, 0]).apply(V)
    np.testing.assert_allclose(dqs(V, W, R, t), expect, atol=1e-12)
    # LBS gives the chord midpoint: shorter than the radius
    assert np.linalg.norm(lbs(V, W, R, t)) < 0.6


def test_dqs_keeps_volume_on_180_degree_twist_lbs_collapses():
    V, F = _tube()
    W = _two_bone_weights(V)
    twist = Rotation.from_rotvec([np.pi, 0, 0]).as_matrix()
    R = np.stack([np.eye(3), twist])
    t = np.zeros((2, 3))  # the twist axis is the X axis, through the origin
    v0 = signed_volume(V, F)
    dv_lbs = signed_volume(lbs(V, W, R, t), F) / v0 - 1
    dv_dqs = signed_volume(dqs(V, W, R, t), F) / v0 - 1
    assert dv_lbs < -0.15  # candy wrapper: the blend region collapses to the axis
    assert abs(dv_dqs) < 0.02
    assert abs(dv_dqs) < abs(dv_lbs) / 10


def test_dqs_translation_is_blended():
    V = np.zeros((1, 3))
    W = np.array([[0.25, 0.75]])
    R = np.tile(np.eye(3), (2, 1, 1))
    t = np.array([[0.0, 0, 0], [4.0, 0, 0]])
    np.testing.assert_allclose(dqs(V, W, R, t), [[3.0, 0, 0]], atol=1e-12)


def test_shapes_are_checked():
    with pytest.raises(InputError, match="weights"):
        lbs(np.zeros((3, 3)), np.ones((2, 1)), np.eye(3)[None], np.zeros((1, 3)))
    with pytest.raises(InputError, match="pose"):
        dqs(np.zeros((3, 3)), np.ones((3, 1)), np.eye(3), np.zeros(3))
