"""primo edit: the editing session (keys, warm-started solves, saving a scene), the coalescing page, a real browser."""
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from primo.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"animation.frames": 6, "cage.cells": 14, "embedding.centres": 120,
         "animation.keys": [{"bone": "right_upper_arm", "frames": [0, 5], "rotations": [[0, 0, 0], [0, 0, 40]]}]}


def _session(tmp_path, extra=None):
    from primo.edit import EditSession, raw_scene
    from primo.scene import load_scene

    ov = dict(SMALL, **{"output.dir": str(tmp_path / "out")}, **(extra or {}))
    scene = load_scene(ROOT / "scenes" / "default.toml", ov)
    return EditSession(scene, raw_scene(ROOT / "scenes" / "default.toml", ov))


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return _session(tmp_path_factory.mktemp("edit"))


def test_edit_becomes_a_key_and_the_saved_scene_reproduces_it(session, tmp_path):
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene

    s = session
    names = s.pipe.model.bone_names
    assert names.index("right_upper_arm") in s.editable_bones
    assert names.index("torso") not in s.editable_bones  # fixed bones have no gizmo
    r0 = s.solve(3)
    b = names.index("right_upper_arm")
    R, pivot = s.bone_pose(b)
    s.set_bone_rotation(b, Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix() @ R)
    assert sorted(s.keys[b]) == [0, 3, 5]
    R2, pivot2 = s.bone_pose(b)
    assert np.allclose(R2, Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix() @ R, atol=1e-9)
    assert np.allclose(pivot2, pivot, atol=1e-9)  # a rotation about the bone's own root joint
    r1 = s.solve()
    assert np.abs(r1.V - r0.V).max() > 0.01 * np.ptp(s.pipe.model.V, axis=0).max()
    # The child (forearm) followed its parent in the pose.
    fa = names.index("right_forearm")
    assert not np.allclose(s.pipe.pose_R[3, fa], np.eye(3))

    path = s.save(tmp_path / "edited.toml")
    saved = load_scene(path)
    assert saved.name.endswith("-edited") and Path(saved.output.dir).name.endswith("-edited")
    pipe = pipeline_precompute(saved)
    assert np.allclose(pipe.pose_R, s.pipe.pose_R, atol=1e-9) and np.allclose(pipe.pose_t, s.pipe.pose_t, atol=1e-9)
    # primo run of the saved scene gives the edited surface at the edited frame (cold vs warm start).
    for f in range(4):
        r = pipe.frame(f)
    size = np.ptp(s.pipe.model.V, axis=0).max()
    assert np.abs(r.V - r1.V).max() < 5e-3 * size


def test_warm_start_and_editable_checks(session):
    s = session
    s.solve(2)
    again = s.solve(2)
    assert again.iterations <= 1  # warm-started from the solution of the same state
    with pytest.raises(InputError, match="not editable"):
        s.set_bone_rotation(s.pipe.model.bone_names.index("torso"), np.eye(3))
    with pytest.raises(InputError, match="frame 99 out of range"):
        s.solve(99)


def test_mid_drag_extrapolation_converges_to_the_same_surface(tmp_path):
    s = _session(tmp_path)
    b = s.pipe.model.bone_names.index("right_upper_arm")
    s.solve(3)
    R0, _ = s.bone_pose(b)
    its = {}
    for mode in (True, False):
        s.extrapolate_drags = mode
        s.solve(4)  # another frame: the drag history starts again
        s.solve(3)
        n = []
        for k in range(1, 6):  # the same bone, the same frame, steady steps: the 3rd solve on extrapolates
            s.set_bone_rotation(b, Rotation.from_rotvec([0.0, 0.0, 0.06 * k]).as_matrix() @ R0)
            r = s.solve()
            assert r.converged
            n.append(r.iterations)
        its[mode] = n
        V = r.V.copy()
        s.pipe.reset()
        cold = s.solve()  # the same state from rest
        size = np.ptp(s.pipe.model.V, axis=0).max()
        assert np.abs(V - cold.V).max() < 1e-3 * size
    assert sum(its[True][2:]) <= sum(its[False][2:])  # the extrapolated starts need no more iterations
    # A frame change ends the drag: the next solve is not extrapolated from the old one.
    s.extrapolate_drags = True
    s.solve(1)
    assert s._drag == []


def test_drag_handles_edit_and_save(tmp_path):
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene

    s = _session(tmp_path, {"animation.drag": [{"vertex": 10, "frames": [0], "offsets": [[0.0, 0.0, 0.0]]}]})
    V10 = s.pipe.model.V[10]
    assert np.allclose(s.drag_keys[0][0], V10)  # offsets are from the rest point
    s.solve(4)
    s.set_drag_target(0, V10 + [0.0, 0.05, 0.0])
    assert np.allclose(s.drag_target(0), V10 + [0, 0.05, 0])
    assert np.allclose(s.pipe.soft_targets[2, 0], V10 + [0, 0.025, 0])  # interpolated between keys
    path = s.save(tmp_path / "drag.toml")
    pipe = pipeline_precompute(load_scene(path))
    assert np.allclose(pipe.soft_targets, s.pipe.soft_targets, atol=1e-12)


def test_toml_writer_round_trip():
    import tomllib

    from primo.edit import to_toml

    doc = {"a": {"x": 1, "y": 2.5e-7, "s": 'q"uote\\', "b": True, "l": [[1.0, 2.0], [3, 4]]},
           "anim": {"n": 3, "keys": [{"bone": "arm", "frames": [0, 2]}, {"bone": 1, "frames": [1]}]}}
    assert tomllib.loads(to_toml(doc)) == doc


@pytest.fixture(scope="module")
def editor(session):
    pytest.importorskip("viser")
    from primo.edit import Editor

    ed = Editor(session, port=8790)
    yield ed
    ed.close()


def test_page_serves_and_drags_coalesce(editor):
    import urllib.request

    assert editor.url.startswith("http://127.0.0.1:")
    html = urllib.request.urlopen(editor.url, timeout=10).read().decode()
    assert "<html" in html.lower()
    s = editor.s
    b = s.pipe.model.bone_names.index("right_upper_arm")
    assert editor.idle()
    solves0 = editor.solves
    R0, _ = s.bone_pose(b)
    # 40 gizmo events as fast as a drag sends them: far fewer solves, the last state wins.
    for k in range(1, 41):
        q = Rotation.from_matrix(Rotation.from_rotvec([0, 0, 0.01 * k]).as_matrix() @ R0).as_quat(scalar_first=True)
        editor.move_bone(b, q)
    assert editor.idle(60)
    assert editor.solves - solves0 < 40
    R, _ = s.bone_pose(b)
    assert np.allclose(R, Rotation.from_rotvec([0, 0, 0.40]).as_matrix() @ R0, atol=1e-5)
    st = s.last_stats
    assert st.iterations >= 0 and st.primo_ms > 0 and st.embed_ms > 0
    assert "Newton iterations" in editor._status.content


def test_bad_up_axis(session):
    pytest.importorskip("viser")
    from primo.edit import Editor

    with pytest.raises(InputError, match="--up"):
        Editor(session, up="y-up")


def test_cli_edit_bad_scene(tmp_path):
    from primo.cli import main

    assert main(["edit", str(tmp_path / "missing.toml")]) == 2


# ---------------------------------------------------------------------- a real browser
def test_browser_shows_the_mesh_and_follows_a_drag(editor):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from browser import Browser, chromium_path, wait_for

    if chromium_path() is None:
        pytest.skip("chromium is not installed (Debian: apt-get install -y chromium; scripts/setup.sh does it as root)")
    for g in editor._gizmos.values():  # only the surface is saturated colour then
        g.visible = False
    br = Browser(800, 600)
    try:
        br.goto(editor.url)
        bg = None

        def mesh_shown():
            im = br.screenshot()
            # The background is the page's plain colour; the model's domain colours are saturated.
            sat = im.max(axis=2).astype(int) - im.min(axis=2)
            return im if (sat[160:, :460] > 80).sum() > 5000 else None

        im0 = wait_for(mesh_shown, timeout=120, every=1.0)
        assert im0 is not None, "the page never showed the coloured mesh"
        bg = np.median(im0[:, :460].reshape(-1, 3), axis=0)
        model = np.abs(im0[:, :460].astype(int) - bg).max(axis=2) > 30
        assert model.sum() > 2000  # pixels differ from the background where the model is
        s = editor.s
        b = s.pipe.model.bone_names.index("right_upper_arm")
        R0, _ = s.bone_pose(b)
        before = s.last.V.copy()
        editor.move_bone(b, Rotation.from_matrix(Rotation.from_rotvec([0, 0, 0.8]).as_matrix() @ R0)
                         .as_quat(scalar_first=True))
        assert editor.idle(60)
        assert np.abs(s.last.V - before).max() > 0.05 * np.ptp(before, axis=0).max()

        def changed():
            im = br.screenshot()
            d = np.abs(im[:, :460].astype(int) - im0[:, :460]).max(axis=2) > 30
            return im if d.sum() > 300 else None

        im1 = wait_for(changed, timeout=60, every=1.0)
        assert im1 is not None, "the screenshot did not change after the drag"
        if os.environ.get("PRIMO_KEEP_SCREENSHOTS"):
            import imageio.v3 as iio

            iio.imwrite(Path(os.environ["PRIMO_KEEP_SCREENSHOTS"]) / "before.png", im0)
            iio.imwrite(Path(os.environ["PRIMO_KEEP_SCREENSHOTS"]) / "after.png", im1)
    finally:
        br.close()
        for g in editor._gizmos.values():
            g.visible = True


def test_save_never_replaces_a_users_file(tmp_path):
    from primo.edit import SAVE_HEADER, check_save_path
    from primo.output import OutputError

    mine = tmp_path / "default_edited.toml"
    mine.write_text("# my own notes\n")
    with pytest.raises(OutputError, match="not written by primo edit"):
        check_save_path(mine)
    link = tmp_path / "l.toml"
    link.symlink_to(mine)
    with pytest.raises(OutputError, match="not a regular file"):
        check_save_path(link)
    ours = tmp_path / "x.toml"
    ours.write_text(SAVE_HEADER + " from default.toml\n")
    assert check_save_path(ours) == ours and check_save_path(tmp_path / "new.toml") == tmp_path / "new.toml"
    assert mine.read_text() == "# my own notes\n"


# ---------------------------------------------------------------------- a mesh with no scene file
def _bar(tmp_path):
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from meshes import capsule_bar

    from primo.run import write_mesh

    V, F = capsule_bar(4.0, 0.5, 12, 24)
    write_mesh(tmp_path / "bar.obj", V, F)
    return tmp_path / "bar.obj"


def _read(mesh):
    from primo.models.io import read_mesh

    return read_mesh(mesh)[0]


def test_mesh_without_scene_handles_move_turn_and_save(tmp_path, monkeypatch):
    """--mesh with a moved-and-turned sphere region and a fixed box: Save writes a scene primo run reproduces."""
    from primo.edit import EditSession, mesh_scene
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene, scene_from_dict

    monkeypatch.chdir(tmp_path)
    mesh = _bar(tmp_path)
    raw = mesh_scene(mesh, handles=["tip=sphere:4,0,0,0.8"], fixed=["box:-1,-1,-1,0.5,1,1"], frames=3)
    assert raw["embedding"]["centres"] == len(_read(mesh)) // 3  # a small mesh: a third of its vertices
    raw["cage"] = {"cells": 8}
    raw["embedding"] = {"centres": 30}
    s = EditSession(scene_from_dict(raw, name="--mesh bar.obj"), raw, source="--mesh bar.obj")
    assert s.editable_handles == [0] and [h.name for h in s.regions] == ["tip", "fixed2"]
    V = s.pipe.model.V
    tip, base = V[:, 0] > 3.6, V[:, 0] < 0.3
    r0 = s.solve(2)
    assert np.abs(r0.V - V).max() < 1e-6  # keyed at rest: nothing moves
    R, pos = s.handle_pose(0)
    assert np.allclose(R, np.eye(3)) and np.allclose(pos, [4, 0, 0])
    turn = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()
    s.set_handle_pose(0, turn, pos + [0.0, 1.0, 0.0])  # lift the tip by 1 and turn it 29 degrees
    assert sorted(s.handle_keys[0]) == [0, 2]
    R1, pos1 = s.handle_pose(0, 1)
    assert np.allclose(pos1, [4, 0.5, 0]) and np.allclose(Rotation.from_matrix(R1).magnitude(), 0.25)  # halfway
    r = s.solve()
    assert r.V[tip, 1].mean() > 0.8 and np.abs(r.V[base] - V[base]).max() < 0.04  # held (the embedding smooths)
    # The tip's points went where the handle's motion sends them (a hard handle: to solver precision).
    moved = (V[tip] - [4, 0, 0]) @ turn.T + [4, 1, 0]
    assert np.abs(r.V[tip] - moved).max() < 0.05
    path = s.save(tmp_path / "bar_edited.toml")
    text = path.read_text()
    assert text.startswith("# Written by primo edit from --mesh bar.obj") and 'mesh = "bar.obj"' in text
    pipe = pipeline_precompute(load_scene(path))
    for f in range(3):
        rr = pipe.frame(f)
    assert np.abs(rr.V - r.V).max() < 1e-3  # primo run of the saved scene reproduces the edit


def test_mesh_mode_needs_handles_and_parses_regions(tmp_path):
    from primo.edit import mesh_scene, parse_region

    mesh = _bar(tmp_path)
    with pytest.raises(InputError, match=r"--handle sphere:.*the mesh spans"):
        mesh_scene(mesh)
    assert parse_region("head=sphere:1,2,3,0.5") == {"name": "head", "centre": [1.0, 2.0, 3.0], "radius": 0.5}
    assert parse_region("box:1,1,1,0,0,0") == {"box": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]}
    assert parse_region("vertices:3,4") == {"vertices": [3, 4]}
    for bad in ("sphere:1,2,3", "cube:1,2,3", "sphere:1,2,3,-1", "vertices:a", "box:1,2,3,4,5,nan"):
        with pytest.raises(InputError, match="--handle"):
            parse_region(bad)


def test_mesh_with_skeleton_every_bone_gets_a_gizmo(tmp_path, monkeypatch):
    from primo.edit import EditSession, mesh_scene
    from primo.scene import scene_from_dict

    monkeypatch.chdir(tmp_path)
    mesh = _bar(tmp_path)
    (tmp_path / "bar.tgf").write_text("1 0 0 0\n2 2 0 0\n3 4 0 0\n#\n1 2\n2 3\n")
    raw = mesh_scene(mesh, tmp_path / "bar.tgf")
    assert [k["bone"] for k in raw["animation"]["keys"]] == ["bone0"]  # the root, keyed at rest
    raw["cage"], raw["embedding"] = {"cells": 8}, {"centres": 30}
    s = EditSession(scene_from_dict(raw, name="--mesh bar.obj"), raw)
    assert s.editable_bones == [0, 1]


def test_cli_edit_mesh_arguments(tmp_path):
    from primo.cli import main

    mesh = _bar(tmp_path)
    assert main(["edit", "--mesh", str(mesh)]) == 2  # no handles, no skeleton: says how to give them
    assert main(["edit", str(mesh), "--mesh", str(mesh)]) == 2
    assert main(["edit", "--mesh", str(mesh), "--handle", "ball:1"]) == 2


def test_page_moves_a_region_handle(tmp_path, monkeypatch):
    pytest.importorskip("viser")
    from primo.edit import EditSession, Editor, mesh_scene
    from primo.scene import scene_from_dict

    monkeypatch.chdir(tmp_path)
    raw = mesh_scene(_bar(tmp_path), handles=["sphere:4,0,0,0.8"], fixed=["box:-1,-1,-1,0.5,1,1"])
    raw["cage"], raw["embedding"] = {"cells": 8}, {"centres": 30}
    s = EditSession(scene_from_dict(raw, name="--mesh bar.obj"), raw)
    ed = Editor(s, port=8792, save_path=tmp_path / "saved.toml")
    try:
        assert "/handle/0" in ed._gizmos and ed._regions is not None
        q = Rotation.from_rotvec([0.0, 0.3, 0.0]).as_quat(scalar_first=True)
        for k in range(1, 11):  # a drag: move up and turn, the last state wins
            ed.move_handle(0, q, [4.0, 0.1 * k, 0.0])
        assert ed.idle(60)
        R, pos = s.handle_pose(0)
        assert np.allclose(pos, [4, 1, 0]) and np.allclose(Rotation.from_matrix(R).as_rotvec(), [0, 0.3, 0], atol=1e-6)
        assert s.last.V[s.regions[0].vertices, 1].mean() > 0.8
        # the region dots follow the surface (viser keeps points in float16)
        assert np.allclose(ed._regions.points[: len(s.regions[0].vertices)], s.last.V[s.regions[0].vertices], atol=1e-2)
    finally:
        ed.close()


def test_root_bone_moves_and_the_saved_scene_reproduces_it(tmp_path, monkeypatch):
    """A root bone's gizmo translates too: a key of the root's translation, written as [[animation.keys]]
    translations, which the pipeline poses the same way (the whole subtree moves)."""
    from primo.edit import EditSession, mesh_scene
    from primo.pipeline import pipeline_precompute
    from primo.scene import load_scene, scene_from_dict

    monkeypatch.chdir(tmp_path)
    mesh = _bar(tmp_path)
    (tmp_path / "bar.tgf").write_text("1 0 0 0\n2 2 0 0\n3 4 0 0\n#\n1 2\n2 3\n")
    raw = mesh_scene(mesh, tmp_path / "bar.tgf", frames=3)
    raw["cage"], raw["embedding"] = {"cells": 8}, {"centres": 30}
    s = EditSession(scene_from_dict(raw, name="--mesh bar.obj"), raw, source="--mesh bar.obj")
    assert s.movable_bones == [0]
    s.solve(2)
    R0, pos0 = s.bone_pose(0)
    turn = Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix()
    s.set_bone_rotation(0, turn, pos0 + [0.0, 0.5, 0.0])
    s.set_bone_rotation(1, s.bone_pose(1)[0], [9.0, 9.0, 9.0])  # not a root: the position is ignored
    R, pos = s.bone_pose(0)
    assert np.allclose(pos, [0, 0.5, 0]) and np.allclose(R, turn)
    assert np.allclose(s.bone_pose(1)[1], turn @ [2.0, 0, 0] + [0, 0.5, 0])  # the child follows, moved and turned
    assert np.allclose(s.bone_pose(0, 1)[1], [0, 0.25, 0])  # halfway at frame 1
    r = s.solve()
    assert abs(r.V[:, 1].mean() - s.pipe.model.V[:, 1].mean() - 0.5 - np.sin(0.3) * 2) < 0.3
    path = s.save(tmp_path / "moved.toml")
    pipe = pipeline_precompute(load_scene(path))
    assert np.allclose(pipe.pose_R, s.pipe.pose_R, atol=1e-9) and np.allclose(pipe.pose_t, s.pipe.pose_t, atol=1e-9)
    # A translation on a bone that is not a root is refused, naming the key.
    text = path.read_text().replace('bone = "bone1"\n', 'bone = "bone1"\ntranslations = [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]\n', 1)
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(InputError, match="translations: only a root bone moves"):
        pipeline_precompute(load_scene(tmp_path / "bad.toml"))
