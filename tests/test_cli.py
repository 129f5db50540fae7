"""The command line: exit statuses, one-line errors, the rig report."""
from __future__ import annotations

import json
import subprocess
import sys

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
    assert scene.model.character == "armadillo" and scene.model.mesh is None  # needs no external file


def test_make_demo_writes_an_untracked_folder():
    """`make demo` must not dirty the git tree: it writes where a user's run writes, an ignored folder."""
    import re
    import shutil
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    recipe = re.search(r"^demo:.*\n((?:\t.*\n)+)", (root / "Makefile").read_text(), re.M).group(1)
    words = recipe.split("$(PRIMO)", 1)[1].split()
    out = words[words.index("--out") + 1]
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout: cannot ask git whether the demo's folder is ignored")
    r = subprocess.run(["git", "check-ignore", "-q", f"{out}/summary.json"], cwd=root)
    assert r.returncode == 0, f"{out} is not ignored by git"


def test_committed_results_hold_no_machine_paths_and_are_marked():
    """Results name no absolute path of one machine, and every folder primo replaces carries its marker."""
    from pathlib import Path

    from primo.output import foreign_entries, read_marker

    results = Path(__file__).resolve().parents[1] / "results"
    if not results.is_dir():
        pytest.skip("no results/ folder in this checkout")
    for p in results.rglob("*"):
        if p.is_file() and p.suffix in (".json", ".csv", ".md", ".txt"):
            text = p.read_text(errors="replace")
            for bad in ("/work/", "/root/", "/home/"):
                assert bad not in text, f"{p} holds a machine-specific path ({bad}...)"
    for name in ("default", "elephant", "fig2", "fig3", "fig4", "weights"):
        d = results / name
        if d.is_dir():
            assert read_marker(d) is not None, f"{d} has no .primo-output.json: primo would refuse to replace it"
            assert foreign_entries(d) == [], f"{d}: entries its marker does not name"
    from primo.bench import BENCH_FILES
    from primo.reproduce.table1 import TABLE1_FILES

    for d, names in ((results / "table1", TABLE1_FILES), (results / "primo_bench", BENCH_FILES),
                     (results / "primo_bench" / "quiet_24", BENCH_FILES)):
        if d.is_dir():  # writers into a folder replace only the files its marker names
            present = {n for n in names if (d / n).exists()}
            assert read_marker(d) is not None and present <= set(read_marker(d)["entries"]), d


def test_internal_error_in_a_real_process_is_exit_1(tmp_path):
    code = ("import sys, primo.run\n"
            "def bug(*a, **k): raise KeyError('frame')\n"
            "primo.run.run_scene = bug\n"
            "from primo.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    r = subprocess.run([sys.executable, "-c", code, "run", "scenes/default.toml", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=str(__import__("pathlib").Path(__file__).parents[1]))
    assert r.returncode == 1
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("primo: internal error: KeyError: 'frame'")
    log = r.stderr.split("traceback in ")[1].split(";")[0]
    assert "Traceback" in open(log).read()
    __import__("os").unlink(log)


def test_help_documents_force_and_strict(capsys):
    from primo.cli import build_parser

    sub = build_parser()._subparsers._group_actions[0].choices
    for cmd in ("run", "rig", "reproduce"):
        assert "DELETES EVERYTHING IN IT" in sub[cmd].format_help()
    assert "--strict" in sub["run"].format_help()
