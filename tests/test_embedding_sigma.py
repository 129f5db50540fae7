"""Sigma rule and the leave-one-out choice: Rippa's closed form against brute force, nlopt search."""
import numpy as np
import pytest

from embedding.kernels import PolyFrame, augmented_system, gaussian, squared_distances
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import poisson_disk_centres
from embedding.sigma import loo_errors, loo_sigma, mean_nn_distance, sigma_rule
from primo.models.characters import capsule_model, uv_sphere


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


# --- named rules: the spacing rule (default) and the paper's mean pairwise distance ---------------

from embedding.baselines import single_rbf_precompute  # noqa: E402
from embedding.sigma import SIGMA_FACTOR, sigma_from_sq_distances  # noqa: E402


def test_paper_rule_is_the_mean_pairwise_distance(small):
    C, _ = small
    n = len(C)
    brute = np.mean([np.linalg.norm(C[i] - C[j]) for i in range(n) for j in range(n) if i != j])
    assert sigma_rule(C, rule="paper") == pytest.approx(brute, rel=1e-12)
    D2 = squared_distances(C, C)
    assert sigma_from_sq_distances(D2, "paper") == pytest.approx(brute, rel=1e-12)
    assert sigma_from_sq_distances(D2, "spacing", 3.0) == pytest.approx(3.0 * mean_nn_distance(C), rel=1e-12)
    # the factor does not apply to the paper's rule, and the paper's rule is the wider one here
    assert sigma_from_sq_distances(D2, "paper", 7.0) == sigma_from_sq_distances(D2, "paper")
    assert brute > SIGMA_FACTOR * mean_nn_distance(C)
    with pytest.raises(ValueError, match="sigma rule"):
        sigma_from_sq_distances(D2, "median")


def test_precomputes_take_the_rule_by_name():
    V, F, W = capsule_model(14)
    s = poisson_disk_centres(V, F, 120, seed=0)
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, sigma="paper")
    for d in range(e.partition.n_domains):
        Cd = s.C[e.partition.centre_domain == d]
        assert e.sigmas[d] == pytest.approx(sigma_rule(Cd, rule="paper"), rel=1e-12)
    assert "paper" in e.sigma_rule
    default = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B)
    named = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, sigma="spacing")
    assert np.array_equal(default.sigmas, named.sigmas)
    assert default.sigmas[0] == pytest.approx(SIGMA_FACTOR * mean_nn_distance(s.C[default.partition.centre_domain == 0]))
    sp = single_rbf_precompute(V, s.C[::3], sigma="paper")
    assert sp.sigmas[0] == pytest.approx(sigma_rule(s.C[::3], rule="paper"))
    with pytest.raises(ValueError, match="sigma must be"):
        multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, sigma="widest")
