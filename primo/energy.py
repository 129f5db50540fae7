"""The PriMO coupling energy of a cage, its gradient and Gauss-Newton blocks.

Energy (dimensionless)::

    E = 1 / (h^2 A) * sum_f  integral_f |T_i(x) - T_j(x)|^2 dA          (coupling)
      + 1 / (s h^2) * sum_q lambda_q |T_c(q)(q) - y_q|^2                (soft points)

with ``A = sum_f |f| = m h^2`` the total coupled face area, ``s`` the number
of soft points and ``lambda_q`` the weight of point q (one shared value, or one
per point). The coupling part is the face-area-weighted mean square gap
between neighbouring cells measured in cell sizes, so scaling the model and
``h`` together leaves ``E`` unchanged, and a tolerance means the same on every
model. The face integral is exact: ``|f| sum_kl M_kl d_k . d_l`` over the four
face corners with the bilinear mass matrix ``M``.

Unknowns of the linearisation: per cell ``(w_i, v_i)``, the motion
``p -> p + w_i x (p - p_i) + v_i`` applied after ``T_i`` (``p_i`` = current centre).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .cage import Cage

MASS = np.array([[4, 2, 2, 1], [2, 4, 1, 2], [2, 1, 4, 2], [1, 2, 2, 4]], dtype=np.float64) / 36.0


def skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[w]_x`` of (..., 3) vectors, (..., 3, 3)."""
    z = np.zeros(w.shape[:-1])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1),
                     np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def _face_corner_tables() -> tuple[np.ndarray, np.ndarray]:
    """Per axis, the cell-corner indices (0..7, order of ``CORNERS``) of a face's four corners.

    Returns ``ki`` (3, 4): the corners on the lower cell's +axis side, ``kj`` (3, 4): the
    same points as corners of the upper cell; face corner order (00, 01, 10, 11) over
    the axes ``(axis + 1) % 3, (axis + 2) % 3``.
    """
    ki = np.zeros((3, 4), np.int64)
    kj = np.zeros((3, 4), np.int64)
    for ax in range(3):
        u, v = (ax + 1) % 3, (ax + 2) % 3
        for k in range(4):
            bits = np.zeros(3, np.int64)
            bits[u], bits[v] = k >> 1, k & 1
            bits[ax] = 1
            ki[ax, k] = 4 * bits[0] + 2 * bits[1] + bits[2]
            bits[ax] = 0
            kj[ax, k] = 4 * bits[0] + 2 * bits[1] + bits[2]
    return ki, kj


class CouplingEnergy:
    """Precomputed face data of a cage's coupling energy, plus optional soft point terms.

    Every face corner is a corner of both its cells, so the energy, gradient and
    Gauss-Newton blocks are computed from the cells' eight deformed corners with
    fixed gathers and one fixed sparse scatter: no per-face geometry is rebuilt.

    Parameters
    ----------
    cage : Cage
    soft_points : (s, 3) float, optional
        Rest points pulled towards targets (they move with their cell).
    soft_weight : float or (s,) float
        lambda in the module formula: one weight for every soft point, or one per point.
    soft_cells : (s,) int, optional
        Cell of each soft point; looked up when omitted.
    compiled : bool, optional
        Evaluate with the compiled loops of :mod:`primo.assembly` (numba) instead of the numpy
        expressions below, which stay as the reference. Default: compiled when numba is installed.
    """

    def __init__(self, cage: Cage, soft_points: np.ndarray | None = None, soft_weight: float | np.ndarray = 1.0,
                 soft_cells: np.ndarray | None = None, compiled: bool | None = None):
        from .cage import CORNERS

        self.cage = cage
        n, m, h = cage.n_cells, cage.n_faces, cage.h
        self.n = n
        self.fi = cage.faces[:, 0].copy()
        self.fj = cage.faces[:, 1].copy()
        ax = cage.face_axis
        self.a = (CORNERS - 0.5) * h  # (8,3) corner offsets from a cell centre
        ki, kj = _face_corner_tables()
        self.idx_i = (self.fi[:, None] * 8 + ki[ax]).ravel()  # flat cell-corner index, (4m,)
        self.idx_j = (self.fj[:, None] * 8 + kj[ax]).ravel()
        # face-area weight |f| / (h^2 A) with A = m h^2
        self.scale = 1.0 / (h * h * m)
        self.Mk = np.kron(MASS, np.eye(3))  # acts on a face's 12 stacked corner gaps
        # signed scatter of per-face-corner vectors onto the cell corners they belong to
        cols = np.arange(4 * m)
        self.G = sp.csr_matrix((np.r_[np.ones(4 * m), -np.ones(4 * m)], (np.r_[self.idx_i, self.idx_j], np.r_[cols, cols])),
                               shape=(8 * n, 4 * m))
        # constant second moments K = sum_kl M_kl a_k a_l^T of the rest lever arms, per axis
        ai = self.a[ki]  # (3,4,3) lever arms from c_i, per axis
        aj = self.a[kj]
        Kii = np.einsum("kl,xki,xlj->xij", MASS, ai, ai)
        Kjj = np.einsum("kl,xki,xlj->xij", MASS, aj, aj)
        self.Kij = np.einsum("kl,xki,xlj->xij", MASS, ai, aj)[ax]  # (m,3,3)
        abi, abj = ai.mean(axis=1), aj.mean(axis=1)  # (3,3) mean lever arm per axis
        self.abar_i, self.abar_j = abi[ax], abj[ax]
        Si = sp.csr_matrix((np.ones(m), (self.fi, np.arange(m))), shape=(n, m))
        Sj = sp.csr_matrix((np.ones(m), (self.fj, np.arange(m))), shape=(n, m))
        # per-cell sums over its coupled faces: the diagonal blocks need only these and R_i
        self.Ksum = (Si @ Kii[ax].reshape(m, 9) + Sj @ Kjj[ax].reshape(m, 9)).reshape(n, 3, 3)
        self.asum = Si @ self.abar_i + Sj @ self.abar_j
        self.count = np.asarray(Si.sum(axis=1)).ravel() + np.asarray(Sj.sum(axis=1)).ravel()
        # soft point terms
        if soft_points is None or len(soft_points) == 0:
            self.sq = np.zeros((0, 3))
            self.sc = np.zeros(0, np.int64)
            self.sscale = np.zeros(0)
        else:
            from .cage import point_cells

            soft_points = np.asarray(soft_points, dtype=np.float64)
            if soft_points.ndim != 2 or soft_points.shape[1] != 3 or not np.isfinite(soft_points).all():
                raise ValueError(f"soft_points: expected finite (s, 3) points, got shape {soft_points.shape}")
            lam = np.asarray(soft_weight, dtype=np.float64)
            if lam.ndim > 1 or (lam.ndim == 1 and len(lam) != len(soft_points)):
                raise ValueError(f"soft_weight: expected one weight or one per soft point ({len(soft_points)}), "
                                 f"got shape {lam.shape}")
            if not (np.isfinite(lam).all() and (lam > 0).all()):
                raise ValueError(f"soft_weight: expected positive finite weights, got {soft_weight!r}")
            self.sc = point_cells(cage, soft_points) if soft_cells is None else np.asarray(soft_cells, np.int64)
            self.sq = soft_points - cage.centres[self.sc]  # lever arms from the cell centre
            # per-point factor lambda_q / (s h^2), (s,)
            self.sscale = np.ascontiguousarray(np.broadcast_to(lam, (len(soft_points),)) / (len(soft_points) * h * h))
        s = len(self.sc)
        self.Ss = sp.csr_matrix((np.ones(s), (self.sc, np.arange(s))), shape=(n, s))
        self.compiled = _numba_available() if compiled is None else bool(compiled)
        if self.compiled:
            from . import assembly

            self._asm = assembly
            c64 = lambda x, dt=np.float64: np.ascontiguousarray(x, dtype=dt)  # one signature: no recompiles
            self._cdata = dict(centres=c64(cage.centres), a=c64(self.a), idx_i=c64(self.idx_i, np.int64),
                               idx_j=c64(self.idx_j, np.int64), mass=c64(MASS), sc=c64(self.sc, np.int64),
                               sq=c64(self.sq), fi=c64(self.fi, np.int64), fj=c64(self.fj, np.int64),
                               Kij=c64(self.Kij), abar_i=c64(self.abar_i), abar_j=c64(self.abar_j),
                               Ksum=c64(self.Ksum), asum=c64(self.asum), count=c64(self.count))

    def _compiled_eval(self, R, t, targets, want_grad, geometric):
        c = self._cdata
        y = np.zeros((0, 3)) if targets is None or not len(self.sc) else np.ascontiguousarray(targets, np.float64)
        return self._asm.value_gradient(np.ascontiguousarray(R, np.float64), np.ascontiguousarray(t, np.float64),
                                        c["centres"], c["a"], c["idx_i"], c["idx_j"], c["mass"], self.scale,
                                        c["sc"], c["sq"], y, self.sscale, want_grad, geometric)

    # ------------------------------------------------------------------ values
    def _levers(self, R):
        """Rotated corner offsets ``b_c = R_i a_c``, (n, 8, 3)."""
        return np.matmul(R, self.a.T).transpose(0, 2, 1)

    def residuals(self, R: np.ndarray, t: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
        """Corner gaps ``d_k = T_i(x_k) - T_j(x_k)`` of every face, (m, 4, 3)."""
        if b is None:
            b = self._levers(R)
        X = (b + (self.cage.centres + t)[:, None, :]).reshape(-1, 3)
        return (X[self.idx_i] - X[self.idx_j]).reshape(-1, 4, 3)

    def soft_residuals(self, R, t, targets) -> np.ndarray:
        """``T_c(q) - y`` of every soft point, (s, 3)."""
        c = self.cage.centres[self.sc]
        return np.einsum("sab,sb->sa", R[self.sc], self.sq) + c + t[self.sc] - targets

    def value(self, R: np.ndarray, t: np.ndarray, targets: np.ndarray | None = None) -> float:
        """Energy E of cell motions ``R`` (n, 3, 3), ``t`` (n, 3)."""
        if self.compiled:
            return float(self._compiled_eval(R, t, targets, False, False)[0])
        d = self.residuals(R, t).reshape(-1, 12)
        E = self.scale * float(np.einsum("mi,mi->", d, d @ self.Mk))
        if len(self.sc):
            r = self.soft_residuals(R, t, targets)
            E += float(np.einsum("s,sa,sa->", self.sscale, r, r))
        return E

    def value_and_gradient(self, R, t, targets=None, geometric: bool = False):
        """Energy and its gradient w.r.t. the linearised unknowns ``(w_i, v_i)``, (n, 6).

        With ``geometric`` also the rotation blocks of the geometric stiffness, (n, 3, 3): the part
        of the exact Hessian in the chart ``R_i -> exp([w_i]_x) R_i`` that Gauss-Newton drops, from
        the second-order term ``1/2 w x (w x b)`` of every rotated lever arm ``b`` acting on the
        force ``u = dE/dX`` at that point::

            K_i = sum_c  sym(u_c b_c^T) - (u_c . b_c) I

        E is exactly quadratic in the points, so ``H_GN + blockdiag(K_i, 0)`` is the exact Hessian.
        Returns ``(E, g)`` or ``(E, g, K)``.
        """
        if self.compiled:
            E, g, K = self._compiled_eval(R, t, targets, True, geometric)
            return (E, g, K) if geometric else (E, g)
        b = self._levers(R)
        d = self.residuals(R, t, b).reshape(-1, 12)
        Md = d @ self.Mk
        E = self.scale * float(np.einsum("mi,mi->", d, Md))
        U = (self.G @ ((2 * self.scale) * Md.reshape(-1, 3))).reshape(-1, 8, 3)  # force on every cell corner
        g = np.concatenate([np.cross(b, U).sum(axis=1), U.sum(axis=1)], axis=1)
        if len(self.sc):
            r = self.soft_residuals(R, t, targets)
            bs = np.einsum("sab,sb->sa", R[self.sc], self.sq)
            E += float(np.einsum("s,sa,sa->", self.sscale, r, r))
            g += self.Ss @ (2 * self.sscale[:, None] * np.concatenate([np.cross(bs, r), r], axis=1))
        if not geometric:
            return E, g
        K = np.einsum("nci,ncj->nij", U, b)
        ub = np.einsum("nci,nci->n", U, b)
        if len(self.sc):
            us = 2 * self.sscale[:, None] * r
            K += (self.Ss @ (us[:, :, None] * bs[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3)
            ub += self.Ss @ np.einsum("sa,sa->s", us, bs)
        K = 0.5 * (K + K.transpose(0, 2, 1))
        K[:, [0, 1, 2], [0, 1, 2]] -= ub[:, None]
        return E, g, K

    # ------------------------------------------------------------------ Gauss-Newton
    @staticmethod
    def _block(C, bp, bq, cnt, sym):
        """2x2 arrangement [[tr(C) I - C^T, [bp]x], [-[bq]x, cnt I]] of (k,3,3) C."""
        k = len(C)
        B = np.zeros((k, 6, 6))
        B[:, :3, :3] = C if sym else C.transpose(0, 2, 1)
        B[:, :3, :3] *= -1.0
        tr = C[:, 0, 0] + C[:, 1, 1] + C[:, 2, 2]
        for a in range(3):  # three diagonal entries and the two skew patterns, not a loop over cells
            B[:, a, a] += tr
            B[:, 3 + a, 3 + a] = cnt
        B[:, 0, 4], B[:, 0, 5], B[:, 1, 5] = -bp[:, 2], bp[:, 1], -bp[:, 0]
        B[:, 1, 3], B[:, 2, 3], B[:, 2, 4] = bp[:, 2], -bp[:, 1], bp[:, 0]
        B[:, 3, 1], B[:, 3, 2], B[:, 4, 2] = bq[:, 2], -bq[:, 1], bq[:, 0]
        B[:, 4, 0], B[:, 5, 0], B[:, 5, 1] = -bq[:, 2], bq[:, 1], -bq[:, 0]
        return B

    def hessian_blocks(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Newton blocks: per-cell diagonal (n, 6, 6) and per-face (i, j) block (m, 6, 6).

        ``H = 2 sum J^T W J``; it depends on the state only through the rotated lever arms,
        so the diagonal needs per cell only ``R_i`` and the constant moment sums.
        """
        if self.compiled:
            c = self._cdata
            return self._asm.gn_blocks(np.ascontiguousarray(R, np.float64), c["Ksum"], c["asum"], c["count"],
                                       c["fi"], c["fj"], c["Kij"], c["abar_i"], c["abar_j"], self.scale,
                                       c["sc"], c["sq"], self.sscale)
        RT = R.transpose(0, 2, 1)
        ra = np.matmul(R, self.asum[:, :, None])[:, :, 0]
        D = self._block(R @ self.Ksum @ RT, ra, ra, self.count, True)
        D *= 2 * self.scale
        Ri = R[self.fi]
        O = self._block(Ri @ self.Kij @ RT[self.fj], np.matmul(Ri, self.abar_i[:, :, None])[:, :, 0],
                        np.matmul(R[self.fj], self.abar_j[:, :, None])[:, :, 0], 1.0, False)
        O *= -2 * self.scale
        if len(self.sc):
            b = np.einsum("sab,sb->sa", R[self.sc], self.sq)
            Bs = self._block(b[:, :, None] * b[:, None, :], b, b, 1.0, True) * (2 * self.sscale[:, None, None])
            D += (self.Ss @ Bs.reshape(-1, 36)).reshape(-1, 6, 6)
        return D, O

    def hessian_bsr(self, R: np.ndarray, fmap: np.ndarray, ff: np.ndarray, pattern, K: np.ndarray | None = None,
                    out: np.ndarray | None = None) -> np.ndarray:
        """The free cells' Gauss-Newton matrix as BSR block data of ``pattern`` (nblocks, 6, 6).

        Parameters
        ----------
        R : (n, 3, 3) float
        fmap : (n,) int
            Free index of every cell, -1 for a handle.
        ff : (p,) int
            Faces between two free cells, in the order of ``pattern``'s pairs.
        pattern : primo.linalg.BlockPattern
        K : (nf, 3, 3) float, optional
            Added to the diagonal blocks' rotation part (the geometric stiffness: the exact Hessian).
        out : (nblocks, 6, 6) float64, optional
            A buffer to write the result into (compiled path; it is returned), reused from call to call.
        """
        if not self.compiled:
            D, O = self.hessian_blocks(R)
            D = D[fmap >= 0]
            if K is not None:
                D[:, :3, :3] += K
            return pattern.fill_bsr(D, O[ff])
        faces, cells, K_args = self._gn_args(R, fmap, ff, K)
        return self._asm.gn_bsr(*faces, *cells, pattern.diag_slot, pattern.off_slot, pattern.offT_slot,
                                pattern.nblocks, *K_args, np.zeros((0, 6, 6)) if out is None else out)

    def _gn_args(self, R, fmap, ff, K):
        """The compiled Gauss-Newton fills' shared arguments: (``R ... sscale``, ``(fmap, ff)``, ``(K, add_K)``)."""
        c = self._cdata
        faces = (np.ascontiguousarray(R, np.float64), c["Ksum"], c["asum"], c["count"], c["fi"], c["fj"], c["Kij"],
                 c["abar_i"], c["abar_j"], self.scale, c["sc"], c["sq"], self.sscale)
        cells = (np.ascontiguousarray(fmap, np.int64), np.ascontiguousarray(ff, np.int64))
        Kc = np.zeros((0, 3, 3)) if K is None else np.ascontiguousarray(K, np.float64)
        return faces, cells, (Kc, K is not None)


    def hessian_pairs(self, R: np.ndarray, fmap: np.ndarray, ff: np.ndarray, pattern, K: np.ndarray | None = None,
                      out=None):
        """The free cells' Gauss-Newton matrix as a :class:`primo.linalg.PairMatrix` on ``pattern``: the
        matrix of :meth:`hessian_bsr` with each coupled pair's blocks kept as their 15 parameters (compiled
        path only: :func:`primo.assembly.gn_pairs`).

        Parameters
        ----------
        R, fmap, ff, pattern, K
            As :meth:`hessian_bsr`.
        out : primo.linalg.PairMatrix, optional
            Rewritten in place and returned (its arrays are kept from call to call), if it is on ``pattern``.
        """
        from .linalg import PairMatrix

        if not self.compiled:
            raise RuntimeError("hessian_pairs needs the compiled energy (numba)")
        if out is None or out.pattern is not pattern:
            out = PairMatrix(pattern, np.empty((pattern.n, 6, 6)), np.empty((pattern.p, 15)), -2.0 * self.scale)
        faces, cells, K_args = self._gn_args(R, fmap, ff, K)
        self._asm.gn_pairs(*faces, *cells, *K_args, out.D, out.Q)
        out.f = -2.0 * self.scale
        return out

def _numba_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("numba") is not None


def coupling_energy(cage: Cage, R: np.ndarray, t: np.ndarray) -> float:
    """Normalised coupling energy of cell motions ``R`` (n, 3, 3), ``t`` (n, 3) (see module doc)."""
    return CouplingEnergy(cage).value(R, t)


def coupling_gradient(cage: Cage, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Gradient of :func:`coupling_energy` w.r.t. the linearised unknowns ``(w_i, v_i)``, (n, 6)."""
    return CouplingEnergy(cage).value_and_gradient(R, t)[1]


def rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``exp([w]_x)`` of rotation vectors (..., 3), (..., 3, 3)."""
    th = np.linalg.norm(w, axis=-1)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th ** 2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th ** 2 / 24.0, (1.0 - np.cos(ths)) / ths ** 2)
    K = skew(w)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)
