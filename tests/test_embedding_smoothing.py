"""Cotangent seam smoothing: formula (2), band restriction, obtuse triangles."""
import igl
import numpy as np
import pytest

from embedding.smoothing import cotangent_weights, laplacian_smooth, seam_smoothing_precompute
from embedding.synthetic import uv_sphere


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
