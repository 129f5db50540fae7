"""A two-level preconditioner over the voxel hierarchy: rigid aggregates of 2 x 2 x 2 cells.

The cage is a grid, so its coarse level comes free: the free cells of every 2 x 2 x 2 block of
voxels (split by face connectivity, so that two pieces of a split voxel or two limbs that share a
block but not a face stay apart) form an aggregate, and the coarse unknowns are one small rigid
motion ``(omega_I, v_I)`` per aggregate. In the solver's chart (:mod:`primo.energy`: per cell the
motion ``p -> p + w_i x (p - p_i) + v_i`` about its current centre ``p_i``) an aggregate's rigid
motion about its current centroid ``p_I`` is, on each of its cells,

    w_i = omega_I,    v_i = v_I + omega_I x (p_i - p_I),

the prolongation ``P`` (one 6 x 6 block per cell). The preconditioner is the symmetric two-grid
cycle on the positive definite model ``M`` of the Hessian (Gauss-Newton plus the definite part of
the geometric stiffness): a damped block-Jacobi step, the coarse correction with the Galerkin
matrix ``P^T M P`` factorised exactly, and the same block-Jacobi step again. The smoother is rebuilt
from the current matrix at every Newton step; the coarse factor (about a seventh of the cells'
unknowns, so cheap to factorise) is turned with its aggregates' rotations in between and refactorised
by the solver's refresh rule, as the rotated fine factor is. The fine level costs only
matrix-vector products, so the cost per CG step grows linearly with the cage where a fine
factorisation's solves, and its refactorisations, grow faster.

The solver's stopping test estimates the Newton decrement still to come by ``r . z`` with ``z`` the
preconditioned residual (:meth:`primo.solver.PrimoSolver._pcg`). With a near-exact factor that is
``r^T H^-1 r``; with this cycle, whose eigenvalues on ``M`` lie in (0, 1], it is a smaller number, by
up to the inverse of the smallest of them, so the test is looser by that factor in its remainder term
(the exact CG part ``b . x`` is unchanged). Measured: the arm raise's frames end within the same
distance of a 1e-12 reference with either preconditioner (``results/primo_bench/bench.md``).

Use :func:`aggregates` once per set of free cells, :class:`TwoLevel` once per solver, and
:meth:`TwoLevel.update` per Newton step; :meth:`TwoLevel.apply` is the preconditioner.
"""
from __future__ import annotations

import functools

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .assembly import _set_block, relative_rotations, rotate_pairs
from .cage import Cage
from .linalg import FMA, BlockPattern, PairMatrix, make_factorization

try:
    import numba
except ImportError as exc:  # a dependency; say so rather than fail in a solve
    raise ImportError("primo.multigrid needs numba (pip install 'numba>=0.68')") from exc

_jit = numba.njit(cache=True, nogil=True, boundscheck=False, fastmath=FMA)
_inline = numba.njit(cache=True, nogil=True, boundscheck=False, inline="always")  # 6 x 6 helpers of the loops

#: Damping of the block-Jacobi smoother. The cycle is symmetric positive definite while the smoother
#: converges, i.e. while the damping is below 2 / lambda_max(D^-1 M). The cells' face coupling is
#: bipartite (a face joins voxels of opposite parity, split pieces included), so the eigenvalues of
#: D^-1 M lie in (0, 2) for any positive definite M: any damping below 1 is safe. 0.9 gave 15 % fewer CG
#: steps on the arm raise at 40-60 cells, but its worst 40-cell frame ended 9.2e-5 above the 1e-12
#: reference (7.0e-5 at 0.6; the benchmark's bar is 1e-4): the cycle's r.z, which the stopping test
#: reads, falls further short of r^T H^-1 r (results/primo_bench/bench.md, sixth session).
SMOOTHER_DAMPING = 0.6
#: Relative ridge on the coarse matrix's diagonal blocks (as on the fine factor's).
COARSE_RIDGE = 1e-10


def aggregates(cage: Cage, free: np.ndarray) -> np.ndarray:
    """The aggregate of every free cell: its 2 x 2 x 2 block of voxels, split into face-connected parts.

    Parameters
    ----------
    cage : Cage
    free : (nf,) int64
        The free cells, in the solver's order.

    Returns
    -------
    (nf,) int64
        Aggregate index of every free cell, ``0 .. n_aggregates - 1``, numbered by first appearance.
    """
    free = np.asarray(free, np.int64)
    nf = len(free)
    fmap = np.full(cage.n_cells, -1, np.int64)
    fmap[free] = np.arange(nf)
    block = cage.ijk[free] // 2
    fi, fj = fmap[cage.faces[:, 0]], fmap[cage.faces[:, 1]]
    keep = (fi >= 0) & (fj >= 0)
    fi, fj = fi[keep], fj[keep]
    same = (block[fi] == block[fj]).all(axis=1)
    G = sp.csr_matrix((np.ones(int(same.sum())), (fi[same], fj[same])), shape=(nf, nf))
    _, comp = connected_components(G, directed=False)
    _, first = np.unique(comp, return_index=True)
    order = np.empty(len(first), np.int64)
    order[np.argsort(first)] = np.arange(len(first))  # number the parts by their first cell
    return order[comp]


@_jit
def _block_jacobi(data, diag_slot, dK, out):
    """``out[k]`` (21,) = the inverse Cholesky factor ``L^-1`` (lower triangular, row by row) of the SPD
    6 x 6 block ``data[diag_slot[k]]`` plus ``dK[k]`` on its rotation part, so that the block's inverse is
    ``L^-T L^-1``: 21 numbers to read per smoothing instead of the inverse's 36. False if a block is not
    positive definite."""
    L = np.empty((6, 6))
    Linv = np.empty((6, 6))
    B = np.empty((6, 6))
    rd = np.empty(6)  # 1 / L[j, j]
    for k in range(diag_slot.shape[0]):
        s = diag_slot[k]
        for r in range(6):
            for c in range(6):
                B[r, c] = data[s, r, c]
        if dK.shape[0]:
            for r in range(3):
                for c in range(3):
                    B[r, c] += dK[k, r, c]
        for j in range(6):
            acc = B[j, j]
            for q in range(j):
                acc -= L[j, q] * L[j, q]
            if not acc > 0.0:
                return False
            L[j, j] = np.sqrt(acc)
            rd[j] = 1.0 / L[j, j]
            for i in range(j + 1, 6):
                acc = B[i, j]
                for q in range(j):
                    acc -= L[i, q] * L[j, q]
                L[i, j] = acc * rd[j]
        for c in range(6):  # Linv = L^-1, column by column
            Linv[c, c] = rd[c]
            for r in range(c + 1, 6):
                acc = 0.0
                for q in range(c, r):
                    acc -= L[r, q] * Linv[q, c]
                Linv[r, c] = acc * rd[r]
        for r in range(6):
            for c in range(r + 1):
                out[k, r * (r + 1) // 2 + c] = Linv[r, c]
    return True


@_inline
def _apply_block_inverse(Li, k, e, u, omega, z, o, add):
    """``z[o:o+6] (+)= omega L^-T L^-1 e`` for the packed inverse factor ``Li[k]`` (21,), through ``u`` (6,)."""
    for a in range(6):
        acc = 0.0
        base = a * (a + 1) // 2
        for b in range(a + 1):
            acc += Li[k, base + b] * e[b]
        u[a] = acc
    for c in range(6):
        acc = 0.0
        for a in range(c, 6):
            acc += Li[k, a * (a + 1) // 2 + c] * u[a]
        if add:
            z[o + c] += omega * acc
        else:
            z[o + c] = omega * acc


@_jit
def _smooth(Li, r, omega):
    """``omega D^-1 r`` for the block diagonal ``D^-1`` given by its packed inverse factors (nf, 21)."""
    nf = Li.shape[0]
    z = np.empty(6 * nf)
    e = np.empty(6)
    u = np.empty(6)
    for k in range(nf):
        o = 6 * k
        for a in range(6):
            e[a] = r[o + a]
        _apply_block_inverse(Li, k, e, u, omega, z, o, False)
    return z


@_jit
def _post_smooth(Li, r, Az, dK, z, omega):
    """``z += omega D^-1 (r - A z - dK z)`` in place, cell by cell (the residual's vector never made), with
    ``dK`` (nf, 3, 3) on every cell's rotation part (none if empty)."""
    nf = Li.shape[0]
    e = np.empty(6)
    u = np.empty(6)
    for k in range(nf):
        o = 6 * k
        for a in range(6):
            e[a] = r[o + a] - Az[o + a]
        if dK.shape[0]:
            for a in range(3):
                e[a] -= dK[k, a, 0] * z[o] + dK[k, a, 1] * z[o + 1] + dK[k, a, 2] * z[o + 2]
        _apply_block_inverse(Li, k, e, u, omega, z, o, True)


@_jit
def _restrict_residual(r, Az, dK, z, agg, d, na):
    """``P^T (r - A z - dK z)``: per aggregate ``(sum e_w + d x e_v, sum e_v)`` over its cells' parts of the
    residual ``e``, made cell by cell (its vector never made)."""
    out = np.zeros(6 * na)
    for i in range(agg.shape[0]):
        o, O = 6 * i, 6 * agg[i]
        rw0, rw1, rw2 = r[o] - Az[o], r[o + 1] - Az[o + 1], r[o + 2] - Az[o + 2]
        if dK.shape[0]:
            z0, z1, z2 = z[o], z[o + 1], z[o + 2]
            rw0 -= dK[i, 0, 0] * z0 + dK[i, 0, 1] * z1 + dK[i, 0, 2] * z2
            rw1 -= dK[i, 1, 0] * z0 + dK[i, 1, 1] * z1 + dK[i, 1, 2] * z2
            rw2 -= dK[i, 2, 0] * z0 + dK[i, 2, 1] * z1 + dK[i, 2, 2] * z2
        rv0, rv1, rv2 = r[o + 3] - Az[o + 3], r[o + 4] - Az[o + 4], r[o + 5] - Az[o + 5]
        out[O] += rw0 + d[i, 1] * rv2 - d[i, 2] * rv1
        out[O + 1] += rw1 + d[i, 2] * rv0 - d[i, 0] * rv2
        out[O + 2] += rw2 + d[i, 0] * rv1 - d[i, 1] * rv0
        out[O + 3] += rv0
        out[O + 4] += rv1
        out[O + 5] += rv2
    return out


@_jit
def _prolong_add(x, agg, d, z):
    """``z += P x``: every cell takes its aggregate's rigid motion ``(omega, v + omega x d_i)``."""
    for i in range(agg.shape[0]):
        o, O = 6 * i, 6 * agg[i]
        w0, w1, w2 = x[O], x[O + 1], x[O + 2]
        z[o] += w0
        z[o + 1] += w1
        z[o + 2] += w2
        z[o + 3] += x[O + 3] + w1 * d[i, 2] - w2 * d[i, 1]
        z[o + 4] += x[O + 4] + w2 * d[i, 0] - w0 * d[i, 2]
        z[o + 5] += x[O + 5] + w0 * d[i, 1] - w1 * d[i, 0]


@_inline
def _ptbp(B, di, dj, C, X):
    """``C = P_i^T B P_j`` for P_k = [[I, 0], [-[d_k]x, I]] (so P_k^T = [[I, [d_k]x], [0, I]]), through the
    6 x 6 buffer ``X``."""
    for r in range(6):  # X = B P_j: columns 0..2 gain B[:, 3:] (-[d_j]x)
        b3, b4, b5 = B[r, 3], B[r, 4], B[r, 5]
        X[r, 0] = B[r, 0] - b4 * dj[2] + b5 * dj[1]
        X[r, 1] = B[r, 1] + b3 * dj[2] - b5 * dj[0]
        X[r, 2] = B[r, 2] - b3 * dj[1] + b4 * dj[0]
        X[r, 3] = b3
        X[r, 4] = b4
        X[r, 5] = b5
    for c in range(6):  # C = P_i^T X: rows 0..2 gain [d_i]x X[3:, :]
        x3, x4, x5 = X[3, c], X[4, c], X[5, c]
        C[0, c] = X[0, c] + di[1] * x5 - di[2] * x4
        C[1, c] = X[1, c] + di[2] * x3 - di[0] * x5
        C[2, c] = X[2, c] + di[0] * x4 - di[1] * x3
        C[3, c] = x3
        C[4, c] = x4
        C[5, c] = x5


@_inline
def _galerkin_diagonal(out, data, diag_slot, dK, agg, d, cdiag_slot):
    """``out[aggregate's diagonal slot] += P_k^T (B_kk + dK_k) P_k`` for every cell ``k``."""
    C = np.empty((6, 6))
    X = np.empty((6, 6))
    B = np.empty((6, 6))
    for k in range(diag_slot.shape[0]):
        for r in range(6):
            for c in range(6):
                B[r, c] = data[diag_slot[k], r, c]
        if dK.shape[0]:
            for r in range(3):
                for c in range(3):
                    B[r, c] += dK[k, r, c]
        _ptbp(B, d[k], d[k], C, X)
        s = cdiag_slot[agg[k]]
        for r in range(6):
            for c in range(6):
                out[s, r, c] += C[r, c]


@_jit
def _galerkin(data, diag_slot, dK, off_slot, offT_slot, pairs, agg, d, cdiag_slot, c_slot, ct_slot, ncblocks):
    """The coarse BSR block data ``P^T M P`` (ncblocks, 6, 6) from the fine blocks ``data`` (plus ``dK`` on
    the diagonal blocks' rotation parts), of which it reads the diagonal and upper blocks only.

    ``c_slot[q]`` / ``ct_slot[q]``: where fine pair q's ``C = P_i^T B_ij P_j`` and its transpose land
    (the same coarse diagonal slot when both cells share an aggregate)."""
    out = np.zeros((ncblocks, 6, 6))
    C = np.empty((6, 6))
    X = np.empty((6, 6))
    _galerkin_diagonal(out, data, diag_slot, dK, agg, d, cdiag_slot)
    for q in range(off_slot.shape[0]):
        i, j = pairs[q, 0], pairs[q, 1]
        s, st = c_slot[q], ct_slot[q]
        if i > j:  # block (i, j) is below the diagonal: from its twin, C^T = P_j^T B_ji P_i
            s, st = st, s
            i, j = j, i
            _ptbp(data[offT_slot[q]], d[i], d[j], C, X)
        else:
            _ptbp(data[off_slot[q]], d[i], d[j], C, X)
        for r in range(6):
            for c in range(6):
                out[s, r, c] += C[r, c]
                out[st, c, r] += C[r, c]
    return out


@_jit
def _galerkin_pairs(D, Q, f, dK, pairs, agg, d, cdiag_slot, c_slot, ct_slot, ncblocks):
    """:func:`_galerkin` from :class:`~primo.linalg.PairMatrix` arrays: each pair's block made from its 15
    parameters, in the pair's own orientation."""
    out = np.zeros((ncblocks, 6, 6))
    C = np.empty((6, 6))
    X = np.empty((6, 6))
    B = np.empty((1, 6, 6))
    Cq, pq, qq = np.empty((3, 3)), np.empty(3), np.empty(3)
    _galerkin_diagonal(out, D, np.arange(D.shape[0]), dK, agg, d, cdiag_slot)
    for q in range(Q.shape[0]):
        # the pair's block (i, j) = f [[tr(C) I - C^T, [p]x], [-[q]x, I]], as the BSR fill writes it
        for r in range(3):
            for c in range(3):
                Cq[r, c] = Q[q, 3 * r + c]
            pq[r], qq[r] = Q[q, 9 + r], Q[q, 12 + r]
        _set_block(B, 0, Cq, pq, qq, 1.0, True, f)
        _ptbp(B[0], d[pairs[q, 0]], d[pairs[q, 1]], C, X)
        s, st = c_slot[q], ct_slot[q]
        for r in range(6):
            for c in range(6):
                out[s, r, c] += C[r, c]
                out[st, c, r] += C[r, c]
    return out


class TwoLevel:
    """The two-grid preconditioner of a solver's free cells (module doc).

    Parameters
    ----------
    pattern : BlockPattern
        The free cells' block pattern; its ``pairs`` are the coupled free-cell pairs.
    agg : (nf,) int64
        Aggregate of every free cell (:func:`aggregates`).
    backend : str
        Factorisation back-end of the coarse matrix (:func:`primo.linalg.make_factorization`).
    single : bool
        The coarse factor and the smoother's block inverses (each kept as its inverse Cholesky factor,
        21 numbers) in single precision (a preconditioner needs no more; the cycle stays one fixed
        symmetric operator), else double. The smoother's products are in double precision on the model
        given to :meth:`update` (:meth:`primo.linalg.PairMatrix.matvec` or
        :meth:`primo.linalg.BlockPattern.matvec`): a single-precision copy of the model cost its copy
        every Newton step, and a single-precision model was no faster (its product is bound by its
        arithmetic, not its bytes).

    Attributes
    ----------
    n_aggregates : int
    coarse : BlockPattern
        The aggregates' block pattern.
    """

    def __init__(self, pattern: BlockPattern, agg: np.ndarray, backend: str = "auto", single: bool = True):
        self.pattern = pattern
        self.agg = np.ascontiguousarray(agg, np.int64)
        self.n_aggregates = na = int(self.agg.max()) + 1 if len(self.agg) else 0
        pairs = pattern.pairs
        I, J = self.agg[pairs[:, 0]], self.agg[pairs[:, 1]]
        cross = I != J
        lo, hi = np.minimum(I, J)[cross], np.maximum(I, J)[cross]
        cp, inv = np.unique(lo * max(na, 1) + hi, return_inverse=True)
        self.coarse = BlockPattern(na, np.stack([cp // max(na, 1), cp % max(na, 1)], 1))
        c_slot = self.coarse.diag_slot[I].copy()
        ct_slot = c_slot.copy()
        fwd = I[cross] < J[cross]  # block (I, J) is the coarse pair's own orientation
        off, offT = self.coarse.off_slot[inv.ravel()], self.coarse.offT_slot[inv.ravel()]
        c_slot[cross] = np.where(fwd, off, offT)
        ct_slot[cross] = np.where(fwd, offT, off)
        self._c_slot, self._ct_slot = c_slot, ct_slot
        self.fac = make_factorization(self.coarse, backend, single=single)
        self._Linv = np.empty((pattern.n, 21), np.float32 if single else np.float64)
        self._cells = np.arange(pattern.n)  # a PairMatrix's diagonal blocks are in cell order
        self._d = np.zeros((pattern.n, 3))
        _, self._rep = np.unique(self.agg, return_index=True)  # each aggregate's first cell
        self._count = np.bincount(self.agg, minlength=na).astype(np.float64)  # cells per aggregate
        self._Q = None
        self._data = None  # the smoother's matrix: the model given to update, held (not copied)
        self._Az = np.empty(6 * pattern.n)
        self.coarse_factor_at = None  # rotations of the aggregates' first cells at the coarse factorisation

    def update(self, data: np.ndarray | PairMatrix, centres: np.ndarray, R: np.ndarray,
               dK: np.ndarray | None = None, coarse: bool = True) -> None:
        """Rebuild from the positive definite model ``data`` (BSR block data of the pattern, or a
        :class:`~primo.linalg.PairMatrix` on it, the solver's form; plus ``dK`` (nf, 3, 3) on the diagonal
        blocks' rotation parts, if given) of the free cells at current centres ``centres`` (nf, 3) and
        rotations ``R`` (nf, 3, 3).

        The smoother always follows ``data``, which is held, not copied: keep it unchanged while
        :meth:`apply` is used. With ``coarse`` the coarse matrix is assembled and
        factorised again; without, the last coarse factor is reused, turned by each aggregate's
        rotation since (that of its first cell): exact where an aggregate has moved rigidly, as the
        Galerkin matrix of a rigidly turned aggregate is the turned matrix.

        Raises
        ------
        numpy.linalg.LinAlgError
            A diagonal block of ``data`` is not positive definite.
        """
        p = self.pattern
        dK = np.zeros((0, 3, 3)) if dK is None else np.ascontiguousarray(dK, np.float64)
        self._dK = dK
        pm = isinstance(data, PairMatrix)
        if not (_block_jacobi(data.D, self._cells, dK, self._Linv) if pm else
                _block_jacobi(data, p.diag_slot, dK, self._Linv)):
            raise np.linalg.LinAlgError("two-level preconditioner: a diagonal block is not positive definite")
        na = self.n_aggregates
        pc = np.stack([np.bincount(self.agg, weights=centres[:, k], minlength=na) for k in range(3)], 1) \
            / self._count[:, None]
        self._d = np.ascontiguousarray(centres - pc[self.agg])
        self._data = data if pm else np.ascontiguousarray(data, np.float64)
        self._mv = data.matvec if pm else functools.partial(p.matvec, self._data)
        self._Rrep = np.ascontiguousarray(R[self._rep], np.float64)
        if coarse or self.coarse_factor_at is None:
            self.refactor()
        else:
            self._Q = relative_rotations(self._Rrep, self.coarse_factor_at)

    def refactor(self) -> None:
        """Assemble and factorise the coarse matrix again from the model last given to :meth:`update` (its
        smoother is kept as it is)."""
        p, c = self.pattern, self.coarse
        A = self._data
        if isinstance(A, PairMatrix):
            Ac = _galerkin_pairs(A.D, A.Q, A.f, self._dK, p.pairs, self.agg, self._d, c.diag_slot, self._c_slot,
                                 self._ct_slot, c.nblocks)
        else:
            Ac = _galerkin(A, p.diag_slot, self._dK, p.off_slot, p.offT_slot, p.pairs, self.agg, self._d,
                           c.diag_slot, self._c_slot, self._ct_slot, c.nblocks)
        Dc = Ac[c.diag_slot]
        Ac[c.diag_slot] += COARSE_RIDGE * np.mean(np.trace(Dc, axis1=1, axis2=2)) / 6 * np.eye(6)
        self.fac.factor(Ac)
        self.coarse_factor_at, self._Q = self._Rrep, None

    def refresh_cost_in_cg_steps(self) -> float:
        """What a coarse refactorisation costs in CG steps (each: three fine matrix-vector products and one
        coarse solve), from the patterns alone (the coarse factor's own estimate, see
        :meth:`primo.linalg.Factorization.cost_in_solves`); 1 when the back-end cannot estimate."""
        solves, nnz_l = self.fac.cost_in_solves(), self.fac.factor_nonzeros()
        if solves is None or nnz_l is None:
            return 1.0
        coarse_solve = 4.0 * nnz_l
        cg_step = coarse_solve + 3 * 2 * 36 * self.pattern.nblocks
        return max(1.0, solves * coarse_solve / cg_step)

    def apply(self, r: np.ndarray) -> np.ndarray:
        """The preconditioned residual ``z = B r`` (6 nf,) of the symmetric two-grid cycle."""
        mv, Az, w = self._mv, self._Az, SMOOTHER_DAMPING
        z = _smooth(self._Linv, r, w)
        rc = _restrict_residual(r, mv(z, Az), self._dK, z, self.agg, self._d, self.n_aggregates)
        if self._Q is None:
            xc = self.fac.solve(rc)
        else:  # the factor's frame: Dc Ac^-1 Dc^T with Dc = blockdiag(Q_I, Q_I)
            xc = rotate_pairs(self.fac.solve(rotate_pairs(rc, self._Q, False)), self._Q, True)
        _prolong_add(xc, self.agg, self._d, z)
        _post_smooth(self._Linv, r, mv(z, Az), self._dK, z, w)
        return z
