"""Local Newton on a cluster of cells (primo.cluster): its matrix, its energy bookkeeping, its effect on a solve."""
import numpy as np
import pytest

from meshes import box_cage
from primo import cluster
from primo.cluster import ClusterNewton, _newton_step, dense_hessian
from primo.constraints import rigid_handle_motion
from primo.energy import CouplingEnergy, rodrigues
from primo.solver import PrimoSolver


def _bar(shape=(10, 3, 3)):
    c = box_cage(shape, h=1.0, origin=(-shape[0] / 2, -1.5, -1.5))
    x = c.centres[:, 0]
    return c, np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())


def _twisted(c, cells, angle=1.2, seed=0):
    """The rest state with ``cells`` turned by ``angle`` about random axes (the others at rest)."""
    rng = np.random.default_rng(seed)
    R = np.tile(np.eye(3), (c.n_cells, 1, 1))
    t = np.zeros((c.n_cells, 3))
    ax = rng.standard_normal((len(cells), 3))
    R[cells] = rodrigues(angle * ax / np.linalg.norm(ax, axis=1, keepdims=True))
    t[cells] = 0.1 * rng.standard_normal((len(cells), 3))
    return R, t


@pytest.mark.parametrize("soft", [False, True])
def test_dense_cluster_matrix_is_the_whole_cages_exact_hessian_restricted_to_it(soft):
    c, a, b = _bar()
    rng = np.random.default_rng(1)
    pts = c.centres[rng.choice(c.n_cells, 12, replace=False)] + 0.2 * rng.standard_normal((12, 3)) if soft else None
    s = PrimoSolver(c, np.r_[a, b], soft_points=pts, soft_weight=3.0)
    R = rodrigues(0.5 * rng.standard_normal((c.n_cells, 3)))
    t = 0.3 * rng.standard_normal((c.n_cells, 3))
    y = None if pts is None else pts + 0.5
    _, _, K = s.energy.value_and_gradient(R, t, y, geometric=True)
    full = s.pattern.csr(s._bsr(R, K=K[s.free])).toarray()
    cells = np.sort(rng.choice(s.free, 17, replace=False))
    lmap = np.full(c.n_cells, -1, np.int64)
    lmap[cells] = np.arange(len(cells))
    en = s.energy
    inner = np.flatnonzero((lmap[en.fi] >= 0) & (lmap[en.fj] >= 0))
    cd = en._cdata
    terms = tuple(cd[k] for k in ("Ksum", "asum", "count", "fi", "fj", "Kij", "abar_i", "abar_j"))
    H = dense_hessian(R, terms, en.scale, cd["sc"], cd["sq"], en.sscale, lmap, inner, K[cells])
    idx = (6 * s.fmap[cells][:, None] + np.arange(6)).ravel()
    ref = full[np.ix_(idx, idx)]
    assert np.abs(H - ref).max() <= 1e-12 * np.abs(ref).max()


@pytest.mark.parametrize("soft", [False, True])
def test_refine_lowers_the_whole_cages_energy_by_what_it_reports_and_moves_only_its_cluster(soft):
    c, a, b = _bar()
    loose = np.flatnonzero(~np.isin(np.arange(c.n_cells), np.r_[a, b]))[[20, 21, 33]]
    # soft points on the loose cells, on a neighbour and far away: only the cluster's own count
    pts = c.centres[np.r_[loose, loose[0] + 1, 5]] + 0.1 if soft else None
    s = PrimoSolver(c, np.r_[a, b], soft_points=pts, soft_weight=2.0)
    en = s.energy
    R, t = _twisted(c, loose)
    y = None if pts is None else pts + np.array([0.3, -0.2, 0.1])
    E0 = en.value(R, t, y)
    d = np.zeros((len(s.free), 6))
    d[s.fmap[loose], :3] = 1.0  # a step that moved these three cells only
    local = ClusterNewton(en, s.free)
    cells = local.cluster(d)
    assert set(loose) <= set(cells) and set(cells) <= set(s.free)
    Rn, tn, E, steps = local.refine(R, t, y, E0, d, target=1e-12 * E0)
    assert steps > 0 and E < 0.5 * E0
    assert abs(E - en.value(Rn, tn, y)) <= 1e-12 * E0  # the cluster's terms are all that changed
    out = np.setdiff1d(np.arange(c.n_cells), cells)
    assert (Rn[out] == R[out]).all() and (tn[out] == t[out]).all()
    # local Newton converged: the cluster's own gradient is gone (its neighbours outside are held)
    _, g = en.value_and_gradient(Rn, tn, y)
    _, g0 = en.value_and_gradient(R, t, y)
    assert np.abs(g[cells]).max() <= 1e-6 * np.abs(g0[cells]).max()


def test_a_step_spread_over_the_cage_is_not_local_and_the_cluster_is_capped():
    c, a, b = _bar((30, 4, 4))
    s = PrimoSolver(c, np.r_[a, b])
    local = ClusterNewton(s.energy, s.free)
    assert local.cluster(np.ones((len(s.free), 6))) is None
    assert local.cluster(np.zeros((len(s.free), 6))) is None
    d = np.zeros((len(s.free), 6))
    d[:cluster.CORE_CELLS, 0] = 1.0 + np.arange(cluster.CORE_CELLS)  # as many cells as the core allows
    cells = local.cluster(d)
    assert cells is not None and len(cells) <= cluster.MAX_CELLS
    assert set(s.free[np.argsort(-d[:, 0])[:10]]) <= set(cells)  # the most moved are kept when the ring is cut


def test_newton_step_on_an_indefinite_matrix_is_shifted_and_descends():
    rng = np.random.default_rng(2)
    Q, _ = np.linalg.qr(rng.standard_normal((12, 12)))
    H = Q @ np.diag(np.r_[-0.5, np.linspace(0.1, 3, 11)]) @ Q.T
    g = rng.standard_normal(12)
    step, mu = _newton_step(H, g)
    assert mu > 0.5 and float(g @ step) < 0
    step0, mu0 = _newton_step(H @ H + np.eye(12), g)  # definite: plain Newton
    assert mu0 == 0 and np.allclose((H @ H + np.eye(12)) @ step0, -g)


def test_solve_with_local_newton_reaches_the_same_minimum_in_fewer_whole_cage_iterations():
    # three cells turned by 2 radians in a bar whose ends barely move: after the first step only they are off
    c, a, b = _bar((12, 3, 3))
    loose = np.flatnonzero((np.abs(c.centres[:, 0] - 0.5) < 1) & (c.centres[:, 1] > 0))
    out = {}
    for on in (False, True):
        s = PrimoSolver(c, np.r_[a, b], local_newton=on)
        ra, ta = rigid_handle_motion(c, a, np.eye(3))
        rb, tb = rigid_handle_motion(c, b, rodrigues(np.array([0.0, 0.0, 0.1])), pivot=c.centres[b].mean(0))
        init = _twisted(c, loose, angle=2.0, seed=3)
        r = s.solve(np.concatenate([ra, rb]), np.concatenate([ta, tb]), init=init, rel_tol=1e-12, grad_tol=1e-12)
        assert r.converged and (np.diff(r.energies) <= 0).all()
        out[on] = r
    assert out[True].extra["local_clusters"] > 0 and out[True].extra["local_newton_steps"] > 0
    assert out[False].extra["local_clusters"] == 0
    assert abs(out[True].energy - out[False].energy) <= 1e-8 * out[False].energy
    assert out[True].iterations < out[False].iterations


def test_local_newton_needs_the_compiled_energy():
    c, a, b = _bar()
    with pytest.raises(ValueError, match="compiled"):
        ClusterNewton(CouplingEnergy(c, compiled=False), np.arange(c.n_cells))
    s = PrimoSolver(c, np.r_[a, b], linear="frozen")
    assert s._local is None


def test_refine_is_skipped_after_small_steps_and_where_the_gradient_left_the_cluster():
    c, a, b = _bar()
    s = PrimoSolver(c, np.r_[a, b])
    en = s.energy
    loose = s.free[[20, 21, 33]]
    R, t = _twisted(c, loose)
    E0, g = en.value_and_gradient(R, t)
    d = np.zeros((len(s.free), 6))
    d[s.fmap[loose], :3] = 1.0
    local = ClusterNewton(en, s.free)
    assert local.refine(R, t, None, E0, d, 1e-12 * E0, predicted=E0, g=g) is not None  # the gradient is there
    assert local.refine(R, t, None, E0, d, 1e-3 * E0, predicted=5e-3 * E0) is None  # predicted < 10 x target
    far = np.zeros_like(g)
    far[s.free[-1]] = 1.0  # all of the gradient on a cell outside the cluster
    assert local.refine(R, t, None, E0, d, 1e-12 * E0, predicted=E0, g=far) is None
