"""Editing without a skeleton: region handles, their keyframes, weights, domains and bad specs."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from meshes import box_cage, capsule_bar
from primo.energy import CouplingEnergy, rodrigues
from primo.errors import InputError
from primo.handles import soft_point_weights
from primo.pipeline import pipeline_precompute
from primo.run import run_scene, write_mesh
from primo.scene import load_scene

BAR = """
[scene]
name = "bar"
[model]
mesh = "bar.obj"
[cage]
cells = 12
[embedding]
centres = 60
[animation]
frames = 4
[output]
dir = "out"
meshes = "none"
pictures = [3]
"""

TIP = """
[[animation.handles]]
name = "tip"
centre = [4.0, 0.0, 0.0]
radius = 0.6
frames = [0, 3]
"""

ROOT = """
[[animation.handles]]
name = "root"
box = [[-1.0, -1.0, -1.0], [0.8, 1.0, 1.0]]
fixed = true
"""


@pytest.fixture
def bar(tmp_path):
    V, F = capsule_bar(4.0, 0.5, 16, 40)
    write_mesh(tmp_path / "bar.obj", V, F)

    def make(*tables, name="bar.toml"):
        p = tmp_path / name
        p.write_text(textwrap.dedent(BAR) + "".join(textwrap.dedent(t) for t in tables))
        return p

    return make


def _cell_motion(pipe, r, cells):
    """The solved rigid motion of ``cells`` applied to their rest centres."""
    c = pipe.cage.centres[cells]
    return np.einsum("kij,kj->ki", r.R[cells], c - c) + c + r.t[cells]


def test_mesh_only_scene_with_sphere_handle_and_box_fixed_region_runs(bar, tmp_path):
    p = bar(TIP + "offsets = [[0, 0, 0], [0, 0.8, 0]]\n", ROOT)
    scene = load_scene(p)
    s = run_scene(scene, progress=False)
    assert s["bones"] == 0 and s["converged"]
    assert (tmp_path / "out" / "frames.png").is_file()
    pipe = pipeline_precompute(scene)
    root, tip = pipe.regions.handles[1], pipe.regions.handles[0]
    assert len(root.cells) and len(tip.cells) and not set(root.cells) & set(tip.cells)
    for f in range(4):
        r = pipe.frame(f)
    assert np.abs(r.R[root.cells] - np.eye(3)).max() == 0 and np.abs(r.t[root.cells]).max() == 0
    tipv = tip.vertices
    assert 0.5 < r.V[tipv, 1].mean() < 0.85  # the surface follows the tip's cells up
    # the held cells are exact; the embedding interpolates between centres, so their vertices nearly so
    assert np.abs(r.V[root.vertices] - pipe.model.V[root.vertices]).max() < 0.05


@pytest.mark.parametrize("kind", ["offsets", "targets", "rigid"])
def test_keyframes_give_the_motion_they_say_on_hard_handles(bar, kind):
    up = np.array([0.0, 0.6, 0.3])
    if kind == "offsets":
        keys = f"offsets = [[0, 0, 0], {up.tolist()}]\n"
    elif kind == "targets":
        keys = f"targets = [[4.0, 0.0, 0.0], {(np.array([4.0, 0, 0]) + up).tolist()}]\n"
    else:
        keys = f"offsets = [[0, 0, 0], {up.tolist()}]\nrotations = [[0, 0, 0], [0, 0, 60]]\npivot = [3.5, 0, 0]\n"
    pipe = pipeline_precompute(load_scene(bar(TIP + keys, ROOT)))
    tip = pipe.regions.handles[0]
    pivot = np.array([3.5, 0, 0]) if kind == "rigid" else np.array([4.0, 0, 0])
    np.testing.assert_array_equal(tip.pivot, pivot)
    c = pipe.cage.centres[tip.cells]
    for f in range(4):
        r = pipe.frame(f)
        s = f / 3
        Rf = rodrigues(np.array([0, 0, np.deg2rad(60 * s)])) if kind == "rigid" else np.eye(3)
        want = (c - pivot) @ Rf.T + pivot + s * up
        np.testing.assert_allclose(r.R[tip.cells], np.broadcast_to(Rf, (len(c), 3, 3)), atol=1e-12)
        np.testing.assert_allclose(_cell_motion(pipe, r, tip.cells), want, atol=1e-12)
        # every point of a handle cell moves by the same rigid map, not only its centre
        corner = c + 0.25 * pipe.cage.h
        got = np.einsum("kij,kj->ki", r.R[tip.cells], corner - c) + c + r.t[tip.cells]
        np.testing.assert_allclose(got, (corner - pivot) @ Rf.T + pivot + s * up, atol=1e-12)


def test_targets_and_offsets_agree(bar):
    a = pipeline_precompute(load_scene(bar(TIP + "offsets = [[0, 0, 0], [0, 0.5, 0]]\n", ROOT, name="a.toml")))
    b = pipeline_precompute(load_scene(bar(TIP + "targets = [[4, 0, 0], [4, 0.5, 0]]\n", ROOT, name="b.toml")))
    np.testing.assert_allclose(a.frame(3).V, b.frame(3).V, atol=1e-12)


def test_first_absolute_target_away_from_rest_is_refused_unless_it_jumps(bar):
    # offsets written as targets: the classic mistake (the hand yanked towards the origin)
    p = bar(TIP + "targets = [[0, 0, 0], [0, 0.5, 0]]\n", ROOT)
    with pytest.raises(InputError) as e:
        pipeline_precompute(load_scene(p))
    msg = str(e.value)
    assert "[[animation.handles]] #1 targets" in msg and "jump = true" in msg and "\n" not in msg
    pipe = pipeline_precompute(load_scene(bar(TIP + "targets = [[4, 0.2, 0], [4, 0.5, 0]]\njump = true\n", ROOT,
                                              name="j.toml")))
    np.testing.assert_allclose(_cell_motion(pipe, pipe.frame(0), pipe.regions.handles[0].cells)[:, 1]
                               - pipe.cage.centres[pipe.regions.handles[0].cells][:, 1], 0.2, atol=1e-12)


def test_first_drag_target_is_checked_and_drags_take_offsets(bar):
    drag = "[[animation.drag]]\npoint = [3.9, 0.0, 0.0]\nframes = [0, 3]\n"
    with pytest.raises(InputError, match=r"\[\[animation.drag\]\] #1 targets: .*jump = true"):
        pipeline_precompute(load_scene(bar(ROOT, drag + "targets = [[0, 0, 0], [0, 0, 1]]\n")))
    pipe = pipeline_precompute(load_scene(bar(ROOT, drag + "offsets = [[0, 0, 0], [0, 0, 1]]\n", name="o.toml")))
    np.testing.assert_allclose(pipe.soft_targets[:, 0], [[3.9, 0, 0], [3.9, 0, 1 / 3], [3.9, 0, 2 / 3], [3.9, 0, 1]])
    with pytest.raises(InputError, match=r"drag\]\] #1 targets: give targets .* or offsets"):
        load_scene(bar(ROOT, drag + "targets = [[3.9, 0, 0], [3.9, 0, 1]]\noffsets = [[0, 0, 0], [0, 0, 1]]\n",
                       name="both.toml"))


def test_stiffer_handle_lands_closer_to_its_target(bar):
    # the bar held in its middle, both ends pulled up alike by soft handles of weights 100 and 0.1
    mid = "[[animation.handles]]\nname = \"mid\"\nbox = [[1.6, -1, -1], [2.4, 1, 1]]\nfixed = true\n"
    ends = ("[[animation.handles]]\nname = \"{n}\"\ncentre = [{x}, 0, 0]\nradius = 0.6\nframes = [0, 3]\n"
            "offsets = [[0, 0, 0], [0, 1.0, 0]]\nweight = {w}\n")
    p = bar(mid, ends.format(n="stiff", x=4.0, w=100.0), ends.format(n="soft", x=0.0, w=0.1))
    pipe = pipeline_precompute(load_scene(p))
    for f in range(4):
        r = pipe.frame(f)
    from primo.cage import rigid_transform_points

    miss = {}
    for h in pipe.regions.handles[1:]:
        got = rigid_transform_points(pipe.cage, r.R, r.t, h.points)
        miss[h.name] = float(np.linalg.norm(got - h.move(3, h.points), axis=1).mean())
    # measured: 1.6e-4 and 0.049 of the 1.0 pull (bending half the bar costs little of the mean coupling energy)
    assert miss["stiff"] < 1e-3 and miss["soft"] > 0.02 and 100 * miss["stiff"] < miss["soft"]


def test_soft_term_with_mixed_weights_matches_its_formula_and_finite_differences():
    cage = box_cage((3, 3, 2), h=0.7)
    rng = np.random.default_rng(0)
    P = cage.centres[[0, 4, 7, 9]] + 0.1
    lam = np.array([0.5, 20.0, 1.0, 3.0])
    en = CouplingEnergy(cage, soft_points=P, soft_weight=lam)
    n = cage.n_cells
    R = rodrigues(rng.normal(scale=0.4, size=(n, 3)))
    t = rng.normal(scale=0.2, size=(n, 3))
    y = P + rng.normal(size=P.shape)
    # the formula: coupling + 1/(s h^2) sum_q lambda_q |T(q) - y_q|^2
    r = en.soft_residuals(R, t, y)
    want = CouplingEnergy(cage).value(R, t) + (lam * (r * r).sum(1)).sum() / (len(P) * cage.h ** 2)
    assert np.isclose(en.value(R, t, y), want, rtol=1e-13)
    # one shared weight is the same as that weight for every point
    assert np.isclose(CouplingEnergy(cage, P, 2.0).value(R, t, y), CouplingEnergy(cage, P, np.full(4, 2.0)).value(R, t, y),
                      rtol=1e-14)
    E, g, K = en.value_and_gradient(R, t, y, geometric=True)
    eps = 1e-6
    gfd = np.zeros_like(g)
    for i in range(n):
        for a in range(6):
            d = np.zeros(6)
            d[a] = eps
            Rp, Rm, tp, tm = R.copy(), R.copy(), t.copy(), t.copy()
            Rp[i], Rm[i] = rodrigues(d[:3]) @ R[i], rodrigues(-d[:3]) @ R[i]
            tp[i], tm[i] = t[i] + d[3:], t[i] - d[3:]
            gfd[i, a] = (en.value(Rp, tp, y) - en.value(Rm, tm, y)) / (2 * eps)
    assert np.abs(g - gfd).max() < 1e-6 * max(1.0, np.abs(g).max())
    # Gauss-Newton blocks: the soft part of the diagonal scales with each point's weight
    D1, _ = en.hessian_blocks(R)
    D0, _ = CouplingEnergy(cage).hessian_blocks(R)
    dD = D1 - D0
    c = en.sc
    for q in range(len(P)):
        solo = CouplingEnergy(cage, P[[q]], lam[q] / len(P)).hessian_blocks(R)[0] - D0
        assert np.abs(solo[np.arange(n) != c[q]]).max() == 0
    total = sum(CouplingEnergy(cage, P[[q]], lam[q] / len(P)).hessian_blocks(R)[0] - D0 for q in range(len(P)))
    np.testing.assert_allclose(dD, total, atol=1e-12 * np.abs(D1).max())
    # the compiled loops (primo.assembly) agree with the numpy reference on mixed weights
    pytest.importorskip("numba")
    ec, en_ = CouplingEnergy(cage, P, lam, compiled=True), CouplingEnergy(cage, P, lam, compiled=False)
    for x, z in zip(ec.value_and_gradient(R, t, y, geometric=True), en_.value_and_gradient(R, t, y, geometric=True)):
        np.testing.assert_allclose(x, z, rtol=1e-12, atol=1e-12 * np.abs(z).max())
    for x, z in zip(ec.hessian_blocks(R), en_.hessian_blocks(R)):
        np.testing.assert_allclose(x, z, rtol=1e-12, atol=1e-12 * np.abs(z).max())
    with pytest.raises(ValueError, match="soft_weight"):
        CouplingEnergy(cage, P, np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="soft_weight"):
        CouplingEnergy(cage, P, np.array([1.0, 2.0, -1.0, 1.0]))


def test_group_weights_do_not_depend_on_group_sizes():
    lam = soft_point_weights(np.array([2.0, 2.0, 2.0, 5.0]), np.array([0, 0, 0, 1]))
    s = 4
    # group term = 1/s sum_{q in g} lambda_q = w_g
    assert np.isclose(lam[:3].sum() / s, 2.0) and np.isclose(lam[3:].sum() / s, 5.0)
    # one group is the plain shared weight (the old drag semantics)
    np.testing.assert_allclose(soft_point_weights(np.full(3, 1.5), np.zeros(3, int)), 1.5)


def test_no_weights_fall_back_to_one_domain_or_split_by_handles(bar):
    p = bar(TIP + "offsets = [[0, 0, 0], [0, 0.5, 0]]\n", ROOT)
    p.write_text(p.read_text().replace("centres = 60", "centres = 60\ndomains = \"one\""))
    pipe = pipeline_precompute(load_scene(p))
    assert pipe.model.W.shape == (pipe.model.n_vertices, 1) and pipe.embedding.partition.n_domains == 1
    # one handle and a drag: nothing to split by, one domain
    drag = "[[animation.drag]]\npoint = [3.9, 0.0, 0.0]\nframes = [0, 3]\noffsets = [[0, 0, 0], [0, 0, 1]]\n"
    pipe = pipeline_precompute(load_scene(bar(ROOT, drag, name="d.toml")))
    assert pipe.model.W.shape == (pipe.model.n_vertices, 1)
    p2 = bar(TIP + "offsets = [[0, 0, 0], [0, 0.5, 0]]\n", ROOT, name="h.toml")  # auto: by handles
    pipe = pipeline_precompute(load_scene(p2))
    W = pipe.model.W
    assert W.shape[1] == 2 and np.all(W.sum(1) == 1)
    tip, root = pipe.regions.handles
    assert (W[tip.vertices].argmax(1) == W[tip.vertices[0]].argmax()).all()
    assert (W[root.vertices].argmax(1) != W[tip.vertices[0]].argmax()).all()
    # the split falls between the two regions, through the bar's middle
    x = pipe.model.V[:, 0]
    lab = W.argmax(1)
    assert set(lab[x < 1.0]) == {lab[root.vertices[0]]} and set(lab[x > 3.2]) == {lab[tip.vertices[0]]}
    r = pipe.frame(3)
    assert np.isfinite(r.V).all()


def test_mesh_with_bone_keys_but_no_skeleton_is_refused(bar):
    p = bar(ROOT, "[[animation.keys]]\nbone = 0\nframes = [0, 3]\nrotations = [[0, 0, 0], [0, 0, 30]]\n")
    with pytest.raises(InputError, match=r"\[model\] skeleton: bone keys"):
        load_scene(p)
    p = bar(ROOT, name="n.toml")
    p.write_text(p.read_text().replace('mesh = "bar.obj"', 'mesh = "bar.obj"\nbone_names = ["a"]'))
    with pytest.raises(InputError, match=r"\[model\] bone_names: needs a skeleton"):
        load_scene(p)


BAD = [
    ('name = "a"\nfixed = true\n', "#1 region: give exactly one of"),
    ('centre = [4, 0, 0]\nradius = 0.5\nvertices = [1, 2]\nfixed = true\n', "#1 region: give exactly one of vertices"),
    ('centre = [4, 0, 0]\nfixed = true\n', "#1 radius: a sphere needs both"),
    ('centre = [4, 0, 0]\nradius = -1.0\nfixed = true\n', "#1 radius: must be positive"),
    ('centre = [4, 0, 0]\nradius = "big"\nfixed = true\n', "#1 radius: must be a number"),
    ('box = [[1, 1, 1], [0, 2, 2]]\nfixed = true\n', "#1 box: the first corner must be below"),
    ('box = [[1, 1, 1]]\nfixed = true\n', "#1 box: must be two corners"),
    ('vertices = [-3]\nfixed = true\n', "#1 vertices: vertex indices must be 0 or more"),
    ('vertices = [1]\ngroup_id = 2\nfixed = true\n', "#1 group_id: only goes with group"),
    ('group = "nope.dmat"\nfixed = true\n', "#1 group: no such file"),
    ('vertices = [1]\nfixed = true\nframes = [0, 3]\noffsets = [[0, 0, 0], [1, 0, 0]]\n', "#1 fixed: a fixed handle takes no"),
    ('vertices = [1]\n', "#1 frames: missing"),
    ('vertices = [1]\nframes = [0, 3]\n', "#1 targets: give targets"),
    ('vertices = [1]\nframes = [0, 3]\ntargets = [[0, 0, 0], [1, 0, 0]]\noffsets = [[0, 0, 0], [1, 0, 0]]\n',
     "#1 offsets: give targets"),
    ('vertices = [1]\nframes = [0, 3]\noffsets = [[0, 0, 0]]\n', "#1 offsets: 2 frames but 1 offsets"),
    ('vertices = [1]\nframes = [3, 0]\noffsets = [[0, 0, 0], [1, 0, 0]]\n', "#1 frames: must be non-negative and strictly"),
    ('vertices = [1]\nframes = [0, 3]\nrotations = [[0, 0, 0], [1, 0, 0]]\nrotation_mode = "quat"\n', "#1 rotation_mode:"),
    ('vertices = [1]\nfixed = true\nweight = 0.0\n', "#1 weight: must lie in (0, 1e+06]"),
    ('vertices = [1]\nfixed = true\nweight = 1e8\n', "#1 weight: must lie in (0, 1e+06]"),
    ('vertices = [1]\nfixed = true\njump = true\n', "#1 jump: only goes with targets"),
    ('vertices = [1]\nfixed = true\nwieght = 2.0\n', "#1 wieght: unknown key (did you mean 'weight'?)"),
]


@pytest.mark.parametrize("body, expect", BAD)
def test_bad_handle_specs_are_one_line_input_errors_naming_the_key(bar, body, expect):
    p = bar("[[animation.handles]]\n" + body)
    with pytest.raises(InputError) as e:
        load_scene(p)
    msg = str(e.value)
    assert "[[animation.handles]] " + expect in msg, msg
    assert "\n" not in msg and msg.startswith(str(p))


@pytest.mark.parametrize("body, expect", [
    ('vertices = [100000]\nfixed = true\n', "#1 vertices: vertex 100000 out of range"),
    ('centre = [40, 0, 0]\nradius = 0.5\nfixed = true\n', "#1 centre: the region holds no vertex and no cell"),
    ('name = "twice"\ncentre = [0, 0, 0]\nradius = 0.9\nfixed = true\n', "#2 region: "),
])
def test_bad_handles_found_with_the_model(bar, body, expect):
    p = bar(ROOT, "[[animation.handles]]\n" + body)  # the tested handle is #2, after the root
    with pytest.raises(InputError) as e:
        pipeline_precompute(load_scene(p))
    msg = str(e.value)
    assert "[[animation.handles]] " + expect.replace("#1", "#2") in msg, msg
    assert "\n" not in msg


def test_vertex_group_files(bar, tmp_path):
    from primo.models.io import read_mesh

    V, _ = read_mesh(tmp_path / "bar.obj")
    ids = np.where(V[:, 0] < 0.5, 1, np.where(V[:, 0] > 3.5, 0, -1))
    (tmp_path / "sel.dmat").write_text(f"1 {len(V)}\n" + "\n".join(map(str, ids)) + "\n")
    (tmp_path / "tip.txt").write_text(" ".join(map(str, np.flatnonzero(ids == 0))))
    p = bar('[[animation.handles]]\ngroup = "sel.dmat"\ngroup_id = 1\nfixed = true\n',
            '[[animation.handles]]\ngroup = "tip.txt"\nframes = [0, 3]\noffsets = [[0, 0, 0], [0, 0.5, 0]]\n')
    pipe = pipeline_precompute(load_scene(p))
    root, tip = pipe.regions.handles
    np.testing.assert_array_equal(root.vertices, np.flatnonzero(ids == 1))
    np.testing.assert_array_equal(tip.vertices, np.flatnonzero(ids == 0))
    np.testing.assert_allclose(tip.pivot, V[ids == 0].mean(0))
    p = bar('[[animation.handles]]\ngroup = "sel.dmat"\nfixed = true\n', name="noid.toml")
    with pytest.raises(InputError, match=r"#1 group: sel.dmat holds ids \[0.0, 1.0\]; say which with group_id"):
        pipeline_precompute(load_scene(p))
    (tmp_path / "short.dmat").write_text("1 3\n0\n1\n0\n")
    p = bar('[[animation.handles]]\ngroup = "short.dmat"\nfixed = true\n', name="short.toml")
    with pytest.raises(InputError, match=r"#1 group: short.dmat has shape 3 x 1, expected"):
        pipeline_precompute(load_scene(p))


def test_knight_and_armadillo_scenes_load():
    root = Path(__file__).resolve().parents[1] / "scenes"
    for name in ("knight.toml", "armadillo_handles.toml"):
        try:
            s = load_scene(root / name)
        except InputError as exc:
            if "no such file" in str(exc):
                pytest.skip(f"needs ../shared/data ({exc})")
            raise
        assert s.animation.handles and s.model.skeleton is None


def test_cli_refuses_a_jumping_target_in_one_line_and_info_lists_handles(bar, capsys):
    from primo.cli import main

    p = bar(TIP + "targets = [[0, 0, 0], [0, 0.5, 0]]\n", ROOT)
    assert main(["run", str(p), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "[[animation.handles]] #1 targets" in err and "jump" in err
    p = bar(TIP + "offsets = [[0, 0, 0], [0, 0.5, 0]]\nweight = 3.0\n", ROOT, name="ok.toml")
    assert main(["info", str(p)]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert [h["name"] for h in info["handles"]] == ["tip", "root"]
    assert info["handles"][0]["weight"] == 3.0 and info["handles"][1]["weight"] == "hard"
    assert info["bones"] == 0 and info["domains"]["count"] == 2


def test_bone_handle_cells_rules():
    from primo.handles import bone_handle_cells

    # a root bone along +Y (fixed) and a child bone along +X whose root joint is off the parent's segment
    C = np.array([[0.0, 0, 0], [0, 1, 0], [0.5, 0.5, 0], [1.5, 0.5, 0], [0.5, -0.5, 0], [1.5, -0.5, 0]])
    BE = np.array([[0, 1], [2, 3], [4, 5]])
    parents = np.array([-1, 0, 0])
    A = np.array([[0.05, 0.5, 0],    # on the root bone
                  [0.3, 0.5, 0],     # behind the child's root joint, nearer to it than to the root bone
                  [1.0, 0.5, 0],     # on the child
                  [1.4, 0.0, 0],     # shared by the two children (their vertices both lie in it)
                  [3.0, 0.5, 0]])    # on the child's line, far beyond reach
    cells, bone = bone_handle_cells(A, 0.25, C, BE, parents, np.array([0, 1]), [0], 1.0, ["r", "a", "b"], "x",
                                    vertex_cells=np.array([3, 3, 2]), vertex_bones=np.array([1, 2, 1]))
    got = dict(zip(cells.tolist(), bone.tolist()))
    assert got[0] == 0 and got[1] == 0  # behind the child's root: the (fixed) parent holds it, all of its domain
    assert got[2] == 1 and 4 not in got  # a moving bone holds only what is within its reach
    assert got[3] == 0  # the cell two sibling limbs share goes to their common ancestor
    # two roots fanning from one joint: the shared cell goes to the nearer root
    cells, bone = bone_handle_cells(A, 0.25, C, BE, np.array([-1, -1, 0]), np.array([0, 1]), [0, 1], 1.0,
                                    ["r", "a", "b"], "x", vertex_cells=np.array([3, 3, 2]), vertex_bones=np.array([1, 2, 1]))
    assert dict(zip(cells.tolist(), bone.tolist())).get(3) == 1


def test_bending_the_middle_finger_leaves_the_held_palm_and_the_other_fingers_still():
    """Issue 11 through the shipped scene: only the palm fixed, middle_1 bent 60 degrees (its last frame),
    the other fingers free."""
    from primo.cage import rigid_transform_points
    from primo.models.characters import nearest_bone

    pipe = pipeline_precompute(load_scene(Path(__file__).resolve().parents[1] / "scenes" / "hand_finger.toml"))
    m, c = pipe.model, pipe.cage
    r = pipe.frame(pipe.n_frames - 1)
    assert r.converged
    names = m.bone_names
    diag = np.linalg.norm(np.ptp(m.V, axis=0))
    vb = nearest_bone(m.V, m.C, m.BE)
    rigid = rigid_transform_points(c, r.R, r.t, m.V, c.vertex_cells)
    knuckle_y = m.C[m.BE[names.index("middle_1"), 0], 1]
    for finger in ("index", "ring", "pinky", "thumb"):
        sel = np.isin(vb, [names.index(f"{finger}_{i}") for i in (1, 2, 3)])
        # the cells of the other fingers do not move at all
        assert np.linalg.norm(rigid[sel] - m.V[sel], axis=1).max() < 1e-9 * diag, finger
        moved = np.linalg.norm(r.V[sel] - m.V[sel], axis=1) / diag
        # the surface: the finger itself stays within 0.5 % of the diagonal; the web it shares with the
        # middle finger (within a cell of the knuckles) is carried by the seam smoothing, a little
        assert moved[m.V[sel, 1] > knuckle_y + c.h].max() <= 0.005, finger
        assert moved.max() <= 0.015, finger
    mid = np.isin(vb, [names.index(f"middle_{i}") for i in (1, 2, 3)])
    assert (np.linalg.norm(r.V[mid] - m.V[mid], axis=1) / diag).max() > 0.2  # it did bend
    palm = vb == names.index("palm")
    low = palm & (m.V[:, 1] < knuckle_y - c.h)
    assert np.linalg.norm(rigid[low] - m.V[low], axis=1).max() < 1e-9 * diag  # the held palm's cells stay
    assert np.linalg.norm(r.V[palm] - m.V[palm], axis=1).max() <= 0.015 * diag


def test_two_arms_a_fraction_of_a_cell_apart_one_bent_the_other_held_at_its_root(tmp_path):
    """Issue 11's capsule case through a scene with a skeleton: arm A bent 90 degrees out of the plane, arm B
    free but for its root (both roots fixed, fanning from one joint at the bend): B moves < 1e-3 of its length."""
    from test_cage_split import u_tube

    from primo.cage import rigid_transform_points
    from primo.scene import scene_from_dict

    length, radius, gap = 2.0, 0.12, 0.012
    V, F = u_tube(length=length, radius=radius, gap=gap)
    write_mesh(tmp_path / "u.obj", V, F)
    R = radius + gap / 2
    joints = [[-R, 0, 0], [0, R, 0], [0.95 * length, R, 0], [0, -R, 0], [0.95 * length, -R, 0]]
    bones = [[0, 1], [1, 2], [0, 3], [3, 4]]
    d = {"scene": {"name": "u"}, "model": {"mesh": "u.obj", "joints": joints, "bones": bones,
                                           "bone_names": ["root_a", "arm_a", "root_b", "arm_b"]},
         "cage": {"cells": 24}, "embedding": {"method": "multi", "centres": 200},
         "animation": {"frames": 2, "fixed": ["root_a", "root_b"],
                       "keys": [{"bone": "arm_a", "frames": [0, 1], "rotations": [[0, 0, 0], [0, -90, 0]]}]},
         "output": {"meshes": "none"}}
    pipe = pipeline_precompute(scene_from_dict(d, base_dir=tmp_path))
    assert pipe.cage.report["split_voxels"] > 0
    r = pipe.frame(1)
    assert r.converged
    arm_b = (V[:, 1] < 0) & (V[:, 0] > 0.1)
    arm_a = (V[:, 1] > 0) & (V[:, 0] > 0.1)
    assert np.linalg.norm(r.V[arm_b] - V[arm_b], axis=1).max() < 1e-3 * length
    c = pipe.cage  # B's cells themselves do not move at all
    rigid = rigid_transform_points(c, r.R, r.t, V, c.vertex_cells)
    assert np.linalg.norm(rigid[arm_b] - V[arm_b], axis=1).max() < 1e-9 * length
    assert np.linalg.norm(r.V[arm_a] - V[arm_a], axis=1).max() > 0.5 * length  # A did bend
