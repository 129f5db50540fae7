"""Exports read back: PC2 (numpy), glTF (pygltflib and trimesh), OBJ sequence, GIF and MP4 previews."""
import struct
from pathlib import Path

import numpy as np
import pytest

from primo.errors import InputError
from primo.export import FORMATS, parse_formats, read_glb_frames, read_pc2, write_glb, write_pc2

ROOT = Path(__file__).resolve().parents[1]


def _read_ply(path: Path) -> np.ndarray:
    """The vertices of primo.run.write_mesh's binary PLY (doubles), read independently."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    n = int(raw[:end].split(b"element vertex ")[1].split(b"\n")[0])
    return np.frombuffer(raw, dtype="<f8", count=3 * n, offset=end).reshape(n, 3)


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    V, F = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            V.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            F.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return np.array(V), np.array(F)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from primo.run import run_scene
    from primo.scene import load_scene

    out = tmp_path_factory.mktemp("export") / "out"
    scene = load_scene(ROOT / "scenes" / "default.toml",
                       {"animation.frames": 5, "cage.cells": 14, "embedding.centres": 120, "output.dir": str(out),
                        "output.pictures": [4], "output.export": list(FORMATS),
                        "output.overlays": ["cage", "skeleton", "centres"], "output.views": ["front", "three_quarter"]})
    summary = run_scene(scene, progress=False)
    from primo.models.load import load_model

    model = load_model(scene.model)
    frames = np.stack([_read_ply(out / "meshes" / f"frame_{f:04d}.ply") for f in range(summary["frames"])])
    return out, scene, model, frames


def test_run_pictures_with_overlays(run):
    from matplotlib.image import imread

    out = run[0]
    img = imread(out / "frames.png")
    assert img.shape[0] > 100 and img[..., :3].std() > 0.05


def test_pc2_reads_back(run):
    out, scene, model, frames = run
    path = out / f"{scene.name}.pc2"
    raw = path.read_bytes()
    # The header, field by field, as Blender's Mesh Cache reads it.
    assert raw[:12] == b"POINTCACHE2\0"
    version, points = struct.unpack_from("<ii", raw, 12)
    start, rate = struct.unpack_from("<ff", raw, 20)
    (samples,) = struct.unpack_from("<i", raw, 28)
    assert (version, points, start, rate, samples) == (1, model.n_vertices, 0.0, 1.0, len(frames))
    P = np.frombuffer(raw, dtype="<f4", offset=32).reshape(samples, points, 3)
    assert np.abs(P - frames).max() < 1e-6
    Q, head = read_pc2(path)
    assert np.array_equal(P, Q) and head["samples"] == len(frames)
    # The rest mesh the cache applies to has the input's vertex order and faces.
    V, F = _read_obj(out / f"{scene.name}_rest.obj")
    assert np.abs(V - model.V).max() < 1e-6 and np.array_equal(F, model.F)


def test_glb_reads_back_with_pygltflib(run):
    out, scene, model, frames = run
    V0, F, G = read_glb_frames(out / f"{scene.name}.glb")
    assert np.abs(V0 - model.V).max() < 1e-6  # base mesh: input vertex order
    assert np.array_equal(F, model.F)
    assert G.shape == frames.shape and np.abs(G - frames).max() < 1e-6

    import pygltflib as g

    gl = g.GLTF2().load_binary(str(out / f"{scene.name}.glb"))
    n = len(frames)
    prim = gl.meshes[0].primitives[0]
    assert len(prim.targets) == n and len(gl.meshes[0].weights) == n
    for t in prim.targets:  # glTF requires min/max on every POSITION accessor
        assert gl.accessors[t["POSITION"]].min is not None and gl.accessors[t["POSITION"]].max is not None
    (anim,) = gl.animations
    assert anim.channels[0].target.path == "weights"
    s = anim.samplers[0]
    assert gl.accessors[s.input].count == n and gl.accessors[s.output].count == n * n
    assert prim.attributes.COLOR_0 is not None


def test_glb_reads_back_with_trimesh(run):
    trimesh = pytest.importorskip("trimesh")
    out, scene, model, frames = run
    sc = trimesh.load(out / f"{scene.name}.glb", process=False)
    (mesh,) = sc.geometry.values()
    assert np.abs(np.asarray(mesh.vertices) - model.V).max() < 1e-6
    assert np.array_equal(np.asarray(mesh.faces), model.F)


def test_obj_sequence_reads_back(run):
    out, scene, model, frames = run
    files = sorted((out / "obj").glob("frame_*.obj"))
    assert len(files) == len(frames)
    for f, p in enumerate(files):
        V, F = _read_obj(p)
        assert np.abs(V - frames[f]).max() < 1e-6 and np.array_equal(F, model.F)


def test_previews(run):
    iio = pytest.importorskip("imageio.v3")
    out, scene, model, frames = run
    gif = iio.imread(out / "preview.gif", index=None)
    assert gif.shape[0] == len(frames) and gif.shape[-1] in (3, 4)
    assert np.abs(gif[0].astype(int) - gif[-1].astype(int)).max() > 0  # the motion shows
    assert gif[0][..., :3].std() > 5  # not blank
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v2 as iio2

    with iio2.get_reader(str(out / "preview.mp4")) as rd:
        n = sum(1 for _ in rd)
    assert n == len(frames)


def test_pc2_round_trip_and_hostile_files(tmp_path):
    rng = np.random.default_rng(0)
    P = rng.normal(size=(3, 7, 3))
    write_pc2(tmp_path / "a.pc2", P, start=2.0, sample_rate=0.5)
    Q, h = read_pc2(tmp_path / "a.pc2")
    assert np.abs(Q - P).max() < 1e-6 and h == {"version": 1, "points": 7, "start": 2.0, "sample_rate": 0.5,
                                                  "samples": 3}
    (tmp_path / "b.pc2").write_bytes(b"POINTCACHE3\0" + bytes(20))
    with pytest.raises(InputError, match="not a PC2"):
        read_pc2(tmp_path / "b.pc2")
    (tmp_path / "c.pc2").write_bytes((tmp_path / "a.pc2").read_bytes()[:-4])
    with pytest.raises(InputError, match="do not hold"):
        read_pc2(tmp_path / "c.pc2")
    (tmp_path / "d.pc2").write_bytes(b"POINT")
    with pytest.raises(InputError, match="too short"):
        read_pc2(tmp_path / "d.pc2")


def test_glb_single_frame_and_large_offsets(tmp_path):
    # One frame, and coordinates far from the origin: offsets stay exact to float32.
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) + 100.0
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    Vd = V + [[0.5, 0, 0]]
    write_glb(tmp_path / "t.glb", V, F, Vd[None])
    V0, F2, G = read_glb_frames(tmp_path / "t.glb")
    assert np.array_equal(F2, F) and np.abs(G[0] - Vd).max() < 1e-4
    with pytest.raises(ValueError, match="frames must have shape"):
        write_glb(tmp_path / "u.glb", V, F, Vd[None, :3])


def _dense(gltf, blob, i):
    """An accessor's numbers, sparse ones expanded (an independent reading of glTF 2.0's sparse rule)."""
    a = gltf.accessors[i]
    def raw(bv_index, dtype, count, offset=0):
        bv = gltf.bufferViews[bv_index]
        return np.frombuffer(blob, dtype=dtype, count=count, offset=bv.byteOffset + (offset or 0))
    out = np.zeros(a.count, np.float32) if a.bufferView is None else raw(a.bufferView, "<f4", a.count, a.byteOffset).copy()
    if a.sparse is not None:
        idx = raw(a.sparse.indices.bufferView, "<u4", a.sparse.count, a.sparse.indices.byteOffset)
        assert np.all(np.diff(idx) > 0)  # strictly increasing, as the spec requires
        out[idx] = raw(a.sparse.values.bufferView, "<f4", a.sparse.count, a.sparse.values.byteOffset)
    return out


def test_glb_weights_are_sparse_and_the_file_grows_linearly(tmp_path):
    import json

    import pygltflib as g

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    blobs = []
    for n in (5, 6, 7, 40):
        frames = V[None] + 0.01 * np.arange(n)[:, None, None]
        p = write_glb(tmp_path / f"{n}.glb", V, F, frames, fps=10.0)
        gl = g.GLTF2().load_binary(str(p))
        blob = gl.binary_blob()
        blobs.append(len(blob))
        s = gl.animations[0].samplers[0]
        times, W = _dense(gl, blob, s.input), _dense(gl, blob, s.output)
        assert np.allclose(times, np.arange(n) / 10.0)
        assert np.array_equal(W.reshape(n, n), np.eye(n))  # at key k only frame k's target shows
        raw = p.read_bytes()  # the JSON chunk as written (a loaded GLTF2 fills in defaults)
        out = json.loads(raw[20:20 + int.from_bytes(raw[12:16], "little")])["accessors"][s.output]
        assert "bufferView" not in out and "byteOffset" not in out and out["count"] == n * n
        _, _, G = read_glb_frames(p)
        assert np.abs(G - frames).max() < 1e-6
    # Every frame adds its 4 offsets (12 bytes each), a time, a sparse index and a value: 60 bytes, at any n.
    assert np.diff(blobs[:3]).tolist() == [60, 60] and blobs[3] - blobs[2] == 33 * 60


def test_parse_formats():
    assert parse_formats("pc2, GLB,obj,pc2") == ["pc2", "gltf", "obj"]
    assert parse_formats([]) == []
    with pytest.raises(InputError, match="unknown export format 'fbx'"):
        parse_formats("pc2,fbx")


def test_scene_and_cli_reject_bad_export(tmp_path):
    from primo.cli import main
    from primo.scene import load_scene

    with pytest.raises(InputError, match=r"\[output\] export: unknown export format 'abc'"):
        load_scene(ROOT / "scenes" / "default.toml", {"output.export": ["abc"]})
    with pytest.raises(InputError, match=r"\[output\] views: unknown view 'sideways'"):
        load_scene(ROOT / "scenes" / "default.toml", {"output.views": ["sideways"]})
    with pytest.raises(InputError, match=r"\[output\] overlays"):
        load_scene(ROOT / "scenes" / "default.toml", {"output.overlays": ["wires"]})
    with pytest.raises(InputError, match=r"\[output\] front: must not be parallel"):
        load_scene(ROOT / "scenes" / "default.toml", {"output.front": [0, 2, 0]})
    assert main(["run", str(ROOT / "scenes" / "default.toml"), "--export", "pc2,fbx", "--out", str(tmp_path / "o"),
                 "--quiet"]) == 2
    assert not (tmp_path / "o").exists()
