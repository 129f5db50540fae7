"""Local Newton on the few cells a Newton step moves: a cluster solved with the rest of the cage held.

On a deformation where every bone moves (the elephant's animation), a frame can spend most of its Newton
iterations on a handful of loosely held cells turning by 20-40 degrees a step, each global step paying for
CG and refactorisations over the whole cage. When a step's motion is concentrated (a few cells carry most of
its scaled length), :class:`ClusterNewton` solves for those cells and a ring of their neighbours alone, the
other cells fixed: exact Newton on a dense matrix of at most :data:`MAX_CELLS` cells (:func:`dense_hessian`),
energy terms of the faces touching the cluster only. Each accepted step lowers the whole cage's energy by
exactly the cluster's decrease (the other terms do not change), so the solver's guarantees stay: the energy
never increases, and convergence is still decided by the whole cage's Newton decrement.

Example
-------
>>> local = ClusterNewton(energy, free)                     # doctest: +SKIP
>>> out = local.refine(R, t, targets, E, d, target)          # doctest: +SKIP
>>> if out is not None: R, t, E, iterations = out             # doctest: +SKIP
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

# A step is local when at most CORE_CELLS free cells, and at most CORE_FRACTION of them, carry SHARE of its
# squared scaled length (|w|^2 + |v / h|^2): on the elephant's 457 frames such steps are 4-40 of 1,894 cells.
SHARE = 0.9
CORE_CELLS = 48
CORE_FRACTION = 0.125
# The cluster: those cells and their free face neighbours (RING rings), at most MAX_CELLS cells (a dense
# Cholesky of 6 MAX_CELLS unknowns, about a millisecond), the neighbours with the larger motion first.
RING = 1
MAX_CELLS = 64
# Local Newton stops when its decrement is below TOL times the solver's stopping target (the cluster is then
# done to within what the global test looks at), or after MAX_ITER steps.
TOL = 0.5
MAX_ITER = 20
# Only after a step that predicted a decrease of at least MIN_DECREASE times the stopping target: the last,
# small steps of a solve often move few cells, whose cluster is converged already (no local step taken, a
# dense factorisation paid: measured on the hand and figure 4 scenes).
MIN_DECREASE = 10.0
# Nor when the gradient after the step lies mostly outside the cells the step moved (less than GRADIENT_SHARE
# of its squared scaled norm |g_w|^2 + h^2 |g_v|^2 on them): the step then finished its cells, as a Newton
# step on a nearly quadratic stretch does (the hand's finger: every frame's first step, local but done, a
# dense factorisation for nothing).
GRADIENT_SHARE = 0.5
# Levenberg-Marquardt shift where the cluster's exact Hessian is indefinite: first SHIFT_START times its mean
# diagonal entry, then ten times more, at most SHIFT_TRIALS times.
SHIFT_START = 1e-4
SHIFT_TRIALS = 12


class ClusterNewton:
    """Precomputed incidence of a cage's free cells, for :meth:`refine` after every Newton step.

    Parameters
    ----------
    energy : primo.energy.CouplingEnergy
        Compiled (numba): the cluster's terms are evaluated by :mod:`primo.assembly`'s kernels.
    free : (nf,) int
        The solver's free cells, in the order of its unknowns.
    """

    def __init__(self, energy, free: np.ndarray):
        if not energy.compiled:
            raise ValueError("energy: ClusterNewton needs the compiled energy (numba)")
        self.energy = energy
        cage = energy.cage
        n, m = cage.n_cells, len(energy.fi)
        self.free = np.asarray(free, np.int64)
        self.is_free = np.zeros(n, bool)
        self.is_free[self.free] = True
        ends = np.r_[energy.fi, energy.fj]
        self.cell_faces = sp.csr_matrix((np.ones(2 * m), (ends, np.r_[np.arange(m), np.arange(m)])), shape=(n, m))
        A = sp.coo_matrix((np.ones(m), (energy.fi, energy.fj)), shape=(n, n))
        self.adjacency = (A + A.T).tocsr()
        self.i4 = energy.idx_i.reshape(m, 4)
        self.j4 = energy.idx_j.reshape(m, 4)
        self.h = cage.h

    def cluster(self, d: np.ndarray, g: np.ndarray | None = None) -> np.ndarray | None:
        """The cells (cage indices, sorted) a step ``d`` (nf, 6) concentrates on and their ring, or None if it
        is not local or (given the gradient ``g`` (n, 6) after the step) has left less than
        :data:`GRADIENT_SHARE` of it on those cells."""
        w = np.einsum("ij,ij->i", d[:, :3], d[:, :3]) + np.einsum("ij,ij->i", d[:, 3:], d[:, 3:]) / (self.h * self.h)
        total = float(w.sum())
        if not total > 0:
            return None
        cap = min(CORE_CELLS, int(CORE_FRACTION * len(w)))
        if cap < 1:
            return None
        # the cap largest first: most steps are not local, and this says so in O(nf)
        top = np.argpartition(-w, cap - 1)[:cap] if cap < len(w) else np.arange(len(w))
        if float(w[top].sum()) < SHARE * total:
            return None
        order = top[np.argsort(-w[top], kind="stable")]
        core = min(int(np.searchsorted(np.cumsum(w[order]), SHARE * total)) + 1, len(order))
        if g is not None:  # before the ring, which costs more than this test
            gf = g[self.free]
            gs = np.einsum("ij,ij->i", gf[:, :3], gf[:, :3]) \
                + self.h * self.h * np.einsum("ij,ij->i", gf[:, 3:], gf[:, 3:])
            if not gs[order[:core]].sum() >= GRADIENT_SHARE * gs.sum():
                return None
        motion = np.zeros(len(self.is_free))
        motion[self.free] = w
        inside = np.zeros(len(self.is_free), bool)
        inside[self.free[order[:core]]] = True
        for _ in range(RING):
            ring = np.flatnonzero((self.adjacency @ inside.astype(np.float64) > 0) & self.is_free & ~inside)
            room = MAX_CELLS - int(inside.sum())
            if room <= 0:
                break
            inside[ring[np.argsort(-motion[ring], kind="stable")[:room]]] = True
        return np.flatnonzero(inside)

    def refine(self, R: np.ndarray, t: np.ndarray, targets: np.ndarray | None, E: float, d: np.ndarray,
               target: float, predicted: float = np.inf, g: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, float, int] | None:
        """Local Newton on the cluster of step ``d`` from the state ``(R, t)`` of energy ``E``.

        Parameters
        ----------
        R : (n, 3, 3) float64
        t : (n, 3) float64
        targets : (s, 3) float64 or None
            The soft points' targets.
        E : float
            The whole cage's energy at ``(R, t)``.
        d : (nf, 6) float64
            The Newton step just taken, which picks the cluster (:meth:`cluster`).
        target : float
            The solver's stopping target on half the Newton decrement (``rel_tol`` times the energy).
        predicted : float
            The decrease the step ``d`` predicted (half the Newton decrement; inf along negative curvature).
        g : (n, 6) float64, optional
            The whole cage's gradient at ``(R, t)``, when the caller has it (:data:`GRADIENT_SHARE`).

        Returns
        -------
        (R, t, E, iterations) or None
            The new state, its energy (``E`` less the cluster's decrease) and the local Newton steps
            taken; None when ``d`` is not local, predicted less than :data:`MIN_DECREASE` times ``target``, or
            left less than :data:`GRADIENT_SHARE` of the gradient ``g`` on the cluster.
        """
        from .assembly import step_cells, value_gradient
        from .solver import ARMIJO_C, LINE_SEARCH_TRIALS  # the whole cage's line search, the same rule

        if not predicted >= MIN_DECREASE * target:
            return None
        cells = self.cluster(d, g)
        if cells is None:
            return None
        en, c = self.energy, self.energy._cdata
        touching = np.unique(self.cell_faces[cells].indices)
        # the cluster's support (its cells and their neighbours), renumbered: every array below is that
        # small, so a local step costs in proportion to the cluster, not to the cage
        support = np.unique(np.r_[cells, en.fi[touching], en.fj[touching]])
        cmap = np.full(len(self.is_free), -1, np.int64)
        cmap[support] = np.arange(len(support))
        own = cmap[cells]  # the unknowns, in the support's numbering (support is sorted, so is own)
        lmap = np.full(len(support), -1, np.int64)
        lmap[own] = np.arange(len(own))
        fi, fj = cmap[en.fi[touching]], cmap[en.fj[touching]]
        inner = np.flatnonzero((lmap[fi] >= 0) & (lmap[fj] >= 0))
        i4, j4 = self.i4[touching], self.j4[touching]
        ii = np.ascontiguousarray((cmap[i4 // 8] * 8 + i4 % 8).ravel())
        jj = np.ascontiguousarray((cmap[j4 // 8] * 8 + j4 % 8).ravel())
        ks = np.flatnonzero(cmap[en.sc] >= 0) if len(en.sc) else np.zeros(0, np.int64)
        ks = ks[lmap[cmap[en.sc[ks]]] >= 0]  # soft points on the cluster's own cells
        sc = np.ascontiguousarray(cmap[en.sc[ks]], np.int64)
        sq = np.ascontiguousarray(en.sq[ks], np.float64)
        ss = np.ascontiguousarray(en.sscale[ks], np.float64)
        y = np.zeros((0, 3)) if targets is None or not len(ks) else np.ascontiguousarray(targets[ks], np.float64)
        cen = np.ascontiguousarray(c["centres"][support])
        Ksum, asum, count = (np.ascontiguousarray(c[k][support]) for k in ("Ksum", "asum", "count"))
        Kij, abar_i, abar_j = (np.ascontiguousarray(c[k][touching]) for k in ("Kij", "abar_i", "abar_j"))
        fi, fj = np.ascontiguousarray(fi), np.ascontiguousarray(fj)

        def terms(R, t, grad):  # energy of the faces and soft points touching the cluster
            return value_gradient(R, t, cen, c["a"], ii, jj, c["mass"], en.scale, sc, sq, y, ss, grad, grad)

        R0 = np.ascontiguousarray(R[support], np.float64)
        t0 = np.ascontiguousarray(t[support], np.float64)
        Rc, tc = R0, t0
        e, g, K = terms(Rc, tc, True)
        e0, steps, mu = e, 0, 0.0
        for _ in range(MAX_ITER):
            H = dense_hessian(Rc, (Ksum, asum, count, fi, fj, Kij, abar_i, abar_j), en.scale, sc, sq, ss, lmap,
                              inner, K[own])
            gc = g[own].reshape(-1)
            step, mu = _newton_step(H, gc, mu)
            if step is None:
                break
            shifted = mu > 0
            slope = float(gc @ step)
            if not shifted and -0.5 * slope <= TOL * target:
                break  # the cluster's decrement is below what the solver's test looks at
            if not slope < 0:
                break
            step = step.reshape(-1, 6)
            alpha, accepted = 1.0, False
            for _ in range(LINE_SEARCH_TRIALS):
                Rn, tn = step_cells(Rc, tc, own, step, alpha)
                en_ = terms(Rn, tn, False)[0]
                if en_ <= e + ARMIJO_C * alpha * slope and en_ < e:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                break
            Rc, tc = Rn, tn
            e, g, K = terms(Rc, tc, True)
            steps += 1
        if not steps:
            return R, t, E, 0
        R, t = R.copy(), t.copy()
        R[cells], t[cells] = Rc[own], tc[own]
        return R, t, E - (e0 - e), steps


def dense_hessian(R: np.ndarray, terms: tuple, scale: float, sc: np.ndarray, sq: np.ndarray, sscale: np.ndarray,
                  lmap: np.ndarray, inner: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The exact Hessian of the cells ``lmap >= 0`` with the others held, dense (6 s, 6 s), cell
    ``lmap[i]`` at rows ``6 lmap[i] .. 6 lmap[i] + 5``: :func:`primo.assembly.gn_bsr`'s blocks (a pattern
    of one diagonal block per cell and two per face of ``inner``) laid out densely.

    Parameters
    ----------
    R : (n, 3, 3) float64
    terms : tuple
        ``(Ksum, asum, count, fi, fj, Kij, abar_i, abar_j)`` as :func:`primo.assembly.gn_blocks` takes them.
    scale, sc, sq, sscale
        As :func:`primo.assembly.gn_blocks` (the soft points of cells outside are skipped).
    lmap : (n,) int64
        Position of every cell among the unknowns, -1 for a held one.
    inner : (p,) int64
        The faces whose two cells are unknowns.
    K : (s, 3, 3) float64
        The geometric stiffness of the unknowns, in the order of ``lmap``.
    """
    from .assembly import blocks_to_dense, gn_bsr

    s, p = int((lmap >= 0).sum()), len(inner)
    fi, fj = terms[3], terms[4]
    data = gn_bsr(np.ascontiguousarray(R, np.float64), *terms, scale, sc, sq, sscale, lmap,
                  np.ascontiguousarray(inner, np.int64), np.arange(s), s + np.arange(p), s + p + np.arange(p),
                  s + 2 * p, np.ascontiguousarray(K, np.float64), True, np.zeros((0, 6, 6)))
    return blocks_to_dense(data, s, np.ascontiguousarray(lmap[fi[inner]]), np.ascontiguousarray(lmap[fj[inner]]))


def _newton_step(H: np.ndarray, g: np.ndarray, last: float = 0.0) -> tuple[np.ndarray | None, float]:
    """``-H^-1 g`` by Cholesky, or with the smallest Levenberg-Marquardt shift that factorises (starting
    from a tenth of ``last``, the shift that worked at the previous step); and the shift used.
    (None, inf) if no shift did."""
    scale = float(np.trace(H)) / len(H)
    mu = 0.1 * last if 0.1 * last >= SHIFT_START * scale else 0.0  # back to Newton as the shift decays
    for _ in range(SHIFT_TRIALS + 1):
        try:
            f = sla.cho_factor(H + mu * np.eye(len(H)) if mu else H, check_finite=False)
            step = -sla.cho_solve(f, g, check_finite=False)
            if np.isfinite(step).all():
                return step, mu
        except (np.linalg.LinAlgError, ValueError):
            pass
        mu = max(SHIFT_START * scale, 10 * mu)
    return None, np.inf
