"""Sigma rule and the leave-one-out choice: Rippa's closed form against brute force, nlopt search."""
import numpy as np
import pytest

from embedding.kernels import PolyFrame, augmented_system, gaussian, squared_distances
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import poisson_disk_centres
from embedding.sigma import loo_errors, loo_sigma, mean_nn_distance, sigma_rule
from embedding.synthetic import capsule_model, uv_sphere


def _brute_loo(C, Y, sigma):
    out = np.empty_like(Y)
    for k in range(len(C)):
        keep = np.arange(len(C)) != k
        Ck = C[keep]
        frame = PolyFrame.of(Ck)
        A = augmented_system(gaussian(squared_distances(Ck, Ck), sigma), frame.P(Ck))
        rhs = np.zeros((A.shape[0], Y.shape[1]))
        rhs[: len(Ck)] = Y[keep]
        coef = np.linalg.solve(A, rhs)
        pred = gaussian(squared_distances(C[k : k + 1], Ck), sigma) @ coef[: len(Ck)] + frame.P(C[k : k + 1]) @ coef[len(Ck) :]
        out[k] = Y[k] - pred[0]
    return out


@pytest.fixture(scope="module")
def small():
    V, F = uv_sphere(8)
    s = poisson_disk_centres(V, F, 25, seed=1)
    Y = np.column_stack([np.sin(3 * s.C[:, 0]), s.C[:, 1] * s.C[:, 2], np.cos(2 * s.C[:, 2])])
    return s.C, Y


def test_rippa_matches_brute_force(small):
    C, Y = small
    h = mean_nn_distance(C)
    for f in (0.7, 1.5, 3.0):
        fast, slow = loo_errors(C, Y, f * h), _brute_loo(C, Y, f * h)
        assert np.abs(fast - slow).max() < 1e-8 * max(1.0, np.abs(slow).max())


def test_sigma_rule_scales_with_factor(small):
    C, _ = small
    assert sigma_rule(C, 2.0) == pytest.approx(2 * mean_nn_distance(C))
    with pytest.raises(ValueError, match="positive"):
        sigma_rule(C, 0.0)


def test_loo_sigma_finds_a_minimum(small):
    C, Y = small
    h = mean_nn_distance(C)
    r = loo_sigma(C, Y, factor_bounds=(0.3, 6.0))
    assert 0.3 * h <= r.sigma <= 6.0 * h and r.factor == pytest.approx(r.sigma / h)
    best = np.sqrt(np.mean(loo_errors(C, Y, r.sigma) ** 2))
    assert r.rms_error == pytest.approx(best, rel=1e-6)
    grid = [np.sqrt(np.mean(loo_errors(C, Y, f * h) ** 2)) for f in np.linspace(0.3, 6.0, 25)]
    assert best <= min(grid) * 1.02
    assert r.evaluations > 2


def test_precompute_with_loo_reports_sigmas():
    V, F, W = capsule_model(14)
    s = poisson_disk_centres(V, F, 120, seed=0)
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, sigma="loo")
    assert e.loo is not None and len(e.loo) == e.partition.n_domains
    assert np.allclose(e.sigmas, [r.sigma for r in e.loo]) and "leave-one-out" in e.sigma_rule
    U = np.random.default_rng(0).normal(size=s.C.shape)
    for d in range(e.partition.n_domains):
        k = e.partition.centre_domain == d
        assert np.abs(e.evaluate(U, s.C[k], d) - U[k]).max() < 1e-9 * np.abs(U).max()
