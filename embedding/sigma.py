"""Width of the Gaussian: the default rule and a leave-one-out choice (Rippa's closed form, nlopt).

The rule
--------
``sigma = factor * h``, ``h`` the mean nearest-neighbour distance between the
domain's centres (computed per domain, so a densely sampled hand and a sparsely
sampled torso each get their own width). The paper takes "the average distance
between RBF centres" after ALGLIB, whose guide asks for a radius several times
the average spacing; the mean nearest-neighbour distance is the spacing the
Poisson-disk sampler controls. The default factor is :data:`SIGMA_FACTOR`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ._validate import as_points
from .kernels import COND_MAX, PolyFrame, augmented_system, factor_system, gaussian, squared_distances

#: Default multiple of the mean nearest-neighbour spacing. With Poisson-disk
#: centres, 2 puts the six or so nearest neighbours at kernel values of about
#: 0.78 (several centres within sigma of every point, as ALGLIB asks) while
#: keeping the estimated condition number of a domain system near 1e3-1e5 (one RBF
#: over 350 centres: ~1e6), six or more orders below :data:`~embedding.kernels.COND_MAX`;
#: factor 3 costs about two more orders.
SIGMA_FACTOR = 2.0


def mean_nn_distance(C: np.ndarray) -> float:
    """Mean distance from each centre to its nearest other centre.

    Parameters
    ----------
    C : (n, 3) float array, n >= 2

    Returns
    -------
    float
    """
    C = as_points(C, "C")
    if C.shape[0] < 2:
        raise ValueError(f"need at least 2 centres for a spacing, got {C.shape[0]}")
    d, _ = cKDTree(C).query(C, k=2)
    h = float(d[:, 1].mean())
    if not h > 0:
        raise ValueError("centres coincide: their mean nearest-neighbour distance is 0")
    return h


def spacing_from_sq_distances(D2: np.ndarray) -> float:
    """The mean nearest-neighbour distance (:func:`mean_nn_distance`) from the centres' squared distances (n, n).

    Used when the centres' distance matrix is computed anyway (the RBF system
    needs it): a row minimum off the diagonal is cheaper than a k-d tree.
    """
    n = D2.shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 centres for a spacing, got {n}")
    R = D2.copy()
    R.flat[:: n + 1] = np.inf
    h = float(np.sqrt(R.min(axis=1)).mean())
    if not h > 0:
        raise ValueError("centres coincide: their mean nearest-neighbour distance is 0")
    return h


def sigma_rule(C: np.ndarray, factor: float = SIGMA_FACTOR) -> float:
    """``factor * mean_nn_distance(C)``, the default Gaussian width of a set of centres."""
    if not (np.isfinite(factor) and factor > 0):
        raise ValueError(f"sigma factor must be a positive number, got {factor}")
    return float(factor) * mean_nn_distance(C)


def loo_errors_kernel(K: np.ndarray, P: np.ndarray, Y: np.ndarray, *, cond_max: float = COND_MAX, label: str = "RBF system") -> np.ndarray:
    """Leave-one-out residuals of the interpolant with kernel matrix ``K`` and polynomial block ``P``.

    Rippa's closed form ``e_k = c_k / (A^{-1})_kk``, with ``A`` the augmented
    (n + q)-square system and ``c`` its kernel coefficients for data ``Y``,
    holds for the polynomial-augmented system as well: removing centre k is the
    same as adding to row k an unknown that makes ``c_k = 0``.

    Parameters
    ----------
    K : (n, n) float array
    P : (n, q) float array
    Y : (n, k) float array

    Returns
    -------
    (n, k) float array
        ``Y[i] - s_i(C[i])``, where ``s_i`` interpolates all centres but ``i``.
    """
    n = K.shape[0]
    A = augmented_system(K, P)
    fac = factor_system(A, n, cond_max=cond_max, label=label)
    inv = fac.solve(np.eye(A.shape[0]))
    rhs = np.zeros((A.shape[0], Y.shape[1]))
    rhs[:n] = Y
    coef = inv @ rhs
    return coef[:n] / np.diag(inv)[:n, None]


def loo_errors(C: np.ndarray, Y: np.ndarray, sigma: float, *, cond_max: float = COND_MAX) -> np.ndarray:
    """Leave-one-out residuals of the Gaussian + linear interpolant of ``Y`` at centres ``C``.

    Parameters
    ----------
    C : (n, 3) float array
    Y : (n, k) float array
    sigma : float

    Returns
    -------
    (n, k) float array
    """
    C = as_points(C, "C")
    Y = np.asarray(Y, dtype=float).reshape(C.shape[0], -1)
    K = gaussian(squared_distances(C, C), sigma)
    return loo_errors_kernel(K, PolyFrame.of(C).P(C), Y, cond_max=cond_max, label=f"RBF system (sigma={sigma:.4g})")


@dataclass(frozen=True)
class LooSigma:
    """Result of :func:`loo_sigma`.

    Attributes
    ----------
    sigma : float
        Width chosen.
    factor : float
        ``sigma`` over the mean nearest-neighbour spacing.
    rms_error : float
        Root-mean-square leave-one-out error at ``sigma``.
    evaluations : int
        Objective evaluations nlopt made.
    """

    sigma: float
    factor: float
    rms_error: float
    evaluations: int


def loo_sigma(
    C: np.ndarray,
    Y: np.ndarray,
    *,
    factor_bounds: tuple[float, float] = (0.25, 8.0),
    factor0: float = SIGMA_FACTOR,
    algorithm: str = "LN_BOBYQA",
    cond_max: float = COND_MAX,
    xtol_rel: float = 1e-3,
    maxeval: int = 60,
) -> LooSigma:
    """Choose sigma minimising the leave-one-out error of interpolating ``Y`` at ``C``.

    Optimises ``log sigma`` with nlopt within ``factor_bounds`` times the mean
    nearest-neighbour spacing; widths whose system exceeds ``cond_max`` are
    penalised so that the optimiser stays on the trustworthy side.

    Parameters
    ----------
    C : (n, 3) float array
    Y : (n, k) float array
        Sample data (e.g. a representative displacement field, or the surface normals at ``C``).
    factor_bounds : (float, float)
    factor0 : float
        Starting factor.
    algorithm : str
        nlopt derivative-free algorithm name (``LN_BOBYQA``, ``LN_COBYLA``, ...).

    Returns
    -------
    LooSigma
    """
    import nlopt

    C = as_points(C, "C")
    Y = np.asarray(Y, dtype=float).reshape(C.shape[0], -1)
    if not np.isfinite(Y).all():
        raise ValueError("Y contains NaN or infinite values")
    lo, hi = factor_bounds
    if not (0 < lo < hi):
        raise ValueError(f"factor_bounds must satisfy 0 < low < high, got {factor_bounds}")
    if not hasattr(nlopt, algorithm):
        raise ValueError(f"unknown nlopt algorithm {algorithm!r}")
    h = mean_nn_distance(C)
    R2 = squared_distances(C, C)
    P = PolyFrame.of(C).P(C)
    count = [0]
    scale = float(np.mean(Y**2)) or 1.0

    def objective(x, grad):
        count[0] += 1
        sigma = float(np.exp(x[0]))
        try:
            e = loo_errors_kernel(gaussian(R2, sigma), P, Y, cond_max=cond_max)
        except ValueError:
            # grows with sigma beyond the trusted range, so the optimiser turns back
            return 1e6 * (1.0 + x[0] - np.log(lo * h))
        return float(np.mean(e**2)) / scale

    x0 = np.log(np.clip(factor0, lo, hi) * h)
    opt = nlopt.opt(getattr(nlopt, algorithm), 1)
    opt.set_min_objective(objective)
    opt.set_lower_bounds([np.log(lo * h)])
    opt.set_upper_bounds([np.log(hi * h)])
    opt.set_xtol_rel(xtol_rel)
    opt.set_maxeval(maxeval)
    opt.set_initial_step([0.3])
    x = opt.optimize([x0])
    f = opt.last_optimum_value()
    if f >= 1e6:
        raise ValueError(f"no sigma in {factor_bounds} x spacing gives a system with condition number <= {cond_max:.3g}")
    sigma = float(np.exp(x[0]))
    return LooSigma(sigma=sigma, factor=sigma / h, rms_error=float(np.sqrt(f * scale)), evaluations=count[0])
