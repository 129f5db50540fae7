"""PriMO solve: rigid reproduction, monotone energy, constraints, L-BFGS agreement, symmetry,
large deformations, back-ends, bad input."""
import numpy as np
import pytest

from meshes import box_cage
from primo.cage import TrilinearEmbedding, cells_in_box
from primo.constraints import rigid_handle_motion
from primo.energy import rodrigues
from primo.linalg import available_backends
from primo.solver import PrimoSolver, extrapolate, primo_solve


def bar(nx=8, ny=2, nz=2, h=1.0):
    return box_cage((nx, ny, nz), h=h, origin=(-nx * h / 2, -ny * h / 2, -nz * h / 2))


def ends(c):
    x = c.centres[:, 0]
    return np.flatnonzero(x == x.min()), np.flatnonzero(x == x.max())


def motion(c, cells_list, Rs, pivots):
    Rh, th = [], []
    for cells, R, p in zip(cells_list, Rs, pivots):
        r, t = rigid_handle_motion(c, cells, R, pivot=p)
        Rh.append(r)
        th.append(t)
    return np.concatenate(Rh), np.concatenate(th)


@pytest.mark.parametrize("linear", ["pcg", "direct"])
def test_same_rigid_motion_on_every_handle_moves_every_cell_rigidly(linear):
    c = bar(6, 3, 2)
    a, b = ends(c)
    Rg = rodrigues(np.array([0.4, -0.7, 1.1]))
    tg = np.array([2.0, -1.0, 0.5])
    s = PrimoSolver(c, np.r_[a, b], linear=linear)
    Rh, th = motion(c, [a, b], [Rg, Rg], [np.zeros(3)] * 2)
    th = th + tg
    r = s.solve(Rh, th, max_iter=50)
    assert r.energy < 1e-10
    assert np.abs(r.R - Rg).max() < 1e-6
    assert np.allclose(r.t, c.centres @ Rg.T + tg - c.centres, atol=1e-6)


def test_energy_never_increases_and_hard_constraints_hold_exactly():
    c = bar(10, 2, 2)
    a, b = ends(c)
    s = PrimoSolver(c, np.r_[a, b])
    R = rodrigues(np.array([0, 0, np.deg2rad(100)]))
    Rh, th = motion(c, [a, b], [np.eye(3), R], [None, c.centres[b].mean(0)])
    r = s.solve(Rh, th, rel_tol=1e-12)
    assert r.converged and r.iterations > 1
    assert (np.diff(r.energies) <= 0).all()
    assert np.array_equal(r.R[s.handles], Rh) and np.array_equal(r.t[s.handles], th)
    assert r.energy > 1e-6  # a real bend, not a trivial solve
    assert r.time_total > 0 and r.time_assembly > 0 and r.time_solve > 0 and r.backend


def test_soft_constraints_pull_to_their_weight():
    c = bar(8, 2, 2)
    a, b = ends(c)
    q = c.centres[b].mean(0)[None] + np.array([[0.4, 0.0, 0.0]])
    y = q + np.array([[0.0, 2.5, 0.0]])
    gaps = []
    for w in (1e-6, 1e-2, 1e0, 1e3):
        s = PrimoSolver(c, a, soft_points=q, soft_weight=w)
        r = s.solve(np.eye(3), np.zeros(3), soft_targets=y, rel_tol=1e-12)
        assert (np.diff(r.energies) <= 0).all()
        p = s.energy.soft_residuals(r.R, r.t, y)
        gaps.append(np.linalg.norm(p))
    assert all(g1 > g2 for g1, g2 in zip(gaps, gaps[1:]))
    assert gaps[0] > 0.9 * 2.5 and gaps[-1] < 0.05 * 2.5


def test_soft_constraints_alone_are_enough():
    c = bar(5, 2, 2)
    q = c.centres[[0, 3, 7, 12, 19]]
    y = q + np.array([0.3, 0.0, 0.0])
    r = PrimoSolver(c, [], soft_points=q).solve(None, None, soft_targets=y, rel_tol=1e-12)
    assert r.energy < 1e-12
    assert np.allclose(r.t, [0.3, 0, 0], atol=1e-6)


def test_gauss_newton_and_lbfgs_reach_the_same_minimum():
    c = bar(6, 2, 2)
    a, b = ends(c)
    s = PrimoSolver(c, np.r_[a, b], soft_points=c.centres[[10]] + 0.2, soft_weight=0.5)
    R = rodrigues(np.array([0.5, 0.3, 0.8]))
    Rh, th = motion(c, [a, b], [np.eye(3), R], [None, c.centres[b].mean(0)])
    y = c.centres[[10]] + np.array([[0.5, 1.0, -0.3]])
    gn = s.solve(Rh, th, soft_targets=y, rel_tol=1e-14, grad_tol=1e-14, max_iter=500)
    lb = s.solve(Rh, th, soft_targets=y, method="lbfgs", rel_tol=1e-15, max_iter=2000)
    assert lb.linear == "lbfgs"
    assert abs(gn.energy - lb.energy) <= 1e-6 * gn.energy
    assert np.abs(gn.R - lb.R).max() < 1e-3


def test_mirror_symmetric_constraints_give_a_mirror_symmetric_solution():
    c = bar(8, 2, 2)
    a, b = ends(c)
    R = rodrigues(np.array([0, 0, np.deg2rad(60)]))  # bend in the xy-plane: symmetric under z -> -z
    Rh, th = motion(c, [a, b], [np.eye(3), R], [None, np.array([4.0, 0, 0])])
    r = PrimoSolver(c, np.r_[a, b]).solve(Rh, th, rel_tol=1e-13, grad_tol=1e-13)
    S = np.diag([1.0, 1.0, -1.0])
    mirror = c.grid[c.ijk[:, 0], c.ijk[:, 1], c.shape[2] - 1 - c.ijk[:, 2]]
    assert np.allclose(r.R[mirror], S @ r.R @ S, atol=1e-7)
    assert np.allclose(r.t[mirror], r.t @ S, atol=1e-7)


def large_deformation(kind, **solver_kw):
    """The 150-degree bend / 180-degree twist of a 12x2x2 bar in six warm-started frames."""
    c = bar(12, 2, 2)
    a, b = ends(c)
    axis = np.array([0, 0, 1.0]) if kind == "bend150" else np.array([1.0, 0, 0])
    total = np.deg2rad(150 if kind == "bend150" else 180)
    pivot = c.centres[b].mean(0)
    x0 = c.centres[a, 0].max() + c.h / 2  # where the fixed end meets the free cells
    L = pivot[0] - x0
    s = PrimoSolver(c, np.r_[a, b], **solver_kw)
    prev = prev2 = None
    out = []
    for f in range(1, 7):  # animated in six frames, each warm-started from the last
        ang = total * f / 6
        Rh, th = motion(c, [a, b], [np.eye(3), rodrigues(axis * ang)], [None, pivot])
        if kind == "bend150":  # carry the end along a circular arc of the bar's length, tangent at the fixed end
            rho = L / ang
            th[len(a):] += np.array([x0 + rho * np.sin(ang), rho * (1 - np.cos(ang)), 0]) - pivot
        r = s.solve(Rh, th, init=None if prev is None else extrapolate(prev, prev2), rel_tol=1e-8, max_iter=300)
        out.append(r)
        prev2, prev = prev, r
    return c, s, a, b, axis, out


@pytest.mark.parametrize("linear", ["pcg", "direct"])
@pytest.mark.parametrize("kind", ["bend150", "twist180"])
def test_large_deformation_converges_fast_without_inversion(kind, linear):
    c, s, a, b, axis, out = large_deformation(kind, linear=linear)
    for r in out:
        assert r.converged and np.isfinite(r.R).all() and np.isfinite(r.t).all()
        assert (np.diff(r.energies) <= 0).all()
        # exact Hessian (geometric stiffness): Newton's quadratic tail, not Gauss-Newton's linear one
        # (measured: pcg 5-6, direct 3-6 iterations a frame; Gauss-Newton pcg 6-13)
        assert r.iterations <= 8
    r = out[-1]
    assert s.is_local_minimum(r)
    assert (np.linalg.det(r.R) > 0.999999).all()
    emb = TrilinearEmbedding(c, c.centres)
    assert (emb.corner_jacobian_dets(r.R, r.t) > 0).all()
    if kind == "twist180":  # the far end really turned over
        assert np.allclose(r.R[b[0]], rodrigues(axis * np.pi), atol=1e-9)


def test_backends_agree():
    c = bar(6, 3, 2)
    a, b = ends(c)
    R = rodrigues(np.array([0.2, 0.9, 0.1]))
    Rh, th = motion(c, [a, b], [np.eye(3), R], [None, c.centres[b].mean(0)])
    Es = {}
    for be in available_backends():
        for lin in ("pcg", "direct"):
            r = PrimoSolver(c, np.r_[a, b], backend=be, linear=lin).solve(Rh, th, rel_tol=1e-13, grad_tol=1e-13)
            assert r.backend == be
            Es[be, lin] = r.energy
    v = np.array(list(Es.values()))
    assert "splu" in available_backends()  # the pure-SciPy path is always there
    assert np.abs(v - v[0]).max() <= 1e-9 * v[0]


def test_warm_start_from_previous_frame_takes_fewer_iterations():
    c = bar(10, 2, 2)
    a, b = ends(c)
    s = PrimoSolver(c, np.r_[a, b], linear="direct")
    frames = [motion(c, [a, b], [np.eye(3), rodrigues(np.array([0, 0, np.deg2rad(5 * f)]))],
                     [None, c.centres[b].mean(0)]) for f in (1, 2)]
    r1 = s.solve(*frames[0], rel_tol=1e-8)
    cold = s.solve(*frames[1], rel_tol=1e-8)
    warm = s.solve(*frames[1], init=r1, rel_tol=1e-8)
    assert warm.energies[0] < 0.5 * cold.energies[0]
    assert warm.iterations <= cold.iterations
    assert abs(warm.energy - cold.energy) < 1e-6 * cold.energy


def test_bad_input_is_a_clear_error():
    c = bar(4, 2, 2)
    a, b = ends(c)
    with pytest.raises(ValueError, match="no constraint"):
        PrimoSolver(c, [])
    with pytest.raises(ValueError, match="handle_cells: cell index 999 out of range"):
        PrimoSolver(c, [0, 999])
    with pytest.raises(ValueError, match="handle_cells: names no cell"):
        rigid_handle_motion(c, cells_in_box(c, lo=(100, 100, 100)), np.eye(3))
    s = PrimoSolver(c, a, soft_points=c.centres[[5]])
    bad = np.eye(3)
    bad[0, 0] = 1.01
    with pytest.raises(ValueError, match="handle_R: matrix 0 is not a rotation"):
        s.solve(bad, np.zeros(3), soft_targets=c.centres[[5]])
    with pytest.raises(ValueError, match="handle_R: .*not a rotation"):
        s.solve(-np.eye(3), np.zeros(3), soft_targets=c.centres[[5]])  # orthogonal, det -1
    with pytest.raises(ValueError, match="soft_targets: contains NaN"):
        s.solve(np.eye(3), np.zeros(3), soft_targets=np.full((1, 3), np.nan))
    with pytest.raises(ValueError, match="handle_t: contains NaN"):
        s.solve(np.eye(3), np.array([0, np.nan, 0]), soft_targets=c.centres[[5]])
    with pytest.raises(ValueError, match="soft_targets: required"):
        s.solve(np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="method"):
        s.solve(np.eye(3), np.zeros(3), soft_targets=c.centres[[5]], method="newton")
    with pytest.raises(ValueError, match="backend"):
        PrimoSolver(c, a, backend="umfpack")


def test_one_shot_solve():
    c = bar(4, 2, 2)
    a, b = ends(c)
    r = primo_solve(c, np.r_[a, b], np.eye(3), np.r_[np.zeros((4, 3)), np.tile([0.5, 0, 0], (4, 1))])
    assert r.converged and r.energy > 0


def test_newton_beats_gauss_newton_on_the_bend_and_both_reach_the_same_minimum():
    *_, newton = large_deformation("bend150", linear="direct")
    *_, gn = large_deformation("bend150", linear="direct", hessian="gn")
    assert sum(r.iterations for r in newton) < sum(r.iterations for r in gn)
    assert abs(newton[-1].energy - gn[-1].energy) <= 1e-7 * gn[-1].energy


def pushed_bar():
    """A 12-cell bar whose ends are pushed together by 4 cells (the straight state is a saddle: it
    buckles), and a start a rounding away from straight: ``(cage, a, b, handle R, handle t, R0)``."""
    c = bar(12, 1, 1)
    a, b = ends(c)
    Rh = np.tile(np.eye(3), (len(a) + len(b), 1, 1))
    th = np.r_[np.zeros((len(a), 3)), np.tile([-4.0, 0, 0], (len(b), 1))]
    R0 = rodrigues(np.random.default_rng(1).normal(size=(c.n_cells, 3)) * 1e-3)
    return c, a, b, Rh, th, R0


def test_indefinite_hessian_is_escaped_downhill():
    # a 12-cell bar whose ends are pushed together: the straight state is a saddle (it buckles)
    c, a, b, Rh, th, R0 = pushed_bar()
    for linear, probe in (("pcg", False), ("direct", False), ("pcg", True)):
        s = PrimoSolver(c, np.r_[a, b], linear=linear, probe=probe)
        straight = s.solve(Rh, th, max_iter=0)
        assert not s.is_local_minimum(straight)
        r = s.solve(Rh, th, init=(R0, np.zeros((c.n_cells, 3))), rel_tol=1e-12, max_iter=60)
        assert r.converged and (np.diff(r.energies) <= 0).all()
        assert r.extra["negative_curvature_steps"] > 0
        assert r.energy < 0.02 * straight.energy


def test_saddle_probe_leaves_a_symmetric_saddle_that_pcg_alone_stops_at():
    # the bar pushed together from the exactly straight state: the gradient has no bending component, so
    # CG's Krylov space never meets the buckling mode and Newton-CG stops at the saddle on its decrement
    # test; the probe (LOBPCG on the exact Hessian from a random start) finds the negative curvature
    c = bar(12, 1, 1)
    a, b = ends(c)
    Rh = np.tile(np.eye(3), (len(a) + len(b), 1, 1))
    th = np.r_[np.zeros((len(a), 3)), np.tile([-1.0, 0, 0], (len(b), 1))]
    plain = PrimoSolver(c, np.r_[a, b]).solve(Rh, th, rel_tol=1e-6, grad_tol=1e-14)
    probed = PrimoSolver(c, np.r_[a, b], probe=True).solve(Rh, th, rel_tol=1e-6, grad_tol=1e-14)
    assert plain.extra["saddle_escapes"] == 0 and probed.extra["saddle_escapes"] >= 1
    assert probed.converged and (np.diff(probed.energies) <= 0).all()
    assert probed.energy < 0.6 * plain.energy


# ----------------------------------------------------------------------- honest convergence (issue 9)

def crawl_case():
    # one end fixed, a soft point on the other end pulled 20 cell sizes away with a stiff weight: the exact
    # Hessian is indefinite almost everywhere on the way and Newton-CG crawls; a relative-decrease rule
    # would call many of those tiny steps "converged"
    c = box_cage((12, 3, 3), h=1.0, origin=(-6, -1.5, -1.5))
    x = c.centres[:, 0]
    a = np.flatnonzero(x == x.min())
    q = c.centres[[np.argmax(x)]] + 0.3
    return c, a, q, q + np.array([[20.0, 6.0, 0.0]])


def test_a_crawling_solve_is_reported_not_converged():
    c, a, q, y = crawl_case()
    # the rest-state preconditioner for good: the refreshed one (the default) walks out of this crawl
    s = PrimoSolver(c, a, soft_points=q, soft_weight=1e6, precond="rest")
    r = s.solve(np.eye(3), np.zeros(3), soft_targets=y, rel_tol=1e-6, max_iter=30)
    # an upper bound of the minimum: plain Gauss-Newton with direct solves, many iterations
    ref = PrimoSolver(c, a, soft_points=q, soft_weight=1e6, linear="direct", hessian="gn").solve(
        np.eye(3), np.zeros(3), soft_targets=y, rel_tol=1e-12, max_iter=300)
    assert r.energy > 10 * ref.energy  # the case really is far from its minimum after 30 iterations
    assert not r.converged and r.stop_reason == "max_iter"
    reason, dec = s.first_order_test(r.R, r.t, y, rel_tol=1e-6)
    assert reason is None and dec > 1e-6


def test_projected_steps_walk_where_newton_cg_crawls():
    c, a, q, y = crawl_case()
    ref = PrimoSolver(c, a, soft_points=q, soft_weight=1e6, linear="direct", hessian="gn").solve(
        np.eye(3), np.zeros(3), soft_targets=y, rel_tol=1e-12, max_iter=300)
    s = PrimoSolver(c, a, soft_points=q, soft_weight=1e6, projected=True)
    # 80 iterations: the walk's path (47 of 50 steps along negative curvature) follows rounding, 1.10 or 1.035
    # after 50 depending on the last bits of the assembly; plain Newton-CG is at 1041 after 50
    r = s.solve(np.eye(3), np.zeros(3), soft_targets=y, rel_tol=1e-6, max_iter=80)
    assert r.extra["projected_steps"] > 0 and (np.diff(r.energies) <= 0).all()
    assert r.energy < 1.05 * ref.energy
    assert not r.converged or r.energy <= ref.energy * (1 + 1e-6)


def test_converged_means_a_first_order_criterion_holds():
    c = bar(10, 2, 2)
    a, b = ends(c)
    Rh, th = motion(c, [a, b], [np.eye(3), rodrigues(np.array([0, 0, 1.2]))], [None, c.centres[b].mean(0)])
    for linear in ("pcg", "direct"):
        s = PrimoSolver(c, np.r_[a, b], linear=linear)
        r = s.solve(Rh, th, rel_tol=1e-8)
        assert r.converged and r.stop_reason == "decrement"
        ref = s.solve(Rh, th, init=r, rel_tol=1e-15, grad_tol=1e-14)
        assert ref.energy <= r.energy <= ref.energy * (1 + 1e-8)
        reason, dec = s.first_order_test(r.R, r.t, rel_tol=1e-8)
        assert reason in ("decrement", "gradient") and dec <= 1e-8


def test_every_stop_reason_is_documented_and_classified():
    from primo.solver import CONVERGED_STOPS, STOP_REASONS, STOP_RULES

    assert set(STOP_RULES) == set(STOP_REASONS)
    assert CONVERGED_STOPS == {"zero_energy", "gradient", "decrement", "no_free_cells"}
    assert all(isinstance(ok, bool) and len(text) > 20 for ok, text in STOP_REASONS.values())
    assert "rel_decrease" not in STOP_REASONS  # a small decrease alone is not convergence


def test_lbfgs_honours_max_iter_and_reports_its_real_stop():
    c = bar(6, 2, 2)
    a, b = ends(c)
    s = PrimoSolver(c, np.r_[a, b])
    Rh, th = motion(c, [a, b], [np.eye(3), rodrigues(np.array([0.5, 0.3, 0.8]))], [None, c.centres[b].mean(0)])
    for cap in (1, 5):
        r = s.solve(Rh, th, method="lbfgs", max_iter=cap)
        assert r.iterations <= cap and r.stop_reason == "max_iter" and not r.converged
    r = s.solve(Rh, th, method="lbfgs", rel_tol=1e-10, max_iter=5000)
    gn = s.solve(Rh, th, rel_tol=1e-12)
    assert r.converged == (r.stop_reason in ("decrement", "gradient"))
    assert r.energy <= gn.energy * (1 + 1e-6) or not r.converged


def test_non_finite_energy_is_an_error_never_a_result():
    from primo.solver import NonFiniteEnergyError

    c = bar(4, 2, 2)
    a, _ = ends(c)
    s = PrimoSolver(c, a, soft_points=c.centres[[5]], soft_weight=1.0)
    huge = c.centres[[5]] + 1e200  # finite input whose squared distance overflows
    for method in ("gn", "lbfgs"):
        with pytest.raises(NonFiniteEnergyError, match="energy"):
            s.solve(np.eye(3), np.zeros(3), soft_targets=huge, method=method)


def test_big_drag_on_the_armadillo_converges_or_says_not(tmp_path):
    # issue 9's case: built-in armadillo, torso and right shin fixed, vertex 4517 dragged from its rest
    # position to x + 100 over the frames with weight 1e6. Frame 1 asks for a 4.3-unit stretch of a
    # 2-unit model. The run must either reach the minimum (within 1e-6 of a tight reference; here: of an
    # upper bound of it from L-BFGS, which suffices to refute a false claim) or report not converged.
    import textwrap

    from primo.models.catalogue import character_model
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene

    x, y, z = (float(v) for v in character_model("armadillo").V[4517])
    f = tmp_path / "drag.toml"
    f.write_text(textwrap.dedent(f"""
            [model]
            character = "armadillo"
            [cage]
            cells = 24
            [embedding]
            method = "trilinear"
            [animation]
            frames = 24
            fixed = ["torso", "right_shin"]
            [[animation.drag]]
            vertex = 4517
            frames = [0, 23]
            targets = [[{x!r}, {y!r}, {z!r}], [{x + 100!r}, {y!r}, {z!r}]]
            weight = 1e6
            """))
    P = pipeline_precompute(load_scene(f))
    frames = [P.frame(k) for k in range(2)]
    assert frames[0].converged and frames[0].energy < 1e-20
    fr = frames[1]
    Rb = P.pose_R[1][P.handle_bone]
    cc = P.cage.centres[P.handle_cells]
    ht = np.einsum("kij,kj->ki", Rb, cc) + P.pose_t[1][P.handle_bone] - cc
    bound = P.solver.solve(Rb, ht, P.soft_targets[1], method="lbfgs", rel_tol=1e-12, max_iter=1000).energy
    assert np.isfinite(fr.energy) and bound < 10.0
    assert fr.converged == (fr.stop_reason in ("decrement", "gradient", "zero_energy"))
    assert not fr.converged or fr.energy <= bound * (1 + 1e-6), (fr.stop_reason, fr.energy, bound)


# ----------------------------------------------------------------------- extrapolation (issue 12)

def test_polar_extrapolation_matches_the_svd_projection():
    from primo.solver import PrimoResult, polar_step

    rng = np.random.default_rng(5)
    n = 500
    R0 = rodrigues(rng.normal(size=(n, 3)) * 2.0)
    R1 = rodrigues(rng.normal(size=(n, 3)) * 0.3) @ R0
    res = [PrimoResult(R=R, t=rng.normal(size=(n, 3)), energies=np.zeros(1), iterations=0, stop_reason="gradient")
           for R in (R0, R1)]
    R, t = extrapolate(res[1], res[0])
    X = (R1 @ R0.transpose(0, 2, 1)) @ R1
    U, _, Vt = np.linalg.svd(X)
    assert (np.linalg.det(U @ Vt) > 0).all()
    assert np.abs(R - U @ Vt).max() <= 4e-15
    assert np.abs(polar_step(X) - U @ Vt).max() <= 4e-15
    assert np.abs(np.einsum("nki,nkj->nij", R, R) - np.eye(3)).max() <= 2e-15
    assert np.allclose(t, 2 * res[1].t - res[0].t, rtol=0, atol=0)
    # constant angular velocity is extrapolated exactly: exp(2w) R from exp(w) R and R
    w = rng.normal(size=(n, 3)) * 0.2
    Ra = [PrimoResult(R=rodrigues(k * w) @ R0, t=np.zeros((n, 3)), energies=np.zeros(1), iterations=0,
                      stop_reason="gradient") for k in (1, 2)]
    assert np.abs(extrapolate(Ra[1], Ra[0])[0] - rodrigues(3 * w) @ R0).max() <= 1e-14
    assert extrapolate(Ra[1], None)[0] is Ra[1].R



def stale_pcg_case(cg_maxiter):
    """A bar's solver whose preconditioner is stale (the rest factor, every cell rotated by about 0.4 at
    random), its Gauss-Newton matrix there and a right-hand side, CG set to a tolerance it cannot meet:
    ``(c, fixed cells, moved cells, solver, R, data, b)``."""
    c = bar(8, 2, 2)
    a, b_ = ends(c)
    # a double-precision factor: a single-precision one is linear and symmetric only to 1e-7
    s = PrimoSolver(c, np.r_[a, b_], hessian="gn", precond="rest", cg_maxiter=cg_maxiter, precond_single=False)
    R = rodrigues(np.random.default_rng(3).normal(size=(c.n_cells, 3)) * 0.4)
    data = s._bsr(R)
    b = np.random.default_rng(4).normal(size=6 * len(s.free))
    s._eta, s._dec_target = 1e-14, 0.0
    return c, a, b_, s, R, data, b


def test_pcg_decrement_identity_and_estimate():
    # for a CG iterate x with residual r (b = -g), lambda^2 = b^T H^-1 b = b.x + r^T H^-1 r exactly (r is
    # orthogonal to x); the stopping test's estimate replaces r^T H^-1 r by r.z. Checked against a dense
    # solve, with a stale preconditioner (rest factor, cells rotated) and CG cut short after two steps
    c, a, b_, s, R, data, b = stale_pcg_case(2)
    H = s.pattern.bsr(data).toarray()
    x, k, neg = s._pcg(data, b, R[s.free])
    assert k == 2 and not neg
    r = b - H @ x
    exact = float(b @ np.linalg.solve(H, b))
    assert abs(float(b @ x) + float(r @ np.linalg.solve(H, r)) - exact) <= 1e-9 * exact
    assert float(b @ x) < s._dec  # the estimate adds the residual's part to CG's lower bound


def test_pcg_converged_solves_pass_the_tight_first_order_test():
    # a solve that says "decrement" with PCG (estimate, early CG exit) is confirmed by the certificate's
    # tight solve at its end point, on the bend of the large-deformation test
    *_, s, a, b, axis, out = large_deformation("bend150")
    for r in out:
        assert r.stop_reason in ("decrement", "gradient")
        reason, dec = s.first_order_test(r.R, r.t, rel_tol=1e-7)
        assert reason is not None and dec <= 1e-7


def test_a_negative_curvature_step_of_the_wrong_sign_is_turned_downhill():
    # The elephant's frames 235, 313 and 375 ended on a line-search failure: PCG met negative curvature
    # after an iterate with b.x < 0 (an indefinite matrix), so the step pointed uphill. A direction of
    # negative curvature is one with either sign: the solver takes the descending one. Forced here by
    # flipping every negative-curvature step the linear solve returns.
    c, a, b, Rh, th, R0 = pushed_bar()
    s = PrimoSolver(c, np.r_[a, b], linear="pcg")
    ref = s.solve(Rh, th, init=(R0, np.zeros((c.n_cells, 3))), rel_tol=1e-12, max_iter=60)
    step = s._step
    flipped = []

    def uphill(*args):
        d, k, neg = step(*args)
        if neg:
            flipped.append(k)
            return -d, k, neg
        return d, k, neg

    s._step = uphill
    r = s.solve(Rh, th, init=(R0, np.zeros((c.n_cells, 3))), rel_tol=1e-12, max_iter=60)
    assert flipped and r.converged and (np.diff(r.energies) <= 0).all()
    assert abs(r.energy - ref.energy) <= 1e-6 * ref.energy


def test_a_newton_step_whose_cg_ran_out_of_steps_never_ends_the_solve():
    # CG is cut at cg_maxiter steps a Newton step (primo.solver.NEWTON_CG_STEPS by default); its iterate is
    # then a descent direction but its decrement estimate certifies nothing: the solve goes on
    c, a, b_, s, R, data, b = stale_pcg_case(1)
    s._pcg(data, b, R[s.free])
    assert s._truncated
    s._eta = 1e-3
    _, k, _ = s._full_solve(data, -b, R, None, np.zeros((c.n_cells, 3)))  # the certificate's: FULL_SOLVE_CG_STEPS
    assert 1 < k < 50 and not s._truncated and not s._full
    # a solve whose decrement estimate always says "converged": only a step whose CG met its tolerance may end it
    Rh, th = motion(c, [a, b_], [np.eye(3), rodrigues(np.array([0, 0, 1.0]) * 1.2)], [None, c.centres[b_].mean(0)])
    said = []
    pcg = s._pcg

    def optimistic(*args, **kw):
        out = pcg(*args, **kw)
        said.append(s._truncated)
        s._dec = 0.0
        return out

    s._pcg = optimistic
    r = s.solve(Rh, th, init=(R, np.zeros((c.n_cells, 3))), rel_tol=1e-8, max_iter=40)  # far from the rest factor
    assert said[0] and r.iterations > 1  # the first step's CG ran out: it did not end the solve
    assert r.stop_reason != "decrement" or not said[-1]


def test_the_first_order_test_solves_in_full_whatever_the_newton_steps_cg_cap():
    *_, s, a, b, axis, out = large_deformation("bend150", cg_maxiter=1)
    s1 = large_deformation("bend150")[1]
    r = out[2]
    R = r.R.copy()
    R[s.free] = rodrigues(np.random.default_rng(5).normal(size=(len(s.free), 3)) * 0.05) @ R[s.free]  # not converged
    reason, dec = s.first_order_test(R, r.t, rel_tol=1e-8)
    reason1, dec1 = s1.first_order_test(R, r.t, rel_tol=1e-8)
    assert reason is None and 1e-6 < dec < np.inf
    assert dec == pytest.approx(dec1, rel=1e-4)  # both CG solves run to the certificate's tolerance
