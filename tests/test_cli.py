"""The command line: exit statuses, one-line errors, the rig report."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from primo.cli import main
from primo.data import shared_file


def test_help_lists_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "rig" in out


def test_missing_mesh_is_one_line_exit_2(tmp_path, capsys):
    code = main(["rig", "--mesh", str(tmp_path / "nope.obj"), "--skeleton", str(tmp_path / "s.tgf"),
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "nope.obj: no such file" in err
    assert not (tmp_path / "out").exists()


def test_mesh_without_skeleton(tmp_path, capsys):
    mesh = tmp_path / "t.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    assert main(["rig", "--mesh", str(mesh), "--out", str(tmp_path / "o")]) == 2
    assert "give --skeleton" in capsys.readouterr().err


def test_error_without_traceback_in_a_real_process(tmp_path):
    r = subprocess.run([sys.executable, "-m", "primo.cli", "rig", "--mesh", str(tmp_path / "x.ply"),
                        "--skeleton", "s.tgf"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.strip().startswith("primo: error:")


def test_rig_report_on_shared_hand(tmp_path):
    mesh = shared_file("derived/hand_surface.obj")
    tgf = shared_file("libigl-tutorial-data/hand.tgf")
    if mesh is None or tgf is None:
        pytest.skip("../shared/data is absent: no hand to rig")
    out = tmp_path / "rig"
    assert main(["rig", "--mesh", str(mesh), "--skeleton", str(tgf), "--out", str(out)]) == 0
    facts = json.loads((out / "report.json").read_text())
    assert facts["vertices"] == 4780 and facts["bones"] == 20 and facts["closed"] and facts["genus"] == 0
    assert sum(facts["domain_sizes"].values()) == 4780
    assert (out / "model.png").stat().st_size > 10_000
    assert not list(tmp_path.glob(".rig.*"))  # no temporary folder left behind


def test_make_demo_runs_the_default_scene():
    """The README's first command: `make demo` must name a real command on a real scene."""
    import re
    from pathlib import Path

    from primo.cli import build_parser
    from primo.scene import load_scene

    root = Path(__file__).resolve().parents[1]
    recipe = re.search(r"^demo:.*\n((?:\t.*\n)+)", (root / "Makefile").read_text(), re.M).group(1)
    words = recipe.split("$(PRIMO)", 1)[1].split()
    args = build_parser().parse_args(words)
    assert args.command == "run"
    scene = load_scene(root / args.scene)
    assert scene.model["character"] == "armadillo" and scene.model["mesh"] is None  # needs no external file
