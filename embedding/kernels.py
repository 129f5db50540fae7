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
    np.minimum(K, 0.0, out=K)
    K *= 1.0 / (sigma * sigma)
    return np.exp(K, out=K)


def gaussian(R2: np.ndarray, sigma: float) -> np.ndarray:
    """``exp(-r^2 / sigma^2)`` of squared distances ``R2`` (any shape)."""
    return np.exp(R2 * (-1.0 / (sigma * sigma)))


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
        return sla.lu_solve((self.lu, self.piv), rhs, check_finite=False)

    def inverse_columns(self) -> np.ndarray:
        """``inv(A)[:, :n]``, (n + 4, n): maps centre values to kernel and polynomial coefficients."""
        rhs = np.zeros((self.lu.shape[0], self.n))
        rhs[np.arange(self.n), np.arange(self.n)] = 1.0
        return self.solve(rhs)


def condition_estimate(lu: np.ndarray, piv: np.ndarray, anorm: float) -> float:
    """1-norm condition number of a matrix from its LU factors (LAPACK ``gecon``, O(n^2))."""
    rcond, info = sla.lapack.dgecon(lu, anorm, norm="1")
    if info != 0 or not np.isfinite(rcond) or rcond <= 0.0:
        return float("inf")
    return float(1.0 / rcond)


def factor_system(A: np.ndarray, n: int, *, cond_max: float = COND_MAX, label: str = "RBF system") -> Factored:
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

    Raises
    ------
    ValueError
        When the estimated 1-norm condition number exceeds ``cond_max``.
    """
    anorm = float(np.abs(A).sum(axis=0).max())
    with np.errstate(all="ignore"):
        lu, piv = sla.lu_factor(A, check_finite=False)
    cond = condition_estimate(lu, piv, anorm)
    if not cond <= cond_max:
        raise ValueError(
            f"{label} is too ill-conditioned to trust: estimated condition number {cond:.3g} > {cond_max:.3g}; "
            f"use a smaller sigma factor or fewer, better spread centres"
        )
    return Factored(lu, piv, cond, n)
