"""Domains by dominant bone, seams and bands, merging small domains, impossible partitions."""
import numpy as np
import pytest

from embedding.domains import dominant_bone, grow_rings, partition_domains, seam_vertices
from embedding.sampling import poisson_disk_centres
from primo.models.characters import uv_sphere


def test_partition_follows_dominant_bone(model):
    V, F, W, s = model
    p = partition_domains(V, F, W, s.C, s.fid, s.B, min_centres=10, rings=1)
    assert p.n_domains == 6 and not p.merges
    assert np.array_equal(p.vertex_domain, dominant_bone(W))
    assert p.centres_per_domain.sum() == 120 and (p.centres_per_domain >= 10).all()
    # the seam is exactly where neighbours disagree; the band contains it and its ring
    assert p.seam.any() and (p.band_mask >= p.seam).all() and p.band_mask.sum() > p.seam.sum()
    assert np.array_equal(p.band_mask, grow_rings(F, seam_vertices(F, p.vertex_domain), 1))


def test_small_domain_is_merged_across_the_longest_seam(model):
    V, F, W, s = model
    # bone 6 dominates a small cap around the top of bone 5's region
    W2 = np.column_stack([W, np.zeros(len(V))])
    cap = V[:, 2] > V[:, 2].max() - 0.25
    W2[cap, 6] = 2.0
    p = partition_domains(V, F, W2, s.C, s.fid, s.B, min_centres=10)
    assert len(p.merges) == 1
    mg = p.merges[0]
    assert mg.source == (6,) and mg.target == (5,) and mg.n_centres < 10 and mg.seam_length > 0
    assert p.n_domains == 6 and (5, 6) in p.domain_bones
    text = p.report()
    assert "merged domain of bones [6]" in text and "into bones [5]" in text
    assert str(mg) in str(p)


def test_bone_without_vertices_is_no_domain(model):
    V, F, W, s = model
    W2 = np.column_stack([W, np.full(len(V), 1e-3)])  # a bone that dominates nowhere
    p = partition_domains(V, F, W2, s.C, s.fid, s.B)
    assert p.n_domains == 6 and all(6 not in b for b in p.domain_bones)


def test_centre_outside_every_domain_is_an_error(model):
    V, F, W, s = model
    W2 = np.column_stack([W, np.zeros(len(V))])
    bones = np.zeros(len(s.C), dtype=np.int64)
    bones[5] = 6
    with pytest.raises(ValueError, match="centre 5 lies outside every domain"):
        partition_domains(V, F, W2, s.C, s.fid, s.B, centre_bone=bones)
    with pytest.raises(ValueError, match="not on the surface"):
        partition_domains(V, F, W, s.C, np.r_[s.fid[:-1], len(F)], s.B)


def test_domain_with_vertices_but_no_centres_and_no_neighbour_is_an_error():
    V1, F1 = uv_sphere(8)
    V = np.vstack([V1, V1 + [5.0, 0, 0]])
    F = np.vstack([F1, F1 + len(V1)])
    W = np.zeros((len(V), 2))
    W[: len(V1), 0] = 1
    W[len(V1) :, 1] = 1
    s = poisson_disk_centres(V1, F1, 30, seed=0)  # all centres on the first sphere
    with pytest.raises(ValueError, match=r"bones \[1\] has \d+ vertices but 0 centres .* no neighbouring domain"):
        partition_domains(V, F, W, s.C, s.fid, s.B)


def test_bad_weights_are_errors(model):
    V, F, W, s = model
    with pytest.raises(ValueError, match="W must have shape"):
        partition_domains(V, F, W[:-1], s.C, s.fid, s.B)
    W2 = W.copy()
    W2[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        partition_domains(V, F, W2, s.C, s.fid, s.B)
    W2 = W.copy()
    W2[4] = 0
    with pytest.raises(ValueError, match="row 4 has no positive weight"):
        partition_domains(V, F, W2, s.C, s.fid, s.B)
    with pytest.raises(ValueError, match="min_centres"):
        partition_domains(V, F, W, s.C, s.fid, s.B, min_centres=3)


def test_merges_name_the_bones(model):
    V, F, W, s = model
    W2 = np.column_stack([W, np.zeros(len(V))])
    W2[V[:, 2] > V[:, 2].max() - 0.25, 6] = 2.0
    names = [f"seg{k}" for k in range(6)] + ["tip"]
    p = partition_domains(V, F, W2, s.C, s.fid, s.B, min_centres=10, bone_names=names)
    assert "merged domain of bones [tip (6)]" in str(p.merges[0]) and "into bones [seg5 (5)]" in str(p.merges[0])
    assert "bones [seg5 (5), tip (6)]" in p.report()
    with pytest.raises(ValueError, match="bone_names has 3 names for 7"):
        partition_domains(V, F, W2, s.C, s.fid, s.B, bone_names=names[:3])
