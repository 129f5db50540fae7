"""The two-level preconditioner over the voxel hierarchy: aggregates, Galerkin matrix, cycle, solves."""
import numpy as np
import pytest

from meshes import box_cage
from primo import multigrid
from primo.constraints import rigid_handle_motion
from primo.energy import rodrigues
from primo.linalg import available_backends
from primo.multigrid import SMOOTHER_DAMPING, aggregates
from primo.solver import PrimoSolver, _psd


def _setup(shape=(6, 4, 3), seed=0):
    c = box_cage(shape, h=1.0)
    x = c.centres[:, 0]
    hc = np.flatnonzero(x == x.min())
    s = PrimoSolver(c, hc, precond="twolevel")
    rng = np.random.default_rng(seed)
    R = rodrigues(0.4 * rng.standard_normal((c.n_cells, 3)))
    t = 0.2 * rng.standard_normal((c.n_cells, 3))
    _, _, K = s.energy.value_and_gradient(R, t, None, geometric=True)
    Kf = K[s.free]
    return c, s, R, t, s._bsr(R, K=Kf), _psd(Kf) - Kf


def _dense(s, data, dK, cent, agg):
    nf, na = len(s.free), agg.max() + 1
    M = s.pattern.csr(data).toarray()
    for k in range(nf):
        M[6 * k:6 * k + 3, 6 * k:6 * k + 3] += dK[k]
    pc = np.zeros((na, 3))
    np.add.at(pc, agg, cent)
    pc /= np.bincount(agg)[:, None]
    P = np.zeros((6 * nf, 6 * na))
    for i in range(nf):
        d = cent[i] - pc[agg[i]]
        blk = np.eye(6)
        blk[3:, :3] = -np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
        P[6 * i:6 * i + 6, 6 * agg[i]:6 * agg[i] + 6] = blk
    return M, P


def test_aggregates_are_two_cube_blocks_split_where_no_face_joins_them():
    c = box_cage((4, 4, 2), h=1.0)
    agg = aggregates(c, np.arange(c.n_cells))
    assert agg.max() + 1 == 4 and (np.bincount(agg) == 8).all()
    blocks = c.ijk // 2
    for a in range(4):
        assert (blocks[agg == a] == blocks[agg == a][0]).all()
    # two bars side by side with a gap of one voxel: in one 2x2x2 block but not face-joined
    c2 = box_cage((2, 3, 2), h=1.0)
    keep = np.flatnonzero(c2.ijk[:, 1] != 1)  # the free cells: rows y = 0 and y = 2, none at y = 1
    agg2 = aggregates(c2, keep)
    lower, upper = agg2[c2.ijk[keep, 1] == 0], agg2[c2.ijk[keep, 1] == 2]
    assert len(set(lower)) == 1 and len(set(upper)) == 1 and set(lower).isdisjoint(upper)


def test_galerkin_matrix_and_cycle_equal_their_dense_definitions(monkeypatch):
    monkeypatch.setattr(multigrid, "COARSE_RIDGE", 0.0)
    c, s, R, t, data, dK = _setup()
    tl = multigrid.TwoLevel(s.pattern, s._mg.agg, single=False)
    cent = (c.centres + t)[s.free]
    tl.update(data, cent, R[s.free], dK)
    M, P = _dense(s, data, dK, cent, tl.agg)
    Ac = P.T @ M @ P
    Ag = tl.coarse.csr(multigrid._galerkin(data, s.pattern.diag_slot, dK, s.pattern.off_slot, s.pattern.offT_slot, s.pattern.pairs,
                                           tl.agg, tl._d, tl.coarse.diag_slot, tl._c_slot, tl._ct_slot,
                                           tl.coarse.nblocks)).toarray()
    assert np.abs(Ag - Ac).max() <= 1e-13 * np.abs(Ac).max()
    D = np.zeros_like(M)
    for k in range(len(s.free)):
        D[6 * k:6 * k + 6, 6 * k:6 * k + 6] = M[6 * k:6 * k + 6, 6 * k:6 * k + 6]
    Dinv, w = np.linalg.inv(D), SMOOTHER_DAMPING
    r = np.random.default_rng(1).standard_normal(M.shape[0])
    z = w * Dinv @ r
    z = z + P @ np.linalg.solve(Ac, P.T @ (r - M @ z))
    z = z + w * Dinv @ (r - M @ z)
    assert np.abs(tl.apply(r) - z).max() <= 1e-10 * np.abs(z).max()
    B = np.column_stack([tl.apply(e) for e in np.eye(M.shape[0])])
    assert np.abs(B - B.T).max() <= 1e-9 * np.abs(B).max()  # symmetric ...
    assert np.linalg.eigvalsh(0.5 * (B + B.T)).min() > 0  # ... and positive definite: a CG preconditioner
    t32 = multigrid.TwoLevel(s.pattern, s._mg.agg)  # the default: single precision products and factor
    t32.update(data, cent, R[s.free], dK)
    assert np.abs(t32.apply(r) - z).max() <= 1e-4 * np.abs(z).max()


def test_reused_coarse_factor_turned_with_its_aggregates_equals_a_fresh_one():
    # a common rotation of every cell (the state turned rigidly): the turned coarse factor is exact
    c, s, R, t, data, dK = _setup(seed=2)
    tl = multigrid.TwoLevel(s.pattern, s._mg.agg, single=False)
    cent = (c.centres + t)[s.free]
    tl.update(data, cent, R[s.free], dK)
    Q = rodrigues(np.array([0.3, -0.5, 0.8]))
    R2, t2 = Q @ R, (Q @ (c.centres + t).T).T - c.centres  # every cell's motion followed by Q about 0
    _, _, K2 = s.energy.value_and_gradient(R2, t2, None, geometric=True)
    data2, dK2 = s._bsr(R2, K=K2[s.free]), _psd(K2[s.free]) - K2[s.free]
    cent2 = (c.centres + t2)[s.free]
    r = np.random.default_rng(3).standard_normal(6 * len(s.free))
    tl.update(data2, cent2, R2[s.free], dK2, coarse=False)
    turned = tl.apply(r)
    tl.update(data2, cent2, R2[s.free], dK2, coarse=True)
    fresh = tl.apply(r)
    assert np.abs(turned - fresh).max() <= 1e-9 * np.abs(fresh).max()


@pytest.mark.skipif("pardiso" not in available_backends(), reason="MKL Pardiso not available")
def test_solver_with_the_two_level_preconditioner_reaches_the_same_minimum():
    c = box_cage((12, 3, 3), h=1.0, origin=(-6.0, -1.5, -1.5))
    x = c.centres[:, 0]
    a, b = np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())
    out = {}
    for pc in ("refresh", "twolevel"):
        s = PrimoSolver(c, np.r_[a, b], precond=pc)
        prev = None
        for ang in (40.0, 80.0, 120.0):
            Rb = rodrigues(np.array([0.0, 0.0, np.deg2rad(ang)]))
            ra, ta = rigid_handle_motion(c, a, np.eye(3))
            rb, tb = rigid_handle_motion(c, b, Rb, pivot=c.centres[b].mean(0))
            prev = s.solve(np.concatenate([ra, rb]), np.concatenate([ta, tb]), init=prev, rel_tol=1e-12,
                           grad_tol=1e-12)
            assert prev.converged and (np.diff(prev.energies) <= 0).all()
        out[pc] = prev
    assert abs(out["twolevel"].energy - out["refresh"].energy) <= 1e-8 * out["refresh"].energy
    assert np.abs(out["twolevel"].R - out["refresh"].R).max() <= 1e-5


@pytest.mark.parametrize("precond", ["twolevel", "refresh"])
def test_cg_aims_at_the_next_decrement_with_a_factor_only(precond, monkeypatch):
    """CG's early stop at a small enough next decrement (NEXT_DECREMENT_FRACTION) trusts r.z, which the
    two-level cycle can make far too small: on the cycle the rule must never fire (iterates unchanged by
    the fraction, even at 1e6), with a factor it must (fewer CG steps at 1.0 than at 0)."""
    from primo import solver as S

    c = box_cage((12, 3, 3), h=1.0, origin=(-6.0, -1.5, -1.5))
    x = c.centres[:, 0]
    a, b = np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())
    Rb = rodrigues(np.array([0.0, 0.0, np.deg2rad(90.0)]))
    ra, ta = rigid_handle_motion(c, a, np.eye(3))
    rb, tb = rigid_handle_motion(c, b, Rb, pivot=c.centres[b].mean(0))
    runs = []
    for frac in (0.0, 1e6 if precond == "twolevel" else 1.0):
        monkeypatch.setattr(S, "NEXT_DECREMENT_FRACTION", frac)
        r = PrimoSolver(c, np.r_[a, b], precond=precond).solve(np.concatenate([ra, rb]), np.concatenate([ta, tb]),
                                                              rel_tol=1e-8)
        assert r.converged
        runs.append(r)
    if precond == "twolevel":
        assert runs[1].inner_iterations == runs[0].inner_iterations and np.array_equal(runs[1].R, runs[0].R)
    else:
        assert runs[1].inner_iterations < runs[0].inner_iterations


def test_auto_takes_the_two_level_cycle_on_large_cages_only():
    from primo.solver import TWO_LEVEL_MIN_CELLS

    small = box_cage((8, 4, 4), h=1.0)
    big = box_cage((32, 16, 16), h=1.0)
    assert big.n_cells - 1 >= TWO_LEVEL_MIN_CELLS > small.n_cells
    assert PrimoSolver(small, [0]).precond == "refresh"
    s = PrimoSolver(big, [0])
    assert s.precond == "twolevel" and s._mg is not None and not s._rest_factored  # no fine factorisation


def test_coarse_factor_is_reused_turned_and_refactorised_only_by_the_refresh_rule():
    c = box_cage((12, 3, 3), h=1.0, origin=(-6.0, -1.5, -1.5))
    x = c.centres[:, 0]
    a, b = np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())
    s = PrimoSolver(c, np.r_[a, b], precond="twolevel")
    flags = []  # per update of the cycle (one a Newton step): whether a coarse factorisation came with it
    update, refactor = s._mg.update, s._mg.refactor
    s._mg.update = lambda *args, coarse=True: flags.append(False) or update(*args, coarse=coarse)

    factorisations = []

    def counted_refactor():  # at the first update, or asked for by the refresh rule within the step
        flags[-1] = True
        factorisations.append(1)
        refactor()

    s._mg.refactor = counted_refactor
    prev, its = None, 0
    for ang in np.linspace(10.0, 120.0, 8):
        Rb = rodrigues(np.array([0.0, 0.0, np.deg2rad(ang)]))
        ra, ta = rigid_handle_motion(c, a, np.eye(3))
        rb, tb = rigid_handle_motion(c, b, Rb, pivot=c.centres[b].mean(0))
        prev = s.solve(np.concatenate([ra, rb]), np.concatenate([ta, tb]), init=prev, rel_tol=1e-10)
        assert prev.converged
        its += prev.iterations
    assert flags[0] and not all(flags) and len(factorisations) == s.prec_stats["refreshes"] < len(flags)


@pytest.mark.skipif("pardiso" not in available_backends(), reason="MKL Pardiso not available")
@pytest.mark.parametrize("weight", [1.0, 1e8])
def test_two_level_with_soft_points_even_very_stiff_ones_reaches_the_refreshed_factors_minimum(weight):
    # an extreme but legal input: soft points 1e8 times stiffer than the coupling (a single-precision coarse
    # factor and block Jacobi on blocks dominated by them)
    c = box_cage((8, 3, 3), h=1.0)
    x = c.centres[:, 0]
    hc = np.flatnonzero(x == x.min())
    P = c.centres[x == x.max()]
    Rh, th = np.tile(np.eye(3), (len(hc), 1, 1)), np.zeros((len(hc), 3))
    E = {}
    for pc in ("refresh", "twolevel"):
        s = PrimoSolver(c, hc, soft_points=P, soft_weight=weight, precond=pc)
        r = s.solve(Rh, th, soft_targets=P + [0.0, 2.0, 0.0], rel_tol=1e-10)
        assert r.converged and (np.diff(r.energies) <= 0).all()
        E[pc] = r.energy
    assert abs(E["twolevel"] - E["refresh"]) <= 1e-7 * E["refresh"]


@pytest.mark.parametrize("order", ["faces", "reversed"])
def test_the_pair_matrix_is_the_bsr_matrix_for_the_product_smoother_and_galerkin_matrix(order):
    """The solver gives the cycle its Newton matrix as a PairMatrix (each pair's blocks as 15 numbers): it must
    be the BSR matrix, and the cycle and its coarse matrix on it the same as on the BSR data and as the dense
    definition. The free cells numbered in the faces' order (every pair's own block is the upper one) and
    against it (every pair's own block is the lower one)."""
    from primo.linalg import BlockPattern, PairMatrix

    c, s, R, t, _, _ = _setup()
    free = s.free if order == "faces" else s.free[::-1].copy()
    nf = len(free)
    fmap = np.full(c.n_cells, -1, np.int64)
    fmap[free] = np.arange(nf)
    fi, fj = c.faces[s.ff, 0], c.faces[s.ff, 1]
    pattern = BlockPattern(nf, np.stack([fmap[fi], fmap[fj]], 1))
    assert ((pattern.pairs[:, 0] > pattern.pairs[:, 1]) == (order == "reversed")).all()
    _, _, K = s.energy.value_and_gradient(R, t, None, geometric=True)
    Kf = K[free]
    dK = _psd(Kf) - Kf
    full = s.energy.hessian_bsr(R, fmap, s.ff, pattern, Kf)
    A = s.energy.hessian_pairs(R, fmap, s.ff, pattern, Kf)
    assert isinstance(A, PairMatrix) and A.Q.shape == (pattern.p, 15)
    assert np.abs(A.bsr_data() - full).max() <= 1e-14 * np.abs(full).max()
    assert np.array_equal(A.D, full[pattern.diag_slot])  # the same loop writes them
    again = s.energy.hessian_pairs(R, fmap, s.ff, pattern, Kf, out=A)  # the buffer is rewritten in place
    assert again is A and np.abs(A.bsr_data() - full).max() <= 1e-14 * np.abs(full).max()
    rng = np.random.default_rng(3)
    x = rng.standard_normal(6 * nf)
    ref = pattern.bsr(full) @ x
    assert np.abs(A.matvec(x) - ref).max() <= 1e-13 * np.abs(ref).max()
    agg = aggregates(c, free)
    cent = (c.centres + t)[free]
    z = []
    for data in (full, A):
        tl = multigrid.TwoLevel(pattern, agg, single=False)
        tl.update(data, cent, R[free], dK)
        z.append(tl.apply(x))
        assert np.isfinite(z[-1]).all()
    assert np.abs(z[1] - z[0]).max() <= 1e-12 * np.abs(z[0]).max()
    M, P = _dense(_Free(free, pattern), full, dK, cent, agg)
    Ag = tl.coarse.csr(multigrid._galerkin_pairs(A.D, A.Q, A.f, dK, pattern.pairs, agg, tl._d, tl.coarse.diag_slot,
                                                 tl._c_slot, tl._ct_slot, tl.coarse.nblocks)).toarray()
    Ac = P.T @ M @ P
    assert np.abs(Ag - Ac).max() <= 1e-12 * np.abs(Ac).max()


class _Free:
    """What :func:`_dense` reads of a solver: its free cells and pattern."""

    def __init__(self, free, pattern):
        self.free, self.pattern = free, pattern


@pytest.mark.parametrize("which", ["box", "split"])
def test_block_jacobi_eigenvalues_lie_below_two_so_the_damped_cycle_stays_definite(which):
    """SMOOTHER_DAMPING may be anything below 1 because the face coupling is bipartite (split pieces
    included): the eigenvalues of D^-1 M lie in (0, 2) for the definite model M of a bent state, and the
    cycle is a symmetric positive definite preconditioner at the damping used."""
    from test_cage_split import small_split_cage

    if which == "box":
        c = box_cage((5, 4, 3), h=1.0)
    else:
        c, _, _ = small_split_cage()
        assert c.pieces is not None
    x = c.centres[:, 0]
    s = PrimoSolver(c, np.flatnonzero(x == x.min()), precond="twolevel")
    rng = np.random.default_rng(7)
    R = rodrigues(0.6 * rng.standard_normal((c.n_cells, 3)))
    t = 0.3 * rng.standard_normal((c.n_cells, 3))
    _, _, K = s.energy.value_and_gradient(R, t, None, geometric=True)
    Kf = K[s.free]
    dK = _psd(Kf) - Kf
    A = s.energy.hessian_pairs(R, s.fmap, s.ff, s.pattern, Kf)
    cent = (c.centres + t)[s.free]
    M, _ = _dense(s, A.bsr_data(), dK, cent, s._mg.agg)
    D = np.zeros_like(M)
    for k in range(len(s.free)):
        D[6 * k:6 * k + 6, 6 * k:6 * k + 6] = M[6 * k:6 * k + 6, 6 * k:6 * k + 6]
    lam = np.linalg.eigvals(np.linalg.solve(D, M)).real
    assert lam.min() > 0 and lam.max() < 2
    assert SMOOTHER_DAMPING < 1
    tl = multigrid.TwoLevel(s.pattern, s._mg.agg, single=False)
    tl.update(A, cent, R[s.free], dK)
    B = np.column_stack([tl.apply(e) for e in np.eye(M.shape[0])])
    assert np.abs(B - B.T).max() <= 1e-9 * np.abs(B).max()
    assert np.linalg.eigvalsh(0.5 * (B + B.T)).min() > 0


@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-12), (np.float32, 1e-6)])
def test_block_jacobi_keeps_each_block_inverse_as_its_packed_inverse_cholesky_factor(dtype, tol):
    rng = np.random.default_rng(3)
    G = rng.standard_normal((40, 6, 6))
    B = G @ G.transpose(0, 2, 1) + 0.1 * np.eye(6)
    B[5] *= 1e6  # scale does not matter: the factor is relative to each block
    H = rng.standard_normal((40, 3, 3))
    dK = 0.1 * (H @ H.transpose(0, 2, 1))
    slot = rng.permutation(40)
    Li = np.empty((40, 21), dtype)
    assert multigrid._block_jacobi(B, slot, dK, Li)
    rows, cols = np.tril_indices(6)  # row by row, as the packing
    for k in range(40):
        L = np.zeros((6, 6))
        L[rows, cols] = Li[k]
        want = B[slot[k]].copy()
        want[:3, :3] += dK[k]
        want = np.linalg.inv(want)
        assert np.abs(L.T @ L - want).max() <= tol * np.abs(want).max()
    # and the smoothing steps apply omega L^-T L^-1 cell by cell
    r = rng.standard_normal(240)
    z = multigrid._smooth(Li, r, 0.6)
    Dinv = [np.linalg.inv(B[slot[k]] + np.pad(dK[k], ((0, 3), (0, 3)))) for k in range(40)]
    want = np.concatenate([0.6 * Dinv[k] @ r[6 * k:6 * k + 6] for k in range(40)])
    assert np.abs(z - want).max() <= 10 * tol * np.abs(want).max()
    # a block that is not positive definite is reported, not factorised
    B[slot[7], 2, 2] = -1.0
    assert not multigrid._block_jacobi(B, slot, dK, Li)
