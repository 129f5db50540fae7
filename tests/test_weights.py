"""Bone-heat skinning weights: properties on a synthetic limb, agreement with shipped weights."""
from __future__ import annotations

import numpy as np
import pytest

from primo.data import shared_file
from primo.errors import InputError
from primo.models.io import read_model
from meshes import capsule_bar
from primo.models.weights import (
    bone_heat_weights,
    dominant_bone_agreement,
    point_segment_distances,
)


def two_fingers(gap=0.1):
    """Two parallel bars a small gap apart, like two neighbouring fingers (two separate surfaces)."""
    V1, F1 = capsule_bar()
    V2, F2 = capsule_bar()
    V2 = V2 + [0, 1.0 + gap, 0]
    return np.vstack([V1, V2]), np.vstack([F1, F2 + len(V1)])


def test_point_segment_distances():
    P = np.array([[0.5, 1.0, 0.0], [-1.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    D, Q = point_segment_distances(P, np.zeros((1, 3)), np.array([[2.0, 0, 0]]))
    np.testing.assert_allclose(D[:, 0], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(Q[:, 0], [[0.5, 0, 0], [0, 0, 0], [2, 0, 0]])


def test_weights_partition_of_unity_and_locality():
    V, F = capsule_bar()
    C = np.array([[0.0, 0, 0], [2.0, 0, 0], [4.0, 0, 0]])
    BE = np.array([[0, 1], [1, 2]])
    W, report = bone_heat_weights(V, F, C, BE, return_report=True)
    assert W.shape == (len(V), 2)
    assert W.min() >= 0.0
    np.testing.assert_allclose(W.sum(1), 1.0, atol=1e-12)
    # Each bone owns its half, with weight close to 1 away from the joint.
    left, right = V[:, 0] < 1.0, V[:, 0] > 3.0
    assert W[left, 0].min() > 0.9 and W[right, 1].min() > 0.9
    # Smooth: weight varies monotonically along the bar's axis at the joint.
    ring = np.abs(V[:, 1]) + np.abs(V[:, 2]) > 0.4
    order = np.argsort(V[ring, 0])
    w0 = W[ring, 0][order]
    assert np.all(np.diff(np.convolve(w0, np.ones(24) / 24, "valid")) < 1e-3)
    assert report.max_row_error < 1e-12


def test_weights_do_not_spill_across_a_gap():
    V, F = two_fingers(gap=0.1)
    C = np.array([[0.0, 0, 0], [4.0, 0, 0], [0.0, 1.1, 0], [4.0, 1.1, 0]])
    BE = np.array([[0, 1], [2, 3]])
    W = bone_heat_weights(V, F, C, BE)
    first = np.arange(len(V)) < len(V) // 2
    # The two bars are separate surfaces here, so heat cannot diffuse across;
    # only the nearest-visible-bone term could leak, and visibility stops it.
    assert W[first, 1].max() < 1e-9
    assert W[~first, 0].max() < 1e-9


def test_bad_skeleton():
    V, F = capsule_bar(n_along=8)
    with pytest.raises(InputError, match="BE refers to joints"):
        bone_heat_weights(V, F, np.zeros((2, 3)), np.array([[0, 5]]))
    with pytest.raises(InputError, match="heat must be positive"):
        bone_heat_weights(V, F, np.array([[0.0, 0, 0], [1, 0, 0]]), np.array([[0, 1]]), heat=0)


def test_agreement():
    W = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4]])
    R = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    assert dominant_bone_agreement(W, R) == pytest.approx(2 / 3)
    assert dominant_bone_agreement(W, R, mass=np.array([1.0, 1.0, 2.0])) == pytest.approx(0.5)
    with pytest.raises(InputError, match="shapes differ"):
        dominant_bone_agreement(W, R[:2])


SHIPPED = {
    # name: (mesh, skeleton, weights, lowest dominant-bone agreement accepted)
    "arm": ("libigl-tutorial-data/arm.obj", "libigl-tutorial-data/arm.tgf", "libigl-tutorial-data/arm-weights.dmat", 0.95),
    "elephant": ("libigl-tutorial-data/elephant.obj", "libigl-tutorial-data/elephant.tgf", "libigl-tutorial-data/elephant-weights.dmat", 0.80),
    "hand": ("derived/hand_surface.obj", "libigl-tutorial-data/hand.tgf", "derived/hand_surface-bbw-weights.dmat", 0.90),
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_agreement_with_shipped_weights(name):
    mesh, tgf, dmat, floor = SHIPPED[name]
    paths = [shared_file(p) for p in (mesh, tgf, dmat)]
    if any(p is None for p in paths):
        pytest.skip(f"../shared/data is absent: no shipped weights of the {name} to compare with")
    m = read_model(*paths)
    W = bone_heat_weights(m.V, m.F, m.C, m.BE)
    assert W.min() >= 0 and np.allclose(W.sum(1), 1)
    assert dominant_bone_agreement(W, m.W) >= floor


def test_builtin_hand_fingers_keep_their_weights():
    from primo.models.characters import bone_parents, hand_like
    from primo.reproduce.weights import finger_spill

    m = hand_like()
    W = bone_heat_weights(m.V, m.F, m.C, m.BE)
    spill_max, spill_mean = finger_spill(m, W, parents=bone_parents(m), skip_root=False)
    assert spill_mean < 0.05
    # The middle finger's middle bone gives nothing to the neighbouring fingertips.
    mid = W[:, m.bone_names.index("middle_2")]
    for tip in ("index_3", "ring_3"):
        on_tip = W.argmax(1) == m.bone_names.index(tip)
        assert on_tip.sum() > 20 and mid[on_tip].max() < 1e-3
