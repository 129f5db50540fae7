"""Volumetric PriMO: the rigid motions of free cells that minimise the coupling energy.

Build a :class:`PrimoSolver` once per set of constrained cells (the sparsity
pattern, the index maps and the factorised rest-state Gauss-Newton matrix are
kept), then call :meth:`PrimoSolver.solve` every frame with that frame's handle
motions and soft targets, warm-started from the previous result.

Linear steps (``linear``):

- ``"pcg"`` (default): conjugate gradients on the current Gauss-Newton matrix,
  preconditioned by the rest-state matrix ``H0`` factorised once and rotated
  into every cell's current frame, ``P^-1 = D H0^-1 D^T`` with
  ``D = blockdiag(R_i, R_i)``. The GN matrix depends on the state only through
  the rotated lever arms, so ``D H0 D^T`` is exact where neighbouring cells
  share a rotation and close elsewhere. With ``precond="refresh"`` (default) the
  factor is renewed at the current state once the CG steps it costs exceed a
  factorisation's worth (:meth:`PrimoSolver._pcg`), and it is factorised in single
  precision where the back-end can.
  On cages of :data:`TWO_LEVEL_MIN_CELLS` free cells or more the default is instead the two-grid
  cycle of :mod:`primo.multigrid` (block Jacobi on the current matrix, a coarse correction over rigid
  2 x 2 x 2 aggregates), whose cost per CG step grows linearly with the cage.
- ``"direct"``: assemble and factorise the Gauss-Newton matrix every iteration
  (the symbolic analysis is kept where the back-end allows it).
- ``"frozen"``: the preconditioner alone as the step (no CG, no assembly);
  cheap iterations but linear convergence, kept for comparison.

Matrix (``hessian``): ``"newton"`` (default) is the exact Hessian in the chart
``R_i -> exp([w_i]_x) R_i``, the Gauss-Newton matrix plus the geometric stiffness
(:meth:`primo.energy.CouplingEnergy.value_and_gradient` with ``geometric=True``),
which gives Newton's quadratic convergence where Gauss-Newton's is linear (large
rotations leave large residuals); ``"gn"`` is plain Gauss-Newton. The exact
Hessian can be indefinite near a saddle (a deformation about to snap to a lower
branch): PCG then returns the negative-curvature direction it met (Newton-CG),
the direct path shifts the matrix until it factorises (Levenberg-Marquardt).
PCG's tolerance is a forcing term ``min(cg_tol, (|g| / |g0|)^FORCING_EXPONENT)``, and it takes at most
``cg_maxiter`` (:data:`NEWTON_CG_STEPS`) steps a Newton step.

Stopping. A frame counts as converged only on a first-order criterion (:data:`STOP_REASONS`):
the Newton decrement, ``lambda^2 = g^T H^-1 g`` of the step just computed, says that the quadratic
model's decrease still to come, ``lambda^2 / 2``, is below ``rel_tol`` times the energy along a direction
of positive curvature (a direct solve gives ``lambda^2 = -g . d`` exactly; for a CG iterate ``x`` with
residual ``r``, ``lambda^2 = b . x + r^T H^-1 r`` exactly, estimated as ``b . x + r . z`` with ``z`` the
preconditioned residual, and CG stops as soon as that estimate meets the target); or the scaled gradient's
largest entry is below ``grad_tol``; or the energy is (numerically) zero. A small relative decrease
alone ends nothing: a solve crawling down a long valley with tiny steps (the energy far above its
minimum) runs on to ``max_iter`` and says ``"max_iter"``. An optional saddle probe (``probe=True``,
off by default) first runs a
few warm-started LOBPCG steps for the exact Hessian's softest mode (tracked from
frame to frame) and steps along it when its curvature is negative or the energy
left along it exceeds the tolerance. It earns its place where a solve starts on a
symmetric saddle: a bar pushed together from the exactly straight state has no
bending component in its gradient, CG's Krylov space never meets the buckling mode,
and Newton-CG stops at the saddle (energy 0.0083 against the buckled 0.0041,
``tests/test_solver.py``); the probe finds it. It stays off by default: on the
Armadillo arm raise at 40 cells/axis it never fired, at about 30 % more time per
frame (the frames there that stopped short of the reference ended at points with a
positive definite Hessian, which no local test questions).

Every accepted step passes a backtracking (Armijo) line search, so the energy
never increases. A step that moved only a few cells (``local_newton``, :mod:`primo.cluster`) is
followed by Newton on those cells and their neighbours alone, the rest held: a few loosely held cells
turning a long way then cost small dense solves instead of whole-cage iterations.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .cage import Cage
from .constraints import check_cells, check_rotations, check_vectors
from .energy import CouplingEnergy, _numba_available, rodrigues, skew
from .linalg import BlockPattern, PairMatrix, make_factorization

# Defaults of one frame's solve, shared with the scene keys ``[cage] tolerance`` and ``max_iterations``
# (primo.scene reads them from here), so that a scene and a library call stop at the same point.
# A decrement of 1e-6 of the energy is far below what a picture or a mesh shows (the surface moves by
# about sqrt(1e-6) of the typical gap between cells) and one Newton step short of machine precision.
DEFAULT_REL_TOL = 1e-6
# Newton needs 2-6 iterations a frame when warm-started; 50 leaves room for a snap, and a frame that
# needs more is reported as not converged rather than hidden behind a longer loop.
DEFAULT_MAX_ITER = 50
# The scaled gradient (rotation part dimensionless, translation part times h) of a dimensionless energy:
# 1e-10 is a few hundred times the rounding noise of the gradient of an O(1) energy.
DEFAULT_GRAD_TOL = 1e-10
# Energies below this are the rounding of an exactly rigid solution (cells' gaps of 1e-12 cell sizes).
DEFAULT_ZERO_TOL = 1e-24
# Inexact Newton forcing term: CG's relative residual at most cg_tol, and at most (|g| / |g0|)^FORCING_EXPONENT
# with g0 the frame's first gradient (0.5: superlinear convergence; 1 would be quadratic at more CG steps).
FORCING_EXPONENT = 0.5
# CG also stops once the decrement left after its iterate, r^T H^-1 r (estimated by r.z; the next Newton
# iterate's decrement if the quadratic model held), is below this fraction of the stopping test's target:
# further steps would buy a decrement the next iteration's test does not need. It only ends the last
# Newton step early; the test itself is unchanged. On the elephant's 457 frames, the factor preconditioning
# them all: CG steps 14.4 -> 13.6 a frame, Newton iterations unchanged (4.9). Not with the two-level cycle, whose r.z can be far below
# r^T H^-1 r: the arm raise at 40 cells then ended a frame 1.1e-4 above its 1e-12 reference (7e-5 without).
NEXT_DECREMENT_FRACTION = 0.1
# CG steps at most in a Newton step of a solve (``cg_maxiter``'s default). Where CG needs more, it is
# mostly crossing a stretch where the exact Hessian is indefinite (it meets negative curvature after tens of
# steps) or following a stale preconditioner: its iterate after six steps is already a descent direction, and
# the next Newton step linearises again at a better point. Frame-interleaved against a cap of 50 (two
# solvers or pipelines in one process, frame by frame): the elephant's p95 7-11 % lower and its mean 2-3 %,
# the same Newton iterations; the arm raise at 40 and 60 cells a side 189 and 276 CG steps instead of 214 and
# 312, its p90 lower, its median within 3.5 % either way. A cap of 4 costs Newton iterations, 8 and 10 gain
# less (results/primo_bench/elephant.md). A truncated step never ends a solve: the stopping test needs CG
# to have met its tolerance.
NEWTON_CG_STEPS = 6
# CG steps at most in the solves that are not Newton steps of a solve: the certificate of
# :meth:`PrimoSolver.first_order_test` and the projected step beside a negative-curvature one.
FULL_SOLVE_CG_STEPS = 50
# Armijo's sufficient-decrease constant and the backtracking cap (halvings) of the line search.
ARMIJO_C = 1e-4
LINE_SEARCH_TRIALS = 30
# CG relative residual at which an L-BFGS end point's Newton decrement is measured: tight, since it is
# the certificate, and paid once per solve.
CERTIFICATE_CG_TOL = 1e-6
# Line search along negative curvature: the full step is only a guess, so it is doubled while the energy
# falls, at most this many times (a factor 64).
NEG_CURVATURE_DOUBLINGS = 6
# CG meets negative (or no) curvature when p^T A p <= CG_CURVATURE_TOL * r^T z; its step along p then assumes
# a curvature of at least NEG_CURVATURE_FLOOR * r^T z (the step's length where a curvature of that size would
# put the model's minimum: no infinite step).
CG_CURVATURE_TOL = 1e-12
NEG_CURVATURE_FLOOR = 1e-2
# Levenberg-Marquardt shift of the direct path where the exact Hessian does not factorise: first
# LM_SHIFT_START times the mean diagonal entry (or LM_SHIFT_MEMORY times the last shift that worked in this
# solve, if larger), then times LM_SHIFT_GROWTH, at most LM_SHIFT_TRIALS times (to 1e8 of the diagonal).
LM_SHIFT_START = 1e-4
LM_SHIFT_MEMORY = 0.1
LM_SHIFT_GROWTH = 10.0
LM_SHIFT_TRIALS = 12
# Saddle probe (probe=True): LOBPCG's tolerance on the softest mode, the curvature below which (relative to the
# mean scaled diagonal) it counts as negative, the decrease the first trial step along a negative mode aims
# at (relative to E), and the doubling/halving trials of that step.
PROBE_LOBPCG_TOL = 1e-3
PROBE_NEG_CURVATURE = 1e-6
PROBE_STEP_DECREASE = 1e-3
PROBE_STEP_TRIALS = 16
# Relative ridge (times the mean diagonal entry) added to a factorised preconditioner: keeps a matrix that
# only a few soft points pin (or a semidefinite refreshed one) definite, far below any entry that matters.
RIDGE = 1e-10

#: PCG preconditioners (``precond``): the two-grid cycle over the voxel hierarchy (:mod:`primo.multigrid`;
#: its smoother follows every Newton step, its coarse factor is refreshed when stale), the rotated factor
#: refactorised when stale, or the rotated rest factor.
PRECONDITIONERS = ("auto", "twolevel", "refresh", "rest")
#: ``precond="auto"``: the two-level cycle from this many free cells on, the refreshed factor below. On the
#: Armadillo arm raise (one thread, the two alternated three times in one session, load 0.6-0.75): at 3,529
#: cells (3,000 free) the two are even (median 13.3-15.6 against 14.3-17.9 ms a frame, mean 13.6-16.6
#: against 14.2-19.0); at 6,396 (5,650 free) the two-level cycle is ahead (median 28.7-29.6 against
#: 29.7-37.5, mean 34.6-36.2 against 45.2-57.2), and further ahead on larger cages. The fine factor's
#: solve is what costs there: 7 ms at 6,396 cells inside a frame against 1.8 at 3,529, its fill growing
#: faster than the cycle's matrix-vector products.
TWO_LEVEL_MIN_CELLS = 4000
#: ``precond="auto"`` from this many free cells on (below :data:`TWO_LEVEL_MIN_CELLS`): the refreshed factor,
#: switched for good to the two-level cycle once it has been refactorised :data:`TWO_LEVEL_AFTER_REFRESHES`
#: times and at least once every :data:`TWO_LEVEL_REFRESH_EVERY` solves on average. A factor that keeps going
#: stale says the cage works far from any one state (an animation driving every bone), where the cycle,
#: rebuilt every Newton step, costs less than the factorisations (the elephant's animation: 0.49 of them a
#: frame, 7-10 % faster in mean on the cycle at 1,520-1,894 free cells); a cage that stays near one state
#: (the arm raise: one in 60 frames) keeps the factor, whose solves are cheaper at this size (3-18 % at
#: 1,480-2,250 free cells). results/primo_bench/elephant.md, fifth session.
TWO_LEVEL_SWITCH_MIN_CELLS = 1000
TWO_LEVEL_AFTER_REFRESHES = 8
TWO_LEVEL_REFRESH_EVERY = 4

# What a refactorisation of the preconditioner costs in CG steps when the back-end cannot estimate it
# (:meth:`primo.linalg.Factorization.cost_in_solves`): Pardiso's ratio at about 1,700 cells.
REFRESH_COST = 20.0

#: Every ``PrimoResult.stop_reason``: whether it is convergence (a first-order criterion met), and what it means.
STOP_REASONS = {
    "zero_energy": (True, "the energy is below zero_tol: an exactly rigid solution"),
    "gradient": (True, "the scaled gradient's largest entry is below grad_tol"),
    "decrement": (True, "the Newton decrement: the decrease still to come, g^T H^-1 g / 2, is below rel_tol "
                        "times the energy, along positive curvature"),
    "no_free_cells": (True, "every cell is a handle: nothing to solve"),
    "max_iter": (False, "the iteration cap (L-BFGS: the cap on energy evaluations) was reached first"),
    "line_search": (False, "no step along the computed direction lowered the energy, and the first-order "
                           "test fails"),
    "stalled": (False, "L-BFGS stopped (nlopt: relative decrease or step below its tolerance, or round-off) "
                       "where the first-order test fails"),
}
STOP_RULES = tuple(STOP_REASONS)
CONVERGED_STOPS = frozenset(k for k, (ok, _) in STOP_REASONS.items() if ok)


class NonFiniteEnergyError(FloatingPointError):
    """The energy or its gradient is infinite or NaN (overflowing inputs or state): a failure, never a result."""


@dataclass
class PrimoResult:
    """Outcome of one solve.

    Attributes
    ----------
    R : (n, 3, 3) float64
        Cell rotations.
    t : (n, 3) float64
        Cell translations, ``T_i(x) = R_i (x - c_i) + c_i + t_i``.
    energies : (k + 1,) float64
        Energy before the first and after every iteration (non-increasing).
    iterations : int
        Outer (Gauss-Newton or L-BFGS) iterations.
    stop_reason : str
        One of :data:`STOP_REASONS` (what each means, and whether it is convergence).
    inner_iterations : int
        CG iterations summed over the solve (0 for direct solves).
    time_total, time_assembly, time_solve, time_line_search : float
        Seconds: whole solve; energy, gradient and matrix assembly; linear
        solves (factorisations included); line-search energy evaluations.
    backend : str
        Factorisation back-end, e.g. ``"pardiso"``.
    linear : str
        ``"pcg"``, ``"direct"`` or ``"lbfgs"``.
    """

    R: np.ndarray
    t: np.ndarray
    energies: np.ndarray
    iterations: int
    stop_reason: str
    inner_iterations: int = 0
    time_total: float = 0.0
    time_assembly: float = 0.0
    time_solve: float = 0.0
    time_line_search: float = 0.0
    backend: str = ""
    linear: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def energy(self) -> float:
        return float(self.energies[-1])

    @property
    def converged(self) -> bool:
        """True only when a first-order criterion was met (:data:`CONVERGED_STOPS`)."""
        return self.stop_reason in CONVERGED_STOPS


class PrimoSolver:
    """Precomputed PriMO solve for a fixed set of handle cells and soft points.

    Parameters
    ----------
    cage : Cage
    handle_cells : (k,) int
        Cells whose rigid motion is prescribed (fixed cells are handles with the identity).
    soft_points : (s, 3) float, optional
        Rest points pulled towards per-frame targets with weight ``soft_weight``.
    soft_weight : float or (s,) float
        Weight of the soft terms, shared or one per point (see :mod:`primo.energy`).
    linear : {"pcg", "direct"}
        Linear step (module doc).
    backend : {"auto", "pardiso", "cholmod", "cholespy", "splu"}
        Factorisation back-end.
    cg_tol : float
        Relative residual at which CG stops (inexact Newton).
    cg_maxiter : int
        CG steps at most in a Newton step (:data:`NEWTON_CG_STEPS`); a step whose CG ran out of
        them does not end the solve.
    hessian : {"newton", "gn"}
        Exact Hessian (Gauss-Newton plus geometric stiffness) or Gauss-Newton (module doc).
    forcing : bool
        Tighten the CG tolerance as the gradient falls (superlinear inexact Newton).
    probe, probe_iter : bool, int
        Saddle probe before stopping (module doc) and its LOBPCG iterations.
    projected : bool
        Where the step meets negative curvature (Newton only), also try the projected Newton step
        (Gauss-Newton plus the positive semidefinite part of each geometric stiffness block) and keep
        whichever lowers the energy more. Off by default: it turns a stiff pull's crawl (a drag of 20 cell
        sizes at weight 1e6: energy 1041 after 50 iterations, minimum 1.033) into a walk (1.037), but each
        such step costs a second linear solve, and with PCG far from the rest state (poor preconditioner)
        that solve takes tens of CG steps.
    soft_cells : (s,) int, optional
        Cell of each soft point (e.g. a vertex's own piece of a split voxel); looked up when omitted.
    precond : {"auto", "twolevel", "refresh", "rest"}
        PCG's preconditioner: the two-grid cycle over the voxel hierarchy, its smoother on every Newton
        step's matrix and its coarse factor refreshed when stale (``"twolevel"``, :mod:`primo.multigrid`); the rotated rest factor refactorised at the current
        state when stale (``"refresh"``); the rotated rest factor for good (``"rest"``); ``"auto"``:
        ``"twolevel"`` from :data:`TWO_LEVEL_MIN_CELLS` free cells on, else ``"refresh"``, switched to
        ``"twolevel"`` for good when its factor goes stale often (:data:`TWO_LEVEL_SWITCH_MIN_CELLS`);
        ``precond`` then says which is in use, ``prec_stats["two_level_from_solve"]`` from when.
    cg_budget, refresh_cost : int, float or None
        Refresh rule (:meth:`_pcg`): CG steps in one solve before a refresh may happen, and the cost of
        a factorisation in CG steps. ``None``: the factorisation's own estimate
        (:meth:`primo.linalg.Factorization.cost_in_solves`, from its pattern alone, so the iterates stay
        independent of the machine's load), else :data:`REFRESH_COST`.
    precond_single : bool
        Factorise the preconditioner in single precision where the back-end can (Pardiso).
    local_newton : bool
        After a Newton step that moved only a few cells, run Newton on those cells and their neighbours
        alone, the rest of the cage held (:mod:`primo.cluster`; compiled energy only): the frames where a
        handful of loosely held cells turn a long way take fewer whole-cage iterations. On the elephant's
        457 frames, Newton iterations a frame 5.68 -> 4.93 (at most 19 -> 11). ``extra`` counts its steps.
    """

    def __init__(self, cage: Cage, handle_cells, soft_points: np.ndarray | None = None, soft_weight: float | np.ndarray = 1.0, *,
                 linear: str = "pcg", backend: str = "auto", cg_tol: float = 0.3, cg_maxiter: int = NEWTON_CG_STEPS,
                 hessian: str = "newton", forcing: bool = True, probe: bool = False,
                 probe_iter: int = 4, projected: bool = False, soft_cells: np.ndarray | None = None,
                 precond: str = "auto", cg_budget: int = 2, refresh_cost: float | None = None, precond_single: bool = True,
                 local_newton: bool = True):
        t0 = time.perf_counter()
        has_soft = soft_points is not None and len(soft_points) > 0
        hc = np.asarray([] if handle_cells is None else handle_cells)
        if hc.size == 0:
            hc = np.zeros(0, np.int64)
        if hc.size == 0 and not has_soft:
            raise ValueError("handle_cells, soft_points: no constraint given; the energy's null space "
                             "(global rigid motions) makes the solve undefined")
        if linear not in ("pcg", "direct", "frozen"):
            raise ValueError(f"linear: expected 'pcg', 'direct' or 'frozen', got {linear!r}")
        if hessian not in ("newton", "gn"):
            raise ValueError(f"hessian: expected 'newton' or 'gn', got {hessian!r}")
        if not (0 < cg_tol < 1):
            raise ValueError(f"cg_tol: expected a value in (0, 1), got {cg_tol!r}")
        self.cage = cage
        self.handles = check_cells(cage, hc, "handle_cells", allow_empty=has_soft)
        self.energy = CouplingEnergy(cage, soft_points, soft_weight, soft_cells)
        self.n_soft = len(self.energy.sc)
        n = cage.n_cells
        is_free = np.ones(n, bool)
        is_free[self.handles] = False
        self.free = np.flatnonzero(is_free)
        self.fmap = np.full(n, -1, np.int64)
        self.fmap[self.free] = np.arange(len(self.free))
        fi, fj = cage.faces[:, 0], cage.faces[:, 1]
        self.ff = np.flatnonzero(is_free[fi] & is_free[fj])  # faces whose both cells are unknowns
        self.pattern = BlockPattern(len(self.free), np.stack([self.fmap[fi[self.ff]], self.fmap[fj[self.ff]]], 1))
        self.linear, self.cg_tol, self.cg_maxiter = linear, float(cg_tol), int(cg_maxiter)
        self.hessian, self.forcing = hessian, bool(forcing)
        self.probe, self.probe_iter = bool(probe), int(probe_iter)
        self.projected = bool(projected)
        self._soft = None  # softest mode of the exact Hessian, tracked from frame to frame
        if precond not in PRECONDITIONERS:
            raise ValueError(f"precond: expected one of {PRECONDITIONERS}, got {precond!r}")
        # "auto" below TWO_LEVEL_MIN_CELLS: may switch to the cycle later (_refresh)
        self._may_switch = precond == "auto" and linear == "pcg" and len(self.free) >= TWO_LEVEL_SWITCH_MIN_CELLS
        if precond == "auto":
            precond = "twolevel" if linear == "pcg" and len(self.free) >= TWO_LEVEL_MIN_CELLS else "refresh"
        if int(cg_budget) < 1:
            raise ValueError(f"cg_budget: expected a positive integer, got {cg_budget!r}")
        if refresh_cost is not None and not refresh_cost > 0:
            raise ValueError(f"refresh_cost: expected a positive number or None, got {refresh_cost!r}")
        self.precond, self.cg_budget = precond, int(cg_budget)
        self.refresh_cost = REFRESH_COST if refresh_cost is None else float(refresh_cost)
        self._refresh_cost_given = refresh_cost
        self._Rref = None  # rotations at which the preconditioner was last factorised (None: the rest state)
        self.prec_stats = {"refreshes": 0, "refresh_s": 0.0, "two_level_from_solve": None}
        self._solves = 0  # Gauss-Newton solves (the switch's rate of refreshes)
        self._cg_waste = 0  # CG steps beyond each Newton step's first since the last factorisation
        self.fac = make_factorization(self.pattern, backend, single=precond_single and linear != "direct")
        self.backend = self.fac.name
        self.time_factor_rest = 0.0
        self._rest_factored = False
        self._mg = None
        self._backend_asked = backend
        if linear == "pcg" and precond == "twolevel" and len(self.free):
            self._make_two_level()
        elif linear in ("pcg", "frozen") and len(self.free):
            self._factor_rest()
            if self._refresh_cost_given is None and self.fac.cost_in_solves() is not None:
                self.refresh_cost = self.fac.cost_in_solves()
        self._hess_buf = None  # the Newton matrix's BSR data, rewritten every iteration (solve)
        self._pair_buf = None  # the same as a PairMatrix, for PCG (_newton_matrix)
        self._gn_buf = None  # the refreshed preconditioner's matrix (_refresh)
        self._local = None
        if local_newton and linear != "frozen" and self.energy.compiled and len(self.free):
            from .cluster import ClusterNewton

            self._local = ClusterNewton(self.energy, self.free)
        self._eta, self._mu = self.cg_tol, 0.0
        self._dec_target, self._dec = 0.0, np.inf  # the stopping test's threshold on lambda^2 / 2, and lambda^2
        self._full = False  # in a solve that is not a Newton step (:meth:`_full_solve`): more CG steps
        self._truncated = False  # the last PCG ran out of steps before its tolerance
        self.time_precompute = time.perf_counter() - t0

    # ------------------------------------------------------------------ pieces
    def _newton_matrix(self, R, Kf, reuse=False):
        """The Newton matrix (Gauss-Newton plus ``Kf``, if given) of the free cells: a
        :class:`~primo.linalg.PairMatrix` for PCG (a third of the BSR data's bytes: PCG only multiplies
        by it, and a refresh fills its factor's matrix itself), else BSR block data. With ``reuse``, in
        the buffer kept for it (rewritten every iteration)."""
        if self.linear == "pcg" and self.energy.compiled:
            A = self.energy.hessian_pairs(R, self.fmap, self.ff, self.pattern, Kf,
                                          out=self._pair_buf if reuse else None)
            if reuse:
                self._pair_buf = A
            return A
        if reuse and self._hess_buf is None:
            self._hess_buf = np.empty((self.pattern.nblocks, 6, 6))
        return self._bsr(R, K=Kf, out=self._hess_buf if reuse else None)

    def _bsr(self, R, ridge=False, K=None, out=None):
        # K, the geometric stiffness, goes onto the rotation-rotation diagonal blocks: the exact Hessian
        data = self.energy.hessian_bsr(R, self.fmap, self.ff, self.pattern, K, out)
        if ridge:
            # a whisper of regularisation keeps H0 definite when only a few soft points pin the cage
            D = data[self.pattern.diag_slot]
            data[self.pattern.diag_slot] = D + RIDGE * np.mean(np.trace(D, axis1=1, axis2=2)) / 6 * np.eye(6)
        return data

    def _check_frame(self, handle_R, handle_t, soft_targets, init):
        k, n = len(self.handles), self.cage.n_cells
        hR = check_rotations(handle_R, k, "handle_R") if k else np.zeros((0, 3, 3))
        ht = check_vectors(handle_t, k, "handle_t") if k else np.zeros((0, 3))
        if self.n_soft:
            if soft_targets is None:
                raise ValueError("soft_targets: required, the solver has soft points")
            y = check_vectors(soft_targets, self.n_soft, "soft_targets")
        else:
            y = None
        if init is None:
            R = np.tile(np.eye(3), (n, 1, 1))
            t = np.zeros((n, 3))
        else:
            R0, t0 = (init.R, init.t) if isinstance(init, PrimoResult) else init
            R = np.array(R0, dtype=np.float64)
            t = np.array(t0, dtype=np.float64)
            if R.shape != (n, 3, 3) or t.shape != (n, 3):
                raise ValueError(f"init: expected R ({n}, 3, 3) and t ({n}, 3), got {R.shape} and {t.shape}")
            if not (np.isfinite(R).all() and np.isfinite(t).all()):
                raise ValueError("init: contains NaN or infinite entries")
        R[self.handles] = hR
        t[self.handles] = ht
        return R, t, y

    def _grad_norm(self, g):
        # rotation part is dimensionless, translation part scales with 1/h: h * g_v makes the norm scale-free
        return max(np.abs(g[:, :3]).max(initial=0.0), self.cage.h * np.abs(g[:, 3:]).max(initial=0.0))

    # ------------------------------------------------------------------ solve
    def solve(self, handle_R, handle_t, soft_targets: np.ndarray | None = None, init=None, *,
              method: str = "gn", rel_tol: float = DEFAULT_REL_TOL, grad_tol: float = DEFAULT_GRAD_TOL,
              zero_tol: float = DEFAULT_ZERO_TOL, max_iter: int = DEFAULT_MAX_ITER) -> PrimoResult:
        """Solve one frame.

        Parameters
        ----------
        handle_R : (k, 3, 3) or (3, 3) float
            Rotations of the handle cells (orthonormal, det 1).
        handle_t : (k, 3) or (3,) float
            Translations of the handle cells (see :func:`primo.constraints.rigid_handle_motion`).
        soft_targets : (s, 3) float, optional
            Targets of the soft points (required when the solver has soft points).
        init : PrimoResult or (R, t), optional
            Warm start (the previous frame, or :func:`extrapolate` of the last two); identity when omitted.
        method : {"gn", "lbfgs"}
            Gauss-Newton / Newton, or nlopt's L-BFGS on the same energy (cross-check).
        rel_tol : float
            Converged when the Newton decrement's predicted decrease ``g^T H^-1 g / 2`` is below
            ``rel_tol`` times the energy, the step along positive curvature, and (``probe``, Newton only)
            the saddle probe finds no negative curvature. The step is then still taken when it lowers the
            energy.
        grad_tol : float
            Converged when the scaled gradient's largest entry is below this.
        zero_tol : float
            Converged when the energy is below this (an exactly rigid solution).
        max_iter : int
            Iteration cap (L-BFGS: the cap on energy evaluations, nlopt counting no iterations).

        Returns
        -------
        PrimoResult
            ``converged`` only when one of the criteria above was met (:data:`STOP_REASONS`).

        Raises
        ------
        NonFiniteEnergyError
            The energy or gradient of the start state is infinite or NaN.
        """
        if method not in ("gn", "lbfgs"):
            raise ValueError(f"method: expected 'gn' or 'lbfgs', got {method!r}")
        if not rel_tol > 0:
            raise ValueError(f"rel_tol: expected a positive tolerance, got {rel_tol!r}")
        T0 = time.perf_counter()
        R, t, y = self._check_frame(handle_R, handle_t, soft_targets, init)
        if method == "lbfgs":
            return self._lbfgs(R, t, y, rel_tol, grad_tol, zero_tol, max_iter, T0)
        free = self.free
        nf = len(free)
        newton = self.hessian == "newton"
        self._mu = 0.0
        self._solves += 1
        ta = ts = tl = 0.0
        inner = n_neg = n_escape = n_proj = n_local = n_clusters = 0
        tloc = 0.0
        tic = time.perf_counter()
        E, g, K = self._eval(R, t, y, newton)
        _check_finite(E, g, "the start state")
        ta += time.perf_counter() - tic
        energies = [E]
        stop = "max_iter"
        it = 0
        g0 = float(np.linalg.norm(g[free]))  # the first gradient, for the CG forcing term
        if nf == 0:
            stop = "no_free_cells"
        while nf and it < max_iter:
            gf = g[free]
            if E <= zero_tol:
                stop = "zero_energy"
                break
            if self._grad_norm(gf) <= grad_tol:
                stop = "gradient"
                break
            Kf = None if K is None else K[free]
            tic = time.perf_counter()
            # each iteration's matrix in the same buffer: nothing keeps the last one past its iteration
            data = self._newton_matrix(R, Kf, reuse=True) if self.linear != "frozen" else None
            ta += time.perf_counter() - tic
            tic = time.perf_counter()
            gnorm = float(np.linalg.norm(gf))
            # inexact Newton forcing term: CG to cg_tol first, then tighter as the gradient falls
            # (superlinear instead of the linear rate a fixed tolerance gives)
            self._eta = min(self.cg_tol, (gnorm / g0) ** FORCING_EXPONENT) if self.forcing else self.cg_tol
            self._dec_target = rel_tol * E
            d, k, neg = self._step(data, gf, R, Kf, t)
            inner += k
            n_neg += neg
            ts += time.perf_counter() - tic
            d = d.reshape(nf, 6)
            slope = float(np.dot(gf.reshape(-1), d.reshape(-1)))
            if neg and slope > 0:
                # a direction of negative curvature is one either way: take the sign that descends (with an
                # indefinite matrix the CG iterate before it need not make b.x positive)
                d, slope = -d, -slope
            # the Newton decrement lambda^2 = g^T H^-1 g: the quadratic model loses half of it along the full
            # step. Direct solves give it exactly (-g.d); PCG gives -g.d plus its preconditioned residual r.z
            # (:meth:`_pcg`). Negative curvature certifies nothing.
            small = (not neg) and (not self._truncated) and slope < 0 and 0.5 * self._dec <= rel_tol * E
            tic = time.perf_counter()
            accepted, Rn, tn, En, gn, Kn = self._line_search(R, t, y, E, d, slope, neg, small, newton)
            if neg and newton and self.projected:
                # along negative curvature Newton-CG can crawl (a stiff pull: indefinite almost everywhere on
                # the way); the projected Newton step (Gauss-Newton plus the PSD part of K) often goes much
                # further: take whichever lowers the energy more
                tl += time.perf_counter() - tic
                tic = time.perf_counter()
                self._dec_target = 0.0  # a full CG solve: this step does not decide convergence
                dp, kp, _ = self._full_solve(self._newton_matrix(R, _psd(Kf)), gf, R, None, t)
                inner += kp
                ts += time.perf_counter() - tic
                tic = time.perf_counter()
                dp = dp.reshape(nf, 6)
                sp_ = float(np.dot(gf.reshape(-1), dp.reshape(-1)))
                alt = self._line_search(R, t, y, E, dp, sp_, False, False, newton)
                if alt[0] and (not accepted or alt[3] < En):
                    accepted, Rn, tn, En, gn, Kn = alt
                    n_proj += 1
            tl += time.perf_counter() - tic
            if not accepted:
                stop = "decrement" if small else "line_search"
                break
            if not small and self._local is not None:
                # a step that moved a few cells: finish them with the rest held (primo.cluster), cheaply
                tic = time.perf_counter()
                local = self._local.refine(Rn, tn, y, En, d, self._dec_target, np.inf if neg else 0.5 * self._dec, gn)
                if local is not None and local[3]:
                    El, gl, Kl = self._eval(local[0], local[1], y, newton)
                    n_local += local[3]
                    n_clusters += 1
                    if El <= En:  # it is lower but for rounding: the whole cage's energy says
                        Rn, tn, En, gn, Kn = local[0], local[1], El, gl, Kl
                tloc += time.perf_counter() - tic
            it += 1
            R, t = Rn, tn
            if small and not (newton and self.probe and self.linear != "frozen"):
                E = En
                energies.append(E)
                stop = "decrement"
                break
            tic = time.perf_counter()
            E, g, K = (En, gn, Kn) if gn is not None else self._eval(R, t, y, newton)
            ta += time.perf_counter() - tic
            energies.append(E)
            if small:
                # probe: small decrements also happen on the way to a saddle (the arm about to snap), where
                # the gradient barely sees the unstable mode: probe the exact Hessian's softest mode and, if
                # its curvature is negative, step along it and carry on
                tic = time.perf_counter()
                moved = self._escape(R, t, y, E, K, g, rel_tol) if it < max_iter else None
                ts += time.perf_counter() - tic
                if moved is None:
                    stop = "decrement"
                    break
                R, t, E, g, K = moved
                energies.append(E)
                it += 1
                n_escape += 1
        return PrimoResult(R=R, t=t, energies=np.array(energies), iterations=it, stop_reason=stop,
                           inner_iterations=inner, time_total=time.perf_counter() - T0, time_assembly=ta,
                           time_solve=ts, time_line_search=tl, backend=self.backend, linear=self.linear,
                           extra={"hessian": self.hessian, "negative_curvature_steps": n_neg,
                                  "saddle_escapes": n_escape, "projected_steps": n_proj,
                                  "local_newton_steps": n_local, "local_clusters": n_clusters, "time_local": tloc})

    def _line_search(self, R, t, y, E, d, slope, neg, small, newton):
        """Backtracking (Armijo) along ``d`` (nf, 6); along negative curvature also longer steps.

        Returns ``(accepted, R, t, E, g, K)``; ``g`` and ``K`` are None unless the full step was taken.
        """
        en = self.energy
        alpha, accepted, gn, Kn, trial = 1.0, False, None, None, 0
        Rn, tn, En = R, t, E
        for trial in range(LINE_SEARCH_TRIALS):
            Rn, tn = self._moved(R, t, d, alpha)
            if trial == 0 and not small:  # the full step is usually taken: get its gradient in the same pass
                En, gn, Kn = self._eval(Rn, tn, y, newton)
            else:
                En, gn, Kn = en.value(Rn, tn, y), None, None
            if En <= E + ARMIJO_C * alpha * slope and En <= E:
                accepted = True
                break
            alpha *= 0.5
            if small:  # converged already: the full step is a free bonus, not worth a search
                break
        if accepted and neg and trial == 0:
            # along negative curvature the full step is only a guess: go further while it pays
            for _ in range(NEG_CURVATURE_DOUBLINGS):
                Rx, tx = self._moved(R, t, d, 2 * alpha)
                Ex = en.value(Rx, tx, y)
                if not Ex < En:
                    break
                alpha, Rn, tn, En, gn, Kn = 2 * alpha, Rx, tx, Ex, None, None
        return accepted, Rn, tn, En, gn, Kn

    def _moved(self, R, t, d, alpha):
        """``(R, t)`` moved by ``alpha d`` along the chart ``R_i -> exp([w_i]_x) R_i``, ``t_i -> t_i + v_i``
        of the free cells; new arrays."""
        if self.energy.compiled:
            from .assembly import step_cells

            return step_cells(np.ascontiguousarray(R, np.float64), np.ascontiguousarray(t, np.float64),
                              self.free, np.ascontiguousarray(d, np.float64), float(alpha))
        free = self.free
        Rn, tn = R.copy(), t.copy()
        Rn[free] = rodrigues(alpha * d[:, :3]) @ R[free]
        tn[free] = t[free] + alpha * d[:, 3:]
        return Rn, tn

    def first_order_test(self, R: np.ndarray, t: np.ndarray, soft_targets: np.ndarray | None = None, *,
                         rel_tol: float = DEFAULT_REL_TOL, grad_tol: float = DEFAULT_GRAD_TOL,
                         zero_tol: float = DEFAULT_ZERO_TOL) -> tuple[str | None, float]:
        """The convergence test of :meth:`solve` at a given state, with one tight linear solve.

        Returns ``(reason, decrement)``: the criterion met (a key of :data:`CONVERGED_STOPS`) or None,
        and ``g^T H^-1 g / 2`` relative to the energy (inf along negative curvature).
        """
        free = self.free
        if not len(free):
            return "no_free_cells", 0.0
        E, g, K = self._eval(R, t, soft_targets, self.hessian == "newton")
        _check_finite(E, g, "the state tested")
        if E <= zero_tol:
            return "zero_energy", 0.0
        gf = g[free]
        Kf = None if K is None else K[free]
        eta, self._eta = self._eta, CERTIFICATE_CG_TOL
        self._dec_target = 0.0  # the tight solve in full: its decrement is reported, not only tested
        try:
            d, _, neg = self._full_solve(self._newton_matrix(R, Kf) if self.linear != "frozen" else None, gf, R, Kf, t)
        finally:
            self._eta = eta
        dec = 0.5 * self._dec / E
        dec = np.inf if neg or dec < 0 else dec
        if self._grad_norm(gf) <= grad_tol:
            return "gradient", dec
        return ("decrement" if dec <= rel_tol else None), dec

    def is_local_minimum(self, result: "PrimoResult", soft_targets: np.ndarray | None = None) -> bool:
        """True when the exact Hessian (Gauss-Newton plus geometric stiffness) at ``result`` is positive
        definite, i.e. a Cholesky factorisation of it succeeds: together with a vanishing gradient, a
        strict local minimum, not a saddle. Uses its own factorisation (the solver's is kept); needs a
        Cholesky back-end (SuperLU factorises indefinite matrices too)."""
        if self.backend == "splu":
            raise ValueError("backend: 'splu' cannot tell a definite matrix; use pardiso, cholmod or cholespy")
        if not len(self.free):
            return True
        _, _, K = self.energy.value_and_gradient(result.R, result.t, soft_targets, geometric=True)
        if getattr(self, "_cert_fac", None) is None:
            self._cert_fac = make_factorization(self.pattern, self.backend)
        fac = self._cert_fac
        try:
            fac.factor(self._bsr(result.R, K=K[self.free]))
            return bool(np.isfinite(fac.solve(np.ones(6 * len(self.free)))).all())
        except (np.linalg.LinAlgError, ValueError, RuntimeError):
            return False

    def _escape(self, R, t, y, E, K, g=None, rel_tol=0.0):
        """Saddle test at a would-be end point: a few warm-started LOBPCG steps (preconditioned by the
        rotated rest factor) for the smallest eigenpair of the exact Hessian in scale-free unknowns
        ``(w, v / h)``. Negative curvature: a line search along that mode (both signs, growing or
        shrinking the step), returning the new ``(R, t, E, g, K)``; else None."""
        import scipy.sparse.linalg as spla

        free, nf, h = self.free, len(self.free), self.cage.h
        Rf = R[free]
        data = self._bsr(R, K=K[free])
        A = self.pattern.bsr(data)
        sc = np.tile(np.r_[np.ones(3), np.full(3, h)], nf)  # d = S u
        prec = self._prec(Rf)
        Hs = spla.LinearOperator(A.shape, matvec=lambda u: sc * (A @ (sc * np.ravel(u))), dtype=np.float64)
        Ps = spla.LinearOperator(A.shape, matvec=lambda u: prec(np.ravel(u) / sc) / sc, dtype=np.float64)
        u0 = self._soft if self._soft is not None and len(self._soft) == 6 * nf else \
            np.random.default_rng(0).standard_normal(6 * nf)
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lam, U = spla.lobpcg(Hs, u0[:, None], M=Ps, largest=False, maxiter=self.probe_iter, tol=PROBE_LOBPCG_TOL)
        u = U[:, 0] / np.linalg.norm(U[:, 0])
        self._soft = u
        lam = float(lam[0])
        diag = float(np.mean(sc * sc * A.diagonal()))
        d = (sc * u).reshape(nf, 6)
        gu = 0.0 if g is None else float(np.dot(g[free].reshape(-1), d.reshape(-1)))
        if lam >= -PROBE_NEG_CURVATURE * diag:
            # positive but soft: inexact CG steps hardly move along this mode, yet the energy still to
            # gain along it is (g.u)^2 / (2 lambda); take the Newton step along it if that matters
            if lam <= 0 or gu * gu / (2 * lam) <= rel_tol * E:
                return None
            a0 = abs(gu) / lam
            sgns = (-np.sign(gu),)
        else:
            # step where the quadratic model along u would have lost PROBE_STEP_DECREASE E, then grow or shrink it
            a0 = np.sqrt(2 * PROBE_STEP_DECREASE * E / -lam)
            sgns = (-np.sign(gu), np.sign(gu)) if gu != 0 else (1.0, -1.0)
        en, tf_ = self.energy, t[free]
        best = None
        for sgn in sgns:
            a = a0
            for trial in range(PROBE_STEP_TRIALS):
                Rn, tn = R.copy(), t.copy()
                Rn[free] = rodrigues(sgn * a * d[:, :3]) @ Rf
                tn[free] = tf_ + sgn * a * d[:, 3:]
                En = en.value(Rn, tn, y)
                if best is not None and En >= best[2]:
                    break
                if En < E and (best is None or En < best[2]):
                    best = (Rn, tn, En)
                    a *= 2.0
                elif best is None:
                    a *= 0.5
                else:
                    break
            if best is not None:
                break
        if best is None:
            return None
        Rn, tn, En = best
        return (Rn, tn, *self._eval(Rn, tn, y, True))

    def _eval(self, R, t, y, geometric):
        if geometric:
            return self.energy.value_and_gradient(R, t, y, geometric=True)
        E, g = self.energy.value_and_gradient(R, t, y)
        return E, g, None

    def _full_solve(self, data, gf, R, Kf, t):
        """:meth:`_step` with CG allowed :data:`FULL_SOLVE_CG_STEPS` (at least ``cg_maxiter``) steps."""
        self._full = True
        try:
            return self._step(data, gf, R, Kf, t)
        finally:
            self._full = False

    def _step(self, data, gf, R, Kf, t):
        """Newton (or Gauss-Newton) direction: (d, CG steps, True if d follows negative curvature).

        Where the exact Hessian is indefinite (near a saddle: the deformation about to snap to a
        lower branch), a positive definite model would crawl off the saddle; instead PCG returns its
        iterate plus the negative-curvature direction it met, and the direct path shifts the matrix
        by the smallest multiple of its mean diagonal that factorises (Levenberg-Marquardt), which
        amplifies the negative directions. The line search then also tries longer steps.
        """
        b = -gf.reshape(-1)
        if self.linear == "frozen":
            d = self._prec(R[self.free])(b)
            self._dec = float(b @ d)
            return d, 0, False
        if self.linear == "pcg":
            return self._pcg(data, b, R[self.free], Kf, t)
        self._dec = np.inf  # set below from the step, exact for a direct solve
        try:
            self.fac.factor(data)
            d = self.fac.solve(b)
            if np.isfinite(d).all() and float(b @ d) > 0:
                self._dec = float(b @ d)
                return d, 0, False
        except (np.linalg.LinAlgError, ValueError, RuntimeError):
            if Kf is None:
                raise
        D = data[self.pattern.diag_slot]
        scale = float(np.mean(np.trace(D, axis1=1, axis2=2))) / 6
        # start from a tenth of the last shift that worked in this solve (Levenberg-Marquardt memory)
        mu = max(LM_SHIFT_START * scale, LM_SHIFT_MEMORY * self._mu)
        for _ in range(LM_SHIFT_TRIALS):
            shifted = data.copy()
            shifted[self.pattern.diag_slot] += mu * np.eye(6)
            try:
                self.fac.factor(shifted)
                d = self.fac.solve(b)
                if np.isfinite(d).all() and float(b @ d) > 0:
                    self._mu = mu
                    return d, 0, True
            except (np.linalg.LinAlgError, ValueError, RuntimeError):
                pass
            mu *= LM_SHIFT_GROWTH
        self.fac.factor(self._bsr(R, K=_psd(Kf)))  # last resort: Gauss-Newton plus the PSD part of K
        d = self.fac.solve(b)
        self._dec = float(b @ d)
        return d, 0, False

    def _factor_rest(self):
        """Factorise the rest-state matrix (the rotated factor's start, and the saddle probe's
        preconditioner); once."""
        if self._rest_factored:
            return
        I = np.broadcast_to(np.eye(3), (self.cage.n_cells, 3, 3))
        tf = time.perf_counter()
        self.fac.factor(self._bsr(I, ridge=True))
        self.time_factor_rest = time.perf_counter() - tf
        self._rest_factored = True
        self._Rref = None

    def _prec(self, Rf):
        # P^-1 = D Hr^-1 D^T, D = blockdiag(Q_i, Q_i), Q_i = R_i Rr_i^T: Hr is the matrix factorised at
        # rotations Rr (the rest state until the first refresh), carried along by each cell's rotation since
        self._factor_rest()
        fac = self.fac
        nf = len(Rf)

        if self.energy.compiled:
            from .assembly import relative_rotations, rotate_pairs

            Rf = np.ascontiguousarray(Rf, np.float64)
            Q = Rf if self._Rref is None else relative_rotations(Rf, self._Rref)

            def prec(r):
                return rotate_pairs(fac.solve(rotate_pairs(r, Q, False)), Q, True)

            return prec

        Q = Rf if self._Rref is None else Rf @ self._Rref.transpose(0, 2, 1)
        QT = Q.transpose(0, 2, 1)

        def prec(r):
            z = np.matmul(r.reshape(nf, 2, 3), Q)  # rows r_k^T Q = (Q^T r_k)^T: into the factor's frame
            z = fac.solve(z.reshape(-1)).reshape(nf, 2, 3)
            return np.matmul(z, QT).reshape(-1)

        return prec

    def _two_level(self, data, Kf, t, Rf):
        """The two-grid cycle (:mod:`primo.multigrid`) on the positive definite model of ``data``: Gauss-
        Newton plus the definite part of the geometric stiffness ``Kf`` it holds, about the free cells'
        current centres. The smoother always follows ``data``; the coarse factor is made the first time,
        else turned with the aggregates until the refresh rule of :meth:`_pcg` asks for a new one
        (:meth:`_refactor_coarse`), as for the rotated fine factor."""
        tic = time.perf_counter()
        dK = None if Kf is None else _psd(Kf) - Kf
        first = self._mg.coarse_factor_at is None
        self._mg.update(data, (self.cage.centres + t)[self.free], Rf, dK, coarse=first)
        if first:
            self._count_refresh(tic)
            if self._refresh_cost_given is None:  # the patterns decide it: once
                self.refresh_cost = self._mg.refresh_cost_in_cg_steps()
        else:
            self.prec_stats["refresh_s"] += time.perf_counter() - tic
        return self._mg.apply

    def _make_two_level(self):
        from .multigrid import TwoLevel, aggregates  # numba kernels: only when asked for

        self._mg = TwoLevel(self.pattern, aggregates(self.cage, self.free), self._backend_asked)
        self.precond = "twolevel"

    def _refactor_coarse(self):
        """The two-grid cycle's coarse matrix assembled and factorised again, from the model its last update
        was given (the smoother stays as it is: the same Newton step)."""
        tic = time.perf_counter()
        self._mg.refactor()
        self._count_refresh(tic)

    def _count_refresh(self, tic):
        # a factorisation, counted as the rotated factor's refreshes are
        self.prec_stats["refreshes"] += 1
        self._cg_waste = 0
        self.prec_stats["refresh_s"] += time.perf_counter() - tic

    def _refresh(self, data, Rf, Kf=None):
        """Factorise the current matrix for the preconditioner: Gauss-Newton plus the positive semidefinite
        part of the geometric stiffness ``Kf`` (nf, 3, 3) that ``data`` holds (None: ``data`` minus the
        Gauss-Newton diagonal, assembled again, is the stiffness), so the factor is definite even at a
        saddle; it then follows the cells' rotations from ``Rf``."""
        tic = time.perf_counter()
        dg = self.pattern.diag_slot
        if isinstance(data, PairMatrix):  # the factor needs BSR data: the Gauss-Newton part filled again
            R = np.tile(np.eye(3), (self.cage.n_cells, 1, 1))
            R[self.free] = Rf
            if self._gn_buf is None:
                self._gn_buf = np.empty((self.pattern.nblocks, 6, 6))
            gn = self._bsr(R, out=self._gn_buf)  # free cells' blocks depend on free cells' rotations only
            if Kf is not None:
                gn[dg, :3, :3] += _psd(Kf)
            else:
                K = data.D[:, :3, :3] - gn[dg, :3, :3]
                gn[dg, :3, :3] += _psd(0.5 * (K + K.transpose(0, 2, 1)))
        elif Kf is not None:  # data holds this stiffness: swap it for its definite part
            if self._gn_buf is None or self._gn_buf.shape != data.shape:
                self._gn_buf = np.empty_like(data)
            gn = self._gn_buf
            np.copyto(gn, data)
            gn[dg, :3, :3] += _psd(Kf) - Kf
        else:
            R = np.tile(np.eye(3), (self.cage.n_cells, 1, 1))
            R[self.free] = Rf
            gn = self._bsr(R)  # free cells' blocks depend on free cells' rotations only
            K = data[dg, :3, :3] - gn[dg, :3, :3]
            gn[dg, :3, :3] += _psd(0.5 * (K + K.transpose(0, 2, 1)))
        gn[dg] += RIDGE * np.mean(np.trace(gn[dg], axis1=1, axis2=2)) / 6 * np.eye(6)
        self.fac.factor(gn)
        self._Rref = Rf.copy()
        self._count_refresh(tic)
        done = self.prec_stats["refreshes"]  # all the fine factor's: the cycle, counted too, is not in use yet
        if self._may_switch and done >= TWO_LEVEL_AFTER_REFRESHES and done * TWO_LEVEL_REFRESH_EVERY >= self._solves:
            self._make_two_level()  # from the next Newton step on (this one goes on with the new factor)
            self.prec_stats["two_level_from_solve"] = self._solves
            self._may_switch = False

    def _pcg(self, data, b, Rf, Kf=None, t=None):
        """Preconditioned CG on ``data`` for ``b``: (x, CG steps, True if x follows negative curvature).
        ``Kf``: the geometric stiffness inside ``data``, if any (for a refresh).

        The rotated factor degrades as neighbouring cells' rotations drift apart from the state it was
        factorised at (a large, bent deformation) and as the geometric stiffness grows. With
        ``precond="refresh"`` the CG steps beyond the first of each Newton step are counted; once past
        ``cg_budget`` steps in one solve and once that count since the last factorisation reaches
        ``refresh_cost`` (what a factorisation costs in CG steps), the preconditioner is refactorised
        at the current state (:meth:`_refresh`) and CG restarts from its iterate. Rent or buy: the
        steps lost to a stale factor never exceed the factorisations' cost, which bounds the total by
        about twice the best refresh schedule in hindsight. Counting steps rather than seconds keeps
        the iterates independent of the machine's load."""
        P = self.pattern
        Ap = np.empty_like(b)
        pair = isinstance(data, PairMatrix)
        if self.precond == "twolevel":
            prec = self._two_level(data, Kf, t, Rf)
        else:
            prec = self._prec(Rf)
        refresh = self.precond in ("refresh", "twolevel")
        # the two-level cycle's r.z can fall short of r^T H^-1 r (primo.multigrid): a bound to aim at only
        # with a factor
        aim = self.precond != "twolevel"
        target = self._dec_target
        x = np.zeros_like(b)
        r = b.copy()
        z = prec(r)
        p = z.copy()
        rz = float(r @ z)
        bn = float(np.linalg.norm(b))
        k, neg, bx = 0, False, 0.0
        self._dec = np.inf
        self._truncated = False
        for k in range(1, (max(self.cg_maxiter, FULL_SOLVE_CG_STEPS) if self._full else self.cg_maxiter) + 1):
            self._cg_waste += k > 1
            if pair:
                data.matvec(p, Ap)
            else:
                P.matvec(data, p, Ap)
            pAp = float(p @ Ap)
            if pAp <= CG_CURVATURE_TOL * rz:
                # negative (or no) curvature along p: the model decreases without bound along it (b.p =
                # r.z > 0). Add the step to where a curvature of the same size would put the minimum.
                x += (rz / max(-pAp, NEG_CURVATURE_FLOOR * rz)) * p
                neg = True
                break
            a = rz / pAp
            x += a * p
            r -= a * Ap
            bx = float(b @ x)
            if np.linalg.norm(r) <= self._eta * bn:
                if 0.5 * bx <= target:
                    # the stopping test will look at this decrement: complete its estimate (below)
                    z = prec(r)
                    self._dec = bx + float(r @ z)
                break
            if refresh and k >= self.cg_budget and self._cg_waste >= self.refresh_cost:
                if self.precond == "twolevel":
                    self._refactor_coarse()  # prec, the cycle's apply, uses the new factor from now on
                else:
                    self._refresh(data, Rf, Kf)
                    prec = self._prec(Rf)
                refresh = False  # one refresh per step
                z = prec(r)
                p = z.copy()  # restart: the new preconditioner breaks the old conjugacy
                rz = float(r @ z)
                continue
            z = prec(r)
            rz_new = float(r @ z)
            if 0.5 * (bx + rz_new) <= target:
                # converged already: lambda^2 = b.x + r^T H^-1 r exactly for a CG iterate (r is orthogonal
                # to x), and r.z estimates the second term; further steps would only refine a bonus step
                self._dec = bx + rz_new
                break
            if aim and 0.5 * rz_new <= NEXT_DECREMENT_FRACTION * target:
                break  # the next iteration's test will pass (NEXT_DECREMENT_FRACTION): this step is good enough
            p = z + (rz_new / rz) * p
            rz = rz_new
        else:
            self._truncated = True
        if not x.any():
            x = prec(b)
        if not np.isfinite(self._dec) and not neg:
            # CG ended on its own tolerance with b.x above the target, or on cg_maxiter: b.x plus the last
            # r.z (above the target too, else the loop had stopped there)
            self._dec = bx + rz
        return x, k, neg

    # ------------------------------------------------------------------ L-BFGS cross-check
    def _lbfgs(self, R0, t0, y, rel_tol, grad_tol, zero_tol, max_iter, T0):
        import nlopt

        en, free, h = self.energy, self.free, self.cage.h
        nf = len(free)
        E0, g0 = en.value_and_gradient(R0, t0, y)
        _check_finite(E0, g0, "the start state")
        if nf == 0:
            return PrimoResult(R=R0, t=t0, energies=np.array([E0]), iterations=0, stop_reason="no_free_cells",
                               linear="lbfgs", time_total=time.perf_counter() - T0)
        Rf0, tf0 = R0[free], t0[free]
        hist = []
        best = [E0, np.zeros(6 * nf)]  # nlopt returns no point when it stops on round-off: keep the best seen

        def unpack(x):
            X = x.reshape(nf, 6)
            R, t = R0.copy(), t0.copy()
            R[free] = rodrigues(X[:, :3]) @ Rf0
            t[free] = tf0 + h * X[:, 3:]
            return X, R, t

        def f(x, grad):
            X, R, t = unpack(x)
            E, g = en.value_and_gradient(R, t, y)
            if grad.size:
                gf = g[free]
                # chain rule through exp: dR = exp(J_l(theta) dtheta) R, so dE/dtheta = J_l^T g_w
                th = X[:, :3]
                a = np.linalg.norm(th, axis=1)
                sa = np.where(a < 1e-8, 1.0, a)
                c1 = np.where(a < 1e-8, 0.5 - a ** 2 / 24, (1 - np.cos(sa)) / sa ** 2)
                c2 = np.where(a < 1e-8, 1 / 6 - a ** 2 / 120, (sa - np.sin(sa)) / sa ** 3)
                K = skew(th)
                Jl = np.eye(3) + c1[:, None, None] * K + c2[:, None, None] * (K @ K)
                gw = np.einsum("nji,nj->ni", Jl, gf[:, :3])
                grad[:] = np.concatenate([gw, h * gf[:, 3:]], axis=1).reshape(-1)
            hist.append(E)
            if E < best[0]:
                best[0], best[1] = E, x.copy()
            return E

        opt = nlopt.opt(nlopt.LD_LBFGS, 6 * nf)
        opt.set_min_objective(f)
        opt.set_ftol_rel(rel_tol)
        opt.set_maxeval(max(int(max_iter), 1))  # nlopt counts evaluations, not iterations
        opt.set_vector_storage(20)
        try:
            opt.optimize(np.zeros(6 * nf))
            code = opt.last_optimize_result()
        except nlopt.RoundoffLimited:
            code = nlopt.ROUNDOFF_LIMITED
        _, R, t = unpack(best[1])
        E = float(best[0])
        reason, _ = self.first_order_test(R, t, y, rel_tol=rel_tol, grad_tol=grad_tol, zero_tol=zero_tol)
        stop = reason or ("max_iter" if code == nlopt.MAXEVAL_REACHED else "stalled")
        mono = np.minimum.accumulate(np.array(hist)) if hist else np.array([E])
        return PrimoResult(R=R, t=t, energies=mono, iterations=opt.get_numevals(), stop_reason=stop,
                           time_total=time.perf_counter() - T0, backend="nlopt", linear="lbfgs",
                           extra={"nlopt_result": int(code)})


def _check_finite(E: float, g: np.ndarray, where: str) -> None:
    if not (np.isfinite(E) and np.isfinite(g).all()):
        raise NonFiniteEnergyError(f"energy: {'the gradient' if np.isfinite(E) else E} is not finite at {where} "
                                   f"(coordinates or targets too large?)")


def _psd(K: np.ndarray) -> np.ndarray:
    """Per-block projection of symmetric (k, 3, 3) blocks onto the positive semidefinite cone
    (compiled :func:`primo.assembly.psd_part` when numba is there; this eigh is its reference)."""
    if _numba_available():
        from .assembly import psd_part

        return psd_part(np.ascontiguousarray(K, np.float64))
    return _psd_reference(K)


def _psd_reference(K: np.ndarray) -> np.ndarray:
    lam, Q = np.linalg.eigh(K)
    return (Q * np.maximum(lam, 0.0)[:, None, :]) @ Q.transpose(0, 2, 1)


def extrapolate(prev: PrimoResult, prev2: PrimoResult | None) -> tuple[np.ndarray, np.ndarray]:
    """Warm start for the next frame from the last two: constant angular and linear velocity per cell.

    ``R = (R1 R0^T) R1``, ``t = 2 t1 - t0``; with ``prev2`` None it is ``prev`` itself. Handle
    cells are overwritten by the solve anyway.

    Returns
    -------
    R : (n, 3, 3) float64
        Rotations (orthonormal to rounding, det +1).
    t : (n, 3) float64
    """
    if prev2 is None:
        return prev.R, prev.t
    R1, R0 = np.ascontiguousarray(prev.R, np.float64), np.ascontiguousarray(prev2.R, np.float64)
    if _numba_available():
        from .assembly import extrapolate_rotations

        R = extrapolate_rotations(R1, R0)
    else:
        R = polar_step((R1 @ R0.transpose(0, 2, 1)) @ R1)
    return R, 2 * prev.t - prev2.t


def polar_step(R: np.ndarray) -> np.ndarray:
    """One Newton-Schulz step of the polar decomposition, ``R (3 I - R^T R) / 2``, of (n, 3, 3) matrices.

    For a product of rotations (orthonormal to rounding, ``|R^T R - I| ~ 1e-16``) the error squares, so
    one step is the rotation nearest to ``R`` (what a batched SVD gives) to rounding, at the cost of two
    3x3 products per matrix. Not for matrices far from orthonormal: the iteration converges only when
    ``|I - R^T R| < 1``.
    """
    G = np.einsum("nki,nkj->nij", R, R, optimize=False)
    G *= -0.5
    G[:, [0, 1, 2], [0, 1, 2]] += 1.5
    return np.einsum("nij,njk->nik", R, G, optimize=False)


def primo_solve(cage: Cage, handle_cells, handle_R, handle_t, soft_points=None, soft_targets=None,
                soft_weight: float = 1.0, init=None, **kwargs) -> PrimoResult:
    """One-shot solve: precompute and solve a single frame; ``kwargs`` go to :meth:`PrimoSolver.solve`."""
    return PrimoSolver(cage, handle_cells, soft_points, soft_weight).solve(handle_R, handle_t, soft_targets, init,
                                                                           **kwargs)
