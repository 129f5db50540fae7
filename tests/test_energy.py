"""Coupling energy: exact face integral, gradient, Gauss-Newton blocks, invariances."""
import numpy as np
import pytest

from meshes import box_cage
from primo.energy import MASS, CouplingEnergy, coupling_energy, coupling_gradient, rodrigues
from primo.linalg import BlockPattern


def random_state(n, seed=0, ang=0.4, tr=0.3):
    rng = np.random.default_rng(seed)
    return rodrigues(rng.normal(size=(n, 3)) * ang), rng.normal(size=(n, 3)) * tr


def perturb(R, t, i, d):
    R, t = R.copy(), t.copy()
    R[i] = rodrigues(d[:3]) @ R[i]
    t[i] = t[i] + d[3:]
    return R, t


@pytest.fixture
def cage():
    m = np.ones((3, 3, 2), bool)
    m[2, 2, :] = False
    return box_cage((3, 3, 2), h=0.7, origin=(0.3, -1.0, 2.0), mask=m)


def test_face_integral_matches_quadrature(cage):
    R, t = random_state(cage.n_cells, 1)
    g, w = np.polynomial.legendre.leggauss(3)  # exact for the degree-2-per-axis integrand
    g, w = 0.5 * (g + 1), 0.5 * w
    total = 0.0
    h = cage.h
    for (i, j), ax in zip(cage.faces, cage.face_axis):
        u, v = (ax + 1) % 3, (ax + 2) % 3
        for a, wa in zip(g, w):
            for b, wb in zip(g, w):
                x = cage.centres[i].copy()
                x[ax] += h / 2
                x[u] += (a - 0.5) * h
                x[v] += (b - 0.5) * h
                Ti = R[i] @ (x - cage.centres[i]) + cage.centres[i] + t[i]
                Tj = R[j] @ (x - cage.centres[j]) + cage.centres[j] + t[j]
                total += wa * wb * h * h * np.sum((Ti - Tj) ** 2)
    E = coupling_energy(cage, R, t)
    assert np.isclose(E, total / (h * h * cage.n_faces * h * h), rtol=1e-12)
    assert np.isclose(MASS.sum(), 1.0)


def test_gradient_matches_finite_differences(cage):
    P = cage.centres[[0, 4, 7]] + 0.1
    en = CouplingEnergy(cage, soft_points=P, soft_weight=3.0)
    R, t = random_state(cage.n_cells, 2)
    y = P + np.random.default_rng(3).normal(size=P.shape)
    _, g = en.value_and_gradient(R, t, y)
    eps = 1e-6
    gfd = np.zeros_like(g)
    for i in range(cage.n_cells):
        for a in range(6):
            d = np.zeros(6)
            d[a] = eps
            gfd[i, a] = (en.value(*perturb(R, t, i, d), y) - en.value(*perturb(R, t, i, -d), y)) / (2 * eps)
    assert np.abs(g - gfd).max() < 1e-6 * max(1.0, np.abs(g).max())
    assert np.allclose(coupling_gradient(cage, R, t), CouplingEnergy(cage).value_and_gradient(R, t)[1])


def test_gauss_newton_blocks_are_2_JtWJ(cage):
    P = cage.centres[[1, 5]] - 0.05
    en = CouplingEnergy(cage, soft_points=P, soft_weight=2.0)
    n = cage.n_cells
    R, t = random_state(n, 4)
    y = P * 1.1
    L = np.linalg.cholesky(np.kron(MASS, np.eye(3)))

    def lin_res(x):  # residuals of the linearised motions, weighted so that E = |r|^2
        X = x.reshape(n, 6)
        K = np.zeros((n, 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -X[:, 2], X[:, 1], -X[:, 0]
        K = K - K.transpose(0, 2, 1)
        Rl = R + K @ R
        d = en.residuals(Rl, t + X[:, 3:]).reshape(-1, 12) @ L
        s = en.soft_residuals(Rl, t + X[:, 3:], y)
        return np.concatenate([d.ravel() * np.sqrt(en.scale), (s * np.sqrt(en.sscale)[:, None]).ravel()])

    r0 = lin_res(np.zeros(6 * n))
    J = np.stack([lin_res(e) - r0 for e in np.eye(6 * n)], axis=1)
    D, O = en.hessian_blocks(R)
    pat = BlockPattern(n, cage.faces)
    H = pat.csr(pat.fill_bsr(D, O)).toarray()
    assert np.abs(H - 2 * J.T @ J).max() < 1e-12 * np.abs(H).max()
    # the gradient is 2 J^T r
    _, g = en.value_and_gradient(R, t, y)
    assert np.allclose(g.ravel(), 2 * J.T @ r0, atol=1e-12)


def test_global_rigid_motion_has_zero_energy(cage):
    Rg = rodrigues(np.array([1.0, -2.0, 0.5]))
    tg = np.array([3.0, 1.0, -2.0])
    t = cage.centres @ Rg.T + tg - cage.centres
    assert coupling_energy(cage, np.tile(Rg, (cage.n_cells, 1, 1)), t) < 1e-28


@pytest.mark.parametrize("s", [1e-3, 7.5, 1e4])
def test_energy_is_scale_invariant(cage, s):
    R, t = random_state(cage.n_cells, 5)
    big = box_cage((3, 3, 2), h=cage.h * s, origin=cage.origin * s,
                   mask=(cage.grid >= 0))
    assert np.isclose(coupling_energy(big, R, t * s), coupling_energy(cage, R, t), rtol=1e-10)


def test_gauss_newton_plus_geometric_stiffness_is_the_exact_hessian(cage):
    n = cage.n_cells
    R, t = random_state(n, 3, ang=0.6)
    q = cage.centres[[1, 4]] + 0.1
    y = q + np.array([[0.3, -0.2, 0.5], [0.0, 0.4, 0.1]])
    en = CouplingEnergy(cage, q, 0.7)
    E, g, K = en.value_and_gradient(R, t, y, geometric=True)
    E2, g2 = en.value_and_gradient(R, t, y)
    assert E == E2 and np.array_equal(g, g2) and np.allclose(K, K.transpose(0, 2, 1))
    D, O = en.hessian_blocks(R)
    D[:, :3, :3] += K
    P = BlockPattern(n, cage.faces)
    H = P.bsr(P.fill_bsr(D, O)).toarray()

    def f(x):
        X = x.reshape(n, 6)
        return en.value(rodrigues(X[:, :3]) @ R, t + X[:, 3:], y)

    rng = np.random.default_rng(0)
    idx = rng.choice(6 * n, 14, replace=False)
    eps = 1e-4
    for i in idx:
        for j in idx:
            ei, ej = np.zeros(6 * n), np.zeros(6 * n)
            ei[i], ej[j] = eps, eps
            fd = (f(ei + ej) - f(ei - ej) - f(ej - ei) + f(-ei - ej)) / (4 * eps * eps)
            assert abs(fd - H[i, j]) < 1e-6 * np.abs(H).max()


@pytest.mark.parametrize("soft", [False, True])
def test_compiled_assembly_matches_the_numpy_reference(cage, soft):
    # the numba loops (primo.assembly) against the vectorised numpy expressions, the oracle: energy,
    # gradient, geometric stiffness and both kinds of Gauss-Newton blocks, on a cage with a hole and an
    # irregular face set, at a large deformation
    kw = {}
    if soft:
        kw = dict(soft_points=cage.centres[[0, 3, 3, 7]] + np.array([0.1, -0.2, 0.05]), soft_weight=3.0)
    ref = CouplingEnergy(cage, compiled=False, **kw)
    fast = CouplingEnergy(cage, compiled=True, **kw)
    assert fast.compiled and not ref.compiled
    R, t = random_state(cage.n_cells, 7, ang=1.5, tr=0.5)
    y = kw["soft_points"] + np.random.default_rng(3).normal(size=(4, 3)) if soft else None
    E0, g0, K0 = ref.value_and_gradient(R, t, y, geometric=True)
    E1, g1, K1 = fast.value_and_gradient(R, t, y, geometric=True)
    assert E0 > 0.1 and abs(E1 - E0) <= 1e-12 * E0
    assert np.abs(g1 - g0).max() <= 1e-12 * np.abs(g0).max()
    assert np.abs(K1 - K0).max() <= 1e-12 * np.abs(K0).max()
    assert np.array_equal(fast.value_and_gradient(R, t, y)[1], g1)
    assert abs(fast.value(R, t, y) - E0) <= 1e-12 * E0
    (D0, O0), (D1, O1) = ref.hessian_blocks(R), fast.hessian_blocks(R)
    assert D1.shape == D0.shape and O1.shape == O0.shape
    assert np.abs(D1 - D0).max() <= 1e-12 * np.abs(D0).max()
    assert np.abs(O1 - O0).max() <= 1e-12 * np.abs(O0).max()


def test_compiled_assembly_accepts_any_array_layout(cage):
    # broadcast (read-only, zero strides) and non-contiguous inputs give the same numbers as C-ordered ones
    en = CouplingEnergy(cage, compiled=True)
    n = cage.n_cells
    R, t = random_state(n, 9)
    E = en.value(R, t)
    Rf = np.asfortranarray(R.transpose(2, 1, 0)).transpose(2, 1, 0)
    assert en.value(Rf, t[:, :]) == E
    I = np.broadcast_to(np.eye(3), (n, 3, 3))
    D0, O0 = en.hessian_blocks(np.tile(np.eye(3), (n, 1, 1)))
    D1, O1 = en.hessian_blocks(I)
    assert np.array_equal(D0, D1) and np.array_equal(O0, O1)


@pytest.mark.parametrize("soft", [False, True])
def test_compiled_bsr_fill_matches_blocks_and_pattern(cage, soft):
    # the fused kernel (free cells' blocks written into the BSR slots, geometric stiffness on the diagonal)
    # against the numpy blocks restricted and placed by BlockPattern.fill_bsr
    from primo.solver import PrimoSolver

    kw = {"soft_points": cage.centres[[0, 3, 5, 5]] + 0.1, "soft_weight": np.array([1.0, 2.0, 3.0, 0.5])} if soft else {}
    handles = [1, 2]  # some faces touch a handle: their blocks must be left out, the others kept
    s = PrimoSolver(cage, handles, **kw)
    R, _ = random_state(cage.n_cells, 11, ang=1.2)
    K = np.random.default_rng(5).normal(size=(len(s.free), 3, 3))
    K = K + K.transpose(0, 2, 1)  # the geometric stiffness is symmetric
    ref = CouplingEnergy(cage, compiled=False, **kw)
    fast = CouplingEnergy(cage, compiled=True, **kw)
    for k in (None, K):
        d0 = ref.hessian_bsr(R, s.fmap, s.ff, s.pattern, k)
        d1 = fast.hessian_bsr(R, s.fmap, s.ff, s.pattern, k)
        D, O = ref.hessian_blocks(R)
        D = D[s.free] + (0 if k is None else np.pad(k, ((0, 0), (0, 3), (0, 3))))
        assert np.array_equal(d0, s.pattern.fill_bsr(D, O[s.ff]))
        assert np.abs(d1 - d0).max() <= 1e-12 * np.abs(d0).max()
        A = s.pattern.bsr(d1).toarray()
        assert np.abs(A - A.T).max() <= 1e-12 * np.abs(A).max()
        # into a kept buffer (no clearing pass: every block is written whole), here one full of NaN and
        # then one holding another matrix: the same bits as a fresh array
        buf = np.full_like(d1, np.nan)
        for _ in range(2):
            assert fast.hessian_bsr(R, s.fmap, s.ff, s.pattern, k, out=buf) is buf
            assert np.array_equal(buf, d1)
            buf *= -3.0


def test_compiled_frame_change_matches_batched_products():
    from primo.assembly import rotate_pairs

    rng = np.random.default_rng(2)
    Q = rodrigues(rng.normal(size=(7, 3)))
    r = rng.normal(size=42)
    z = np.matmul(r.reshape(7, 2, 3), Q).reshape(-1)
    assert np.abs(rotate_pairs(r, Q, False) - z).max() <= 1e-14
    assert np.abs(rotate_pairs(z, Q, True) - r).max() <= 1e-14  # Q Q^T = I: back to the start


def test_compiled_cell_step_matches_rodrigues():
    from primo.assembly import step_cells

    rng = np.random.default_rng(4)
    n = 9
    R, t = random_state(n, 3, ang=1.0)
    free = np.array([0, 2, 3, 7, 8])
    d = rng.normal(size=(len(free), 6))
    d[1, :3] = 1e-10  # below the series threshold
    for alpha in (1.0, 0.25, 3.0):
        Rn, tn = step_cells(R, t, free, d, alpha)
        R0, t0 = R.copy(), t.copy()
        R0[free] = rodrigues(alpha * d[:, :3]) @ R[free]
        t0[free] = t[free] + alpha * d[:, 3:]
        assert np.abs(Rn - R0).max() <= 1e-14 and np.abs(tn - t0).max() <= 1e-14
    assert np.array_equal(step_cells(R, t, free, d, 1.0)[0][[1, 4, 5, 6]], R[[1, 4, 5, 6]])


def test_compiled_relative_rotations_match_batched_products():
    from primo.assembly import relative_rotations

    rng = np.random.default_rng(5)
    R, Rr = rodrigues(rng.normal(size=(11, 3))), rodrigues(rng.normal(size=(11, 3)))
    assert np.abs(relative_rotations(R, Rr) - R @ Rr.transpose(0, 2, 1)).max() <= 1e-15
    assert np.abs(relative_rotations(R, R) - np.eye(3)).max() <= 1e-15


def test_compiled_psd_part_matches_the_eigh_projection():
    from primo.assembly import psd_part
    from primo.solver import _psd_reference

    rng = np.random.default_rng(6)
    K = rng.normal(size=(400, 3, 3))
    K = K + K.transpose(0, 2, 1)
    Q = rodrigues(rng.normal(size=(6, 3)))
    special = [np.eye(3), -np.eye(3), np.zeros((3, 3)), np.diag([1.0, 1.0, -1.0]),  # repeated eigenvalues
               np.diag([1e-300, 2.0, 3.0]), np.diag([0.0, 2.0, 3.0]), 1e8 * np.diag([1.0, -1e-8, 2.0])]
    special += [q @ np.diag([2.0, -1.0, -1.0]) @ q.T for q in Q]  # a repeated negative pair, rotated
    # closed form and Jacobi both: two eigenvalues 1e-12 to 1e-1 apart (either side of PSD_GAP), and one
    # eigenvalue of either sign 1e-14 to 1e-2 of the others (the sign decides which branch)
    Qm = rodrigues(rng.normal(size=(600, 3)))
    lam = rng.normal(size=(600, 3))
    lam[:300, 1] = lam[:300, 0] + 10 ** rng.uniform(-12, -1, 300)
    lam[300:, 0] = 10 ** rng.uniform(-14, -2, 300) * np.sign(rng.normal(size=300))
    near = Qm @ (lam[:, :, None] * np.eye(3)) @ Qm.transpose(0, 2, 1)
    K = np.concatenate([K, np.array(special), 0.5 * (near + near.transpose(0, 2, 1))])
    P, P0 = psd_part(K), _psd_reference(K)
    scale = np.abs(K).max(axis=(1, 2))[:, None, None] + 1e-300
    assert (np.abs(P - P0) / scale).max() <= 1e-13
    assert np.linalg.eigvalsh(P).min() >= -1e-12 * scale.max()
    definite = K[:1] + 5 * np.eye(3)
    assert np.array_equal(psd_part(definite), definite)  # untouched, not recomputed
