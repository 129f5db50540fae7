"""End to end: small scenes run, write complete outputs, repeat exactly, and fail clearly."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from meshes import capsule_bar
from primo.cli import main
from primo.pipeline import pipeline_precompute
from primo.run import run_scene, write_mesh
from primo.scene import load_scene


def bar_mesh(path, length=4.0, radius=0.5, n_around=16, n_along=40):
    """A closed tube along X with fan caps, written as OBJ."""
    V, F = capsule_bar(length, radius, n_around, n_along)
    write_mesh(path, V, F)
    return path


SCENE = """
[scene]
name = "bar"
seed = 3
[model]
mesh = "bar.obj"
joints = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
bones = [[0, 1], [1, 2]]
bone_names = ["upper", "lower"]
[cage]
cells = 12
[embedding]
method = "{method}"
centres = 60
[animation]
frames = 4
fixed = ["upper"]
[[animation.keys]]
bone = "lower"
frames = [0, 3]
rotations = [[0, 0, 0], [0, 0, 40]]
[output]
dir = "out"
meshes = "ply"
pictures = [3]
"""


@pytest.fixture
def bar_scene(tmp_path):
    bar_mesh(tmp_path / "bar.obj")

    def make(method="multi", extra="", name="bar.toml"):
        p = tmp_path / name
        p.write_text(textwrap.dedent(SCENE.format(method=method)) + extra)
        return p

    return make


def read_ply_vertices(path, n):
    data = path.read_bytes()
    start = data.index(b"end_header\n") + len(b"end_header\n")
    return np.frombuffer(data[start:start + 24 * n], dtype="<f8").reshape(n, 3)


def test_run_writes_complete_outputs(bar_scene, tmp_path):
    scene = load_scene(bar_scene())
    s = run_scene(scene, progress=False)
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == [".primo-output.json", "frames.png", "meshes", "summary.json", "timings.csv",
                                                 "timings.png"]
    assert len(list((out / "meshes").glob("frame_*.ply"))) == 4
    rows = list(csv.DictReader(open(out / "timings.csv")))
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3]
    assert all(float(r["primo_ms"]) > 0 and float(r["embed_ms"]) > 0 for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary == json.loads(json.dumps(s))
    for key in ("cells", "vertices", "domains", "centres", "frames", "primo_ms", "embed_ms", "iterations", "final_energies"):
        assert key in summary
    assert summary["domains"]["count"] == 2 and summary["centres"] == 60
    assert set(summary["primo_ms"]) >= {"median", "p95"}
    # The bent bar really bends: the far end moves, the fixed end hardly (its
    # outermost cells are free, held only by their coupling to the handles).
    V0 = read_ply_vertices(out / "meshes" / "frame_0000.ply", summary["vertices"])
    V3 = read_ply_vertices(out / "meshes" / "frame_0003.ply", summary["vertices"])
    tip, root = np.argmax(V0[:, 0]), np.argmin(V0[:, 0])
    moved = np.linalg.norm(V3[tip] - V0[tip])
    assert moved > 0.5
    assert np.linalg.norm(V3[root] - V0[root]) < 0.01 * moved


def test_rerun_with_same_seed_is_identical(bar_scene, tmp_path):
    scene = load_scene(bar_scene())
    run_scene(scene, progress=False)
    first = (tmp_path / "out" / "meshes" / "frame_0003.ply").read_bytes()
    run_scene(load_scene(bar_scene()), progress=False)
    assert (tmp_path / "out" / "meshes" / "frame_0003.ply").read_bytes() == first


@pytest.mark.parametrize("method", ["single", "trilinear"])
def test_other_methods_run(bar_scene, method):
    pipe = pipeline_precompute(load_scene(bar_scene(method)))
    for f in range(pipe.n_frames):
        r = pipe.frame(f)
    assert np.isfinite(r.V).all() and r.embed_ms > 0


def test_frame_zero_is_the_rest_pose(bar_scene):
    pipe = pipeline_precompute(load_scene(bar_scene()))
    r = pipe.frame(0)
    np.testing.assert_allclose(r.V, pipe.model.V, atol=1e-9)
    assert r.energy < 1e-20


def test_interrupted_run_leaves_no_complete_looking_output(bar_scene, tmp_path, monkeypatch):
    import primo.pipeline as pl

    calls = {"n": 0}
    original = pl.Pipeline.frame

    def dying(self, f):
        calls["n"] += 1
        if f == 2:
            raise KeyboardInterrupt
        return original(self, f)

    monkeypatch.setattr(pl.Pipeline, "frame", dying)
    with pytest.raises(KeyboardInterrupt):
        run_scene(load_scene(bar_scene()), progress=False)
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]  # temporary folder removed


def test_previous_results_survive_an_interrupted_rerun(bar_scene, tmp_path, monkeypatch):
    run_scene(load_scene(bar_scene()), progress=False)
    before = (tmp_path / "out" / "summary.json").read_text()
    import primo.pipeline as pl

    monkeypatch.setattr(pl.Pipeline, "frame", lambda self, f: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        run_scene(load_scene(bar_scene()), progress=False)
    assert (tmp_path / "out" / "summary.json").read_text() == before


@pytest.mark.parametrize(
    "extra_or_edit,message",
    [
        ("[[animation.keys]]\nbone = \"lowr\"\nframes = [0]\nrotations = [[0, 0, 0]]\n", "no bone named 'lowr' (did you mean 'lower'?)"),
        ("[[animation.keys]]\nbone = 7\nframes = [0]\nrotations = [[0, 0, 0]]\n", "bone index 7 out of range (the model has 2 bones)"),
        (("bone_names = [\"upper\", \"lower\"]", "weights = \"w.dmat\""), "w.dmat: 3 rows for a mesh of"),
        (("centres = 60", "centers = 60"), "[embedding] centers: unknown key (did you mean 'centres'?)"),
        (("mesh = \"bar.obj\"", "mesh = \"nope.obj\""), "[model] mesh: no such file"),
        (("cells = 12", "cells = 1.5"), "[cage] cells: must be an integer, got 1.5"),
    ],
)
def test_scene_errors_exit_2_with_one_line(bar_scene, tmp_path, capsys, extra_or_edit, message):
    (tmp_path / "w.dmat").write_text("2 3\n" + "0.5\n" * 6)
    if isinstance(extra_or_edit, tuple):
        p = bar_scene()
        p.write_text(p.read_text().replace(*extra_or_edit))
    else:
        p = bar_scene(extra=extra_or_edit)
    code = main(["run", str(p), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and message in err
    assert not (tmp_path / "out").exists()


def test_cli_run_info_and_overrides(bar_scene, tmp_path, capsys):
    p = bar_scene()
    assert main(["info", str(p), "--set", "embedding.centres=40"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["centres"] == 40 and info["handle_cells"] and info["cells"] > 10
    assert main(["run", str(p), "--quiet", "--frames", "2", "--out", str(tmp_path / "o2")]) == 0
    s = json.loads((tmp_path / "o2" / "summary.json").read_text())
    assert s["frames"] == 2


def test_cli_process_exit_status_without_traceback(bar_scene, tmp_path):
    p = bar_scene()
    p.write_text(p.read_text().replace("frames = 4", "frames = \"four\""))
    r = subprocess.run([sys.executable, "-m", "primo.cli", "run", str(p)], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip() == f"primo: error: {p}: [animation] frames: must be an integer, got 'four'"


def test_cli_bench_scene_reports_medians(bar_scene, capsys):
    assert main(["bench", str(bar_scene()), "--repeats", "2", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["repeats"] == 2 and out["frames"] == 4
    assert out["primo_ms"]["median"] > 0 and out["embed_ms"]["median"] > 0
    assert out["iterations_per_frame"] >= 1


def test_bench_without_scene_is_the_solver_benchmark():
    from primo.cli import _is_solver_bench

    assert _is_solver_bench(["bench"]) and _is_solver_bench(["bench", "--cells", "24"])
    assert not _is_solver_bench(["bench", "scenes/default.toml"]) and not _is_solver_bench(["bench", "--help"])
    assert not _is_solver_bench(["run", "x.toml"])


def test_drag_pulls_a_point_along_its_path(bar_scene):
    extra = ("[[animation.drag]]\npoint = [3.9, 0.0, 0.0]\nframes = [0, 3]\n"
             "targets = [[3.9, 0.0, 0.0], [3.9, 0.0, 1.0]]\nweight = 10.0\n")
    p = bar_scene(extra=extra)
    p.write_text(p.read_text().replace("[[animation.keys]]\nbone = \"lower\"\nframes = [0, 3]\n"
                                       "rotations = [[0, 0, 0], [0, 0, 40]]\n", ""))
    pipe = pipeline_precompute(load_scene(p))
    assert pipe.soft_targets.shape == (4, 1, 3)
    np.testing.assert_allclose(pipe.soft_targets[2, 0], [3.9, 0.0, 2 / 3])  # interpolated along the path
    for f in range(4):
        r = pipe.frame(f)
    from primo.cage import rigid_transform_points

    moved = rigid_transform_points(pipe.cage, r.R, r.t, np.array([[3.9, 0.0, 0.0]]))[0]
    # Pulled most of the way (a soft constraint against a fixed upper half), never past the target.
    assert 0.5 < moved[2] <= 1.0 + 1e-9
    assert r.V[np.argmax(pipe.model.V[:, 0]), 2] > 0.5  # and the surface follows


def test_short_bone_in_a_coarse_cage_still_drives_cells(bar_scene):
    # A third bone of length 0.2 at the tip: with cells of size ~0.36 and a tiny
    # radius, no cell centre lies within reach, yet the bone gets its nearest cells.
    p = bar_scene()
    text = p.read_text().replace("[4.0, 0.0, 0.0]]", "[3.8, 0.0, 0.0], [4.0, 0.0, 0.0]]")
    text = text.replace("bones = [[0, 1], [1, 2]]", "bones = [[0, 1], [1, 2], [2, 3]]")
    text = text.replace('bone_names = ["upper", "lower"]', 'bone_names = ["upper", "lower", "tip"]')
    text = text.replace("[cage]\ncells = 12", "[cage]\ncells = 12\nhandle_radius = 0.05")
    p.write_text(text)
    pipe = pipeline_precompute(load_scene(p))
    tip = pipe.model.bone_names.index("tip")
    assert (pipe.handle_bone == tip).sum() >= 1
    r = [pipe.frame(f) for f in range(pipe.n_frames)][-1]
    assert np.isfinite(r.V).all()


def test_frames_warm_start_from_the_last_two_extrapolated(bar_scene, monkeypatch):
    # frame f starts from extrapolate(f - 1, f - 2) when the last two solves were those frames, else from
    # the last solve; the result is the same minimum either way
    import primo.solver as S

    pipe = pipeline_precompute(load_scene(bar_scene(method="trilinear")))
    seen = []
    real_solve = pipe.solver.solve
    monkeypatch.setattr(pipe.solver, "solve", lambda *a, **k: seen.append(a[3]) or real_solve(*a, **k))
    out = [pipe.frame(f) for f in range(4)]
    assert seen[0] is None  # frame 0 from rest
    assert isinstance(seen[1], S.PrimoResult) and np.array_equal(seen[1].R, out[0].R)  # frame 1 from frame 0
    assert isinstance(seen[2], tuple)  # (R, t) extrapolated from frames 0 and 1
    R, t = S.extrapolate(S.PrimoResult(R=out[1].R, t=out[1].t, energies=np.zeros(1), iterations=0, stop_reason="x"),
                         S.PrimoResult(R=out[0].R, t=out[0].t, energies=np.zeros(1), iterations=0, stop_reason="x"))
    assert np.array_equal(seen[2][0], R) and np.array_equal(seen[2][1], t)
    pipe.frame(1)  # out of order: from the last solve, not extrapolated
    assert isinstance(seen[-1], S.PrimoResult)
    assert all(r.converged for r in out)
    pipe.reset()
    cold = [pipe.frame(f) for f in (0, 3)]
    assert abs(cold[1].energy - out[3].energy) <= 1e-5 * out[3].energy
