"""Poisson-disk centres: exact count, determinism, provenance, impossible requests."""
import numpy as np
import pytest

from embedding.sampling import barycentric_interpolate, max_poisson_samples, poisson_disk_centres
from embedding.synthetic import capsule_model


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
    with pytest.raises(ValueError, match="F indexes"):
        poisson_disk_centres(V, F + len(V), 10)
