"""Sparse linear algebra for the cage: a fixed 6x6-block pattern and solver back-ends.

The Gauss-Newton matrix of a cage always has the same sparsity: one 6x6
block per free cell and two per coupled pair of free cells. :class:`BlockPattern`
computes once where every block lands in a BSR and a CSR array, so that a
per-iteration fill is two fancy assignments and one gather.

Back-ends (:func:`make_factorization`), all for symmetric positive definite matrices:

- ``"pardiso"``: MKL Pardiso through pypardiso's loaded library, SPD mode on
  the upper triangle; symbolic analysis once per pattern, numeric
  factorisation (phase 22) and solves (phase 33) after.
- ``"cholmod"``: scikit-sparse CHOLMOD, ``analyze`` once, ``cholesky_inplace`` after.
- ``"cholespy"``: cholespy's CPU Cholesky (analysis repeated every factorisation).
- ``"splu"``: SciPy SuperLU, always available (the pure-SciPy path).
"""
from __future__ import annotations

import importlib.util

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

BACKENDS = ("pardiso", "cholmod", "cholespy", "splu")


class BlockPattern:
    """Fixed block-sparse pattern of a symmetric matrix with 6x6 blocks.

    Parameters
    ----------
    n : int
        Number of block rows (free cells).
    pairs : (p, 2) int
        Distinct off-diagonal block positions (i, j), i != j; each gives blocks (i, j) and (j, i).
    b : int
        Block size.
    """

    def __init__(self, n: int, pairs: np.ndarray, b: int = 6):
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        self.n, self.b, self.p = int(n), int(b), len(pairs)
        rows = np.concatenate([np.arange(n), pairs[:, 0], pairs[:, 1]])
        cols = np.concatenate([np.arange(n), pairs[:, 1], pairs[:, 0]])
        nb = len(rows)
        # block pattern in BSR order; ids tell where each logical block went
        S = sp.csr_matrix((np.arange(1, nb + 1, dtype=np.float64), (rows, cols)), shape=(n, n))
        S.sort_indices()
        self.indptr, self.indices = S.indptr.copy(), S.indices.copy()
        slot = np.empty(nb, np.int64)
        slot[S.data.astype(np.int64) - 1] = np.arange(nb)
        self.diag_slot = slot[:n]
        self.off_slot = slot[n:n + self.p]
        self.offT_slot = slot[n + self.p:]
        self.nblocks = nb
        # BSR -> CSR gather: scalar CSR of the same pattern whose data is the flat BSR position
        bsr = sp.bsr_matrix((np.arange(1, nb * b * b + 1, dtype=np.float64).reshape(nb, b, b),
                             self.indices, self.indptr), shape=(n * b, n * b))
        C = bsr.tocsr()
        C.sort_indices()
        self.csr_indptr, self.csr_indices = C.indptr.astype(np.int32), C.indices.astype(np.int32)
        self.csr_from_bsr = C.data.astype(np.int64) - 1
        r = np.repeat(np.arange(n * b), np.diff(C.indptr))
        self.upper = np.flatnonzero(self.csr_indices >= r)  # entries of the upper triangle, in CSR order
        U = sp.csr_matrix((np.ones(len(self.upper)), self.csr_indices[self.upper], np.r_[0, np.cumsum(
            np.bincount(r[self.upper], minlength=n * b))]), shape=(n * b, n * b))
        self.up_indptr, self.up_indices = U.indptr.astype(np.int32), U.indices.astype(np.int32)
        self.shape = (n * b, n * b)

    def fill_bsr(self, D: np.ndarray, O: np.ndarray) -> np.ndarray:
        """BSR block data (nblocks, b, b) from diagonal blocks D (n, b, b) and off blocks O (p, b, b)."""
        data = np.empty((self.nblocks, self.b, self.b))
        data[self.diag_slot] = D
        data[self.off_slot] = O
        data[self.offT_slot] = O.transpose(0, 2, 1)
        return data

    def bsr(self, data: np.ndarray) -> sp.bsr_matrix:
        return sp.bsr_matrix((data, self.indices, self.indptr), shape=self.shape)

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        """Full CSR matrix from BSR block data."""
        return sp.csr_matrix((data.reshape(-1)[self.csr_from_bsr], self.csr_indices, self.csr_indptr),
                             shape=self.shape)


def available_backends() -> list[str]:
    """Back-ends importable here, fastest first."""
    out = []
    if importlib.util.find_spec("pypardiso") is not None:
        out.append("pardiso")
    if importlib.util.find_spec("sksparse") is not None:
        out.append("cholmod")
    if importlib.util.find_spec("cholespy") is not None:
        out.append("cholespy")
    out.append("splu")
    return out


class Factorization:
    """Factor-and-solve interface; ``factor`` may be called again with new values on the same pattern."""

    name = "base"

    def __init__(self, pattern: BlockPattern):
        self.pattern = pattern

    def factor(self, bsr_data: np.ndarray) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def solve(self, rhs: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


class _Splu(Factorization):
    name = "splu"

    def factor(self, bsr_data):
        A = self.pattern.csr(bsr_data).tocsc()
        # symmetric-mode ordering on A + A^T: the pattern is symmetric, so this is the Cholesky-like choice
        self.lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                            options={"SymmetricMode": True})

    def solve(self, rhs):
        return self.lu.solve(rhs)


class _Cholespy(Factorization):
    name = "cholespy"

    def factor(self, bsr_data):
        import cholespy

        p = self.pattern
        data = np.ascontiguousarray(bsr_data.reshape(-1)[p.csr_from_bsr])
        self.s = cholespy.CholeskySolverD(p.shape[0], p.csr_indptr, p.csr_indices, data, cholespy.MatrixType.CSR)

    def solve(self, rhs):
        b = np.ascontiguousarray(rhs, dtype=np.float64)
        x = np.empty_like(b)
        self.s.solve(b, x)
        return x


class _Cholmod(Factorization):
    name = "cholmod"

    def factor(self, bsr_data):
        from sksparse import cholmod

        A = self.pattern.csr(bsr_data).tocsc()
        if not hasattr(self, "f"):
            self.f = cholmod.analyze(A)
        self.f.cholesky_inplace(A)

    def solve(self, rhs):
        return self.f(rhs)


class _Pardiso(Factorization):
    """MKL Pardiso, SPD (mtype 2), called through pypardiso's ctypes handle to keep the analysis."""

    name = "pardiso"

    def __init__(self, pattern):
        super().__init__(pattern)
        import ctypes

        import pypardiso

        self._ct = ctypes
        self.ps = pypardiso.PyPardisoSolver(mtype=2)
        self.ps.set_iparm(1, 1)   # iparm[0]=1: use the values set below, not defaults
        self.ps.set_iparm(2, 2)   # nested-dissection ordering (METIS)
        self.ps.set_iparm(12, 0)  # CSR input, no transpose
        self.ps.set_iparm(35, 1)  # zero-based indexing
        self.ia = np.ascontiguousarray(pattern.up_indptr, dtype=np.int32)
        self.ja = np.ascontiguousarray(pattern.up_indices, dtype=np.int32)
        self.analysed = False

    def _call(self, phase, a, b):
        ct = self._ct
        x = np.zeros_like(b)
        err = ct.c_int32(0)
        ip, dp = ct.POINTER(ct.c_int32), ct.POINTER(ct.c_double)
        ps = self.ps
        ps._mkl_pardiso(ps.pt.ctypes.data_as(ct.POINTER(ps._pt_type[0])), ct.byref(ct.c_int32(1)),
                        ct.byref(ct.c_int32(1)), ct.byref(ct.c_int32(2)), ct.byref(ct.c_int32(phase)),
                        ct.byref(ct.c_int32(self.pattern.shape[0])), a.ctypes.data_as(dp),
                        self.ia.ctypes.data_as(ip), self.ja.ctypes.data_as(ip), ps.perm.ctypes.data_as(ip),
                        ct.byref(ct.c_int32(1 if b.ndim == 1 else b.shape[1])), ps.iparm.ctypes.data_as(ip),
                        ct.byref(ct.c_int32(0)), b.ctypes.data_as(dp), x.ctypes.data_as(dp), ct.byref(err))
        if err.value != 0:
            raise np.linalg.LinAlgError(f"Pardiso phase {phase} failed with error {err.value}")
        return x

    def factor(self, bsr_data):
        p = self.pattern
        self.a = np.ascontiguousarray(bsr_data.reshape(-1)[p.csr_from_bsr[p.upper]])
        dummy = np.zeros(p.shape[0])
        if not self.analysed:
            self._call(11, self.a, dummy)
            self.analysed = True
        self._call(22, self.a, dummy)

    def solve(self, rhs):
        b = np.asfortranarray(rhs, dtype=np.float64)
        return np.ascontiguousarray(self._call(33, self.a, b))

    def __del__(self):
        try:
            if self.analysed:
                self._call(-1, self.a, np.zeros(self.pattern.shape[0]))
        except Exception:
            pass


_CLASSES = {"pardiso": _Pardiso, "cholmod": _Cholmod, "cholespy": _Cholespy, "splu": _Splu}


def make_factorization(pattern: BlockPattern, backend: str = "auto") -> Factorization:
    """A :class:`Factorization` for ``pattern``.

    Parameters
    ----------
    pattern : BlockPattern
    backend : {"auto", "pardiso", "cholmod", "cholespy", "splu"}
        ``"auto"`` takes the first of :func:`available_backends`.
    """
    avail = available_backends()
    if backend == "auto":
        backend = avail[0]
    if backend not in _CLASSES:
        raise ValueError(f"backend: expected 'auto' or one of {BACKENDS}, got {backend!r}")
    if backend not in avail:
        raise ValueError(f"backend: {backend!r} is not installed here (available: {avail})")
    return _CLASSES[backend](pattern)
