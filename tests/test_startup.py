"""Start-up: ``primo info`` neither factors, solves nor renders; the heavy libraries stay unimported when not needed."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from meshes import write_bar_scene

SCENE = """
[scene]
name = "bar"
[model]
mesh = "bar.obj"
joints = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]
bones = [[0, 1], [1, 2]]
[cage]
cells = 10
[embedding]
centres = 40
[animation]
frames = 3
fixed = ["bone0"]
[[animation.keys]]
bone = "bone1"
frames = [0, 2]
rotations = [[0, 0, 0], [0, 0, 30]]
[output]
dir = "out"
"""


@pytest.fixture
def scene(tmp_path):
    return write_bar_scene(tmp_path, SCENE)


def test_info_builds_no_solver_and_renders_nothing(scene, tmp_path, monkeypatch, capsys):
    import primo.run
    import primo.solver
    from primo.cli import main

    def refuse(*a, **k):
        raise AssertionError("primo info must not build the solver, solve or render")

    monkeypatch.setattr(primo.solver.PrimoSolver, "__init__", refuse)
    monkeypatch.setattr(primo.solver.PrimoSolver, "solve", refuse)
    monkeypatch.setattr(primo.run, "render_outputs", refuse)
    assert main(["info", str(scene)]) == 0
    info = json.loads(capsys.readouterr().out)
    from primo.linalg import available_backends

    assert info["solver_backend"] == available_backends()[0]
    assert info["centres"] == 40 and info["cells"] > 10 and "solver" not in info["setup_ms"]
    assert not (tmp_path / "out").exists()


def test_info_imports_no_plotting_and_no_visualisation(scene):
    """In a fresh process: matplotlib, open3d's visualisation stack (dash, plotly) and pymeshlab stay out."""
    code = (
        "import sys\n"
        "from primo.cli import main\n"
        f"main(['info', {str(scene)!r}])\n"
        "heavy = [m for m in ('matplotlib', 'open3d.visualization', 'dash', 'plotly', 'pymeshlab', 'skimage') "
        "if m in sys.modules]\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "HEAVY []" in out, out


def test_open3d_core_then_the_full_package_share_one_extension():
    """The core alone leaves dash/plotly out; a later ``import open3d`` reuses it (no second registration)."""
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from embedding._open3d import open3d_core\n"
        "o3d = open3d_core()\n"
        "assert 'open3d.visualization' not in sys.modules and 'plotly' not in sys.modules\n"
        "V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]], np.float32)\n"
        "F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.uint32)\n"
        "s = o3d.t.geometry.RaycastingScene()\n"
        "s.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))\n"
        "occ = s.compute_occupancy(o3d.core.Tensor(np.array([[.1, .1, .1], [2, 2, 2]], np.float32))).numpy()\n"
        "assert occ.tolist() == [1.0, 0.0], occ\n"
        "import open3d\n"
        "assert open3d.pybind is o3d and open3d.t.geometry.RaycastingScene is o3d.t.geometry.RaycastingScene\n"
        "assert open3d_core() is open3d\n"
        "open3d.t.geometry.RaycastingScene()\n"
        "print('OK')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and "OK" in out.stdout, out.stderr


def test_info_names_the_backend_a_run_would_use(scene, capsys):
    from primo.cli import main
    from primo.linalg import BACKENDS, available_backends

    avail = available_backends()
    assert main(["info", str(scene), "--set", f"cage.backend={avail[-1]}"]) == 0
    assert json.loads(capsys.readouterr().out)["solver_backend"] == avail[-1]
    missing = [b for b in BACKENDS if b not in avail]
    if not missing:
        pytest.skip("every back-end is installed here")
    assert main(["info", str(scene), "--set", f"cage.backend={missing[0]}"]) == 0
    assert json.loads(capsys.readouterr().out)["solver_backend"] == f"{missing[0]} (not installed here)"
