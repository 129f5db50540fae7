"""Cotangent seam smoothing: formula (2), band restriction, obtuse triangles."""
import igl
import numpy as np
import pytest

from embedding.smoothing import laplacian_smooth, seam_smoothing_precompute
from embedding.surface import cotangent_weights
from primo.models.characters import uv_sphere


def _obtuse_fan():
    # a flat fan around vertex 0 whose outer triangles are very obtuse at the rim
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    rim = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(6)])
    far = np.column_stack([3 * np.cos(ang + np.pi / 6), 3 * np.sin(ang + np.pi / 6), np.zeros(6)])
    V = np.vstack([[0, 0, 0.0], rim, far])
    F = [[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)]
    # thin triangles: rim edge with an apex just outside it, obtuse at the apex
    F += [[1 + i, 7 + i, 1 + (i + 1) % 6] for i in range(6)]
    V[7:] = 1.02 * (rim + np.roll(rim, -1, axis=0)) / 2
    return V, np.array(F, dtype=np.int64)


def test_weights_match_igl_and_are_clamped_on_obtuse_triangles():
    V, F = _obtuse_fan()
    raw = cotangent_weights(V, F, clamp=None)
    L = igl.cotmatrix(V, F).tocsr()
    L.setdiag(0)
    assert abs(raw - L).max() < 1e-12
    assert raw.data.min() < 0  # the obtuse apex makes some weights negative
    safe = cotangent_weights(V, F)
    assert safe.data.min() > 0 and abs(safe - safe.T).max() == 0


def test_smoothing_stays_in_the_convex_hull_on_obtuse_triangles():
    V, F = _obtuse_fan()
    rng = np.random.default_rng(0)
    X = rng.normal(size=(len(V), 3))
    band = np.zeros(len(V), dtype=bool)
    band[:7] = True
    Y = laplacian_smooth(V, F, X, band, iterations=200)
    assert np.isfinite(Y).all()
    # maximum principle: band values stay within the range of the fixed boundary values
    lo, hi = X[~band].min(axis=0), X[~band].max(axis=0)
    assert (Y[band] >= lo - 1e-12).all() and (Y[band] <= hi + 1e-12).all()
    assert np.array_equal(Y[~band], X[~band])
    # raw cotangent weights leave the hull
    Yr = laplacian_smooth(V, F, X, band, iterations=200, clamp=None)
    assert not ((Yr[band] >= lo - 1e-6).all() and (Yr[band] <= hi + 1e-6).all())


def test_one_iteration_is_formula_2():
    V, F = uv_sphere(6)
    X = V + np.random.default_rng(1).normal(scale=0.1, size=V.shape)
    band = np.zeros(len(V), dtype=bool)
    band[5:20] = True
    Wt = cotangent_weights(V, F).toarray()
    expect = X.copy()
    for i in np.flatnonzero(band):
        expect[i] = X[i] + (Wt[i] @ (X - X[i])) / Wt[i].sum()
    sm = seam_smoothing_precompute(V, F, band, iterations=1, mode="positions")
    assert np.abs(sm.apply(X, np.zeros_like(X)) - expect).max() < 1e-12


def test_bad_arguments():
    V, F = uv_sphere(5)
    band = np.ones(len(V), dtype=bool)
    with pytest.raises(ValueError, match="mode must be"):
        seam_smoothing_precompute(V, F, band, mode="normals")
    with pytest.raises(ValueError, match="needs the centres"):
        seam_smoothing_precompute(V, F, band, mode="displacements")
    with pytest.raises(ValueError, match="band mask must have shape"):
        seam_smoothing_precompute(V, F, band[:-1], mode="positions")
    with pytest.raises(ValueError, match="iterations"):
        seam_smoothing_precompute(V, F, band, iterations=-1, mode="positions")


# --- the three smoothing modes: rest pose, affine precision, locality ---------------------------

from embedding.rbf import multi_domain_rbf_precompute  # noqa: E402
from embedding.sampling import poisson_disk_centres  # noqa: E402
from primo.models.characters import capsule_model  # noqa: E402


@pytest.fixture(scope="module")
def chain():
    # six bones in a chain: five seams, each band a few rings apart from the next
    V, F, W = capsule_model(60, n_bones=6)
    s = poisson_disk_centres(V, F, 400, seed=0)
    return V, F, W, s


def _rotation(deg):
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


@pytest.mark.parametrize("mode", ["displacements", "rest-corrected", "positions"])
def test_moving_one_domain_moves_no_seam_between_other_domains(chain, mode):
    V, F, W, s = chain
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth=mode, smoothing_iterations=5, band=2)
    p = e.partition
    assert p.n_domains >= 6 and not p.merges
    end = int(p.vertex_domain[np.argmax(V[:, 2])])  # the domain at one end of the chain
    U = np.zeros_like(s.C)
    moved = p.centre_domain == end
    R = _rotation(70)
    U[moved] = s.C[moved] @ R.T + [0.2, -0.1, 0.3] - s.C[moved]
    X = e.deform(U).V
    # the neighbour of the moved domain, and every domain beyond it
    E = np.array([(a, b) for a, b in {(int(x), int(y)) for x, y in zip(p.vertex_domain[F[:, 0]], p.vertex_domain[F[:, 1]])} if a != b])
    near = {end} | {int(b) for a, b in E if a == end} | {int(a) for a, b in E if b == end}
    still = ~np.isin(p.vertex_domain, list(near))
    unmoved_seams = still & p.seam
    assert unmoved_seams.sum() > 100
    if mode == "positions":
        # the paper's formula moves every band even at rest (see test_rest_pose)
        assert np.abs(X[unmoved_seams] - V[unmoved_seams]).max() > 1e-4
    else:
        assert np.array_equal(X[still], V[still])
        # while the moved seam is smoothed
        assert np.abs(X[p.band_mask & (p.vertex_domain == end)] - (V + e.displacements(U))[p.band_mask & (p.vertex_domain == end)]).max() > 1e-3


@pytest.mark.parametrize("mode", ["displacements", "rest-corrected", "positions"])
def test_rest_pose_and_affine_precision(chain, mode):
    V, F, W, s = chain
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth=mode, smoothing_iterations=5, band=2)
    rest = np.abs(e.deform(np.zeros_like(s.C)).V - V).max()
    L = _rotation(40) @ np.diag([1.1, 0.9, 1.2])
    aff = lambda X: X @ L.T + [0.3, -0.2, 0.5] - X  # noqa: E731
    err = np.abs(e.deform(aff(s.C)).V - (V + aff(V))).max()
    shift = np.abs(e.deform(np.tile([0.3, -0.2, 0.5], (len(s.C), 1))).V - (V + [0.3, -0.2, 0.5])).max()
    if mode == "displacements":
        assert rest == 0.0 and err < 1e-9 and shift < 1e-12
    elif mode == "rest-corrected":
        assert rest == 0.0 and shift < 1e-12 and err > 1e-4  # the dent turns with the surface
    else:
        assert rest > 1e-4 and err > 1e-4  # the paper's formula changes the rest pose


def test_displacement_mode_matches_an_independent_formula():
    # X_i = V_i + (S^k D)_i - sum_d beta_id A_d delta_i, with dense powers and per-domain lstsq
    V, F, W = capsule_model(18, n_bones=6)
    s = poisson_disk_centres(V, F, 150, seed=1)
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth="displacements", smoothing_iterations=3, band=2)
    p = e.partition
    U = np.random.default_rng(5).normal(scale=0.1, size=s.C.shape)
    D = e.displacements(U)
    m = len(V)
    Wt = cotangent_weights(V, F).toarray()
    T = np.eye(m)
    band = p.band_mask
    T[band] = Wt[band] / Wt[band].sum(1, keepdims=True)
    Sk = np.linalg.matrix_power(T, 3)
    delta = (Sk @ V - V)[band]
    beta = np.stack([Sk[band] @ (p.vertex_domain == d) for d in range(p.n_domains)], 1)
    A = []
    for d in range(p.n_domains):
        k = p.centre_domain == d
        P = np.column_stack([np.ones(k.sum()), s.C[k]])
        A.append(np.linalg.lstsq(P, U[k], rcond=None)[0][1:])  # (3, 3): rows x, y, z
    corr = sum(beta[:, d : d + 1] * (delta @ A[d]) for d in range(p.n_domains))
    expect = V + D
    expect[band] = V[band] + (Sk @ D)[band] - corr
    assert np.abs(e.deform(U).V - expect).max() < 1e-10
