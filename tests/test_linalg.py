"""Sparse back-ends and the preconditioner: the MKL Pardiso adaptor (load once, version check, exact
solves, definiteness), the rotated and refreshed preconditioner (exact properties), determinism."""
import numpy as np
import pytest
import scipy.sparse.linalg as spla

from primo import linalg
from meshes import box_cage
from primo.constraints import rigid_handle_motion
from primo.energy import rodrigues
from primo.linalg import BlockPattern, available_backends, make_factorization
from primo.solver import PrimoSolver

needs_pardiso = pytest.mark.skipif("pardiso" not in available_backends(),
                                   reason="MKL Pardiso (mkl_rt, installed with pypardiso) not available")


def spd_pattern(n=7, seed=0, shift=1.0):
    """A random block-sparse symmetric matrix on a chain-plus-chords pattern: (pattern, bsr data, dense)."""
    rng = np.random.default_rng(seed)
    pairs = np.array([(i, i + 1) for i in range(n - 1)] + [(0, n - 1), (1, 4)])
    p = BlockPattern(n, pairs)
    O = 0.3 * rng.standard_normal((len(pairs), 6, 6))
    D = rng.standard_normal((n, 6, 6))
    D = D @ D.transpose(0, 2, 1) + shift * 8 * np.eye(6)
    data = p.fill_bsr(D, O)
    return p, data, p.csr(data).toarray()


@needs_pardiso
def test_mkl_library_is_loaded_once_and_checked():
    lib = linalg.mkl_library()
    assert linalg.mkl_library() is lib  # one search per process
    assert lib.version[:2] >= linalg.MKL_MIN_VERSION


@needs_pardiso
def test_mkl_version_check_fails_loudly(monkeypatch):
    monkeypatch.setattr(linalg, "MKL_MIN_VERSION", (9999, 0))
    with pytest.raises(ImportError, match="need at least"):
        linalg.MklPardiso(linalg.mkl_library().path)


def test_mkl_override_path_that_does_not_load_names_it(monkeypatch, tmp_path):
    bad = tmp_path / "libmkl_rt.so.0"
    bad.write_text("not a library")
    monkeypatch.setenv("PYPARDISO_MKL_RT", str(bad))
    assert linalg._find_mkl_rt() == str(bad)
    with pytest.raises(ImportError, match="libmkl_rt.so.0"):
        linalg.MklPardiso(linalg._find_mkl_rt())


@needs_pardiso
@pytest.mark.parametrize("single, tol", [(False, 1e-12), (True, 1e-4)])
def test_pardiso_solves_spd_systems_and_refactors_on_the_same_pattern(single, tol):
    p, data, A = spd_pattern()
    f = make_factorization(p, "pardiso", single=single)
    rng = np.random.default_rng(1)
    for k in range(2):  # second factorisation reuses the analysis with new values
        d = data * (1 + k)
        f.factor(d)
        B = rng.standard_normal((A.shape[0], 3))
        X = f.solve(B)
        assert X.dtype == np.float64 and X.shape == B.shape
        assert np.abs(X - np.linalg.solve(A * (1 + k), B)).max() <= tol * np.abs(X).max()
        x = f.solve(B[:, 0])
        assert x.shape == (A.shape[0],)


@needs_pardiso
def test_pardiso_refuses_an_indefinite_matrix():
    # the certification of local minima (PrimoSolver.is_local_minimum) relies on this
    p, data, A = spd_pattern()
    data = data.copy()
    data[p.diag_slot[3], 2, 2] -= 2 * np.linalg.eigvalsh(A).max()
    assert np.linalg.eigvalsh(p.csr(data).toarray()).min() < 0
    f = make_factorization(p, "pardiso")
    with pytest.raises(np.linalg.LinAlgError):
        f.factor(data)
        assert np.isfinite(f.solve(np.ones(A.shape[0]))).all()


def test_other_backends_ignore_single_and_solve_in_double():
    p, data, A = spd_pattern()
    b = np.arange(A.shape[0], dtype=float)
    for be in available_backends():
        f = make_factorization(p, be, single=True)
        f.factor(data)
        tol = 1e-4 if be == "pardiso" else 1e-11
        assert np.abs(f.solve(b) - np.linalg.solve(A, b)).max() <= tol * np.abs(np.linalg.solve(A, b)).max()


# ---------------------------------------------------------------------------- preconditioner

def bent_bar(nx=12, angle=120.0):
    c = box_cage((nx, 2, 2), h=1.0, origin=(-nx / 2, -1.0, -1.0))
    x = c.centres[:, 0]
    a, b = np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())
    R = rodrigues(np.array([0.0, 0.0, np.deg2rad(angle)]))
    ra, ta = rigid_handle_motion(c, a, np.eye(3))
    rb, tb = rigid_handle_motion(c, b, R, pivot=c.centres[b].mean(0))
    return c, np.r_[a, b], np.concatenate([ra, rb]), np.concatenate([ta, tb])


def test_refreshed_preconditioner_inverts_its_matrix_and_follows_a_common_rotation():
    """P^-1 H = I at the refresh state, and also after every cell turned by the same rotation Q:
    the Gauss-Newton matrix depends on the state only through the rotated lever arms."""
    c, hc, Rh, th = bent_bar()
    s = PrimoSolver(c, hc, backend="splu", precond_single=False)
    r = s.solve(Rh, th, rel_tol=1e-9)
    R = r.R
    data = s._bsr(R)  # Gauss-Newton, definite: the refreshed factor is exactly this matrix (plus a 1e-10 ridge)
    s._refresh(data, R[s.free])
    x = np.random.default_rng(0).standard_normal(6 * len(s.free))
    assert np.abs(s._prec(R[s.free])(s.pattern.bsr(data) @ x) - x).max() <= 1e-7 * np.abs(x).max()
    Q = rodrigues(np.array([0.3, -1.1, 0.7]))
    R2 = Q @ R
    A2 = s.pattern.bsr(s._bsr(R2))
    assert np.abs(s._prec(R2[s.free])(A2 @ x) - x).max() <= 1e-7 * np.abs(x).max()


@pytest.mark.parametrize("backend", available_backends())
def test_refresh_cuts_cg_steps_and_reaches_the_same_minimum(backend):
    c, hc, Rh, th = bent_bar()
    out = {}
    for pc in ("rest", "refresh"):
        s = PrimoSolver(c, hc, backend=backend, precond=pc, refresh_cost=5)
        r = s.solve(Rh, th, rel_tol=1e-12, grad_tol=1e-12)
        assert r.converged and (np.diff(r.energies) <= 0).all()
        out[pc] = (r, s.prec_stats["refreshes"])
    (rr, n0), (rf, n1) = out["rest"], out["refresh"]
    assert n0 == 0 and n1 >= 1
    assert abs(rf.energy - rr.energy) <= 1e-8 * rr.energy
    assert rf.inner_iterations / rf.iterations < rr.inner_iterations / rr.iterations


def test_refresh_schedule_is_deterministic():
    c, hc, Rh, th = bent_bar()
    runs = []
    for _ in range(2):
        s = PrimoSolver(c, hc, refresh_cost=5)
        prev, seq = None, []
        for f in (0.25, 0.5, 0.75, 1.0):
            ang = rodrigues(np.array([0.0, 0.0, np.deg2rad(120 * f)]))
            rb, tb = rigid_handle_motion(c, hc[len(hc) // 2:], ang, pivot=c.centres[hc[len(hc) // 2:]].mean(0))
            prev = s.solve(np.concatenate([Rh[:len(hc) // 2], rb]), np.concatenate([th[:len(hc) // 2], tb]),
                           init=prev)
            seq.append((prev.iterations, prev.inner_iterations, s.prec_stats["refreshes"], prev.energy))
        runs.append(seq)
    assert runs[0] == runs[1]


@pytest.mark.parametrize("kw, msg", [(dict(precond="amg"), "precond"), (dict(cg_budget=0), "cg_budget"),
                                     (dict(refresh_cost=0), "refresh_cost")])
def test_preconditioner_options_are_checked(kw, msg):
    c, hc, _, _ = bent_bar(6)
    with pytest.raises(ValueError, match=msg):
        PrimoSolver(c, hc, **kw)


def test_a_library_without_pardiso_is_refused():
    import ctypes.util

    libm = ctypes.util.find_library("m")
    if libm is None:
        pytest.skip("no libm to stand in for a wrong library")
    with pytest.raises(ImportError, match="not MKL"):
        linalg.MklPardiso(libm)


@needs_pardiso
def test_single_precision_falls_back_to_double_when_too_ill_conditioned():
    # a stiff soft point (weight 1e6) on a 12-cell bar: single precision's Cholesky of the rest matrix
    # meets a non-positive pivot; the factor must switch to double, not fail
    c = box_cage((12, 3, 3), h=1.0, origin=(-6, -1.5, -1.5))
    x = c.centres[:, 0]
    s = PrimoSolver(c, np.flatnonzero(x == x.min()), soft_points=c.centres[[np.argmax(x)]] + 0.3,
                    soft_weight=1e6, backend="pardiso")
    assert s.fac.dtype == np.float64
    I = np.broadcast_to(np.eye(3), (c.n_cells, 3, 3))
    data = s._bsr(I, ridge=True)
    b = np.ones(6 * len(s.free))
    ref = spla.spsolve(s.pattern.csr(data).tocsc(), b)
    assert np.abs(s.fac.solve(b) - ref).max() <= 1e-7 * np.abs(ref).max()


@needs_pardiso
def test_refactorisation_under_another_thread_limit_is_analysed_again():
    # MKL crashed when a numeric factorisation ran with another thread count than its analysis
    # (the rest factor built before a frame's thread limit, refreshed inside it)
    from threadpoolctl import threadpool_limits

    p, data, A = spd_pattern(40)
    f = make_factorization(p, "pardiso")
    f.factor(data)
    n0 = f.threads
    with threadpool_limits(1):
        f.factor(2 * data)
        assert f.threads[0] == 1
        b = np.ones(A.shape[0])
        assert np.abs(f.solve(b) - np.linalg.solve(2 * A, b)).max() <= 1e-10 * np.abs(f.solve(b)).max()
    assert n0[0] >= 1


def test_refresh_from_the_stiffness_given_equals_the_one_recomputed():
    # _refresh(data, Rf, Kf) swaps the stiffness inside data for its definite part; without Kf it assembles
    # the Gauss-Newton matrix again and takes the difference: the same matrix is factorised
    c, hc, Rh, th = bent_bar()
    s = PrimoSolver(c, hc, backend="splu", precond_single=False)
    r = s.solve(Rh, th, rel_tol=1e-9)
    t = r.t + np.random.default_rng(2).normal(size=r.t.shape) * 0.3  # off the minimum: K indefinite somewhere
    _, _, K = s.energy.value_and_gradient(r.R, t, None, geometric=True)
    Kf = K[s.free]
    data = s._bsr(r.R, K=Kf)
    got = []
    s.fac.factor = got.append
    s._refresh(data, r.R[s.free], Kf)
    s._refresh(data, r.R[s.free])
    assert np.abs(got[0] - got[1]).max() <= 1e-12 * np.abs(got[1]).max()
    assert (np.linalg.eigvalsh(Kf) < 0).any()  # the projection did something


@needs_pardiso
def test_pardiso_estimates_a_refactorisation_in_solves_from_its_pattern_and_the_solver_uses_it():
    # the estimate comes from the factor's nonzeros and flops (no clock), grows with the cage, and is
    # the refresh rule's cost unless one is given
    costs = []
    for n in (8, 14):  # cages big enough for Pardiso to count its Mflop (under one it says 0: no estimate)
        c = box_cage((2 * n, n, n), h=1.0)
        x = c.centres[:, 0]
        hc = np.flatnonzero((x == x.min()) | (x == x.max()))
        s = PrimoSolver(c, hc, precond="refresh")
        est = s.fac.cost_in_solves()
        assert est is not None and np.isfinite(est) and est > 1
        assert s.refresh_cost == est
        assert PrimoSolver(c, hc, precond="refresh").refresh_cost == est  # deterministic
        assert PrimoSolver(c, hc, precond="refresh", refresh_cost=7).refresh_cost == 7
        costs.append(est)
    assert costs[1] > costs[0]


def test_a_backend_that_cannot_estimate_falls_back_to_the_named_cost():
    from primo.solver import REFRESH_COST

    c, hc, _, _ = bent_bar(6)
    s = PrimoSolver(c, hc, backend="splu")
    assert s.fac.cost_in_solves() is None and s.refresh_cost == REFRESH_COST


@pytest.mark.parametrize("product", ["compiled", "scipy"])
def test_block_product_equals_the_dense_one(product, monkeypatch):
    """BlockPattern.matvec by the compiled kernel that reads the diagonal and upper blocks only, and by
    SciPy: each must be the whole matrix's product (on a pattern with chords, where a row's upper blocks are
    not its last ones) and write into the buffer given."""
    if product == "scipy":
        monkeypatch.setattr(linalg, "numba", None)
    p, data, A = spd_pattern(n=9, seed=3)
    x = np.random.default_rng(4).standard_normal(A.shape[0])
    out = np.full(A.shape[0], np.nan)
    y = p.matvec(data, x, out)
    assert y is out
    assert np.abs(y - A @ x).max() <= 1e-13 * np.abs(A @ x).max()
    # the Newton matrix of a bent cage, as the solver builds it
    cage = box_cage((6, 3, 3), h=1.0)
    s = PrimoSolver(cage, np.flatnonzero(cage.centres[:, 0] < 1))
    R = rodrigues(np.random.default_rng(5).normal(0, 0.4, (cage.n_cells, 3)))
    K = np.random.default_rng(6).normal(0, 1e-3, (len(s.free), 3, 3))
    data = s._bsr(R, K=0.5 * (K + K.transpose(0, 2, 1)))
    x = np.random.default_rng(7).standard_normal(6 * len(s.free))
    ref = s.pattern.bsr(data) @ x
    assert np.abs(s.pattern.matvec(data, x) - ref).max() <= 1e-13 * np.abs(ref).max()


@pytest.mark.parametrize("pairs", [[[0, 1], [1, 2], [0, 1]], [[0, 1], [1, 0]], [[0, 1], [2, 2]]])
def test_a_pattern_with_a_block_given_twice_is_refused(pairs):
    # every slot is written once by the compiled fill (no clearing pass): a repeated pair would leave one
    # copy's value only, and a pair on the diagonal would alias a diagonal block
    with pytest.raises(ValueError, match="pairs: a block position is given twice"):
        BlockPattern(3, pairs)


def test_block_product_reads_the_values_at_every_call():
    """Values rewritten in place are the ones multiplied (nothing kept from the first call), and another
    buffer is multiplied as it is."""
    p, data, A = spd_pattern(n=9, seed=8)
    x = np.random.default_rng(9).standard_normal(A.shape[0])
    buf = data.copy()
    assert np.allclose(p.matvec(buf, x), A @ x, rtol=0, atol=1e-13 * np.abs(A @ x).max())
    buf *= -2.0  # the same buffer, new values
    assert np.allclose(p.matvec(buf, x), -2.0 * (A @ x), rtol=0, atol=1e-12 * np.abs(A @ x).max())
    other = 3.0 * data  # another buffer
    assert np.allclose(p.matvec(other, x), 3.0 * (A @ x), rtol=0, atol=1e-12 * np.abs(A @ x).max())
    assert np.allclose(p.matvec(buf, x), -2.0 * (A @ x), rtol=0, atol=1e-12 * np.abs(A @ x).max())
    # a strided x and a float32 matrix take the same product
    X = np.stack([x, x], 1)
    assert np.allclose(p.matvec(data, X[:, 0]), A @ x, rtol=0, atol=1e-13 * np.abs(A @ x).max())
    y32 = p.matvec(data.astype(np.float32), x)
    assert np.abs(y32 - A @ x).max() <= 1e-5 * np.abs(A @ x).max()


def test_two_level_solver_works_on_the_pair_matrix_and_reaches_the_direct_minimum():
    """PCG on the two-level cycle keeps its Newton matrix as a PairMatrix (no BSR data is made for it); it
    reaches the direct solver's minimum."""
    c, hc, hR, ht = bent_bar(8)
    s = PrimoSolver(c, hc, precond="twolevel", backend="splu")
    r = s.solve(hR, ht, rel_tol=1e-10)
    assert r.converged
    assert isinstance(s._pair_buf, linalg.PairMatrix) and s._hess_buf is None
    ref = PrimoSolver(c, hc, linear="direct", backend="splu").solve(hR, ht, rel_tol=1e-10)
    assert abs(r.energy - ref.energy) <= 1e-8 * ref.energy


def _swinging_bar_frames(c, hc, angles):
    x = c.centres[:, 0]
    a, b = hc[x[hc] < 0], hc[x[hc] > 0]
    frames = []
    for ang in angles:
        R = rodrigues(np.array([np.deg2rad(ang), 0.0, np.deg2rad(0.5 * ang)]))
        ra, ta = rigid_handle_motion(c, a, np.eye(3))
        rb, tb = rigid_handle_motion(c, b, R, pivot=c.centres[b].mean(0))
        frames.append((np.concatenate([ra, rb]), np.concatenate([ta, tb])))
    return frames


def test_auto_preconditioner_switches_to_the_two_level_cycle_when_its_factor_keeps_going_stale(monkeypatch):
    """precond="auto" below TWO_LEVEL_MIN_CELLS starts on the refreshed factor; a cage swung far every frame
    refactorises it often and is switched to the two-level cycle for good, reaching the same minima; a cage
    held near one state keeps the factor, and an explicit "refresh" never switches."""
    from primo import solver as S

    monkeypatch.setattr(S, "TWO_LEVEL_SWITCH_MIN_CELLS", 10)
    monkeypatch.setattr(S, "TWO_LEVEL_AFTER_REFRESHES", 3)
    c, hc, _, _ = bent_bar(12)
    swing = _swinging_bar_frames(c, hc, [100, -100, 120, -90, 110, -120, 95, -105])
    auto = PrimoSolver(c, hc, backend="splu")
    fixed = PrimoSolver(c, hc, backend="splu", precond="refresh")
    assert auto.precond == "refresh"
    prev_a = prev_f = None
    for hR, ht in swing:
        ra = auto.solve(hR, ht, init=prev_a, rel_tol=1e-10)
        rf = fixed.solve(hR, ht, init=prev_f, rel_tol=1e-10)
        assert ra.converged and rf.converged
        assert abs(ra.energy - rf.energy) <= 1e-7 * rf.energy
        prev_a, prev_f = ra, rf
    assert auto.precond == "twolevel" and auto.prec_stats["two_level_from_solve"] is not None
    assert fixed.precond == "refresh" and fixed.prec_stats["two_level_from_solve"] is None
    # one state held: a refactorisation or two, never often enough
    calm = PrimoSolver(c, hc, backend="splu")
    hR, ht = _swinging_bar_frames(c, hc, [30])[0]
    prev = None
    for _ in range(16):
        prev = calm.solve(hR, ht, init=prev, rel_tol=1e-10)
    assert calm.precond == "refresh" and calm.prec_stats["two_level_from_solve"] is None
    # refactorised as often as the switch asks, but over many more solves: less than once every 4 on average
    for hR, ht in swing[:3]:
        prev = calm.solve(hR, ht, init=prev, rel_tol=1e-10)
    assert calm.prec_stats["refreshes"] >= 3 and calm.prec_stats["refreshes"] * 4 < calm._solves
    assert calm.precond == "refresh" and calm.prec_stats["two_level_from_solve"] is None


@pytest.mark.parametrize("stiffness_given", [True, False])
def test_a_refresh_from_the_pair_matrix_factorises_the_matrix_a_refresh_from_bsr_does(stiffness_given):
    """The factor path's PCG hands its refresh a PairMatrix, from which the factor's BSR matrix is filled
    again: Gauss-Newton plus the definite part of the stiffness, the same matrix as from the BSR data."""
    from primo.solver import _psd

    c, hc, hR, ht = bent_bar(6)
    s = PrimoSolver(c, hc, precond="refresh", backend="splu")
    rng = np.random.default_rng(5)
    R = rodrigues(0.5 * rng.standard_normal((c.n_cells, 3)))
    t = 0.3 * rng.standard_normal((c.n_cells, 3))
    _, _, K = s.energy.value_and_gradient(R, t, None, geometric=True)
    Kf = K[s.free]
    assert np.abs(_psd(Kf) - Kf).max() > 1e-3 * np.abs(Kf).max()  # the stiffness is indefinite here
    made = []
    s.fac.factor = lambda data: made.append(np.array(data))  # what the refresh factorises
    for data in (s._bsr(R, K=Kf), s.energy.hessian_pairs(R, s.fmap, s.ff, s.pattern, Kf)):
        s._refresh(data, R[s.free], Kf if stiffness_given else None)
    assert isinstance(data, linalg.PairMatrix)
    assert np.abs(made[1] - made[0]).max() <= 1e-12 * np.abs(made[0]).max()
