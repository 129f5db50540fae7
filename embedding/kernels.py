"""Gaussian kernel, linear polynomial block, the augmented RBF system and its guarded LU factorisation."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.spatial.distance import cdist

#: Estimated 1-norm condition number above which an RBF system is refused.
#: Double precision leaves about 16 digits; at 1e12 the coefficients keep ~4,
#: which is what the interpolation tests (1e-9 relative) still need.
COND_MAX = 1e12


def squared_distances(X: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances, (p, n) for X (p, 3) and C (n, 3)."""
    return cdist(X, C, "sqeuclidean")


def gaussian_block(X: np.ndarray, C: np.ndarray, sigma: float) -> np.ndarray:
    """``exp(-|x - c|^2 / sigma^2)`` for X (p, 3) and C (n, 3), (p, n), for large evaluation blocks.

    Expands ``|x|^2 + |c|^2 - 2 x.c`` so that the distances come from one matmul
    (several times faster than ``cdist`` on a few thousand points), and works in
    place. Rounding in the expansion is ~1e-16 |x|^2; the interpolation
    conditions use :func:`squared_distances`, and an error here multiplies
    coefficients that sum to zero against any affine motion, so affine
    precision is untouched.
    """
    K = X @ C.T
    K *= 2.0
    K -= np.einsum("ij,ij->i", X, X)[:, None]
    K -= np.einsum("ij,ij->i", C, C)[None, :]
    K *= 1.0 / (sigma * sigma)
    np.clip(K, EXP_FLOOR, 0.0, out=K)
    return np.exp(K, out=K)


#: Smallest exponent fed to ``exp``: below about -708 the result underflows to a
#: subnormal or zero, and numpy's vectorised ``exp`` then falls back to a path
#: ~18x slower (measured: 0.65 ms instead of 0.035 ms for 54,000 values). Clamping
#: changes a kernel value by less than exp(-700) ~ 1e-304.
EXP_FLOOR = -700.0


def vertex_values(Xc: np.ndarray, Cc: np.ndarray, sigma: float, scale: float) -> np.ndarray:
    """``[Phi(X, C)  P(X)]``, (p, n + 4): Gaussian and linear-polynomial values at points, in one array.

    ``Xc`` and ``Cc`` are already shifted by the polynomial frame's shift (``X - shift``,
    ``C - shift``); ``scale`` is the frame's scale, so the last four columns are
    ``[1, Xc / scale]`` as :meth:`PolyFrame.P` gives them. Row ``i`` times an
    interpolant's coefficients ``[a; c]`` is its value at ``X[i]``.

    The exponent ``-|x - c|^2 / sigma^2`` comes from one matmul of augmented
    coordinates, ``[x, 1, |x|^2] . [2c, -|c|^2, -1] / sigma^2`` (the expansion
    of :func:`gaussian_block`, same rounding), clamped to ``[EXP_FLOOR, 0]``.
    The matmul writes the whole (p, n + 4) array with zeros in the last four
    columns, so one ``exp`` over contiguous memory gives the kernel values and
    the constant column at once (three times faster than ``exp`` on a strided
    slice plus a copy; freshly allocated memory is touched once).
    """
    p, n = Xc.shape[0], Cc.shape[0]
    inv = 1.0 / (sigma * sigma)
    XA = np.empty((p, 5))
    XA[:, :3] = Xc
    XA[:, 3] = 1.0
    np.einsum("ij,ij->i", Xc, Xc, out=XA[:, 4])
    CA = np.zeros((n + 4, 5))
    np.multiply(Cc, 2.0 * inv, out=CA[:n, :3])
    np.einsum("ij,ij->i", Cc, Cc, out=CA[:n, 3])
    CA[:n, 3] *= -inv
    CA[:n, 4] = -inv
    K = XA @ CA.T  # (p, n + 4); the polynomial columns are 0 here
    np.clip(K, EXP_FLOOR, 0.0, out=K)
    np.exp(K, out=K)  # ... and exp(0) = 1: the constant column
    np.multiply(Xc, 1.0 / scale, out=K[:, n + 1 :])
    return K


def gaussian(R2: np.ndarray, sigma: float) -> np.ndarray:
    """``exp(-r^2 / sigma^2)`` of squared distances ``R2`` (any shape); exponents below :data:`EXP_FLOOR` are clamped."""
    E = R2 * (-1.0 / (sigma * sigma))
    np.maximum(E, EXP_FLOOR, out=E)
    return np.exp(E, out=E)


@dataclass(frozen=True)
class PolyFrame:
    """Shift and scale of the coordinates fed to the linear polynomial.

    The polynomial space is the same for any shift and scale, so the
    interpolant does not change; the system's condition number does: raw
    coordinates of size 100 next to kernel values of size 1 inflate it by the
    square of that ratio.
    """

    shift: np.ndarray
    scale: float

    @classmethod
    def of(cls, C: np.ndarray) -> "PolyFrame":
        shift = C.mean(axis=0)
        scale = float(np.abs(C - shift).max()) or 1.0
        return cls(shift, scale)

    def P(self, X: np.ndarray) -> np.ndarray:
        """``[1, (X - shift) / scale]``, (p, 4)."""
        return np.column_stack([np.ones(X.shape[0]), (X - self.shift) / self.scale])


def augmented_system(K: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``[[K, P], [P^T, 0]]``, the (n + 4)-square interpolation system with side conditions ``P^T a = 0``."""
    n, q = P.shape
    A = np.zeros((n + q, n + q))
    A[:n, :n] = K
    A[:n, n:] = P
    A[n:, :n] = P.T
    return A


@dataclass(frozen=True)
class Factored:
    """LU factors of an augmented RBF system with its estimated condition number."""

    lu: np.ndarray
    piv: np.ndarray
    cond: float
    n: int

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        x, _ = sla.lapack.dgetrs(self.lu, self.piv, rhs)  # lu_solve without its checks and wrapping
        return x

    def inverse_columns(self) -> np.ndarray:
        """``inv(A)[:, :n]``, (n + 4, n): maps centre values to kernel and polynomial coefficients."""
        x, _ = sla.lapack.dgetrs(self.lu, self.piv, np.eye(self.lu.shape[0], self.n, order="F"), overwrite_b=1)
        return x


_getrf = sla.lapack.dgetrf


def condition_estimate(lu: np.ndarray, piv: np.ndarray, anorm: float) -> float:
    """1-norm condition number of a matrix from its LU factors (LAPACK ``gecon``, O(n^2))."""
    rcond, info = sla.lapack.dgecon(lu, anorm, norm="1")
    if info != 0 or not np.isfinite(rcond) or rcond <= 0.0:
        return float("inf")
    return float(1.0 / rcond)


def factor_system(
    A: np.ndarray, n: int, *, cond_max: float = COND_MAX, label: str = "RBF system", overwrite: bool = False
) -> Factored:
    """LU-factor an augmented system, refusing one too ill-conditioned to trust.

    Parameters
    ----------
    A : (n + 4, n + 4) float array
    n : int
        Number of centres (kernel block size).
    cond_max : float
        Largest accepted estimated condition number.
    label : str
        Names the system (domain, sigma) in the error message.
    overwrite : bool
        Let the factorisation reuse ``A``'s memory (``A`` is then destroyed).

    Raises
    ------
    ValueError
        When the estimated 1-norm condition number exceeds ``cond_max``.
    """
    anorm = float(np.abs(A).sum(axis=0).max())
    # LAPACK getrf directly: lu_factor's checks and wrapping cost about as much as the
    # factorisation itself at n ~ 60. A singular factor (info > 0) has rcond 0 below.
    lu, piv, info = _getrf(A, overwrite_a=overwrite)
    cond = float("inf") if info != 0 else condition_estimate(lu, piv, anorm)
    if not cond <= cond_max:
        raise ValueError(
            f"{label} is too ill-conditioned to trust: estimated condition number {cond:.3g} > {cond_max:.3g}; "
            f"use a smaller sigma factor or fewer, better spread centres"
        )
    return Factored(lu, piv, cond, n)
