"""The fused per-frame operator (interpolation and seam smoothing in one pass) against the unfused computation.

The reference is the per-domain operator ``D = M U`` followed by the smoothing's own Jacobi iterations
(``RBFEmbedding.deform_reference``, itself checked against per-domain solves in test_rbf_operator.py),
and, independently, the operator's matrix is recovered column by column from that reference.
"""
import numpy as np
import pytest

import embedding.rbf as rbf
from embedding.baselines import geodesic_rbf_precompute, single_rbf_precompute
from embedding.domains import partition_domains
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import poisson_disk_centres
from primo.models.characters import capsule_model

MODES = ["positions", "rest-corrected", "displacements"]


def _rel(X, Xref, U):
    """Largest vertex error relative to the largest centre displacement."""
    return float(np.abs(X - Xref).max() / np.abs(U).max())


def _frames(n, k=3, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(n, 3)) for _ in range(k)]


def _embedding(method, V, F, W, s, smooth, *, band=2, iterations=5):
    if method == "multi":
        return multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, band=band, smooth=smooth,
                                           smoothing_iterations=iterations)
    part = partition_domains(V, F, W, s.C, s.fid, s.B, rings=band)
    kw = dict(F=F, band_mask=part.band_mask, smooth=smooth, smoothing_iterations=iterations,
              groups=(part.vertex_domain, part.centre_domain))
    if method == "single":
        return single_rbf_precompute(V, s.C, **kw)
    return geodesic_rbf_precompute(V, F, s.C, s.fid, s.B, **{k: v for k, v in kw.items() if k != "F"})


@pytest.mark.parametrize("method", ["multi", "single", "geodesic"])
@pytest.mark.parametrize("smooth", MODES)
def test_fused_equals_the_unfused_reference(model, method, smooth):
    V, F, W, s = model
    e = _embedding(method, V, F, W, s, smooth)
    assert e.smoothing is not None and e.smoothing.band_vertices.size > 0
    for U in _frames(len(s.C)):
        r = e.deform(U)
        assert _rel(r.V, e.deform_reference(U), U) < 1e-12
        assert set(r.stages_ms) == {"interpolate", "smooth"} and r.stages_ms["smooth"] == 0.0


@pytest.mark.parametrize("smooth", MODES)
def test_mixed_folded_and_solved_blocks(model, monkeypatch, smooth):
    """Some domains keep their LU factors (their columns are coefficients solved each frame), some are folded."""
    V, F, W, s = model
    monkeypatch.setattr(rbf, "LU_SOLVE_MIN", 20)
    e = _embedding("multi", V, F, W, s, smooth)
    sizes = [f.n for f in e._factors]
    assert any(n >= 20 for n in sizes) and any(n < 20 for n in sizes), sizes
    assert len(e._fused.unfolded) == sum(n >= 20 for n in sizes)
    for U in _frames(len(s.C), seed=1):
        assert _rel(e.deform(U).V, e.deform_reference(U), U) < 1e-12


@pytest.mark.parametrize("method", ["multi", "single"])
@pytest.mark.parametrize("band, iterations", [(0, 5), (2, 0), (0, 0)])
def test_band_0_and_iterations_0(model, method, band, iterations):
    """Band 0 smooths the seam vertices only; no iterations is plain interpolation."""
    V, F, W, s = model
    e = _embedding(method, V, F, W, s, "displacements", band=band, iterations=iterations)
    assert (e.smoothing is None) == (iterations == 0)
    for U in _frames(len(s.C), 2, seed=2):
        r = e.deform(U)
        assert _rel(r.V, e.deform_reference(U), U) < 1e-12
        if iterations == 0:
            assert _rel(r.V, V + e.displacements(U), U) < 1e-12
        else:  # the seam vertices moved, nothing else
            moved = np.abs(r.V - V - e.displacements(U)).max(axis=1) > 1e-9
            assert moved.any() and set(np.flatnonzero(moved)) <= set(e.smoothing.band_vertices)


@pytest.mark.parametrize("smooth", [*MODES, None])
def test_operator_matrix_is_the_reference_column_by_column(model, smooth):
    """X = X0 + T U: X0 is the reference at U = 0, and every column of T its response to one unit displacement."""
    V, F, W, s = model
    e = _embedding("multi", V, F, W, s, smooth)
    op = e._fused
    n = len(s.C)
    X0 = e.deform_reference(np.zeros((n, 3)))
    np.testing.assert_allclose(op.X0, X0, rtol=0, atol=1e-12)
    T = op.dense()
    assert T.shape == (len(V), n)  # all folded: the columns are the centres
    rng = np.random.default_rng(4)
    for k in rng.choice(n, 12, replace=False):
        for c in range(3):
            U = np.zeros((n, 3))
            U[k, c] = 1.0
            col = (e.deform_reference(U) - X0)[:, c]
            np.testing.assert_allclose(T[:, k], col, rtol=0, atol=1e-12)
    # outside the band a row reads its own domain's centres only
    vdom, cdom = e.partition.vertex_domain, e.partition.centre_domain
    out = np.ones(len(V), dtype=bool)
    if e.smoothing is not None:
        out[e.smoothing.band_vertices] = False
    assert not (T[out] * (vdom[out, None] != cdom[None, :])).any()


def test_interpolation_is_exact_at_centres_on_vertices(model):
    """Smoothing off: a centre placed on a vertex moves that vertex by exactly its displacement."""
    V, F, W, _ = model
    rng = np.random.default_rng(5)
    vid = rng.choice(len(V), 90, replace=False)
    fid = np.array([np.flatnonzero((F == v).any(axis=1))[0] for v in vid])
    B = (F[fid] == vid[:, None]).astype(float)
    C = V[vid]
    e = multi_domain_rbf_precompute(V, F, W, C, fid, B, smooth=None)
    U = rng.normal(size=C.shape)
    assert _rel(e.deform(U).V[vid], V[vid] + U, U) < 1e-9


@pytest.mark.parametrize("method", ["multi", "single", "geodesic"])
def test_affine_motion_is_reproduced(model, method):
    """A global affine map of the centres moves every vertex by that map (displacement smoothing, and none)."""
    V, F, W, s = model
    A = np.array([[0.9, -0.3, 0.1], [0.35, 1.1, -0.2], [0.05, 0.25, 0.8]])
    b = np.array([0.3, -0.2, 0.5])
    U = s.C @ A.T + b - s.C
    for smooth in ("displacements", None):
        e = _embedding(method, V, F, W, s, smooth)
        assert _rel(e.deform(U).V, V @ A.T + b, U) < 1e-9


def test_many_domains_and_a_domain_at_the_minimum():
    """24 bones in a chain, and one domain with exactly the fewest centres a domain may keep."""
    V, F, W = capsule_model(40, n_bones=24, length=12.0)
    s = poisson_disk_centres(V, F, 600, seed=1)
    part = partition_domains(V, F, W, s.C, s.fid, s.B, rings=2, min_centres=4)
    # keep exactly 4 centres of one interior domain (the minimum with min_centres=4), all centres elsewhere
    d = part.n_domains // 2
    k = np.flatnonzero(part.centre_domain == d)
    keep = np.setdiff1d(np.arange(len(s.C)), k[4:])
    C, fid, B = s.C[keep], s.fid[keep], s.B[keep]
    for smooth in MODES:
        e = multi_domain_rbf_precompute(V, F, W, C, fid, B, min_centres=4, smooth=smooth)
        counts = np.bincount(e.partition.centre_domain)
        assert e.partition.n_domains >= 20 and counts.min() == 4 and not e.merges
        assert e._fused.n_groups > e.partition.n_domains  # seam groups beside the domains
        for U in _frames(len(C), 2, seed=6):
            assert _rel(e.deform(U).V, e.deform_reference(U), U) < 1e-12


def test_displacements_are_computed_on_request_and_kept_for_the_frame(model):
    V, F, W, s = model
    e = _embedding("multi", V, F, W, s, "positions")
    U = _frames(len(s.C), 1, seed=7)[0]
    r = e.deform(U)
    D = e.displacements(U)
    U[:] = 0.0  # the caller reuses its array: the frame's D is still the frame's
    np.testing.assert_array_equal(r.D, D)
    assert r.D is r.D  # computed once


@pytest.mark.parametrize("iterations", [1, 2, 4])
@pytest.mark.parametrize("smooth", MODES)
def test_any_number_of_iterations(model, iterations, smooth):
    """The iterations end in the operator's own buffer whatever their parity."""
    V, F, W, s = model
    e = _embedding("multi", V, F, W, s, smooth, iterations=iterations)
    for U in _frames(len(s.C), 2, seed=8):
        assert _rel(e.deform(U).V, e.deform_reference(U), U) < 1e-12


@pytest.mark.parametrize("method", ["single", "geodesic"])
@pytest.mark.parametrize("smooth", MODES)
def test_single_rbf_solved_every_frame(model, monkeypatch, method, smooth):
    """The single-RBF baselines from LU_SOLVE_MIN centres on: coefficients solved per frame, band rows fused."""
    V, F, W, s = model
    monkeypatch.setattr(rbf, "LU_SOLVE_MIN", 20)
    e = _embedding(method, V, F, W, s, smooth)
    assert len(e._fused.unfolded) == 1 and e._operator.MT[0] is None
    for U in _frames(len(s.C), 2, seed=9):
        assert _rel(e.deform(U).V, e.deform_reference(U), U) < 1e-12
