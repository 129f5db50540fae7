"""Multi-domain RBF and the baselines: interpolation, affine precision, locality, scipy agreement, bad input."""
import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from embedding.baselines import geodesic_rbf_precompute, single_rbf_precompute
from embedding.rbf import multi_domain_rbf_precompute
from embedding.sampling import poisson_disk_centres


def _affine(X):
    A = np.array([[0.9, -0.3, 0.1], [0.35, 1.1, -0.2], [0.05, 0.25, 0.8]])
    return X @ A.T + [0.3, -0.2, 0.5] - X


def _rel(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


def test_interpolates_every_centre(model):
    V, F, W, s = model
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B)
    U = np.random.default_rng(1).normal(size=s.C.shape)
    for d in range(e.partition.n_domains):
        k = np.flatnonzero(e.partition.centre_domain == d)
        assert _rel(e.evaluate(U, s.C[k], domain=d), U[k]) < 1e-9


def test_single_interpolates_every_centre(model):
    V, F, W, s = model
    e = single_rbf_precompute(V, s.C)
    U = np.random.default_rng(2).normal(size=s.C.shape)
    assert _rel(e.evaluate(U, s.C), U) < 1e-9


def _methods(V, F, W, s, smooth):
    band = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth=None).partition.band_mask
    kw = dict(smooth=smooth, smoothing_iterations=5)
    yield multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, band=2, **kw)
    yield single_rbf_precompute(V, s.C, F=F, band_mask=band if smooth else None, **kw)
    yield geodesic_rbf_precompute(V, F, s.C, s.fid, s.B, band_mask=band if smooth else None, **kw)


@pytest.mark.parametrize("smooth", [None, "displacements"])
def test_affine_precision(model, smooth):
    V, F, W, s = model
    for e in _methods(V, F, W, s, smooth):
        r = e.deform(_affine(s.C))
        err = np.abs(r.V - (V + _affine(V))).max()
        assert err < 1e-9, (e.method, smooth, err)
        if smooth:
            assert e.smoothing is not None and e.smoothing.band_vertices.size > 0


def test_position_smoothing_moves_only_the_band(model):
    V, F, W, s = model
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth="positions")
    r = e.deform(_affine(s.C))
    out = ~e.partition.band_mask
    assert np.abs(r.V[out] - (V + _affine(V))[out]).max() < 1e-9
    # positions smoothing shrinks the curved band slightly: the paper's behaviour
    assert np.abs(r.V[~out] - (V + _affine(V))[~out]).max() > 1e-6


@pytest.mark.parametrize("smooth", [None, "displacements", "positions"])
def test_locality(model, smooth):
    V, F, W, s = model
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth=smooth)
    p = e.partition
    U = np.zeros_like(s.C)
    moved = p.centre_domain == 2
    U[moved] = np.random.default_rng(3).normal(size=(moved.sum(), 3))
    r = e.deform(U)
    other = p.vertex_domain != 2
    assert np.abs(r.D[other]).max() == 0.0
    assert np.abs(r.D[~other]).max() > 0.1
    far = other & ~p.band_mask
    assert np.abs(r.V[far] - V[far]).max() == 0.0
    if smooth:
        assert np.abs(r.V[other & p.band_mask] - V[other & p.band_mask]).max() > 0  # the band does feel it


def test_single_agrees_with_scipy(model):
    V, F, W, s = model
    e = single_rbf_precompute(V, s.C)
    U = np.random.default_rng(4).normal(size=s.C.shape)
    ref = RBFInterpolator(s.C, U, kernel="gaussian", epsilon=1.0 / e.sigmas[0], degree=1)(V)
    assert _rel(e.deform(U).V - V, ref) < 1e-8


def test_results_carry_timings_and_report(model):
    V, F, W, s = model
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B)
    assert e.init_ms > 0 and set(e.init_stages_ms) >= {"systems", "smoothing"}
    assert e.sigmas.shape == (6,) and (e.conds < 1e12).all() and e.merges == []
    assert "mean nearest-neighbour" in e.sigma_rule
    r = e.deform(np.zeros_like(s.C))
    assert r.runtime_ms > 0 and set(r.stages_ms) == {"interpolate", "smooth"}
    assert np.array_equal(r.V, V)


def test_bad_displacements(model):
    V, F, W, s = model
    e = multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B)
    with pytest.raises(ValueError, match=r"U must have shape \(120, 3\)"):
        e.deform(np.zeros((119, 3)))
    with pytest.raises(ValueError, match=r"U must have shape"):
        e.deform(np.zeros((120, 2)))
    U = np.zeros_like(s.C)
    U[7, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        e.deform(U)


def test_ill_conditioned_sigma_is_an_error(model):
    V, F, W, s = model
    with pytest.raises(ValueError, match=r"domain 0 \(bones \[0\].*sigma=.*estimated condition number [0-9.e+]+ > 1e\+12"):
        multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, sigma_factor=60.0)
    with pytest.raises(ValueError, match="single RBF .*ill-conditioned"):
        single_rbf_precompute(V, s.C, sigma_factor=60.0)
    with pytest.raises(ValueError, match="sigma must be positive"):
        multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, sigma=-1.0)


def test_bad_inputs_at_the_door(model):
    V, F, W, s = model
    with pytest.raises(ValueError, match=r"C must have shape"):
        multi_domain_rbf_precompute(V, F, W, s.C[:, :2], s.fid, s.B)
    with pytest.raises(ValueError, match="fid must have one entry per centre"):
        multi_domain_rbf_precompute(V, F, W, s.C, s.fid[:-1], s.B)
    with pytest.raises(ValueError, match="barycentric"):
        multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B * 2)
    with pytest.raises(ValueError, match="smooth must be"):
        multi_domain_rbf_precompute(V, F, W, s.C, s.fid, s.B, smooth="normals")


def test_heat_and_exact_geodesics_against_great_circles():
    from embedding.baselines import centre_geodesics
    from primo.models.characters import uv_sphere

    V, F = uv_sphere(24)
    s = poisson_disk_centres(V, F, 12, seed=2)
    Cn = s.C / np.linalg.norm(s.C, axis=1, keepdims=True)
    G = np.arccos(np.clip(V @ Cn.T, -1, 1))  # geodesics of the unit sphere the mesh approximates
    far = G > 0.3
    rel = {}
    for g in ("heat", "exact"):
        Dcc, Dvc = centre_geodesics(V, F, s.fid, s.B, geodesics=g)
        rel[g] = np.abs(Dvc[far] - G[far]) / G[far]
        assert np.allclose(Dcc, Dcc.T) and np.abs(np.diag(Dcc)).max() < 1e-6
    assert np.percentile(rel["exact"], 95) < 0.005  # polyhedral vs smooth sphere
    assert np.median(rel["heat"]) < 0.05 and np.percentile(rel["heat"], 95) < 0.1
    e = geodesic_rbf_precompute(V, F, s.C, s.fid, s.B)  # heat by default
    assert "heat" in e.sigma_rule
    with pytest.raises(ValueError, match="geodesics must be"):
        centre_geodesics(V, F, s.fid, s.B, geodesics="fast")


@pytest.mark.parametrize("method", ["single", "geodesic"])
def test_baselines_report_their_setup_stages(model, method):
    V, F, W, s = model
    band = np.zeros(len(V), dtype=bool)
    band[:40] = True
    for mask in (None, band):
        if method == "single":
            e = single_rbf_precompute(V, s.C, F=F, band_mask=mask)
        else:
            e = geodesic_rbf_precompute(V, F, s.C, s.fid, s.B, band_mask=mask)
        assert e.method == method and len(e.sigmas) == 1 and e.partition is None
        assert (e.smoothing is None) == (mask is None)
        first = ["geodesics"] if method == "geodesic" else []
        assert list(e.init_stages_ms) == [*first, "systems", "smoothing", "assemble"]
        assert all(v >= 0 for v in e.init_stages_ms.values())
        assert sum(e.init_stages_ms.values()) <= e.init_ms


@pytest.mark.parametrize("change, message", [
    ({"W": "nan"}, "W contains NaN"),
    ({"fid": "out"}, "outside 0.."),
    ({"C": "short"}, r"fid must have one entry per centre \(119\)"),
])
def test_partition_and_embedding_check_their_inputs_alike(model, change, message):
    from embedding.domains import partition_domains

    V, F, W, s = model
    args = {"V": V, "F": F, "W": W.copy(), "C": s.C, "fid": s.fid.copy(), "B": s.B}
    if "W" in change:
        args["W"][3, 0] = np.nan
    if "fid" in change:
        args["fid"][5] = len(F)
    if "C" in change:
        args["C"] = s.C[:-1]
    msgs = []
    for f in (partition_domains, multi_domain_rbf_precompute):
        with pytest.raises(ValueError, match=message) as err:
            f(*args.values())
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1]
