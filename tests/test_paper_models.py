"""The rigged Stanford Armadillo of ../shared/data (the paper's models)."""
from __future__ import annotations

import igl
import numpy as np
import pytest

from primo.data import shared_file
from primo.errors import InputError
from primo.models import paper
from embedding.surface import vertex_components
from primo.models.io import check_mesh

needs_armadillo = pytest.mark.skipif(
    shared_file("armadillo.obj") is None or shared_file("armadillo_5k.obj") is None,
    reason="../shared/data is absent: the Stanford Armadillo cannot be rigged",
)


@needs_armadillo
@pytest.mark.parametrize("n,faces", [(None, 10808), (5103, 10202)])
def test_paper_armadillo_sizes_topology_and_domains(n, faces):
    m = paper.paper_armadillo(n, bones="paper")
    assert m.F.shape == (faces, 3) and m.V.shape == ((faces + 4) // 2, 3)
    check_mesh(m.V, m.F)  # closed, manifold, consistently oriented
    assert vertex_components(m.F, len(m.V))[0] == 1
    assert m.bone_names == paper.PAPER_BONES and m.W.shape == (len(m.V), 6)
    assert m.W.min() >= 0 and np.allclose(m.W.sum(1), 1, atol=1e-12)
    sizes = np.bincount(m.W.argmax(1), minlength=6)
    assert (sizes > 0.08 * len(m.V)).all(), sizes  # six real domains
    assert (igl.winding_number(m.V, m.F, m.C) > 0.5).all()  # every joint inside


@needs_armadillo
def test_domains_follow_anatomy():
    m = paper.paper_armadillo(None, bones="paper")
    dom = m.W.argmax(1)
    names = paper.PAPER_BONES
    # The hands (far out in +-X, high) belong to the arms; the soles to the legs.
    right_hand = (m.V[:, 0] > 50) & (m.V[:, 1] > 50)
    left_hand = (m.V[:, 0] < -50) & (m.V[:, 1] > 50)
    assert (dom[right_hand] == names.index("right_arm")).mean() > 0.95
    assert (dom[left_hand] == names.index("left_arm")).mean() > 0.95
    soles = m.V[:, 1] < -50
    legs = np.isin(dom[soles], [names.index("left_leg"), names.index("right_leg")])
    assert legs.mean() > 0.95


@needs_armadillo
def test_full_skeleton_groups_to_paper_skeleton():
    full = paper.paper_armadillo(None, bones="full")
    six = paper.paper_armadillo(None, bones="paper")
    np.testing.assert_allclose(paper.group_weights(full.W), six.W)
    assert full.n_bones == 11


@needs_armadillo
def test_deterministic_and_copies():
    a = paper.table1_model()
    b = paper.table1_model()
    np.testing.assert_array_equal(a.V, b.V)
    np.testing.assert_array_equal(a.W, b.W)
    a.V[:] = 0  # callers get copies: the cache is not corrupted
    assert np.abs(paper.table1_model().V).max() > 1


def test_bad_bones_argument():
    with pytest.raises(InputError, match="bones must be 'full' or 'paper'"):
        paper.stanford_armadillo_skeleton("six")


def test_builtin_armadillo_paper_domains_group_the_full_skeleton():
    six = paper.builtin_armadillo(None, bones="paper")
    full = paper.builtin_armadillo(None, bones="full")
    assert six.bone_names == paper.PAPER_BONES and full.bone_names[-1] == "tail"
    np.testing.assert_allclose(six.W, paper.group_weights(full.W))
    dom = six.W.argmax(1)
    assert (np.bincount(dom, minlength=6) > 0.05 * len(six.V)).all()
    # The tail (dominated by the tail bone in the full rig) belongs to the torso domain.
    tail = full.W.argmax(1) == full.bone_names.index("tail")
    assert tail.sum() > 50 and (dom[tail] == paper.PAPER_BONES.index("torso")).all()
