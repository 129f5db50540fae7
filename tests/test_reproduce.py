"""The figure reproductions: registry, scenes with a built-in fallback, and fig3 end to end (small, data-gated)."""
import csv

import pytest

from primo.data import shared_file
from primo.errors import InputError
from primo.reproduce import REPRODUCTIONS
from primo.reproduce import common


def test_registry_names_modules_with_run():
    import importlib

    for name in ("fig2", "fig3", "fig4", "elephant"):
        module, desc = REPRODUCTIONS[name]
        assert desc
        assert callable(importlib.import_module(module).run)


@pytest.mark.parametrize("name", ["fig2", "fig3_twist", "fig3_bend", "fig4", "elephant"])
def test_scenes_load_with_data_or_fallback(name):
    fallback = {"fig2": "fig2", "fig3_twist": "fig3", "elephant": "elephant"}.get(name)
    fb = None
    if fallback == "fig2":
        from primo.reproduce.fig2 import FALLBACK as fb
    elif fallback == "fig3":
        from primo.reproduce.fig3 import TWIST_FALLBACK as fb
    elif fallback == "elephant":
        from primo.reproduce.elephant import FALLBACK as fb
    scene, note = common.load_reproduction_scene(name, fb)
    assert scene.output.meshes == "none"  # reproductions never write meshes into results/
    assert scene.animation.keys or scene.animation.file


def _scene_without_its_data(tmp_path, monkeypatch) -> dict:
    """Scene ``x`` (in a temporary scenes folder) whose mesh is absent; returns its fallback (the built-in hand)."""
    (tmp_path / "x.toml").write_text(
        '[model]\nmesh = "nowhere/hand.obj"\nskeleton = "nowhere/hand.tgf"\n[cage]\ncells = 12\n'
        '[embedding]\ncentres = 60\n[animation]\nfixed = ["wrist"]\n[output]\nmeshes = "none"\n')
    monkeypatch.setattr(common, "SCENES", tmp_path)
    return {"model": {"character": "hand"},
            "animation": {"frames": 3, "fixed": ["palm"],
                          "keys": [{"bone": "middle_1", "frames": [0, 2], "rotations": [[0, 0, 0], [30, 0, 0]]}]}}


def test_fallback_replaces_sections_when_data_is_absent(tmp_path, monkeypatch):
    fb = _scene_without_its_data(tmp_path, monkeypatch)
    scene, note = common.load_reproduction_scene("x", fb)
    assert note and "hand.obj" in note
    assert scene.model.character == "hand" and scene.model.mesh is None
    assert scene.animation.keys[0].rotations[1] == (30.0, 0.0, 0.0)
    assert scene.path == tmp_path / "x.toml"  # built from the dict (Scene.from_dict), no temporary file
    with pytest.raises(InputError, match="no built-in fallback"):
        common.load_reproduction_scene("x", None)


@pytest.mark.skipif(shared_file("libigl-tutorial-data/arm.obj") is None, reason="needs ../shared/data (the libigl arm)")
def test_fig3_end_to_end(tmp_path, monkeypatch):
    from primo.reproduce import fig3

    # the twist only (the knee bend is the same code on another scene): keeps the test short
    monkeypatch.setattr(fig3, "CASES", fig3.CASES[:1])
    monkeypatch.setattr(fig3, "_readme", lambda rows, facts, table, seconds: table)
    out = tmp_path / "fig3"
    fig3.run(out)
    assert {p.name for p in out.iterdir()} == {".primo-output.json", "measures.csv", "README.md", "fig3_twist.png",
                                           "fig3_twist_seam.png"}
    rows = list(csv.DictReader((out / "measures.csv").open()))
    by = {(r["method"], r["smoothing_iterations"]): r for r in rows}
    # DQS keeps the volume of a twist better than LBS (the candy-wrapper)
    assert abs(float(by["dqs", ""]["volume_change_pct"])) < abs(float(by["lbs", ""]["volume_change_pct"]))
    # seam smoothing lowers the crease across the seam
    assert float(by["multi", "5"]["seam_p99_deg"]) < float(by["multi", "0"]["seam_p99_deg"])
    # every row that has a surface was timed (a sigma the condition guard refuses leaves a row with its reason)
    assert all(float(r["deform_ms"]) > 0 for r in rows if not r["note"].startswith("refused"))
    assert all(r["seam_p99_deg"] for r in rows if not r["note"].startswith("refused"))


def test_precompute_reproduction_says_the_fallback_and_builds_its_pipeline(tmp_path, monkeypatch, capsys):
    fb = _scene_without_its_data(tmp_path, monkeypatch)
    scene, pipe, note = common.precompute_reproduction("x: a test", "x", fb)
    out = capsys.readouterr().out
    assert out.startswith("x: a test\n") and note and "hand.obj" in note and note in out
    assert pipe.scene is scene and pipe.n_frames == 3 and pipe.model.name.startswith("hand")
    assert len(common.solve_frames(pipe)) == 3


def test_one_blas_thread_limits_the_pools_for_the_run_only():
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}

    @common.one_blas_thread
    def run(out_dir):
        """A run."""
        return out_dir, blas_threads()

    with threadpool_limits(limits=2):  # whatever the environment says, two before and after
        assert blas_threads() == {2}
        assert run("here") == ("here", {1}) and run.__doc__ == "A run."
        assert blas_threads() == {2}
