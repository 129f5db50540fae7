"""Keyframes, forward kinematics and libigl animation matrices."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from primo.data import shared_file
from primo.errors import InputError
from primo.models.io import read_dmat, read_model
from primo.pose import (
    BoneKeys,
    bone_parents_from_joints,
    descendants,
    forward_kinematics,
    local_rotations,
    read_libigl_animation,
    rotations_from_degrees,
    topological_order,
)
from primo.skinning import lbs

# A chain of three bones along X: joints 0-1-2-3.
C = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
BE = np.array([[0, 1], [1, 2], [2, 3]])


def test_parents_and_order():
    P = bone_parents_from_joints(BE)
    np.testing.assert_array_equal(P, [-1, 0, 1])
    assert topological_order(np.array([1, -1, 0])) == [1, 0, 2]
    assert descendants(P, [1]) == [1, 2]
    with pytest.raises(InputError, match="cycle"):
        topological_order(np.array([1, 0]))


def test_fk_rotates_children_about_their_joints():
    P = bone_parents_from_joints(BE)
    R_local = np.tile(np.eye(3), (3, 1, 1))
    R_local[1] = Rotation.from_rotvec([0, 0, np.pi / 2]).as_matrix()  # elbow 90 degrees about Z
    R, t = forward_kinematics(C, BE, P, R_local)
    tip = R[2] @ C[3] + t[2]
    np.testing.assert_allclose(tip, [1, 2, 0], atol=1e-12)
    # The joint a bone turns about stays put; the root bone does not move.
    np.testing.assert_allclose(R[1] @ C[1] + t[1], C[1], atol=1e-12)
    np.testing.assert_allclose(R[0], np.eye(3))
    # Every child's root joint follows its parent's child joint (the chain stays connected).
    np.testing.assert_allclose(R[2] @ C[2] + t[2], R[1] @ C[2] + t[1], atol=1e-12)


def test_keyframes_slerp_and_hold():
    q = rotations_from_degrees([[0, 0, 0], [0, 0, 90]], "axis-angle").as_quat()
    keys = [BoneKeys(bone=1, frames=np.array([2, 6]), rotations=q)]
    R = local_rotations(keys, 3, 9)
    angle = lambda M: np.rad2deg(Rotation.from_matrix(M).magnitude())  # noqa: E731
    assert angle(R[0, 1]) == pytest.approx(0) and angle(R[4, 1]) == pytest.approx(45)
    assert angle(R[8, 1]) == pytest.approx(90)  # held after the last key
    np.testing.assert_allclose(R[:, 0], np.tile(np.eye(3), (9, 1, 1)))


def test_euler_and_bad_mode():
    r = rotations_from_degrees([[90, 0, 0]], "euler-xyz")
    np.testing.assert_allclose(r.as_rotvec()[0], [np.pi / 2, 0, 0], atol=1e-12)
    with pytest.raises(InputError, match="rotation mode"):
        rotations_from_degrees([[0, 0, 0]], "quaternion")


def test_libigl_animation_layout_roundtrip():
    rng = np.random.default_rng(3)
    b, frames = 4, 5
    R = Rotation.random(b * frames, random_state=4).as_matrix().reshape(frames, b, 3, 3)
    t = rng.normal(size=(frames, b, 3))
    T = np.concatenate([np.swapaxes(R, 2, 3), t[:, :, None, :]], axis=2)  # (frames, b, 4, 3)
    M = T.reshape(frames, 4 * b, 3).transpose(0, 2, 1).reshape(frames, -1).T  # column-major per frame
    R2, t2 = read_libigl_animation(M, b)
    np.testing.assert_allclose(R2, R, atol=1e-14)
    np.testing.assert_allclose(t2, t, atol=1e-14)
    with pytest.raises(InputError, match="expected 12 x 3 bones"):
        read_libigl_animation(M, 3)
    M[0, 0] = 5.0
    with pytest.raises(InputError, match="not orthonormal"):
        read_libigl_animation(M, b)


def test_elephant_animation_moves_the_elephant():
    anim = shared_file("libigl-tutorial-data/elephant-anim.dmat")
    if anim is None:
        pytest.skip("../shared/data is absent: no elephant animation")
    d = anim.parent
    m = read_model(d / "elephant.obj", d / "elephant.tgf", d / "elephant-weights.dmat")
    R, t = read_libigl_animation(read_dmat(anim), m.n_bones, name=str(anim))
    assert R.shape == (457, 24, 3, 3)
    np.testing.assert_allclose(lbs(m.V, m.W, R[0], t[0]), m.V, atol=1e-9)  # frame 0 is rest
    moved = np.linalg.norm(lbs(m.V, m.W, R[150], t[150]) - m.V, axis=1)
    assert moved.max() > 5.0  # a real motion, in the model's units (height about 128)
    # Rigid per bone: edge lengths inside a dominant-bone region keep their length.
    dom = m.W.argmax(1)
    sure = m.W.max(1) > 0.999
    V2 = lbs(m.V, m.W, R[300], t[300])
    E = np.concatenate([m.F[:, [0, 1]], m.F[:, [1, 2]]])
    keep = sure[E[:, 0]] & sure[E[:, 1]] & (dom[E[:, 0]] == dom[E[:, 1]])
    L0 = np.linalg.norm(m.V[E[keep, 0]] - m.V[E[keep, 1]], axis=1)
    L1 = np.linalg.norm(V2[E[keep, 0]] - V2[E[keep, 1]], axis=1)
    assert keep.sum() > 100 and np.abs(L1 / L0 - 1).max() < 0.01
