"""Scene files: every listed error names the file and the key; good scenes load."""
from __future__ import annotations

import textwrap

import pytest

from primo.errors import InputError
from primo.scene import load_scene, parse_override

GOOD = """
[scene]
name = "t"
[model]
character = "armadillo"
[cage]
cells = 12
[embedding]
centres = 100
[animation]
fixed = ["left_shin", "right_shin"]
[[animation.keys]]
bone = "right_upper_arm"
frames = [0, 9]
rotations = [[0, 0, 0], [0, 0, 60]]
[output]
dir = "out"
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_good_scene_defaults_and_relative_paths(tmp_path):
    s = load_scene(write(tmp_path, GOOD))
    assert s.name == "t" and s.cage.cells == 12 and s.embedding.method == "multi"
    assert s.animation.frames == 10  # one past the last key
    assert s.output.dir == tmp_path / "out"  # relative to the scene file
    assert s.embedding.seed == 0  # inherits [scene] seed


def test_overrides(tmp_path):
    s = load_scene(write(tmp_path, GOOD), {"animation.frames": 3, "embedding.centres": 50})
    assert s.animation.frames == 3 and s.embedding.centres == 50
    assert parse_override("embedding.centres=200") == ("embedding.centres", 200)
    assert parse_override("embedding.method=single") == ("embedding.method", "single")
    assert parse_override("cage.tolerance=1e-8") == ("cage.tolerance", 1e-8)


@pytest.mark.parametrize(
    "edit,message",
    [
        (("centres = 100", "centers = 100"), r"\[embedding\] centers: unknown key \(did you mean 'centres'\?\)"),
        (("[cage]", "[cages]"), r"\[cages\]: unknown section \(did you mean 'cage'\?\)"),
        (("cells = 12", "cells = \"twelve\""), r"\[cage\] cells: must be an integer, got 'twelve'"),
        (("cells = 12", "cells = 1"), r"\[cage\] cells: must lie in 2\.\.100, got 1"),
        (("cells = 12", "cells = 1000000"), r"\[cage\] cells: must lie in 2\.\.100, got 1000000"),
        (("name = \"t\"", "name = \"t\"\nseed = 4294967296"), r"\[scene\] seed: must lie in 0\.\.4294967295, got 4294967296"),
        (("name = \"t\"", "name = \"" + "x" * 200 + "\""), r"\[scene\] name: must be 1 to 100 printable"),
        (("centres = 100", "centres = 100\nband = 1000000000"), r"\[embedding\] band: must lie in 0\.\.100"),
        (("centres = 100", "centres = 100\nsmoothing_iterations = 1000000000"),
         r"\[embedding\] smoothing_iterations: must lie in 0\.\.1000"),
        (("[animation]", "[animation]\nframes = 1000000000"), r"\[animation\] frames: must lie in 1\.\.10000"),
        (("[animation]", "[animation]\nrotation_mode = \"euler-abc\""), r"\[animation\] rotation_mode: must be axis-angle"),
        (("rotations = [[0, 0, 0], [0, 0, 60]]", "rotations = [[0, 0, 0], [0, nan, 60]]"),
         r"\[\[animation.keys\]\] #1 rotations: must be a point \[x, y, z\] of finite numbers"),
        (("character = \"armadillo\"", "character = \"armadillo\"\nweights = \"w.dmat\""),
         r"\[model\] weights: a built-in character \('armadillo'\) has its own skeleton and weights"),
        (("[output]", "[[animation.drag]]\nvertex = 3\nframes = [1, 0]\ntargets = [[0, 0, 0], [1, 1, 1]]\n[output]"),
         r"\[\[animation.drag\]\] #1 frames: key frames must be strictly increasing"),
        (("character = \"armadillo\"", "character = \"armadilo\""), r"\[model\] character: must be one of .*did you mean 'armadillo'"),
        (("character = \"armadillo\"", "mesh = \"missing.obj\"\nskeleton = \"s.tgf\""), r"\[model\] mesh: no such file .*missing\.obj"),
        (("rotations = [[0, 0, 0], [0, 0, 60]]", "rotations = [[0, 0, 0]]"), r"\[\[animation.keys\]\] #1 frames: 2 frames but 1 rotations"),
        (("frames = [0, 9]", "frames = [9, 0]"), r"strictly increasing"),
        (("bone = \"right_upper_arm\"", "bone = true"), r"\[\[animation.keys\]\] #1 bone: must be a bone name or index"),
        (("[output]", "[output]\nmeshes = \"stl\""), r"\[output\] meshes: must be one of ply, obj, none"),
    ],
)
def test_scene_errors_name_file_and_key(tmp_path, edit, message):
    p = write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(InputError, match=message) as exc:
        load_scene(p)
    assert str(exc.value).startswith(str(p))
    assert "\n" not in str(exc.value)


def test_no_constraints_and_not_toml(tmp_path):
    p = write(tmp_path, "[model]\ncharacter = \"hand\"\n")
    with pytest.raises(InputError, match=r"\[animation\]: no constraints"):
        load_scene(p)
    p = write(tmp_path, "[model\n", "bad.toml")
    with pytest.raises(InputError, match=r"bad\.toml: not valid TOML"):
        load_scene(p)
    with pytest.raises(InputError, match="no such scene file"):
        load_scene(tmp_path / "none.toml")
