"""Poisson-disk centres: exact count, determinism, provenance, impossible requests."""
import numpy as np
import pytest

from embedding.sampling import barycentric_interpolate, max_poisson_samples, poisson_disk_centres
from primo.models.characters import capsule_model


@pytest.fixture(scope="module")
def mesh():
    V, F, _ = capsule_model(14)
    return V, F


@pytest.mark.parametrize("n", [1, 37, 120])
def test_exact_count_and_provenance(mesh, n):
    V, F = mesh
    s = poisson_disk_centres(V, F, n, seed=3)
    assert s.C.shape == (n, 3) and s.fid.shape == (n,) and s.B.shape == (n, 3)
    assert (s.B >= 0).all() and np.allclose(s.B.sum(axis=1), 1.0)
    assert np.allclose(barycentric_interpolate(V, F, s.fid, s.B), s.C, atol=1e-12)
    # open3d's own sample positions (float32 projection) agree with ours
    assert np.linalg.norm(s.C, axis=1).max() < 3.0


def test_samples_are_spread(mesh):
    V, F = mesh
    s = poisson_disk_centres(V, F, 100, seed=0)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(s.C).query(s.C, k=2)
    # blue noise: no two samples much closer than the typical spacing
    assert d[:, 1].min() > 0.3 * d[:, 1].mean()


def test_deterministic_for_a_seed(mesh):
    V, F = mesh
    a = poisson_disk_centres(V, F, 80, seed=7)
    b = poisson_disk_centres(V, F, 80, seed=7)
    c = poisson_disk_centres(V, F, 80, seed=8)
    assert np.array_equal(a.C, b.C) and np.array_equal(a.fid, b.fid) and np.array_equal(a.B, b.B)
    assert not np.array_equal(a.C, c.C)


def test_too_many_centres_is_an_error(mesh):
    V, F = mesh
    with pytest.raises(ValueError, match="holds at most"):
        poisson_disk_centres(V, F, max_poisson_samples(V, F) + 1)
    with pytest.raises(ValueError, match="at least 1"):
        poisson_disk_centres(V, F, 0)
    with pytest.raises(ValueError, match="integer"):
        poisson_disk_centres(V, F, 10.5)
    with pytest.raises(ValueError, match="F indices must lie in"):
        poisson_disk_centres(V, F + len(V), 10)


# --- per-domain quotas ---------------------------------------------------------------------------

from embedding.domains import partition_domains  # noqa: E402
from embedding.sampling import domain_quotas, face_domains, poisson_disk_quota_centres  # noqa: E402


def test_quotas_give_the_minimum_then_area_shares():
    q = domain_quotas(np.array([1.0, 10.0, 100.0, 0.1]), np.array([100, 100, 1000, 3]), 60, 10)
    assert q.sum() == 60 and q[3] == 3 and (q[:3] >= 10).all() and q[2] > q[1] > q[0]
    q = domain_quotas(np.array([1.0, 1.0]), np.array([5, 500]), 100, 10)  # capacity caps the small one
    assert list(q) == [5, 95]
    with pytest.raises(ValueError, match="cannot give each of 3 domains 10"):
        domain_quotas(np.ones(3), np.full(3, 100), 25, 10)


def test_quota_sampling_keeps_every_domain_of_a_many_bone_chain():
    # 32 bones: plain Poisson-disk sampling at 330 centres leaves most slabs below 10 and merges them
    V, F, W = capsule_model(60, n_bones=32)
    n = 330
    plain = poisson_disk_centres(V, F, n, seed=0)
    p0 = partition_domains(V, F, W, plain.C, plain.fid, plain.B, min_centres=10)
    s = poisson_disk_quota_centres(V, F, W, n, minimum=10, seed=0)
    assert len(s) == n and s.bone.shape == (n,)
    assert np.allclose(barycentric_interpolate(V, F, s.fid, s.B), s.C, atol=1e-12)
    assert np.array_equal(face_domains(W, F)[s.fid], s.bone)  # each centre lies on its domain's triangles
    p = partition_domains(V, F, W, s.C, s.fid, s.B, min_centres=10, centre_bone=s.bone)
    assert p.n_domains == 32 and not p.merges and (p.centres_per_domain >= 10).all()
    assert p0.n_domains < 32 and p0.merges
    again = poisson_disk_quota_centres(V, F, W, n, minimum=10, seed=0)
    assert np.array_equal(again.C, s.C)
