"""The fast precompute paths agree with the plain formulas they replace."""
import numpy as np
import scipy.linalg as sla

from embedding.domains import _affine_rank_ok, _affine_rank_ok_groups, grow_rings
from embedding.kernels import EXP_FLOOR, PolyFrame, gaussian, squared_distances, vertex_values
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import poisson_disk_centres
from embedding.sigma import mean_nn_distance, spacing_from_sq_distances
from embedding.smoothing import seam_smoothing_precompute
from embedding.surface import adjacency, cotangent_weights, surface_precompute, unique_edges
from primo.models.characters import capsule_model


def test_vertex_values_are_kernel_and_polynomial():
    rng = np.random.default_rng(0)
    X, C = rng.normal(size=(40, 3)) * 3, rng.normal(size=(12, 3)) * 3
    fr = PolyFrame.of(C)
    K = vertex_values(X - fr.shift, C - fr.shift, 1.5, fr.scale)
    assert K.shape == (40, 16)
    assert np.abs(K[:, :12] - np.exp(-squared_distances(X, C) / 1.5**2)).max() < 1e-13
    assert np.abs(K[:, 12:] - fr.P(X)).max() < 1e-15
    # far points: the clamped exponent gives (almost) zero, not a slow underflow
    far = vertex_values(np.array([[1e3, 0, 0.0]]), C, 0.1, 1.0)
    assert (far[0, :12] <= np.exp(EXP_FLOOR)).all() and (far[0, :12] >= 0).all()


def test_spacing_from_distances_matches_kd_tree():
    C = np.random.default_rng(1).normal(size=(30, 3))
    assert abs(spacing_from_sq_distances(squared_distances(C, C)) - mean_nn_distance(C)) < 1e-12


def test_inverse_columns_is_the_inverse():
    from embedding.kernels import factor_system

    C = np.random.default_rng(2).normal(size=(20, 3))
    fr = PolyFrame.of(C)
    A = np.zeros((24, 24))
    A[:20, :20] = gaussian(squared_distances(C, C), 1.0)
    A[:20, 20:] = fr.P(C)
    A[20:, :20] = fr.P(C).T
    G = factor_system(A.copy(order="F"), 20, overwrite=True).inverse_columns()
    assert np.abs(G - sla.inv(A)[:, :20]).max() < 1e-8 * np.abs(G).max()


def test_ring_growth_paths_agree():
    V, F, _ = capsule_model(10)
    m, E = len(V), unique_edges(F)
    A = adjacency(F, m, E)
    rng = np.random.default_rng(3)
    for rings in range(4):
        mask = rng.random(m) < 0.03
        ref = mask.copy()
        for _ in range(rings):
            ref |= (A @ ref.astype(np.int8)) > 0
        for got in (grow_rings(F, mask, rings), grow_rings(F, mask, rings, E), grow_rings(F, mask, rings, None, A)):
            assert np.array_equal(got, ref)


def test_batched_affine_rank_matches_svd():
    rng = np.random.default_rng(4)
    C = rng.normal(size=(60, 3))
    lab = rng.integers(0, 5, 60)
    lab[:3] = 5                                         # group 5: three centres only
    C[lab == 2, 2] = 0.5                                # coplanar
    C[lab == 3] = C[lab == 3][:, :1] * [1.0, 2.0, 3.0]  # collinear
    groups = list(range(7))                             # group 6: empty
    assert list(_affine_rank_ok_groups(C, lab, groups)) == [_affine_rank_ok(C[lab == g]) for g in groups]


def test_surface_rows_give_the_same_band_operator():
    V, F, W = capsule_model(12)
    s = poisson_disk_centres(V, F, 80, seed=0)
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth="positions")
    band = e.partition.band_mask
    surf = surface_precompute(V, F)
    fast = seam_smoothing_precompute(V, F, band, mode="positions", surface=surf)
    slow = seam_smoothing_precompute(V, F, band, mode="positions", weights=cotangent_weights(V, F))
    local = seam_smoothing_precompute(V, F, band, mode="positions")
    for other in (slow, local):
        assert np.array_equal(fast.band_vertices, other.band_vertices) and np.array_equal(np.sort(fast.support), np.sort(other.support))
        X = np.random.default_rng(5).normal(size=V.shape)
        assert np.abs(fast.apply(X, np.zeros_like(X)) - other.apply(X, np.zeros_like(X))).max() < 1e-13
    assert np.allclose(np.asarray(fast.S.sum(axis=1)).ravel(), 1.0)


def test_init_counts_every_stage():
    V, F, W = capsule_model(12)
    s = poisson_disk_centres(V, F, 80, seed=0)
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, surface=surface_precompute(V, F))
    st = e.init_stages_ms
    assert set(st) == {"surface", "domains", "sigma", "systems", "smoothing", "assemble"}
    assert sum(st.values()) <= e.init_ms * (1 + 1e-9) and sum(st.values()) > 0.9 * e.init_ms
