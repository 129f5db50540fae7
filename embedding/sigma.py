"""Width of the Gaussian: the rules, and a leave-one-out choice (Rippa's closed form, nlopt).

The rules
---------
``"spacing"`` (the default): ``sigma = factor * h``, ``h`` the mean
nearest-neighbour distance between the domain's centres (computed per domain,
so a densely sampled hand and a sparsely sampled torso each get their own
width); the factor is :data:`SIGMA_FACTOR` unless given. The mean
nearest-neighbour distance is the spacing the Poisson-disk sampler controls,
and ALGLIB's guide asks for a radius "several times larger than the average
distance between points".

``"paper"``: ``sigma`` = the mean distance between all pairs of the domain's
centres, the paper's words ("sigma is average distance between RBF centers")
taken literally. It grows with the domain's extent rather than its sampling
density, so it is several times wider than the spacing rule and its systems are
worse conditioned; the factor does not apply.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ._validate import as_points
from .kernels import COND_MAX, PolyFrame, augmented_system, factor_system, gaussian, squared_distances

#: The one default multiple of the mean nearest-neighbour spacing (library, scenes and
#: reproductions all take it from here). With Poisson-disk centres, 2 puts the six or
#: so nearest neighbours at kernel values of about 0.78 (several centres within sigma
#: of every point, as ALGLIB asks) while keeping the estimated condition number of a
#: domain system near 1e3-1e5 (one RBF over 350 centres: ~1e6), six or more orders
#: below :data:`~embedding.kernels.COND_MAX`; factor 3 costs about two more orders.
SIGMA_FACTOR = 2.0

#: The default factor of the geodesic baseline (:func:`embedding.baselines.geodesic_rbf_precompute`).
#: A Gaussian of geodesic distance is not positive definite: as sigma widens its
#: interpolant oscillates between centres. On the hand of Figure 2 (300 centres, one
#: finger bent) factor 2 let the still fingers move by 7-10 % of the model's size and
#: creased the knuckle, factor 1 by 1.4 %; the Euclidean Gaussians do not have this problem.
GEODESIC_SIGMA_FACTOR = 1.0

#: Named sigma rules (see the module docstring); ``"loo"`` (leave-one-out) is chosen per domain by data.
SIGMA_RULES = ("spacing", "paper")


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


def mean_pairwise_from_sq_distances(D2: np.ndarray) -> float:
    """Mean distance over all pairs of distinct centres, from their squared distances (n, n)."""
    n = D2.shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 centres for a mean distance, got {n}")
    h = float(np.sqrt(np.maximum(D2, 0.0)).sum() / (n * (n - 1)))
    if not h > 0:
        raise ValueError("centres coincide: their mean pairwise distance is 0")
    return h


def _check_factor(factor: float) -> None:
    if not (np.isfinite(factor) and factor > 0):
        raise ValueError(f"sigma factor must be a positive number, got {factor}")


def sigma_from_sq_distances(D2: np.ndarray, rule: str = "spacing", factor: float = SIGMA_FACTOR) -> float:
    """The Gaussian width of one set of centres by a named rule, from their squared distances (n, n).

    Parameters
    ----------
    D2 : (n, n) float array
        Squared distances between the centres (Euclidean, or geodesic squared).
    rule : {"spacing", "paper"}
    factor : float
        Multiple of the spacing (``"spacing"`` only).

    Returns
    -------
    float
    """
    if rule == "spacing":
        _check_factor(factor)
        return float(factor) * spacing_from_sq_distances(D2)
    if rule == "paper":
        return mean_pairwise_from_sq_distances(D2)
    raise ValueError(f"sigma rule must be one of {SIGMA_RULES}, got {rule!r}")


def describe_rule(rule: str, factor: float = SIGMA_FACTOR, over: str = "the domain's centres") -> str:
    """One line naming a sigma rule, for reports."""
    if rule == "paper":
        return f"sigma = mean pairwise distance between {over} (the paper's rule)"
    return f"sigma = {factor:g} x mean nearest-neighbour distance between {over}"


def sigma_rule(C: np.ndarray, factor: float = SIGMA_FACTOR, rule: str = "spacing") -> float:
    """The Gaussian width of a set of centres: ``factor * mean_nn_distance(C)``, or the paper's rule."""
    if rule == "spacing":
        _check_factor(factor)
        return float(factor) * mean_nn_distance(C)
    C = as_points(C, "C")
    return sigma_from_sq_distances(squared_distances(C, C), rule, factor)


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
    import nlopt  # optional: only the leave-one-out choice of sigma uses it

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
