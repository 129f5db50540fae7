"""Sparse linear algebra for the cage: a fixed 6x6-block pattern and solver back-ends.

The Gauss-Newton matrix of a cage always has the same sparsity: one 6x6
block per free cell and two per coupled pair of free cells. :class:`BlockPattern`
computes once where every block lands in a BSR and a CSR array, so that a
per-iteration fill is two fancy assignments and one gather. :class:`PairMatrix`
holds the same matrix with each pair's two blocks as the 15 numbers they are
made of, for the solvers that only multiply by it.

Back-ends (:func:`make_factorization`), all for symmetric positive definite matrices:

- ``"pardiso"``: MKL Pardiso (the ``mkl_rt`` library pypardiso installs, loaded
  once per process by :func:`mkl_library`), SPD mode on the upper triangle;
  symbolic analysis once per pattern, numeric factorisation (phase 22) and
  solves (phase 33) after.
- ``"cholmod"``: scikit-sparse CHOLMOD, ``analyze`` once, ``cholesky_inplace`` after.
- ``"cholespy"``: cholespy's CPU Cholesky (analysis repeated every factorisation).
- ``"splu"``: SciPy SuperLU, always available (the pure-SciPy path).
"""
from __future__ import annotations

import functools
import importlib.util

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

try:
    import numba
except ImportError:  # the products fall back on SciPy's BSR
    numba = None

#: numba's floating-point flags for the compiled matrix kernels (the products here, the two-level cycle's
#: smoother and Galerkin matrix): ``a * b + c`` may become one fused multiply-add, rounded once instead of
#: twice, and nothing else of fastmath (no reassociation, no assumption that values are finite), so results
#: move by rounding only and stay the same bytes run to run on one machine. The pair product is 20 %
#: faster with it (60 cells a side: 1.37 against 1.70 ms). Not on the energy's loops
#: (:mod:`primo.assembly`): there the gradient made beside the geometric stiffness then differs in its last
#: bits from the gradient alone.
FMA = {"contract"}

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
        key = np.sort(pairs, axis=1)
        if len(pairs) and (len(np.unique(key, axis=0)) < len(pairs) or (key[:, 0] == key[:, 1]).any()):
            raise ValueError("pairs: a block position is given twice, or on the diagonal (each must be "
                             "distinct and off the diagonal)")
        self.n, self.b, self.p = int(n), int(b), len(pairs)
        self.pairs = pairs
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

    def matvec(self, data: np.ndarray, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``A x`` for the symmetric matrix ``A`` whose BSR block data is ``data``.

        Reads the diagonal and upper blocks only (each upper block serves its lower twin as its
        transpose): fewer bytes than SciPy's ``bsr_matvec``, whose loop over blocks of any size the
        compiler cannot unroll. ``data`` must be symmetric, as every matrix of this pattern is by
        construction (:meth:`fill_bsr`). (PCG multiplies by a :class:`PairMatrix` instead.)

        Parameters
        ----------
        data : (nblocks, b, b) float64
        x : (n b,) float64
        out : (n b,) float64, optional
            Where to write the product.

        Returns
        -------
        (n b,) float64
            The product (``out`` if given).

        Examples
        --------
        >>> P = BlockPattern(2, [[0, 1]])
        >>> data = P.fill_bsr(np.stack([np.eye(6), 2 * np.eye(6)]), np.ones((1, 6, 6)))
        >>> bool(np.allclose(P.matvec(data, np.ones(12)), P.bsr(data) @ np.ones(12)))
        True
        """
        if out is None:
            out = np.empty(self.shape[0])
        if numba is None or self.b != 6 or data.dtype != np.float64:
            out[:] = self.bsr(data) @ x
            return out
        _sym_matvec6(data, self.indptr, self.indices, np.ascontiguousarray(x, np.float64), out)
        return out

    @functools.cached_property
    def pair_ends(self) -> tuple[np.ndarray, np.ndarray]:
        """The cells (i, j) of every pair, as two contiguous int64 arrays (p,)."""
        return np.ascontiguousarray(self.pairs[:, 0]), np.ascontiguousarray(self.pairs[:, 1])

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        """Full CSR matrix from BSR block data."""
        return sp.csr_matrix((data.reshape(-1)[self.csr_from_bsr], self.csr_indices, self.csr_indptr),
                             shape=self.shape)


def _sym_matvec6_py(data, indptr, indices, x, y):
    """``y = A x`` over the diagonal and upper 6 x 6 blocks of a symmetric BSR matrix (sorted indices)."""
    y[:] = 0.0
    for i in range(indptr.shape[0] - 1):
        oi = 6 * i
        u0, u1, u2, u3, u4, u5 = x[oi], x[oi + 1], x[oi + 2], x[oi + 3], x[oi + 4], x[oi + 5]
        a0 = a1 = a2 = a3 = a4 = a5 = 0.0
        for s in range(indptr[i], indptr[i + 1]):
            j = indices[s]
            if j < i:  # the lower twin of an upper block: served by it
                continue
            B = data[s]
            o = 6 * j
            x0, x1, x2, x3, x4, x5 = x[o], x[o + 1], x[o + 2], x[o + 3], x[o + 4], x[o + 5]
            a0 += B[0, 0] * x0 + B[0, 1] * x1 + B[0, 2] * x2 + B[0, 3] * x3 + B[0, 4] * x4 + B[0, 5] * x5
            a1 += B[1, 0] * x0 + B[1, 1] * x1 + B[1, 2] * x2 + B[1, 3] * x3 + B[1, 4] * x4 + B[1, 5] * x5
            a2 += B[2, 0] * x0 + B[2, 1] * x1 + B[2, 2] * x2 + B[2, 3] * x3 + B[2, 4] * x4 + B[2, 5] * x5
            a3 += B[3, 0] * x0 + B[3, 1] * x1 + B[3, 2] * x2 + B[3, 3] * x3 + B[3, 4] * x4 + B[3, 5] * x5
            a4 += B[4, 0] * x0 + B[4, 1] * x1 + B[4, 2] * x2 + B[4, 3] * x3 + B[4, 4] * x4 + B[4, 5] * x5
            a5 += B[5, 0] * x0 + B[5, 1] * x1 + B[5, 2] * x2 + B[5, 3] * x3 + B[5, 4] * x4 + B[5, 5] * x5
            if j > i:
                for c in range(6):
                    y[o + c] += (B[0, c] * u0 + B[1, c] * u1 + B[2, c] * u2 + B[3, c] * u3 + B[4, c] * u4
                                 + B[5, c] * u5)
        y[oi] += a0
        y[oi + 1] += a1
        y[oi + 2] += a2
        y[oi + 3] += a3
        y[oi + 4] += a4
        y[oi + 5] += a5


_sym_matvec6 = _sym_matvec6_py if numba is None else numba.njit(cache=True, nogil=True, boundscheck=False, fastmath=FMA)(
    _sym_matvec6_py)


def _pair_matvec_py(D, Q, f, pi, pj, x, y):
    """``y = A x`` for :class:`PairMatrix` arrays: every diagonal block, then every pair's two blocks from
    its 15 parameters (read once for both)."""
    for k in range(D.shape[0]):
        o = 6 * k
        for a in range(6):
            acc = 0.0
            for b in range(6):
                acc += D[k, a, b] * x[o + b]
            y[o + a] = acc
    for q in range(Q.shape[0]):
        i, j = 6 * pi[q], 6 * pj[q]
        c0, c1, c2, c3, c4, c5, c6, c7, c8 = (Q[q, 0], Q[q, 1], Q[q, 2], Q[q, 3], Q[q, 4], Q[q, 5], Q[q, 6],
                                              Q[q, 7], Q[q, 8])
        p0, p1, p2, q0, q1, q2 = Q[q, 9], Q[q, 10], Q[q, 11], Q[q, 12], Q[q, 13], Q[q, 14]
        tr = c0 + c4 + c8
        wi0, wi1, wi2, ti0, ti1, ti2 = x[i], x[i + 1], x[i + 2], x[i + 3], x[i + 4], x[i + 5]
        wj0, wj1, wj2, tj0, tj1, tj2 = x[j], x[j + 1], x[j + 2], x[j + 3], x[j + 4], x[j + 5]
        # block (i, j) = f [[tr I - C^T, [p]x], [-[q]x, I]] times x_j
        y[i] += f * (tr * wj0 - (c0 * wj0 + c3 * wj1 + c6 * wj2) + (p1 * tj2 - p2 * tj1))
        y[i + 1] += f * (tr * wj1 - (c1 * wj0 + c4 * wj1 + c7 * wj2) + (p2 * tj0 - p0 * tj2))
        y[i + 2] += f * (tr * wj2 - (c2 * wj0 + c5 * wj1 + c8 * wj2) + (p0 * tj1 - p1 * tj0))
        y[i + 3] += f * (tj0 - (q1 * wj2 - q2 * wj1))
        y[i + 4] += f * (tj1 - (q2 * wj0 - q0 * wj2))
        y[i + 5] += f * (tj2 - (q0 * wj1 - q1 * wj0))
        # its transpose (j, i) = f [[tr I - C, [q]x], [-[p]x, I]] times x_i
        y[j] += f * (tr * wi0 - (c0 * wi0 + c1 * wi1 + c2 * wi2) + (q1 * ti2 - q2 * ti1))
        y[j + 1] += f * (tr * wi1 - (c3 * wi0 + c4 * wi1 + c5 * wi2) + (q2 * ti0 - q0 * ti2))
        y[j + 2] += f * (tr * wi2 - (c6 * wi0 + c7 * wi1 + c8 * wi2) + (q0 * ti1 - q1 * ti0))
        y[j + 3] += f * (ti0 - (p1 * wi2 - p2 * wi1))
        y[j + 4] += f * (ti1 - (p2 * wi0 - p0 * wi2))
        y[j + 5] += f * (ti2 - (p0 * wi1 - p1 * wi0))


_pair_matvec = _pair_matvec_py if numba is None else numba.njit(cache=True, nogil=True, boundscheck=False, fastmath=FMA)(
    _pair_matvec_py)


class PairMatrix:
    """A symmetric matrix of 6 x 6 blocks on a :class:`BlockPattern` whose off-diagonal blocks are PriMO's
    Gauss-Newton coupling blocks, each kept as its 15 parameters instead of the 72 numbers of the block and
    its transpose.

    Pair ``q`` of the pattern, cells ``(i, j) = pattern.pairs[q]``, has the blocks

        B_ij = f [[tr(C) I - C^T, [p]x], [-[q]x, I]],    B_ji = B_ij^T,

    with ``Q[q] = (C row by row, p, q)`` ((15,): 3 x 3 ``C``, then the 3-vectors ``p`` and ``q``;
    ``[v]x`` is the cross-product matrix) and one ``f`` for all. A face's coupling has this form
    whatever the rotations (:func:`primo.assembly.gn_pairs`). Against the BSR data the matrix is a third
    of the bytes, written once per Newton step and read once per product for both blocks of a pair: on
    the cages whose matrix leaves the cache the product is that much less memory traffic.

    Parameters
    ----------
    pattern : BlockPattern
    D : (n, 6, 6) float64
        The diagonal blocks, in the pattern's cell order.
    Q : (p, 15) float64
        The pairs' parameters, in the pattern's pair order.
    f : float
        The pairs' common factor.

    Examples
    --------
    >>> P = BlockPattern(2, [[0, 1]])
    >>> A = PairMatrix(P, np.stack([4 * np.eye(6)] * 2), np.arange(15.0)[None] / 10, -1.0)
    >>> bool(np.allclose(A.matvec(np.ones(12)), P.bsr(A.bsr_data()) @ np.ones(12)))
    True
    """

    def __init__(self, pattern: BlockPattern, D: np.ndarray, Q: np.ndarray, f: float):
        self.pattern, self.D, self.Q, self.f = pattern, D, Q, float(f)
        if D.shape != (pattern.n, 6, 6) or Q.shape != (pattern.p, 15):
            raise ValueError(f"PairMatrix: D {D.shape} and Q {Q.shape} do not fit the pattern "
                             f"({pattern.n} cells, {pattern.p} pairs)")
        self._pi, self._pj = pattern.pair_ends

    def matvec(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``A x`` (6 n,); written into ``out`` if given."""
        if out is None:
            out = np.empty(6 * self.pattern.n)
        _pair_matvec(self.D, self.Q, self.f, self._pi, self._pj, np.ascontiguousarray(x, np.float64), out)
        return out

    def off_blocks(self) -> np.ndarray:
        """The blocks ``B_ij`` (p, 6, 6) of the pairs, in the pattern's pair order."""
        from .energy import skew

        p, Q, f = self.pattern.p, self.Q, self.f
        C = Q[:, :9].reshape(p, 3, 3)
        B = np.zeros((p, 6, 6))
        B[:, :3, :3] = np.trace(C, axis1=1, axis2=2)[:, None, None] * np.eye(3) - C.transpose(0, 2, 1)
        B[:, :3, 3:] = skew(Q[:, 9:12])
        B[:, 3:, :3] = -skew(Q[:, 12:15])
        B[:, 3:, 3:] = np.eye(3)
        return f * B

    def bsr_data(self) -> np.ndarray:
        """The same matrix as BSR block data of the pattern (nblocks, 6, 6)."""
        return self.pattern.fill_bsr(self.D, self.off_blocks())


def available_backends() -> list[str]:
    """Back-ends importable here, fastest first."""
    out = []
    try:
        mkl_library()
        out.append("pardiso")
    except ImportError:
        pass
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

    def cost_in_solves(self) -> float | None:
        """What the last factorisation cost in solves with it, estimated from the pattern alone (None:
        the back-end does not say)."""
        return None

    def factor_nonzeros(self) -> int | None:
        """Nonzeros of the last factorisation's factor (None: the back-end does not say)."""
        return None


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


MKL_MIN_VERSION = (2021, 0)  # Pardiso's LP64 C interface as called below, checked at load


@functools.lru_cache(maxsize=1)
def mkl_library() -> "MklPardiso":
    """The process's :class:`MklPardiso`, loaded on first use.

    The library is looked up once per process: ``$PYPARDISO_MKL_RT`` (pypardiso's own override),
    then ``libmkl_rt`` beside the interpreter (``sys.prefix/lib``, the user site), then the files
    of the installed ``mkl`` distribution, then :func:`ctypes.util.find_library`. pypardiso's
    constructor instead globs the whole ``sys.prefix`` tree when ``find_library`` fails, about
    half a second per solver.

    Raises
    ------
    ImportError
        No loadable ``mkl_rt``, or one older than :data:`MKL_MIN_VERSION`.
    """
    return MklPardiso(_find_mkl_rt())


def _find_mkl_rt() -> str:
    import ctypes.util
    import glob
    import os
    import site
    import sys

    env = os.environ.get("PYPARDISO_MKL_RT")
    if env:
        return env
    pats = ("libmkl_rt.so*", "libmkl_rt*.dylib", "mkl_rt*.dll")
    for base in (sys.prefix, site.USER_BASE or ""):
        for sub in ("lib", "Library/bin"):
            hits = sorted((p for pat in pats for p in glob.glob(os.path.join(base, sub, pat))), key=len)
            if hits:
                return hits[0]
    try:
        import importlib.metadata as md

        files = md.distribution("mkl").files or []
        hits = sorted((str(f.locate()) for f in files if "mkl_rt" in f.name), key=len)
        if hits:
            return hits[0]
    except Exception:  # no mkl distribution: try the system's search path
        pass
    found = ctypes.util.find_library("mkl_rt")
    if found:
        return found
    raise ImportError("Pardiso back-end: shared library mkl_rt not found (install the 'mkl' wheel, e.g. with "
                      "pypardiso, or set PYPARDISO_MKL_RT to its path)")


class MklPardiso:
    """The one place that talks to MKL Pardiso's C interface (``pardiso``, LP64: 32-bit integers).

    Parameters
    ----------
    path : str
        Path or name of ``libmkl_rt``.

    Attributes
    ----------
    version : tuple of int
        (major, minor, update) from ``MKL_Get_Version``.
    """

    def __init__(self, path: str):
        import ctypes as ct

        try:
            self.lib = ct.CDLL(path)
        except OSError as e:
            raise ImportError(f"Pardiso back-end: cannot load {path}: {e}") from None
        self.path, self.ct = path, ct

        class _Version(ct.Structure):
            _fields_ = [("major", ct.c_int), ("minor", ct.c_int), ("update", ct.c_int),
                        ("product_status", ct.c_char_p), ("build", ct.c_char_p), ("processor", ct.c_char_p),
                        ("platform", ct.c_char_p)]

        v = _Version()
        try:
            get_version, f = self.lib.MKL_Get_Version, self.lib.pardiso
        except AttributeError as e:
            raise ImportError(f"Pardiso back-end: {path} is not MKL's runtime library ({e})") from None
        get_version(ct.byref(v))
        self.version = (v.major, v.minor, v.update)
        if self.version[:2] < MKL_MIN_VERSION:
            raise ImportError(f"Pardiso back-end: {path} is MKL {self.version}, need at least {MKL_MIN_VERSION}")
        ip, vp = ct.POINTER(ct.c_int32), ct.c_void_p
        f.argtypes = [ct.POINTER(ct.c_int64), ip, ip, ip, ip, ip, vp, ip, ip, ip, ip, ip, ip, vp, vp, ip]
        f.restype = None
        self._f = f
        self.lib.MKL_Get_Max_Threads.restype = ct.c_int

    def max_threads(self) -> int:
        """MKL's current thread count (``threadpoolctl`` limits change it)."""
        return int(self.lib.MKL_Get_Max_Threads())

    def call(self, pt: np.ndarray, mtype: int, phase: int, a: np.ndarray, ia: np.ndarray, ja: np.ndarray,
             iparm: np.ndarray, b: np.ndarray, x: np.ndarray) -> None:
        """One ``pardiso`` call (maxfct = mnum = 1, no permutation, silent) on CSR arrays.

        ``pt`` (64,) int64 is the solver handle (zeros before the first call), ``iparm`` (64,) int32;
        ``b`` and ``x`` are Fortran-ordered (n,) or (n, nrhs) arrays of ``a``'s dtype.

        Raises
        ------
        numpy.linalg.LinAlgError
            Pardiso's error code is not 0 (e.g. -4: a zero or negative pivot in SPD mode).
        """
        ct = self.ct
        assert pt.dtype == np.int64 and pt.size == 64 and iparm.dtype == np.int32 and iparm.size == 64
        assert ia.dtype == np.int32 and ja.dtype == np.int32 and a.dtype == b.dtype == x.dtype
        i32 = lambda v: ct.byref(ct.c_int32(v))  # noqa: E731
        ip = ct.POINTER(ct.c_int32)
        err = ct.c_int32(0)
        nrhs = 1 if b.ndim == 1 else b.shape[1]
        self._f(pt.ctypes.data_as(ct.POINTER(ct.c_int64)), i32(1), i32(1), i32(mtype), i32(phase),
                i32(len(ia) - 1), a.ctypes.data, ia.ctypes.data_as(ip), ja.ctypes.data_as(ip), None, i32(nrhs),
                iparm.ctypes.data_as(ip), i32(0), b.ctypes.data, x.ctypes.data, ct.byref(err))
        if err.value != 0:
            raise np.linalg.LinAlgError(f"Pardiso phase {phase} failed with error {err.value}")


FACTOR_COST_SQRT = 2.3


class _Pardiso(Factorization):
    """MKL Pardiso, SPD (mtype 2) on the upper triangle, through :class:`MklPardiso`; symbolic analysis
    once per pattern. ``single=True`` factorises and solves in single precision (iparm[27] = 1)."""

    name = "pardiso"

    def __init__(self, pattern, single: bool = False):
        super().__init__(pattern)
        self.lib = mkl_library()
        self.pt = np.zeros(64, np.int64)
        self.iparm = np.zeros(64, np.int32)
        self.iparm[0] = 1    # use the values set here, not defaults
        self.iparm[1] = 2    # nested-dissection ordering (METIS); the other entries 0: MKL defaults
        self.iparm[11] = 0   # CSR input, no transpose
        self.iparm[27] = 1 if single else 0
        self.iparm[34] = 1   # zero-based indexing
        self.iparm[17] = -1  # report the factor's nonzeros (after the analysis) ...
        self.iparm[18] = -1  # ... and its Mflop (for cost_in_solves)
        self.dtype = np.float32 if single else np.float64
        self.ia = np.ascontiguousarray(pattern.up_indptr, dtype=np.int32)
        self.ja = np.ascontiguousarray(pattern.up_indices, dtype=np.int32)
        self.analysed = False

    def _call(self, phase, b):
        x = np.zeros_like(b)
        self.lib.call(self.pt, 2, phase, self.a, self.ia, self.ja, self.iparm, b, x)
        return x

    def factor(self, bsr_data):
        try:
            self._factor(bsr_data)
        except np.linalg.LinAlgError:
            if self.dtype != np.float32:
                raise
            # too ill-conditioned for single precision (e.g. stiff soft points): double from now on
            self._release()
            self.iparm[27], self.dtype = 0, np.float64
            self._factor(bsr_data)

    def _factor(self, bsr_data):
        p = self.pattern
        if not hasattr(self, "_gather"):
            self._gather = p.csr_from_bsr[p.upper]  # flat BSR position of every upper-triangle CSR entry
        self.a = np.ascontiguousarray(bsr_data.reshape(-1)[self._gather], dtype=self.dtype)
        dummy = np.zeros(p.shape[0], self.dtype)
        import threading

        if self.analysed and (self.lib.max_threads(), threading.get_ident()) != self.threads:
            # a numeric factorisation with another thread count, or from another thread, than the
            # analysis crashed MKL 2026 (rest factor built outside a frame's thread limit or in the
            # main thread, refreshed inside the limit or in a worker thread): analyse again
            self._release()
        if not self.analysed:
            self.threads = (self.lib.max_threads(), threading.get_ident())
            self._call(11, dummy)
            self.analysed = True
        self._call(22, dummy)

    def _release(self):
        if self.analysed:
            self._call(-1, np.zeros(self.pattern.shape[0], self.dtype))
        self.pt[:] = 0
        self.analysed = False

    def factor_nonzeros(self):
        return int(self.iparm[17]) if self.iparm[17] > 0 else None

    def cost_in_solves(self):
        # factorisation time / solve time = FACTOR_COST_SQRT * sqrt(factor flops / solve flops): measured
        # with Pardiso in single precision, one thread, on the Armadillo's cages from 646 to 19,205 cells
        # (the ratio 14 to 40, the model within 15 %): the factorisation runs at BLAS-3 speed, the solve at
        # memory speed, so the time ratio grows like the square root of the flop ratio
        nnz_l, mflop = self.factor_nonzeros(), int(self.iparm[18])
        if nnz_l is None or mflop <= 0:
            return None
        solve_flops = 4.0 * nnz_l + 2.0 * 36 * self.pattern.nblocks
        return FACTOR_COST_SQRT * float(np.sqrt(mflop * 1e6 / solve_flops))

    def solve(self, rhs):
        b = np.asfortranarray(rhs, dtype=self.dtype)
        return np.ascontiguousarray(self._call(33, b), dtype=np.float64)

    def __del__(self):
        try:
            self._release()
        except Exception:
            pass


_CLASSES = {"pardiso": _Pardiso, "cholmod": _Cholmod, "cholespy": _Cholespy, "splu": _Splu}


def make_factorization(pattern: BlockPattern, backend: str = "auto", single: bool = False) -> Factorization:
    """A :class:`Factorization` for ``pattern``.

    Parameters
    ----------
    pattern : BlockPattern
    backend : {"auto", "pardiso", "cholmod", "cholespy", "splu"}
        ``"auto"`` takes the first of :func:`available_backends`.
    single : bool
        Factorise and solve in single precision where the back-end can (Pardiso; the others ignore
        it): about 1.5 times faster, relative residuals near 1e-4, for preconditioners.
    """
    avail = available_backends()
    if backend == "auto":
        backend = avail[0]
    if backend not in _CLASSES:
        raise ValueError(f"backend: expected 'auto' or one of {BACKENDS}, got {backend!r}")
    if backend not in avail:
        raise ValueError(f"backend: {backend!r} is not installed here (available: {avail})")
    return _Pardiso(pattern, single=single) if backend == "pardiso" else _CLASSES[backend](pattern)
