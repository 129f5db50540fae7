"""The line of typed stages: frozen scene sections with one source of defaults, load_model (files or memory),
the bone handles' motion, the deformer interface and the one frames generator."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from embedding.domains import MIN_CENTRES
from primo.cage import voxelize
from primo.constraints import rigid_handle_motion
from primo.deformers import RBFDeformer, TrilinearDeformer, deformer_precompute
from primo.errors import InputError
from primo.handles import DEFAULT_HANDLE_RADIUS, bone_handle_motion
from primo.models.characters import uv_sphere
from primo.models.load import load_model
from primo.models.model import Model
from primo.models.weights import DEFAULT_HEAT
from primo.pipeline import frames, pipeline_precompute
from primo.scene import SCHEMA, SUBTABLES, CageSpec, EmbeddingSpec, ModelSpec, Scene
from primo.solver import DEFAULT_MAX_ITER, DEFAULT_REL_TOL

JOINTS = np.array([[-3.0, 0, 0], [0, 0, 0], [3.0, 0, 0]])
BONES = np.array([[0, 1], [1, 2]])


def _bar() -> Model:
    V, F = uv_sphere(12)
    return Model(V=V * [3.0, 0.6, 0.6], F=F, C=JOINTS.copy(), BE=BONES.copy(), bone_names=["left", "right"],
                 name="bar")


def _bar_scene(model, **sections) -> dict:
    return {"model": model, "cage": {"cells": 10}, "embedding": {"centres": 60},
            "animation": {"fixed": ["left"],
                          "keys": [{"bone": "right", "frames": [0, 2], "rotations": [[0, 0, 0], [0, 0, 25]]}]},
            **sections}


def test_defaults_have_one_source():
    assert CageSpec().max_iterations == DEFAULT_MAX_ITER and CageSpec().tolerance == DEFAULT_REL_TOL
    assert CageSpec().handle_radius == DEFAULT_HANDLE_RADIUS and ModelSpec().heat == DEFAULT_HEAT
    assert EmbeddingSpec().min_centres == MIN_CENTRES
    import inspect

    from embedding.rbf import multi_domain_rbf_precompute
    from embedding.smoothing import DEFAULT_BAND, DEFAULT_SMOOTHING_ITERATIONS

    lib = inspect.signature(multi_domain_rbf_precompute).parameters
    assert EmbeddingSpec().band == DEFAULT_BAND == lib["band"].default
    assert EmbeddingSpec().smoothing_iterations == DEFAULT_SMOOTHING_ITERATIONS == lib["smoothing_iterations"].default
    assert EmbeddingSpec().sigma_factor is None  # each method's own (SIGMA_FACTOR, GEODESIC_SIGMA_FACTOR)
    # the schema that tools walk is read from the dataclasses, not a second table of defaults
    assert SCHEMA["cage"]["max_iterations"] == ("int", DEFAULT_MAX_ITER)
    assert SUBTABLES["keys"]["bone"] == ("bone", "required") and SUBTABLES["drag"]["weight"] == ("float", 1.0)


def test_scene_is_frozen_and_derives_after_checking(tmp_path):
    s = Scene.from_dict({"scene": {"seed": 7}, "model": {"character": "hand"},
                         "animation": {"fixed": ["palm"],
                                       "handles": [{"centre": [0, 0, 0], "radius": 0.1, "fixed": True}],
                                       "keys": [{"bone": "middle_1", "frames": [0, 4], "rotations": [[0] * 3, [9, 0, 0]]}]}},
                        base_dir=tmp_path)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.cage.cells = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "x"
    assert s.embedding.seed == 7 and s.animation.frames == 5 and s.animation.handles[0].name == "handle1"
    assert s.output.dir == tmp_path.cwd() / "out" / "scene"
    assert isinstance(s.animation.keys[0].rotations, tuple)  # no mutable list inside
    # two handles, the second named like the first's default: caught although names are filled in later
    with pytest.raises(InputError, match=r"#2 name: 'handle1' is used twice"):
        Scene.from_dict({"model": {"character": "hand"}, "animation": {"handles": [
            {"centre": [0, 0, 0], "radius": 0.1, "fixed": True},
            {"name": "handle1", "centre": [0, 0, 0], "radius": 0.1, "fixed": True}]}})


def test_a_model_in_memory_refuses_file_keys_and_bad_arrays():
    with pytest.raises(InputError, match=r"--set 'model.mesh': \[model\] in <dict> is an in-memory model"):
        Scene.from_dict(_bar_scene(_bar()), overrides={"model.mesh": "x.obj"})
    with pytest.raises(InputError, match=r"^<dict>: \[model\]: bone keys, fixed bones and animation files need a skeleton"):
        Scene.from_dict(_bar_scene(dataclasses.replace(_bar(), C=None, BE=None, bone_names=[])))
    bad = _bar()
    bad.V[3] = np.nan
    with pytest.raises(InputError, match=r"^<dict>: \[model\] \(bar\): vertices contains NaN"):
        pipeline_precompute(Scene.from_dict(_bar_scene(bad)))


def test_load_model_in_memory_is_checked_and_copied():
    bar = _bar()
    m = load_model(bar)
    assert bar.W is None and m is not bar and m.W.shape == (len(bar.V), 2)  # bone heat on the copy
    assert np.allclose(m.W.sum(axis=1), 1.0)
    with pytest.raises(InputError, match=r"^\[model\] \(bar\)"):
        load_model(dataclasses.replace(bar, F=bar.F[:-1]))  # a hole: not a closed surface
    with pytest.raises(InputError, match="C and BE go together"):
        load_model(dataclasses.replace(bar, BE=None))
    with pytest.raises(InputError, match="bone_names"):
        load_model(dataclasses.replace(bar, bone_names=["one"]))


def test_a_model_in_memory_runs_as_the_same_model_from_files(tmp_path):
    """The pipeline of an in-memory Model gives the frames of the same mesh and skeleton read from files."""
    bar = _bar()
    obj = "".join(f"v {float(x)!r} {float(y)!r} {float(z)!r}\n" for x, y, z in bar.V) + "".join(f"f {a + 1} {b + 1} {c + 1}\n"
                                                                         for a, b, c in bar.F)
    (tmp_path / "bar.obj").write_text(obj)
    mem = Scene.from_dict(_bar_scene(bar))
    files = Scene.from_dict(_bar_scene({"mesh": "bar.obj", "joints": JOINTS.tolist(), "bones": BONES.tolist(),
                                        "bone_names": ["left", "right"]}), base_dir=tmp_path)
    a = list(frames(pipeline_precompute(mem)))
    b = list(frames(pipeline_precompute(files)))
    assert len(a) == len(b) == 3
    for ra, rb in zip(a, b):
        assert np.array_equal(ra.V, rb.V) and ra.iterations == rb.iterations
    assert np.abs(a[-1].V - bar.V).max() > 0.5  # and it moved


def test_frames_generator_warm_starts_and_checks():
    pipe = pipeline_precompute(Scene.from_dict(_bar_scene(_bar())))
    loop = [pipe.frame(f) for f in range(pipe.n_frames)]
    pipe.reset()
    gen = list(frames(pipe))
    assert [r.frame for r in gen] == [0, 1, 2]
    assert all(np.array_equal(x.V, y.V) and x.iterations == y.iterations for x, y in zip(loop, gen))
    (one,) = frames(pipe, [1])
    assert one.frame == 1
    # an explicit warm start: from the solution of frame 2, frame 2 needs no iteration; then the state is it
    pipe.reset()
    pipe.frame(2)
    sol = pipe.state
    pipe.reset()
    pipe.start_from(sol)
    again = pipe.frame(2)
    assert again.iterations == 0 and pipe.state is not sol and np.allclose(again.V, loop[2].V, atol=1e-9)

    class Broken:
        centres = centre_cells = embedding = None

        def deform(self, R, t):
            return dataclasses.replace(pipe_ok.deformer.deform(R, t), V=np.full_like(pipe.model.V, np.nan))

    pipe_ok = pipe
    pipe = dataclasses.replace(pipe, deformer=Broken())
    with pytest.raises(FloatingPointError, match="frame 0: the deformed surface has NaN"):
        next(frames(pipe))


@pytest.mark.parametrize("method", ["multi", "single", "trilinear"])
def test_every_deformer_reproduces_the_rest_surface_and_a_rigid_motion(method):
    m = load_model(_bar())
    cage = voxelize(m.V, m.F, cells_per_axis=10)
    d = deformer_precompute(m, cage, EmbeddingSpec(method=method, centres=60, seed=0))
    assert isinstance(d, TrilinearDeformer if method == "trilinear" else RBFDeformer)
    n = cage.n_cells
    out = d.deform(np.tile(np.eye(3), (n, 1, 1)), np.zeros((n, 3)))
    assert set(out.stages_ms) == {"centres", "interpolate", "smooth"}
    assert np.abs(out.V - m.V).max() < 1e-9
    # every cell moved by one rigid motion x -> R x + u: the surface follows it exactly
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    u = np.array([0.3, -0.2, 0.5])
    c = cage.centres
    t = c @ R.T + u - c
    out = d.deform(np.tile(R, (n, 1, 1)), t)
    assert np.abs(out.V - (m.V @ R.T + u)).max() < 1e-8


def test_bone_handle_motion_is_each_bones_rigid_motion():
    m = _bar()
    cage = voxelize(m.V, m.F, cells_per_axis=10)
    cells = np.arange(cage.n_cells)
    bones = (cage.centres[:, 0] > 0).astype(np.int64)
    R = np.stack([np.eye(3), np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])])
    t = np.array([[0.0, 0, 0], [1.0, 2.0, 3.0]])
    hR, ht = bone_handle_motion(cage, cells, bones, R, t)
    for b in (0, 1):
        Rb, tb = rigid_handle_motion(cage, cells[bones == b], R[b], t[b])
        assert np.array_equal(hR[bones == b], Rb) and np.array_equal(ht[bones == b], tb)
    # the cell convention: T_i(c_i) = c_i + t_i is where the bone's motion takes the centre
    assert np.allclose(cage.centres + ht, np.einsum("kij,kj->ki", R[bones], cage.centres) + t[bones], atol=1e-12)


def test_from_dict_takes_numpy_and_tuples_as_toml_values_and_refuses_what_toml_cannot_hold():
    plain = {"model": {"character": "armadillo"}, "cage": {"cells": 20},
             "animation": {"frames": 4, "fixed": ["torso"],
                           "keys": [{"bone": "left_shin", "frames": [0, 3], "rotations": [[0, 0, 0], [30, 0, 0]]}]}}
    numpy = {"model": {"character": "armadillo"}, "cage": {"cells": np.int32(20)},
             "animation": {"frames": np.int64(4), "fixed": ("torso",),
                           "keys": ({"bone": "left_shin", "frames": np.array([0, 3]),
                                     "rotations": np.array([[0, 0, 0], [30.0, 0, 0]])},)}}
    assert Scene.from_dict(numpy, base_dir=".") == Scene.from_dict(plain, base_dir=".")
    assert isinstance(numpy["cage"]["cells"], np.int32)  # the caller's dict is not modified
    with pytest.raises(InputError, match=r"\[cage\]: keys must be strings, got 1"):
        Scene.from_dict({**plain, "cage": {1: 2}})
    loop = {"model": {"character": "armadillo"}, "animation": {"frames": 4, "fixed": ["torso"]}}
    loop["animation"]["fixed"].append(loop)
    with pytest.raises(InputError, match="contains itself"):
        Scene.from_dict(loop)
    with pytest.raises(InputError, match="must be an integer, got 20.0"):  # a float is not an integer here either
        Scene.from_dict({**plain, "cage": {"cells": np.float64(20.0)}})


@pytest.mark.parametrize("bad,expect", [
    (dict(F="float"), "faces must be an integer array"),
    (dict(F="range"), "faces indices must lie in"),
    (dict(V="2d"), r"vertices must have shape \(k, 3\)"),
    (dict(W="rows"), "rows for a mesh of"),
    (dict(W="negative"), "negative weight"),
    (dict(C="nan"), "joint positions contain NaN"),
])
def test_an_in_memory_model_with_bad_arrays_is_a_one_line_error(bad, expect):
    from primo.models.catalogue import character_model

    m = character_model("armadillo", None)
    arrays = {"V": m.V, "F": m.F, "C": m.C, "BE": m.BE, "W": m.W}
    how = {"float": lambda a: a.astype(float), "range": lambda a: np.where(a == 0, len(m.V) + 5, a),
           "2d": lambda a: a[:, :2], "rows": lambda a: a[:-3], "negative": lambda a: -a,
           "nan": lambda a: np.full_like(a, np.nan)}
    for key, kind in bad.items():
        arrays[key] = how[kind](arrays[key])
    model = Model(name="x", bone_names=list(m.bone_names), **arrays)
    with pytest.raises(InputError, match=expect) as err:
        load_model(model)
    assert "\n" not in str(err.value)
