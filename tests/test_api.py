"""The Python API: exported names, scenes from dicts, bundled scenes by name."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import embedding
import primo
from primo.data import scenes_dir
from primo.errors import InputError
from primo.scene import Scene, bundled_scenes, load_scene, resolve_scene_path, scene_from_dict

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("pkg", [primo, embedding], ids=lambda p: p.__name__)
def test_every_exported_name_resolves(pkg):
    assert len(pkg.__all__) == len(set(pkg.__all__))
    for name in pkg.__all__:
        value = getattr(pkg, name)
        assert value is not None, name
        assert name in dir(pkg)
    with pytest.raises(AttributeError):
        getattr(pkg, "no_such_name")


def test_exports_are_the_defining_modules_objects():
    from embedding.rbf import multi_domain_rbf_precompute
    from primo.solver import PrimoSolver

    assert primo.PrimoSolver is PrimoSolver
    assert embedding.multi_domain_rbf_precompute is multi_domain_rbf_precompute


def test_import_primo_loads_no_solver():
    """The exports are lazy: ``import primo`` (and so ``primo --help``) imports none of the heavy modules."""
    code = "import sys, primo, embedding; print(sorted(m for m in sys.modules if m.startswith(('primo.', 'embedding.'))))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert r.stdout.strip() == "[]"


def test_embedding_exports_nothing_of_primo():
    assert all(m.startswith("embedding.") for m in embedding._EXPORTS.values())


def test_scene_from_dict_equals_load_scene_of_the_same_file():
    path = scenes_dir() / "default.toml"
    raw = tomllib.loads(path.read_text())
    a = load_scene(path)
    b = Scene.from_dict(raw, base_dir=path.parent)
    assert b.path == path.parent / "scene.toml" and b != a
    assert b.source == "<dict>" and a.source == str(path)  # how messages name them
    assert dataclasses.replace(b, path=a.path, source=a.source) == a
    assert scene_from_dict(raw, path.parent) == b  # the older spelling


def test_scene_from_dict_validates_and_keeps_its_input(tmp_path):
    d = {"model": {"mesh": "m.obj", "joints": [[0, 0, 0], [0, 1, 0]], "bones": [[0, 1]]},
         "animation": {"frames": 2, "fixed": [0]}}
    before = repr(d)
    (tmp_path / "m.obj").write_text("v 0 0 0\n")  # only its existence is checked here
    s = scene_from_dict(d, tmp_path, {"cage.cells": 10})
    assert repr(d) == before
    assert s.model.mesh == (tmp_path / "m.obj").resolve()  # relative paths resolve against base_dir
    assert s.cage.cells == 10 and s.name == "scene"
    with pytest.raises(InputError, match=r"^<dict>: \[cage\] cels: unknown key \(did you mean 'cells'\?\)$"):
        scene_from_dict({"model": {"character": "armadillo"}, "cage": {"cels": 3}})
    with pytest.raises(InputError, match=r"^my-scene: \[embedding\] centres: must be an integer"):
        scene_from_dict({"model": {"character": "armadillo"}, "embedding": {"centres": "many"}}, name="my-scene")
    with pytest.raises(InputError, match="must be a dict"):
        scene_from_dict([("model", {})])


def test_bundled_scene_by_name(tmp_path, monkeypatch):
    names = bundled_scenes()
    assert {"default", "fig4", "elephant"} <= set(names)
    assert resolve_scene_path("default") == scenes_dir() / "default.toml"
    assert load_scene("default").path == (scenes_dir() / "default.toml").resolve()
    monkeypatch.chdir(tmp_path)
    (tmp_path / "default").write_text("not toml = = =")
    assert resolve_scene_path("default") == Path("default")  # an existing path wins
    with pytest.raises(InputError, match="not valid TOML"):
        load_scene("default")
    with pytest.raises(InputError, match=r"^nosuch: no such scene file \(bundled scenes: .*\bdefault\b"):
        load_scene("nosuch")
    with pytest.raises(InputError, match=r"^nosuch.toml: no such scene file$"):
        load_scene("nosuch.toml")


def test_output_inside_the_package_moves_to_the_current_folder(tmp_path, monkeypatch):
    """A scene whose relative output folder lands inside the package (a bundled scene, installed) writes to ./primo-out."""
    monkeypatch.chdir(tmp_path)
    pkg = Path(primo.__file__).resolve().parent
    s = scene_from_dict({"scene": {"name": "x"}, "model": {"character": "armadillo"},
                         "animation": {"frames": 1, "fixed": [0]},
                         "output": {"dir": "../results/x"}}, pkg / "scenes")
    assert s.output.dir == tmp_path / "primo-out" / "x"
    s = scene_from_dict({"model": {"character": "armadillo"}, "animation": {"frames": 1, "fixed": [0]},
                         "output": {"dir": "out"}}, tmp_path)
    assert s.output.dir == tmp_path / "out"


def test_bench_with_a_bundled_scene_name_is_a_scene_bench():
    from primo.cli import _is_solver_bench

    assert _is_solver_bench(["bench"]) and _is_solver_bench(["bench", "--out", "x"])
    assert not _is_solver_bench(["bench", "default"]) and not _is_solver_bench(["bench", "scenes/fig4.toml"])
