"""The folded per-frame operator of the RBF embedding against the per-domain solve, evaluated independently."""
import numpy as np
import pytest
from scipy.spatial.distance import cdist

import embedding.rbf as rbf
from embedding.baselines import single_rbf_precompute
from embedding.rbf import multi_domain_rbf_precompute


def _per_domain_solve(e, V, U):
    """Solve every domain's system for ``U`` and evaluate its interpolant at the domain's vertices (cdist, not the expansion)."""
    vdom = e.partition.vertex_domain if e.partition is not None else np.zeros(len(V), dtype=np.int64)
    D = np.full((len(V), 3), np.nan)
    for d, fac in enumerate(e._factors):
        idx = e._corder[e._cslices[d]]
        rhs = np.zeros((idx.size + 4, 3))
        rhs[: idx.size] = U[idx]
        coef = np.linalg.solve(_system(e, d, idx), rhs)  # not the stored LU factors either
        rows = np.flatnonzero(vdom == d)
        K = np.exp(-cdist(V[rows], e.C[idx], "sqeuclidean") / e.sigmas[d] ** 2)
        D[rows] = K @ coef[: idx.size] + e._frames[d].P(V[rows]) @ coef[idx.size :]
    assert np.isfinite(D).all()
    return D


def _system(e, d, idx):
    Cd = e.C[idx]
    P = e._frames[d].P(Cd)
    n = idx.size
    A = np.zeros((n + 4, n + 4))
    A[:n, :n] = np.exp(-cdist(Cd, Cd, "sqeuclidean") / e.sigmas[d] ** 2)
    A[:n, n:] = P
    A[n:, :n] = P.T
    return A


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("lu_solve_min", [rbf.LU_SOLVE_MIN, 20])
def test_folded_operator_agrees_with_the_per_domain_solve(model, monkeypatch, lu_solve_min):
    """Every domain folded (the default here), and some kept as LU factors (mixed blocks)."""
    V, F, W, s = model
    monkeypatch.setattr(rbf, "LU_SOLVE_MIN", lu_solve_min)
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth=None)
    op = e._operator
    folded = [M is not None for M in op.MT]
    sizes = [f.n for f in e._factors]
    assert folded == [n < lu_solve_min for n in sizes]
    if lu_solve_min == 20:
        assert any(folded) and not all(folded), sizes  # both kinds of block in one operator
    rng = np.random.default_rng(3)
    for _ in range(3):
        U = rng.normal(size=s.C.shape)
        D = e.displacements(U)
        assert D.shape == (len(V), 3) and D.flags.c_contiguous
        assert _rel(D, _per_domain_solve(e, V, U)) < 1e-10
        # the frame's output is the operator's, smoothing off
        np.testing.assert_array_equal(e.deform(U).D, D)


def test_folded_blocks_share_one_buffer(model):
    V, F, W, s = model
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth=None)
    MT = [M for M in e._operator.MT if M is not None]
    assert len(MT) == e.partition.n_domains > 1
    base = MT[0].base
    assert all(M.base is base for M in MT) and sum(M.size for M in MT) == base.size
    assert sum(M.shape[0] for M in MT) == len(s.C) and sum(M.shape[1] for M in MT) == len(V)


@pytest.mark.parametrize("lu_solve_min", [rbf.LU_SOLVE_MIN, 100])
def test_single_rbf_agrees_folded_or_not(model, monkeypatch, lu_solve_min):
    V, F, W, s = model
    monkeypatch.setattr(rbf, "LU_SOLVE_MIN", lu_solve_min)
    e = single_rbf_precompute(V, s.C)
    assert (e._operator.MT[0] is None) == (len(s.C) >= lu_solve_min)  # 120 centres
    U = np.random.default_rng(4).normal(size=s.C.shape)
    assert _rel(e.displacements(U), _per_domain_solve(e, V, U)) < 1e-10


def test_interpolates_exactly_at_centres_that_are_vertices(model):
    """Centres placed on vertices: the operator returns each centre's own displacement at its vertex."""
    V, F, W, s = model
    rng = np.random.default_rng(5)
    picks = rng.choice(len(V), size=90, replace=False)
    fid = np.array([np.flatnonzero((F == v).any(axis=1))[0] for v in picks])
    B = (F[fid] == picks[:, None]).astype(float)  # barycentric (1, 0, 0) at the picked corner
    e = multi_domain_rbf_precompute(V, F, W, V[picks], fid, B, smooth=None)
    same = e.partition.vertex_domain[picks] == e.partition.centre_domain
    assert same.mean() > 0.9
    U = rng.normal(size=(len(picks), 3))
    D = e.displacements(U)
    assert np.abs(D[picks[same]] - U[same]).max() < 1e-10 * np.abs(U).max()
